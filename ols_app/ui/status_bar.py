"""The status bar: links up of total, recording, joystick, console frame rate, UTC clock."""
from __future__ import annotations

from PySide6 import QtWidgets

from ols_app.ui import format as fmt


def links_text(stations: dict) -> str:
    up = sum(1 for v in stations.values() if v.link == "up")
    return f"links {up}/{len(stations)} up"


def recording_text(recording: dict | None) -> str:
    if not recording:
        return "not recording"
    size = float(recording.get("bytes", 0) or 0)
    size_text = f"{size / 1e6:.1f} MB" if size >= 1e5 else f"{size / 1e3:.0f} kB"
    return f"● REC {size_text}, {int(recording.get('messages', 0) or 0)} msgs"


class StatusBar(QtWidgets.QStatusBar):
    def __init__(self, parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        self.setObjectName("status_bar")
        self.links = QtWidgets.QLabel("links –")
        self.links.setObjectName("status_links")
        self.recording = QtWidgets.QLabel("not recording")
        self.recording.setObjectName("status_recording")
        self.joystick = QtWidgets.QLabel("joystick: none")
        self.joystick.setObjectName("status_joystick")
        self.ui_rate = QtWidgets.QLabel("")
        self.clock = QtWidgets.QLabel("–")
        self.clock.setObjectName("status_clock")
        self.clock.setStyleSheet("font-family: monospace;")
        for w in (self.links, self.recording, self.joystick, self.ui_rate, self.clock):
            self.addPermanentWidget(w)

    def update_snapshot(self, snapshot, ui_fps: float | None = None) -> None:
        stations = snapshot.stations
        self.links.setText(links_text(stations))
        all_up = all(v.link == "up" for v in stations.values())
        self.links.setStyleSheet("" if all_up else "color: #ef5350; font-weight: bold;")
        self.recording.setText(recording_text(snapshot.recording))
        self.recording.setStyleSheet("color: #ef5350; font-weight: bold;" if snapshot.recording else "")
        self.clock.setText(fmt.utc_datetime(snapshot.t))
        if ui_fps is not None:
            self.ui_rate.setText(f"UI {ui_fps:.0f} fps")

    def set_joystick(self, text: str, warning: bool = False) -> None:
        self.joystick.setText(text)
        self.joystick.setStyleSheet("color: #f9a825; font-weight: bold;" if warning else "")
