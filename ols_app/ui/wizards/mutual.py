"""Mutual sighting (thesis 5.1.2): every station aims at every other station's LED target,
the blob is centred automatically (:func:`ols_app.engine.stationing.led_centroid`), and
one adjustment (:func:`~ols_app.engine.stationing.mutual_adjustment`) gives every
station's heading. A step of the stationing wizard when it has the other stations too.
Save writes every station's heading, and the level read here, with their 1-sigmas.
"""
from __future__ import annotations

from collections.abc import Mapping

from PySide6 import QtCore, QtWidgets

from ols_app.config.deployment import Deployment
from ols_app.engine.camera_model import CameraModel
from ols_app.engine.errors import GeometryError
from ols_app.engine.kinematics import UnitGeometry, aim, world_to_pixel
from ols_app.engine.stationing import (
    DEFAULT_LED_OFFSET,
    Adjustment,
    LevelResult,
    Sighting,
    led_centroid,
    led_position,
    level_from_inclinometer,
    mutual_adjustment,
)
from ols_app.errors import OlsError
from ols_app.ui.wizards.access import StationAccess
from ols_app.ui.wizards.base import StepResult, Wizard, WizardStep, button, mrad, spin, with_geometry

__all__ = ["MutualStep"]

_BAD_WARNINGS = ("too few sightings remain", "do not fit the model")


def adjustment_problem(res: Adjustment) -> str | None:
    """Why an adjustment must not be saved: an outlier that could not be rejected, a bad fit."""
    bad = [w for w in res.warnings if any(k in w for k in _BAD_WARNINGS)]
    return "; ".join(bad) if bad else None


