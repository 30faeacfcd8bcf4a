"""The station worker on the simulated world: its devices are the twins at wire level
(PTU over TCP, GPS, inclinometer over a pty), its link the real ZeroMQ server; a
StationClient commands it as the overview does."""
import math
import time
from pathlib import Path

import pytest
from worker_on_world import worker_on_world

from ols_app.engine import geodesy
from ols_app.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "resources" / "scenarios" / "default.toml"


@pytest.fixture(scope="module")
def station():
    sc = load_scenario(SCENARIO)
    with worker_on_world(sc, "O", t0=20.0) as (world, sim, worker, client, thread):
        yield sc, world, sim, worker, client, thread


def _status(client, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = client.recv(0.2)
        if type(m).__name__ == "Status":
            return m
    return None


def test_goto_points_the_optical_axis_at_the_direction(station):
    sc, world, sim, worker, client, _ = station
    az, el = math.radians(75.0), math.radians(12.0)
    reply = client.command("goto", az=az, el=el, timeout=3.0)
    assert reply.ok, reply.error
    end = time.monotonic() + 20
    arrived = None
    while arrived is None and time.monotonic() < end:
        st = _status(client)
        if st is not None and abs(st.az - az) < 2e-3 and abs(st.el - el) < 2e-3:
            arrived = st
    assert arrived is not None and arrived.mode == "manual"
    time.sleep(0.5)  # a frame exposed after the arrival
    # the worker's own readout agrees with the truth of the rendered frame (within the
    # scenario's small stationing errors): the camera's axis really points there
    axis = sim.last_frame.pose[:3, 0]  # the body x axis is the optical axis (docs/conventions.md)
    t_az, t_el, _ = (float(x) for x in geodesy.enu_to_aer(axis))
    assert abs(((t_az - az + math.pi) % (2 * math.pi)) - math.pi) < 3e-3 and abs(t_el - el) < 3e-3


def test_a_select_box_outside_the_frame_is_refused_and_the_worker_runs_on(station):
    sc, world, sim, worker, client, thread = station
    mode = worker.mode
    reply = client.command("select", box=[5000.0, 10.0, 32.0, 32.0], frame_id=0, timeout=3.0)
    assert not reply.ok and "outside" in reply.error
    time.sleep(0.5)
    assert thread.is_alive() and worker.mode == mode and worker.tracker is None
    assert _status(client) is not None  # still publishing


def test_a_rejected_track_is_not_taken_again(station):
    sc, world, sim, worker, client, _ = station
    h, w = worker._shape
    reply = client.command("select", box=[w / 2 - 8, h / 2 - 8, 16.0, 16.0], frame_id=0, timeout=3.0)
    assert reply.ok, reply.error
    u, v = worker._track.u, worker._track.v
    reply = client.command("mode", mode="idle", reject=True, timeout=3.0)  # idle: the PTU stays put
    assert reply.ok and worker.mode == "idle" and worker.tracker is None
    from ols_app.engine.vision.detection import Detection
    here = Detection(u=u, v=v, size_px=3.0, area_px=9, score=20.0, sigma_px=0.3, box=(u - 2, v - 2, 4, 4),
                     contrast=-20.0)
    there = Detection(u=u + 0.3 * w, v=v, size_px=3.0, area_px=9, score=20.0, sigma_px=0.3,
                      box=(u + 0.3 * w - 2, v - 2, 4, 4), contrast=-20.0)
    assert worker._is_rejected(here) and not worker._is_rejected(there)


def test_a_cue_for_the_target_it_already_tracks_does_not_end_the_track(station):
    # the overview refreshes a cue once a second from the station's last status; a refresh
    # that crosses the station's lock on the link must leave the lock alone
    sc, world, sim, worker, client, _ = station
    h, w = worker._shape
    reply = client.command("select", box=[w / 2 - 8, h / 2 - 8, 16.0, 16.0], frame_id=0, target="A7", timeout=3.0)
    assert reply.ok, reply.error
    track_id = worker._track_id
    az, el = math.radians(75.0), math.radians(12.0)
    eye = worker.geom.position
    point = (eye + 800.0 * geodesy.aer_to_enu(az, el, 1.0)).tolist()
    reply = client.command("cue", target="A7", position=point, velocity=[0.0, 0.0, 0.0], timeout=3.0)
    assert reply.ok and reply.result.get("tracking") is True
    assert worker.mode == "track" and worker._track_id == track_id and worker.tracker is not None
    reply = client.command("cue", target="A8", position=point, velocity=[0.0, 0.0, 0.0], timeout=3.0)
    assert reply.ok and worker.mode == "cue"  # another target's cue still takes the station
    client.command("mode", mode="idle", timeout=3.0)
