"""Console tests run offscreen: the platform is chosen before Qt creates its application."""
from __future__ import annotations

import os

os.environ["QT_QPA_PLATFORM"] = "offscreen"
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from ols_app.config.deployment import load_deployment  # noqa: E402

from console_standin import (  # noqa: E402
    T0, LogEntry, OverviewSnapshot, RayView, SnapshotOverview, block_image, station_view, track_view,
)

ROOT = Path(__file__).resolve().parents[2]
EQUILATERAL = ROOT / "resources" / "deployments" / "equilateral.toml"
PREVIEW_W, PREVIEW_H = 320, 240  # a quarter of the 1280 x 960 sensor


@pytest.fixture(scope="session")
def deployment():
    return load_deployment(EQUILATERAL)


@pytest.fixture(scope="session", autouse=True)
def _pyqtgraph_config(qapp):
    from ols_app.ui.app import make_app

    make_app()  # the project's pyqtgraph options on pytest-qt's application


@pytest.fixture
def settings(tmp_path):
    from PySide6 import QtCore

    return QtCore.QSettings(str(tmp_path / "console.ini"), QtCore.QSettings.Format.IniFormat)


def make_snapshot(deployment, down: tuple[str, ...] = (), never: tuple[str, ...] = ()) -> OverviewSnapshot:
    stations = {}
    for i, st in enumerate(deployment.stations):
        link = "never" if st.id in never else "lost" if st.id in down else "up"
        img = block_image(PREVIEW_W, PREVIEW_H, seed=i) if link == "up" else None
        overlay = {"box": [600, 400, 80, 60], "detections": [[640.0, 430.0, 12.0]], "track_id": 3,
                   "state": "tracking"} if st.id == "T1" else {}
        stations[st.id] = station_view(deployment, st.id, img, link=link, overlay=overlay,
                                       zoom=0.3 if st.is_overview else None, frame_id=100 + i)
    track = track_view(deployment, "trk-1", (250.0, 400.0, 180.0),
                       [[400.0, 150.0, 0.0], [150.0, 100.0, 0.0], [0.0, 0.0, 900.0]])
    rays = []
    for sid in ("T1", "T2"):
        o = np.asarray(deployment.station(sid).geometry.position)
        d = track.position_enu - o
        rays.append(RayView(sid, T0, o, d / np.linalg.norm(d), "trk-1"))
    log = [LogEntry(T0 - 5, "info", "overview", "T1 detected a target"),
           LogEntry(T0 - 2, "warning", "T3", "link lost")]
    return OverviewSnapshot(T0, stations, [track], rays, log, None)


@pytest.fixture
def overview(deployment):
    return SnapshotOverview(deployment, make_snapshot(deployment))


@pytest.fixture
def window(qtbot, overview, settings):
    from ols_app.ui.main_window import MainWindow

    w = MainWindow(overview, settings=settings, joystick=None)
    w.timer.stop()  # tests refresh explicitly
    qtbot.addWidget(w)
    w.show()
    qtbot.waitExposed(w)
    w.refresh_all()
    yield w
    w.close()
