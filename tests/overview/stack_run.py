"""One headless run on the simulated deployment, shared by the end-to-end tests: the
operator selects the drone on O (goto + a box on it), the back end hands it to the other
stations, the fused track is measured for a while; then a worker of the track is killed,
the back end must mark it lost and keep the track with the others, the worker is
restarted, and the recording must hold every observation of both its sessions.

:func:`select_track_kill_restart` returns what the checks below and each test module's
own precision checks need.
"""
import time
from pathlib import Path

import numpy as np

from ols_app.commands.simrun import build_report, operator_select, write_report
from ols_app.commands.simstack import SimStack
from ols_app.overview.recording import read_recording


def _wait(pred, timeout: float, step: float = 0.1):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = pred()
        if got:
            return got
        time.sleep(step)
    return None


def select_track_kill_restart(sc, logs: Path, rec: Path, stations: list[str], *, scale: float, fps: float,
                              start_offset_s: float, handoff_wait_s: float, track_s: float,
                              kill_by_s: float | None = None) -> dict:
    """``kill_by_s``: scenario time by which the kill comes, three stations on the track
    or not (the two left must still see the drone for the check after it)."""
    stack = SimStack(sc, scale=scale, fps=fps, log_dir=logs, stations=stations, record_dir=rec,
                     start_offset_s=start_offset_s)
    out: dict = {"logs": logs, "rec": rec, "sc": sc, "stations": stations}
    with stack:
        ov = stack.overview
        t0 = stack.clock()
        out["target"] = operator_select(stack, "O", sc.targets[0])  # goto + a box on the drone
        t_sel = stack.clock()

        def fused():  # the selected target's track (a station's own scan may hold another)
            now = ov.tasker.resolve(out["target"])  # under the id it goes by now (merged)
            return [t for t in ov.snapshot().tracks if len(t.stations) >= 2 and t.status == "confirmed"
                    and now in (t.label, t.id)]
        got = _wait(fused, handoff_wait_s, 0.5)
        out["target"] = ov.tasker.resolve(out["target"])
        out["fixed_after_s"] = None if not got else stack.clock() - t_sel
        if got:
            time.sleep(track_s)
        out["report"] = build_report(stack, sc, t0, stack.clock())
        write_report(out["report"], stack, logs)  # report.md, plots and CSVs beside the workers' logs
        if not got:
            return out

        # reliability: a worker killed mid-run, one of a track's three stations if it gets
        # three (then two keep triangulating), else the cued one
        wait = 40.0 if kill_by_s is None else min(40.0, max(0.0, sc.start_utc + kill_by_s - stack.clock()))
        three = _wait(lambda: [t for t in fused() if len(t.stations) >= 3], wait, 0.5)
        track = (three or fused() or got)[0]
        killed = next(s for s in sorted(track.stations, reverse=True) if s != "O")
        out["killed"], out["three"] = killed, bool(three)
        before = {t.id: t.t for t in ov.snapshot().tracks}
        t_kill = time.monotonic()
        stack.kill_worker(killed)
        lost = _wait(lambda: ov.snapshot().stations[killed].link == "lost", 5.0, 0.05)
        out["lost_after_s"] = time.monotonic() - t_kill if lost else None
        time.sleep(1.0)
        samples = []  # one fusion step may lack a station (frames are not simultaneous): sample a while
        for _ in range(25):
            samples += [(t.id, t.t, t.stations, t.position_enu.copy(), t.sigma_m) for t in ov.snapshot().tracks]
            time.sleep(0.2)
        out["after_kill"] = samples
        out["before_kill"] = before
        stack.start_worker(killed)
        out["rejoined"] = _wait(lambda: ov.snapshot().stations[killed].link == "up", 30.0, 0.2) is not None
        time.sleep(3.0)
        out["missing"] = {sid: v.missing for sid, v in ov.snapshot().stations.items()}
        out["counted"] = {sid: v.observations for sid, v in ov.snapshot().stations.items()}
    return out


def check_killed_worker_lost_and_others_keep_tracking(run: dict) -> None:
    assert run.get("lost_after_s") is not None, "the killed station was never marked lost"
    assert run["lost_after_s"] <= 2.0
    sc, killed = run["sc"], run["killed"]
    kept = [s for s in run["after_kill"] if s[0] in run["before_kill"] and s[1] > run["before_kill"][s[0]]]
    assert kept, "no track kept being updated after the kill"
    tid = kept[0][0]
    kept = [s for s in kept if s[0] == tid]
    assert kept[-1][1] - kept[0][1] > 3.0  # updated all along
    stations = set().union(*(s[2] for s in kept))
    assert killed not in stations and stations
    if run["three"]:  # two stations still triangulate: the track stays on the drone
        assert len(stations) >= 2, stations
        for _, t, _, pos, sigma in kept:
            truth, _ = sc.targets[0].state(t - sc.start_utc)
            err = float(np.linalg.norm(pos - truth))
            assert err < 4.0 * max(sigma, 0.3), f"t {t - sc.start_utc:.1f} s: {err:.2f} m off, sigma {sigma:.2f} m"


def check_restarted_worker_rejoins_and_nothing_is_missing(run: dict) -> None:
    assert run.get("rejoined"), "the restarted worker did not rejoin"
    assert all(not m for m in run["missing"].values()), run["missing"]
    files = sorted(Path(run["rec"]).glob("*.mcap"))
    assert files
    seqs: dict[tuple[str, str], list[int]] = {}
    sessions: dict[str, set[str]] = {}
    for f in files:
        for topic, _t, msg in read_recording(f):
            if topic.endswith("/observations"):
                seqs.setdefault((msg["station"], msg["session"]), []).append(int(msg["seq"]))
            elif topic.endswith("/status"):
                sessions.setdefault(msg["station"], set()).add(msg["session"])
    assert len(sessions[run["killed"]]) == 2, sessions  # before the kill and after the restart
    for key, s in seqs.items():
        assert sorted(s) == list(range(1, max(s) + 1)), f"{key}: gaps in the recorded observations"
    for sid in run["stations"]:  # and everything the back end handled was recorded
        assert sum(len(v) for k, v in seqs.items() if k[0] == sid) == run["counted"][sid]
