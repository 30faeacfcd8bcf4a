"""Deployment files: the shipped ones load, values convert to SI, save/load round-trips
(the wizards' 1-sigmas too), and every kind of bad input is a ConfigError naming the
file, the key path and the form."""
import copy
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from ols_app.config.deployment import (
    Deployment,
    StationSigmas,
    deployment_from_dict,
    deployment_to_dict,
    load_deployment,
    save_deployment,
)
from ols_app.engine.geodesy import LocalFrame, geodesic_inverse
from ols_app.errors import ConfigError

RESOURCES = Path(__file__).resolve().parents[2] / "resources" / "deployments"
EQUILATERAL = RESOURCES / "equilateral.toml"
SPILBERK = RESOURCES / "spilberk.toml"


def raw(path: Path) -> dict:
    return tomllib.loads(path.read_text(encoding="utf-8"))


def write(tmp_path: Path, data: dict, name: str = "site.toml") -> Path:
    path = tmp_path / name
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    return path


def assert_same_values(a, b, path=""):
    """Nested dict/list equality with floats compared to 1e-12 relative."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), path
        for key in a:
            assert_same_values(a[key], b[key], f"{path}.{key}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same_values(x, y, f"{path}[{i}]")
    elif isinstance(a, float):
        assert b == pytest.approx(a, rel=1e-12, abs=1e-12), path
    else:
        assert a == b, path


# ------------------------------------------------------------------ shipped files
@pytest.mark.parametrize("path", [EQUILATERAL, SPILBERK])
def test_shipped_files_load(path):
    dep = load_deployment(path)
    data = raw(path)
    assert isinstance(dep, Deployment) and dep.path == path
    assert [st.id for st in dep.stations] == [s["id"] for s in data["stations"]]
    assert len(dep.tracking) == len(dep.stations) - 1 >= 3
    assert dep.overview.role == "overview" and dep.overview in dep.stations
    assert len(dep.landmarks) == len(data["landmarks"]) >= 3
    assert dep.station(dep.tracking[0].id) is dep.tracking[0]


def test_equilateral_is_the_ideal_layout():
    dep = load_deployment(EQUILATERAL)
    o = dep.overview
    assert dep.frame.origin == (o.lat, o.lon, o.alt) and not dep.origin_explicit
    assert np.allclose(o.geometry.position, 0.0, atol=1e-6)
    azimuths = []
    for st in dep.tracking:
        dist, az, _ = geodesic_inverse(o.lat, o.lon, st.lat, st.lon)
        assert dist == pytest.approx(1000.0, abs=0.05)
        assert np.hypot(*st.geometry.position[:2]) == pytest.approx(1000.0, abs=0.1)
        # pan zero faces the overview station (the PTU's blind sector looks outward)
        assert math.remainder(st.geometry.heading - az - math.pi, 2 * math.pi) == pytest.approx(0.0, abs=1e-5)
        azimuths.append(math.degrees(az))
    assert sorted(round(a) % 360 for a in azimuths) == [0, 120, 240]
    for a, b in [(0, 1), (1, 2), (0, 2)]:
        s, t = dep.tracking[a], dep.tracking[b]
        side, _, _ = geodesic_inverse(s.lat, s.lon, t.lat, t.lon)
        assert side == pytest.approx(1000.0 * math.sqrt(3.0), abs=0.1)
    # 3.75 um pixels behind 7 mm: 37.8 degrees across 1280 pixels (thesis: ~38)
    assert math.degrees(o.camera.field_of_view()[0]) == pytest.approx(2 * math.degrees(math.atan(2.4 / 7.0)), abs=1e-6)


def test_spilberk_overview_is_off_centre():
    dep = load_deployment(SPILBERK)
    centroid = np.mean([st.geometry.position[:2] for st in dep.stations], axis=0)
    spread = max(np.hypot(*(st.geometry.position[:2] - centroid)) for st in dep.stations)
    assert np.hypot(*(dep.overview.geometry.position[:2] - centroid)) > 0.5 * spread
    assert dep.origin_explicit and dep.frame.origin == (49.19445, 16.59959, 334.6)


def test_values_convert_to_si_and_world_frame():
    data = raw(SPILBERK)
    dep = load_deployment(SPILBERK)
    o = data["deployment"]["origin"]
    frame = LocalFrame(o["lat"], o["lon"], o["alt"])
    for st, src in zip(dep.stations, data["stations"]):
        p = src["position"]
        assert (st.lat, st.lon, st.alt) == (p["lat"], p["lon"], p["alt"])
        assert np.allclose(st.geometry.position, frame.to_enu(p["lat"], p["lon"], p["alt"]), atol=1e-9)
        assert np.allclose(st.geometry.local_to_world, frame.rotation_to_world(p["lat"], p["lon"]), atol=1e-15)
        assert st.geometry.heading == pytest.approx(src["heading_deg"] * math.pi / 180.0, rel=1e-15)
        lim = src["limits"]
        assert st.geometry.pan_limits == pytest.approx(tuple(x * math.pi / 180.0 for x in lim["pan_deg"]))
        assert st.geometry.tilt_limits == pytest.approx(tuple(x * math.pi / 180.0 for x in lim["tilt_deg"]))
        cam = src["camera"]
        assert st.camera.fx == pytest.approx(cam["focal_length_mm"] / (cam["pixel_size_um"] * 1e-3))
        assert (st.camera.cx, st.camera.cy) == ((cam["width"] - 1) / 2, (cam["height"] - 1) / 2)
        assert st.camera.pixel_size == pytest.approx(3.75e-6)
        assert {k: u.text for k, u in st.devices.items()}["ptu"] == "sim://"
    for lm, src in zip(dep.landmarks, data["landmarks"]):
        assert np.allclose(lm.enu, frame.to_enu(src["lat"], src["lon"], src["alt"]), atol=1e-9)
    opts = data["options"]
    assert dep.options.heading_sigma == pytest.approx(opts["heading_sigma_mrad"] / 1000.0)
    assert dep.options.level_sigma == pytest.approx(opts["level_sigma_mrad"] / 1000.0)
    assert dep.options.ptu_resolution == pytest.approx(opts["ptu_resolution_deg"] * math.pi / 180.0)
    assert dep.options.frame_rate == 33.3 and dep.options.pixel_sigma_px == 0.5
    # the file's units stay readable on the object
    assert dep.options.heading_sigma_mrad == pytest.approx(opts["heading_sigma_mrad"])
    assert dep.options.ptu_resolution_deg == pytest.approx(opts["ptu_resolution_deg"])


def test_defaults_for_optional_sections(tmp_path):
    data = {
        "deployment": {"name": "minimal"},
        "stations": [
            {"id": "A", "role": "overview", "position": {"lat": 49.0, "lon": 16.0, "alt": 300}},
            {"id": "B", "role": "tracking", "position": {"lat": 49.01, "lon": 16.0, "alt": 300}},
        ],
    }
    dep = load_deployment(write(tmp_path, data))
    b = dep.station("B")
    assert b.address is None and b.geometry.heading == 0.0
    assert set(b.devices) == {"ptu", "camera", "gps", "inclinometer"}  # no zoom lens unless given
    assert all(u.scheme == "sim" for u in b.devices.values())
    assert np.array_equal(b.geometry.link_azi_ele, np.zeros(3))
    assert b.geometry.pan_limits == pytest.approx((math.radians(-159), math.radians(159)))
    assert b.geometry.tilt_limits == pytest.approx((math.radians(-47), math.radians(31)))
    assert (b.camera.width, b.camera.height) == (1280, 960)
    assert dep.options.pixel_sigma_px == 0.5 and dep.options.heading_sigma == pytest.approx(0.3e-3)
    assert dep.landmarks == []


def test_calibrated_camera_and_offsets_convert(tmp_path):
    data = raw(EQUILATERAL)
    st = data["stations"][1]
    st["camera"].update(fx=1870.5, fy=1868.25, cx=641.0, cy=478.5, dist=[-0.1, 0.02, 0.001, -0.0005, 0.0])
    st["rectification"] = {"azimuth_offset_mrad": 1.5, "roll_offset_deg": -0.3, "elevation_offset_deg": 0.25}
    st["level"] = {"pitch_deg": 0.5, "roll_deg": -1.25}
    st["links"] = {"azi_ele_m": [0.0, 0.0, 0.12], "ele_cam_m": [0.05, 0.0, 0.08]}
    st["devices"] = {"ptu": "socket://10.0.0.11:4000", "camera": "gige://DEV_000F31", "gps": "/dev/ttyUSB1"}
    t1 = load_deployment(write(tmp_path, data)).station(st["id"])
    cam = t1.camera
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (1870.5, 1868.25, 641.0, 478.5)
    assert cam.dist == (-0.1, 0.02, 0.001, -0.0005, 0.0)
    g = t1.geometry
    assert g.azimuth_offset == pytest.approx(1.5e-3)
    assert g.roll_offset == pytest.approx(math.radians(-0.3))
    assert g.elevation_offset == pytest.approx(math.radians(0.25))
    assert (g.level_pitch, g.level_roll) == pytest.approx((math.radians(0.5), math.radians(-1.25)))
    assert np.array_equal(g.link_azi_ele, [0.0, 0.0, 0.12]) and np.array_equal(g.link_cam_focus, np.zeros(3))
    assert t1.devices["ptu"].host_port == ("10.0.0.11", 4000)
    assert t1.devices["gps"].scheme == "serial" and t1.devices["camera"].target == "DEV_000F31"


# ------------------------------------------------------------------ round trip
@pytest.mark.parametrize("path", [EQUILATERAL, SPILBERK])
def test_save_load_round_trip(tmp_path, path):
    first = load_deployment(path)
    saved = save_deployment(first, tmp_path / "saved.toml")
    second = load_deployment(saved)
    assert_same_values(deployment_to_dict(first), deployment_to_dict(second))
    for a, b in zip(first.stations, second.stations):
        assert np.allclose(a.geometry.position, b.geometry.position, atol=1e-9)
        assert b.geometry.heading == pytest.approx(a.geometry.heading, rel=1e-12)
        assert np.allclose(a.camera.K, b.camera.K, rtol=1e-12)
    third = load_deployment(save_deployment(second, tmp_path / "again.toml"))
    assert (tmp_path / "again.toml").read_text() == saved.read_text()
    assert_same_values(deployment_to_dict(second), deployment_to_dict(third))
    assert second.origin_explicit == first.origin_explicit


def test_round_trip_keeps_calibration_and_wizard_results(tmp_path):
    dep = load_deployment(EQUILATERAL)
    t2 = dep.station("T2")
    from ols_app.engine.camera_model import CameraModel

    calibrated = CameraModel.from_calibration(
        [[1871.2, 0.0, 643.7], [0.0, 1869.9, 476.1], [0.0, 0.0, 1.0]],
        [-0.12, 0.03, 0.0004, -0.0002, 0.001], 1280, 960, pixel_size=3.75e-6)
    stationed = t2.replace(
        camera=calibrated,
        geometry=t2.geometry.replace(heading=math.radians(121.234567), level_pitch=2.1e-3,
                                     level_roll=-0.7e-3, azimuth_offset=-0.8e-3, roll_offset=1.1e-3,
                                     elevation_offset=0.4e-3),
    )
    path = save_deployment(dep.with_station(stationed), tmp_path / "wizard.toml")
    back = load_deployment(path).station("T2")
    assert back.camera == calibrated
    for name in ("heading", "level_pitch", "level_roll", "azimuth_offset", "roll_offset", "elevation_offset"):
        assert getattr(back.geometry, name) == pytest.approx(getattr(stationed.geometry, name), rel=1e-11, abs=1e-15)


# ------------------------------------------------------------------ 1-sigmas of the wizards
# The file's values for station T2 (mrad, px) and the SI fields they load into.
T2_SIGMAS = {
    ("heading_sigma_mrad",): ("heading", 1e-3),
    ("level", "pitch_sigma_mrad"): ("level_pitch", 1e-3),
    ("level", "roll_sigma_mrad"): ("level_roll", 1e-3),
    ("rectification", "azimuth_offset_sigma_mrad"): ("azimuth_offset", 1e-3),
    ("rectification", "roll_offset_sigma_mrad"): ("roll_offset", 1e-3),
    ("rectification", "elevation_offset_sigma_mrad"): ("elevation_offset", 1e-3),
    ("camera", "reprojection_rms_px"): ("reprojection_rms", 1.0),
    ("camera", "fx_sigma_px"): ("fx", 1.0),
    ("camera", "fy_sigma_px"): ("fy", 1.0),
    ("camera", "cx_sigma_px"): ("cx", 1.0),
    ("camera", "cy_sigma_px"): ("cy", 1.0),
}
T2_VALUES = (0.25, 0.12, 0.09, 0.3, 0.17, 0.141, 0.21, 2, 0.77, 0.35, 0.4)  # fx_sigma_px an integer


def _with_t2_sigmas(data: dict) -> dict:
    st = next(x for x in data["stations"] if x["id"] == "T2")
    for path, value in zip(T2_SIGMAS, T2_VALUES):
        node = st
        for key in path[:-1]:
            node = node.setdefault(key, {})
        node[path[-1]] = value
    return data


def test_sigmas_load_as_si_and_round_trip(tmp_path):
    path = write(tmp_path, _with_t2_sigmas(raw(EQUILATERAL)))
    dep = load_deployment(path)
    sig = dep.station("T2").sigmas
    for ((_, (name, to_si)), value) in zip(T2_SIGMAS.items(), T2_VALUES):
        assert getattr(sig, name) == pytest.approx(value * to_si, rel=1e-15), name
        assert isinstance(getattr(sig, name), float)
    assert dep.station("T1").sigmas == StationSigmas()  # nothing measured: all None
    saved = save_deployment(dep, tmp_path / "saved.toml")
    back = raw(saved)
    for st_in, st_out in zip(raw(path)["stations"], back["stations"]):
        for keys in T2_SIGMAS:
            a, b = st_in, st_out
            for key in keys:
                a, b = (a or {}).get(key), (b or {}).get(key)
            assert (a is None) == (b is None), (st_in["id"], keys)
            if a is not None:
                assert b == pytest.approx(a, rel=1e-12), (st_in["id"], keys)
    # A station without sigmas gets no sigma keys: the file keeps to what was measured.
    t1 = next(x for x in back["stations"] if x["id"] == "T1")
    assert not [k for k in tomli_w.dumps(t1).splitlines() if "sigma" in k or "rms" in k]
    again = save_deployment(load_deployment(saved), tmp_path / "again.toml")
    assert again.read_text() == saved.read_text()
    assert load_deployment(again).station("T2").sigmas == sig


def test_pointing_sigma_uses_the_stations_own_sigmas_else_the_options():
    dep = load_deployment(EQUILATERAL)
    o = dep.options
    t2 = dep.station("T2")
    # No saved sigma: what the back end used for every station so far.
    assert dep.pointing_sigma("T2") == pytest.approx(math.hypot(o.heading_sigma, o.level_sigma), rel=1e-12)
    # Only a heading measured: the level falls back to the options'.
    dep2 = dep.with_station(t2.replace(sigmas=StationSigmas(heading=0.11e-3)))
    assert dep2.pointing_sigma("T2") == pytest.approx(math.hypot(0.11e-3, o.level_sigma), rel=1e-12)
    # Both level axes alike: one axis's sigma is that value.
    dep3 = dep.with_station(t2.replace(sigmas=StationSigmas(heading=0.11e-3, level_pitch=0.05e-3,
                                                            level_roll=0.05e-3)))
    assert dep3.pointing_sigma("T2") == pytest.approx(math.hypot(0.11e-3, 0.05e-3), rel=1e-12)
    assert dep3.pointing_sigma("T1") == dep.pointing_sigma("T1")
    # Pitch and roll differ: the level sigma of an axis between them, in their range.
    dep4 = dep.with_station(t2.replace(sigmas=StationSigmas(heading=0.0, level_pitch=0.03e-3, level_roll=0.07e-3)))
    assert 0.03e-3 < dep4.pointing_sigma("T2") < 0.07e-3
    with pytest.raises(ConfigError, match="T9"):
        dep.pointing_sigma("T9")


@pytest.mark.parametrize("value, fragment", [(-0.1e-3, "-0.0001"), (float("nan"), "nan"), ("0.1", "'0.1'"),
                                             (True, "True"), (float("inf"), "inf")])
def test_bad_sigma_in_code_names_the_field(value, fragment):
    with pytest.raises(ConfigError, match=rf"heading must be a finite number >= 0 or None, got {fragment}"):
        StationSigmas(heading=value)


def test_deployment_from_dict_names_its_source():
    data = raw(EQUILATERAL)
    data["stations"][0]["heading_deg"] = "north"
    with pytest.raises(ConfigError, match=r"<my test>: stations\[0\]\.heading_deg"):
        deployment_from_dict(data, source="<my test>")


def test_lookups_name_what_is_missing():
    dep = load_deployment(EQUILATERAL)
    with pytest.raises(ConfigError, match="T9.*O, T1, T2, T3"):
        dep.station("T9")
    with pytest.raises(ConfigError, match="no landmark"):
        dep.landmark("Eiffel tower")


# ------------------------------------------------------------------ bad input
def _set(path: str, value):
    """A mutation that sets data[path] (dotted, with [i] indices) to value; None deletes."""
    def mutate(data):
        parts = path.replace("]", "").replace("[", ".").split(".")
        node = data
        for p in parts[:-1]:
            node = node[int(p)] if p.isdigit() else node.setdefault(p, {})
        last = parts[-1]
        if value is None:
            del node[int(last) if last.isdigit() else last]
        else:
            node[int(last) if last.isdigit() else last] = value
    return mutate


def _call(fn):
    def mutate(data):
        fn(data)
    return mutate


BAD = [
    # unknown keys, with the closest known key suggested
    (_set("stations[2].camera.focal_lenght_mm", 7.0), "stations[2].camera.focal_lenght_mm", "focal_length_mm"),
    (_set("option", {"pixel_sigma_px": 1.0}), "option", "'options'"),
    (_set("options.pixel_sigma", 1.0), "options.pixel_sigma", "pixel_sigma_px"),
    (_set("stations[1].headng_deg", 3.0), "stations[1].headng_deg", "heading_deg"),
    (_set("stations[0].devices.joystick", "sim://"), "stations[0].devices.joystick", "known keys"),
    (_set("landmarks[0].height", 3.0), "landmarks[0].height", "unknown key"),
    # missing required keys
    (_set("stations[1].id", None), "stations[1].id", "missing required key"),
    (_set("stations[3].position.alt", None), "stations[3].position.alt", "missing"),
    (_set("stations[0].position", None), "stations[0].position", "missing"),
    (_set("deployment.name", None), "deployment.name", "missing"),
    (_set("stations", None), "stations", "missing"),
    (_set("landmarks[1].lat", None), "landmarks[1].lat", "missing"),
    # wrong types
    (_set("stations[2].camera.focal_length_mm", "7 mm"), "stations[2].camera.focal_length_mm", "expected a number"),
    (_set("stations[1].camera.width", 1280.5), "stations[1].camera.width", "expected an integer"),
    (_set("stations[0].heading_deg", True), "stations[0].heading_deg", "a boolean"),
    (_set("stations[1].limits.pan_deg", [-100.0, 0.0, 100.0]), "stations[1].limits.pan_deg", "2 numbers"),
    (_set("stations[1].links.azi_ele_m", [0.0, 0.1]), "stations[1].links.azi_ele_m", "3 numbers"),
    (_set("stations[1].links.azi_ele_m", [0.0, "x", 0.1]), "stations[1].links.azi_ele_m[1]", "number"),
    (_set("stations[0].devices.ptu", 5), "stations[0].devices.ptu", "device URI"),
    (_set("stations[2].role", "tracker"), "stations[2].role", "'tracking'"),
    (_set("stations[1].camera", "default"), "stations[1].camera", "table"),
    (_set("stations[1].heading_deg", float("nan")), "stations[1].heading_deg", "not finite"),
    # out of range
    (_set("stations[1].position.lat", 91.0), "stations[1].position.lat", "[-90, 90]"),
    (_set("stations[1].position.alt", 25000.0), "stations[1].position.alt", "out of range"),
    (_set("stations[2].camera.focal_length_mm", -7.0), "stations[2].camera.focal_length_mm", "out of range"),
    (_set("stations[2].camera.cx", 5000.0), "stations[2].camera.cx", "out of range"),
    (_set("stations[2].camera.dist", [0.1, 0.0, 0.0]), "stations[2].camera.dist", "4 or 5 or 8"),
    (_set("options.pixel_sigma_px", 0.0), "options.pixel_sigma_px", "out of range"),
    (_set("stations[1].heading_deg", 400.0), "stations[1].heading_deg", "[-360, 360]"),
    (_set("stations[1].limits.tilt_deg", [31.0, -47.0]), "stations[1].limits.tilt_deg", "min < max"),
    (_set("stations[1].limits.tilt_deg", [-95.0, 31.0]), "stations[1].limits.tilt_deg[0]", "out of range"),
    (_set("stations[1].links.ele_cam_m", [0.0, 0.0, 50.0]), "stations[1].links.ele_cam_m[2]", "out of range"),
    (_set("stations[1].rectification", {"azimuth_offset_mrad": 5000.0}),
     "stations[1].rectification.azimuth_offset_mrad", "out of range"),
    # the wizards' 1-sigmas
    (_set("stations[1].heading_sigma_mrad", -0.1), "stations[1].heading_sigma_mrad", "out of range"),
    (_set("stations[1].heading_sigma_mrad", 5000.0), "stations[1].heading_sigma_mrad", "[0, 1000]"),
    (_set("stations[1].level.pitch_sigma_mrad", "small"), "stations[1].level.pitch_sigma_mrad", "expected a number"),
    (_set("stations[2].rectification.elevation_offset_sigma_mrad", float("nan")),
     "stations[2].rectification.elevation_offset_sigma_mrad", "not finite"),
    (_set("stations[1].camera.reprojection_rms_px", True), "stations[1].camera.reprojection_rms_px", "a boolean"),
    (_set("stations[1].camera.fx_sigma_px", 1e9), "stations[1].camera.fx_sigma_px", "out of range"),
    (_set("stations[1].heading_sigma_deg", 0.01), "stations[1].heading_sigma_deg", "'heading_sigma_mrad'"),
    (_set("stations[1].rectification.roll_offset_sigma_deg", 0.01),
     "stations[1].rectification.roll_offset_sigma_deg", "'roll_offset_sigma_mrad'"),
    (_set("stations[3].level.pitch_sigma", 0.1), "stations[3].level.pitch_sigma", "'pitch_sigma_mrad'"),
    (_set("stations[0].camera.rms_px", 0.1), "stations[0].camera.rms_px", "known keys"),
    # ids, roles, addresses
    (_set("stations[2].id", "T1"), "stations[2].id", "duplicate id 'T1'"),
    (_set("stations[2].id", "T 2"), "stations[2].id", "letters, digits"),
    (_set("stations[0].role", "tracking"), "stations", "no station has role"),
    (_set("stations[3].role", "overview"), "stations[3].role", "second \"overview\""),
    (_set("stations[3].address", "tcp://127.0.0.1:5601"), "stations[3].address", "duplicate address"),
    (_set("stations[1].address", "127.0.0.1:5602"), "stations[1].address", "tcp://127.0.0.1:5601"),
    (_set("stations[1].address", "tcp://127.0.0.1:70000"), "stations[1].address", "1..65535"),
    (_call(lambda d: d["landmarks"].append(dict(d["landmarks"][0]))), "landmarks[4].name", "duplicate name"),
    # device URIs
    (_set("stations[1].devices.ptu", "bogus://x"), "stations[1].devices.ptu", "unknown scheme"),
    (_set("stations[1].devices.camera", "serial:///dev/ttyUSB0"), "stations[1].devices.camera", "gige://"),
    (_set("stations[1].devices.ptu", "socket://10.0.0.11"), "stations[1].devices.ptu", "host:port"),
    (_set("stations[1].devices.gps", ""), "stations[1].devices.gps", "non-empty"),
]


@pytest.mark.parametrize("mutate, key_path, fragment", BAD, ids=[b[1] + ":" + b[2] for b in BAD])
def test_bad_input_names_file_key_and_form(tmp_path, mutate, key_path, fragment):
    data = copy.deepcopy(raw(EQUILATERAL))
    mutate(data)
    path = write(tmp_path, data, "bad_site.toml")
    with pytest.raises(ConfigError) as info:
        load_deployment(path)
    message = str(info.value)
    assert str(path) in message
    assert f": {key_path}" in message or f"{key_path}:" in message, message
    assert fragment in message, message


def test_not_toml_names_file_and_line(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text('[deployment]\nname = "x"\nstations = [ { id = "A" \n', encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_deployment(path)
    message = str(info.value)
    assert str(path) in message and "not valid TOML" in message and "line 3" in message


def test_not_utf8_names_file_and_line(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'[deployment]\nname = "Br\xfcnn"\n')  # Latin-1, not UTF-8
    with pytest.raises(ConfigError, match=rf"{path.name}: line 2: not UTF-8"):
        load_deployment(path)


def test_missing_file_and_unwritable_target(tmp_path):
    with pytest.raises(ConfigError, match="nowhere.toml: no such deployment file"):
        load_deployment(tmp_path / "nowhere.toml")
    dep = load_deployment(EQUILATERAL)
    with pytest.raises(ConfigError, match="cannot write"):
        save_deployment(dep, tmp_path / "no_such_dir" / "x.toml")
