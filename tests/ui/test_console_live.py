"""The console on the real back end and the real link: Overview <-> ZeroMQ <-> stations.

The stations are LinkStations (a StationServer per station in this process, see
link_station.py): frames go through JPEG and the link and are decoded by the back end,
commands go out over the link, observations are fused by the back end's Fuser.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from console_standin import block_image
from link_station import LinkStation, with_free_addresses
from PySide6 import QtCore
from qt_helpers import click, drag, grab_array, item_to_widget

from ols_app.devices.joystick import JoystickMapping
from ols_app.devices.keyboard import DEFAULT_MAPPING
from ols_app.overview.backend import Overview

Key = QtCore.Qt.Key
MAX_RATE = JoystickMapping().max_rate
CHI2_3_999 = 16.27  # 99.9 % points of chi-square, 3 and 2 degrees of freedom
CHI2_2_999 = 13.82
TRUTH = np.array([300.0, 500.0, 200.0])  # ENU m, the target T1 and T2 observe in `fused`


def _start(deployment, targets: dict | None = None, label: str | None = None):
    dep = with_free_addresses(deployment)
    stations = {st.id: LinkStation(dep, st.id, block_image(st.camera.width, st.camera.height, seed=i),
                                   target=(targets or {}).get(st.id), seed=i, label=label)
                for i, st in enumerate(dep.stations)}
    ov = Overview(dep, lost_after_s=0.8).start()
    return dep, ov, stations


def _stop(ov, stations):
    ov.close()
    for s in stations.values():
        s.close()


@pytest.fixture
def live(deployment):
    dep, ov, stations = _start(deployment)
    yield ov, stations
    _stop(ov, stations)


def _window(qtbot, ov, settings, joystick=None):
    from ols_app.ui.main_window import MainWindow

    w = MainWindow(ov, settings=settings, joystick=joystick)
    qtbot.addWidget(w)
    w.show()
    qtbot.waitExposed(w)
    return w


def _all_tiles_live(window):
    return all(t.frame_id is not None and not t.is_down for t in window.streams.tiles.values())


def test_live_tiles_show_the_decoded_frames(qtbot, live, settings):
    ov, stations = live
    window = _window(qtbot, ov, settings)
    qtbot.waitUntil(lambda: _all_tiles_live(window), timeout=5000)
    for sid, tile in window.streams.tiles.items():
        shown = stations[sid].preview_image  # after JPEG, as the back end decodes it
        shot = grab_array(tile.view)
        h, w = shown.shape
        for r in (h // 8, 3 * h // 8, 5 * h // 8, 7 * h // 8):
            for c in (w // 8, 7 * w // 8):
                p = item_to_widget(tile, c + 0.5, r + 0.5)
                assert abs(int(shot[p.y(), p.x(), 0]) - int(shown[r, c])) <= 3, (sid, r, c)
        assert tile.scale == pytest.approx(0.25) and tile.sensor_size == (1280, 960)
    window.refresh_all()
    assert window.status.links.text() == "links 4/4 up"


def test_live_station_that_dies_shows_down(qtbot, live, settings):
    ov, stations = live
    window = _window(qtbot, ov, settings)
    qtbot.waitUntil(lambda: _all_tiles_live(window), timeout=5000)
    stations["T3"].close()
    tile = window.streams.tiles["T3"]
    qtbot.waitUntil(lambda: tile.is_down, timeout=5000)
    assert "STATION T3 DOWN" in tile.down_label.text() and "since" in tile.down_label.text()
    assert not any(t.is_down for sid, t in window.streams.tiles.items() if sid != "T3")


def test_live_arrow_keys_move_the_unit_the_right_way_and_space_halts(qtbot, live, settings):
    ov, stations = live
    window = _window(qtbot, ov, settings)
    qtbot.waitUntil(lambda: _all_tiles_live(window), timeout=5000)
    tile = window.streams.tiles["T2"]
    click(tile.view.viewport(), tile.view.viewport().rect().center())
    unit = stations["T2"]
    pan0, tilt0 = unit.angles()
    qtbot.keyPress(window.streams, Key.Key_Right)
    qtbot.keyPress(window.streams, Key.Key_Up)
    qtbot.waitUntil(lambda: unit.angles()[0] > pan0 + 0.02 and unit.angles()[1] > tilt0 + 0.02, timeout=3000)
    rates = unit.commands_of("rates")[-1]
    assert rates["pan_rate"] == pytest.approx(DEFAULT_MAPPING.normal * MAX_RATE)
    assert rates["tilt_rate"] == pytest.approx(DEFAULT_MAPPING.normal * MAX_RATE)
    # The reported azimuth grew too: the console's readout follows the unit clockwise.
    qtbot.waitUntil(lambda: window.last_snapshot.stations["T2"].status.pan > pan0 + 0.02, timeout=3000)
    qtbot.keyRelease(window.streams, Key.Key_Up)
    qtbot.keyRelease(window.streams, Key.Key_Right)
    qtbot.waitUntil(lambda: unit.rates == (0.0, 0.0), timeout=3000)
    qtbot.keyPress(window.streams, Key.Key_Left)
    qtbot.waitUntil(lambda: unit.rates[0] < 0, timeout=3000)
    qtbot.keyClick(window.streams, Key.Key_Space)
    qtbot.waitUntil(lambda: bool(unit.commands_of("halt")) and unit.rates == (0.0, 0.0), timeout=3000)
    qtbot.keyRelease(window.streams, Key.Key_Left)
    assert not stations["O"].commands_of("rates")  # nothing went to the other stations


def test_live_virtual_joystick_moves_the_unit(qtbot, live, settings):
    from ols_app.devices.joystick import Joystick, VirtualJoystick

    pytest.importorskip("pygame")
    ov, stations = live
    window = _window(qtbot, ov, settings, joystick=Joystick(JoystickMapping(dead_zone=0.1, expo=0.0)))
    virtual = VirtualJoystick(axes=4, buttons=8)
    try:
        qtbot.waitUntil(lambda: window.control.joystick.connected, timeout=3000)
        unit = stations["O"]  # the default controlled station
        pan0 = unit.angles()[0]
        virtual.set_axis(0, -0.5)  # stick left: anticlockwise
        qtbot.waitUntil(lambda: unit.angles()[0] < pan0 - 0.02, timeout=3000)
        assert unit.rates[0] == pytest.approx(-(0.5 - 0.1) / 0.9 * MAX_RATE, rel=1e-3)
        virtual.set_axis(0, 0.0)
        qtbot.waitUntil(lambda: unit.rates == (0.0, 0.0), timeout=3000)
    finally:
        virtual.detach()
        window.close()


def test_live_drag_selects_the_box_on_the_station(qtbot, live, settings):
    ov, stations = live
    window = _window(qtbot, ov, settings)
    qtbot.waitUntil(lambda: _all_tiles_live(window), timeout=5000)
    tile = window.streams.tiles["T1"]
    x0, y0, x1, y1 = 150.0, 100.0, 170.0, 115.0  # preview px: sensor box (600, 400, 80, 60)
    with qtbot.waitSignal(window.selection_done, timeout=5000) as done:
        drag(tile.view.viewport(), item_to_widget(tile, x0, y0), item_to_widget(tile, x1, y1))
    station, box, frame_id, target, error = done.args
    assert error is None and station == "T1" and target
    [sent] = stations["T1"].commands_of("select")
    zoom = (item_to_widget(tile, x1, y1).x() - item_to_widget(tile, x0, y0).x()) / (x1 - x0)
    tol = 1.0 / (zoom * 0.25) + 1.0
    assert np.allclose(sent["box"], (x0 / 0.25, y0 / 0.25, (x1 - x0) / 0.25, (y1 - y0) / 0.25), atol=tol)
    assert sent["target"] == target and sent["frame_id"] == frame_id > 0
    # The tile draws the station's tracked box where the station says.
    qtbot.waitUntil(lambda: tile.box_item.isVisible(), timeout=3000)
    r = tile.box_item.rect()
    assert np.allclose((r.x(), r.y(), r.width(), r.height()), np.array(sent["box"]) * 0.25)


def test_live_selection_is_cued_to_the_other_stations(qtbot, live, settings):
    ov, stations = live
    window = _window(qtbot, ov, settings)
    qtbot.waitUntil(lambda: _all_tiles_live(window), timeout=5000)
    tile = window.streams.tiles["T1"]
    with qtbot.waitSignal(window.selection_done, timeout=5000) as done:
        drag(tile.view.viewport(), item_to_widget(tile, 150.0, 100.0), item_to_widget(tile, 170.0, 115.0))
    target = done.args[3]
    assert target
    # T1 tracks it (its observations carry the target); the back end cues the stations that scan,
    # and they receive the cue over the link.
    others = [s for sid, s in stations.items() if sid != "T1"]
    qtbot.waitUntil(lambda: any(c.get("target") == target for s in others for c in s.commands_of("cue")),
                    timeout=5000)


@pytest.fixture
def fused(deployment):
    # Both stations report the target under one id, as after a handoff.
    dep, ov, stations = _start(deployment, targets={"T1": TRUTH, "T2": TRUTH}, label="X1")
    yield ov, stations
    _stop(ov, stations)


def test_live_map_track_lies_within_its_error_of_truth(qtbot, fused, settings):
    ov, _stations = fused
    window = _window(qtbot, ov, settings)

    def confirmed():
        snap = window.last_snapshot
        return snap is not None and any(t.status == "confirmed" for t in snap.tracks) and bool(window.map.tracks)

    qtbot.waitUntil(confirmed, timeout=10000)
    window.refresh_all()
    track = next(t for t in window.last_snapshot.tracks if t.status == "confirmed")
    p = np.asarray(track.position_enu)
    cov = np.asarray(track.covariance)
    err = p - TRUTH
    assert err @ np.linalg.solve(cov, err) < CHI2_3_999, (err, np.sqrt(np.diag(cov)))
    items = window.map.tracks[track.id]
    mx, my = items.marker.getData()
    marker = np.array([mx[0], my[0]])
    assert np.allclose(marker, p[:2])
    h = cov[:2, :2]
    d = marker - TRUTH[:2]
    assert d @ np.linalg.solve(h, d) < CHI2_2_999
    ex, ey = items.ellipses[0].getData()
    q = np.einsum("ij,jk,ik->i", np.column_stack([ex, ey]) - p[:2], np.linalg.inv(h),
                  np.column_stack([ex, ey]) - p[:2])
    assert np.allclose(q, 1.0, rtol=1e-6)
    # The table row and the altitude plot show the same track.
    row = window.tracks._ids.index(str(track.id))
    assert window.tracks.item(row, 0).text() == str(track.id)
    assert float(window.tracks.item(row, 4).text()) == pytest.approx(track.alt, abs=0.06)
    assert math.isfinite(window.altitude.heights[-1])
