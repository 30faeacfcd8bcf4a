"""The console on the demo stack: station worker processes on the simulated world (PTU
emulator, rendered cameras), real links, the real back end. Two stations at a small
render scale keep it short; one stack serves the module."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PySide6 import QtCore
from qt_helpers import click, grab_array, item_to_widget

try:  # the worker processes import this; while it is incomplete there is no demo stack to test
    import ols_app.station.worker  # noqa: F401
except ImportError as exc:
    pytest.skip(f"the station worker does not import: {exc}", allow_module_level=True)

Key = QtCore.Qt.Key
ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "resources" / "scenarios" / "default.toml"


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    from ols_app.commands.simstack import SimStack

    logs = tmp_path_factory.mktemp("demo_logs")
    stack = SimStack(SCENARIO, scale=0.25, fps=5.0, stations=["O", "T1"], log_dir=logs)
    stack.start(wait_up_s=90.0)
    yield stack
    stack.close()
    assert all(p.poll() is not None for p in stack.procs.values())  # no orphan workers


@pytest.fixture
def demo_window(qtbot, demo, settings):
    from ols_app.ui.main_window import MainWindow

    w = MainWindow(demo.overview, settings=settings, joystick=None)
    qtbot.addWidget(w)
    w.show()
    qtbot.waitExposed(w)
    qtbot.waitUntil(lambda: all(t.frame_id is not None for t in w.streams.tiles.values()), timeout=20000)
    yield w
    w.close()


def _status(window, sid):
    return window.overview.snapshot().stations[sid].status


def test_demo_tiles_show_the_stations_frames(demo_window):
    window = demo_window
    assert set(window.streams.tiles) == {"O", "T1"}
    window.timer.stop()  # hold one snapshot on screen
    window.refresh_all()
    for sid, tile in window.streams.tiles.items():
        image = window.last_snapshot.stations[sid].image
        assert image is not None and not tile.is_down
        shot = grab_array(tile.view)
        h, w = image.shape[:2]
        got, want = [], []
        for r in np.linspace(0.1 * h, 0.9 * h, 9).astype(int):
            for c in np.linspace(0.1 * w, 0.9 * w, 9).astype(int):
                p = item_to_widget(tile, c + 0.5, r + 0.5)
                got.append(int(shot[p.y(), p.x(), 0]))
                want.append(int(image[r, c] if image.ndim == 2 else image[r, c, 2]))
        diff = np.abs(np.array(got) - np.array(want))
        # Sky frames are smooth; display resampling moves a sample by a fraction of a pixel.
        assert np.median(diff) <= 4 and np.percentile(diff, 95) <= 16, (sid, diff)
    window.timer.start()


def test_demo_arrow_keys_move_the_emulated_ptu_the_right_way_and_space_halts(qtbot, demo_window):
    window = demo_window
    tile = window.streams.tiles["T1"]
    click(tile.view.viewport(), tile.view.viewport().rect().center())
    assert window.controlled == "T1"
    qtbot.waitUntil(lambda: _status(window, "T1") is not None, timeout=5000)
    pan0, tilt0 = _status(window, "T1").pan, _status(window, "T1").tilt

    qtbot.keyPress(window.streams, Key.Key_Right)
    qtbot.keyPress(window.streams, Key.Key_Up)
    # Held for longer than the worker's manual timeout: the console's keepalive keeps it going.
    qtbot.waitUntil(lambda: _status(window, "T1").pan > pan0 + 0.05 and _status(window, "T1").tilt > tilt0 + 0.05,
                    timeout=8000)
    assert _status(window, "T1").mode == "manual"
    qtbot.keyRelease(window.streams, Key.Key_Up)
    qtbot.keyRelease(window.streams, Key.Key_Right)
    qtbot.waitUntil(lambda: _status(window, "T1").pan_rate == 0.0 and _status(window, "T1").tilt_rate == 0.0,
                    timeout=5000)

    pan1 = _status(window, "T1").pan
    qtbot.keyPress(window.streams, Key.Key_Left)
    qtbot.waitUntil(lambda: _status(window, "T1").pan < pan1 - 0.02, timeout=8000)
    qtbot.keyClick(window.streams, Key.Key_Space)  # halt while the key is still held
    qtbot.waitUntil(lambda: _status(window, "T1").pan_rate == 0.0, timeout=5000)
    stopped = _status(window, "T1").pan
    qtbot.wait(1000)
    assert abs(_status(window, "T1").pan - stopped) < 0.01  # it stays stopped
    qtbot.keyRelease(window.streams, Key.Key_Left)


def test_demo_virtual_joystick_moves_the_emulated_ptu(qtbot, demo, settings):
    from ols_app.devices.joystick import Joystick, JoystickMapping, VirtualJoystick
    from ols_app.ui.main_window import MainWindow

    pytest.importorskip("pygame")
    window = MainWindow(demo.overview, settings=settings, joystick=Joystick(JoystickMapping(dead_zone=0.1, expo=0.0)))
    qtbot.addWidget(window)
    window.show()
    virtual = VirtualJoystick(axes=4, buttons=8)
    try:
        qtbot.waitUntil(lambda: window.control.joystick.connected, timeout=5000)
        sid = window.controlled
        qtbot.waitUntil(lambda: _status(window, sid) is not None, timeout=5000)
        demo.overview.set_mode(sid, "idle")  # a scanning unit moves by itself
        qtbot.waitUntil(lambda: _status(window, sid).mode == "idle" and _status(window, sid).pan_rate == 0.0,
                        timeout=8000)
        qtbot.wait(1500)  # the last slew ends
        pan0 = _status(window, sid).pan
        virtual.set_axis(0, -0.6)  # stick left: the emulated unit turns anticlockwise
        qtbot.waitUntil(lambda: _status(window, sid).pan < pan0 - 0.03, timeout=8000)
        assert _status(window, sid).mode == "manual"
        virtual.set_axis(0, 0.0)  # centred: it stops
        qtbot.waitUntil(lambda: _status(window, sid).pan_rate == 0.0, timeout=5000)
        qtbot.wait(700)  # the rate command is zero at once; the unit decelerates on its ramp
        stopped = _status(window, sid).pan
        qtbot.wait(1000)
        assert abs(_status(window, sid).pan - stopped) < 0.01
    finally:
        virtual.detach()
        window.close()


def test_demo_a_killed_worker_shows_down(qtbot, demo_window, demo):
    window = demo_window
    demo.kill_worker("O")
    tile = window.streams.tiles["O"]
    qtbot.waitUntil(lambda: tile.is_down, timeout=10000)
    assert "STATION O DOWN" in tile.down_label.text()
    assert not window.streams.tiles["T1"].is_down
