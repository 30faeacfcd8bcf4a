"""One station's live stream: the decoded preview with its overlays and readouts.

The image is drawn by a pyqtgraph ImageItem at the ViewBox origin with scale 1, so view
coordinates are preview pixels measured from the image's top-left EDGE (pixel ``i``
spans ``[i, i+1)``). An OpenCV rectangle ``(x, y, w, h)`` covers exactly those edges, and
a pixel-centre coordinate ``u`` (the conventions' origin) sits at ``u + 0.5``. The preview
is the sensor image resized by ``scale`` (preview px / sensor px), which maps edge
coordinates linearly: ``edge_preview = edge_sensor * scale``.

A station whose link is lost (or never came up) shows a grey DOWN page instead of its
last picture, so a frozen frame is never mistaken for a live one.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui, QtWidgets

from ols_app.ui import format as fmt
from ols_app.ui import style

MIN_BOX_SENSOR_PX = 4  # a smaller drag is a slip of the hand, not a selection


def preview_rect_to_sensor_box(x0: float, y0: float, x1: float, y1: float, scale: float,
                               sensor_width: int, sensor_height: int) -> tuple[int, int, int, int]:
    """A rectangle dragged in preview edge coordinates -> OpenCV box (x, y, w, h) in sensor px.

    The box is widened to whole sensor pixels (floor of the near edges, ceil of the far
    ones) so it covers everything the operator enclosed, and clipped to the sensor.
    """
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise ValueError(f"preview scale must be a positive number (preview px per sensor px), got {scale!r}")
    lo_x, hi_x = sorted((float(x0), float(x1)))
    lo_y, hi_y = sorted((float(y0), float(y1)))
    left = max(0, min(sensor_width, math.floor(lo_x / scale)))
    right = max(0, min(sensor_width, math.ceil(hi_x / scale)))
    top = max(0, min(sensor_height, math.floor(lo_y / scale)))
    bottom = max(0, min(sensor_height, math.ceil(hi_y / scale)))
    return left, top, right - left, bottom - top


def sensor_box_to_preview(box, scale: float) -> tuple[float, float, float, float]:
    """OpenCV box in sensor px -> the same rectangle in preview edge coordinates."""
    x, y, w, h = (float(v) for v in box)
    return x * scale, y * scale, w * scale, h * scale


def sensor_point_to_preview(u: float, v: float, scale: float) -> tuple[float, float]:
    """Pixel-centre sensor coordinates (u, v) -> preview edge coordinates."""
    return (u + 0.5) * scale, (v + 0.5) * scale


def display_image(image: np.ndarray) -> np.ndarray:
    """Grey stays grey; OpenCV's BGR becomes RGB for Qt (a view, no copy)."""
    if image.ndim == 3 and image.shape[2] >= 3:
        return image[..., 2::-1]
    return image


class SelectionViewBox(pg.ViewBox):
    """A fixed view (no pan or zoom) that reports clicks and left-button drags."""

    clicked = QtCore.Signal()
    box_dragged = QtCore.Signal(float, float, float, float)  # x0, y0, x1, y1 in view coordinates

    def __init__(self) -> None:
        super().__init__(lockAspect=True, invertY=True, enableMouse=False, enableMenu=False)
        self.setMouseEnabled(False, False)
        self.band = QtWidgets.QGraphicsRectItem()
        pen = QtGui.QPen(QtGui.QColor(style.CONTROLLED_BORDER), 1.5, QtCore.Qt.PenStyle.DashLine)
        pen.setCosmetic(True)
        self.band.setPen(pen)
        self.band.setBrush(QtGui.QBrush(QtGui.QColor(255, 212, 0, 40)))
        self.band.setZValue(100)
        self.band.hide()
        self.addItem(self.band, ignoreBounds=True)

    def mouseClickEvent(self, ev) -> None:  # noqa: N802 (Qt naming)
        if ev.button() == QtCore.Qt.MouseButton.LeftButton:
            ev.accept()
            self.clicked.emit()
        else:
            ev.ignore()

    def mouseDragEvent(self, ev, axis=None) -> None:  # noqa: N802
        if ev.button() != QtCore.Qt.MouseButton.LeftButton:
            ev.ignore()
            return
        ev.accept()
        start = self.mapSceneToView(ev.buttonDownScenePos(QtCore.Qt.MouseButton.LeftButton))
        now = self.mapSceneToView(ev.scenePos())
        rect = QtCore.QRectF(start, now).normalized()
        if ev.isFinish():
            self.band.hide()
            self.box_dragged.emit(start.x(), start.y(), now.x(), now.y())
        else:
            self.band.setRect(rect)
            self.band.show()

    def wheelEvent(self, ev, axis=None) -> None:  # noqa: N802 (the view does not zoom)
        ev.ignore()


