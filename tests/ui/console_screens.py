"""Screenshots of the console for the user guide, on the real back end and link.

    QT_QPA_PLATFORM=offscreen .venv/bin/python tests/ui/console_screens.py docs/images

Each station of the default scenario is a LinkStation (link_station.py) pointed at the
drone, showing a frame the simulator renders for it, and reporting bearings to the
drone's true position along its trajectory; the back end fuses them into a track. Writes
console_window.png, console_streams.png, one console_<panel>.png per dock, and
console_tile_down.png (a station whose link was lost).
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from ols_app.engine import kinematics as kin  # noqa: E402
from ols_app.sim import render as rd  # noqa: E402
from ols_app.sim.scenario import load_scenario  # noqa: E402
from ols_app.sim.world import SimWorld, render_environment  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "resources" / "scenarios" / "default.toml"
PREVIEW_SCALE = 0.375  # 480 px previews, as the worker sends them
T_REL = 150.0  # seconds into the scenario


def rendered_stations(scenario, t: float):
    """Per station: (frame, pan, tilt, tracked box in sensor px)."""
    world = SimWorld(scenario, scale=1.0)
    drone = scenario.targets[0]
    pos, _vel = drone.state(t - scenario.start_utc)
    out = {}
    for st in scenario.deployment.stations:
        aim = kin.aim(st.geometry, st.camera, point=pos)
        renderer = rd.Renderer(st.camera, render_environment(scenario, st.id, t), rd.Noise(read_noise_dn=2.0, seed=3),
                               psf_sigma_px=0.8)
        pose = world.truth.station_pose(st.id, aim.pan, aim.tilt)
        frame = renderer.render(pose, t, world.objects(t, st.id))
        u, v = renderer.project(pose, pos)
        box = (u - 12.0, v - 12.0, 24.0, 24.0) if np.isfinite(u) and np.isfinite(v) else None
        out[st.id] = (frame, aim.pan, aim.tilt, box)
    return out


def main(directory: str) -> list[Path]:
    from link_station import LinkStation, with_free_addresses
    from PySide6 import QtCore

    from ols_app.overview.backend import Overview
    from ols_app.ui.app import make_app
    from ols_app.ui.main_window import MainWindow
    from ols_app.ui.screenshots import save_screenshots

    scenario = load_scenario(SCENARIO)
    t_frame = scenario.start_utc + T_REL
    views = rendered_stations(scenario, t_frame)
    dep = with_free_addresses(scenario.deployment)
    drone = scenario.targets[0]
    wall0 = time.time()

    def truth(t: float) -> np.ndarray:  # the drone moves on from T_REL - 20 s in real time
        return drone.state(T_REL - 20.0 + (t - wall0))[0]

    stations = {}
    for i, st in enumerate(dep.stations):
        frame, pan, tilt, box = views[st.id]
        stations[st.id] = LinkStation(dep, st.id, frame, preview_scale=PREVIEW_SCALE, rate_hz=10.0,
                                      target=truth, seed=i, label="A1", pan=pan, tilt=tilt, box=box,
                                      mode="track" if st.id != "O" else "scan")
    app = make_app()
    overview = Overview(dep, lost_after_s=1.0).start()
    settings = QtCore.QSettings(str(Path(directory) / ".console_screens.ini"), QtCore.QSettings.Format.IniFormat)
    settings.clear()
    try:
        window = MainWindow(overview, settings=settings, joystick=None)
        window.resize(1600, 1000)
        window.show()
        deadline = time.monotonic() + 12.0
        while time.monotonic() < deadline:
            app.processEvents()
            time.sleep(0.02)
        snap = overview.snapshot()
        if snap.tracks:
            window.select_track(snap.tracks[0].id)
        written = save_screenshots(window, directory)
        stations["T3"].close()
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and not window.streams.tiles["T3"].is_down:
            app.processEvents()
            time.sleep(0.02)
        window.refresh_all()
        app.processEvents()
        path = Path(directory) / "console_tile_down.png"
        window.streams.tiles["T3"].grab().save(str(path))
        written.append(path)
        window.close()
    finally:
        overview.close()
        for s in stations.values():
            s.close()
        Path(settings.fileName()).unlink(missing_ok=True)
    return written


if __name__ == "__main__":
    for p in main(sys.argv[1] if len(sys.argv) > 1 else str(ROOT / "docs" / "images")):
        print(p)
