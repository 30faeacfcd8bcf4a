"""Bearings, per-station bearing tracks and the 3-D track filter.

A :class:`Bearing` is one station's measured world direction to a target at an exposure
time, with an isotropic angular 1-sigma. A :class:`BearingTrack` holds one station's
recent bearings of one object and interpolates them to any epoch, so that stations with
different, unsynchronised frame rates can be triangulated at common epochs; the
returned sigma grows with the interpolation gap (the target's angular motion between
frames is unknown) and with extrapolation.

:class:`TrackFilter` is a constant-velocity Kalman filter in the world ENU frame, state
``[e, n, u, ve, vn, vu]`` (m, m/s), driven by white acceleration of spectral density
``q`` (m²/s³) on each axis. It takes triangulated fixes with their covariance, and
bearing-only updates (an EKF on the two angles) while only one station sees the target.

Angles are radians, times seconds (UTC exposure time), lengths metres.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Hashable

import numpy as np
from scipy.stats import chi2 as _chi2

from ols_app.engine.errors import GeometryError

__all__ = [
    "Bearing",
    "BearingTrack",
    "TrackFilter",
    "bearing_residual",
    "nees",
    "nees_bounds",
    "tangent_basis",
]


# ------------------------------------------------------------------------ bearings


def _finite(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise GeometryError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise GeometryError(f"{name}: expected a finite number, got {v!r}")
    return v


@dataclass
class Bearing:
    """One measured world bearing.

    t: exposure time, UTC s. station: station id. az: azimuth (rad, clockwise from
    north), el: elevation (rad), both in the world ENU frame. sigma: isotropic angular
    1-sigma (rad) or None when unknown (offline re-fusion estimates it). target: a global
    target label when the source knows it (e.g. after a cue). seq: the station's sequence
    number. track_id: the station's local track id (bearings of one id form one
    :class:`BearingTrack`).
    """

    t: float
    station: str
    az: float
    el: float
    sigma: float | None = None
    target: str | None = None
    seq: int | None = None
    track_id: Hashable | None = None

    def __post_init__(self) -> None:
        self.t = _finite("bearing t", self.t)
        self.az = _finite("bearing az", self.az)
        self.el = _finite("bearing el", self.el)
        if not isinstance(self.station, str) or not self.station:
            raise GeometryError(f"bearing station: expected a non-empty id, got {self.station!r}")
        if abs(self.el) > math.pi / 2 + 1e-12:
            raise GeometryError(f"bearing el: expected an elevation in [-pi/2, pi/2] rad, got {self.el!r}")
        if self.sigma is not None:
            s = _finite("bearing sigma", self.sigma)
            if not s > 0:
                raise GeometryError(f"bearing sigma: expected an angle > 0 rad, got {s!r}")
            self.sigma = s

    @property
    def direction(self) -> np.ndarray:
        """World ENU unit vector (3,) of the bearing."""
        ce = math.cos(self.el)
        return np.array([ce * math.sin(self.az), ce * math.cos(self.az), math.sin(self.el)])


def tangent_basis(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors (e_az, e_el) across unit directions d (..., 3).

    e_az is horizontal toward increasing azimuth, e_el toward increasing elevation (the
    same basis the triangulation's residuals use); a vertical ray uses north for up.
    """
    d = np.asarray(d, dtype=float)
    e_az = np.cross(d, [0.0, 0.0, 1.0])
    norm = np.linalg.norm(e_az, axis=-1, keepdims=True)
    vertical = norm[..., 0] < 1e-9
    if np.any(vertical):
        e_az = np.where(vertical[..., None], np.cross(d, [0.0, 1.0, 0.0]), e_az)
        norm = np.linalg.norm(e_az, axis=-1, keepdims=True)
    e_az = e_az / norm
    return e_az, np.cross(e_az, d)


def bearing_residual(point, origin, direction) -> tuple[np.ndarray, np.ndarray]:
    """Angular residual of ``point`` seen from ``origin`` against a measured ``direction``.

    point, origin, direction: (..., 3) (ENU m, m, unit). Returns (r (..., 2) rad: toward
    increasing azimuth and elevation, as the triangulation defines them; H (..., 2, 3)
    its Jacobian with respect to the point, 1/m). The point must lie in front of the ray.
    """
    d = np.asarray(direction, dtype=float)
    e1, e2 = tangent_basis(d)
    v = np.asarray(point, dtype=float) - np.asarray(origin, dtype=float)
    a = np.sum(e1 * v, axis=-1)
    b = np.sum(e2 * v, axis=-1)
    c = np.sum(d * v, axis=-1)
    c = np.where(np.abs(c) < 1e-9, 1e-9, c)
    ra, rb = a / c, b / c
    Ha = (e1 - ra[..., None] * d) / c[..., None]
    Hb = (e2 - rb[..., None] * d) / c[..., None]
    return np.stack([ra, rb], axis=-1), np.stack([Ha, Hb], axis=-2)


