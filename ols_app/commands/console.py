"""`ols demo` (the embedded simulated deployment with the console on it) and
`ols console` (the console on a real deployment)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ols_app.commands.worker import add_worker_log_level
from ols_app.errors import ConfigError

RESOURCES = Path(__file__).resolve().parents[2] / "resources"


def register(sub: argparse._SubParsersAction) -> None:
    d = sub.add_parser(
        "demo", help="the whole system on one machine: simulated stations as worker processes + the console",
        description="Starts the default simulated deployment (one worker process per station on the simulated "
        "world, real ZeroMQ links on 127.0.0.1) and opens the operator console on it. The stations scan, one "
        "detects the drone, the others are cued and a 3-D track forms on the map. Close the window (or Ctrl+C) "
        "to stop everything. Without a display: QT_QPA_PLATFORM=offscreen ols demo --duration 60 --screenshots DIR.")
    d.add_argument("--scenario", type=Path, default=RESOURCES / "scenarios" / "default.toml")
    d.add_argument("--scale", type=float, default=1.0, help="render scale of the simulated cameras (1.0)")
    d.add_argument("--fps", type=float, default=8.0, help="frame rate of every simulated camera (8)")
    d.add_argument("--duration", type=float, default=None, help="close by itself after this many seconds")
    d.add_argument("--screenshots", type=Path, default=None, help="save screenshots here before closing")
    d.add_argument("--record", type=Path, default=None, help="record everything (MCAP) into this folder")
    d.add_argument("--logs", type=Path, default=None, help="write the workers' logs into this folder")
    add_worker_log_level(d)
    d.set_defaults(func=run_demo)

    c = sub.add_parser("console", help="the operator console on a deployment's stations",
                       description="Connects to every station of the deployment file (their addresses) and "
                       "opens the console. The stations' workers run on their own machines (`ols worker`).")
    c.add_argument("--config", required=True, type=Path, help="deployment TOML file")
    c.add_argument("--keys", type=Path, default=None, help="CURVE key folder (console keypair + station public keys)")
    c.add_argument("--record", type=Path, default=None, help="record everything (MCAP) into this folder")
    c.add_argument("--cot", default=None, help="send Cursor-on-Target track events to udp://host:port")
    c.add_argument("--duration", type=float, default=None, help="close by itself after this many seconds")
    c.set_defaults(func=run_console_command)


def _no_display() -> bool:
    from ols_app.ui.app import display_problem

    problem = display_problem()
    if problem:
        print(f"ols: {problem}", file=sys.stderr)
        return True
    return False


def run_demo(args: argparse.Namespace) -> int:
    from ols_app.commands.simstack import SimStack
    from ols_app.ui.console import run_console

    if _no_display():  # say so before any process starts
        return 2
    if not args.scenario.exists():
        raise ConfigError(f"--scenario: no such file {args.scenario}")
    print(f"ols demo: starting {args.scenario.name}: one worker process per station, console next ...",
          file=sys.stderr)
    with SimStack(args.scenario, scale=args.scale, fps=args.fps, log_dir=args.logs, record_dir=args.record,
                  log_level=args.worker_log_level) as stack:
        code = run_console(stack.overview, duration_s=args.duration, screenshot_dir=args.screenshots)
    print("ols demo: stopped (all worker processes ended)", file=sys.stderr)
    return code


def run_console_command(args: argparse.Namespace) -> int:
    from ols_app.overview.backend import Overview
    from ols_app.ui.console import open_deployment, run_console

    if _no_display():
        return 2
    deployment = open_deployment(args.config)
    if deployment is None:
        return 1
    security = None
    if args.keys is not None:
        from ols_app.link.keys import client_security
        security = client_security(args.keys)
    with Overview(deployment, security=security, record_dir=args.record, cot_address=args.cot) as ov:
        return run_console(ov, duration_s=args.duration)
