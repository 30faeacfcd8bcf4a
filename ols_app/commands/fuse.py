"""`ols fuse`: re-fuse recorded or third-party bearings offline into 3-D tracks.

Reads an observations CSV and a stations CSV (formats in docs/fuse-csv.md), fits every
target's trajectory from all its bearings (each at its own exposure time, so stations
with different, unsynchronised frame rates are fine), estimates each station's angular
noise from its own residuals where the file gives no sigmas, optionally estimates
per-station clock offsets, and writes the track CSV.
"""
from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

import numpy as np

from ols_app.engine.geodesy import LocalFrame, aer_to_enu, enu_to_aer
from ols_app.engine.refusion import RefuseResult, refuse
from ols_app.engine.tracking import Bearing
from ols_app.errors import OlsError

OBS_REQUIRED = ("t", "station", "az_deg", "el_deg")
OBS_OPTIONAL = ("sigma_deg", "target", "track_id")
STATION_COLUMNS = ("station", "lat", "lon", "alt")
TRACK_COLUMNS = ("t", "target", "lat", "lon", "alt", "e", "n", "u",
                 "cov_ee", "cov_en", "cov_eu", "cov_nn", "cov_nu", "cov_uu", "ve", "vn", "vu")


class FuseInputError(OlsError, ValueError):
    """A CSV given to `ols fuse` is malformed: the message names file, line and column."""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "fuse",
        help="re-fuse recorded bearings offline into 3-D tracks (CSV in, CSV out)",
        description="Fits each target's trajectory to all its bearings (a Kalman smoother over "
        "every bearing at its exposure time), estimates each station's angular noise from its "
        "residuals where OBS.csv has no sigma_deg, optionally each station's clock offset, and "
        "writes TRACK.csv in WGS84 and in a local ENU frame centred at the stations' mean position.",
    )
    p.add_argument("observations", type=Path, metavar="OBS.csv",
                   help="bearings: t,station,az_deg,el_deg[,sigma_deg][,target][,track_id] "
                   "(az/el against each station's own north and vertical)")
    p.add_argument("--stations", required=True, type=Path, metavar="STATIONS.csv", help="station,lat,lon,alt")
    p.add_argument("--out", required=True, type=Path, metavar="TRACK.csv", help="output track CSV")
    p.add_argument("--clock-offsets", action="store_true",
                   help="also estimate each station's clock offset against the reference station")
    p.add_argument("--reference", default=None, metavar="STATION",
                   help="clock reference station (default: the one with the most bearings)")
    p.add_argument("--sigma-deg", type=float, default=None, metavar="S",
                   help="angular 1-sigma (deg) for rows without sigma_deg (default: estimate it per station)")
    p.add_argument("--q", type=float, default=1.0,
                   help="white-acceleration spectral density of the track model, m^2/s^3 (1.0)")
    p.set_defaults(func=run)


# ------------------------------------------------------------------ CSV reading


def _rows(path: Path, required: tuple[str, ...], optional: tuple[str, ...]):
    """Yield (line number, {column: text}) of a CSV with a header; '#' lines are comments."""
    try:
        fh = open(path, newline="", encoding="utf-8")
    except OSError as exc:
        raise FuseInputError(f"{path}: cannot open ({exc.strerror or exc})") from None
    with fh:
        reader = csv.reader(fh)
        header = None
        try:
            for row in reader:
                line = reader.line_num
                if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
                    continue
                cells = [c.strip() for c in row]
                if header is None:
                    header = cells
                    missing = [c for c in required if c not in header]
                    unknown = [c for c in header if c not in required + optional]
                    dup = sorted({c for c in header if header.count(c) > 1})
                    expected = ",".join(required) + "".join(f"[,{c}]" for c in optional)
                    if missing:
                        raise FuseInputError(f"{path}:{line}: header lacks column(s) {', '.join(missing)} "
                                             f"(expected {expected})")
                    if unknown:
                        raise FuseInputError(f"{path}:{line}: unknown column(s) {', '.join(repr(c) for c in unknown)} "
                                             f"(expected {expected})")
                    if dup:
                        raise FuseInputError(f"{path}:{line}: column(s) {', '.join(dup)} appear twice")
                    continue
                if len(cells) != len(header):
                    raise FuseInputError(f"{path}:{line}: expected {len(header)} columns ({','.join(header)}), "
                                         f"got {len(cells)}")
                yield line, dict(zip(header, cells))
        except csv.Error as exc:
            raise FuseInputError(f"{path}:{reader.line_num}: malformed CSV ({exc})") from None
        except UnicodeDecodeError:
            raise FuseInputError(f"{path}: not UTF-8 text") from None
    if header is None:
        raise FuseInputError(f"{path}: empty (expected a header line {','.join(required)})")


