"""The wizards' live view: one frame, a digital crosshair, markers, and clicks in image pixels.

The image is a pyqtgraph ImageItem at the view origin with scale 1, so view coordinates
are image pixels measured from the top-left EDGE; a pixel-centre coordinate ``u`` (the
conventions' origin) sits at ``u + 0.5``. A click reports pixel-centre (u, v). The view
can zoom round a point (fine-centring: at x8 one screen pixel is 1/8 image pixel or less).
"""
from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui, QtWidgets

from ols_app.ui.stream_tile import display_image

__all__ = ["LiveView", "ClickViewBox", "FINE_ZOOM"]

FINE_ZOOM = 8.0  # magnification for fine-centring on a target: a screen pixel is 1/8 image pixel or less


def _pen(colour: str, width: float = 1.5, style=QtCore.Qt.PenStyle.SolidLine) -> QtGui.QPen:
    pen = QtGui.QPen(QtGui.QColor(colour), width, style)
    pen.setCosmetic(True)
    return pen


class ClickViewBox(pg.ViewBox):
    """A fixed view (no mouse pan or zoom) reporting left clicks in view coordinates."""

    clicked_at = QtCore.Signal(float, float)

    def __init__(self) -> None:
        super().__init__(lockAspect=True, invertY=True, enableMouse=False, enableMenu=False)
        self.setMouseEnabled(False, False)

    def mouseClickEvent(self, ev) -> None:  # noqa: N802 (Qt naming)
        if ev.button() != QtCore.Qt.MouseButton.LeftButton:
            ev.ignore()
            return
        ev.accept()
        p = self.mapSceneToView(ev.scenePos())
        self.clicked_at.emit(float(p.x()), float(p.y()))

    def mouseDragEvent(self, ev, axis=None) -> None:  # noqa: N802
        ev.ignore()

    def wheelEvent(self, ev, axis=None) -> None:  # noqa: N802
        ev.ignore()


class _Markers(pg.ScatterPlotItem):
    """Markers that never take a click: a click on a marker is a click on the picture."""

    def mouseClickEvent(self, ev) -> None:  # noqa: N802
        ev.ignore()


