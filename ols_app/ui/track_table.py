"""The track table: one row per track; selecting a row selects the track in every panel."""
from __future__ import annotations

import math

from PySide6 import QtCore, QtGui, QtWidgets

from ols_app.ui import format as fmt
from ols_app.ui import style

COLUMNS = ("ID", "Latitude", "Longitude", "UTM", "Height (m)", "Speed (m/s)", "Heading", "1σ (m)",
           "Stations", "Age", "Status")


def track_row(track) -> tuple[str, ...]:
    """The table's text for one TrackView."""
    lat, lon = float(track.lat), float(track.lon)
    utm = fmt.utm(lat, lon)  # one spelling (zone + latitude band) in every panel
    speed = float(track.speed)
    heading = fmt.azimuth_deg(track.heading, 0) if speed > 0.5 else "–"  # no heading when hovering
    return (
        str(track.id),
        f"{lat:.6f}",
        f"{lon:.6f}",
        utm,
        f"{float(track.alt):.1f}",
        f"{speed:.1f}",
        heading,
        f"{float(track.sigma_m):.1f}" if math.isfinite(track.sigma_m) else "–",
        ", ".join(track.stations),
        fmt.duration(track.age_s),
        str(getattr(track, "status", "")),
    )


class TrackTable(QtWidgets.QTableWidget):
    track_selected = QtCore.Signal(object)  # track id or None

    def __init__(self, parent: QtWidgets.QWidget | None = None):
        super().__init__(0, len(COLUMNS), parent)
        self.setObjectName("track_table")
        self.setHorizontalHeaderLabels(COLUMNS)
        self.setSelectionBehavior(QtWidgets.QAbstractItemView.SelectionBehavior.SelectRows)
        self.setSelectionMode(QtWidgets.QAbstractItemView.SelectionMode.SingleSelection)
        self.setEditTriggers(QtWidgets.QAbstractItemView.EditTrigger.NoEditTriggers)
        self.setFocusPolicy(QtCore.Qt.FocusPolicy.ClickFocus)
        self.verticalHeader().setVisible(False)
        self.horizontalHeader().setSectionResizeMode(QtWidgets.QHeaderView.ResizeMode.ResizeToContents)
        self.horizontalHeader().setStretchLastSection(True)
        self.setAlternatingRowColors(True)
        self.selected_id: str | None = None
        self._ids: list[str] = []
        self.itemSelectionChanged.connect(self._on_selection)

    def update_snapshot(self, snapshot) -> None:
        tracks = sorted(snapshot.tracks, key=lambda t: str(t.id))
        ids = [str(t.id) for t in tracks]
        self.blockSignals(True)
        try:
            if ids != self._ids:
                self.setRowCount(len(ids))
                self._ids = ids
            for row, track in enumerate(tracks):
                for col, text in enumerate(track_row(track)):
                    item = self.item(row, col)
                    if item is None:
                        item = QtWidgets.QTableWidgetItem(text)
                        self.setItem(row, col, item)
                    elif item.text() != text:
                        item.setText(text)
                self.item(row, 0).setForeground(QtGui.QBrush(QtGui.QColor(style.track_colour(track.id))))
            self._restore_selection()
        finally:
            self.blockSignals(False)
        if self.selected_id is not None and self.selected_id not in ids:
            self.selected_id = None  # the track ended
            self.track_selected.emit(None)

    def _restore_selection(self) -> None:
        if self.selected_id in self._ids:
            row = self._ids.index(self.selected_id)
            if self.currentRow() != row or not self.selectionModel().isRowSelected(row, QtCore.QModelIndex()):
                self.selectRow(row)
        else:
            self.clearSelection()

    def select_track(self, track_id: str | None) -> None:
        """Select a track's row from elsewhere (the map)."""
        self.selected_id = track_id
        self.blockSignals(True)
        try:
            self._restore_selection()
        finally:
            self.blockSignals(False)

    def _on_selection(self) -> None:
        rows = {index.row() for index in self.selectedIndexes()}
        track_id = self._ids[min(rows)] if rows and min(rows) < len(self._ids) else None
        if track_id != self.selected_id:
            self.selected_id = track_id
            self.track_selected.emit(track_id)