def _number(path: Path, line: int, column: str, text: str, what: str, lo=-math.inf, hi=math.inf,
            positive: bool = False) -> float:
    try:
        v = float(text)
    except ValueError:
        raise FuseInputError(f"{path}:{line}: column {column}: expected {what}, got {text!r}") from None
    if not math.isfinite(v):
        raise FuseInputError(f"{path}:{line}: column {column}: expected a finite number ({what}), got {text!r}")
    if positive and not v > 0:
        raise FuseInputError(f"{path}:{line}: column {column}: expected {what} > 0, got {text!r}")
    if not lo <= v <= hi:
        raise FuseInputError(f"{path}:{line}: column {column}: expected {what} in [{lo:g}, {hi:g}], got {text!r}")
    return v


def read_stations(path: Path) -> dict[str, tuple[float, float, float]]:
    """station id -> (lat_deg, lon_deg, alt_m HAE)."""
    out: dict[str, tuple[float, float, float]] = {}
    for line, row in _rows(path, STATION_COLUMNS, ()):
        sid = row["station"]
        if not sid:
            raise FuseInputError(f"{path}:{line}: column station: expected a station id, got an empty cell")
        if sid in out:
            raise FuseInputError(f"{path}:{line}: column station: station {sid!r} appears twice")
        out[sid] = (
            _number(path, line, "lat", row["lat"], "a latitude in degrees", -90.0, 90.0),
            _number(path, line, "lon", row["lon"], "a longitude in degrees", -180.0, 360.0),
            _number(path, line, "alt", row["alt"], "an ellipsoidal height in m"),
        )
    if len(out) < 2:
        raise FuseInputError(f"{path}: needs at least 2 stations to triangulate, got {len(out)}")
    return out


def read_observations(path: Path, stations: dict, frame: LocalFrame, sigma_deg: float | None = None) -> list[Bearing]:
    """Bearings in the world frame of ``frame``; az/el in the file are each station's own
    (true north, local vertical at the station)."""
    rot = {sid: frame.rotation_to_world(lat, lon) for sid, (lat, lon, _) in stations.items()}
    out: list[Bearing] = []
    for line, row in _rows(path, OBS_REQUIRED, OBS_OPTIONAL):
        t = _number(path, line, "t", row["t"], "an exposure time in s (UTC)")
        sid = row["station"]
        if sid not in stations:
            raise FuseInputError(f"{path}:{line}: column station: unknown station {sid!r} "
                                 f"(the stations file has {', '.join(sorted(stations))})")
        az = _number(path, line, "az_deg", row["az_deg"], "an azimuth in degrees")
        el = _number(path, line, "el_deg", row["el_deg"], "an elevation in degrees", -90.0, 90.0)
        sigma = None
        if row.get("sigma_deg"):
            sigma = math.radians(_number(path, line, "sigma_deg", row["sigma_deg"], "an angular 1-sigma in degrees",
                                         positive=True))
        elif sigma_deg is not None:
            sigma = math.radians(sigma_deg)
        d = rot[sid] @ aer_to_enu(math.radians(az), math.radians(el))
        az_w, el_w, _ = enu_to_aer(d)
        out.append(Bearing(t, sid, float(az_w), float(el_w), sigma, target=row.get("target") or None,
                           track_id=row.get("track_id") or None))
    if not out:
        raise FuseInputError(f"{path}: no observations")
    return out


# ------------------------------------------------------------------ output