# ------------------------------------------------------------------ bearing tracks


class BearingTrack:
    """Recent bearings of one object seen by one station, interpolated to any epoch.

    keep: seconds of history kept behind the newest bearing. max_gap: bearings further
    apart than this (s) are not interpolated across. max_extrapolation: how far (s)
    beyond the first or last bearing :meth:`at` still answers. angular_accel: the
    largest angular acceleration (rad/s²) assumed for the object's apparent motion; it
    bounds the interpolation error between frames. angular_rate_sigma: prior 1-sigma of
    the angular rate (rad/s) when there is a single bearing to extrapolate from.
    """

    def __init__(
        self,
        station: str,
        key: Hashable = None,
        *,
        keep: float = 5.0,
        max_gap: float = 2.0,
        max_extrapolation: float = 0.1,
        angular_accel: float = 0.02,
        angular_rate_sigma: float = 0.05,
    ) -> None:
        for name, value in (("keep", keep), ("max_gap", max_gap), ("angular_accel", angular_accel),
                            ("angular_rate_sigma", angular_rate_sigma)):
            if not (math.isfinite(value) and value > 0):
                raise GeometryError(f"BearingTrack {name}: expected a finite value > 0, got {value!r}")
        if not (math.isfinite(max_extrapolation) and max_extrapolation >= 0):
            raise GeometryError(f"BearingTrack max_extrapolation: expected seconds >= 0, got {max_extrapolation!r}")
        self.station = station
        self.key = key
        self.keep = float(keep)
        self.max_gap = float(max_gap)
        self.max_extrapolation = float(max_extrapolation)
        self.angular_accel = float(angular_accel)
        self.angular_rate_sigma = float(angular_rate_sigma)
        self.label: str | None = None  # the newest global target label seen
        self._t: list[float] = []
        self._d: list[tuple[float, float, float]] = []
        self._s: list[float] = []
        self._b: list[Bearing] = []

    def __len__(self) -> int:
        return len(self._t)

    @property
    def t_first(self) -> float:
        return self._t[0] if self._t else math.nan

    @property
    def t_last(self) -> float:
        return self._t[-1] if self._t else math.nan

    @property
    def latest(self) -> Bearing | None:
        """The newest bearing (by exposure time)."""
        return self._b[-1] if self._b else None

    def bearings(self) -> list[Bearing]:
        """The kept bearings, oldest first."""
        return list(self._b)

    def add(self, bearing: Bearing, sigma: float | None = None) -> None:
        """Store a bearing (out-of-order arrivals are sorted in). ``sigma`` (rad) stands
        in when the bearing has none."""
        s = bearing.sigma if bearing.sigma is not None else sigma
        if s is None or not (math.isfinite(s) and s > 0):
            raise GeometryError(
                f"bearing of station {bearing.station!r} at t={bearing.t!r} has no sigma and no default was given"
            )
        ce = math.cos(bearing.el)
        d = (ce * math.sin(bearing.az), ce * math.cos(bearing.az), math.sin(bearing.el))
        if not self._t or bearing.t >= self._t[-1]:
            i = len(self._t)
        else:
            i = bisect.bisect_right(self._t, bearing.t)
        self._t.insert(i, bearing.t)
        self._d.insert(i, d)
        self._s.insert(i, float(s))
        self._b.insert(i, bearing)
        if bearing.target is not None:
            self.label = bearing.target
        # forget history older than `keep` behind the newest
        cut = bisect.bisect_left(self._t, self._t[-1] - self.keep)
        if cut > 0:
            del self._t[:cut], self._d[:cut], self._s[:cut], self._b[:cut]

    def at(self, t: float, epoch_interval: float | None = None) -> tuple[np.ndarray, float] | None:
        """Unit direction (3,) and angular 1-sigma (rad) of the object at epoch t, or None.

        Between two bearings the direction is interpolated along the great circle. The
        variance is the interpolation-weighted mix of the two bearings' variances (not
        the smaller variance of the blend: neighbouring epochs share bearings, so their
        errors are correlated) plus the motion bound ``angular_accel * w(1-w) h² / 2``
        for a gap h. When epochs come faster than the bearings (``epoch_interval`` s
        shorter than the gap), each bearing feeds several epochs and the variance is
        scaled by gap / epoch_interval so its information is not counted more than once;
        when they come at least two gaps apart no bearing is shared and the blend's own
        variance ``(1-w)² s0² + w² s1²`` applies (linearly in between).
        Up to ``max_extrapolation`` beyond the ends the direction is extrapolated with
        the last angular rate, the variance grows with the rate's uncertainty and is
        scaled by (|extrapolation| + last gap) / epoch_interval, as every epoch out there
        reuses the same end bearings.
        None when t lies further outside or inside a gap longer than ``max_gap``.
        """
        n = len(self._t)
        if n == 0:
            return None
        ts = self._t
        if t < ts[0] - self.max_extrapolation or t > ts[-1] + self.max_extrapolation:
            return None
        i = bisect.bisect_right(ts, t)
        if 0 < i < n:
            t0, t1 = ts[i - 1], ts[i]
            h = t1 - t0
            if h > self.max_gap:
                return None
            w = (t - t0) / h if h > 0 else 0.0
            d0, d1 = self._d[i - 1], self._d[i]
            d = _nlerp(d0, d1, w)
            v0, v1 = self._s[i - 1] ** 2, self._s[i] ** 2
            var = (1.0 - w) * v0 + w * v1
            if epoch_interval is not None and epoch_interval > 0:
                if h > epoch_interval:
                    var *= h / epoch_interval
                elif epoch_interval > h:
                    # epochs at least two gaps apart share no bearing: the errors are
                    # independent and the blend's own variance applies
                    f = min(1.0, epoch_interval / h - 1.0)
                    var += f * ((1.0 - w) ** 2 * v0 + w * w * v1 - var)
            motion = 0.5 * self.angular_accel * w * (1.0 - w) * h * h
            return np.array(d), math.sqrt(var + motion * motion)
        # outside the span (or exactly at its last bearing): extrapolate from one end
        d, var, motion, span = self._from_end(t)
        if epoch_interval is not None and epoch_interval > 0 and span > epoch_interval:
            var *= span / epoch_interval  # every epoch out here reuses the same end bearings
        return np.array(d), math.sqrt(var + motion * motion)

    def extrapolate(self, t: float) -> tuple[np.ndarray, float] | None:
        """Direction (3,) and angular 1-sigma (rad) predicted at t from the nearest end
        of the track with its last angular rate, however far outside the span t lies up
        to ``max_gap`` (used to link new bearings to the track); None beyond that."""
        if not self._t:
            return None
        end = self._t[0] if t < self._t[0] else self._t[-1]
        if abs(t - end) > self.max_gap:
            return None
        d, var, motion, _ = self._from_end(t)
        return np.array(d), math.sqrt(var + motion * motion)

    def _from_end(self, t: float):
        """(direction, noise variance, motion bound, span of reused time) continuing the
        angular rate of the two bearings at the nearest end of the track to t."""
        n = len(self._t)
        j, k = (0, 1) if t < self._t[0] else (n - 1, n - 2)
        tau = t - self._t[j]
        dj, var = self._d[j], self._s[j] ** 2
        h = self._t[j] - self._t[k] if n >= 2 else 0.0  # signed: the motion k -> j continues
        if tau != 0.0 and h != 0.0 and abs(h) <= self.max_gap:
            f = tau / h
            dk = self._d[k]
            d = _normalise((dj[0] + f * (dj[0] - dk[0]), dj[1] + f * (dj[1] - dk[1]), dj[2] + f * (dj[2] - dk[2])))
            var += f * f * (self._s[j] ** 2 + self._s[k] ** 2)
        else:
            d = dj
            var += (self.angular_rate_sigma * tau) ** 2
        return d, var, 0.5 * self.angular_accel * tau * tau, abs(tau) + abs(h)


