"""`ols sim run`: the whole system headless on the simulated world, and a report against
the ground truth: track RMSE per target, NEES, time to first fix, handoffs, per-station
detection statistics, latency, and the engine's predicted precision for the geometry."""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from ols_app.commands.progress import ProgressLine
from ols_app.commands.worker import add_worker_log_level
from ols_app.errors import ConfigError, OlsError

CHI2_3_95 = 7.815  # 95 % point of chi-square with 3 degrees of freedom


def add_run_parser(sub) -> None:
    r = sub.add_parser(
        "run", help="run the whole system headless on a scenario and report against the truth",
        description="Starts one worker process per station on the simulated world and the overview back "
        "end in this process, all over ZeroMQ on 127.0.0.1; after --duration s writes report.md, "
        "report.json, tracks.csv, observations.csv and plots into --report.")
    r.add_argument("--scenario", required=True, type=Path)
    r.add_argument("--duration", type=float, default=60.0, help="seconds to run (60)")
    r.add_argument("--report", required=True, type=Path, help="output folder")
    r.add_argument("--scale", type=float, default=0.5, help="render scale (0.5)")
    r.add_argument("--fps", type=float, default=10.0, help="camera frame rate of every station (10)")
    r.add_argument("--start", type=float, default=0.0, help="seconds after the scenario start")
    r.add_argument("--record", action="store_true", help="also record everything to an MCAP file in --report")
    r.add_argument("--config", type=Path, default=None,
                   help="deployment file the system believes (default: the scenario's); e.g. one the wizards "
                   "corrected. The world stands as the scenario's truth says either way")
    r.add_argument("--stations", default=None, help="comma-separated station ids to run (default: all)")
    add_worker_log_level(r)
    r.add_argument("--operator", default=None, metavar="STATION[:TARGET]",
                   help="a scripted operator slews STATION at TARGET (default: the first) after the start and "
                   "drags a box round it where its camera shows it, as in the console; the back end hands it on")
    r.set_defaults(func=run_sim)


def run_sim(args: argparse.Namespace) -> int:
    from ols_app.sim.scenario import load_scenario

    if not (args.duration > 0 and math.isfinite(args.duration)):
        raise ConfigError(f"--duration: expected positive seconds, got {args.duration!r}")
    sc = load_scenario(args.scenario)
    stations = [s.strip() for s in args.stations.split(",") if s.strip()] if args.stations else None
    for sid in stations or []:
        sc.deployment.station(sid)  # an unknown id is a ConfigError naming the known ones
    operator = None
    if args.operator:
        sid, _, target = args.operator.partition(":")
        sc.deployment.station(sid)
        if stations and sid not in stations:
            raise ConfigError(f"--operator: station {sid!r} is not among --stations {stations}")
        if not sc.targets:
            raise ConfigError(f"--operator: the scenario {args.scenario} has no targets")
        operator = (sid, sc.target(target) if target else sc.targets[0])
    report = simulate(sc, args.duration, args.report, scale=args.scale, fps=args.fps, start=args.start,
                      stations=stations, config=args.config, operator=operator, record=args.record,
                      log_level=args.worker_log_level)
    print(summary_text(report))
    return 0


def simulate(sc, duration: float, report_dir: Path, *, scale: float = 0.5, fps: float = 10.0, start: float = 0.0,
             stations: list[str] | None = None, config: Path | None = None, operator=None, record: bool = False,
             quiet: bool = False, log_level: str = "INFO") -> dict:
    """One headless run of `duration` s (see :func:`run_sim`); writes the report into
    `report_dir` and returns it. ``operator``: (station id, Target) for
    :func:`operator_select` right after the start."""
    from ols_app.commands.simstack import SimStack

    report_dir.mkdir(parents=True, exist_ok=True)
    stack = SimStack(sc, scale=scale, fps=fps, log_dir=report_dir / "logs", start_offset_s=start,
                     record_dir=(report_dir / "recording") if record else None, config=config, stations=stations,
                     log_level=log_level)
    progress = ProgressLine("sim run") if not quiet else (lambda *_: None)
    t_wall0 = time.monotonic()
    with stack:
        t0 = stack.clock()
        if operator is not None:
            operator_select(stack, *operator)
        while (elapsed := stack.clock() - t0) < duration:
            progress(int(min(elapsed, duration)), int(math.ceil(duration)))
            time.sleep(0.5)
        progress(int(math.ceil(duration)), int(math.ceil(duration)))
        report = build_report(stack, sc, t0, stack.clock())
    report["wall_s"] = time.monotonic() - t_wall0
    write_report(report, stack, report_dir)
    return report


