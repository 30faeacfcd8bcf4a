"""`ols sim wizards`: a simulated technician runs the real deployment wizards on a scenario's
stations and saves the corrected deployment file.

For each station, on the simulated world with a paused clock, the technician opens the
real :class:`~ols_app.ui.wizards.rectification.RectificationWizard` and then the real
:class:`~ols_app.ui.wizards.stationing.StationingWizard` (Qt offscreen when there is no
display) and works through them with real mouse clicks and button clicks
(``QtTest.QTest``):

1. Rectification: read the level; point the camera level with the joystick; set a level
   stripe board up 30 m out square to the line of sight and *Use* the measured line (roll);
   hang the cross on the bracket's alignment line 25 m out and click it (azimuth offset);
   read the two rulers 4 m and 9 m out where the crosshair meets them (elevation offset);
   Save.
2. Stationing, from the file the rectification saved: read the level; aim at every
   usable surveyed mast and click its ball twice; Solve the heading; Save.

Clicks land on the pixel where the TRUE geometry shows the target, plus click noise
(:data:`CLICK_NOISE_PX`), and ruler readings carry :data:`RULER_READ_SIGMA_M` of noise.

The deployment's own landmarks are partly unusable (some fall in a unit's blind sector
behind the cable stop, one is 27 km away with rounded coordinates), so the technician
uses surveyed masts (:func:`survey_masts`): a ring round the field, 1-3 km from every
station; each station uses those it can aim at, clear of the pan limits and above the
skyline (:func:`usable_masts`). The masts stand in the world the simulator renders and
are written into the saved file as ``[[landmarks]]``. Positions are surveyed in these
scenarios, so the heading is solved with the position held (``fit_position`` frees it).

Frames are rendered at the cameras' full resolution, as the technician sees them. Besides
the errors of the saved values against the truth, the run reports each station's pointing
error at the scenario's targets before and after (:func:`pointing_errors`).
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import os
import sys
import time
import zlib
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ols_app.errors import ConfigError, DeviceError, OlsError

__all__ = ["run_technician", "pointing_errors", "survey_masts", "usable_masts", "with_masts", "format_table",
           "add_wizards_parser", "CLICK_NOISE_PX", "RULER_READ_SIGMA_M"]

CLICK_NOISE_PX = 0.15  # 1-sigma of a technician's click on the magnified view, image px
RULER_READ_SIGMA_M = 0.3e-3  # 1-sigma of reading a ruler mark, m
SIGHTINGS_PER_LANDMARK = 2
MIN_LANDMARKS = 3
MAST_RANGE_M = (1000.0, 3000.0)  # surveyed masts this far from a station are used
MAST_HEIGHTS_M = (60.0, 80.0, 50.0, 70.0, 90.0, 55.0, 75.0, 65.0)  # above the stations' mean height
MAST_POINTS = ("NNE", "ENE", "ESE", "SSE", "SSW", "WSW", "WNW", "NNW")  # at 22.5 + 45 k degrees
PAN_MARGIN = math.radians(3.0)  # a mast this close to a pan limit is left out (heading may be off)
SKYLINE_MARGIN = math.radians(0.25)  # a mast ball this little above the skyline is left out
BOARD_PAN = 0.25  # rad: where the joystick points the camera for the rectification targets
LINE_BOARD_M = 30.0  # distance of the level-stripe board, m
CROSS_M = 25.0  # distance of the cross on the bracket's alignment line, m
RULERS_M = (4.0, 9.0)  # distances of the front and rear ruler, m
WORLD_SCALE = 1.0  # render scale: the cameras' full resolution
POINTING_STEP_S = 5.0  # the targets' trajectories are sampled this often for the pointing error
SETTLE_TIMEOUT_S = 60.0


# ---------------------------------------------------------------------- the surveyed masts
def survey_masts(deployment: Any) -> dict[str, np.ndarray]:
    """Surveyed masts round the field: name -> world ENU (m) of the ball on the mast top.

    Eight masts on a ring round the stations' centroid, 1 km further out than the farthest
    station (so 1-3 km from every station of the equilateral field), at bearings
    22.5 + 45 k degrees and 50-90 m above the stations' mean height."""
    pos = np.array([st.geometry.position for st in deployment.stations], dtype=float)
    centre = pos.mean(axis=0)
    radius = float(np.max(np.linalg.norm(pos[:, :2] - centre[:2], axis=1))) + MAST_RANGE_M[0]
    out = {}
    for k, (point, height) in enumerate(zip(MAST_POINTS, MAST_HEIGHTS_M)):
        az = math.radians(22.5 + 45.0 * k)
        out[f"survey mast {point}"] = centre + np.array([radius * math.sin(az), radius * math.cos(az), height])
    return out


