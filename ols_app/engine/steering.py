"""Where a station points: step-stare scan patterns, cue search paths and the rate servo
that keeps a tracked target centred (pure computation; the worker drives the PTU).

Angles in rad, rates in rad/s, times in s. Directions are world ENU unit vectors.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ols_app.engine.camera_model import CameraModel
from ols_app.engine.errors import GeometryError
from ols_app.engine.kinematics import UnitGeometry, aim, local_azel_to_direction

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Stare:
    """One scan position: joint angles and how long to look."""

    pan: float
    tilt: float
    dwell: float


@dataclass(frozen=True)
class ScanConfig:
    """A sector relative to the station heading and the elevations to cover (rad)."""

    half_width: float = math.radians(60.0)  # sector half width about the heading (local az)
    centre: float = 0.0  # sector centre relative to the heading
    el_min: float = math.radians(3.0)  # lowest elevation the scan must see
    el_max: float = math.radians(45.0)
    overlap: float = 0.15  # fraction of the field of view shared by neighbouring stares
    dwell: float = 2.5  # s per stare: the background model settles, then a target must be confirmed

    def __post_init__(self) -> None:
        for name in ("half_width", "el_min", "el_max", "dwell"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise GeometryError(f"scan: {name} must be finite, got {v!r}")
        if not 0 < self.half_width <= math.pi:
            raise GeometryError(f"scan: half_width must be in (0, pi] rad, got {self.half_width!r}")
        if not self.el_min < self.el_max:
            raise GeometryError(f"scan: el_min {self.el_min!r} must be below el_max {self.el_max!r}")
        if not 0 <= self.overlap < 0.9:
            raise GeometryError(f"scan: overlap must be in [0, 0.9), got {self.overlap!r}")
        if self.dwell <= 0:
            raise GeometryError(f"scan: dwell must be positive seconds, got {self.dwell!r}")


def scan_pattern(geom: UnitGeometry, camera: CameraModel, config: ScanConfig = ScanConfig()) -> list[Stare]:
    """Step-stare positions covering the sector, row by row in a boustrophedon order.

    Positions the unit cannot reach are dropped; a sector the unit cannot see at all raises.
    """
    hfov, vfov, _ = camera.field_of_view()
    step_az = hfov * (1.0 - config.overlap)
    step_el = vfov * (1.0 - config.overlap)
    n_az = max(1, math.ceil((2 * config.half_width - hfov) / step_az) + 1) if 2 * config.half_width > hfov else 1
    n_el = max(1, math.ceil((config.el_max - config.el_min - vfov) / step_el) + 1) \
        if config.el_max - config.el_min > vfov else 1
    az_c = config.centre + (np.arange(n_az) - (n_az - 1) / 2) * step_az
    el_c = config.el_min + vfov / 2 + np.arange(n_el) * step_el
    out: list[Stare] = []
    near = (0.0, 0.0)
    for row, el in enumerate(el_c):
        cols = az_c if row % 2 == 0 else az_c[::-1]
        for rel_az in cols:
            d = local_azel_to_direction(geom, geom.heading + rel_az, el)
            a = aim(geom, camera, direction=d, near=near)
            if a.reachable:
                out.append(Stare(float(a.pan), float(a.tilt), config.dwell))
                near = (a.pan, a.tilt)
    if not out:
        raise GeometryError("scan: no position of the sector is within the unit's joint limits")
    return out


def ray_search_points(origin_other: ArrayLike, direction_other: ArrayLike, station_eye: ArrayLike,
                      camera: CameraModel, range_min: float = 200.0, range_max: float = 4000.0,
                      overlap: float = 0.3, height_band: tuple[float, float] = (20.0, 600.0)) -> list[FloatArray]:
    """World points along another station's bearing ray whose directions, seen from
    ``station_eye``, are about one field of view apart: the stares of an epipolar search.
    Those at a height (world up, m) inside ``height_band``, where drones fly, come first,
    the middle of them first; then the rest, nearest the band first."""
    o = np.asarray(origin_other, float)
    d = np.asarray(direction_other, float)
    eye = np.asarray(station_eye, float)
    if not (np.all(np.isfinite(o)) and np.all(np.isfinite(d)) and np.linalg.norm(d) > 0):
        raise GeometryError("ray search: origin and direction must be finite, direction non-zero")
    if not 0 < range_min < range_max:
        raise GeometryError(f"ray search: need 0 < range_min < range_max, got {range_min!r}, {range_max!r}")
    d = d / np.linalg.norm(d)
    vfov = camera.field_of_view()[1]
    step = vfov * (1.0 - overlap)
    rs = np.geomspace(range_min, range_max, 200)
    pts = o + rs[:, None] * d
    dirs = pts - eye
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    out = [pts[0]]
    last = dirs[0]
    for p, u in zip(pts[1:], dirs[1:]):
        if math.acos(min(1.0, float(last @ u))) >= step:
            out.append(p)
            last = u
    if not np.allclose(out[-1], pts[-1]):
        out.append(pts[-1])
    # search where drones fly first (a low ray's far end is high above the ground, its
    # near end in the ground clutter), the middle of that first: most targets are neither
    # very near nor very far
    lo, hi = height_band
    off = [max(lo - float(p[2]), float(p[2]) - hi, 0.0) for p in out]
    inside = [i for i, o_ in enumerate(off) if o_ == 0.0]
    mid = (inside[0] + inside[-1]) / 2.0 if inside else (len(out) - 1) / 2.0
    order = sorted(range(len(out)), key=lambda i: (off[i] > 0.0, off[i], abs(i - mid)))
    return [out[i] for i in order]


@dataclass
class ServoConfig:
    gain: float = 2.5  # 1/s: a 1 mrad error asks for 2.5 mrad/s on top of the feed-forward
    max_rate: float = math.radians(40.0)  # rad/s
    deadband: float = 0.2e-3  # rad: below this the loop only feeds forward
    rate_filter_s: float = 0.5  # time constant of the target's angular-rate estimate


class RateServo:
    """Velocity-mode servo keeping a target on the principal point.

    Each tracked frame gives the joint angles that would centre the target at the frame's
    exposure time (from :func:`aim`); their filtered rate of change is the feed-forward,
    the remaining error (extrapolated to now) is closed with a proportional gain.
    """

    def __init__(self, config: ServoConfig | None = None):
        self.config = config or ServoConfig()
        self._last: tuple[float, float, float] | None = None  # (t, pan*, tilt*)
        self.rate = np.zeros(2)  # filtered target joint rates, rad/s

    def reset(self) -> None:
        self._last = None
        self.rate = np.zeros(2)

    def update(self, t_exposure: float, wanted: tuple[float, float], now: float,
               current: tuple[float, float]) -> tuple[float, float]:
        """Rates (pan, tilt) rad/s to command at ``now`` given the joint angles ``wanted`` that
        centre the target at ``t_exposure`` and the ``current`` joint angles at ``now``."""
        cfg = self.config
        w = np.array(wanted, float)
        if self._last is not None:
            dt = t_exposure - self._last[0]
            if 1e-3 < dt < 2.0:
                d = w - np.array(self._last[1:])
                d[0] = (d[0] + math.pi) % (2 * math.pi) - math.pi
                alpha = min(1.0, dt / cfg.rate_filter_s)
                self.rate = (1 - alpha) * self.rate + alpha * (d / dt)
        self._last = (t_exposure, float(w[0]), float(w[1]))
        lead = max(0.0, min(0.5, now - t_exposure))
        err = w + self.rate * lead - np.array(current, float)
        err[0] = (err[0] + math.pi) % (2 * math.pi) - math.pi
        fb = np.where(np.abs(err) > cfg.deadband, cfg.gain * err, 0.0)
        cmd = np.clip(self.rate + fb, -cfg.max_rate, cfg.max_rate)
        return float(cmd[0]), float(cmd[1])
