"""`ols emulate <device>`: run a device emulator by hand until Ctrl-C.

    ols emulate ptu --profile d46-70 --port 4000     # TCP, like an E-series unit
    ols emulate ptu --profile d46-17 --pty --baud 9600

It prints where it listens (host:port or the pty path) and the URI to give a driver.
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading

from ols_app.errors import ConfigError


def _run_ptu(args: argparse.Namespace, stop: threading.Event | None = None, out=None) -> int:
    from ols_app.devices.ptu.emulator import PtuEmulator
    from ols_app.devices.ptu.profiles import get_profile

    out = out or sys.stdout
    profile = get_profile(args.profile)
    port = None if args.pty else (4000 if args.port is None else args.port)
    if port is not None and not 0 <= port <= 65535:
        raise ConfigError(f"--port must be 0..65535 (0 = any free port), got {port}")
    if args.baud is not None and args.baud <= 0:
        raise ConfigError(f"--baud must be a positive rate such as 9600, got {args.baud}")
    if threading.current_thread() is threading.main_thread():
        # Ctrl-C (SIGINT) stops it even when the parent left SIGINT ignored or blocked, as a
        # shell does for a job started with `&` and as some libraries do in their process
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        signal.signal(signal.SIGINT, signal.default_int_handler)
    emu = PtuEmulator(profile, pty=args.pty, tcp_port=port, seed=args.seed, baud=args.baud,
                      pan_sign=args.pan_sign, tilt_sign=args.tilt_sign)
    emu.start()
    try:
        where = emu.pty_path if args.pty else "%s:%d" % emu.tcp_address
        pacing = f", paced at {args.baud} baud 8N1" if args.baud else ""
        print(f"PTU-D46 emulator ({profile.name}{pacing}) listening on {where}", file=out)
        print(f"connect with: {emu.uri}", file=out, flush=True)
        stop = stop or threading.Event()
        while not stop.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        emu.close()
        print("emulator stopped", file=out, flush=True)
    return 0


_EMULATORS = {"ptu": _run_ptu}


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "emulate", help="run a device emulator (wire-level twin) until Ctrl-C",
        description="Run a wire-level device emulator so real drivers and tools can talk to it.")
    kinds = parser.add_subparsers(dest="device", metavar="DEVICE", required=True)
    ptu = kinds.add_parser("ptu", help="FLIR PTU-D46 pan-tilt unit (ASCII protocol)",
                           description="A PTU-D46 speaking its ASCII protocol over TCP or a pty.")
    ptu.add_argument("--profile", default="d46-70", choices=("d46-17", "d46-70"),
                     help="model to play (default d46-70)")
    where = ptu.add_mutually_exclusive_group()
    where.add_argument("--port", type=int, default=None,
                       help="TCP port on 127.0.0.1 (default 4000; 0 = any free port)")
    where.add_argument("--pty", action="store_true", help="serve a pseudo-terminal instead of TCP")
    ptu.add_argument("--baud", type=int, default=None,
                     help="pace bytes like an 8N1 serial line at this rate (e.g. 9600)")
    ptu.add_argument("--seed", type=int, default=0, help="seed of the emulator's noise")
    ptu.add_argument("--pan-sign", type=int, choices=(1, -1), default=1,
                     help="direction of the unit's pan steps against pan-clockwise (default 1)")
    ptu.add_argument("--tilt-sign", type=int, choices=(1, -1), default=1,
                     help="direction of the unit's tilt steps against tilt-up (default 1)")
    ptu.set_defaults(func=lambda args: _EMULATORS[args.device](args))
