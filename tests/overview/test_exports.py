"""GeoJSON, KML and CSV track exports read back at full precision."""
from __future__ import annotations

import csv
import json
import math
from datetime import datetime, timezone
from types import SimpleNamespace
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from ols_app.engine.geodesy import LocalFrame
from ols_app.overview.exports import (ExportError, TrackRecord, exact_decimal, export_csv,
                                      export_geojson, export_kml)

T0 = 1_714_564_800.125
KML = "{http://www.opengis.net/kml/2.2}"
GX = "{http://www.google.com/kml/ext/2.2}"


def make_tracks():
    rng = np.random.default_rng(7)
    tracks = []
    for k, n in (("T1", 6), ("T2", 1)):
        pts = []
        for i in range(n):
            # Random doubles use every mantissa bit: any rounding would show.
            lat = 47.0 + rng.random() * 1e-2
            lon = 8.0 + rng.random() * 1e-2
            alt = 400.0 + rng.random() * 100
            sigma = math.nan if i == 2 else rng.random() * 5
            pts.append((T0 + i * 0.0333, lat, lon, alt, sigma))
        tracks.append(TrackRecord(k, pts))
    return tracks


def parse_iso(text: str) -> float:
    return datetime.strptime(text, "%Y-%m-%dT%H:%M:%S.%fZ").replace(tzinfo=timezone.utc).timestamp()


def test_exact_decimal_round_trips_without_exponent():
    rng = np.random.default_rng(3)
    values = list(rng.normal(0, 1, 200) * 10.0 ** rng.integers(-9, 9, 200)) + [1e-7, 123456789.0, -0.0]
    for x in values:
        text = exact_decimal(x)
        assert "e" not in text.lower()
        assert float(text) == x
    with pytest.raises(ExportError):
        exact_decimal(float("inf"))


def test_geojson_round_trip(tmp_path):
    tracks = make_tracks()
    path = tmp_path / "tracks.geojson"
    n = export_geojson(tracks, path)
    doc = json.loads(path.read_text())
    assert doc["type"] == "FeatureCollection" and len(doc["features"]) == n == 1 + 6 + 1
    lines = [f for f in doc["features"] if f["geometry"]["type"] == "LineString"]
    assert [f["properties"]["target"] for f in lines] == ["T1"]          # T2 has one point
    line = lines[0]
    pts = tracks[0].points
    assert line["geometry"]["coordinates"] == [[lon, lat, alt] for _, lat, lon, alt, _ in pts]
    assert line["properties"]["times"] == [p[0] for p in pts]
    assert [parse_iso(s) for s in line["properties"]["times_iso"]] == pytest.approx(
        [p[0] for p in pts], abs=1e-6)
    assert line["properties"]["sigma_m"] == [None if math.isnan(p[4]) else p[4] for p in pts]
    points = [f for f in doc["features"] if f["geometry"]["type"] == "Point"]
    for track in tracks:
        mine = [f for f in points if f["properties"]["target"] == track.id]
        assert [f["geometry"]["coordinates"] for f in mine] == \
            [[lon, lat, alt] for _, lat, lon, alt, _ in track.points]
        assert [f["properties"]["t"] for f in mine] == [p[0] for p in track.points]


def test_kml_round_trip(tmp_path):
    tracks = make_tracks()
    path = tmp_path / "tracks.kml"
    assert export_kml(tracks, path) == 2
    root = ET.parse(path).getroot()
    marks = root.findall(f"{KML}Document/{KML}Placemark")
    assert [m.find(f"{KML}name").text for m in marks] == ["T1", "T2"]
    for mark, track in zip(marks, tracks):
        trk = mark.find(f"{GX}Track")
        assert trk.find(f"{KML}altitudeMode").text == "absolute"
        coords = [tuple(float(v) for v in c.text.split()) for c in trk.findall(f"{GX}coord")]
        assert coords == [(lon, lat, alt) for _, lat, lon, alt, _ in track.points]
        whens = [parse_iso(w.text) for w in trk.findall(f"{KML}when")]
        assert whens == pytest.approx([p[0] for p in track.points], abs=1e-6)
        values = trk.findall(f"{KML}ExtendedData/{KML}SchemaData/{GX}SimpleArrayData/{GX}value")
        assert [float(v.text) if v.text else math.nan for v in values] == pytest.approx(
            [p[4] for p in track.points], nan_ok=True)


