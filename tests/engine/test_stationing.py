"""Stationing: level, heading from landmarks and from the sun, mutual sighting, LED centring.

Sightings are made at the TRUE geometry (a scenario's injected errors) with click noise;
the adjustment starts from the configured geometry and must recover the truth.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.special import erf

from ols_app.config.deployment import load_deployment
from ols_app.devices.inclinometer.interface import Tilt
from ols_app.engine.errors import GeometryError, OlsError
from ols_app.engine.kinematics import aim, local_azel_to_direction, world_to_pixel
from ols_app.engine.stationing import (
    SOLAR_FILTER_WARNING,
    Sighting,
    heading_from_landmarks,
    heading_from_sun,
    led_centroid,
    led_position,
    level_from_inclinometer,
    level_guidance,
    mutual_adjustment,
    sun_refraction,
)
from ols_app.engine.sun import sun_azel
from ols_app.engine.vision.errors import VisionError
from ols_app.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
DEP = load_deployment(ROOT / "resources" / "deployments" / "equilateral.toml")
SCENARIO = load_scenario(ROOT / "resources" / "scenarios" / "field_errors.toml")
LED_OFFSET = (0.0, 0.0, 0.35)  # the simulator's LED: 0.35 m above the pan axis


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def rectified_start(sid: str, *, level: bool = True, position: bool = False):
    """The configured geometry with the rectification (done before stationing) and,
    optionally, the inclinometer's level and the true position already in it."""
    true = SCENARIO.true_geometry(sid)
    g = SCENARIO.configured_geometry(sid).replace(
        azimuth_offset=true.azimuth_offset, roll_offset=true.roll_offset, elevation_offset=true.elevation_offset)
    if level:
        g = g.replace(level_pitch=true.level_pitch, level_roll=true.level_roll)
    if position:
        g = g.replace(position=true.position, local_to_world=true.local_to_world)
    return g


# Masts placed 1.2-2.8 km from a station, inside its pan range (the deployment's own
# landmarks near O lie partly in the 42-degree blind sector behind the cable stop).
PLACED = (("mast A", -95.0, 1200.0, 35.0), ("tower B", 15.0, 2800.0, 60.0), ("chimney C", 125.0, 1900.0, 25.0))


def placed_landmarks(sid: str) -> dict[str, np.ndarray]:
    """Landmark ENU positions around a station of the deployment, at bearings relative to
    its configured heading (deg), distances (m) and heights above it (m)."""
    g = DEP.station(sid).geometry
    out = {}
    for name, rel_deg, dist, height in PLACED:
        az = g.heading + math.radians(rel_deg)
        out[name] = g.position + np.array([dist * math.sin(az), dist * math.cos(az), height])
    return out


def sight(true, cam, name, point, rng, noise_px=0.5, spread_px=80.0, direction=None, t=None):
    """Aim the true unit so the target lands near the crosshair, then click it with noise."""
    want = (cam.cx + rng.uniform(-spread_px, spread_px), cam.cy + rng.uniform(-spread_px, spread_px) * 0.6)
    if direction is None:
        a = aim(true, cam, point=point, pixel=want)
        uv = world_to_pixel(true, cam, a.pan, a.tilt, point)
    else:
        a = aim(true, cam, direction=direction, pixel=want)
        uv = world_to_pixel(true, cam, a.pan, a.tilt, true.position + 1e9 * direction)
    assert a.reachable
    uv = uv + rng.normal(0.0, noise_px, 2)
    return Sighting(name, a.pan, a.tilt, float(uv[0]), float(uv[1]), t=t)


# ---------------------------------------------------------------------- level
def test_level_is_the_mean_of_the_readings_with_the_standard_error():
    rng = np.random.default_rng(0)
    truth = (0.0031, -0.0047)
    sd = 4e-4
    readings = [Tilt(truth[0] + rng.normal(0, sd), truth[1] + rng.normal(0, sd), float(i)) for i in range(400)]
    lv = level_from_inclinometer(readings, sensor_sigma=1e-4)
    sem = sd / math.sqrt(400)
    assert abs(lv.level_pitch - truth[0]) < 4 * sem and abs(lv.level_roll - truth[1]) < 4 * sem
    assert lv.spread_pitch == pytest.approx(sd, rel=0.15)
    assert lv.sigma_pitch == pytest.approx(math.hypot(sem, 1e-4), rel=0.1)
    geom = DEP.station("T1").geometry
    assert lv.apply(geom).level_pitch == lv.level_pitch and lv.apply(geom).level_roll == lv.level_roll
    # Plain pairs and arrays work too.
    arr = np.array([(r.x_rad, r.y_rad) for r in readings])
    assert level_from_inclinometer(arr).level_roll == pytest.approx(lv.level_roll)


