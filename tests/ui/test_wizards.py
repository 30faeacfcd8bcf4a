"""The deployment wizards driven on the simulator with the field errors of field_errors.toml
(heading 10 mrad, level 5 mrad, roll 1°, azimuth and elevation offsets 5 mrad, PTU step
scale 5e-4), through the real PTU and inclinometer drivers (ols_app.commands.wizard_sim_access).

Clicks are real mouse clicks on the live view at the screen position of the pixel where
the TRUE geometry shows the target (plus click noise), or the LED's blob centroid; the
recovered values are checked against the scenario's truth and the saved file, and the
1-sigmas the file holds after Save against what the wizard showed and the engine returned.

Screenshots of every step go to $OLS_WIZARD_SCREENSHOTS when it is set:

    OLS_WIZARD_SCREENSHOTS=docs/images .venv/bin/python -m pytest tests/ui/test_wizards.py
"""
from __future__ import annotations

import dataclasses
import math
import os
import re
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest
from link_station import LinkStation, with_free_addresses
from PySide6 import QtCore

from ols_app.config.deployment import (
    StationSigmas,
    deployment_from_dict,
    deployment_to_dict,
    load_deployment,
    save_deployment,
)
from ols_app.engine.calibration import MIN_VIEWS, ChessboardSpec, board_poses, render_board
from ols_app.engine.camera_model import CameraModel
from ols_app.engine.kinematics import camera_pose, pixel_to_world_ray
from ols_app.engine.stationing import SOLAR_FILTER_WARNING
from ols_app.engine.rectification import cross_point
from ols_app.errors import ConfigError, DeviceError
from ols_app.sim.clock import SimClock
from ols_app.sim.scenario import load_scenario
from ols_app.sim.world import SimWorld
from ols_app.ui.wizards.access import OverviewStationAccess
from ols_app.ui.wizards.base import with_camera, with_geometry
from ols_app.ui.wizards.calibration import CalibrationWizard
from ols_app.ui.wizards.rectification import RectificationWizard
from ols_app.commands.wizard_sim_access import (
    SimStationAccess,
    angle_wrap,
    cross_marks,
    facing_board,
    level_stripe,
    render_boards,
    ruler_marks,
    truth_pixel,
)
from ols_app.ui.wizards.stationing import FINE_ZOOM, StationingWizard

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = load_scenario(ROOT / "resources" / "scenarios" / "field_errors.toml")
SHOTS = os.environ.get("OLS_WIZARD_SCREENSHOTS")
LEFT = QtCore.Qt.MouseButton.LeftButton
CLICK_NOISE_PX = 0.15

# Masts 1.3-2.7 km from O, at bearings relative to its configured heading (deg), distances
# (m) and heights above it (m). The file's own landmarks near O lie partly in the D46's
# blind sector behind the cable stop, and one is 27 km away with rounded coordinates.
PLACED = (("mast A", -110.0, 1300.0, 35.0), ("tower B", 5.0, 2700.0, 60.0), ("chimney C", 115.0, 1800.0, 25.0))


def placed_landmarks(dep, sid: str = "O") -> dict[str, np.ndarray]:
    g = dep.station(sid).geometry
    out = {}
    for name, rel_deg, dist, height in PLACED:
        az = g.heading + math.radians(rel_deg)
        out[name] = g.position + np.array([dist * math.sin(az), dist * math.cos(az), height])
    return out


def _with_landmarks(dep):
    data = deployment_to_dict(dep)
    for name, enu in placed_landmarks(dep).items():
        lat, lon, alt = (float(x) for x in dep.frame.to_geodetic(enu))
        data.setdefault("landmarks", []).append({"name": name, "lat": lat, "lon": lon, "alt": alt})
    return deployment_from_dict(data, source="field_errors + placed landmarks")


DEP = _with_landmarks(SCENARIO.deployment)
# The world renders the placed masts; the truth (configured + injected errors) is unchanged.
WORLD_SCENARIO = dataclasses.replace(SCENARIO, deployment=DEP)
LANDMARKS = placed_landmarks(DEP)


def prepared(path: Path, *, rectified: bool = False, surveyed: bool = False) -> Path:
    """The deployment file as the technician has it: optionally with the true
    rectification (the rectification wizard ran first) and the true positions (surveyed)."""
    dep = DEP
    for st in DEP.stations:
        true = SCENARIO.true_geometry(st.id)
        g = st.geometry
        kw = {}
        if rectified:
            g = g.replace(azimuth_offset=true.azimuth_offset, roll_offset=true.roll_offset,
                          elevation_offset=true.elevation_offset)
        if surveyed:
            lat, lon, alt = (float(x) for x in DEP.frame.to_geodetic(true.position))
            g = g.replace(position=true.position, local_to_world=true.local_to_world)
            kw = {"lat": lat, "lon": lon, "alt": alt}
        dep = dep.with_station(st.replace(geometry=g, **kw))
    save_deployment(dep, path)
    return path


