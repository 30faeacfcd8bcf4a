import math

import numpy as np
import pytest

from fusion_truth import equilateral, perturb
from ols_app.engine.association import (
    Ray,
    assign_to_tracks,
    associate,
    form_new_targets,
    gate_threshold,
    ray_track_distances,
)
from ols_app.engine.errors import GeometryError
from ols_app.engine.triangulation import cramer_rao

SIGMA = 0.5e-3


def rays_of(stations, targets, rng, sigma=SIGMA, labels=None):
    """One noisy ray per station and target; returns (rays shuffled, truth index per ray)."""
    rays, owner = [], []
    for sid, o in stations.items():
        for k, p in enumerate(targets):
            d = perturb(np.asarray(p) - o, sigma, rng)
            rays.append(Ray(sid, (sid, k), o, d, sigma, None if labels is None else labels[k]))
            owner.append(k)
    order = rng.permutation(len(rays))
    return [rays[i] for i in order], [owner[i] for i in order]


def test_distances_match_a_numerical_innovation_covariance():
    # independent formulation: angles of the unit line of sight projected on the ray's
    # tangent plane, Jacobian by finite differences
    rng = np.random.default_rng(2)
    o = np.array([100.0, -50.0, 3.0])
    X = np.array([[800.0, 900.0, 300.0], [-400.0, 1200.0, 500.0]])
    P = np.array([np.diag([4.0, 9.0, 1.0]), np.array([[5.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]])])
    dirs = np.array([perturb(X[0] - o, 3e-3, rng), perturb(X[1] - o, 3e-3, rng), perturb(X[0] - o, 1e-2, rng)])
    sig = np.array([1e-3, 2e-3, 5e-4])
    d2, pen = ray_track_distances(X, P, np.broadcast_to(o, (3, 3)), dirs, sig)

    def angles(x, d):
        e1 = np.cross(d, [0, 0, 1.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(e1, d)
        u = (x - o) / np.linalg.norm(x - o)
        return np.array([u @ e1, u @ e2]) / (u @ d)

    for t in range(2):
        for r in range(3):
            a = angles(X[t], dirs[r])
            J = np.zeros((2, 3))
            for k in range(3):
                h = np.zeros(3)
                h[k] = 1e-2
                J[:, k] = (angles(X[t] + h, dirs[r]) - angles(X[t] - h, dirs[r])) / 2e-2
            S = J @ P[t] @ J.T + np.eye(2) * sig[r] ** 2
            assert d2[t, r] == pytest.approx(float(a @ np.linalg.solve(S, a)), rel=1e-5)
            assert pen[t, r] == pytest.approx(math.log(np.linalg.det(S) / sig[r] ** 4), rel=1e-5)
    # the gate shortcut only skips pairs that really lie outside it
    gate = gate_threshold(2, 0.999)
    d2_gated, _ = ray_track_distances(X, P, np.broadcast_to(o, (3, 3)), dirs, sig, gate)
    inside = d2 <= gate
    np.testing.assert_allclose(d2_gated[inside], d2[inside])
    assert np.all(d2_gated[~inside] > gate)


def test_behind_the_station_is_never_within_the_gate():
    d2, _ = ray_track_distances(np.array([[0.0, -500.0, 100.0]]), np.eye(3)[None] * 1e6, np.zeros((1, 3)),
                                np.array([[0.0, 1.0, 0.0]]), np.array([1e-3]))
    assert np.isinf(d2[0, 0])


def test_rays_go_to_their_own_tracks_station_by_station():
    rng = np.random.default_rng(5)
    stations = equilateral(1000.0, 3)
    targets = np.array([[0.0, 0.0, 300.0], [60.0, 20.0, 320.0], [-500.0, 400.0, 200.0]])
    rays, owner = rays_of(stations, targets, rng)
    # one stray ray pointing at nothing
    rays.append(Ray("A", ("A", "stray"), stations["A"], np.array([0.0, 0.0, 1.0]), SIGMA))
    owner.append(-1)
    P = np.broadcast_to(np.eye(3) * 4.0, (3, 3, 3))
    pred = targets + rng.normal(size=targets.shape) * 2.0
    got, dist = assign_to_tracks(rays, pred, P, gate=gate_threshold(2, 0.999))
    for t, ids in got.items():
        assert sorted(rays[i].station for i in ids) == ["A", "B", "C"]
        assert all(owner[i] == t for i in ids)
    assert len(got) == 3 and all(d <= gate_threshold(2, 0.999) for d in dist.values())
    # a blocked (track, station) pair takes nothing from that station
    got, _ = assign_to_tracks(rays, pred, P, gate=gate_threshold(2, 0.999), blocked={(0, "B")})
    assert "B" not in [rays[i].station for i in got[0]]


def test_last_epochs_pairing_wins_an_ambiguous_choice():
    # two tracks on top of each other as one station sees them: either pairing fits,
    # the previous one must be kept
    o = np.zeros(3)
    X = np.array([[0.0, 1000.0, 300.0], [0.0, 1000.0, 300.4]])
    P = np.broadcast_to(np.eye(3) * 1.0, (2, 3, 3))
    u0 = X[0] / np.linalg.norm(X[0])
    u1 = X[1] / np.linalg.norm(X[1])
    rays = [Ray("A", "k0", o, u1, 1e-3), Ray("A", "k1", o, u0, 1e-3)]
    got, _ = assign_to_tracks(rays, X, P, gate=gate_threshold(2, 0.999), previous={"k0": 0, "k1": 1})
    assert got == {0: [0], 1: [1]}
    got, _ = assign_to_tracks(rays, X, P, gate=gate_threshold(2, 0.999), previous={"k0": 1, "k1": 0})
    assert got == {1: [0], 0: [1]}


def test_new_targets_are_found_without_labels_and_every_ray_used_once():
    rng = np.random.default_rng(9)
    stations = equilateral(1000.0, 4)
    targets = np.array([[0.0, 0.0, 300.0], [200.0, -300.0, 250.0], [-700.0, 500.0, 400.0],
                        [30.0, 40.0, 310.0], [900.0, 900.0, 150.0]])
    rays, owner = rays_of(stations, targets, rng)
    cands = form_new_targets(rays)
    assert len(cands) == len(targets)
    seen = set()
    origins = np.array(list(stations.values()))
    for c in cands:
        ks = {owner[i] for i in c.rays}
        assert len(ks) == 1 and len(c.rays) == 4
        k = ks.pop()
        assert k not in seen  # each target found once
        seen.add(k)
        err = c.position - targets[k]
        # within the Cramer-Rao covariance (chi2 3 dof, 99.9 %)
        crb = cramer_rao(targets[k], origins, np.full(4, SIGMA))
        assert float(err @ np.linalg.solve(crb, err)) < 16.3
    assert seen == set(range(len(targets)))
    assert sum(len(c.rays) for c in cands) == len({i for c in cands for i in c.rays})


def test_a_wild_ray_is_left_out_of_a_new_target():
    rng = np.random.default_rng(3)
    stations = equilateral(1000.0, 4)
    target = np.array([100.0, 200.0, 300.0])
    rays, _ = rays_of(stations, [target], rng)
    bad = next(i for i, r in enumerate(rays) if r.station == "C")
    rays[bad] = Ray("C", ("C", 0), stations["C"], perturb(target - stations["C"], 20 * SIGMA, rng), SIGMA)
    cands = form_new_targets(rays)
    assert len(cands) == 1
    assert len(cands[0].rays) == 3 and bad not in cands[0].rays


def test_two_stations_two_targets_at_different_heights():
    rng = np.random.default_rng(12)
    stations = equilateral(1000.0, 2)
    targets = np.array([[100.0, 300.0, 200.0], [-200.0, 100.0, 450.0]])
    rays, owner = rays_of(stations, targets, rng)
    cands = form_new_targets(rays)
    assert sorted(sorted(owner[i] for i in c.rays) for c in cands) == [[0, 0], [1, 1]]


def test_labelled_rays_follow_their_label():
    rng = np.random.default_rng(1)
    stations = equilateral(1000.0, 3)
    targets = np.array([[0.0, 0.0, 300.0], [400.0, 100.0, 300.0]])
    rays, owner = rays_of(stations, targets, rng, labels=["red", "blue"])
    # the track labelled 'red' is predicted far off: the label still wins
    X = np.array([[50.0, 20.0, 320.0]])
    P = np.eye(3)[None] * 1.0
    res = associate(rays, X, P, ["red"])
    assert sorted(rays[i].station for i in res.tracks[0]) == ["A", "B", "C"]
    assert all(owner[i] == 0 for i in res.tracks[0])
    # the unknown label starts a new target carrying it
    assert res.new_labels == ["blue"]
    assert all(owner[i] == 1 for i in res.new[0].rays) and len(res.new[0].rays) == 3
    assert res.unassigned == []


def test_associate_mixes_tracks_and_new_targets():
    rng = np.random.default_rng(21)
    stations = equilateral(1000.0, 3)
    targets = np.array([[0.0, 0.0, 300.0], [500.0, -200.0, 250.0]])
    rays, owner = rays_of(stations, targets, rng)
    X = targets[:1] + 0.5
    P = np.eye(3)[None] * 2.0
    res = associate(rays, X, P)
    assert all(owner[i] == 0 for i in res.tracks[0]) and len(res.tracks[0]) == 3
    assert len(res.new) == 1 and all(owner[i] == 1 for i in res.new[0].rays)


def test_gate_probability_is_checked():
    with pytest.raises(GeometryError, match="probability"):
        gate_threshold(2, 1.0)
