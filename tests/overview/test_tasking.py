"""Tasking over the real link: stand-in stations (the link's StationServer, as a worker
runs it) on 127.0.0.1 feed the back end observations and answer its commands.

- a target only its finder sees, which the cued stations never find, is taken for a
  false lock and released: the finder is told to scan and to leave that object alone;
- a bearing that disagrees with the track two other stations hold is not fused, and one
  sliding off is outvoted by the others' own intersection before it drags the track.
"""
import dataclasses
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from ols_app.config.deployment import load_deployment
from ols_app.engine import geodesy
from ols_app.link.messages import Observation, Reply, Status
from ols_app.link.transport import StationServer, free_port_block
from ols_app.overview.backend import Overview

ROOT = Path(__file__).resolve().parents[2]
DEPLOYMENT = ROOT / "resources" / "deployments" / "equilateral.toml"
TARGET = np.array([300.0, 200.0, 150.0])  # world ENU, m


class StandIn:
    """A station's link end: publishes status (and, when told, observations of a fixed
    point), records every command and acknowledges it."""

    def __init__(self, sid: str, address: str, eye: np.ndarray):
        self.id, self.eye = sid, eye
        self.server = StationServer(sid, address)
        self.commands: list = []
        self.observe: np.ndarray | None = None
        self.offset = 0.0  # rad added to the azimuth it reports (a wrong lock)
        self.target: str | None = None  # the global id a cued station's observations carry
        self.mode = "scan"  # the mode its status reports
        self.track_id = 1  # its local track's id
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        k = 0
        while not self._stop.is_set():
            now = time.time()
            while (got := self.server.poll_command(0.0)) is not None:
                ident, cmd = got
                self.commands.append(cmd)
                self.server.reply(ident, Reply(station=self.id, t=now, id=cmd.id, ok=True, error=None, result={}))
            if k % 5 == 0:
                self.server.publish(Status(station=self.id, t=now, mode=self.mode, devices={}, gps=None,
                                           clock={"source": "system"}, pan=0.0, tilt=0.0, pan_rate=0.0,
                                           tilt_rate=0.0, az=0.0, el=0.0, fps=10.0, track=None, seq_last=0))
            if self.observe is not None:
                az, el, _ = (float(x) for x in geodesy.enu_to_aer(self.observe - self.eye))
                self.server.publish(Observation(
                    station=self.id, t=now, seq=0, frame_id=k, exposure_s=0.0, az=(az + self.offset) % (2 * math.pi),
                    el=el, sigma_rad=3e-4, u=640.0, v=480.0, box=(636.0, 476.0, 8.0, 8.0), pan=0.0, tilt=0.0,
                    track_id=self.track_id, score=0.9, state="tracking", target=self.target, size_px=8.0))
            k += 1
            time.sleep(0.1)

    def sent(self, action: str) -> list:
        return [c for c in self.commands if c.action == action]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.server.close()


@pytest.fixture
def stand_ins():
    dep = load_deployment(DEPLOYMENT)
    addresses = {st.id: f"tcp://127.0.0.1:{free_port_block()}" for st in dep.stations}
    dep = dataclasses.replace(dep, stations=[dataclasses.replace(st, address=addresses[st.id]) for st in dep.stations])
    stations = {st.id: StandIn(st.id, addresses[st.id], np.asarray(st.geometry.position, float)) for st in dep.stations}
    ov = Overview(dep).start()
    try:
        yield ov, stations
    finally:
        ov.close()
        for s in stations.values():
            s.close()


def _until(pred, timeout: float):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return False


def test_a_lock_no_cued_station_confirms_is_released(stand_ins):
    ov, st = stand_ins
    ov.tasker.confirm_timeout_s = 2.0
    st["T1"].observe = TARGET  # T1 alone "sees" something the others never find
    assert _until(lambda: any(s.sent("cue") for sid, s in st.items() if sid != "T1"), 5.0), "nobody was cued"
    assert _until(lambda: st["T1"].sent("mode"), 6.0), "the lone lock was never released"
    release = st["T1"].sent("mode")[0]
    assert release.args["mode"] == "scan" and release.args["reject"] is True
    assert any(e["kind"] == "unconfirmed" and e["station"] == "T1" for e in ov.snapshot().events)