def test_csv_round_trip_with_frame(tmp_path):
    tracks = make_tracks()
    frame = LocalFrame(47.0, 8.0, 420.0)
    path = tmp_path / "tracks.csv"
    assert export_csv(tracks, path, frame=frame) == 7
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        assert reader.fieldnames == ["t", "target", "lat", "lon", "alt", "e", "n", "u", "sigma_m"]
        rows = list(reader)
    assert [float(r["t"]) for r in rows] == sorted(float(r["t"]) for r in rows)
    expected = {(tr.id, p[0]): p for tr in tracks for p in tr.points}
    for r in rows:
        t, lat, lon, alt, sigma = expected[(r["target"], float(r["t"]))]
        assert (float(r["lat"]), float(r["lon"]), float(r["alt"])) == (lat, lon, alt)
        assert (r["sigma_m"] == "") if math.isnan(sigma) else float(r["sigma_m"]) == sigma
        # e, n, u agree with the geodetic position: the inverse conversion lands within 1 mm.
        enu = np.array([float(r["e"]), float(r["n"]), float(r["u"])])
        back = frame.to_geodetic(enu)
        assert frame.to_enu(*back) == pytest.approx(enu, abs=1e-3)
        assert back[0] == pytest.approx(lat, abs=1e-9) and back[1] == pytest.approx(lon, abs=1e-9)


def test_csv_without_frame_leaves_enu_blank(tmp_path):
    path = tmp_path / "t.csv"
    export_csv(make_tracks()[:1], path)
    rows = list(csv.DictReader(open(path, newline="")))
    assert all(r["e"] == r["n"] == r["u"] == "" for r in rows)


def test_track_views_with_enu_history(tmp_path):
    frame = LocalFrame(-33.85, 151.2, 30.0)
    hist = np.array([[T0 + i, 1000.0 + 3.3 * i, -2000.0 + 1.1 * i, 150.0 + 0.01 * i] for i in range(5)])
    view = SimpleNamespace(id="D7", history=hist)
    path = tmp_path / "v.csv"
    assert export_csv([view], path, frame=frame) == 5
    rows = list(csv.DictReader(open(path, newline="")))
    got_enu = np.array([[float(r[k]) for k in "enu"] for r in rows])
    assert np.array_equal(got_enu, hist[:, 1:])          # the world position, untouched
    lat = np.array([float(r["lat"]) for r in rows])
    lon = np.array([float(r["lon"]) for r in rows])
    alt = np.array([float(r["alt"]) for r in rows])
    assert frame.to_enu(lat, lon, alt) == pytest.approx(hist[:, 1:], abs=1e-4)
    assert all(r["sigma_m"] == "" for r in rows)
    gj = tmp_path / "v.geojson"
    export_geojson([view], gj, frame=frame)
    line = json.loads(gj.read_text())["features"][0]
    assert [c[1] for c in line["geometry"]["coordinates"]] == list(lat)
    # a 5-column history carries sigma
    view5 = SimpleNamespace(id="D8", history=np.column_stack([hist, np.arange(5.0)]))
    export_csv([view5], path, frame=frame)
    assert [float(r["sigma_m"]) for r in csv.DictReader(open(path, newline=""))] == [0, 1, 2, 3, 4]


def test_bad_input_is_named(tmp_path):
    view = SimpleNamespace(id="D1", history=np.zeros((3, 4)))
    with pytest.raises(ExportError, match="frame"):
        export_csv([view], tmp_path / "a.csv")
    with pytest.raises(ExportError, match=r"history must be \(n, 4\)"):
        export_geojson([SimpleNamespace(id="D1", history=np.zeros((3, 2)))], tmp_path / "a.json",
                       frame=LocalFrame(0, 0))
    with pytest.raises(ExportError, match="latitudes"):
        export_kml([TrackRecord("X", [(T0, 95.0, 0.0, 0.0, 1.0)])], tmp_path / "a.kml")
    with pytest.raises(ExportError, match="point 0"):
        export_csv([TrackRecord("X", [(T0, 1.0, 2.0)])], tmp_path / "a.csv")
    with pytest.raises(ExportError, match="finite"):
        export_csv([TrackRecord("X", [(T0, math.nan, 2.0, 0.0, 1.0)])], tmp_path / "a.csv")
    with pytest.raises(ExportError, match=r"tracks\[0\]"):
        export_csv([42], tmp_path / "a.csv")
    with pytest.raises(ExportError, match="tracks"):
        export_csv(None, tmp_path / "a.csv")
    with pytest.raises(ExportError, match="path"):
        export_csv(make_tracks(), tmp_path / "no" / "such" / "dir.csv")
