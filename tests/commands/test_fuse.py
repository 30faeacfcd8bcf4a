import argparse
import csv
import math
import re
from pathlib import Path

import numpy as np
import pytest

from ols_app.commands import fuse
from ols_app.engine.geodesy import LocalFrame, enu_to_aer
from ols_app.errors import OlsError
from ols_app.sim.trajectory import StraightPass

SITE = LocalFrame(49.195, 16.600, 300.0)  # where the test places the stations


def run_fuse(*argv) -> int:
    parser = argparse.ArgumentParser(prog="ols")
    sub = parser.add_subparsers(dest="command")
    fuse.register(sub)
    args = parser.parse_args(["fuse", *map(str, argv)])
    return args.func(args)


def station_layout(radius: float, n: int = 3) -> dict[str, tuple[float, float, float]]:
    out = {}
    for k in range(n):
        az = 2 * math.pi * k / n
        enu = np.array([radius * math.sin(az), radius * math.cos(az), 3.0 * k])
        lat, lon, h = SITE.to_geodetic(enu)
        out[chr(ord("A") + k)] = (float(lat), float(lon), float(h))
    return out


def noisy(v: np.ndarray, sigma: float, rng) -> np.ndarray:
    u = v / np.linalg.norm(v, axis=-1, keepdims=True)
    t1 = np.cross(u, [0.0, 0.0, 1.0])
    t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
    t2 = np.cross(u, t1)
    g = rng.normal(size=u.shape[:-1] + (2,)) * sigma
    d = u + g[..., :1] * t1 + g[..., 1:] * t2
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def write_inputs(tmp_path: Path, stations, traj, sigmas, rates, duration, rng, offsets=None, start=0.0):
    st_path = tmp_path / "stations.csv"
    with open(st_path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["station", "lat", "lon", "alt"])
        for sid, (lat, lon, h) in stations.items():
            w.writerow([sid, f"{lat:.10f}", f"{lon:.10f}", f"{h:.4f}"])
    rows = []
    for sid, (lat, lon, h) in stations.items():
        own = LocalFrame(lat, lon, h)  # the station's own north and vertical
        t = start + rng.uniform(0, 1 / rates[sid]) + np.arange(0.0, duration, 1 / rates[sid])
        lat_t, lon_t, h_t = SITE.to_geodetic(traj.position(t))
        d = noisy(own.to_enu(lat_t, lon_t, h_t), sigmas[sid], rng)
        az, el, _ = enu_to_aer(d)
        for k in range(len(t)):
            rows.append((t[k] + (offsets or {}).get(sid, 0.0), sid, math.degrees(az[k]), math.degrees(el[k])))
    rows.sort()
    obs_path = tmp_path / "obs.csv"
    with open(obs_path, "w", newline="") as fh:
        fh.write("# bearings of one drone\n")
        w = csv.writer(fh)
        w.writerow(["t", "station", "az_deg", "el_deg"])
        for t, sid, az, el in rows:
            w.writerow([f"{t:.6f}", sid, f"{az:.8f}", f"{el:.8f}"])
    return obs_path, st_path


def read_track(path: Path):
    text = path.read_text().splitlines()
    m = re.match(r"# frame: local ENU tangent plane at lat (\S+) deg, lon (\S+) deg, h (\S+) m", text[0])
    assert m, text[0]
    frame = LocalFrame(float(m.group(1)), float(m.group(2)), float(m.group(3)))
    rows = list(csv.DictReader(line for line in text if not line.startswith("#")))
    return frame, rows


def printed_sigmas(out: str) -> dict[str, float]:
    return {m.group(1): float(m.group(2)) for m in re.finditer(r"^(\w+)\s+\d+\s+([\d.]+) ± [\d.]+ estimated", out, re.M)}


