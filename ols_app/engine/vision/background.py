"""Per-pixel model of the sky behind small targets: running mean and deviation over a window.

As meteor networks do, every pixel's recent mean is the prediction of the next frame and
the deviation of the residual (frame minus mean) sets the detection threshold locally,
in units of sigma: noisier sky, moving cloud edges and a bright horizon all get a higher
threshold in DN, the clear sky a low one.

- The mean is kept at full resolution (float32), an exponential running mean with a
  window of ``window_frames`` (``moving_window_frames`` while the pan-tilt unit turns:
  every resampling of the model blurs it a little, a short window keeps that blur small).
- The residual (frame minus mean) loses its smooth part before it is filtered: the
  median of the 5 x 5 blocks' (6 x 6 px) mean residual round each block, interpolated.
  The mean lags behind a drifting cloud and the light's changes over areas far larger
  than a target; what is left is a target's scale (and the significance is not spent on
  a cloud's slow brightening).
- The deviation is that of the FILTERED residual (a 3x3 binomial, the detector's matched
  filter for a small target), kept per cell of ``cell_px`` x ``cell_px`` pixels: the mean
  of the squared significance in a cell, winsorised at ``clip_sigma`` so that a target
  moves it little, rescales the cell's variance (by at most three times a frame while
  the camera is still). The significance is taken against the largest variance of the
  3 x 3 cells round a pixel, so a target next to a cloud edge is judged against the
  edge's deviation; pixels off the caller's sky mask do not count.
- Start: the first ``min_age_frames`` frames are kept and the model starts from their
  per-pixel median (a target that moves off its pixels within half of them leaves no
  trace in it); the deviation from the median over those frames of each cell's residuals
  (a passing target does not count), capped at three times that of the cells round it
  (a slow target present throughout does not either).
- Ego-motion: with the homography prev -> cur of the PTU's rotation, the mean, the
  variances and every cell's age are warped into the new view; cells that enter the view
  start a new mean (window growing from one frame), a cautious deviation learnt fast,
  and are not searched until they are ``min_age_frames`` old. Each warp blurs the mean a
  little (bilinear resampling): while the unit turns the prediction is the mean less
  kappa times its Laplacian, kappa fitted to every frame (the blur's half-variance).
- Cloud drift: with the cloud layer's motion since the previous frame (a homography,
  :class:`~ols_app.engine.vision.clouddrift.CloudDrift`) the mean follows the clouds:
  a still view's model is warped once their drift since the last warp reaches
  ``DRIFT_STEP_PX`` somewhere (each warp blurs the mean a little; the blur correction
  then runs as while turning), a turning one's with every frame's rotation. A mean that
  lags behind drifting clouds leaves their texture in the residual, and a target in
  front of a cloud is then judged against it.
- Texture (:meth:`SkyBackground.textured`): whether the mean has structure round a
  pixel (Laplacian over 8 x 8 px blocks, above its own noise) or the residual's deviation
  there is well above the quiet sky's: a cloud, its edge, clutter. The detector trusts
  candidates less there.
- Hold: where the caller reports a target (``hold`` boxes), the mean learns at
  ``hold_factor`` of its rate, so that a slow target is not absorbed into its own
  background; where it reports a still target found in the background (``inpaint``), the
  mean is redrawn from round it. The pixels of candidates (``exclude`` boxes) count as
  plain noise in the deviation, so that a target does not raise its own threshold; the
  rest of their cells learn as usual, so a structure that outgrows its box (a cloud edge
  the held mean lags behind) raises the threshold and lets go.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from ols_app.engine.vision import kernels
from ols_app.engine.vision.egomotion import check_homography, is_identity, scaled_homography
from ols_app.engine.vision.errors import VisionError
from ols_app.engine.vision.image import default_noise_floor

F32 = NDArray[np.float32]
PixelRange = tuple[int, int, int, int]  # c0, r0, c1, r1 (end exclusive)

#: The detector's matched filter: a 3x3 binomial kernel (separable 1-2-1 / 4).
BINOMIAL = np.array([0.25, 0.5, 0.25], np.float32)
#: Sum of the squared 2-D kernel weights: white noise of variance s2 has s2 * this after it.
FILTER_VARIANCE_GAIN = float(np.sum(np.outer(BINOMIAL, BINOMIAL) ** 2))


def matched_filter(r: F32, dst: F32 | None = None) -> F32:
    """The detector's 3x3 binomial filter of a float32 image."""
    return cv2.sepFilter2D(r, cv2.CV_32F, BINOMIAL, BINOMIAL, dst=dst, borderType=cv2.BORDER_REPLICATE)