@pytest.fixture(scope="module")
def world():
    clock = SimClock(SCENARIO.start_utc, paused=True)
    with SimWorld(WORLD_SCENARIO, clock=clock, scale=1.0) as w:
        yield w


@pytest.fixture(scope="module")
def accesses(world):
    """One access per station for the module (a twin's pty serves one reader)."""
    opened = {}

    def get(sid: str, scene=None) -> SimStationAccess:
        if sid not in opened:
            opened[sid] = SimStationAccess(world.station(sid), DEP.station(sid))
        opened[sid].scene = scene
        opened[sid].moves.clear()
        return opened[sid]

    yield get
    for acc in opened.values():
        acc.close()


def shot(widget, name: str) -> None:
    if SHOTS:
        Path(SHOTS).mkdir(parents=True, exist_ok=True)
        assert widget.grab().save(str(Path(SHOTS) / f"wizard_{name}.png"))


def open_wizard(qtbot, cls, access, path: Path, **kwargs):
    wiz = cls(access, load_deployment(path), path, live_hz=0, **kwargs)
    qtbot.addWidget(wiz)
    wiz.show()
    qtbot.waitExposed(wiz)
    assert wiz.refresh()
    return wiz


def settle(qtbot, wiz) -> None:
    qtbot.waitUntil(lambda: not wiz.busy, timeout=30000)


def click_pixel(qtbot, wiz, u: float, v: float) -> QtCore.QPoint:
    """A real mouse click on the live view where image pixel (u, v) is drawn."""
    p = wiz.view.widget_pos(u, v)
    pos = QtCore.QPoint(round(p.x()), round(p.y()))
    qtbot.mouseClick(wiz.view.graphics.viewport(), LEFT, pos=pos)
    return pos


def quantum(wiz) -> float:
    """Image px per screen px of the live view: how finely a click can place a pixel."""
    a, b = wiz.view.widget_pos(0.0, 0.0), wiz.view.widget_pos(100.0, 0.0)
    return 100.0 / (b.x() - a.x())


def sight(qtbot, wiz, acc, name: str, rng, offset=(0.0, 0.0)) -> None:
    """Click the landmark where the truth shows it (plus click noise and ``offset`` px)."""
    wiz.refresh()
    uv = truth_pixel(acc, LANDMARKS[name]) + rng.normal(0.0, CLICK_NOISE_PX, 2) + np.asarray(offset)
    before = len(wiz.landmark_step.sightings)
    click_pixel(qtbot, wiz, *uv)
    assert len(wiz.landmark_step.sightings) == before + 1
    s = wiz.landmark_step.sightings[-1]
    assert s.target == name and np.hypot(s.u - uv[0], s.v - uv[1]) <= 0.75 * quantum(wiz)


def aim_at(qtbot, wiz, name: str) -> None:
    step = wiz.landmark_step
    step.select(name)
    step.aim_button.click()
    settle(qtbot, wiz)
    assert wiz.view.zoom_factor == FINE_ZOOM


def only_placed(step) -> None:
    for lm in SCENARIO.deployment.landmarks:
        step.set_used(lm.name, False)


def displayed(text: str, pattern: str) -> float:
    """The number a result text shows where ``pattern``'s group is."""
    m = re.search(pattern, text)
    assert m, (pattern, text)
    return float(m.group(1))


def file_station(path: Path, sid: str) -> dict:
    """The station's table as the saved file holds it (the file's own units)."""
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    return next(st for st in data["stations"] if st["id"] == sid)


def check_level_sigmas(path: Path, sid: str, text: str, sigma_pitch: float, sigma_roll: float) -> None:
    """The file's level 1-sigmas (mrad) are the engine's and the ones the level text shows."""
    level = file_station(path, sid)["level"]
    assert level["pitch_sigma_mrad"] == pytest.approx(sigma_pitch * 1e3, rel=1e-9)
    assert level["roll_sigma_mrad"] == pytest.approx(sigma_roll * 1e3, rel=1e-9)
    assert level["pitch_sigma_mrad"] == pytest.approx(displayed(text, r"pitch \S+ mrad ± ([\d.]+) mrad"), abs=6e-4)
    assert level["roll_sigma_mrad"] == pytest.approx(displayed(text, r"roll \S+ mrad ± ([\d.]+) mrad"), abs=6e-4)


