"""Which bearings belong to which target, for several targets and stations at once.

At one epoch every station offers rays (its bearing tracks interpolated to the epoch).
Association works in three passes:

1. Rays carrying a global target label go to the track of that label.
2. The other rays are gated against the existing 3-D tracks: for a track predicted at
   X with covariance P and a ray with origin o, direction d and angular sigma s, the
   angular residual r of X against the ray has covariance S = H P Hᵀ + s² I, and
   d² = rᵀ S⁻¹ r is chi² with 2 degrees of freedom. Each station's rays are assigned to
   tracks with ``scipy.optimize.linear_sum_assignment`` on the negative log-likelihood
   ratio ``d² + ln det(I + H P Hᵀ / s²)`` (a station sees each target at most once);
   the association of the previous epoch earns a bonus, which keeps identities through
   close encounters.
3. The rays left over start new targets: every pair of rays from an anchor station
   (the one with the most free rays) and another station whose closest approach is
   consistent with their sigmas is triangulated, extended with the best-fitting free
   ray of each further station, triangulated again and tested on its chi²; then
   candidates are taken greedily, most rays and smallest chi² per degree of freedom
   first, each ray used once; the next anchor pairs what is left with the stations
   not anchored yet. A two-ray candidate whose rays could also pair
   otherwise waits (with two stations ghost intersections pass the gate as well as true
   ones). A track that holds only one station's ray and has had no fix for a while
   lends that ray to this pass: if it forms a group with free rays, the group re-seeds
   the track (a ghost, or a track whose range went stale while one station saw it).

Angles are radians, positions ENU metres.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Hashable, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2 as _chi2

from ols_app.engine.errors import GeometryError
from ols_app.engine.tracking import tangent_basis
from ols_app.engine.triangulation import TriangulationStatus, triangulate

__all__ = [
    "Ray",
    "Candidate",
    "Association",
    "gate_threshold",
    "ray_track_distances",
    "assign_to_tracks",
    "form_new_targets",
    "associate",
    "rays_meet",
]

_BIG = 1e12  # cost of a forbidden assignment


@dataclass
class Ray:
    """One station's bearing of one object at the association epoch.

    station: station id; key: the bearing track it comes from; origin (3,) ENU m;
    direction (3,) world unit vector; sigma: angular 1-sigma (rad); label: global
    target label or None.
    """

    station: str
    key: Hashable
    origin: np.ndarray
    direction: np.ndarray
    sigma: float
    label: str | None = None


@dataclass
class Candidate:
    """A group of rays (indices into the ray list, one per station) and its
    triangulation: position (3,) m, covariance (3,3) m², chi2 and dof."""

    rays: list[int]
    position: np.ndarray
    covariance: np.ndarray
    chi2: float
    dof: int


@dataclass
class Association:
    """Outcome of :func:`associate`.

    tracks: for each existing track index, the ray indices assigned to it.
    new: groups of rays that start new targets (with their triangulation); a group's
    ``label`` is the global label its rays carried, if any.
    new_labels: label (or None) of each group in ``new``.
    unassigned: ray indices used by nobody.
    distances: (track index, ray index) -> d² of each assignment made in pass 2.
    reseed: track index -> group that replaces the state of a track which held only one
    of its rays (see ``reseedable`` in :func:`associate`).
    """

    tracks: dict[int, list[int]] = field(default_factory=dict)
    new: list[Candidate] = field(default_factory=list)
    new_labels: list[str | None] = field(default_factory=list)
    unassigned: list[int] = field(default_factory=list)
    distances: dict[tuple[int, int], float] = field(default_factory=dict)
    reseed: dict[int, Candidate] = field(default_factory=dict)


def gate_threshold(dof: int, probability: float) -> float:
    """chi² value below which a consistent measurement of ``dof`` degrees of freedom
    falls with ``probability``."""
    if not 0 < probability < 1:
        raise GeometryError(f"gate probability must be in (0, 1), got {probability!r}")
    return float(_chi2.ppf(probability, max(int(dof), 1)))


# ------------------------------------------------------------------ ray <-> track


def ray_track_distances(
    positions: np.ndarray,
    covariances: np.ndarray,
    origins: np.ndarray,
    directions: np.ndarray,
    sigmas: np.ndarray,
    gate: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Mahalanobis distances of predicted track positions to rays.

    positions (T,3) m, covariances (T,3,3) m²; origins, directions (R,3); sigmas (R,)
    rad. Returns (d2 (T,R), penalty (T,R) = ln det(I + H P Hᵀ / s²)); d2 is inf where a
    track lies behind the ray's origin. With ``gate``, pairs that provably lie outside
    it (a lower bound of d² exceeds it) get d2 = inf without the full computation.
    """
    X = np.asarray(positions, float)
    P = np.asarray(covariances, float)
    o = np.asarray(origins, float)
    d = np.asarray(directions, float)
    s = np.asarray(sigmas, float)
    T, R = X.shape[0], d.shape[0]
    d2 = np.full((T, R), np.inf)
    penalty = np.zeros((T, R))
    if T == 0 or R == 0:
        return d2, penalty
    e1, e2 = tangent_basis(d)  # (R,3)
    # components of X - o along e1, e2, d as (T,R) matrix products
    a = X @ e1.T - np.sum(e1 * o, axis=1)
    b = X @ e2.T - np.sum(e2 * o, axis=1)
    c = X @ d.T - np.sum(d * o, axis=1)
    front = c > 0
    c = np.where(front, c, 1.0)
    ra, rb = a / c, b / c
    r2 = ra * ra + rb * rb
    if gate is not None:
        # |H|_F² = (2 + r²)/c², so λmax(H P Hᵀ) <= trace(P) (2 + r²) / c²
        bound = (s * s)[None, :] + np.trace(P, axis1=1, axis2=2)[:, None] * (2.0 + r2) / (c * c)
        front &= r2 <= gate * bound
    ti, ri = np.nonzero(front)
    if ti.size == 0:
        return d2, penalty
    ra_, rb_, c_ = ra[ti, ri], rb[ti, ri], c[ti, ri]
    d_, e1_, e2_ = d[ri], e1[ri], e2[ri]
    Ha = (e1_ - ra_[:, None] * d_) / c_[:, None]  # (K,3)
    Hb = (e2_ - rb_[:, None] * d_) / c_[:, None]
    Pk = P[ti]
    PHa = np.einsum("kij,kj->ki", Pk, Ha)
    PHb = np.einsum("kij,kj->ki", Pk, Hb)
    s2 = s[ri] ** 2
    Saa = np.sum(Ha * PHa, axis=1) + s2
    Sbb = np.sum(Hb * PHb, axis=1) + s2
    Sab = np.sum(Ha * PHb, axis=1)
    det = Saa * Sbb - Sab * Sab
    d2[ti, ri] = (ra_ * ra_ * Sbb - 2.0 * ra_ * rb_ * Sab + rb_ * rb_ * Saa) / det
    penalty[ti, ri] = np.log(det / (s2 * s2))
    return d2, penalty