class MutualStep(WizardStep):
    title = "Mutual sighting"
    instructions = (
        "<b>Mutual sighting.</b> Read every station's level, then let each station aim at every other "
        "station's LED: the LED's blob is centred automatically (click near it to centre again). "
        "<i>Adjust</i> gives every station's heading in one adjustment."
    )

    def __init__(self, wizard: Wizard, accesses: Mapping[str, StationAccess]):
        super().__init__(wizard)
        self.accesses = dict(accesses)
        ids = list(self.accesses)
        self.pairs = [(o, t) for o in ids for t in ids if o != t]
        self.sightings: dict[tuple[str, str], Sighting] = {}
        self.frames: dict[str, tuple] = {}
        self.levels: dict[str, LevelResult] = {}
        self.adjustment: Adjustment | None = None
        self.table = QtWidgets.QTableWidget(len(self.pairs), 3)
        self.table.setObjectName("pair_table")
        self.table.setHorizontalHeaderLabels(("Observer → LED", "Centre (px)", "Miss right/up (mrad)"))
        self.table.setSelectionBehavior(QtWidgets.QAbstractItemView.SelectionBehavior.SelectRows)
        self.table.setSelectionMode(QtWidgets.QAbstractItemView.SelectionMode.SingleSelection)
        self.table.verticalHeader().setVisible(False)
        for i, (o, t) in enumerate(self.pairs):
            for j, text in enumerate((f"{o} → {t}", "", "")):
                item = QtWidgets.QTableWidgetItem(text)
                item.setFlags(QtCore.Qt.ItemFlag.ItemIsEnabled | QtCore.Qt.ItemFlag.ItemIsSelectable)
                self.table.setItem(i, j, item)
        self.table.resizeColumnsToContents()
        self.table.setMinimumHeight(220)
        self.layout_.addWidget(self.table)
        row = QtWidgets.QHBoxLayout()
        self.level_button = button("Read all levels", "read_levels")
        self.sight_button = button("Sight all LEDs", "sight_all")
        self.outlier_button = button("Remove outliers", "remove_mutual_outliers")
        self.solve_button = button("Adjust", "solve_mutual")
        for b in (self.level_button, self.sight_button, self.outlier_button, self.solve_button):
            row.addWidget(b)
        self.layout_.addLayout(row)
        form = QtWidgets.QFormLayout()
        self.pixel_sigma = spin(wizard.deployment.options.pixel_sigma_px, 0.05, 20.0, 2, 0.05, " px")
        self.joint_sigma = spin(0.0, 0.0, 10.0, 3, 0.01, " mrad")
        form.addRow("Centroid noise", self.pixel_sigma)
        form.addRow("PTU angle noise", self.joint_sigma)
        self.layout_.addLayout(form)
        self.layout_.addStretch(1)
        self.level_button.clicked.connect(self.read_levels)
        self.sight_button.clicked.connect(self.sight_all)
        self.outlier_button.clicked.connect(self.remove_outliers)
        self.solve_button.clicked.connect(self.solve)
        self.table.itemSelectionChanged.connect(self._show_selected)
        self.radius_px = 40.0  # search radius at full resolution: field errors move the LED tens of px

    # ------------------------------------------------------------------ models
    def geometry_of(self, sid: str) -> UnitGeometry:
        """A station's start: the file's geometry with the level read here (or in the level step)."""
        g = self.wizard.level_geometry() if sid == self.wizard.station_id else \
            self.wizard.deployment.station(sid).geometry
        if sid in self.levels:
            g = self.levels[sid].apply(g)
        return g

    def camera_of(self, sid: str) -> CameraModel:
        return self.wizard.station_camera if sid == self.wizard.station_id else \
            self.wizard.deployment.station(sid).camera

    def selected_pair(self) -> tuple[str, str] | None:
        rows = self.table.selectionModel().selectedRows()
        return self.pairs[rows[0].row()] if rows else None

    def source(self) -> StationAccess:
        pair = self.selected_pair()
        return self.accesses[pair[0]] if pair else self.wizard.access

    def sensor_camera(self) -> CameraModel:
        pair = self.selected_pair()
        return self.camera_of(pair[0]) if pair else self.wizard.station_camera

    # ------------------------------------------------------------------ work
    def read_levels(self) -> None:
        level_sigma = self.wizard.deployment.options.level_sigma

        def work():
            return {sid: level_from_inclinometer(acc.inclinometer_samples(20), sensor_sigma=level_sigma)
                    for sid, acc in self.accesses.items()}

        self.wizard.run_task("reading every station's level", work, self._levels_done)

    def _levels_done(self, levels) -> None:
        self.levels.update(levels)
        self.wizard.show_info("levels (pitch/roll): " + ", ".join(
            f"{s} {mrad(lv.level_pitch)} ± {mrad(lv.sigma_pitch)} / {mrad(lv.level_roll)} ± {mrad(lv.sigma_roll)}"
            for s, lv in levels.items()))

    def _sight(self, observer: str, target: str) -> tuple[Sighting | None, str, tuple]:
        """Aim ``observer`` at ``target``'s LED and centre the blob (worker thread)."""
        acc = self.accesses[observer]
        geom = self.geometry_of(observer)
        led = led_position(self.geometry_of(target), DEFAULT_LED_OFFSET)
        cam = self.camera_of(observer)
        a = aim(geom, cam, point=led)
        if not a.reachable:
            return None, f"out of reach: {a.reason}", ()
        acc.move_to(a.pan, a.tilt)
        frame = acc.frame()
        image, t, pan, tilt = frame
        cam_i = self.wizard.camera_for(image, cam)
        near = world_to_pixel(geom, cam_i, pan, tilt, led)
        try:
            blob = led_centroid(image, near, radius=self.radius_px * image.shape[1] / cam.width, min_snr=4.0)
        except OlsError as exc:
            return None, f"not centred: {exc}", frame
        return Sighting(target, pan, tilt, blob.u, blob.v, t=t, observer=observer), "", frame

    def sight_all(self) -> None:
        def work():
            return [(pair, *self._sight(*pair)) for pair in self.pairs]

        self.wizard.run_task("sighting every LED", work, self._sighted)

    def _sighted(self, results) -> None:
        failures = []
        for pair, sighting, why, frame in results:
            i = self.pairs.index(pair)
            if frame:
                self.frames[pair[0] + ">" + pair[1]] = frame
            if sighting is None:
                self.sightings.pop(pair, None)
                self.table.item(i, 1).setText(why)
                failures.append(f"{pair[0]} → {pair[1]}: {why}")
            else:
                self.sightings[pair] = sighting
                self.table.item(i, 1).setText(f"{sighting.u:.2f}, {sighting.v:.2f}")
        self.wizard.set_progress(len(self.sightings) / max(1, len(self.pairs)),
                                 f"{len(self.sightings)} of {len(self.pairs)} LEDs centred")
        if failures:
            self.wizard.show_error("; ".join(failures))
        if self.pairs and self.selected_pair() is None:
            self.table.selectRow(0)
        self._show_selected()

    def _show_selected(self) -> None:
        pair = self.selected_pair()
        if pair is None:
            return
        frame = self.frames.get(pair[0] + ">" + pair[1])
        if frame:
            self.wizard.frame = frame
            self.wizard._show_frame()

    def on_frame(self, image, t, pan, tilt) -> None:
        pair = self.selected_pair()
        s = self.sightings.get(pair) if pair else None
        self.wizard.view.set_markers("led", [(s.u, s.v)] if s is not None and s.pan == pan else [], "#00e5ff", "+", 18)

    def on_click(self, u: float, v: float) -> None:
        pair = self.selected_pair()
        if pair is None:
            return
        image, t, pan, tilt = self.wizard.frame
        try:
            blob = led_centroid(image, (u, v), radius=self.radius_px * image.shape[1] / self.camera_of(pair[0]).width,
                                min_snr=4.0)
        except OlsError as exc:
            self.wizard.show_error(f"{pair[0]} → {pair[1]}: {exc}")
            return
        self.sightings[pair] = Sighting(pair[1], pan, tilt, blob.u, blob.v, t=t, observer=pair[0])
        self.table.item(self.pairs.index(pair), 1).setText(f"{blob.u:.2f}, {blob.v:.2f}")
        self.on_frame(image, t, pan, tilt)

    def remove_outliers(self) -> None:
        """Drop the sightings the last adjustment flagged, and adjust again."""
        if self.adjustment is None or not self.adjustment.outliers:
            self.wizard.show_error("No outliers to remove: Adjust first")
            return
        for r in self.adjustment.outliers:
            self.sightings.pop((r.observer, r.target), None)
            self.table.item(self.pairs.index((r.observer, r.target)), 1).setText("removed")
        self.solve()

    def solve(self) -> Adjustment | None:
        ids = list(self.accesses)
        starts = {sid: self.geometry_of(sid) for sid in ids}
        cams = {}
        for sid in ids:
            frame = next((f for k, f in self.frames.items() if k.startswith(sid + ">")), None)
            cams[sid] = self.wizard.camera_for(frame[0], self.camera_of(sid)) if frame else self.camera_of(sid)
        try:
            res = mutual_adjustment(starts, cams, list(self.sightings.values()), fit_level=False,
                                    led_offsets=DEFAULT_LED_OFFSET, pixel_sigma=self.pixel_sigma.value(),
                                    joint_sigma=self.joint_sigma.value() * 1e-3)
        except GeometryError as exc:
            self.fail(f"Mutual sighting: {exc}")
            return None
        self.adjustment = res
        for r in res.residuals:
            i = self.pairs.index((r.observer, r.target))
            flag = "  OUTLIER" if r.outlier else ""
            self.table.item(i, 2).setText(f"{r.horizontal * 1e3:+.3f} / {r.vertical * 1e3:+.3f}{flag}")
        problem = adjustment_problem(res)
        if res.outliers:
            flagged = "; ".join(w for w in res.warnings if w.startswith("outlier"))
            problem = (f"{flagged}. Sight those LEDs again (select the pair, click the LED) or remove the "
                       "outliers, and Adjust again" + (f"; {problem}" if problem else ""))
        headings = {sid: res.value("heading", sid) for sid in ids if "heading" in res.estimates.get(sid, {})}
        heading_sigmas = {sid: res.sigma("heading", sid) for sid in headings}
        levels = dict(self.levels)

        def apply(dep: Deployment) -> Deployment:
            for sid, h in headings.items():
                kw = {"heading": h}
                sigmas = {"heading": heading_sigmas[sid]}
                if sid in levels:
                    lv = levels[sid]
                    kw.update(level_pitch=lv.level_pitch, level_roll=lv.level_roll)
                    sigmas.update(level_pitch=lv.sigma_pitch, level_roll=lv.sigma_roll)
                dep = with_geometry(dep, sid, sigmas=sigmas, **kw)
            return dep

        values = {f"heading_{sid}": h for sid, h in headings.items()}
        values.update({f"heading_sigma_{sid}": s for sid, s in heading_sigmas.items()})
        self.set_result(StepResult(self.title, res.summary(), valid=problem is None, problem=problem,
                                   values=values, apply=apply))
        return res
