"""The rectification wizard (thesis 5.2): how the camera sits on the tilt joint.

Steps (after the level, read from the inclinometer as in stationing), measured with
:mod:`ols_app.engine.rectification` and solved together through the chain
(:func:`~ols_app.engine.rectification.solve_rectification`: with the 40° mount, roll and
azimuth offset each move both the image's roll and its sideways pointing):

a. **Roll** about the optical axis: the live stream blended with its mirror about the
   principal point's column (a level line and its mirror cross in an X until the camera
   is turned right) and the measured angle of the target's level line with the sentence
   saying which way and how far to turn. *Use* writes the roll into the model instead.
b. **Azimuth offset**: the view magnified round the digital crosshair; the technician
   clicks the target cross. The pixel offset is shown as the image angle
   ``atan(offset x pixel size / focal length)``; the model's ``azimuth_offset`` is solved
   through the chain (it is that angle / cos 40° when nothing else is off).
c. **Default elevation** with two rulers: tilt until the crosshair meets two aligned
   marks, record the joint angles, enter the distances and mark heights.

Save writes roll_offset, azimuth_offset and elevation_offset (the joint solution of the
steps measured) with their 1-sigmas (``*_sigma_mrad``) into the station's
``[stations.rectification]``, and the level with its 1-sigmas.
"""
from __future__ import annotations

import math

import numpy as np
from PySide6 import QtWidgets

from ols_app.config.deployment import Deployment
from ols_app.engine.errors import GeometryError
from ols_app.engine.rectification import (
    CrossObservation,
    LineAngle,
    LineObservation,
    RectificationSolution,
    RulerObservation,
    line_alignment_angle,
    mirrored_blend,
    roll_instruction,
    solve_rectification,
)
from ols_app.errors import OlsError
from ols_app.ui.wizards.access import StationAccess
from ols_app.ui.wizards.base import StepResult, Wizard, WizardStep, button, spin, text_label, with_geometry
from ols_app.ui.wizards.level import LevelStep
from ols_app.ui.wizards.live_view import FINE_ZOOM

__all__ = ["RectificationWizard", "RollStep", "AzimuthStep", "ElevationStep"]


def _deg(x: float) -> str:
    return f"{math.degrees(x):+.4f}°"


class RollStep(WizardStep):
    title = "Roll"
    instructions = (
        "<b>Roll about the optical axis.</b> Set up the level-line target square to the camera. The "
        "view shows the stream blended with its mirror: a tilted line becomes an X, a level one stays one "
        "line. Turn the camera on its mount as told until it says <i>Aligned</i>, or <i>Use</i> the "
        "measured line to write the roll into the model."
    )

    def __init__(self, wizard: "RectificationWizard"):
        super().__init__(wizard)
        self.blend = QtWidgets.QCheckBox("Blend with the mirror image")
        self.blend.setObjectName("mirror_blend")
        self.blend.setChecked(True)
        self.layout_.addWidget(self.blend)
        form = QtWidgets.QFormLayout()
        self.distance = spin(30.0, 1.0, 100000.0, 1, 1.0, " m")
        form.addRow("Target distance", self.distance)
        self.layout_.addLayout(form)
        self.instruction = text_label("roll_instruction", 6, "font-size: 13pt; font-weight: bold; color: #ffd400;")
        self.layout_.addWidget(self.instruction)
        self.use_button = button("Use this line", "use_line")
        self.use_button.clicked.connect(self.use)
        self.layout_.addWidget(self.use_button)
        self.layout_.addStretch(1)
        self.line: LineAngle | None = None
        self.line_frame: tuple | None = None
        self.observation: LineObservation | None = None
        self.blend.toggled.connect(lambda _on: self.wizard._show_frame())

    def display(self, image: np.ndarray) -> np.ndarray:
        if not self.blend.isChecked():
            return image
        return mirrored_blend(image, axis_u=self.wizard.camera_for(image).cx)

    def on_frame(self, image, t, pan, tilt) -> None:
        try:
            line = line_alignment_angle(image, orientation="horizontal")
        except OlsError as exc:
            self.line = None
            self.instruction.setText(f"No level line found: {exc}")
            self.wizard.view.set_segments([])
            return
        self.line, self.line_frame = line, (image, t, pan, tilt)
        # The image angle alone, as the technician turns the camera: 0 when aligned.
        self.instruction.setText(f"Line at {math.degrees(line.angle):+.3f}° ± {math.degrees(line.sigma):.3f}°. "
                                 + roll_instruction(line.angle))
        w = image.shape[1]
        half = (w - 1) / 2.0
        dv = math.tan(line.angle) * half  # v falls to the right for a positive (counter-clockwise) angle
        self.wizard.view.set_segments([(0.0, line.offset + dv, w - 1.0, line.offset - dv)])

    def use(self) -> None:
        if self.line is None or self.line_frame is None:
            self.fail("Roll: no level line measured: aim at the line target")
            return
        image, _t, pan, tilt = self.line_frame
        cam = self.wizard.camera_for(image)
        self.observation = LineObservation(pan, tilt, self.line.angle, self.line.sigma,
                                           ((image.shape[1] - 1) / 2.0, self.line.offset), self.distance.value(), cam)
        self.wizard.resolve()


