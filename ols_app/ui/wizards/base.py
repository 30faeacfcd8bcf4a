"""The frame every deployment wizard shares: steps beside a live view, progress, the result
with its uncertainty, and a Save button that writes the results into the deployment file.

A :class:`Wizard` holds one station (its :class:`~ols_app.ui.wizards.access.StationAccess`)
and a list of :class:`WizardStep` pages. A step measures, computes (in ``engine``) and
hands a :class:`StepResult` to the wizard: its text (values with 1-sigma), whether it
is valid, and how to write it into a deployment: the values together with their 1-sigmas
(:func:`with_geometry`, :func:`with_camera`; a value written without one drops the
sigma the file had for the old value). **Save** reads the deployment file as it
is now, applies every step's result in step order and writes it back atomically; it
refuses, naming the step and the problem, while any step's latest result is invalid,
and when there is nothing to save.

Moves of the unit (and other slow station calls) run on a worker thread so the console
keeps refreshing; :attr:`Wizard.busy` is true meanwhile and the live view pauses.
"""
from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets

from ols_app.config.deployment import Deployment, StationSigmas, load_deployment, save_deployment
from ols_app.engine.camera_model import CameraModel
from ols_app.engine.kinematics import UnitGeometry
from ols_app.errors import OlsError
from ols_app.ui.wizards.access import StationAccess
from ols_app.ui.wizards.live_view import LiveView

__all__ = ["StepResult", "WizardStep", "Wizard", "with_geometry", "with_camera", "text_label", "button", "spin", "mrad"]

_log = logging.getLogger(__name__)
LIVE_HZ = 4.0


@dataclass
class StepResult:
    """What a step found: ``text`` for the technician (values with 1-sigma), ``valid``
    (False: ``problem`` says why, and Save refuses), ``values`` the numbers (SI units) and
    ``apply`` how to write them into a deployment (None: nothing to write)."""

    step: str
    text: str
    valid: bool = True
    problem: str | None = None
    values: dict[str, float] = field(default_factory=dict)
    apply: Callable[[Deployment], Deployment] | None = None


def with_geometry(dep: Deployment, station_id: str, *, sigmas: Mapping[str, float] | None = None,
                  **changes: Any) -> Deployment:
    """``dep`` with fields of one station's geometry changed. A new ``position`` (ENU m)
    also moves the station's lat/lon/alt (what the file stores) and its local north/up.

    ``sigmas`` the 1-sigmas (rad) of changed fields, by the field's name
    (:attr:`StationSigmas.GEOMETRY`); a changed field given none loses the sigma the
    file had: it belonged to the old value."""
    st = dep.station(station_id)
    sigmas = dict(sigmas or {})
    stray = set(sigmas) - (set(changes) & set(StationSigmas.GEOMETRY))
    if stray:
        raise ValueError(f"sigmas {sorted(stray)} are not of changed fields with a 1-sigma "
                         f"(changed: {sorted(changes)}; with a sigma: {', '.join(StationSigmas.GEOMETRY)})")
    geom = st.geometry.replace(**changes)
    kw: dict[str, Any] = {}
    if "position" in changes:
        lat, lon, alt = (float(x) for x in dep.frame.to_geodetic(np.asarray(geom.position, dtype=float)))
        geom = geom.replace(local_to_world=dep.frame.rotation_to_world(lat, lon))
        kw = {"lat": lat, "lon": lon, "alt": alt}
    changed = {name: sigmas.get(name) for name in changes if name in StationSigmas.GEOMETRY}
    return dep.with_station(st.replace(geometry=geom, sigmas=st.sigmas.replace(**changed), **kw))


