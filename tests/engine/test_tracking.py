import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.stats import chi2

from fusion_truth import CVTruth, perturb
from ols_app.engine.errors import GeometryError
from ols_app.engine.geodesy import aer_to_enu, enu_to_aer
from ols_app.engine.tracking import Bearing, BearingTrack, TrackFilter, bearing_residual, nees, nees_bounds
from ols_app.sim.trajectory import Manoeuvre

ORIGIN = np.array([0.0, 0.0, 0.0])


def angle_between(a, b) -> float:
    a = np.asarray(a) / np.linalg.norm(a)
    b = np.asarray(b) / np.linalg.norm(b)
    return math.atan2(np.linalg.norm(np.cross(a, b)), float(a @ b))


def bearing_to(point, t, sigma=None, station="A", origin=ORIGIN, **kw) -> Bearing:
    az, el, _ = enu_to_aer(np.asarray(point) - origin)
    return Bearing(t, station, float(az), float(el), sigma, **kw)


# ------------------------------------------------------------------ Bearing


def test_bearing_direction_is_the_conventions_formula():
    b = Bearing(0.0, "A", math.radians(30.0), math.radians(10.0), 1e-3)
    expected = np.array([math.cos(math.radians(10)) * math.sin(math.radians(30)),
                         math.cos(math.radians(10)) * math.cos(math.radians(30)), math.sin(math.radians(10))])
    np.testing.assert_allclose(b.direction, expected, atol=1e-15)
    np.testing.assert_allclose(b.direction, aer_to_enu(b.az, b.el), atol=1e-15)


@pytest.mark.parametrize("kw, word", [
    (dict(az=math.nan), "az"),
    (dict(el=math.inf), "el"),
    (dict(t=math.nan), "t"),
    (dict(sigma=0.0), "sigma"),
    (dict(sigma=-1e-3), "sigma"),
    (dict(sigma=math.nan), "sigma"),
    (dict(el=2.0), "elevation"),
    (dict(station=""), "station"),
    (dict(az="north"), "az"),
])
def test_bad_bearings_are_refused_by_name(kw, word):
    args = dict(t=0.0, station="A", az=0.1, el=0.2, sigma=1e-3)
    args.update(kw)
    with pytest.raises(GeometryError, match=word):
        Bearing(**args)


def test_bearing_residual_matches_numerical_angles():
    # the residual components are the tangent of the angular offsets: compare them with
    # the angle between the measured ray and the direction to the point
    rng = np.random.default_rng(4)
    for _ in range(20):
        p = rng.uniform(-2000, 2000, 3) + [0, 0, 2500]
        d_true = p / np.linalg.norm(p)
        d_meas = perturb(d_true, 2e-3, rng)
        r, H = bearing_residual(p, ORIGIN, d_meas)
        assert math.hypot(*r) == pytest.approx(math.tan(angle_between(p, d_meas)), rel=1e-9)
        # Jacobian by central differences
        num = np.zeros((2, 3))
        for k in range(3):
            dp = np.zeros(3)
            dp[k] = 1e-3
            num[:, k] = (bearing_residual(p + dp, ORIGIN, d_meas)[0] - bearing_residual(p - dp, ORIGIN, d_meas)[0]) / 2e-3
        np.testing.assert_allclose(H, num, rtol=1e-6, atol=1e-12)


# ------------------------------------------------------------------ BearingTrack


def test_interpolation_between_frames_follows_the_true_line_of_sight():
    traj = Manoeuvre([-300, 400, 250], math.radians(100), 20.0, 1.0, math.radians(90), turn_g=0.3)
    bt = BearingTrack("A", angular_accel=0.05)
    times = np.arange(0, 4, 1 / 25)
    for t in times:
        bt.add(bearing_to(traj.position(t), float(t), 1e-7))
    for t in np.linspace(0.01, 3.95, 97):
        d, s = bt.at(float(t))
        err = angle_between(d, traj.position(t))
        # the stated sigma bounds the interpolation error (noise-free bearings)
        assert err <= 1.0 * s + 1e-9
        assert err < 2e-5


def test_gap_inflates_sigma_enough_to_cover_the_motion():
    traj = Manoeuvre([-300, 400, 250], math.radians(100), 20.0, 0.0, math.radians(90), turn_g=0.3)
    bt = BearingTrack("A", angular_accel=0.05, max_gap=2.0)
    for t in list(np.arange(0, 1, 0.04)) + list(np.arange(2.5, 3.5, 0.04)):
        bt.add(bearing_to(traj.position(t), float(t), 1e-5))
    _, s_dense = bt.at(0.5)
    d, s_gap = bt.at(1.75)
    assert s_gap > 50 * s_dense
    assert angle_between(d, traj.position(1.75)) < s_gap
    assert bt.at(3.5 + 0.2) is None  # beyond max_extrapolation (0.1 s)
    assert bt.at(-0.2) is None
    narrow = BearingTrack("A", max_gap=1.0)
    for b in bt.bearings():
        narrow.add(b)
    assert narrow.at(1.75) is None  # a gap longer than max_gap is not interpolated across


