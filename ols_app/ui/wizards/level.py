"""The level step both the stationing and the rectification wizard start with: many
inclinometer readings -> the base plate's level (pitch, roll) with 1-sigma
(:func:`ols_app.engine.stationing.level_from_inclinometer`), written into the model (and on
Save into the file, with its 1-sigmas), and
which tripod leg to lengthen by how much (:func:`~ols_app.engine.stationing.level_guidance`).
"""
from __future__ import annotations

from PySide6 import QtWidgets

from ols_app.engine.errors import GeometryError
from ols_app.engine.stationing import level_from_inclinometer
from ols_app.ui.wizards.base import StepResult, Wizard, WizardStep, button, mrad, spin, text_label, with_geometry

__all__ = ["LevelStep"]


class LevelStep(WizardStep):
    title = "Level"
    instructions = (
        "<b>Level the base plate.</b> Keep the tripod still and read the inclinometer: the mean of "
        "many readings is the level, with its 1-sigma. Write it into the model, or lengthen the legs "
        "as told and read again."
    )

    def __init__(self, wizard: Wizard):
        super().__init__(wizard)
        form = QtWidgets.QFormLayout()
        self.samples = QtWidgets.QSpinBox()
        self.samples.setRange(3, 1000)
        self.samples.setValue(20)
        self.leg_spacing = spin(0.9, 0.05, 5.0, 2, 0.05, " m")
        self.into_model = QtWidgets.QCheckBox("Write the level into the model")
        self.into_model.setChecked(True)
        form.addRow("Readings", self.samples)
        form.addRow("Distance between feet", self.leg_spacing)
        self.layout_.addLayout(form)
        self.layout_.addWidget(self.into_model)
        self.read_button = button("Read inclinometer", "read_level")
        self.read_button.clicked.connect(self.read)
        self.layout_.addWidget(self.read_button)
        self.guidance = text_label("level_guidance", 3)
        self.layout_.addWidget(self.guidance)
        self.layout_.addStretch(1)
        self.level = None

    def read(self) -> None:
        n = self.samples.value()
        self.wizard.run_task(f"reading {n} inclinometer values",
                             lambda: self.wizard.access.inclinometer_samples(n), self._done)

    def _done(self, samples) -> None:
        try:
            lvl = level_from_inclinometer(samples, sensor_sigma=self.wizard.deployment.options.level_sigma)
            guide = lvl.guidance(self.leg_spacing.value())
        except GeometryError as exc:
            self.fail(f"Level: {exc}")
            return
        self.level = lvl
        self.guidance.setText(guide.text)
        sid = self.wizard.station_id
        into = self.into_model.isChecked()
        text = (f"level pitch {mrad(lvl.level_pitch)} ± {mrad(lvl.sigma_pitch)}, "
                f"roll {mrad(lvl.level_roll)} ± {mrad(lvl.sigma_roll)}  (tilt {mrad(lvl.tilt)}, "
                f"{lvl.n} readings, spread {mrad(lvl.spread_pitch)} / {mrad(lvl.spread_roll)})\n{guide.text}")
        if into:
            text += "\nwritten into the model"
        sigmas = {"level_pitch": lvl.sigma_pitch, "level_roll": lvl.sigma_roll}
        apply = (lambda dep: with_geometry(dep, sid, level_pitch=lvl.level_pitch, level_roll=lvl.level_roll,
                                           sigmas=sigmas)) if into else None
        self.set_result(StepResult(self.title, text, values={"level_pitch": lvl.level_pitch,
                                                             "level_roll": lvl.level_roll,
                                                             "sigma_pitch": lvl.sigma_pitch,
                                                             "sigma_roll": lvl.sigma_roll}, apply=apply))
        self.wizard.update_model()
        self.wizard.set_progress(1.0, "level read")
