"""Image motion of the background when the pan-tilt unit turns: the rotation homography.

A point at infinity seen at body direction ``b_from`` before and ``b_to`` after the camera
turned satisfies ``b_to = R_to^T R_from b_from`` (rotations of the 4x4 body->world poses).
With ``P`` the body->OpenCV axis swap and ``K`` the camera matrix, pixels map by

    H = K P R_to^T R_from P^T K^-1

The camera's translation (link offsets, a few cm) is ignored, which is exact for the sky
and for anything beyond a few hundred metres; lens distortion is ignored too (undistort
first when it matters).
"""
from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ols_app.engine.camera_model import CameraModel, body_to_opencv
from ols_app.engine.vision.errors import VisionError

FloatArray = NDArray[np.float64]

# body (X forward, Y left, Z up) -> OpenCV camera (x right, y down, z forward), as a matrix
# acting on column vectors: the camera model's own axis conversion applied to the basis
_BODY_TO_CV = body_to_opencv(np.eye(3)).T


def _pose_rotation(pose: Any, name: str) -> FloatArray:
    try:
        m = np.asarray(pose, dtype=float)
    except (TypeError, ValueError) as exc:
        raise VisionError(f"{name} must be a numeric 4x4 pose (body -> world)") from exc
    if m.shape != (4, 4):
        raise VisionError(f"{name} must be a 4x4 pose (body -> world), got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise VisionError(f"{name} must be finite, it contains NaN or inf")
    r = m[:3, :3]
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) <= 0.0:
        raise VisionError(f"{name} rotation must be a proper rotation (orthonormal, det +1)")
    return r


def rotation_homography(camera: CameraModel, pose_from: ArrayLike, pose_to: ArrayLike) -> FloatArray:
    """3x3 homography taking pixel (u, v, 1) of a frame taken at camera pose ``pose_from``
    to where the same infinitely distant point lands in a frame taken at ``pose_to``.

    Poses are 4x4 body->world matrices (``kinematics.camera_pose``); the result is
    normalised so that ``H[2, 2] == 1``.
    """
    if not isinstance(camera, CameraModel):
        raise VisionError(f"camera must be a CameraModel, got {type(camera).__name__}")
    r_from = _pose_rotation(pose_from, "pose_from")
    r_to = _pose_rotation(pose_to, "pose_to")
    k = camera.K
    rot_cv = _BODY_TO_CV @ r_to.T @ r_from @ _BODY_TO_CV.T
    h = k @ rot_cv @ np.linalg.inv(k)
    return h / h[2, 2]


def check_homography(h: Any, name: str = "homography") -> FloatArray:
    """A finite, invertible 3x3 homography as float64 (normalised to h[2,2] = 1 when that is
    non-zero), else VisionError naming ``name``."""
    try:
        m = np.array(h, dtype=float)
    except (TypeError, ValueError) as exc:
        raise VisionError(f"{name} must be a numeric 3x3 matrix") from exc
    if m.shape != (3, 3):
        raise VisionError(f"{name} must be a 3x3 matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise VisionError(f"{name} must be finite, it contains NaN or inf")
    scale = float(np.max(np.abs(m)))
    if scale == 0.0 or abs(np.linalg.det(m / scale)) < 1e-12:
        raise VisionError(f"{name} must be invertible, got a singular matrix {m.tolist()}")
    if m[2, 2] != 0.0:
        m = m / m[2, 2]
    return m


def is_identity(h: FloatArray | None, shape: tuple[int, int], tol_px: float = 1e-3) -> bool:
    """True when ``h`` (or None) moves no corner of an image of ``shape`` by more than tol_px."""
    if h is None:
        return True
    rows, cols = shape
    corners = np.array([[0.0, 0.0], [cols - 1.0, 0.0], [0.0, rows - 1.0], [cols - 1.0, rows - 1.0]])
    return bool(np.max(np.abs(warp_points(h, corners) - corners)) <= tol_px)


def warp_points(h: ArrayLike, points: ArrayLike) -> FloatArray:
    """Pixels (..., 2) mapped through homography ``h``; points sent to infinity give NaN."""
    m = np.asarray(h, dtype=float)
    p = np.asarray(points, dtype=float)
    if p.ndim == 0 or p.shape[-1] != 2:
        raise VisionError(f"points must have shape (..., 2), got {p.shape}")
    flat = p.reshape(-1, 2)
    q = flat @ m[:, :2].T + m[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = q[:, :2] / q[:, 2:3]
    out[~np.isfinite(out).all(axis=1)] = np.nan
    return out.reshape(p.shape)


def scaled_homography(h: ArrayLike, sx: float, sy: float | None = None) -> FloatArray:
    """The homography ``h`` expressed for images resized by (sx, sy), pixel centres mapping as
    u' = (u + 0.5) * sx - 0.5 (OpenCV's resize convention)."""
    sy = sx if sy is None else sy
    s = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
    out = s @ np.asarray(h, dtype=float) @ np.linalg.inv(s)
    return out / out[2, 2]


def warp_to(image: NDArray[Any], h: ArrayLike, shape: tuple[int, int],
            border_value: float = 0.0, interpolation: int = cv2.INTER_LINEAR) -> NDArray[Any]:
    """``image`` resampled into a frame of ``shape`` (rows, cols) through homography ``h``
    (which maps the image's pixels to the new frame's); pixels with no source get
    ``border_value``."""
    m = check_homography(h)
    if not isinstance(image, np.ndarray) or image.ndim not in (2, 3) or image.size == 0:
        raise VisionError("image must be a non-empty 2-D (or multi-channel 3-D) numpy array")
    rows, cols = int(shape[0]), int(shape[1])
    if rows <= 0 or cols <= 0:
        raise VisionError(f"shape must be positive (rows, cols), got {shape}")
    return cv2.warpPerspective(image, m, (cols, rows), flags=interpolation,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=border_value)


def warped_median(sources, shape: tuple[int, int], max_frames: int | None = None,
                  min_frames: int = 3) -> NDArray[np.float32] | None:
    """The per-pixel median of earlier images resampled into a window of ``shape`` (rows,
    cols): ``sources`` (image, homography from its pixels to the window's), in order of
    preference; those that do not see the whole window (the camera has turned since) are
    left out, at most ``max_frames`` are used, and with fewer than ``min_frames`` there is
    no median (None). The sky behind something that moves against it."""
    rows, cols = int(shape[0]), int(shape[1])
    corners = np.array([[0.0, 0.0, 1.0], [cols - 1.0, 0.0, 1.0], [0.0, rows - 1.0, 1.0],
                        [cols - 1.0, rows - 1.0, 1.0]]).T
    stack = []
    for image, h in sources:
        m = np.asarray(h, dtype=float)
        back = np.linalg.solve(m, corners)
        back = back[:2] / back[2]
        if back.min() < 0.0 or back[0].max() > image.shape[1] - 1 or back[1].max() > image.shape[0] - 1:
            continue
        stack.append(cv2.warpPerspective(image, m, (cols, rows), flags=cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_REPLICATE).astype(np.float32))
        if max_frames is not None and len(stack) >= max_frames:
            break
    if len(stack) < min_frames:
        return None
    return np.median(np.stack(stack), axis=0)
