"""The cloud layer's image motion, fitted to rendered frames, against the truth: where a
point of the drifting layer lands in the next frame, from the scene's geometry."""
from __future__ import annotations

import numpy as np
import pytest

from ols_app.engine.kinematics import pixel_to_world_ray, world_to_pixel
from ols_app.engine.vision.clouddrift import CloudDrift, horizon_line
from ols_app.engine.vision.egomotion import warp_points
from ols_app.engine.vision.errors import VisionError
from ols_app.sim.sequences import SkyScene

W, H = 640, 480
PIXELS = np.array([[80.0, 60.0], [320.0, 240.0], [560.0, 100.0], [300.0, 420.0], [600.0, 400.0]])


def _true_motion(scene: SkyScene, k: int, pixels: np.ndarray) -> np.ndarray:
    """The layer's motion onto ``pixels`` of frame k (px/frame), and where it came from:
    the layer points seen there, one wind step back, seen from the previous view and
    carried into this one by the unit's rotation."""
    clouds = scene.environment.clouds
    origin, dirs = pixel_to_world_ray(scene.geometry, scene.camera, scene.pans[k], scene.tilts[k], pixels)
    reach = (clouds.altitude - origin[:, 2]) / dirs[:, 2]
    on_layer = origin + reach[:, None] * dirs
    step = np.array([clouds.drift[0], clouds.drift[1], 0.0]) / scene.fps
    before = world_to_pixel(scene.geometry, scene.camera, scene.pans[k - 1], scene.tilts[k - 1], on_layer - step)
    h = scene.homographies[k]
    before_here = before if h is None else warp_points(h, before)
    return pixels - before_here, before_here


@pytest.mark.parametrize("pan, masked", [(0.0, False), (1.5, False), (1.5, True)])
def test_the_fitted_drift_moves_the_layer_where_it_goes(pan, masked):
    """Also with a sky mask, as a station gives one (its lowest rows off the sky here)."""
    scene = SkyScene([], n_frames=40, width=W, height=H, cloud_cover=0.5, cloud_drift=(8.0, 3.0),
                     pan_rate_px=pan, seed=5)
    mask = None
    if masked:
        mask = np.ones((H, W), bool)
        mask[H - 40:] = False
    drift = CloudDrift()
    errors, speeds = [], []
    for k in range(40):
        d = drift.update(scene.render(k), scene.homographies[k], horizon_line(scene.camera, scene.poses[k]), mask)
        if k < 12:
            continue
        assert d is not None
        truth, before = _true_motion(scene, k, PIXELS)
        fitted = warp_points(d, before) - before
        errors.append(np.linalg.norm(fitted - truth, axis=1))
        speeds.append(np.linalg.norm(truth, axis=1))
    errors, speeds = np.array(errors), np.array(speeds)
    # the layer moves 0.1-0.3 px a frame here, faster overhead than low down
    assert speeds.min() > 0.02 and speeds.max() / speeds.min() > 1.5
    assert float(np.median(errors / speeds)) < 0.1
    assert float(np.max(errors)) < 0.05


def test_clear_sky_gives_no_drift_to_speak_of():
    scene = SkyScene([], n_frames=30, width=W, height=H, clouds=False, seed=6)
    drift = CloudDrift()
    moved = []
    for k in range(30):
        d = drift.update(scene.render(k), None, horizon_line(scene.camera, scene.poses[k]))
        if d is not None:
            moved.append(float(np.max(np.abs(warp_points(d, PIXELS) - PIXELS))))
    assert not moved or max(moved) < 0.02


def test_no_horizon_no_drift_and_bad_input_is_refused():
    scene = SkyScene([], n_frames=8, width=W, height=H, seed=7)
    drift = CloudDrift()
    for k in range(8):
        assert drift.update(scene.render(k)) is None
    line = horizon_line(scene.camera, scene.poses[0])
    with pytest.raises(VisionError, match="horizon must be a 3-vector"):
        drift.update(scene.render(0), None, line[:2])
    with pytest.raises(VisionError, match="finite image line"):
        drift.update(scene.render(0), None, [np.nan, 1.0, 0.0])
    with pytest.raises(VisionError, match="finite image line"):
        drift.update(scene.render(0), None, [0.0, 0.0, 1.0])
    with pytest.raises(VisionError, match="2-D grey"):
        drift.update(np.zeros((4, 4, 3), np.uint8), None, line)
    with pytest.raises(VisionError, match="CameraModel"):
        horizon_line("camera", scene.poses[0])
    with pytest.raises(VisionError, match="lag >= 1"):
        CloudDrift(lag=0)