def test_a_bearing_off_the_track_two_others_hold_is_not_fused(stand_ins):
    ov, st = stand_ins
    st["T1"].observe = TARGET
    assert _until(lambda: ov.snapshot().events and any(e["kind"] == "discovered" for e in ov.snapshot().events), 5.0)
    target = next(e["target"] for e in ov.snapshot().events if e["kind"] == "discovered")
    for sid in ("O", "T2"):  # cued, they found it and carry its id
        st[sid].target, st[sid].observe = target, TARGET
    assert _until(lambda: any({"O", "T1", "T2"} <= set(t.stations) for t in ov.snapshot().tracks), 8.0), \
        "no three-station track"
    st["T2"].offset = 0.02  # T2 slides onto something 20 mrad off
    time.sleep(2.0)
    snap = ov.snapshot()
    track = max(snap.tracks, key=lambda t: len(t.stations))
    assert "T2" not in track.stations
    assert np.linalg.norm(track.position_enu - TARGET) < 1.0  # the others keep it where it is
    assert any("not fused" in e.text and e.source == "T2" for e in snap.log)
    assert _until(lambda: any(c.args.get("reject") for c in st["T2"].sent("mode")), 5.0)  # and T2 is sent to scan


def test_a_bearing_sliding_off_is_outvoted_before_it_drags_the_track(stand_ins):
    # a tracker sliding onto cloud texture drifts a few mrad a second: the fused track
    # follows it while the bearing still passes the gate round the track; the other two
    # stations' own intersection does not, and outvotes it within a fraction of a second
    ov, st = stand_ins
    st["T1"].observe = TARGET
    assert _until(lambda: ov.snapshot().events and any(e["kind"] == "discovered" for e in ov.snapshot().events), 5.0)
    target = next(e["target"] for e in ov.snapshot().events if e["kind"] == "discovered")
    for sid in ("O", "T2"):
        st[sid].target, st[sid].observe = target, TARGET
    assert _until(lambda: any({"O", "T1", "T2"} <= set(t.stations) for t in ov.snapshot().tracks), 8.0), \
        "no three-station track"
    time.sleep(1.0)
    worst, dropped_at = 0.0, None
    t0 = time.monotonic()
    while time.monotonic() - t0 < 3.0:
        st["T2"].offset = 2e-3 * (time.monotonic() - t0)  # 2 mrad/s
        snap = ov.snapshot()
        track = max(snap.tracks, key=lambda t: len(t.stations))
        worst = max(worst, float(np.linalg.norm(track.position_enu - TARGET)))
        if dropped_at is None and any("not fused" in e.text and e.source == "T2" for e in snap.log):
            dropped_at = st["T2"].offset
        time.sleep(0.05)
    # checked against the track alone it was not fused only at 4.1 mrad, the track
    # dragged 1.5-1.6 m; outvoted by the others, at 2.0-2.2 mrad, 0.65-0.8 m
    assert dropped_at is not None and dropped_at < 3e-3, dropped_at
    assert worst < 1.1, worst


def test_a_track_above_the_ceiling_is_taken_for_cloud_and_released(stand_ins):
    ov, st = stand_ins
    cloud = np.array([-800.0, 900.0, 1500.0])  # a cloud lump three stations locked onto
    st["T1"].observe = cloud
    assert _until(lambda: any(e["kind"] == "discovered" for e in ov.snapshot().events), 5.0)
    target = next(e["target"] for e in ov.snapshot().events if e["kind"] == "discovered")
    for sid in ("O", "T2"):
        st[sid].target, st[sid].observe = target, cloud
    assert _until(lambda: any(e["kind"] == "above_ceiling" for e in ov.snapshot().events), 8.0)
    for sid in ("O", "T1", "T2"):
        assert _until(lambda: any(c.args.get("reject") for c in st[sid].sent("mode")), 3.0), sid


def test_a_station_that_lost_the_target_is_cued_back_by_the_recent_fix(stand_ins):
    ov, st = stand_ins
    ov.tasker.cooldown_s = 1.0
    st["T1"].observe = TARGET
    assert _until(lambda: any(e["kind"] == "discovered" for e in ov.snapshot().events), 5.0)
    target = next(e["target"] for e in ov.snapshot().events if e["kind"] == "discovered")
    st["O"].target, st["O"].observe = target, TARGET
    assert _until(lambda: any({"O", "T1"} <= set(t.stations) for t in ov.snapshot().tracks), 8.0), "no fix"
    first_ray_cues = len(st["O"].sent("cue"))
    st["O"].observe = None  # O loses it: only T1's bearing updates the track now
    assert _until(lambda: len(st["O"].sent("cue")) > first_ray_cues, 6.0), "O was not cued again"
    again = st["O"].sent("cue")[-1]
    # by the track's position (fixed a moment ago), not along T1's ray, which O would search
    assert again.args.get("position") is not None and again.args.get("ray") is None
    assert np.linalg.norm(np.asarray(again.args["position"]) - TARGET) < 5.0


