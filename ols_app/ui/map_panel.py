"""The map: the world frame's East-North plane with stations, their fields of view, bearing
rays, tracks with history and covariance ellipses, landmarks, and the position under the
cursor in WGS84, UTM and MGRS."""
from __future__ import annotations

import math

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui, QtWidgets

from ols_app.engine.geodesy import LocalFrame
from ols_app.ui import format as fmt
from ols_app.ui import style
from ols_app.ui.map_items import AutoScaleBar, NorthArrow, covariance_ellipse, fov_wedge

SIGMAS = (1.0, 2.0)  # ellipses drawn per track


def _pen(colour, width: float = 1.0, style_=QtCore.Qt.PenStyle.SolidLine) -> QtGui.QPen:
    pen = pg.mkPen(colour, width=width, style=style_)
    pen.setCosmetic(True)
    return pen


class _TrackItems:
    """The graphics of one track on the map."""

    def __init__(self, plot: pg.PlotItem, track_id: str):
        colour = style.track_colour(track_id)
        self.colour = colour
        self.history = pg.PlotCurveItem(pen=_pen(colour, 1.0, QtCore.Qt.PenStyle.DotLine))
        self.ellipses = [pg.PlotCurveItem(pen=_pen(colour, 1.5 if k == 1.0 else 1.0,
                                                   QtCore.Qt.PenStyle.SolidLine if k == 1.0
                                                   else QtCore.Qt.PenStyle.DashLine)) for k in SIGMAS]
        self.marker = pg.ScatterPlotItem(symbol="+", size=14, pen=_pen(colour, 2.0), brush=None)
        self.label = pg.TextItem(track_id, color=colour, anchor=(-0.1, 1.1))
        self.items = [self.history, *self.ellipses, self.marker, self.label]
        for item in self.items:
            item.setZValue(30)
            plot.addItem(item)

    def remove(self, plot: pg.PlotItem) -> None:
        for item in self.items:
            plot.removeItem(item)


