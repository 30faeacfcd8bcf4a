"""Multi-target fusion of the stations' bearings into 3-D tracks.

:class:`Fuser` keeps one :class:`~ols_app.engine.tracking.BearingTrack` per station and
local track (bearings without a local track id are linked to the nearest bearing track
of their station), and at each epoch given to :meth:`Fuser.step`:

1. interpolates every bearing track to the epoch (stations need not be synchronised);
2. associates the rays with the tracks and finds new targets
   (:func:`ols_app.engine.association.associate`);
3. triangulates each track's rays (robustly: a ray that spoils the chi² is dropped)
   and updates the track's constant-velocity filter with the fix and its covariance;
   a track seen by one station only gets a bearing-only EKF update, and one whose rays
   are too close to parallel for a fix gets all of them as bearing updates;
4. starts, confirms, coasts and drops tracks.

Call ``step(t)`` with t a little behind the newest bearings (about one frame interval,
see :meth:`Fuser.latest_common_time`) so that the stations' bearings are interpolated
rather than extrapolated. Units: s, m, rad.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Hashable

import numpy as np

from ols_app.engine.association import Ray, associate, gate_threshold
from ols_app.engine.errors import GeometryError
from ols_app.engine.tracking import Bearing, BearingTrack, TrackFilter, bearing_residual
from ols_app.engine.triangulation import TriangulationStatus, triangulate

__all__ = ["Bearing", "FusionConfig", "TrackEstimate", "Fuser", "TRACK_STATUSES"]  # Bearing re-exported

TRACK_STATUSES = ("tentative", "confirmed", "coasting")


@dataclass
class FusionConfig:
    """Tuning of :class:`Fuser` (SI units).

    q: white-acceleration spectral density of the track filter, m²/s³.
    default_sigma: angular 1-sigma (rad) for bearings that carry none.
    gate_probability: probability that a consistent ray or group passes its chi² gate.
    association_bonus: cost bonus (nats) for keeping last epoch's ray-to-track pairing.
    confirm_fixes: triangulated fixes that confirm a tentative track.
    tentative_timeout: a tentative track without a fix for this long (s) is dropped.
    coast_timeout: a track without any update for this long (s) is dropped.
    max_position_sigma: a track whose sqrt(trace(P_pos)) exceeds this (m) is dropped.
    initial_velocity_sigma: 1-sigma (m/s) of a new track's unknown velocity.
    min_new_rays: stations needed to start a track. min_range, max_range: plausible
    distance (m) of a new target from the stations. max_condition: condition number
    above which a triangulation counts as ill-conditioned. robust: drop inconsistent
    rays from triangulations.
    bearing_keep, bearing_max_gap, max_extrapolation, angular_accel: passed to each
    BearingTrack (s, s, s, rad/s²). bearing_stale: a bearing track without bearings for
    this long (s) is forgotten. link_gate: gate (in sigmas) for linking a bearing
    without local track id to an existing bearing track of its station.
    reseed_after: a confirmed track fed by one station only for longer than this (s)
    since its last fix may be re-seeded by a fresh intersection of its ray with another
    station's unexplained ray (tentative tracks always may).
    """

    q: float = 1.0
    default_sigma: float = 1e-3
    gate_probability: float = 0.999
    association_bonus: float = 4.0
    confirm_fixes: int = 3
    tentative_timeout: float = 1.0
    coast_timeout: float = 5.0
    max_position_sigma: float = 1000.0
    initial_velocity_sigma: float = 30.0
    min_new_rays: int = 2
    min_range: float = 10.0
    max_range: float = 50_000.0
    max_condition: float = 1e5
    robust: bool = True
    bearing_keep: float = 5.0
    bearing_max_gap: float = 2.0
    max_extrapolation: float = 0.1
    angular_accel: float = 0.02
    bearing_stale: float = 2.0
    link_gate: float = 8.0
    reseed_after: float = 0.5

    def __post_init__(self) -> None:
        positive = ("default_sigma", "tentative_timeout", "coast_timeout", "max_position_sigma",
                    "initial_velocity_sigma", "max_range", "max_condition", "bearing_keep",
                    "bearing_max_gap", "angular_accel", "bearing_stale", "link_gate", "reseed_after")
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise GeometryError(f"FusionConfig.{name}: expected a finite value > 0, got {v!r}")
        for name in ("q", "association_bonus", "min_range", "max_extrapolation"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise GeometryError(f"FusionConfig.{name}: expected a finite value >= 0, got {v!r}")
        if not 0 < self.gate_probability < 1:
            raise GeometryError(f"FusionConfig.gate_probability: expected a value in (0, 1), got {self.gate_probability!r}")
        if int(self.confirm_fixes) < 1:
            raise GeometryError(f"FusionConfig.confirm_fixes: expected >= 1, got {self.confirm_fixes!r}")
        if int(self.min_new_rays) < 2:
            raise GeometryError(f"FusionConfig.min_new_rays: expected >= 2 (one ray has no range), got {self.min_new_rays!r}")
        if self.min_range >= self.max_range:
            raise GeometryError("FusionConfig.min_range must be below max_range")


@dataclass
class TrackEstimate:
    """A fused 3-D track at time t.

    position (3,) ENU m, velocity (3,) m/s, covariance (6,6) of [position, velocity].
    stations: stations whose rays updated the track at t. status: 'tentative',
    'confirmed' (fixed by triangulation at t) or 'coasting' (confirmed, but at t only a
    bearing-only update or none). n_updates: updates so far; first_t: time of the first
    fix; last_fix_t: time of the last triangulated fix. residuals_rad: angular residual
    magnitude (rad) of each contributing station's ray against the fix (or against the
    updated track for a bearing-only update). label: the global target label, if any.
    sources: station -> local bearing track key that fed the track at t.
    """

    id: str
    t: float
    position: np.ndarray
    velocity: np.ndarray
    covariance: np.ndarray
    stations: tuple[str, ...]
    status: str
    n_updates: int
    first_t: float
    last_fix_t: float | None
    residuals_rad: dict[str, float]
    label: str | None = None
    sources: dict[str, Hashable] = field(default_factory=dict)

    @property
    def position_covariance(self) -> np.ndarray:
        """3x3 ENU position covariance, m²."""
        return self.covariance[:3, :3]


class _Track:
    def __init__(self, track_id: str, label: str | None, filt: TrackFilter, t: float):
        self.id = track_id
        self.label = label
        self.filter = filt
        self.first_t = t
        self.last_fix_t: float | None = t
        self.last_update_t = t
        self.n_fixes = 1
        self.n_updates = 1
        self.confirmed = False
        self.stations: tuple[str, ...] = ()
        self.residuals: dict[str, float] = {}
        self.sources: dict[str, Hashable] = {}
        self.fixed_now = True

    def estimate(self) -> TrackEstimate:
        f = self.filter
        if not self.confirmed:
            status = "tentative"
        else:
            status = "confirmed" if self.fixed_now else "coasting"
        return TrackEstimate(
            id=self.id, t=f.t, position=f.position, velocity=f.velocity, covariance=f.covariance,
            stations=self.stations, status=status, n_updates=self.n_updates, first_t=self.first_t,
            last_fix_t=self.last_fix_t, residuals_rad=dict(self.residuals), label=self.label,
            sources=dict(self.sources),
        )


class Fuser:
    """Multi-target fusion of bearings from several stations (see the module doc).

    stations: station id -> ray origin (3,) in the world ENU frame, m (the optical
    centre; it moves by centimetres with pan and tilt, which is neglected here).
    """

    def __init__(self, stations: dict[str, np.ndarray], config: FusionConfig | None = None) -> None:
        if not isinstance(stations, dict) or len(stations) < 2:
            n = len(stations) if isinstance(stations, dict) else 0
            raise GeometryError(f"Fuser needs at least 2 stations (id -> ENU position), got {n}")
        self.stations: dict[str, np.ndarray] = {}
        for sid, pos in stations.items():
            p = np.asarray(pos, dtype=float).reshape(-1)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                raise GeometryError(f"station {sid!r}: expected a finite ENU position (e, n, u) in m, got {pos!r}")
            self.stations[str(sid)] = p
        self.config = config or FusionConfig()
        self._bearing_tracks: dict[Hashable, BearingTrack] = {}
        self._auto_count: dict[str, int] = {}
        self._tracks: list[_Track] = []
        self._next_id = 1
        self._last_t: float | None = None
        self._associations: dict[Hashable, str] = {}
        self._unassociated: list[Hashable] = []

    # -------------------------------------------------------------- input
    def add(self, bearing: Bearing) -> Hashable:
        """Take one bearing; returns the key of the bearing track it joined.

        The key is (station, track_id) when the bearing has a local track id,
        (station, 'label', target) when it only has a global label, and
        (station, 'auto', n) otherwise (linked to the nearest consistent bearing track of
        the station, or a new one).
        """
        if not isinstance(bearing, Bearing):
            raise GeometryError(f"Fuser.add expects a Bearing, got {type(bearing).__name__}")
        if bearing.station not in self.stations:
            known = ", ".join(sorted(self.stations))
            raise GeometryError(f"bearing from unknown station {bearing.station!r}; known stations: {known}")
        if bearing.track_id is not None:
            key: Hashable = (bearing.station, bearing.track_id)
        elif bearing.target is not None:
            key = (bearing.station, "label", bearing.target)
        else:
            key = self._link(bearing)
        bt = self._bearing_tracks.get(key)
        if bt is None:
            c = self.config
            bt = BearingTrack(bearing.station, key, keep=c.bearing_keep, max_gap=c.bearing_max_gap,
                              max_extrapolation=c.max_extrapolation, angular_accel=c.angular_accel)
            self._bearing_tracks[key] = bt
        bt.add(bearing, self.config.default_sigma)
        return key

    def _link(self, bearing: Bearing) -> Hashable:
        """Nearest auto-linked bearing track of the station that can take this bearing."""
        d = bearing.direction
        sigma = bearing.sigma if bearing.sigma is not None else self.config.default_sigma
        best, best_score = None, math.inf
        for key, bt in self._bearing_tracks.items():
            if bt.station != bearing.station or len(key) != 3 or key[1] != "auto":
                continue
            if abs(bt.t_last - bearing.t) < 1e-9 or (bt.t_first <= bearing.t <= bt.t_last):
                continue  # one object per station per exposure; no filling inside a track
            pred = bt.extrapolate(bearing.t)
            if pred is None:
                continue
            dp, sp = pred
            angle = math.acos(max(-1.0, min(1.0, float(dp @ d))))
            score = angle / math.sqrt(sp * sp + sigma * sigma)
            if score < best_score:
                best, best_score = key, score
        if best is not None and best_score <= self.config.link_gate:
            return best
        n = self._auto_count.get(bearing.station, 0) + 1
        self._auto_count[bearing.station] = n
        return (bearing.station, "auto", n)

    # -------------------------------------------------------------- output
    @property
    def tracks(self) -> list[TrackEstimate]:
        """Current tracks (as of the last step)."""
        return [tr.estimate() for tr in self._tracks]

    @property
    def associations(self) -> dict[Hashable, str]:
        """Bearing track key -> track id, as associated at the last step."""
        return dict(self._associations)

    @property
    def unassociated(self) -> list[Hashable]:
        """Keys of the bearing tracks that took part in the last step but belong to no
        track (a station sees something no other station confirms: cue the others)."""
        return list(self._unassociated)

    @property
    def bearing_tracks(self) -> dict[Hashable, BearingTrack]:
        return dict(self._bearing_tracks)

    def latest_common_time(self) -> float | None:
        """The latest epoch every live bearing track can interpolate to (the earliest of
        their newest bearings), or None without bearings."""
        ends = [bt.t_last for bt in self._bearing_tracks.values() if len(bt)]
        return min(ends) if ends else None

    # -------------------------------------------------------------- fusion
    def step(self, t: float) -> list[TrackEstimate]:
        """Fuse the bearings at epoch t (s) and return every track's estimate at t."""
        try:
            t = float(t)
        except (TypeError, ValueError):
            raise GeometryError(f"step: t must be a time in s, got {t!r}") from None
        if not math.isfinite(t):
            raise GeometryError(f"step: t must be finite, got {t!r}")
        if self._last_t is not None and t < self._last_t:
            raise GeometryError(f"step: t={t!r} is before the previous step {self._last_t!r}; steps must not go back")
        c = self.config
        epoch_interval = None if self._last_t is None else t - self._last_t
        if epoch_interval == 0:
            epoch_interval = None

        # 1. rays at the epoch
        for key in [k for k, bt in self._bearing_tracks.items() if t - bt.t_last > c.bearing_stale]:
            del self._bearing_tracks[key]
        rays: list[Ray] = []
        for key, bt in self._bearing_tracks.items():
            got = bt.at(t, epoch_interval)
            if got is not None:
                rays.append(Ray(bt.station, key, self.stations[bt.station], got[0], got[1], bt.label))

        # 2. predict and associate
        for tr in self._tracks:
            tr.filter.predict(max(t, tr.filter.t))
            tr.fixed_now = False
            tr.stations, tr.residuals, tr.sources = (), {}, {}
        index = {tr.id: k for k, tr in enumerate(self._tracks)}
        previous = {key: index[tid] for key, tid in self._associations.items() if tid in index}
        pos = np.array([tr.filter.x[:3] for tr in self._tracks]).reshape(-1, 3)
        cov = np.array([tr.filter.P[:3, :3] for tr in self._tracks]).reshape(-1, 3, 3)
        assoc = associate(
            rays, pos, cov, [tr.label for tr in self._tracks], gate_probability=c.gate_probability,
            previous=previous, bonus=c.association_bonus, min_new_rays=c.min_new_rays,
            min_range=c.min_range, max_range=c.max_range, max_condition=c.max_condition,
            reseedable=[not tr.confirmed or tr.last_fix_t is None or t - tr.last_fix_t > c.reseed_after
                        for tr in self._tracks],
        )

        # 3. updates: fixes for tracks with >= 2 rays (one batched triangulation)
        used_rays: dict[int, list[int]] = {}
        multi = [(k, ids) for k, ids in sorted(assoc.tracks.items()) if len(ids) >= 2]
        if multi:
            idx = np.full((len(multi), max(len(ids) for _, ids in multi)), -1)
            for m, (_, ids) in enumerate(multi):
                idx[m, :len(ids)] = ids
            valid = idx >= 0
            ray_o = np.array([r.origin for r in rays])
            ray_d = np.array([r.direction for r in rays])
            ray_s = np.array([r.sigma for r in rays])
            o = np.where(valid[..., None], ray_o[idx], 0.0)
            d = np.where(valid[..., None], ray_d[idx], np.nan)  # NaN rays are masked
            s = np.where(valid, ray_s[idx], 1.0)
            tri = triangulate(o, d, s, robust=c.robust, max_condition=c.max_condition)
            res_norm = np.hypot(tri.residuals[..., 0], tri.residuals[..., 1]).tolist()
            used_mask = tri.used.tolist()
            for m, (k, ids) in enumerate(multi):
                tr = self._tracks[k]
                if tri.status[m] == TriangulationStatus.OK:
                    kept = [i for j, i in enumerate(ids) if used_mask[m][j]]
                    tr.filter.update_position(tri.position[m], tri.covariance[m], check=False)
                    tr.residuals = {rays[i].station: res_norm[m][j] for j, i in enumerate(ids) if used_mask[m][j]}
                    tr.fixed_now = True
                    tr.n_fixes += 1
                    tr.last_fix_t = t
                    used_rays[k] = kept
                else:  # near-parallel rays: no fix, but each still constrains the track
                    used_rays[k] = self._bearing_updates(tr, [rays[i] for i in ids], ids)
        for k, ids in assoc.tracks.items():
            if len(ids) == 1:
                used_rays[k] = self._bearing_updates(self._tracks[k], [rays[ids[0]]], ids)

        for k, ids in used_rays.items():
            tr = self._tracks[k]
            if ids:
                tr.n_updates += 1
                tr.last_update_t = t
                tr.stations = tuple(sorted(rays[i].station for i in ids))
                tr.sources = {rays[i].station: rays[i].key for i in ids}
                if tr.label is None:
                    labels = {rays[i].label for i in ids} - {None}
                    if len(labels) == 1:
                        tr.label = labels.pop()

        # 4. re-seeded and new tracks
        for k, cand in assoc.reseed.items():
            tr = self._tracks[k]
            tr.filter = TrackFilter(t, cand.position, cand.covariance, velocity_sigma=c.initial_velocity_sigma, q=c.q)
            tr.fixed_now = True
            tr.n_fixes += 1
            tr.n_updates += 1
            tr.last_fix_t = tr.last_update_t = t
            self._set_rays(tr, cand, rays)
            used_rays[k] = list(cand.rays)
        for cand, label in zip(assoc.new, assoc.new_labels):
            filt = TrackFilter(t, cand.position, cand.covariance, velocity_sigma=c.initial_velocity_sigma, q=c.q)
            tr = _Track(label if label is not None else self._new_id(), label, filt, t)
            self._set_rays(tr, cand, rays)
            self._tracks.append(tr)
            used_rays[len(self._tracks) - 1] = list(cand.rays)

        # 5. confirm, coast, drop
        before = list(self._tracks)
        self._manage(t)
        kept_ids = {tr.id for tr in self._tracks}
        self._associations = {}
        for k, ids in used_rays.items():
            if before[k].id in kept_ids:
                for i in ids:
                    self._associations[rays[i].key] = before[k].id
        taken = set(self._associations)
        self._unassociated = [r.key for r in rays if r.key not in taken]
        self._last_t = t
        return self.tracks

    @staticmethod
    def _set_rays(tr: _Track, cand, rays: list[Ray]) -> None:
        """Stations, sources and residuals of a track started from a candidate group."""
        tr.stations = tuple(sorted(rays[i].station for i in cand.rays))
        tr.sources = {rays[i].station: rays[i].key for i in cand.rays}
        tr.residuals = {}
        for i in cand.rays:
            r, _ = bearing_residual(cand.position, rays[i].origin, rays[i].direction)
            tr.residuals[rays[i].station] = float(np.hypot(*r))

    def _bearing_updates(self, tr: _Track, group: list[Ray], ids: list[int]) -> list[int]:
        kept = []
        for ray, i in zip(group, ids):
            try:
                tr.filter.update_direction(ray.origin, ray.direction, ray.sigma)
            except GeometryError:  # the track lies behind this station: not its target
                continue
            kept.append(i)
        for ray, i in zip(group, ids):
            if i in kept:
                r, _ = bearing_residual(tr.filter.x[:3], ray.origin, ray.direction)
                tr.residuals[ray.station] = float(np.hypot(*r))
        return kept

    def _new_id(self) -> str:
        taken = {tr.id for tr in self._tracks}
        while f"T{self._next_id}" in taken:
            self._next_id += 1
        tid = f"T{self._next_id}"
        self._next_id += 1
        return tid

    def _manage(self, t: float) -> None:
        c = self.config
        keep: list[_Track] = []
        for tr in self._tracks:
            if not tr.confirmed and tr.n_fixes >= c.confirm_fixes:
                tr.confirmed = True
            sigma = math.sqrt(max(float(np.trace(tr.filter.P[:3, :3])), 0.0))
            if sigma > c.max_position_sigma:
                continue
            if t - tr.last_update_t > c.coast_timeout:
                continue
            if not tr.confirmed and tr.last_fix_t is not None and t - tr.last_fix_t > c.tentative_timeout:
                continue
            keep.append(tr)
        # a track that got no rays while sitting on a fixed track is its duplicate
        gate = gate_threshold(3, 0.99)
        fixed = [tr for tr in keep if tr.fixed_now]
        survivors = []
        for tr in keep:
            if not tr.stations and fixed:
                dup = False
                for other in fixed:
                    if other is tr or other.n_fixes < tr.n_fixes:
                        continue
                    diff = tr.filter.x[:3] - other.filter.x[:3]
                    S = tr.filter.P[:3, :3] + other.filter.P[:3, :3]
                    if float(diff @ np.linalg.solve(S, diff)) < gate:
                        dup = True
                        break
                if dup:
                    continue
            survivors.append(tr)
        self._tracks = survivors
