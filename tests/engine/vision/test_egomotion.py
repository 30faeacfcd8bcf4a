"""Rotation homography between two PTU poses, checked against the engine's own chain:
directions through pixels of one view (kinematics.pixel_to_world_ray), far away, projected
into the other (kinematics.world_to_pixel)."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from ols_app.engine.camera_model import CameraModel
from ols_app.engine.errors import OlsError
from ols_app.engine.kinematics import UnitGeometry, camera_pose, pixel_to_world_ray, world_to_pixel
from ols_app.engine.vision.egomotion import (
    check_homography,
    is_identity,
    rotation_homography,
    scaled_homography,
    warp_points,
    warp_to,
)
from ols_app.engine.vision.errors import VisionError

CAM = CameraModel.from_datasheet(1280, 960, 3.75e-6, 7e-3)
LEVEL = UnitGeometry(position=np.array([10.0, -5.0, 2.0]), heading=math.radians(30.0))
OFFSETS = UnitGeometry(
    position=np.array([120.0, -40.0, 3.5]), heading=math.radians(35.0),
    level_pitch=math.radians(0.7), level_roll=math.radians(-0.4),
    link_ground_azi=np.array([0.0, 0.0, 0.3]), link_azi_ele=np.array([0.05, 0.0, 0.12]),
    link_ele_cam=np.array([0.1, 0.02, 0.05]), link_cam_focus=np.array([0.06, 0.0, 0.0]),
    azimuth_offset=math.radians(0.5), roll_offset=math.radians(1.2), elevation_offset=math.radians(-0.3),
)
PIXELS = np.array([[10.0, 12.0], [640.0, 480.0], [1200.5, 90.2], [333.3, 900.7], [1270.0, 950.0]])


@pytest.mark.parametrize("geom, rng, tol", [(LEVEL, 1e4, 1e-6), (OFFSETS, 1e8, 1e-4)])
@pytest.mark.parametrize("a, b", [((0.0, 0.3), (0.01, 0.31)), ((1.2, 0.1), (0.9, 0.4)), ((-2.0, 0.6), (-2.0, 0.6))])
def test_homography_maps_where_far_points_land(geom, rng, tol, a, b):
    pose_a, pose_b = camera_pose(geom, *a), camera_pose(geom, *b)
    h = rotation_homography(CAM, pose_a, pose_b)
    origin, d = pixel_to_world_ray(geom, CAM, a[0], a[1], PIXELS)
    expected = world_to_pixel(geom, CAM, b[0], b[1], origin + rng * d)
    got = warp_points(h, PIXELS)
    ok = np.all(np.isfinite(expected), axis=1)
    assert ok.any()
    assert np.max(np.abs(got[ok] - expected[ok])) < tol


def test_identity_composition_and_inverse():
    p = [camera_pose(LEVEL, pan, tilt) for pan, tilt in ((0.0, 0.2), (0.05, 0.22), (0.12, 0.19))]
    assert is_identity(rotation_homography(CAM, p[0], p[0]), (960, 1280), tol_px=1e-9)
    h01, h12, h02 = (rotation_homography(CAM, p[i], p[j]) for i, j in ((0, 1), (1, 2), (0, 2)))
    assert np.allclose(warp_points(h12 @ h01, PIXELS), warp_points(h02, PIXELS), atol=1e-6)
    h10 = rotation_homography(CAM, p[1], p[0])
    assert np.allclose(warp_points(h10 @ h01, PIXELS), PIXELS, atol=1e-6)
    assert not is_identity(h01, (960, 1280))


def test_scaled_homography_is_that_of_the_scaled_camera():
    pa, pb = camera_pose(LEVEL, 0.0, 0.3), camera_pose(LEVEL, 0.03, 0.29)
    small = CAM.scaled(0.25)
    direct = rotation_homography(small, pa, pb)
    scaled = scaled_homography(rotation_homography(CAM, pa, pb), 0.25)
    pts = np.array([[3.0, 4.0], [160.0, 120.0], [300.0, 230.0]])
    assert np.allclose(warp_points(direct, pts), warp_points(scaled, pts), atol=1e-9)


def test_warp_to_moves_a_blob_where_the_homography_says():
    img = np.zeros((240, 320), np.float32)
    cv2.circle(img, (100, 80), 4, 200.0, -1)
    pa, pb = camera_pose(LEVEL, 0.0, 0.3), camera_pose(LEVEL, 0.004, 0.302)
    cam = CAM.scaled(0.25)
    h = rotation_homography(cam, pa, pb)
    out = warp_to(img, h, (240, 320))
    m = cv2.moments(out)
    got = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])
    assert np.allclose(got, warp_points(h, np.array([100.0, 80.0])), atol=0.05)


def test_bad_input_names_what_was_wrong():
    pose = camera_pose(LEVEL, 0.0, 0.3)
    with pytest.raises(VisionError, match="pose_to"):
        rotation_homography(CAM, pose, np.full((4, 4), np.nan))
    with pytest.raises(VisionError, match="pose_from"):
        rotation_homography(CAM, np.eye(3), pose)
    bad = pose.copy()
    bad[:3, :3] *= 2.0
    with pytest.raises(VisionError, match="rotation"):
        rotation_homography(CAM, bad, pose)
    with pytest.raises(VisionError, match="camera"):
        rotation_homography("cam", pose, pose)  # type: ignore[arg-type]
    with pytest.raises(VisionError, match="finite"):
        check_homography(np.array([[1, 0, np.inf], [0, 1, 0], [0, 0, 1]]))
    with pytest.raises(VisionError, match="3x3"):
        check_homography(np.eye(4))
    with pytest.raises(VisionError, match="invertible"):
        check_homography(np.zeros((3, 3)))
    with pytest.raises(VisionError, match="image"):
        warp_to(np.zeros(0), np.eye(3), (4, 4))
    assert issubclass(VisionError, OlsError)