# ---------------------------------------------------------------------- stationing
def test_level_and_heading_from_three_landmarks(qtbot, world, accesses, tmp_path):
    sid = "O"
    path = prepared(tmp_path / "dep.toml", rectified=True)
    acc = accesses(sid)
    true = world.truth.geometry(sid)
    wiz = open_wizard(qtbot, StationingWizard, acc, path)
    assert quantum(wiz) < 2.0  # the whole frame on screen

    wiz.level_step.read_button.click()
    settle(qtbot, wiz)
    level = wiz.level_step.result
    assert level.valid
    assert abs(level.values["level_pitch"] - true.level_pitch) < 0.1e-3
    assert abs(level.values["level_roll"] - true.level_roll) < 0.1e-3
    assert "Lengthen" in wiz.level_step.guidance.text() and "mm" in wiz.level_step.guidance.text()
    shot(wiz, "stationing_level")

    wiz.go_to(wiz.landmark_step)
    step = wiz.landmark_step
    only_placed(step)
    rng = np.random.default_rng(8)
    for name in LANDMARKS:
        aim_at(qtbot, wiz, name)
        assert quantum(wiz) < 0.25  # magnified: a click places the pixel to an eighth or better
        for _ in range(2):
            sight(qtbot, wiz, acc, name, rng)
    assert abs(angle_wrap(wiz.geometry.heading - true.heading)) > 9e-3  # the error to find
    # The PTU's step scale (5e-4) moves a 115-degree pan by 1 mrad: the technician states it.
    step.joint_sigma.setValue(0.6)
    step.solve_button.click()
    res = step.adjustment
    err = angle_wrap(res.heading - true.heading)
    assert abs(err) < 0.3e-3, err
    assert abs(err) < 3 * res.heading_sigma
    pos_err = np.array([res.value(n) for n in ("east", "north", "up")]) - true.position
    cov = res.covariance[1:, 1:]  # east, north, up after the heading
    assert float(pos_err @ np.linalg.solve(cov, pos_err)) < 14.2  # chi-square, 3 dof, 99.7 %
    assert not res.outliers and step.result.valid
    assert "±" in wiz.result_box.toPlainText() and "heading" in wiz.result_box.toPlainText()
    assert all(step.table.item(step.index(n), 7).text() == "ok" for n in LANDMARKS)
    shot(wiz, "stationing_landmarks")

    assert wiz.save() == path
    entry = file_station(path, sid)
    assert entry["heading_sigma_mrad"] == pytest.approx(res.heading_sigma * 1e3, rel=1e-9)
    assert entry["heading_sigma_mrad"] == pytest.approx(displayed(step.result.text, r"° ± ([\d.]+) mrad"), abs=6e-4)
    check_level_sigmas(path, sid, level.text, level.values["sigma_pitch"], level.values["sigma_roll"])
    dep = load_deployment(path)
    sig = dep.station(sid).sigmas
    assert sig.heading == pytest.approx(res.heading_sigma, rel=1e-9)
    assert (sig.azimuth_offset, sig.roll_offset, sig.elevation_offset, sig.fx) == (None, None, None, None)
    # The back end's pointing sigma now is this station's, not the deployment-wide default.
    expected = math.sqrt(res.heading_sigma**2 + (level.values["sigma_pitch"]**2 + level.values["sigma_roll"]**2) / 2)
    assert dep.pointing_sigma(sid) == pytest.approx(expected, rel=1e-9)
    assert dep.pointing_sigma("T1") == pytest.approx(math.hypot(dep.options.heading_sigma, dep.options.level_sigma))
    saved = dep.station(sid).geometry
    assert abs(angle_wrap(saved.heading - true.heading)) < 0.3e-3
    assert abs(saved.level_pitch - true.level_pitch) < 0.1e-3 and abs(saved.level_roll - true.level_roll) < 0.1e-3
    configured = SCENARIO.configured_geometry(sid)
    assert np.linalg.norm(saved.position - true.position) < np.linalg.norm(configured.position - true.position) + 0.5
    print(f"\nheading from 3 landmarks: error {err * 1e3:+.3f} mrad (sigma {res.heading_sigma * 1e3:.3f}); "
          f"position error {np.linalg.norm(saved.position - true.position):.2f} m "
          f"(sigmas {', '.join(f'{res.sigma(n):.2f}' for n in ('east', 'north', 'up'))} m)")


