import math

import numpy as np
import pytest
from scipy.stats import chi2

from fusion_truth import CVTruth, bearings_of, equilateral, frame_times
from ols_app.engine.errors import GeometryError
from ols_app.engine.fusion import Fuser, FusionConfig
from ols_app.engine.tracking import Bearing, nees, nees_bounds
from ols_app.engine.triangulation import cramer_rao
from ols_app.sim.trajectory import Manoeuvre, StraightPass


def run_fuser(fuser, bearings, epochs, lag=0.05, on_step=None):
    """Feed bearings up to each epoch + lag (as they would have arrived), step, record."""
    i = 0
    history = []
    for t in epochs:
        while i < len(bearings) and bearings[i].t <= t + lag:
            fuser.add(bearings[i])
            i += 1
        est = fuser.step(float(t))
        history.append((float(t), est))
        if on_step:
            on_step(float(t), est)
    return history


def test_unsynchronised_stations_give_a_consistent_track():
    # truth drawn from the filter's own model; stations at 33, 25 and 30 Hz with random phases
    q, sigma, runs = 1.0, 0.3e-3, 24
    stations = equilateral(1000.0, 3)
    final, errors = [], []
    for run in range(runs):
        rng = np.random.default_rng(40 + run)
        truth = CVTruth([-200, 300, 300], [12, -4, 0.5], q, 4.0, rng)
        times = {s: frame_times(3.2, r, phase=rng.uniform()) for s, r in zip(stations, (33.0, 25.0, 30.0))}
        bs = bearings_of(stations, {"X": truth}, times, sigma, rng)
        fuser = Fuser(stations, FusionConfig(q=q))
        hist = run_fuser(fuser, bs, np.arange(0.1, 3.0, 1 / 20))
        t, est = hist[-1]
        assert len(est) == 1 and est[0].status == "confirmed" and est[0].stations == ("A", "B", "C")
        e = est[0]
        final.append(nees(e.position - truth.position(t), e.position_covariance))
        errors.append(np.linalg.norm(e.position - truth.position(t)))
    lo, hi = nees_bounds(runs, 3)
    assert lo < np.mean(final) < hi
    # and the filter beats a single triangulation at that point (Cramer-Rao, 3 rays)
    crb = cramer_rao(truth.position(t), np.array(list(stations.values())), np.full(3, sigma))
    assert math.sqrt(np.mean(np.square(errors))) < math.sqrt(np.trace(crb))


def test_turning_target_stays_within_its_covariance():
    rng = np.random.default_rng(8)
    stations = equilateral(1000.0, 4)
    traj = Manoeuvre([-600, -300, 250], math.radians(45), 18.0, 2.0, math.radians(180), turn_g=0.3,
                     altitude_change=20.0)
    times = {s: frame_times(9.0, r, phase=rng.uniform()) for s, r in zip(stations, (33.0, 25.0, 30.0, 20.0))}
    bs = bearings_of(stations, {"X": traj}, times, 0.3e-3, rng)
    fuser = Fuser(stations, FusionConfig(q=3.0))
    hist = run_fuser(fuser, bs, np.arange(0.1, 8.9, 1 / 33))
    values = []
    for t, est in hist[10:]:
        assert len(est) == 1
        values.append(nees(est[0].position - traj.position(t), est[0].position_covariance))
    values = np.array(values)
    assert np.mean(values < chi2.ppf(0.999, 3)) > 0.97
    assert np.mean(values) < 4.5
    assert est[0].status == "confirmed" and est[0].id == "T1"
    np.testing.assert_allclose(est[0].velocity, traj.velocity(t), atol=1.5)


