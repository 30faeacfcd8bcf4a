"""A loaded station still looks at a whole stare's frames.

On one machine the demo's four stations and the console share two cores: a station's
detector then keeps up with a third of the camera's frames, while the slews between
stares (no detection) run at the full rate. A stare timed by the frame rate, measured
over both, ended with a third of its frames looked at, too few to warm the background
up and confirm a drone that was in view. Here the worker's own detector is slowed to
0.3 s a frame on the simulated world, and every scan stare must still hold the
detector's warm-up plus ``stare_detect_frames`` frames after the unit settled.
"""
import time
from pathlib import Path

from worker_on_world import worker_on_world

from ols_app.sim.scenario import load_scenario
from ols_app.station.worker import WorkerOptions

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "resources" / "scenarios" / "default.toml"


def test_every_scan_stare_of_a_loaded_station_looks_at_its_frames():
    sc = load_scenario(SCENARIO)
    options = WorkerOptions(auto_track_score=1e9)  # scan only: no lock ends a stare early
    stares: list[int] = []  # per stare: the frames the detector looked at

    def load(worker):
        update, go = worker.detector.update, worker._go

        def slow_update(image, **kw):
            time.sleep(0.3)
            if stares:  # (the first frame comes before the first stare's slew)
                stares[-1] += 1
            return update(image, **kw)

        def new_stare(pan, tilt):
            stares.append(0)
            go(pan, tilt)
        worker.detector.update = slow_update
        worker._go = new_stare

    # early on no drone is in T3's first stares: nothing to lock onto, the scan goes on
    with worker_on_world(sc, "T3", options=options, prepare=load) as (world, sim, worker, client, _):
        end = time.monotonic() + 40.0
        while time.monotonic() < end and len(stares) < 4:  # three stares done
            client.recv(0.2)
        assert worker.mode == "scan"
        dropped = worker.devices.camera.dropped
    done = stares[:-1]
    assert len(done) >= 3, f"only {len(done)} stares in 40 s"
    need = worker.detector.config.min_age_frames + options.stare_detect_frames
    assert min(done) >= need, f"frames looked at per stare {done}: each needs {need}"
    assert dropped > 0  # the load was real: the camera dropped frames