def test_landmark_without_sighting_and_far_off_sighting_save_nothing(qtbot, world, accesses, tmp_path):
    sid = "O"
    path = prepared(tmp_path / "dep.toml", rectified=True)
    before = path.read_bytes()
    acc = accesses(sid)
    true = world.truth.geometry(sid)
    wiz = open_wizard(qtbot, StationingWizard, acc, path)
    wiz.level_step.read_button.click()
    settle(qtbot, wiz)
    wiz.go_to(wiz.landmark_step)
    step = wiz.landmark_step
    only_placed(step)
    rng = np.random.default_rng(3)
    names = list(LANDMARKS)
    for name in names[:2]:
        aim_at(qtbot, wiz, name)
        sight(qtbot, wiz, acc, name, rng)
    step.solve_button.click()
    assert step.result is not None and not step.result.valid
    assert repr(names[2]) in wiz.message.text() and "no sighting" in wiz.message.text()
    assert wiz.save() is None and "Not saved" in wiz.message.text() and repr(names[2]) in wiz.message.text()
    assert path.read_bytes() == before

    # The third landmark clicked 25 px right of and 8 px above it, then properly, and the
    # others once more: the far-off click is flagged with its miss and left out.
    aim_at(qtbot, wiz, names[2])
    sight(qtbot, wiz, acc, names[2], rng, offset=(25.0, -8.0))
    bad = step.sightings[-1]
    truth_uv = truth_pixel(acc, LANDMARKS[names[2]])
    sight(qtbot, wiz, acc, names[2], rng)
    for name in names[:2]:
        aim_at(qtbot, wiz, name)
        sight(qtbot, wiz, acc, name, rng)
    step.solve_button.click()
    res = step.adjustment
    assert [r.index for r in res.outliers] == [step.solved.index(bad)], res.summary()
    out = res.outliers[0]
    cam = wiz.camera
    r0, r1 = cam.pixel_to_ray(np.array([[bad.u, bad.v], truth_uv]))
    miss = math.acos(float(np.clip(r0 @ r1, -1, 1)))  # independently: the angle between the two rays
    assert out.magnitude == pytest.approx(miss, abs=0.5e-3) and out.test > 10
    assert out.horizontal < 0 and out.vertical < 0  # clicked right of and above it
    flag = step.table.item(step.index(names[2]), 7).text()
    assert "OUTLIER" in flag and f"{out.magnitude * 1e3:.2f} mrad" in flag
    assert "outlier" in wiz.message.text() and names[2] in wiz.message.text()
    shot(wiz, "stationing_outlier")
    assert wiz.save() is None and path.read_bytes() == before

    step.outlier_button.click()
    assert step.result.valid and not step.adjustment.outliers
    assert abs(angle_wrap(step.adjustment.heading - true.heading)) < 0.3e-3
    assert wiz.save() == path and path.read_bytes() != before
    assert load_deployment(path).station(sid).sigmas.heading == pytest.approx(step.adjustment.heading_sigma, rel=1e-9)


def test_heading_from_the_sun_needs_the_filter(qtbot, accesses, tmp_path):
    sid = "T1"
    path = prepared(tmp_path / "dep.toml", rectified=True)
    # Its own world: the renderer's sun stands where it is at the scenario's start, so the
    # clock starts a little before and the sighting falls close to that instant.
    clock = SimClock(SCENARIO.start_utc - 4.0, paused=True)
    with SimWorld(WORLD_SCENARIO, clock=clock, scale=1.0) as w:
        acc = SimStationAccess(w.station(sid), DEP.station(sid))
        try:
            true = w.truth.geometry(sid)
            wiz = open_wizard(qtbot, StationingWizard, acc, path)
            wiz.level_step.read_button.click()
            settle(qtbot, wiz)
            wiz.go_to(wiz.sun_step)
            step = wiz.sun_step
            step.aim_button.click()
            assert not wiz.busy and SOLAR_FILTER_WARNING in wiz.message.text() and not acc.moves
            step.filter_fitted.setChecked(True)
            step.aim_button.click()
            settle(qtbot, wiz)
            assert acc.moves
            wiz.refresh()
            az, el = SCENARIO.sun_azel(SCENARIO.start_utc)
            sun = w.truth.eye(sid) + 1e9 * np.array([math.cos(el) * math.sin(az), math.cos(el) * math.cos(az),
                                                     math.sin(el)])
            uv = truth_pixel(acc, sun)
            assert 0 < uv[0] < 1280 and 0 < uv[1] < 960
            click_pixel(qtbot, wiz, *uv)
            t_sighting = step.sightings[-1].t
            step.solve_button.click()
            err = angle_wrap(step.adjustment.heading - true.heading)
            shot(wiz, "stationing_sun")
            # The sun moves ~0.1 mrad/s in azimuth; the rendered one stands still.
            assert abs(t_sighting - SCENARIO.start_utc) < 3.0
            assert abs(err) < 0.5e-3, err
            assert step.result.valid and "from the sun" in wiz.result_box.toPlainText()
            assert wiz.save() == path
            entry = file_station(path, sid)
            assert entry["heading_sigma_mrad"] == pytest.approx(step.adjustment.heading_sigma * 1e3, rel=1e-9)
            assert entry["heading_sigma_mrad"] == pytest.approx(
                displayed(wiz.result_box.toPlainText(), r"° ± ([\d.]+) mrad from the sun"), abs=6e-4)
            assert abs(angle_wrap(math.radians(entry["heading_deg"]) - step.adjustment.heading)) < 1e-9
            print(f"\nheading from the sun: error {err * 1e3:+.3f} mrad, sighting "
                  f"{t_sighting - SCENARIO.start_utc:+.2f} s "
                  "from the rendered sun's instant")
        finally:
            acc.close()


