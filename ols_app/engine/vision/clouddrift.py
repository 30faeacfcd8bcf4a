"""Image motion of a drifting cloud layer: the homography the sky's texture moves by.

Clouds are a roughly horizontal layer blown by the wind. A layer point seen along the
camera ray ``r`` moves by the wind's step ``d`` (horizontal) per frame, and with ``n`` the
up direction and ``h`` the layer's height the ray to it becomes ``r + (n.r) d / h``. In
pixels (``K`` the camera matrix, ``u = R^T n`` the up direction in the camera frame):

    H = I + m l^T,   l = K^-T u (the horizon: the vanishing line of horizontal planes),
                     m = K R^T d / h (a point on that line: l.m = 0)

So the layer's motion is known up to two numbers once the camera's orientation is: the
horizon line comes from the pan-tilt angles and the stationing, and ``m`` is fitted to
the frames by Gauss-Newton (Lucas-Kanade) on two degrees of freedom, on a quarter-size,
smoothed copy of the sky, between frames ``lag`` apart (a few tenths of a pixel a frame
grow to a measurable shift), the pan-tilt unit's own rotation compensated. Clouds near
the horizon barely move and those overhead fastest, as the model says; the sky's smooth
gradient and the ground do not move with them and are left out of the fit (only pixels
whose gradient stands well above the frame's typical one count; the ground is off the
caller's mask).

The fits (every other frame) are smoothed over time (the wind is steady over seconds)
and shrunk towards zero by their own scatter, so clear sky, which holds no texture to
measure, gives no motion rather than noise.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ols_app.engine.camera_model import CameraModel
from ols_app.engine.vision.egomotion import _BODY_TO_CV, _pose_rotation, check_homography, scaled_homography
from ols_app.engine.vision import kernels
from ols_app.engine.vision.errors import VisionError

FloatArray = NDArray[np.float64]


_NO_SKY = np.zeros((0, 0), np.float32)  # the kernels' "no mask"


def horizon_line(camera: CameraModel, pose: ArrayLike) -> FloatArray:
    """The horizon's image line ``l`` (3,) for a camera at ``pose`` (4x4 body -> world):
    ``l . (u, v, 1)`` is the up component of the ray through pixel (u, v) scaled to unit
    depth (positive above the horizon, zero on it)."""
    if not isinstance(camera, CameraModel):
        raise VisionError(f"camera must be a CameraModel, got {type(camera).__name__}")
    r = _pose_rotation(pose, "pose")
    up_cv = _BODY_TO_CV @ r.T @ np.array([0.0, 0.0, 1.0])
    return np.linalg.inv(camera.K).T @ up_cv


def check_horizon(line: Any) -> FloatArray:
    """A finite homogeneous line (3,) as float64, else VisionError."""
    try:
        m = np.array(line, dtype=float)
    except (TypeError, ValueError) as exc:
        raise VisionError("horizon must be a numeric 3-vector (a homogeneous image line)") from exc
    if m.shape != (3,):
        raise VisionError(f"horizon must be a 3-vector (a homogeneous image line), got shape {m.shape}")
    if not np.all(np.isfinite(m)) or not np.any(m[:2]):
        raise VisionError(f"horizon must be a finite image line (a, b, c) with a or b non-zero, got {m.tolist()}")
    return m


class CloudDrift:
    """Per-frame homography of the cloud layer's motion (see the module docstring).

    ``update(image, homography, horizon, mask)`` per frame (the same arguments the detector
    gets: the PTU's rotation prev -> cur, the horizon line, the sky mask) returns the
    layer's motion from the previous frame to this one in this frame's pixels, to be
    applied after the rotation, or None while it is not known (the first ``lag`` frames,
    no horizon, no texture to measure).
    """

    def __init__(self, lag: int = 4, scale: int = 8, smoothing: float = 0.25, iterations: int = 3):
        if lag < 1 or scale < 1 or not 0.0 < smoothing <= 1.0 or iterations < 1:
            raise VisionError(f"CloudDrift needs lag >= 1, scale >= 1, 0 < smoothing <= 1, iterations >= 1; "
                              f"got {lag}, {scale}, {smoothing}, {iterations}")
        self.lag, self.scale, self.smoothing, self.iterations = int(lag), int(scale), float(smoothing), int(iterations)
        self.reset()

    def reset(self) -> None:
        """Forget the stream."""
        # small frames, each with the homography from its view to the newest frame's (small px)
        self._frames: deque[tuple[NDArray[np.float32], FloatArray]] = deque()
        self._m: FloatArray | None = None  # smoothed per-frame m, full-size pixels (homogeneous)
        self._scatter = 0.0  # mean square of the fits' deviation from it (x, y)
        self._fits = 0  # fits since the first
        self._count = 0  # frames seen
        self.shape: tuple[int, int] | None = None
        self._block_maps: tuple[Any, ...] | None = None

    @property
    def m_sigma(self) -> float:
        """One fit's scatter about the smoothed drift (1-sigma of m's x, y, full-size px)."""
        return math.sqrt(self._scatter) if self._fits else math.inf

    def _blocks(self, shape: tuple[int, int]) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float32]]:
        """The small copy's blocks: pixel row -> small row, the small columns' first pixel
        columns, pixels per block."""
        if self._block_maps is None or self._block_maps[0] != shape:
            rows, cols = shape
            sr, sc = max(rows // self.scale, 8), max(cols // self.scale, 8)
            row_of, col_of = kernels.block_map(rows, sr), kernels.block_map(cols, sc)
            self._block_maps = (shape, row_of, kernels.first_pixels(col_of, sc),
                                kernels.block_counts(row_of, col_of, sr, sc))
        return self._block_maps[1:]

    def _area_mean(self, image: NDArray[Any]) -> NDArray[np.float32]:
        row_of, col_first, counts = self._blocks(image.shape)
        small = np.empty(counts.shape, np.float32)
        kernels.block_means(image, row_of, col_first, counts, small)
        return small

    def _small(self, image: NDArray[Any]) -> NDArray[np.float32]:
        return cv2.GaussianBlur(self._area_mean(image), (0, 0), 1.0)

    def update(self, image: NDArray[Any], homography: Any = None, horizon: Any = None,
               mask: NDArray[np.bool_] | None = None) -> FloatArray | None:
        """Add a frame; the cloud layer's motion since the previous frame (3x3, this frame's
        full-size pixels), or None."""
        if image.ndim != 2:
            raise VisionError(f"image must be 2-D grey, got shape {image.shape}")
        if self.shape is not None and image.shape != self.shape:
            self.reset()
        self.shape = image.shape
        rows, cols = image.shape
        small = self._small(image)
        sr, sc = small.shape
        sx, sy = sc / cols, sr / rows
        h = None if homography is None else check_homography(homography)
        hs = np.eye(3) if h is None else scaled_homography(h, sx, sy)
        # every kept frame's view carried into this one
        self._frames = deque(((f, hs @ t) for f, t in self._frames), maxlen=self.lag + 1)
        msk = None
        if mask is not None:  # the fraction of each small pixel on the sky
            msk = self._area_mean(mask.view(np.uint8))
        self._frames.append((small, np.eye(3)))
        if self._m is not None and h is not None:
            # m is a point on the horizon: it turns with the view
            self._m = h @ self._m
        if horizon is None:
            return None
        line = check_horizon(horizon)
        # this frame's horizon in small pixels (p_full = S^-1 p_small)
        s = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
        s_inv = np.linalg.inv(s)
        line_s = s_inv.T @ line
        self._count += 1
        # the wind is steady over seconds: a fit every other frame follows it
        if len(self._frames) > self.lag and self._count % 2 == 0:
            old, t_old = self._frames[0]
            m_s = self._fit(old, t_old, small, line_s, msk)
            if m_s is not None:
                # per frame, in full-size pixels: m_full = S^-1 m_small
                m_f = s_inv @ (m_s / self.lag)
                if self._m is None:
                    self._m = m_f
                else:
                    # the fits' own scatter about the smoothed value is their uncertainty
                    # (the wind is steady; a formal one from the pixels is far too small:
                    # neighbouring pixels' noise is correlated after the smoothing)
                    a = self.smoothing
                    dev = m_f - self._m
                    self._scatter = (1.0 - a) * self._scatter + a * float(dev[:2] @ dev[:2])
                    self._m = self._m + a * dev
                    self._fits += 1
        if self._m is None:
            return None
        # keep m on this frame's horizon (l.m = 0), shrunk by its uncertainty (positive
        # part, at two sigma): no texture, or a wind not yet seen steadily, moves nothing
        m = self._m - line * (line @ self._m) / (line @ line)
        self._m = m
        power = float(m[:2] @ m[:2])
        if self._fits < 2:
            return None
        var_mean = self._scatter * self.smoothing / (2.0 - self.smoothing)
        gain = max(0.0, 1.0 - 4.0 * var_mean / power) if power > 0.0 else 0.0
        return np.eye(3) + gain * np.outer(m, line)

    def _fit(self, old: NDArray[np.float32], t_old: FloatArray, cur: NDArray[np.float32], line: FloatArray,
             mask: NDArray[np.float32] | None) -> FloatArray | None:
        """m (small pixels, over the lag), or None without texture. ``mask``: each small
        pixel's fraction on the sky."""
        e1 = np.cross(line, [0.0, 0.0, 1.0])  # two directions spanning the points on the line (l.m = 0)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(line, e1)
        e2 /= np.linalg.norm(e2)
        # the layer is seen above the horizon only; its texture where the gradient stands
        # well above the typical (noise, the smooth sky): clear sky has none to fit
        weight, j1, j2, a, n = kernels.drift_terms(cur, np.asarray(line, np.float64), e1, e2, 4,
                                                   _NO_SKY if mask is None else mask)
        if n < 100.0 or np.linalg.cond(a) > 1e8:
            return None
        rows, cols = cur.shape
        theta = np.zeros(2)
        for _ in range(self.iterations):
            m = theta[0] * e1 + theta[1] * e2
            hw = (np.eye(3) + np.outer(m, line)) @ t_old
            warped = cv2.warpPerspective(old, hw, (cols, rows), flags=cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_REPLICATE)
            step = np.linalg.solve(a, np.array(kernels.drift_step_sums(warped, cur, weight, j1, j2)))
            theta += step
            if float(np.max(np.abs(step))) < 1e-4:
                break
        return theta[0] * e1 + theta[1] * e2
