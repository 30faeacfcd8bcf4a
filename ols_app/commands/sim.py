"""`ols sim render`: what one station's camera sees in a scenario, with the truth beside it
(`ols sim run` and `ols sim wizards` live in simrun.py and simwizards.py)."""
from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

import cv2
import numpy as np

from ols_app.commands.progress import ProgressLine
from ols_app.errors import ConfigError, OlsError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="the simulated world: render station views, headless runs, the technician",
                       description="The simulated world that stands in for field hardware.")
    s = p.add_subparsers(dest="sim_command", metavar="SUBCOMMAND")
    r = s.add_parser(
        "render",
        help="render one station's camera for a while (video or PNG frames + truth CSV)",
        description="Steps the scenario's clock frame by frame, drives the station's emulated PTU "
        "(over its TCP link, like a worker would) to follow a target, and writes the rendered "
        "frames with the ground truth: truth_targets.csv, truth_stations.csv and frames.csv "
        "(true and reported PTU angles, each target's true pixel and visibility).",
    )
    r.add_argument("--scenario", required=True, type=Path, help="scenario TOML file")
    r.add_argument("--station", required=True, help="station id")
    r.add_argument("--seconds", type=float, default=10.0, help="simulated seconds to render (10)")
    r.add_argument("--out", required=True, type=Path, help="output folder")
    r.add_argument("--start", type=float, default=0.0, help="seconds after the scenario start (0)")
    r.add_argument("--follow", default=None, help="target id the PTU follows (default: the first target)")
    r.add_argument("--scale", type=float, default=None, help="render scale (default: the scenario's)")
    r.add_argument("--png", action="store_true", help="write PNG frames instead of an MP4 video")
    r.set_defaults(func=run_render)
    from ols_app.commands.simrun import add_run_parser

    add_run_parser(s)
    from ols_app.commands.simwizards import add_wizards_parser

    add_wizards_parser(s)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run_render(args: argparse.Namespace) -> int:
    from ols_app.devices.ptu import open_ptu
    from ols_app.engine.kinematics import aim
    from ols_app.sim.clock import SimClock
    from ols_app.sim.scenario import load_scenario
    from ols_app.sim.truth import TruthLogger
    from ols_app.sim.world import SimWorld

    if not (args.seconds > 0 and math.isfinite(args.seconds)):
        raise ConfigError(f"--seconds: expected a positive number, got {args.seconds!r}")
    sc = load_scenario(args.scenario)
    target = sc.target(args.follow) if args.follow else (sc.targets[0] if sc.targets else None)
    clock = SimClock(sc.start_utc + args.start, paused=True)
    args.out.mkdir(parents=True, exist_ok=True)
    with SimWorld(sc, clock=clock, scale=args.scale) as world, TruthLogger(world.truth, args.out) as log:
        st = world.station(args.station)
        geom, cam = st.config.geometry, st.config.camera  # what the station believes
        ptu = open_ptu(st.device_uris()["ptu"], clock=clock)
        try:
            n = int(round(args.seconds * st.frame_rate))
            dt = 1.0 / st.frame_rate
            writer = None
            if not args.png:
                path = args.out / f"{args.station}.mp4"
                writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), st.frame_rate,
                                         (st.renderer.camera.width, st.renderer.camera.height), isColor=False)
                if not writer.isOpened():
                    raise OlsError(f"{path}: cannot write an MP4 video here; try --png")
            progress = ProgressLine(f"render {args.station}")
            with open(args.out / "frames.csv", "w", newline="") as fh:
                rows = csv.writer(fh)
                rows.writerow(["frame", "t", "pan_true", "tilt_true", "pan_reported", "tilt_reported",
                               "target", "u", "v", "visible"])
                for k in range(n):
                    t = clock.now()
                    if target is not None and bool(target.active(t - sc.start_utc)):
                        pos, _ = target.state(t - sc.start_utc + 0.5)  # lead a little
                        a = aim(geom, cam, point=pos, near=ptu.angles()[:2])
                        if a.reachable:
                            ptu.move_to(a.pan, a.tilt)
                    img = st.render(t)
                    log.log(t)
                    fr = st.last_frame
                    pan_r, tilt_r, _ = ptu.angles()
                    for tg in sc.targets:
                        if not bool(tg.active(t - sc.start_utc)):
                            continue
                        pos, _ = tg.state(t - sc.start_utc)
                        u, v = st.renderer.project(fr.pose, pos)
                        rows.writerow([k, f"{t:.6f}", f"{fr.pan:.9f}", f"{fr.tilt:.9f}", f"{pan_r:.9f}",
                                       f"{tilt_r:.9f}", tg.id, f"{u:.3f}", f"{v:.3f}",
                                       int(world.truth.visible(args.station, tg.id, t))])
                    if writer is not None:
                        writer.write(img)
                    else:
                        cv2.imwrite(str(args.out / f"{args.station}_{k:05d}.png"), img)
                    clock.step(dt)
                    progress(k + 1, n)
            if writer is not None:
                writer.release()
        finally:
            ptu.close()
    what = f"{n} PNG frames" if args.png else f"{args.station}.mp4 ({n} frames)"
    print(f"wrote {what}, frames.csv, truth_targets.csv and truth_stations.csv to {args.out}")
    return 0