def test_mutual_sighting_centres_the_leds_and_adjusts_every_heading(qtbot, world, accesses, tmp_path):
    path = prepared(tmp_path / "dep.toml", rectified=True, surveyed=True)
    ids = [st.id for st in DEP.stations]
    acc = {sid: accesses(sid) for sid in ids}
    wiz = open_wizard(qtbot, StationingWizard, acc["O"], path, others={s: acc[s] for s in ids if s != "O"})
    wiz.go_to(wiz.mutual_step)
    step = wiz.mutual_step
    step.level_button.click()
    settle(qtbot, wiz)
    assert set(step.levels) == set(ids)
    step.sight_button.click()
    settle(qtbot, wiz)
    assert len(step.sightings) == len(ids) * (len(ids) - 1), wiz.message.text()
    for (observer, target), s in step.sightings.items():
        a = acc[observer]
        # The blob centroid against where the TRUE chain puts the LED at the TRUE joint angles.
        pose = world.truth.station_pose(observer, *world.stations[observer].truth.true_joint_angles(s.pan, s.tilt))
        led = world.truth.eye(target) + np.array([0.0, 0.0, 0.35])
        uv = a.sim.renderer.project(pose, led)
        assert np.hypot(s.u - uv[0], s.v - uv[1]) < 0.8, (observer, target)
    # The PTU's step scale (5e-4) moves a 120-degree pan by 1 mrad: the technician states it.
    step.joint_sigma.setValue(0.6)
    step.solve_button.click()
    res = step.adjustment
    assert step.result.valid and not res.outliers, wiz.message.text()
    errors = {sid: angle_wrap(res.value("heading", sid) - world.truth.geometry(sid).heading) for sid in ids}
    assert all(abs(e) < 0.5e-3 for e in errors.values()), errors
    step.table.selectRow(0)
    shot(wiz, "stationing_mutual")
    assert wiz.save() == path
    saved = load_deployment(path)
    for sid in ids:
        assert abs(angle_wrap(saved.station(sid).geometry.heading - world.truth.geometry(sid).heading)) < 0.5e-3
        entry = file_station(path, sid)
        assert entry["heading_sigma_mrad"] == pytest.approx(res.sigma("heading", sid) * 1e3, rel=1e-9)
        assert entry["heading_sigma_mrad"] == pytest.approx(
            displayed(step.result.text, rf"(?m)^{sid}: heading \S+ ± ([\d.]+) mrad"), abs=6e-4)
        lv = step.levels[sid]
        assert entry["level"]["pitch_sigma_mrad"] == pytest.approx(lv.sigma_pitch * 1e3, rel=1e-9)
        assert entry["level"]["roll_sigma_mrad"] == pytest.approx(lv.sigma_roll * 1e3, rel=1e-9)
        assert saved.station(sid).geometry.level_pitch == pytest.approx(lv.level_pitch, abs=1e-12)
    print("\nmutual sighting heading errors (mrad): " + ", ".join(f"{s} {e * 1e3:+.3f}" for s, e in errors.items()))


