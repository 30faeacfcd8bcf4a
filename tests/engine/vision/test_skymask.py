"""Sky masks. Geometry: True above the elevation, against the engine's own azimuth and
elevation of each pixel's ray. Image: on a rendered frame with terrain the ground (below
the renderer's skyline profile, evaluated independently from the pixel rays) is left out
and the sky kept; on the drone clips the labelled drone lies in the sky mask."""
from __future__ import annotations

import csv
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from ols_app.engine.camera_model import CameraModel
from ols_app.engine.kinematics import UnitGeometry, camera_pose, direction_to_local_azel, pixel_to_world_ray
from ols_app.engine.vision.errors import VisionError
from ols_app.engine.vision.image import as_gray
from ols_app.engine.vision.skymask import horizon_mask, sky_mask
from ols_app.sim.render import Clouds, Environment, Renderer

CLIPS = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "drone-clips"
CAM = CameraModel.from_datasheet(640, 480, 7.5e-6, 7e-3)
GEOM = UnitGeometry(position=np.zeros(3), heading=math.radians(20.0), level_pitch=0.01, level_roll=-0.02)


def _ray_elevation(cam, pan, tilt, uv):
    _, d = pixel_to_world_ray(GEOM, cam, pan, tilt, uv)
    az, el = direction_to_local_azel(GEOM, d)
    return az, el


@pytest.mark.parametrize("pan, tilt, min_el", [(0.3, 0.02, 0.0), (-1.0, 0.15, 0.1), (2.0, -0.2, -0.05)])
def test_horizon_mask_is_true_above_the_elevation(pan, tilt, min_el):
    pose = camera_pose(GEOM, pan, tilt)
    mask = horizon_mask(CAM, pose, (480, 640), min_el)
    uv = np.stack(np.meshgrid(np.arange(0, 640, 7.0), np.arange(0, 480, 5.0)), axis=-1)
    _, el = _ray_elevation(CAM, pan, tilt, uv)
    got = mask[uv[..., 1].astype(int), uv[..., 0].astype(int)]
    margin = 1.5 / CAM.fy  # interpolation between the grid's rays
    clear = np.abs(el - min_el) > margin
    assert clear.any()
    assert np.array_equal(got[clear], (el > min_el)[clear])
    # a scaled image of the same camera
    half = horizon_mask(CAM, pose, (240, 320), min_el)
    assert abs(half.mean() - mask.mean()) < 0.01


def test_sky_mask_leaves_out_rendered_terrain_and_keeps_the_sky():
    az = np.radians(np.arange(0.0, 360.0, 5.0))
    el = 0.03 + 0.02 * np.sin(3 * az) + 0.008 * np.sin(13 * az + 1.0)
    env = Environment(clouds=Clouds(cover=0.4, seed=2), horizon_azimuths=az, horizon_elevations=el,
                      ground=75.0, seed=4)
    renderer = Renderer(CAM, env)
    for pan, tilt in ((0.4, 0.12), (-1.5, 0.18)):
        img = renderer.render(camera_pose(GEOM, pan, tilt), 1.7e9, [])
        mask = sky_mask(img)
        uv = np.stack(np.meshgrid(np.arange(640.0), np.arange(480.0)), axis=-1)
        ray_az, ray_el = _ray_elevation(CAM, pan, tilt, uv)
        above = (ray_el - env.horizon_elevation(ray_az)) * CAM.fy  # px above the skyline
        ground = above < -3.0
        sky = above > 8.0
        assert ground.mean() > 0.1 and sky.mean() > 0.3  # the skyline crosses the view
        assert np.mean(~mask[ground]) > 0.99
        assert np.mean(mask[sky]) > 0.95


def test_sky_mask_is_all_sky_when_no_ground_is_in_view():
    env = Environment(clouds=Clouds(cover=0.45, seed=1))
    img = Renderer(CAM, env).render(camera_pose(GEOM, 0.0, 0.5), 1.7e9, [])
    assert sky_mask(img).mean() > 0.99


@pytest.mark.skipif(not CLIPS.is_dir(), reason="drone clips not available")
@pytest.mark.parametrize("clip", ["IR_DRONE_151", "V_DRONE_105", "IR_DRONE_001"])
def test_labelled_drones_are_in_the_sky_mask_and_the_ground_is_not(clip):
    boxes = {}
    with open(CLIPS / f"{clip}.csv") as fh:
        for row in csv.DictReader(fh):
            boxes[int(row["frame"])] = [float(row[k]) for k in ("x", "y", "w", "h")]
    cap = cv2.VideoCapture(str(CLIPS / f"{clip}.mp4"))
    ok, frame = cap.read()
    cap.release()
    assert ok
    gray = as_gray(frame)
    mask = sky_mask(gray)
    x, y, w, h = boxes[0]
    cx, cy = x - 1 + w / 2, y - 1 + h / 2  # MATLAB 1-based labels
    assert mask[int(round(cy)), int(round(cx))]
    assert mask[:8].mean() > 0.98  # the top of the view is sky
    assert mask[-8:].mean() < 0.05  # the bottom is the ground


def test_bad_input_names_what_was_wrong():
    pose = camera_pose(GEOM, 0.0, 0.1)
    with pytest.raises(VisionError, match="shape"):
        horizon_mask(CAM, pose, (100, 640))
    with pytest.raises(VisionError, match="camera"):
        horizon_mask(None, pose, (480, 640))  # type: ignore[arg-type]
    with pytest.raises(VisionError, match="pose"):
        horizon_mask(CAM, np.eye(3), (480, 640))
    with pytest.raises(VisionError, match="min_elevation_rad"):
        horizon_mask(CAM, pose, (480, 640), float("nan"))
    with pytest.raises(VisionError, match="margin_px"):
        sky_mask(np.zeros((50, 50), np.uint8), margin_px=-1)
    with pytest.raises(VisionError, match="dtype"):
        sky_mask(np.zeros((50, 50), np.float64))
    with pytest.raises(VisionError, match="empty"):
        sky_mask(np.zeros((0, 5), np.uint8))