def assign_to_tracks(
    rays: Sequence[Ray],
    positions: np.ndarray,
    covariances: np.ndarray,
    *,
    gate: float,
    previous: dict[Hashable, int] | None = None,
    bonus: float = 4.0,
    blocked: set[tuple[int, str]] | None = None,
    candidates: Sequence[int] | None = None,
) -> tuple[dict[int, list[int]], dict[tuple[int, int], float]]:
    """Assign rays to predicted tracks, station by station (pass 2 of the module doc).

    positions (T,3), covariances (T,3,3): predicted track positions. gate: d² limit
    (chi² 2 dof). previous: ray key -> track index of the previous epoch (earns
    ``bonus`` off the cost). blocked: (track, station) pairs that may not take a ray
    (the track already has that station's ray). candidates: the ray indices to consider
    (default all). Returns ({track: [ray indices]}, {(track, ray): d²}).
    """
    idx = list(range(len(rays))) if candidates is None else list(candidates)
    T = len(positions)
    out: dict[int, list[int]] = {}
    dist: dict[tuple[int, int], float] = {}
    if T == 0 or not idx:
        return out, dist
    previous = previous or {}
    blocked = blocked or set()
    sub = [rays[i] for i in idx]
    d2, pen = ray_track_distances(
        positions, covariances,
        np.array([r.origin for r in sub]), np.array([r.direction for r in sub]),
        np.array([r.sigma for r in sub]), gate,
    )
    by_station: dict[str, list[int]] = {}
    for col, r in enumerate(sub):
        by_station.setdefault(r.station, []).append(col)
    for station, cols in by_station.items():
        cost = d2[:, cols] + pen[:, cols]
        allowed = d2[:, cols] <= gate
        for j, col in enumerate(cols):
            t_prev = previous.get(sub[col].key)
            if t_prev is not None and 0 <= t_prev < T:
                cost[t_prev, j] -= bonus
        for t in range(T):
            if (t, station) in blocked:
                allowed[t, :] = False
        if not allowed.any():
            continue
        cost = np.where(allowed, cost, _BIG)
        rows, colsel = linear_sum_assignment(cost)
        for t, j in zip(rows, colsel):
            if allowed[t, j]:
                ray_index = idx[cols[j]]
                out.setdefault(int(t), []).append(ray_index)
                dist[(int(t), ray_index)] = float(d2[t, cols[j]])
    return out, dist