class LiveView(QtWidgets.QWidget):
    """The frame on show with its overlays; ``clicked(u, v)`` in image pixels (pixel centres)."""

    clicked = QtCore.Signal(float, float)
    zoomed = QtCore.Signal(float)

    def __init__(self, parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        self.graphics = pg.GraphicsView(background="k")
        self.graphics.setMinimumSize(480, 360)
        self.viewbox = ClickViewBox()
        self.graphics.setCentralItem(self.viewbox)
        self.image_item = pg.ImageItem(axisOrder="row-major")
        self.viewbox.addItem(self.image_item)
        self.grid_item = pg.ImageItem(axisOrder="row-major")  # coverage cells, translucent
        self.grid_item.setZValue(5)
        self.viewbox.addItem(self.grid_item)
        self.crosshair = pg.PlotCurveItem(pen=_pen("#00ff66", 1.0), connect="pairs")
        self.crosshair.setZValue(10)
        self.viewbox.addItem(self.crosshair, ignoreBounds=True)
        self.lines = pg.PlotCurveItem(pen=_pen("#ffd400", 1.5), connect="pairs")
        self.lines.setZValue(12)
        self.viewbox.addItem(self.lines, ignoreBounds=True)
        self._markers: dict[str, tuple[_Markers, list[pg.TextItem]]] = {}
        self.caption = QtWidgets.QLabel("")
        self.caption.setObjectName("live_caption")
        self.caption.setStyleSheet("font-family: monospace; font-size: 9pt;")
        layout = QtWidgets.QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.graphics, 1)
        layout.addWidget(self.caption)
        for item in (self.image_item, self.grid_item, self.crosshair, self.lines):
            item.setAcceptedMouseButtons(QtCore.Qt.MouseButton.NoButton)
        self.viewbox.clicked_at.connect(self._on_click)
        self.image: np.ndarray | None = None
        self._zoom: tuple[float, float, float] | None = None  # centre u, v and factor

    # ------------------------------------------------------------------ image
    def set_image(self, image: np.ndarray) -> None:
        """Show a frame (grey, or OpenCV BGR); the view keeps its zoom."""
        first = self.image is None or self.image.shape[:2] != image.shape[:2]
        self.image = image
        self.image_item.setImage(display_image(image), autoLevels=False, levels=(0, 255))
        if first:
            self._apply_range()

    def zoom(self, factor: float, centre: tuple[float, float] | None = None) -> None:
        """Magnify ``factor`` times round pixel ``centre`` (u, v); factor 1 shows the whole frame."""
        if factor <= 1.0 or self.image is None:
            self._zoom = None
        else:
            h, w = self.image.shape[:2]
            u, v = centre if centre is not None else ((w - 1) / 2.0, (h - 1) / 2.0)
            self._zoom = (float(u), float(v), float(factor))
        self._apply_range()
        self.zoomed.emit(self.zoom_factor)

    @property
    def zoom_factor(self) -> float:
        return 1.0 if self._zoom is None else self._zoom[2]

    def _apply_range(self) -> None:
        if self.image is None:
            return
        h, w = self.image.shape[:2]
        if self._zoom is None:
            rect = QtCore.QRectF(0, 0, w, h)
        else:
            u, v, f = self._zoom
            hw, hh = w / (2 * f), h / (2 * f)
            rect = QtCore.QRectF(u + 0.5 - hw, v + 0.5 - hh, 2 * hw, 2 * hh)
        self.viewbox.setRange(rect, padding=0.0)

    # ------------------------------------------------------------------ overlays
    def set_crosshair(self, u: float | None, v: float | None = None, size: float | None = None) -> None:
        """The digital crosshair at pixel (u, v) (None hides it)."""
        if u is None or v is None or self.image is None:
            self.crosshair.setData(x=[], y=[])
            return
        h, w = self.image.shape[:2]
        arm = size if size is not None else 0.08 * min(w, h)
        gap = 0.15 * arm
        x, y = u + 0.5, v + 0.5
        self.crosshair.setData(x=np.array([x - arm, x - gap, x + gap, x + arm, x, x, x, x]),
                               y=np.array([y, y, y, y, y - arm, y - gap, y + gap, y + arm]))

    def set_segments(self, segments: list[tuple[float, float, float, float]]) -> None:
        """Line segments (u0, v0, u1, v1) in pixels, e.g. a measured line."""
        if not segments:
            self.lines.setData(x=[], y=[])
            return
        arr = np.asarray(segments, dtype=float).reshape(-1, 4) + 0.5
        self.lines.setData(x=arr[:, [0, 2]].ravel(), y=arr[:, [1, 3]].ravel())

    def set_markers(self, name: str, points, colour: str = "#ff3030", symbol: str = "+", size: float = 14.0,
                    labels: list[str] | None = None) -> None:
        """A named set of markers at pixels [(u, v), ...] (empty clears it)."""
        if name not in self._markers:
            item = _Markers(pxMode=True)
            item.setZValue(15)
            self.viewbox.addItem(item, ignoreBounds=True)
            self._markers[name] = (item, [])
        item, texts = self._markers[name]
        for t in texts:
            self.viewbox.removeItem(t)
        texts.clear()
        pts = np.asarray(points, dtype=float).reshape(-1, 2) if len(points) else np.zeros((0, 2))
        item.setData(x=pts[:, 0] + 0.5, y=pts[:, 1] + 0.5, symbol=symbol, size=size, pen=_pen(colour, 1.5),
                     brush=None)
        for (u, v), text in zip(pts, labels or []):
            label = pg.TextItem(text, color=colour, anchor=(0, 1))
            label.setPos(u + 0.5, v + 0.5)
            label.setZValue(16)
            label.setAcceptedMouseButtons(QtCore.Qt.MouseButton.NoButton)
            self.viewbox.addItem(label, ignoreBounds=True)
            texts.append(label)

    def set_grid(self, cells: np.ndarray | None, colour=(0, 200, 80), alpha: int = 70) -> None:
        """Shade the reached cells of a (rows, cols) bool coverage grid over the frame."""
        if cells is None or self.image is None:
            self.grid_item.clear()
            return
        h, w = self.image.shape[:2]
        rows, cols = cells.shape
        rgba = np.zeros((rows, cols, 4), np.uint8)
        rgba[cells] = (*colour, alpha)
        rgba[~cells] = (200, 40, 40, alpha // 2)
        self.grid_item.setImage(rgba, autoLevels=False, levels=(0, 255))
        self.grid_item.setRect(QtCore.QRectF(0, 0, w, h))

    def clear_overlays(self) -> None:
        """Remove the markers, segments and coverage grid (the crosshair stays)."""
        for name in list(self._markers):
            self.set_markers(name, [])
        self.set_segments([])
        self.set_grid(None)

    # ------------------------------------------------------------------ clicks
    def _on_click(self, x: float, y: float) -> None:
        if self.image is None:
            return
        h, w = self.image.shape[:2]
        if 0.0 <= x <= w and 0.0 <= y <= h:
            self.clicked.emit(x - 0.5, y - 0.5)

    def widget_pos(self, u: float, v: float) -> QtCore.QPointF:
        """Where image pixel (u, v) is drawn on ``graphics.viewport()`` (widget px, fractional)."""
        scene = self.viewbox.mapViewToScene(QtCore.QPointF(u + 0.5, v + 0.5))
        # QGraphicsView.mapFromScene rounds to whole pixels; its transform does not.
        return self.graphics.viewportTransform().map(scene)

    def pixel_at(self, pos: QtCore.QPointF) -> tuple[float, float]:
        """The image pixel (u, v) under viewport position ``pos``."""
        scene = self.graphics.viewportTransform().inverted()[0].map(QtCore.QPointF(pos))
        p = self.viewbox.mapSceneToView(scene)
        return float(p.x()) - 0.5, float(p.y()) - 0.5
