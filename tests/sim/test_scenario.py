"""Scenario files: the shipped ones load and do what they say, bad input is a ConfigError
naming file and key, the true geometry differs from the configured one by exactly the
injected errors, one seed gives one world; and the simulation clock."""
import math
import re
import threading
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from ols_app.engine.kinematics import aim, camera_pose, direction_to_local_azel
from ols_app.errors import ConfigError
from ols_app.sim.clock import SimClock, iso_from_utc, utc_from_iso
from ols_app.sim.scenario import Scenario, load_scenario
from ols_app.sim.trajectory import Hover, Orbit, StraightPass, WaypointPath

ROOT = Path(__file__).resolve().parents[2] / "resources"
SCENARIOS = ROOT / "scenarios"
EQUILATERAL = ROOT / "deployments" / "equilateral.toml"
SHIPPED = sorted(SCENARIOS.glob("*.toml"))


def minimal(**extra) -> dict:
    data = {
        "scenario": {"name": "t", "deployment": str(EQUILATERAL), "start_utc": "2026-06-15T10:00:00Z",
                     "seed": 1, "duration_s": 100},
        "targets": [{"id": "d", "kind": "drone",
                     "trajectory": {"type": "hover", "position": [1000.0, 500.0, 150.0]}}],
    }
    data.update(extra)
    return data


def write(tmp_path: Path, data: dict, name: str = "scen.toml") -> Path:
    path = tmp_path / name
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    return path


def load_error(tmp_path: Path, data: dict) -> str:
    path = write(tmp_path, data)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    message = str(info.value)
    assert message.startswith(str(path)), message
    return message


# ------------------------------------------------------------------ shipped files
def test_the_promised_scenarios_are_shipped():
    names = {p.stem for p in SHIPPED}
    assert {"default", "spilberk_occlusion", "crossing"} <= names


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_scenarios_load(path):
    sc = load_scenario(path)
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    assert isinstance(sc, Scenario) and sc.path == path
    assert sc.start_utc == utc_from_iso(data["scenario"]["start_utc"])
    assert sc.clock(paused=True).now() == sc.start_utc
    assert [t.id for t in sc.targets] == [t["id"] for t in data["targets"]]
    assert sc.deployment.path.resolve() == (path.parent / data["scenario"]["deployment"]).resolve()
    for target in sc.targets:
        pos, vel = target.state(np.linspace(target.start, target.end, 50))
        assert np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))


def test_default_drone_flies_where_the_brief_says():
    sc = load_scenario(SCENARIOS / "default.toml")
    drones = [t for t in sc.targets if t.kind == "drone"]
    assert len(drones) == 1
    drone = drones[0]
    assert isinstance(drone.trajectory, WaypointPath) and drone.trajectory.closed
    t = np.linspace(drone.start, drone.end, 1201)
    pos = drone.state(t)[0]
    ground = min(st.geometry.position[2] for st in sc.deployment.stations) - 1.5  # units on 1.5 m tripods
    assert 100.0 <= (pos[:, 2] - ground).min() and (pos[:, 2] - ground).max() <= 400.0
    for st in sc.deployment.stations:
        dist = np.linalg.norm(pos - st.geometry.position, axis=1)
        assert 250.0 <= dist.min() and dist.max() <= 2000.0, st.id  # the file says 0.3-1.9 km
        for p in pos[::60]:  # every unit can point at it within its pan-tilt limits
            assert aim(st.geometry, st.camera, point=p).reachable, (st.id, p)


def test_field_errors_scenario_has_the_wizards_magnitudes():
    path = SCENARIOS / "field_errors.toml"
    if not path.exists():
        pytest.skip("no field_errors scenario")
    sc = load_scenario(path)
    for st in sc.deployment.stations:
        e = sc.station_truth(st.id)
        assert abs(e.heading_error) == pytest.approx(10e-3)
        assert abs(e.level_pitch_error) == pytest.approx(5e-3)
        assert abs(e.roll_offset_error) == pytest.approx(math.radians(1.0))
        assert abs(e.azimuth_offset_error) == pytest.approx(5e-3)
        assert abs(e.elevation_offset_error) == pytest.approx(5e-3)


def test_deployment_path_is_relative_to_the_scenario_file(tmp_path):
    (tmp_path / "sites").mkdir()
    (tmp_path / "runs").mkdir()
    (tmp_path / "sites" / "field.toml").write_bytes(EQUILATERAL.read_bytes())
    data = minimal()
    data["scenario"]["deployment"] = "../sites/field.toml"
    sc = load_scenario(write(tmp_path / "runs", data))
    assert sc.deployment.path.resolve() == (tmp_path / "sites" / "field.toml").resolve()
    assert [st.id for st in sc.deployment.stations] == ["O", "T1", "T2", "T3"]


