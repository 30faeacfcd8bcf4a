"""The intrinsic calibration wizard: a chessboard or ChArUco board shown to the camera.

Views come from the live stream (*Capture*) or from image files; each is searched for
the board by :class:`ols_app.engine.calibration.CalibrationSession`, whose coverage grid
is shaded over the live view (green: cells the corners have reached, red: not yet) so
the technician knows where to hold the board next. *Calibrate* gives the camera model
with the RMS reprojection error, each view's error and the 1-sigmas of fx, fy, cx, cy.
Save writes the model, at the station camera's own resolution (previews and binned
images are scaled back), into the station's ``[stations.camera]`` with its 1-sigmas and
the reprojection rms in the station's pixels (``fx_sigma_px``, ..., ``reprojection_rms_px``).
"""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
from PySide6 import QtWidgets

from ols_app.config.deployment import Deployment
from ols_app.engine.calibration import (
    MIN_VIEWS,
    RECOMMENDED_VIEWS,
    TARGET_COVERAGE,
    CalibrationResult,
    CalibrationSession,
    CharucoSpec,
    ChessboardSpec,
)
from ols_app.engine.camera_model import CameraModel
from ols_app.engine.errors import GeometryError
from ols_app.errors import OlsError
from ols_app.ui.wizards.access import StationAccess
from ols_app.ui.wizards.base import StepResult, Wizard, WizardStep, button, spin, with_camera

__all__ = ["CalibrationWizard", "BoardStep", "MAX_RMS_PX"]

#: A calibration whose reprojection RMS exceeds this (px) is not saved.
MAX_RMS_PX = 1.0
DISTORTIONS = ("k1k2p1p2", "radial2", "none", "k1k2p1p2k3")
DICTIONARIES = ("DICT_4X4_50", "DICT_5X5_100", "DICT_6X6_250")


