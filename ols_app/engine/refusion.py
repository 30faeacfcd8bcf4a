"""Offline re-fusion of recorded bearings (``ols fuse``), as meteor trajectory solvers do.

Given every bearing of a recording, :func:`refuse`:

1. groups the bearings by target: by their global labels where they carry them, else by
   one pass of the online :class:`~ols_app.engine.fusion.Fuser` (its associations say
   which bearing belongs to which track);
2. fits each target with a constant-velocity Kalman filter and Rauch-Tung-Striebel
   smoother that takes every bearing at its own exposure time as an angular
   measurement, so stations with different, unsynchronised frame rates need no
   interpolation;
3. where the bearings carry no sigma, estimates each station's angular noise from its
   own residuals by expectation-maximisation: ``sigma² = Σ(|r|² + tr(H P Hᵀ)) / 2n``
   over the station's smoothed residuals r (the trace term is what the smoother's own
   fit takes out of the residuals), iterated with the fit until it settles; the first
   guess, which the association uses, comes from the bearings' roughness (each bearing
   against the chord of its neighbours in the frames before and after);
4. optionally estimates per-station clock offsets jointly with the trajectory: each
   station but the reference gets a static state, the correction to its offset; the
   measurement model evaluates the track at the corrected time (``p - v c``), the
   corrections of all targets are combined by their information, applied, and the fit
   repeated until they vanish;
5. rejects bearings whose residual exceeds ``outlier_sigma`` sigmas.

Clock offsets are "station clock minus reference clock": a station with offset +5 ms
stamps an exposure 5 ms late. Times in the results are on the reference clock.
Units: s, m, rad.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ols_app.engine.errors import GeometryError
from ols_app.engine.fusion import FusionConfig, Fuser
from ols_app.engine.tracking import Bearing, bearing_residual, tangent_basis
from ols_app.engine.triangulation import TriangulationStatus, triangulate

__all__ = ["RefusedTrack", "RefuseResult", "refuse", "roughness_sigma"]

_CLOCK_PRIOR_SIGMA = 0.5  # s: prior 1-sigma of a clock-offset correction in one pass
_MIN_BEARINGS = 6


@dataclass
class RefusedTrack:
    """The smoothed track of one target.

    t (K,) s on the reference clock; position (K,3) ENU m; velocity (K,3) m/s;
    covariance (K,6,6) of [position, velocity]; stations that saw it; n_bearings used,
    n_rejected as outliers; residual_rms: station -> RMS angular residual (rad).
    """

    target: str
    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    covariance: np.ndarray
    stations: tuple[str, ...]
    n_bearings: int
    n_rejected: int
    residual_rms: dict[str, float] = field(default_factory=dict)


@dataclass
class RefuseResult:
    """Outcome of :func:`refuse`.

    tracks: target -> RefusedTrack. sigmas: station -> angular 1-sigma used (rad; for a
    station whose bearings carry their own sigmas, their RMS). sigma_estimated: whether
    each was estimated from the residuals; sigma_standard_error: its standard error
    (rad, estimated stations only). clock_offsets / clock_offset_sigmas: station -> s
    (None unless requested), the reference station at 0. iterations, converged: of the
    estimation loop. skipped: target -> why it was not fused. unassigned: bearings the
    association gave to no target. report: all of it as plain numbers and strings
    (SI units) for printing or JSON.
    """

    tracks: dict[str, RefusedTrack]
    sigmas: dict[str, float]
    sigma_estimated: dict[str, bool]
    sigma_standard_error: dict[str, float]
    clock_offsets: dict[str, float] | None
    clock_offset_sigmas: dict[str, float] | None
    reference_station: str | None
    iterations: int
    converged: bool
    skipped: dict[str, str]
    unassigned: int
    report: dict


# ------------------------------------------------------------------ noise first guess


def roughness_sigma(times, directions, max_gap: float = 0.5) -> float | None:
    """Angular noise (rad) of one station's bearings from their roughness.

    Each bearing is compared with the great-circle chord between the nearest bearings
    (in angle) of the frames before and after it; for smooth motion sampled fast the
    difference is noise of variance ``sigma² (1 + w² + (1-w)²)`` per axis, w being
    the bearing's place between the two frames. Several objects per frame are fine as
    long as they lie further apart than the noise. A median (MAD) keeps outliers and
    manoeuvres from dominating. None with fewer than 10 usable bearings.
    """
    t = np.asarray(times, float)
    d = np.asarray(directions, float)
    if len(t) < 12:
        return None
    order = np.argsort(t, kind="stable")
    t, d = t[order], d[order]
    frame_t, start = np.unique(t, return_index=True)
    bounds = list(start) + [len(t)]
    parts: list[np.ndarray] = []
    for j in range(1, len(frame_t) - 1):
        h0, h1 = frame_t[j] - frame_t[j - 1], frame_t[j + 1] - frame_t[j]
        if h0 + h1 > max_gap:
            continue
        prev = d[bounds[j - 1]:bounds[j]]
        cur = d[bounds[j]:bounds[j + 1]]
        nxt = d[bounds[j + 1]:bounds[j + 2]]
        a = prev[np.argmax(cur @ prev.T, axis=1)]
        b = nxt[np.argmax(cur @ nxt.T, axis=1)]
        w = h0 / (h0 + h1)
        chord = (1 - w) * a + w * b
        chord /= np.linalg.norm(chord, axis=1, keepdims=True)
        e1, e2 = tangent_basis(chord)
        scale = math.sqrt(1 + w * w + (1 - w) ** 2)
        parts.append(np.concatenate([np.sum(e1 * cur, axis=1), np.sum(e2 * cur, axis=1)]) / scale)
    if sum(len(p) for p in parts) < 20:
        return None
    z = np.concatenate(parts)
    return float(1.4826 * np.median(np.abs(z - np.median(z))))


# ------------------------------------------------------------------ the smoother


def _q_block(dt: float, q: float) -> tuple[float, float, float]:
    return q * dt**3 / 3.0, q * dt**2 / 2.0, q * dt


@dataclass
class _Pass:
    x: np.ndarray  # (N,n) smoothed states at each measurement
    P: np.ndarray  # (N,n,n)
    r: np.ndarray  # (N,2) residuals rad
    hph: np.ndarray  # (N,) tr(H P Hᵀ)
    tau: np.ndarray  # (N,) measurement times on the reference clock


def _smooth(
    tau: np.ndarray,
    st: np.ndarray,
    dirs: np.ndarray,
    sig: np.ndarray,
    active: np.ndarray,
    origins: np.ndarray,
    clock_slot: np.ndarray,
    n_clock: int,
    x0: np.ndarray,
    P0: np.ndarray,
    q: float,
) -> _Pass:
    """Forward EKF over time-sorted bearings and RTS backward pass.

    tau (N,) sorted times; st (N,) station index; dirs (N,3); sig (N,); active (N,)
    bool; origins (S,3); clock_slot (S,) index of a station's clock state (-1: none);
    x0 (6+n_clock,), P0 at tau[0].
    """
    N = len(tau)
    n = 6 + n_clock
    xp = np.empty((N, n))
    Pp = np.empty((N, n, n))
    xf = np.empty((N, n))
    Pf = np.empty((N, n, n))
    dts = np.zeros(N)
    x = x0.copy()
    P = P0.copy()
    eye_n = np.eye(n)
    e1_all, e2_all = tangent_basis(dirs)
    for i in range(N):
        if i > 0:
            dt = tau[i] - tau[i - 1]
            dts[i] = dt
            if dt > 0:
                # x = F x; P = F P Fᵀ + Q for the kinematic block, written out
                x[:3] += dt * x[3:6]
                P[:3, :] += dt * P[3:6, :]
                P[:, :3] += dt * P[:, 3:6]
                a, b, c = _q_block(dt, q)
                for k in range(3):
                    P[k, k] += a
                    P[k, k + 3] += b
                    P[k + 3, k] += b
                    P[k + 3, k + 3] += c
        xp[i] = x
        Pp[i] = P
        if active[i]:
            s = st[i]
            slot = clock_slot[s]
            p = x[:3]
            v = x[3:6]
            cs = x[6 + slot] if slot >= 0 else 0.0
            pt = p - v * cs
            d = dirs[i]
            e1, e2 = e1_all[i], e2_all[i]
            w = pt - origins[s]
            cc = float(d @ w)
            if cc > 1e-6:
                ra, rb = float(e1 @ w) / cc, float(e2 @ w) / cc
                Ha = (e1 - ra * d) / cc
                Hb = (e2 - rb * d) / cc
                H = np.zeros((2, n))
                H[0, :3], H[1, :3] = Ha, Hb
                H[0, 3:6], H[1, 3:6] = -cs * Ha, -cs * Hb
                if slot >= 0:
                    H[0, 6 + slot] = -float(Ha @ v)
                    H[1, 6 + slot] = -float(Hb @ v)
                PHt = P @ H.T
                S = H @ PHt
                S[0, 0] += sig[i] ** 2
                S[1, 1] += sig[i] ** 2
                K = np.linalg.solve(S, PHt.T).T
                x = x - K @ np.array([ra, rb])
                IKH = eye_n - K @ H
                P = IKH @ P @ IKH.T + (sig[i] ** 2) * (K @ K.T)
        xf[i] = x
        Pf[i] = P
    xs = np.empty_like(xf)
    Ps = np.empty_like(Pf)
    xs[-1], Ps[-1] = xf[-1], Pf[-1]
    for i in range(N - 2, -1, -1):
        dt = dts[i + 1]
        if dt <= 0:
            xs[i], Ps[i] = xs[i + 1], Ps[i + 1]
            continue
        F = np.eye(n)
        F[0, 3] = F[1, 4] = F[2, 5] = dt
        G = np.linalg.solve(Pp[i + 1], F @ Pf[i]).T  # Pf Fᵀ Pp⁻¹ (both symmetric)
        xs[i] = xf[i] + G @ (xs[i + 1] - xp[i + 1])
        Ps[i] = Pf[i] + G @ (Ps[i + 1] - Pp[i + 1]) @ G.T
    # residuals and their smoothed spread, vectorised
    slot_i = clock_slot[st]
    cs = np.where(slot_i >= 0, xs[np.arange(N), 6 + np.maximum(slot_i, 0)] if n_clock else 0.0, 0.0)
    pt = xs[:, :3] - xs[:, 3:6] * cs[:, None]
    r, Hp = bearing_residual(pt, origins[st], dirs)
    H = np.zeros((N, 2, n))
    H[:, :, :3] = Hp
    H[:, :, 3:6] = -cs[:, None, None] * Hp
    if n_clock:
        col = np.einsum("nai,ni->na", Hp, xs[:, 3:6])
        rows = np.flatnonzero(slot_i >= 0)
        H[rows, :, 6 + slot_i[rows]] = -col[rows]
    hph = np.einsum("nai,nij,naj->n", H, Ps, H)
    return _Pass(xs, Ps, r, hph, tau)


# ------------------------------------------------------------------ per target


@dataclass
class _Target:
    name: str
    idx: np.ndarray  # indices into the bearing list
    stations: list[str]
    rejected: np.ndarray  # (len(idx),) bool
    x0: np.ndarray | None = None
    P0: np.ndarray | None = None
    result: _Pass | None = None
    order: np.ndarray | None = None  # time order of idx in the last pass
    active: np.ndarray | None = None  # (in that order) bearings the last pass used
    t0: float = 0.0


def _interpolated(t, st, dirs, sig, station: int, at: np.ndarray, max_gap: float = 0.5):
    """One station's bearings interpolated to epochs ``at`` (NaN outside its span or in
    gaps longer than ``max_gap`` s): directions (E,3) and sigmas (E,)."""
    sel = st == station
    ts, ds, ss = t[sel], dirs[sel], sig[sel]
    out_d = np.full((len(at), 3), np.nan)
    out_s = np.ones(len(at))
    if len(ts) < 2:
        return out_d, out_s
    j = np.clip(np.searchsorted(ts, at, side="right"), 1, len(ts) - 1)
    t0, t1 = ts[j - 1], ts[j]
    h = t1 - t0
    ok = (at >= ts[0]) & (at <= ts[-1]) & (h > 0) & (h <= max_gap)
    w = np.where(ok, (at - t0) / np.where(h > 0, h, 1.0), 0.0)
    d = (1 - w)[:, None] * ds[j - 1] + w[:, None] * ds[j]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    out_d[ok] = d[ok]
    out_s[ok] = np.sqrt((1 - w) * ss[j - 1] ** 2 + w * ss[j] ** 2)[ok]
    return out_d, out_s


def _initial_state(t, st, dirs, sig, origins):
    """Position and velocity at t[0] from triangulations over the first seconds of data
    (t sorted): a straight-line fit, with a generous covariance."""
    epochs = np.unique(t)
    present = sorted({int(x) for x in st})
    for pool in (epochs[epochs <= epochs[0] + 2.0], epochs):
        cand = pool[np.linspace(0, len(pool) - 1, min(len(pool), 40)).astype(int)]
        d_all = np.full((len(cand), len(present), 3), np.nan)
        s_all = np.ones((len(cand), len(present)))
        for m, sidx in enumerate(present):
            d_all[:, m], s_all[:, m] = _interpolated(t, st, dirs, sig, sidx, cand)
        o_all = np.broadcast_to(origins[present], d_all.shape)
        tri = triangulate(o_all, d_all, s_all)
        ok = np.flatnonzero(tri.status == TriangulationStatus.OK)
        if ok.size >= 3 and float(cand[ok[-1]] - cand[ok[0]]) > 0.2:
            break
    if ok.size == 0:
        raise GeometryError("no epoch where bearings of two stations intersect well enough to start the track")
    tt = cand[ok] - float(t[0])
    pos_sigma = max(5.0, 3.0 * math.sqrt(float(np.trace(tri.covariance[ok[0]]))))
    if ok.size >= 3 and float(tt[-1] - tt[0]) > 0.2:
        A = np.stack([np.ones_like(tt), tt], axis=1)
        coef, *_ = np.linalg.lstsq(A, tri.position[ok], rcond=None)
        p0, v = coef[0], coef[1]
        spread = float(np.sqrt(np.mean(np.sum((A @ coef - tri.position[ok]) ** 2, axis=1))))
        vel_sigma = max(5.0, 3.0 * spread / float(tt[-1] - tt[0]))
        pos_sigma = max(pos_sigma, 3.0 * spread)
    else:
        p0, v, vel_sigma = tri.position[ok[0]], np.zeros(3), 30.0
    x0 = np.concatenate([p0, v])
    P0 = np.diag([pos_sigma**2] * 3 + [vel_sigma**2] * 3)
    return x0, P0


# ------------------------------------------------------------------ association


def _group_by_fuser(bearings: list[Bearing], idx: list[int], stations, sigma_of, config: FusionConfig):
    """Run the online fuser once over unlabelled bearings; return track id -> indices."""
    fuser = Fuser(stations, config)
    order = sorted(idx, key=lambda i: bearings[i].t)
    times = np.array([bearings[i].t for i in order])
    by_station: dict[str, list[float]] = {}
    for i in order:
        by_station.setdefault(bearings[i].station, []).append(bearings[i].t)
    intervals = [float(np.median(np.diff(np.unique(v)))) for v in by_station.values() if len(np.unique(v)) > 1]
    if not intervals:
        return {}, len(idx)
    step = max(min(intervals), 1e-3)
    lag = 1.5 * max(intervals)
    epochs = np.arange(times[0] + lag, times[-1], step)
    keys: dict[int, object] = {}
    assoc_at: list[dict] = []
    j = 0
    for te in epochs:
        while j < len(order) and bearings[order[j]].t <= te + lag:
            i = order[j]
            b = bearings[i]
            if b.sigma is None:
                b = Bearing(b.t, b.station, b.az, b.el, sigma_of(i), None, b.seq, b.track_id)
            keys[i] = fuser.add(b)
            j += 1
        fuser.step(float(te))
        assoc_at.append(fuser.associations)
    groups: dict[str, list[int]] = {}
    unassigned = 0
    for i in order:
        k = keys.get(i)
        if k is None or not len(epochs):
            unassigned += 1
            continue
        e = int(np.clip(np.searchsorted(epochs, bearings[i].t), 0, len(epochs) - 1))
        tid = None
        for de in (0, -1, 1, -2, 2):  # the nearest epoch that placed its bearing track
            ee = e + de
            if 0 <= ee < len(epochs):
                tid = assoc_at[ee].get(k)
                if tid is not None:
                    break
        if tid is None:
            unassigned += 1
        else:
            groups.setdefault(tid, []).append(i)
    return groups, unassigned


# ------------------------------------------------------------------ the driver


def refuse(
    bearings: Sequence[Bearing],
    stations: dict[str, np.ndarray],
    sigma: float | dict[str, float] | None = None,
    estimate_clock_offsets: bool = False,
    *,
    q: float = 1.0,
    reference: str | None = None,
    max_iterations: int = 40,
    tolerance: float = 1e-3,
    outlier_sigma: float = 5.0,
    fusion_config: FusionConfig | None = None,
) -> RefuseResult:
    """Re-fuse recorded bearings offline (see the module doc).

    bearings: every bearing (any order; sigma None where unknown). stations: id -> ray
    origin (3,) ENU m. sigma: angular 1-sigma (rad) for bearings without one, a float
    for all stations or a dict per station; where neither the bearing nor this gives
    one, the station's noise is estimated. estimate_clock_offsets: also estimate each
    station's clock offset against ``reference`` (default: the station with the most
    bearings). q: white-acceleration spectral density of the track model, m²/s³.
    max_iterations, tolerance: of the estimation loop (relative change of the sigmas;
    clock offsets to tolerance * 10 ms). outlier_sigma: residual (in sigmas) beyond
    which a bearing is rejected. fusion_config: for the association of unlabelled
    bearings.
    """
    if not isinstance(stations, dict) or not stations:
        raise GeometryError("stations: expected a dict id -> ENU position (3,) m")
    sids = sorted(stations)
    origins = np.empty((len(sids), 3))
    for k, sid in enumerate(sids):
        p = np.asarray(stations[sid], float).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise GeometryError(f"station {sid!r}: expected a finite ENU position (e, n, u) in m")
        origins[k] = p
    s_index = {sid: k for k, sid in enumerate(sids)}
    bl = list(bearings)
    if not bl:
        raise GeometryError("refuse: no bearings given")
    for i, b in enumerate(bl):
        if not isinstance(b, Bearing):
            raise GeometryError(f"bearings[{i}]: expected a Bearing, got {type(b).__name__}")
        if b.station not in s_index:
            raise GeometryError(f"bearings[{i}] (t={b.t}): unknown station {b.station!r}; known stations: "
                                f"{', '.join(sids)}")
    seen = sorted({b.station for b in bl})
    if len(seen) < 2:
        raise GeometryError(f"re-fusion needs bearings from at least 2 stations, got {len(seen)} ({', '.join(seen)})")
    if not (math.isfinite(q) and q > 0):
        raise GeometryError(f"q: expected a spectral density > 0 m²/s³, got {q!r}")
    if reference is not None and reference not in s_index:
        raise GeometryError(f"reference: unknown station {reference!r}; known: {', '.join(sids)}")
    if isinstance(sigma, dict):
        for k, v in sigma.items():
            if k not in s_index or not (math.isfinite(float(v)) and float(v) > 0):
                raise GeometryError(f"sigma[{k!r}]: expected a known station and an angle > 0 rad, got {v!r}")
    elif sigma is not None and not (math.isfinite(float(sigma)) and float(sigma) > 0):
        raise GeometryError(f"sigma: expected an angle > 0 rad, got {sigma!r}")

    N = len(bl)
    t_rep = np.array([b.t for b in bl])
    st = np.array([s_index[b.station] for b in bl])
    dirs = np.array([[math.cos(b.el) * math.sin(b.az), math.cos(b.el) * math.cos(b.az), math.sin(b.el)]
                     for b in bl])
    fixed_sig = np.full(N, np.nan)
    for i, b in enumerate(bl):
        if b.sigma is not None:
            fixed_sig[i] = b.sigma
        elif isinstance(sigma, dict) and b.station in sigma:
            fixed_sig[i] = float(sigma[b.station])
        elif sigma is not None and not isinstance(sigma, dict):
            fixed_sig[i] = float(sigma)
    estimated = np.isnan(fixed_sig)
    est_station = np.zeros(len(sids), bool)
    est_station[np.unique(st[estimated])] = True

    # first guess of each estimated station's noise: the roughness of its streams
    labels = [b.target for b in bl]
    guess = np.full(len(sids), np.nan)
    for k in np.flatnonzero(est_station):
        sel = np.flatnonzero((st == k) & estimated)
        v = roughness_sigma(t_rep[sel], dirs[sel])
        guess[k] = v if v is not None and v > 0 else (fusion_config or FusionConfig()).default_sigma
    sig_station = np.where(est_station, guess, np.nan)

    def current_sigmas() -> np.ndarray:
        return np.where(estimated, sig_station[st], fixed_sig)

    # group bearings into targets
    targets: dict[str, list[int]] = {}
    unlabelled = [i for i in range(N) if labels[i] is None]
    for i in range(N):
        if labels[i] is not None:
            targets.setdefault(str(labels[i]), []).append(i)
    unassigned = 0
    if unlabelled:
        sig0 = current_sigmas()
        groups, unassigned = _group_by_fuser(bl, unlabelled, {s: origins[s_index[s]] for s in sids},
                                             lambda i: float(sig0[i]), fusion_config or FusionConfig(q=q))
        for tid, ids in groups.items():
            name = tid if tid not in targets else f"{tid}'"
            targets[name] = ids

    skipped: dict[str, str] = {}
    work: list[_Target] = []
    for name, ids in sorted(targets.items()):
        ids_arr = np.array(sorted(ids, key=lambda i: t_rep[i]))
        st_names = sorted({bl[i].station for i in ids_arr})
        if len(st_names) < 2:
            skipped[name] = f"seen by one station only ({st_names[0]}): its range is unobservable"
            continue
        if len(ids_arr) < _MIN_BEARINGS:
            skipped[name] = f"only {len(ids_arr)} bearings (need {_MIN_BEARINGS})"
            continue
        work.append(_Target(name, ids_arr, st_names, np.zeros(len(ids_arr), bool)))
    # a first state for each target from triangulations of its early bearings
    sig0 = current_sigmas()
    for tg in list(work):
        try:
            tg.x0, tg.P0 = _initial_state(t_rep[tg.idx], st[tg.idx], dirs[tg.idx], sig0[tg.idx], origins)
        except GeometryError as exc:
            skipped[tg.name] = str(exc)
            work.remove(tg)
            continue
        tg.t0 = float(t_rep[tg.idx[0]])
    if not work:
        why = "; ".join(f"{k}: {v}" for k, v in skipped.items()) or "no target found"
        raise GeometryError(f"re-fusion found no target seen by 2 or more stations ({why})")

    # clock states: every station but the reference
    counts = np.bincount(st, minlength=len(sids))
    ref = None
    clock = np.zeros(len(sids))
    clock_var = np.zeros(len(sids))
    if estimate_clock_offsets:
        if reference is not None:
            ref = s_index[reference]
        else:
            ref = int(np.argmax(counts))

    converged = False
    iterations = 0
    for iterations in range(1, max_iterations + 1):
        sig_all = current_sigmas()
        sum_e = np.zeros(len(sids))
        n_e = np.zeros(len(sids))
        clock_num = np.zeros(len(sids))
        clock_info = np.zeros(len(sids))
        for tg in work:
            ids = tg.idx
            tau = t_rep[ids] - clock[st[ids]]
            order = np.argsort(tau, kind="stable")
            ids_o = ids[order]
            tau_o = tau[order]
            present = sorted({int(s) for s in st[ids_o]})
            slots = np.full(len(sids), -1)
            if ref is not None:
                m = 0
                for s in present:
                    if s != ref:
                        slots[s] = m
                        m += 1
            n_clock = int(np.sum(slots >= 0))
            x0 = np.zeros(6 + n_clock)
            P0 = np.zeros((6 + n_clock, 6 + n_clock))
            # prior at the first measurement time (it moves when clock offsets change)
            dt0 = float(tau_o[0]) - tg.t0
            x0[:3] = tg.x0[:3] + dt0 * tg.x0[3:6]
            x0[3:6] = tg.x0[3:6]
            P0[:6, :6] = tg.P0
            for s in range(len(sids)):
                if slots[s] >= 0:
                    P0[6 + slots[s], 6 + slots[s]] = _CLOCK_PRIOR_SIGMA**2
            active = ~tg.rejected[order]
            res = _smooth(tau_o, st[ids_o], dirs[ids_o], sig_all[ids_o], active, origins, slots, n_clock,
                          x0, P0, q)
            tg.result, tg.order, tg.active = res, order, active
            # better linearisation next time: start from the smoothed first state
            tg.x0 = res.x[0, :6].copy()
            tg.t0 = float(tau_o[0])
            # noise statistics (EM) and outliers
            r2 = np.sum(res.r**2, axis=1)
            est_o = estimated[ids_o]
            for s in present:
                sel = (st[ids_o] == s) & active & est_o
                sum_e[s] += float(np.sum(r2[sel] + res.hph[sel]))
                n_e[s] += int(np.count_nonzero(sel))
            if n_clock:
                for s in present:
                    if slots[s] >= 0:
                        c = float(res.x[0, 6 + slots[s]])
                        var = float(res.P[0, 6 + slots[s], 6 + slots[s]])
                        clock_num[s] += c / var
                        clock_info[s] += 1.0 / var - 1.0 / _CLOCK_PRIOR_SIGMA**2
        new_sig = sig_station.copy()
        upd = est_station & (n_e > 0)
        new_sig[upd] = np.sqrt(sum_e[upd] / (2.0 * n_e[upd]))
        change = np.nanmax(np.abs(new_sig[upd] / sig_station[upd] - 1.0)) if np.any(upd) else 0.0
        sig_station = new_sig
        clock_change = 0.0
        if ref is not None:
            has = clock_info > 0
            step = np.zeros(len(sids))
            step[has] = clock_num[has] / (clock_info[has] + 1.0 / _CLOCK_PRIOR_SIGMA**2)
            clock = clock + step
            clock_var = np.where(has, 1.0 / (clock_info + 1.0 / _CLOCK_PRIOR_SIGMA**2), np.inf)
            clock_var[ref] = 0.0
            clock_change = float(np.max(np.abs(step)))
        # outliers, judged with the updated sigmas (a poor first guess must not reject)
        sig_new = current_sigmas()
        rejections_changed = False
        for tg in work:
            ids_o = tg.idx[tg.order]
            z2 = np.sum(tg.result.r**2, axis=1) / sig_new[ids_o] ** 2
            rej = np.zeros(len(ids_o), bool)
            rej[tg.order] = z2 > outlier_sigma**2
            rejections_changed |= not np.array_equal(rej, tg.rejected)
            tg.rejected = rej
        if change < tolerance and clock_change < tolerance * 0.01 and not rejections_changed:
            converged = True
            break

    # results
    sig_all = current_sigmas()
    tracks: dict[str, RefusedTrack] = {}
    rms_acc: dict[str, list[float]] = {}
    for tg in work:
        res = tg.result
        ids_o = tg.idx[tg.order]
        active = tg.active  # the bearings the final pass used
        # one row per distinct time: the last state at it is the smoothed one for all
        last = np.flatnonzero(np.append(np.diff(res.tau) > 0, True))
        rms = {}
        for s in sorted({int(x) for x in st[ids_o]}):
            sel = (st[ids_o] == s) & active
            if np.any(sel):
                v = float(np.sqrt(np.mean(np.sum(res.r[sel] ** 2, axis=1) / 2.0)))
                rms[sids[s]] = v
                rms_acc.setdefault(sids[s], []).extend((np.sum(res.r[sel] ** 2, axis=1) / 2.0).tolist())
        tracks[tg.name] = RefusedTrack(
            target=tg.name, t=res.tau[last].copy(), position=res.x[last, :3].copy(),
            velocity=res.x[last, 3:6].copy(), covariance=res.P[last][:, :6, :6].copy(),
            stations=tuple(tg.stations), n_bearings=int(np.count_nonzero(active)),
            n_rejected=int(np.count_nonzero(~active)), residual_rms=rms,
        )
    used_st = sorted({s for tg in work for s in tg.stations})
    sigmas: dict[str, float] = {}
    sigma_est: dict[str, bool] = {}
    sigma_se: dict[str, float] = {}
    for sid in used_st:
        k = s_index[sid]
        if est_station[k]:
            sigmas[sid] = float(sig_station[k])
            sigma_est[sid] = True
            n = max(1, int(np.count_nonzero((st == k) & estimated)))
            sigma_se[sid] = float(sig_station[k] / math.sqrt(2.0 * n))
        else:
            sel = st == k
            sigmas[sid] = float(np.sqrt(np.mean(sig_all[sel] ** 2)))
            sigma_est[sid] = False
    offsets = sigmas_clock = None
    if ref is not None:
        offsets = {sids[k]: float(clock[k]) for k in range(len(sids)) if sids[k] in used_st}
        sigmas_clock = {sids[k]: float(math.sqrt(clock_var[k])) if np.isfinite(clock_var[k]) else math.inf
                        for k in range(len(sids)) if sids[k] in used_st}
    report = {
        "iterations": iterations,
        "converged": converged,
        "process_noise_q_m2_s3": q,
        "reference_station": sids[ref] if ref is not None else None,
        "stations": {
            sid: {
                "bearings": int(counts[s_index[sid]]),
                "sigma_rad": sigmas[sid],
                "sigma_estimated": sigma_est[sid],
                **({"sigma_standard_error_rad": sigma_se[sid]} if sid in sigma_se else {}),
                "residual_rms_rad": float(np.sqrt(np.mean(rms_acc[sid]))) if rms_acc.get(sid) else None,
                **({"clock_offset_s": offsets[sid], "clock_offset_sigma_s": sigmas_clock[sid]}
                   if offsets is not None else {}),
            }
            for sid in used_st
        },
        "targets": {
            name: {"rows": int(len(tr.t)), "bearings": tr.n_bearings, "rejected": tr.n_rejected,
                   "stations": list(tr.stations), "t_first": float(tr.t[0]), "t_last": float(tr.t[-1])}
            for name, tr in tracks.items()
        },
        "skipped": dict(skipped),
        "unassigned_bearings": int(unassigned),
    }
    return RefuseResult(
        tracks=tracks, sigmas=sigmas, sigma_estimated=sigma_est, sigma_standard_error=sigma_se,
        clock_offsets=offsets, clock_offset_sigmas=sigmas_clock,
        reference_station=sids[ref] if ref is not None else None, iterations=iterations,
        converged=converged, skipped=skipped, unassigned=int(unassigned), report=report,
    )