def with_masts(deployment: Any, masts: dict[str, np.ndarray], source: str = "deployment + surveyed masts") -> Any:
    """``deployment`` with the masts added as landmarks (lat/lon/alt from their ENU)."""
    from ols_app.config.deployment import deployment_from_dict, deployment_to_dict

    data = deployment_to_dict(deployment)
    taken = {lm.name for lm in deployment.landmarks}
    for name, enu in masts.items():
        if name in taken:
            raise ConfigError(f"{source}: the deployment already has a landmark named {name!r}")
        lat, lon, alt = (float(x) for x in deployment.frame.to_geodetic(np.asarray(enu, dtype=float)))
        data.setdefault("landmarks", []).append({"name": name, "lat": lat, "lon": lon, "alt": alt})
    return deployment_from_dict(data, source=source)


def usable_masts(scenario: Any, station_id: str, masts: dict[str, np.ndarray]) -> tuple[list[str], dict[str, str]]:
    """Which masts the technician at ``station_id`` uses: (names, {left-out name: why}).

    A mast is used when it is 1-3 km away, the unit can aim at it under both the
    configured and the true geometry with the pan at least :data:`PAN_MARGIN` from its
    limits (the blind sector behind the cable stop), and its ball stands at least
    :data:`SKYLINE_MARGIN` above the skyline with no building in the way."""
    from ols_app.engine.kinematics import aim, direction_to_local_azel
    from ols_app.sim.truth import GroundTruth

    configured = scenario.configured_geometry(station_id)
    true = scenario.true_geometry(station_id)
    camera = scenario.deployment.station(station_id).camera
    profile = scenario.environment.horizon_for(station_id)
    truth = GroundTruth(scenario)
    used, left = [], {}
    for name, enu in masts.items():
        rel = np.asarray(enu, dtype=float) - true.position
        dist = float(np.linalg.norm(rel))
        why = None
        if not MAST_RANGE_M[0] <= dist <= MAST_RANGE_M[1]:
            why = f"{dist / 1e3:.2f} km away (used: {MAST_RANGE_M[0] / 1e3:g}-{MAST_RANGE_M[1] / 1e3:g} km)"
        if why is None:
            for label, geom in (("configured", configured), ("true", true)):
                a = aim(geom, camera, point=enu)
                lo, hi = geom.pan_limits
                if not a.reachable:
                    why = f"unreachable ({label} geometry): {a.reason}"
                elif min(a.pan - lo, hi - a.pan) < PAN_MARGIN:
                    why = (f"pan {math.degrees(a.pan):+.1f}° within {math.degrees(PAN_MARGIN):g}° of the pan limits "
                           f"({label} geometry): the blind sector")
                if why:
                    break
        if why is None:
            az, el = (float(x) for x in direction_to_local_azel(true, rel))
            sky = float(profile.elevation_at(az)) if profile is not None else -math.pi / 2
            if el - sky < SKYLINE_MARGIN:
                why = f"{math.degrees(el):.2f}° high, the skyline there {math.degrees(sky):.2f}°"
            else:
                blocked = truth.line_of_sight(station_id, np.asarray(enu, dtype=float))[()]
                if blocked is not None:
                    why = f"hidden by {blocked}"
        if why is None:
            used.append(name)
        else:
            left[name] = why
    return used, left


