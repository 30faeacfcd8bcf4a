"""A worker killed mid-track and restarted, on the real stack (one worker process per
station on the simulated world, real ZeroMQ links, the back end recording to MCAP): the
back end marks it lost within 2 s and keeps the track with the other two stations, on
the drone; restarted, the worker rejoins, no range of observations is reported missing,
and the recording holds every observation of both its sessions with no gap.

A large drone circling on a clear sky (resources/scenarios/clear_sky.toml) at half
resolution and 8 frames/s: every station sees it plainly, so this checks the link and
the back end, not the vision (the default scenario's run is test_end_to_end.py).
About 60 s.
"""
from pathlib import Path

import pytest
from stack_run import (
    check_killed_worker_lost_and_others_keep_tracking,
    check_restarted_worker_rejoins_and_nothing_is_missing,
    select_track_kill_restart,
)

from ols_app.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "resources" / "scenarios" / "clear_sky.toml"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return select_track_kill_restart(load_scenario(SCENARIO), tmp_path_factory.mktemp("kill_logs"),
                                     tmp_path_factory.mktemp("kill_rec"), ["O", "T1", "T2"], scale=0.5, fps=8.0,
                                     start_offset_s=0.0, handoff_wait_s=60.0, track_s=5.0)


def test_the_selected_drone_gets_a_track_of_three_stations(run):
    assert run["fixed_after_s"] is not None, f"no two-station track; logs in {run['logs']}"
    assert run["three"], f"never three stations on the track; logs in {run['logs']}"
    d = run["report"]["targets"][run["sc"].targets[0].id]
    assert d["rmse_triangulated_m"] < 3.0 * d["predicted_sigma_triangulated_median_m"], d


def test_a_killed_worker_is_lost_within_2_s_and_the_others_keep_tracking(run):
    check_killed_worker_lost_and_others_keep_tracking(run)


def test_the_restarted_worker_rejoins_and_the_recording_misses_nothing(run):
    check_restarted_worker_rejoins_and_nothing_is_missing(run)