@pytest.mark.parametrize("bad, words", [
    ([], "at least 3"),
    ([(0.0, 0.0), (0.0, float("nan")), (0.0, 0.0)], "samples[1].y_rad"),
    ([(0.0,), (0.0, 0.0), (0.0, 0.0)], "samples[0]"),
    (np.zeros((5, 3)), "shape (N, 2)"),
])
def test_level_rejects_bad_readings(bad, words):
    with pytest.raises(GeometryError, match=None) as exc:
        level_from_inclinometer(bad)
    assert words in str(exc.value)


@pytest.mark.parametrize("pitch, roll", [(-0.004, 0.0), (0.003, 0.002), (0.0, -0.006), (-0.002, 0.005)])
def test_level_guidance_levels_the_plate(pitch, roll):
    spacing = 1.2
    g = level_guidance(pitch, roll, spacing, leg_angle=math.radians(20))
    assert not g.is_level
    # Independent check: raise the feet as told, fit the plane through them, it is level.
    r = spacing / math.sqrt(3)
    feet = {"front": (r, 0.0), "rear left": (-r / 2, spacing / 2), "rear right": (-r / 2, -spacing / 2)}
    # The tilted plate: its X axis rises by sin(pitch), its Y axis by cos(pitch) sin(roll).
    x_axis = np.array([math.cos(pitch), 0.0, math.sin(pitch)])
    y_axis = np.array([-math.sin(pitch) * math.sin(roll), math.cos(roll), math.cos(pitch) * math.sin(roll)])
    normal = np.cross(x_axis, y_axis)
    pts = []
    for c in g.corrections:
        x, y = feet[c.leg]
        z = -(normal[0] * x + normal[1] * y) / normal[2]  # the plate's plane over the foot
        pts.append((x, y, z + c.rise))
        assert c.rise >= 0 and c.extension == pytest.approx(c.rise / math.cos(math.radians(20)))
    a = np.c_[np.array(pts)[:, :2], np.ones(3)]
    slope = np.linalg.solve(a, np.array(pts)[:, 2])
    assert abs(slope[0]) < 1e-9 and abs(slope[1]) < 1e-9
    assert min(c.rise for c in g.corrections) == 0.0  # only raising, one leg stays
    assert "mm" in g.text and "Lengthen" in g.text
    if pitch < 0 and roll == 0:  # nose down: the front leg goes up
        assert max(g.corrections, key=lambda c: c.rise).leg == "front"
        assert g.text.startswith("Lengthen the front leg by")


def test_level_guidance_within_tolerance_says_so():
    g = level_guidance(1e-5, -2e-5, 1.0, tolerance=2e-4)
    assert g.is_level and "no adjustment" in g.text
    with pytest.raises(GeometryError, match="leg_spacing"):
        level_guidance(0.0, 0.0, 0.0)


# ---------------------------------------------------------------------- landmarks
def test_heading_from_three_landmarks_within_0_3_mrad():
    """Three landmarks 1.2-2.8 km from O, each clicked twice with 0.5 px noise; the unit
    stands with the field errors (10 mrad heading, 1.5 m GNSS position error). Position is
    adjusted with a GNSS prior, the level comes from the inclinometer."""
    sid = "O"
    true = SCENARIO.true_geometry(sid)
    cam = DEP.station(sid).camera
    lms = placed_landmarks(sid)
    dists = [np.linalg.norm(p - true.position) for p in lms.values()]
    assert len(lms) == 3 and 1000 < min(dists) and max(dists) < 3000
    rng = np.random.default_rng(7)
    sightings = [sight(true, cam, n, p, rng) for n, p in lms.items() for _ in range(2)]
    start = rectified_start(sid)
    assert abs(wrap(start.heading - true.heading)) > 9e-3  # the error to find
    res = heading_from_landmarks(start, cam, lms, sightings, fit=("heading", "east", "north", "up"),
                                 priors={"east": 1.5, "north": 1.5, "up": 2.0})
    err = wrap(res.heading - true.heading)
    assert abs(err) < 0.3e-3
    assert res.heading_sigma < 0.15e-3  # 0.3 mrad is at least 2 sigma
    assert abs(err) < 3 * res.heading_sigma
    assert not res.outliers and res.dof == 2 * 6 + 3 - 4
    assert res.geometry.heading == pytest.approx(res.heading)
    assert np.linalg.norm(res.geometry.position - true.position) < 1.0
    assert "heading" in res.summary()


