"""The controlled station's health and its controls: mode buttons, halt, zoom."""
from __future__ import annotations

import html
import math

from PySide6 import QtCore, QtWidgets

from ols_app.ui import format as fmt
from ols_app.ui import style

MODES = ("idle", "scan", "track", "manual")
ZOOM_STEPS = 1000  # slider resolution of the normalised zoom position 0 (wide) .. 1 (tele)


def _finite(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _dot(colour: str) -> str:
    return f'<span style="color:{colour}">●</span>'


def devices_html(devices: dict | None) -> str:
    """Device health as coloured lines: '● ptu ok', '● camera stale (no frame for 2 s)'."""
    if not devices:
        return "<i>no device report</i>"
    lines = []
    for name, info in sorted(devices.items()):
        state = str(info.get("state", "?"))
        detail = str(info.get("detail", "") or "")
        colour = style.DEVICE_STATE_COLOURS.get(state, "#aaaaaa")
        text = f"{_dot(colour)} <b>{html.escape(name)}</b> {html.escape(state)}"
        if detail:
            text += f" <span style='color:#999'>({html.escape(detail)})</span>"
        lines.append(text)
    return "<br>".join(lines)


def gps_text(gps: dict | None) -> str:
    if not gps:
        return "no GPS"
    if not gps.get("fix"):
        return "no fix"
    parts = ["fix"]
    if _finite(gps.get("lat")) and _finite(gps.get("lon")):
        parts.append(fmt.latlon(float(gps["lat"]), float(gps["lon"])))
    if _finite(gps.get("alt")):
        parts.append(f"{float(gps['alt']):.1f} m HAE")
    if _finite(gps.get("sigma_h")):
        parts.append(f"σh {float(gps['sigma_h']):.1f} m")
    return ", ".join(parts)


def clock_text(clock: dict | None) -> str:
    if not clock:
        return "unknown"
    parts = [str(clock.get("source", "?"))]
    if _finite(clock.get("offset_s")):
        parts.append(f"offset {float(clock['offset_s']) * 1e3:+.2f} ms")
    if clock.get("quality") is not None:
        parts.append(f"quality {clock['quality']}")
    return ", ".join(parts)


class StationPanel(QtWidgets.QWidget):
    station_chosen = QtCore.Signal(str)
    mode_requested = QtCore.Signal(str, str)  # station, mode
    halt_requested = QtCore.Signal(str)
    zoom_requested = QtCore.Signal(str, float)  # station, position 0..1

    def __init__(self, station_ids: list[str], parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        self.setObjectName("station_panel")
        self.station_id: str | None = None

        self.chooser = QtWidgets.QComboBox()
        self.chooser.addItems(station_ids)
        self.chooser.setFocusPolicy(QtCore.Qt.FocusPolicy.NoFocus)  # arrows steer the PTU, not this
        self.chooser.activated.connect(lambda i: self.station_chosen.emit(self.chooser.itemText(i)))

        self.link = QtWidgets.QLabel("–")
        self.mode = QtWidgets.QLabel("–")
        self.ptu = QtWidgets.QLabel("–")
        self.devices = QtWidgets.QLabel("–")
        self.devices.setTextFormat(QtCore.Qt.TextFormat.RichText)
        self.devices.setWordWrap(True)
        self.gps = QtWidgets.QLabel("–")
        self.gps.setWordWrap(True)
        self.clock = QtWidgets.QLabel("–")
        self.track = QtWidgets.QLabel("–")
        for label in (self.link, self.mode, self.ptu, self.gps, self.clock, self.track):
            label.setWordWrap(True)  # new text never widens the dock (and moves the streams)
        form = QtWidgets.QFormLayout()
        form.addRow("Station", self.chooser)
        form.addRow("Link", self.link)
        form.addRow("Mode", self.mode)
        form.addRow("PTU", self.ptu)
        form.addRow("Devices", self.devices)
        form.addRow("GPS", self.gps)
        form.addRow("Clock", self.clock)
        form.addRow("Track", self.track)

        self.mode_buttons: dict[str, QtWidgets.QPushButton] = {}
        buttons = QtWidgets.QHBoxLayout()
        for mode in MODES:
            b = QtWidgets.QPushButton(mode.capitalize())
            b.setObjectName(f"mode_{mode}")
            b.setCheckable(True)
            b.setFocusPolicy(QtCore.Qt.FocusPolicy.NoFocus)  # Space must halt, never click a button
            b.clicked.connect(lambda _checked=False, m=mode: self._request_mode(m))
            buttons.addWidget(b)
            self.mode_buttons[mode] = b
        self.halt_button = QtWidgets.QPushButton("HALT (Space)")
        self.halt_button.setObjectName("halt_button")
        self.halt_button.setFocusPolicy(QtCore.Qt.FocusPolicy.NoFocus)
        self.halt_button.setStyleSheet("background-color: #b71c1c; color: white; font-weight: bold; padding: 6px;")
        self.halt_button.clicked.connect(lambda: self.station_id and self.halt_requested.emit(self.station_id))

        self.zoom_label = QtWidgets.QLabel("Zoom")
        self.zoom = QtWidgets.QSlider(QtCore.Qt.Orientation.Horizontal)
        self.zoom.setObjectName("zoom_slider")
        self.zoom.setRange(0, ZOOM_STEPS)
        self.zoom.setFocusPolicy(QtCore.Qt.FocusPolicy.NoFocus)
        self.zoom.sliderReleased.connect(self._send_zoom)
        self.zoom.actionTriggered.connect(self._on_zoom_action)
        zoom_row = QtWidgets.QHBoxLayout()
        zoom_row.addWidget(self.zoom_label)
        zoom_row.addWidget(self.zoom, 1)

        layout = QtWidgets.QVBoxLayout(self)
        layout.addLayout(form)
        layout.addLayout(buttons)
        layout.addWidget(self.halt_button)
        layout.addLayout(zoom_row)
        layout.addStretch(1)
        self._set_zoom_visible(False)

    def _set_zoom_visible(self, visible: bool) -> None:
        self.zoom.setVisible(visible)
        self.zoom_label.setVisible(visible)

    def set_station(self, station_id: str | None) -> None:
        self.station_id = station_id
        if station_id is not None:
            i = self.chooser.findText(station_id)
            if i >= 0:
                self.chooser.setCurrentIndex(i)

    def _request_mode(self, mode: str) -> None:
        if self.station_id:
            self.mode_requested.emit(self.station_id, mode)

    def _on_zoom_action(self, action: int) -> None:
        # Clicks on the groove and page steps change the value without a release.
        if action != QtWidgets.QAbstractSlider.SliderAction.SliderMove:
            QtCore.QTimer.singleShot(0, self._send_zoom)

    def _send_zoom(self) -> None:
        if self.station_id:
            self.zoom_requested.emit(self.station_id, self.zoom.value() / ZOOM_STEPS)

    def update_snapshot(self, snapshot) -> None:
        view = snapshot.stations.get(self.station_id) if self.station_id else None
        if view is None:
            self.link.setText("no station chosen")
            return
        latency = f", {view.latency_s * 1e3:.0f} ms" if view.latency_s is not None else ""
        since = f" since {fmt.utc_time(view.last_heard)}" if view.link != "up" and view.last_heard else ""
        colour = style.LINK_STATE_COLOURS.get(view.link, "#aaaaaa")
        self.link.setText(f"{view.link}{latency}{since}")
        self.link.setStyleSheet(f"color: {colour}; font-weight: bold;")
        status = view.status
        if status is None:
            self.mode.setText("–")
            self.ptu.setText("–")
            self.devices.setText("<i>no status yet</i>")
            self.gps.setText("–")
            self.clock.setText("–")
            self.track.setText("–")
            self._set_zoom_visible(False)
            return
        self.mode.setText(status.mode)
        for mode, button in self.mode_buttons.items():
            button.setChecked(mode == status.mode)
        self.ptu.setText(f"pan {fmt.deg(status.pan, 2)} tilt {fmt.deg(status.tilt, 2)}   "
                         f"az {fmt.azimuth_deg(status.az, 2)} el {fmt.deg(status.el, 2)}")
        self.devices.setText(devices_html(status.devices))
        self.gps.setText(gps_text(status.gps))
        self.clock.setText(clock_text(status.clock))
        track = status.track or {}
        if track:
            conf = track.get("confidence")
            conf_text = f" {float(conf):.2f}" if conf is not None else ""
            target = f" → {track['target']}" if track.get("target") else ""
            self.track.setText(f"#{track.get('id')} {track.get('state', '')}{conf_text}{target}")
        else:
            self.track.setText("none")
        zoom = getattr(status, "zoom", None)
        self._set_zoom_visible(zoom is not None)
        if zoom is not None and not self.zoom.isSliderDown():
            self.zoom.blockSignals(True)
            self.zoom.setValue(round(float(zoom) * ZOOM_STEPS))
            self.zoom.blockSignals(False)
