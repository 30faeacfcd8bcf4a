"""Tasking and handoff: which stations to cue onto a target, and where to point them.

When one station (or a few) sees a target, :func:`rank_stations` scores every other
station by how much it would sharpen the fix: the predicted 3-D 1-sigma of the
triangulation with that station added (Cramér-Rao bound of the angular model, so the
convergence angle with the stations already seeing the target and the range both
count), reduced when the cue's own uncertainty is wider than the station's field of
view. Stations that cannot take the target are refused with the reason: outside their
joint limits (:func:`ols_app.engine.kinematics.aim`), beyond their range, or with the
line of sight blocked by an occluder.

Units: m, m/s, s, rad.
"""
from __future__ import annotations

import math
from typing import Any, Callable, Iterable, NamedTuple

import numpy as np

from ols_app.engine.camera_model import CameraModel
from ols_app.engine.errors import GeometryError
from ols_app.engine.geodesy import enu_to_aer
from ols_app.engine.kinematics import UnitGeometry, aim, camera_pose
from ols_app.engine.triangulation import fisher_information

__all__ = ["StationRank", "rank_stations", "cue_direction", "segment_blocked"]

_WEAK_PRIOR_SIGMA = 1e4  # m: stands in for "no prior knowledge" so one ray stays invertible
# principal-point ray along the body X axis, for aiming without a real camera model
_AXIS_CAMERA = CameraModel(width=3, height=3, fx=1.0, fy=1.0, cx=1.0, cy=1.0)


class StationRank(NamedTuple):
    """station id; score (1/m: the inverse of the predicted 3-D 1-sigma with this
    station added, times a field-of-view factor; 0 when refused); reason (text)."""

    station: str
    score: float
    reason: str


def _vec3(name: str, value) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise GeometryError(f"{name}: expected 3 numbers (ENU)") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise GeometryError(f"{name}: expected 3 finite numbers (ENU), got {np.asarray(value).tolist()!r}")
    return v


def segment_blocked(p0, p1, box: Any) -> bool:
    """Whether the segment p0 -> p1 (ENU m) passes through the inside of an oriented box.

    ``box`` needs ``centre`` (3,), ``axes`` (3,3: rows are its unit axes in ENU) and
    ``half_size`` (3,) m. Slab test in the box's axes; a segment that only grazes the
    surface (a unit on a roof looking up) is not blocked.
    """
    centre = np.asarray(box.centre, float)
    axes = np.asarray(box.axes, float)
    h = np.asarray(box.half_size, float)
    a = axes @ (np.asarray(p0, float) - centre)
    d = axes @ (np.asarray(p1, float) - np.asarray(p0, float))
    t_in, t_out = 0.0, 1.0
    for k in range(3):
        if abs(d[k]) < 1e-15:
            if abs(a[k]) >= h[k]:
                return False
            continue
        t1, t2 = (-h[k] - a[k]) / d[k], (h[k] - a[k]) / d[k]
        t_in, t_out = max(t_in, min(t1, t2)), min(t_out, max(t1, t2))
    return (t_out - t_in) * float(np.linalg.norm(d)) > 1e-3


def _occluded_by(origin: np.ndarray, point: np.ndarray, occluders) -> str | None:
    if occluders is None:
        return None
    if callable(occluders) or hasattr(occluders, "half_size"):
        occluders = [occluders]
    for k, occ in enumerate(occluders):
        if hasattr(occ, "half_size"):
            if segment_blocked(origin, point, occ):
                return str(getattr(occ, "name", f"occluder {k}"))
        elif callable(occ):
            hit = occ(origin, point)
            if hit:
                return hit if isinstance(hit, str) else str(getattr(occ, "__name__", f"occluder {k}"))
        else:
            raise GeometryError(
                f"occluders[{k}]: expected a box (centre, axes, half_size) or a callable "
                f"(origin, point) -> bool | name, got {type(occ).__name__}"
            )
    return None