# ---------------------------------------------------------------------- rectification
def test_rectification_roll_azimuth_offset_and_elevation(qtbot, tmp_path):
    sid = "T2"
    path = prepared(tmp_path / "dep.toml")  # offsets as the file says: roll 0, azimuth 0, mount 40°
    configured = load_deployment(path).station(sid).geometry
    clock = SimClock(SCENARIO.start_utc, paused=True)
    with SimWorld(WORLD_SCENARIO, clock=clock, scale=0.5) as w:  # targets are ray-traced: half resolution
        acc = SimStationAccess(w.station(sid), DEP.station(sid))
        try:
            true = w.truth.geometry(sid)
            cam = acc.camera
            acc.move_to(0.25, -configured.elevation_offset)  # the joystick points the camera level
            wiz = open_wizard(qtbot, RectificationWizard, acc, path)
            wiz.level_step.read_button.click()
            settle(qtbot, wiz)
            wiz.refresh()
            pose, pan_t, tilt_t = acc.sim.last_frame.pose, acc.sim.last_frame.pan, acc.sim.last_frame.tilt
            eye, d = pixel_to_world_ray(true, cam, pan_t, tilt_t, np.array([cam.cx, cam.cy]))
            up = true.local_to_world[:, 2]

            # (a) a level black line on a board 30 m out, square to the line of sight
            board = facing_board(eye, eye + 30.0 * d, up, 30.0, 20.0, level_stripe(0.0, 0.06))
            acc.scene = lambda im, tr, a: render_boards(im, tr.pose, a.camera, [board])
            wiz.go_to(wiz.roll_step)
            wiz.refresh()
            step = wiz.roll_step
            shown = wiz.view.image
            assert np.array_equal(shown, shown[:, ::-1])  # the blend is symmetric about cx (= (W-1)/2 here)
            # The line's image angle, independently: two points of the level line through the true chain.
            right = np.cross(d, up)
            right /= np.linalg.norm(right)
            ends = acc.sim.renderer.project(pose, np.stack([eye + 30 * d - right, eye + 30 * d + right]))
            truth_angle = -math.atan2(*(ends[1] - ends[0])[::-1])
            assert step.line.angle == pytest.approx(truth_angle, abs=math.radians(0.02))
            way = "counter-clockwise" if truth_angle > 0 else "clockwise"
            assert f"Turn the camera {way}" in step.instruction.text()
            shot(wiz, "rectification_roll")
            step.use_button.click()
            assert step.result.valid

            # (b) the cross on the bracket's alignment line, 25 m out
            cross = cross_point(true, cam, pan_t, tilt_t, 25.0, configured.elevation_offset)
            cboard = facing_board(eye, cross, up, 0.6, 0.6, cross_marks(0.0, 0.0, 0.25, 0.02))
            acc.scene = lambda im, tr, a: render_boards(im, tr.pose, a.camera, [cboard])
            wiz.go_to(wiz.azimuth_step)
            wiz.refresh()
            assert wiz.view.zoom_factor == FINE_ZOOM
            uv = truth_pixel(acc, cross) + np.random.default_rng(4).normal(0.0, 0.1, 2)
            click_pixel(qtbot, wiz, *uv)
            ob = wiz.azimuth_step.observation
            assert np.hypot(ob.u - uv[0], ob.v - uv[1]) <= 0.75 * quantum(wiz)
            assert "atan(offset × pixel size / focal length)" in wiz.azimuth_step.offset_label.text()
            shot(wiz, "rectification_azimuth")

            # (c) two rulers 4 m and 9 m out: the heights where the TRUE crosshair ray meets them
            acc.scene = None
            wiz.go_to(wiz.elevation_step)
            wiz.refresh()
            es = wiz.elevation_step
            marks = ruler_marks(true, eye, d, (4.0, 9.0), np.random.default_rng(5), 0.3e-3)
            es.record_button.click()
            es.front_d.setValue(marks[0][0])
            es.front_h.setValue(marks[0][1])
            es.rear_d.setValue(marks[1][0])
            es.rear_h.setValue(marks[1][1])
            es.compute_button.click()
            shot(wiz, "rectification_elevation")
            sol = wiz.solution
            roll_err = sol.roll_offset - true.roll_offset
            az_err = sol.azimuth_offset - true.azimuth_offset
            assert abs(roll_err) < math.radians(0.1), math.degrees(roll_err)
            assert abs(az_err) < 0.2e-3, az_err
            # The PTU's tilt step scale is not modelled: the elevation offset takes up the
            # tilt's error at the recorded angle (true tilt - reported tilt).
            _p, tilt_rep = es.angles[:2]
            expected_eps = true.elevation_offset + (tilt_t - tilt_rep)
            assert abs(sol.elevation_offset - expected_eps) < 0.15e-3
            assert abs(sol.elevation_offset - true.elevation_offset) < 0.5e-3
            assert all(s.result is not None and s.result.valid for s in (wiz.roll_step, wiz.azimuth_step, es))
            assert wiz.save() == path
            saved = load_deployment(path).station(sid).geometry
            assert saved.roll_offset == pytest.approx(sol.roll_offset, abs=1e-9)
            assert saved.azimuth_offset == pytest.approx(sol.azimuth_offset, abs=1e-9)
            assert saved.elevation_offset == pytest.approx(sol.elevation_offset, abs=1e-9)
            rect = file_station(path, sid)["rectification"]
            text = wiz.result_box.toPlainText()
            assert rect["roll_offset_sigma_mrad"] == pytest.approx(sol.sigma_roll * 1e3, rel=1e-9)
            assert rect["azimuth_offset_sigma_mrad"] == pytest.approx(sol.sigma_azimuth * 1e3, rel=1e-9)
            assert rect["elevation_offset_sigma_mrad"] == pytest.approx(sol.sigma_elevation * 1e3, rel=1e-9)
            assert math.radians(displayed(text, r"roll_offset \S+ ± ([\d.]+)°")) * 1e3 == \
                pytest.approx(rect["roll_offset_sigma_mrad"], abs=1e-3)  # shown to 0.0001°
            assert rect["azimuth_offset_sigma_mrad"] == pytest.approx(
                displayed(text, r"azimuth_offset \S+ ± ([\d.]+) mrad"), abs=6e-4)
            assert rect["elevation_offset_sigma_mrad"] == pytest.approx(
                displayed(text, r"elevation_offset .* ± ([\d.]+) mrad from"), abs=6e-4)
            lv = wiz.level_step.result
            check_level_sigmas(path, sid, lv.text, lv.values["sigma_pitch"], lv.values["sigma_roll"])
            assert "heading_sigma_mrad" not in file_station(path, sid)  # the heading was not measured
            print(f"\nrectification: roll {math.degrees(roll_err):+.4f}° (sigma {math.degrees(sol.sigma_roll):.4f}), "
                  f"azimuth offset {az_err * 1e3:+.3f} mrad (sigma {sol.sigma_azimuth * 1e3:.3f}), elevation "
                  f"{(sol.elevation_offset - true.elevation_offset) * 1e3:+.3f} mrad")
        finally:
            acc.close()


