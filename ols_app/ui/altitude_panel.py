"""Height over time of the selected track (WGS84 ellipsoidal height, metres, UTC time axis)."""
from __future__ import annotations

import math

import numpy as np
import pyqtgraph as pg
from PySide6 import QtWidgets

from ols_app.engine.geodesy import LocalFrame
from ols_app.ui import style


class AltitudePanel(QtWidgets.QWidget):
    def __init__(self, frame: LocalFrame, parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        self.setObjectName("altitude_panel")
        self.frame = frame
        self.track_id: str | None = None
        self.plot_widget = pg.PlotWidget(axisItems={"bottom": pg.DateAxisItem(orientation="bottom", utcOffset=0)})
        self.plot = self.plot_widget.getPlotItem()
        self.plot.showGrid(x=True, y=True, alpha=0.25)
        self.plot.setLabel("left", "height (HAE)", units="m")
        self.plot.setLabel("bottom", "UTC")
        self.plot.setMenuEnabled(False)
        self.curve = pg.PlotCurveItem(pen=pg.mkPen("#ffffff", width=1.5))
        self.now = pg.ScatterPlotItem(size=9, symbol="o")
        self.error_bar = pg.ErrorBarItem(beam=0.0, pen=pg.mkPen("#ffffff"))
        for item in (self.curve, self.error_bar, self.now):
            self.plot.addItem(item)
        self.title = QtWidgets.QLabel("no track selected")
        self.title.setObjectName("altitude_title")
        layout = QtWidgets.QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.title)
        layout.addWidget(self.plot_widget, 1)
        self.heights = np.zeros(0)  # what is on show, for tests and the bench
        self.times = np.zeros(0)

    def set_track(self, track_id: str | None) -> None:
        self.track_id = track_id

    def update_snapshot(self, snapshot) -> None:
        track = next((t for t in snapshot.tracks if t.id == self.track_id), None)
        if track is None and self.track_id is None and snapshot.tracks:
            track = snapshot.tracks[0]  # nothing chosen: show the first track
        if track is None:
            self.title.setText("no track selected" if self.track_id is None else f"track {self.track_id} ended")
            self.curve.setData(x=[], y=[])
            self.now.setData(x=[], y=[])
            self.error_bar.setData(x=np.zeros(0), y=np.zeros(0), height=np.zeros(0))
            return
        colour = style.track_colour(track.id)
        self.curve.setPen(pg.mkPen(colour, width=1.5))
        hist = np.asarray(getattr(track, "history", np.zeros((0, 4))), float)
        if hist.ndim == 2 and len(hist):
            _lat, _lon, h = self.frame.to_geodetic(hist[:, 1:4])
            self.times, self.heights = hist[:, 0], np.atleast_1d(np.asarray(h, float))
        else:
            self.times, self.heights = np.zeros(0), np.zeros(0)
        self.curve.setData(x=self.times, y=self.heights)
        sigma_up = math.sqrt(max(0.0, float(np.asarray(track.covariance, float)[2, 2])))
        alt = float(track.alt)
        self.now.setData(x=[track.t], y=[alt], brush=pg.mkBrush(colour), pen=pg.mkPen(colour))
        self.error_bar.setData(x=np.array([track.t]), y=np.array([alt]), height=np.array([2.0 * sigma_up]))
        sigma_text = f"{sigma_up:.1f}" if sigma_up < 10 else f"{sigma_up:.0f}"
        self.title.setText(f"track {track.id}: {alt:.0f} m HAE ± {sigma_text} m (1σ)")