def with_camera(dep: Deployment, station_id: str, camera: CameraModel, **sigmas: float) -> Deployment:
    """``dep`` with one station's camera model replaced, with the calibration's 1-sigmas
    (px at the camera's resolution) named as in :attr:`StationSigmas.CAMERA`
    (``reprojection_rms``, ``fx``, ``fy``, ``cx``, ``cy``); those not given are dropped."""
    stray = set(sigmas) - set(StationSigmas.CAMERA)
    if stray:
        raise ValueError(f"camera sigmas {sorted(stray)} unknown; expected some of {', '.join(StationSigmas.CAMERA)}")
    st = dep.station(station_id)
    new = st.sigmas.replace(**{name: sigmas.get(name) for name in StationSigmas.CAMERA})
    return dep.with_station(st.replace(camera=camera, sigmas=new))


def button(text: str, name: str) -> QtWidgets.QPushButton:
    """A push button with an object name (tests and style sheets find it by it)."""
    b = QtWidgets.QPushButton(text)
    b.setObjectName(name)
    return b


def spin(value: float, lo: float, hi: float, decimals: int, step: float, suffix: str = "") -> QtWidgets.QDoubleSpinBox:
    """A number entry field with its range, precision, step and unit suffix."""
    s = QtWidgets.QDoubleSpinBox()
    s.setRange(lo, hi)
    s.setDecimals(decimals)
    s.setSingleStep(step)
    s.setValue(value)
    if suffix:
        s.setSuffix(suffix)
    return s


def mrad(x: float) -> str:
    """An angle (rad) as the technician reads it: milliradians, three decimals."""
    return f"{x * 1e3:.3f} mrad"


def text_label(name: str, lines: int = 3, style: str = "") -> QtWidgets.QLabel:
    """A word-wrapped label for changing text, ``lines`` high from the start (a wrapped
    label that starts empty would be laid out with no height and its text clipped)."""
    label = QtWidgets.QLabel("")
    label.setObjectName(name)
    label.setWordWrap(True)
    if style:
        label.setStyleSheet(style)
    label.setMinimumHeight(lines * label.fontMetrics().lineSpacing() + 4)
    label.setAlignment(QtCore.Qt.AlignmentFlag.AlignLeft | QtCore.Qt.AlignmentFlag.AlignTop)
    return label


class WizardStep(QtWidgets.QWidget):
    """One page of a wizard. Subclasses set ``title`` and ``instructions`` and override
    the hooks; they report through :meth:`set_result` and :meth:`fail`."""

    title = "Step"
    instructions = ""

    def __init__(self, wizard: "Wizard"):
        super().__init__()
        self.wizard = wizard
        self.result: StepResult | None = None
        self.setObjectName(f"step_{type(self).__name__}")
        self.layout_ = QtWidgets.QVBoxLayout(self)
        self.layout_.setContentsMargins(6, 6, 6, 6)
        self.instruction_label = QtWidgets.QLabel(self.instructions)
        self.instruction_label.setWordWrap(True)
        self.instruction_label.setTextFormat(QtCore.Qt.TextFormat.RichText)
        self.layout_.addWidget(self.instruction_label)

    # ------------------------------------------------------------------ hooks
    def enter(self) -> None:
        """The step is shown."""

    def display(self, image: np.ndarray) -> np.ndarray:
        """What the live view shows of a frame (default: the frame)."""
        return image

    def on_frame(self, image: np.ndarray, t: float, pan: float, tilt: float) -> None:
        """A new frame is on show (update overlays)."""

    def on_click(self, u: float, v: float) -> None:
        """The technician clicked image pixel (u, v)."""

    def source(self) -> StationAccess:
        """The station whose frames the live view shows (default: the wizard's)."""
        return self.wizard.access

    def sensor_camera(self) -> CameraModel:
        """The sensor-resolution camera model of :meth:`source` (default: the wizard's station)."""
        return self.wizard.station_camera

    # ------------------------------------------------------------------ reporting
    def set_result(self, result: StepResult) -> None:
        self.result = result
        self.wizard.step_changed(self)
        self.wizard.show_result(result)
        if not result.valid:
            self.wizard.show_error(result.problem or result.text)

    def fail(self, problem: str) -> None:
        """The step's computation failed: nothing of it can be saved until it is redone."""
        self.set_result(StepResult(self.title, problem, valid=False, problem=problem))

    def clear_result(self) -> None:
        self.result = None
        self.wizard.step_changed(self)