def test_landmark_sigmas_are_honest_nees():
    """Heading and level from three landmarks: the covariance matches the scatter (NEES)."""
    sid = "T2"
    true = SCENARIO.true_geometry(sid)
    cam = DEP.station(sid).camera
    lms = placed_landmarks(sid)
    start = rectified_start(sid, level=False, position=True)
    rng = np.random.default_rng(11)
    nees = []
    for _ in range(25):
        sightings = [sight(true, cam, n, p, rng, spread_px=200) for n, p in lms.items()]
        res = heading_from_landmarks(start, cam, lms, sightings, fit=("heading", "level_pitch", "level_roll"))
        e = np.array([wrap(res.heading - true.heading), res.value("level_pitch") - true.level_pitch,
                      res.value("level_roll") - true.level_roll])
        nees.append(float(e @ np.linalg.solve(res.covariance, e)))
    mean = float(np.mean(nees)) / 3  # per degree of freedom
    assert 0.6 < mean < 1.5, mean


def test_tilt_and_position_from_three_landmarks():
    sid = "O"
    true = SCENARIO.true_geometry(sid)
    cam = DEP.station(sid).camera
    lms = placed_landmarks(sid)
    rng = np.random.default_rng(3)
    sightings = [sight(true, cam, n, p, rng, spread_px=250) for n, p in lms.items() for _ in range(3)]
    start = rectified_start(sid, level=False)  # level 5 mrad off, position 1.5 m off
    res = heading_from_landmarks(start, cam, lms, sightings, fit=("heading", "level_pitch", "level_roll",
                                                                  "east", "north", "up"))
    for name, truth in (("level_pitch", true.level_pitch), ("level_roll", true.level_roll),
                        ("east", true.position[0]), ("north", true.position[1]), ("up", true.position[2])):
        assert abs(res.value(name) - truth) < 4 * res.sigma(name), name
    assert abs(wrap(res.heading - true.heading)) < 4 * res.heading_sigma
    assert abs(res.value("level_pitch") - true.level_pitch) < 1e-3  # from 5 mrad off
    assert np.linalg.norm(res.geometry.position - true.position) < 1.5


def test_far_off_sighting_is_flagged_with_its_residual():
    sid = "O"
    true = SCENARIO.true_geometry(sid)
    cam = DEP.station(sid).camera
    lms = placed_landmarks(sid)
    rng = np.random.default_rng(5)
    sightings = [sight(true, cam, n, p, rng) for n, p in lms.items() for _ in range(2)]
    bad = sightings[2]
    shifted = Sighting(bad.target, bad.pan, bad.tilt, bad.u + 20.0, bad.v - 6.0)
    sightings[2] = shifted
    # The miss, independently: the angle between the rays of the clicked and the right pixel.
    r0, r1 = cam.pixel_to_ray(np.array([[bad.u, bad.v], [shifted.u, shifted.v]]))
    miss = math.acos(float(r0 @ r1))
    start = rectified_start(sid, position=True)
    res = heading_from_landmarks(start, cam, lms, sightings)
    assert [r.index for r in res.outliers] == [2]
    out = res.outliers[0]
    assert out.target == bad.target and not out.used
    assert out.magnitude == pytest.approx(miss, abs=0.5e-3)
    # Clicked right of and above the landmark: the landmark lies left of and below that ray.
    assert out.horizontal < 0 and out.vertical < 0
    assert abs(out.horizontal / out.vertical) == pytest.approx(20.0 / 6.0, rel=0.1)
    assert out.test > 10
    assert any("outlier" in w and bad.target in w for w in res.warnings)
    assert abs(wrap(res.heading - true.heading)) < 3 * res.heading_sigma
    assert all(abs(r.test) < 4 for r in res.residuals if r.used)
    # Kept on request: still flagged, but it pulls the heading.
    kept = heading_from_landmarks(start, cam, lms, sightings, reject_outliers=False)
    assert [r.index for r in kept.outliers] == [2] and kept.outliers[0].used
    assert abs(wrap(kept.heading - true.heading)) > abs(wrap(res.heading - true.heading))


