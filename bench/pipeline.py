"""Exposure-to-fused-track latency of the whole link + back end, 4 stations at 33 Hz.

Four station servers (the link's StationServer, as a worker runs it) in a child process
publish an observation of one target per exposure at 33 Hz, each with its own frame
phase, the bearing computed from the station to a moving target with 0.3 mrad of noise,
timestamped with its exposure time and sent at once (the worker's own detect + track
time per frame is measured by bench/trackers.py and adds to these figures). The overview
back end in this process receives them over ZeroMQ on 127.0.0.1, fuses and publishes
tracks; latency = time the track for an epoch exists - that epoch's exposure time.

Compared, one process, side by side:
  ours     fusion on arrival, at the newest exposure (the fuser extrapolates the other
           stations' bearings by at most a frame, with inflated sigma);
  baseline "fixed-delay fusion": step every 0.2 s, 0.25 s behind the clock, so every
           station's bearings can be interpolated (the usual batch approach).
Then the fusion cost for 50 targets x 8 stations (bench/fusion.py's measurement).
Run: python bench/pipeline.py  (about a minute)
"""
from __future__ import annotations

import dataclasses
import math
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RATE = 33.0
SIGMA = 0.3e-3
DURATION = 12.0


def truth(t: float) -> np.ndarray:
    w = 2 * math.pi / 120.0
    return np.array([600 + 400 * math.cos(w * t), 200 + 400 * math.sin(w * t), 200.0])


def stations_proc(addresses: dict, eyes: dict, t0: float, duration: float, ready) -> None:
    from ols_app.link.messages import Observation
    from ols_app.link.transport import StationServer

    rng = np.random.default_rng(1)
    servers = {sid: StationServer(sid, a) for sid, a in addresses.items()}
    ready.set()
    phase = {sid: k / (RATE * len(addresses)) for k, sid in enumerate(addresses)}
    nxt = {sid: t0 + phase[sid] for sid in addresses}
    frame = {sid: 0 for sid in addresses}
    end = t0 + duration
    while True:
        sid = min(nxt, key=nxt.get)
        te = nxt[sid]
        if te > end:
            break
        delay = te - time.time()
        if delay > 0:
            time.sleep(delay)
        d = truth(te - t0) - eyes[sid]
        d = d / np.linalg.norm(d)
        d = d + rng.normal(0, SIGMA, 3)
        az = math.atan2(d[0], d[1]) % (2 * math.pi)
        el = math.atan2(d[2], math.hypot(d[0], d[1]))
        servers[sid].publish(Observation(
            station=sid, t=te, seq=0, frame_id=frame[sid], exposure_s=0.002, az=az, el=el, sigma_rad=SIGMA,
            u=640.0, v=480.0, box=(636.0, 476.0, 8.0, 8.0), pan=0.0, tilt=0.0, track_id=1, score=0.9,
            state="tracking", target="A1", size_px=4.0))
        frame[sid] += 1
        nxt[sid] = te + 1.0 / RATE
    time.sleep(1.0)
    for s in servers.values():
        s.close()


def run(fuse_on_arrival: bool) -> dict:
    from ols_app.link.transport import free_port_block
    from ols_app.config.deployment import load_deployment
    from ols_app.engine import kinematics as kin
    from ols_app.overview.backend import Overview

    dep = load_deployment(ROOT / "resources" / "deployments" / "equilateral.toml")
    addresses = {s.id: f"tcp://127.0.0.1:{free_port_block()}" for s in dep.stations}
    dep = dataclasses.replace(dep, stations=[dataclasses.replace(s, address=addresses[s.id]) for s in dep.stations])
    eyes = {s.id: kin.camera_pose(s.geometry, 0.0, 0.0)[:3, 3] for s in dep.stations}
    ov = Overview(dep, fuse_on_arrival=fuse_on_arrival, auto_cue=False).start()
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    t0 = time.time() + 2.0
    p = ctx.Process(target=stations_proc, args=(addresses, eyes, t0, DURATION, ready))
    p.start()
    p.join(DURATION + 30)
    ov.close()
    lat = np.array(ov.fuse_latency)
    lat = lat[lat < 5.0]
    errs = [np.linalg.norm(pos - truth(t - t0)) for t, _, pos, *_ in ov.track_log if t - t0 > 2.0]
    arr = np.array([a - e for _, e, a in ov.arrivals])
    return {"median_ms": float(np.median(lat) * 1e3), "p99_ms": float(np.percentile(lat, 99) * 1e3),
            "epochs": int(lat.size), "link_median_ms": float(np.median(arr) * 1e3),
            "rmse_m": float(np.sqrt(np.mean(np.square(errs)))) if errs else math.nan,
            "observations": len(ov.observations)}


def main() -> None:
    print(f"pipeline latency: 4 stations x {RATE:g} Hz, {DURATION:g} s each, one process side by side")
    ours = run(True)
    base = run(False)
    print(f"{'':28s} {'median ms':>10s} {'p99 ms':>8s} {'epochs':>7s} {'link ms':>8s} {'RMSE m':>7s}")
    for name, r in (("ours (fuse on arrival)", ours), ("baseline (fixed delay)", base)):
        print(f"{name:28s} {r['median_ms']:10.1f} {r['p99_ms']:8.1f} {r['epochs']:7d} {r['link_median_ms']:8.2f} "
              f"{r['rmse_m']:7.2f}")
    print(f"latency ratio baseline/ours: median {base['median_ms'] / ours['median_ms']:.1f}x, "
          f"p99 {base['p99_ms'] / ours['p99_ms']:.1f}x; target median <= 30 ms: "
          f"{'met' if ours['median_ms'] <= 30 else 'NOT met'}")
    sys.path.insert(0, str(ROOT / "bench"))
    import fusion as fusion_bench

    print("\nfusion cost (Fuser.step per epoch, median ms):")
    for nt, ns in ((1, 8), (10, 8), (50, 2), (50, 4), (50, 8)):
        r = fusion_bench.run_fuser(nt, ns, repeats=1)
        print(f"  {nt:3d} targets x {ns} stations: {r['median'] * 1e3:.2f} ms")


if __name__ == "__main__":
    main()
