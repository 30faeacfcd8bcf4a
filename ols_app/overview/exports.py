"""Track exports to GeoJSON, KML and CSV at full coordinate precision.

Every number is written as the shortest decimal that reads back to the same float
(Python's repr, in positional notation where a format wants it), so nothing is rounded.
Heights are ellipsoidal (WGS84 HAE, metres) in every format; KML's "absolute" altitude
mode means above mean sea level, so a KML viewer draws them offset by the geoid height
(tens of metres) — the numbers themselves are exact.
"""
from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from decimal import Decimal
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

import numpy as np

from ols_app.errors import OlsError

CSV_COLUMNS = ("t", "target", "lat", "lon", "alt", "e", "n", "u", "sigma_m")
KML_NS = "http://www.opengis.net/kml/2.2"
GX_NS = "http://www.google.com/kml/ext/2.2"


class ExportError(OlsError, ValueError):
    """Tracks cannot be exported: the message names the track, field and expectation."""


def exact_decimal(x: float) -> str:
    """`x` as the shortest positional decimal that parses back to the same float."""
    x = float(x)
    if not math.isfinite(x):
        raise ExportError(f"expected a finite number, got {x!r}")
    if x == 0.0:
        return "0"
    return format(Decimal(repr(x)), "f")


def iso_utc(t: float) -> str:
    """UTC seconds -> ISO 8601 with microseconds and a Z, e.g. 2024-05-01T12:00:00.250000Z."""
    return datetime.fromtimestamp(float(t), tz=timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


@dataclass
class TrackRecord:
    """A target's positions over time.

    `points`: (t UTC s, lat deg, lon deg, alt HAE m, sigma_m 1-sigma radial m, NaN if
    unknown). `enu`: the same positions in the world frame (n, 3) m, or None.
    """
    id: str
    points: list[tuple[float, float, float, float, float]]
    enu: np.ndarray | None = field(default=None, repr=False)


def _number(value: Any, where: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ExportError(f"{where}: expected a number, got {value!r}") from None
    return v


def _from_record(track: TrackRecord, frame) -> tuple[str, np.ndarray, np.ndarray | None]:
    rows = []
    for i, p in enumerate(track.points):
        if len(p) not in (4, 5):
            raise ExportError(f"track {track.id!r} point {i}: expected (t, lat, lon, alt[, sigma_m]), "
                              f"got {len(p)} values")
        rows.append([_number(v, f"track {track.id!r} point {i}") for v in p] + ([math.nan] if len(p) == 4 else []))
    pts = np.asarray(rows, dtype=float).reshape(-1, 5)
    enu = None
    if track.enu is not None:
        enu = np.asarray(track.enu, dtype=float).reshape(-1, 3)
        if len(enu) != len(pts):
            raise ExportError(f"track {track.id!r}: enu has {len(enu)} rows for {len(pts)} points")
    elif frame is not None and len(pts):
        enu = np.asarray(frame.to_enu(pts[:, 1], pts[:, 2], pts[:, 3]), dtype=float).reshape(-1, 3)
    return str(track.id), pts, enu


def _from_view(track: Any, frame) -> tuple[str, np.ndarray, np.ndarray]:
    """A view with .id and .history (n, 4) [t, e, n, u] or (n, 5) [..., sigma_m]."""
    hist = np.asarray(track.history, dtype=float)
    if hist.size == 0:
        hist = hist.reshape(0, 4)
    if hist.ndim != 2 or hist.shape[1] not in (4, 5):
        raise ExportError(f"track {track.id!r}: history must be (n, 4) [t, e, n, u] or (n, 5) "
                          f"[t, e, n, u, sigma_m], got shape {hist.shape}")
    if frame is None:
        raise ExportError(f"track {track.id!r}: its history is in world ENU; pass frame= "
                          "(the deployment's LocalFrame) to convert it to WGS84")
    enu = hist[:, 1:4]
    sigma = hist[:, 4] if hist.shape[1] == 5 else np.full(len(hist), math.nan)
    if len(hist):
        lat, lon, alt = frame.to_geodetic(enu)
        lat, lon, alt = (np.atleast_1d(np.asarray(v, dtype=float)) for v in (lat, lon, alt))
    else:
        lat = lon = alt = np.zeros(0)
    pts = np.column_stack([hist[:, 0], lat, lon, alt, sigma])
    return str(track.id), pts, enu


def _normalise(tracks: Iterable[Any], frame) -> list[tuple[str, np.ndarray, np.ndarray | None]]:
    if isinstance(tracks, (str, bytes)) or not isinstance(tracks, Iterable):
        raise ExportError(f"tracks: expected a list of TrackRecord or track views, got {type(tracks).__name__}")
    out = []
    for i, track in enumerate(tracks):
        if isinstance(track, TrackRecord):
            tid, pts, enu = _from_record(track, frame)
        elif hasattr(track, "id") and hasattr(track, "history"):
            tid, pts, enu = _from_view(track, frame)
        else:
            raise ExportError(f"tracks[{i}]: expected a TrackRecord or an object with .id and "
                              f".history, got {type(track).__name__}")
        bad = ~np.isfinite(pts[:, :4]).all(axis=1)
        if bad.any():
            raise ExportError(f"track {tid!r} point {int(np.argmax(bad))}: t, lat, lon and alt must be finite")
        if len(pts) and (np.abs(pts[:, 1]).max() > 90 or np.abs(pts[:, 2]).max() > 180):
            raise ExportError(f"track {tid!r}: latitudes must be in [-90, 90] and longitudes in "
                              "[-180, 180] degrees")
        order = np.argsort(pts[:, 0], kind="stable")
        out.append((tid, pts[order], None if enu is None else enu[order]))
    return out


def _open_for_writing(path: str | os.PathLike, newline: str | None = None):
    path = Path(path)
    try:
        return open(path, "w", encoding="utf-8", newline=newline)
    except OSError as exc:
        raise ExportError(f"path: cannot write {str(path)!r}: {exc.strerror or exc}") from exc


def _sigma(v: float) -> float | None:
    return None if not math.isfinite(v) else float(v)


def export_geojson(tracks: Sequence[Any], path: str | os.PathLike, frame=None,
                   points: bool = True) -> int:
    """Write an RFC 7946 FeatureCollection; returns the number of features.

    Per track a LineString (two or more positions) with properties target, times (UTC s),
    times_iso and sigma_m (null where unknown), and, if `points`, a Point per position
    with t, time and sigma_m. Coordinates are [lon, lat, alt HAE].
    `tracks`: TrackRecord objects, or views with .id and ENU .history (then `frame`,
    the deployment's LocalFrame, is required).
    """
    features = []
    for tid, pts, _enu in _normalise(tracks, frame):
        coords = [[float(lon), float(lat), float(alt)] for _, lat, lon, alt, _ in pts]
        if len(pts) >= 2:
            features.append({
                "type": "Feature", "id": tid,
                "geometry": {"type": "LineString", "coordinates": coords},
                "properties": {"target": tid, "kind": "track",
                               "times": [float(t) for t in pts[:, 0]],
                               "times_iso": [iso_utc(t) for t in pts[:, 0]],
                               "sigma_m": [_sigma(s) for s in pts[:, 4]]},
            })
        if points or len(pts) == 1:
            for (t, _lat, _lon, _alt, s), c in zip(pts, coords):
                features.append({
                    "type": "Feature",
                    "geometry": {"type": "Point", "coordinates": c},
                    "properties": {"target": tid, "kind": "position", "t": float(t),
                                   "time": iso_utc(t), "sigma_m": _sigma(s)},
                })
    doc = {"type": "FeatureCollection", "features": features}
    with _open_for_writing(path) as fh:
        json.dump(doc, fh, allow_nan=False)     # floats as repr: full precision
    return len(features)


def export_kml(tracks: Sequence[Any], path: str | os.PathLike, frame=None,
               name: str = "OLS tracks") -> int:
    """Write a KML document with one gx:Track placemark per target; returns the count.

    Each gx:Track holds <when> (ISO UTC) and <gx:coord> (lon lat alt) per position and
    the 1-sigma radial error as ExtendedData array "sigma_m" (empty where unknown).
    """
    ET.register_namespace("", KML_NS)
    ET.register_namespace("gx", GX_NS)
    k = lambda tag: f"{{{KML_NS}}}{tag}"     # noqa: E731
    g = lambda tag: f"{{{GX_NS}}}{tag}"      # noqa: E731
    root = ET.Element(k("kml"))
    doc = ET.SubElement(root, k("Document"))
    ET.SubElement(doc, k("name")).text = name
    schema = ET.SubElement(doc, k("Schema"), {"id": "ols_track", "name": "ols_track"})
    simple = ET.SubElement(schema, g("SimpleArrayField"), {"name": "sigma_m", "type": "float"})
    ET.SubElement(simple, k("displayName")).text = "1-sigma radial error (m)"
    count = 0
    for tid, pts, _enu in _normalise(tracks, frame):
        mark = ET.SubElement(doc, k("Placemark"), {"id": f"track-{tid}"})
        ET.SubElement(mark, k("name")).text = tid
        track = ET.SubElement(mark, g("Track"))
        ET.SubElement(track, k("altitudeMode")).text = "absolute"
        for t in pts[:, 0]:
            ET.SubElement(track, k("when")).text = iso_utc(t)
        for _t, lat, lon, alt, _s in pts:
            ET.SubElement(track, g("coord")).text = \
                f"{exact_decimal(lon)} {exact_decimal(lat)} {exact_decimal(alt)}"
        ext = ET.SubElement(ET.SubElement(track, k("ExtendedData")), k("SchemaData"),
                            {"schemaUrl": "#ols_track"})
        arr = ET.SubElement(ext, g("SimpleArrayData"), {"name": "sigma_m"})
        for s in pts[:, 4]:
            ET.SubElement(arr, g("value")).text = exact_decimal(s) if math.isfinite(s) else ""
        count += 1
    ET.indent(root)
    data = ET.tostring(root, encoding="utf-8", xml_declaration=True)
    path = Path(path)
    try:
        path.write_bytes(data)
    except OSError as exc:
        raise ExportError(f"path: cannot write {str(path)!r}: {exc.strerror or exc}") from exc
    return count


def export_csv(tracks: Sequence[Any], path: str | os.PathLike, frame=None) -> int:
    """Write `t,target,lat,lon,alt,e,n,u,sigma_m` rows in time order; returns the row count.

    t in UTC seconds, lat/lon degrees, alt HAE m, e/n/u world metres (blank without a
    frame for TrackRecords that carry none), sigma_m 1-sigma radial m (blank if unknown).
    """
    rows = []
    for tid, pts, enu in _normalise(tracks, frame):
        for i, (t, lat, lon, alt, s) in enumerate(pts):
            e = n = u = ""
            if enu is not None:
                e, n, u = (repr(float(v)) for v in enu[i])
            rows.append((float(t), tid, repr(float(lat)), repr(float(lon)), repr(float(alt)),
                         e, n, u, repr(float(s)) if math.isfinite(s) else ""))
    rows.sort(key=lambda r: (r[0], r[1]))
    with _open_for_writing(path, newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(CSV_COLUMNS)
        for r in rows:
            writer.writerow((repr(r[0]),) + r[1:])
    return len(rows)


__all__ = ["TrackRecord", "ExportError", "export_geojson", "export_kml", "export_csv",
           "exact_decimal", "iso_utc", "CSV_COLUMNS"]
