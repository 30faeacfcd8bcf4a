import math

import numpy as np
import pytest
from scipy.stats import chi2

from fusion_truth import bearings_of, equilateral, frame_times, perturb
from ols_app.engine.errors import GeometryError
from ols_app.engine.geodesy import enu_to_aer
from ols_app.engine.refusion import refuse, roughness_sigma
from ols_app.engine.tracking import Bearing, nees
from ols_app.engine.triangulation import cramer_rao
from ols_app.sim.trajectory import Manoeuvre, StraightPass

SIGMAS = {"A": 0.2e-3, "B": 0.5e-3, "C": 1.0e-3}
RATES = {"A": 33.3, "B": 25.0, "C": 30.0}


def unsynchronised_times(duration, rng, rates=RATES):
    return {s: frame_times(duration, r, phase=rng.uniform()) for s, r in rates.items()}


def test_per_station_noise_is_estimated_from_the_residuals():
    rng = np.random.default_rng(5)
    stations = equilateral(1000.0, 3)
    traj = Manoeuvre([-500, -200, 300], math.radians(60), 15.0, 4.0, math.radians(60), turn_g=0.1)
    bs = bearings_of(stations, {"X": traj}, unsynchronised_times(10.0, rng), SIGMAS, rng, labels=True,
                     track_ids=False, give_sigma=False)
    res = refuse(bs, stations, q=0.5)
    assert res.converged and res.clock_offsets is None
    for sid, true in SIGMAS.items():
        assert res.sigma_estimated[sid]
        assert res.sigmas[sid] == pytest.approx(true, rel=0.2)
        assert abs(res.sigmas[sid] - true) < 4 * res.sigma_standard_error[sid]
    tr = res.tracks["X"]
    assert tr.stations == ("A", "B", "C") and tr.n_rejected == 0
    # positions against the truth, within their covariance
    err = tr.position - traj.position(tr.t)
    values = nees(err, tr.covariance[:, :3, :3])
    assert np.mean(values < chi2.ppf(0.999, 3)) > 0.97
    # smoothing all bearings beats one triangulation (Cramer-Rao at the mid point)
    mid = len(tr.t) // 2
    crb = cramer_rao(traj.position(tr.t[mid]), np.array(list(stations.values())), np.array(list(SIGMAS.values())))
    assert math.sqrt(np.mean(np.sum(err**2, axis=1))) < math.sqrt(np.trace(crb))
    np.testing.assert_allclose(tr.velocity[mid], traj.velocity(tr.t[mid]), atol=0.5)
    # the report carries the same numbers
    assert res.report["stations"]["B"]["sigma_rad"] == res.sigmas["B"]
    assert res.report["targets"]["X"]["bearings"] == len(bs)


def test_planted_clock_offsets_are_recovered():
    rng = np.random.default_rng(9)
    stations = equilateral(500.0, 3)
    # a fast pass close to the stations: a millisecond moves the bearing visibly
    traj = StraightPass([0.0, -60.0, 200.0], math.radians(90), 40.0)
    sig = {"A": 0.2e-3, "B": 0.2e-3, "C": 0.3e-3}
    offsets = {"A": 0.0, "B": 0.012, "C": -0.007}
    times = {s: frame_times(8.0, r, phase=rng.uniform(), start=-4.0) for s, r in RATES.items()}
    bs = bearings_of(stations, {"X": traj}, times, sig, rng, labels=True, track_ids=False, give_sigma=False,
                     clock_offsets=offsets)
    res = refuse(bs, stations, estimate_clock_offsets=True, q=0.2)
    assert res.reference_station == "A" and res.clock_offsets["A"] == 0.0
    for sid in ("B", "C"):
        got, sd = res.clock_offsets[sid], res.clock_offset_sigmas[sid]
        assert abs(got - offsets[sid]) < 0.002
        assert abs(got - offsets[sid]) < 4 * sd
    for sid in stations:
        assert res.sigmas[sid] == pytest.approx(sig[sid], rel=0.2)
    # ignoring the offsets makes the stations look noisier than they are
    blind = refuse(bs, stations, q=0.2)
    total = sum(v**2 for v in sig.values())
    assert sum(v**2 for v in blind.sigmas.values()) > 1.2 * total
    assert sum(v**2 for v in res.sigmas.values()) == pytest.approx(total, rel=0.15)
    # the times of the track are on the reference clock: compare with the truth there
    tr = res.tracks["X"]
    err = tr.position - traj.position(tr.t)
    assert np.mean(nees(err, tr.covariance[:, :3, :3]) < chi2.ppf(0.999, 3)) > 0.95