def test_a_lone_lock_nobody_confirms_yields_its_station_to_a_track_two_others_fix(stand_ins):
    """T2 holds a lock of its own that nobody is free to check; O and T1 fix a track. After
    the yield time T2 is cued to that track, so that three stations hold it (the
    back end can then catch a wrong lock there)."""
    ov, st = stand_ins
    ov.tasker.yield_s = 2.5
    st["T3"].mode = st["T2"].mode = "track"  # busy: T3 with nothing, T2 with its own lock (below)
    st["T1"].observe = TARGET
    assert _until(lambda: any(e["kind"] == "discovered" for e in ov.snapshot().events), 5.0)
    target = next(e["target"] for e in ov.snapshot().events if e["kind"] == "discovered")
    st["O"].target, st["O"].observe = target, TARGET  # cued, O found T1's target
    assert _until(lambda: any({"O", "T1"} <= set(t.stations) for t in ov.snapshot().tracks), 8.0), "no fix"
    st["T2"].observe = TARGET + np.array([400.0, -300.0, 100.0])

    def cued_to_track():
        return [c for c in st["T2"].sent("cue") if c.args.get("target") == target]
    time.sleep(1.0)
    assert not cued_to_track()  # not at once: its lock had its time to be confirmed first
    assert _until(cued_to_track, 6.0), "the lone lock never gave its station up"
    assert not st["T3"].sent("cue")  # a station busy with nothing of its own alone is left alone


def test_a_target_its_finder_lost_and_finds_again_nearby_keeps_its_id(stand_ins):
    """T1 finds the target, loses it (its tracker, in front of a cloud) and its scan finds
    it again a few seconds later, 20 m on, as a new local track: that is the same target,
    so the stations cued to it search on with the new bearing. Something T1 finds far
    from there is a new target."""
    ov, st = stand_ins
    st["T1"].observe = TARGET
    assert _until(lambda: any(e["kind"] == "discovered" for e in ov.snapshot().events), 5.0)
    target = next(e["target"] for e in ov.snapshot().events if e["kind"] == "discovered")
    assert _until(lambda: any(s.sent("cue") for sid, s in st.items() if sid != "T1"), 5.0), "nobody was cued"
    st["T1"].observe = None  # lost
    time.sleep(2.5)
    st["T1"].track_id, st["T1"].observe = 2, TARGET + np.array([20.0, -5.0, 2.0])  # found again
    assert _until(lambda: ov.tasker.latest(target).get("T1") is not None
                  and ov.tasker.latest(target)["T1"].track_id == 2, 5.0), "not taken for the lost target"
    assert [e["target"] for e in ov.snapshot().events if e["kind"] == "discovered"] == [target]
    st["T1"].observe = None
    time.sleep(2.0)
    st["T1"].track_id, st["T1"].observe = 3, np.array([-600.0, 900.0, 300.0])  # elsewhere: something new
    assert _until(lambda: len([e for e in ov.snapshot().events if e["kind"] == "discovered"]) == 2, 5.0), \
        "something far from the lost target was taken for it"


def test_a_selection_of_what_another_station_holds_alone_becomes_one_target(stand_ins):
    # T1's own scan holds the drone (its first target); the operator then selects it on O
    # (a second id). Their rays meet: one target, whose bearings are triangulated.
    ov, st = stand_ins
    st["T1"].observe = TARGET
    assert _until(lambda: any(e["kind"] == "discovered" for e in ov.snapshot().events), 5.0)
    first = next(e["target"] for e in ov.snapshot().events if e["kind"] == "discovered")
    chosen = ov.tasker.new_target_id()
    ov.tasker.adopt("O", 7, chosen, None, manual=True)
    st["O"].track_id, st["O"].target, st["O"].observe = 7, chosen, TARGET
    assert _until(lambda: any(e["kind"] == "merged" for e in ov.snapshot().events), 6.0), "never merged"
    merged = next(e for e in ov.snapshot().events if e["kind"] == "merged")
    assert merged["target"] == chosen and merged["merged"] == first  # the operator's id stays
    assert ov.tasker.resolve(first) == chosen and ov.tasker.resolve(chosen) == chosen
    assert _until(lambda: any(t.label == chosen and {"O", "T1"} <= set(t.stations) for t in ov.snapshot().tracks),
                  5.0), [(t.label, t.stations) for t in ov.snapshot().tracks]
    track = next(t for t in ov.snapshot().tracks if t.label == chosen and {"O", "T1"} <= set(t.stations))
    assert np.linalg.norm(track.position_enu - TARGET) < 1.0


def test_two_stations_on_different_objects_are_not_merged(stand_ins):
    ov, st = stand_ins
    st["T1"].observe = TARGET
    st["O"].observe = TARGET + np.array([0.0, 0.0, 60.0])  # 60 m above: O's ray passes T1's far off
    st["O"].track_id = 3
    assert _until(lambda: sum(e["kind"] == "discovered" for e in ov.snapshot().events) >= 2, 5.0)
    time.sleep(3.0)
    assert not any(e["kind"] == "merged" for e in ov.snapshot().events)