# ---------------------------------------------------------------------- the technician's hands
class _Hands:
    """Real Qt input on a wizard: button clicks, mouse clicks on the live view, waiting."""

    def __init__(self, screenshots: Path | None):
        self.screenshots = screenshots

    def open(self, wiz: Any) -> Any:
        from PySide6 import QtTest

        wiz.show()
        QtTest.QTest.qWaitForWindowExposed(wiz, 5000)
        if not wiz.refresh():
            raise DeviceError(f"{wiz.windowTitle()}: no frame from the station: {wiz.view.caption.text()}")
        return wiz

    def press(self, wiz: Any, button: Any) -> None:
        """Click a push button and wait until the station has done what it started."""
        from PySide6 import QtCore, QtTest

        QtTest.QTest.mouseClick(button, QtCore.Qt.MouseButton.LeftButton)
        self.settle(wiz)

    def settle(self, wiz: Any) -> None:
        """Wait until the wizard's worker task is done (its result handled on this thread)."""
        from PySide6 import QtWidgets

        deadline = time.monotonic() + SETTLE_TIMEOUT_S
        while wiz.busy:
            if time.monotonic() > deadline:
                raise DeviceError(f"{wiz.windowTitle()}: the station did not finish within {SETTLE_TIMEOUT_S:g} s: "
                                  f"{wiz.message.text()}")
            # Sleep in Python (it lets the worker thread have the interpreter; a Qt wait would
            # hold it), then deliver the worker's result signal.
            time.sleep(0.002)
            QtWidgets.QApplication.processEvents()
        QtWidgets.QApplication.processEvents()

    def click_pixel(self, wiz: Any, u: float, v: float) -> None:
        """A real mouse click on the live view where image pixel (u, v) is drawn."""
        from PySide6 import QtCore, QtTest

        viewport = wiz.view.graphics.viewport()
        p = wiz.view.widget_pos(float(u), float(v))
        pos = QtCore.QPoint(round(p.x()), round(p.y()))
        if not viewport.rect().contains(pos):
            raise OlsError(f"{wiz.windowTitle()}: pixel ({u:.1f}, {v:.1f}) is not on the magnified view")
        QtTest.QTest.mouseClick(viewport, QtCore.Qt.MouseButton.LeftButton, QtCore.Qt.KeyboardModifier.NoModifier,
                                pos)

    def shot(self, wiz: Any, name: str) -> None:
        if self.screenshots is not None:
            path = self.screenshots / f"{name}.png"
            if not wiz.grab().save(str(path)):
                raise ConfigError(f"screenshots: cannot write {path}")


def _check(wiz: Any, step: Any, what: str) -> None:
    if step.result is None or not step.result.valid:
        raise OlsError(f"{wiz.windowTitle()}: {what} failed: {wiz.message.text() or 'no result'}")


def _save(wiz: Any) -> None:
    if wiz.save() is None:
        raise OlsError(f"{wiz.windowTitle()}: {wiz.message.text()}")


