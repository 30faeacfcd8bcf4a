"""`ols worker`: the headless station worker, on real devices or on the simulated world."""
from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path

from ols_app.errors import ConfigError

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")


def add_worker_log_level(parser: argparse.ArgumentParser) -> None:
    """``--worker-log-level`` of the commands that start simulated workers."""
    parser.add_argument("--worker-log-level", default="INFO", type=str.upper, choices=LOG_LEVELS,
                        help="the workers' log level (DEBUG: what each scan and cue stare saw)")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "worker", help="run one tracking station (headless): devices, detection, tracking, steering, link",
        description="Opens the station's devices from the deployment file, binds its link (commands at the "
        "station's address port, streams at port+1, previews at port+2) and runs until interrupted. "
        "With --scenario the devices are the simulated world's twins (wire level) on a shared clock.")
    p.add_argument("--config", type=Path, help="deployment TOML file (default: the scenario's deployment)")
    p.add_argument("--station", required=True, help="station id in the deployment")
    p.add_argument("--address", help="override the station's link address (tcp://host:port)")
    p.add_argument("--keys", type=Path, help="CURVE key folder: <station>.key_secret and allowed/*.key")
    p.add_argument("--mode", default="scan", help="start mode: idle, scan or manual (scan)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--scenario", type=Path, help="run on the simulated world of this scenario file")
    p.add_argument("--sim-time", type=float, default=None,
                   help="simulated UTC at the wall-clock --anchor (shared by every process of a run)")
    p.add_argument("--anchor", type=float, default=None, help="time.monotonic() value the --sim-time refers to")
    p.add_argument("--scale", type=float, default=None, help="render scale (simulation)")
    p.add_argument("--fps", type=float, default=None, help="camera frame rate (simulation)")
    p.add_argument("--parent-pid", type=int, default=None,
                   help="stop when this process (the one that started the worker) is gone")
    p.add_argument("--log-level", default="INFO", type=str.upper, choices=LOG_LEVELS)
    p.set_defaults(func=run_worker)


def _watch_parent(pid: int, stop: threading.Event) -> None:
    """A worker started by a stack (demo, sim run, tests) must not outlive it: if that
    process dies without stopping us (killed, crashed), we are re-parented and stop."""
    while not stop.wait(1.0):
        if os.getppid() != pid:
            logging.getLogger(__name__).warning("the process that started this worker (%d) is gone: stopping", pid)
            stop.set()


def run_worker(args: argparse.Namespace) -> int:
    from ols_app.config.deployment import load_deployment
    from ols_app.link.transport import StationServer
    from ols_app.station.devices import StationDevices
    from ols_app.station.worker import StationWorker, WorkerOptions

    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.INFO),
                        format=f"%(asctime)s worker {args.station} %(levelname)s %(message)s", stream=sys.stderr)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    if args.parent_pid is not None:
        threading.Thread(target=_watch_parent, args=(args.parent_pid, stop), daemon=True).start()
    # the detector's kernels compiled (or loaded from their cache) before the first frame
    from ols_app.engine.vision.warmup import warm_up
    took = warm_up()
    if took > 2.0:
        logging.getLogger(__name__).info("station %s: compiled the sky detector's kernels in %.1f s "
                                         "(cached for the next start)", args.station, took)
    world = None
    if args.scenario is not None:
        from ols_app.sim.clock import SimClock
        from ols_app.sim.scenario import load_scenario
        from ols_app.sim.world import SimWorld

        sc = load_scenario(args.scenario)
        sim_time = sc.start_utc if args.sim_time is None else args.sim_time
        anchor = time.monotonic() if args.anchor is None else args.anchor
        clock = SimClock(sim_time + (time.monotonic() - anchor))
        world = SimWorld(sc, clock=clock, scale=args.scale, frame_rate=args.fps)
        deployment = load_deployment(args.config) if args.config else sc.deployment
        sim_station = world.station(args.station)
        uris, camera = sim_station.device_uris(), sim_station.camera
        from ols_app.devices.zoom.calibration import example_calibration
        zoom_cal = example_calibration()  # the simulated lens is the example 7-70 mm one
    else:
        if args.config is None:
            raise ConfigError("worker: give --config FILE (or --scenario for the simulated world)")
        deployment = load_deployment(args.config)
        clock = time.time
        st = deployment.station(args.station)
        uris, camera = {k: u.text for k, u in st.devices.items()}, None
        zoom_cal = None
        sim_uris = sorted(k for k, u in uris.items() if u.startswith("sim://"))
        if sim_uris:
            raise ConfigError(f"worker: station {args.station} has simulated devices ({', '.join(sim_uris)}); "
                              f"run it with --scenario, or set real device URIs in {args.config}")
    station = deployment.station(args.station)
    address = args.address or station.address
    if not address:
        raise ConfigError(f"worker: station {args.station} has no address in the deployment; give --address")
    if args.address:
        deployment = dataclasses.replace(deployment, stations=[
            dataclasses.replace(s, address=address) if s.id == args.station else s for s in deployment.stations])
    security = None
    if args.keys is not None:
        from ols_app.link.keys import server_security
        security = server_security(args.keys, args.station)
    devices = StationDevices.open(uris, clock=clock, camera=camera, zoom_calibration=zoom_cal)
    server = StationServer(args.station, address, security=security)
    try:
        worker = StationWorker(deployment, args.station, devices, server, clock=clock,
                               options=WorkerOptions(start_mode=args.mode))
        logging.getLogger(__name__).info("station %s up at %s (%dx%d)", args.station, address,
                                         devices.camera.width, devices.camera.height)
        worker.run(stop, duration=args.duration)
    finally:
        server.close()
        devices.close()
        if world is not None:
            world.close()
    return 0