def test_defaults_and_units(tmp_path):
    data = minimal(
        camera={"read_noise_dn": 3.0, "scale": 0.5},
        environment={"sky": {"zenith": 100, "horizon": [200, 210, 220]},
                     "sun": {"auto": False, "azimuth_deg": 90.0, "elevation_deg": 30.0},
                     "horizon_profile": [[0, 1.0], [180, 3.0]],
                     "horizon_profiles": {"T1": [[90, 10.0]]}},
    )
    sc = load_scenario(write(tmp_path, data))
    assert sc.camera.read_noise_dn == 3.0 and sc.camera.scale == 0.5 and sc.camera.shot_noise is True
    assert sc.camera.frame_rate_hz == sc.deployment.options.frame_rate  # the deployment's by default
    assert sc.environment.sky.zenith == (100.0, 100.0, 100.0)
    assert sc.environment.sky.horizon == (200.0, 210.0, 220.0)
    assert sc.sun_azel(sc.start_utc) == pytest.approx((math.pi / 2, math.pi / 6))
    glob = sc.environment.horizon_for("O")
    assert float(glob.elevation_at(math.pi / 2)) == pytest.approx(math.radians(2.0))  # halfway
    assert float(glob.elevation_at(3 * math.pi / 2)) == pytest.approx(math.radians(2.0))  # round the back
    assert float(sc.environment.horizon_for("T1").elevation_at(4.0)) == pytest.approx(math.radians(10.0))
    target = sc.targets[0]
    assert (target.start, target.end, target.size, target.lit) == (0.0, 100.0, 0.5, False)
    assert bool(target.active(99.9)) and not bool(target.active(100.0))


def test_trajectory_tables_build_their_kinds(tmp_path):
    targets = [
        {"id": "w", "kind": "drone", "trajectory": {"type": "waypoints", "points": [[0, 0, 100], [100, 0, 100],
                                                                                    [100, 100, 120]],
                                                    "speeds": [5.0, 10.0], "end": "hold"}},
        {"id": "o", "kind": "aircraft", "trajectory": {"type": "orbit", "centre": [0, 0], "up": 500,
                                                       "radius_m": 1000, "speed": 60, "direction": "ccw"}},
        {"id": "p", "kind": "bird", "start_s": 10, "end_s": 20,
         "trajectory": {"type": "pass", "start": [0, 0, 30], "heading_deg": 90, "speed": 8}},
        {"id": "m", "kind": "drone", "trajectory": {"type": "manoeuvre", "start": [0, 0, 100], "heading_deg": 0,
                                                    "speed": 20, "break_after_s": 5, "turn_rate_deg_s": 30,
                                                    "turn_deg": 90, "side": "left"}},
    ]
    sc = load_scenario(write(tmp_path, minimal(targets=targets)))
    w, o, p, m = sc.targets
    assert isinstance(w.trajectory, WaypointPath) and w.trajectory.duration == pytest.approx(100 / 5 + math.hypot(100, 20) / 10)
    assert isinstance(o.trajectory, Orbit) and not o.trajectory.clockwise and o.lit  # aircraft: lit by default
    assert isinstance(p.trajectory, StraightPass) and p.trajectory.heading == pytest.approx(math.pi / 2)
    # a target's trajectory runs from its own start
    np.testing.assert_allclose(p.state(10.0)[0], [0, 0, 30])
    np.testing.assert_allclose(p.state(15.0)[0], [40, 0, 30], atol=1e-9)
    assert m.trajectory.turn_rate == pytest.approx(math.radians(30))


# ------------------------------------------------------------------ bad input
def with_key(path: list, value, base=None) -> dict:
    data = base or minimal()
    node = data
    for k in path[:-1]:
        node = node.setdefault(k, {}) if isinstance(k, str) else node[k]
    node[path[-1]] = value
    return data