# ---------------------------------------------------------------------- calibration
# The lens really has 7.08 mm (the file says 7.0) and some distortion; boards are shown
# to the camera binned 2x2 (640 x 480).
TRUE_LENS = CameraModel.from_datasheet(1280, 960, 3.75e-6, 7.08e-3, dist=(-0.12, 0.05, 0.0004, -0.0003, 0.0))
CHESS = ChessboardSpec(9, 6, 0.03)


def test_calibration_from_image_files_recovers_the_focal_length(qtbot, accesses, tmp_path):
    sid = "T3"
    path = prepared(tmp_path / "dep.toml")
    binned = TRUE_LENS.scaled(0.5)
    files = []
    for i, (r, t) in enumerate(board_poses(CHESS, binned, 12, seed=1)):
        f = tmp_path / f"board_{i:02d}.png"
        cv2.imwrite(str(f), render_board(CHESS, binned, r, t, noise_dn=2.0, blur_px=0.8, seed=i))
        files.append(f)
    (tmp_path / "notes.png").write_text("not an image")
    wiz = open_wizard(qtbot, CalibrationWizard, accesses(sid), path, board=CHESS)
    step = wiz.board_step
    assert step.add_image_files(files + [tmp_path / "notes.png"]) == 12
    assert "not an image" in wiz.message.text()
    assert step.session.coverage() > 0.7 and wiz.progress.value() == 1000
    assert wiz.view.grid_item.image is not None  # the coverage grid over the view
    step.calibrate_button.click()
    assert step.result.valid, wiz.message.text()
    shot(wiz, "calibration")
    assert wiz.save() == path
    saved = load_deployment(path).station(sid).camera
    assert (saved.width, saved.height) == (1280, 960)
    cam_entry = file_station(path, sid)["camera"]
    values, text = step.result.values, step.result.text.split("at the station's", 1)[1]
    res = step.calibration
    for name in ("fx", "fy", "cx", "cy"):
        # The boards were 640 px wide: the engine's sigmas in the station's 1280 px are twice theirs.
        assert cam_entry[f"{name}_sigma_px"] == pytest.approx(2.0 * res.std[name], rel=1e-9)
        assert cam_entry[f"{name}_sigma_px"] == pytest.approx(values[f"{name}_sigma"], rel=1e-9)
        assert cam_entry[f"{name}_sigma_px"] == pytest.approx(displayed(text, rf"{name} \S+ ± ([\d.]+)"), abs=6e-3)
    assert cam_entry["reprojection_rms_px"] == pytest.approx(2.0 * res.rms, rel=1e-9)
    assert cam_entry["reprojection_rms_px"] == pytest.approx(displayed(text, r"reprojection rms ([\d.]+) px"), abs=6e-4)
    assert load_deployment(path).station(sid).sigmas.reprojection_rms == pytest.approx(2.0 * res.rms, rel=1e-9)
    assert abs(saved.fx / TRUE_LENS.fx - 1) < 0.005 and abs(saved.fy / TRUE_LENS.fy - 1) < 0.005
    assert abs(DEP.station(sid).camera.fx / TRUE_LENS.fx - 1) > 0.01  # the file was 1.1 % off
    assert saved.focal_length == pytest.approx(TRUE_LENS.focal_length, rel=0.005)
    assert abs(saved.cx - TRUE_LENS.cx) < 6 and abs(saved.dist[0] - TRUE_LENS.dist[0]) < 0.03
    print(f"\ncalibration: fx {saved.fx:.2f} px vs {TRUE_LENS.fx:.2f} ({(saved.fx / TRUE_LENS.fx - 1) * 100:+.3f} %), "
          f"rms {step.calibration.rms:.3f} px")


def test_calibration_from_live_frames_with_too_few_views_saves_nothing(qtbot, accesses, tmp_path):
    sid = "T1"
    path = prepared(tmp_path / "dep.toml")
    before = path.read_bytes()
    lens = TRUE_LENS  # the live frames are full resolution
    poses = board_poses(CHESS, lens, MIN_VIEWS - 1, seed=2)
    shown = {"n": 0}

    def board_in_front(image, truth, access):  # the technician holds the board up to the camera
        k = shown["n"]
        shown["n"] += 1
        if k >= len(poses):
            return image
        r, t = poses[k]
        return render_board(CHESS, lens, r, t, noise_dn=2.0, blur_px=0.8, supersample=1, seed=k)

    acc = accesses(sid, scene=board_in_front)
    wiz = open_wizard(qtbot, CalibrationWizard, acc, path, board=CHESS)  # shows the first board
    step = wiz.board_step
    assert step.capture()
    for _ in range(MIN_VIEWS - 2):
        wiz.refresh()
        assert step.capture()
    wiz.refresh()  # the board is put away: the sky
    assert not step.capture() and "board not found" in wiz.message.text()
    assert step.session.views == MIN_VIEWS - 1 and wiz.progress.value() < 1000
    step.calibrate_button.click()
    assert not step.result.valid
    assert f"at least {MIN_VIEWS} views" in wiz.message.text() and f"got {MIN_VIEWS - 1}" in wiz.message.text()
    shot(wiz, "calibration_too_few")
    assert wiz.save() is None and "Not saved" in wiz.message.text()
    assert path.read_bytes() == before