# ------------------------------------------------------------------ new targets


def _pair_prefilter(oa, da, sa, ob, db, sb, min_range, max_range, loose_gate, slack_m: float = 0.0):
    """Closed-form closest approach of every ray pair (A x B): a cheap, generous test
    before the triangulation; ``slack_m`` adds to the allowed miss in quadrature. Returns
    the boolean mask (A, B)."""
    w0 = oa[:, None, :] - ob[None, :, :]
    b = np.einsum("ai,bi->ab", da, db)
    dd = np.einsum("ai,abi->ab", da, w0)
    e = np.einsum("bi,abi->ab", db, w0)
    denom = 1.0 - b * b
    ok = denom > 1e-10
    denom = np.where(ok, denom, 1.0)
    s = (b * e - dd) / denom  # range along ray a
    t = (e - b * dd) / denom  # range along ray b
    pa = oa[:, None, :] + s[..., None] * da[:, None, :]
    pb = ob[None, :, :] + t[..., None] * db[None, :, :]
    miss2 = np.sum((pa - pb) ** 2, axis=-1)
    # the miss is perpendicular to both rays: it is shared by their cross-range errors
    var = (s * sa[:, None]) ** 2 + (t * sb[None, :]) ** 2 + slack_m ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        chi = miss2 / var
    in_range = (s > min_range) & (t > min_range) & (s < max_range) & (t < max_range)
    return ok & in_range & (chi < loose_gate)


def rays_meet(origin_a, direction_a, sigma_a: float, origin_b, direction_b, sigma_b: float,
              min_range: float, max_range: float, slack_m: float = 0.0, probability: float = 0.999) -> bool:
    """Whether two bearing rays (origins ENU m, unit directions, angular 1-sigma rad) pass
    each other closer than their cross-range errors allow, at ranges within
    [min_range, max_range] on both: one object seen from two stations. ``slack_m`` adds
    in quadrature (what the object may move between the two bearings' times)."""
    oa, da, ob, db = (np.asarray(x, float).reshape(1, 3) for x in (origin_a, direction_a, origin_b, direction_b))
    sa, sb = np.array([float(sigma_a)]), np.array([float(sigma_b)])
    return bool(_pair_prefilter(oa, da, sa, ob, db, sb, min_range, max_range,
                                gate_threshold(1, probability), slack_m=float(slack_m))[0, 0])


