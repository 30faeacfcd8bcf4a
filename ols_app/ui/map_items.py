"""Geometry and decorations for the map: covariance ellipses, field-of-view wedges, scale bar, north arrow.

Map coordinates are the world frame's East (x) and North (y) in metres, so north is
always up and the north arrow never turns.
"""
from __future__ import annotations

import math

import numpy as np
import pyqtgraph as pg
from pyqtgraph import functions as fn
from PySide6 import QtCore, QtGui


def covariance_ellipse(centre, covariance, k: float = 1.0, n: int = 72) -> np.ndarray:
    """Points (n+1, 2) of the k-sigma ellipse {p : (p-c)^T C^-1 (p-c) = k^2} of a 2x2 covariance.

    `centre` (2,) in metres, `covariance` the horizontal (East, North) block of a track's
    3x3 position covariance in m^2. A degenerate covariance gives a flat ellipse.
    """
    c = np.asarray(centre, dtype=float).reshape(2)
    cov = np.asarray(covariance, dtype=float)
    if cov.shape != (2, 2) or not np.all(np.isfinite(cov)):
        raise ValueError(f"covariance: expected a finite 2x2 matrix, got shape {cov.shape}")
    cov = 0.5 * (cov + cov.T)
    values, vectors = np.linalg.eigh(cov)
    radii = np.sqrt(np.clip(values, 0.0, None))
    angle = np.linspace(0.0, 2.0 * math.pi, n + 1)
    unit = np.stack([np.cos(angle), np.sin(angle)])  # (2, n+1)
    return c + (k * vectors @ (radii[:, None] * unit)).T


def fov_wedge(origin, azimuth: float, fov: float, radius: float, n: int = 24) -> np.ndarray:
    """Polygon (n+2, 2) of a horizontal field of view: apex at `origin` (E, N metres),
    centred on `azimuth` (rad, clockwise from north), `fov` wide (rad), `radius` long (m)."""
    o = np.asarray(origin, dtype=float).reshape(-1)[:2]
    a = azimuth + np.linspace(-fov / 2.0, fov / 2.0, n + 1)
    arc = np.stack([o[0] + radius * np.sin(a), o[1] + radius * np.cos(a)], axis=-1)
    return np.vstack([o, arc])


def nice_length(target: float) -> float:
    """The 1, 2 or 5 times a power of ten nearest below `target` (a scale bar's length)."""
    if not (math.isfinite(target) and target > 0):
        return 1.0
    exponent = math.floor(math.log10(target))
    base = 10.0 ** exponent
    for step in (5.0, 2.0, 1.0):
        if step * base <= target:
            return step * base
    return base


class AutoScaleBar(pg.ScaleBar):
    """A ScaleBar whose length follows the zoom: a round number near a fifth of the view."""

    def __init__(self, fraction: float = 0.2, **kwargs):
        super().__init__(size=100.0, suffix="m", **kwargs)
        self.fraction = fraction

    def updateBar(self) -> None:  # noqa: N802 (pyqtgraph naming)
        view = self.parentItem()
        if view is not None:
            (x0, x1), _ = view.viewRange()
            size = nice_length(self.fraction * abs(x1 - x0))
            if size != self.size:
                self.size = size
                self.text.setText(fn.siFormat(size, suffix="m"))
        super().updateBar()


class NorthArrow(pg.GraphicsWidgetAnchor, pg.GraphicsObject):
    """An 'N' over an arrow pointing up (map north is up); drawn in screen pixels."""

    def __init__(self, colour: str = "#d0d0d0"):
        pg.GraphicsObject.__init__(self)
        pg.GraphicsWidgetAnchor.__init__(self)
        self.colour = QtGui.QColor(colour)
        self.setAcceptedMouseButtons(QtCore.Qt.MouseButton.NoButton)

    def boundingRect(self) -> QtCore.QRectF:  # noqa: N802
        return QtCore.QRectF(0, 0, 28, 52)

    def paint(self, painter: QtGui.QPainter, *args) -> None:
        painter.setRenderHint(QtGui.QPainter.RenderHint.Antialiasing)
        painter.setPen(QtGui.QPen(self.colour, 1.5))
        painter.setBrush(QtGui.QBrush(self.colour))
        arrow = QtGui.QPolygonF([QtCore.QPointF(14, 16), QtCore.QPointF(22, 40), QtCore.QPointF(14, 34),
                                 QtCore.QPointF(6, 40)])
        painter.drawPolygon(arrow)
        painter.drawLine(QtCore.QPointF(14, 34), QtCore.QPointF(14, 50))
        font = painter.font()
        font.setBold(True)
        font.setPointSize(10)
        painter.setFont(font)
        painter.drawText(QtCore.QRectF(0, 0, 28, 16), QtCore.Qt.AlignmentFlag.AlignCenter, "N")
