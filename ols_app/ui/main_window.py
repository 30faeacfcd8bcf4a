"""The console's main window: stream tiles in the centre, dockable panels around them.

The window holds no fusion or device logic. A QTimer (~30 Hz) pulls
``overview.snapshot()`` and hands it to every panel; operator actions become the back
end's commands (``select``, ``set_rates``, ``halt``, ``set_mode``, ``zoom``, ``export``,
``start_recording``/``stop_recording``). Dock layout and window geometry are kept in
QSettings (organisation 'OLS').
"""
from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

from PySide6 import QtCore, QtGui, QtWidgets

from ols_app.errors import OlsError
from ols_app.ui import dialogs
from ols_app.ui.altitude_panel import AltitudePanel
from ols_app.ui.app import ORGANISATION
from ols_app.ui.control import RateControl
from ols_app.ui.log_panel import LogPanel
from ols_app.ui.map_panel import MapPanel
from ols_app.ui.station_panel import MODES, StationPanel
from ols_app.ui.status_bar import StatusBar
from ols_app.ui.streams_panel import StreamsPanel
from ols_app.ui.track_table import TrackTable
from ols_app.ui.wizards import add_wizard_menu

_log = logging.getLogger(__name__)

REFRESH_HZ = 30.0
STATE_VERSION = 1  # bump when docks are added or renamed: an old saved layout is then ignored
# Panels that need not redraw at the full rate: refresh every n-th tick.
MAP_EVERY = 3
SLOW_EVERY = 6


def default_settings() -> QtCore.QSettings:
    return QtCore.QSettings(ORGANISATION, "console")