# ------------------------------------------------------------------ scripted operator
def operator_select(stack, station: str, target, lead_s: float = 1.5, settle_s: float = 15.0) -> str:
    """What an operator does at the console: slew `station` at where `target` will be
    after the slew, then drag a 32 px box round it where the camera shows it (the TRUE
    pose: what the picture shows, whatever the deployment file believes). Returns the
    global target id the back end gave the selection."""
    from ols_app.engine import geodesy
    from ols_app.engine import kinematics as kin

    sc, ov = stack.scenario, stack.overview
    eye = ov.snapshot().stations[station].position_enu
    pos, _ = target.state(stack.clock() + lead_s - sc.start_utc)
    az, el, _ = (float(x) for x in geodesy.enu_to_aer(pos - eye))
    ov.goto(station, az, el)
    end = time.monotonic() + settle_s
    while True:
        st = ov.snapshot().stations[station].status
        if st is not None and st.mode == "manual" and abs(st.el - el) < 3e-3 and \
                abs((st.az - az + math.pi) % (2 * math.pi) - math.pi) < 3e-3:
            break
        if time.monotonic() > end:
            raise OlsError(f"operator: station {station} did not slew to {target.id} within {settle_s:g} s")
        time.sleep(0.1)
    time.sleep(1.5)  # the operator sees the drone on the stream and drags a box round it
    st = ov.snapshot().stations[station].status
    pan, tilt = sc.station_truth(station).true_joint_angles(st.pan, st.tilt)
    cam = sc.deployment.station(station).camera.scaled(stack.scale)
    pos, _ = target.state(stack.clock() - sc.start_utc)
    u, v = (float(x) for x in kin.world_to_pixel(sc.true_geometry(station), cam, float(pan), float(tilt), pos))
    half = 16.0
    if not (half < u < cam.width - half and half < v < cam.height - half):
        raise OlsError(f"operator: {target.id} is not in {station}'s picture after the slew (pixel {u:.0f}, {v:.0f})")
    return ov.select(station, (u - half, v - half, 2 * half, 2 * half))