def _rectify(hands: _Hands, acc: Any, out: Path, rng: np.random.Generator) -> None:
    """Rectification of ``acc``'s station (level, roll, azimuth offset, elevation); saved into ``out``."""
    from ols_app.config.deployment import load_deployment
    from ols_app.engine.kinematics import pixel_to_world_ray
    from ols_app.engine.rectification import cross_point
    from ols_app.ui.wizards.rectification import RectificationWizard
    from ols_app.commands.wizard_sim_access import (
        cross_marks,
        facing_board,
        level_stripe,
        render_boards,
        ruler_marks,
        truth_pixel,
    )

    dep = load_deployment(out)
    sid = acc.station_id
    acc.station = dep.station(sid)
    wiz = None
    try:
        true = acc.sim.world.truth.geometry(sid)
        cam = acc.camera
        # The joystick points the camera level (by the mount's nominal elevation).
        acc.move_to(BOARD_PAN, -dep.station(sid).geometry.elevation_offset)
        wiz = hands.open(RectificationWizard(acc, dep, out, live_hz=0))
        hands.press(wiz, wiz.level_step.read_button)
        _check(wiz, wiz.level_step, "level")
        hands.shot(wiz, f"{sid}_rectification_level")
        wiz.refresh()
        pan_t, tilt_t = acc.sim.last_frame.pan, acc.sim.last_frame.tilt
        eye, d = pixel_to_world_ray(true, cam, pan_t, tilt_t, np.array([cam.cx, cam.cy]))
        up = true.local_to_world[:, 2]

        # (a) a level black stripe on a board square to the line of sight
        board = facing_board(eye, eye + LINE_BOARD_M * d, up, 30.0, 20.0, level_stripe(0.0, 0.06))
        acc.scene = lambda im, tr, a: render_boards(im, tr.pose, a.camera, [board])
        wiz.go_to(wiz.roll_step)
        wiz.roll_step.distance.setValue(LINE_BOARD_M)
        wiz.refresh()
        hands.press(wiz, wiz.roll_step.use_button)
        _check(wiz, wiz.roll_step, "roll")
        hands.shot(wiz, f"{sid}_rectification_roll")

        # (b) the cross on the bracket's alignment line, clicked where the true chain shows it
        cross = cross_point(true, cam, pan_t, tilt_t, CROSS_M, wiz.nominal_elevation)
        cboard = facing_board(eye, cross, up, 0.6, 0.6, cross_marks(0.0, 0.0, 0.25, 0.02))
        acc.scene = lambda im, tr, a: render_boards(im, tr.pose, a.camera, [cboard])
        wiz.go_to(wiz.azimuth_step)
        wiz.azimuth_step.distance.setValue(CROSS_M)
        wiz.azimuth_step.pixel_sigma.setValue(CLICK_NOISE_PX)
        wiz.refresh()
        hands.click_pixel(wiz, *(truth_pixel(acc, cross) + rng.normal(0.0, CLICK_NOISE_PX, 2)))
        _check(wiz, wiz.azimuth_step, "azimuth offset")
        hands.shot(wiz, f"{sid}_rectification_azimuth")

        # (c) two rulers: the heights (in the level frame at the station) where the TRUE
        # crosshair ray meets them, read to a fraction of a millimetre
        acc.scene = None
        wiz.go_to(wiz.elevation_step)
        wiz.refresh()
        es = wiz.elevation_step
        marks = ruler_marks(true, eye, d, RULERS_M, rng, RULER_READ_SIGMA_M)
        hands.press(wiz, es.record_button)
        es.front_d.setValue(marks[0][0])
        es.front_h.setValue(marks[0][1])
        es.rear_d.setValue(marks[1][0])
        es.rear_h.setValue(marks[1][1])
        es.mark_sigma.setValue(max(0.01, RULER_READ_SIGMA_M * 1e3))
        hands.press(wiz, es.compute_button)
        for step, what in ((wiz.roll_step, "roll"), (wiz.azimuth_step, "azimuth offset"), (es, "elevation")):
            _check(wiz, step, what)
        hands.shot(wiz, f"{sid}_rectification_elevation")
        _save(wiz)
    finally:
        acc.scene = None
        if wiz is not None:
            wiz.close()


