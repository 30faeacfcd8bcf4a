"""Simulated truth for the fusion tests: station layouts, trajectories and noisy bearings.

Bearings are exact lines of sight from each station to the true position at the
station's true exposure time, turned by a 2-D Gaussian angle in the tangent plane
(isotropic angular noise of the given sigma), then expressed as world az/el.
"""
from __future__ import annotations

import math

import numpy as np

from ols_app.engine.geodesy import enu_to_aer
from ols_app.engine.tracking import Bearing


def equilateral(radius: float = 1000.0, n: int = 3, heights=(0.0, 5.0, 10.0, 3.0)) -> dict[str, np.ndarray]:
    """n stations on a circle of `radius` m about the origin, ids 'A', 'B', ..."""
    out = {}
    for k in range(n):
        az = 2 * math.pi * k / n
        out[chr(ord("A") + k)] = np.array([radius * math.sin(az), radius * math.cos(az), heights[k % len(heights)]])
    return out


def perturb(directions: np.ndarray, sigma, rng: np.random.Generator) -> np.ndarray:
    """Unit vectors (..., 3) turned by an isotropic Gaussian angle of 1-sigma `sigma` rad."""
    u = directions / np.linalg.norm(directions, axis=-1, keepdims=True)
    helper = np.where(np.abs(u[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    t1 = np.cross(u, helper)
    t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
    t2 = np.cross(u, t1)
    g = rng.normal(size=u.shape[:-1] + (2,)) * np.asarray(sigma, float)[..., None]
    rot = g[..., :1] * t1 + g[..., 1:] * t2
    angle = np.linalg.norm(rot, axis=-1, keepdims=True)
    axis = rot / np.where(angle > 0, angle, 1.0)
    return u * np.cos(angle) + np.cross(axis, u) * np.sin(angle)


def frame_times(duration: float, rate: float, phase: float = 0.0, start: float = 0.0) -> np.ndarray:
    """Exposure times of a camera at `rate` Hz over [start, start + duration)."""
    dt = 1.0 / rate
    return start + phase * dt + np.arange(0.0, duration - phase * dt, dt)


def bearings_of(
    stations: dict[str, np.ndarray],
    targets: dict,
    times: dict[str, np.ndarray],
    sigma: dict[str, float] | float,
    rng: np.random.Generator,
    *,
    labels: bool = False,
    track_ids: bool = True,
    give_sigma: bool = True,
    clock_offsets: dict[str, float] | None = None,
) -> list[Bearing]:
    """Noisy bearings of every target (label -> object with .position(t)) from every
    station at its exposure times, sorted by reported time.

    clock_offsets: station -> seconds its clock runs ahead (reported t = true t + offset).
    """
    out: list[Bearing] = []
    for sid, origin in stations.items():
        ts = np.asarray(times[sid], float)
        s = sigma[sid] if isinstance(sigma, dict) else sigma
        off = (clock_offsets or {}).get(sid, 0.0)
        for label, traj in targets.items():
            truth = traj.position(ts)
            d = perturb(truth - origin, np.full(len(ts), s), rng)
            az, el, _ = enu_to_aer(d)
            for k in range(len(ts)):
                out.append(Bearing(
                    float(ts[k] + off), sid, float(az[k]), float(el[k]), s if give_sigma else None,
                    target=label if labels else None, seq=k, track_id=label if track_ids else None,
                ))
    out.sort(key=lambda b: (b.t, b.station))
    return out


class CVTruth:
    """A constant-velocity path driven by white acceleration of spectral density q
    (m²/s³), sampled exactly on a fine grid and interpolated by cubic Hermite pieces
    (the model the filter assumes, so NEES must come out chi²)."""

    def __init__(self, p0, v0, q: float, duration: float, rng: np.random.Generator, dt: float = 0.01):
        n = int(math.ceil(duration / dt)) + 2
        self.t = np.arange(n) * dt
        Q1 = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]) * q
        w = np.einsum("ij,kjl->kil", np.linalg.cholesky(Q1), rng.normal(size=(n - 1, 2, 3)))
        x = np.zeros((n, 6))
        # v_k = v_{k-1} + wv_k;  p_k = p_{k-1} + dt v_{k-1} + wp_k
        vel = np.vstack([v0, np.asarray(v0, float) + np.cumsum(w[:, 1], axis=0)])
        steps = dt * vel[:-1] + w[:, 0]
        x[:, :3] = np.vstack([p0, np.asarray(p0, float) + np.cumsum(steps, axis=0)])
        x[:, 3:] = vel
        self.x = x
        self.dt = dt

    def state(self, t):
        t = np.asarray(t, float)
        k = np.clip((t / self.dt).astype(int), 0, len(self.t) - 2)
        s = ((t - self.t[k]) / self.dt)[..., None]
        p0, p1 = self.x[k, :3], self.x[k + 1, :3]
        m0, m1 = self.x[k, 3:] * self.dt, self.x[k + 1, 3:] * self.dt
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        pos = h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1
        dh00, dh10, dh01, dh11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
        vel = (dh00 * p0 + dh10 * m0 + dh01 * p1 + dh11 * m1) / self.dt
        return pos, vel

    def position(self, t):
        return self.state(t)[0]

    def velocity(self, t):
        return self.state(t)[1]