def _triangulate_groups(rays: Sequence[Ray], groups: list[list[int]], max_condition: float, robust: bool):
    """Batched triangulation of ray groups (padded with NaN rays)."""
    n = max(len(g) for g in groups)
    E = len(groups)
    o = np.zeros((E, n, 3))
    d = np.full((E, n, 3), np.nan)
    s = np.ones((E, n))
    for k, g in enumerate(groups):
        for m, i in enumerate(g):
            o[k, m] = rays[i].origin
            d[k, m] = rays[i].direction
            s[k, m] = rays[i].sigma
    return triangulate(o, d, s, robust=robust, max_condition=max_condition)


def form_new_targets(
    rays: Sequence[Ray],
    free: Sequence[int] | None = None,
    *,
    gate_probability: float = 0.999,
    min_rays: int = 2,
    min_range: float = 10.0,
    max_range: float = 50_000.0,
    max_condition: float = 1e5,
) -> list[Candidate]:
    """Groups of free rays (one per station) that intersect consistently: new targets.

    See pass 3 in the module doc. ``free`` are the ray indices available (default all);
    a group needs at least ``min_rays`` stations, its triangulation status OK, its point
    between ``min_range`` and ``max_range`` m from every station and its chi² within the
    gate. Pairs are formed round by round from one anchor station (the one with the
    most free rays) to the stations not yet anchored, so each target is seeded by a few
    pairs rather than by every pair of stations; rays taken in one round are not
    offered to the next.
    """
    pool = set(range(len(rays)) if free is None else free)
    gate1 = gate_threshold(1, gate_probability)
    gate2 = gate_threshold(2, gate_probability)
    result: list[Candidate] = []
    anchored: set[str] = set()
    while True:
        count: dict[str, int] = {}
        for i in pool:
            count[rays[i].station] = count.get(rays[i].station, 0) + 1
        open_st = sorted((st for st in count if st not in anchored), key=lambda st: (-count[st], st))
        if len(open_st) < 2:
            break
        anchor = open_st[0]
        anchored.add(anchor)
        found = _one_round(rays, sorted(pool), anchor, set(open_st[1:]), gate1, gate2, gate_probability,
                           min_rays, min_range, max_range, max_condition)
        for cand in found:
            pool.difference_update(cand.rays)
        result.extend(found)
    return result


