"""Our long-term tracker against OpenCV's CSRT, KCF, MIL and MedianFlow.

Data: every clip of the drone-clips folder (real video with labelled boxes; the folder is
``../shared/data/drone-clips`` from the repository root unless ``--clips`` says otherwise)
and simulated 1280 x 960 sequences (``ols_app.sim.sequences.make_sequence``: a 2-8 px
target at a contrast-to-noise ratio of 5 on sky with clouds, the pan-tilt unit panning).

Every tracker starts from the same box in the first frame (the first label; for the
simulated sequences a 12 px box round the target, as loose as an operator's click) and sees
the same BGR frames. KCF gets one extra update on the first frame (it needs it). Ours also
gets the homography of the pan-tilt unit's known motion, which is what the system has.

Per dataset and tracker: success rate (IoU >= 0.5; for boxes under 16 px a centre error
within the box size; a frame without a box fails) over the frames after the first, mean
centre error over the frames with a box, and the median update time (ms/frame, OpenCV on
one thread). Then the means, and our ratios to CSRT. Last, the timing target of the
station loop: detect + track per 1280 x 960 frame on one core, our tracker alone and with
``SkyDetector.update`` on the same frame, given the frames and homographies only and
also the horizon line and sky mask a station gives it (the background then follows
the clouds' drift).

Run: ``python bench/trackers.py [--clips DIR] [--max-frames N] [--sim N]``.
"""
from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ols_app.engine.vision.clouddrift import horizon_line
from ols_app.engine.vision.detection import SkyDetector
from ols_app.engine.vision.labels import Box, evaluate, read_labels
from ols_app.engine.vision.skymask import horizon_mask
from ols_app.engine.vision.tracker import LongTermTracker, TrackerConfig
from ols_app.sim.sequences import make_sequence

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CLIPS = ROOT.parent / "shared" / "data" / "drone-clips"
TRACKERS = ("ours", "CSRT", "KCF", "MIL", "MedianFlow")
TIME_TARGET_MS = 10.0
# simulated sequences: (target px, pan px/frame, seed)
SIM_CASES = ((2.0, 2.0, 1), (3.0, 4.0, 2), (5.0, 2.0, 1), (8.0, 1.0, 2), (2.0, 0.0, 2), (4.0, 6.0, 1))


@dataclass
class Dataset:
    name: str
    frames: list[np.ndarray]              # BGR
    labels: dict[int, list[Box]]          # ours convention
    init_box: Box
    homographies: list | None = None


@dataclass
class Outcome:
    success: float
    centre_error: float
    ms: float
    lost: int


def load_clip(path: Path, max_frames: int | None) -> Dataset:
    cap = cv2.VideoCapture(str(path))
    frames = []
    while max_frames is None or len(frames) < max_frames:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    labels = read_labels(path.with_suffix(".csv"))
    return Dataset(path.stem, frames, labels, labels[0][0])


def sim_dataset(px: float, pan: float, seed: int, n: int) -> Dataset:
    seq = make_sequence(n_frames=n, target_px=px, cnr=5.0, pan_rate_px=pan, seed=seed)
    frames = [cv2.cvtColor(f, cv2.COLOR_GRAY2BGR) for f in seq.frames]
    labels = {k: [b] for k, b in enumerate(seq.boxes) if b is not None}
    u, v = seq.centres[0]
    s = 12.0
    return Dataset(f"sim {px:g}px pan{pan:g} s{seed}", frames, labels, (u - s / 2, v - s / 2, s, s),
                   seq.homographies)


def to_cv(box: Box) -> tuple[int, int, int, int]:
    """Our corner-convention box -> OpenCV's integer Rect (top-left pixel index)."""
    x, y, w, h = box
    return (int(round(x + 0.5)), int(round(y + 0.5)), max(1, int(round(w))), max(1, int(round(h))))


def from_cv(rect) -> Box:
    x, y, w, h = (float(t) for t in rect)
    return (x - 0.5, y - 0.5, w, h)


def make_cv(name: str):
    if name == "CSRT":
        return cv2.TrackerCSRT_create()
    if name == "KCF":
        return cv2.TrackerKCF_create()
    if name == "MIL":
        return cv2.TrackerMIL_create()
    if name == "MedianFlow":
        return cv2.legacy.TrackerMedianFlow_create()
    raise ValueError(name)