# ------------------------------------------------------------------ report
def build_report(stack, sc, t0: float, t1: float) -> dict:
    """Figures of one run against the scenario's truth (plain data, JSON-ready)."""
    from ols_app.engine.precision import AngularBudget, point_covariance

    ov = stack.overview
    dep = stack.deployment
    eyes = {sid: v.position_enu for sid, v in ov.snapshot().stations.items()}
    opts = dep.options
    targets = {}
    log = ov.track_log
    by_track: dict[str, list] = {}
    for t, tid, pos, cov, seen in log:
        by_track.setdefault(tid, []).append((t, pos, cov, seen))
    for target in sc.targets:
        best = None
        for tid, rows in by_track.items():
            ts = np.array([r[0] for r in rows])
            truth, _ = target.state(ts - sc.start_utc)
            err = np.array([r[1] for r in rows]) - truth
            rms = float(np.sqrt(np.mean(np.sum(err**2, axis=1))))
            if best is None or (len(rows) > 5 and rms < best[1]) or (best is not None and len(best[2]) <= 5):
                best = (tid, rms, rows, err)
        entry: dict = {"id": target.id, "matched_track": None}
        if best is not None and best[1] < 200.0:
            tid, rms, rows, err = best
            covs = np.array([r[2] for r in rows])
            nees = np.einsum("ni,nij,nj->n", err, np.linalg.inv(covs), err)
            ts = np.array([r[0] for r in rows])
            truth, _ = target.state(ts - sc.start_utc)
            seen = [s for s in eyes]
            cam = dep.station(seen[0]).camera
            # Each station's bearing sigma as the back end models it: pixel noise and PTU steps,
            # and the pointing sigma of its stationing (the file's per-station ones, else the budget's).
            sensor = AngularBudget.from_parts(pixel_sigma_px=opts.pixel_sigma_px, angle_per_pixel=cam.angle_per_pixel
                                              / stack.scale, ptu_resolution=opts.ptu_resolution).total
            sigma = {s: math.hypot(sensor, dep.pointing_sigma(s)) for s in eyes}
            def predicted(point, ids) -> float:  # the Cramer-Rao 1-sigma of a fix by these stations
                cov = point_covariance(point, np.array([eyes[s] for s in ids]), np.array([sigma[s] for s in ids]))
                return math.sqrt(np.trace(cov)) if np.all(np.isfinite(cov)) else math.nan

            st_obs = _stations_per_epoch(ov, ts)
            pred = [predicted(p, st_obs[k] if len(st_obs[k]) >= 2 else list(eyes)) for k, p in enumerate(truth)]
            # the epochs two or more stations' rays updated (the rest are bearing-only updates,
            # whose reported error is large along the one ray): the precision of a fix
            tri = np.array([len(r[3]) >= 2 for r in rows])
            pred_tri = [predicted(truth[k], [s for s in rows[k][3] if s in eyes]) for k in np.nonzero(tri)[0]]
            entry.update({
                "triangulated_share": float(np.mean(tri)),
                "rmse_triangulated_m": float(np.sqrt(np.mean(np.sum(err[tri] ** 2, axis=1)))) if tri.any() else None,
                "median_error_triangulated_m": float(np.median(np.linalg.norm(err[tri], axis=1))) if tri.any() else None,
                "predicted_sigma_triangulated_median_m": float(np.nanmedian(pred_tri))
                if np.any(np.isfinite(pred_tri)) else None,
                "nees_mean_triangulated": float(np.mean(nees[tri])) if tri.any() else None,
                "matched_track": tid, "epochs": len(rows), "rmse_m": rms,
                "rmse_h_m": float(np.sqrt(np.mean(np.sum(err[:, :2] ** 2, axis=1)))),
                "rmse_v_m": float(np.sqrt(np.mean(err[:, 2] ** 2))),
                "median_error_m": float(np.median(np.linalg.norm(err, axis=1))),
                "reported_sigma_median_m": float(np.median(np.sqrt(np.trace(covs, axis1=1, axis2=2)))),
                "predicted_sigma_median_m": float(np.nanmedian(pred)) if np.any(np.isfinite(pred)) else None,
                "nees_mean": float(np.mean(nees)), "nees_median": float(np.median(nees)),
                "nees_within_95": float(np.mean(nees < CHI2_3_95)),
                "time_to_first_fix_s": float(ts[0] - max(t0, sc.start_utc + float(target.start))),
                "range_m": [float(np.min(np.linalg.norm(truth - eyes[s], axis=1))) for s in list(eyes)[:1]],
            })
        targets[target.id] = entry
    stations = {}
    snap = ov.snapshot()
    for sid, v in snap.stations.items():
        obs = [o for o in ov.observations if o.station == sid]
        lat = np.array([a - e for (s, e, a) in ov.arrivals if s == sid]) if ov.arrivals else np.array([])
        stations[sid] = {
            "link": v.link, "observations": len(obs), "tracks": len({o.track_id for o in obs}),
            "first_observation_s": (obs[0].t - t0) if obs else None, "fps": v.fps,
            "mode": v.status.mode if v.status is not None else None,
            "latency_median_ms": float(np.median(lat) * 1e3) if lat.size else None,
            "latency_p99_ms": float(np.percentile(lat, 99) * 1e3) if lat.size else None,
            "missing": v.missing,
        }
    stack.report_data = {"track_log": list(ov.track_log), "observations": list(ov.observations), "eyes": eyes,
                         "targets": dict(ov.tasker._map)}
    return {"scenario": sc.name, "duration_s": t1 - t0, "start_utc": t0, "targets": targets, "stations": stations,
            "handoffs": [dict(h, t=h["t"] - t0) for h in ov.tasker.handoffs],
            "tracks": sorted(by_track), "scale": stack.scale, "fps": stack.fps}


def _stations_per_epoch(ov, ts: np.ndarray) -> list[list[str]]:
    """Which stations had an observation within 0.3 s of each epoch."""
    by = {}
    for o in ov.observations:
        by.setdefault(o.station, []).append(o.t)
    out = []
    for t in ts:
        out.append([s for s, tt in by.items() if np.min(np.abs(np.asarray(tt) - t)) < 0.3])
    return out


