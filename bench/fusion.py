"""Fusion cost: ``Fuser.step`` per epoch for many targets and stations, against a
per-target scipy least-squares baseline.

Scenario: S stations on a circle of 1.5 km radius, T targets on straight passes at
100-500 m height within 1.5 km of the centre (5-20 m/s). Every station reports every
target at 33 Hz with its own random frame phase (unsynchronised), each bearing with
0.3 mrad of Gaussian angular noise and the station's local track id. The fuser steps at
33 Hz, one frame interval behind the newest bearings. Timed: ``step()`` over 1.5 s of
epochs after a 0.5 s warm-up in which every track starts and is confirmed (the first
step, which starts all tracks at once, is reported apart); ingest is the cost of
``add()`` for one epoch's bearings.

Baseline "per-target scipy least squares": the association is given (labels), each
target's bearing tracks are interpolated by the same BearingTrack, triangulated one
target at a time with ``scipy.optimize.least_squares`` (method 'lm', analytic
Jacobian) on the same angular residuals from the track's prediction, and the same
TrackFilter is updated with the fix and its covariance (J^T J)^-1.

Each configuration runs three times (the baseline twice) and the fastest run counts,
since the machine may be busy. Run: ``python bench/fusion.py`` (about a minute).
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np
from scipy.optimize import least_squares

from ols_app.engine.fusion import Fuser, FusionConfig
from ols_app.engine.tracking import Bearing, BearingTrack, TrackFilter, bearing_residual

RATE = 33.0
SIGMA = 0.3e-3
WARMUP = 0.5
MEASURE = 1.5


def stations_on_circle(n: int, radius: float = 1500.0) -> dict[str, np.ndarray]:
    return {f"S{k}": np.array([radius * math.sin(2 * math.pi * k / n), radius * math.cos(2 * math.pi * k / n),
                               10.0 * (k % 3)]) for k in range(n)}


def targets(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    r = 1500.0 * np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(0, 2 * np.pi, n)
    p0 = np.stack([r * np.sin(a), r * np.cos(a), rng.uniform(100, 500, n)], axis=1)
    h = rng.uniform(0, 2 * np.pi, n)
    v = rng.uniform(5, 20, n)[:, None] * np.stack([np.sin(h), np.cos(h), np.zeros(n)], axis=1)
    return p0, v


def noisy_unit(u: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    t1 = np.cross(u, [0.0, 0.0, 1.0])
    t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
    t2 = np.cross(u, t1)
    g = rng.normal(size=u.shape[:-1] + (2,)) * SIGMA
    d = u + g[..., :1] * t1 + g[..., 1:] * t2
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def frames(stations, p0, v, duration, rng):
    """Per frame (time-sorted): (t, list of Bearings of one station's frame)."""
    out = []
    for sid, o in stations.items():
        ts = rng.uniform(0, 1 / RATE) + np.arange(0.0, duration, 1 / RATE)
        pos = p0[None] + v[None] * ts[:, None, None]  # (F,T,3)
        d = noisy_unit(pos - o, rng)
        az = np.mod(np.arctan2(d[..., 0], d[..., 1]), 2 * np.pi)
        el = np.arcsin(np.clip(d[..., 2], -1, 1))
        for f, t in enumerate(ts):
            out.append((float(t), [Bearing(float(t), sid, float(az[f, k]), float(el[f, k]), SIGMA,
                                           target=f"G{k}", track_id=k) for k in range(len(p0))]))
    out.sort(key=lambda x: x[0])
    return out


def run_fuser(n_targets: int, n_stations: int, seed: int = 0, repeats: int = 3) -> dict:
    """The best of `repeats` identical runs (the machine may be busy with other work)."""
    rng = np.random.default_rng(seed)
    stations = stations_on_circle(n_stations)
    p0, v = targets(n_targets, rng)
    fr = frames(stations, p0, v, WARMUP + MEASURE + 0.2, rng)
    # labels off: the fuser must associate on its own (bearings keep the local track id)
    for _, bs in fr:
        for b in bs:
            b.target = None
    runs = [_fuser_run(stations, fr, p0, v) for _ in range(repeats)]
    return min(runs, key=lambda r: r["median"])


def _fuser_run(stations, fr, p0, v) -> dict:
    fuser = Fuser(stations, FusionConfig(q=1.0))
    i, steps, ingest, first = 0, [], [], None
    for t in np.arange(1 / RATE, WARMUP + MEASURE, 1 / RATE):
        t0 = time.perf_counter()
        n_added = 0
        while i < len(fr) and fr[i][0] <= t + 1 / RATE:
            for b in fr[i][1]:
                fuser.add(b)
                n_added += 1
            i += 1
        t1 = time.perf_counter()
        est = fuser.step(float(t))
        t2 = time.perf_counter()
        if first is None:
            first = t2 - t1
        if t >= WARMUP:
            steps.append(t2 - t1)
            ingest.append(t1 - t0)
    errors = [min(np.linalg.norm(e.position - (p0 + v * t), axis=1)) for e in est]
    confirmed = sum(e.status == "confirmed" for e in est)
    return {"median": float(np.median(steps)), "p90": float(np.percentile(steps, 90)),
            "ingest": float(np.median(ingest)), "first": first, "tracks": len(est), "confirmed": confirmed,
            "max_err": float(max(errors)) if errors else math.nan}


def _lsq_fix(origins, dirs, sig, x0):
    def fun(x):
        r, _ = bearing_residual(x[None], origins, dirs)
        return (r / sig[:, None]).ravel()

    def jac(x):
        _, H = bearing_residual(x[None], origins, dirs)
        return (H / sig[:, None, None]).reshape(-1, 3)

    sol = least_squares(fun, x0, jac=jac, method="lm")
    J = sol.jac
    return sol.x, np.linalg.inv(J.T @ J)


def run_baseline(n_targets: int, n_stations: int, seed: int = 0, repeats: int = 2) -> dict:
    rng = np.random.default_rng(seed)
    stations = stations_on_circle(n_stations)
    p0, v = targets(n_targets, rng)
    fr = frames(stations, p0, v, WARMUP + MEASURE + 0.2, rng)
    runs = [_baseline_run(stations, fr, n_targets) for _ in range(repeats)]
    return min(runs, key=lambda r: r["median"])


def _baseline_run(stations, fr, n_targets: int) -> dict:
    bts = {(sid, k): BearingTrack(sid, (sid, k)) for sid in stations for k in range(n_targets)}
    filters: dict[int, TrackFilter] = {}
    i, steps, last = 0, [], None
    for t in np.arange(1 / RATE, WARMUP + MEASURE, 1 / RATE):
        while i < len(fr) and fr[i][0] <= t + 1 / RATE:
            for b in fr[i][1]:
                bts[(b.station, b.track_id)].add(b)
            i += 1
        t1 = time.perf_counter()
        dt = None if last is None else t - last
        for k in range(n_targets):
            rays = [(stations[sid], *got) for sid in stations if (got := bts[(sid, k)].at(float(t), dt)) is not None]
            if len(rays) < 2:
                continue
            o = np.array([r[0] for r in rays])
            d = np.array([r[1] for r in rays])
            s = np.array([r[2] for r in rays])
            f = filters.get(k)
            if f is None:
                x0 = o.mean(axis=0) + 1000.0 * d.mean(axis=0)
                x, C = _lsq_fix(o, d, s, x0)
                filters[k] = TrackFilter(float(t), x, C, q=1.0)
            else:
                f.predict(float(t))
                x, C = _lsq_fix(o, d, s, f.position)
                f.update_position(x, C)
        t2 = time.perf_counter()
        last = t
        if t >= WARMUP:
            steps.append(t2 - t1)
    return {"median": float(np.median(steps)), "p90": float(np.percentile(steps, 90))}


def main() -> None:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    print(f"Fuser.step per epoch, {RATE:g} Hz unsynchronised stations, {SIGMA * 1e3:g} mrad bearings "
          f"({MEASURE:g} s timed after {WARMUP:g} s warm-up)")
    print(f"{'targets':>7} {'stations':>8} {'step ms':>8} {'p90 ms':>7} {'ingest ms':>9} {'first ms':>8} "
          f"{'us/ray':>7} {'tracks':>6} {'max err m':>9}")
    results = {}
    for T, S in [(1, 8), (5, 8), (10, 8), (25, 8), (50, 8), (50, 4), (50, 2)]:
        r = run_fuser(T, S)
        results[(T, S)] = r
        print(f"{T:>7} {S:>8} {r['median'] * 1e3:>8.2f} {r['p90'] * 1e3:>7.2f} {r['ingest'] * 1e3:>9.2f} "
              f"{r['first'] * 1e3:>8.1f} {r['median'] * 1e6 / (T * S):>7.1f} "
              f"{r['confirmed']:>3}/{r['tracks']:<2} {r['max_err']:>9.2f}")
    print()
    for T, S in [(10, 8), (50, 8)]:
        b = run_baseline(T, S)
        f = results[(T, S)]
        print(f"baseline per-target scipy least_squares, {T} targets x {S} stations: {b['median'] * 1e3:.2f} ms "
              f"per step (p90 {b['p90'] * 1e3:.2f}); ratio baseline/fuser = {b['median'] / f['median']:.1f}x "
              f"(the fuser also associates, the baseline is given the labels)")
    r1, r50 = results[(1, 8)], results[(50, 8)]
    print(f"growth with targets at 8 stations: 1 -> 50 targets costs {r50['median'] / r1['median']:.1f}x; "
          f"with stations at 50 targets: 2 -> 8 stations costs "
          f"{r50['median'] / results[(50, 2)]['median']:.1f}x")
    print(f"50 targets x 8 stations: {r50['median'] * 1e3:.1f} ms per step "
          f"({'within' if r50['median'] < 1 / RATE else 'over'} the {1e3 / RATE:.1f} ms frame interval)")


if __name__ == "__main__":
    main()
