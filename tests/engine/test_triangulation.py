"""Triangulation against ground truth: exact rays, Monte Carlo NEES and CRB, status
codes for bad geometry, robust outlier rejection and bad input."""
from __future__ import annotations

import numpy as np
import pytest

from ols_app.engine.errors import GeometryError
from ols_app.engine.triangulation import (
    Triangulation,
    TriangulationStatus,
    cramer_rao,
    fisher_information,
    triangulate,
)

SIGMA = 0.5e-3  # rad

# stations 1 km apart, targets at 1-3 km range and 300 m altitude
GEOMETRIES = {
    "2 stations": (
        np.array([[0.0, 0.0, 0.0], [1000.0, 0.0, 0.0]]),
        np.array([400.0, 1800.0, 300.0]),
    ),
    "3 stations": (
        np.array([[0.0, 0.0, 2.0], [1000.0, 0.0, 0.0], [500.0, 866.0, 15.0]]),
        np.array([-900.0, 2400.0, 300.0]),
    ),
    "4 stations": (
        np.array([[0.0, 0.0, 0.0], [1000.0, 0.0, 5.0], [0.0, 1000.0, 0.0], [1000.0, 1000.0, 10.0]]),
        np.array([1600.0, 2900.0, 300.0]),
    ),
}


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def perpendicular_pair(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to u (...,3) and to each other (any orientation)."""
    helper = np.where(np.abs(u[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    t1 = unit(helper - np.sum(helper * u, axis=-1, keepdims=True) * u)
    return t1, np.cross(u, t1)


def rotate(u: np.ndarray, axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues rotation of vectors u about unit axes by angles (rad)."""
    c, s = np.cos(angle)[..., None], np.sin(angle)[..., None]
    return u * c + np.cross(axis, u) * s + axis * np.sum(axis * u, -1, keepdims=True) * (1 - c)


def noisy_directions(truth, origins, sigma, rng, epochs):
    """(E,N,3) directions: each true bearing rotated by a 2-D Gaussian tangent-plane angle."""
    u = np.broadcast_to(unit(truth - origins), (epochs,) + origins.shape)
    t1, t2 = perpendicular_pair(u)
    g = rng.normal(size=(epochs, origins.shape[0], 2)) * sigma
    rot = g[..., :1] * t1 + g[..., 1:] * t2  # rotation vector, perpendicular to u
    angle = np.linalg.norm(rot, axis=-1)
    return rotate(u, unit(rot), angle)


def crb_closed_form(truth, origins, sigma):
    """Inverse of sum (I - u u^T) / (sigma rho)^2: information of an angular bearing."""
    v = truth - origins
    rho = np.linalg.norm(v, axis=-1)
    u = v / rho[:, None]
    info = sum((np.eye(3) - np.outer(ui, ui)) / (sigma * r) ** 2 for ui, r in zip(u, rho))
    return np.linalg.inv(info)


# ------------------------------------------------------------------------ exact rays


@pytest.mark.parametrize("name", list(GEOMETRIES))
def test_exact_rays_give_the_exact_point(name):
    origins, truth = GEOMETRIES[name]
    result = triangulate(origins, unit(truth - origins), np.full(len(origins), SIGMA))
    assert isinstance(result, Triangulation)
    assert result.status == TriangulationStatus.OK and result.ok
    assert np.linalg.norm(result.position - truth) < 1e-6
    assert result.dof == 2 * len(origins) - 3
    assert result.chi2 < 1e-12
    assert np.all(np.abs(result.residuals) < 1e-12)
    assert result.used.all() and not result.dropped.any()
    # with no noise the solution sits at the truth, so its covariance is the bound there
    np.testing.assert_allclose(result.covariance, crb_closed_form(truth, origins, SIGMA),
                               rtol=1e-6, atol=1e-9)


def test_fisher_information_matches_the_projector_form():
    for origins, truth in GEOMETRIES.values():
        sig = SIGMA * np.linspace(1.0, 2.0, len(origins))
        v = truth - origins
        rho = np.linalg.norm(v, axis=1)
        info = sum((np.eye(3) - np.outer(x, x) / r**2) / (s * r) ** 2
                   for x, r, s in zip(v, rho, sig))
        np.testing.assert_allclose(fisher_information(truth, origins, sig), info, rtol=1e-10)
        np.testing.assert_allclose(cramer_rao(truth, origins, sig) @ info, np.eye(3), atol=1e-8)
    # an infinite sigma is a station that adds nothing
    origins, truth = GEOMETRIES["3 stations"]
    np.testing.assert_allclose(fisher_information(truth, origins, [SIGMA, np.inf, SIGMA]),
                               fisher_information(truth, origins[[0, 2]], SIGMA), rtol=1e-12)
    # batched points against shared origins
    origins, truth = GEOMETRIES["4 stations"]
    pts = truth + np.array([[0.0, 0.0, 0.0], [100.0, -50.0, 20.0]])
    F = fisher_information(pts, origins, SIGMA)
    assert F.shape == (2, 3, 3)
    np.testing.assert_allclose(F[1], fisher_information(pts[1], origins, SIGMA))


# ------------------------------------------------------------------------ Monte Carlo


@pytest.mark.parametrize("name", list(GEOMETRIES))
def test_monte_carlo_nees_and_crb(name):
    origins, truth = GEOMETRIES[name]
    rng = np.random.default_rng(20240 + len(origins))
    trials = 3000
    dirs = noisy_directions(truth, origins, SIGMA, rng, trials)
    result = triangulate(origins, dirs, np.full(len(origins), SIGMA))  # one batched call
    assert result.position.shape == (trials, 3)
    assert np.all(result.status == TriangulationStatus.OK)
    err = result.position - truth
    nees = np.einsum("ei,eij,ej->e", err, np.linalg.inv(result.covariance), err)
    assert abs(nees.mean() - 3.0) < 0.3, nees.mean()
    rmse = np.sqrt(np.mean(np.sum(err**2, axis=1)))
    bound = np.sqrt(np.trace(crb_closed_form(truth, origins, SIGMA)))
    assert abs(rmse / bound - 1.0) < 0.05, (rmse, bound)
    # the normalised residuals are chi² with 2N-3 degrees of freedom
    assert abs(result.chi2.mean() / result.dof[0] - 1.0) < 0.1


def test_batch_matches_single_epochs():
    origins, truth = GEOMETRIES["3 stations"]
    rng = np.random.default_rng(7)
    dirs = noisy_directions(truth, origins, SIGMA, rng, 5)
    sig = np.full((5, 3), SIGMA) * rng.uniform(0.5, 2.0, size=(5, 3))
    batch = triangulate(np.broadcast_to(origins, dirs.shape), dirs, sig)
    for k in range(5):
        one = triangulate(origins, dirs[k], sig[k])
        np.testing.assert_allclose(one.position, batch.position[k], atol=1e-9)
        np.testing.assert_allclose(one.covariance, batch.covariance[k], rtol=1e-9)
        np.testing.assert_allclose(one.residuals, batch.residuals[k], atol=1e-15)
        assert one.status == batch.status[k] and one.dof == batch.dof[k]


def test_residuals_are_azimuth_and_elevation_offsets_in_rad():
    origins, truth = GEOMETRIES["4 stations"]
    origins = np.vstack([origins, [[500.0, -600.0, 0.0]]])
    dirs = unit(truth - origins)
    az = np.arctan2(dirs[:, 0], dirs[:, 1])
    el = np.arcsin(dirs[:, 2])
    delta = 0.02
    bumped = dirs.copy()  # ray 4 measured further clockwise, ray 2 measured higher
    bumped[4] = [np.cos(el[4]) * np.sin(az[4] + delta), np.cos(el[4]) * np.cos(az[4] + delta),
                 np.sin(el[4])]
    bumped[2] = [np.cos(el[2] + delta) * np.sin(az[2]), np.cos(el[2] + delta) * np.cos(az[2]),
                 np.sin(el[2] + delta)]
    result = triangulate(origins, bumped, np.full(5, SIGMA), robust=True)
    assert list(np.flatnonzero(result.dropped)) == [2, 4]
    assert np.linalg.norm(result.position - truth) < 1e-6  # three exact rays remain
    # the truth seen from the bumped rays: back counter-clockwise / lower by delta
    assert result.residuals[4, 0] == pytest.approx(-np.tan(delta) * np.cos(el[4]), rel=2e-3)
    assert abs(result.residuals[4, 1]) < 1e-4
    assert result.residuals[2, 1] == pytest.approx(-np.tan(delta), rel=2e-3)
    assert abs(result.residuals[2, 0]) < 1e-4


# ------------------------------------------------------------------- degenerate geometry


def test_near_parallel_rays_are_ill_conditioned():
    origins = np.array([[0.0, 0.0, 0.0], [1000.0, 0.0, 0.0]])
    truth = np.array([500.0, 500e3, 300.0])
    result = triangulate(origins, unit(truth - origins), [SIGMA, SIGMA], max_condition=1e5)
    assert result.status == TriangulationStatus.ILL_CONDITIONED and not result.ok
    assert result.condition > 1e5
    assert result.condition == pytest.approx(
        np.linalg.cond(np.linalg.inv(crb_closed_form(truth, origins, SIGMA))), rel=1e-3)
    # the covariance is still there and says the range is unknown to kilometres
    assert np.all(np.isfinite(result.covariance))
    assert np.sqrt(np.linalg.eigvalsh(result.covariance)[-1]) > 1e3
    # the same rays pass when the caller accepts worse conditioning
    assert triangulate(origins, unit(truth - origins), [SIGMA, SIGMA],
                       max_condition=1e8).status == TriangulationStatus.OK


def test_exactly_parallel_rays_do_not_crash():
    origins = np.array([[0.0, 0.0, 0.0], [1000.0, 0.0, 0.0]])
    dirs = np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    result = triangulate(origins, dirs, [SIGMA, SIGMA])
    assert result.status in (TriangulationStatus.ILL_CONDITIONED, TriangulationStatus.BEHIND)
    assert result.condition > 1e5


def test_diverging_rays_meet_behind():
    origins = np.array([[0.0, 0.0, 0.0], [1000.0, 0.0, 0.0]])
    dirs = unit(np.array([[-1.0, 1.0, 0.1], [1.0, 1.0, 0.1]]))  # lines cross at y < 0
    result = triangulate(origins, dirs, [SIGMA, SIGMA])
    assert result.status == TriangulationStatus.BEHIND and not result.ok
    assert result.position[1] < 0
    # two rays from one origin meet at the origin itself: not in front of either
    same = triangulate(np.zeros((2, 3)), [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], [SIGMA, SIGMA])
    assert same.status == TriangulationStatus.BEHIND


def test_one_reversed_ray_is_behind():
    origins, truth = GEOMETRIES["2 stations"]
    dirs = unit(truth - origins)
    dirs[1] = -dirs[1]  # the line still passes through the truth, but pointing away
    result = triangulate(origins, dirs, [SIGMA, SIGMA])
    assert result.status == TriangulationStatus.BEHIND


def test_too_few_iterations_is_not_converged():
    origins, truth = GEOMETRIES["2 stations"]
    dirs = noisy_directions(truth, origins, SIGMA, np.random.default_rng(3), 50)
    short = triangulate(origins, dirs, [SIGMA, SIGMA], max_iterations=1)
    assert np.any(short.status == TriangulationStatus.NOT_CONVERGED)
    full = triangulate(origins, dirs, [SIGMA, SIGMA])
    assert np.all(full.ok)


# ------------------------------------------------------------------------------ robust


ROBUST_ORIGINS = np.array(
    [[0.0, 0.0, 0.0], [1000.0, 0.0, 0.0], [0.0, 1000.0, 0.0], [1000.0, 1000.0, 0.0],
     [500.0, -500.0, 0.0]]
)
ROBUST_TRUTH = np.array([400.0, 2200.0, 300.0])


def _with_outlier(rng, epochs, bad=2, size=50 * SIGMA):
    dirs = noisy_directions(ROBUST_TRUTH, ROBUST_ORIGINS, SIGMA, rng, epochs)
    t1, t2 = perpendicular_pair(dirs[:, bad])
    phi = rng.uniform(0, 2 * np.pi, epochs)[:, None]
    axis = np.cos(phi) * t1 + np.sin(phi) * t2
    dirs[:, bad] = rotate(dirs[:, bad], axis, np.full(epochs, size))
    return dirs


def _nees(result, truth):
    err = result.position - truth
    return np.einsum("...i,...ij,...j->...", err, np.linalg.inv(result.covariance), err)


def test_robust_drops_exactly_the_outlier():
    sig = np.full(5, SIGMA)
    dirs = _with_outlier(np.random.default_rng(11), 1)[0]
    plain = triangulate(ROBUST_ORIGINS, dirs, sig)
    robust = triangulate(ROBUST_ORIGINS, dirs, sig, robust=True)
    assert list(robust.dropped) == [False, False, True, False, False]
    assert list(robust.used) == [True, True, False, True, True]
    assert robust.ok and robust.dof == 5
    assert _nees(robust, ROBUST_TRUTH) < 16.3  # chi²(3) 99.9 %
    assert _nees(plain, ROBUST_TRUTH) > 100.0  # without robust the point is pulled off
    assert not plain.dropped.any()


def test_robust_in_a_batch():
    sig = np.full(5, SIGMA)
    epochs = 300
    dirs = _with_outlier(np.random.default_rng(12), epochs)
    robust = triangulate(ROBUST_ORIGINS, dirs, sig, robust=True)
    plain = triangulate(ROBUST_ORIGINS, dirs, sig)
    assert robust.dropped[:, 2].all()
    assert robust.dropped[:, [0, 1, 3, 4]].mean() < 0.01  # false drops of good rays
    assert abs(_nees(robust, ROBUST_TRUTH).mean() - 3.0) < 0.6
    assert _nees(plain, ROBUST_TRUTH).mean() > 100.0
    # on clean rays the robust mode leaves (almost) everything alone
    clean = noisy_directions(ROBUST_TRUTH, ROBUST_ORIGINS, SIGMA, np.random.default_rng(13),
                             epochs)
    assert triangulate(ROBUST_ORIGINS, clean, sig, robust=True).dropped.mean() < 0.01


def test_robust_keeps_two_rays():
    origins, truth = GEOMETRIES["3 stations"]
    dirs = unit(truth - origins)
    dirs[0] = unit(dirs[0] + [0.05, 0.0, 0.0])
    dirs[1] = unit(dirs[1] + [0.0, 0.0, 0.05])
    result = triangulate(origins, dirs, np.full(3, SIGMA), robust=True)
    assert result.used.sum() == 2 and result.dropped.sum() == 1
    assert result.dof == 1


# --------------------------------------------------------------------------- bad input


def _two_rays():
    origins, truth = GEOMETRIES["2 stations"]
    return origins.copy(), unit(truth - origins), np.full(2, SIGMA)


def test_fewer_than_two_rays():
    o, d, s = _two_rays()
    with pytest.raises(GeometryError, match="at least 2 usable rays, got 1 of 1"):
        triangulate(o[:1], d[:1], s[:1])


@pytest.mark.parametrize(
    "spoil, message",
    [
        (lambda o, d, s: o.__setitem__((1, 0), np.nan), "ray 1: origin has NaN"),
        (lambda o, d, s: d.__setitem__((0, 2), np.nan), "ray 0: direction has NaN"),
        (lambda o, d, s: d.__setitem__(1, 0.0), "ray 1: direction has zero length"),
        (lambda o, d, s: s.__setitem__(0, -1e-3), "ray 0: sigma must be a positive"),
        (lambda o, d, s: s.__setitem__(1, 0.0), "ray 1: sigma must be a positive"),
    ],
)
def test_bad_ray_in_one_epoch_names_the_problem(spoil, message):
    o, d, s = _two_rays()
    spoil(o, d, s)
    with pytest.raises(GeometryError, match=message):
        triangulate(o, d, s)


def test_a_bad_ray_is_masked_when_two_good_ones_remain():
    origins, truth = GEOMETRIES["3 stations"]
    dirs = unit(truth - origins)
    dirs[1] = np.nan
    result = triangulate(origins, dirs, np.full(3, SIGMA))
    assert result.ok and list(result.used) == [True, False, True]
    assert np.linalg.norm(result.position - truth) < 1e-6
    assert np.all(np.isnan(result.residuals[1])) and result.dof == 1


@pytest.mark.parametrize(
    "origins, directions, sigmas, message",
    [
        (np.zeros((3, 3)), np.ones((2, 3)), np.ones(2), "origins"),
        (np.zeros((2, 3)), np.ones((2, 3)), np.ones(3), "sigmas"),
        (np.zeros((2, 2)), np.ones((2, 2)), np.ones(2), "directions"),
        (np.zeros((4, 2, 3)), np.ones((5, 2, 3)), np.ones(2), "origins"),
        (np.zeros((2, 3)), np.ones((5, 2, 3)), np.ones((4, 2)), "sigmas"),
        (np.zeros((2, 3)), np.ones((2, 3)), np.ones(2), None),
    ],
)
def test_mismatched_shapes(origins, directions, sigmas, message):
    if message is None:  # the well-shaped control case solves (parallel rays)
        triangulate(origins + [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], directions, sigmas)
        return
    with pytest.raises(GeometryError, match=message):
        triangulate(origins, directions, sigmas)


def test_bad_options():
    o, d, s = _two_rays()
    for kwargs, name in [({"max_condition": 0}, "max_condition"),
                         ({"outlier_sigma": -1}, "outlier_sigma"),
                         ({"max_iterations": 0}, "max_iterations")]:
        with pytest.raises(GeometryError, match=name):
            triangulate(o, d, s, **kwargs)


def test_in_a_batch_only_the_bad_epochs_are_flagged():
    origins, truth = GEOMETRIES["3 stations"]
    dirs = np.broadcast_to(unit(truth - origins), (6, 3, 3)).copy()
    sig = np.full((6, 3), SIGMA)
    o = np.broadcast_to(origins, (6, 3, 3)).copy()
    dirs[1, :2] = np.nan  # one usable ray left
    dirs[3, 0] = 0.0
    sig[3, 2] = -1.0  # zero-length and negative sigma: one left
    o[4, 1] = np.inf  # one bad ray, two good ones remain
    result = triangulate(o, dirs, sig)
    expected = [TriangulationStatus.OK, TriangulationStatus.TOO_FEW_RAYS,
                TriangulationStatus.OK, TriangulationStatus.TOO_FEW_RAYS,
                TriangulationStatus.OK, TriangulationStatus.OK]
    assert list(result.status) == expected
    assert list(result.ok) == [s == TriangulationStatus.OK for s in expected]
    good = result.ok
    assert np.all(np.linalg.norm(result.position[good] - truth, axis=1) < 1e-6)
    assert np.all(np.isnan(result.position[~good]))
    assert list(result.used[4]) == [True, False, True] and result.dof[4] == 1
    assert list(result.used.sum(axis=1)) == [3, 1, 3, 1, 2, 3]


def test_fisher_information_rejects_bad_input():
    origins, truth = GEOMETRIES["2 stations"]
    with pytest.raises(GeometryError, match="sigmas"):
        fisher_information(truth, origins, [SIGMA, -1.0])
    with pytest.raises(GeometryError, match="sigmas"):
        fisher_information(truth, origins, [SIGMA, np.nan])
    with pytest.raises(GeometryError, match="zero range"):
        fisher_information(origins[0], origins, SIGMA)
    with pytest.raises(GeometryError, match="finite"):
        cramer_rao([np.nan, 0.0, 0.0], origins, SIGMA)
    with pytest.raises(GeometryError, match="sigmas"):
        fisher_information(truth, origins, [SIGMA] * 3)


def test_the_ray_the_others_outvote():
    from ols_app.engine.triangulation import outvoted

    x = np.array([500.0, 300.0, 150.0])
    eyes = np.array([[0.0, 0.0, 0.0], [1000.0, 0.0, 0.0], [0.0, 1000.0, 0.0]])
    d = (x - eyes) / np.linalg.norm(x - eyes, axis=1)[:, None]
    sig = np.full(3, 4e-4)
    assert not any(outvoted(eyes, d, sig, i) for i in range(3))
    bad = d.copy()
    bad[2] = bad[2] + np.array([3e-3, 0.0, 0.0])  # 3 mrad off: 7.5 sigma
    bad[2] /= np.linalg.norm(bad[2])
    assert outvoted(eyes, bad, sig, 2) and not outvoted(eyes, bad, sig, 0) and not outvoted(eyes, bad, sig, 1)
    assert not outvoted(eyes[:2], bad[:2], sig[:2], 1)  # two rays cannot tell which is wrong
    with pytest.raises(GeometryError, match="index"):
        outvoted(eyes, bad, sig, 3)