class AzimuthStep(WizardStep):
    title = "Azimuth offset"
    instructions = (
        "<b>Azimuth offset.</b> The cross hangs on the bracket's alignment line, at the distance given. "
        "The view is magnified round the digital crosshair: click the centre of the cross."
    )

    def __init__(self, wizard: "RectificationWizard"):
        super().__init__(wizard)
        form = QtWidgets.QFormLayout()
        self.distance = spin(25.0, 1.0, 100000.0, 2, 0.5, " m")
        self.pixel_sigma = spin(0.15, 0.01, 10.0, 2, 0.05, " px")
        form.addRow("Cross distance", self.distance)
        form.addRow("Click 1-sigma", self.pixel_sigma)
        self.layout_.addLayout(form)
        self.offset_label = text_label("offset_label", 4)
        self.layout_.addWidget(self.offset_label)
        self.layout_.addStretch(1)
        self.observation: CrossObservation | None = None

    def enter(self) -> None:
        if self.wizard.frame is not None:
            cam = self.wizard.camera
            self.wizard.view.zoom(FINE_ZOOM, (cam.cx, cam.cy))

    def on_frame(self, image, t, pan, tilt) -> None:
        ob = self.observation
        self.wizard.view.set_markers("cross", [(ob.u, ob.v)] if ob is not None and ob.pan == pan else [],
                                     "#00e5ff", "x", 16.0)

    def on_click(self, u: float, v: float) -> None:
        image, _t, pan, tilt = self.wizard.frame
        cam = self.wizard.camera_for(image)
        self.observation = CrossObservation(pan, tilt, float(u), float(v), self.pixel_sigma.value(),
                                            self.distance.value(), cam)
        offset = cam.cx - u
        angle = math.atan(offset / cam.fx) if cam.pixel_size is None else \
            math.atan(offset * cam.pixel_size / cam.focal_length)
        side = "left" if offset > 0 else "right"
        self.offset_label.setText(f"cross at ({u:.2f}, {v:.2f}) px, {abs(offset):.2f} px {side} of the crosshair: "
                                  f"atan(offset × pixel size / focal length) = {angle * 1e3:+.3f} mrad in the image "
                                  "(the roll swings the view sideways too; the offsets are solved together)")
        self.on_frame(*self.wizard.frame)
        self.wizard.resolve()


class ElevationStep(WizardStep):
    title = "Default elevation"
    instructions = (
        "<b>Default elevation with two rulers.</b> Stand the two levelled rulers on the surveyed line. "
        "Tilt until the crosshair meets two marks that line up, <i>Record</i> the joint angles and enter "
        "each ruler's horizontal distance and the height of its aligned mark (one datum)."
    )

    def __init__(self, wizard: "RectificationWizard"):
        super().__init__(wizard)
        form = QtWidgets.QFormLayout()
        self.front_d = spin(4.0, 0.1, 1000.0, 3, 0.1, " m")
        self.front_h = spin(0.0, -100.0, 100.0, 4, 0.001, " m")
        self.rear_d = spin(9.0, 0.1, 1000.0, 3, 0.1, " m")
        self.rear_h = spin(0.0, -100.0, 100.0, 4, 0.001, " m")
        self.mark_sigma = spin(0.5, 0.01, 100.0, 2, 0.1, " mm")
        form.addRow("Front ruler distance", self.front_d)
        form.addRow("Front mark height", self.front_h)
        form.addRow("Rear ruler distance", self.rear_d)
        form.addRow("Rear mark height", self.rear_h)
        form.addRow("Mark reading 1-sigma", self.mark_sigma)
        self.layout_.addLayout(form)
        row = QtWidgets.QHBoxLayout()
        self.record_button = button("Record joint angles", "record_angles")
        self.compute_button = button("Compute", "compute_elevation")
        row.addWidget(self.record_button)
        row.addWidget(self.compute_button)
        self.layout_.addLayout(row)
        self.recorded = text_label("recorded_angles", 2)
        self.layout_.addWidget(self.recorded)
        self.layout_.addStretch(1)
        self.angles: tuple[float, float, np.ndarray] | None = None
        self.observation: RulerObservation | None = None
        self.record_button.clicked.connect(self.record)
        self.compute_button.clicked.connect(self.compute)

    def enter(self) -> None:
        self.wizard.view.zoom(1.0)

    def record(self) -> None:
        if self.wizard.frame is None:
            self.wizard.show_error("Default elevation: no frame yet")
            return
        image, _t, pan, tilt = self.wizard.frame
        self.angles = (pan, tilt, image)
        self.recorded.setText(f"recorded pan {math.degrees(pan):+.4f}°, tilt {math.degrees(tilt):+.4f}°")

    def compute(self) -> None:
        if self.angles is None:
            self.fail("Default elevation: record the joint angles with the crosshair on the marks first")
            return
        pan, tilt, image = self.angles
        self.observation = RulerObservation(
            pan, tilt, (self.front_d.value(), self.front_h.value()), (self.rear_d.value(), self.rear_h.value()),
            self.mark_sigma.value() * 1e-3, self.wizard.camera_for(image))
        self.wizard.resolve()


