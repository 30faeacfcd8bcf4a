"""Intrinsic calibration: boards rendered through a known camera model are found, and the
calibration gives the camera back (focal length within 0.5 %)."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from ols_app.engine.calibration import (
    MIN_VIEWS,
    RECOMMENDED_VIEWS,
    CalibrationSession,
    CharucoSpec,
    ChessboardSpec,
    board_poses,
    render_board,
)
from ols_app.engine.camera_model import CameraModel
from ols_app.engine.errors import GeometryError
from ols_app.engine.vision.errors import VisionError

# The deployment's camera (Prosilica GT 1290C, 7 mm lens) at half resolution, with a lens
# that bends a little.
TRUE = CameraModel.from_datasheet(1280, 960, 3.75e-6, 7e-3, dist=(-0.12, 0.05, 0.0004, -0.0003, 0.0)).scaled(0.5)
CHESS = ChessboardSpec(9, 6, 0.03)
CHARUCO = CharucoSpec(8, 6, 0.035, 0.026)


def project(board, camera: CameraModel, rvec, tvec) -> np.ndarray:
    """The board's corners in the image by OpenCV's own projection (independent of render_board)."""
    pts, _ = cv2.projectPoints(board.object_points(), np.asarray(rvec), np.asarray(tvec), camera.K,
                               np.asarray(camera.dist))
    return pts.reshape(-1, 2)


@pytest.fixture(scope="module")
def chess_views():
    poses = board_poses(CHESS, TRUE, 12, seed=1)
    return poses, [render_board(CHESS, TRUE, r, t, noise_dn=2.0, blur_px=0.8, seed=i)
                   for i, (r, t) in enumerate(poses)]


def test_rendered_board_corners_sit_where_opencv_projects_them(chess_views):
    poses, images = chess_views
    session = CalibrationSession(CHESS)
    for (r, t), img in list(zip(poses, images))[:4]:
        corners, _ = session.detect(img)
        assert len(corners) == CHESS.corner_count
        truth = project(CHESS, TRUE, r, t)
        # The detector's corner order may start at either end: match each to the nearest.
        d = np.linalg.norm(corners[:, None, :] - truth[None, :, :], axis=-1)
        err = d.min(axis=1)
        assert len(set(d.argmin(axis=1))) == CHESS.corner_count
        assert np.sqrt(np.mean(err**2)) < 0.06 and err.max() < 0.25


def test_chessboard_calibration_recovers_the_focal_length(chess_views):
    _, images = chess_views
    session = CalibrationSession(CHESS, pixel_size=TRUE.pixel_size)
    coverage = []
    for img in images:
        view = session.add_view(img)
        assert view.found and view.accepted and len(view.corners) == CHESS.corner_count
        coverage.append(view.coverage)
    assert coverage == sorted(coverage) and coverage[0] > 0  # coverage only grows
    assert session.coverage() > 0.7 and session.progress == pytest.approx(1.0)
    res = session.calibrate()
    cam = res.camera
    assert abs(cam.fx / TRUE.fx - 1) < 0.005 and abs(cam.fy / TRUE.fy - 1) < 0.005
    assert abs(cam.cx - TRUE.cx) < 3.0 and abs(cam.cy - TRUE.cy) < 3.0
    assert abs(cam.dist[0] - TRUE.dist[0]) < 0.03
    assert cam.focal_length == pytest.approx(TRUE.focal_length, rel=0.005)
    assert res.rms < 0.15 and len(res.per_view_errors) == 12 and res.views == 12
    # The stated sigma is honest: the error is within 4 of them.
    assert abs(cam.fx - TRUE.fx) < 4 * res.std["fx"] and 0 < res.std["fx"] < 0.003 * TRUE.fx
    assert "reprojection rms" in res.summary()
    # A view can be dropped (e.g. one with a large error); coverage is recomputed.
    session.remove_view(0)
    assert session.views == 11 and session.coverage() <= coverage[-1]


def test_too_few_views_is_a_clear_error(chess_views):
    _, images = chess_views
    session = CalibrationSession(CHESS)
    for img in images[: MIN_VIEWS - 1]:
        session.add_view(img)
    assert not session.ready and session.progress < 1.0
    with pytest.raises(GeometryError) as exc:
        session.calibrate()
    assert f"at least {MIN_VIEWS} views" in str(exc.value) and f"got {MIN_VIEWS - 1}" in str(exc.value)
    assert f"{RECOMMENDED_VIEWS} recommended" in str(exc.value)


def test_views_without_the_board_are_not_kept(chess_views):
    _, images = chess_views
    session = CalibrationSession(CHESS)
    blank = np.full((TRUE.height, TRUE.width), 120, np.uint8)
    view = session.add_view(blank)
    assert not view.found and not view.accepted and session.views == 0
    assert "board not found" in view.message
    session.add_view(images[0])
    with pytest.raises(VisionError, match="one camera, one resolution"):
        session.add_view(cv2.resize(images[1], (320, 240)))
    with pytest.raises(GeometryError, match="distortion must be one of"):
        session.calibrate(distortion="fisheye")
    with pytest.raises(GeometryError, match="cols"):
        ChessboardSpec(2, 6, 0.03)
    with pytest.raises(GeometryError, match="smaller than square"):
        CharucoSpec(5, 4, 0.03, 0.04)
    with pytest.raises(GeometryError, match="board must be"):
        CalibrationSession("9x6")


def test_charuco_calibration_with_a_partly_hidden_board():
    poses = board_poses(CHARUCO, TRUE, 10, seed=3)
    session = CalibrationSession(CHARUCO, grid=(6, 4))
    for i, (r, t) in enumerate(poses):
        img = render_board(CHARUCO, TRUE, r, t, noise_dn=2.0, blur_px=0.8, seed=50 + i)
        view = session.add_view(img)
        assert view.accepted or "not found" in view.message
    assert session.views >= 9  # a board turned 45 degrees away may hide its markers
    # A board half out of the picture still gives corners, each where OpenCV projects it.
    r, t = poses[0]
    x0, y0, x1, y1 = CHARUCO.extent()
    centre = cv2.Rodrigues(np.asarray(r))[0] @ np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0]) + t
    # Move the board sideways until its centre sits on the image's right edge.
    shifted = np.asarray(t) + np.array([centre[2] * (TRUE.width - 1 - TRUE.cx) / TRUE.fx - centre[0], 0.0, 0.0])
    img = render_board(CHARUCO, TRUE, r, shifted, noise_dn=2.0, blur_px=0.8, seed=99)
    view = session.add_view(img)
    assert view.accepted and 8 <= len(view.ids) < CHARUCO.corner_count
    truth = project(CHARUCO, TRUE, r, shifted)[view.ids]
    err = np.linalg.norm(view.corners - truth, axis=1)
    # (OpenCV's ChArUco corners are rougher with only a few markers in view.)
    assert np.sqrt(np.mean(err**2)) < 0.4 and err.max() < 1.0
    res = session.calibrate()
    assert abs(res.camera.fx / TRUE.fx - 1) < 0.01 and abs(res.camera.fy / TRUE.fy - 1) < 0.01
    assert res.views == session.views and res.rms < 0.3


def test_render_board_is_exact_without_distortion_too():
    pinhole = CameraModel.from_datasheet(640, 480, 7.5e-6, 7e-3)
    r, t = board_poses(CHESS, pinhole, 1, seed=5)[0]
    img = render_board(CHESS, pinhole, r, t, supersample=3)
    corners, _ = CalibrationSession(CHESS).detect(img)
    truth = project(CHESS, pinhole, r, t)
    err = np.linalg.norm(corners[:, None, :] - truth[None, :, :], axis=-1).min(axis=1)
    assert err.max() < 0.15
    with pytest.raises(GeometryError, match="rvec and tvec"):
        render_board(CHESS, pinhole, (0, 0), t)
    assert math.isfinite(float(img.mean()))