def test_interpolated_sigma_is_honest_for_noisy_bearings():
    # mixing the two variances is conservative by design (neighbouring epochs share
    # bearings): the real error variance is ((1-w)^2 + w^2) of it, 2/3 on average
    rng = np.random.default_rng(7)
    p = np.array([400.0, 900.0, 300.0])
    sigma = 1e-3
    z, z_sparse = [], []
    for trial in range(400):
        bt = BearingTrack("A")
        for k in range(3):
            d = perturb(p, sigma, rng)
            az, el, _ = enu_to_aer(d)
            bt.add(Bearing(k * 0.03, "A", float(az), float(el), sigma))
        t = rng.uniform(0.0, 0.06)
        d, s = bt.at(t)
        z.append((angle_between(d, p) / s) ** 2 / 2)  # per-axis normalised variance
        # epochs two frame intervals apart share no bearing: the blend's exact variance
        d, s = bt.at(t, epoch_interval=0.06)
        z_sparse.append((angle_between(d, p) / s) ** 2 / 2)
    assert 0.55 < float(np.mean(z)) < 0.8
    lo, hi = chi2.ppf([0.005, 0.995], 800) / 800
    assert lo < float(np.mean(z_sparse)) < hi


def test_epochs_faster_than_bearings_do_not_recount_them():
    bt = BearingTrack("A", angular_accel=1e-9)
    for k in range(3):
        bt.add(Bearing(k * 0.1, "A", 0.5, 0.2, 1e-3))
    _, s1 = bt.at(0.15)
    _, s4 = bt.at(0.15, epoch_interval=0.025)  # four epochs per bearing interval
    assert s4**2 == pytest.approx(4 * s1**2, rel=1e-6)
    # extrapolated epochs all reuse the last two bearings
    _, e1 = bt.at(0.25, epoch_interval=0.1)
    _, e0 = bt.at(0.25)
    assert e1 > e0


def test_out_of_order_bearings_are_sorted_in_and_old_ones_forgotten():
    bt = BearingTrack("A", keep=1.0)
    for t in (0.0, 0.2, 0.1, 0.4, 0.3):
        bt.add(Bearing(t, "A", t, 0.1, 1e-3))
    assert [b.t for b in bt.bearings()] == [0.0, 0.1, 0.2, 0.3, 0.4]
    d, _ = bt.at(0.25)
    az, _, _ = enu_to_aer(d)
    assert float(az) == pytest.approx(0.25, abs=1e-4)
    bt.add(Bearing(2.0, "A", 2.0, 0.1, 1e-3))
    assert bt.t_first >= 1.0
    with pytest.raises(GeometryError, match="sigma"):
        bt.add(Bearing(2.1, "A", 0.0, 0.1, None))


# ------------------------------------------------------------------ TrackFilter


def test_prediction_adds_the_integrated_white_acceleration_noise():
    q, T = 2.5, 1.7
    f = TrackFilter(0.0, [0, 0, 0], np.eye(3) * 1e-6, velocity=[1.0, -2.0, 0.5], velocity_sigma=1e-3, q=q)
    P0 = f.covariance
    x_ahead, P_ahead = f.predicted(T)  # a look ahead leaves the filter as it was
    assert f.t == 0.0 and np.array_equal(f.covariance, P0)
    f.predict(T)
    np.testing.assert_allclose(f.position, [T, -2 * T, 0.5 * T])
    np.testing.assert_allclose(x_ahead, f.x)
    np.testing.assert_allclose(P_ahead, f.covariance)
    F = np.eye(6)
    F[:3, 3:] = np.eye(3) * T
    added = f.covariance - F @ P0 @ F.T
    # Q = integral of Phi(s) G q G^T Phi(s)^T ds with Phi(s) G = [s I; I], by quadrature
    pos = quad(lambda s: q * s * s, 0, T)[0]
    cross = quad(lambda s: q * s, 0, T)[0]
    vel = quad(lambda s: q, 0, T)[0]
    np.testing.assert_allclose(added[0, 0], pos, rtol=1e-9)
    np.testing.assert_allclose(added[0, 3], cross, rtol=1e-9)
    np.testing.assert_allclose(added[3, 3], vel, rtol=1e-9)
    assert added[0, 1] == pytest.approx(0.0, abs=1e-15)


def test_position_updates_give_consistent_nees_over_monte_carlo():
    q, R = 1.0, np.diag([0.5, 0.8, 1.2]) ** 2
    L = np.linalg.cholesky(R)
    runs, finals_pos, finals_full = 150, [], []
    for run in range(runs):
        rng = np.random.default_rng(100 + run)
        truth = CVTruth([100, 200, 300], [8, -3, 1], q, 5.0, rng)
        ts = np.arange(0.0, 4.0, 0.1)
        z0 = truth.position(ts[0]) + L @ rng.normal(size=3)
        f = TrackFilter(ts[0], z0, R, velocity=[8, -3, 1], velocity_sigma=3.0, q=q)
        f.x[3:] += rng.normal(size=3) * 3.0  # a velocity prior drawn from its own covariance
        for t in ts[1:]:
            f.predict(t)
            f.update_position(truth.position(t) + L @ rng.normal(size=3), R)
        finals_pos.append(f.nees(truth.position(ts[-1])))
        finals_full.append(f.nees(truth.position(ts[-1]), truth.velocity(ts[-1])))
    lo, hi = nees_bounds(runs, 3)
    assert lo < np.mean(finals_pos) < hi
    lo, hi = nees_bounds(runs, 6)
    assert lo < np.mean(finals_full) < hi