class RectificationWizard(Wizard):
    """Rectification of ``access``'s station (saved into ``path``)."""

    def __init__(self, access: StationAccess, deployment: Deployment, path=None, *, live_hz: float = 4.0,
                 parent=None):
        super().__init__("Rectification", access, deployment, path, live_hz=live_hz, parent=parent)
        # The bracket's mount elevation the targets are set up by: the file's, before any change.
        self.nominal_elevation = self.geometry.elevation_offset
        self.solution: RectificationSolution | None = None
        self.level_step = self.add_step(LevelStep(self))
        self.roll_step = self.add_step(RollStep(self))
        self.azimuth_step = self.add_step(AzimuthStep(self))
        self.elevation_step = self.add_step(ElevationStep(self))

    def resolve(self) -> RectificationSolution | None:
        """Solve every measurement taken so far; each measured step gets the joint result."""
        steps = (self.roll_step, self.azimuth_step, self.elevation_step)
        line, cross, rulers = (s.observation for s in steps)
        start = self.level_geometry()
        try:
            sol = solve_rectification(start, line=line, cross=cross, rulers=rulers,
                                      nominal_elevation=self.nominal_elevation)
        except GeometryError as exc:
            step = self.current if self.current in steps else steps[0]
            step.fail(f"{step.title}: {exc}")
            return None
        self.solution = sol
        self.geometry = sol.apply(self.geometry)
        sid = self.station_id
        mount = sol.elevation_offset - self.nominal_elevation
        text = (f"roll_offset {_deg(sol.roll_offset)} ± {math.degrees(sol.sigma_roll):.4f}° "
                f"({sol.roll_offset * 1e3:+.2f} mrad)\n"
                f"azimuth_offset {sol.azimuth_offset * 1e3:+.3f} ± {sol.sigma_azimuth * 1e3:.3f} mrad\n"
                f"elevation_offset {_deg(sol.elevation_offset)}: {mount * 1e3:+.3f} ± {sol.sigma_elevation * 1e3:.3f} "
                f"mrad from the mount's nominal {math.degrees(self.nominal_elevation):g}°\n"
                f"(solved together through the chain, {sol.iterations} iteration(s); nan: not measured yet)")
        fields = {"roll_offset": (self.roll_step, sol.roll_offset, sol.sigma_roll),
                  "azimuth_offset": (self.azimuth_step, sol.azimuth_offset, sol.sigma_azimuth),
                  "elevation_offset": (self.elevation_step, sol.elevation_offset, sol.sigma_elevation)}
        for name, (step, value, sigma) in fields.items():
            if step.observation is None:
                continue
            # Every measured step writes the joint solution (the others' values moved with it),
            # each offset with its 1-sigma.
            measured = {n: v for n, (s, v, _) in fields.items() if s.observation is not None}
            sigmas = {n: sg for n, (s, _, sg) in fields.items() if s.observation is not None}
            step.set_result(StepResult(step.title, text, values={name: value, f"{name}_sigma": sigma},
                                       apply=lambda dep, kw=measured, sg=sigmas: with_geometry(dep, sid, sigmas=sg,
                                                                                              **kw)))
        measured_n = sum(s.observation is not None for s in steps)
        self.set_progress(measured_n / 3.0, f"{measured_n} of 3 rectification measurements")
        return sol