def test_landmark_without_sighting_is_a_clear_error():
    sid = "O"
    true = SCENARIO.true_geometry(sid)
    cam = DEP.station(sid).camera
    lms = placed_landmarks(sid)
    rng = np.random.default_rng(1)
    names = list(lms)
    sightings = [sight(true, cam, n, lms[n], rng) for n in names[:2]]
    with pytest.raises(GeometryError) as exc:
        heading_from_landmarks(true, cam, lms, sightings)
    assert repr(names[2]) in str(exc.value) and "no sighting" in str(exc.value)
    # Not clicked yet.
    unclicked = sightings + [Sighting(names[2], 0.1, -0.7, None, None)]
    with pytest.raises(GeometryError, match="no pixel"):
        heading_from_landmarks(true, cam, lms, unclicked)
    # A sighting of a landmark not on the list.
    with pytest.raises(GeometryError, match="unknown landmark"):
        heading_from_landmarks(true, cam, {n: lms[n] for n in names[:1]}, sightings)
    # Position needs three landmarks.
    two = {n: lms[n] for n in names[:2]}
    with pytest.raises(GeometryError, match="at least 3 different landmarks"):
        heading_from_landmarks(true, cam, two, sightings, fit=("heading", "east", "north"))
    with pytest.raises(GeometryError, match="unknown parameter 'yaw'"):
        heading_from_landmarks(true, cam, two, sightings, fit=("yaw",))
    with pytest.raises(GeometryError, match="outside the 1280x960 image"):
        heading_from_landmarks(true, cam, two, [Sighting(names[0], 0.0, 0.0, 5000.0, 10.0)])
    with pytest.raises(OlsError):
        heading_from_landmarks(true, cam, {}, [])


# ---------------------------------------------------------------------- sun
def test_refraction_matches_the_almanac_values():
    arcmin = math.radians(1 / 60)
    assert 28 * arcmin < float(sun_refraction(0.0)) < 30 * arcmin  # ~29' at true altitude 0
    assert 0.9 * arcmin < float(sun_refraction(math.radians(45))) < 1.1 * arcmin
    assert float(sun_refraction(math.radians(89.9))) < 0.01 * arcmin


def test_heading_from_the_sun():
    assert "solar filter" in SOLAR_FILTER_WARNING.lower()
    sid = "T2"
    st = DEP.station(sid)
    true = SCENARIO.true_geometry(sid)
    cam = st.camera
    rng = np.random.default_rng(2)
    def sun_sightings(noise_px):
        out = []
        for k in range(5):
            t = SCENARIO.start_utc + 45.0 * k
            az, el = sun_azel(t, st.lat, st.lon, st.alt)
            el = el + float(sun_refraction(el))  # where the sun is seen
            out.append(sight(true, cam, "sun", None, rng, noise_px=noise_px,
                             direction=local_azel_to_direction(true, az, el), t=t))
        return out

    sightings = sun_sightings(1.0)
    start = rectified_start(sid, position=True)
    res = heading_from_sun(start, cam, sightings, st.lat, st.lon, st.alt)
    err = wrap(res.heading - true.heading)
    assert abs(err) < 3 * res.heading_sigma
    assert res.heading_sigma < 0.6e-3
    assert abs(wrap(start.heading - true.heading)) > 9e-3
    # Without refraction the geometric sun lies 0.5' (0.16 mrad at 62°) below where it is seen.
    exact = sun_sightings(0.0)
    _, el = sun_azel(exact[0].t, st.lat, st.lon, st.alt)
    raw = heading_from_sun(start, cam, exact, st.lat, st.lon, st.alt, refraction=False)
    assert np.mean([r.vertical for r in raw.residuals]) == pytest.approx(-float(sun_refraction(el)), rel=0.05)
    fine = heading_from_sun(start, cam, exact, st.lat, st.lon, st.alt)
    assert max(r.magnitude for r in fine.residuals) < 1e-6
    with pytest.raises(GeometryError, match="no time t"):
        heading_from_sun(start, cam, [Sighting("sun", 0.0, 0.0, 600.0, 400.0)], st.lat, st.lon)
    with pytest.raises(GeometryError, match="below the horizon"):
        night = SCENARIO.start_utc + 12 * 3600.0
        heading_from_sun(start, cam, [Sighting("sun", 0.0, 0.0, 600.0, 400.0, t=night)], st.lat, st.lon)
    with pytest.raises(GeometryError, match="unknown parameter 'east'"):
        heading_from_sun(start, cam, sightings, st.lat, st.lon, fit=("heading", "east"))


