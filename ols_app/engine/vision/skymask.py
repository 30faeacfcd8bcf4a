"""Where in the image a flying target can be: the sky, above the ground and the horizon.

- :func:`horizon_mask` from geometry: True where the pixel's world ray rises above
  ``min_elevation`` (the camera model and the camera's pose, ``kinematics.camera_pose``).
- :func:`sky_mask` from the image alone: the terrain below the skyline (fields, trees,
  buildings at the bottom of the view) is textured or differs in brightness from the sky
  at the top of the view; every column is split once, where the cells below look more
  like the bottom rows than like the top rows, and the pixels above the split (less a
  margin) are sky. Clouds above the skyline stay sky: the split is the lowest change
  that the ground below supports, not the first change from the top.
"""
from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ols_app.engine.camera_model import CameraModel
from ols_app.engine.vision.background import matched_filter
from ols_app.engine.vision.egomotion import _pose_rotation
from ols_app.engine.vision.errors import VisionError
from ols_app.engine.vision.image import as_gray

_GRID_PX = 8  # spacing of the rays horizon_mask evaluates (interpolated in between)


def horizon_mask(camera: CameraModel, pose: ArrayLike, shape: tuple[int, int],
                 min_elevation_rad: float = 0.0) -> NDArray[np.bool_]:
    """Bool (rows, cols) mask, True where the pixel's ray points above ``min_elevation_rad``
    (rad, from the ENU horizontal). ``pose`` is the camera's 4x4 body->world pose;
    ``shape`` the image's (rows, cols), the camera's size or that size scaled."""
    if not isinstance(camera, CameraModel):
        raise VisionError(f"camera must be a CameraModel, got {type(camera).__name__}")
    rot = _pose_rotation(pose, "pose")
    try:
        rows, cols = (int(a) for a in shape)
    except (TypeError, ValueError) as exc:
        raise VisionError(f"shape must be (rows, cols), got {shape!r}") from exc
    if rows <= 0 or cols <= 0:
        raise VisionError(f"shape must be positive (rows, cols), got {shape!r}")
    if isinstance(min_elevation_rad, bool) or not isinstance(min_elevation_rad, (int, float)) \
            or not math.isfinite(min_elevation_rad) or abs(min_elevation_rad) > math.pi / 2:
        raise VisionError(f"min_elevation_rad must be an angle within [-pi/2, pi/2] rad, got {min_elevation_rad!r}")
    cam = camera
    if (rows, cols) != (camera.height, camera.width):
        factor = cols / camera.width
        if abs(rows - camera.height * factor) > 1.0:
            raise VisionError(
                f"shape {rows}x{cols} is not the camera's {camera.height}x{camera.width} scaled")
        cam = camera.scaled(factor)
    # rays on a coarse grid reaching one node past every edge, elevation interpolated
    gu = np.arange(-_GRID_PX, cols + 2 * _GRID_PX, _GRID_PX, dtype=float)
    gv = np.arange(-_GRID_PX, rows + 2 * _GRID_PX, _GRID_PX, dtype=float)
    uv = np.stack(np.meshgrid(gu, gv), axis=-1)
    rays = cam.pixel_to_ray(uv)
    d = rays @ rot.T
    el = np.arcsin(np.clip(d[..., 2], -1.0, 1.0))
    el = np.where(np.isfinite(el), el, -math.pi / 2).astype(np.float32)
    # pixel x samples node coordinate (x + step) / step
    m = np.array([[1.0 / _GRID_PX, 0.0, 1.0], [0.0, 1.0 / _GRID_PX, 1.0]])
    full = cv2.warpAffine(el, m, (cols, rows), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)
    return full > np.float32(min_elevation_rad)


