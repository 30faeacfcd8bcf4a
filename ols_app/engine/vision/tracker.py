"""Long-term tracker of one target in the spirit of TLD (tracking-learning-detection).

Three sources of evidence, one integrator:

- **Short-term tracker** (extended targets): forward-backward pyramidal Lucas-Kanade on a
  grid of points in the box; points with a large forward-backward error or a poor NCC
  between their neighbourhoods in the two frames are dropped, and of the rest those that
  move against the background (ego-motion) when enough do, since a loose box also holds
  scenery; their median moves the box, the median ratio of their pairwise distances
  scales it (damped).
- **Detector**: template NCC (``cv2.matchTemplate``) over a search region, candidates
  verified by the nearest-neighbour classifier of an :class:`AppearanceModel` that learns
  positive and negative patches while tracking (P-N learning). It vetoes a drifting
  short-term track and re-finds the target after loss, occlusion or a scene cut.
- **Motion model**: a constant-velocity Kalman filter in pixels; a homography from the
  pan-tilt unit's known motion (previous frame -> this frame) moves the state with the
  background. For targets too small for appearance (point mode: a few px) it carries the
  track and a local blob search (morphological top-hat, which ignores edges and anything
  wider than the target, then a matched filter) measures the sub-pixel centroid near the
  prediction. With the camera's motion given, a point target that moves against the sky
  is measured against the sky behind it (recent frames warped by that motion, in which it
  was elsewhere): a 2 px dot in front of textured clouds looks, frame by frame, like any
  dark gap between bright puffs, but only it moves against them.

At ``init`` the box is probed for the object it was drawn round (top-hat and black-hat,
the compact blob nearest its centre that stands out from all round it): its polarity, its
tight extent (flow and appearance then work on the object, not on the sky a loose box
holds; the reported box keeps the user's looseness) and whether it is a point target.

The reported centre is the filter's posterior and ``sigma_px`` its 1-sigma per axis, so it
is as honest as the measurement sigmas: centroid noise propagated from the image noise
(and the sky's structure round the blob) in point mode, the spread of the surviving flow
vectors for extended targets; the process noise adapts to the innovations.

States: TRACKING (a measurement this frame, or coasting up to ``max_coast_frames`` on the
motion model with decaying confidence), LOST (no box), REACQUIRED (the first frame found
again after LOST).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import Enum

import cv2
import numpy as np
from numpy.typing import NDArray

from ols_app.engine.vision.appearance import (
    AppearanceModel, crop_padded, normalise, peaks, resample_patch, resample_patch_rect, to_uint8,
)
from ols_app.engine.vision.egomotion import check_homography, warped_median
from ols_app.engine.vision.errors import VisionError
from ols_app.engine.vision.image import as_gray, default_noise_floor
from ols_app.engine.vision.labels import Box, iou

__all__ = ["TrackState", "TrackResult", "TrackerConfig", "LongTermTracker"]


# point mode: the sky kept round the target in each recent frame, px either side; a
# search wider than this (long lost) goes without the sky behind it
HISTORY_HALF_PX = 128
# ... and frames from before the camera turned faster than this (px per frame, the servo
# centring a fresh lock or a slew) are not used: a following servo turns a few px a frame
MAX_TURN_PX = 12.0
# a gap of more frames than this (a stall) is carried as this many: beyond it the motion
# model's guess is worth no more than the search it widens to
MAX_FRAME_STEP = 8


class TrackState(str, Enum):
    TRACKING = "TRACKING"
    LOST = "LOST"
    REACQUIRED = "REACQUIRED"


@dataclass(frozen=True)
class TrackResult:
    """One frame's answer. ``box`` (x, y, w, h) px and centre (u, v) in OpenCV pixels;
    ``sigma_px`` 1-sigma of each centre coordinate; ``box`` None when LOST (u, v then the
    motion model's guess, NaN if it has none)."""

    frame: int
    box: Box | None
    u: float
    v: float
    sigma_px: float
    confidence: float
    state: TrackState


@dataclass
class TrackerConfig:
    """Tuning of :class:`LongTermTracker` (pixels, frames, noise sigmas). The defaults are
    those the tracker bench and the tests run with."""

    # mode: targets whose visible extent is under this are tracked as points
    point_target_px: float = 12.0
    # motion model
    max_coast_frames: int = 3         # frames carried on the motion model before LOST
    accel_sigma_px: float = 0.1       # process noise, px/frame^2 ...
    accel_size_fraction: float = 0.02 # ... plus this fraction of the target size (adapts upward)
    gate_sigmas: float = 4.0          # gating radius in predicted sigmas
    # short-term tracker (extended targets)
    grid: int = 10                    # grid x grid points in the box
    lk_window: int = 9                # Lucas-Kanade window, px (odd)
    lk_levels: int = 2                # pyramid levels above the image
    fb_max_px: float = 1.0            # points with a forward-backward error above max(this, median) are dropped
    fb_fail_fraction: float = 0.25    # median FB error above this x box size: the short-term tracker failed
    background_motion_px: float = 0.75  # flow this far off the ego-motion marks a point as moving
    min_points: int = 5               # fewer surviving points: the short-term tracker failed
    ncc_patch: int = 7                # neighbourhood (px) compared by NCC for each flow point
    # detector and learning (extended targets): NCC to the nearest positive patch ...
    valid_ncc: float = 0.5            # ... a tracked box needs to be trusted
    detect_ncc: float = 0.65          # ... a detection needs to take over from the short-term tracker
    reacquire_ncc: float = 0.75       # ... or to re-acquire a lost target
    learn_ncc: float = 0.6            # ... for the frame to teach the model
    negative_margin: float = 0.05     # and a detection this much closer to a positive than to a negative
    lost_growth: float = 1.6          # while lost, the search radius grows by this factor a frame
    max_search_area: int = 250_000    # px; larger searches run on a downscaled image
    patch_size: int = 15              # side of the normalised patches, px
    max_positives: int = 40
    max_negatives: int = 60
    # point targets: matched-filter peak significance (noise sigmas) ...
    point_min_score: float = 4.0      # ... near the prediction
    point_reacquire_score: float = 5.5  # ... once lost, where the search is wider
    point_sigma_floor_px: float = 0.08  # centroid error not explained by noise (sampling, PSF)
    point_max_sigma_px: float = 1.0   # a candidate whose centroid is vaguer than this is no point
    point_isolation_sigma: float = 0.5  # after a gap a point must stand out from all round it by
                                      # this many noise sigmas (not just from a cloud on one side)
    point_flux_ratio: float = 2.5     # a candidate's flux within this factor of the target's ...
    point_flux_ratio_unsure: float = 1.8  # ... and this after a gap (coasting or lost)
    point_reacquire_ncc: float = 0.4  # NCC to the target's mean residual blob a re-found point
    point_far_ncc: float = 0.6        # needs (sky removed, so clouds behind do not matter); far off
    point_far_flux_ratio: float = 4.0 # flux ratio allowed for a find far from the prediction
    point_far_after_frames: int = 8   # a point is looked for beyond the motion model's reach after
                                      # this many lost frames (before, an occlusion is likelier) ...
    point_confirm_frames: int = 4     # ... and must be seen this many frames running, moving steadily
    point_lost_growth_px: float = 8.0 # while lost, the point search reaches this much farther a frame
    point_max_search_px: float = 250.0  # ... up to this radius
    point_history_frames: int = 16    # frames kept to see the sky behind a moving point target
                                      # (0: never; needs the camera's motion, homographies)
    point_background_frames: int = 5  # ... of which at most this many, the target clear of the
                                      # place it is sought, make its background (at least 3)
    # images
    noise_floor_dn: float | None = None  # least image noise assumed, DN (compressed video has flat
                                      # skies); None: twice image.default_noise_floor of the dtype

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None and f.name == "noise_floor_dn":
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise VisionError(f"TrackerConfig.{f.name} must be a finite number, got {value!r}")
            if value < 0 or (value == 0 and f.name not in ("max_coast_frames", "point_history_frames")):
                raise VisionError(f"TrackerConfig.{f.name} must be positive, got {value!r}")
        if self.point_background_frames < 3:
            raise VisionError("TrackerConfig.point_background_frames must be at least 3 (a median)")
        if self.lk_window % 2 == 0 or self.grid < 2 or self.patch_size < 4:
            raise VisionError("TrackerConfig: lk_window must be odd, grid >= 2 and patch_size >= 4")


# ---------------------------------------------------------------------- helpers
def _as_gray(image) -> NDArray:
    img = as_gray(image)
    if img.ndim != 2 or min(img.shape) < 2:
        raise VisionError(f"image must be at least 2 x 2 pixels, got shape {img.shape}")
    return img


def _to_u8(*crops: NDArray) -> list[NDArray]:
    """Crops as uint8 with ONE gain/offset for all (LK needs 8-bit, and the same map in both frames)."""
    if all(c.dtype == np.uint8 for c in crops):
        return list(crops)
    lo = min(float(np.percentile(c, 0.5)) for c in crops)
    hi = max(float(np.percentile(c, 99.5)) for c in crops)
    g = 255.0 / max(hi - lo, 1e-6)
    return [np.clip((c.astype(np.float32) - lo) * g, 0, 255).astype(np.uint8) for c in crops]


def _apply_h(h: NDArray, u: float, v: float) -> tuple[float, float]:
    p = h @ np.array([u, v, 1.0])
    return float(p[0] / p[2]), float(p[1] / p[2])


def _h_jacobian(h: NDArray, u: float, v: float) -> NDArray:
    p = h @ np.array([u, v, 1.0])
    w = p[2]
    return np.array([[h[0, 0] * w - p[0] * h[2, 0], h[0, 1] * w - p[0] * h[2, 1]],
                     [h[1, 0] * w - p[1] * h[2, 0], h[1, 1] * w - p[1] * h[2, 1]]]) / (w * w)


def _check_homography(h) -> NDArray | None:
    return None if h is None else check_homography(h)


def _object_mask(sig: NDArray, min_sigma: float = 4.0) -> tuple[NDArray, float, bool]:
    """Pixels of the object in a box's significance map (noise sigmas), its peak, and
    whether it stays clear of the box's border.

    Pixels above ``min_sigma`` and a fifth of the peak, joined across one-pixel gaps. The
    box was drawn around the target, so its parts reach into the box's central half; of
    those parts the ones with at least a tenth of the heaviest one's weight are kept
    (a cloud or the horizon entering from the side is not what the box was drawn around).
    """
    peak = float(sig.max()) if sig.size else 0.0
    empty = np.zeros(sig.shape, bool)
    if peak < min_sigma:
        return empty, peak, False
    mask = (sig >= max(min_sigma, 0.2 * peak)).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    n_lab, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n_lab <= 1:
        return empty, 0.0, False
    h, w = mask.shape
    central = np.zeros(mask.shape, bool)
    central[h // 4:h - h // 4 or h, w // 4:w - w // 4 or w] = True
    weights = np.zeros(n_lab - 1)
    reach = np.zeros(n_lab - 1, bool)
    for k in range(1, n_lab):
        part = lab == k
        weights[k - 1] = float(sig[part].sum())
        reach[k - 1] = bool((part & central).any())
    if not reach.any():
        return empty, 0.0, False
    weights = np.where(reach, weights, 0.0)
    keep = [k + 1 for k in range(n_lab - 1) if weights[k] > 0 and weights[k] >= 0.1 * weights.max()]
    sel = np.isin(lab, keep)
    ys, xs = np.nonzero(sel)
    clear = bool(xs.min() > 0 and ys.min() > 0 and xs.max() < w - 1 and ys.max() < h - 1)
    return sel, float(sig[sel].max()), clear


def _core_shape(resp: NDArray, spread: float) -> tuple[bool, float, tuple[int, int], float]:
    """Whether the half-maximum core round the centre-weighted peak of a box's response is
    blob-like (not spanning the box, not elongated beyond 6:1), that weighted peak, where,
    and the core's extent (px)."""
    h, w = resp.shape
    yy, xx = np.mgrid[0:h, 0:w]
    prior = np.exp(-((xx - (w - 1) / 2) ** 2 + (yy - (h - 1) / 2) ** 2) / (2 * spread * spread))
    weighted = resp * prior
    py, px = np.unravel_index(int(np.argmax(weighted)), resp.shape)
    half = (resp >= 0.5 * float(resp[py, px])).astype(np.uint8)
    _, lab = cv2.connectedComponents(half, connectivity=8)
    ys, xs = np.nonzero(lab == lab[py, px])
    spans = (xs.min() == 0 and xs.max() == w - 1) or (ys.min() == 0 and ys.max() == h - 1)
    if len(xs) >= 3:
        cov = np.cov(np.vstack([xs, ys]).astype(float)) + np.eye(2) / 12.0
        ev = np.linalg.eigvalsh(cov)
        elongated = ev[1] > 36.0 * ev[0]  # axes beyond 6:1 (a drone side on is 3-4:1)
    else:
        elongated = False
    extent = float(max(xs.max() - xs.min() + 1, ys.max() - ys.min() + 1))
    return (not spans and not elongated), float(weighted[py, px]), (int(px), int(py)), extent


def _median(a: NDArray, samples: int = 40_000) -> float:
    """Median of a 2-D map, from a regular subsample of about ``samples`` pixels when larger
    (a robust level estimate does not need every pixel of a wide search window)."""
    if a.size > samples:
        k = int(math.ceil(math.sqrt(a.size / samples)))
        a = a[::k, ::k]
    return float(np.median(a))


def _pixel_noise(img: NDArray, floor: float) -> float:
    """Robust image noise sigma, DN: median absolute difference of horizontal neighbours
    (/0.954 for Gaussian noise); clouds and edges in a minority of the pixels do not count."""
    a = np.asarray(img, np.float32)
    if a.shape[1] < 2:
        return floor
    return max(_median(np.abs(np.diff(a, axis=1))) / 0.954, floor)


def _ellipse(d: int) -> NDArray:
    d = max(3, d | 1)
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d))