def _station_entry(sid: str, entry) -> tuple[UnitGeometry, CameraModel]:
    try:
        geom, cam = entry
    except (TypeError, ValueError):
        raise GeometryError(f"stations[{sid!r}]: expected a (UnitGeometry, CameraModel) pair") from None
    if not isinstance(geom, UnitGeometry) or not isinstance(cam, CameraModel):
        raise GeometryError(f"stations[{sid!r}]: expected a (UnitGeometry, CameraModel) pair, got "
                            f"({type(geom).__name__}, {type(cam).__name__})")
    return geom, cam


def _eye(geom: UnitGeometry, camera: CameraModel, point: np.ndarray):
    """(aim result, optical centre (3,)) for pointing at ``point``."""
    sol = aim(geom, camera, point=point)
    return sol, camera_pose(geom, sol.pan, sol.tilt)[:3, 3]


def _degrees(a: float) -> str:
    return f"{math.degrees(a):.0f}°"


def rank_stations(
    target_enu,
    velocity,
    stations: dict[str, tuple[UnitGeometry, CameraModel]],
    seeing: set[str],
    occluders: Iterable | Callable | None = None,
    *,
    covariance=None,
    lead_s: float = 0.0,
    max_range: float = math.inf,
    pixel_sigma: float = 0.5,
    sigmas: dict[str, float] | None = None,
) -> list[StationRank]:
    """Stations to cue onto a target, best first (refused ones last, score 0).

    target_enu (3,) m and velocity (3,) m/s: the target's track; it is predicted
    ``lead_s`` s ahead (the time a cued station needs to slew). stations: id ->
    (UnitGeometry, CameraModel) of every station, those already seeing the target
    included; seeing: ids of those that already see it (they are not ranked, but their
    rays count in the predicted fix and the convergence; a seeing id missing from
    ``stations`` cannot count, and the reasons say so).
    occluders: boxes (objects with centre, axes, half_size and optionally name, e.g. a
    simulated building) and/or callables ``f(origin, point) -> bool | name``.
    covariance: the target's 3x3 position covariance (m²), used as prior knowledge and
    to judge whether the cue fits the field of view. max_range: farthest range a station
    can track at, m. Angular sigma per station: ``sigmas[id]`` (rad) or
    ``pixel_sigma`` px times the camera's angle per pixel.
    """
    p = _vec3("target_enu", target_enu) + _vec3("velocity", velocity) * float(lead_s)
    if not isinstance(stations, dict) or not stations:
        raise GeometryError("stations: expected a dict id -> (UnitGeometry, CameraModel)")
    entries = {sid: _station_entry(sid, e) for sid, e in stations.items()}
    try:
        seeing = {str(x) for x in seeing}
    except TypeError:
        raise GeometryError(f"seeing: expected a set of station ids, got {seeing!r}") from None
    # a seeing station must be in `stations` for its ray to count; without it the
    # convergence cannot be judged, and every reason says so
    blind = sorted(seeing - set(entries))
    if not (pixel_sigma > 0 and math.isfinite(pixel_sigma)):
        raise GeometryError(f"pixel_sigma: expected px > 0, got {pixel_sigma!r}")

    def sigma_of(sid: str) -> float:
        if sigmas and sid in sigmas:
            s = float(sigmas[sid])
            if not (s > 0 and math.isfinite(s)):
                raise GeometryError(f"sigmas[{sid!r}]: expected an angle > 0 rad, got {sigmas[sid]!r}")
            return s
        return pixel_sigma * entries[sid][1].angle_per_pixel

    if covariance is not None:
        P = np.asarray(covariance, float)
        if P.shape != (3, 3) or not np.all(np.isfinite(P)):
            raise GeometryError(f"covariance: expected a finite 3x3 matrix (m²), got shape {P.shape}")
        prior = np.linalg.inv(0.5 * (P + P.T))
    else:
        P = None
        prior = np.eye(3) / _WEAK_PRIOR_SIGMA**2

    seen_origins = []
    for sid in sorted(seeing - set(blind)):
        geom, cam = entries[sid]
        _, eye = _eye(geom, cam, p)
        seen_origins.append((sid, eye))
    info_seen = prior.copy()
    for sid, eye in seen_origins:
        info_seen += fisher_information(p, eye[None, :], np.array([sigma_of(sid)]))

    ranked: list[StationRank] = []
    refused: list[StationRank] = []
    for sid, (geom, cam) in entries.items():
        if sid in seeing:
            continue
        sol, eye = _eye(geom, cam, p)
        if not sol.reachable:
            refused.append(StationRank(sid, 0.0, f"unreachable: {sol.reason}"))
            continue
        los = p - eye
        rng = float(np.linalg.norm(los))
        if rng > max_range:
            refused.append(StationRank(sid, 0.0, f"out of range: {rng / 1e3:.2f} km > {max_range / 1e3:.2f} km"))
            continue
        blocker = _occluded_by(eye, p, occluders)
        if blocker is not None:
            refused.append(StationRank(sid, 0.0, f"occluded by {blocker}"))
            continue
        info = info_seen + fisher_information(p, eye[None, :], np.array([sigma_of(sid)]))
        sigma_3d = math.sqrt(float(np.trace(np.linalg.inv(info))))
        score = 1.0 / sigma_3d
        parts = []
        if seen_origins:
            u = los / rng
            best_sid, best_angle = None, -1.0
            for other, eye_o in seen_origins:
                w = p - eye_o
                ang = math.acos(max(-1.0, min(1.0, float(u @ (w / np.linalg.norm(w))))))
                if best_sid is None or math.sin(ang) > math.sin(best_angle):
                    best_sid, best_angle = other, ang
            parts.append(f"convergence {_degrees(best_angle)} with {best_sid}")
        elif blind:
            parts.append(f"convergence not judged (no geometry for {', '.join(blind)})")
        parts.append(f"range {rng / 1e3:.2f} km")
        parts.append(f"predicted 3-D sigma {sigma_3d:.2f} m")
        if P is not None:
            # the cue's angular spread as this station sees it, against its half field of view
            e_az = np.cross(los / rng, [0.0, 0.0, 1.0])
            if np.linalg.norm(e_az) < 1e-9:
                e_az = np.cross(los / rng, [0.0, 1.0, 0.0])
            e_az /= np.linalg.norm(e_az)
            e_el = np.cross(e_az, los / rng)
            J = np.stack([e_az, e_el]) / rng
            spread = math.sqrt(max(float(np.max(np.linalg.eigvalsh(J @ P @ J.T))), 0.0))
            half_fov = 0.5 * min(cam.field_of_view()[:2])
            if 3.0 * spread > half_fov:
                score *= half_fov / (3.0 * spread)
                parts.append(f"cue 3-sigma {3e3 * spread:.1f} mrad exceeds half field of view {1e3 * half_fov:.1f} mrad")
        ranked.append(StationRank(sid, score, ", ".join(parts)))
    ranked.sort(key=lambda r: -r.score)
    return ranked + refused


def cue_direction(
    geometry: UnitGeometry,
    target_enu,
    velocity,
    lead_s: float = 0.0,
    camera: CameraModel | None = None,
) -> tuple[float, float]:
    """World (az, el) in rad from the station's optical centre to the target predicted
    ``lead_s`` s ahead (target_enu (3,) m, velocity (3,) m/s).

    The optical centre depends on the pan and tilt that point at the target (link
    offsets); ``camera`` (its principal point) is used for that aim when given.
    """
    if not isinstance(geometry, UnitGeometry):
        raise GeometryError(f"geometry: expected a UnitGeometry, got {type(geometry).__name__}")
    lead = float(lead_s)
    if not math.isfinite(lead):
        raise GeometryError(f"lead_s: expected finite seconds, got {lead_s!r}")
    p = _vec3("target_enu", target_enu) + _vec3("velocity", velocity) * lead
    _, eye = _eye(geometry, camera or _AXIS_CAMERA, p)
    v = p - eye
    if np.linalg.norm(v) < 1e-9:
        raise GeometryError("cue_direction: the target coincides with the station's optical centre")
    az, el, _ = enu_to_aer(v)
    return float(az), float(el)