def sky_mask(image: Any, margin_px: int = 3, min_separation: float = 1.5) -> NDArray[np.bool_]:
    """Bool mask of the image, True on the sky (above the skyline, less ``margin_px``).

    Works on cells of a few pixels: their brightness and texture (mean absolute
    high-pass). The sky's look is taken from the top tenth of the view, the ground's from
    the bottom tenth; when they differ by less than ``min_separation`` (in units of their
    spread), or change gradually rather than at a step (the sky brightening toward the
    horizon), there is no ground in view and the mask is all True.
    """
    gray = as_gray(image)
    rows, cols = gray.shape
    if isinstance(margin_px, bool) or not isinstance(margin_px, (int, np.integer)) or margin_px < 0:
        raise VisionError(f"margin_px must be a non-negative integer, got {margin_px!r}")
    if rows < 16 or cols < 16:
        return np.ones((rows, cols), bool)
    cell = max(2, int(round(min(rows, cols) / 120)))
    ch, cw = max(8, rows // cell), max(8, cols // cell)
    f = gray.astype(np.float32)
    hp = np.abs(f - matched_filter(f))
    bright = cv2.resize(f, (cw, ch), interpolation=cv2.INTER_AREA)
    texture = np.log(cv2.resize(hp, (cw, ch), interpolation=cv2.INTER_AREA) + np.float32(0.5))
    # cell features, normalised by their spread over the frame
    feats = np.stack([bright, texture], axis=-1).astype(np.float64)
    band = max(2, ch // 10)
    top, bottom = feats[:band].reshape(-1, 2), feats[-band:].reshape(-1, 2)
    scale = np.maximum(np.sqrt(0.5 * (top.var(axis=0) + bottom.var(axis=0))),
                       np.array([2.0, 0.15]))  # DN, log-texture: not finer than these
    sky_c, ground_c = np.median(top, axis=0), np.median(bottom, axis=0)
    sep = np.abs(sky_c - ground_c) / scale
    if float(np.max(sep)) < min_separation:
        return np.ones((rows, cols), bool)
    # weigh the features by how well they separate the two
    w = sep / np.sum(sep)
    d_sky = np.sqrt(np.sum(w * ((feats - sky_c) / scale) ** 2, axis=-1))
    d_ground = np.sqrt(np.sum(w * ((feats - ground_c) / scale) ** 2, axis=-1))
    g = (d_sky - d_ground) / np.maximum(d_sky + d_ground, 1e-9)  # +1 ground .. -1 sky
    # per column, the split maximising the summed groundness below it (suffix sums)
    suffix = np.cumsum(g[::-1], axis=0)[::-1]  # suffix[r] = sum of g[r:]
    best = np.argmax(suffix, axis=0)
    best_val = suffix[best, np.arange(cw)]
    split = np.where(best_val > 0.5, best, ch)  # no supported ground: the whole column is sky
    # a skyline is a step: the sky merely brightening toward the horizon (a view up into
    # the sky) changes as much, but over the whole height, and is not ground
    inside = split < ch
    if inside.any():
        cidx = np.nonzero(inside)[0]
        above = bright[np.clip(split[cidx] - 3, 0, ch - 1), cidx]
        below = bright[np.clip(split[cidx] + 2, 0, ch - 1), cidx]
        step = float(np.median(np.abs(above - below)))
        rough = float(np.median(texture[np.clip(split[cidx] + 2, 0, ch - 1), cidx]
                                - texture[np.clip(split[cidx] - 3, 0, ch - 1), cidx]))
        if step < 0.4 * abs(float(sky_c[0] - ground_c[0])) and rough < 0.3:
            return np.ones((rows, cols), bool)
    # the skyline is continuous: median over neighbouring columns
    k = max(5, (cw // 24) | 1)
    padded = np.pad(split.astype(float), k // 2, mode="edge")
    split = np.array([np.median(padded[i:i + k]) for i in range(cw)])
    # to pixels: the skyline row of every column, less the margin
    row_px = split * rows / ch - margin_px
    col_of = np.minimum((np.arange(cols) * cw) // cols, cw - 1)
    limit = row_px[col_of]
    return np.arange(rows)[:, None] < limit[None, :]
