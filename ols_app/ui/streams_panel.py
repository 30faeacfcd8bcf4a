"""A grid of stream tiles, one per station of the deployment."""
from __future__ import annotations

import math

from PySide6 import QtCore, QtWidgets

from ols_app.ui import style
from ols_app.ui.stream_tile import StreamTile


class StreamsPanel(QtWidgets.QWidget):
    """Tiles in a near-square grid, in the deployment's station order."""

    station_clicked = QtCore.Signal(str)
    box_selected = QtCore.Signal(str, tuple, int)  # station, (x, y, w, h) sensor px, frame_id

    def __init__(self, station_ids: list[str], parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        self.setObjectName("streams_panel")
        self.tiles: dict[str, StreamTile] = {}
        grid = QtWidgets.QGridLayout(self)
        grid.setContentsMargins(2, 2, 2, 2)
        grid.setSpacing(4)
        columns = max(1, math.ceil(math.sqrt(len(station_ids))))
        for i, sid in enumerate(station_ids):
            tile = StreamTile(sid, style.station_colour(station_ids, sid))
            tile.clicked.connect(self.station_clicked)
            tile.box_selected.connect(self.box_selected)
            grid.addWidget(tile, i // columns, i % columns)
            self.tiles[sid] = tile
        self._controlled: str | None = None

    def set_controlled(self, station_id: str | None) -> None:
        if station_id == self._controlled:
            return
        self._controlled = station_id
        for sid, tile in self.tiles.items():
            tile.set_controlled(sid == station_id)

    def update_snapshot(self, snapshot) -> None:
        for sid, view in snapshot.stations.items():
            tile = self.tiles.get(sid)
            if tile is not None:
                tile.update_view(view, snapshot.t)