def _station(hands: _Hands, acc: Any, out: Path, landmarks: Sequence[str], rng: np.random.Generator,
             fit_position: bool) -> dict[str, Any]:
    """Stationing of ``acc``'s station from the rectified file: level, heading from the masts; saved."""
    from ols_app.config.deployment import load_deployment
    from ols_app.commands.wizard_sim_access import truth_pixel
    from ols_app.ui.wizards.stationing import FINE_ZOOM, StationingWizard

    dep = load_deployment(out)  # what the rectification saved: the offsets the heading builds on
    sid = acc.station_id
    acc.station = dep.station(sid)
    wiz = None
    try:
        wiz = hands.open(StationingWizard(acc, dep, out, live_hz=0))
        hands.press(wiz, wiz.level_step.read_button)
        _check(wiz, wiz.level_step, "level")
        hands.shot(wiz, f"{sid}_stationing_level")
        wiz.go_to(wiz.landmark_step)
        step = wiz.landmark_step
        for lm in dep.landmarks:
            step.set_used(lm.name, lm.name in landmarks)
        enu = {lm.name: lm.enu for lm in dep.landmarks}
        for name in landmarks:
            step.select(name)
            hands.press(wiz, step.aim_button)
            if wiz.view.zoom_factor != FINE_ZOOM:
                raise OlsError(f"{wiz.windowTitle()}: aiming at {name} failed: {wiz.message.text()}")
            for _ in range(SIGHTINGS_PER_LANDMARK):
                wiz.refresh()
                before = len(step.sightings)
                hands.click_pixel(wiz, *(truth_pixel(acc, enu[name]) + rng.normal(0.0, CLICK_NOISE_PX, 2)))
                if len(step.sightings) != before + 1:
                    raise OlsError(f"{wiz.windowTitle()}: the click on {name} recorded no sighting: "
                                   f"{wiz.message.text()}")
        step.fit_position.setChecked(fit_position)  # surveyed positions are held
        step.fit_level.setChecked(False)  # the level is the inclinometer's
        step.pixel_sigma.setValue(CLICK_NOISE_PX)
        step.joint_sigma.setValue(0.0)
        hands.press(wiz, step.solve_button)
        removed, dropped = 0, []
        if step.adjustment is not None and step.adjustment.outliers:
            # The technician removes the flagged sightings and solves again; a mast left with
            # none is taken off the list.
            removed = len(step.adjustment.outliers)
            hands.press(wiz, step.outlier_button)
            dropped = [n for n in landmarks if not any(s.target == n for s in step.sightings)]
            if dropped:
                for name in dropped:
                    step.set_used(name, False)
                hands.press(wiz, step.solve_button)
        if step.result is None or not step.result.valid:
            hint = ("; the positions were held: if they are not surveyed, let the solve adjust them "
                    "(fit_position, --fit-position)") if removed and not fit_position else ""
            raise OlsError(f"{wiz.windowTitle()}: heading from landmarks failed: {wiz.message.text()}{hint}")
        hands.shot(wiz, f"{sid}_stationing_landmarks")
        _save(wiz)
        used = [n for n in landmarks if n not in dropped]
        return {"landmarks": used, "sightings": sum(s.target in used for s in step.sightings),
                "outliers_removed": removed, "dropped": dropped}
    finally:
        if wiz is not None:
            wiz.close()


# ---------------------------------------------------------------------- the run
FIELDS = ("heading", "level_pitch", "level_roll", "roll_offset", "azimuth_offset", "elevation_offset")


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _geometry_values(g: Any) -> dict[str, float]:
    return {name: float(getattr(g, name)) for name in FIELDS}


def _errors(values: dict[str, float], truth: dict[str, float]) -> dict[str, float]:
    return {name: _wrap(values[name] - truth[name]) for name in FIELDS}


