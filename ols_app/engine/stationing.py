"""Stationing (thesis 5.1): where a camera unit stands and which way it faces.

- **Level** from a dual-axis inclinometer on the base plate: the mean of many readings
  (:func:`level_from_inclinometer`), written into the model or turned into instructions
  for the technician (:func:`level_guidance`: "Lengthen the front leg by 3.2 mm ...").
- **Heading from landmarks** with known coordinates (:func:`heading_from_landmarks`), and
  optionally the level tilt and the position when at least three landmarks are sighted.
- **Heading from the sun** (:func:`heading_from_sun`), the sun's place from
  :mod:`ols_app.engine.sun`. Never without a solar filter (:data:`SOLAR_FILTER_WARNING`).
- **Mutual sighting** (:func:`mutual_adjustment`): stations aim at each other's LED
  target; one adjustment of every station's heading (and level, and position when GNSS
  priors are given). :func:`led_centroid` fine-centres on the LED's blob.

A *sighting* records the joint angles (pan, tilt) at which a target sits on pixel (u, v).
Every sighting becomes a measured ray through the kinematic chain
(:func:`ols_app.engine.kinematics.camera_pose` and the camera's ``pixel_to_ray``); the
adjustment minimises the angles between those rays and the directions to the targets,
each angle divided by its 1-sigma (pixel noise through the focal length, plus the joint
angle noise), with optional priors (GNSS position, inclinometer level, an earlier
heading) as extra observations. Covariances are ``(J^T J)^-1`` of the whitened problem,
i.e. they believe the a-priori sigmas; ``chi2``/``dof`` tells whether they should.

Residuals are reported per sighting as two angles (rad) measured at the sighted ray:
``horizontal`` positive when the target lies clockwise (to the right) of where the
sighting points under the estimated geometry, ``vertical`` positive when it lies above.
Gross errors are found by iterative data snooping: the sighting with the largest
standardised residual ``sqrt(e^T (I - H_ii)^-1 e)`` (the leave-one-out prediction error
in sigma units, ``H`` the hat matrix of the linearised problem) is flagged when it
exceeds ``outlier_sigma``, then the adjustment is repeated without it.

Known small effects not modelled: moving a station by a few metres turns its local
north and up by ~0.16 µrad per metre (``local_to_world`` is kept); atmospheric
refraction of horizontal sight lines (~0.02 mrad in elevation over 1 km).
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Sequence

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.ndimage import median_filter
from scipy.optimize import least_squares

from ols_app.engine.camera_model import CameraModel
from ols_app.engine.errors import GeometryError
from ols_app.engine.kinematics import UnitGeometry, camera_pose, local_azel_to_direction
from ols_app.engine.vision.errors import VisionError

__all__ = [
    "SOLAR_FILTER_WARNING",
    "STATION_PARAMETERS",
    "DEFAULT_LED_OFFSET",
    "LevelResult",
    "LegCorrection",
    "LevelGuidance",
    "level_from_inclinometer",
    "level_guidance",
    "Sighting",
    "Residual",
    "Adjustment",
    "miss_angles",
    "heading_from_landmarks",
    "heading_from_sun",
    "sun_refraction",
    "led_position",
    "mutual_adjustment",
    "Blob",
    "led_centroid",
]

FloatArray = NDArray[np.float64]
TWO_PI = 2.0 * math.pi

SOLAR_FILTER_WARNING = (
    "WARNING: fit a certified solar filter over the lens BEFORE pointing the camera at the "
    "sun. Direct sunlight destroys the image sensor within seconds and can blind anyone "
    "looking through an optical sight. Never look at the sun through the telescope."
)

#: Parameters a station can have adjusted: heading, level tilt (rad), position offsets (m, ENU).
STATION_PARAMETERS = ("heading", "level_pitch", "level_roll", "east", "north", "up")
_POSITION_INDEX = {"east": 0, "north": 1, "up": 2}
_LEVEL = ("level_pitch", "level_roll")
_POSITION = ("east", "north", "up")

#: The stationing LED: on the tripod head, this far above the pan axis (station's local ENU, m).
DEFAULT_LED_OFFSET = (0.0, 0.0, 0.35)


# ---------------------------------------------------------------------- small checks
def _finite(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(float(value)):
        raise GeometryError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def _positive(name: str, value: Any, allow_zero: bool = False) -> float:
    v = _finite(name, value)
    if v < 0.0 or (v == 0.0 and not allow_zero):
        raise GeometryError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    return v


# ---------------------------------------------------------------------- level
@dataclass(frozen=True)
class LevelResult:
    """Level of a unit's base plate from inclinometer readings (rad).

    ``sigma_*`` is the 1-sigma of the value: the standard error of the mean combined with
    ``sensor_sigma`` (the sensor's own bias accuracy, which averaging cannot remove);
    ``spread_*`` the sample standard deviation of single readings (vibration, wind).
    """

    level_pitch: float
    level_roll: float
    sigma_pitch: float
    sigma_roll: float
    spread_pitch: float
    spread_roll: float
    n: int

    @property
    def tilt(self) -> float:
        """Total tilt of the base plate (rad): the angle between its normal and the local up."""
        return math.acos(min(1.0, math.cos(self.level_pitch) * math.cos(self.level_roll)))

    def apply(self, geom: UnitGeometry) -> UnitGeometry:
        """The geometry with this level written into it."""
        return geom.replace(level_pitch=self.level_pitch, level_roll=self.level_roll)

    def guidance(self, leg_spacing: float, tolerance: float = 2e-4, leg_angle: float = 0.0) -> "LevelGuidance":
        """Instructions to level the tripod: see :func:`level_guidance`."""
        return level_guidance(self.level_pitch, self.level_roll, leg_spacing, tolerance, leg_angle)


def _reading(i: int, s: Any) -> tuple[float, float]:
    if hasattr(s, "x_rad") and hasattr(s, "y_rad"):
        x, y = s.x_rad, s.y_rad
    else:
        try:
            x, y = s[0], s[1]
        except (TypeError, IndexError, KeyError):
            raise GeometryError(f"samples[{i}] must be an (x_rad, y_rad) pair or a tilt reading, got {s!r}") from None
    return _finite(f"samples[{i}].x_rad", x), _finite(f"samples[{i}].y_rad", y)


def level_from_inclinometer(samples: Iterable[Any], sensor_sigma: float = 0.0, min_samples: int = 3) -> LevelResult:
    """Level (level_pitch, level_roll) rad from many inclinometer readings.

    ``samples``: (x_rad, y_rad) pairs, an (N, 2) array, or readings with ``x_rad``/``y_rad``
    attributes (the inclinometer driver's). The sensor's x axis reads ``level_pitch`` (the
    ground X axis raised) and its y axis ``level_roll`` (the left side raised), as in
    docs/conventions.md. (An inclinometer reads the elevation of its y axis,
    ``asin(cos(pitch) sin(roll))``; that differs from ``roll`` by less than 1e-7 rad below
    10 mrad of tilt, so it is taken as is.) ``sensor_sigma`` (rad) is the sensor's bias
    accuracy, added in quadrature to the standard error of the mean.
    """
    sensor_sigma = _positive("sensor_sigma", sensor_sigma, allow_zero=True)
    if isinstance(min_samples, bool) or not isinstance(min_samples, numbers.Integral) or min_samples < 1:
        raise GeometryError(f"min_samples must be a positive integer, got {min_samples!r}")
    if isinstance(samples, np.ndarray):
        arr = np.asarray(samples, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise GeometryError(f"samples must have shape (N, 2) (x_rad, y_rad), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise GeometryError("samples must be finite (rad)")
    else:
        arr = np.array([_reading(i, s) for i, s in enumerate(samples)], dtype=float).reshape(-1, 2)
    n = len(arr)
    if n < min_samples:
        raise GeometryError(f"level needs at least {min_samples} inclinometer readings, got {n}")
    mean = arr.mean(axis=0)
    spread = arr.std(axis=0, ddof=1) if n > 1 else np.zeros(2)
    sem = spread / math.sqrt(n)
    sigma = np.sqrt(sem**2 + sensor_sigma**2)
    return LevelResult(float(mean[0]), float(mean[1]), float(sigma[0]), float(sigma[1]),
                       float(spread[0]), float(spread[1]), n)


@dataclass(frozen=True)
class LegCorrection:
    """How much one tripod leg's foot end must rise (m, vertical) and be extended (m)."""

    leg: str  # "front", "rear left", "rear right"
    rise: float
    extension: float


@dataclass(frozen=True)
class LevelGuidance:
    """Leg corrections that level the base plate, and the sentence to show."""

    corrections: tuple[LegCorrection, ...]
    is_level: bool
    tilt: float  # rad, the tilt to remove
    text: str


def level_guidance(level_pitch: float, level_roll: float, leg_spacing: float, tolerance: float = 2e-4,
                   leg_angle: float = 0.0) -> LevelGuidance:
    """Which legs to lengthen, and by how much, to level a tripod.

    Model: the three feet stand on an equilateral triangle of side ``leg_spacing`` (m, the
    distance between two feet), the front leg on the ground X axis (the direction the unit
    faces at pan 0), the rear-left leg on the +Y (left) side. The base plate's plane rises
    ``tan(level_pitch)`` per metre along X and ``tan(level_roll)/cos(level_pitch)`` per
    metre along Y; each foot end must rise by the opposite of the plane's height there. Only
    raising is asked for: the highest leg stays, the others rise. ``leg_angle`` (rad from
    the vertical) converts a rise into a leg extension (rise / cos(leg_angle)). Also right
    for a tribrach's three foot screws (their spacing as ``leg_spacing``).
    ``tolerance`` (rad): below this total tilt the unit counts as level.
    """
    p = _finite("level_pitch", level_pitch)
    r = _finite("level_roll", level_roll)
    s = _positive("leg_spacing", leg_spacing)
    tol = _positive("tolerance", tolerance, allow_zero=True)
    la = _finite("leg_angle", leg_angle)
    if not 0.0 <= la < math.radians(80.0):
        raise GeometryError(f"leg_angle must be in [0, 80°) from the vertical (rad), got {leg_angle!r}")
    circum = s / math.sqrt(3.0)
    feet = {
        "front": (circum, 0.0),
        "rear left": (-circum / 2.0, s / 2.0),
        "rear right": (-circum / 2.0, -s / 2.0),
    }
    a, b = math.tan(p), math.tan(r) / math.cos(p)
    height = {leg: a * x + b * y for leg, (x, y) in feet.items()}
    top = max(height.values())
    corrections = tuple(
        LegCorrection(leg, top - h, (top - h) / math.cos(la)) for leg, h in height.items()
    )
    tilt = math.acos(min(1.0, math.cos(p) * math.cos(r)))
    is_level = tilt <= tol
    if is_level:
        text = f"Level within {tol * 1e3:.2f} mrad (tilt {tilt * 1e3:.2f} mrad): no adjustment needed."
    else:
        moves = [c for c in corrections if c.extension >= 0.05e-3]  # below 0.05 mm: leave it
        moves.sort(key=lambda c: -c.extension)
        keep = [c.leg for c in corrections if c not in moves]
        parts = [f"the {c.leg} leg by {c.extension * 1e3:.1f} mm" for c in moves]
        text = "Lengthen " + " and ".join(parts)
        if keep:
            text += f" (leave the {' and '.join(keep)} leg{'s' if len(keep) > 1 else ''})"
        text += f" to remove a tilt of {tilt * 1e3:.2f} mrad."
    return LevelGuidance(corrections, is_level, tilt, text)


# ---------------------------------------------------------------------- sightings
@dataclass(frozen=True)
class Sighting:
    """The joint angles at which a target's centre sits on pixel (u, v).

    ``target``: the landmark's name, the id of the station whose LED is seen, or any
    label for the sun. ``pan``/``tilt`` rad (the physical joint angles at the exposure),
    ``u``/``v`` px (None while the technician has not clicked the target yet), ``t`` UTC s
    of the exposure (needed for the sun), ``observer`` the id of the station that sights
    (mutual sighting), ``pixel_sigma`` px to override the default click noise.
    """

    target: str
    pan: float
    tilt: float
    u: float | None
    v: float | None
    t: float | None = None
    observer: str | None = None
    pixel_sigma: float | None = None


@dataclass(frozen=True)
class Residual:
    """How far one sighting misses its target under the adjusted geometry (rad).

    ``horizontal`` > 0: the target lies clockwise (right) of the sighted ray;
    ``vertical`` > 0: above it. ``sigma`` the sighting's a-priori 1-sigma (rad); ``test``
    the standardised (leave-one-out) residual in sigma units from the outlier search (i.e.
    against the solution without the flagged sightings), NaN when the other sightings
    cannot check this one; ``outlier`` when ``test`` exceeded the threshold; ``used``
    whether the sighting is in the final estimate (the angles are against that estimate).
    """

    index: int
    target: str
    observer: str
    horizontal: float
    vertical: float
    sigma: float
    test: float
    outlier: bool
    used: bool

    @property
    def magnitude(self) -> float:
        """Total miss angle, rad."""
        return math.hypot(self.horizontal, self.vertical)


@dataclass(frozen=True, eq=False)
class Adjustment:
    """Result of a stationing adjustment.

    ``geometries`` station id -> adjusted UnitGeometry (single-station functions use the id
    given to them, default ``"station"``); ``parameters`` the fitted (station id, name)
    pairs in the order of ``covariance`` (rad for angles, m for east/north/up);
    ``estimates``/``sigmas`` station id -> {name: value}; east/north/up are the adjusted
    ENU position components (m). ``chi2`` of the whitened residuals of the used sightings
    and priors, ``dof`` its degrees of freedom (0: nothing checks the result).
    """

    geometries: dict[str, UnitGeometry]
    parameters: tuple[tuple[str, str], ...]
    covariance: FloatArray
    estimates: dict[str, dict[str, float]]
    sigmas: dict[str, dict[str, float]]
    residuals: tuple[Residual, ...]
    chi2: float
    dof: int
    warnings: tuple[str, ...] = ()

    def _only(self) -> str:
        if len(self.geometries) != 1:
            raise GeometryError(f"this adjustment covers stations {sorted(self.geometries)}: name the station")
        return next(iter(self.geometries))

    @property
    def geometry(self) -> UnitGeometry:
        """The adjusted geometry (single-station adjustments)."""
        return self.geometries[self._only()]

    def value(self, name: str, station: str | None = None) -> float:
        """Adjusted value of a fitted parameter (rad or m)."""
        sid = self._only() if station is None else station
        try:
            return self.estimates[sid][name]
        except KeyError:
            raise GeometryError(f"parameter {name!r} of station {sid!r} was not adjusted; adjusted: "
                                f"{', '.join(f'{s}.{n}' for s, n in self.parameters)}") from None

    def sigma(self, name: str, station: str | None = None) -> float:
        """1-sigma of a fitted parameter (rad or m)."""
        sid = self._only() if station is None else station
        self.value(name, sid)
        return self.sigmas[sid][name]

    @property
    def heading(self) -> float:
        """Adjusted heading (rad, [0, 2pi)), single-station adjustments."""
        return self.value("heading")

    @property
    def heading_sigma(self) -> float:
        return self.sigma("heading")

    @property
    def outliers(self) -> tuple[Residual, ...]:
        return tuple(r for r in self.residuals if r.outlier)

    @property
    def rms(self) -> float:
        """Root mean square miss angle of the used sightings, rad (per axis)."""
        used = [r for r in self.residuals if r.used]
        if not used:
            return float("nan")
        return math.sqrt(sum(r.horizontal**2 + r.vertical**2 for r in used) / (2 * len(used)))

    def summary(self) -> str:
        """Human-readable result: values with 1-sigma, residuals, outliers and warnings."""
        lines = []
        for sid, est in self.estimates.items():
            head = f"{sid}: " if len(self.estimates) > 1 or sid != "station" else ""
            parts = []
            for name, val in est.items():
                sig = self.sigmas[sid][name]
                if name == "heading":
                    parts.append(f"heading {math.degrees(val):.4f}° ± {sig * 1e3:.3f} mrad")
                elif name in _LEVEL:
                    parts.append(f"{name} {val * 1e3:.3f} ± {sig * 1e3:.3f} mrad")
                else:
                    parts.append(f"{name} {val:.2f} ± {sig:.2f} m")
            lines.append(head + ", ".join(parts))
        for r in self.residuals:
            who = f"{r.observer} -> {r.target}" if r.observer not in ("", "station") else r.target
            flag = "  OUTLIER" if r.outlier else ""
            test = "unchecked" if math.isnan(r.test) else f"{r.test:.1f} sigma"
            lines.append(f"  {who}: miss {r.horizontal * 1e3:+.3f} / {r.vertical * 1e3:+.3f} mrad "
                         f"(right/up, {test}){flag}{'' if r.used else ' (not used)'}")
        lines.append(f"  rms {self.rms * 1e3:.3f} mrad, chi2 {self.chi2:.1f} for {self.dof} dof")
        lines.extend(f"  {w}" for w in self.warnings)
        return "\n".join(lines)


# ---------------------------------------------------------------------- the network
@dataclass
class _Obs:
    index: int
    station: str
    target: str
    pan: float
    tilt: float
    ray: FloatArray  # body frame, unit
    sigma: float  # rad
    point: FloatArray | None = None  # fixed world point
    direction: FloatArray | None = None  # fixed world direction (at infinity)
    led_of: str | None = None  # the LED of this station (moves with its position)


def miss_angles(d: FloatArray, t: FloatArray, up: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Angles (rad) at which unit target vectors ``t`` (N, 3) lie from rays ``d`` (N, 3):
    (to the right, above), measured about each ray with ``up`` the local vertical."""
    right = np.cross(d, up)
    norm = np.linalg.norm(right, axis=-1, keepdims=True)
    # A ray straight up or down has no 'right': take the station's east instead.
    bad = norm[..., 0] < 1e-9
    if np.any(bad):
        right[bad] = np.cross(d[bad], np.array([0.0, 1.0, 0.0]))
        norm = np.linalg.norm(right, axis=-1, keepdims=True)
    right = right / norm
    upv = np.cross(right, d)
    fwd = np.einsum("ij,ij->i", t, d)
    return np.arctan2(np.einsum("ij,ij->i", t, right), fwd), np.arctan2(np.einsum("ij,ij->i", t, upv), fwd)


def _eye(geom: UnitGeometry) -> FloatArray:
    pose = geom.ground_pose
    return pose[:3, 3] + pose[:3, :3] @ geom.link_ground_azi


def led_position(geom: UnitGeometry, led_offset: ArrayLike = DEFAULT_LED_OFFSET) -> FloatArray:
    """World ENU (m) of a station's LED target: its pan-axis point (ground joint plus the
    ground->azi link) plus ``led_offset`` (m) in the station's local ENU."""
    off = np.asarray(led_offset, dtype=float)
    if off.shape != (3,) or not np.all(np.isfinite(off)):
        raise GeometryError(f"led_offset must be a finite 3-vector (m, local ENU), got {np.asarray(led_offset).tolist()}")
    return _eye(geom) + geom.local_to_world @ off


class _Network:
    """Stations, fitted parameters (offsets from the initial geometry), priors, observations."""

    def __init__(self, stations: dict[str, UnitGeometry], fit: dict[str, tuple[str, ...]],
                 priors: dict[tuple[str, str], float], obs: list[_Obs],
                 led_offsets: dict[str, FloatArray] | None = None):
        self.stations = stations
        self.names: list[tuple[str, str]] = [(sid, n) for sid in stations for n in fit.get(sid, ())]
        self.priors = [(self.names.index(key), s) for key, s in priors.items() if key in self.names]
        self.obs = obs
        self.led_offsets = led_offsets or {}
        self.by_station: dict[str, NDArray[np.intp]] = {}
        for sid in stations:
            self.by_station[sid] = np.array([i for i, o in enumerate(obs) if o.station == sid], dtype=np.intp)
        self.rays = np.array([o.ray for o in obs]).reshape(-1, 3)
        self.pans = np.array([o.pan for o in obs], dtype=float)
        self.tilts = np.array([o.tilt for o in obs], dtype=float)
        self.sigmas = np.array([o.sigma for o in obs], dtype=float)

    def geometries(self, x: FloatArray) -> dict[str, UnitGeometry]:
        changes: dict[str, dict[str, float]] = {}
        for (sid, name), dx in zip(self.names, x):
            changes.setdefault(sid, {})[name] = float(dx)
        out = {}
        for sid, geom in self.stations.items():
            ch = changes.get(sid)
            if not ch:
                out[sid] = geom
                continue
            kw: dict[str, Any] = {}
            pos = None
            for name, dx in ch.items():
                if name in _POSITION_INDEX:
                    if pos is None:
                        pos = np.array(geom.position, dtype=float)
                    pos[_POSITION_INDEX[name]] += dx
                else:
                    kw[name] = getattr(geom, name) + dx
            if pos is not None:
                kw["position"] = pos
            out[sid] = geom.replace(**kw)
        return out

    def residuals(self, x: FloatArray) -> FloatArray:
        """(N, 2) angular residuals (right, up) rad of every observation."""
        geoms = self.geometries(x)
        out = np.zeros((len(self.obs), 2))
        for sid, idx in self.by_station.items():
            if len(idx) == 0:
                continue
            geom = geoms[sid]
            pose = camera_pose(geom, self.pans[idx], self.tilts[idx])
            d = np.einsum("nij,nj->ni", pose[:, :3, :3], self.rays[idx])
            origin = pose[:, :3, 3]
            t = np.empty_like(d)
            for k, i in enumerate(idx):
                o = self.obs[i]
                if o.direction is not None:
                    t[k] = o.direction
                else:
                    p = o.point if o.led_of is None else led_position(geoms[o.led_of], self.led_offsets[o.led_of])
                    t[k] = p - origin[k]
            t /= np.linalg.norm(t, axis=-1, keepdims=True)
            h, v = miss_angles(d, t, geom.local_to_world[:, 2])
            out[idx, 0], out[idx, 1] = h, v
        return out

    def whitened(self, x: FloatArray, use: NDArray[np.bool_]) -> FloatArray:
        r = self.residuals(x)[use] / self.sigmas[use, None]
        prior = np.array([x[j] / s for j, s in self.priors])
        return np.concatenate([r.ravel(), prior])

    def heading_start(self, x: FloatArray, use: NDArray[np.bool_]) -> FloatArray:
        """Closed-form heading starts: the circular mean azimuth miss of each station's sightings."""
        x = x.copy()
        geoms = self.geometries(x)
        for j, (sid, name) in enumerate(self.names):
            if name != "heading":
                continue
            idx = [i for i in self.by_station[sid] if use[i]]
            if not idx:
                continue
            geom = geoms[sid]
            idx_a = np.array(idx)
            pose = camera_pose(geom, self.pans[idx_a], self.tilts[idx_a])
            d = np.einsum("nij,nj->ni", pose[:, :3, :3], self.rays[idx_a])
            diffs = []
            for k, i in enumerate(idx_a):
                o = self.obs[i]
                if o.direction is not None:
                    t = o.direction
                else:
                    p = o.point if o.led_of is None else led_position(geoms[o.led_of], self.led_offsets[o.led_of])
                    t = p - pose[k, :3, 3]
                dl, tl = d[k] @ geom.local_to_world, t @ geom.local_to_world
                diffs.append(math.atan2(tl[0], tl[1]) - math.atan2(dl[0], dl[1]))
            x[j] += math.atan2(np.mean(np.sin(diffs)), np.mean(np.cos(diffs)))
        return x

    def solve(self, use: NDArray[np.bool_], x0: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
        k = len(self.names)
        x = np.zeros(k) if x0 is None else x0.copy()
        x = self.heading_start(x, use) if x0 is None else x
        m = 2 * int(use.sum()) + len(self.priors)
        if m < k:
            raise GeometryError(f"{m} observations cannot determine {k} parameters")
        res = least_squares(lambda y: self.whitened(y, use), x, method="lm", x_scale="jac",
                            xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=200 * (k + 1))
        if not np.all(np.isfinite(res.x)):
            raise GeometryError("the stationing adjustment diverged (non-finite result)")
        return res.x, self.jacobian(res.x, use)

    def jacobian(self, x: FloatArray, use: NDArray[np.bool_]) -> FloatArray:
        """Central-difference Jacobian of the whitened residuals (steps 1e-6 rad / 1e-4 m)."""
        cols = []
        for j, (_, name) in enumerate(self.names):
            h = 1e-4 if name in _POSITION_INDEX else 1e-6
            xp, xm = x.copy(), x.copy()
            xp[j] += h
            xm[j] -= h
            cols.append((self.whitened(xp, use) - self.whitened(xm, use)) / (2 * h))
        return np.stack(cols, axis=-1)


def _covariance(jac: FloatArray, names: list[tuple[str, str]]) -> FloatArray:
    """(J^T J)^-1, or GeometryError naming the parameters the observations leave free."""
    scale = np.linalg.norm(jac, axis=0)
    if np.any(scale == 0.0):
        free = [f"{s}.{n}" if s != "station" else n for (s, n), c in zip(names, scale) if c == 0.0]
        raise GeometryError(f"the sightings do not determine {', '.join(free)}")
    js = jac / scale
    _, sv, vt = np.linalg.svd(js, full_matrices=False)
    if sv[-1] < 1e-7 * sv[0]:
        weak = np.abs(vt[-1])
        free = [f"{s}.{n}" if s != "station" else n for (s, n), w in zip(names, weak) if w > 0.3]
        raise GeometryError(
            f"the sightings do not determine {', '.join(free)}: sight targets spread wider in "
            "azimuth (and elevation), or fit fewer parameters"
        )
    inv = (vt.T / sv**2) @ vt
    return inv / np.outer(scale, scale)


def _tests(net: _Network, x: FloatArray, cov: FloatArray, use: NDArray[np.bool_]) -> FloatArray:
    """Standardised residual (sigma units) of every observation; NaN when unchecked.

    A used sighting: e^T (I - H_ii)^-1 e, its leave-one-out prediction error; a left-out
    one: e^T (I + J_i C J_i^T)^-1 e, its miss against the solution without it.
    """
    n = len(net.obs)
    e = net.residuals(x) / net.sigmas[:, None]
    jac = net.jacobian(x, np.ones(n, dtype=bool))[: 2 * n]
    out = np.full(n, np.nan)
    for i in range(n):
        ji = jac[2 * i:2 * i + 2]
        h = ji @ cov @ ji.T
        if use[i]:
            m = np.eye(2) - h
            if np.linalg.eigvalsh(m)[0] < 1e-6:
                continue  # the others cannot predict this sighting
        else:
            m = np.eye(2) + h
        out[i] = math.sqrt(max(0.0, float(e[i] @ np.linalg.solve(m, e[i]))))
    return out


def _adjust(net: _Network, outlier_sigma: float, reject_outliers: bool,
            can_drop: Any, warnings: list[str]) -> Adjustment:
    """Solve, snoop for outliers, and package the result."""
    n = len(net.obs)
    use = np.ones(n, dtype=bool)
    flagged: list[int] = []
    x, jac = net.solve(use)
    cov = _covariance(jac, net.names)
    while True:
        tests = _tests(net, x, cov, use)
        cand = [(tests[i], i) for i in range(n) if use[i] and not math.isnan(tests[i])]
        if not cand:
            break
        worst_t, worst = max(cand)
        if worst_t <= outlier_sigma:
            break
        if len(flagged) + 1 > (n - 1) // 2 or not can_drop(use, worst):
            warnings.append(
                f"sighting {worst} ({net.obs[worst].target}) misses by {worst_t:.1f} sigma but too few "
                "sightings remain to reject it: add sightings"
            )
            break
        flagged.append(worst)
        use = use.copy()
        use[worst] = False
        x, jac = net.solve(use, x)
        cov = _covariance(jac, net.names)
    tests = _tests(net, x, cov, use)
    if flagged and not reject_outliers:
        use = np.ones(n, dtype=bool)
        x, jac = net.solve(use, x)
        cov = _covariance(jac, net.names)
    whit = net.whitened(x, use)
    chi2 = float(whit @ whit)
    dof = len(whit) - len(net.names)
    if dof == 0:
        warnings.append("no redundancy: nothing checks these sightings (add a sighting)")
    elif chi2 / dof > 10.0:
        warnings.append(
            f"the sightings do not fit the model (chi2/dof = {chi2 / dof:.1f}): check the level, the "
            "rectification, the target coordinates and the pixel noise"
        )
    r = net.residuals(x)
    geoms = net.geometries(x)
    for sid, g in geoms.items():
        if any(s == sid and nm == "heading" for s, nm in net.names):
            geoms[sid] = g.replace(heading=g.heading % TWO_PI)
    estimates: dict[str, dict[str, float]] = {}
    sigmas: dict[str, dict[str, float]] = {}
    for j, (sid, name) in enumerate(net.names):
        g = geoms[sid]
        val = float(g.position[_POSITION_INDEX[name]]) if name in _POSITION_INDEX else float(getattr(g, name))
        estimates.setdefault(sid, {})[name] = val
        sigmas.setdefault(sid, {})[name] = math.sqrt(max(0.0, cov[j, j]))
    residuals = tuple(
        Residual(i, o.target, o.station, float(r[i, 0]), float(r[i, 1]), o.sigma, float(tests[i]),
                 i in flagged, bool(use[i]))
        for i, o in enumerate(net.obs)
    )
    for i in flagged:
        o = net.obs[i]
        warnings.insert(0, f"outlier: sighting {i} of {o.target!r}"
                        + (f" by {o.station}" if o.station != "station" else "")
                        + f" misses by {math.hypot(*r[i]) * 1e3:.2f} mrad ({tests[i]:.1f} sigma)"
                        + ("; left out" if reject_outliers else "; kept (reject_outliers=False)"))
    return Adjustment(geoms, tuple(net.names), cov, estimates, sigmas, residuals, chi2, dof, tuple(warnings))


# ---------------------------------------------------------------------- inputs
def _check_fit(fit: Iterable[str], allowed: tuple[str, ...]) -> tuple[str, ...]:
    if isinstance(fit, str):
        fit = (fit,)
    out = []
    for name in fit:
        if name not in allowed:
            raise GeometryError(f"fit: unknown parameter {name!r}; expected some of {', '.join(allowed)}")
        if name not in out:
            out.append(name)
    if not out:
        raise GeometryError(f"fit: name at least one parameter of {', '.join(allowed)}")
    return tuple(n for n in allowed if n in out)


def _check_priors(priors: Mapping[str, float] | None, fit: tuple[str, ...]) -> dict[str, float]:
    out = {}
    for name, sigma in (priors or {}).items():
        if name not in STATION_PARAMETERS:
            raise GeometryError(f"priors: unknown parameter {name!r}; expected some of {', '.join(STATION_PARAMETERS)}")
        out[name] = _positive(f"priors[{name!r}] (1-sigma, rad or m)", sigma)
    return {k: v for k, v in out.items() if k in fit}


def _sighting_ray(i: int, s: Any, camera: CameraModel) -> tuple[float, float, FloatArray, str]:
    if not isinstance(s, Sighting):
        raise GeometryError(f"sightings[{i}] must be a Sighting, got {type(s).__name__}")
    name = f"sightings[{i}] ({s.target!r})"
    if s.u is None or s.v is None:
        raise GeometryError(f"{name} has no pixel (u, v): click the target's centre on the stream first")
    pan = _finite(f"{name}.pan (rad)", s.pan)
    tilt = _finite(f"{name}.tilt (rad)", s.tilt)
    u = _finite(f"{name}.u (px)", s.u)
    v = _finite(f"{name}.v (px)", s.v)
    if not (-0.5 <= u <= camera.width - 0.5 and -0.5 <= v <= camera.height - 0.5):
        raise GeometryError(f"{name}: pixel ({u:.1f}, {v:.1f}) lies outside the {camera.width}x{camera.height} image")
    ray = camera.pixel_to_ray(np.array([u, v]))
    if not np.all(np.isfinite(ray)):
        raise GeometryError(f"{name}: pixel ({u:.1f}, {v:.1f}) has no ray under the camera's distortion model")
    return pan, tilt, ray, name


def _sigma(s: Sighting, name: str, camera: CameraModel, pixel_sigma: float, joint_sigma: float) -> float:
    px = pixel_sigma if s.pixel_sigma is None else _positive(f"{name}.pixel_sigma (px)", s.pixel_sigma)
    return math.hypot(px / math.sqrt(camera.fx * camera.fy), joint_sigma)


def _distinct_needed(fit: tuple[str, ...], priors: Mapping[str, float]) -> tuple[int, str]:
    """Fewest distinct targets that determine the fitted parameters (without priors)."""
    if any(n in fit and n not in priors for n in _POSITION):
        return 3, "a position"
    if any(n in fit and n not in priors for n in _LEVEL):
        return 2, "the level tilt"
    return 1, "a heading"


def heading_from_landmarks(
    geom: UnitGeometry,
    camera: CameraModel,
    landmarks: Mapping[str, ArrayLike],
    sightings: Sequence[Sighting],
    *,
    fit: Iterable[str] = ("heading",),
    priors: Mapping[str, float] | None = None,
    pixel_sigma: float = 0.5,
    joint_sigma: float = 0.0,
    outlier_sigma: float = 4.0,
    reject_outliers: bool = True,
    station_id: str = "station",
) -> Adjustment:
    """Heading (and optionally level tilt and position) of one unit from landmark sightings.

    ``geom`` the unit's current geometry (the start, and every parameter not fitted);
    ``camera`` its intrinsics; ``landmarks`` name -> world ENU position (m) of every
    landmark the technician chose (each must have at least one sighting); ``sightings``
    one or more per landmark (``target`` = landmark name). ``fit``: names from
    :data:`STATION_PARAMETERS` (default heading only; ``("heading", "level_pitch",
    "level_roll")`` needs >= 2 landmarks, adding ``"east", "north", "up"`` >= 3).
    ``priors`` name -> 1-sigma (rad or m) of an independent measurement centred on
    ``geom``'s value (e.g. GNSS position 1.5 m, inclinometer 2e-4 rad); a prior lifts the
    landmark minimum for that parameter. ``pixel_sigma`` px click noise and ``joint_sigma``
    rad PTU angle noise make each sighting's angular sigma. Outliers over
    ``outlier_sigma`` are flagged (and left out when ``reject_outliers``).
    Raises GeometryError naming the landmark without a sighting, the unknown landmark, the
    missing click, or the number of landmarks needed.
    """
    if not isinstance(geom, UnitGeometry):
        raise GeometryError(f"geom must be a UnitGeometry, got {type(geom).__name__}")
    if not isinstance(camera, CameraModel):
        raise GeometryError(f"camera must be a CameraModel, got {type(camera).__name__}")
    fit_t = _check_fit(fit, STATION_PARAMETERS)
    prior = _check_priors(priors, fit_t)
    pixel_sigma = _positive("pixel_sigma (px)", pixel_sigma)
    joint_sigma = _positive("joint_sigma (rad)", joint_sigma, allow_zero=True)
    outlier_sigma = _positive("outlier_sigma", outlier_sigma)
    points: dict[str, FloatArray] = {}
    for name, p in landmarks.items():
        arr = np.asarray(p, dtype=float)
        if arr.shape != (3,) or not np.all(np.isfinite(arr)):
            raise GeometryError(f"landmark {name!r}: position must be a finite ENU 3-vector (m), got {p!r}")
        points[str(name)] = arr
    if not points:
        raise GeometryError("no landmarks: choose at least one landmark with known coordinates")
    sightings = list(sightings)
    obs: list[_Obs] = []
    for i, s in enumerate(sightings):
        pan, tilt, ray, name = _sighting_ray(i, s, camera)
        if s.target not in points:
            raise GeometryError(f"{name} names an unknown landmark; landmarks are: {', '.join(points)}")
        sig = _sigma(s, name, camera, pixel_sigma, joint_sigma)
        if np.linalg.norm(points[s.target] - geom.position) < 1.0:
            raise GeometryError(f"landmark {s.target!r} is within 1 m of the station: it cannot give a direction")
        obs.append(_Obs(i, station_id, s.target, pan, tilt, ray, sig, point=points[s.target]))
    missing = [n for n in points if not any(o.target == n for o in obs)]
    if missing:
        raise GeometryError(
            f"landmark{'s' if len(missing) > 1 else ''} {', '.join(repr(m) for m in missing)} "
            f"{'have' if len(missing) > 1 else 'has'} no sighting: aim at {'each' if len(missing) > 1 else 'it'} "
            "and click it on the stream, or take it off the list"
        )
    need, what = _distinct_needed(fit_t, prior)
    if len(points) < need:
        raise GeometryError(
            f"{what} needs sightings of at least {need} different landmarks, got {len(points)} "
            f"({', '.join(points)}); fit fewer parameters or give priors"
        )

    def can_drop(use: NDArray[np.bool_], i: int) -> bool:
        left = {obs[k].target for k in range(len(obs)) if use[k] and k != i}
        return len(left) >= need and 2 * (int(use.sum()) - 1) + len(prior) > len(fit_t)

    net = _Network({station_id: geom}, {station_id: fit_t}, {(station_id, k): v for k, v in prior.items()}, obs)
    return _adjust(net, outlier_sigma, reject_outliers, can_drop, [])


# ---------------------------------------------------------------------- the sun
def sun_refraction(elevation: ArrayLike) -> FloatArray:
    """Atmospheric refraction (rad) lifting a body at geometric ``elevation`` (rad).

    Saemundsson's formula for 10 °C and 1010 hPa: R[arcmin] = 1.02 / tan(h + 10.3/(h + 5.11))
    with h in degrees; about 29' at the horizon, 1' at 45°. Zero below -2° (not sighted there).
    """
    el = np.asarray(elevation, dtype=float)
    h = np.degrees(el)
    with np.errstate(all="ignore"):
        r_arcmin = 1.02 / np.tan(np.radians(h + 10.3 / (h + 5.11)))
    return np.where(h > -2.0, np.radians(r_arcmin / 60.0), 0.0)


def heading_from_sun(
    geom: UnitGeometry,
    camera: CameraModel,
    sightings: Sequence[Sighting],
    lat_deg: float,
    lon_deg: float,
    h: float = 0.0,
    *,
    fit: Iterable[str] = ("heading",),
    priors: Mapping[str, float] | None = None,
    pixel_sigma: float = 1.0,
    joint_sigma: float = 0.0,
    refraction: bool = True,
    outlier_sigma: float = 4.0,
    reject_outliers: bool = True,
    station_id: str = "station",
) -> Adjustment:
    """Heading (optionally level tilt) of one unit from sightings of the sun's centre.

    Each sighting needs its exposure time ``t`` (UTC s): the sun moves 0.07 mrad of
    azimuth per second, so the clock must be right to a fraction of a second.
    ``lat_deg``/``lon_deg``/``h`` the station's place (degrees, HAE m): the sun's azimuth
    and elevation come from :func:`ols_app.engine.sun.sun_azel` there, in the station's own
    ENU. ``refraction`` lifts the geometric elevation by :func:`sun_refraction` (the sun
    is seen where refraction puts it). Position cannot be fitted (the sun is at infinity).
    ``pixel_sigma`` defaults to 1 px: the disc's centre is less sharp than a landmark.
    Show :data:`SOLAR_FILTER_WARNING` before the technician aims at the sun.
    """
    from ols_app.engine.sun import sun_azel  # astropy loads on first use

    if not isinstance(geom, UnitGeometry):
        raise GeometryError(f"geom must be a UnitGeometry, got {type(geom).__name__}")
    if not isinstance(camera, CameraModel):
        raise GeometryError(f"camera must be a CameraModel, got {type(camera).__name__}")
    allowed = ("heading", "level_pitch", "level_roll")
    fit_t = _check_fit(fit, allowed)
    prior = _check_priors(priors, fit_t)
    pixel_sigma = _positive("pixel_sigma (px)", pixel_sigma)
    joint_sigma = _positive("joint_sigma (rad)", joint_sigma, allow_zero=True)
    outlier_sigma = _positive("outlier_sigma", outlier_sigma)
    sightings = list(sightings)
    if not sightings:
        raise GeometryError("no sightings of the sun: aim at the sun (through a solar filter) and click its centre")
    rows = []
    for i, s in enumerate(sightings):
        pan, tilt, ray, name = _sighting_ray(i, s, camera)
        if s.t is None:
            raise GeometryError(f"{name} has no time t: a sun sighting needs the exposure time (UTC s)")
        t = _finite(f"{name}.t (UTC s)", s.t)
        rows.append((pan, tilt, ray, t, _sigma(s, name, camera, pixel_sigma, joint_sigma), s.target or "sun"))
    times = np.array([r[3] for r in rows])
    az, el = sun_azel(times, lat_deg, lon_deg, h)
    az, el = np.atleast_1d(az), np.atleast_1d(el)
    if refraction:
        el = el + sun_refraction(el)
    below = np.flatnonzero(el < 0.0)
    if len(below):
        i = int(below[0])
        raise GeometryError(f"sightings[{i}]: the sun is below the horizon at t = {times[i]:.0f} "
                            f"(elevation {math.degrees(el[i]):.2f}°): check the time and the station's place")
    dirs = local_azel_to_direction(geom, az, el)
    obs = [_Obs(i, station_id, r[5], r[0], r[1], r[2], r[4], direction=dirs[i]) for i, r in enumerate(rows)]
    need = 2 if any(n in fit_t and n not in prior for n in _LEVEL) else 1

    def can_drop(use: NDArray[np.bool_], i: int) -> bool:
        return int(use.sum()) - 1 >= need and 2 * (int(use.sum()) - 1) + len(prior) > len(fit_t)

    if len(obs) < need:
        raise GeometryError(f"the level tilt from the sun needs at least {need} sightings at different times, "
                            f"got {len(obs)}")
    net = _Network({station_id: geom}, {station_id: fit_t}, {(station_id, k): v for k, v in prior.items()}, obs)
    return _adjust(net, outlier_sigma, reject_outliers, can_drop, [])


# ---------------------------------------------------------------------- mutual sighting
def mutual_adjustment(
    stations: Mapping[str, UnitGeometry],
    cameras: Mapping[str, CameraModel] | CameraModel,
    sightings: Sequence[Sighting],
    *,
    fit_level: bool = True,
    heading_sigma: Mapping[str, float] | None = None,
    level_sigma: float | None = None,
    position_sigma: float | None = None,
    led_offsets: Mapping[str, ArrayLike] | ArrayLike = DEFAULT_LED_OFFSET,
    pixel_sigma: float = 0.5,
    joint_sigma: float = 0.0,
    outlier_sigma: float = 4.0,
    reject_outliers: bool = True,
) -> Adjustment:
    """One joint adjustment of every station's heading (and level, and position) from
    mutual sightings of the stations' LED targets (thesis 5.1.2).

    ``stations`` id -> current UnitGeometry (positions from GNSS); ``cameras`` id ->
    CameraModel of every observing station (or one model for all); ``sightings`` with ``observer`` = the sighting
    station's id and ``target`` = the id of the station whose LED sits on (u, v).
    ``fit_level`` adjusts level_pitch/level_roll too (each station must then see >= 2
    others, unless ``level_sigma`` (rad) gives the inclinometer as a prior).
    ``heading_sigma`` id -> 1-sigma (rad) of an earlier heading (landmarks, sun) kept as a
    prior. ``position_sigma`` (m, GNSS 1-sigma): also adjust every position, each held to
    its GNSS value by that prior (without absolute headings, the network can then turn
    as a whole, which only ``heading_sigma`` priors stop). ``led_offsets`` the LED's
    offset from a station's pan-axis point (m, its local ENU), one for all or id -> offset.
    Residuals carry ``observer`` and ``target``.
    """
    if not stations:
        raise GeometryError("no stations to adjust")
    geoms: dict[str, UnitGeometry] = {}
    for sid, g in stations.items():
        if not isinstance(g, UnitGeometry):
            raise GeometryError(f"stations[{sid!r}] must be a UnitGeometry, got {type(g).__name__}")
        geoms[str(sid)] = g
    pixel_sigma = _positive("pixel_sigma (px)", pixel_sigma)
    joint_sigma = _positive("joint_sigma (rad)", joint_sigma, allow_zero=True)
    outlier_sigma = _positive("outlier_sigma", outlier_sigma)
    if isinstance(led_offsets, Mapping):
        offsets = {}
        for sid in geoms:
            if sid not in led_offsets:
                raise GeometryError(f"led_offsets has no entry for station {sid!r}")
            offsets[sid] = np.asarray(led_offsets[sid], dtype=float)
    else:
        offsets = {sid: np.asarray(led_offsets, dtype=float) for sid in geoms}
    for sid, off in offsets.items():
        led_position(geoms[sid], off)  # validates
    obs: list[_Obs] = []
    for i, s in enumerate(sightings):
        if not isinstance(s, Sighting):
            raise GeometryError(f"sightings[{i}] must be a Sighting, got {type(s).__name__}")
        if s.observer not in geoms:
            raise GeometryError(f"sightings[{i}]: observer {s.observer!r} is not a station; stations are: "
                                f"{', '.join(geoms)}")
        if s.target not in geoms:
            raise GeometryError(f"sightings[{i}]: target {s.target!r} is not a station; stations are: "
                                f"{', '.join(geoms)}")
        if s.target == s.observer:
            raise GeometryError(f"sightings[{i}]: station {s.observer!r} cannot sight its own LED")
        cam = cameras if isinstance(cameras, CameraModel) else (
            cameras.get(s.observer) if isinstance(cameras, Mapping) else None)
        if not isinstance(cam, CameraModel):
            raise GeometryError(f"cameras has no CameraModel for observer {s.observer!r}")
        pan, tilt, ray, name = _sighting_ray(i, s, cam)
        obs.append(_Obs(i, s.observer, s.target, pan, tilt, ray, _sigma(s, name, cam, pixel_sigma, joint_sigma),
                        led_of=s.target))
    if not obs:
        raise GeometryError("no mutual sightings: pairs of stations must aim at each other's LED")
    h_prior = {}
    for sid, sig in (heading_sigma or {}).items():
        if sid not in geoms:
            raise GeometryError(f"heading_sigma names unknown station {sid!r}")
        h_prior[(sid, "heading")] = _positive(f"heading_sigma[{sid!r}] (rad)", sig)
    fit: dict[str, tuple[str, ...]] = {}
    priors: dict[tuple[str, str], float] = dict(h_prior)
    seen = {sid: {o.target for o in obs if o.station == sid} for sid in geoms}
    for sid in geoms:
        # A station that sights nobody keeps its heading (unless a prior holds it): it may
        # still be a target.
        names = ["heading"] if seen[sid] or (sid, "heading") in h_prior else []
        if fit_level and seen[sid]:
            if level_sigma is not None:
                names += list(_LEVEL)
                for n in _LEVEL:
                    priors[(sid, n)] = _positive("level_sigma (rad)", level_sigma)
            elif len(seen[sid]) >= 2:
                names += list(_LEVEL)
            else:
                raise GeometryError(
                    f"station {sid!r} sights only {', '.join(seen[sid])}: its level needs sightings of at "
                    "least 2 other stations (or give level_sigma, or fit_level=False)"
                )
        if position_sigma is not None:
            sig = _positive("position_sigma (m)", position_sigma)
            names += list(_POSITION)
            for n in _POSITION:
                priors[(sid, n)] = sig
        fit[sid] = tuple(names)
    unoriented = [sid for sid in geoms if not seen[sid]]
    if len(unoriented) == len(geoms):
        raise GeometryError("no station sights another: nothing to adjust")

    def can_drop(use: NDArray[np.bool_], i: int) -> bool:
        sid = obs[i].station
        left = {obs[k].target for k in range(len(obs)) if use[k] and k != i and obs[k].station == sid}
        need = 2 if (fit_level and level_sigma is None) else 1
        return len(left) >= need

    warnings = [f"station {sid!r} sights no other station: its heading is not adjusted" for sid in unoriented
                if (sid, "heading") not in h_prior]
    net = _Network(geoms, fit, priors, obs, offsets)
    return _adjust(net, outlier_sigma, reject_outliers, can_drop, warnings)


# ---------------------------------------------------------------------- LED blob
@dataclass(frozen=True)
class Blob:
    """A bright (or dark) blob's intensity-weighted centroid.

    ``u``/``v`` px (sub-pixel), ``peak`` DN above the local background, ``noise`` DN
    (1-sigma of the background), ``snr`` = peak / noise, ``area`` px above the detection
    threshold, ``background`` DN at the centroid (the fitted background plane).
    """

    u: float
    v: float
    peak: float
    noise: float
    snr: float
    area: int
    background: float

    @property
    def uv(self) -> tuple[float, float]:
        return (self.u, self.v)


def _gray(image: Any, name: str = "image") -> NDArray[np.float32]:
    if not isinstance(image, np.ndarray):
        raise VisionError(f"{name} must be a numpy array (grey or BGR), got {type(image).__name__}")
    if image.size == 0:
        raise VisionError(f"{name} is empty (shape {image.shape})")
    if image.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        raise VisionError(f"{name} must have dtype uint8, uint16 or float, got {image.dtype}")
    img = image
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    elif img.ndim == 3 and img.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        img = cv2.cvtColor(np.ascontiguousarray(img.astype(np.float32)), code)
    elif img.ndim != 2:
        raise VisionError(f"{name} must be 2-D grey (H, W) or (H, W, 1|3|4) colour, got shape {image.shape}")
    return np.asarray(img, dtype=np.float32)


def led_centroid(image: Any, near_uv: ArrayLike, radius: float = 15.0, *, min_snr: float = 6.0,
                 polarity: str = "bright") -> Blob:
    """Fine-centre on the blob near a rough position: its sub-pixel centroid (px).

    Looks within ``radius`` px of ``near_uv`` (the crosshair, or the technician's click).
    The background is the image median-filtered over the search circle's width (a blob
    smaller than the circle vanishes from it, a skyline or sky gradient stays, so neither
    pulls the centroid); pixels more than 3 noise sigmas above it form blobs, the one with the highest peak wins, and its centroid is weighted by the
    background-subtracted intensity over the blob grown by a pixel (the faint wings).
    ``polarity="dark"`` finds a dark blob instead. Raises VisionError when no blob reaches
    ``min_snr`` times the noise (naming the peak and the noise found), or when the blob
    touches the search circle (it is larger than ``radius`` or cut off).
    """
    img = _gray(image)
    # Integer images are quantised (a flat sky has MAD 0): never trust less than 0.3 DN.
    noise_floor = 0.3 if image.dtype in (np.uint8, np.uint16) else 1e-6 * max(1.0, float(np.abs(img).max()))
    try:
        u0, v0 = (float(a) for a in np.asarray(near_uv, dtype=float).ravel())
    except (TypeError, ValueError):
        raise VisionError(f"near_uv must be a (u, v) pixel pair, got {near_uv!r}") from None
    if not (math.isfinite(u0) and math.isfinite(v0)):
        raise VisionError(f"near_uv must be finite, got {near_uv!r}")
    if isinstance(radius, bool) or not isinstance(radius, numbers.Real) or not (math.isfinite(radius) and radius >= 2):
        raise VisionError(f"radius must be a number of pixels >= 2, got {radius!r}")
    if polarity not in ("bright", "dark"):
        raise VisionError(f"polarity must be 'bright' or 'dark', got {polarity!r}")
    min_snr = float(min_snr)
    h, w = img.shape
    if not (-0.5 <= u0 <= w - 0.5 and -0.5 <= v0 <= h - 0.5):
        raise VisionError(f"near_uv ({u0:.1f}, {v0:.1f}) lies outside the {w}x{h} image")
    ring = max(3.0, 0.25 * radius)
    outer = radius + ring
    x0, x1 = max(0, int(math.floor(u0 - outer))), min(w, int(math.ceil(u0 + outer)) + 1)
    y0, y1 = max(0, int(math.floor(v0 - outer))), min(h, int(math.ceil(v0 + outer)) + 1)
    win = img[y0:y1, x0:x1].astype(np.float64)
    if polarity == "dark":
        win = -win
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float64)
    dist = np.hypot(xx - u0, yy - v0)
    inside = dist <= radius
    if inside.sum() < 4 or min(win.shape) < 5:
        raise VisionError(f"near_uv ({u0:.1f}, {v0:.1f}) is too close to the image edge for radius {radius:g} px")
    # Background: a median filter wider than the blob removes the blob but keeps the
    # skyline, sky gradients and terrain shading behind it, so they do not pull the
    # centroid. Start narrow (a point-like LED) and widen for a larger blob (the sun).
    k_max = 2 * int(round(radius)) + 1
    k = min(9, k_max)
    while True:
        ky = min(k, 2 * ((win.shape[0] - 1) // 2) + 1)
        kx = min(k, 2 * ((win.shape[1] - 1) // 2) + 1)
        bg = median_filter(win, size=(ky, kx), mode="reflect")
        sig = win - bg
        dev = sig[inside]
        noise = max(1.4826 * float(np.median(np.abs(dev - np.median(dev)))), noise_floor)
        sig = sig * inside
        mask = ((sig > 3.0 * noise) & inside).astype(np.uint8)
        count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if count <= 1:
            raise VisionError(
                f"no {polarity} blob within {radius:g} px of ({u0:.1f}, {v0:.1f}): nothing above 3 x the noise "
                f"({noise:.2f} DN); aim closer or check the target is lit"
            )
        peaks = np.array([sig[labels == j].max() for j in range(1, count)])
        best = int(np.argmax(peaks)) + 1
        extent = int(max(stats[best, cv2.CC_STAT_WIDTH], stats[best, cv2.CC_STAT_HEIGHT]))
        if 2 * extent + 1 <= k or k >= k_max:
            break
        k = min(k_max, 4 * extent + 1)
    comp = labels == best
    peak = float(sig[comp].max())
    if peak < min_snr * noise:
        raise VisionError(
            f"no {polarity} blob within {radius:g} px of ({u0:.1f}, {v0:.1f}): the brightest reaches "
            f"{peak:.1f} DN over the background, {peak / noise:.1f} x the noise ({noise:.2f} DN); "
            f"needs {min_snr:g} x (a blob wider than the radius counts as background: use a larger radius)"
        )
    grown = cv2.dilate(comp.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & inside
    if np.any(comp & (dist > radius - 1.5)):
        raise VisionError(f"the blob near ({u0:.1f}, {v0:.1f}) reaches the {radius:g} px search radius: "
                          "it is larger than the radius or cut off; use a larger radius")
    wts = np.clip(sig, 0.0, None) * grown
    total = float(wts.sum())
    uc = float((wts * xx).sum() / total)
    vc = float((wts * yy).sum() / total)
    level = float(bg[int(round(vc)) - y0, int(round(uc)) - x0])
    return Blob(uc, vc, peak, noise, peak / noise, int(comp.sum()), -level if polarity == "dark" else level)