@pytest.mark.parametrize("path, value, words", [
    (["scenario", "duraton_s"], 5, r"scenario\.duraton_s: unknown key; did you mean 'duration_s'"),
    (["scenario", "start_utc"], "2026-06-15T10:00:00", r"scenario\.start_utc: .*no zone"),
    (["scenario", "start_utc"], "noon", r"scenario\.start_utc: expected an ISO 8601"),
    (["scenario", "seed"], -1, r"scenario\.seed: out of range"),
    (["scenario", "duration_s"], 0, r"scenario\.duration_s: out of range"),
    (["scenario", "deployment"], "nowhere.toml", r"scenario\.deployment: cannot use .*no such deployment file"),
    (["camera", "scale"], 2.0, r"camera\.scale: out of range"),
    (["camera", "shot_noise"], "yes", r"camera\.shot_noise: expected true or false"),
    (["environment", "clouds"], {"cover": 1.5}, r"environment\.clouds\.cover: out of range"),
    (["environment", "sky"], {"zenith": [1, 2]}, r"environment\.sky\.zenith: expected a grey level"),
    (["environment", "sun"], {"azimuth_deg": 10.0}, r"environment\.sun\.azimuth_deg: .*auto = false"),
    (["environment", "horizon_profile"], [[0, 1], [400, 2]], r"environment\.horizon_profile\[1\]: expected"),
    (["environment", "horizon_profile"], [[0, 1], [360, 2]], r"environment\.horizon_profile: azimuth 0"),
    (["environment", "horizon_profiles"], {"T9": [[0, 1]]}, r"horizon_profiles\.T9: no station 'T9'"),
    (["truth"], {"stations": [{"id": "T9"}]}, r"truth\.stations\[0\]\.id: no station 'T9'.*O, T1, T2, T3"),
    (["truth"], {"stations": [{"id": "T1", "heading_eror_mrad": 1.0}]},
     r"truth\.stations\[0\]\.heading_eror_mrad: unknown key; did you mean 'heading_error_mrad'"),
    (["truth"], {"stations": [{"id": "T1", "position_error_m": [1, 2]}]},
     r"truth\.stations\[0\]\.position_error_m: expected an array of 3 numbers"),
    (["truth"], {"stations": [{"id": "T1"}, {"id": "T1"}]}, r"truth\.stations\[1\]\.id: station 'T1' is listed twice"),
    (["targets", 0, "kind"], "plane", r"targets\[0\]\.kind: expected one of 'drone', 'aircraft', 'bird'"),
    (["targets", 0, "end_s"], 0.0, r"targets\[0\]\.end_s: expected end_s > start_s"),
    (["targets", 0, "trajectory"], {"type": "spiral"}, r"targets\[0\]\.trajectory\.type: expected one of"),
    (["targets", 0, "trajectory"], {"type": "hover"}, r"targets\[0\]\.trajectory\.position: missing required key"),
    (["targets", 0, "trajectory"], {"type": "orbit", "center": [0, 0], "up": 1, "radius_m": 1, "speed": 1},
     r"targets\[0\]\.trajectory\.centre: missing required key"),
    (["targets", 0, "trajectory"], {"type": "waypoints", "points": [[0, 0, 0], [1, 1]], "speed": 1},
     r"targets\[0\]\.trajectory\.points\[1\]: expected a point"),
    (["targets", 0, "trajectory"], {"type": "waypoints", "points": [[0, 0, 0], [0, 0, 0]], "speed": 1, "end": "hold"},
     r"targets\[0\]\.trajectory: invalid waypoints trajectory: .*zero length"),
    (["targets", 0, "trajectory"], {"type": "waypoints", "points": [[0, 0, 0], [9, 0, 0]], "speeds": [1, 2, 3],
                                    "end": "hold"},
     r"targets\[0\]\.trajectory\.speeds: expected an array of 1 numbers"),
    (["targets", 0, "trajectory"], {"type": "pass", "start": [0, 0, 0], "heading_deg": 0, "speed": 1000},
     r"targets\[0\]\.trajectory\.speed: out of range"),
    (["targets", 0, "trajectory"], {"type": "manoeuvre", "start": [0, 0, 0], "heading_deg": 0, "speed": 10,
                                    "break_after_s": 1},
     r"targets\[0\]\.trajectory: expected exactly one of turn_g"),
])
def test_bad_input_names_file_and_key(tmp_path, path, value, words):
    message = load_error(tmp_path, with_key(path, value))
    assert re.search(words, message), message