# ---------------------------------------------------------------------- mutual sighting
def mutual_sightings(rng, noise_px=0.5):
    truths = {st.id: SCENARIO.true_geometry(st.id) for st in DEP.stations}
    cams = {st.id: st.camera for st in DEP.stations}
    out = []
    for a in truths:
        for b in truths:
            if a != b:
                led = led_position(truths[b], LED_OFFSET)
                s = sight(truths[a], cams[a], b, led, rng, noise_px=noise_px, spread_px=30)
                out.append(Sighting(b, s.pan, s.tilt, s.u, s.v, observer=a))
    return truths, cams, out


def test_mutual_sighting_recovers_every_stations_heading_and_level():
    rng = np.random.default_rng(4)
    truths, cams, sightings = mutual_sightings(rng)
    starts = {sid: rectified_start(sid, level=False, position=True) for sid in truths}
    res = mutual_adjustment(starts, cams, sightings, led_offsets=LED_OFFSET)
    assert set(res.geometries) == set(truths)
    for sid, true in truths.items():
        assert abs(wrap(starts[sid].heading - true.heading)) > 9e-3
        err = wrap(res.value("heading", sid) - true.heading)
        assert abs(err) < 3.5 * res.sigma("heading", sid), sid
        assert abs(err) < 0.5e-3
        for name in ("level_pitch", "level_roll"):
            assert abs(res.value(name, sid) - getattr(true, name)) < 3.5 * res.sigma(name, sid), (sid, name)
    assert len(res.residuals) == 12 and not res.outliers
    assert {(r.observer, r.target) for r in res.residuals} == {(a, b) for a in truths for b in truths if a != b}


def test_mutual_sighting_errors_name_the_problem():
    rng = np.random.default_rng(4)
    truths, cams, sightings = mutual_sightings(rng)
    starts = {sid: rectified_start(sid, position=True) for sid in truths}
    only_one = [s for s in sightings if not (s.observer == "T1" and s.target != "O")]
    with pytest.raises(GeometryError, match="station 'T1' sights only O"):
        mutual_adjustment(starts, cams, only_one)
    res = mutual_adjustment(starts, cams, only_one, fit_level=False, led_offsets=LED_OFFSET)
    assert abs(wrap(res.value("heading", "T1") - truths["T1"].heading)) < 1e-3
    bad = sightings[:1] + [Sighting("X9", 0.0, 0.0, 600.0, 400.0, observer="O")]
    with pytest.raises(GeometryError, match="target 'X9' is not a station"):
        mutual_adjustment(starts, cams, bad)
    with pytest.raises(GeometryError, match="cannot sight its own LED"):
        mutual_adjustment(starts, cams, [Sighting("O", 0.0, 0.0, 600.0, 400.0, observer="O")])
    with pytest.raises(GeometryError, match="no mutual sightings"):
        mutual_adjustment(starts, cams, [])


def test_mutual_sighting_on_the_simulator_with_led_centring():
    """Every station renders the others' LEDs through the simulator at its true pose; the
    LED is centred automatically from the crosshair, then all headings are adjusted."""
    from ols_app.sim import render as rd
    from ols_app.sim.world import LED_HEIGHT_M, SimWorld, render_environment

    world = SimWorld(SCENARIO)
    t = SCENARIO.start_utc + 5.0
    sightings, misses = [], []
    for st in DEP.stations:
        cam = st.camera
        renderer = rd.Renderer(cam, render_environment(SCENARIO, st.id, SCENARIO.start_utc),
                               rd.Noise(read_noise_dn=SCENARIO.camera.read_noise_dn, seed=3), psf_sigma_px=0.8)
        true = world.truth.geometry(st.id)
        for other in DEP.stations:
            if other.id == st.id:
                continue
            led = world.truth.eye(other.id) + np.array([0.0, 0.0, LED_HEIGHT_M])
            # The joystick leaves the LED a few pixels off the crosshair.
            a = aim(true, cam, point=led, pixel=(cam.cx + 6.3, cam.cy - 3.7))
            pose = world.truth.station_pose(st.id, a.pan, a.tilt)
            img = renderer.render(pose, t, world.objects(t, st.id))
            blob = led_centroid(img, (cam.cx, cam.cy), radius=20, min_snr=4.0)
            misses.append(np.hypot(*(np.array(blob.uv) - renderer.project(pose, led))))
            sightings.append(Sighting(other.id, a.pan, a.tilt, blob.u, blob.v, observer=st.id))
    assert max(misses) < 0.8 and np.median(misses) < 0.35
    starts = {st.id: rectified_start(st.id, position=True) for st in DEP.stations}
    res = mutual_adjustment(starts, {st.id: st.camera for st in DEP.stations}, sightings,
                            led_offsets=(0.0, 0.0, LED_HEIGHT_M))
    for st in DEP.stations:
        assert abs(wrap(res.value("heading", st.id) - world.truth.geometry(st.id).heading)) < 0.5e-3, st.id