def test_round_trip_recovers_the_track_and_the_station_noise(tmp_path, capsys):
    rng = np.random.default_rng(1)
    stations = station_layout(1000.0)
    traj = StraightPass([-300.0, -100.0, 250.0], math.radians(70), 14.0, climb=1.0)
    sigmas = {"A": 0.25e-3, "B": 0.5e-3, "C": 0.8e-3}
    obs, st = write_inputs(tmp_path, stations, traj, sigmas, {"A": 30.0, "B": 25.0, "C": 33.3}, 6.0, rng)
    out_path = tmp_path / "track.csv"
    assert run_fuse(obs, "--stations", st, "--out", out_path, "--q", "0.5") == 0
    out = capsys.readouterr().out
    got = printed_sigmas(out)
    assert set(got) == {"A", "B", "C"}
    for sid, s in sigmas.items():
        assert got[sid] == pytest.approx(s * 1e3, rel=0.2)
    assert "wrote " in out and "target T1" in out

    frame, rows = read_track(out_path)
    assert list(rows[0]) == list(fuse.TRACK_COLUMNS)
    # the frame is centred at the stations' mean position
    mean = np.mean(np.array(list(stations.values())), axis=0)
    assert frame.origin[:2] == pytest.approx(tuple(mean[:2]), abs=1e-8)
    assert frame.origin[2] == pytest.approx(mean[2], abs=1e-4)
    t = np.array([float(r["t"]) for r in rows])
    enu = np.array([[float(r[c]) for c in ("e", "n", "u")] for r in rows])
    lat = np.array([float(r["lat"]) for r in rows])
    lon = np.array([float(r["lon"]) for r in rows])
    alt = np.array([float(r["alt"]) for r in rows])
    # the two position forms agree through the stated frame
    np.testing.assert_allclose(frame.to_enu(lat, lon, alt), enu, atol=2e-3)
    # and match the truth, expressed independently in that frame
    lat_t, lon_t, h_t = SITE.to_geodetic(traj.position(t))
    truth = frame.to_enu(lat_t, lon_t, h_t)
    err = enu - truth
    assert math.sqrt(np.mean(np.sum(err**2, axis=1))) < 0.5
    cov = np.array([[[float(r["cov_" + a + b]) if a + b in ("ee", "en", "eu", "nn", "nu", "uu")
                      else float(r["cov_" + b + a]) for b in "enu"] for a in "enu"] for r in rows])
    nees = np.einsum("ki,kij,kj->k", err, np.linalg.inv(cov), err)
    assert np.mean(nees < 16.27) > 0.97  # chi2(3) 99.9 %
    vel = np.array([[float(r[c]) for c in ("ve", "vn", "vu")] for r in rows])
    np.testing.assert_allclose(np.median(vel, axis=0), traj.velocity(t[0]), atol=0.3)


def test_clock_offsets_are_estimated_and_printed(tmp_path, capsys):
    rng = np.random.default_rng(2)
    stations = station_layout(500.0)
    traj = StraightPass([0.0, -60.0, 200.0], math.radians(90), 40.0)
    sig = {"A": 0.2e-3, "B": 0.2e-3, "C": 0.3e-3}
    obs, st = write_inputs(tmp_path, stations, traj, sig, {"A": 33.3, "B": 25.0, "C": 30.0}, 8.0, rng,
                           offsets={"B": 0.010, "C": -0.006}, start=-4.0)
    assert run_fuse(obs, "--stations", st, "--out", tmp_path / "t.csv", "--clock-offsets", "--reference", "A",
                    "--q", "0.2") == 0
    out = capsys.readouterr().out
    offsets = {m.group(1): float(m.group(2)) for m in re.finditer(r"^(\w+)\s.*\s([+-][\d.]+) ± [\d.]+$", out, re.M)}
    assert "0 (reference)" in out
    assert offsets["B"] == pytest.approx(10.0, abs=2.0) and offsets["C"] == pytest.approx(-6.0, abs=2.0)


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


STATIONS_OK = "station,lat,lon,alt\nA,49.19,16.60,300\nB,49.20,16.61,305\n"