class MainWindow(QtWidgets.QMainWindow):
    """The operator console over an overview back end (``overview.snapshot()`` and commands)."""

    # station, box (sensor px), frame id, target id or None, error text or None; emitted
    # on the GUI thread when a selection (which waits for the station's reply) is done.
    selection_done = QtCore.Signal(str, tuple, int, object, object)

    def __init__(self, overview, settings: QtCore.QSettings | None = None, joystick="auto",
                 refresh_hz: float = REFRESH_HZ, parent: QtWidgets.QWidget | None = None):
        super().__init__(parent)
        self.setObjectName("ols_console")
        self.overview = overview
        self.settings = settings if settings is not None else default_settings()
        deployment = overview.deployment
        # The back end watches the stations that have an address (all, in a full deployment).
        self.station_ids = [st.id for st in deployment.stations if st.address] or \
            [st.id for st in deployment.stations]
        self.setWindowTitle(f"OLS console — {deployment.name}")

        self.streams = StreamsPanel(self.station_ids)
        self.setCentralWidget(self.streams)
        self.map = MapPanel(overview.frame, deployment.landmarks, self.station_ids)
        self.altitude = AltitudePanel(overview.frame)
        self.tracks = TrackTable()
        self.station_panel = StationPanel(self.station_ids)
        self.log = LogPanel()
        self.status = StatusBar()
        self.setStatusBar(self.status)

        self.docks: dict[str, QtWidgets.QDockWidget] = {}
        area = QtCore.Qt.DockWidgetArea
        self._dock("map", "Map", self.map, area.RightDockWidgetArea)
        self._dock("altitude", "Altitude", self.altitude, area.RightDockWidgetArea)
        self._dock("station", "Station", self.station_panel, area.LeftDockWidgetArea)
        self._dock("tracks", "Tracks", self.tracks, area.BottomDockWidgetArea)
        self._dock("log", "Log", self.log, area.BottomDockWidgetArea)
        self.tabifyDockWidget(self.docks["tracks"], self.docks["log"])
        self.docks["tracks"].raise_()
        self.resizeDocks([self.docks["map"], self.docks["altitude"]], [520, 200], QtCore.Qt.Orientation.Vertical)
        self.resizeDocks([self.docks["map"], self.docks["station"]], [560, 300], QtCore.Qt.Orientation.Horizontal)
        self.resizeDocks([self.docks["tracks"]], [170], QtCore.Qt.Orientation.Vertical)

        self.control = RateControl(overview, self, joystick=joystick)
        self.control.message.connect(self._on_control_message)
        self.control.joystick_status.connect(self.status.set_joystick)
        if self.control.joystick is not None:
            self.status.set_joystick("joystick: none connected")
        else:
            self.status.set_joystick("joystick: none")

        self._build_actions()
        self._connect()

        self.controlled: str | None = None
        self.selected_track: str | None = None
        self.last_snapshot = None
        self.ui_fps: float | None = None
        self._ticks = 0
        self._last_refresh: float | None = None
        self._snapshot_failed = False
        self._failed_panels: set[str] = set()

        self.resize(1600, 1000)
        self._default_state = self.saveState(STATE_VERSION)
        self.restore_layout()
        last = self.settings.value("controlled_station")
        overview_id = next((st.id for st in deployment.stations if st.is_overview), None)
        first = overview_id if overview_id in self.station_ids else self.station_ids[0]
        self.set_controlled(last if last in self.station_ids else first)

        self.timer = QtCore.QTimer(self)
        self.timer.setTimerType(QtCore.Qt.TimerType.PreciseTimer)
        self.timer.setInterval(max(1, round(1000.0 / refresh_hz)))
        self.timer.timeout.connect(self.refresh)
        self.timer.start()

    # ------------------------------------------------------------------ construction
    def _dock(self, name: str, title: str, widget: QtWidgets.QWidget, where) -> None:
        dock = QtWidgets.QDockWidget(title, self)
        dock.setObjectName(f"dock_{name}")  # saveState keys docks by object name
        dock.setWidget(widget)
        self.addDockWidget(where, dock)
        self.docks[name] = dock

    def _build_actions(self) -> None:
        bar = self.menuBar()
        file_menu = bar.addMenu("&File")
        self.export_actions: dict[str, QtGui.QAction] = {}
        for fmt, (name, _filt, _suffix) in dialogs.EXPORT_FORMATS.items():
            act = file_menu.addAction(f"Export tracks as {name}…")
            act.triggered.connect(lambda _c=False, f=fmt: self.export_tracks(f))
            self.export_actions[fmt] = act
        file_menu.addSeparator()
        quit_act = file_menu.addAction("&Quit")
        quit_act.setShortcut(QtGui.QKeySequence.StandardKey.Quit)
        quit_act.triggered.connect(self.close)

        self.record_action = QtGui.QAction("● Record", self)
        self.record_action.setObjectName("record_action")
        self.record_action.setCheckable(True)
        self.record_action.setToolTip("Start or stop recording every station's messages")
        self.record_action.triggered.connect(self._on_record_toggled)
        record_menu = bar.addMenu("&Recording")
        record_menu.addAction(self.record_action)

        control_menu = bar.addMenu("&Control")
        halt = control_menu.addAction("Halt controlled station\tSpace")
        halt.triggered.connect(self.control.halt)
        self.halt_all_action = control_menu.addAction("Halt all stations")
        self.halt_all_action.setShortcut(QtGui.QKeySequence("Ctrl+Shift+Space"))
        self.halt_all_action.setShortcutContext(QtCore.Qt.ShortcutContext.ApplicationShortcut)
        self.halt_all_action.triggered.connect(self.halt_all)
        control_menu.addSeparator()
        for mode in MODES:
            act = control_menu.addAction(f"Mode: {mode}")
            act.triggered.connect(lambda _c=False, m=mode: self.controlled and self.set_mode(self.controlled, m))

        view_menu = bar.addMenu("&View")
        for dock in self.docks.values():
            view_menu.addAction(dock.toggleViewAction())
        view_menu.addSeparator()
        view_menu.addAction("Fit map to stations").triggered.connect(
            lambda: self.last_snapshot and self.map.fit_stations(self.last_snapshot.stations))
        view_menu.addAction("Reset layout").triggered.connect(self.reset_layout)
        add_wizard_menu(self)

        tools = self.addToolBar("Main")
        tools.setObjectName("toolbar_main")
        tools.addAction(self.record_action)
        tools.addAction(self.export_actions["geojson"])
        tools.addSeparator()
        tools.addAction(self.halt_all_action)

    def _connect(self) -> None:
        self.streams.station_clicked.connect(self.set_controlled)
        self.streams.box_selected.connect(self.select_box)
        self.station_panel.station_chosen.connect(self.set_controlled)
        self.station_panel.mode_requested.connect(self.set_mode)
        self.station_panel.halt_requested.connect(self._halt_from_panel)
        self.station_panel.zoom_requested.connect(self.zoom)
        self.tracks.track_selected.connect(self.select_track)
        self.map.track_clicked.connect(self.select_track)
        self.selection_done.connect(self._on_selection_done)

    # ------------------------------------------------------------------ layout
    def restore_layout(self) -> bool:
        geometry = self.settings.value("geometry")
        state = self.settings.value("window_state")
        if isinstance(geometry, QtCore.QByteArray):
            self.restoreGeometry(geometry)
        if isinstance(state, QtCore.QByteArray):
            return bool(self.restoreState(state, STATE_VERSION))
        return False

    def save_layout(self) -> None:
        self.settings.setValue("geometry", self.saveGeometry())
        self.settings.setValue("window_state", self.saveState(STATE_VERSION))
        if self.controlled:
            self.settings.setValue("controlled_station", self.controlled)
        self.settings.sync()

    def reset_layout(self) -> None:
        self.restoreState(self._default_state, STATE_VERSION)
        for dock in self.docks.values():
            dock.show()

    def closeEvent(self, event: QtGui.QCloseEvent) -> None:  # noqa: N802
        self.timer.stop()
        self.save_layout()
        self.control.close()
        super().closeEvent(event)

    # ------------------------------------------------------------------ refresh
    def refresh(self) -> None:
        """Pull one snapshot and update the panels (the slower ones every few ticks)."""
        try:
            snap = self.overview.snapshot()
        except Exception as exc:  # noqa: BLE001 - the console must stay up to show it
            if not self._snapshot_failed:
                self._snapshot_failed = True
                self.log.add("error", "console", f"overview snapshot failed: {exc!r}")
            return
        self._snapshot_failed = False
        self.last_snapshot = snap
        now = time.monotonic()
        if self._last_refresh is not None:
            dt = now - self._last_refresh
            if dt > 0:
                rate = 1.0 / dt
                self.ui_fps = rate if self.ui_fps is None else 0.9 * self.ui_fps + 0.1 * rate
        self._last_refresh = now
        first = self._ticks == 0
        self._ticks += 1

        self._guarded("streams", self.streams.update_snapshot, snap)
        if first or self._ticks % MAP_EVERY == 0:
            self._guarded("map", self.map.update_snapshot, snap)
            self._guarded("station panel", self.station_panel.update_snapshot, snap)
            view = snap.stations.get(self.controlled) if self.controlled else None
            status = getattr(view, "status", None)
            self.control.set_zoom_position(getattr(status, "zoom", None))
        if first or self._ticks % SLOW_EVERY == 0:
            self._guarded("track table", self.tracks.update_snapshot, snap)
            self._guarded("altitude", self.altitude.update_snapshot, snap)
            self._guarded("log", self.log.update_snapshot, snap)
            self._guarded("status bar", self.status.update_snapshot, snap, self.ui_fps)
            self.record_action.setChecked(bool(snap.recording))

    def _guarded(self, name: str, update, *args) -> None:
        """One panel failing on odd data must not stop the others (or the halt key)."""
        try:
            update(*args)
            self._failed_panels.discard(name)
        except Exception as exc:  # noqa: BLE001
            if name not in self._failed_panels:
                self._failed_panels.add(name)
                _log.exception("console: %s update failed", name)
                self.log.add("error", "console", f"{name} could not show the latest state: {exc!r}")

    def refresh_all(self) -> None:
        """Update every panel now (tests, screenshots)."""
        self._ticks = 0
        self.refresh()

    # ------------------------------------------------------------------ operator actions
    def _command(self, what: str, fn, *args):
        try:
            return fn(*args)
        except OlsError as exc:
            self.log.add("error", "console", f"{what}: {exc}")
            self.status.showMessage(f"{what} failed: {exc}", 8000)
            return None

    def _on_control_message(self, level: str, text: str) -> None:
        self.log.add(level, "control", text)
        if level in ("warning", "error"):
            self.status.showMessage(text, 6000)

    def set_controlled(self, station_id: str | None) -> None:
        """Make a station the one the keys and the stick drive (highlighted tile)."""
        if station_id not in self.station_ids or station_id == self.controlled:
            return
        self.controlled = station_id
        self.streams.set_controlled(station_id)
        self.station_panel.set_station(station_id)
        self.control.set_station(station_id)
        self.status.showMessage(f"controlling {station_id}", 3000)

    def select_box(self, station: str, box: tuple, frame_id: int) -> None:
        """A box dragged on a stream: the station tracks it and cues the others.

        ``overview.select`` waits for the station's reply, so it runs on a short-lived
        thread; :attr:`selection_done` reports the result on the GUI thread.
        """
        self.status.showMessage(f"{station}: selecting box {list(box)} …", 3000)

        def work() -> None:
            try:
                target = self.overview.select(station, box, frame_id)
                self.selection_done.emit(station, tuple(box), int(frame_id), target, None)
            except Exception as exc:  # noqa: BLE001 - reported to the operator, never a crash
                self.selection_done.emit(station, tuple(box), int(frame_id), None, str(exc))

        threading.Thread(target=work, name=f"select-{station}", daemon=True).start()

    def _on_selection_done(self, station: str, box: tuple, frame_id: int, target, error) -> None:
        if error is not None:
            self.log.add("error", "console", f"select on {station}: {error}")
            self.status.showMessage(f"select on {station} failed: {error}", 8000)
        else:
            self.status.showMessage(f"{station}: tracking target {target}; cue sent to the others", 8000)

    def set_mode(self, station: str, mode: str) -> None:
        self._command(f"mode {mode} on {station}", self.overview.set_mode, station, mode)

    def _halt_from_panel(self, station: str) -> None:
        if station == self.controlled:
            self.control.halt()
        else:
            self._command(f"halt {station}", self.overview.halt, station)

    def halt_all(self) -> None:
        self.control.release_all()
        for sid in self.station_ids:
            self._command(f"halt {sid}", self.overview.halt, sid)
        self.status.showMessage("halt sent to every station", 5000)

    def zoom(self, station: str, position: float) -> None:
        self._command(f"zoom {station}", self.overview.zoom, station, position)

    def select_track(self, track_id: str | None) -> None:
        self.selected_track = track_id
        self.map.set_selected_track(track_id)
        self.altitude.set_track(track_id)
        self.tracks.select_track(track_id)
        if self.last_snapshot is not None:
            self.altitude.update_snapshot(self.last_snapshot)

    def export_tracks(self, fmt: str, path: str | Path | None = None) -> Path | None:
        """Export the tracks (GeoJSON, KML or CSV); without `path` the operator is asked."""
        if path is None:
            path = dialogs.ask_export_path(self, fmt, str(self.settings.value("export_dir", "") or ""))
            if path is None:
                return None
        path = Path(path)
        try:
            self.overview.export(path, fmt)
        except (OlsError, OSError) as exc:
            self.log.add("error", "console", f"export {fmt} to {path}: {exc}")
            dialogs.error_box(self, "Export failed", f"Could not export the tracks to {path}:\n{exc}")
            return None
        self.settings.setValue("export_dir", str(path.parent))
        self.log.add("info", "console", f"tracks exported as {fmt} to {path}")
        self.status.showMessage(f"exported {path}", 5000)
        return path

    def _on_record_toggled(self, checked: bool) -> None:
        if checked:
            if self.start_recording() is None:
                self.record_action.setChecked(False)
        else:
            self.stop_recording()

    def start_recording(self, directory: str | Path | None = None) -> Path | None:
        if directory is None:
            directory = dialogs.ask_record_dir(self, str(self.settings.value("record_dir", "") or ""))
            if directory is None:
                return None
        directory = Path(directory)
        try:
            self.overview.start_recording(directory)
        except (OlsError, OSError) as exc:
            self.log.add("error", "console", f"recording into {directory}: {exc}")
            dialogs.error_box(self, "Recording failed", f"Could not start recording into {directory}:\n{exc}")
            return None
        self.settings.setValue("record_dir", str(directory))
        self.record_action.setChecked(True)
        self.log.add("info", "console", f"recording into {directory}")
        return directory

    def stop_recording(self) -> None:
        self._command("stop recording", self.overview.stop_recording)
        self.record_action.setChecked(False)
        self.log.add("info", "console", "recording stopped")
