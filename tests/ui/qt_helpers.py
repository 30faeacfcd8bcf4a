"""Helpers for the console tests: where an image pixel lands on screen, real mouse drags."""
from __future__ import annotations

import time

import numpy as np
from PySide6 import QtCore, QtGui, QtWidgets


def grab_array(widget: QtWidgets.QWidget) -> np.ndarray:
    """The widget as drawn, (H, W, 3) uint8 RGB."""
    image = widget.grab().toImage().convertToFormat(QtGui.QImage.Format.Format_RGB888)
    w, h, stride = image.width(), image.height(), image.bytesPerLine()
    buf = np.frombuffer(image.constBits(), np.uint8, count=stride * h).reshape(h, stride)
    return buf[:, : 3 * w].reshape(h, w, 3).copy()


def item_to_widget(tile, x: float, y: float) -> QtCore.QPoint:
    """Image-item coordinates (preview edge coordinates) -> pixel of the tile's GraphicsView."""
    # The image sits at the view origin with scale 1: item = view coordinates. The
    # ViewBox's own mapping applies a pending range change first (Qt's would not).
    scene = tile.viewbox.mapViewToScene(QtCore.QPointF(x, y))
    return tile.view.mapFromScene(scene)


def send_mouse(widget: QtWidgets.QWidget, etype, pos: QtCore.QPoint, button, buttons) -> None:
    local = QtCore.QPointF(pos)
    event = QtGui.QMouseEvent(etype, local, widget.mapToGlobal(local), button, buttons,
                              QtCore.Qt.KeyboardModifier.NoModifier)
    QtWidgets.QApplication.sendEvent(widget, event)


def drag(widget: QtWidgets.QWidget, start: QtCore.QPoint, end: QtCore.QPoint, steps: int = 8) -> None:
    """Press the left button at `start`, move in steps (button held), release at `end`.

    pyqtgraph drops mouse moves closer than 10 ms apart (its mouseRateLimit), so the
    steps are spaced like a hand's.
    """
    left = QtCore.Qt.MouseButton.LeftButton
    none = QtCore.Qt.MouseButton.NoButton
    send_mouse(widget, QtCore.QEvent.Type.MouseButtonPress, start, left, left)
    for i in range(1, steps + 1):
        p = QtCore.QPoint(round(start.x() + (end.x() - start.x()) * i / steps),
                          round(start.y() + (end.y() - start.y()) * i / steps))
        time.sleep(0.012)
        send_mouse(widget, QtCore.QEvent.Type.MouseMove, p, none, left)
    send_mouse(widget, QtCore.QEvent.Type.MouseButtonRelease, end, left, none)


def click(widget: QtWidgets.QWidget, pos: QtCore.QPoint) -> None:
    left = QtCore.Qt.MouseButton.LeftButton
    send_mouse(widget, QtCore.QEvent.Type.MouseButtonPress, pos, left, left)
    send_mouse(widget, QtCore.QEvent.Type.MouseButtonRelease, pos, left, QtCore.Qt.MouseButton.NoButton)