@pytest.mark.parametrize("obs, message", [
    ("t,station,az_deg,el_deg\n1.0,A,10,5\n1.0,B,north,5\n", r"obs\.csv:3: column az_deg: expected an azimuth"),
    ("t,station,az_deg,el_deg\n1.0,A,10,nan\n", r"obs\.csv:2: column el_deg: expected a finite number"),
    ("t,station,az_deg,el_deg\n1.0,A,10,95\n", r"obs\.csv:2: column el_deg: .*\[-90, 90\]"),
    ("t,station,az_deg,el_deg\n1.0,Z,10,5\n", r"obs\.csv:2: column station: unknown station 'Z'"),
    ("t,station,az_deg\n1.0,A,10\n", r"obs\.csv:1: header lacks column\(s\) el_deg"),
    ("t,station,az_deg,el_deg,colour\n1.0,A,10,5,red\n", r"obs\.csv:1: unknown column\(s\) 'colour'"),
    ("# comment\nt,station,az_deg,el_deg\n1.0,A,10\n", r"obs\.csv:3: expected 4 columns"),
    ("t,station,az_deg,el_deg,sigma_deg\n1.0,A,10,5,-0.1\n", r"obs\.csv:2: column sigma_deg: .*> 0"),
    ("t,station,az_deg,el_deg\n", r"obs\.csv: no observations"),
    ("", r"obs\.csv: empty"),
])
def test_malformed_observations_name_file_line_and_column(tmp_path, obs, message):
    st = write(tmp_path / "stations.csv", STATIONS_OK)
    o = write(tmp_path / "obs.csv", obs)
    with pytest.raises(OlsError, match=message):
        run_fuse(o, "--stations", st, "--out", tmp_path / "t.csv")
    assert not (tmp_path / "t.csv").exists()


@pytest.mark.parametrize("stations, message", [
    ("station,lat,lon,alt\nA,49.19,16.60,300\n", r"stations\.csv: needs at least 2 stations"),
    ("station,lat,lon,alt\nA,99,16.60,300\nB,49.2,16.6,300\n", r"stations\.csv:2: column lat"),
    ("station,lat,lon,alt\nA,49.1,16.6,300\nA,49.2,16.6,300\n", r"stations\.csv:3: column station: .*twice"),
    ("station,lat,lon\nA,49.1,16.6\n", r"stations\.csv:1: header lacks column\(s\) alt"),
])
def test_malformed_stations_name_file_line_and_column(tmp_path, stations, message):
    st = write(tmp_path / "stations.csv", stations)
    o = write(tmp_path / "obs.csv", "t,station,az_deg,el_deg\n1.0,A,10,5\n")
    with pytest.raises(OlsError, match=message):
        run_fuse(o, "--stations", st, "--out", tmp_path / "t.csv")


def test_too_few_stations_missing_files_and_bad_options(tmp_path):
    st = write(tmp_path / "stations.csv", STATIONS_OK)
    lines = "".join(f"{0.1 * k:.1f},A,{10 + 0.01 * k},5\n" for k in range(30))
    o = write(tmp_path / "obs.csv", "t,station,az_deg,el_deg\n" + lines)
    with pytest.raises(OlsError, match="at least 2 stations, got 1 \\(A\\)"):
        run_fuse(o, "--stations", st, "--out", tmp_path / "t.csv")
    with pytest.raises(OlsError, match=r"nothere\.csv: cannot open"):
        run_fuse(tmp_path / "nothere.csv", "--stations", st, "--out", tmp_path / "t.csv")
    with pytest.raises(OlsError, match="--sigma-deg"):
        run_fuse(o, "--stations", st, "--out", tmp_path / "t.csv", "--sigma-deg", "-1")
    with pytest.raises(OlsError, match="--reference: unknown station 'Q'"):
        run_fuse(o, "--stations", st, "--out", tmp_path / "t.csv", "--clock-offsets", "--reference", "Q")