def pointing_errors(scenario: Any, station_id: str, geometry: Any) -> np.ndarray:
    """Angles (rad) by which ``geometry``'s line of sight misses the scenario's targets.

    The targets' positions every :data:`POINTING_STEP_S` s of the scenario; for each one
    the unit can reach, the joint angles that put it on the principal point under the TRUE
    geometry, and the angle between ``geometry``'s principal-point ray at those angles and
    the line from ``geometry``'s eye to the target: the bearing error the back end gets.
    Empty when no target can be reached."""
    from ols_app.engine.kinematics import aim, pixel_to_world_ray

    true = scenario.true_geometry(station_id)
    cam = scenario.deployment.station(station_id).camera
    centre = np.array([cam.cx, cam.cy])
    misses = []
    for target in scenario.targets:
        for t_rel in np.arange(0.0, scenario.duration, POINTING_STEP_S):
            if not bool(target.active(t_rel)):
                continue
            pos, _vel = target.state(t_rel)
            a = aim(true, cam, point=pos)
            if not a.reachable:
                continue
            o, d = pixel_to_world_ray(geometry, cam, a.pan, a.tilt, centre)
            to = pos - o
            misses.append(math.atan2(float(np.linalg.norm(np.cross(d, to))), float(d @ to)))  # exact near 0
    return np.array(misses)


def _rms(x: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(x * x))) if x.size else None


def _check_out_path(out: Path, scenario: Any) -> None:
    if out.exists() and out.is_dir():
        raise ConfigError(f"out: {out} is a directory; expected the path of the deployment file to write")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise ConfigError(f"out: {parent} does not exist or is not a directory")
    if not os.access(parent, os.W_OK) or (out.exists() and not os.access(out, os.W_OK)):
        raise ConfigError(f"out: {out} is not writable")
    own = scenario.deployment.path
    if own is not None and out.resolve() == Path(own).resolve():
        raise ConfigError(f"out: {out} is the scenario's own deployment file (the truth is built on it); "
                          "write the corrected deployment elsewhere")


def _station_ids(stations: Sequence[str] | str | None, scenario: Any) -> list[str]:
    known = [st.id for st in scenario.deployment.stations]
    if stations is None:
        return known
    if isinstance(stations, str):
        stations = [s.strip() for s in stations.split(",")]
    ids = list(stations)
    if not ids or any(not isinstance(s, str) or not s for s in ids):
        raise ConfigError(f"stations: expected station ids, comma-separated, of {', '.join(known)}; got {stations!r}")
    for sid in ids:
        if sid not in known:
            raise ConfigError(f"stations: no station {sid!r} in the scenario's deployment; stations are: "
                              f"{', '.join(known)}")
    dup = sorted({s for s in ids if ids.count(s) > 1})
    if dup:
        raise ConfigError(f"stations: {', '.join(dup)} given more than once")
    return ids


