"""Rectification (thesis 5.2): how the camera sits on the tilt joint.

Three parts, in the thesis's order:

(a) **Roll about the optical axis** (5.2.1). The live stream blended 50/50 with its
    horizontal mirror (:func:`mirrored_blend`): a levelled horizontal line and its mirror
    image cross in an X until the camera is turned so they merge. :func:`line_alignment_angle`
    measures the dominant line's angle so the console can say which way and how far to turn,
    :func:`roll_offset_from_line` turns a remaining angle into the model's ``roll_offset``;
    :func:`roll_from_sightings` estimates it from a pan sweep across a distant point.
(b) **Azimuth offset** (5.2.2): the technician clicks the target cross near the digital
    crosshair; the pixel offset becomes an angle by ``atan(offset x pixel size / focal
    length)`` (the thesis prints arccos, which is wrong): :func:`azimuth_offset_from_click`,
    and the vertical analogue :func:`elevation_offset_from_click`.
(c) **Default elevation** with two ruler targets (5.2.3): :func:`elevation_offset_from_rulers`.

Angles are radians in the conventions of :class:`ols_app.engine.kinematics.UnitGeometry`:
``roll_offset`` right-handed about the optical axis (X forward), i.e. positive when the
camera's left side is raised = turned clockwise as seen from behind the camera;
``azimuth_offset`` positive when the camera points further clockwise;
``elevation_offset`` positive when it points higher than the tilt joint says.

Image angles: a line's angle is its rotation on the screen, counter-clockwise positive
as the viewer sees it (u right, v down), from the image rows (horizontal lines) or
columns (vertical lines). A camera turned clockwise (seen from behind) about its optical
axis by ``r`` shows a level (or plumb) line turned counter-clockwise by ``r``: turning the
camera counter-clockwise (seen from behind) by the measured angle removes it.

The chain applies ``roll_offset`` BEFORE ``elevation_offset`` (order Z, X, Y), so it turns
the camera about the mount's axis, which is the optical axis only when
``elevation_offset`` is 0: with the camera mounted 40° up, a ``roll_offset`` r rolls the
image by ``r cos 40°`` and turns the view sideways by ``r sin 40°``.
:func:`roll_offset_from_line` solves for the ``roll_offset`` that gives the measured image
angle through the chain exactly (level, offsets and all).

(d) **Together** (:func:`solve_rectification`): with the 40° mount no measurement sees one
    offset alone (an ``azimuth_offset`` b turns the view sideways by about ``b cos 40°``
    and rolls the image by ``b sin 40°``), so the line, the cross and the rulers
    (:class:`LineObservation`, :class:`CrossObservation`, :class:`RulerObservation`) are
    solved together through the chain, with 1-sigmas.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, replace
from typing import Any, Sequence

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import brentq, least_squares

from ols_app.engine.camera_model import CameraModel
from ols_app.engine.errors import GeometryError
from ols_app.engine.kinematics import (
    UnitGeometry,
    camera_pose,
    direction_to_local_azel,
    local_azel_to_direction,
    pixel_to_world_ray,
    world_to_pixel,
)
from ols_app.engine.stationing import Sighting, miss_angles
from ols_app.engine.vision.errors import VisionError

__all__ = [
    "mirrored_blend",
    "LineAngle",
    "line_alignment_angle",
    "roll_instruction",
    "roll_offset_from_line",
    "RollFit",
    "roll_from_sightings",
    "pixel_offset_angle",
    "azimuth_offset_from_click",
    "elevation_offset_from_click",
    "RulerElevation",
    "elevation_offset_from_rulers",
    "LineObservation",
    "CrossObservation",
    "RulerObservation",
    "RectificationSolution",
    "cross_point",
    "solve_rectification",
]

FloatArray = NDArray[np.float64]


def _finite(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(float(value)):
        raise GeometryError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def _image(image: Any, name: str = "image") -> NDArray[Any]:
    if not isinstance(image, np.ndarray):
        raise VisionError(f"{name} must be a numpy array (grey or colour), got {type(image).__name__}")
    if image.size == 0 or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (1, 3, 4)):
        raise VisionError(f"{name} must be (H, W) grey or (H, W, 1|3|4) colour, got shape {image.shape}")
    if image.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        raise VisionError(f"{name} must have dtype uint8, uint16 or float, got {image.dtype}")
    return image


def _gray32(image: NDArray[Any]) -> NDArray[np.float32]:
    img = image[:, :, 0] if image.ndim == 3 and image.shape[2] == 1 else image
    if img.ndim == 3:
        code = cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        return cv2.cvtColor(np.ascontiguousarray(img.astype(np.float32)), code)
    return img.astype(np.float32)


# ---------------------------------------------------------------------- (a) roll
def mirrored_blend(image: Any, axis_u: float | None = None) -> NDArray[Any]:
    """The image blended 50/50 with its mirror across a vertical axis (thesis 5.2.1).

    Same shape and dtype as ``image`` (grey or colour). ``axis_u`` (px) is the column of
    the mirror axis, default the image centre ``(W - 1) / 2`` (an exact flip); another axis
    (e.g. the principal point's ``cx``) mirrors with sub-pixel interpolation. The result is
    symmetric about the axis: a horizontal line stays one line, a tilted one becomes an X.
    """
    img = _image(image)
    w = img.shape[1]
    if axis_u is None:
        mirror = np.ascontiguousarray(img[:, ::-1])
    else:
        a = _finite("axis_u (px)", axis_u)
        if not -0.5 <= a <= w - 0.5:
            raise GeometryError(f"axis_u must lie in the image columns [-0.5, {w - 0.5}], got {a!r}")
        m = np.array([[-1.0, 0.0, 2.0 * a], [0.0, 1.0, 0.0]])
        mirror = cv2.warpAffine(np.ascontiguousarray(img), m, (w, img.shape[0]), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE)
        if mirror.ndim < img.ndim:
            mirror = mirror.reshape(img.shape)
    if img.dtype in (np.float32, np.float64):
        return (0.5 * img + 0.5 * mirror).astype(img.dtype)
    # Integer average rounding half up: (a + b + 1) // 2 is symmetric in a and b.
    wide = img.astype(np.uint32) + mirror.astype(np.uint32) + 1
    return (wide // 2).astype(img.dtype)


@dataclass(frozen=True)
class LineAngle:
    """A measured straight line in an image.

    ``angle`` rad, counter-clockwise on screen from the rows (``orientation ==
    "horizontal"``) or the columns (``"vertical"``): the image's roll about the optical
    axis when the line is level (or plumb) in the world and the unit is level
    (:func:`roll_offset_from_line` turns it into the model's ``roll_offset``). ``sigma`` its 1-sigma
    (rad) from the scatter of the edge points; ``offset`` px where the line crosses the
    image's centre column (horizontal: v) or centre row (vertical: u); ``points`` the
    columns (rows) used.
    """

    angle: float
    sigma: float
    orientation: str
    offset: float
    points: int

    def instruction(self, tolerance: float = math.radians(0.02)) -> str:
        """What to tell the technician (see :func:`roll_instruction`)."""
        return roll_instruction(self.angle, tolerance)


def roll_instruction(roll: float, tolerance: float = math.radians(0.02)) -> str:
    """Which way and how far to turn the camera on its mount to remove ``roll`` (rad).

    A positive roll (left side raised, clockwise seen from behind) is removed by turning
    the camera counter-clockwise as seen from behind it.
    """
    r = _finite("roll (rad)", roll)
    if abs(r) <= tolerance:
        return f"Aligned: the roll is {math.degrees(r):+.3f}° (within {math.degrees(tolerance):.3f}°)."
    way = "counter-clockwise" if r > 0 else "clockwise"
    return (f"Turn the camera {way} (seen from behind the camera) by {abs(math.degrees(r)):.2f}° "
            f"({abs(r) * 1e3:.1f} mrad).")


def _edge_points(g: NDArray[np.float32], grad: NDArray[np.float32], slope: float, offset: float,
                 band: float, thr: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per column: centroid (rows) of |grad| within ``band`` px of the line v = offset + slope*u.

    The band fades out linearly over 2 px beyond ``band``: a hard edge would let a row
    jump in or out where the line crosses a pixel boundary and tilt the fit.
    """
    h, w = g.shape
    u = np.arange(w, dtype=float)
    centre = offset + slope * u
    rows = np.arange(h, dtype=float)[:, None]
    near = np.clip(1.0 - (np.abs(rows - centre[None, :]) - band) / 2.0, 0.0, 1.0)
    wts = np.clip(np.abs(grad) - thr, 0.0, None) * near
    total = wts.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        vc = (wts * rows).sum(axis=0) / total
    # A column whose band runs off the image edge gives a biased centroid.
    inside = (centre - band - 2.0 >= 0.0) & (centre + band + 2.0 <= h - 1.0)
    ok = (total > 0) & inside
    return u[ok], vc[ok], total[ok]


def line_alignment_angle(image: Any, orientation: str = "auto", roi: tuple[int, int, int, int] | None = None,
                         band: float | None = None) -> LineAngle:
    """Angle of the dominant straight line (horizon, a target's black line, a plumb line).

    The image's strongest edges give the line's rough orientation (structure tensor of the
    Scharr gradient) and place (the peak of their histogram across it); then, column by
    column (row by row for a vertical line), the centroid of the gradient magnitude within
    ``band`` px of that place (both edges of a thin dark line, or the one edge of a
    horizon) is found to a fraction of a pixel, and a straight line fitted to those points
    with outliers removed. ``orientation``: "horizontal", "vertical" or "auto" (whichever
    the line is nearer to). ``roi`` (x, y, w, h) px limits the search. Raises VisionError
    when there is no line (no edges above the noise, or too few columns).
    """
    img = _image(image)
    if orientation not in ("auto", "horizontal", "vertical"):
        raise VisionError(f"orientation must be 'auto', 'horizontal' or 'vertical', got {orientation!r}")
    g = _gray32(img)
    full_h, full_w = g.shape
    x0 = y0 = 0
    if roi is not None:
        try:
            x0, y0, rw, rh = (int(round(float(t))) for t in roi)
        except (TypeError, ValueError):
            raise VisionError(f"roi must be (x, y, w, h) pixels, got {roi!r}") from None
        if rw < 16 or rh < 16 or x0 < 0 or y0 < 0 or x0 + rw > g.shape[1] or y0 + rh > g.shape[0]:
            raise VisionError(f"roi {roi!r} must lie inside the {g.shape[1]}x{g.shape[0]} image and be >= 16 px wide and high")
        g = g[y0:y0 + rh, x0:x0 + rw]
    if min(g.shape) < 16:
        raise VisionError(f"image too small to measure a line: {g.shape[1]}x{g.shape[0]} px")
    gx = cv2.Scharr(g, cv2.CV_32F, 1, 0) / 32.0
    gy = cv2.Scharr(g, cv2.CV_32F, 0, 1) / 32.0
    mag = np.hypot(gx, gy)
    noise = 1.4826 * float(np.median(np.abs(gy - np.median(gy))))
    noise = max(noise, 1e-3 * float(mag.max()), 1e-6)
    strong = mag > max(5.0 * noise, 0.25 * float(np.percentile(mag, 99.9)))
    if strong.sum() < 16:
        raise VisionError(f"no line found: no edges stand out of the noise ({noise:.2f} DN/px)")
    wx, wy = gx[strong].astype(float), gy[strong].astype(float)
    wm = mag[strong].astype(float)
    jxx, jyy, jxy = float((wx * wx * wm).sum()), float((wy * wy * wm).sum()), float((wx * wy * wm).sum())
    theta_g = 0.5 * math.atan2(2.0 * jxy, jxx - jyy)  # gradient direction, image (u, v)
    # Line direction (du, dv) is perpendicular to the gradient.
    du, dv = -math.sin(theta_g), math.cos(theta_g)
    if orientation == "auto":
        orientation = "horizontal" if abs(du) >= abs(dv) else "vertical"
    if orientation == "vertical":  # work on the transpose: the line is then horizontal
        g, gx, gy, mag, strong = g.T, gy.T, gx.T, mag.T, strong.T
        du, dv = dv, du
    if abs(du) < 1e-9 or abs(dv / du) > 1.0:
        raise VisionError(f"the dominant line is not {orientation} (it is nearer the other orientation)")
    slope = dv / du  # rows per column
    # Where is the line? Histogram of the strong edges' distance across it.
    vv, uu = np.nonzero(strong)
    across = vv - slope * uu
    weights = mag[strong]
    lo, hi = math.floor(across.min()) - 1, math.ceil(across.max()) + 2
    hist, edges = np.histogram(across, bins=np.arange(lo - 0.5, hi + 1.0), weights=weights)
    hist = np.convolve(hist, np.ones(5) / 5.0, mode="same")
    offset0 = float(edges[int(np.argmax(hist))] + 0.5)
    if band is None:
        # 2.5 x the spread of the strong edges around the peak (both edges of a dark
        # line and their blur), at least 4 px.
        near = np.abs(across - offset0) < 25.0
        spread = float(np.sqrt(np.average((across[near] - offset0) ** 2, weights=weights[near]))) if near.any() else 4.0
        band = max(4.0, 2.5 * spread)
    band = float(band)
    grad_across = gy  # derivative along rows (v) of the possibly transposed image
    thr = 3.0 * noise
    slope_fit, offset_fit = slope, offset0
    for _ in range(2):
        u, vc, _ = _edge_points(g, grad_across, slope_fit, offset_fit, band, thr)
        if len(u) < 8:
            raise VisionError(f"no line found: only {len(u)} columns carry an edge near the strongest line")
        keep = np.ones(len(u), dtype=bool)
        for _ in range(5):
            a = np.polyfit(u[keep], vc[keep], 1)
            res = vc - np.polyval(a, u)
            s = 1.4826 * float(np.median(np.abs(res[keep]))) + 1e-6
            new = np.abs(res) <= max(3.0 * s, 0.05)
            if np.array_equal(new, keep) or new.sum() < 8:
                break
            keep = new
        slope_fit, offset_fit = float(a[0]), float(a[1])
    uk = u[keep]
    res = vc[keep] - np.polyval([slope_fit, offset_fit], uk)
    n = int(keep.sum())
    sxx = float(((uk - uk.mean()) ** 2).sum())
    sigma_slope = float(np.sqrt((res**2).sum() / max(n - 2, 1) / sxx)) if sxx > 0 else float("inf")
    if orientation == "horizontal":
        angle = -math.atan(slope_fit)  # v down: a line rising to the right has negative slope
        offset = y0 + offset_fit + slope_fit * ((full_w - 1) / 2.0 - x0)
    else:
        angle = math.atan(slope_fit)  # u = offset + slope * v: top leaning left is counter-clockwise
        offset = x0 + offset_fit + slope_fit * ((full_h - 1) / 2.0 - y0)
    sigma = sigma_slope / (1.0 + slope_fit**2)
    return LineAngle(angle, sigma, orientation, float(offset), n)


def roll_offset_from_line(geom: UnitGeometry, camera: CameraModel, pan: float, tilt: float, angle: float,
                          pixel: tuple[float, float] | None = None, distance: float = 100.0) -> float:
    """The ``roll_offset`` (rad) under which a level line seen at ``pixel`` (default the
    principal point) appears at the measured image ``angle`` (rad, :class:`LineAngle`).

    The line is horizontal in the station's ENU and square to the line of sight, at
    ``distance`` m (a target board; use 1e6 for the horizon), seen at joint angles
    ``pan``, ``tilt``. The model's prediction of its image angle goes through the whole
    chain (level, azimuth and elevation offsets), and ``roll_offset`` is solved so the
    prediction matches; everything else in ``geom`` is held.
    """
    if not isinstance(geom, UnitGeometry) or not isinstance(camera, CameraModel):
        raise GeometryError("roll_offset_from_line needs a UnitGeometry and a CameraModel")
    pan, tilt, angle = _finite("pan (rad)", pan), _finite("tilt (rad)", tilt), _finite("angle (rad)", angle)
    dist = _finite("distance (m)", distance)
    if dist <= 0:
        raise GeometryError(f"distance must be > 0 m, got {distance!r}")
    uv = np.array([camera.cx, camera.cy] if pixel is None else [_finite("pixel", c) for c in pixel])
    up = geom.local_to_world[:, 2]

    def predicted(rho: float) -> float:
        g = geom.replace(roll_offset=float(rho))
        origin, d = pixel_to_world_ray(g, camera, pan, tilt, uv)
        right = np.cross(d, up)
        norm = float(np.linalg.norm(right))
        if norm < 1e-6:
            raise GeometryError("the line of sight is vertical: a level line has no direction in the image")
        right /= norm
        centre = origin + dist * d
        half = 0.01 * dist
        ends = world_to_pixel(g, camera, pan, tilt, np.stack([centre - half * right, centre + half * right]))
        du, dv = ends[1] - ends[0]
        return -math.atan2(dv, du) - angle

    lo, hi = geom.roll_offset - 0.5, geom.roll_offset + 0.5
    if predicted(lo) * predicted(hi) > 0:
        raise GeometryError(f"no roll_offset within ±0.5 rad of {geom.roll_offset:.3f} rad gives a line angle of "
                            f"{math.degrees(angle):.2f}°")
    return float(brentq(predicted, lo, hi, xtol=1e-14, rtol=1e-14))


@dataclass(frozen=True)
class RollFit:
    """Roll about the optical axis from a pan sweep: ``roll_offset`` rad, its 1-sigma, the
    fitted direction of the sighted point (azimuth, elevation rad, station's ENU) and the
    rms miss of the sightings (rad)."""

    roll_offset: float
    sigma: float
    azimuth: float
    elevation: float
    rms: float
    n: int

    def apply(self, geom: UnitGeometry) -> UnitGeometry:
        return geom.replace(roll_offset=self.roll_offset)


def roll_from_sightings(geom: UnitGeometry, camera: CameraModel, sightings: Sequence[Sighting],
                        pixel_sigma: float = 0.5) -> RollFit:
    """Roll offset from one distant point seen at several pan angles (a pan sweep).

    Pan the unit so the same far point (a mast top, a star) crosses the image from one
    side to the other, clicking it each time: a rolled camera makes it run across the image
    on a slant. The point's direction is unknown and fitted along with ``roll_offset``; the
    rest of ``geom`` (level from the inclinometer, heading) is held. Needs >= 2 sightings
    whose pixels differ by >= 1/4 of the image width.
    """
    if not isinstance(geom, UnitGeometry) or not isinstance(camera, CameraModel):
        raise GeometryError("roll_from_sightings needs a UnitGeometry and a CameraModel")
    pix_sigma = _finite("pixel_sigma (px)", pixel_sigma)
    if pix_sigma <= 0:
        raise GeometryError(f"pixel_sigma must be > 0 px, got {pixel_sigma!r}")
    pans, tilts, uvs = [], [], []
    for i, s in enumerate(sightings):
        if not isinstance(s, Sighting):
            raise GeometryError(f"sightings[{i}] must be a Sighting, got {type(s).__name__}")
        if s.u is None or s.v is None:
            raise GeometryError(f"sightings[{i}] has no pixel (u, v): click the point first")
        pans.append(_finite(f"sightings[{i}].pan", s.pan))
        tilts.append(_finite(f"sightings[{i}].tilt", s.tilt))
        uvs.append((_finite(f"sightings[{i}].u", s.u), _finite(f"sightings[{i}].v", s.v)))
    if len(pans) < 2:
        raise GeometryError(f"the roll from a pan sweep needs at least 2 sightings, got {len(pans)}")
    uv = np.array(uvs)
    if np.ptp(uv[:, 0]) < camera.width / 4:
        raise GeometryError(
            f"the sightings span only {np.ptp(uv[:, 0]):.0f} px across the image: pan so the point crosses "
            f"at least {camera.width / 4:.0f} px (a quarter of the width)"
        )
    rays = camera.pixel_to_ray(uv)
    pans_a, tilts_a = np.array(pans), np.array(tilts)
    sigma = pix_sigma / math.sqrt(camera.fx * camera.fy)
    up = geom.local_to_world[:, 2]

    def measured(roll: float) -> FloatArray:
        pose = camera_pose(geom.replace(roll_offset=float(roll)), pans_a, tilts_a)
        return np.einsum("nij,nj->ni", pose[:, :3, :3], rays)

    d0 = measured(geom.roll_offset)
    mean = d0.mean(axis=0)
    az0, el0 = direction_to_local_azel(geom, mean)

    def fun(x: FloatArray) -> FloatArray:
        d = measured(x[0])
        t = np.broadcast_to(local_azel_to_direction(geom, x[1], x[2]), d.shape)
        h, v = miss_angles(d, np.ascontiguousarray(t), up)
        return np.concatenate([h, v]) / sigma

    res = least_squares(fun, np.array([geom.roll_offset, float(az0), float(el0)]), method="lm",
                        x_scale=np.array([1e-3, 1e-3, 1e-3]), xtol=1e-14, ftol=1e-14, gtol=1e-14)
    jac = res.jac
    jtj = jac.T @ jac
    if np.linalg.cond(jtj) > 1e14:
        raise GeometryError("the sightings do not determine the roll: spread them across the image width")
    cov = np.linalg.inv(jtj)
    r = res.fun * sigma
    return RollFit(float(res.x[0]), math.sqrt(cov[0, 0]), float(res.x[1] % (2 * math.pi)), float(res.x[2]),
                   float(np.sqrt(np.mean(r**2))), len(pans))


# ---------------------------------------------------------------------- (b) offsets from a click
def pixel_offset_angle(camera: CameraModel, offset_px: float) -> float:
    """The angle (rad) of a sensor offset at the principal point: atan(offset x pixel size / f).

    The thesis (5.2.2) prints arccos(focal length / offset), which is wrong. Needs the
    camera's ``pixel_size``; identical to ``atan(offset_px / fx)``.
    """
    off = _finite("offset_px", offset_px)
    focal_length = camera.focal_length  # GeometryError when the pixel size is unknown
    return math.atan(off * camera.pixel_size / focal_length)


def _ray_angles(camera: CameraModel, u: float, v: float) -> tuple[float, float]:
    ray = camera.pixel_to_ray(np.array([u, v]))
    if not np.all(np.isfinite(ray)):
        raise GeometryError(f"pixel ({u:.2f}, {v:.2f}) has no ray under the camera's distortion model")
    x, y, z = ray
    return -math.atan2(y, x), math.atan2(z, x)  # (right of the axis, above the axis)


def azimuth_offset_from_click(camera: CameraModel, clicked_u: float, crosshair_u: float | None = None,
                              row_v: float | None = None) -> float:
    """The camera's azimuth offset (rad, ``azimuth_offset`` sense) from a click (thesis 5.2.2).

    The technician clicks the target cross that the camera's axis should meet (the right
    cross, ``d_ao`` from the one the telescope meets) while the digital crosshair sits at
    ``crosshair_u`` (default the principal point ``cx``). The camera points further
    clockwise by the angle between the two pixels' rays; with the crosshair at the
    principal point and no distortion this is ``atan(offset_px * pixel_size /
    focal_length) = atan(offset_px / fx)``, ``offset_px = crosshair_u - clicked_u`` (the
    cross appears LEFT of the crosshair when the camera points right). ``row_v`` the row
    both lie on (default ``cy``); distortion is removed exactly.
    A wrong lateral distance between the crosses adds (error m) / (target distance m).
    """
    if not isinstance(camera, CameraModel):
        raise GeometryError(f"camera must be a CameraModel, got {type(camera).__name__}")
    uc = camera.cx if crosshair_u is None else _finite("crosshair_u (px)", crosshair_u)
    uk = _finite("clicked_u (px)", clicked_u)
    v = camera.cy if row_v is None else _finite("row_v (px)", row_v)
    return _ray_angles(camera, uc, v)[0] - _ray_angles(camera, uk, v)[0]


def elevation_offset_from_click(camera: CameraModel, clicked_v: float, crosshair_v: float | None = None,
                                column_u: float | None = None) -> float:
    """How much higher (rad, ``elevation_offset`` sense) the camera points than the
    direction of a clicked target that the crosshair should meet.

    The vertical analogue of :func:`azimuth_offset_from_click`: ``atan(offset_px / fy)``,
    ``offset_px = clicked_v - crosshair_v`` (the target appears BELOW the crosshair when the
    camera points high). Add it to the model's current ``elevation_offset`` when the
    target's direction is what the model's tilt should give.
    """
    if not isinstance(camera, CameraModel):
        raise GeometryError(f"camera must be a CameraModel, got {type(camera).__name__}")
    vc = camera.cy if crosshair_v is None else _finite("crosshair_v (px)", crosshair_v)
    vk = _finite("clicked_v (px)", clicked_v)
    u = camera.cx if column_u is None else _finite("column_u (px)", column_u)
    return _ray_angles(camera, u, vc)[1] - _ray_angles(camera, u, vk)[1]


# ---------------------------------------------------------------------- (c) rulers
@dataclass(frozen=True)
class RulerElevation:
    """Default elevation from two ruler targets: the ``elevation_offset`` (rad) that makes
    the model's crosshair ray at the recorded (pan, tilt) run along the line of the two
    aligned marks, that line's elevation (rad) and the offset's 1-sigma (rad)."""

    elevation_offset: float
    line_elevation: float
    sigma: float

    def apply(self, geom: UnitGeometry) -> UnitGeometry:
        return geom.replace(elevation_offset=self.elevation_offset)


def elevation_offset_from_rulers(
    geom: UnitGeometry,
    camera: CameraModel,
    pan: float,
    tilt: float,
    front: tuple[float, float],
    rear: tuple[float, float],
    crosshair: tuple[float, float] | None = None,
    mark_sigma: float = 0.5e-3,
) -> RulerElevation:
    """Default elevation angle from the two ruler targets (thesis 5.2.3).

    The technician tilts until the crosshair meets two marks that line up on the ``front``
    and the ``rear`` ruler, and records the joint angles ``pan``, ``tilt`` (rad). Each
    ruler is given as (horizontal distance from the camera m, height of the aligned mark
    m) with the heights on one datum (levelled rulers standing on a surveyed line). The
    two marks and the optical centre then lie on one straight line of elevation

        e = atan2(h_rear - h_front, d_rear - d_front)

    and the elevation offset is the one that makes the crosshair ray at (pan, tilt) have
    elevation ``e`` in the station's ENU under ``geom`` (its level, roll and azimuth
    offsets included, solved exactly). For a level unit with no other offsets this is
    ``elevation_offset = e - tilt``. ``crosshair`` (u, v) px defaults to the principal
    point; ``mark_sigma`` (m) the reading accuracy of a mark gives
    ``sigma = sqrt(2) * mark_sigma * cos(e)^2 / (d_rear - d_front)``.
    """
    if not isinstance(geom, UnitGeometry) or not isinstance(camera, CameraModel):
        raise GeometryError("elevation_offset_from_rulers needs a UnitGeometry and a CameraModel")
    pan = _finite("pan (rad)", pan)
    tilt = _finite("tilt (rad)", tilt)
    try:
        d_f, h_f = (_finite(f"front[{i}]", x) for i, x in enumerate(front))
        d_r, h_r = (_finite(f"rear[{i}]", x) for i, x in enumerate(rear))
    except (TypeError, ValueError) as exc:
        if isinstance(exc, GeometryError):
            raise
        raise GeometryError("front and rear must be (distance m, mark height m) pairs") from None
    if d_f <= 0:
        raise GeometryError(f"front distance must be > 0 m, got {d_f!r}")
    if d_r <= d_f:
        raise GeometryError(f"the rear ruler must stand farther than the front one: rear {d_r!r} m <= front {d_f!r} m")
    ms = _finite("mark_sigma (m)", mark_sigma)
    if ms < 0:
        raise GeometryError(f"mark_sigma must be >= 0 m, got {mark_sigma!r}")
    uv = (camera.cx, camera.cy) if crosshair is None else tuple(_finite("crosshair", c) for c in crosshair)
    ray = camera.pixel_to_ray(np.asarray(uv, dtype=float))
    if not np.all(np.isfinite(ray)):
        raise GeometryError(f"crosshair {uv} has no ray under the camera's distortion model")
    e = math.atan2(h_r - h_f, d_r - d_f)

    def elevation(eps: float) -> float:
        pose = camera_pose(geom.replace(elevation_offset=float(eps)), pan, tilt)
        d = pose[:3, :3] @ ray
        return float(direction_to_local_azel(geom, d)[1]) - e

    start = e - tilt
    lo, hi = start - 0.2, start + 0.2
    if elevation(lo) * elevation(hi) > 0:
        raise GeometryError("no elevation offset puts the crosshair on the rulers' line near e - tilt: check the "
                            "recorded tilt and the level")
    eps = brentq(elevation, lo, hi, xtol=1e-15, rtol=1e-15, maxiter=200)
    sigma = math.sqrt(2.0) * ms * math.cos(e) ** 2 / (d_r - d_f)
    return RulerElevation(float(eps), e, sigma)


# ---------------------------------------------------------------------- (d) together
# The chain applies the offsets in the order azimuth (Z), roll (X), elevation (Y): with the
# camera 40° up, a ``roll_offset`` r rolls the image by about ``r cos 40°`` and turns the
# view sideways by ``r sin 40°``, an ``azimuth_offset`` b turns it sideways by about
# ``b cos 40°`` and rolls the image by ``b sin 40°``. For a trial ``azimuth_offset`` the
# roll comes from the line (:func:`roll_offset_from_line`), and the azimuth offset is the
# root that puts the cross on the clicked column; the rulers' elevation offset
# (:func:`elevation_offset_from_rulers`) is iterated with them.

@dataclass(frozen=True)
class LineObservation:
    """A level line at ``distance`` m seen at image ``angle`` (rad, 1-sigma ``sigma`` rad)
    through ``pixel`` (u, v) px at joint angles ``pan``, ``tilt`` (rad), in images of ``camera``."""

    pan: float
    tilt: float
    angle: float
    sigma: float
    pixel: tuple[float, float]
    distance: float
    camera: CameraModel


@dataclass(frozen=True)
class CrossObservation:
    """The target cross clicked at pixel (``u``, ``v``) (1-sigma ``pixel_sigma`` px) at
    joint angles ``pan``, ``tilt`` (rad), in images of ``camera``; the cross is
    ``distance`` m out on the bracket's alignment axis (see :func:`cross_point`)."""

    pan: float
    tilt: float
    u: float
    v: float
    pixel_sigma: float
    distance: float
    camera: CameraModel


@dataclass(frozen=True)
class RulerObservation:
    """Crosshair on the aligned marks of two rulers at joint angles ``pan``, ``tilt`` (rad):
    ``front``/``rear`` (horizontal distance m, mark height m), ``mark_sigma`` m the
    reading 1-sigma of a mark (see :func:`elevation_offset_from_rulers`)."""

    pan: float
    tilt: float
    front: tuple[float, float]
    rear: tuple[float, float]
    mark_sigma: float
    camera: CameraModel


@dataclass(frozen=True)
class RectificationSolution:
    """Offsets (rad) explaining every measurement given, their 1-sigmas (rad; NaN for an
    offset no measurement gave) and the iterations of the joint solution."""

    roll_offset: float
    azimuth_offset: float
    elevation_offset: float
    sigma_roll: float
    sigma_azimuth: float
    sigma_elevation: float
    iterations: int

    def apply(self, geom: UnitGeometry) -> UnitGeometry:
        """The geometry with the three offsets written into it."""
        return geom.replace(roll_offset=self.roll_offset, azimuth_offset=self.azimuth_offset,
                            elevation_offset=self.elevation_offset)


def cross_point(geom: UnitGeometry, camera: CameraModel, pan: float, tilt: float, distance: float,
                nominal_elevation: float) -> FloatArray:
    """World ENU (m) of the target cross: ``distance`` m out along the bracket's alignment
    axis, i.e. the principal point's ray at joint angles ``pan``, ``tilt`` (rad) with no
    azimuth or roll offset and the mount's nominal ``elevation_offset`` ``nominal_elevation``
    (rad). With the crosshair on the principal point and no other offset, the cross's
    pixel offset is the image angle :func:`pixel_offset_angle`, ``azimuth_offset cos 40°``."""
    if not isinstance(geom, UnitGeometry) or not isinstance(camera, CameraModel):
        raise GeometryError("cross_point needs a UnitGeometry and a CameraModel")
    dist = _finite("distance (m)", distance)
    if dist <= 0:
        raise GeometryError(f"the cross's distance must be > 0 m, got {distance!r}")
    g = geom.replace(azimuth_offset=0.0, roll_offset=0.0,
                     elevation_offset=_finite("nominal_elevation (rad)", nominal_elevation))
    o, d = pixel_to_world_ray(g, camera, _finite("pan (rad)", pan), _finite("tilt (rad)", tilt),
                              np.array([camera.cx, camera.cy]))
    return o + dist * d


def _check_observations(line: Any, cross: Any, rulers: Any) -> None:
    """Clear errors for malformed observations (the solvers below name only their own inputs)."""
    for name, ob, cls in (("line", line, LineObservation), ("cross", cross, CrossObservation),
                          ("rulers", rulers, RulerObservation)):
        if ob is None:
            continue
        if not isinstance(ob, cls):
            raise GeometryError(f"{name} must be a {cls.__name__} or None, got {type(ob).__name__}")
        if not isinstance(ob.camera, CameraModel):
            raise GeometryError(f"{name}.camera must be a CameraModel, got {type(ob.camera).__name__}")
        _finite(f"{name}.pan (rad)", ob.pan)
        _finite(f"{name}.tilt (rad)", ob.tilt)
    if line is not None:
        _finite("line.angle (rad)", line.angle)
        if _finite("line.sigma (rad)", line.sigma) < 0:
            raise GeometryError(f"line.sigma must be >= 0 rad, got {line.sigma!r}")
    if cross is not None:
        _finite("cross.u (px)", cross.u)
        _finite("cross.v (px)", cross.v)
        if _finite("cross.pixel_sigma (px)", cross.pixel_sigma) < 0:
            raise GeometryError(f"cross.pixel_sigma must be >= 0 px, got {cross.pixel_sigma!r}")
        if _finite("cross.distance (m)", cross.distance) <= 0:
            raise GeometryError(f"cross.distance must be > 0 m, got {cross.distance!r}")


def _solve_once(geom: UnitGeometry, line: LineObservation | None, cross: CrossObservation | None,
                rulers: RulerObservation | None, nominal_elevation: float, max_iter: int = 8
                ) -> tuple[UnitGeometry, int]:
    g = geom
    for it in range(1, max_iter + 1):
        before = np.array([g.roll_offset, g.azimuth_offset, g.elevation_offset])
        if rulers is not None:
            eps = elevation_offset_from_rulers(g, rulers.camera, rulers.pan, rulers.tilt, rulers.front, rulers.rear,
                                               mark_sigma=rulers.mark_sigma).elevation_offset
            g = g.replace(elevation_offset=eps)
        if cross is not None:
            point = cross_point(g, cross.camera, cross.pan, cross.tilt, cross.distance, nominal_elevation)

            def roll_for(beta: float) -> float:
                if line is None:
                    return g.roll_offset
                return roll_offset_from_line(g.replace(azimuth_offset=beta), line.camera, line.pan, line.tilt,
                                             line.angle, pixel=line.pixel, distance=line.distance)

            def miss(beta: float) -> float:
                gg = g.replace(azimuth_offset=beta, roll_offset=roll_for(beta))
                return float(world_to_pixel(gg, cross.camera, cross.pan, cross.tilt, point)[0]) - cross.u

            lo, hi = g.azimuth_offset - 0.1, g.azimuth_offset + 0.1
            if not miss(lo) * miss(hi) <= 0:  # also NaN: the cross behind the camera
                raise GeometryError("no azimuth offset within ±0.1 rad puts the cross where it was clicked: "
                                    "check the cross's distance and that the right cross was clicked")
            beta = float(brentq(miss, lo, hi, xtol=1e-13, rtol=1e-13))
            g = g.replace(azimuth_offset=beta, roll_offset=roll_for(beta))
        elif line is not None:
            g = g.replace(roll_offset=roll_offset_from_line(g, line.camera, line.pan, line.tilt, line.angle,
                                                            pixel=line.pixel, distance=line.distance))
        after = np.array([g.roll_offset, g.azimuth_offset, g.elevation_offset])
        if np.max(np.abs(after - before)) < 1e-10:
            return g, it
    return g, max_iter


def solve_rectification(geom: UnitGeometry, *, line: LineObservation | None = None,
                        cross: CrossObservation | None = None, rulers: RulerObservation | None = None,
                        nominal_elevation: float | None = None) -> RectificationSolution:
    """The offsets (rad) that explain every given measurement through the chain.

    ``geom`` the unit's model (its level should come from the inclinometer first); offsets
    no measurement gives are kept from it. ``nominal_elevation`` (rad) the bracket's mount
    elevation the cross is placed by (default ``geom.elevation_offset``). The line gives
    ``roll_offset``, the cross ``azimuth_offset`` and the rulers ``elevation_offset``, each
    with the others' effect taken out. 1-sigmas are propagated linearly: each measurement
    moved by its own 1-sigma, the shifts of the re-solved offsets added in quadrature.
    Raises GeometryError when nothing is given or no offsets explain the measurements.
    """
    if not isinstance(geom, UnitGeometry):
        raise GeometryError(f"geom must be a UnitGeometry, got {type(geom).__name__}")
    if line is None and cross is None and rulers is None:
        raise GeometryError("no rectification measurement yet: measure the line, click the cross or enter the rulers")
    _check_observations(line, cross, rulers)
    nominal = geom.elevation_offset if nominal_elevation is None else _finite("nominal_elevation (rad)",
                                                                              nominal_elevation)
    g, iterations = _solve_once(geom, line, cross, rulers, nominal)
    base = np.array([g.roll_offset, g.azimuth_offset, g.elevation_offset])
    var = np.zeros(3)
    perturbed = []
    if line is not None:
        perturbed.append((replace(line, angle=line.angle + line.sigma), cross, rulers))
    if cross is not None:
        perturbed.append((line, replace(cross, u=cross.u + cross.pixel_sigma), rulers))
    if rulers is not None:
        s = rulers.mark_sigma
        perturbed.append((line, cross, replace(rulers, front=(rulers.front[0], rulers.front[1] + s))))
        perturbed.append((line, cross, replace(rulers, rear=(rulers.rear[0], rulers.rear[1] + s))))
    for ln, cr, ru in perturbed:
        gp, _ = _solve_once(g, ln, cr, ru, nominal)
        var += (np.array([gp.roll_offset, gp.azimuth_offset, gp.elevation_offset]) - base) ** 2
    sig = np.sqrt(var)
    nan = float("nan")
    return RectificationSolution(
        g.roll_offset, g.azimuth_offset, g.elevation_offset,
        float(sig[0]) if line is not None else nan,
        float(sig[1]) if cross is not None else nan,
        float(sig[2]) if rulers is not None else nan,
        iterations,
    )