class _Motion:
    """Constant-velocity Kalman filter on the target centre, px and px/frame.

    The process noise adapts: the normalised innovation squared (NIS, 2 degrees of
    freedom, mean 2 when the model is right) is averaged over recent frames and the
    acceleration variance scaled by it, so a manoeuvring target (or a shaking camera)
    widens the gate and the reported sigma instead of breaking the track.
    """

    def __init__(self, u: float, v: float, sigma: float, vel_sigma: float):
        self.x = np.array([u, v, 0.0, 0.0])
        self.P = np.diag([sigma ** 2, sigma ** 2, vel_sigma ** 2, vel_sigma ** 2])
        self.q_scale = 1.0
        self._nis = 2.0

    def copy(self) -> "_Motion":
        m = _Motion.__new__(_Motion)
        m.x, m.P, m.q_scale, m._nis = self.x.copy(), self.P.copy(), self.q_scale, self._nis
        return m

    def predict(self, h: NDArray | None, accel: float, damping: float = 1.0, steps: int = 1) -> None:
        """Into the next frame given to the tracker, ``steps`` camera frames on (the ones
        between were dropped): ``h`` maps the last frame's pixels to it."""
        if h is not None:
            j = _h_jacobian(h, self.x[0], self.x[1])
            self.x[0], self.x[1] = _apply_h(h, self.x[0], self.x[1])
            self.x[2:] = j @ self.x[2:]
            t = np.zeros((4, 4))
            t[:2, :2] = j
            t[2:, 2:] = j
            self.P = t @ self.P @ t.T
        n = max(int(steps), 1)
        f = np.eye(4)
        f[0, 2] = f[1, 3] = float(sum(damping ** k for k in range(n)))
        f[2, 2] = f[3, 3] = damping ** n
        q1 = self.q_scale * accel ** 2 * np.array([[0.25 * n ** 4, 0.5 * n ** 3], [0.5 * n ** 3, float(n * n)]])
        q = np.zeros((4, 4))
        q[np.ix_([0, 2], [0, 2])] = q1
        q[np.ix_([1, 3], [1, 3])] = q1
        self.x = f @ self.x
        self.P = f @ self.P @ f.T + q

    def innovation(self, z: NDArray, r: float, floor: float = 0.0) -> tuple[NDArray, NDArray]:
        """Innovation and its covariance (``floor`` px added in quadrature, for gating only)."""
        return z - self.x[:2], self.P[:2, :2] + np.eye(2) * (r * r + floor * floor)

    def mahalanobis2(self, z: NDArray, r: float, floor: float = 0.0) -> float:
        d, s = self.innovation(z, r, floor)
        return float(d @ np.linalg.solve(s, d))

    def update(self, z: NDArray, r: float) -> None:
        d, s = self.innovation(z, r)
        nis = float(d @ np.linalg.solve(s, d))
        self._nis = 0.85 * self._nis + 0.15 * min(nis, 50.0)
        self.q_scale = float(np.clip(self.q_scale * (self._nis / 2.0) ** 0.3, 1.0, 36.0))
        k = self.P[:, :2] @ np.linalg.inv(s)
        self.x = self.x + k @ d
        hm = np.zeros((2, 4))
        hm[0, 0] = hm[1, 1] = 1.0
        self.P = (np.eye(4) - k @ hm) @ self.P
        self.P = 0.5 * (self.P + self.P.T)

    @property
    def sigma(self) -> float:
        return math.sqrt(max(0.5 * (self.P[0, 0] + self.P[1, 1]), 0.0))


@dataclass
class _Candidate:
    box: Box
    sr: float     # relative similarity, ranks candidates
    ncc_p: float  # NCC to the nearest positive
    ncc_n: float  # NCC to the nearest negative (-1 without negatives)


@dataclass
class _Measurement:
    box: Box
    u: float
    v: float
    sigma: float
    conf: float
    source: str  # "flow", "detector", "point"