def run_technician(scenario_path: str | os.PathLike, out_path: str | os.PathLike,
                   stations: Sequence[str] | str | None = None, seed: int = 0,
                   screenshots: str | os.PathLike | None = None, *, fit_position: bool = False,
                   verbose: bool = True) -> dict[str, Any]:
    """Run the rectification and then the stationing wizard on each station of the scenario
    (default: all) as a technician would, saving into ``out_path`` (a copy of the
    scenario's deployment with the surveyed masts as landmarks).

    ``seed`` fixes the click and ruler-reading noise; ``screenshots`` a folder for a PNG of
    every step; ``fit_position`` also adjusts the positions (they are held by default: the
    scenario's positions are surveyed). Returns plain data (angles in rad): ``stations``
    {id: {values, sigmas (from the saved file; None where it has none), errors (saved -
    true), errors_before (configured - true), pointing_rms and pointing_rms_before (rad,
    :func:`pointing_errors` at the targets; None without targets), position_error_m,
    landmarks, left_out, sightings, outliers_removed, wall_s}},
    ``landmarks`` {name: [e, n, u] m}, ``wall_s``. Prints a table unless ``verbose`` is False.
    Raises ConfigError for bad input (the parameter named), OlsError when a step fails."""
    from ols_app.config.deployment import load_deployment, save_deployment
    from ols_app.sim.clock import SimClock
    from ols_app.sim.scenario import load_scenario
    from ols_app.sim.world import SimWorld
    from ols_app.commands.wizard_sim_access import SimStationAccess

    t_wall0 = time.monotonic()
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed: expected a whole number >= 0, got {seed!r}")
    scenario = load_scenario(scenario_path)
    ids = _station_ids(stations, scenario)
    out = Path(out_path)
    _check_out_path(out, scenario)
    shots = None
    if screenshots is not None:
        shots = Path(screenshots)
        try:
            shots.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"screenshots: cannot make the folder {shots}: {exc.strerror or exc}") from None

    masts = survey_masts(scenario.deployment)
    dep = with_masts(scenario.deployment, masts, source=f"{scenario_path} + surveyed masts")
    plan = {}
    for sid in ids:
        used, left = usable_masts(scenario, sid, masts)
        if len(used) < MIN_LANDMARKS:
            why = "; ".join(f"{n}: {w}" for n, w in left.items())
            raise OlsError(f"station {sid}: only {len(used)} surveyed masts usable, {MIN_LANDMARKS} needed ({why})")
        plan[sid] = (used, left)
    save_deployment(dep, out)  # the technician's copy, with the masts; the wizards save into it
    # The world renders the masts; the truth (configured + injected errors) is unchanged.
    world_scenario = dataclasses.replace(scenario, deployment=dep)

    _qt_app()
    hands = _Hands(shots)
    per_station: dict[str, Any] = {}
    clock = SimClock(scenario.start_utc, paused=True)  # the accesses step it
    with _quiet_offscreen_qt(), SimWorld(world_scenario, clock=clock, scale=WORLD_SCALE) as world:
        for sid in ids:
            t0 = time.monotonic()
            rng = np.random.default_rng([int(seed), zlib.crc32(sid.encode("utf-8"))])
            if verbose:
                print(f"{sid}: rectification …", flush=True)
            # One access for both wizards: the inclinometer twin's pty serves one reader.
            acc = SimStationAccess(world.station(sid), dep.station(sid))
            try:
                _rectify(hands, acc, out, rng)
                if verbose:
                    print(f"{sid}: stationing on {len(plan[sid][0])} masts …", flush=True)
                info = _station(hands, acc, out, plan[sid][0], rng, fit_position)
            finally:
                acc.close()
            st = load_deployment(out).station(sid)
            truth = _geometry_values(scenario.true_geometry(sid))
            values = _geometry_values(st.geometry)
            per_station[sid] = {
                "values": values,
                "sigmas": {name: getattr(st.sigmas, name) for name in FIELDS},
                "errors": _errors(values, truth),
                "errors_before": _errors(_geometry_values(scenario.configured_geometry(sid)), truth),
                "pointing_rms": _rms(pointing_errors(scenario, sid, st.geometry)),
                "pointing_rms_before": _rms(pointing_errors(scenario, sid, scenario.configured_geometry(sid))),
                "position_error_m": float(np.linalg.norm(st.geometry.position - scenario.true_geometry(sid).position)),
                "landmarks": info["landmarks"],
                "left_out": {**plan[sid][1], **{n: "every sighting an outlier" for n in info["dropped"]}},
                "sightings": info["sightings"],
                "outliers_removed": info["outliers_removed"],
                "wall_s": time.monotonic() - t0,
            }
    result = {"scenario": str(scenario_path), "out": str(out), "seed": int(seed), "fit_position": fit_position,
              "landmarks": {n: [float(x) for x in p] for n, p in masts.items()},
              "stations": per_station, "wall_s": time.monotonic() - t_wall0}
    if verbose:
        print(format_table(result))
    return result


def _qt_app() -> Any:
    """The QApplication, offscreen when there is no display."""
    from ols_app.ui.app import display_problem, make_app

    if display_problem() is not None:
        os.environ["QT_QPA_PLATFORM"] = "offscreen"
    return make_app()


def _pointing(st: dict[str, Any]) -> str:
    before, after = st["pointing_rms_before"], st["pointing_rms"]
    return "–" if after is None else f"{before * 1e3:.2f} -> {after * 1e3:.3f}"