def run(name: str, ds: Dataset) -> Outcome:
    boxes: dict[int, Box | None] = {}
    times = []
    if name == "ours":
        tracker = LongTermTracker()
        tracker.init(ds.frames[0], ds.init_box)
        for k in range(1, len(ds.frames)):
            h = ds.homographies[k] if ds.homographies is not None else None
            t0 = time.perf_counter()
            r = tracker.update(ds.frames[k], h)
            times.append(time.perf_counter() - t0)
            boxes[k] = r.box
    else:
        tracker = make_cv(name)
        tracker.init(ds.frames[0], to_cv(ds.init_box))
        if name == "KCF":
            tracker.update(ds.frames[0])
        for k in range(1, len(ds.frames)):
            t0 = time.perf_counter()
            ok, rect = tracker.update(ds.frames[k])
            times.append(time.perf_counter() - t0)
            boxes[k] = from_cv(rect) if ok else None
    ev = evaluate(boxes, ds.labels, frames=range(1, len(ds.frames)))
    return Outcome(ev.success_rate, ev.mean_centre_error, 1e3 * float(np.median(times)), ev.lost_frames)


def loop_timing(n: int, clock=time.perf_counter, station: bool = False, repeats: int = 3,
                config: TrackerConfig | None = None) -> tuple[float, float, float]:
    """Median ms per 1280 x 960 frame: our tracker, SkyDetector.update, and both (same frames).
    ``clock``: wall-clock by default; ``time.thread_time`` gives CPU time, which a shared
    machine disturbs less. ``station``: the detector also gets the horizon line and the
    sky mask, as a station's worker gives them (its background then follows the clouds'
    drift). ``config``: the tracker's. The frames after the detector's warm-up, over
    ``repeats`` runs."""
    seq = make_sequence(n_frames=n, target_px=3.0, cnr=5.0, pan_rate_px=2.0, seed=1)
    horizons = [horizon_line(seq.camera, p) if station else None for p in seq.poses]
    masks = [horizon_mask(seq.camera, p, seq.frames[0].shape, 0.0) if station else None for p in seq.poses]
    t_trk, t_det = [], []
    for _ in range(repeats):
        tracker, detector = LongTermTracker(config), SkyDetector()
        u, v = seq.centres[0]
        tracker.init(seq.frames[0], (u - 6.0, v - 6.0, 12.0, 12.0))
        detector.update(seq.frames[0], mask=masks[0], horizon=horizons[0])
        for k in range(1, n):
            t0 = clock()
            detector.update(seq.frames[k], seq.homographies[k], mask=masks[k], horizon=horizons[k])
            t1 = clock()
            tracker.update(seq.frames[k], seq.homographies[k])
            t2 = clock()
            if k > detector.config.min_age_frames + 2:
                t_det.append(t1 - t0)
                t_trk.append(t2 - t1)
    both = np.array(t_det) + np.array(t_trk)
    return 1e3 * float(np.median(t_trk)), 1e3 * float(np.median(t_det)), 1e3 * float(np.median(both))


