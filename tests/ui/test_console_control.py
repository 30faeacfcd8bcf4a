"""Keyboard and joystick rate control: signs, modifiers, release, halt, a lost joystick."""
from __future__ import annotations

import math

import pytest
from PySide6 import QtCore, QtWidgets
from qt_helpers import click

from ols_app.devices.joystick import JoystickMapping
from ols_app.devices.keyboard import DEFAULT_MAPPING

Key = QtCore.Qt.Key
Mod = QtCore.Qt.KeyboardModifier
MAX_RATE = JoystickMapping().max_rate  # the console's default maximum rate (Shift)


def last_rates(overview):
    calls = overview.calls_of("set_rates")
    assert calls, "no rates were sent"
    return calls[-1]


def test_right_arrow_pans_clockwise_and_release_stops(window, overview, qtbot):
    target = window.streams  # any widget of the window
    qtbot.keyPress(target, Key.Key_Right)
    station, pan, tilt = last_rates(overview)
    assert station == "O"
    assert pan == pytest.approx(DEFAULT_MAPPING.normal * MAX_RATE) and pan > 0  # toward higher azimuth
    assert tilt == 0.0
    qtbot.keyRelease(target, Key.Key_Right)
    assert last_rates(overview) == ("O", 0.0, 0.0)


def test_up_tilts_up_left_pans_anticlockwise(window, overview, qtbot):
    target = window.streams
    qtbot.keyPress(target, Key.Key_Up)
    assert last_rates(overview)[1:] == (0.0, pytest.approx(DEFAULT_MAPPING.normal * MAX_RATE))
    qtbot.keyPress(target, Key.Key_Left)
    _, pan, tilt = last_rates(overview)
    assert pan < 0 and tilt > 0  # both held: diagonal
    qtbot.keyRelease(target, Key.Key_Up)
    qtbot.keyRelease(target, Key.Key_Left)
    qtbot.keyPress(target, Key.Key_Down)
    assert last_rates(overview)[2] < 0
    qtbot.keyRelease(target, Key.Key_Down)
    assert last_rates(overview) == ("O", 0.0, 0.0)


def test_shift_is_fast_ctrl_is_fine(window, overview, qtbot):
    target = window.streams
    qtbot.keyPress(target, Key.Key_Right, Mod.ShiftModifier)
    assert last_rates(overview)[1] == pytest.approx(DEFAULT_MAPPING.fast * MAX_RATE)
    qtbot.keyRelease(target, Key.Key_Right, Mod.ShiftModifier)
    qtbot.keyPress(target, Key.Key_Left, Mod.ControlModifier)
    assert last_rates(overview)[1] == pytest.approx(-DEFAULT_MAPPING.fine * MAX_RATE)
    qtbot.keyRelease(target, Key.Key_Left, Mod.ControlModifier)
    assert last_rates(overview)[1:] == (0.0, 0.0)


def test_auto_repeat_sends_nothing_new(window, overview, qtbot):
    qtbot.keyPress(window.streams, Key.Key_Right)
    n = len(overview.calls_of("set_rates"))
    for _ in range(5):
        QtWidgets.QApplication.sendEvent(window.streams, _key(QtCore.QEvent.Type.KeyPress, Key.Key_Right, True))
    assert len(overview.calls_of("set_rates")) == n
    qtbot.keyRelease(window.streams, Key.Key_Right)


def _key(etype, key, autorepeat=False):
    from PySide6 import QtGui

    return QtGui.QKeyEvent(etype, key, Mod.NoModifier, "", autorepeat)


def test_space_halts_from_any_widget(window, overview, qtbot):
    # Focus in the track table (which would use Space itself) still halts.
    window.tracks.setFocus()
    qtbot.keyPress(window.streams, Key.Key_Right)
    qtbot.keyClick(window.tracks, Key.Key_Space)
    assert overview.calls_of("halt") == [("O",)]
    # The key still held does not keep the unit moving after the halt.
    n = len(overview.calls)
    window.control._tick()
    assert all(c[0] != "set_rates" or c[2:] == (0.0, 0.0) for c in overview.calls[n:])
    qtbot.keyRelease(window.streams, Key.Key_Right)
    # The halt button of the station panel does the same.
    window.station_panel.halt_button.click()
    assert overview.calls_of("halt") == [("O",), ("O",)]


def test_halt_all_stations(window, overview):
    window.halt_all_action.trigger()
    assert sorted(c[0] for c in overview.calls_of("halt")) == sorted(window.station_ids)


def test_rates_follow_the_controlled_station(window, overview, qtbot):
    qtbot.keyPress(window.streams, Key.Key_Right)
    tile = window.streams.tiles["T3"]
    click(tile.view.viewport(), tile.view.viewport().rect().center())
    # The station left behind is stopped; the key held across the switch does not move T3.
    assert last_rates(overview) == ("O", 0.0, 0.0)
    window.control._tick()
    qtbot.keyRelease(window.streams, Key.Key_Right)
    assert not [c for c in overview.calls_of("set_rates") if c[0] == "T3" and c[1] != 0.0]
    qtbot.keyPress(window.streams, Key.Key_Right)
    assert last_rates(overview)[0] == "T3" and last_rates(overview)[1] > 0
    qtbot.keyRelease(window.streams, Key.Key_Right)
    assert last_rates(overview) == ("T3", 0.0, 0.0)


