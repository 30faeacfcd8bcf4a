"""The whole system headless on the default scenario: one worker process per station on
the simulated world, real ZeroMQ links, the overview back end fusing. The drone's track
must lie within the precision the engine predicts for the geometry, with honest
covariance. Slow (about two minutes of simulated = wall time); one run serves all checks."""
import os
import time
from pathlib import Path

import numpy as np
import pytest

from ols_app.commands.simrun import build_report, write_report
from ols_app.commands.simstack import SimStack
from ols_app.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
# Opt-in for now (OLS_E2E=1): the run is real time on the machine's two cores, and whether a
# station's scan catches the drone, and whether a cue along a bearing locks on the drone
# rather than cloud texture near that bearing, still depends on the load. See the README's
# "Known limitations".
pytestmark = pytest.mark.skipif(os.environ.get("OLS_E2E") != "1",
                                reason="end-to-end run on the simulated deployment: set OLS_E2E=1")
SCENARIO = ROOT / "resources" / "scenarios" / "default.toml"
MAX_WAIT_S = 150.0  # for a track two stations see
# T3 stands 1.5-1.9 km from the drone's loop, where the drone is at the limit of what its
# 7 mm lens can see; the run uses the three stations that cover it, which also keeps the
# test within the 2 cores a CI machine has
STATIONS = ["O", "T1", "T2"]
TRACK_S = 25.0  # then this long of fused track


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    logs = tmp_path_factory.mktemp("e2e_logs")
    sc = load_scenario(SCENARIO)
    stack = SimStack(sc, scale=1.0, fps=8.0, log_dir=logs, stations=STATIONS)
    with stack:
        t0 = stack.clock()
        fixed_at = None
        while stack.clock() - t0 < MAX_WAIT_S + TRACK_S:
            snap = stack.overview.snapshot()
            if fixed_at is None and any(len(t.stations) >= 2 and t.status == "confirmed" for t in snap.tracks):
                fixed_at = stack.clock()
            if fixed_at is not None and stack.clock() - fixed_at >= TRACK_S:
                break
            if fixed_at is None and stack.clock() - t0 > MAX_WAIT_S:
                break
            time.sleep(0.5)
        report = build_report(stack, sc, t0, stack.clock())
        report["fixed_after_s"] = None if fixed_at is None else fixed_at - t0
    write_report(report, stack, logs)  # report.md, plots and CSVs beside the workers' logs
    return report, logs


def test_the_drone_is_found_and_handed_off(run):
    report, logs = run
    assert report["fixed_after_s"] is not None, f"no two-station track within {MAX_WAIT_S} s; logs in {logs}"
    assert len(report["handoffs"]) >= 1  # the finder cued the others
    seeing = [sid for sid, s in report["stations"].items() if s["observations"] > 0]
    assert len(seeing) >= 2
    assert all(s["link"] == "up" for s in report["stations"].values())


def test_track_within_predicted_precision_with_honest_covariance(run):
    report, logs = run
    d = report["targets"]["drone1"]
    assert d["matched_track"] is not None, f"logs in {logs}"
    predicted = d["predicted_sigma_median_m"]
    # the engine's Cramer-Rao figure for the stations that saw it, with the deployment's
    # angular budget (tracker pixels, PTU steps, heading, level): a few tenths of a metre
    assert predicted is not None and 0.1 < predicted < 3.0
    # the track is as good as one epoch's fix predicts (a filter can only do better on the
    # random part; the stations' systematic errors remain)
    assert d["rmse_m"] <= 2.0 * predicted, d
    # and its reported covariance is honest: NEES (3 dof) not above its chi-square mean by
    # more than the correlation of errors over a track allows, most epochs inside 95 %
    assert d["nees_mean"] <= 2.0 * 3.0, d
    assert d["nees_within_95"] >= 0.8, d
    assert d["reported_sigma_median_m"] < 3.0 * predicted