def fmt(o: Outcome) -> str:
    err = "   -" if math.isnan(o.centre_error) else f"{o.centre_error:5.1f}"
    return f"{o.success:5.2f} {err} {o.ms:6.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=Path, default=DEFAULT_CLIPS, help="folder of clip .mp4 + label .csv")
    parser.add_argument("--max-frames", type=int, default=None, help="cap the frames used of each clip (all)")
    parser.add_argument("--sim", type=int, default=60, help="frames per simulated sequence (60)")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    start = time.perf_counter()

    datasets: list[Dataset] = []
    clips = sorted(args.clips.glob("*.mp4")) if args.clips.is_dir() else []
    if not clips:
        print(f"no clips in {args.clips}: simulated sequences only")
    for path in clips:
        datasets.append(load_clip(path, args.max_frames))
    n_real = len(datasets)
    for px, pan, seed in SIM_CASES:
        datasets.append(sim_dataset(px, pan, seed, args.sim))

    results: dict[str, dict[str, Outcome]] = {}
    head = f"{'dataset':22s} {'frames':>6s} " + " ".join(f"{t:^18s}" for t in TRACKERS)
    print(head)
    print(f"{'':22s} {'':6s} " + " ".join(f"{'succ  err    ms':^18s}" for _ in TRACKERS))
    for ds in datasets:
        results[ds.name] = {t: run(t, ds) for t in TRACKERS}
        print(f"{ds.name:22s} {len(ds.frames):6d} " + " ".join(f"{fmt(results[ds.name][t]):^18s}" for t in TRACKERS),
              flush=True)

    def summary(names: list[str], label: str) -> None:
        if not names:
            return
        line = f"{label:22s} {'':6s} "
        for t in TRACKERS:
            succ = np.mean([results[n][t].success for n in names])
            errs = [results[n][t].centre_error for n in names if not math.isnan(results[n][t].centre_error)]
            err = np.mean(errs) if errs else math.nan
            ms = np.median([results[n][t].ms for n in names])
            line += f"{fmt(Outcome(float(succ), float(err), float(ms), 0)):^18s} "
        print(line)

    names = list(results)
    print("-" * len(head))
    summary(names[:n_real], "mean, real clips")
    summary(names[n_real:], "mean, simulated")
    summary(names, "mean, all")

    ours = [results[n]["ours"] for n in names]
    csrt = [results[n]["CSRT"] for n in names]
    succ = {t: float(np.mean([results[n][t].success for n in names])) for t in TRACKERS}
    ms = {t: float(np.median([results[n][t].ms for n in names])) for t in TRACKERS}
    best = max(succ, key=succ.get)
    print()
    print(f"success rate, all datasets: " + ", ".join(f"{t} {succ[t]:.3f}" for t in TRACKERS)
          + f"  -> best: {best}")
    print(f"ours / CSRT: success x{succ['ours'] / max(succ['CSRT'], 1e-9):.2f}, time x{ms['ours'] / ms['CSRT']:.3f} "
          f"(target <= 1/3: {'met' if ms['ours'] <= ms['CSRT'] / 3 else 'NOT met'}); "
          f"datasets where ours is best or tied: "
          f"{sum(o.success >= max(results[n][t].success for t in TRACKERS) - 1e-9 for n, o in zip(names, ours))}"
          f"/{len(names)}; lost frames ours {sum(o.lost for o in ours)}, CSRT {sum(o.lost for o in csrt)}")
    for t in TRACKERS[1:]:
        print(f"  vs {t:10s}: success {succ['ours'] - succ[t]:+.3f}, time x{ms['ours'] / ms[t]:.3f}")

    print()
    for station in (False, True):
        for label, clock in (("wall", time.perf_counter), ("CPU", time.thread_time)):
            trk, det, both = loop_timing(args.sim, clock, station)
            what = "with the horizon line and sky mask, as a station" if station else "frames and homographies only"
            print(f"1280x960 frame panning 2 px/frame, one core, {what} (median, {label}): tracker {trk:.2f} ms, "
                  f"SkyDetector.update {det:.2f} ms, detect+track {both:.2f} ms; target <= {TIME_TARGET_MS:g} ms: "
                  f"tracker {'met' if trk <= TIME_TARGET_MS else 'NOT met'}, "
                  f"detect+track {'met' if both <= TIME_TARGET_MS else 'NOT met'}")
    # the point tracker's sky behind the target (kept frames, their median) against the
    # same tracker frame by frame, side by side on the same frames (CPU time)
    runs = {name: [] for name in ("behind", "alone")}
    for _ in range(3):
        for name, config in (("alone", TrackerConfig(point_history_frames=0)), ("behind", None)):
            runs[name].append(loop_timing(args.sim, time.thread_time, True, repeats=1, config=config)[0])
    behind, alone = float(np.median(runs["behind"])), float(np.median(runs["alone"]))
    print(f"point tracker as a station runs it (median of 3, CPU): {behind:.2f} ms against the sky behind the "
          f"target, {alone:.2f} ms frame by frame (x{behind / alone:.2f})")
    cap = f", clips capped at {args.max_frames} frames" if args.max_frames else ""
    print(f"bench time {time.perf_counter() - start:.0f} s{cap}")


if __name__ == "__main__":
    main()