class Wizard(QtWidgets.QDialog):
    """A deployment wizard for one station: steps, live view, progress, result, Save.

    ``deployment`` is what the console believes; ``path`` the file Save writes into
    (default: the deployment's own file). ``live_hz`` how often the live view asks the
    station for a frame (0: only on :meth:`refresh`, as tests do).
    """

    saved = QtCore.Signal(str)
    _task_done = QtCore.Signal(int, object, object)

    def __init__(self, title: str, access: StationAccess, deployment: Deployment,
                 path: str | Path | None = None, *, live_hz: float = LIVE_HZ,
                 parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        self.setObjectName(f"wizard_{type(self).__name__}")
        self.setWindowTitle(f"{title} — station {access.station_id}")
        self.setModal(False)
        self.access = access
        self.station_id = access.station_id
        self.deployment = deployment
        self.path = Path(path) if path is not None else deployment.path
        station = deployment.station(self.station_id)  # ConfigError for an unknown id
        self.geometry: UnitGeometry = station.geometry  # the working model, updated by the steps
        self.station_camera: CameraModel = station.camera  # sensor-resolution model
        self.frame: tuple[np.ndarray, float, float, float] | None = None
        self.steps: list[WizardStep] = []
        self.level_step: WizardStep | None = None  # a step whose result carries level_pitch/level_roll
        self._tasks: dict[int, Callable[[Any], None]] = {}
        self._task_id = 0
        self.busy = False
        self.last_saved: Path | None = None

        self.step_list = QtWidgets.QListWidget()
        self.step_list.setObjectName("step_list")
        self.step_list.setMaximumWidth(220)
        self.step_list.setMinimumWidth(150)
        self.step_list.currentRowChanged.connect(self._on_row)
        self.view = LiveView()
        self.view.clicked.connect(self._on_click)
        self._caption = ""
        self.view.zoomed.connect(self._update_caption)
        self.pages = QtWidgets.QStackedWidget()
        self.pages.setMinimumWidth(360)
        self.progress = QtWidgets.QProgressBar()
        self.progress.setObjectName("progress")
        self.progress.setRange(0, 1000)
        self.progress.setFormat("")
        self.result_box = QtWidgets.QPlainTextEdit()
        self.result_box.setObjectName("result_box")
        self.result_box.setReadOnly(True)
        self.result_box.setMaximumHeight(130)
        self.result_box.setStyleSheet("font-family: monospace; font-size: 9pt;")
        self.message = QtWidgets.QLabel("")
        self.message.setObjectName("message")
        self.message.setWordWrap(True)
        self.message.setMinimumHeight(2 * self.message.fontMetrics().lineSpacing() + 4)
        self.back_button = QtWidgets.QPushButton("◀ Back")
        self.next_button = QtWidgets.QPushButton("Next ▶")
        self.save_button = QtWidgets.QPushButton("Save into deployment")
        self.save_button.setObjectName("save_button")
        self.close_button = QtWidgets.QPushButton("Close")
        self.back_button.clicked.connect(lambda: self.go_to(self.pages.currentIndex() - 1))
        self.next_button.clicked.connect(lambda: self.go_to(self.pages.currentIndex() + 1))
        self.save_button.clicked.connect(self.save)
        self.close_button.clicked.connect(self.close)

        centre = QtWidgets.QSplitter(QtCore.Qt.Orientation.Horizontal)
        centre.addWidget(self.step_list)
        centre.addWidget(self.view)
        scroll = QtWidgets.QScrollArea()
        scroll.setWidgetResizable(True)
        scroll.setWidget(self.pages)
        centre.addWidget(scroll)
        centre.setStretchFactor(1, 1)
        centre.setSizes([170, 860, 470])
        scroll.setMinimumWidth(440)
        buttons = QtWidgets.QHBoxLayout()
        buttons.addWidget(self.back_button)
        buttons.addWidget(self.next_button)
        buttons.addStretch(1)
        buttons.addWidget(self.save_button)
        buttons.addWidget(self.close_button)
        layout = QtWidgets.QVBoxLayout(self)
        layout.addWidget(centre, 1)
        layout.addWidget(self.progress)
        layout.addWidget(self.message)
        layout.addWidget(self.result_box)
        layout.addLayout(buttons)
        self.resize(1500, 900)

        self._task_done.connect(self._on_task_done)
        self.timer = QtCore.QTimer(self)
        self.timer.timeout.connect(self.refresh)
        if live_hz > 0:
            self.timer.start(max(50, round(1000.0 / live_hz)))

    # ------------------------------------------------------------------ steps
    def add_step(self, step: WizardStep) -> WizardStep:
        self.steps.append(step)
        self.pages.addWidget(step)
        self.step_list.addItem(step.title)
        if len(self.steps) == 1:
            self.step_list.setCurrentRow(0)
        return step

    @property
    def current(self) -> WizardStep | None:
        i = self.pages.currentIndex()
        return self.steps[i] if 0 <= i < len(self.steps) else None

    def go_to(self, index: int | WizardStep) -> None:
        if isinstance(index, WizardStep):
            index = self.steps.index(index)
        if 0 <= index < len(self.steps):
            self.step_list.setCurrentRow(index)

    def _on_row(self, row: int) -> None:
        if not 0 <= row < len(self.steps):
            return
        self.pages.setCurrentIndex(row)
        self.back_button.setEnabled(row > 0)
        self.next_button.setEnabled(row < len(self.steps) - 1)
        step = self.steps[row]
        self.message.setText("")
        self.progress.setValue(0)
        self.progress.setFormat("")
        self.result_box.setPlainText(step.result.text if step.result is not None else "")
        self.view.clear_overlays()
        self.view.zoom(1.0)
        step.enter()
        self._show_frame()

    def step_changed(self, step: WizardStep) -> None:
        """A step's result changed: mark it in the list (✓ valid, ✗ invalid)."""
        i = self.steps.index(step)
        mark = "" if step.result is None else ("✓ " if step.result.valid else "✗ ")
        self.step_list.item(i).setText(mark + step.title)

    # ------------------------------------------------------------------ models
    def level_geometry(self) -> UnitGeometry:
        """The deployment's geometry with the level step's result (when written into the model):
        where every later computation starts."""
        g = self.deployment.station(self.station_id).geometry
        r = self.level_step.result if self.level_step is not None else None
        if r is not None and r.valid and r.apply is not None:
            g = g.replace(level_pitch=r.values["level_pitch"], level_roll=r.values["level_roll"])
        return g

    def update_model(self) -> None:
        """The level changed: aim with it from now on (keeping what other steps found)."""
        g = self.level_geometry()
        self.geometry = self.geometry.replace(level_pitch=g.level_pitch, level_roll=g.level_roll)

    def camera_for(self, image: np.ndarray, camera: CameraModel | None = None) -> CameraModel:
        """The camera model (default: the shown step's source's) at the resolution of
        ``image`` (previews are scaled)."""
        cam = camera if camera is not None else (self.current.sensor_camera() if self.current else self.station_camera)
        w = image.shape[1]
        return cam if w == cam.width else cam.scaled(w / cam.width)

    @property
    def camera(self) -> CameraModel:
        """The camera model of the frame on show (the sensor's when there is none yet)."""
        return self.station_camera if self.frame is None else self.camera_for(self.frame[0])

    # ------------------------------------------------------------------ live view
    def refresh(self) -> bool:
        """Take the newest frame from the station and show it; False when there is none."""
        if self.busy:
            return False
        source = self.current.source() if self.current is not None else self.access
        try:
            self.frame = source.frame()
        except OlsError as exc:
            self.view.caption.setText(f"no frame: {exc}")
            return False
        self._show_frame()
        return True

    def _show_frame(self) -> None:
        step = self.current
        if self.frame is None or step is None:
            return
        image, t, pan, tilt = self.frame
        try:
            shown = step.display(image)
        except OlsError as exc:
            shown = image
            self.view.caption.setText(str(exc))
        self.view.set_image(shown)
        cam = self.camera_for(image)
        self.view.set_crosshair(cam.cx, cam.cy)
        self._caption = (f"t {t:.2f} s   pan {math.degrees(pan):+.4f}°   tilt {math.degrees(tilt):+.4f}°"
                         f"   {image.shape[1]}x{image.shape[0]} px")
        self._update_caption()
        step.on_frame(image, t, pan, tilt)

    def _update_caption(self, *_args) -> None:
        self.view.caption.setText(f"{self._caption}   zoom x{self.view.zoom_factor:g}")

    def _on_click(self, u: float, v: float) -> None:
        step = self.current
        if step is not None and self.frame is not None and not self.busy:
            step.on_click(u, v)

    # ------------------------------------------------------------------ slow calls
    def run_task(self, what: str, work: Callable[[], Any], done: Callable[[Any], None] | None = None) -> bool:
        """Run ``work`` on a worker thread (a move of the unit); ``done(result)`` on the GUI
        thread afterwards, or the error shown. False when another task is running."""
        if self.busy:
            self.show_error(f"{what}: wait until the station has finished the last request")
            return False
        self.busy = True
        self._task_id += 1
        tid = self._task_id
        self._tasks[tid] = done or (lambda _r: None)
        self.message.setStyleSheet("")
        self.message.setText(f"{what} …")

        def run() -> None:
            try:
                result, error = work(), None
            except Exception as exc:  # noqa: BLE001 - shown to the technician, never a crash
                result, error = None, exc
            self._task_done.emit(tid, result, error)

        threading.Thread(target=run, name=f"wizard-{what}", daemon=True).start()
        return True

    def _on_task_done(self, tid: int, result: Any, error: Any) -> None:
        done = self._tasks.pop(tid, None)
        self.busy = False
        if error is not None:
            if not isinstance(error, OlsError):
                _log.error("wizard task failed", exc_info=error)
            self.show_error(str(error))
            return
        self.message.setText("")
        self.refresh()
        if done is not None:
            try:
                done(result)
            except OlsError as exc:
                self.show_error(str(exc))

    # ------------------------------------------------------------------ messages
    def show_error(self, text: str) -> None:
        self.message.setStyleSheet("color: #ff6b6b; font-weight: bold;")
        self.message.setText(text)

    def show_info(self, text: str) -> None:
        self.message.setStyleSheet("color: #8fd18f;")
        self.message.setText(text)

    def show_result(self, result: StepResult) -> None:
        self.result_box.setPlainText(result.text)
        self.show_info(f"{result.step}: done")

    def set_progress(self, fraction: float, text: str = "") -> None:
        self.progress.setValue(round(1000 * min(1.0, max(0.0, fraction))))
        self.progress.setFormat(text)

    # ------------------------------------------------------------------ saving
    def save(self) -> Path | None:
        """Write every step's result into the deployment file; None (and a message) when not."""
        failed = [s for s in self.steps if s.result is not None and not s.result.valid]
        if failed:
            s = failed[0]
            self.show_error(f"Not saved: {s.title}: {s.result.problem}")
            return None
        results = [s.result for s in self.steps if s.result is not None and s.result.apply is not None]
        if not results:
            self.show_error("Not saved: no step has a result yet")
            return None
        if self.path is None:
            self.show_error("Not saved: this deployment has no file to save into")
            return None
        try:
            dep = load_deployment(self.path)  # the file as it is now: other edits stay
            for r in results:
                dep = r.apply(dep)
            save_deployment(dep, self.path)
            self.deployment = load_deployment(self.path)
        except OlsError as exc:
            self.show_error(f"Not saved: {exc}")
            return None
        self.last_saved = self.path
        self.show_info(f"Saved into {self.path}: " + ", ".join(r.step for r in results))
        self.saved.emit(str(self.path))
        return self.path

    def closeEvent(self, event: QtGui.QCloseEvent) -> None:  # noqa: N802
        self.timer.stop()
        super().closeEvent(event)