def test_bearing_only_coasting_keeps_the_covariance_honest():
    # triangulated fixes first, then one station's bearings only: the range direction
    # becomes uncertain and the covariance must say so
    q, sigma = 0.5, 0.3e-3
    station = np.array([0.0, 0.0, 0.0])
    runs, final_nees, along, across = 100, [], [], []
    for run in range(runs):
        rng = np.random.default_rng(500 + run)
        truth = CVTruth([600, 900, 300], [6, -4, 0.5], q, 9.0, rng)
        R = np.diag([0.3, 0.3, 0.2]) ** 2
        L = np.linalg.cholesky(R)
        f = TrackFilter(0.0, truth.position(0.0) + L @ rng.normal(size=3), R, velocity=truth.velocity(0.0),
                        velocity_sigma=2.0, q=q)
        f.x[3:] += rng.normal(size=3) * 2.0
        for t in np.arange(0.05, 2.0, 0.05):
            f.predict(t)
            f.update_position(truth.position(t) + L @ rng.normal(size=3), R)
        ts = np.arange(2.0, 8.0, 0.03)
        az, el, _ = enu_to_aer(perturb(truth.position(ts) - station, np.full(len(ts), sigma), rng))
        for t, a, e in zip(ts, az, el):
            f.predict(t)
            f.update_bearing(station, float(a), float(e), sigma)
        p_true = truth.position(f.t)
        final_nees.append(f.nees(p_true))
        los = (p_true - station) / np.linalg.norm(p_true - station)
        lam, V = np.linalg.eigh(f.position_covariance)
        along.append(abs(float(V[:, -1] @ los)))
        across.append(math.sqrt(lam[0]))
    lo, hi = nees_bounds(runs, 3)
    assert lo < np.mean(final_nees) < hi
    # the largest uncertainty lies along the line of sight (range is what one station misses)
    assert np.median(along) > 0.95
    # ... while across it the bearings keep the track to about range x sigma
    assert np.median(across) < 3 * 1100 * sigma


def test_nis_of_an_update_is_chi2():
    rng = np.random.default_rng(11)
    R = np.eye(3) * 0.25
    values = []
    for _ in range(400):
        f = TrackFilter(0.0, [0, 0, 100], np.eye(3), velocity_sigma=1.0, q=0.1)
        x_true = f.x + np.linalg.cholesky(f.P) @ rng.normal(size=6)
        f.predict(1.0)
        x_true[:3] += x_true[3:] + rng.multivariate_normal(np.zeros(3), np.eye(3) * 0.1 / 3)
        z = x_true[:3] + rng.normal(size=3) * 0.5
        before = f.position_nis(z, R)
        values.append(f.update_position(z, R))
        assert values[-1] == pytest.approx(before)
    # mean of 400 chi2(3) values: 99 % interval
    lo, hi = chi2.ppf([0.005, 0.995], 400 * 3) / 400
    assert lo < np.mean(values) < hi


def test_filter_refuses_bad_input():
    f = TrackFilter(10.0, [0, 0, 0], np.eye(3))
    with pytest.raises(GeometryError, match="before"):
        f.predict(9.0)
    with pytest.raises(GeometryError, match="positive definite"):
        f.update_position([1, 2, 3], -np.eye(3))
    with pytest.raises(GeometryError, match="3x3"):
        f.update_position([1, 2, 3], np.eye(2))
    with pytest.raises(GeometryError, match="z"):
        f.update_position([1, math.nan, 3], np.eye(3))
    with pytest.raises(GeometryError, match="behind"):
        TrackFilter(0.0, [0, 100, 0], np.eye(3)).update_direction([0, 0, 0], [0, -1, 0], 1e-3)
    with pytest.raises(GeometryError, match="sigma"):
        f.update_bearing([0, 0, -10], 0.0, 1.0, 0.0)
    with pytest.raises(GeometryError, match="q"):
        TrackFilter(0.0, [0, 0, 0], np.eye(3), q=-1.0)
    with pytest.raises(GeometryError, match="position_covariance"):
        TrackFilter(0.0, [0, 0, 0], [[1, 0], [0, 1]])


def test_nees_helpers():
    P = np.diag([4.0, 1.0, 9.0])
    assert nees([2.0, 1.0, 3.0], P) == pytest.approx(3.0)
    batch = nees(np.ones((5, 3)), np.broadcast_to(P, (5, 3, 3)))
    assert batch.shape == (5,)
    lo, hi = nees_bounds(50, 3, 0.95)
    assert lo == pytest.approx(chi2.ppf(0.025, 150) / 50) and hi == pytest.approx(chi2.ppf(0.975, 150) / 50)
    with pytest.raises(GeometryError):
        nees_bounds(0, 3)