@contextlib.contextmanager
def _quiet_offscreen_qt() -> Iterator[None]:
    """Drop the offscreen platform's notice that it cannot resize windows to their hints
    (printed for every wizard shown); every other Qt message goes where it went before."""
    from PySide6 import QtCore

    previous = None

    def handler(mode: Any, context: Any, message: str) -> None:
        if "propagateSizeHints" in message:
            return
        if previous is not None:
            previous(mode, context, message)
        else:
            sys.stderr.write(message + "\n")

    previous = QtCore.qInstallMessageHandler(handler)
    try:
        yield
    finally:
        QtCore.qInstallMessageHandler(previous)


def format_table(result: dict[str, Any]) -> str:
    """The run's per-station errors (saved - true) with the saved 1-sigmas, as text."""
    def cell(st: dict, name: str, scale: float, fmt: str) -> str:
        err, sig = st["errors"][name] * scale, st["sigmas"][name]
        return f"{err:{fmt}}" + (f" ±{sig * scale:.3f}" if sig is not None else "")

    deg = math.degrees(1.0)
    head = (f"{'station':<8}{'heading mrad':>18}{'level pitch mrad':>20}{'level roll mrad':>20}"
            f"{'roll deg':>20}{'az offset mrad':>18}{'el offset mrad':>18}{'masts':>7}{'wall s':>8}"
            f"{'pointing rms mrad':>22}")
    lines = ["errors after the wizards (saved - true) ± the saved 1-sigma", head]
    for sid, st in result["stations"].items():
        lines.append(f"{sid:<8}{cell(st, 'heading', 1e3, '+.3f'):>18}{cell(st, 'level_pitch', 1e3, '+.3f'):>20}"
                     f"{cell(st, 'level_roll', 1e3, '+.3f'):>20}{cell(st, 'roll_offset', deg, '+.4f'):>20}"
                     f"{cell(st, 'azimuth_offset', 1e3, '+.3f'):>18}{cell(st, 'elevation_offset', 1e3, '+.3f'):>18}"
                     f"{len(st['landmarks']):>7}{st['wall_s']:>8.1f}{_pointing(st):>22}")
    lines.append("before: " + "; ".join(
        f"{sid} heading {st['errors_before']['heading'] * 1e3:+.1f} mrad, roll "
        f"{math.degrees(st['errors_before']['roll_offset']):+.2f}°" for sid, st in result["stations"].items()))
    lines.append(f"saved into {result['out']} in {result['wall_s']:.1f} s")
    return "\n".join(lines)


# ---------------------------------------------------------------------- the command
def add_wizards_parser(sub: Any) -> None:
    """Register ``ols sim wizards`` on the ``sim`` sub-command's sub-parsers."""
    w = sub.add_parser(
        "wizards", help="a simulated technician runs the rectification and stationing wizards",
        description="For each station of the scenario, runs the real rectification wizard and then the "
        "real stationing wizard offscreen on the simulated world, clicking where the true geometry "
        "shows each target (plus click noise), and saves the corrected deployment (with the surveyed "
        "masts round the field as landmarks) into --out. Prints the errors against the scenario's truth.")
    w.add_argument("--scenario", required=True, type=Path, help="scenario TOML file")
    w.add_argument("--out", required=True, type=Path, help="deployment file to write")
    w.add_argument("--stations", default=None, help="comma-separated station ids (default: all)")
    w.add_argument("--seed", type=int, default=0, help="seed of the click and reading noise (0)")
    w.add_argument("--screenshots", type=Path, default=None, help="folder for a PNG of every step")
    w.add_argument("--fit-position", action="store_true",
                   help="also adjust the positions from the masts (default: held, as surveyed)")
    w.set_defaults(func=run_wizards)


def run_wizards(args: argparse.Namespace) -> int:
    run_technician(args.scenario, args.out, stations=args.stations, seed=args.seed,
                   screenshots=args.screenshots, fit_position=args.fit_position)
    return 0