def _large_median(a: NDArray[Any]) -> Any:
    """``np.median(a)`` of a large array (no NaN), the same value in about half the time:
    the order statistics are selected among the values between two quantiles of a
    sample (about 0.2 % of them) instead of among all."""
    v = a.ravel()
    n = v.size
    if n < 2048:
        return np.median(v)
    ks = [n // 2] if n % 2 else [n // 2 - 1, n // 2]
    sample = np.sort(v[::32])
    m = sample.size
    spread = 3.0 * math.sqrt(m)
    lo = sample[max(int(m * 0.5 - spread), 0)]
    hi = sample[min(int(m * 0.5 + spread), m - 1)]
    below = int(np.count_nonzero(v < lo))
    inside = v[(v >= lo) & (v <= hi)]
    idx = [k - below for k in ks]
    if idx[0] < 0 or idx[-1] >= inside.size:  # the sample missed: select among all
        return np.median(v)
    part = np.partition(inside, idx)[idx]
    return part[0] if len(part) == 1 else np.mean(part)


def clipped_chi2_mean(clip_sigma: float) -> float:
    """E[min(z^2, c^2)] for a standard normal z: the winsorised squared significance."""
    c2 = clip_sigma**2
    # E[z^2; z^2 < c2] = P(chi2_3 < c2) (a chi2_1 identity), plus c2 * P(z^2 >= c2)
    return float(chi2.cdf(c2, 3) + c2 * chi2.sf(c2, 1))


_QUAD = 15  # side of the four boxes the local sky is taken from
_QUAD_OFFSET = 12  # their centres' offset from the pixel along each axis
# The residual against a plane extended 17 px from its box carries the plane's own
# error and the quietest box's plane is the one chosen: the residual's variance is this
# many times the boxes' (measured on white noise, any level).
_SPATIAL_VAR_GAIN = 1.54
# Median over frames of a cell's mean winsorised squared significance, over its mean,
# for white noise (the per-frame means are skewed, and each frame is part of the median
# it is compared to); measured.
_MEDIAN_OF_MEANS = 0.92
_FLATTEN_PX = 6  # side of the blocks the residual's smooth part is taken over, px
_TEXTURE_PX = 8  # side of the blocks the mean's texture is judged over, px
_CLUTTER_VAR = 2.5  # a deviation (variance) this many times the quiet sky's: clutter
_MAX_POINTS = 1 << 16  # candidate pixels listed per frame (beyond: found again from the mask)
_NO_MASK = np.zeros((0, 0), np.uint8)  # the kernels' "no mask"
#: A still view's mean is moved with the clouds once their drift since the last move
#: reaches this many pixels somewhere in the frame.
DRIFT_STEP_PX = 0.3
#: How far from a pixel spatial_maps looks, px.
SPATIAL_REACH = _QUAD_OFFSET + _QUAD // 2


def spatial_maps(f: F32, floor_var: float) -> tuple[F32, F32, F32, F32]:
    """Spatial residual, filtered residual, squared significance and local variance.

    The local sky round a pixel is taken from four 15 x 15 boxes centred 12 px off it
    diagonally (they leave out the pixel's own 9 px wide cross, so a blob up to ~10 px
    does not count in its own background). In each box a plane is fitted to the filtered
    frame (the sky has gradients); the box whose frame deviates least from its plane gives
    the background (its plane, extended to the pixel) and the deviation, so an edge (the
    horizon, a cloud) on one side does not hide a blob on the other. The smallest of four
    variances is low by about 8 % for plain noise; it is corrected."""
    return kernels.spatial_maps(f, matched_filter(f), _QUAD, _QUAD_OFFSET, floor_var, _SPATIAL_VAR_GAIN)


def _positive(name: str, value: Any, integer: bool = False, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise VisionError(f"{name} must be a {'integer' if integer else 'number'}, got {value!r}")
    if integer and float(value) != int(value):
        raise VisionError(f"{name} must be an integer, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v < 0.0 or (v == 0.0 and not allow_zero):
        raise VisionError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    return v


class SkyBackground:
    """Running mean and deviation of a sky camera's frames, compensated for PTU rotation.

    Call per frame: :meth:`begin` (checks the frame, warps the model), :meth:`significance`
    (residual, filtered residual and squared significance of the frame against the
    model), :meth:`candidates`, then :meth:`update` (learns the frame). Units: DN of the
    input images.
    """

    def __init__(self, window_frames: int = 30, moving_window_frames: int = 10, cell_px: int = 4,
                 clip_sigma: float = 3.0, min_sigma_dn: float | None = None, spread_cells: int = 1,
                 min_age_frames: int = 8, hold_factor: float = 0.1):
        self.window_frames = int(_positive("window_frames", window_frames, integer=True))
        self.moving_window_frames = int(_positive("moving_window_frames", moving_window_frames, integer=True))
        self.cell_px = int(_positive("cell_px", cell_px, integer=True))
        self.clip_sigma = _positive("clip_sigma", clip_sigma)
        self.min_sigma_dn = None if min_sigma_dn is None else _positive("min_sigma_dn", min_sigma_dn)
        self.spread_cells = int(_positive("spread_cells", spread_cells, integer=True, allow_zero=True))
        self.min_age_frames = int(_positive("min_age_frames", min_age_frames, integer=True, allow_zero=True))
        self.hold_factor = _positive("hold_factor", hold_factor, allow_zero=True)
        if self.hold_factor > 1.0:
            raise VisionError(f"hold_factor must be within [0, 1], got {hold_factor!r}")
        self._clip_mean = clipped_chi2_mean(self.clip_sigma)
        k = 2 * self.spread_cells + 1
        self._spread_kernel = np.ones((k, k), np.uint8)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget everything (a new stream)."""
        self.shape: tuple[int, int] | None = None
        self.dtype: np.dtype | None = None
        self.frames = 0
        self.moving = False
        self.sharpen = 0.0  # kappa of the last frame's blur correction (moving), px^2
        self.drifting = False  # the mean follows the cloud layer's drift
        self._pending = np.eye(3)  # drift not yet applied to the mean (this view's pixels)
        self.mean: F32 | None = None
        self.var: F32 | None = None  # filtered-residual variance per cell
        self.age: F32 | None = None  # frames each cell has been in view
        # the first min_age_frames frames, their homographies to the newest one and the
        # candidates' pixel ranges in each: the model starts from their per-pixel median
        self._warm: list[tuple[NDArray[Any], NDArray[np.float64] | None, list[PixelRange]]] = []
        self._mask_u8: NDArray[np.uint8] | None = None  # 1 on the sky, when given
        self._sky_cells: NDArray[np.float32] | None = None  # fraction of sky per cell
        # per frame: the mean's texture round the blocks asked about (textured())
        self._texture: dict[Any, Any] | None = None
        self._mean_noise2 = 1.0  # the mean's noise variance per pixel, in units of the frame's
        self._spare: F32 | None = None  # the mean's second buffer (warps alternate between them)
        self._spread: NDArray[np.float32] | None = None  # the variance significance is against

    @property
    def cells(self) -> tuple[int, int]:
        """(rows, cols) of the cell grid."""
        assert self.shape is not None
        h, w = self.shape
        return math.ceil(h / self.cell_px), math.ceil(w / self.cell_px)

    @property
    def ready(self) -> bool:
        """True once the model exists (after the first ``min_age_frames`` frames, whose
        per-pixel median starts it) and the frame can be searched against it."""
        return self.frames >= max(self.min_age_frames, 1)

    def _floor_var(self) -> float:
        assert self.dtype is not None
        floor = default_noise_floor(self.dtype) if self.min_sigma_dn is None else self.min_sigma_dn
        return floor * floor * FILTER_VARIANCE_GAIN

    def _start(self, image: NDArray[Any]) -> None:
        """Build the model from the warm-up frames: the mean is their per-pixel median (a
        target that moves off its pixels within half of them leaves no trace), the
        deviation their residuals against it (candidates left out), both in the newest
        frame's view; cells not seen in every warm-up frame start younger."""
        h, w = image.shape
        ch, cw = self.cells
        self._col_cell = kernels.block_map(w, cw)
        self._row_cell = kernels.block_map(h, ch)
        self._cell_r0 = kernels.first_pixels(self._row_cell, ch)
        self._cell_c0 = kernels.first_pixels(self._col_cell, cw)
        self._cell_count = kernels.block_counts(self._row_cell, self._col_cell, ch, cw)
        self._cell_sum = np.zeros((ch, cw), np.float32)
        # the flattening's blocks and their bilinear taps back to the pixels
        bh, bw = max(1, h // _FLATTEN_PX), max(1, w // _FLATTEN_PX)
        self._block_row, block_col = kernels.block_map(h, bh), kernels.block_map(w, bw)
        self._block_c0 = kernels.first_pixels(block_col, bw)
        self._block_count = kernels.block_counts(self._block_row, block_col, bh, bw)
        self._block_sum = np.zeros((bh, bw), np.float32)
        self._taps = (*kernels.linear_taps(h, bh), *kernels.linear_taps(w, bw))
        self._cand = np.zeros((h, w), np.uint8)
        self._points = np.empty((_MAX_POINTS, 2), np.int32)
        self._point_z2 = np.empty(_MAX_POINTS, np.float32)
        self._n_points = 0
        self._k_sigma: float | None = None
        self._maps_whole = True  # the maps hold the whole frame (else: where filled)
        self._raw = np.empty((h, w), np.float32)  # the residual before flattening (search)
        self._r = np.empty((h, w), np.float32)
        self._rf = np.empty((h, w), np.float32)
        self._z2 = np.empty((h, w), np.float32)
        self._tmp = np.empty((h, w), np.float32)
        self._floor = np.float32(self._floor_var())
        n = len(self._warm)
        stack = np.empty((n, h, w), image.dtype)
        seen = np.full((h, w), n, np.float32)
        ones = np.ones((h, w), np.uint8)
        for i, (f, t, _) in enumerate(self._warm):
            if t is None:
                stack[i] = f
            else:
                stack[i] = cv2.warpPerspective(f, t, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
                seen -= 1.0 - cv2.warpPerspective(ones, t, (w, h), flags=cv2.INTER_NEAREST,
                                                  borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        self.mean = np.empty((h, w), np.float32)
        kernels.median_of_frames(stack, self.mean)
        self._mean_noise2 = math.pi / 2.0 / n  # a median's
        del stack
        age = cv2.resize(seen, (cw, ch), interpolation=cv2.INTER_AREA)
        self.age = cv2.erode(np.floor(age), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE)
        # deviation: every warm-up frame's filtered residual against the median (seen
        # from that frame's view, as new frames will be compared with the model); per cell
        # the median over the frames of the winsorised mean square, a candidate's pixels
        # counted as plain noise. Two passes: winsorised against the frame's overall noise
        # level first (from its high-pass), then against that first estimate, so that
        # clouds get their own level and a target the first.
        self.var = np.zeros((ch, cw), np.float32)
        self._prior(image, np.ones((ch, cw), bool))
        level = float(np.median(self.var))
        self._floor = np.float32(self._floor_var())
        squares = []
        for f, t, ex in self._warm:
            if t is None:
                cv2.subtract(f, self.mean, dst=self._r, dtype=cv2.CV_32F)
            else:
                mean_i = cv2.warpPerspective(self.mean, np.linalg.inv(t), (w, h), flags=cv2.INTER_LINEAR,
                                             borderMode=cv2.BORDER_REPLICATE)
                cv2.subtract(f, mean_i, dst=self._r, dtype=cv2.CV_32F)
            self._flatten(self._r)
            matched_filter(self._r, dst=self._rf)
            squares.append((cv2.multiply(self._rf, self._rf), t, ex))
        c2 = float(self.clip_sigma**2)
        scale = n / max(n - 1.0, 1.0) / (self._clip_mean * _MEDIAN_OF_MEANS)
        base = np.full((ch, cw), max(level, float(self._floor)), np.float32)
        for _ in range(2):
            per_frame = []
            for sq, t, ex in squares:
                base_i = base if t is None else cv2.warpPerspective(
                    base, scaled_homography(np.linalg.inv(t), cw / w, ch / h), (cw, ch),
                    flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
                inv_i = cv2.resize(np.float32(1.0) / base_i, (w, h), interpolation=cv2.INTER_NEAREST)
                cv2.multiply(sq, inv_i, dst=self._tmp)
                cv2.min(self._tmp, c2, dst=self._tmp)
                for c0, r0, c1, r1 in ex:
                    self._tmp[r0:r1, c0:c1] = np.float32(self._clip_mean)
                m = cv2.resize(self._tmp, (cw, ch), interpolation=cv2.INTER_AREA) * base_i
                if t is not None:
                    m = cv2.warpPerspective(m, scaled_homography(t, cw / w, ch / h), (cw, ch),
                                            flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
                per_frame.append(m)
            # the median over the frames: a target passing through a cell in fewer than
            # half of them does not count
            med = np.empty((ch, cw), np.float32)
            kernels.median_of_frames(np.stack(per_frame).astype(np.float32, copy=False), med)
            base = np.maximum(med * np.float32(scale), self._floor)
        # a slow target present in every warm-up frame raises its few cells only: no cell
        # starts above twice the median of the 5 x 5 cells round it (clouds raise
        # whole areas and keep theirs)
        local = cv2.medianBlur(base, 5)
        base = np.minimum(base, np.float32(2.0) * local)
        self.var = np.where(self.age >= n, base, np.float32(level)).astype(np.float32)
        np.maximum(self.var, self._floor, out=self.var)
        self._warm = []

    # ------------------------------------------------------------------ per frame
    def begin(self, image: NDArray[Any], homography: Any = None, drift: Any = None) -> None:
        """Start a frame: check it against the model and warp the model by ``homography``
        (prev -> cur pixels, the PTU's rotation; None when the unit is still) and then by
        ``drift`` (the cloud layer's motion since the previous frame in this frame's
        pixels, :class:`~ols_app.engine.vision.clouddrift.CloudDrift`; None: none)."""
        if image.ndim != 2:
            raise VisionError(f"image must be 2-D grey, got shape {image.shape}")
        h = None if homography is None else check_homography(homography)
        d = None if drift is None else check_homography(drift, "drift")
        if self.shape is None:
            self.shape = image.shape
            self.dtype = image.dtype
            self.moving = False
            return
        if image.shape != self.shape:
            raise VisionError(
                f"image size changed from {self.shape[1]}x{self.shape[0]} to "
                f"{image.shape[1]}x{image.shape[0]} in the middle of a stream; reset() for a new one")
        if image.dtype != self.dtype:
            raise VisionError(f"image dtype changed from {self.dtype} to {image.dtype} in the middle of a stream")
        self.moving = not is_identity(h, self.shape, tol_px=0.02)
        if d is not None:
            self.drifting = True
            # the drift not yet applied, carried into this view, plus this frame's
            pending = self._pending if h is None else h @ self._pending @ np.linalg.inv(h)
            self._pending = d @ pending
        if not self.ready:
            # the warm-up frames are warped once, at the start: carry each into this view
            if self.moving or d is not None:
                step = self._pending @ (np.eye(3) if h is None else h)
                self._pending = np.eye(3)
                self._warm = [(f, step if t is None else step @ t, ex) for f, t, ex in self._warm]
            return
        # a still view's mean follows the clouds in steps of a fraction of a pixel (each
        # resampling blurs it a little); a turning one's every frame
        warp = None
        if self.moving:
            assert h is not None
            warp = self._pending @ h
        elif self.drifting and not is_identity(self._pending, self.shape, tol_px=DRIFT_STEP_PX):
            warp = self._pending
        if warp is not None:
            self._pending = np.eye(3)
            self._warp(warp / warp[2, 2])
        if self.moving:
            new = self.age < 0.5
            if new.any():
                # cells entering the view start from a cautious deviation (their
                # neighbours' or twice the typical, the larger) and learn fast (update)
                level = np.float32(2.0 * float(_large_median(self.var[::2, ::2])))  # (a quarter of them is plenty)
                self.var[new] = np.maximum(self.var[new], level)

    def _warp(self, h: NDArray[np.float64]) -> None:
        assert self.shape is not None and self.mean is not None and self.var is not None and self.age is not None
        rows, cols = self.shape
        # into the spare buffer, which then swaps with the mean (no fresh frame-sized array)
        spare = self._spare if self._spare is not None and self._spare.shape == self.mean.shape \
            else np.empty_like(self.mean)
        self._spare = self.mean
        self.mean = cv2.warpPerspective(self.mean, h, (cols, rows), dst=spare, flags=cv2.INTER_LINEAR,
                                        borderMode=cv2.BORDER_REPLICATE)
        ch, cw = self.cells
        hs = scaled_homography(h, cw / cols, ch / rows)
        self.var = cv2.warpPerspective(self.var, hs, (cw, ch), flags=cv2.INTER_LINEAR,
                                       borderMode=cv2.BORDER_REPLICATE)
        age = cv2.warpPerspective(self.age, hs, (cw, ch), flags=cv2.INTER_NEAREST,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0)
        # cells that entered the view, and their neighbours (which may hold new pixels
        # too), start again
        new = cv2.dilate((age < 0.0).astype(np.uint8), np.ones((3, 3), np.uint8))
        age[new > 0] = 0.0
        self.age = age

    def _prior(self, image: NDArray[Any], cells: NDArray[np.bool_]) -> None:
        """Deviation of cells from the frame itself: the high-pass residual (frame minus
        its 3x3 binomial) per cell, winsorised at 3 sigma of its median over the region.
        Exact for white noise, larger over textured clouds; its median over the frame is
        the start's first noise level."""
        assert self.var is not None
        gain = 1.0 - 2.0 * float(BINOMIAL[1] ** 2) + FILTER_VARIANCE_GAIN  # white noise -> hp variance
        c0, r0, c1, r1 = self._cells_to_pixels(cells)
        f = image[r0:r1, c0:c1].astype(np.float32)
        hp = f - matched_filter(f)
        hp2 = hp * hp
        s2 = float(np.median(hp2[::2, ::2])) / 0.4549 / gain  # median of chi2(1)
        np.minimum(hp2, np.float32(self.clip_sigma**2 * gain * max(s2, 1e-6)), out=hp2)
        cr0, cr1 = self._row_cell[r0], self._row_cell[r1 - 1] + 1
        cc0, cc1 = self._col_cell[c0], self._col_cell[c1 - 1] + 1
        m = cv2.resize(hp2, (int(cc1 - cc0), int(cr1 - cr0)), interpolation=cv2.INTER_AREA)
        prior = np.maximum(m * np.float32(FILTER_VARIANCE_GAIN / (self._clip_mean * gain)), self._floor)
        sub = self.var[cr0:cr1, cc0:cc1]
        sel = cells[cr0:cr1, cc0:cc1]
        sub[sel] = prior[sel]

    def set_mask(self, mask: NDArray[np.bool_] | None) -> None:
        """Where the sky is (bool, the image's shape; None: everywhere). Pixels off the sky
        do not count in the deviation, and cells mostly off it do not spread theirs."""
        if mask is None:
            self._mask_u8 = self._sky_cells = None
            return
        assert self.shape is not None
        m = mask.view(np.uint8)
        self._mask_u8 = m
        if self._sky_cells is None:
            self._sky_cells = np.empty(self.cells, np.float32)
        # (one pass over the mask: cheaper than comparing it with the last frame's)
        kernels.block_means(m, self._row_cell, self._cell_c0, self._cell_count, self._sky_cells)

    def significance(self, image: NDArray[Any], k_sigma: float | None = None) -> tuple[F32, F32, F32]:
        """(residual, filtered residual, squared significance) of the frame (H, W float32
        each; buffers reused by the next frame). The significance is against the larger
        of the cell's own and its neighbours' variance (``spread_cells``). With
        ``k_sigma`` the pixels above it are found in the same pass (:meth:`candidates`)."""
        self._pass(image, k_sigma, whole=True)
        return self._r, self._rf, self._z2

    def search(self, image: NDArray[Any], k_sigma: float) -> None:
        """:meth:`significance` without the maps: the pixels above ``k_sigma`` and what
        :meth:`update` needs. The maps (:meth:`maps`) are then made only where
        :meth:`fill` asks for them: the detector needs them round a few candidates, and
        writing three frame-sized arrays is a good part of a frame's time."""
        self._pass(image, k_sigma, whole=False)

    def maps(self) -> tuple[F32, F32, F32]:
        """The buffers of the maps (residual, filtered residual, squared significance):
        all of the frame after :meth:`significance`, after :meth:`search` the parts
        :meth:`fill` was asked for."""
        return self._r, self._rf, self._z2

    def fill(self, c0: int, r0: int, c1: int, r1: int) -> None:
        """Make the maps over the pixels [r0:r1, c0:c1] (end exclusive) after :meth:`search`."""
        if self._maps_whole:
            return
        kernels.maps_window(self._raw, self._small, *self._taps, self._inv_spread, self._row_cell, self._col_cell,
                            int(c0), int(r0), int(c1), int(r1), self._r, self._rf, self._z2)

    def _pass(self, image: NDArray[Any], k_sigma: float | None, whole: bool) -> None:
        assert self.mean is not None and self.var is not None and self.age is not None
        mask = _NO_MASK if self._mask_u8 is None else self._mask_u8
        kappa = 0.0
        if self.moving or self.drifting:
            # every warp of the mean blurs it a little (bilinear resampling): predict the
            # frame from the mean less kappa times its Laplacian, kappa fitted to the frame
            # (least squares on a sparse grid: the blur's half-variance, px^2)
            rl, ll = kernels.sharpen_sums(image, self.mean, 4)
            if ll > 0.0:
                kappa = min(max(-rl / ll, 0.0), 2.0)
        self.sharpen = kappa
        # residual and its blocks' sums (the smooth part, _flatten), then the rest in one pass
        raw = self._r if whole else self._raw
        kernels.residual(image, self.mean, kappa, mask, self._block_row, self._block_c0, raw, self._block_sum)
        self._small = self._smooth_part()
        np.maximum(self.var, self._floor, out=self.var)
        if self.spread_cells == 0:
            spread = self.var
        elif self._sky_cells is None:
            spread = cv2.dilate(self.var, self._spread_kernel, borderType=cv2.BORDER_REPLICATE)
        else:  # the ground's texture does not spread into the sky
            sky = np.where(self._sky_cells > 0.5, self.var, self._floor)
            spread = np.maximum(cv2.dilate(sky, self._spread_kernel, borderType=cv2.BORDER_REPLICATE), self.var)
        self._spread = spread
        self._inv_spread = np.float32(1.0) / spread
        self._texture = None
        self._k_sigma = None if k_sigma is None else float(k_sigma)
        threshold2 = math.inf if k_sigma is None else float(k_sigma) ** 2
        self._maps_whole = whole
        self._n_points = kernels.significance(
            raw, self._small, *self._taps, mask, self._inv_spread, self._row_cell, self._col_cell, self._cell_c0,
            threshold2, float(self.clip_sigma**2), self._rf, self._z2, self._cand, self._points, self._point_z2,
            self._n_points, self._cell_sum, whole)

    def _smooth_part(self) -> F32:
        """The residual's smooth part per block from the blocks' sums: the median of the
        5 x 5 blocks round each (a target, a few blocks at most, barely moves it)."""
        small = self._block_sum / self._block_count
        if min(small.shape) >= 5:
            small = cv2.medianBlur(small, 5)
        return small

    def _flatten(self, r: F32) -> None:
        """Remove the residual's smooth part, in place: the median of the 5 x 5 blocks'
        mean residual round each block (6 x 6 px), interpolated to the pixels. The mean
        lags behind a drifting cloud (and the light changes) over areas far larger than
        a target; a target, a few blocks at most, barely moves the median. Off the sky
        mask (the ground's texture, compression noise) counts as none."""
        mask = _NO_MASK if self._mask_u8 is None else self._mask_u8
        kernels.block_sums(r, mask, self._block_row, self._block_c0, self._block_sum)
        kernels.subtract_upsampled(r, self._smooth_part(), *self._taps)

    def candidates(self, k_sigma: float) -> NDArray[np.uint8]:
        """uint8 mask (255) of the pixels on the sky whose significance exceeds k_sigma
        (after :meth:`significance`). Pixels younger than ``min_age_frames`` are left in
        (they lie in thin strips along the edges while the unit turns): check
        :meth:`searchable`."""
        if self._k_sigma is not None and float(k_sigma) == self._k_sigma:
            return self._cand
        self._fill_all()
        cand = cv2.compare(self._z2, float(k_sigma) ** 2, cv2.CMP_GT)
        if self._mask_u8 is not None:
            cv2.multiply(cand, self._mask_u8, dst=cand)
        return cand

    def candidate_points(self, k_sigma: float) -> tuple[NDArray[np.int32], F32] | None:
        """(N, 2) int32 (u, v) of the pixels :meth:`candidates` marks and their squared
        significance (N,), when the significance pass listed them all (None: take them
        from the mask)."""
        if self._k_sigma is None or float(k_sigma) != self._k_sigma or self._n_points > len(self._points):
            return None
        return self._points[:self._n_points], self._point_z2[:self._n_points]

    def _fill_all(self) -> None:
        if not self._maps_whole:
            rows, cols = self.shape  # type: ignore[misc]
            self.fill(0, 0, cols, rows)
            self._maps_whole = True

    def searchable(self, u: float, v: float) -> bool:
        """True when the model has seen pixel (u, v) for ``min_age_frames`` frames."""
        assert self.age is not None
        return bool(self.age[self._cell(u, v)] >= self.min_age_frames)

    def update(self, image: NDArray[Any], hold: Sequence[PixelRange] = (),
               exclude: Sequence[PixelRange] = (),
               inpaint: Sequence[tuple[int, int, int, int, float]] = ()) -> None:
        """Learn the frame (after :meth:`significance`). ``hold``: pixel ranges (c0, r0,
        c1, r1, end exclusive) of targets, where the mean learns slowly; ``exclude``: pixel
        ranges of candidates (targets included), whose pixels count as plain noise in the
        deviation; ``inpaint``: (c0, r0, c1, r1, sign) pixel ranges where the mean is redrawn
        from a plane fitted round them (a still target found in the background; sign +1
        bright, -1 dark)."""
        if not self.ready:
            self._warm.append((image.copy(), None, [tuple(b) for b in exclude]))  # type: ignore[misc]
            self.frames += 1
            if self.ready:
                self._start(image)
            return
        assert self.mean is not None and self.var is not None and self.age is not None
        window = self.moving_window_frames if self.moving else self.window_frames
        alpha = 1.0 / window
        age = self.age

        # -- the mean: young cells learn faster (their window grows from one frame); the
        # residual against the (warped) mean is at hand from significance()
        young = age < (window - 1)
        saved = [self.mean[r0:r1, c0:c1].copy() for c0, r0, c1, r1 in hold]
        if not young.any():
            cv2.accumulateWeighted(image, self.mean, alpha)
        elif young.all() and float(age.min()) == float(age.max()):
            # the first frames of a stream: one rate for the whole frame
            cv2.accumulateWeighted(image, self.mean, max(1.0 / (float(age.flat[0]) + 1.0), alpha))
        else:
            # the young cells (entering the view) faster, the rest at the window's rate
            rois = self._young_rois(young)
            saved_y = [self.mean[r0:r1, c0:c1].copy() for c0, r0, c1, r1 in rois]
            cv2.accumulateWeighted(image, self.mean, alpha)
            for (c0, r0, c1, r1), old in zip(rois, saved_y):
                a = self._rate_px(age, alpha, c0, r0, c1, r1)
                self.mean[r0:r1, c0:c1] = old + a * (image[r0:r1, c0:c1].astype(np.float32) - old)
        # a target's pixels learn at hold_factor of their rate
        for (c0, r0, c1, r1), old in zip(hold, saved):
            rate = self._rate_px(age, alpha, c0, r0, c1, r1) * np.float32(self.hold_factor)
            self.mean[r0:r1, c0:c1] = old + rate * (image[r0:r1, c0:c1].astype(np.float32) - old)

        self._mean_noise2 = (1.0 - alpha) ** 2 * self._mean_noise2 + alpha * alpha
        for c0, r0, c1, r1, sign in inpaint:
            self._inpaint(c0, r0, c1, r1, sign)

        # -- the deviation, per cell, at the window's rate: rescaled by the winsorised mean
        # squared significance; a candidate's own pixels count as plain noise, the rest of
        # its cells as they are. The significance is against the spread variance, so in a
        # cell quieter than its neighbours the clip sits higher; it is rescaled to the
        # cell's own variance.
        # (the cells' sums of the winsorised significance come from significance())
        boxes = list(hold) + list(exclude)
        mask = _NO_MASK if self._mask_u8 is None else self._mask_u8
        if boxes:
            for c0, r0, c1, r1 in boxes:  # the maps over the boxes' cells
                if c1 <= c0 or r1 <= r0:
                    continue
                cr0, cr1 = self._row_cell[max(r0, 0)], self._row_cell[min(r1, self.shape[0]) - 1]  # type: ignore[index]
                cc0, cc1 = self._col_cell[max(c0, 0)], self._col_cell[min(c1, self.shape[1]) - 1]  # type: ignore[index]
                self.fill(self._cell_c0[cc0], self._cell_r0[cr0], self._cell_c0[cc1 + 1], self._cell_r0[cr1 + 1])
            kernels.redo_cells(self._z2, mask, np.array(boxes, np.int64).reshape(-1, 4), self._clip_mean,
                               float(self.clip_sigma**2), self._cell_r0, self._cell_c0, self._row_cell,
                               self._col_cell, self._cell_sum)
        m = self._cell_sum / self._cell_count
        if self._mask_u8 is not None:  # off the sky: counted as plain noise
            assert self._sky_cells is not None
            m += np.float32(self._clip_mean) * (np.float32(1.0) - self._sky_cells)
        # var <- var (1 - a) + a m spread / E  (m spread: the cell's mean squared residual)
        # the frame's estimate of a cell's variance counts at most three times the current
        # one while the camera is still: a target not yet found raises its own threshold
        # slowly, and the deviation still triples within about half a window when clouds
        # come in. While it turns, new clutter comes into view all the time: no limit but
        # the winsorisation's.
        est = cv2.multiply(m, self._spread, scale=1.0 / self._clip_mean)
        if not self.moving:
            cv2.min(est, cv2.multiply(self.var, 3.0), dst=est)
        if float(age.min()) >= self.min_age_frames:
            self.var = cv2.addWeighted(self.var, 1.0 - alpha, est, alpha, 0.0)
        else:
            # cells that entered the view since the model started learn at 1 / age until
            # they are searched; none before age 1
            # (the young cells are few: along the edges while the unit turns)
            a_v = np.full(age.shape, np.float32(alpha), np.float32)
            young_v = age < self.min_age_frames
            age_y = age[young_v]
            fast = np.maximum(np.float32(1.0) / np.maximum(age_y, np.float32(1.0)), np.float32(alpha))
            a_v[young_v] = np.where(age_y >= 1.0, fast, np.float32(0.0))
            self.var = self.var * (np.float32(1.0) - a_v) + a_v * est
        np.add(age, np.float32(1.0), out=age)
        self.frames += 1

    def inpaint(self, c0: int, r0: int, c1: int, r1: int, sign: float) -> None:
        """Redraw the mean inside the pixel range (c0, r0, c1, r1, end exclusive) from a
        plane fitted round it (sign: +1 a bright thing was there, -1 a dark one)."""
        self._inpaint(int(c0), int(r0), int(c1), int(r1), float(sign))
        self._texture = None

    def _inpaint(self, c0: int, r0: int, c1: int, r1: int, sign: float, ring: int = 2) -> None:
        """The mean inside the pixel range redrawn as a plane fitted to a ring round it.

        The fit leaves out ring pixels on the target's side of the plane (brighter, for a
        bright target) by more than twice the fit's deviation, twice: the horizon or a
        cloud beside the target is not taken for its background."""
        assert self.mean is not None
        rows, cols = self.mean.shape
        a0, b0, a1, b1 = max(c0 - ring, 0), max(r0 - ring, 0), min(c1 + ring, cols), min(r1 + ring, rows)
        win = self.mean[b0:b1, a0:a1].astype(np.float64)
        yy, xx = np.mgrid[b0:b1, a0:a1]
        use = ~((xx >= c0) & (xx < c1) & (yy >= r0) & (yy < r1))
        coef = None
        for _ in range(3):
            if use.sum() < 6:
                break
            a = np.stack([np.ones(int(use.sum())), xx[use] - c0, yy[use] - r0], axis=1).astype(float)
            coef, *_ = np.linalg.lstsq(a, win[use], rcond=None)
            fit = coef[0] + coef[1] * (xx - c0) + coef[2] * (yy - r0)
            dev = (win - fit)[use]
            spread = max(float(np.sqrt(np.mean(dev * dev))), 1.0)
            keep = use & ((win - fit) * sign < 2.0 * spread)
            if keep.sum() == use.sum():
                break
            use = keep
        if coef is None:
            return
        gy, gx = np.mgrid[r0:r1, c0:c1]
        self.mean[r0:r1, c0:c1] = (coef[0] + coef[1] * (gx - c0) + coef[2] * (gy - r0)).astype(np.float32)

    # ------------------------------------------------------------------ cells
    def _young_rate(self, age: F32, alpha: float) -> F32:
        """Per-cell learning rate of the mean: 1 / (age + 1), at least alpha."""
        return np.maximum(np.float32(1.0) / (age + np.float32(1.0)), np.float32(alpha))

    def _rate_px(self, age: F32, alpha: float, c0: int, r0: int, c1: int, r1: int) -> F32:
        """The mean's learning rate (:meth:`_young_rate`) at the pixels of the range (c0, r0,
        c1, r1), from the cells it covers only."""
        cr0, cr1 = self._row_cell[r0], self._row_cell[r1 - 1] + 1
        cc0, cc1 = self._col_cell[c0], self._col_cell[c1 - 1] + 1
        sub = self._young_rate(age[cr0:cr1, cc0:cc1], alpha)
        rows = np.bincount(self._row_cell[r0:r1] - cr0, minlength=cr1 - cr0)
        cols = np.bincount(self._col_cell[c0:c1] - cc0, minlength=cc1 - cc0)
        return np.repeat(np.repeat(sub, rows, axis=0), cols, axis=1)

    def _young_rois(self, cells: NDArray[np.bool_], slab: int = 48, gap: int = 8) -> list[PixelRange]:
        """Pixel ranges covering the True cells: per slab of cell rows, one range per run of
        columns holding True cells (runs closer than ``gap`` cells merged). Cells entering
        the view lie along the edges: a few thin ranges instead of the whole frame."""
        out = []
        ch = cells.shape[0]
        for s0 in range(0, ch, slab):
            band = cells[s0:s0 + slab]
            cols = np.nonzero(band.any(axis=0))[0]
            if cols.size == 0:
                continue
            rws = np.nonzero(band.any(axis=1))[0]
            split = np.nonzero(np.diff(cols) > gap)[0]
            starts = np.concatenate([[cols[0]], cols[split + 1]])
            ends = np.concatenate([cols[split], [cols[-1]]])
            r0 = int(np.searchsorted(self._row_cell, s0 + rws[0]))
            r1 = int(np.searchsorted(self._row_cell, s0 + rws[-1], side="right"))
            for a, b in zip(starts, ends):
                c0 = int(np.searchsorted(self._col_cell, a))
                c1 = int(np.searchsorted(self._col_cell, b, side="right"))
                out.append((c0, r0, c1, r1))
        return out

    def _cells_to_pixels(self, cells: NDArray[np.bool_]) -> PixelRange:
        """Pixel range (c0, r0, c1, r1) of the bounding box of the True cells."""
        yr, yc = np.nonzero(cells.any(axis=1))[0], np.nonzero(cells.any(axis=0))[0]
        c0 = int(np.searchsorted(self._col_cell, yc[0]))
        c1 = int(np.searchsorted(self._col_cell, yc[-1], side="right"))
        r0 = int(np.searchsorted(self._row_cell, yr[0]))
        r1 = int(np.searchsorted(self._row_cell, yr[-1], side="right"))
        return c0, r0, c1, r1

    # ------------------------------------------------------------------ queries
    def _cell(self, u: float, v: float) -> tuple[int, int]:
        assert self.shape is not None
        rows, cols = self.shape
        iu = min(max(int(round(u)), 0), cols - 1)
        iv = min(max(int(round(v)), 0), rows - 1)
        return int(self._row_cell[iv]), int(self._col_cell[iu])

    def age_at(self, u: float, v: float) -> float:
        """Frames the model has seen the pixel (u, v) for."""
        assert self.age is not None
        return float(self.age[self._cell(u, v)])

    def textured(self, u: float, v: float, factor: float = 0.5, clutter: bool = True) -> bool:
        """True when the mean has structure round pixel (u, v) (a cloud, its edge, the
        horizon), or the residual's deviation there (spread over the cells round it) is
        well above the quiet quarter of the sky's; or the largest absolute Laplacian of
        the mean over 8 x 8 px blocks, in the
        3 x 3 blocks round it, exceeds ``factor`` times the pixel noise there plus 3.5
        times the Laplacian's deviation from the mean's own noise (larger just after the
        start, a median of a few frames, and while the unit turns, a shorter window).
        Clear sky is smooth over blocks; a target's faint trace in the mean is well under
        the noise. ``clutter=False`` judges the mean's structure only."""
        assert self.mean is not None and self.shape is not None
        rows, cols = self.shape
        if self._texture is None:
            self._texture = {}
            assert self.var is not None
            spread = self.var if self._spread is None else self._spread
            # the quiet quarter of the spread itself: a cell's spread is the largest of the
            # variances round it, so the quiet sky's own cells' sit ~2x lower and a young
            # estimate's scatter (or a slow target's own residual) passed for clutter
            self._quiet_var = float(np.percentile(spread[::4, ::4], 25.0))
        spread = self.var if self._spread is None else self._spread
        if clutter and spread[self._cell(u, v)] > _CLUTTER_VAR * self._quiet_var:
            return True  # clutter: the residual round it varies well beyond the quiet sky's
        bh, bw = max(1, rows // _TEXTURE_PX), max(1, cols // _TEXTURE_PX)
        iu = min(max(int(u * bw / cols), 0), bw - 1)
        iv = min(max(int(v * bh / rows), 0), bh - 1)
        peak = self._texture.get((iv, iu))
        if peak is None:
            peak = self._texture[(iv, iu)] = self._texture_peak(iv, iu, bh, bw)
        # a block's mean has 1/64 of a pixel's noise variance, the 5-point Laplacian 20 times that
        lap_sigma = math.sqrt(20.0 * self._mean_noise2) / _TEXTURE_PX
        return bool(peak > (factor + 3.5 * lap_sigma) * self.pixel_sigma(u, v))

    def _texture_peak(self, iv: int, iu: int, bh: int, bw: int) -> float:
        """Largest absolute Laplacian (border replicated) of the mean's bh x bw block means
        over the 3 x 3 blocks round block (iv, iu). When the blocks tile the frame the
        block means are taken round it only (5 x 5 blocks: a few tracks need a few
        blocks, not the frame); else from the whole grid, once a frame."""
        assert self.mean is not None and self._texture is not None
        rows, cols = self.mean.shape
        p = _TEXTURE_PX
        if rows == bh * p and cols == bw * p:
            b0, b1 = max(iv - 2, 0), min(iv + 3, bh)
            a0, a1 = max(iu - 2, 0), min(iu + 3, bw)
            small = cv2.resize(self.mean[b0 * p:b1 * p, a0 * p:a1 * p], (a1 - a0, b1 - b0),
                               interpolation=cv2.INTER_AREA)
        else:
            small = self._texture.get("grid")
            if small is None:
                small = self._texture["grid"] = cv2.resize(self.mean, (bw, bh), interpolation=cv2.INTER_AREA)
            b0, a0 = 0, 0
        # the Laplacian at the 3 x 3 blocks sees their neighbours only, all in ``small``
        lap = cv2.Laplacian(small, cv2.CV_32F, ksize=1, borderType=cv2.BORDER_REPLICATE)
        win = lap[max(iv - 1, 0) - b0:min(iv + 2, bh) - b0, max(iu - 1, 0) - a0:min(iu + 2, bw) - a0]
        return float(np.abs(win).max())

    def filtered_sigma(self, u: float, v: float) -> float:
        """Deviation (DN) of the filtered residual at pixel (u, v) (its cell's own)."""
        assert self.var is not None
        return math.sqrt(max(float(self.var[self._cell(u, v)]), self._floor_var()))

    def spread_sigma(self, u: float, v: float) -> float:
        """Filtered-residual deviation (DN) at (u, v) spread over the neighbouring cells:
        what the significance is measured against."""
        spread = self.var if self._spread is None else self._spread
        assert spread is not None
        return math.sqrt(float(spread[self._cell(u, v)]))

    def pixel_sigma(self, u: float, v: float) -> float:
        """Per-pixel deviation (DN) of the residual at (u, v), assuming white noise."""
        return self.filtered_sigma(u, v) / math.sqrt(FILTER_VARIANCE_GAIN)