def test_one_station_left_coasts_on_bearings_with_an_honest_covariance():
    q, sigma, runs = 1.0, 0.3e-3, 30
    stations = equilateral(1000.0, 3)
    final, grew = [], []
    for run in range(runs):
        rng = np.random.default_rng(300 + run)
        truth = CVTruth([-100, 200, 300], [10, 5, 0], q, 6.0, rng)
        times = {s: frame_times(5.2 if s == "A" else 2.0, 33.0, phase=rng.uniform()) for s in stations}
        bs = bearings_of(stations, {"X": truth}, times, sigma, rng)
        fuser = Fuser(stations, FusionConfig(q=q))
        hist = run_fuser(fuser, bs, np.arange(0.1, 5.0, 1 / 20))
        fixed = [est[0] for t, est in hist if 1.5 < t < 1.9][-1]
        t, est = hist[-1]
        e = est[0]
        assert e.status == "coasting" and e.stations == ("A",)
        assert e.last_fix_t < 2.2 and e.n_updates > 90
        final.append(nees(e.position - truth.position(t), e.position_covariance))
        grew.append(np.trace(e.position_covariance) / np.trace(fixed.position_covariance))
    lo, hi = nees_bounds(runs, 3)
    assert lo < np.mean(final) < hi
    assert min(grew) > 10  # one station leaves the range open: the covariance says so


def crossing_targets(separation: float):
    """Three targets crossing near one point at t = 6 s, `separation` m apart in height."""
    c = np.array([100.0, 50.0, 300.0])
    out = {}
    for k, (hd, dz) in enumerate(((90, 0.0), (210, separation), (330, -separation))):
        h = math.radians(hd)
        start = c + np.array([0, 0, dz]) - 6.0 * 15.0 * np.array([math.sin(h), math.cos(h), 0])
        out[f"G{k}"] = StraightPass(start, h, 15.0)
    return out


@pytest.mark.parametrize("track_ids", [True, False])
def test_crossing_targets_keep_their_tracks(track_ids):
    rng = np.random.default_rng(17)
    stations = equilateral(1000.0, 3)
    trajs = crossing_targets(4.0)
    times = {s: frame_times(12.0, r, phase=rng.uniform()) for s, r in zip(stations, (33.0, 30.0, 25.0))}
    bs = bearings_of(stations, trajs, times, 0.5e-3, rng, track_ids=track_ids)
    fuser = Fuser(stations, FusionConfig(q=1.0))
    rows = []

    def record(t, est):
        for e in est:
            if e.status != "tentative":
                d = {g: np.linalg.norm(e.position - tr.position(t)) for g, tr in trajs.items()}
                g = min(d, key=d.get)
                rows.append((e.id, g, d[g]))

    run_fuser(fuser, bs, np.arange(0.1, 11.9, 1 / 33), on_step=record)
    ids = {r[0] for r in rows}
    assert len(ids) == 3
    swapped = 0
    for tid in ids:
        gs = [r[1] for r in rows if r[0] == tid]
        major = max(set(gs), key=gs.count)
        swapped += sum(g != major for g in gs)
    assert swapped / len(rows) < 0.02
    assert max(r[2] for r in rows) < 3.0


def test_global_labels_name_the_tracks():
    rng = np.random.default_rng(2)
    stations = equilateral(1000.0, 3)
    trajs = {"red": StraightPass([0, 0, 300], 0.5, 10.0), "blue": StraightPass([300, -200, 200], 2.0, 12.0)}
    times = {s: frame_times(2.0, 30.0, phase=rng.uniform()) for s in stations}
    bs = bearings_of(stations, trajs, times, 0.3e-3, rng, labels=True, track_ids=False)
    fuser = Fuser(stations)
    hist = run_fuser(fuser, bs, np.arange(0.1, 1.9, 1 / 30))
    est = {e.id: e for e in hist[-1][1]}
    assert set(est) == {"red", "blue"}
    for name, e in est.items():
        assert e.label == name and e.status == "confirmed"
        assert np.linalg.norm(e.position - trajs[name].position(hist[-1][0])) < 2.0
    # the bearing tracks are reported as associated, none left over
    assert set(fuser.associations.values()) == {"red", "blue"} and fuser.unassociated == []


def test_many_targets_at_once_without_duplicates():
    rng = np.random.default_rng(6)
    stations = equilateral(1500.0, 4)
    trajs = {}
    for k in range(10):
        start = [rng.uniform(-1200, 1200), rng.uniform(-1200, 1200), rng.uniform(100, 500)]
        trajs[f"G{k}"] = StraightPass(start, rng.uniform(0, 2 * math.pi), rng.uniform(5, 20))
    times = {s: frame_times(1.5, 33.0, phase=rng.uniform()) for s in stations}
    bs = bearings_of(stations, trajs, times, 0.3e-3, rng)
    fuser = Fuser(stations)
    t, est = run_fuser(fuser, bs, np.arange(0.1, 1.4, 1 / 33))[-1]
    assert len(est) == 10 and all(e.status == "confirmed" for e in est)
    matched = set()
    for e in est:
        d = {g: np.linalg.norm(e.position - tr.position(t)) for g, tr in trajs.items()}
        g = min(d, key=d.get)
        assert d[g] < 2.0 and g not in matched
        matched.add(g)
        assert len(e.residuals_rad) == 4 and max(e.residuals_rad.values()) < 5 * 0.3e-3