@pytest.mark.parametrize("sigma", [0.3e-3, 3e-3])
def test_unlabelled_targets_are_associated_by_the_online_fuser(sigma):
    # no labels, no local track ids, no sigmas: the first guess of the noise comes from
    # the bearings' roughness, and the association must hold at 3 mrad as at 0.3
    rng = np.random.default_rng(3)
    stations = equilateral(1000.0, 3)
    trajs = {"P": StraightPass([-300, 0, 250], math.radians(90), 12.0),
             "Q": StraightPass([200, 400, 350], math.radians(200), 10.0)}
    bs = bearings_of(stations, trajs, unsynchronised_times(6.0, rng), sigma, rng, labels=False,
                     track_ids=False, give_sigma=False)
    res = refuse(bs, stations, q=0.5)
    assert len(res.tracks) == 2 and not res.skipped
    matched = set()
    for tr in res.tracks.values():
        d = {k: np.sqrt(np.mean(np.sum((tr.position - t.position(tr.t)) ** 2, axis=1))) for k, t in trajs.items()}
        best = min(d, key=d.get)
        assert d[best] < sigma * 3000 and best not in matched
        matched.add(best)
        assert tr.n_bearings > 0.9 * len(bs) / 2
    for sid in stations:
        assert res.sigmas[sid] == pytest.approx(sigma, rel=0.2)


def test_given_sigmas_are_used_and_outliers_rejected():
    rng = np.random.default_rng(12)
    stations = equilateral(1000.0, 3)
    traj = StraightPass([-200, 100, 300], 1.0, 12.0)
    bs = bearings_of(stations, {"X": traj}, unsynchronised_times(5.0, rng), 0.4e-3, rng, labels=True,
                     track_ids=False)
    # five wild bearings (40 sigma off)
    wild = rng.choice(len(bs), 5, replace=False)
    for i in wild:
        b = bs[i]
        d = perturb(b.direction, 40 * 0.4e-3, rng)
        az, el, _ = enu_to_aer(d)
        bs[i] = Bearing(b.t, b.station, float(az), float(el), b.sigma, b.target)
    res = refuse(bs, stations, q=0.5)
    assert not any(res.sigma_estimated.values())
    assert all(v == pytest.approx(0.4e-3) for v in res.sigmas.values())
    assert res.tracks["X"].n_rejected >= 5
    err = res.tracks["X"].position - traj.position(res.tracks["X"].t)
    assert np.sqrt(np.mean(np.sum(err**2, axis=1))) < 0.5
    # a float sigma stands in for bearings without one
    plain = [Bearing(b.t, b.station, b.az, b.el, None, b.target) for b in bs]
    res = refuse(plain, stations, sigma=0.4e-3, q=0.5)
    assert not any(res.sigma_estimated.values())


def test_roughness_gives_a_first_guess_of_the_noise():
    rng = np.random.default_rng(2)
    traj = StraightPass([-200, 800, 300], 1.2, 15.0)
    t = frame_times(6.0, 30.0)
    d = perturb(traj.position(t), np.full(len(t), 0.7e-3), rng)
    assert roughness_sigma(t, d) == pytest.approx(0.7e-3, rel=0.15)
    assert roughness_sigma(t[:5], d[:5]) is None
    # a second object in the same frames does not confuse it
    other = StraightPass([400, 300, 200], 3.0, 10.0)
    d2 = perturb(other.position(t), np.full(len(t), 0.7e-3), rng)
    both_t = np.concatenate([t, t])
    both_d = np.concatenate([d, d2])
    assert roughness_sigma(both_t, both_d) == pytest.approx(0.7e-3, rel=0.15)


def test_a_target_seen_by_one_station_is_skipped_with_the_reason():
    rng = np.random.default_rng(4)
    stations = equilateral(1000.0, 3)
    both = StraightPass([0, 0, 300], 1.0, 10.0)
    lone = StraightPass([500, 500, 300], 2.0, 10.0)
    times = unsynchronised_times(3.0, rng)
    bs = bearings_of(stations, {"X": both}, times, 0.3e-3, rng, labels=True, track_ids=False)
    bs += bearings_of({"A": stations["A"]}, {"L": lone}, {"A": times["A"]}, 0.3e-3, rng, labels=True,
                      track_ids=False)
    res = refuse(bs, stations)
    assert set(res.tracks) == {"X"}
    assert "one station" in res.skipped["L"] and "A" in res.skipped["L"]


def test_bad_input_is_refused_by_name():
    stations = equilateral(1000.0, 3)
    one = [Bearing(0.1 * k, "A", 0.1, 0.2, 1e-3) for k in range(20)]
    with pytest.raises(GeometryError, match="at least 2 stations, got 1 \\(A\\)"):
        refuse(one, stations)
    with pytest.raises(GeometryError, match="unknown station 'Z'"):
        refuse(one + [Bearing(0.0, "Z", 0.1, 0.2, 1e-3)], stations)
    with pytest.raises(GeometryError, match="no bearings"):
        refuse([], stations)
    two = one + [Bearing(0.1 * k, "B", 0.5, 0.2, 1e-3) for k in range(20)]
    with pytest.raises(GeometryError, match="sigma"):
        refuse(two, stations, sigma=-1.0)
    with pytest.raises(GeometryError, match=r"sigma\['Q'\]"):
        refuse(two, stations, sigma={"Q": 1e-3})
    with pytest.raises(GeometryError, match="reference"):
        refuse(two, stations, estimate_clock_offsets=True, reference="Q")
    with pytest.raises(GeometryError, match="q"):
        refuse(two, stations, q=0.0)