def _normalise(v: tuple[float, float, float]) -> tuple[float, float, float]:
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return (v[0] / n, v[1] / n, v[2] / n)


def _nlerp(a, b, w: float) -> tuple[float, float, float]:
    """Great-circle interpolation of unit vectors (normalised linear blend; the angle
    error against a true slerp is of third order in the small inter-frame angle)."""
    u = 1.0 - w
    return _normalise((u * a[0] + w * b[0], u * a[1] + w * b[1], u * a[2] + w * b[2]))


# ---------------------------------------------------------------------- the filter


def _transition(dt: float) -> np.ndarray:
    F = np.eye(6)
    F[0, 3] = F[1, 4] = F[2, 5] = dt
    return F


def _process_noise(dt: float, q: float) -> np.ndarray:
    """Discrete white-acceleration noise (6x6) over dt for spectral density q (m²/s³)."""
    Q = np.zeros((6, 6))
    a, b, c = q * dt**3 / 3.0, q * dt**2 / 2.0, q * dt
    for k in range(3):
        Q[k, k] = a
        Q[k, k + 3] = Q[k + 3, k] = b
        Q[k + 3, k + 3] = c
    return Q


def _check_cov(name: str, value, n: int) -> np.ndarray:
    try:
        m = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise GeometryError(f"{name}: expected a {n}x{n} covariance matrix of numbers") from None
    if m.shape != (n, n) or not np.all(np.isfinite(m)):
        raise GeometryError(f"{name}: expected a finite {n}x{n} covariance, got shape {m.shape}")
    m = 0.5 * (m + m.T)
    if np.min(np.linalg.eigvalsh(m)) <= 0:
        raise GeometryError(f"{name}: covariance must be positive definite")
    return m