def test_losing_focus_stops_the_unit(window, overview, qtbot):
    qtbot.keyPress(window.streams, Key.Key_Up)
    QtWidgets.QApplication.sendEvent(window, QtCore.QEvent(QtCore.QEvent.Type.WindowDeactivate))
    assert last_rates(overview) == ("O", 0.0, 0.0)


def test_plus_minus_drive_the_zoom(window, overview, qtbot):
    # The overview station reports zoom 0.3 (make_snapshot); holding '+' zooms in.
    window.refresh_all()
    qtbot.keyPress(window.streams, Key.Key_Plus)
    for _ in range(3):
        qtbot.wait(120)
        window.control._tick()
    qtbot.keyRelease(window.streams, Key.Key_Plus)
    window.control._tick()
    positions = [p for s, p in overview.calls_of("zoom") if s == "O"]
    assert positions and all(p > 0.3 for p in positions)
    assert positions == sorted(positions)


def test_zoom_slider_shown_for_a_station_with_zoom(window, overview):
    panel = window.station_panel
    assert panel.zoom.isVisibleTo(panel)  # O has a zoom lens
    assert panel.zoom.value() == round(0.3 * 1000)
    window.set_controlled("T1")
    window.refresh_all()
    assert not panel.zoom.isVisibleTo(panel)


def test_mode_buttons_send_modes(window, overview):
    window.station_panel.mode_buttons["track"].click()
    window.station_panel.mode_buttons["manual"].click()
    assert overview.calls_of("set_mode") == [("O", "track"), ("O", "manual")]


@pytest.fixture
def joystick_window(qtbot, overview, settings):
    from ols_app.devices.joystick import Joystick, VirtualJoystick
    from ols_app.ui.main_window import MainWindow

    pytest.importorskip("pygame")
    mapping = JoystickMapping(dead_zone=0.1, expo=0.0)
    w = MainWindow(overview, settings=settings, joystick=Joystick(mapping))
    w.timer.stop()
    qtbot.addWidget(w)
    w.show()
    virtual = VirtualJoystick(axes=4, buttons=8)
    yield w, virtual
    virtual.detach()
    w.close()


def _rates_seen(overview, predicate):
    return any(predicate(c) for c in overview.calls_of("set_rates"))


def test_virtual_joystick_drives_the_station(joystick_window, overview, qtbot):
    window, virtual = joystick_window
    qtbot.waitUntil(lambda: window.control.joystick.connected, timeout=3000)
    assert window.status.joystick.text() == f"joystick: {window.control.joystick_name}" != "joystick: none connected"
    raw = virtual.set_axis(0, 1.0)  # stick right
    expected = (raw / 32768.0 - 0.1) / 0.9 * MAX_RATE  # linear mapping, dead zone 0.1
    qtbot.waitUntil(lambda: _rates_seen(overview, lambda c: c[1] == pytest.approx(expected, rel=1e-3)),
                    timeout=3000)
    assert last_rates(overview)[0] == "O" and last_rates(overview)[2] == 0.0
    virtual.set_axis(0, 0.0)
    virtual.set_axis(1, -1.0)  # pushed forward: SDL reports negative, the mapping inverts -> tilt up
    qtbot.waitUntil(lambda: last_rates(overview)[2] > 0.9 * MAX_RATE and last_rates(overview)[1] == 0.0,
                    timeout=3000)
    virtual.set_axis(1, 0.0)
    qtbot.waitUntil(lambda: last_rates(overview)[1:] == (0.0, 0.0), timeout=3000)
    # Button 0 is halt.
    virtual.set_button(0, True)
    qtbot.waitUntil(lambda: overview.calls_of("halt") == [("O",)], timeout=3000)
    virtual.set_button(0, False)


def test_lost_joystick_is_a_message_and_keys_keep_working(joystick_window, overview, qtbot):
    window, virtual = joystick_window
    qtbot.waitUntil(lambda: window.control.joystick.connected, timeout=3000)
    virtual.set_axis(0, 1.0)
    qtbot.waitUntil(lambda: last_rates(overview)[1] > 0.5 * MAX_RATE, timeout=3000)
    virtual.detach()
    qtbot.waitUntil(lambda: any("disconnected" in line for line in window.log.lines), timeout=3000)
    assert any("keyboard still works" in line for line in window.log.lines)
    assert window.status.joystick.text() == "joystick: lost"
    assert last_rates(overview) == ("O", 0.0, 0.0)  # the stick's last rate does not linger
    qtbot.keyPress(window.streams, Key.Key_Down)
    assert last_rates(overview)[2] == pytest.approx(-DEFAULT_MAPPING.normal * MAX_RATE)
    qtbot.keyRelease(window.streams, Key.Key_Down)
    assert last_rates(overview) == ("O", 0.0, 0.0)


def test_console_without_pygame_joystick_still_runs(window, overview, qtbot):
    # joystick=None: keyboard only, and the status bar says so.
    assert window.control.joystick is None
    assert window.status.joystick.text() == "joystick: none"
    qtbot.keyPress(window.streams, Key.Key_Right)
    assert last_rates(overview)[1] > 0
    qtbot.keyRelease(window.streams, Key.Key_Right)
    assert math.isclose(last_rates(overview)[1], 0.0)
