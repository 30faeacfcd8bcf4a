"""The stationing wizard (thesis 5.1): level, heading from landmarks, from the sun, and
from mutual sightings of the stations' LED targets.

Steps, each computed by :mod:`ols_app.engine.stationing`:

1. **Level**: many inclinometer readings -> level (pitch, roll) with 1-sigma, written into
   the model, and which tripod leg to lengthen by how much.
2. **Landmarks**: the deployment's landmarks with distance and azimuth; *Aim* turns the
   unit to where the model expects one and magnifies the view there; a click on the
   landmark records a sighting (joint angles of the frame on show + the pixel); *Solve*
   runs the least-squares heading (and position, with a GNSS prior, from >= 3 landmarks)
   and lists every sighting's miss with outliers flagged and left out.
3. **Sun**: :data:`~ols_app.engine.stationing.SOLAR_FILTER_WARNING` first; the aim at the
   sun is refused until the technician confirms the filter.
4. **Mutual sighting** (when the wizard has the other stations too): every station aims
   at every other's LED, the blob is centred automatically (``led_centroid``), and one
   adjustment gives all headings.

Results of later steps start from the level of step 1; Save writes level, heading (and
an adjusted position as lat/lon/alt) into the deployment file, the level and the heading
with their 1-sigmas (``level.pitch_sigma_mrad``, ``roll_sigma_mrad``, ``heading_sigma_mrad``).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from PySide6 import QtCore, QtWidgets

from ols_app.config.deployment import Deployment
from ols_app.engine.errors import GeometryError
from ols_app.engine.kinematics import aim, local_azel_to_direction, world_to_pixel
from ols_app.engine.stationing import (
    SOLAR_FILTER_WARNING,
    Adjustment,
    Sighting,
    heading_from_landmarks,
    heading_from_sun,
    led_centroid,
    sun_refraction,
)
from ols_app.errors import OlsError
from ols_app.ui.wizards.access import StationAccess
from ols_app.ui.wizards.base import StepResult, Wizard, WizardStep, button, mrad, spin, with_geometry
from ols_app.ui.wizards.level import LevelStep
from ols_app.ui.wizards.live_view import FINE_ZOOM
from ols_app.ui.wizards.mutual import MutualStep, adjustment_problem

__all__ = ["StationingWizard", "LevelStep", "LandmarkStep", "SunStep", "MutualStep", "FINE_ZOOM"]


# ---------------------------------------------------------------------- landmarks
@dataclass
class _Landmark:
    name: str
    enu: np.ndarray


class LandmarkStep(WizardStep):
    title = "Heading from landmarks"
    instructions = (
        "<b>Heading from landmarks.</b> Pick a landmark and <i>Aim</i>: the view magnifies where the "
        "model expects it (red circle). Click the landmark's sighting point (the ball on the mast top) "
        "to record a sighting; two or more per landmark help. Untick landmarks you cannot see. "
        "<i>Solve</i> adjusts the heading (and the position, from three or more landmarks)."
    )
    COLUMNS = ("Use", "Landmark", "km", "Azimuth", "Sightings", "Worst miss →/↑ mrad", "Test", "Flag")

    def __init__(self, wizard: "StationingWizard", landmarks: Mapping[str, np.ndarray]):
        super().__init__(wizard)
        self.landmarks = [_Landmark(n, np.asarray(p, dtype=float)) for n, p in landmarks.items()]
        self.sightings: list[Sighting] = []
        self.solved: list[Sighting] = []  # the sightings of the last solve, in the order of its residuals
        self.adjustment: Adjustment | None = None
        self.table = QtWidgets.QTableWidget(len(self.landmarks), len(self.COLUMNS))
        self.table.setObjectName("landmark_table")
        self.table.setHorizontalHeaderLabels(self.COLUMNS)
        self.table.setSelectionBehavior(QtWidgets.QAbstractItemView.SelectionBehavior.SelectRows)
        self.table.setSelectionMode(QtWidgets.QAbstractItemView.SelectionMode.SingleSelection)
        self.table.verticalHeader().setVisible(False)
        self.table.setMinimumHeight(170)
        for i, lm in enumerate(self.landmarks):
            use = QtWidgets.QTableWidgetItem()
            use.setFlags(QtCore.Qt.ItemFlag.ItemIsUserCheckable | QtCore.Qt.ItemFlag.ItemIsEnabled
                         | QtCore.Qt.ItemFlag.ItemIsSelectable)
            use.setCheckState(QtCore.Qt.CheckState.Checked)
            self.table.setItem(i, 0, use)
            for j in range(1, len(self.COLUMNS)):
                item = QtWidgets.QTableWidgetItem("")
                item.setFlags(QtCore.Qt.ItemFlag.ItemIsEnabled | QtCore.Qt.ItemFlag.ItemIsSelectable)
                self.table.setItem(i, j, item)
            self.table.item(i, 1).setText(lm.name)
        self.table.resizeColumnsToContents()
        self.layout_.addWidget(self.table)
        row = QtWidgets.QHBoxLayout()
        self.aim_button = button("Aim at selected", "aim_landmark")
        self.undo_button = button("Remove last sighting", "undo_sighting")
        self.outlier_button = button("Remove outliers", "remove_outliers")
        self.solve_button = button("Solve", "solve_heading")
        for b in (self.aim_button, self.undo_button, self.outlier_button, self.solve_button):
            row.addWidget(b)
        self.layout_.addLayout(row)
        form = QtWidgets.QFormLayout()
        self.fit_position = QtWidgets.QCheckBox("also the position (needs 3 landmarks)")
        self.fit_position.setChecked(True)
        self.position_sigma = spin(1.5, 0.05, 50.0, 2, 0.1, " m")
        self.fit_level = QtWidgets.QCheckBox("also the level (when not read from the inclinometer)")
        self.pixel_sigma = spin(wizard.deployment.options.pixel_sigma_px, 0.05, 20.0, 2, 0.05, " px")
        self.joint_sigma = spin(0.0, 0.0, 10.0, 3, 0.01, " mrad")
        form.addRow("Fit", self.fit_position)
        form.addRow("GNSS position 1-sigma", self.position_sigma)
        form.addRow("", self.fit_level)
        form.addRow("Click noise", self.pixel_sigma)
        form.addRow("PTU angle noise", self.joint_sigma)
        self.layout_.addLayout(form)
        self.layout_.addStretch(1)
        self.aim_button.clicked.connect(self.aim_selected)
        self.undo_button.clicked.connect(self.remove_last)
        self.outlier_button.clicked.connect(self.remove_outliers)
        self.solve_button.clicked.connect(self.solve)
        if self.landmarks:
            self.table.selectRow(0)
        self._fill_geometry()

    # ------------------------------------------------------------------ table
    def used(self) -> list[_Landmark]:
        return [lm for i, lm in enumerate(self.landmarks)
                if self.table.item(i, 0).checkState() == QtCore.Qt.CheckState.Checked]

    def set_used(self, name: str, used: bool) -> None:
        i = self.index(name)
        self.table.item(i, 0).setCheckState(QtCore.Qt.CheckState.Checked if used else QtCore.Qt.CheckState.Unchecked)

    def index(self, name: str) -> int:
        for i, lm in enumerate(self.landmarks):
            if lm.name == name:
                return i
        raise OlsError(f"no landmark named {name!r}; landmarks are: {', '.join(lm.name for lm in self.landmarks)}")

    def select(self, name: str) -> None:
        self.table.selectRow(self.index(name))

    def selected(self) -> _Landmark | None:
        rows = self.table.selectionModel().selectedRows()
        return self.landmarks[rows[0].row()] if rows else None

    def _fill_geometry(self) -> None:
        g = self.wizard.geometry
        for i, lm in enumerate(self.landmarks):
            rel = g.local_to_world.T @ (lm.enu - g.position)
            self.table.item(i, 2).setText(f"{np.linalg.norm(rel) / 1e3:.2f}")
            self.table.item(i, 3).setText(f"{math.degrees(math.atan2(rel[0], rel[1])) % 360.0:.1f}°")
        self._fill_counts()
        self.table.resizeColumnsToContents()

    def _fill_counts(self) -> None:
        for i, lm in enumerate(self.landmarks):
            self.table.item(i, 4).setText(str(sum(s.target == lm.name for s in self.sightings)))

    def _fill_residuals(self, res: Adjustment | None) -> None:
        for i, lm in enumerate(self.landmarks):
            mine = [r for r in res.residuals if r.target == lm.name] if res is not None else []
            if not mine:
                for j in (5, 6, 7):
                    self.table.item(i, j).setText("")
                continue
            used = [r for r in mine if r.used]
            worst = max(used or mine, key=lambda r: r.magnitude)  # the full list is in the result
            self.table.item(i, 5).setText(f"{worst.horizontal * 1e3:+.2f} / {worst.vertical * 1e3:+.2f}")
            tests = [r.test for r in mine if not math.isnan(r.test)]
            self.table.item(i, 6).setText(f"{max(tests):.1f}σ" if tests else "–")
            out = [r for r in mine if r.outlier]
            self.table.item(i, 7).setText(
                "; ".join(f"OUTLIER #{r.index} {r.magnitude * 1e3:.2f} mrad" for r in out) if out else
                ("ok" if worst.used else ""))
        self.table.resizeColumnsToContents()

    # ------------------------------------------------------------------ aiming and clicking
    def expected_pixel(self, lm: _Landmark, pan: float, tilt: float, image: np.ndarray) -> np.ndarray:
        return world_to_pixel(self.wizard.geometry, self.wizard.camera_for(image), pan, tilt, lm.enu)

    def aim_selected(self) -> None:
        lm = self.selected()
        if lm is None:
            self.wizard.show_error("Select a landmark in the table first")
            return
        cam = self.wizard.camera
        a = aim(self.wizard.geometry, cam, point=lm.enu, near=self._near())
        if not a.reachable:
            self.wizard.show_error(f"{lm.name}: out of the unit's reach: {a.reason}")
            return
        access = self.wizard.access
        self.wizard.run_task(f"aiming at {lm.name}", lambda: access.move_to(a.pan, a.tilt), lambda _r: self._aimed(lm))

    def _near(self) -> tuple[float, float] | None:
        return None if self.wizard.frame is None else (self.wizard.frame[2], self.wizard.frame[3])

    def _aimed(self, lm: _Landmark) -> None:
        if self.wizard.frame is None:
            return
        image, _t, pan, tilt = self.wizard.frame
        uv = self.expected_pixel(lm, pan, tilt, image)
        self.wizard.view.zoom(FINE_ZOOM, (float(uv[0]), float(uv[1])))
        self.on_frame(*self.wizard.frame)
        self.wizard.show_info(f"{lm.name}: click its sighting point (magnified x{FINE_ZOOM:g})")

    def on_frame(self, image, t, pan, tilt) -> None:
        lm = self.selected()
        if lm is not None:
            uv = self.expected_pixel(lm, pan, tilt, image)
            self.wizard.view.set_markers("expected", [uv] if np.all(np.isfinite(uv)) else [], "#ff3030", "o", 28.0,
                                         ["expected"])
        else:
            self.wizard.view.set_markers("expected", [])
        here = [(s.u, s.v) for s in self.sightings if s.pan == pan and s.tilt == tilt]
        self.wizard.view.set_markers("sightings", here, "#00e5ff", "+", 18.0)

    def on_click(self, u: float, v: float) -> None:
        lm = self.selected()
        if lm is None:
            self.wizard.show_error("Select the landmark you are clicking in the table first")
            return
        _image, t, pan, tilt = self.wizard.frame
        self.sightings.append(Sighting(lm.name, pan, tilt, float(u), float(v), t=t))
        self._fill_counts()
        self.on_frame(*self.wizard.frame)
        n = sum(s.target == lm.name for s in self.sightings)
        self.wizard.show_info(f"{lm.name}: sighting {n} at ({u:.2f}, {v:.2f}) px")
        self._progress()

    def remove_last(self) -> None:
        lm = self.selected()
        for i in range(len(self.sightings) - 1, -1, -1):
            if lm is None or self.sightings[i].target == lm.name:
                del self.sightings[i]
                break
        self._fill_counts()
        self._progress()

    def remove_outliers(self) -> None:
        """Drop the sightings the last solve flagged, and solve again."""
        if self.adjustment is None or not self.adjustment.outliers:
            self.wizard.show_error("No outliers to remove: Solve first")
            return
        bad = [self.solved[r.index] for r in self.adjustment.outliers]
        self.sightings = [s for s in self.sightings if not any(s is b for b in bad)]
        self._fill_counts()
        self.solve()

    def _progress(self) -> None:
        used = self.used()
        done = sum(any(s.target == lm.name for s in self.sightings) for lm in used)
        self.wizard.set_progress(done / max(1, len(used)), f"{done} of {len(used)} landmarks sighted")

    # ------------------------------------------------------------------ solving
    def fit(self) -> tuple[tuple[str, ...], dict[str, float]]:
        fit = ["heading"]
        priors: dict[str, float] = {}
        if self.fit_level.isChecked():
            fit += ["level_pitch", "level_roll"]
        if self.fit_position.isChecked():
            fit += ["east", "north", "up"]
            s = self.position_sigma.value()
            priors.update(east=s, north=s, up=1.5 * s)  # GNSS height is worse than its plane
        return tuple(fit), priors

    def solve(self) -> Adjustment | None:
        used = self.used()
        names = {lm.name for lm in used}
        start = self.wizard.level_geometry()
        if self.wizard.frame is None:
            self.fail("Heading: no frame yet: aim at a landmark first")
            return None
        cam = self.wizard.camera
        fit, priors = self.fit()
        self.solved = [s for s in self.sightings if s.target in names]
        try:
            res = heading_from_landmarks(
                start, cam, {lm.name: lm.enu for lm in used}, self.solved,
                fit=fit, priors=priors, pixel_sigma=self.pixel_sigma.value(),
                joint_sigma=self.joint_sigma.value() * 1e-3)
        except GeometryError as exc:
            self._fill_residuals(None)
            self.fail(f"Heading: {exc}")
            return None
        self.adjustment = res
        self._fill_residuals(res)
        problem = adjustment_problem(res)
        if res.outliers:
            # Left out of the estimate, but a technician decides: remove them (or sight again).
            flagged = "; ".join(w for w in res.warnings if w.startswith("outlier"))
            problem = (f"{flagged}. Remove the outliers (or sight those landmarks again) and Solve again"
                       + (f"; {problem}" if problem else ""))
        sid = self.wizard.station_id
        geom = res.geometry
        moved = any(n in fit for n in ("east", "north", "up"))
        levelled = "level_pitch" in fit

        sigmas = {"heading": res.heading_sigma}
        if levelled:
            sigmas.update(level_pitch=res.sigma("level_pitch"), level_roll=res.sigma("level_roll"))

        def apply(dep: Deployment) -> Deployment:
            kw = {"heading": geom.heading}
            if moved:
                kw["position"] = geom.position
            if levelled:
                kw.update(level_pitch=geom.level_pitch, level_roll=geom.level_roll)
            return with_geometry(dep, sid, sigmas=sigmas, **kw)

        change = (geom.heading - start.heading + math.pi) % (2 * math.pi) - math.pi
        text = (f"heading {math.degrees(res.heading):.4f}° ± {mrad(res.heading_sigma)} "
                f"(changed by {mrad(change)})\n" + res.summary())
        values = {"heading": res.heading, "heading_sigma": res.heading_sigma}
        for name in fit:
            values[name] = res.value(name)
            values[f"{name}_sigma"] = res.sigma(name)
        self.set_result(StepResult(self.title, text, valid=problem is None, problem=problem, values=values,
                                   apply=apply))
        if problem is None:
            self.wizard.geometry = geom
            self._fill_geometry()
        return res


# ---------------------------------------------------------------------- sun
class SunStep(WizardStep):
    title = "Heading from the sun"
    instructions = "<b>Heading from the sun.</b> Click the centre of the sun's disc after aiming."

    def __init__(self, wizard: "StationingWizard"):
        super().__init__(wizard)
        warning = QtWidgets.QLabel(SOLAR_FILTER_WARNING)
        warning.setObjectName("solar_filter_warning")
        warning.setWordWrap(True)
        warning.setStyleSheet("background: #5a0000; color: #ffffff; font-weight: bold; padding: 8px;")
        self.layout_.addWidget(warning)
        self.filter_fitted = QtWidgets.QCheckBox("A certified solar filter is fitted over the lens")
        self.filter_fitted.setObjectName("filter_fitted")
        self.layout_.addWidget(self.filter_fitted)
        self.auto_centre = QtWidgets.QCheckBox("Centre on the disc automatically near the click")
        self.auto_centre.setChecked(False)
        self.layout_.addWidget(self.auto_centre)
        row = QtWidgets.QHBoxLayout()
        self.aim_button = button("Aim at the sun", "aim_sun")
        self.solve_button = button("Solve", "solve_sun")
        row.addWidget(self.aim_button)
        row.addWidget(self.solve_button)
        self.layout_.addLayout(row)
        self.layout_.addStretch(1)
        self.sightings: list[Sighting] = []
        self.adjustment: Adjustment | None = None
        self.aim_button.clicked.connect(self.aim_sun)
        self.solve_button.clicked.connect(self.solve)

    def _place(self) -> tuple[float, float, float]:
        st = self.wizard.deployment.station(self.wizard.station_id)
        return st.lat, st.lon, st.alt

    def sun_direction(self, t: float) -> np.ndarray:
        """World direction (unit) in which the sun is seen at UTC t (refraction included)."""
        from ols_app.engine.sun import sun_azel

        az, el = sun_azel(t, *self._place())
        el = float(el) + float(sun_refraction(el))
        return local_azel_to_direction(self.wizard.geometry, float(az), el)

    def aim_sun(self) -> None:
        if not self.filter_fitted.isChecked():
            self.wizard.show_error("Not aimed: " + SOLAR_FILTER_WARNING)
            return
        if self.wizard.frame is None and not self.wizard.refresh():
            self.wizard.show_error("Sun: no frame from the station yet")
            return
        t = self.wizard.frame[1]
        try:
            d = self.sun_direction(t)
            near = (self.wizard.frame[2], self.wizard.frame[3])
            a = aim(self.wizard.geometry, self.wizard.camera, direction=d, near=near)
        except GeometryError as exc:
            self.wizard.show_error(f"Sun: {exc}")
            return
        if not a.reachable:
            self.wizard.show_error(f"The sun is out of the unit's reach: {a.reason}")
            return
        access = self.wizard.access
        self.wizard.run_task("aiming at the sun", lambda: access.move_to(a.pan, a.tilt), lambda _r: self._aimed())

    def _aimed(self) -> None:
        image, t, pan, tilt = self.wizard.frame
        uv = world_to_pixel(self.wizard.geometry, self.wizard.camera_for(image), pan, tilt,
                            self.wizard.geometry.position + 1e9 * self.sun_direction(t))
        self.wizard.view.zoom(4.0, (float(uv[0]), float(uv[1])))
        self.wizard.show_info("Click the centre of the sun's disc")

    def on_click(self, u: float, v: float) -> None:
        image, t, pan, tilt = self.wizard.frame
        if self.auto_centre.isChecked():
            radius = 3.0 * 0.0047 * self.wizard.camera_for(image).fx  # three of the disc's radii
            try:
                blob = led_centroid(image, (u, v), radius=max(6.0, radius), min_snr=4.0)
                u, v = blob.u, blob.v
            except OlsError as exc:
                self.wizard.show_error(f"Sun: {exc}")
                return
        self.sightings.append(Sighting("sun", pan, tilt, float(u), float(v), t=t))
        self.wizard.view.set_markers("sun", [(u, v)], "#00e5ff", "+", 18.0)
        self.wizard.show_info(f"sun sighting {len(self.sightings)} at ({u:.2f}, {v:.2f}) px, t {t:.2f} s")

    def solve(self) -> Adjustment | None:
        if not self.sightings:
            self.fail("Sun: no sightings of the sun: aim at it (through a solar filter) and click its centre")
            return None
        lat, lon, alt = self._place()
        try:
            res = heading_from_sun(self.wizard.level_geometry(), self.wizard.camera, self.sightings, lat, lon, alt)
        except GeometryError as exc:
            self.fail(f"Sun: {exc}")
            return None
        self.adjustment = res
        problem = adjustment_problem(res)
        sid, heading, sigma = self.wizard.station_id, res.heading, res.heading_sigma
        self.set_result(StepResult(
            self.title, f"heading {math.degrees(heading):.4f}° ± {mrad(res.heading_sigma)} from the sun\n"
            + res.summary(), valid=problem is None, problem=problem,
            values={"heading": heading, "heading_sigma": res.heading_sigma},
            apply=lambda dep: with_geometry(dep, sid, heading=heading, sigmas={"heading": sigma})))
        if problem is None:
            self.wizard.geometry = res.geometry
        return res


# ---------------------------------------------------------------------- the wizard
class StationingWizard(Wizard):
    """Stationing of ``access``'s station against ``deployment`` (saved into ``path``).

    ``landmarks`` name -> ENU m (default: the deployment's); ``others`` the other
    stations' accesses for mutual sighting (the step is left out without them).
    """

    def __init__(self, access: StationAccess, deployment: Deployment, path=None, *,
                 landmarks: Mapping[str, np.ndarray] | None = None,
                 others: Mapping[str, StationAccess] | None = None, live_hz: float = 4.0, parent=None):
        super().__init__("Stationing", access, deployment, path, live_hz=live_hz, parent=parent)
        lms = landmarks if landmarks is not None else {lm.name: lm.enu for lm in deployment.landmarks}
        self.level_step = self.add_step(LevelStep(self))
        self.landmark_step = self.add_step(LandmarkStep(self, lms))
        self.sun_step = self.add_step(SunStep(self))
        self.mutual_step = None
        if others:
            self.mutual_step = self.add_step(MutualStep(self, {self.station_id: access, **others}))
