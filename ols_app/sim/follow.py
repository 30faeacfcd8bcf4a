"""A station of the simulated world following a scenario's target as its servo does:
the frames, the pan-tilt unit's motion between them and the target's true pixel.

The unit is aimed at the target with a lead that wavers (a servo is never exactly on),
through its emulated wire protocol, in simulated time; the homographies are those a
station computes (the believed geometry at the angles reported for each exposure). This
is what a station's tracker sees once it has locked on: the tests and the point-tracking
bench run the tracker on it against the truth.
"""
from __future__ import annotations

import math
import time

import numpy as np

from ols_app.errors import ConfigError
from ols_app.devices.ptu import open_ptu
from ols_app.engine.kinematics import aim, camera_pose
from ols_app.engine.vision.egomotion import rotation_homography
from ols_app.sim.clock import SimClock
from ols_app.sim.scenario import Scenario
from ols_app.sim.world import SimWorld

__all__ = ["follow_target"]


def follow_target(scenario: Scenario, station: str, t0: float, frames: int, fps: float = 8.0,
                  target: int = 0, lead_s: float = 0.3, waver_s: float = 0.3
                  ) -> list[tuple[np.ndarray, np.ndarray | None, tuple[float, float]]]:
    """``frames`` frames of ``station`` from ``t0`` s into the scenario at ``fps``, the unit
    aimed ``lead_s`` +- ``waver_s`` s ahead of ``scenario.targets[target]``. Each item:
    the image, the homography from the previous frame to it (None for the first) and the
    target's true pixel (u, v)."""
    scenario.deployment.station(station)  # raises ConfigError naming an unknown station
    if not 0 <= target < len(scenario.targets):
        raise ConfigError(f"no target {target} in {scenario.name!r} (it has {len(scenario.targets)})")
    clock = SimClock(scenario.start_utc + t0, paused=True)
    tgt = scenario.targets[target]
    out = []
    with SimWorld(scenario, clock=clock, scale=1.0, frame_rate=fps) as world:
        st = world.station(station)
        geom, cam = st.config.geometry, st.renderer.camera
        ptu = open_ptu(st.device_uris()["ptu"], clock=clock)
        try:
            pos, _ = tgt.state(clock.now() - scenario.start_utc)
            a = aim(geom, cam, point=pos, near=ptu.angles()[:2])
            ptu.move_to(a.pan, a.tilt)
            for _ in range(200):  # the slew, in simulated time
                clock.step(0.05)
                time.sleep(0.002)
            prev = None
            for k in range(frames):
                t = clock.now()
                pos, _ = tgt.state(t - scenario.start_utc + lead_s + waver_s * math.sin(k / 7))
                a = aim(geom, cam, point=pos, near=ptu.angles()[:2])
                ptu.move_to(a.pan, a.tilt)
                time.sleep(0.002)
                image = st.render(t)
                fr = st.last_frame
                pose = camera_pose(geom, fr.pan, fr.tilt)  # the worker's angles at exposure
                h = None if prev is None else rotation_homography(cam, prev, pose)
                prev = pose
                truth = st.renderer.project(fr.pose, tgt.state(t - scenario.start_utc)[0])
                out.append((image, h, (float(truth[0]), float(truth[1]))))
                clock.step(1.0 / fps)
        finally:
            ptu.close()
    return out