def summary_text(report: dict) -> str:
    lines = [f"sim run: {report['scenario']}, {report['duration_s']:.0f} s simulated "
             f"({report.get('wall_s', 0):.0f} s wall), scale {report['scale']}, {report['fps']:g} fps"]
    for tid, t in report["targets"].items():
        if t["matched_track"] is None:
            lines.append(f"  {tid}: no track")
            continue
        lines.append(
            f"  {tid}: track {t['matched_track']}, {t['epochs']} epochs, RMSE {t['rmse_m']:.2f} m "
            f"(h {t['rmse_h_m']:.2f}, v {t['rmse_v_m']:.2f}); reported 1-sigma {t['reported_sigma_median_m']:.2f} m; "
            f"predicted {t['predicted_sigma_median_m'] or float('nan'):.2f} m; NEES mean {t['nees_mean']:.2f} "
            f"({100 * t['nees_within_95']:.0f} % inside the 95 % bound); first fix after {t['time_to_first_fix_s']:.1f} s")
        if t.get("rmse_triangulated_m") is not None:
            lines.append(
                f"    triangulated by 2+ stations in {100 * t['triangulated_share']:.0f} % of the epochs: RMSE "
                f"{t['rmse_triangulated_m']:.2f} m, median error {t['median_error_triangulated_m']:.2f} m, predicted "
                f"{t['predicted_sigma_triangulated_median_m'] or float('nan'):.2f} m, NEES mean "
                f"{t['nees_mean_triangulated']:.2f}")
    for sid, s in report["stations"].items():
        lat = "" if s["latency_median_ms"] is None else \
            f", latency {s['latency_median_ms']:.0f} ms median / {s['latency_p99_ms']:.0f} ms p99"
        lines.append(f"  station {sid}: link {s['link']}, mode {s['mode']}, {s['observations']} observations "
                     f"in {s['tracks']} tracks, {s['fps']:.1f} fps{lat}")
    lines.append(f"  handoffs: {len(report['handoffs'])}")
    return "\n".join(lines)


def write_report(report: dict, stack, out: Path) -> None:
    import csv

    (out / "report.json").write_text(json.dumps(report, indent=2, default=float))
    (out / "report.md").write_text("# Simulated run\n\n```\n" + summary_text(report) + "\n```\n\n"
                                   "![tracks](tracks.png)\n\n![errors](errors.png)\n")
    data = stack.report_data
    with open(out / "tracks.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "track", "e", "n", "u", "sigma_m", "stations"])
        for t, tid, pos, cov, seen in data["track_log"]:
            w.writerow([f"{t:.3f}", tid, f"{pos[0]:.3f}", f"{pos[1]:.3f}", f"{pos[2]:.3f}",
                        f"{math.sqrt(np.trace(cov)):.3f}", " ".join(seen)])
    with open(out / "observations.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "station", "az_deg", "el_deg", "sigma_deg", "target", "seq"])
        for o in data["observations"]:
            w.writerow([f"{o.t:.4f}", o.station, f"{math.degrees(o.az):.6f}", f"{math.degrees(o.el):.6f}",
                        f"{math.degrees(o.sigma_rad):.6f}", data["targets"].get((o.station, o.track_id), ""), o.seq])
    _plots(report, stack, out)


def _plots(report: dict, stack, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sc = stack.scenario
    data = stack.report_data
    fig, ax = plt.subplots(figsize=(7, 6))
    for sid, p in data["eyes"].items():
        ax.plot(p[0], p[1], "k^")
        ax.annotate(sid, (p[0], p[1]), textcoords="offset points", xytext=(4, 4))
    t0, t1 = report["start_utc"], report["start_utc"] + report["duration_s"]
    ts = np.linspace(t0, t1, 400)
    fig2, ax2 = plt.subplots(figsize=(8, 4))
    for target in sc.targets:
        truth, _ = target.state(ts - sc.start_utc)
        ax.plot(truth[:, 0], truth[:, 1], "g-", lw=1, label=f"{target.id} truth")
    for tid in report["tracks"]:
        rows = [(t, p, c) for t, i, p, c, _ in data["track_log"] if i == tid]
        if not rows:
            continue
        pts = np.array([r[1] for r in rows])
        ax.plot(pts[:, 0], pts[:, 1], ".", ms=2, label=f"track {tid}")
        for target in sc.targets:
            if report["targets"].get(target.id, {}).get("matched_track") == tid:
                tt = np.array([r[0] for r in rows])
                truth, _ = target.state(tt - sc.start_utc)
                err = np.linalg.norm(pts - truth, axis=1)
                sig = np.array([math.sqrt(np.trace(r[2])) for r in rows])
                ax2.plot(tt - t0, err, label=f"{tid} error vs {target.id}")
                ax2.plot(tt - t0, sig, "--", label=f"{tid} reported 1-sigma")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal")
    ax.legend(fontsize=7)
    ax.set_title("tracks and truth (plan view)")
    fig.savefig(out / "tracks.png", dpi=110)
    ax2.set_xlabel("time since start (s)")
    ax2.set_ylabel("m")
    ax2.set_yscale("log")
    if ax2.get_legend_handles_labels()[0]:
        ax2.legend(fontsize=7)
    ax2.set_title("3-D position error and reported sigma")
    fig2.savefig(out / "errors.png", dpi=110)
    plt.close(fig)
    plt.close(fig2)