# ---------------------------------------------------------------------- tracker
class LongTermTracker:
    """Track one target through a video: see the module docstring."""

    def __init__(self, config: TrackerConfig | None = None):
        self.config = config or TrackerConfig()
        self._model: AppearanceModel | None = None
        self._motion: _Motion | None = None
        self._state = TrackState.LOST
        self._last: TrackResult | None = None
        self._frame = -1
        self._shape: tuple[int, int] | None = None
        self._search_region: Box | None = None
        self._size = (0.0, 0.0)          # tracked size w, h (the object, or the box in point mode)
        self._box_scale = (1.0, 1.0)     # reported box / tracked size (a loose box stays loose)
        self._point = False               # point mode (too small for appearance)
        self._target_px = 0.0             # visible extent, px
        self._polarity = 0
        self._flux = 0.0                  # point mode: running flux of the blob, DN px
        self._score_mean = 0.0            # point mode: running significance of the blob
        self._peak = 0.0                  # point mode: running matched-filter peak above the median
        self._prev: NDArray | None = None  # previous grey frame
        self._coast = 0
        self._lost_frames = 0
        self._learn_tick = 0
        self._template: NDArray | None = None  # latest trusted image-scale patch
        self._noise_floor = 1.0
        self._tentative: list[dict] = []     # point mode: far re-acquisitions awaiting confirmation
        self._restart_velocity: tuple[float, float] | None = None
        self._speed_before_loss = 0.0
        self._blob: NDArray | None = None    # point mode: mean residual patch of the target ...
        self._blob_sky: NDArray | None = None  # ... and against the sky behind it (another shape)
        self._ego = False                    # updates come with the camera's own motion (homographies)
        # point mode: the sky round the target in recent frames (the sky behind a moving
        # target, see _sky_behind): (patch, homography from the patch's pixels to the
        # latest frame's, frame number, the target's place in the patch or None if lost,
        # whether the camera has turned slowly enough since for the homography to hold)
        self._history: list[tuple[NDArray, NDArray, int, tuple[float, float] | None, bool]] = []

    # ------------------------------------------------------------------ properties
    @property
    def state(self) -> TrackState:
        return self._state

    @property
    def last(self) -> TrackResult | None:
        return self._last

    @property
    def search_region(self) -> Box | None:
        return self._search_region

    @search_region.setter
    def search_region(self, region: Box | None) -> None:
        if region is None:
            self._search_region = None
            return
        vals = tuple(float(v) for v in region)
        if len(vals) != 4 or not all(math.isfinite(v) for v in vals) or vals[2] <= 0 or vals[3] <= 0:
            raise VisionError(f"search_region must be (x, y, w, h) with positive w, h, got {region!r}")
        self._search_region = vals  # type: ignore[assignment]

    @property
    def point_mode(self) -> bool:
        """True when the target is tracked as a point (too small for appearance)."""
        return self._point

    # ------------------------------------------------------------------ set-up
    def init(self, image, box: Box, frame: int = 0, polarity: int | None = None,
             point_px: float | None = None) -> TrackResult:
        """Start tracking the target inside ``box`` (x, y, w, h px, ours) of ``image``.

        What a detection already knows about the target may be given: ``polarity`` -1 for
        a target darker than the sky, +1 brighter; ``point_px`` its size when it is a point
        target (under ``point_target_px``), centred in the box. Otherwise the box's content
        decides (sky structure in the box can mislead that: a dark lane beside a dark dot)."""
        gray = _as_gray(image)
        H, W = gray.shape
        try:
            x, y, w, h = (float(b) for b in box)
        except (TypeError, ValueError):
            raise VisionError(f"box must be four numbers (x, y, w, h), got {box!r}") from None
        if not all(math.isfinite(t) for t in (x, y, w, h)) or w <= 0 or h <= 0:
            raise VisionError(f"box must be finite with positive width and height, got {box!r}")
        if x < -0.5 or y < -0.5 or x + w > W - 0.5 + 1e-6 or y + h > H - 0.5 + 1e-6:
            raise VisionError(f"box {tuple(round(t, 2) for t in (x, y, w, h))} lies outside the {W}x{H} frame "
                              f"(x, y must be >= -0.5 and x + w <= {W - 0.5}, y + h <= {H - 0.5})")
        if float(np.ptp(gray)) == 0.0:
            raise VisionError("image is blank (every pixel has the same value): nothing to track")
        if polarity not in (None, -1, 1):
            raise VisionError(f"polarity must be -1 (dark), +1 (bright) or None, got {polarity!r}")
        if point_px is not None and not (math.isfinite(point_px) and 0 < point_px):
            raise VisionError(f"point_px must be a positive size in px, got {point_px!r}")
        self._shape = (H, W)
        self._frame = int(frame)
        self._set_noise_floor(gray)
        self._polarity, tight, (bu, bv), core = self._probe_target(gray, (x, y, w, h), polarity)
        # a point target: small, or a compact core whose outline grew on sky clutter
        pt = self.config.point_target_px
        extent = max(tight[2], tight[3])
        self._point = extent < pt or (core <= 0.7 * pt and extent < 1.5 * pt)
        self._target_px = core if self._point else max(tight[2], tight[3])
        if point_px is not None and point_px < pt:
            self._point, self._target_px = True, max(float(point_px), 1.0)
            bu, bv = x + w / 2, y + h / 2
        if self._point:
            # track the blob's centroid; the box keeps the size the user drew
            cu, cv_ = bu, bv
            self._size = (w, h)
            self._box_scale = (1.0, 1.0)
        else:
            # appearance and flow on the object itself, not on the scenery a loose box holds
            cu, cv_ = tight[0] + tight[2] / 2, tight[1] + tight[3] / 2
            self._size = (tight[2], tight[3])
            self._box_scale = (w / tight[2], h / tight[3])
        tw, th = self._size
        self._motion = _Motion(cu, cv_, 0.5 if self._point else 0.25 * min(tw, th) ** 0.5,
                               max(2.0, 0.2 * max(tw, th)))
        box0 = (cu - tw / 2, cv_ - th / 2, tw, th)
        self._model = AppearanceModel.from_image(gray, self._model_box(box0), self._polarity,
                                                 patch_size=self.config.patch_size,
                                                 max_positives=self.config.max_positives,
                                                 max_negatives=self.config.max_negatives,
                                                 extent_px=self._target_px)
        self._template = None
        self._learn_initial(gray, box0)
        if self._point:
            self._flux = self._score_mean = self._peak = 0.0
            self._blob = self._blob_sky = None
            m = self._point_measure(gray, radius=2.0 + 0.5 * self._target_px, first=True)
            if m is not None:
                self._motion = _Motion(m.u, m.v, m.sigma, max(2.0, 0.2 * max(w, h)))
        self._prev = gray
        self._coast = self._lost_frames = 0
        self._state = TrackState.TRACKING
        self._last = self._result(self._out_box(), 1.0, TrackState.TRACKING)
        self._history = []
        self._remember(gray)
        return self._last

    @classmethod
    def from_appearance(cls, model: AppearanceModel, config: TrackerConfig | None = None) -> "LongTermTracker":
        """A tracker that knows what the target looks like but not where it is: it starts LOST
        and searches every frame (inside ``search_region`` if set) until it finds it."""
        if not isinstance(model, AppearanceModel):
            raise VisionError(f"from_appearance needs an AppearanceModel, got {type(model).__name__}")
        t = cls(config)
        t._model = AppearanceModel.from_bytes(model.to_bytes())
        t._size = model.size
        t._polarity = model.polarity
        t._target_px = model.extent_px
        t._point = model.extent_px < t.config.point_target_px
        return t

    def appearance(self) -> AppearanceModel:
        """A snapshot of the learnt appearance model (serialise it with ``to_bytes``)."""
        if self._model is None:
            raise VisionError("the tracker has no appearance model yet: call init first")
        return AppearanceModel.from_bytes(self._model.to_bytes())

    def predict(self, homography=None) -> tuple[float, float]:
        """Where the motion model expects the target in the next frame (u, v px); no state change."""
        if self._motion is None:
            return (math.nan, math.nan)
        m = self._motion.copy()
        m.predict(_check_homography(homography), self._accel())
        return (float(m.x[0]), float(m.x[1]))

    # ------------------------------------------------------------------ per frame
    def update(self, image, homography=None, frame: int | None = None) -> TrackResult:
        """Track into the next frame. ``homography`` maps the previous frame's pixels to this
        frame's (pan-tilt motion), or None for a still camera. ``frame``: the camera's frame
        number (as given to init); a jump over frames the caller dropped carries the motion
        model that many frames on (a loaded station skips some), else one frame is assumed."""
        if self._model is None:
            raise VisionError("update before init: call init(image, box) or from_appearance first")
        gray = _as_gray(image)
        if self._shape is not None and gray.shape != self._shape:
            raise VisionError(f"frame size changed from {self._shape[1]}x{self._shape[0]} to "
                              f"{gray.shape[1]}x{gray.shape[0]}")
        if self._shape is None:
            self._set_noise_floor(gray)
        self._shape = gray.shape
        hmat = _check_homography(homography)
        self._ego = self._ego or hmat is not None
        steps = 1 if frame is None else min(max(int(frame) - self._frame, 1), MAX_FRAME_STEP)
        self._frame = self._frame + 1 if frame is None else int(frame)
        was_lost = self._state == TrackState.LOST
        if self._motion is not None:
            # a point target keeps its course through a gap (an occlusion), for a while; an
            # extended one, re-found by appearance, is searched for where it was last seen
            if self._point:
                damping = 1.0 if self._lost_frames < 12 else 0.9
            else:
                damping = 0.8 if (was_lost or self._coast > 0) else 1.0
            self._motion.predict(hmat, self._accel(), damping, steps)
        if self._history:
            move = np.eye(3) if hmat is None else hmat
            # a fast turn (the servo centring a fresh lock, a slew) is registered only as
            # well as the unit's angles are timed against the exposures: a few px off is
            # nothing to the prediction but leaves cloud edges, and the target's own
            # image, in the sky behind. Frames from before such a turn are not used.
            cx, cy = gray.shape[1] / 2.0, gray.shape[0] / 2.0
            turn = math.hypot(*(np.subtract(_apply_h(move, cx, cy), (cx, cy)))) / steps
            fast = turn > MAX_TURN_PX
            self._history = [(g, move @ hm, f, place, ok and not fast) for g, hm, f, place, ok in self._history]
        meas = self._measure(gray, hmat, was_lost)
        self._prev = gray
        result = self._conclude(meas, was_lost)
        self._remember(gray)
        return result

    def _conclude(self, meas: _Measurement | None, was_lost: bool) -> TrackResult:
        """The motion model and the state after this frame's measurement (or its lack)."""
        if meas is not None:
            restart = self._restart_velocity
            self._restart_velocity = None
            if self._motion is None or restart is not None or (was_lost and self._lost_frames > 0 and (
                    self._motion.mahalanobis2(np.array([meas.u, meas.v]), meas.sigma) > 25.0)):
                # re-found far from the coasting guess: restart the motion model there
                self._motion = _Motion(meas.u, meas.v, meas.sigma, max(2.0, 0.2 * max(self._size)))
                if restart is not None:
                    self._motion.x[2:] = restart
            else:
                self._motion.update(np.array([meas.u, meas.v]), meas.sigma)
            self._tentative = []
            self._size = (meas.box[2], meas.box[3])
            self._coast = 0
            self._lost_frames = 0
            state = TrackState.REACQUIRED if was_lost else TrackState.TRACKING
            self._state = state
            self._last = self._result(self._out_box(), meas.conf, state)
            return self._last
        # no measurement: coast on the motion model, then declare the target lost
        self._coast += 1
        if not was_lost and self._coast <= self.config.max_coast_frames and self._motion is not None:
            conf = (self._last.confidence if self._last else 0.5) * 0.6
            self._last = self._result(self._out_box(), conf, TrackState.TRACKING)
            return self._last
        if self._state != TrackState.LOST and self._motion is not None:
            self._speed_before_loss = float(np.hypot(*self._motion.x[2:]))
        self._state = TrackState.LOST
        self._lost_frames += 1
        self._last = self._result(None, 0.0, TrackState.LOST)
        return self._last

    # ------------------------------------------------------------------ internals
    def _remember(self, gray: NDArray) -> None:
        """Keep the sky round the target in this frame (a copy: callers may reuse their
        buffers), the frame's number and the target's place in it (the motion model's
        estimate, None when lost), for the sky behind a point target."""
        n = self.config.point_history_frames
        if not self._point or n <= 0 or self._motion is None:
            self._history = []
            return
        u, v = float(self._motion.x[0]), float(self._motion.x[1])
        k = HISTORY_HALF_PX
        x0, y0 = int(round(u)) - k, int(round(v)) - k
        place = None if self._state == TrackState.LOST else (u - x0, v - y0)  # patch px
        # the oldest patch's buffer is reused
        old = self._history.pop(0)[0] if len(self._history) >= n else None
        keep = old if old is not None and old.dtype == gray.dtype else np.empty((2 * k + 1, 2 * k + 1), gray.dtype)
        np.copyto(keep, crop_padded(gray, x0, y0, 2 * k + 1, 2 * k + 1))
        # the homography from the patch's pixels to the latest frame's
        to_frame = np.array([[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])
        self._history.append((keep, to_frame, self._frame, place, True))

    def _sky_behind(self, x0: int, y0: int, w: int, h: int, pu: float, pv: float, ext: float
                    ) -> NDArray | None:
        """The sky behind a moving point target in the window (x0, y0, w, h) of this frame:
        the median of recent frames, each warped by the camera's motion since, in which the
        target was well clear of where it is sought. Tracking, that is where it was in each
        against the prediction (pu, pv); lost, frames old enough for it to have moved clear
        at its speed against the sky before the loss. None when the camera's motion is not
        given or too few frames qualify (a target holding still against the sky, or a
        search wider than the patches kept).

        Cloud texture moves with the sky, the target does not: the difference from this
        background leaves the target and the noise, where a single frame's morphology also
        keeps every dark gap between bright puffs the size of the target."""
        if not self._ego or len(self._history) < 3:
            return None
        clear = ext + 2.0
        lost = self._lost_frames > 0
        min_age = math.ceil(clear / self._speed_before_loss) if self._speed_before_loss > 0.25 else math.inf
        shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])

        def clear_of_it():  # the kept patches in which the target was elsewhere, newest first
            for g, hm, frame, place, registered in reversed(self._history):
                if not registered:
                    return  # it and all before it are from before a fast turn
                if lost:
                    ok = self._frame - frame >= min_age
                else:
                    ok = place is not None and math.hypot(*np.subtract(_apply_h(hm, *place), (pu, pv))) >= clear
                if ok:
                    yield g, shift @ hm  # patch -> window

        return warped_median(clear_of_it(), (h, w), max_frames=self.config.point_background_frames)

    def _set_noise_floor(self, gray: NDArray) -> None:
        c = self.config
        self._noise_floor = float(c.noise_floor_dn if c.noise_floor_dn is not None
                                  else 2.0 * default_noise_floor(gray.dtype))

    def _out_box(self) -> Box:
        """The reported box: centred on the estimate, as loose as the box the user drew."""
        u, v = (float(t) for t in self._motion.x[:2])
        w, h = self._size[0] * self._box_scale[0], self._size[1] * self._box_scale[1]
        return (u - w / 2, v - h / 2, w, h)

    def _accel(self) -> float:
        return self.config.accel_sigma_px + self.config.accel_size_fraction * max(self._target_px, 1.0)

    def _result(self, box: Box | None, conf: float, state: TrackState) -> TrackResult:
        if self._motion is None:
            return TrackResult(self._frame, None, math.nan, math.nan, math.nan, 0.0, state)
        u, v = (float(t) for t in self._motion.x[:2])
        return TrackResult(self._frame, None if box is None else tuple(float(t) for t in box), u, v,
                           self._motion.sigma, float(np.clip(conf, 0.0, 1.0)), state)

    def _model_box(self, box: Box) -> Box:
        """The patch the appearance model sees: the box, grown to at least 9 px for points."""
        x, y, w, h = box
        if not self._point:
            return box
        s = max(9.0, 2.0 * self._target_px + 4.0)
        ww, hh = max(w, s), max(h, s)
        return (x + w / 2 - ww / 2, y + h / 2 - hh / 2, ww, hh)

    def _probe_target(self, gray: NDArray, box: Box, polarity: int | None = None
                      ) -> tuple[int, Box, tuple[float, float], float]:
        """Polarity, tight box, centroid and core size (px, above half the peak) of the object
        inside a (possibly loose) ``box``.

        Top-hat and black-hat with an element larger than the box keep what stands out from
        the local background; pixels above 4 noise sigmas (and a fifth of the peak) inside
        the box, joined across small gaps, outline the object. Without a significant object
        the whole box is the target.
        """
        x, y, w, h = box
        d = int(math.ceil(max(w, h))) + 2
        x0, y0 = int(math.floor(x)) - d, int(math.floor(y)) - d
        cw, ch = int(math.ceil(w)) + 2 * d + 1, int(math.ceil(h)) + 2 * d + 1
        crop = crop_padded(gray, x0, y0, cw, ch).astype(np.float32)
        se = _ellipse(d)
        bright = cv2.morphologyEx(crop, cv2.MORPH_TOPHAT, se)
        dark = cv2.morphologyEx(crop, cv2.MORPH_BLACKHAT, se)
        ix0, iy0 = int(round(x + 0.5)) - x0, int(round(y + 0.5)) - y0
        ix1, iy1 = ix0 + max(1, int(round(w))), iy0 + max(1, int(round(h)))
        noise = _pixel_noise(crop, self._noise_floor)
        # a light matched filter (Gaussian, 1 px) lifts faint points above the noise; its
        # noise is the pixel noise / (2 sqrt(pi) sigma)
        bright = cv2.GaussianBlur(bright, (0, 0), 1.0)
        dark = cv2.GaussianBlur(dark, (0, 0), 1.0)
        bright -= float(np.median(bright))
        dark -= float(np.median(dark))
        noise *= 1.0 / (2.0 * math.sqrt(math.pi))
        # sky clutter the blur does not average out counts as noise too
        nb = nd = noise
        ib, idk = bright[iy0:iy1, ix0:ix1] / nb, dark[iy0:iy1, ix0:ix1] / nd
        sel_b, pk_b, clear_b = _object_mask(ib)
        sel_d, pk_d, clear_d = _object_mask(idk)
        # a compact object standing out from all round it and clear of the border beats a
        # stronger response that fills the box, enters it from the side or runs across it
        # (next to a bright cloud the sky along its edge looks like a dark lane)
        raw_noise = noise * 2.0 * math.sqrt(math.pi)

        def key(sel: NDArray, resp: NDArray, clear: bool, polarity: int) -> float:
            """The polarity's centre-weighted peak, discounted for each sign of clutter."""
            if not sel.any():
                return 0.0
            core, peak, (px, py), extent = _core_shape(np.clip(resp, 0.0, None) * sel, max(w, h) / 4.0)
            # darker (brighter) than ALL round it, not just than a cloud beside it
            alone = self._isolation(crop, px + ix0, py + iy0, extent, polarity) >= 0.5 * raw_noise
            return peak * (1.0 if sel.mean() < 0.6 and core else 0.3) * (1.0 if alone else 0.3) * (
                1.0 if clear else 0.7)

        if polarity is not None:  # known: the other polarity's response is sky, not target
            pol = polarity
            if pol > 0:
                sel_d = np.zeros_like(sel_d)
            else:
                sel_b = np.zeros_like(sel_b)
        else:
            pol = 1 if key(sel_b, ib, clear_b, 1) >= key(sel_d, idk, clear_d, -1) else -1
        if not (sel_b.any() or sel_d.any()):  # nothing stands out: the box is the target
            return pol, box, (x + w / 2, y + h / 2), max(w, h)
        # both polarities outline the object (a drone has bright and dark parts)
        sig = np.maximum(ib, idk)
        sel_own, sel_other = (sel_b, sel_d) if pol > 0 else (sel_d, sel_b)
        pk_own, pk_other = (pk_b, pk_d) if pol > 0 else (pk_d, pk_b)
        sel = sel_own
        if sel_other.any() and sel_other.mean() < 0.6 and pk_other >= 0.5 * pk_own:
            # the other polarity's parts that touch the object (a drone's bright body and
            # dark rotors), not a brighter patch of sky elsewhere in the box
            near = cv2.dilate(sel_own.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
            n_lab, lab = cv2.connectedComponents(sel_other.astype(np.uint8), connectivity=8)
            own_area = int(sel_own.sum())
            touching = [k for k in range(1, n_lab)
                        if (near & (lab == k)).any() and int((lab == k).sum()) <= 2 * own_area]
            sel = sel_own | np.isin(lab, touching)
        ys, xs = np.nonzero(sel)
        margin = 1.0
        tx0 = xs.min() + ix0 + x0 - 0.5 - margin
        ty0 = ys.min() + iy0 + y0 - 0.5 - margin
        tw = float(xs.max() - xs.min() + 1) + 2 * margin
        th = float(ys.max() - ys.min() + 1) + 2 * margin
        # the core: the polarity's own response (point targets are one polarity) above half
        # its peak round the peak nearest the box's centre (the box was drawn around the
        # target; a cloud's hole beside it can be stronger); the centroid is the core's
        own = np.clip(ib if pol > 0 else idk, 0.0, None) * sel_own
        if not own.any():
            own = np.clip(sig, 0.0, None) * sel
        yy, xx = np.mgrid[0:own.shape[0], 0:own.shape[1]]
        spread = max(w, h) / 4.0
        prior = np.exp(-((xx - (own.shape[1] - 1) / 2) ** 2 + (yy - (own.shape[0] - 1) / 2) ** 2)
                       / (2 * spread * spread))
        py, px = np.unravel_index(int(np.argmax(own * prior)), own.shape)
        half = (own >= 0.5 * float(own[py, px])).astype(np.uint8)
        _, hl = cv2.connectedComponents(half, connectivity=8)
        part = hl == hl[py, px]
        cy, cx = np.nonzero(part)
        core = float(max(cx.max() - cx.min() + 1, cy.max() - cy.min() + 1))
        wts = own * cv2.dilate(part.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        tot = float(wts.sum())
        cu = float((wts * xx).sum() / tot) + ix0 + x0
        cv_ = float((wts * yy).sum() / tot) + iy0 + y0
        return pol, (float(tx0), float(ty0), tw, th), (cu, cv_), core

    # ---------------------------------------------------------------- measuring
    def _measure(self, gray: NDArray, hmat: NDArray | None, was_lost: bool) -> _Measurement | None:
        if self._point:
            if self._motion is None:
                return self._global_search(gray)
            radius = self._gate_radius(was_lost)
            return self._point_measure(gray, radius, hmat=hmat)
        flow = None
        if not was_lost and self._prev is not None and self._motion is not None:
            flow = self._median_flow(gray, hmat)
        if self._motion is None:
            return self._global_search(gray)
        radius = self._gate_radius(was_lost)
        dets = self._detect(gray, radius, multiscale=was_lost)
        return self._integrate(gray, flow, dets, was_lost)

    def _min_gate(self) -> float:
        """Smallest gate radius, px: real targets jitter (camera shake, turbulence, compression).
        With the pan-tilt unit's motion given (homographies), the camera's own shake is not
        in the image motion, and a small target moves smoothly: a tighter gate keeps cloud
        texture drifting past a 2-3 px target from taking the track over (it did, about
        one frame in five on the default scenario's cued stations)."""
        if self._ego:
            return 1.0 + 0.5 * self._target_px
        return 2.0 + self._target_px

    def _gate_radius(self, was_lost: bool) -> float:
        c = self.config
        sig = math.sqrt(max(np.linalg.eigvalsh(self._motion.P[:2, :2]).max(), 0.0))
        base = c.gate_sigmas * sig
        if self._point:
            base = max(base, self._min_gate())
        else:
            base = max(base, 0.5 * max(self._size))
        H, W = self._shape
        if was_lost and self._point:
            # search beyond the motion model's reach too (a far find needs confirming)
            base += c.point_lost_growth_px * self._lost_frames
            return float(min(base, c.point_max_search_px, max(H, W)))
        if was_lost:
            base *= c.lost_growth ** min(self._lost_frames, 30)
        return float(min(base, max(H, W)))

    # -------- short-term tracker
    def _median_flow(self, gray: NDArray, hmat: NDArray | None) -> _Measurement | None:
        c = self.config
        (pu, pv) = (self._last.u, self._last.v)
        w, h = self._size
        # the previous box's grid of points, in image coordinates
        n = c.grid
        gx = pu - w / 2 + (np.arange(n) + 0.5) * w / n
        gy = pv - h / 2 + (np.arange(n) + 0.5) * h / n
        pts = np.stack(np.meshgrid(gx, gy), -1).reshape(-1, 2)
        pred_u, pred_v = self._motion.x[:2]
        if hmat is not None:  # where the background under each point goes (ego-motion)
            hp = np.column_stack([pts, np.ones(len(pts))]) @ hmat.T
            background = hp[:, :2] / hp[:, 2:]
        else:
            background = pts.copy()
        cu0, cv0 = (_apply_h(hmat, pu, pv) if hmat is not None else (pu, pv))
        guess = background + np.array([pred_u - cu0, pred_v - cv0])
        reach = c.lk_window * (2 ** c.lk_levels) // 2 + 2
        # one region for both frames: covers the old grid and its predicted place
        allp = np.vstack([pts, guess])
        x0 = int(math.floor(allp[:, 0].min())) - reach
        y0 = int(math.floor(allp[:, 1].min())) - reach
        x1 = int(math.ceil(allp[:, 0].max())) + reach
        y1 = int(math.ceil(allp[:, 1].max())) + reach
        if (x1 - x0) * (y1 - y0) > 4 * self._shape[0] * self._shape[1]:
            return None
        a = crop_padded(self._prev, x0, y0, x1 - x0 + 1, y1 - y0 + 1)
        b = crop_padded(gray, x0, y0, x1 - x0 + 1, y1 - y0 + 1)
        a, b = _to_u8(a, b)
        p0 = (pts - [x0, y0]).astype(np.float32).reshape(-1, 1, 2)
        g0 = (guess - [x0, y0]).astype(np.float32).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.03)
        win = (c.lk_window, c.lk_window)
        p1, st1, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, g0.copy(), winSize=win, maxLevel=c.lk_levels,
                                              criteria=crit, flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
                                              minEigThreshold=1e-3)
        p0b, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, p1, p0.copy(), winSize=win, maxLevel=c.lk_levels,
                                               criteria=crit, flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
                                               minEigThreshold=1e-3)
        ok = (st1[:, 0] == 1) & (st2[:, 0] == 1)
        p0, p1, p0b = p0[:, 0], p1[:, 0], p0b[:, 0]
        fb = np.linalg.norm(p0 - p0b, axis=1)
        ok &= np.isfinite(fb)
        if ok.sum() < c.min_points:
            return None
        ncc = self._point_ncc(a, b, p0, p1, c.ncc_patch)
        fb_ok, ncc_ok = fb[ok], ncc[ok]
        med_fb = float(np.median(fb_ok))
        keep = ok & (fb <= max(c.fb_max_px, med_fb)) & (ncc >= min(np.median(ncc_ok), 0.8))
        if keep.sum() < c.min_points:
            return None
        if med_fb > c.fb_fail_fraction * max(min(w, h), 4.0):
            return None
        # The target is what moves unlike the background: when enough points move off the
        # ego-motion (or off zero for a still camera), the rest are background caught in a
        # loose box and would pin the box to the scenery.
        bg_disp = (background - pts).astype(np.float32)
        rel = np.linalg.norm((p1 - p0) - bg_disp, axis=1)
        moving = keep & (rel > c.background_motion_px)
        if moving.sum() >= max(c.min_points, 0.2 * keep.sum()) and moving.sum() < keep.sum():
            mv = np.median((p1 - p0)[moving] - bg_disp[moving], axis=0)
            if np.linalg.norm(mv) > 2 * c.background_motion_px:
                keep = moving
        d = p1[keep] - p0[keep]
        du, dv = np.median(d, axis=0)
        q0, q1 = p0[keep], p1[keep]
        i, j = np.triu_indices(len(q0), 1)
        d0 = np.linalg.norm(q0[i] - q0[j], axis=1)
        d1 = np.linalg.norm(q1[i] - q1[j], axis=1)
        good = d0 > 2.0
        scale = float(np.median(d1[good] / d0[good])) if good.sum() >= 10 else 1.0
        # half the measured change, at most 5 % a frame: median-flow scale is noisy and a
        # drifting size is what loses long tracks
        scale = float(np.clip(scale ** 0.5, 0.95, 1.05))
        nu, nv = pu + float(du), pv + float(dv)
        nw, nh = w * scale, h * scale
        spread = 1.4826 * np.median(np.abs(d - [du, dv]), axis=0)
        sigma = float(math.sqrt(np.mean(spread ** 2) / keep.sum() * (math.pi / 2) + 0.1 ** 2 + (0.02 * min(w, h)) ** 2))
        box = (nu - nw / 2, nv - nh / 2, nw, nh)
        return _Measurement(box, nu, nv, sigma, 0.0, "flow")

    @staticmethod
    def _point_ncc(a: NDArray, b: NDArray, p0: NDArray, p1: NDArray, size: int) -> NDArray:
        """NCC between the size x size neighbourhoods of each point pair (nearest-pixel)."""
        r = size // 2
        off = np.arange(-r, r + 1)
        out = np.full(len(p0), -1.0)

        def gather(img: NDArray, p: NDArray) -> NDArray:
            xi = np.clip(np.rint(p[:, 0]).astype(int)[:, None, None] + off[None, None, :], 0, img.shape[1] - 1)
            yi = np.clip(np.rint(p[:, 1]).astype(int)[:, None, None] + off[None, :, None], 0, img.shape[0] - 1)
            return img[yi, xi].reshape(len(p), -1).astype(np.float32)

        fin = np.all(np.isfinite(p1), axis=1)
        if not fin.any():
            return out
        pa = normalise(gather(a, p0[fin]))
        pb = normalise(gather(b, p1[fin]))
        out[fin] = np.sum(pa * pb, axis=1)
        return out

    # -------- detector
    def _templates(self) -> list[NDArray]:
        w, h = self._size
        tw, th = max(3, int(round(w))), max(3, int(round(h)))
        first = cv2.resize(self._model.reference, (tw, th),
                           interpolation=cv2.INTER_AREA if tw < self._model.reference.shape[1] else cv2.INTER_LINEAR)
        out = [first]
        if self._template is not None:
            last = self._template
            if last.shape != (th, tw):
                last = cv2.resize(last, (tw, th), interpolation=cv2.INTER_LINEAR)
            out.append(last)
        return out

    def _detect(self, gray: NDArray, radius: float, multiscale: bool = False,
                centre: tuple[float, float] | None = None) -> list[_Candidate]:
        """Candidates of the template search around ``centre`` (default: the prediction),
        scored by the classifier, best (relative similarity) first."""
        H, W = gray.shape
        w, h = self._size
        if centre is None:
            centre = (float(self._motion.x[0]), float(self._motion.x[1]))
        cu, cv_ = centre
        rx0 = int(math.floor(cu - radius - w / 2 - 1))
        ry0 = int(math.floor(cv_ - radius - h / 2 - 1))
        rx1 = int(math.ceil(cu + radius + w / 2 + 1))
        ry1 = int(math.ceil(cv_ + radius + h / 2 + 1))
        if self._search_region is not None:
            sx, sy, sw, sh = self._search_region
            rx0, ry0 = max(rx0, int(math.floor(sx))), max(ry0, int(math.floor(sy)))
            rx1, ry1 = min(rx1, int(math.ceil(sx + sw))), min(ry1, int(math.ceil(sy + sh)))
        rx0, ry0, rx1, ry1 = max(rx0, 0), max(ry0, 0), min(rx1, W), min(ry1, H)
        if rx1 - rx0 < w or ry1 - ry0 < h:
            return []
        sub = gray[ry0:ry1, rx0:rx1]
        area = sub.shape[0] * sub.shape[1]
        f = 1.0
        if area > self.config.max_search_area:
            f = min(math.sqrt(self.config.max_search_area / area), 1.0)
            f = max(f, 6.0 / max(min(w, h), 1.0)) if min(w, h) * f < 6 else f
        scales = (1 / 1.2, 1.0, 1.2) if multiscale else (1.0,)
        if f < 1.0:
            sub_s = cv2.resize(sub, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
        else:
            sub_s = sub
        sub_s = sub_s if sub_s.dtype == np.uint8 else sub_s.astype(np.float32)
        cands: list[Box] = []
        for sc in scales:
            for tpl in self._templates():
                tw = max(3, int(round(tpl.shape[1] * sc * f)))
                th = max(3, int(round(tpl.shape[0] * sc * f)))
                t = cv2.resize(tpl, (tw, th), interpolation=cv2.INTER_AREA if sc * f < 1 else cv2.INTER_LINEAR)
                if th >= sub_s.shape[0] or tw >= sub_s.shape[1]:
                    continue
                t = t if sub_s.dtype == np.uint8 else t.astype(np.float32)
                res = cv2.matchTemplate(sub_s, t, cv2.TM_CCOEFF_NORMED)
                for (px, py), score in peaks(res, max(2, min(tw, th) // 2), 3):
                    if score < 0.3:
                        continue
                    # refine the peak to sub-pixel with a parabola through the neighbours
                    ox, oy = _subpixel(res, px, py)
                    bw, bh = w * sc, h * sc
                    # template centre in the (possibly downscaled) search image -> image px
                    bx = rx0 + (px + ox + 0.5 * (tw - 1) + 0.5) / f - 0.5 - bw / 2
                    by = ry0 + (py + oy + 0.5 * (th - 1) + 0.5) / f - 0.5 - bh / 2
                    cands.append((bx, by, bw, bh))
        if not cands:
            return []
        scored = self._classify(gray, cands)
        scored.sort(key=lambda c: -c.sr)
        out: list[_Candidate] = []
        for cand in scored:
            if any(iou(cand.box, o.box) > 0.3 for o in out):
                continue
            out.append(cand)
        return out

    def _classify(self, gray: NDArray, boxes: list[Box]) -> list[_Candidate]:
        if not boxes:
            return []
        sr, sp, sn = self._model.similarity(self._model.features(gray, [self._model_box(b) for b in boxes]))
        no_neg = len(self._model.negatives) == 0
        return [_Candidate(b, float(sr[k]), float(2 * sp[k] - 1), -1.0 if no_neg else float(2 * sn[k] - 1))
                for k, b in enumerate(boxes)]

    def _passes(self, cand: _Candidate, ncc: float) -> bool:
        return cand.ncc_p >= ncc and cand.ncc_p >= cand.ncc_n + self.config.negative_margin

    def _integrate(self, gray: NDArray, flow: _Measurement | None, dets: list[_Candidate],
                   was_lost: bool) -> _Measurement | None:
        c = self.config
        # once lost, only a close likeness brings the target back (the sky has look-alikes)
        best = next((d for d in dets if self._passes(d, c.reacquire_ncc if was_lost else c.detect_ncc)), None)
        chosen: _Measurement | None = None
        fc = None
        if flow is not None:
            fc = self._classify(gray, [flow.box])[0]
            flow.conf = max(0.0, fc.ncc_p)
        # The short-term track stands while it still looks like the target (its forward-
        # backward check already vouches for the motion); the detector takes over only
        # from a box that stopped looking like it, or with a clearly better, disjoint match.
        if fc is not None and fc.ncc_p >= c.valid_ncc:
            chosen = flow
            if best is not None and best.ncc_p > fc.ncc_p + 0.15 and best.sr > fc.sr \
                    and iou(best.box, flow.box) == 0.0:
                chosen = self._det_measurement(best)  # the detector is surer elsewhere: re-initialise
        elif best is not None:
            d = self._det_measurement(best)
            if not was_lost:  # while tracking, the detector alone must agree with the motion model
                if self._motion.mahalanobis2(np.array([d.u, d.v]), d.sigma) > (2 * c.gate_sigmas) ** 2:
                    d = None
            else:
                d = self._confirm_extended(d)
            chosen = d
        if chosen is not None and chosen.conf >= c.learn_ncc and not was_lost:
            self._learn(gray, chosen.box, dets)
        return chosen

    def _confirm_extended(self, d: _Measurement) -> _Measurement | None:
        """A lost extended target re-found near where it was is taken at once; far from it,
        only when the same place (within a third of its size, carried by its own motion)
        wins ``point_confirm_frames`` frames running."""
        near = max(2.0 * self._motion.sigma, max(self._size))
        if math.hypot(d.u - self._motion.x[0], d.v - self._motion.x[1]) <= near:
            self._tentative = []
            return d
        t = self._tentative[0] if self._tentative else None
        if t is not None and math.hypot(d.u - t["u"] - t["du"], d.v - t["v"] - t["dv"]) <= max(self._size) / 3:
            t = {"u": d.u, "v": d.v, "du": d.u - t["u"], "dv": d.v - t["v"], "n": t["n"] + 1}
        else:
            t = {"u": d.u, "v": d.v, "du": 0.0, "dv": 0.0, "n": 1}
        self._tentative = [t]
        if t["n"] >= self.config.point_confirm_frames:
            self._tentative = []
            self._restart_velocity = (t["du"], t["dv"])
            return d
        return None

    def _det_measurement(self, det: _Candidate) -> _Measurement:
        b = det.box
        u, v = b[0] + b[2] / 2, b[1] + b[3] / 2
        sigma = math.sqrt(0.3 ** 2 + (0.04 * min(b[2], b[3])) ** 2)
        return _Measurement(b, u, v, sigma, max(0.0, det.ncc_p), "detector")

    def _global_search(self, gray: NDArray) -> _Measurement | None:
        """No position known (from_appearance): search the search region or the whole frame."""
        H, W = gray.shape
        region = self._search_region
        if self._point:
            return None if region is None else self._point_in_region(gray, region)
        hits = self._model.match(gray, region=region)
        cands = [c for c in self._classify(gray, [b for b, _ in hits]) if self._passes(c, self.config.reacquire_ncc)]
        if not cands:
            return None
        best = max(cands, key=lambda c: c.ncc_p)
        self._size = (best.box[2], best.box[3])
        return self._det_measurement(best)

    def _point_in_region(self, gray: NDArray, region: Box) -> _Measurement | None:
        x, y, w, h = region
        self._motion = _Motion(x + w / 2, y + h / 2, max(w, h), 2.0)
        m = self._point_measure(gray, radius=max(w, h) / 2)
        if m is None:
            self._motion = None
        return m

    # -------- learning
    def _learn_initial(self, gray: NDArray, box: Box) -> None:
        """Positives: the selection and slightly shifted/scaled copies; negatives: the most
        target-like places around it."""
        x, y, w, h = box
        s = self._model.patch_size
        for dx, dy, sc in ((1, 0, 1.0), (-1, 0, 1.0), (0, 1, 1.0), (0, -1, 1.0), (0, 0, 1.05), (0, 0, 0.95)):
            dx *= max(0.5, 0.05 * w)
            dy *= max(0.5, 0.05 * h)
            b = (x + dx + w * (1 - sc) / 2, y + dy + h * (1 - sc) / 2, w * sc, h * sc)
            self._model.add_positive(resample_patch(gray, self._model_box(b), s))
        dets = self._detect(gray, radius=max(3 * max(w, h), 40.0), centre=(x + w / 2, y + h / 2))
        for d in dets:
            if self._apart(d.box, box):
                self._model.add_negative(resample_patch(gray, self._model_box(d.box), s))

    @staticmethod
    def _apart(a: Box, b: Box) -> bool:
        """Far enough from the target to be a negative example: no overlap at all (a patch
        holding part of the target would teach the model to reject the target)."""
        return iou(a, b) == 0.0

    def _learn(self, gray: NDArray, box: Box, dets: list[_Candidate]) -> None:
        self._learn_tick += 1
        s = self._model.patch_size
        mb = self._model_box(box)
        patch = resample_patch(gray, mb, s)
        sr, sp, _ = self._model.similarity(normalise(patch))
        if sp[0] < 0.95 and self._learn_tick % 2 == 0:
            self._model.add_positive(patch)
        if self._learn_tick % 10 == 0:  # mine the surroundings for look-alikes
            dets = dets + self._detect(gray, radius=2.0 * max(self._size) + 10.0,
                                       centre=(box[0] + box[2] / 2, box[1] + box[3] / 2))
        for d in dets:
            if self._apart(d.box, box) and d.ncc_p > self.config.valid_ncc:
                self._model.add_negative(resample_patch(gray, self._model_box(d.box), s))
        if self._learn_tick % 5 == 0 and not self._point:
            tw, th = max(3, int(round(box[2]))), max(3, int(round(box[3])))
            self._template = to_uint8(resample_patch_rect(gray, box, tw, th))

    # -------- point targets
    def _point_measure(self, gray: NDArray, radius: float, first: bool = False,
                       hmat: NDArray | None = None) -> _Measurement | None:
        """The target's blob near the prediction, or None.

        Top-hat (black-hat for dark targets) with an element wider than the target removes
        sky gradients, straight cloud edges and anything extended; a Gaussian matched filter
        finds the peaks above ``point_min_score`` noise sigmas. A candidate must have a
        stable centroid (Gaussian-windowed, sigma propagated from the noise), fall inside the
        motion model's gate and keep the target's flux; after a gap it must also stand out
        from all round it, and once lost have the target's blob shape and be confirmed over
        frames (``_confirm``). The best by distance, flux and significance is the measurement.
        """
        c = self.config
        H, W = gray.shape
        pu, pv = float(self._motion.x[0]), float(self._motion.x[1])
        ext = max(self._target_px, 1.0)
        d = int(2 * math.ceil(ext) + 3)
        r = int(math.ceil(radius)) + d + 2
        # the window around the prediction, clipped to the frame (padding only near the edges)
        x0, y0 = int(round(pu)) - r, int(round(pv)) - r
        x1, y1 = x0 + 2 * r + 1, y0 + 2 * r + 1
        x0, y0 = max(x0, -d), max(y0, -d)
        x1, y1 = min(x1, W + d), min(y1, H + d)
        if x1 - x0 <= 2 * d or y1 - y0 <= 2 * d:
            return None
        native = crop_padded(gray, x0, y0, x1 - x0, y1 - y0)
        crop = native.astype(np.float32)
        sky = None if first else self._sky_behind(x0, y0, x1 - x0, y1 - y0, pu, pv, ext)
        if sky is not None:
            # the target against the sky behind it (it moves, the clouds stay); the clouds'
            # own slow drift leaves smudges along their edges, wider than the target. Of
            # the other polarity there is only the target's ghost where the sky's frames
            # saw it: dropped, or the morphology would ring round it
            crop = crop - sky
            native = np.minimum(crop, 0.0) if self._polarity < 0 else (
                np.maximum(crop, 0.0) if self._polarity > 0 else crop)
        # frame by frame the morphology runs in the image's own integer type (several
        # times faster than float)
        op = cv2.MORPH_TOPHAT if self._polarity >= 0 else cv2.MORPH_BLACKHAT
        res = cv2.morphologyEx(native, op, _ellipse(d)).astype(np.float32)
        if self._polarity == 0:
            res = np.maximum(res, cv2.morphologyEx(native, cv2.MORPH_BLACKHAT, _ellipse(d)).astype(np.float32))
        sig_psf = max(0.6, ext / 2.355)
        mf = cv2.GaussianBlur(res, (0, 0), sig_psf)
        base = _median(mf)
        base_r = _median(res)
        # noise from neighbour differences: a cloud in part of the window does not inflate it
        noise_r = _pixel_noise(crop, self._noise_floor)
        # the matched filter (unit-sum Gaussian) scales white noise by 1 / (2 sqrt(pi) sigma)
        noise_mf = noise_r / (2.0 * math.sqrt(math.pi) * sig_psf)
        # candidates inside the gate, not in the margin that only feeds the filters
        g = int(math.ceil(radius))
        cu, cv0 = int(round(pu)) - x0, int(round(pv)) - y0
        gx0, gy0 = max(cu - g, d // 2), max(cv0 - g, d // 2)
        gx1, gy1 = min(cu + g + 1, mf.shape[1] - d // 2), min(cv0 + g + 1, mf.shape[0] - d // 2)
        if gx1 <= gx0 or gy1 <= gy0:
            return None
        inner = np.full(mf.shape, -1e9, np.float32)
        inner[gy0:gy1, gx0:gx1] = mf[gy0:gy1, gx0:gx1]
        unsure = first or self._lost_frames > 0
        # a point target keeps its flux and significance: after a gap demand a closer
        # match in flux, once lost also a stronger peak that looks like the target
        gap = unsure or self._coast > 0
        max_ratio = math.log(c.point_flux_ratio_unsure if gap else c.point_flux_ratio)
        if sky is not None:
            # a dark target's contrast follows the level of the sky behind it (a bright
            # cloud, clear sky: 2-3 times apart); against that sky the clutter is gone and
            # the gate, the shape and the confirmation decide
            max_ratio = math.log(c.point_far_flux_ratio)
        if first:
            min_score = c.point_min_score
        elif unsure:
            min_score = max(c.point_reacquire_score, 0.4 * self._score_mean)
        else:  # a strong target that fades to the noise is more likely gone than still there
            min_score = max(c.point_min_score, (0.4 if gap else 0.15) * self._score_mean)
        floor = self._min_gate() / c.gate_sigmas
        found = []
        thr = base + c.point_min_score * noise_mf
        pk = peaks(inner, max(2, int(ext // 2)), 400 if unsure else 6, thr)
        if unsure and self._peak > 0:
            # keep the maxima whose filtered peak is near the target's (its flux in disguise)
            pre = math.log(c.point_far_flux_ratio) if self._lost_frames >= c.point_far_after_frames else max_ratio
            pk = [p for p in pk if abs(math.log(max(p[1] - base, 1e-6) / self._peak)) <= pre]
            pk.sort(key=lambda p: (p[0][0] - cu) ** 2 + (p[0][1] - cv0) ** 2)  # nearest first
            pk = pk[:20]
        lost = self._lost_frames > 0 and not first
        near_r = self._near_radius()
        for (px, py), val in pk:
            score = (val - base) / noise_mf
            if score < min_score:
                continue
            u, v, sig, amp = self._centroid(res, px, py, base_r, noise_r, ext)
            if sig > c.point_max_sigma_px:
                continue  # no stable centroid: noise or structure, not a point
            if gap and not first and self._isolation(crop, u, v, ext) < c.point_isolation_sigma * noise_r:
                continue  # not darker (brighter) than all round it: an edge or a gap in a cloud
            gu, gv = u + x0, v + y0
            near = True
            if first:  # no trusted prediction: distance in gate radii
                d2 = c.gate_sigmas ** 2 * ((gu - pu) ** 2 + (gv - pv) ** 2) / max(radius, 1.0) ** 2
            elif lost:
                dist = math.hypot(gu - pu, gv - pv)
                near = dist <= near_r
                d2 = c.gate_sigmas ** 2 * (dist / max(near_r, 1.0)) ** 2
            else:
                d2 = self._motion.mahalanobis2(np.array([gu, gv]), sig, floor)
                # coasting, the prediction is all there is: hold it to a tighter gate
                if d2 > (c.gate_sigmas - (1.0 if gap else 0.0)) ** 2:
                    continue
            ratio = abs(math.log(max(amp, 1e-6) / self._flux)) if (self._flux > 0 and not first) else 0.0
            # far off (a scene cut, another view) the flux may have changed; the shape and
            # a steady course over several frames decide instead
            if ratio > (math.log(c.point_far_flux_ratio) if (lost and not near) else max_ratio):
                continue
            merit = -0.5 * min(d2, 1e3) - 3.0 * ratio + 0.05 * min(score, 40.0)
            found.append((merit, gu, gv, sig, score, amp, val - base, near))
        found.sort(key=lambda f: -f[0])
        blob = self._blob if sky is None else self._blob_sky
        if lost and found and blob is not None:
            # a re-found point must have the target's blob shape (NCC of the background-free
            # residual, so the sky behind it does not matter), closely when found far away
            found = [f for f in found if _ncc(self._residual_patch(res, f[1] - x0, f[2] - y0), blob)
                     >= (c.point_reacquire_ncc if f[7] else c.point_far_ncc)]
        if lost:
            # re-found where the motion model allows: seen twice running; farther away (a
            # scene cut, a long gap) only a point seen for several frames, moving like a target
            found = self._confirm(found, hmat, self._lost_frames >= c.point_far_after_frames)
        if not found:
            return None
        _, gu, gv, sig, score, amp, peak, _ = found[0]
        patch = self._residual_patch(res, gu - x0, gv - y0)
        blob = patch if blob is None or blob.shape != patch.shape else 0.9 * blob + 0.1 * patch
        if sky is None:
            self._blob = blob
        else:
            self._blob_sky = blob
        self._peak = peak if self._peak <= 0 else 0.9 * self._peak + 0.1 * peak
        self._flux = amp if self._flux <= 0 else 0.9 * self._flux + 0.1 * amp
        self._score_mean = score if self._score_mean <= 0 else 0.9 * self._score_mean + 0.1 * score
        w, h = self._size
        conf = score ** 2 / (score ** 2 + c.point_min_score ** 2)
        return _Measurement((gu - w / 2, gv - h / 2, w, h), gu, gv, sig, float(conf), "point")

    def _isolation(self, crop: NDArray, u: float, v: float, ext: float, polarity: int | None = None) -> float:
        """How much a point at (u, v) (crop px) stands out from ALL round it, DN: the
        Gaussian-weighted mean of the raw image on it against the lower (dark target) or
        upper (bright) quartile of a ring beyond it. A blob does; a cloud's edge or the
        gap between two clouds (which a top-hat also keeps) has sky as dark on one side."""
        s = max(0.8, ext / 2.355)
        r_in = ext / 2.0 + 2.0
        k = int(math.ceil(r_in + 2.0))
        iu, iv = int(round(u)), int(round(v))
        patch = crop_padded(crop, iu - k, iv - k, 2 * k + 1, 2 * k + 1)
        yy, xx = np.mgrid[-k:k + 1, -k:k + 1]
        dx, dy = xx - (u - iu), yy - (v - iv)
        d2 = dx * dx + dy * dy
        w = np.exp(-d2 / (2 * s * s))
        centre = float((w * patch).sum() / w.sum())
        ring = patch[(d2 >= r_in * r_in) & (d2 <= (r_in + 2.0) ** 2)]
        if ring.size < 8:
            return 0.0
        if (self._polarity if polarity is None else polarity) < 0:
            return float(np.percentile(ring, 25)) - centre
        return centre - float(np.percentile(ring, 75))

    def _residual_patch(self, res: NDArray, u: float, v: float) -> NDArray:
        """The residual around (u, v) (crop px), (2k+1) px a side, k from the target size."""
        k = int(math.ceil(1.5 * max(self._target_px, 1.0))) + 1
        return crop_padded(res, int(round(u)) - k, int(round(v)) - k, 2 * k + 1, 2 * k + 1).astype(np.float32)

    def _confirm(self, found: list[tuple], hmat: NDArray | None, allow_far: bool) -> list[tuple]:
        """Tentative re-acquisitions of a lost point target, kept across frames (carried by
        the ego-motion): one near the prediction is returned once seen twice running; one
        far from it (only when ``allow_far``) after ``point_confirm_frames`` frames within a
        few px of its own steady motion, moving against the background unless the target
        was still. Returns the confirmed candidates (a far one restarts the motion model)."""
        c = self.config
        old = self._tentative
        if hmat is not None:
            for t in old:
                t["u"], t["v"] = _apply_h(hmat, t["u"], t["v"])
                t["u0"], t["v0"] = _apply_h(hmat, t["u0"], t["v0"])
        vel = (float(self._motion.x[2]), float(self._motion.x[3]))
        new: list[dict] = []
        near_ok: list[tuple] = []
        far_ok: list[tuple] = []
        used: set[int] = set()
        for f in found[:40]:
            gu, gv, near = f[1], f[2], f[7]
            if not (near or allow_far):
                continue
            best, best_d = None, 3.0 + 0.5 * self._target_px
            for i, t in enumerate(old):
                if i in used:
                    continue
                d = math.hypot(gu - (t["u"] + t["du"]), gv - (t["v"] + t["dv"]))
                if d < best_d:
                    best, best_d = i, d
            if best is None:
                du, dv = vel if near else (0.0, 0.0)
                new.append({"u": gu, "v": gv, "u0": gu, "v0": gv, "du": du, "dv": dv, "n": 1})
                continue
            used.add(best)
            t = old[best]
            du, dv = gu - t["u"], gv - t["v"]
            steady = t["n"] < 2 or math.hypot(du - t["du"], dv - t["dv"]) <= 1.0 + 0.25 * self._target_px
            t = {"u": gu, "v": gv, "u0": t["u0"], "v0": t["v0"], "du": du, "dv": dv,
                 "n": t["n"] + 1 if steady else 1}
            new.append(t)
            if near and t["n"] >= 2:
                near_ok.append(f)
                continue
            # far: a target moves steadily and not much faster than it did; clutter is still
            speed = math.hypot(du, dv)
            plausible = speed <= max(3.0 * self._speed_before_loss, 3.0)
            if not near and t["n"] >= c.point_confirm_frames and plausible:
                moved = math.hypot(gu - t["u0"], gv - t["v0"])
                if moved >= 1.5 or self._speed_before_loss < 0.3:
                    far_ok.append((f, (du, dv)))
        self._tentative = new[:60]
        if near_ok:
            self._tentative = []
            return near_ok
        if far_ok:
            self._tentative = []
            self._restart_velocity = far_ok[0][1]
            return [far_ok[0][0]]
        return []

    def _near_radius(self) -> float:
        """Where a lost point target is taken back at once (px): within 2 sigma of the
        motion model's prediction (its course held through the gap)."""
        sig = math.sqrt(max(np.linalg.eigvalsh(self._motion.P[:2, :2]).max(), 0.0))
        # a manoeuvring target's covariance runs away; half its speed per lost frame is
        # as far as a course held through a gap plausibly drifts
        cap = self._min_gate() + 3.0 + 0.5 * self._lost_frames * max(self._speed_before_loss, 1.0)
        return max(min(2.0 * sig, cap), self._min_gate())

    def _centroid(self, res: NDArray, px: int, py: int, base: float, noise: float, ext: float
                  ) -> tuple[float, float, float, float]:
        """Sub-pixel centroid (crop px), its 1-sigma and the blob's flux above ``base``.

        Gaussian-windowed centroid of the residual, the window re-centred on the estimate
        until it settles (a fixed point at the centre of a symmetric blob, so unbiased);
        far pixels get little weight, so faint targets are not pulled by the noise around
        them. Its sigma is the linearised propagation of independent pixel noise through
        that fixed point: var = noise^2 sum w^2 d^2 / (sum r w (1 - d^2 / s^2))^2 per axis.
        """
        s = max(0.8, ext / 2.355)
        k = int(math.ceil(3.0 * s))
        ys, xs = np.mgrid[py - k:py + k + 1, px - k:px + k + 1]
        inside = (ys >= 0) & (xs >= 0) & (ys < res.shape[0]) & (xs < res.shape[1])
        ys, xs = ys[inside].astype(np.float64), xs[inside].astype(np.float64)
        val = res[ys.astype(int), xs.astype(int)].astype(np.float64) - base
        flux = float(np.clip(val, 0.0, None).sum())
        cu, cv_ = float(px), float(py)
        for _ in range(6):
            w = np.exp(-((xs - cu) ** 2 + (ys - cv_) ** 2) / (2 * s * s))
            tot = float(np.sum(w * val))
            if tot <= 0:
                return float(px), float(py), 1.0, 0.0
            nu = float(np.sum(w * val * xs) / tot)
            nv = float(np.sum(w * val * ys) / tot)
            # stay on the blob: a step beyond the window means noise took over
            if abs(nu - px) > k or abs(nv - py) > k:
                return float(px), float(py), 1.0, 0.0
            done = abs(nu - cu) < 1e-3 and abs(nv - cv_) < 1e-3
            cu, cv_ = nu, nv
            if done:
                break
        w = np.exp(-((xs - cu) ** 2 + (ys - cv_) ** 2) / (2 * s * s))
        du, dv = xs - cu, ys - cv_
        # sky structure around the blob (a cloud's texture) disturbs the centroid like noise
        ring = val[du * du + dv * dv > (2.5 * s) ** 2]
        if ring.size >= 8:
            noise = max(noise, 1.4826 * float(np.median(np.abs(ring - np.median(ring)))))
        den_u = float(np.sum(val * w * (1.0 - du * du / (s * s))))
        den_v = float(np.sum(val * w * (1.0 - dv * dv / (s * s))))
        if den_u <= 0 or den_v <= 0:
            return cu, cv_, 1.0, flux
        var_u = noise ** 2 * float(np.sum(w * w * du * du)) / den_u ** 2
        var_v = noise ** 2 * float(np.sum(w * w * dv * dv)) / den_v ** 2
        sig = math.sqrt(0.5 * (var_u + var_v) + self.config.point_sigma_floor_px ** 2)
        return cu, cv_, sig, flux


def _ncc(a: NDArray, b: NDArray) -> float:
    """Normalised cross-correlation of two equal-shape patches (0 for a flat one)."""
    if a.shape != b.shape:
        return -1.0
    return float(np.dot(normalise(a)[0], normalise(b)[0]))


def _subpixel(res: NDArray, x: int, y: int) -> tuple[float, float]:
    """Parabolic sub-pixel offset of a peak in a score map."""
    def off(a: float, b: float, c: float) -> float:
        den = a - 2 * b + c
        return float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if den < 0 else 0.0

    ox = off(res[y, x - 1], res[y, x], res[y, x + 1]) if 0 < x < res.shape[1] - 1 else 0.0
    oy = off(res[y - 1, x], res[y, x], res[y + 1, x]) if 0 < y < res.shape[0] - 1 else 0.0
    return ox, oy
