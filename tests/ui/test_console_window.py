"""Window-level behaviour: layout kept in QSettings, the track table and altitude plot,
the log and status bar, exports and recording, the malformed-config dialog, no display."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import EQUILATERAL, make_snapshot
from console_standin import T0, track_view
from PySide6 import QtCore, QtWidgets

from ols_app.ui.app import NO_DISPLAY_MESSAGE, display_problem

ROOT = Path(__file__).resolve().parents[2]


# ---------------------------------------------------------------- layout
def _new_window(qtbot, overview, settings):
    from ols_app.ui.main_window import MainWindow

    w = MainWindow(overview, settings=settings, joystick=None)
    w.timer.stop()
    qtbot.addWidget(w)
    w.show()
    qtbot.waitExposed(w)
    return w


def test_layout_is_saved_and_restored(qtbot, overview, settings):
    area = QtCore.Qt.DockWidgetArea
    w = _new_window(qtbot, overview, settings)
    assert w.dockWidgetArea(w.docks["map"]) == area.RightDockWidgetArea
    w.addDockWidget(area.LeftDockWidgetArea, w.docks["map"])
    w.docks["log"].hide()
    w.set_controlled("T2")
    w.close()

    w2 = _new_window(qtbot, overview, settings)
    assert w2.dockWidgetArea(w2.docks["map"]) == area.LeftDockWidgetArea
    assert not w2.docks["log"].isVisible() and w2.docks["tracks"].isVisible()
    assert w2.controlled == "T2"
    w2.reset_layout()
    assert w2.dockWidgetArea(w2.docks["map"]) == area.RightDockWidgetArea
    assert w2.docks["log"].isVisible()
    w2.close()


def test_a_layout_of_another_version_is_ignored(qtbot, overview, settings):
    from ols_app.ui import main_window

    area = QtCore.Qt.DockWidgetArea
    w = _new_window(qtbot, overview, settings)
    w.addDockWidget(area.LeftDockWidgetArea, w.docks["map"])
    settings.setValue("window_state", w.saveState(main_window.STATE_VERSION + 1))
    settings.sync()
    w.timer.stop()
    w.control.close()
    w2 = _new_window(qtbot, overview, settings)
    assert w2.dockWidgetArea(w2.docks["map"]) == area.RightDockWidgetArea


# ---------------------------------------------------------------- table, altitude, log, status
def test_track_table_rows_and_selection(window, overview, deployment):
    snap = make_snapshot(deployment)
    second = track_view(deployment, "trk-2", (-400.0, 100.0, 120.0), np.diag([25.0, 25.0, 100.0]),
                        velocity=(0.0, 0.0, 0.0), stations=("T2", "T3"))
    snap.tracks.append(second)
    overview.set_snapshot(snap)
    window.refresh_all()
    table = window.tracks
    assert table.rowCount() == 2
    assert [table.item(r, 0).text() for r in range(2)] == ["trk-1", "trk-2"]
    row = 1
    lat, lon, _h = deployment.frame.to_geodetic(second.position_enu)
    assert float(table.item(row, 1).text()) == pytest.approx(float(lat), abs=1e-6)
    assert float(table.item(row, 2).text()) == pytest.approx(float(lon), abs=1e-6)
    assert table.item(row, 6).text() == "–"  # hovering: no heading
    assert table.item(row, 7).text() == f"{np.sqrt(150.0):.1f}"
    assert table.item(row, 8).text() == "T2, T3"
    heading = table.item(0, 6).text()  # trk-1 flies (10, 5) m/s east-north: 63.4 deg
    assert heading == f"{np.degrees(np.arctan2(10.0, 5.0)):.0f}°"
    # Selecting a row selects the track everywhere.
    table.selectRow(row)
    assert window.selected_track == "trk-2" and window.map.selected_track == "trk-2"
    assert window.altitude.track_id == "trk-2"
    _, _, h = deployment.frame.to_geodetic(second.history[:, 1:4])
    assert np.allclose(window.altitude.heights, h)
    assert "trk-2" in window.altitude.title.text()
    # The selection survives refreshes, and ends with its track.
    window.refresh_all()
    assert table.selected_id == "trk-2" and table.currentRow() == row
    snap.tracks.pop()
    window.refresh_all()
    assert window.selected_track is None


def test_log_shows_back_end_entries_once_and_console_messages(window, overview):
    window.refresh_all()
    window.refresh_all()
    lines = list(window.log.lines)
    assert sum("T1 detected a target" in line for line in lines) == 1
    assert any("WARNING" in line and "link lost" in line for line in lines)
    window.station_panel.mode_buttons["scan"].click()
    assert overview.calls_of("set_mode") == [("O", "scan")]


def test_status_bar_links_recording_clock(window, overview, deployment):
    snap = make_snapshot(deployment, down=("T1",))
    snap.recording = {"path": "/x/rec.mcap", "bytes": 2_500_000, "messages": 1234}
    overview.set_snapshot(snap)
    window.refresh_all()
    assert window.status.links.text() == "links 3/4 up"
    assert window.status.recording.text() == "● REC 2.5 MB, 1234 msgs"
    assert window.status.clock.text() == "2026-06-15 10:00:00 UTC"  # T0
    assert window.record_action.isChecked()


def test_station_panel_shows_health_gps_clock(window, overview, deployment):
    window.set_controlled("T1")
    window.refresh_all()
    panel = window.station_panel
    assert "ptu" in panel.devices.text() and "ok" in panel.devices.text()
    t1 = deployment.station("T1")
    assert f"{t1.lat:.6f} N" in panel.gps.text() and "σh 0.8 m" in panel.gps.text()
    assert "offset +0.40 ms" in panel.clock.text()
    assert panel.mode_buttons["scan"].isChecked()


# ---------------------------------------------------------------- exports, recording
def test_exports_and_recording_go_to_the_back_end(window, overview, tmp_path):
    for fmt in ("geojson", "kml", "csv"):
        assert window.export_tracks(fmt, tmp_path / f"t.{fmt}") == tmp_path / f"t.{fmt}"
    assert overview.calls_of("export") == [(tmp_path / f"t.{f}", f) for f in ("geojson", "kml", "csv")]
    assert window.start_recording(tmp_path / "rec") == tmp_path / "rec"
    window.stop_recording()
    assert overview.calls_of("start_recording") == [(tmp_path / "rec",)]
    assert overview.calls_of("stop_recording") == [()]


def test_export_failure_is_a_message_not_a_crash(window, overview, tmp_path, qtbot):
    from ols_app.errors import OlsError

    def refuse(path, fmt):
        raise OlsError(f"export: cannot write {path}")

    overview.export = refuse
    assert window.export_tracks("kml", tmp_path / "x.kml") is None
    boxes = [w for w in QtWidgets.QApplication.topLevelWidgets() if w.objectName() == "error_box" and w.isVisible()]
    assert boxes and "cannot write" in boxes[-1].text()
    for b in boxes:
        b.close()


# ---------------------------------------------------------------- malformed config
def _bad_deployment(tmp_path) -> Path:
    text = EQUILATERAL.read_text(encoding="utf-8").replace("focal_length_mm = 7.0", 'focal_length_mm = "seven"', 1)
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_malformed_config_is_a_dialog_naming_the_key(qtbot, tmp_path):
    from ols_app.ui.console import open_deployment

    path = _bad_deployment(tmp_path)
    seen = {}

    def read_and_close():
        box = QtWidgets.QApplication.activeModalWidget()
        seen["title"] = box.windowTitle()
        seen["text"] = box.text() + "\n" + box.informativeText()
        box.done(0)

    QtCore.QTimer.singleShot(200, read_and_close)
    assert open_deployment(path) is None
    assert "stations[0].camera.focal_length_mm" in seen["text"]
    assert "expected a number" in seen["text"] and str(path) in seen["text"]
    assert "not valid" in seen["title"]


def test_valid_config_opens_without_a_dialog(qtbot):
    from ols_app.ui.console import open_deployment

    dep = open_deployment(EQUILATERAL)
    assert [s.id for s in dep.stations] == ["O", "T1", "T2", "T3"]


# ---------------------------------------------------------------- no display
def test_display_problem_rules():
    assert display_problem({}, "linux") == NO_DISPLAY_MESSAGE
    assert display_problem({"DISPLAY": ":0"}, "linux") is None
    assert display_problem({"WAYLAND_DISPLAY": "wayland-0"}, "linux") is None
    assert display_problem({"QT_QPA_PLATFORM": "offscreen"}, "linux") is None
    assert display_problem({}, "darwin") is None and display_problem({}, "win32") is None


def test_no_display_is_a_sentence_not_an_abort(overview):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM")}
    code = ("import sys\nfrom ols_app.ui.console import run_console\n"
            "sys.exit(run_console(None))\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert NO_DISPLAY_MESSAGE in proc.stderr
    assert "Traceback" not in proc.stderr


# ---------------------------------------------------------------- run_console
def test_run_console_runs_closes_and_saves_screenshots(qapp, overview, settings, tmp_path):
    from ols_app.ui.console import run_console

    shots = tmp_path / "shots"
    code = run_console(overview, settings=settings, joystick=None, duration_s=1.5, screenshot_dir=shots)
    assert code == 0
    names = sorted(p.name for p in shots.glob("console_*.png"))
    assert {"console_window.png", "console_streams.png", "console_map.png", "console_tracks.png"} <= set(names)
    from PySide6 import QtGui

    image = QtGui.QImage(str(shots / "console_window.png"))
    assert image.width() >= 800 and image.height() >= 600
    assert not any(w.isVisible() for w in QtWidgets.QApplication.topLevelWidgets()
                   if w.objectName() == "ols_console")
    assert settings.value("window_state") is not None  # the layout was saved on the way out
