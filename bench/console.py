"""The console's frame rate and CPU on the real demo stack: 4 streams at the preview size.

Starts what `ols demo` starts (the default scenario, one `ols worker` process per station
rendering its camera, real ZeroMQ links on 127.0.0.1) and the console's MainWindow
(offscreen unless a display is set), waits until the stations hold a fused track (or
``--wait`` s), then measures for ``--seconds`` s:

- UI frame rate: refresh ticks the GUI thread completed per second (each tick pulls a
  snapshot and redraws what changed), with the median and 95th-percentile gap between
  ticks (a starved GUI thread shows as long gaps);
- frames shown: new preview frames each tile put on screen per second, next to the
  frames its station published (the console should show every frame it receives);
- CPU of the console process (GUI + back end + link), in cores, and split by thread:
  the GUI thread, and the back end's link thread where previews are JPEG-decoded (off
  the GUI thread), with the decode time per frame;
- the workers' CPU, for context: on a 2-core machine they share the cores with it.

Targets (the console issue): UI >= 25 fps, console process <= 1 core. Ratios are given
against them. Run: python bench/console.py [--seconds 20] [--wait 90] [--fps 8]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

TARGET_FPS = 25.0
TARGET_CORES = 1.0
TICK = os.sysconf("SC_CLK_TCK")


def thread_cpu(pid: int, tid: int | None = None) -> float:
    """CPU seconds of a process (or one of its threads) from /proc."""
    path = f"/proc/{pid}/stat" if tid is None else f"/proc/{pid}/task/{tid}/stat"
    try:
        fields = Path(path).read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / TICK


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="measurement window (20)")
    ap.add_argument("--wait", type=float, default=90.0, help="longest wait for a fused track first (90)")
    ap.add_argument("--fps", type=float, default=8.0, help="the simulated cameras' frame rate (8, as ols demo)")
    ap.add_argument("--scale", type=float, default=1.0, help="render scale (1.0, as ols demo)")
    args = ap.parse_args()

    from PySide6 import QtCore

    from ols_app.commands.simstack import SimStack
    from ols_app.ui.app import make_app
    from ols_app.ui.main_window import MainWindow

    app = make_app([])
    settings = QtCore.QSettings(str(Path(tempfile.mkdtemp()) / "bench.ini"), QtCore.QSettings.Format.IniFormat)
    scenario = ROOT / "resources" / "scenarios" / "default.toml"
    print(f"console bench: {scenario.name}, 4 worker processes at {args.fps:g} fps, scale {args.scale:g}, "
          f"{os.cpu_count()} cores; Qt platform {os.environ.get('QT_QPA_PLATFORM', 'native')}")
    with SimStack(scenario, scale=args.scale, fps=args.fps) as stack:
        t_start = time.monotonic()
        window = MainWindow(stack.overview, settings=settings, joystick=None)
        window.show()
        gui_tid = threading.get_native_id()
        link_tid = stack.overview._thread.native_id

        ticks: list[float] = []
        original_refresh = window.refresh

        def counted_refresh() -> None:
            original_refresh()
            ticks.append(time.monotonic())

        window.timer.timeout.disconnect()
        window.timer.timeout.connect(counted_refresh)

        state: dict = {"phase": "wait", "first_track": None}
        def frame_ids() -> dict[str, object]:
            return {sid: tile._frame_key for sid, tile in window.streams.tiles.items()}

        shown_counts = {sid: 0 for sid in window.streams.tiles}
        last_keys: dict[str, object] = {}

        def sample() -> None:  # 20 Hz: count new frames on each tile, watch for the track
            for sid, key in frame_ids().items():
                if key is not None and key != last_keys.get(sid):
                    last_keys[sid] = key
                    if state["phase"] == "measure":
                        shown_counts[sid] += 1
            snap = window.last_snapshot
            if state["phase"] == "wait":
                fused = [tr for tr in (snap.tracks if snap else []) if len(tr.stations) >= 2]
                waited = time.monotonic() - t_start
                if fused or waited > args.wait:
                    state["first_track"] = waited if fused else None
                    begin()

        def begin() -> None:
            state["phase"] = "measure"
            state["t0"] = time.monotonic()
            state["cpu0"] = time.process_time()
            state["gui0"] = thread_cpu(os.getpid(), gui_tid)
            state["link0"] = thread_cpu(os.getpid(), link_tid)
            state["workers0"] = {sid: thread_cpu(p.pid) for sid, p in stack.procs.items()}
            state["tick0"] = len(ticks)
            QtCore.QTimer.singleShot(int(args.seconds * 1000), finish)

        def finish() -> None:
            dt = time.monotonic() - state["t0"]
            state["result"] = dict(
                dt=dt, cpu=(time.process_time() - state["cpu0"]) / dt,
                gui=(thread_cpu(os.getpid(), gui_tid) - state["gui0"]) / dt,
                link=(thread_cpu(os.getpid(), link_tid) - state["link0"]) / dt,
                workers={sid: (thread_cpu(p.pid) - state["workers0"][sid]) / dt for sid, p in stack.procs.items()},
                ticks=np.array(ticks[state["tick0"]:]), snap=window.last_snapshot)
            app.quit()

        poll = QtCore.QTimer()
        poll.timeout.connect(sample)
        poll.start(50)
        app.exec()
        poll.stop()
        res = state["result"]
        snap = res["snap"]
        window.close()

        # JPEG decode time of one preview, as the link thread does it
        decode_ms = []
        for v in snap.stations.values():
            if v.preview is not None:
                buf = np.frombuffer(v.preview.jpeg, np.uint8)
                for _ in range(20):
                    t = time.perf_counter()
                    cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
                    decode_ms.append((time.perf_counter() - t) * 1e3)

    dt = res["dt"]
    gaps = np.diff(res["ticks"]) * 1e3
    fps = (len(res["ticks"]) - 1) / (res["ticks"][-1] - res["ticks"][0]) if len(res["ticks"]) > 1 else 0.0
    ft = state["first_track"]
    print(f"first fused track after {ft:.0f} s" if ft is not None else
          f"no fused track within {args.wait:.0f} s: measured anyway")
    tracking = {sid: (v.status.mode if v.status else "-") for sid, v in snap.stations.items()}
    print(f"station modes during the window's end: {tracking}")
    print(f"\nmeasured over {dt:.1f} s")
    print(f"UI frame rate        {fps:6.1f} fps   (target >= {TARGET_FPS:g}: ratio {fps / TARGET_FPS:.2f})")
    if len(gaps):
        print(f"  tick gap           median {np.median(gaps):.1f} ms, p95 {np.percentile(gaps, 95):.1f} ms, "
              f"max {gaps.max():.0f} ms")
    print(f"console process CPU  {res['cpu']:6.2f} cores (target <= {TARGET_CORES:g}: ratio "
          f"{res['cpu'] / TARGET_CORES:.2f})")
    print(f"  GUI thread         {res['gui']:6.2f} cores")
    print(f"  link thread        {res['link']:6.2f} cores (receives, decodes previews, fuses)")
    if decode_ms:
        print(f"  JPEG decode        {np.median(decode_ms):.2f} ms per preview "
              f"({snap.stations[next(iter(snap.stations))].image.shape[1]} px wide), on the link thread")
    print("frames shown per tile (new frames on screen / s, and the station's frame rate):")
    for sid, n in shown_counts.items():
        v = snap.stations.get(sid)
        print(f"  {sid:4s} {n / dt:5.1f} /s   station {getattr(v, 'fps', 0.0):4.1f} fps, link {getattr(v, 'link', '?')}")
    w = res["workers"]
    print("worker processes CPU: " + ", ".join(f"{sid} {c:.2f}" for sid, c in w.items())
          + f"  (sum {sum(w.values()):.2f} cores)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