def test_bad_buildings_and_duplicates(tmp_path):
    building = {"name": "b", "lat": 49.15, "lon": 16.65, "east": 0.0, "width_m": 1, "depth_m": 1, "height_m": 1}
    msg = load_error(tmp_path, minimal(environment={"buildings": [building]}))
    assert "environment.buildings[0]: expected its position as either lat, lon" in msg
    building = {"name": "b", "east": 0.0, "north": 0.0, "width_m": 0, "depth_m": 1, "height_m": 1}
    msg = load_error(tmp_path, minimal(environment={"buildings": [building]}))
    assert "environment.buildings[0].width_m: out of range" in msg
    data = minimal()
    data["targets"].append(dict(data["targets"][0]))
    assert "targets[1].id: duplicate id 'd'" in load_error(tmp_path, data)


def test_not_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario\nname = 1", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"bad\.toml: not valid TOML"):
        load_scenario(bad)
    with pytest.raises(ConfigError, match=r"missing\.toml: no such scenario file"):
        load_scenario(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match=r"scenario: missing required key"):
        load_scenario(write(tmp_path, {"targets": []}))


# ------------------------------------------------------------------ true geometry
def test_true_geometry_differs_by_exactly_the_injected_errors():
    path = SCENARIOS / "default.toml"
    sc = load_scenario(path)
    raw = {s["id"]: s for s in tomllib.loads(path.read_text(encoding="utf-8"))["truth"]["stations"]}
    assert set(raw) == {st.id for st in sc.deployment.stations}
    for sid, e in raw.items():
        conf, true = sc.configured_geometry(sid), sc.true_geometry(sid)
        assert true.heading - conf.heading == pytest.approx(e.get("heading_error_mrad", 0) / 1000, abs=1e-15)
        assert true.level_pitch - conf.level_pitch == pytest.approx(e.get("level_pitch_mrad", 0) / 1000, abs=1e-15)
        assert true.level_roll - conf.level_roll == pytest.approx(e.get("level_roll_mrad", 0) / 1000, abs=1e-15)
        np.testing.assert_allclose(true.position - conf.position, e.get("position_error_m", [0, 0, 0]), atol=1e-12)
        assert true.azimuth_offset - conf.azimuth_offset == pytest.approx(e.get("azimuth_offset_mrad", 0) / 1000,
                                                                          abs=1e-15)
        assert true.roll_offset - conf.roll_offset == pytest.approx(e.get("roll_offset_deg", 0) * math.pi / 180,
                                                                    abs=1e-15)
        assert true.elevation_offset - conf.elevation_offset == pytest.approx(
            e.get("elevation_offset_mrad", 0) / 1000, abs=1e-15)
        # what is not an error stays as configured
        for name in ("link_ground_azi", "link_azi_ele", "link_ele_cam", "link_cam_focus"):
            np.testing.assert_array_equal(getattr(true, name), getattr(conf, name))
        assert true.pan_limits == conf.pan_limits and true.tilt_limits == conf.tilt_limits
        # a metre moves the station's own north by ~1.6e-7 rad: local_to_world follows it
        angle = np.arccos(np.clip((np.trace(true.local_to_world @ conf.local_to_world.T) - 1) / 2, -1, 1))
        assert angle < 1e-6
        scale = sc.station_truth(sid).ptu_step_scale
        assert scale == (e.get("ptu_step_scale", 1.0),) * 2


def test_a_heading_error_turns_the_optical_axis_by_that_much(tmp_path):
    data = minimal(truth={"stations": [{"id": "T2", "heading_error_mrad": 7.0, "elevation_offset_mrad": -3.0}]})
    sc = load_scenario(write(tmp_path, data))
    for pan, tilt in ((0.0, 0.0), (0.7, 0.2), (-1.2, -0.3)):
        axes = [camera_pose(g, pan, tilt)[:3, 0] for g in (sc.configured_geometry("T2"), sc.true_geometry("T2"))]
        (az0, el0), (az1, el1) = (direction_to_local_azel(sc.configured_geometry("T2"), a) for a in axes)
        assert float(az1 - az0) == pytest.approx(7e-3, abs=1e-12)
        assert float(el1 - el0) == pytest.approx(-3e-3, abs=1e-12)
    # a station the file does not list is as configured
    assert sc.true_geometry("T1") == sc.configured_geometry("T1")


def test_ptu_step_scale_maps_reported_to_true_angles(tmp_path):
    data = minimal(truth={"stations": [{"id": "O", "ptu_step_scale": 1.001, "ptu_step_scale_tilt": 0.999}]})
    truth = load_scenario(write(tmp_path, data)).station_truth("O")
    pan, tilt = truth.true_joint_angles(np.array([1.0, -2.0]), 0.5)
    np.testing.assert_allclose(pan, [1.001, -2.002])
    assert float(tilt) == pytest.approx(0.4995)
    back = truth.reported_joint_angles(pan, tilt)
    np.testing.assert_allclose(back[0], [1.0, -2.0])
    with pytest.raises(ConfigError, match="no station with id 'X'"):
        load_scenario(write(tmp_path, minimal())).station_truth("X")