class MapPanel(QtWidgets.QWidget):
    """ENU map. `frame` converts the cursor position to geodetic coordinates."""

    track_clicked = QtCore.Signal(str)

    def __init__(self, frame: LocalFrame, landmarks=(), station_ids: list[str] | None = None,
                 ray_length_m: float | None = None, parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        self.setObjectName("map_panel")
        self.frame = frame
        self.station_ids = list(station_ids or [])
        self.ray_length_m = ray_length_m
        self.selected_track: str | None = None

        self.plot_widget = pg.PlotWidget()
        self.plot: pg.PlotItem = self.plot_widget.getPlotItem()
        self.plot.setAspectLocked(True, ratio=1.0)
        self.plot.showGrid(x=True, y=True, alpha=0.25)
        self.plot.setLabel("bottom", "East", units="m")
        self.plot.setLabel("left", "North", units="m")
        self.plot.setMenuEnabled(False)
        self.viewbox: pg.ViewBox = self.plot.getViewBox()

        self.scale_bar = AutoScaleBar(width=4, brush="#d0d0d0", pen="#d0d0d0")
        self.scale_bar.setParentItem(self.viewbox)
        self.scale_bar.anchor(itemPos=(1, 1), parentPos=(1, 1), offset=(-20, -20))
        self.north = NorthArrow()
        self.north.setParentItem(self.viewbox)
        self.north.anchor(itemPos=(1, 0), parentPos=(1, 0), offset=(-12, 10))

        self.cursor_label = QtWidgets.QLabel("move the cursor over the map for coordinates")
        self.cursor_label.setObjectName("cursor_label")
        self.cursor_label.setStyleSheet("font-family: monospace; font-size: 9pt;")
        self.cursor_label.setTextInteractionFlags(QtCore.Qt.TextInteractionFlag.TextSelectableByMouse)

        layout = QtWidgets.QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.setSpacing(2)
        layout.addWidget(self.plot_widget, 1)
        layout.addWidget(self.cursor_label)

        self.stations = pg.ScatterPlotItem(symbol="s", size=11, pxMode=True)
        self.stations.setZValue(40)
        self.plot.addItem(self.stations)
        self.station_labels: dict[str, pg.TextItem] = {}
        self.wedges: dict[str, QtWidgets.QGraphicsPolygonItem] = {}
        self.rays: dict[str, pg.PlotCurveItem] = {}
        self.tracks: dict[str, _TrackItems] = {}
        self._fov_cache: dict[int, float] = {}
        self._ranged = False
        self._station_key = None

        self.landmarks = pg.ScatterPlotItem(symbol="t1", size=10, pen=_pen("#bbbbbb"), brush=pg.mkBrush("#777777"))
        self.landmarks.setZValue(20)
        self.plot.addItem(self.landmarks, ignoreBounds=True)  # some lie tens of km away
        self.set_landmarks(landmarks)

        self.plot_widget.scene().sigMouseMoved.connect(self._on_mouse_moved)

    # ------------------------------------------------------------------ static content
    def set_landmarks(self, landmarks) -> None:
        pts = [(float(lm.enu[0]), float(lm.enu[1])) for lm in landmarks]
        self.landmarks.setData(pos=pts if pts else np.zeros((0, 2)))
        for lm in landmarks:
            label = pg.TextItem(lm.name, color="#999999", anchor=(0.5, -0.3))
            label.setPos(float(lm.enu[0]), float(lm.enu[1]))
            label.setZValue(20)
            self.plot.addItem(label, ignoreBounds=True)

    def _station_colour(self, sid: str) -> str:
        return style.station_colour(self.station_ids, sid)

    def _ray_length(self, stations: dict) -> float:
        if self.ray_length_m:
            return self.ray_length_m
        pos = np.array([np.asarray(v.position_enu, float)[:2] for v in stations.values()])
        span = float(np.max(np.ptp(pos, axis=0))) if len(pos) > 1 else 0.0
        return max(1000.0, 1.5 * span)

    def _hfov(self, camera) -> float | None:
        if camera is None:
            return None
        key = id(camera)
        if key not in self._fov_cache:
            self._fov_cache[key] = float(camera.field_of_view()[0])
        return self._fov_cache[key]

    # ------------------------------------------------------------------ update
    def update_snapshot(self, snapshot) -> None:
        stations = snapshot.stations
        if not self.station_ids:
            self.station_ids = list(stations)
        self._update_stations(stations)
        self._update_rays(snapshot.rays, stations)
        self._update_tracks(snapshot.tracks)
        if not self._ranged and stations:
            self.fit_stations(stations)

    def fit_stations(self, stations) -> None:
        """Zoom to the stations with a margin (landmarks far away are left outside)."""
        pos = np.array([np.asarray(v.position_enu, float)[:2] for v in stations.values()])
        lo, hi = pos.min(axis=0), pos.max(axis=0)
        margin = max(300.0, 0.35 * float(np.max(hi - lo)))
        self.viewbox.setRange(xRange=(lo[0] - margin, hi[0] + margin), yRange=(lo[1] - margin, hi[1] + margin),
                              padding=0.0)
        self._ranged = True

    def _update_stations(self, stations) -> None:
        key = tuple((sid, tuple(np.round(np.asarray(v.position_enu, float), 2)), v.link) for sid, v in stations.items())
        if key != self._station_key:
            self._station_key = key
            spots = []
            for sid, v in stations.items():
                p = np.asarray(v.position_enu, float)
                colour = self._station_colour(sid)
                up = v.link == "up"
                spots.append({"pos": (p[0], p[1]), "data": sid,
                              "brush": pg.mkBrush(colour if up else "#555555"),
                              "pen": _pen(colour, 1.5), "symbol": "s" if v.role != "overview" else "d"})
                label = self.station_labels.get(sid)
                if label is None:
                    label = pg.TextItem(sid, color=colour, anchor=(0.5, -0.4))
                    label.setZValue(41)
                    self.plot.addItem(label)
                    self.station_labels[sid] = label
                label.setText(sid if up else f"{sid} (down)")
                label.setPos(p[0], p[1])
            self.stations.setData(spots)
        radius = self._ray_length(stations) * 0.6
        for sid, v in stations.items():
            wedge = self.wedges.get(sid)
            status = v.status
            hfov = self._hfov(v.camera)
            if status is None or hfov is None or v.link != "up":
                if wedge is not None:
                    wedge.hide()
                continue
            if wedge is None:
                wedge = QtWidgets.QGraphicsPolygonItem()
                colour = QtGui.QColor(self._station_colour(sid))
                wedge.setPen(_pen(colour, 1.0))
                colour.setAlpha(40)
                wedge.setBrush(QtGui.QBrush(colour))
                wedge.setZValue(5)
                self.plot.addItem(wedge, ignoreBounds=True)
                self.wedges[sid] = wedge
            poly = fov_wedge(v.position_enu, status.az, hfov, radius)
            wedge.setPolygon(QtGui.QPolygonF([QtCore.QPointF(float(x), float(y)) for x, y in poly]))
            wedge.show()

    def _update_rays(self, rays, stations) -> None:
        length = self._ray_length(stations)
        seen = set()
        for ray in rays:
            d = np.asarray(ray.direction, float)
            horizontal = math.hypot(d[0], d[1])
            if horizontal < 1e-6:
                continue  # straight up: no bearing on the map
            o = np.asarray(ray.origin, float)
            end = o[:2] + d[:2] / horizontal * length
            item = self.rays.get(ray.station)
            if item is None:
                item = pg.PlotCurveItem(pen=_pen(self._station_colour(ray.station), 1.5))
                item.setZValue(10)
                self.plot.addItem(item, ignoreBounds=True)
                self.rays[ray.station] = item
            item.setData(x=np.array([o[0], end[0]]), y=np.array([o[1], end[1]]))
            item.show()
            seen.add(ray.station)
        for sid, item in self.rays.items():
            if sid not in seen:
                item.hide()

    def _update_tracks(self, tracks) -> None:
        current = {t.id for t in tracks}
        for tid in list(self.tracks):
            if tid not in current:
                self.tracks.pop(tid).remove(self.plot)
        for t in tracks:
            items = self.tracks.get(t.id)
            if items is None:
                items = self.tracks[t.id] = _TrackItems(self.plot, t.id)
                items.marker.sigClicked.connect(lambda *_a, tid=t.id: self.track_clicked.emit(tid))
            p = np.asarray(t.position_enu, float)
            items.marker.setData(pos=[(p[0], p[1])])
            items.label.setPos(p[0], p[1])
            items.label.setText(f"{t.id}  {t.alt:.0f} m" if getattr(t, "alt", None) is not None else t.id)
            cov = np.asarray(t.covariance, float)[:2, :2]
            for k, curve in zip(SIGMAS, items.ellipses):
                pts = covariance_ellipse(p[:2], cov, k)
                curve.setData(x=pts[:, 0], y=pts[:, 1])
            hist = np.asarray(getattr(t, "history", np.zeros((0, 4))), float)
            if hist.ndim == 2 and len(hist) >= 2:
                items.history.setData(x=hist[:, 1], y=hist[:, 2])
            else:
                items.history.setData(x=[], y=[])
            width = 3.0 if t.id == self.selected_track else 1.5
            items.ellipses[0].setPen(_pen(items.colour, width))

    def set_selected_track(self, track_id: str | None) -> None:
        self.selected_track = track_id

    # ------------------------------------------------------------------ cursor
    def coordinates_text(self, east: float, north: float) -> str:
        """What the cursor label shows for a map point (on the origin's horizontal plane)."""
        lat, lon, _h = self.frame.to_geodetic(np.array([east, north, 0.0]))
        lat, lon = float(lat), float(lon)
        return (f"E {east:9.1f} m  N {north:9.1f} m   WGS84 {fmt.latlon(lat, lon)}\n"
                f"UTM {fmt.utm(lat, lon)}   MGRS {fmt.mgrs(lat, lon)}")

    def _on_mouse_moved(self, scene_pos) -> None:
        if not self.viewbox.sceneBoundingRect().contains(scene_pos):
            return
        p = self.viewbox.mapSceneToView(scene_pos)
        self.cursor_label.setText(self.coordinates_text(p.x(), p.y()))
