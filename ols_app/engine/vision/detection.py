"""Detection of small aerial targets on sky: blobs a few pixels across, dark or bright.

Two detectors share one measurement:

- :func:`detect_blobs`, spatial, for a single frame (the first frames of a stream, before
  a background exists; a tracker re-finding a tiny target near its prediction): the
  frame through the 3x3 binomial matched filter, minus the local sky, thresholded in
  units of the local deviation; the local sky is the quietest of four boxes round the
  pixel (:func:`~ols_app.engine.vision.background.spatial_maps`).
- :class:`SkyDetector`, temporal, for a stream: the residual against a per-pixel
  running mean (:class:`~ols_app.engine.vision.background.SkyBackground`, compensated
  for the pan-tilt unit's rotation and, given the horizon line, for the clouds' drift,
  :mod:`~ols_app.engine.vision.clouddrift`), through the same filter, thresholded in
  units of its local deviation. A candidate must be a compact blob off the image's
  edge, and a blob in the frame itself (not a hole the mean remembers: a ghost, or the
  mean lagging behind a drifting cloud). It is confirmed when seen in M of N
  consecutive frames within a small gate (position + velocity: noise, single-frame
  spikes and flicker are not), and only once it has moved steadily against the
  background, or sits still and is strong. On clear sky (the background round it
  smooth and quiet, :meth:`~ols_app.engine.vision.background.SkyBackground.textured`)
  a short straight-line fit suffices (five positions) and the background neither
  learns its mean nor its deviation under it before it is confirmed, so a target found
  late does not raise its own threshold; over clouds a longer fit at a higher rate is
  needed (ten positions for a diffuse blob: the centroid of a cloud feature wanders),
  and not while it moves with the clouds (the cloud layer's fitted drift where it is;
  without a horizon line, most other candidates there).

Measurement of a candidate (the component of pixels above threshold): the sub-pixel
centroid is a Gaussian-windowed centroid of the residual, iterated (unbiased for a
symmetric blob); its 1-sigma error ``sigma_px`` (per axis, RMS of the two) is the
linearised propagation of the per-pixel noise through that estimator. ``size_px`` is the
equivalent diameter of the half-maximum area of the filtered residual, ``score`` the peak
filtered significance (sigma), ``contrast`` the mean residual over its half-maximum
pixels (DN, negative for a dark target), ``box`` the component's pixels (corner
convention).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, fields
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ols_app.engine.vision import kernels
from ols_app.engine.vision.background import FILTER_VARIANCE_GAIN, SPATIAL_REACH, SkyBackground, spatial_maps
from ols_app.engine.vision.clouddrift import CloudDrift
from ols_app.engine.vision.egomotion import check_homography, is_identity, warp_points
from ols_app.engine.vision.errors import VisionError
from ols_app.engine.vision.image import Box, as_gray, box_pixels, check_mask, default_noise_floor, pixel_box

F32 = NDArray[np.float32]

_GROUP_SHIFT = 4  # candidate pixels are grouped in 16 x 16 cells before labelling
_MAX_CANDIDATE_PIXELS = 60000  # more above threshold than this: the model does not fit the frame
# over clouds a candidate must move this much faster than on clear sky (cloud features
# drift), over this many positions (the centroid of a diffuse cloud feature wanders)
_CLUTTER_RATE = 1.5
_CLUTTER_POINTS = 10  # (diffuse blobs; a compact one, up to _COMPACT_PX across, six)
_COMPACT_PX = 5.0
_WARMUP_STRIDE = 1  # the spatial detector runs on every n-th warm-up frame


@dataclass(frozen=True)
class Detection:
    """One detected blob (pixels in OpenCV's convention, DN of the input image)."""

    u: float  # sub-pixel centroid
    v: float
    size_px: float  # equivalent diameter, px
    area_px: int  # pixels above threshold
    score: float  # peak significance in units of local deviation (sigma)
    sigma_px: float  # 1-sigma centroid uncertainty per axis, px
    box: Box  # (x, y, w, h), corner convention
    contrast: float  # signed mean difference to background, DN (dark target < 0)
    hits: int = 1  # frames it was confirmed over
    clear_sky: bool = False  # its candidate was never seen over structure (clouds, edges)
    velocity: tuple[float, float] = (0.0, 0.0)  # px per frame (of those given to update), ego-motion removed


# ---------------------------------------------------------------------- configuration
@dataclass
class DetectorConfig:
    """Settings of :class:`SkyDetector` (frames, pixels, sigma); the defaults were tuned
    on the detection bench's simulated 1280 x 960 sky at 30 frames/s (bench/detection.py
    prints how close they come to its targets).

    - ``window_frames`` / ``moving_window_frames``: background window, still / panning.
    - ``k_sigma``: candidate threshold, filtered significance; ``spatial_k_sigma`` that of
      the spatial detector used for the first ``min_age_frames`` frames.
    - ``clip_sigma``: winsorisation of the deviation estimate.
    - ``cell_px``: side of the cells the deviation is kept in; ``spread_cells``: how many
      cells round a candidate its deviation is taken over (max).
    - ``min_area_px``, ``max_size_px``, ``max_elongation``: shape of a candidate blob.
    - ``confirm_m`` of ``confirm_n`` frames within ``gate_px`` of the prediction (the first
      association may also move up to ``max_speed_px``); a confirmed candidate is dropped
      after ``max_coast_frames`` frames without a detection. A candidate that has not
      moved against the background (a straight-line fit to its positions: at least
      ``move_rate_px`` per frame, significantly, and ``move_px`` in all) is only confirmed
      once it scores ``static_k_sigma``, over twice ``confirm_m`` hits, sitting still (under
      half ``move_rate_px``) where the background is at least ``window_frames`` old (then
      the background under it is redrawn and held one window; not while the unit turns,
      when clutter the resampled mean blurs sits still as well): cloud features the mean
      lags behind sit still, targets rarely do. On clear sky five positions suffice (a speed
      four times its uncertainty) and half ``move_px``, and with the camera still half
      ``move_rate_px``; over clouds 1.5 times ``move_rate_px`` (over ten positions for a
      blob wider than 5 px). When ``wind_tracks`` or more candidates over clouds have a
      velocity and most of them move alike, their median is the clouds' drift; a
      candidate moving with it is not confirmed.
    - ``min_sigma_dn``: floor of the per-pixel deviation (None: 1 DN for uint8, 16 for
      uint16), for compressed video that looks noiseless.
    - ``hold_factor``: rate at which the background learns under a confirmed target
      (fraction of the normal rate), so that a hovering target is not absorbed;
      ``hold_release``: a held target whose contrast grows beyond this factor of its
      contrast when confirmed is let go (a drifting cloud feature the held mean lags).
    - ``mask_margin_px``: pixels of the caller's sky mask edge that are not searched;
      ``border_px``: nor is this band along the image's edges (clouds drift in there).
    - ``max_candidates``: strongest candidates kept per frame.
    - ``frame_fraction``: a candidate's contrast against a ring round it in the frame
      itself must be at least this part of its residual against the background (0: no
      check); ghosts of where something was and the mean lagging behind a drifting cloud
      edge fail it.
    """

    window_frames: int = 30
    moving_window_frames: int = 10
    k_sigma: float = 4.5
    spatial_k_sigma: float = 4.5
    clip_sigma: float = 3.0
    cell_px: int = 4
    spread_cells: int = 1
    min_age_frames: int = 12
    min_area_px: int = 1
    max_size_px: float = 16.0
    max_elongation: float = 4.0
    confirm_m: int = 3
    confirm_n: int = 4
    gate_px: float = 2.5
    max_speed_px: float = 4.0
    max_coast_frames: int = 6
    min_sigma_dn: float | None = None
    hold_factor: float = 0.1
    mask_margin_px: int = 2
    max_candidates: int = 200
    frame_fraction: float = 0.5
    hold_release: float = 1.5
    static_k_sigma: float = 10.0
    move_px: float = 3.0
    move_rate_px: float = 0.2
    border_px: int = 16
    wind_tracks: int = 4

    def __post_init__(self) -> None:
        ints = {"window_frames": 1, "moving_window_frames": 1, "cell_px": 1, "spread_cells": 0,
                "min_age_frames": 1, "min_area_px": 1, "confirm_m": 1, "confirm_n": 1,
                "max_coast_frames": 0, "mask_margin_px": 0, "max_candidates": 1, "border_px": 0,
                "wind_tracks": 1}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "min_sigma_dn" and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise VisionError(f"DetectorConfig.{f.name} must be a number, got {value!r}")
            if not math.isfinite(float(value)):
                raise VisionError(f"DetectorConfig.{f.name} must be finite, got {value!r}")
            if f.name in ints:
                if float(value) != int(value) or int(value) < ints[f.name]:
                    raise VisionError(f"DetectorConfig.{f.name} must be an integer >= {ints[f.name]}, got {value!r}")
                setattr(self, f.name, int(value))
            elif float(value) <= 0.0 and f.name not in ("hold_factor", "frame_fraction"):
                raise VisionError(f"DetectorConfig.{f.name} must be > 0, got {value!r}")
        if not 0.0 <= self.hold_factor <= 1.0:
            raise VisionError(f"DetectorConfig.hold_factor must be within [0, 1], got {self.hold_factor!r}")
        if self.confirm_m > self.confirm_n:
            raise VisionError(f"DetectorConfig.confirm_m ({self.confirm_m}) must not exceed confirm_n ({self.confirm_n})")
        if self.max_elongation < 1.0:
            raise VisionError(f"DetectorConfig.max_elongation must be >= 1, got {self.max_elongation!r}")


# ---------------------------------------------------------------------- components
@dataclass
class _Component:
    peak_u: int
    peak_v: int
    peak_z: float  # signed filtered significance at the peak
    area: int
    c0: int
    r0: int
    cols: int
    rows: int
    elongation: float


def _components(mask: NDArray[np.uint8], z2: F32, rf: F32, max_count: int,
                reject: Callable[[int, int, int, int, int], bool] | None = None,
                points: tuple[NDArray[np.int32], F32] | None = None,
                fill: Callable[[int, int, int, int], None] | None = None) -> list[_Component]:
    """Connected blobs (8-connected) of a sparse uint8 mask, strongest first, at most
    max_count.

    Labelling the whole frame costs milliseconds; the few candidate pixels are grouped in
    16 x 16 cells first and only the groups' bounding boxes are labelled, isolated groups
    before crowded ones. ``reject(c0, r0, cols, rows, area)`` True: a blob the caller
    will drop on its box and area alone; it is left out (not measured) unless it counts
    in which max_count are kept. ``points``: the mask's pixels (N, 2) (u, v) and their
    z2 (N,), when known. ``fill(c0, r0, c1, r1)``: makes z2 and rf over those pixels
    before they are read (maps made only where needed); None: they are whole."""
    if points is None:
        found = cv2.findNonZero(mask)
        if found is None:
            return []
        pts = found.reshape(-1, 2)
        pz2 = z2[pts[:, 1], pts[:, 0]]
    elif len(points[0]) == 0:
        return []
    else:
        pts, pz2 = points
    if len(pts) > _MAX_CANDIDATE_PIXELS:
        # the frame does not fit the model (a jump in exposure, a scene cut): keep the
        # strongest pixels only
        keep = np.argpartition(-pz2, _MAX_CANDIDATE_PIXELS)[:_MAX_CANDIDATE_PIXELS]
        pts, pz2 = pts[keep], pz2[keep]
        mask = np.zeros_like(mask)
        mask[pts[:, 1], pts[:, 0]] = 255
    rows, cols = mask.shape
    gh, gw = ((rows - 1) >> _GROUP_SHIFT) + 1, ((cols - 1) >> _GROUP_SHIFT) + 1
    grid = np.zeros((gh, gw), np.uint8)
    grid[pts[:, 1] >> _GROUP_SHIFT, pts[:, 0] >> _GROUP_SHIFT] = 1
    n, glab, stats, _ = cv2.connectedComponentsWithStats(grid, connectivity=8)
    # isolated groups (a few cells) first, each kind in order of its strongest pixel; once
    # max_count components are found the rest are not labelled (a textured cloud may hold
    # hundreds, and a target is rarely one of a crowd)
    gmax = np.zeros(n, np.float32)
    np.maximum.at(gmax, glab[pts[:, 1] >> _GROUP_SHIFT, pts[:, 0] >> _GROUP_SHIFT], pz2)
    crowded = stats[1:, cv2.CC_STAT_AREA] > 4
    order = np.lexsort((-gmax[1:], crowded)) + 1
    out: list[Any] = []  # _Component, or the arguments of _component for a rejected one
    side = 1 << _GROUP_SHIFT
    skipped = False
    for g in order:
        if len(out) >= max_count:
            break
        gx, gy, gww, ghh = stats[g, :4]
        x0, y0 = int(gx) * side, int(gy) * side
        x1, y1 = min(cols, int(gx + gww) * side), min(rows, int(gy + ghh) * side)
        sub = mask[y0:y1, x0:x1]
        if fill is not None:
            fill(x0, y0, x1, y1)
        m, labels, st, _ = cv2.connectedComponentsWithStats(sub, connectivity=8)
        zsub = z2[y0:y1, x0:x1]
        for i, (cx, cy, cw, chh, area) in enumerate(st[1:m].tolist(), start=1):
            args = (labels, zsub, rf, i, cx, cy, cw, chh, area, x0, y0)
            if reject is not None and reject(cx + x0, cy + y0, cw, chh, area):
                out.append(args)
                skipped = True
            else:
                out.append(_component(*args))
    if skipped:
        if len(out) > max_count:
            # the rejected ones count in which max_count are the strongest
            out = [c if isinstance(c, _Component) else _component(*c) for c in out]
        else:
            out = [c for c in out if isinstance(c, _Component)]
    out.sort(key=lambda c: -abs(c.peak_z))
    return out[:max_count]


def _component(labels: NDArray[np.int32], zsub: F32, rf: F32, i: int, cx: int, cy: int, cw: int, chh: int,
               area: int, x0: int, y0: int) -> _Component:
    """Component i of ``labels`` (a group's box at x0, y0 of the frame; its box cx, cy,
    cw, chh within the group's): peak, signed peak significance, elongation."""
    pu, pv, zpeak, elong = kernels.component_peak(labels, zsub, i, cx, cy, cw, chh, area)
    pu, pv = pu + x0, pv + y0
    sign = 1.0 if rf[pv, pu] >= 0.0 else -1.0
    return _Component(pu, pv, sign * math.sqrt(max(float(zpeak), 0.0)), area, cx + x0, cy + y0, cw, chh, elong)


def _measure(comp: _Component, r: F32, rf: F32, sigma_pixel: float, score: float,
             fill: Callable[[int, int, int, int], None] | None = None) -> Detection | None:
    """Centroid, its sigma, size and contrast of one component from the residual r (raw)
    and rf (filtered), per-pixel noise sigma_pixel (DN). ``fill``: as for _components."""
    rows, cols = r.shape
    sign = 1.0 if comp.peak_z >= 0.0 else -1.0
    half = int(min(15, max(3, math.ceil(max(comp.cols, comp.rows) / 2.0) + 2)))
    pu, pv = comp.peak_u, comp.peak_v
    x0, x1 = max(0, pu - half), min(cols, pu + half + 1)
    y0, y1 = max(0, pv - half), min(rows, pv + half + 1)
    if fill is not None:  # (the component's own pixels were made with its group's)
        fill(x0, y0, x1, y1)
    win = sign * r[y0:y1, x0:x1].astype(np.float64)
    fwin = sign * rf[y0:y1, x0:x1]
    # size: the half-maximum area of the filtered residual
    fpeak = float(sign * rf[pv, pu])
    n_half = int(np.count_nonzero(fwin >= 0.5 * fpeak))
    size = 2.0 * math.sqrt(max(n_half, 1) / math.pi)
    sw = max(0.8, size / 2.355)
    ok, cu, cv_, den_u, den_v, num_u, num_v = kernels.windowed_centroid(win, x0, y0, pu, pv, half, sw)
    if not ok or den_u <= 0.0 or den_v <= 0.0:
        sigma = max(comp.cols, comp.rows) / math.sqrt(12.0)
    else:
        sigma = sigma_pixel * math.sqrt(0.5 * (num_u / den_u**2 + num_v / den_v**2))
    # mean residual over the component's pixels above threshold
    box = pixel_box(comp.c0, comp.r0, comp.cols, comp.rows)
    sub = r[comp.r0:comp.r0 + comp.rows, comp.c0:comp.c0 + comp.cols]
    fsub = sign * rf[comp.r0:comp.r0 + comp.rows, comp.c0:comp.c0 + comp.cols]
    sel = fsub >= 0.5 * fpeak
    contrast = float(sub[sel].mean()) if np.any(sel) else float(r[pv, pu])
    return Detection(u=cu, v=cv_, size_px=size, area_px=comp.area, score=score,
                     sigma_px=max(sigma, 0.02), box=box, contrast=contrast)


def _local_contrast(img: NDArray[Any], u: int, v: int, r_in: int) -> float:
    """3x3-binomial value at (u, v) minus the sky round it: the median of the means of the
    four sides of the square ring r_in..r_in+2 px out (an edge, the horizon, on one side
    does not count), the parts inside the image."""
    rows, cols = img.shape
    r_out = r_in + 2
    sides = []
    for y0, y1, x0, x1 in ((v - r_out, v - r_in + 1, u - r_out, u + r_out + 1),  # above
                           (v + r_in, v + r_out + 1, u - r_out, u + r_out + 1),  # below
                           (v - r_in + 1, v + r_in, u - r_out, u - r_in + 1),  # left
                           (v - r_in + 1, v + r_in, u + r_in, u + r_out + 1)):  # right
        y0, y1, x0, x1 = max(y0, 0), min(y1, rows), max(x0, 0), min(x1, cols)
        if y1 > y0 and x1 > x0:
            # the exact sum of the grey levels over the count, as numpy's mean
            # (a fraction of its per-call cost)
            sides.append(cv2.sumElems(img[y0:y1, x0:x1])[0] / ((y1 - y0) * (x1 - x0)))
    ring = _median(sides) if sides else 0.0
    c0, c1 = max(u - 1, 0), min(u + 2, cols)
    d0, d1 = max(v - 1, 0), min(v + 2, rows)
    k = _BINOMIAL_2D[d0 - v + 1:d1 - v + 1, c0 - u + 1:c1 - u + 1]
    centre = float((img[d0:d1, c0:c1] * k).sum() / k.sum())
    return centre - ring


def _median(values: list[float]) -> float:
    """np.median of a few floats (the same arithmetic: the middle one, or the mean of
    the middle two)."""
    s = sorted(values)
    n = len(s)
    if n % 2:
        return s[n // 2]
    return (s[n // 2 - 1] + s[n // 2]) / 2.0


_BINOMIAL_2D = np.outer([0.25, 0.5, 0.25], [0.25, 0.5, 0.25])


def _in_frame(comp: _Component, image: NDArray[Any], mean: F32, rf: F32, fraction: float) -> bool:
    """True when the blob is in the frame rather than a hole in the background model.

    A target shows against the sky round it in the frame itself; a ghost (the mean still
    remembering where something was) or the mean lagging behind a drifting cloud edge
    does not: there, the frame's contrast against a ring round the candidate is a small
    part of the residual's."""
    if fraction <= 0.0:
        return True
    u, v = comp.peak_u, comp.peak_v
    r_in = max(comp.cols, comp.rows) // 2 + 2
    c = _local_contrast(image, u, v, r_in)
    resid = float(rf[v, u])
    return c * math.copysign(1.0, resid) >= fraction * abs(resid)


def _shape_ok(comp: _Component, min_area: int, max_size: float, max_elong: float,
              shape: tuple[int, int] | None = None, border: int = 0) -> bool:
    if _box_rejected(comp.c0, comp.r0, comp.cols, comp.rows, comp.area, min_area, max_size, shape, border):
        return False
    return comp.elongation <= max_elong


def _box_rejected(c0: int, r0: int, cols: int, rows: int, area: int, min_area: int, max_size: float,
                  shape: tuple[int, int] | None = None, border: int = 0) -> bool:
    """True when a blob's box and area alone fail :func:`_shape_ok`."""
    if area < min_area:
        return True
    if shape is not None and (c0 <= border or r0 <= border or c0 + cols >= shape[1] - border
                              or r0 + rows >= shape[0] - border):
        # cut by the image's edge or close to it (a cloud drifting in grows from there)
        return True
    if 2.0 * math.sqrt(area / math.pi) > max_size * 1.5:  # threshold area of a big blob
        return True
    return max(cols, rows) > 2.0 * max_size


# ---------------------------------------------------------------------- spatial detector
_SPATIAL_MARGIN = SPATIAL_REACH + 2


def detect_blobs(
    image: Any,
    k_sigma: float = 5.0,
    region: Box | None = None,
    min_area_px: int = 1,
    max_size_px: float = 16.0,
    max_elongation: float = 4.0,
    polarity: int = 0,
    max_count: int = 50,
    min_sigma_dn: float | None = None,
    mask: NDArray[np.bool_] | None = None,
) -> list[Detection]:
    """Blobs of one frame, strongest first (single-frame spatial detector).

    ``k_sigma`` threshold in units of the local deviation of the filtered residual;
    ``region`` (x, y, w, h), corner convention, limits the search (the maps are computed on
    it plus a margin, so a small region is cheap); ``polarity`` -1 dark only, +1 bright
    only, 0 both; ``mask`` bool, True where targets may be. Sizes in px.
    """
    gray = as_gray(image)
    rows, cols = gray.shape
    if polarity not in (-1, 0, 1):
        raise VisionError(f"polarity must be -1 (dark), 0 (both) or +1 (bright), got {polarity!r}")
    for name, value in (("k_sigma", k_sigma), ("max_size_px", max_size_px), ("max_elongation", max_elongation)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise VisionError(f"{name} must be a positive number, got {value!r}")
    if mask is not None:
        check_mask(mask, (rows, cols))
    if region is None:
        c0, r0, c1, r1 = 0, 0, cols, rows
    else:
        try:
            rx, ry, rw, rh = (float(a) for a in region)
        except (TypeError, ValueError) as exc:
            raise VisionError(f"region must be (x, y, w, h), got {region!r}") from exc
        if not all(math.isfinite(a) for a in (rx, ry, rw, rh)) or rw <= 0 or rh <= 0:
            raise VisionError(f"region must be finite with w, h > 0, got {region!r}")
        px = box_pixels((rx, ry, rw, rh), (rows, cols))
        if px is None:
            raise VisionError(f"region {region!r} lies outside the {cols}x{rows} image")
        c0, r0, c1, r1 = px
    margin = _SPATIAL_MARGIN
    a0, b0 = max(0, c0 - margin), max(0, r0 - margin)
    a1, b1 = min(cols, c1 + margin), min(rows, r1 + margin)
    f = gray[b0:b1, a0:a1].astype(np.float32)
    floor = default_noise_floor(gray.dtype) if min_sigma_dn is None else float(min_sigma_dn)
    floor_var = floor * floor * FILTER_VARIANCE_GAIN
    r, rf, z2, var = spatial_maps(f, floor_var)
    cand = cv2.compare(z2, float(k_sigma) ** 2, cv2.CMP_GT)
    # only the region itself is searched
    inner = np.zeros_like(cand)
    inner[r0 - b0:r1 - b0, c0 - a0:c1 - a0] = 255
    cand &= inner
    if polarity != 0:
        cand[(rf * polarity) <= 0] = 0
    if mask is not None:
        cand[~mask[b0:b1, a0:a1]] = 0
    out = []
    def reject(c0: int, r0: int, cols: int, rows: int, area: int) -> bool:
        return _box_rejected(c0, r0, cols, rows, area, min_area_px, max_size_px)

    for comp in _components(cand, z2, rf, max_count * 4, reject):
        if not _shape_ok(comp, min_area_px, max_size_px, max_elongation):
            continue
        sig = math.sqrt(max(float(var[comp.peak_v, comp.peak_u]), floor_var) / FILTER_VARIANCE_GAIN)
        det = _measure(comp, r, rf, sig, abs(comp.peak_z))
        if det is None or det.size_px > max_size_px:
            continue
        out.append(_shifted(det, a0, b0))
        if len(out) >= max_count:
            break
    return out


def _shifted(d: Detection, du: float, dv: float, hits: int | None = None, clear_sky: bool | None = None,
             velocity: tuple[float, float] | None = None) -> Detection:
    x, y, w, h = d.box
    return Detection(u=d.u + du, v=d.v + dv, size_px=d.size_px, area_px=d.area_px, score=d.score,
                     sigma_px=d.sigma_px, box=(x + du, y + dv, w, h), contrast=d.contrast,
                     hits=d.hits if hits is None else hits, clear_sky=d.clear_sky if clear_sky is None else clear_sky,
                     velocity=d.velocity if velocity is None else velocity)


# ---------------------------------------------------------------------- temporal confirmation
@dataclass
class _Track:
    u: float
    v: float
    vu: float = 0.0
    vv: float = 0.0
    hits: int = 1
    temporal: bool = False  # seen by the background model at least once
    history: deque = field(default_factory=deque)  # 1 hit / 0 miss, newest last
    misses: int = 0  # consecutive
    confirmed: bool = False
    det: Detection | None = None
    extent: tuple[float, float] = (3.0, 3.0)  # box size of its last detection, px
    contrast0: float = 0.0  # |contrast| when confirmed
    holding: bool = True
    inpaint: bool = False  # redraw the background under it (once, when confirmed still)
    hold_left: int = -1  # frames its background is still held (-1: as long as it is seen)
    u0: float = 0.0  # where it was first seen (moved with the view), px
    v0: float = 0.0
    age: int = 1  # frames since first seen
    best: float = 0.0  # highest score so far
    path: deque = field(default_factory=lambda: deque(maxlen=16))  # (frame, u, v) of its hits
    cloudlike: bool = False  # moves with the other candidates (the wind)
    textured: bool = False  # the background round it has structure (this frame)
    cluttered: bool = False  # it has had structure round it in some frame
    size: float = 3.0  # size_px of its last detection

    def fit(self, min_points: int = 6) -> tuple[NDArray[np.float64], float, float] | None:
        """Straight-line fit to its last positions (ego-motion compensated): velocity
        (px/frame), the velocity's 1-sigma (px/frame) and the span (frames); None with
        fewer than min_points."""
        if len(self.path) < max(min_points, 3):
            return None
        p = np.array(self.path)
        t = p[:, 0] - p[:, 0].mean()
        stt = float(t @ t)
        if stt <= 0.0:
            return None
        vel = (t @ (p[:, 1:] - p[:, 1:].mean(axis=0))) / stt
        fit = p[:, 1:].mean(axis=0) + np.outer(t, vel)
        scatter = max(float(np.sqrt(np.mean((p[:, 1:] - fit) ** 2) * len(p) / max(len(p) - 2, 1))), 0.1)
        return vel, scatter / math.sqrt(stt), float(p[-1, 0] - p[0, 0])

    def velocity(self) -> tuple[float, float]:
        """px/frame: the straight-line fit's over its last positions, else the tracking filter's."""
        got = self.fit(min_points=3)
        return (float(got[0][0]), float(got[0][1])) if got is not None else (self.vu, self.vv)

    def still(self, max_rate: float) -> bool:
        """True when its fitted speed is below max_rate px/frame (or not significant)."""
        got = self.fit()
        if got is None:
            return False
        vel, sv, _ = got
        speed = float(np.hypot(*vel))
        return speed < max_rate or speed < 3.0 * sv

    def moving(self, min_px: float, min_rate: float, min_points: int = 6, n_sigma: float = 3.0) -> bool:
        """True when it has moved against the background, far enough, fast enough and
        steadily: a straight-line fit to its last positions gives a speed of at least
        min_rate px/frame, n_sigma times its own uncertainty, carrying it min_px over the
        fit's span (the centroid of a cloud feature wanders, a target travels); at least
        min_points positions."""
        got = self.fit(min_points)
        if got is None:
            return False
        vel, sv, span = got
        speed = float(np.hypot(*vel))
        return speed >= min_rate and speed >= n_sigma * sv and speed * span >= min_px


class SkyDetector:
    """Small-target detector for a stream of frames from one camera (see module docstring).

    ``update(image, homography=None, mask=None)`` per frame returns the CONFIRMED detections;
    ``homography`` maps the previous frame's pixels to this one's (the PTU turned), ``mask``
    (bool, True where targets may be: the sky) limits where detections are reported.
    """

    def __init__(self, config: DetectorConfig | None = None):
        if config is None:
            config = DetectorConfig()
        if not isinstance(config, DetectorConfig):
            raise VisionError(f"config must be a DetectorConfig, got {type(config).__name__}")
        self.config = config
        self.background = SkyBackground(
            window_frames=config.window_frames, moving_window_frames=config.moving_window_frames,
            cell_px=config.cell_px, clip_sigma=config.clip_sigma, min_sigma_dn=config.min_sigma_dn,
            spread_cells=config.spread_cells, min_age_frames=config.min_age_frames,
            hold_factor=config.hold_factor)
        self.clouds = CloudDrift()
        self.reset()

    def reset(self) -> None:
        """Forget the stream (background, candidates, confirmations)."""
        self.background.reset()
        self.clouds.reset()
        self._drift: NDArray[np.float64] | None = None  # the cloud layer's motion this frame
        self._tracks: list[_Track] = []
        self._candidates: list[Detection] = []
        self.frames = 0

    @property
    def candidates(self) -> list[Detection]:
        """All candidates of the last frame, unconfirmed included (hits = frames seen)."""
        return list(self._candidates)

    def update(self, image: Any, homography: Any = None, mask: Any = None, horizon: Any = None) -> list[Detection]:
        """Process one frame; returns the confirmed detections in it, strongest first.
        ``horizon``: the horizon's image line in this frame
        (:func:`~ols_app.engine.vision.clouddrift.horizon_line`); with it the background
        follows the clouds' drift."""
        gray = as_gray(image)
        cfg = self.config
        h = None if homography is None else check_homography(homography)
        if mask is not None:
            check_mask(mask, gray.shape)
            if mask.all():  # all sky: the same as none, and the per-pixel passes skip it
                mask = None
        bg = self.background
        drift = None if horizon is None else self.clouds.update(gray, h, horizon, mask)
        self._drift = drift
        bg.begin(gray, h, drift)
        if self.frames > 0 and h is not None and not is_identity(h, gray.shape):
            self._warp_tracks(h)
        if bg.ready:
            bg.set_mask(mask)
            bg.search(gray, cfg.k_sigma)
            dets = self._temporal(gray)
        elif bg.frames % _WARMUP_STRIDE == 0 or bg.frames == cfg.min_age_frames - 1:
            # warm-up: the spatial detector seeds candidates (on every few frames: it is
            # slow over clouds); nothing is confirmed before the background model exists
            dets = detect_blobs(gray, k_sigma=cfg.spatial_k_sigma, min_area_px=cfg.min_area_px,
                                max_size_px=cfg.max_size_px, max_elongation=cfg.max_elongation,
                                max_count=min(cfg.max_candidates, 100), min_sigma_dn=cfg.min_sigma_dn)
        else:
            dets = None
        if dets is None:
            confirmed = []
        else:
            if mask is not None:
                dets = self._in_mask(dets, mask)
            confirmed = self._associate(dets, temporal=bg.ready)
        # Under confirmed targets (seen or coasting) the background's mean learns slowly
        # and their pixels do not count in its deviation. Candidates not yet confirmed do
        # count: a drifting cloud feature raises its own threshold before it can be
        # confirmed. A held target whose contrast grows is a background the held mean
        # lags behind (a cloud feature drifting), not a target: it is let go.
        # During the warm-up every candidate is left out of the deviation.
        rows, cols = gray.shape
        hold, exclude, inpaint = [], [], []
        for t in self._tracks:
            # candidates on clear sky (seen or coasting) are left out of the deviation too:
            # there nothing but a target (or noise, whose track ends in a frame or two) is
            # seen, and a target not yet confirmed, or missed in a frame, must not raise
            # its own threshold
            if not (t.confirmed or not bg.ready or not t.textured):
                continue
            if t.det is not None:
                x, y, w, hh = t.det.box
            else:
                w, hh = t.extent
                x, y = t.u - w / 2.0, t.v - hh / 2.0
            px = box_pixels((x - 3, y - 3, w + 6, hh + 6), (rows, cols))
            if px is None:
                continue
            exclude.append(px)
            if t.hold_left == 0:
                t.holding = False
            elif t.hold_left > 0:
                t.hold_left -= 1
            # the mean does not learn a target on clear sky before it is confirmed either
            # (nor does its trail then look like structure), unless it sits still against
            # the background (clutter the mean has not caught up with yet)
            if (t.confirmed and t.holding) or (not t.confirmed and bg.ready and not t.textured
                                               and not t.still(cfg.move_rate_px / 2.0)):
                hold.append(px)
            if t.inpaint:
                sign = 1.0 if t.det is None or t.det.contrast >= 0.0 else -1.0
                inpaint.append((*px, sign))
                t.inpaint = False
        was_ready = bg.ready
        bg.update(gray, hold, exclude, inpaint)
        if bg.ready and not was_ready:
            self._clean_start()
        self.frames += 1
        return confirmed

    def _clean_start(self) -> None:
        """The model has just started from the warm-up frames' median: a slow target
        seen in most of them is in it. Where the spatial detector followed a blob through
        the warm-up on clear sky, the new mean is redrawn from round the blob's path."""
        bg = self.background
        assert bg.shape is not None
        for t in self._tracks:
            # the blobs of the last warm-up frame, and those followed through it (a slow
            # target spends most of the warm-up on the same few pixels)
            # (the mean's structure only: the deviation, a few frames old, is not yet a
            # fair judge of clutter, and a slow target's own residual raises it)
            if (t.det is None and t.hits < self.config.confirm_m) or not t.path \
                    or bg.textured(t.u, t.v, clutter=False):
                continue
            us = [u for _, u, _ in t.path]
            vs = [v for _, _, v in t.path]
            w, hh = t.extent
            x0, x1 = min(us) - w / 2.0 - 4.0, max(us) + w / 2.0 + 4.0
            y0, y1 = min(vs) - hh / 2.0 - 4.0, max(vs) + hh / 2.0 + 4.0
            if x1 - x0 > 3.0 * self.config.max_size_px or y1 - y0 > 3.0 * self.config.max_size_px:
                continue
            px = box_pixels((x0, y0, x1 - x0, y1 - y0), bg.shape)
            if px is not None:
                sign = 1.0 if t.det is None or t.det.contrast >= 0.0 else -1.0
                bg.inpaint(*px, sign)

    # -- candidates
    def _temporal(self, image: NDArray[Any]) -> list[Detection]:
        cfg = self.config
        bg = self.background
        assert bg.mean is not None
        cand = bg.candidates(cfg.k_sigma)  # on the sky mask bg.set_mask was given
        points = bg.candidate_points(cfg.k_sigma)
        rows, cols = image.shape
        if points is None:  # too many to list: the maps are needed everywhere
            bg.fill(0, 0, cols, rows)
        r, rf, z2 = bg.maps()  # made where bg.fill is asked for
        out = []
        shape = image.shape

        def reject(c0: int, r0: int, cols: int, rows: int, area: int) -> bool:
            return _box_rejected(c0, r0, cols, rows, area, cfg.min_area_px, cfg.max_size_px, shape, cfg.border_px)

        for comp in _components(cand, z2, rf, cfg.max_candidates * 2, reject, points, bg.fill):
            if not _shape_ok(comp, cfg.min_area_px, cfg.max_size_px, cfg.max_elongation, image.shape,
                             cfg.border_px):
                continue
            if not bg.searchable(comp.peak_u, comp.peak_v):
                continue
            if not _in_frame(comp, image, bg.mean, rf, cfg.frame_fraction):
                continue
            u, v = comp.peak_u, comp.peak_v
            det = _measure(comp, r, rf, bg.pixel_sigma(u, v), abs(comp.peak_z), bg.fill)
            if det is None or det.size_px > cfg.max_size_px:
                continue
            out.append(det)
            if len(out) >= cfg.max_candidates:
                break
        return out

    def _in_mask(self, dets: list[Detection], mask: NDArray[np.bool_]) -> list[Detection]:
        """The detections whose pixel, and every pixel within mask_margin_px of it inside
        the image, are on the mask."""
        m = self.config.mask_margin_px
        rows, cols = mask.shape
        keep = []
        for d in dets:
            iu, iv = int(np.clip(round(d.u), 0, cols - 1)), int(np.clip(round(d.v), 0, rows - 1))
            if mask[max(iv - m, 0):iv + m + 1, max(iu - m, 0):iu + m + 1].all():
                keep.append(d)
        return keep

    # -- confirmation
    def _warp_tracks(self, h: NDArray[np.float64]) -> None:
        if not self._tracks:
            return
        p = np.array([[t.u, t.v] for t in self._tracks])
        q = np.array([[t.u + t.vu, t.v + t.vv] for t in self._tracks])
        o = np.array([[t.u0, t.v0] for t in self._tracks])
        wp, wq, wo = warp_points(h, p), warp_points(h, q), warp_points(h, o)
        finite = (np.isfinite(wp).all(axis=1) & np.isfinite(wq).all(axis=1) & np.isfinite(wo).all(axis=1)).tolist()
        for t, a, b, c, ok in zip(self._tracks, wp.tolist(), wq.tolist(), wo.tolist(), finite):
            if ok:
                t.u, t.v = a[0], a[1]
                t.vu, t.vv = b[0] - a[0], b[1] - a[1]
                t.u0, t.v0 = c[0], c[1]
        # every track's path through one warp
        paths = [t for t in self._tracks if t.path]
        if not paths:
            return
        allp = warp_points(h, np.array([[x, y] for t in paths for _, x, y in t.path]))
        k = 0
        for t in paths:
            pts = allp[k:k + len(t.path)]
            k += len(t.path)
            if np.all(np.isfinite(pts)):
                t.path = deque(((f, float(x), float(y)) for (f, _, _), (x, y) in zip(t.path, pts.tolist())),
                               maxlen=t.path.maxlen)

    def _textured(self, t: _Track) -> bool:
        """True when the background round the track has structure (a cloud, an edge)."""
        bg = self.background
        return bg.mean is not None and bg.ready and bg.textured(t.u, t.v)

    @staticmethod
    def _with_layer(fits: list[tuple[_Track, tuple[NDArray[np.float64], float, float] | None]],
                    drift: NDArray[np.float64]) -> None:
        """With the cloud layer's motion known (fitted to the whole sky): a candidate over
        structure moving with the layer where it is moves with the clouds. Candidates that
        merely move alike (several targets, or all of them with the turning unit) are not
        taken for a wind then."""
        for t, f in fits:
            t.cloudlike = False
            if f is None:
                continue
            p = np.array([t.u, t.v])
            w = warp_points(drift, p) - p
            if np.all(np.isfinite(w)):
                t.cloudlike = float(np.hypot(*(f[0] - w))) < max(0.75 * float(np.hypot(*w)), 3.0 * f[1], 0.1)

    def _wind(self, fits: list[tuple[_Track, tuple[NDArray[np.float64], float, float] | None]]) -> None:
        """Without the cloud layer's motion: when several candidates over structure move
        alike (the median of their velocities, not still), those moving with them are
        taken for clouds drifting with the wind."""
        cfg = self.config
        good = [f for _, f in fits if f is not None]
        wind = None
        if len(good) >= cfg.wind_tracks:
            wind = np.median(np.array([f[0] for f in good]), axis=0)
            speed = float(np.hypot(*wind))

            def near(f: tuple[NDArray[np.float64], float, float]) -> bool:
                return float(np.hypot(*(f[0] - wind))) < max(0.75 * speed, 3.0 * f[1], 0.1)

            # the wind is a common drift: most of the moving candidates share it (targets
            # going their own ways do not make one)
            if speed < cfg.move_rate_px / 2.0 or sum(near(f) for f in good) < 0.6 * len(good):
                wind = None
        for t, f in fits:
            t.cloudlike = bool(wind is not None and f is not None and near(f))

    def _associate(self, dets: list[Detection], temporal: bool) -> list[Detection]:
        cfg = self.config
        tracks = self._tracks
        pairs = []
        if tracks and dets:
            pu = np.array([t.u + t.vu for t in tracks])
            pv = np.array([t.v + t.vv for t in tracks])
            # a coasting track's prediction grows less certain
            gate = np.array([cfg.gate_px + (cfg.max_speed_px if t.hits < 2 else 0.25 * min(t.misses, 8))
                             for t in tracks])
            du = np.array([d.u for d in dets])[None, :] - pu[:, None]
            dv = np.array([d.v for d in dets])[None, :] - pv[:, None]
            dist = np.hypot(du, dv)
            ti, di = np.nonzero(dist <= gate[:, None])
            order = np.argsort(dist[ti, di])
            used_t, used_d = set(), set()
            for k in order:
                a, b = int(ti[k]), int(di[k])
                if a in used_t or b in used_d:
                    continue
                used_t.add(a)
                used_d.add(b)
                pairs.append((a, b))
        matched_t = {a for a, _ in pairs}
        matched_d = {b for _, b in pairs}
        n = cfg.confirm_n
        for a, b in pairs:
            t, d = tracks[a], dets[b]
            if t.hits < 2:
                t.vu, t.vv = d.u - t.u, d.v - t.v
            else:
                # alpha-beta: velocity follows the innovation halfway
                t.vu += 0.5 * (d.u - (t.u + t.vu))
                t.vv += 0.5 * (d.v - (t.v + t.vv))
            t.u, t.v = d.u, d.v
            t.hits += 1
            t.misses = 0
            t.history.append(1)
            if temporal and not t.temporal:
                # motion and score are judged on the background model's detections only
                # (the spatial detector's centroids differ from them a little)
                t.u0, t.v0, t.age, t.best = d.u, d.v, 0, 0.0
                t.path.clear()
            t.temporal = t.temporal or temporal
            t.det = d
            t.extent = (d.box[2], d.box[3])
            t.size = d.size_px
            t.best = max(t.best, d.score)
            t.path.append((self.frames, d.u, d.v))
        for i, t in enumerate(tracks):
            if i in matched_t:
                continue
            t.u += t.vu
            t.v += t.vv
            t.misses += 1
            t.history.append(0)
            t.det = None
        for b, d in enumerate(dets):
            if b not in matched_d:
                t = _Track(d.u, d.v, det=d, temporal=temporal, extent=(d.box[2], d.box[3]),
                           u0=d.u, v0=d.v, age=0, best=d.score, size=d.size_px)
                t.path.append((self.frames, d.u, d.v))
                t.history.append(1)
                tracks.append(t)
        # Clouds drift with the wind: a candidate moving with them is a cloud feature, not
        # a target. Only a candidate on a textured background (a cloud, its edge) can be
        # one: one on clear sky is never taken for the wind, however it moves.
        for t in tracks:
            t.textured = temporal and self._textured(t)
            # once seen over structure, always (the judgement flickers at a cloud's edge)
            t.cluttered = t.cluttered or t.textured
        fits = [(t, t.fit() if t.textured else None) for t in tracks]
        if self._drift is not None:
            self._with_layer(fits, self._drift)
        else:
            self._wind(fits)
        keep = []
        clear_rate = cfg.move_rate_px * (1.0 if self.background.moving else 0.5)
        for t in tracks:
            t.age += 1
            while len(t.history) > n:
                t.history.popleft()
            # on clear sky nothing but noise makes candidates, and noise is not seen M of N
            # times along a track: M of N confirms; over structure (clouds) the candidate
            # must also have moved against it, faster than the slow drift of cloud features.
            # A still camera's clear sky takes half the rate (what is not still is moving: a
            # distant drone crossing at a few px/s); a turning one's resampled ghosts creep.
            if (not t.confirmed and t.temporal and not t.cloudlike and sum(t.history) >= cfg.confirm_m
                    and ((not t.cluttered and t.det is not None
                          and t.moving(cfg.move_px / 2.0, clear_rate, min_points=5, n_sigma=4.0))
                         or (t.cluttered and t.moving(
                             cfg.move_px, cfg.move_rate_px * _CLUTTER_RATE,
                             min_points=6 if t.size <= _COMPACT_PX else _CLUTTER_POINTS))
                         or (t.best >= cfg.static_k_sigma and t.hits >= 2 * cfg.confirm_m
                             and not self.background.moving
                             and t.still(cfg.move_rate_px / 2.0)
                             and self.background.age_at(t.u, t.v) >= cfg.window_frames))):
                t.confirmed = True
                # a target that sits still may be in the background already (there since
                # the stream began): the background under it is redrawn from round it
                t.inpaint = not t.moving(cfg.move_px, cfg.move_rate_px)
                t.contrast0 = 0.0 if t.inpaint or t.det is None else abs(t.det.contrast)
                # a still target's redrawn background is held for one window only: if it
                # was a ghost, or the target has gone, the background learns it back
                t.hold_left = cfg.window_frames if t.inpaint else -1
            elif t.confirmed and t.det is not None and t.contrast0 == 0.0:
                t.contrast0 = abs(t.det.contrast)
            elif t.confirmed and t.holding and t.det is not None and t.contrast0 > 0.0 \
                    and abs(t.det.contrast) > cfg.hold_release * t.contrast0:
                t.holding = False
            if t.confirmed:
                if t.misses > cfg.max_coast_frames:
                    continue
            elif len(t.history) - sum(t.history) > n - cfg.confirm_m:
                continue  # can no longer reach M of N
            keep.append(t)
        self._tracks = keep
        seen = [t for t in keep if t.det is not None]
        self._candidates = [_shifted(t.det, 0.0, 0.0, hits=t.hits, clear_sky=t.temporal and not t.cluttered,
                                     velocity=t.velocity()) for t in seen]
        out = [c for t, c in zip(seen, self._candidates) if t.confirmed]
        out.sort(key=lambda d: -d.score)
        return out