class BoardStep(WizardStep):
    title = "Board views"
    instructions = (
        "<b>Intrinsic calibration.</b> Describe the printed board, then show it to the camera in many "
        f"places and tilts and <i>Capture</i> (or add image files). Fill the grid: green cells have "
        f"seen corners. {MIN_VIEWS} views at least, {RECOMMENDED_VIEWS} covering "
        f"{TARGET_COVERAGE:.0%} of the image recommended. Then <i>Calibrate</i>."
    )

    def __init__(self, wizard: "CalibrationWizard", board: ChessboardSpec | CharucoSpec | None):
        super().__init__(wizard)
        form = QtWidgets.QFormLayout()
        self.kind = QtWidgets.QComboBox()
        self.kind.addItems(("Chessboard", "ChArUco"))
        self.cols = QtWidgets.QSpinBox()
        self.cols.setRange(3, 100)
        self.rows = QtWidgets.QSpinBox()
        self.rows.setRange(3, 100)
        self.square = spin(30.0, 1.0, 1000.0, 2, 1.0, " mm")
        self.marker = spin(22.0, 1.0, 1000.0, 2, 1.0, " mm")
        self.dictionary = QtWidgets.QComboBox()
        self.dictionary.addItems(DICTIONARIES)
        self.distortion = QtWidgets.QComboBox()
        self.distortion.addItems(DISTORTIONS)
        form.addRow("Board", self.kind)
        form.addRow("Columns (chessboard: inner corners)", self.cols)
        form.addRow("Rows (chessboard: inner corners)", self.rows)
        form.addRow("Square", self.square)
        form.addRow("ChArUco marker", self.marker)
        form.addRow("ArUco dictionary", self.dictionary)
        form.addRow("Distortion model", self.distortion)
        self.layout_.addLayout(form)
        self.kind.currentTextChanged.connect(self._kind_changed)
        self.set_board(board or ChessboardSpec(9, 6, 0.03))
        self._kind_changed(self.kind.currentText())
        row = QtWidgets.QHBoxLayout()
        self.new_button = button("New session", "new_session")
        self.capture_button = button("Capture live frame", "capture")
        self.files_button = button("Add image files…", "add_files")
        row.addWidget(self.new_button)
        row.addWidget(self.capture_button)
        row.addWidget(self.files_button)
        self.layout_.addLayout(row)
        row2 = QtWidgets.QHBoxLayout()
        self.remove_button = button("Remove worst view", "remove_worst")
        self.calibrate_button = button("Calibrate", "calibrate")
        row2.addWidget(self.remove_button)
        row2.addWidget(self.calibrate_button)
        self.layout_.addLayout(row2)
        self.views = QtWidgets.QListWidget()
        self.views.setObjectName("view_list")
        self.views.setMinimumHeight(160)
        self.layout_.addWidget(self.views)
        self.new_button.clicked.connect(self.new_session)
        self.capture_button.clicked.connect(self.capture)
        self.files_button.clicked.connect(self.ask_files)
        self.remove_button.clicked.connect(self.remove_worst)
        self.calibrate_button.clicked.connect(self.calibrate)
        self.session: CalibrationSession | None = None
        self.calibration: CalibrationResult | None = None
        self.last_corners = np.zeros((0, 2))
        self._last_image: np.ndarray | None = None

    # ------------------------------------------------------------------ board
    def set_board(self, board: ChessboardSpec | CharucoSpec) -> None:
        """Fill the form from a board description."""
        if isinstance(board, CharucoSpec):
            self.kind.setCurrentText("ChArUco")
            self.cols.setValue(board.squares_x)
            self.rows.setValue(board.squares_y)
            self.marker.setValue(board.marker * 1e3)
            self.dictionary.setCurrentText(board.dictionary)
        else:
            self.kind.setCurrentText("Chessboard")
            self.cols.setValue(board.cols)
            self.rows.setValue(board.rows)
        self.square.setValue(board.square * 1e3)

    def _kind_changed(self, kind: str) -> None:
        for w in (self.marker, self.dictionary):
            w.setEnabled(kind == "ChArUco")

    def board(self) -> ChessboardSpec | CharucoSpec:
        if self.kind.currentText() == "ChArUco":
            return CharucoSpec(self.cols.value(), self.rows.value(), self.square.value() * 1e-3,
                               self.marker.value() * 1e-3, self.dictionary.currentText())
        return ChessboardSpec(self.cols.value(), self.rows.value(), self.square.value() * 1e-3)

    def new_session(self) -> CalibrationSession | None:
        try:
            board = self.board()
        except GeometryError as exc:
            self.fail(f"Board: {exc}")
            return None
        self.session = CalibrationSession(board, grid=(8, 6))
        self.calibration = None
        self.views.clear()
        self.clear_result()
        self._progress()
        self.wizard.view.set_grid(None)
        self.wizard.show_info(f"new session: {self.kind.currentText().lower()} "
                              f"{self.cols.value()} x {self.rows.value()}, square {self.square.value():g} mm")
        return self.session

    def _session(self) -> CalibrationSession | None:
        return self.session if self.session is not None else self.new_session()

    # ------------------------------------------------------------------ views
    def add_image(self, image: np.ndarray, label: str) -> bool:
        """Add one view; False (and the reason shown) when it is not kept."""
        session = self._session()
        if session is None:
            return False
        try:
            view = session.add_view(image)
        except OlsError as exc:
            self.views.addItem(f"{label}: {exc}")
            self.wizard.show_error(f"{label}: {exc}")
            return False
        self.views.addItem(f"{label}: {view.message}")
        self.last_corners = view.corners
        self._last_image = image
        self.calibration = None
        self._progress()
        self._overlay()
        if view.accepted:
            self.wizard.show_info(f"{label}: {view.message}")
        else:
            self.wizard.show_error(f"{label}: {view.message}")
        return view.accepted

    def capture(self) -> bool:
        if self.wizard.frame is None and not self.wizard.refresh():
            self.wizard.show_error("Capture: no frame from the station")
            return False
        return self.add_image(self.wizard.frame[0], f"live t={self.wizard.frame[1]:.2f}")

    def ask_files(self) -> None:
        paths, _ = QtWidgets.QFileDialog.getOpenFileNames(self, "Board images", "",
                                                          "Images (*.png *.jpg *.jpeg *.tif *.tiff *.bmp *.pgm)")
        if paths:
            self.add_image_files(paths)

    def add_image_files(self, paths) -> int:
        """Add views read from image files; returns how many were kept."""
        kept = 0
        for p in paths:
            image = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            if image is None:
                self.views.addItem(f"{Path(p).name}: not an image this program can read")
                self.wizard.show_error(f"{p}: not an image this program can read (PNG, JPEG, TIFF, BMP)")
                continue
            kept += self.add_image(image, Path(p).name)
        if self._last_image is not None:
            self.wizard.view.set_image(self._last_image)
            h, w = self._last_image.shape[:2]
            self.wizard.view.caption.setText(f"image file {Path(paths[-1]).name}: {w}x{h} px")
            self._overlay()
        return kept

    def remove_worst(self) -> None:
        if self.calibration is None or self.session is None or not self.calibration.per_view_errors:
            self.wizard.show_error("Calibrate first: the worst view is the one with the largest error")
            return
        worst = int(np.argmax(self.calibration.per_view_errors))
        self.session.remove_view(worst)
        self.wizard.show_info(f"removed view {worst + 1} ({self.calibration.per_view_errors[worst]:.3f} px)")
        self.calibration = None
        self._progress()
        self._overlay()

    def _progress(self) -> None:
        s = self.session
        if s is None:
            self.wizard.set_progress(0.0, "")
            return
        self.wizard.set_progress(s.progress, f"{s.views} views, coverage {s.coverage():.0%}")

    def _overlay(self) -> None:
        if self.session is not None and self.session.views:
            self.wizard.view.set_grid(self.session.coverage_grid())
        self.wizard.view.set_markers("corners", self.last_corners, "#ffd400", "o", 6.0)

    def on_frame(self, image, t, pan, tilt) -> None:
        self._overlay()

    # ------------------------------------------------------------------ calibration
    def station_model(self, cam: CameraModel) -> CameraModel:
        """The calibrated model at the station camera's resolution."""
        full = self.wizard.station_camera
        if (cam.width, cam.height) == (full.width, full.height):
            return cam
        scale = full.width / cam.width
        if abs(cam.height * scale - full.height) > 0.5:
            raise GeometryError(f"the board images are {cam.width}x{cam.height} px but the station's camera is "
                                f"{full.width}x{full.height}: not the same sensor at another binning")
        scaled = cam.scaled(scale)
        return CameraModel(full.width, full.height, scaled.fx, scaled.fy, scaled.cx, scaled.cy, scaled.dist,
                           pixel_size=full.pixel_size)

    def calibrate(self) -> CalibrationResult | None:
        s = self.session
        if s is None or s.views == 0:
            self.fail(f"Calibration: no views of the board yet (at least {MIN_VIEWS} needed)")
            return None
        try:
            res = s.calibrate(distortion=self.distortion.currentText())
            model = self.station_model(res.camera)
        except GeometryError as exc:
            self.fail(f"Calibration: {exc}")
            return None
        self.calibration = res
        self.views.addItem("per-view rms (px): " + ", ".join(f"{e:.3f}" for e in res.per_view_errors))
        problem = None
        if res.rms > MAX_RMS_PX:
            problem = (f"reprojection rms {res.rms:.3f} px exceeds {MAX_RMS_PX:g} px: remove the worst views "
                       "(blurred or misdetected) and calibrate again")
        sid = self.wizard.station_id
        old = self.wizard.station_camera
        f_mm = model.focal_length * 1e3 if model.pixel_size is not None else float("nan")
        ratio = model.width / res.camera.width
        # 1-sigmas and rms in pixels of the station's camera, as the file holds them.
        sigmas = {name: res.std[name] * ratio for name in ("fx", "fy", "cx", "cy")}
        sigmas["reprojection_rms"] = res.rms * ratio
        text = (f"{res.summary()}\n"
                f"at the station's {model.width}x{model.height} px: fx {model.fx:.2f} ± {sigmas['fx']:.2f}"
                f" px, fy {model.fy:.2f} ± {sigmas['fy']:.2f} px, cx {model.cx:.2f} ± {sigmas['cx']:.2f}, "
                f"cy {model.cy:.2f} ± {sigmas['cy']:.2f} px, reprojection rms {sigmas['reprojection_rms']:.3f} px; "
                f"focal length {f_mm:.4f} mm (was {old.fx * (old.pixel_size or math.nan) * 1e3:.4f} mm)")
        values = {"fx": model.fx, "fy": model.fy, "cx": model.cx, "cy": model.cy, "rms": res.rms}
        values.update({f"{name}_sigma": v for name, v in sigmas.items() if name != "reprojection_rms"})
        values["reprojection_rms"] = sigmas["reprojection_rms"]
        self.set_result(StepResult(self.title, text, valid=problem is None, problem=problem, values=values,
                                   apply=lambda dep: with_camera(dep, sid, model, **sigmas)))
        if problem is None:
            self.wizard.calibrated = model
        return res


class CalibrationWizard(Wizard):
    """Intrinsic calibration of ``access``'s camera (saved into ``path``)."""

    def __init__(self, access: StationAccess, deployment: Deployment, path=None, *,
                 board: ChessboardSpec | CharucoSpec | None = None, live_hz: float = 4.0, parent=None):
        super().__init__("Intrinsic calibration", access, deployment, path, live_hz=live_hz, parent=parent)
        self.calibrated: CameraModel | None = None
        self.board_step = self.add_step(BoardStep(self, board))