# ------------------------------------------------------------------ seeds
def test_same_seed_same_world_other_seed_other_world(tmp_path):
    targets = [{"id": "h1", "kind": "drone", "trajectory": {"type": "hover", "position": [0, 900, 100]}},
               {"id": "h2", "kind": "drone", "trajectory": {"type": "hover", "position": [0, 900, 100]}}]
    a = load_scenario(write(tmp_path, minimal(targets=targets), "a.toml"))
    b = load_scenario(write(tmp_path, minimal(targets=targets), "b.toml"))
    other = minimal(targets=targets)
    other["scenario"]["seed"] = 2
    c = load_scenario(write(tmp_path, other, "c.toml"))
    t = np.linspace(0.0, 100.0, 21)
    for tid in ("h1", "h2"):
        assert isinstance(a.target(tid).trajectory, Hover)
        np.testing.assert_array_equal(a.target(tid).state(t)[0], b.target(tid).state(t)[0])
        assert np.abs(a.target(tid).state(t)[0] - c.target(tid).state(t)[0]).max() > 0.01
    # two targets of one scenario do not wander alike
    assert np.abs(a.target("h1").state(t)[0] - a.target("h2").state(t)[0]).max() > 0.01
    np.testing.assert_array_equal(a.rng("noise", "T1").normal(size=5), b.rng("noise", "T1").normal(size=5))
    assert not np.array_equal(a.rng("noise", "T1").normal(size=5), a.rng("noise", "T2").normal(size=5))
    assert not np.array_equal(a.rng("noise", "T1").normal(size=5), c.rng("noise", "T1").normal(size=5))


# ------------------------------------------------------------------ clock
def test_utc_text_round_trip():
    t = utc_from_iso("2026-06-15T10:00:00Z")
    assert t == 1781517600.0  # 20619 days after 1970-01-01, plus 10 h
    assert utc_from_iso("2026-06-15T12:00:00+02:00") == t
    assert iso_from_utc(t + 0.25) == "2026-06-15T10:00:00.250Z"
    with pytest.raises(ValueError, match="no zone"):
        utc_from_iso("2026-06-15T10:00:00")


def test_paused_clock_moves_only_by_steps():
    clock = SimClock(1000.0, paused=True)
    assert clock() == clock.now() == 1000.0
    assert clock.step(0.5) == 1000.5
    clock.step(0.25)
    assert clock.now() == 1000.75 and clock.elapsed() == 0.75
    clock.set_time(10.0)
    assert clock.now() == 10.0
    with pytest.raises(ValueError, match="dt"):
        clock.step(-1.0)
    with pytest.raises(ValueError, match="rate"):
        SimClock(0.0, rate=0.0)


def test_running_clock_follows_the_wall_at_its_rate():
    wall = [100.0]
    clock = SimClock(5000.0, rate=4.0, wall=lambda: wall[0])
    wall[0] += 2.0
    assert clock.now() == pytest.approx(5008.0)
    clock.rate = 1.0  # re-anchored: no jump
    assert clock.now() == pytest.approx(5008.0)
    wall[0] += 3.0
    assert clock.now() == pytest.approx(5011.0)
    clock.pause()
    wall[0] += 10.0
    assert clock.now() == pytest.approx(5011.0)
    clock.step(1.0)
    clock.resume()
    wall[0] += 1.0
    assert clock.now() == pytest.approx(5013.0)


def test_clock_is_thread_safe_and_wakes_waiters():
    clock = SimClock(0.0, paused=True)
    woke = []
    waiter = threading.Thread(target=lambda: woke.append(clock.wait_until(50.0, timeout=10.0)))
    waiter.start()

    def stepper():
        for _ in range(1000):
            clock.step(0.01)

    threads = [threading.Thread(target=stepper) for _ in range(8)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    waiter.join(timeout=10.0)
    assert clock.now() == pytest.approx(80.0)
    assert woke == [True]
    assert SimClock(0.0, paused=True).wait_until(1.0, timeout=0.05) is False
    fast = SimClock(0.0, rate=1000.0)
    assert fast.wait_until(5.0, timeout=2.0) and fast.now() >= 5.0