def write_track(path: Path, result: RefuseResult, frame: LocalFrame) -> int:
    lat0, lon0, h0 = frame.origin
    rows = 0
    with open(path, "w", newline="", encoding="utf-8") as fh:
        fh.write(f"# frame: local ENU tangent plane at lat {lat0:.9f} deg, lon {lon0:.9f} deg, "
                 f"h {h0:.4f} m (WGS84, ellipsoidal height); e,n,u in m, cov_* in m^2, v* in m/s\n")
        fh.write("# t: s UTC on the reference clock; lat,lon in deg, alt in m (WGS84 ellipsoidal height)\n")
        w = csv.writer(fh)
        w.writerow(TRACK_COLUMNS)
        merged = []
        for name, tr in result.tracks.items():
            lat, lon, alt = frame.to_geodetic(tr.position)
            lat, lon, alt = np.atleast_1d(lat), np.atleast_1d(lon), np.atleast_1d(alt)
            for k in range(len(tr.t)):
                merged.append((float(tr.t[k]), name, lat[k], lon[k], alt[k], tr.position[k], tr.covariance[k],
                               tr.velocity[k]))
        merged.sort(key=lambda r: (r[0], r[1]))
        for t, name, la, lo, al, p, C, v in merged:
            w.writerow([f"{t:.6f}", name, f"{la:.9f}", f"{lo:.9f}", f"{al:.4f}",
                        f"{p[0]:.4f}", f"{p[1]:.4f}", f"{p[2]:.4f}",
                        *(f"{C[i, j]:.6g}" for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))),
                        f"{v[0]:.4f}", f"{v[1]:.4f}", f"{v[2]:.4f}"])
            rows += 1
    return rows


def print_report(result: RefuseResult) -> None:
    print("station  bearings  sigma (mrad)             residual rms (mrad)" +
          ("  clock offset (ms)" if result.clock_offsets is not None else ""))
    for sid, info in result.report["stations"].items():
        sigma = info["sigma_rad"] * 1e3
        how = (f"{sigma:.4f} ± {info['sigma_standard_error_rad'] * 1e3:.4f} estimated"
               if info["sigma_estimated"] else f"{sigma:.4f} given")
        rms = info["residual_rms_rad"]
        line = f"{sid:<8} {info['bearings']:>8}  {how:<24} {rms * 1e3 if rms is not None else math.nan:>10.4f}"
        if result.clock_offsets is not None:
            if sid == result.reference_station:
                line += "           0 (reference)"
            else:
                line += f"  {info['clock_offset_s'] * 1e3:+9.3f} ± {info['clock_offset_sigma_s'] * 1e3:.3f}"
        print(line)
    for name, tr in result.tracks.items():
        print(f"target {name}: {len(tr.t)} rows, {tr.n_bearings} bearings from {', '.join(tr.stations)}"
              f" ({tr.n_rejected} rejected), t {tr.t[0]:.3f} .. {tr.t[-1]:.3f} s")
    for name, why in result.skipped.items():
        print(f"target {name}: not fused: {why}")
    if result.unassigned:
        print(f"{result.unassigned} bearings belong to no target")
    print(f"estimation: {result.iterations} iterations, {'converged' if result.converged else 'NOT converged'}")


def run(args: argparse.Namespace) -> int:
    if args.sigma_deg is not None and not (math.isfinite(args.sigma_deg) and args.sigma_deg > 0):
        raise FuseInputError(f"--sigma-deg: expected an angle > 0 degrees, got {args.sigma_deg!r}")
    if not (math.isfinite(args.q) and args.q > 0):
        raise FuseInputError(f"--q: expected a spectral density > 0 m^2/s^3, got {args.q!r}")
    stations = read_stations(args.stations)
    if args.reference is not None and args.reference not in stations:
        raise FuseInputError(f"--reference: unknown station {args.reference!r} "
                             f"(the stations file has {', '.join(sorted(stations))})")
    geo = np.array(list(stations.values()))
    frame = LocalFrame(float(np.mean(geo[:, 0])), float(np.mean(geo[:, 1])), float(np.mean(geo[:, 2])))
    bearings = read_observations(args.observations, stations, frame, args.sigma_deg)
    enu = {sid: frame.to_enu(lat, lon, alt) for sid, (lat, lon, alt) in stations.items()}
    result = refuse(bearings, enu, estimate_clock_offsets=args.clock_offsets, q=args.q, reference=args.reference)
    print_report(result)
    n = write_track(args.out, result, frame)
    print(f"wrote {n} rows to {args.out}")
    return 0