def _check_vec(name: str, value, n: int = 3) -> np.ndarray:
    try:
        v = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise GeometryError(f"{name}: expected {n} numbers") from None
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise GeometryError(f"{name}: expected {n} finite numbers, got {np.asarray(value).tolist()!r}")
    return v


class TrackFilter:
    """3-D constant-velocity Kalman filter with white-acceleration process noise.

    t: time of the initial state (s). position: (3,) ENU m and position_covariance
    (3x3, m²), e.g. a triangulated fix. velocity: (3,) m/s (default zero) with
    ``velocity_sigma`` (m/s, isotropic 1-sigma) or a full ``velocity_covariance``.
    q: white-acceleration spectral density per axis (m²/s³): the acceleration the
    target may add over a time T has a 1-sigma of about sqrt(q / T).
    """

    def __init__(
        self,
        t: float,
        position,
        position_covariance,
        *,
        velocity=None,
        velocity_sigma: float = 30.0,
        velocity_covariance=None,
        q: float = 1.0,
    ) -> None:
        self.t = _finite("t", t)
        if not (math.isfinite(q) and q >= 0):
            raise GeometryError(f"q: expected a white-acceleration spectral density >= 0 m²/s³, got {q!r}")
        self.q = float(q)
        x = np.zeros(6)
        x[:3] = _check_vec("position", position)
        if velocity is not None:
            x[3:] = _check_vec("velocity", velocity)
        P = np.zeros((6, 6))
        P[:3, :3] = _check_cov("position_covariance", position_covariance, 3)
        if velocity_covariance is not None:
            P[3:, 3:] = _check_cov("velocity_covariance", velocity_covariance, 3)
        else:
            if not (math.isfinite(velocity_sigma) and velocity_sigma > 0):
                raise GeometryError(f"velocity_sigma: expected m/s > 0, got {velocity_sigma!r}")
            P[3:, 3:] = np.eye(3) * velocity_sigma**2
        self.x = x
        self.P = P

    # -- state access
    @property
    def position(self) -> np.ndarray:
        return self.x[:3].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.x[3:].copy()

    @property
    def covariance(self) -> np.ndarray:
        """6x6 state covariance (m², m²/s, m²/s²)."""
        return self.P.copy()

    @property
    def position_covariance(self) -> np.ndarray:
        return self.P[:3, :3].copy()

    def copy(self) -> "TrackFilter":
        other = TrackFilter.__new__(TrackFilter)
        other.t, other.q, other.x, other.P = self.t, self.q, self.x.copy(), self.P.copy()
        return other

    # -- propagation
    def predicted(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(state (6,), covariance (6,6)) propagated to t without changing the filter."""
        dt = float(t) - self.t
        F = _transition(dt)
        return F @ self.x, F @ self.P @ F.T + _process_noise(abs(dt), self.q)

    def predict(self, t: float) -> None:
        """Propagate the state to time t (s); t before the filter's time is an error."""
        t = _finite("t", t)
        dt = t - self.t
        if dt < -1e-9:
            raise GeometryError(f"predict: t={t!r} is before the filter's time {self.t!r} (no retrodiction)")
        if dt > 0:
            F = _transition(dt)
            self.x = F @ self.x
            self.P = F @ self.P @ F.T + _process_noise(dt, self.q)
            self.t = t

    # -- updates
    def _update(self, r: np.ndarray, H: np.ndarray, R: np.ndarray) -> float:
        """Kalman update with innovation r (= z - h(x)), Jacobian H (m x 6) and noise R;
        returns the normalised innovation squared. Joseph form keeps P symmetric PSD."""
        PHt = self.P @ H.T
        S = H @ PHt + R
        K = np.linalg.solve(S, PHt.T).T
        nis = float(r @ np.linalg.solve(S, r))
        self.x = self.x + K @ r
        IKH = np.eye(6) - K @ H
        self.P = IKH @ self.P @ IKH.T + K @ R @ K.T
        self.P = 0.5 * (self.P + self.P.T)
        return nis

    def update_position(self, z, R, *, check: bool = True) -> float:
        """Update with a position fix z (3,) ENU m of covariance R (3x3, m²), e.g. a
        triangulation. Returns the fix's normalised innovation squared (chi² 3 dof).
        check=False skips the input checks (for callers whose R is positive definite
        by construction)."""
        if check:
            z = _check_vec("z", z)
            R = _check_cov("R", R, 3)
        P = self.P
        Sinv = np.linalg.inv(P[:3, :3] + R)
        K = P[:, :3] @ Sinv
        r = z - self.x[:3]
        nis = float(r @ Sinv @ r)
        self.x = self.x + K @ r
        IKH = np.eye(6)
        IKH[:, :3] -= K
        P = IKH @ P @ IKH.T + K @ R @ K.T
        self.P = 0.5 * (P + P.T)
        return nis

    def position_nis(self, z, R) -> float:
        """Normalised innovation squared a fix (z, R) would have, without updating."""
        S = self.P[:3, :3] + np.asarray(R, float)
        r = np.asarray(z, float) - self.x[:3]
        return float(r @ np.linalg.solve(S, r))

    def update_direction(self, origin, direction, sigma: float) -> float:
        """EKF update with a bearing given as a world unit ``direction`` from ``origin``
        (ENU m) with isotropic angular 1-sigma ``sigma`` (rad).

        The measurement is the angular residual of the predicted position against the
        ray in the ray's tangent plane (zero for a perfect fit), so azimuth wrap-around
        and the pole of elevation do not arise. Returns the NIS (chi² 2 dof).
        """
        o = _check_vec("origin", origin)
        d = _check_vec("direction", direction)
        n = np.linalg.norm(d)
        if n < 1e-12:
            raise GeometryError("direction: expected a non-zero vector")
        d = d / n
        s = _finite("sigma", sigma)
        if not s > 0:
            raise GeometryError(f"sigma: expected an angle > 0 rad, got {s!r}")
        if float(d @ (self.x[:3] - o)) <= 0:
            raise GeometryError("update_direction: the track lies behind the bearing's origin")
        r, Hp = bearing_residual(self.x[:3], o, d)
        H = np.zeros((2, 6))
        H[:, :3] = Hp
        return self._update(-r, H, np.eye(2) * s * s)

    def update_bearing(self, origin, az: float, el: float, sigma: float) -> float:
        """EKF update with a world bearing (az, el rad) from ``origin`` (ENU m) of angular
        1-sigma ``sigma`` (rad), for periods when one station alone sees the target."""
        az, el = _finite("az", az), _finite("el", el)
        ce = math.cos(el)
        return self.update_direction(origin, (ce * math.sin(az), ce * math.cos(az), math.sin(el)), sigma)

    def nees(self, truth_position, truth_velocity=None) -> float:
        """Normalised estimation error squared against the truth: 3 dof for a position,
        6 dof when the true velocity is given too."""
        p = _check_vec("truth_position", truth_position)
        if truth_velocity is None:
            return nees(self.x[:3] - p, self.P[:3, :3])
        v = _check_vec("truth_velocity", truth_velocity)
        return nees(self.x - np.concatenate([p, v]), self.P)


def nees(error, covariance) -> float | np.ndarray:
    """e^T P^-1 e for errors (..., n) and covariances (..., n, n); batched."""
    e = np.asarray(error, dtype=float)
    P = np.asarray(covariance, dtype=float)
    sol = np.linalg.solve(P, e[..., None])[..., 0]
    out = np.sum(e * sol, axis=-1)
    return float(out) if out.ndim == 0 else out


def nees_bounds(n_samples: int, dof: int, probability: float = 0.99) -> tuple[float, float]:
    """Two-sided acceptance interval of the MEAN of n_samples independent NEES values of
    ``dof`` degrees of freedom under a consistent filter (chi² of n_samples * dof dof)."""
    if n_samples < 1 or dof < 1 or not 0 < probability < 1:
        raise GeometryError("nees_bounds: expected n_samples >= 1, dof >= 1 and 0 < probability < 1")
    alpha = 1.0 - probability
    k = n_samples * dof
    return float(_chi2.ppf(alpha / 2, k) / n_samples), float(_chi2.ppf(1 - alpha / 2, k) / n_samples)