def _one_round(rays, free, anchor, partners, gate1, gate2, gate_probability, min_rays, min_range, max_range,
               max_condition):
    """Candidates seeded by pairs (anchor ray, partner ray), extended with free rays."""
    by_station: dict[str, list[int]] = {}
    for i in free:
        by_station.setdefault(rays[i].station, []).append(i)
    stations = sorted(by_station)
    if len(stations) < max(2, min_rays) or anchor not in by_station:
        return []
    arrays = {
        st: (
            np.array([rays[i].origin for i in ids]),
            np.array([rays[i].direction for i in ids]),
            np.array([rays[i].sigma for i in ids]),
        )
        for st, ids in by_station.items()
    }
    pairs: list[list[int]] = []
    for B in sorted(partners & set(by_station)):
        ok = _pair_prefilter(*arrays[anchor], *arrays[B], min_range, max_range, 4.0 * gate1 + 9.0)
        for ia, ib in zip(*np.nonzero(ok)):
            pairs.append([by_station[anchor][ia], by_station[B][ib]])
    if not pairs:
        return []
    tri = _triangulate_groups(rays, pairs, max_condition, robust=False)
    good = np.flatnonzero((tri.status == TriangulationStatus.OK) & (tri.chi2 <= gate1))
    if good.size == 0:
        return []
    X, C = tri.position[good], tri.covariance[good]
    pair_rays = [pairs[k] for k in good]

    # extend each pair with the best free ray of every other station
    free_arr = list(free)
    o_all = np.array([rays[i].origin for i in free_arr])
    d_all = np.array([rays[i].direction for i in free_arr])
    s_all = np.array([rays[i].sigma for i in free_arr])
    st_all = np.array([rays[i].station for i in free_arr])
    cols_of = {st: np.flatnonzero(st_all == st) for st in stations}
    pair_st = [(rays[a].station, rays[b].station) for a, b in pair_rays]
    groups: list[list[int]] = [list(p) for p in pair_rays]
    chunk = max(1, 200_000 // max(1, len(free_arr)))
    for start in range(0, len(pair_rays), chunk):
        stop = min(len(pair_rays), start + chunk)
        d2, _ = ray_track_distances(X[start:stop], C[start:stop], o_all, d_all, s_all, gate2)
        for st in stations:
            cols = cols_of[st]
            best = np.argmin(d2[:, cols], axis=1)
            ok = d2[np.arange(stop - start), cols[best]] <= gate2
            for k in np.flatnonzero(ok):
                if st not in pair_st[start + k]:
                    groups[start + k].append(free_arr[cols[best[k]]])
    groups = [sorted(g) for g in groups]
    # identical groups come from every pair of the same target: solve each once
    unique = sorted({tuple(g) for g in groups}, key=lambda g: (-len(g), g))
    groups = [list(g) for g in unique if len(g) >= min_rays]
    if not groups:
        return []
    tri = _triangulate_groups(rays, groups, max_condition, robust=True)
    cands: list[Candidate] = []
    for k, g in enumerate(groups):
        if tri.status[k] != TriangulationStatus.OK:
            continue
        used = [g[m] for m in range(len(g)) if tri.used[k, m]]
        if len(used) < min_rays:
            continue
        dof = int(tri.dof[k])
        if dof > 0 and tri.chi2[k] > gate_threshold(dof, gate_probability):
            continue
        X = tri.position[k]
        if any(np.linalg.norm(X - rays[i].origin) < min_range or np.linalg.norm(X - rays[i].origin) > max_range
               for i in used):
            continue
        cands.append(Candidate(used, X.copy(), tri.covariance[k].copy(), float(tri.chi2[k]), dof))
    cands.sort(key=lambda c: (-len(c.rays), c.chi2 / max(c.dof, 1)))
    # a pair of rays that could also pair otherwise is ambiguous (with two stations a
    # ghost intersection looks as good as a true one): it waits until the targets'
    # motion tells them apart
    uses: dict[int, int] = {}
    for c in cands:
        for i in c.rays:
            uses[i] = uses.get(i, 0) + 1
    taken: set[int] = set()
    chosen: list[Candidate] = []
    for c in cands:
        if not taken.isdisjoint(c.rays):
            continue
        if len(c.rays) == 2 and any(uses[i] > 1 for i in c.rays):
            continue
        chosen.append(c)
        taken.update(c.rays)
    return chosen


# ------------------------------------------------------------------ all passes


def associate(
    rays: Sequence[Ray],
    positions: np.ndarray,
    covariances: np.ndarray,
    track_labels: Sequence[str | None] = (),
    *,
    gate_probability: float = 0.999,
    previous: dict[Hashable, int] | None = None,
    bonus: float = 4.0,
    min_new_rays: int = 2,
    min_range: float = 10.0,
    max_range: float = 50_000.0,
    max_condition: float = 1e5,
    reseedable: Sequence[bool] | None = None,
) -> Association:
    """Associate one epoch's rays with the existing tracks and find new targets.

    rays: every station's rays at the epoch. positions (T,3) m and covariances (T,3,3)
    m²: the tracks predicted to the epoch. track_labels: each track's global label (or
    None), matched against the rays' labels. previous: ray key -> track index of the
    previous epoch. reseedable: per track, whether it may be re-seeded: when such a
    track holds a single (unlabelled) ray and that ray forms a consistent group with
    free rays of other stations, the group replaces the track's state
    (``Association.reseed``) instead of starting a new target. Other arguments as in
    :func:`assign_to_tracks` and :func:`form_new_targets`.
    """
    positions = np.asarray(positions, float).reshape(-1, 3)
    covariances = np.asarray(covariances, float).reshape(-1, 3, 3)
    T = positions.shape[0]
    labels = list(track_labels) + [None] * (T - len(track_labels))
    label_index = {lab: k for k, lab in enumerate(labels) if lab is not None}
    result = Association()
    blocked: set[tuple[int, str]] = set()
    unlabelled: list[int] = []
    new_by_label: dict[str, dict[str, int]] = {}
    for i, r in enumerate(rays):
        if r.label is None:
            unlabelled.append(i)
            continue
        k = label_index.get(r.label)
        if k is None:
            per_station = new_by_label.setdefault(r.label, {})
            if r.station in per_station:  # two rays of one label from one station: keep the sharper
                if rays[per_station[r.station]].sigma > r.sigma:
                    per_station[r.station] = i
            else:
                per_station[r.station] = i
            continue
        if (k, r.station) in blocked:
            # one station, two rays of one label: keep the better fitting
            others = [j for j in result.tracks[k] if rays[j].station == r.station]
            d_new, _ = ray_track_distances(positions[k:k + 1], covariances[k:k + 1], r.origin[None],
                                           r.direction[None], np.array([r.sigma]))
            j = others[0]
            d_old, _ = ray_track_distances(positions[k:k + 1], covariances[k:k + 1], rays[j].origin[None],
                                           rays[j].direction[None], np.array([rays[j].sigma]))
            if d_new[0, 0] < d_old[0, 0]:
                result.tracks[k].remove(j)
                result.tracks[k].append(i)
            continue
        result.tracks.setdefault(k, []).append(i)
        blocked.add((k, r.station))

    gate2 = gate_threshold(2, gate_probability)
    assigned, dist = assign_to_tracks(rays, positions, covariances, gate=gate2, previous=previous,
                                      bonus=bonus, blocked=blocked, candidates=unlabelled)
    for k, ids in assigned.items():
        result.tracks.setdefault(k, []).extend(ids)
    result.distances.update(dist)
    used = {i for ids in result.tracks.values() for i in ids}

    # labelled groups without a track: triangulate them as they are (labels are trusted)
    for label, per_station in new_by_label.items():
        ids = sorted(per_station.values())
        if len(ids) < max(2, min_new_rays):
            continue
        tri = _triangulate_groups(rays, [ids], max_condition, robust=True)
        if tri.status[0] != TriangulationStatus.OK:
            continue
        members = [ids[m] for m in range(len(ids)) if tri.used[0, m]]
        result.new.append(Candidate(members, tri.position[0].copy(), tri.covariance[0].copy(),
                                    float(tri.chi2[0]), int(tri.dof[0])))
        result.new_labels.append(label)
        used.update(members)

    free = [i for i in unlabelled if i not in used]
    # a track held up by one station's ray alone may be a ghost, or its range stale:
    # when its ray intersects another station's free ray consistently, the pair wins
    held: dict[int, int] = {}
    if reseedable is not None and free:
        for k, ids in result.tracks.items():
            if len(ids) == 1 and k < len(reseedable) and reseedable[k] and rays[ids[0]].label is None:
                held[ids[0]] = k
    free_set = set(free)
    for cand in form_new_targets(rays, free + sorted(held), gate_probability=gate_probability,
                                 min_rays=min_new_rays, min_range=min_range, max_range=max_range,
                                 max_condition=max_condition):
        owners = [held[i] for i in cand.rays if i in held]
        if owners and free_set.isdisjoint(cand.rays):
            continue  # only held rays: two tracks' rays crossing prove nothing
        for k in owners:
            result.tracks.pop(k, None)
        if owners:
            result.reseed[owners[0]] = cand
        else:
            result.new.append(cand)
            result.new_labels.append(None)
        used.update(cand.rays)
    result.unassigned = [i for i in range(len(rays)) if i not in used]
    return result
