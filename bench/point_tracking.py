"""The point tracker on the default scenario's own frames, as the cued stations see the
drone once they have locked on: frame by frame (the baseline) against the sky behind it.

Each case is a station following the drone (``ols_app.sim.follow.follow_target``: the
unit aimed with a wavering lead, the homographies a station computes, 8 fps, full
resolution) for ``--frames`` frames from a time into the scenario. The drone is 2-3 px,
dark, 0.6-1.9 km off, crossing clear sky, cloud bands and textured cloud. The tracker
starts from a detection-sized box on the true pixel, as a station's lock hands it over.

Per case and configuration: the frames the tracker claims the drone ("held"), those it
claims it more than 3 px off ("off", the slides the back end has to reject), the first
such frame, the median error over the held frames and the median update time. Then the
totals and the ratios. The baseline is the same tracker with ``point_history_frames=0``
(no frames kept: each frame's top-hat alone), on the same frames in the same process.

Run: ``python bench/point_tracking.py [--frames N] [--cases T2:32.9,O:100,...]``.
"""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from ols_app.engine.vision.tracker import LongTermTracker, TrackerConfig, TrackState
from ols_app.sim.follow import follow_target
from ols_app.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
# where the cued stations meet the drone in the demo (T2 in front of clouds above all),
# and a few moments of O and T1 on clear sky and cloud bands
CASES = ("T2:20", "T2:27", "T2:32.9", "T2:38", "T2:44.5", "T2:50", "T2:55", "T2:60", "T2:70",
         "O:50", "O:100", "T1:10.35")
CONFIGS = (("frame by frame (baseline)", TrackerConfig(point_history_frames=0)),
           ("against the sky behind", TrackerConfig()))
OFF_PX = 3.0


def run(seq, config: TrackerConfig) -> dict:
    image, _, (u, v) = seq[0]
    tracker = LongTermTracker(config)
    tracker.init(image, (u - 5, v - 5, 10, 10), polarity=-1, point_px=3.0)
    held, off, first_off, errs, times = 0, 0, None, [], []
    for k, (image, h, (u, v)) in enumerate(seq[1:], start=1):
        t0 = time.perf_counter()
        r = tracker.update(image, homography=h)
        times.append(time.perf_counter() - t0)
        if r.state is TrackState.LOST:
            continue
        held += 1
        err = math.hypot(r.u - u, r.v - v)
        errs.append(err)
        if err > OFF_PX:
            off += 1
            first_off = k if first_off is None else first_off
    return {"held": held, "off": off, "first_off": first_off,
            "err": float(np.median(errs)) if errs else math.nan, "ms": 1e3 * float(np.median(times))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=120, help="frames per case (8 fps; default 120, 15 s)")
    ap.add_argument("--cases", default=",".join(CASES), help="station:seconds, comma separated")
    args = ap.parse_args()
    scenario = load_scenario(ROOT / "resources" / "scenarios" / "default.toml")
    cases = [(c.split(":")[0], float(c.split(":")[1])) for c in args.cases.split(",")]
    totals = {name: {"held": 0, "off": 0, "slid": 0, "ms": []} for name, _ in CONFIGS}
    n = args.frames - 1
    print(f"{len(cases)} cases of {n} tracked frames (8 fps), off = more than {OFF_PX:.0f} px from the drone")
    print(f"{'case':10s} " + " | ".join(f"{name:>44s}" for name, _ in CONFIGS))
    for station, t0 in cases:
        seq = follow_target(scenario, station, t0, args.frames)
        cells = []
        for name, config in CONFIGS:
            o = run(seq, config)
            tot = totals[name]
            tot["held"] += o["held"]
            tot["off"] += o["off"]
            tot["slid"] += o["first_off"] is not None
            tot["ms"].append(o["ms"])
            first = "-" if o["first_off"] is None else str(o["first_off"])
            cells.append(f"held {o['held']:3d} off {o['off']:3d} from {first:>4s} err {o['err']:4.2f} px "
                         f"{o['ms']:4.2f} ms")
        print(f"{station + ' ' + format(t0, 'g') + ' s':10s} " + " | ".join(f"{c:>44s}" for c in cells), flush=True)
    print()
    total = len(cases) * n
    for name, _ in CONFIGS:
        t = totals[name]
        print(f"{name:28s} held {t['held'] / total:6.1%} of {total} frames, off the drone {t['off']:4d} frames, "
              f"slid in {t['slid']} of {len(cases)} cases, update {np.median(t['ms']):.2f} ms (median of cases)")
    base, ours = (totals[name] for name, _ in CONFIGS)
    print(f"ratios to the baseline: held {ours['held'] / max(base['held'], 1):.2f}x, "
          f"frames off {ours['off'] / max(base['off'], 1):.2f}x, "
          f"update time {np.median(ours['ms']) / np.median(base['ms']):.2f}x")


if __name__ == "__main__":
    main()
