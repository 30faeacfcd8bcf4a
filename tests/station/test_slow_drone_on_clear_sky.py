"""A station staring at clear sky finds a distant drone that crosses it slowly: the clear
sky scenario's 3 m drone, 1 km from T1, moving mostly along T1's line of sight, so that it
creeps across the frame at about 0.65 px per frame at 8 frames/s (5 px/s: what a drone at
10 m/s a kilometre out does in a wide field of view). The detector is the worker's own at
that frame rate, fed the rendered frames of the still unit, as during a cue's stare.

This is where every cued search of the kill/restart run used to come back empty for 40 s:
the sky round the drone was judged cluttered from the young deviation the drone itself
raised, so the warm-up's median kept it in the background; and on clear sky it had to
move at the full rate asked of a target over clouds.
"""
import math
import time
from pathlib import Path

import numpy as np

from ols_app.devices.ptu import open_ptu
from ols_app.engine.kinematics import aim, camera_pose
from ols_app.engine.vision.clouddrift import horizon_line
from ols_app.engine.vision.detection import SkyDetector
from ols_app.engine.vision.skymask import horizon_mask
from ols_app.sim.clock import SimClock
from ols_app.sim.scenario import load_scenario
from ols_app.sim.world import SimWorld
from ols_app.station.worker import WorkerOptions, detector_config_for

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = load_scenario(ROOT / "resources" / "scenarios" / "clear_sky.toml")
FPS = 8.0


def test_a_slow_drone_on_clear_sky_is_found_within_a_stare():
    clock = SimClock(SCENARIO.start_utc + 7.0, paused=True)
    drone = SCENARIO.targets[0]
    options = WorkerOptions()
    with SimWorld(SCENARIO, clock=clock, scale=0.5, frame_rate=FPS) as world:
        st = world.station("T1")
        geom, cam = st.config.geometry, st.renderer.camera
        ptu = open_ptu(st.device_uris()["ptu"], clock=clock)
        try:
            pos, _ = drone.state(clock.now() - SCENARIO.start_utc)
            a = aim(geom, cam, point=pos, near=ptu.angles()[:2])
            # a stare whose aim misses the drone by some 40 px, as a cue's stare does
            ptu.move_to(a.pan - 40 * cam.angle_per_pixel, a.tilt + 20 * cam.angle_per_pixel)
            for _ in range(300):  # the slew, in simulated time
                clock.step(0.05)
                time.sleep(0.002)
            detector = SkyDetector(detector_config_for(FPS))
            dwell = max(options.cue_dwell_s, (detector.config.min_age_frames + options.stare_detect_frames) / FPS)
            found, rates, truths = [], [], []
            for k in range(int(dwell * FPS)):
                t = clock.now()
                image = st.render(t)
                fr = st.last_frame
                pose = camera_pose(geom, fr.pan, fr.tilt)
                mask = horizon_mask(cam, pose, image.shape, options.min_elevation)
                truth = np.asarray(st.renderer.project(fr.pose, drone.state(t - SCENARIO.start_utc)[0]))
                truths.append(truth)
                dets = detector.update(image, mask=mask, horizon=horizon_line(cam, pose))
                near = [d for d in dets if math.hypot(d.u - truth[0], d.v - truth[1]) < 2.0]
                far = [d for d in dets if math.hypot(d.u - truth[0], d.v - truth[1]) >= 4.0]
                assert not far, f"frame {k}: false detections on clear sky {far}"
                found.append(bool(near))
                assert all(d.clear_sky for d in near)  # never seen over structure: no clouds here
                clock.step(1.0 / FPS)
        finally:
            ptu.close()
    speed = float(np.median(np.linalg.norm(np.diff(np.array(truths), axis=0), axis=1)))
    assert 0.4 < speed < 0.75, f"the drone moves {speed:.2f} px/frame: not the slow case this test is about"
    first = found.index(True) if any(found) else None
    assert first is not None, "the drone was never detected during the stare"
    assert first <= 12, f"first detected at frame {first}: too late for a stare"
    assert sum(found[first:]) >= 0.9 * (len(found) - first)