def _pen(colour: str, width: float = 1.5, style_=QtCore.Qt.PenStyle.SolidLine) -> QtGui.QPen:
    pen = QtGui.QPen(QtGui.QColor(colour), width, style_)
    pen.setCosmetic(True)  # width in screen pixels whatever the zoom
    return pen


class StreamTile(QtWidgets.QFrame):
    """The live tile of one station."""

    clicked = QtCore.Signal(str)  # station id
    box_selected = QtCore.Signal(str, tuple, int)  # station, (x, y, w, h) sensor px, frame_id

    def __init__(self, station_id: str, colour: str = "#56B4E9", parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        self.station_id = station_id
        self.colour = colour
        self.setObjectName(f"tile_{station_id}")
        self.setFrameShape(QtWidgets.QFrame.Shape.Box)
        self.setLineWidth(3)
        self.setMinimumSize(240, 200)

        self.title = QtWidgets.QLabel(station_id)
        self.title.setStyleSheet(f"font-weight: bold; color: {colour};")
        self.link_label = QtWidgets.QLabel("")
        self.link_label.setAlignment(QtCore.Qt.AlignmentFlag.AlignRight | QtCore.Qt.AlignmentFlag.AlignVCenter)
        # Room for the longest text, so a changing latency never clips it or moves the header.
        self.link_label.setMinimumWidth(self.link_label.fontMetrics().horizontalAdvance("link up · 9999 ms") + 4)
        header = QtWidgets.QHBoxLayout()
        header.setContentsMargins(4, 2, 4, 0)
        header.addWidget(self.title)
        header.addStretch(1)
        header.addWidget(self.link_label)

        self.view = pg.GraphicsView(background="k")
        self.view.setFocusPolicy(QtCore.Qt.FocusPolicy.NoFocus)
        self.viewbox = SelectionViewBox()
        self.view.setCentralItem(self.viewbox)
        self.image_item = pg.ImageItem(axisOrder="row-major")
        self.image_item.setZValue(0)
        self.viewbox.addItem(self.image_item)
        self._add_overlays()
        self.viewbox.clicked.connect(lambda: self.clicked.emit(self.station_id))
        self.viewbox.box_dragged.connect(self._on_drag)

        self.down_label = QtWidgets.QLabel("")
        self.down_label.setObjectName("down_label")
        self.down_label.setAlignment(QtCore.Qt.AlignmentFlag.AlignCenter)
        self.down_label.setWordWrap(True)
        grey = "rgb({}, {}, {})".format(*style.DOWN_GREY)
        self.down_label.setStyleSheet(
            f"background-color: {grey}; color: #ff6b6b; font-size: 15pt; font-weight: bold;")

        self.pages = QtWidgets.QStackedWidget()
        self.pages.addWidget(self.view)
        self.pages.addWidget(self.down_label)

        self.readout = QtWidgets.QLabel("")
        self.readout.setObjectName("readout")
        self.readout.setStyleSheet("font-family: monospace; font-size: 9pt;")
        self.readout.setTextFormat(QtCore.Qt.TextFormat.PlainText)

        layout = QtWidgets.QVBoxLayout(self)
        layout.setContentsMargins(2, 2, 2, 2)
        layout.setSpacing(1)
        layout.addLayout(header)
        layout.addWidget(self.pages, 1)
        layout.addWidget(self.readout)

        self._frame_key: Any = None
        self._shown_status: Any = None
        self._link_state: str | None = None
        self._image_shape: tuple[int, int] | None = None
        self.scale: float | None = None  # preview px per sensor px of the frame on show
        self.frame_id: int | None = None
        self.sensor_size: tuple[int, int] | None = None
        self.is_down = False
        self.set_controlled(False)

    # ------------------------------------------------------------------ overlays
    def _add_overlays(self) -> None:
        vb = self.viewbox
        self.crosshair = pg.PlotCurveItem(pen=_pen("#00ff66", 1.0), connect="pairs")
        self.crosshair.setZValue(10)
        vb.addItem(self.crosshair, ignoreBounds=True)
        self.box_item = QtWidgets.QGraphicsRectItem()
        self.box_item.setPen(_pen("#ff3030", 2.0))
        self.box_item.setZValue(20)
        self.box_item.hide()
        vb.addItem(self.box_item, ignoreBounds=True)
        self.box_text = pg.TextItem("", color="#ff3030", anchor=(0, 1))
        self.box_text.setZValue(21)
        vb.addItem(self.box_text, ignoreBounds=True)
        self.detections = pg.ScatterPlotItem(pxMode=False, symbol="o", brush=None, pen=_pen("#ffd400", 1.0))
        self.detections.setZValue(15)
        vb.addItem(self.detections, ignoreBounds=True)
        self.waiting = pg.TextItem("waiting for frames", color="#aaaaaa", anchor=(0.5, 0.5))
        vb.addItem(self.waiting, ignoreBounds=True)

    def set_controlled(self, controlled: bool) -> None:
        """Highlight the border of the station the joystick and keys drive."""
        self.controlled = controlled
        colour = style.CONTROLLED_BORDER if controlled else style.TILE_BORDER
        self.setStyleSheet(f"StreamTile {{ border: 3px solid {colour}; }}")

    # ------------------------------------------------------------------ update
    def update_view(self, view, now: float) -> None:
        """Show one StationView of the snapshot (taken at UTC `now`)."""
        link = getattr(view, "link", "never")
        _set_text(self.link_label, self._link_text(view))
        if link != self._link_state:  # a style sheet costs a millisecond: only on a change
            self._link_state = link
            self.link_label.setStyleSheet(f"color: {style.LINK_STATE_COLOURS.get(link, '#aaaaaa')};")
        if link != "up":
            self._show_down(view, now)
        elif not self._show_live(view):
            return  # the same frame as last tick: nothing to redraw
        _set_text(self.readout, self._readout_text(view))

    def _link_text(self, view) -> str:
        link = getattr(view, "link", "never")
        latency = getattr(view, "latency_s", None)
        if link == "up" and latency is not None:
            return f"link up · {latency * 1e3:.0f} ms"
        return f"link {link}"

    def _show_down(self, view, now: float) -> None:
        self.is_down = True
        # When the link was declared lost; a back end without that field: when last heard.
        last = getattr(view, "down_since", None) or getattr(view, "last_heard", None)
        if getattr(view, "link", "never") == "never" or not last:
            text = f"STATION {self.station_id} DOWN\nnever heard from"
        else:
            text = (f"STATION {self.station_id} DOWN\nsince {fmt.utc_time(last)}\n"
                    f"({fmt.duration(now - last)} ago)")
        self.down_label.setText(text)
        self.pages.setCurrentWidget(self.down_label)
        # Drop the picture: when the link returns, no stale frame flashes up first.
        self.image_item.clear()
        self._frame_key = None
        self._shown_status = None
        self._image_shape = None
        self.frame_id = None

    def _show_live(self, view) -> bool:
        """Show the view's frame and overlays; False when it is the frame already shown
        with the same station status (the refresh ticks faster than the streams)."""
        if self.is_down or self.pages.currentWidget() is not self.view:
            self.pages.setCurrentWidget(self.view)
        self.is_down = False
        image = getattr(view, "image", None)
        preview = getattr(view, "preview", None)
        if image is None:
            self.waiting.show()
            return True
        key = (getattr(preview, "frame_id", None), getattr(preview, "t", None)) if preview is not None else id(image)
        status = getattr(view, "status", None)
        if key == self._frame_key and status is self._shown_status:
            return False
        self._shown_status = status
        self.waiting.hide()
        if key != self._frame_key:
            self._frame_key = key
            self.image_item.setImage(display_image(image), autoLevels=False, levels=(0, 255))
            shape = (int(image.shape[0]), int(image.shape[1]))
            if shape != self._image_shape:
                self._image_shape = shape
                self.viewbox.setRange(QtCore.QRectF(0, 0, shape[1], shape[0]), padding=0.0)
                self.waiting.setPos(shape[1] / 2, shape[0] / 2)
        self.frame_id = getattr(preview, "frame_id", None)
        h, w = self._image_shape
        camera = getattr(view, "camera", None)
        if preview is not None and getattr(preview, "scale", None):
            # The station's own image ("sensor") may be rendered or binned below the
            # deployment camera's size: its size follows from the preview and its scale.
            self.scale = float(preview.scale)
            self.sensor_size = (round(w / self.scale), round(h / self.scale))
        elif camera is not None:
            self.scale = w / camera.width
            self.sensor_size = (int(camera.width), int(camera.height))
        else:
            self.scale, self.sensor_size = 1.0, (w, h)
        self._draw_overlays(view, preview)
        return True

    def _draw_overlays(self, view, preview) -> None:
        s = self.scale or 1.0
        h, w = self._image_shape or (0, 0)
        camera = getattr(view, "camera", None)
        if camera is not None:  # the principal point, at whatever resolution the preview has
            cx, cy = sensor_point_to_preview(camera.cx, camera.cy, w / camera.width)
        else:
            cx, cy = w / 2, h / 2
        arm, gap = 0.08 * min(w, h), 0.02 * min(w, h)
        self.crosshair.setData(
            x=np.array([cx - arm, cx - gap, cx + gap, cx + arm, cx, cx, cx, cx]),
            y=np.array([cy, cy, cy, cy, cy - arm, cy - gap, cy + gap, cy + arm]))

        overlay = dict(getattr(preview, "overlay", None) or {})
        status = getattr(view, "status", None)
        track = getattr(status, "track", None) or {}
        box = overlay.get("box")
        if box is not None and len(box) == 4:
            x, y, bw, bh = sensor_box_to_preview(box, s)
            self.box_item.setRect(QtCore.QRectF(x, y, bw, bh))
            self.box_item.show()
            ident = overlay.get("track_id", track.get("id"))
            state = overlay.get("state", track.get("state", ""))
            target = track.get("target")
            label = " ".join(str(p) for p in (f"#{ident}" if ident is not None else "", state,
                                               f"→ {target}" if target else "") if p)
            self.box_text.setText(label)
            self.box_text.setPos(x, y)
            self.box_text.show()
        else:
            self.box_item.hide()
            self.box_text.hide()
        dets = overlay.get("detections") or []
        if dets:
            arr = np.asarray(dets, dtype=float).reshape(-1, 3)
            xs = (arr[:, 0] + 0.5) * s
            ys = (arr[:, 1] + 0.5) * s
            sizes = np.maximum(arr[:, 2] * s * 1.6, 0.02 * max(w, 1))
            self.detections.setData(x=xs, y=ys, size=sizes)
        else:
            self.detections.setData(x=[], y=[])

    def _readout_text(self, view) -> str:
        status = getattr(view, "status", None)
        fps = getattr(view, "fps", None)
        fps_text = f"{fps:.1f} fps" if fps is not None else "– fps"
        if status is None:
            return f"az –  el –\npan –  tilt –\nmode –  ·  {fps_text}"
        zoom = getattr(status, "zoom", None)
        zoom_text = f"  ·  zoom {zoom:.2f}" if zoom is not None else ""
        return (f"az {fmt.azimuth_deg(status.az)}  el {fmt.deg(status.el)}\n"
                f"pan {fmt.deg(status.pan)}  tilt {fmt.deg(status.tilt)}\n"
                f"{status.mode}  ·  {fps_text}{zoom_text}")

    # ------------------------------------------------------------------ mouse
    def mouseReleaseEvent(self, event: QtGui.QMouseEvent) -> None:  # noqa: N802
        # A click on the header, the readout or the DOWN page; on the picture itself only a
        # click without drag counts (the view box reports it), so starting a box
        # selection never changes the controlled station (and the layout) under the mouse.
        inside_view = self.pages.currentWidget() is self.view and \
            self.pages.geometry().contains(event.position().toPoint())
        if event.button() == QtCore.Qt.MouseButton.LeftButton and not inside_view:
            self.clicked.emit(self.station_id)
        super().mouseReleaseEvent(event)

    def _on_drag(self, x0: float, y0: float, x1: float, y1: float) -> None:
        if self.is_down or self._image_shape is None or not self.scale or self.sensor_size is None:
            return
        box = preview_rect_to_sensor_box(x0, y0, x1, y1, self.scale, *self.sensor_size)
        if box[2] < MIN_BOX_SENSOR_PX or box[3] < MIN_BOX_SENSOR_PX:
            return
        self.box_selected.emit(self.station_id, box, int(self.frame_id) if self.frame_id is not None else -1)


def _set_text(label, text: str) -> None:
    """setText re-lays out the label even for the same text: skip it then."""
    if label.text() != text:
        label.setText(text)