def test_track_life_cycle_start_confirm_coast_drop():
    rng = np.random.default_rng(4)
    stations = equilateral(1000.0, 3)
    traj = StraightPass([0, 0, 300], 1.0, 10.0)
    times = {s: frame_times(1.0, 30.0, phase=0.5) for s in stations}
    bs = bearings_of(stations, {"X": traj}, times, 0.3e-3, rng)
    fuser = Fuser(stations, FusionConfig(confirm_fixes=3, coast_timeout=1.0, bearing_stale=0.5))
    statuses = [est[0].status for _, est in run_fuser(fuser, bs, np.arange(0.1, 0.5, 1 / 30))[:4]]
    assert statuses == ["tentative", "tentative", "confirmed", "confirmed"]
    hist = run_fuser(fuser, [], np.arange(1.2, 3.0, 0.1))
    assert hist[0][1][0].status == "coasting"
    assert hist[-1][1] == []  # no update for longer than coast_timeout: dropped
    # a lone tentative track whose target vanishes goes after tentative_timeout
    fuser = Fuser(stations, FusionConfig(tentative_timeout=0.3, bearing_stale=0.1))
    run_fuser(fuser, bs[:6], [0.05])
    assert [e.status for e in fuser.tracks] == ["tentative"]
    assert run_fuser(fuser, [], [0.5])[-1][1] == []


def test_latest_common_time_and_sources():
    stations = equilateral(1000.0, 2)
    fuser = Fuser(stations)
    assert fuser.latest_common_time() is None
    key_a = fuser.add(Bearing(1.00, "A", 0.1, 0.2, 1e-3, track_id=7))
    fuser.add(Bearing(1.02, "B", 0.3, 0.2, 1e-3))
    assert key_a == ("A", 7)
    assert fuser.latest_common_time() == pytest.approx(1.00)


def test_bad_input_is_refused_by_name():
    stations = equilateral(1000.0, 3)
    with pytest.raises(GeometryError, match="at least 2 stations"):
        Fuser({"A": stations["A"]})
    with pytest.raises(GeometryError, match="station 'B'"):
        Fuser({"A": stations["A"], "B": [0.0, math.nan, 0.0]})
    fuser = Fuser(stations)
    with pytest.raises(GeometryError, match="unknown station 'Z'"):
        fuser.add(Bearing(0.0, "Z", 0.1, 0.1, 1e-3))
    with pytest.raises(GeometryError, match="az"):
        fuser.add(Bearing(0.0, "A", math.nan, 0.1, 1e-3))
    with pytest.raises(GeometryError, match="Bearing"):
        fuser.add((0.0, "A", 0.1, 0.1))
    fuser.step(5.0)
    with pytest.raises(GeometryError, match="before the previous step"):
        fuser.step(4.0)
    with pytest.raises(GeometryError, match="finite"):
        fuser.step(math.nan)
    with pytest.raises(GeometryError, match="FusionConfig.q"):
        FusionConfig(q=-1.0)
    with pytest.raises(GeometryError, match="min_new_rays"):
        FusionConfig(min_new_rays=1)
    with pytest.raises(GeometryError, match="gate_probability"):
        FusionConfig(gate_probability=1.5)


def test_one_station_alone_starts_nothing_but_is_reported_for_cueing():
    rng = np.random.default_rng(1)
    stations = equilateral(1000.0, 3)
    traj = StraightPass([0, 0, 300], 1.0, 10.0)
    bs = bearings_of({"A": stations["A"]}, {"X": traj}, {"A": frame_times(1.0, 30.0)}, 0.3e-3, rng)
    fuser = Fuser(stations)
    hist = run_fuser(fuser, bs, np.arange(0.1, 0.9, 0.1))
    assert hist[-1][1] == []
    assert fuser.unassociated == [("A", "X")]