# ---------------------------------------------------------------------- LED centring
def gaussian_spot(shape, u0, v0, sigma, peak):
    """A pixel-integrated Gaussian spot (its centroid is exactly (u0, v0))."""
    h, w = shape
    def axis(n, c):
        e = np.arange(n + 1) - 0.5
        cdf = 0.5 * (1 + erf((e - c) / (math.sqrt(2) * sigma)))
        return np.diff(cdf)
    return peak * 2 * math.pi * sigma**2 * np.outer(axis(h, v0), axis(w, u0))


def test_led_centroid_is_sub_pixel_on_a_rendered_blob():
    """A pixel-integrated spot (sigma 1.1 px, peak 120 DN, noise 2 DN) on a sloping sky with
    a skyline step just below it, found from 7 px away: the centroid is a few hundredths
    of a pixel off."""
    h, w = 240, 320
    vv, uu = np.mgrid[0:h, 0:w]
    errors = []
    for trial in range(30):
        rng = np.random.default_rng(trial)
        u0, v0 = 160 + rng.uniform(-1, 1), 120 + rng.uniform(-1, 1)
        sky = 90 + 0.05 * uu - 0.08 * vv + 25.0 * (vv > 142)
        img = sky + gaussian_spot((h, w), u0, v0, 1.1, 120.0) + rng.normal(0, 2.0, (h, w))
        blob = led_centroid(np.clip(np.round(img), 0, 255).astype(np.uint8), (u0 - 4.0, v0 + 6.0), radius=15)
        errors.append((blob.u - u0, blob.v - v0))
        assert blob.snr > 30 and 70.0 < blob.peak < 130.0  # the brightest pixel of a 120 DN spot
    errors = np.array(errors)
    assert np.abs(errors).max() < 0.12
    assert np.sqrt((errors**2).mean()) < 0.05


def test_led_centroid_errors():
    rng = np.random.default_rng(0)
    flat = np.clip(100 + rng.normal(0, 2, (200, 300)), 0, 255).astype(np.uint8)
    with pytest.raises(VisionError, match="no bright blob"):
        led_centroid(flat, (150, 100), radius=12)
    faint = flat + np.clip(gaussian_spot((200, 300), 150.2, 99.6, 1.0, 8.0), 0, 255).astype(np.uint8)
    with pytest.raises(VisionError, match="x the noise"):
        led_centroid(faint, (150, 100), radius=12)
    big = flat.astype(float) + gaussian_spot((200, 300), 150, 100, 9.0, 100.0)
    with pytest.raises(VisionError, match="larger radius"):
        led_centroid(np.clip(big, 0, 255).astype(np.uint8), (150, 100), radius=8)
    cut = flat.astype(float) + gaussian_spot((200, 300), 159.0, 100, 1.5, 100.0)  # at the circle's edge
    with pytest.raises(VisionError, match="search radius"):
        led_centroid(np.clip(cut, 0, 255).astype(np.uint8), (150, 100), radius=9)
    with pytest.raises(VisionError, match="outside"):
        led_centroid(flat, (400, 100), radius=8)
    with pytest.raises(VisionError, match="numpy array"):
        led_centroid([[1, 2]], (0, 0))
    # A dark blob (a landmark against the sky) with polarity="dark".
    dark = np.clip(flat.astype(float) - gaussian_spot((200, 300), 140.3, 90.7, 1.5, 60.0), 0, 255).astype(np.uint8)
    blob = led_centroid(dark, (142, 92), radius=10, polarity="dark")
    assert abs(blob.u - 140.3) < 0.15 and abs(blob.v - 90.7) < 0.15