# ---------------------------------------------------------------------- saving values with sigmas
def test_a_value_saved_without_its_sigma_drops_the_old_one_and_bad_sigmas_are_refused():
    dep = DEP
    with_sig = with_geometry(dep, "T1", heading=1.0, level_pitch=1e-3, level_roll=-1e-3,
                             sigmas={"heading": 0.2e-3, "level_pitch": 0.1e-3, "level_roll": 0.15e-3})
    s = with_sig.station("T1").sigmas
    assert (s.heading, s.level_pitch, s.level_roll) == (0.2e-3, 0.1e-3, 0.15e-3)
    assert with_sig.station("T2").sigmas == StationSigmas()
    # The heading written again without a sigma: its old sigma went with the old value.
    again = with_geometry(with_sig, "T1", heading=1.1).station("T1").sigmas
    assert again.heading is None and again.level_pitch == 0.1e-3
    with pytest.raises(ValueError, match="heading"):
        with_geometry(dep, "T1", level_pitch=1e-3, sigmas={"heading": 1e-4})  # a sigma of an unchanged value
    with pytest.raises(ConfigError, match="heading"):
        with_geometry(dep, "T1", heading=1.0, sigmas={"heading": float("nan")})
    cam = dep.station("T1").camera
    calibrated = with_camera(dep, "T1", cam, fx=0.5, reprojection_rms=0.2).station("T1").sigmas
    assert (calibrated.fx, calibrated.reprojection_rms, calibrated.fy) == (0.5, 0.2, None)
    with pytest.raises(ValueError, match="focal"):
        with_camera(dep, "T1", cam, focal=0.5)


# ---------------------------------------------------------------------- the console
def test_wizard_menu_opens_a_wizard_on_the_controlled_station(qtbot, window):
    menu = window.wizard_menu  # the main window adds it (ols_app.ui.wizards.add_wizard_menu)
    assert menu.title() == "&Wizards" and menu.menuAction() in window.menuBar().actions()
    assert [a.text() for a in menu.actions()] == ["Stationing…", "Rectification…", "Intrinsic calibration…"]
    window.wizard_actions["Rectification…"].trigger()
    wiz = window.wizards[-1]
    qtbot.addWidget(wiz)
    wiz.timer.stop()
    assert isinstance(wiz, RectificationWizard) and wiz.station_id == window.controlled
    assert isinstance(wiz.access, OverviewStationAccess)
    assert wiz.refresh()
    snap_image = window.overview.snapshot().stations[window.controlled].image
    assert np.array_equal(wiz.view.image, snap_image)  # the level step shows the preview as it came
    window.wizard_actions["Stationing…"].trigger()
    st = window.wizards[-1]
    qtbot.addWidget(st)
    st.timer.stop()
    assert st.mutual_step is not None and set(st.mutual_step.accesses) == set(window.station_ids)
    st.close()
    wiz.close()


def test_overview_access_aims_through_the_link_and_serves_previews(qtbot, deployment):
    from ols_app.overview.backend import Overview

    dep = with_free_addresses(deployment)
    image = np.tile(np.arange(256, dtype=np.uint8), (960, 5))[:, :1280].copy()
    station = LinkStation(dep, "T2", image, preview_scale=0.5, pan=0.1, tilt=-0.3)
    ov = Overview(dep, lost_after_s=1.0).start()
    try:
        acc = OverviewStationAccess(ov, "T2")
        qtbot.waitUntil(lambda: ov.snapshot().stations["T2"].link == "up"
                        and ov.snapshot().stations["T2"].image is not None, timeout=5000)
        frame, t, pan, tilt = acc.frame()
        assert frame.shape[:2] == (480, 640) and acc.image_scale == pytest.approx(0.5)
        assert (pan, tilt) == pytest.approx((0.1, -0.3))
        assert acc.camera.fx == pytest.approx(dep.station("T2").camera.fx * 0.5)
        acc.move_to(0.4, -0.6)  # the link station replies without naming angles: no wait
        goto = station.commands_of("goto")[-1]
        d = camera_pose(dep.station("T2").geometry, 0.4, -0.6)[:3, 0]
        assert goto["az"] == pytest.approx(math.atan2(d[0], d[1]) % (2 * math.pi), abs=1e-9)
        assert goto["el"] == pytest.approx(math.asin(d[2]), abs=1e-9)
        with pytest.raises(DeviceError, match="does not carry inclinometer readings"):
            acc.inclinometer_samples(5)
    finally:
        ov.close()
        station.close()
