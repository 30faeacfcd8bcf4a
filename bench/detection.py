"""Probability of detection and false alarms of the sky detector on simulated sky with clouds.

Every run renders 1280 x 960 frames at 30 frames/s (``ols_app.sim.sequences.SkyScene``)
holding 25 targets at once, one per (diameter, CNR) pair of 1, 2, 3, 5, 10 px and peak
contrast-to-noise ratio 3, 4, 5, 7, 10 (the CNR definition is the sequences module's: the
peak of the noise-free target over the per-pixel noise deviation). Targets are dark
(daylight) in half the runs and bright (thermal) in the other half, and move at
0.3-1.5 px/frame in random directions (``--speed``); in the panning runs the pan-tilt unit turns at
1 or 2 px/frame and the targets move with it. Runs differ in cloud cover and pattern. The
sky is rendered at the camera's full resolution (``SkyScene(background_scale=1.0)``; the
simulator's own default is half of it, enlarged, ``--half-res-sky``). The far clouds are
drawn from the cloud texture blurred to their pixels' footprint (``ols_app.sim.sky``):
sampled at one point, far texture aliased into specks that crawled against the view as
it panned, and made every false alarm of an earlier version of this bench.

- Pd: fraction of the frames (after the first 10) in which a CONFIRMED detection lies
  within max(2, d/2 + 1.5) px of the target's true centre; given separately for frames
  where the target is against clear sky (no cloud within 8 px) and in front of or near
  a cloud.
- False alarms: confirmed detections farther than max(4, d) px from every target,
  counted per frame (false detections per minute) and as events (a false detection
  with none within 4 px in the previous frame: false alarms per minute); over these runs
  and six more of sky without targets (``--sky-frames`` each: cloud cover 0.3-0.55,
  still and panning at 1 and 2 px/frame), so that the rate rests on minutes of video.
- Baseline: a fixed global threshold on the frame difference (previous frame warped by
  the known homography, both through the same 3x3 binomial filter, threshold 5 sigma
  of the difference estimated over the whole frame), with the same 3-of-4 confirmation;
  and OpenCV's MOG2 background subtractor (``--mog2``, still runs only, it cannot
  compensate the PTU's motion) with the same confirmation.
- Time: median ms per ``SkyDetector.update`` on a 1280 x 960 frame, one core (OpenCV
  limited to one thread), still and panning, warm-up frames excluded: on the bench's
  frames (25 targets each) and on a sequence holding one target (as a station sees one);
  wall-clock and the process's CPU time (the machine may be shared).

Run: ``python bench/detection.py [--frames 240] [--runs 6] [--sky-frames 450] [--speed 0.3,1.5] [--mog2]
[--half-res-sky]`` (about 7 minutes with the defaults: 2.2 minutes of video)
"""
from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from ols_app.engine.kinematics import pixel_to_world_ray
from ols_app.engine.vision.clouddrift import horizon_line
from ols_app.engine.vision.detection import SkyDetector
from ols_app.engine.vision.egomotion import warp_points
from ols_app.sim.sequences import SkyScene, TargetSpec

SIZES = (1.0, 2.0, 3.0, 5.0, 10.0)
CNRS = (3.0, 4.0, 5.0, 7.0, 10.0)
WIDTH, HEIGHT, FPS = 1280, 960, 30.0
WARMUP = 15
TARGET = dict(size=2.0, cnr=5.0, pd=0.95, fa_per_min=1.0)
# the time target is for detection and tracking together: bench/trackers.py
TIME_NOTE = "(detect + track within 10 ms: bench/trackers.py)"
# seed, cloud cover, pan px/frame, polarity
RUNS = [(1, 0.35, 0.0, -1), (2, 0.5, 0.0, 1), (3, 0.45, 1.0, -1), (4, 0.3, 0.0, 1), (5, 0.5, 2.0, -1),
        (6, 0.45, 0.0, -1)]
# sky without targets, for false alarms over more minutes: seed, cloud cover, pan px/frame
SKY_RUNS = [(7, 0.5, 2.0), (8, 0.4, 0.0), (9, 0.55, 1.0), (10, 0.3, 2.0), (11, 0.45, 0.0), (12, 0.5, 1.0)]


@dataclass
class Tally:
    """Counts over frames."""

    hits: np.ndarray = field(default_factory=lambda: np.zeros((len(SIZES), len(CNRS), 2)))
    frames: np.ndarray = field(default_factory=lambda: np.zeros((len(SIZES), len(CNRS), 2)))
    false_dets: int = 0
    false_events: int = 0
    n_frames: int = 0

    def pd(self, which: int | None = None) -> np.ndarray:
        h = self.hits.sum(axis=2) if which is None else self.hits[..., which]
        f = self.frames.sum(axis=2) if which is None else self.frames[..., which]
        with np.errstate(invalid="ignore", divide="ignore"):
            return h / f

    def per_minute(self, count: int) -> float:
        return count / (self.n_frames / FPS / 60.0) if self.n_frames else float("nan")


class Confirm:
    """3-of-4 confirmation within a gate (the baselines' stand-in for SkyDetector's)."""

    def __init__(self, m: int = 3, n: int = 4, gate: float = 2.5, first_gate: float = 6.5):
        self.m, self.n, self.gate, self.first_gate = m, n, gate, first_gate
        self.tracks: list[dict] = []

    def update(self, pts: np.ndarray, h: np.ndarray | None) -> np.ndarray:
        if h is not None and self.tracks:
            p = warp_points(h, np.array([t["p"] for t in self.tracks]))
            for t, q in zip(self.tracks, p):
                t["p"] = q
        used = set()
        for t in self.tracks:
            pred = t["p"] + t["v"]
            best, bd = None, t["gate"]
            for i, q in enumerate(pts):
                d = float(np.hypot(*(q - pred)))
                if i not in used and d <= bd:
                    best, bd = i, d
            if best is None:
                t["hist"].append(0)
                t["p"] = pred
                t["hit"] = False
            else:
                used.add(best)
                t["v"] = pts[best] - t["p"]
                t["p"] = pts[best].copy()
                t["hist"].append(1)
                t["gate"] = self.gate
                t["hit"] = True
        for i, q in enumerate(pts):
            if i not in used:
                self.tracks.append(dict(p=q.copy(), v=np.zeros(2), hist=[1], gate=self.first_gate, hit=True,
                                        conf=False))
        keep = []
        for t in self.tracks:
            t["hist"] = t["hist"][-self.n:]
            if sum(t["hist"]) >= self.m:
                t["conf"] = True
            if t["conf"] and t["hist"][-self.n:].count(0) >= self.n:
                continue
            if not t["conf"] and t["hist"].count(0) > self.n - self.m:
                continue
            keep.append(t)
        self.tracks = keep[:2000]
        out = [t["p"] for t in self.tracks if t["conf"] and t["hit"]]
        return np.array(out).reshape(-1, 2)


_K = np.array([0.25, 0.5, 0.25], np.float32)


class FrameDifference:
    """Fixed global threshold on the (ego-motion compensated) frame difference."""

    def __init__(self, k_sigma: float = 5.0):
        self.k = k_sigma
        self.prev: np.ndarray | None = None
        self.confirm = Confirm()

    def update(self, img: np.ndarray, h: np.ndarray | None) -> np.ndarray:
        f = cv2.sepFilter2D(img.astype(np.float32), cv2.CV_32F, _K, _K)
        if self.prev is None:
            self.prev = f
            return np.zeros((0, 2))
        prev = self.prev if h is None else cv2.warpPerspective(self.prev, h, (f.shape[1], f.shape[0]),
                                                               borderMode=cv2.BORDER_REPLICATE)
        d = f - prev
        self.prev = f
        sigma = 1.4826 * float(np.median(np.abs(d[::4, ::4])))
        mask = (np.abs(d) > self.k * max(sigma, 0.1)).astype(np.uint8)
        return self.confirm.update(_centroids(mask), h)


class Mog2:
    """OpenCV's MOG2 foreground, blobs' centroids, same confirmation."""

    def __init__(self) -> None:
        self.sub = cv2.createBackgroundSubtractorMOG2(history=30, varThreshold=16, detectShadows=False)
        self.confirm = Confirm()

    def update(self, img: np.ndarray, h: np.ndarray | None) -> np.ndarray:
        fg = self.sub.apply(img)
        return self.confirm.update(_centroids((fg > 0).astype(np.uint8)), None)


def _centroids(mask: np.ndarray, max_count: int = 3000) -> np.ndarray:
    n, _, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return np.zeros((0, 2))
    keep = np.argsort(-stats[1:, cv2.CC_STAT_AREA])[:max_count] + 1
    keep = keep[stats[keep, cv2.CC_STAT_AREA] <= 400]
    return cents[keep].astype(float)


def make_run(seed: int, cover: float, pan: float, polarity: int, frames: int,
             speeds: tuple[float, float] = (0.3, 1.5), background_scale: float = 1.0) -> SkyScene:
    """25 targets on a 5 x 5 grid (size x CNR), jittered, moving at ``speeds`` px/frame."""
    rng = np.random.default_rng([seed, 0xBE7C])
    specs = []
    xs = np.linspace(0.12, 0.88, len(CNRS)) * WIDTH
    ys = np.linspace(0.12, 0.88, len(SIZES)) * HEIGHT
    for i, size in enumerate(SIZES):
        for j, cnr in enumerate(CNRS):
            speed = rng.uniform(*speeds)
            ang = rng.uniform(0, 2 * math.pi)
            vel = (pan + speed * math.cos(ang), speed * math.sin(ang))
            # start so that the target is at its grid point halfway through the run
            mid = (frames - 1) / 2
            start = (xs[j] + rng.uniform(-30, 30) - (vel[0] - pan) * mid,
                     ys[i] + rng.uniform(-30, 30) - vel[1] * mid)
            specs.append(TargetSpec(start, vel, size, cnr, polarity, range_m=2000.0))
    return SkyScene(specs, n_frames=frames, width=WIDTH, height=HEIGHT, cloud_cover=cover,
                    pan_rate_px=pan, seed=seed, fps=FPS, background_scale=background_scale)


def cloud_near(scene: SkyScene, k: int, uv: np.ndarray, radius: float = 8.0) -> bool:
    """True when a cloud lies at the pixel or within radius px of it in frame k."""
    ang = np.linspace(0, 2 * math.pi, 8, endpoint=False)
    pts = np.vstack([uv, uv + radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)])
    origin, dirs = pixel_to_world_ray(scene.geometry, scene.camera, scene.pans[k], scene.tilts[k], pts)
    bg = scene.renderer.background
    t = float(scene.times[k])
    return any(bg.cloud_opacity(d, origin[0], t) > 0.02 for d in dirs)


def score(tally: Tally, scene: SkyScene, k: int, pts: np.ndarray, prev_false: np.ndarray,
          h: np.ndarray | None, clouds: list[bool]) -> np.ndarray:
    """Add frame k's detections (N, 2) to the tally; returns its false detections."""
    false = np.ones(len(pts), bool)
    for idx, truth in enumerate(scene.truths):
        i, j = divmod(idx, len(CNRS))
        c = truth.centres[k]
        d = truth.spec.diameter_px
        if len(pts):
            dist = np.hypot(pts[:, 0] - c[0], pts[:, 1] - c[1])
            false &= dist > max(4.0, d)
        if k < WARMUP or not truth.visible[k] or not (0 <= c[0] < WIDTH and 0 <= c[1] < HEIGHT):
            continue
        which = 1 if clouds[idx] else 0
        tally.frames[i, j, which] += 1
        if len(pts) and np.min(np.hypot(pts[:, 0] - c[0], pts[:, 1] - c[1])) <= max(2.0, d / 2 + 1.5):
            tally.hits[i, j, which] += 1
    fp = pts[false] if len(pts) else np.zeros((0, 2))
    if k >= WARMUP:
        tally.n_frames += 1
        tally.false_dets += len(fp)
        if len(fp):
            before = warp_points(h, prev_false) if (h is not None and len(prev_false)) else prev_false
            for p in fp:
                if not len(before) or np.min(np.hypot(*(before - p).T)) > 4.0:
                    tally.false_events += 1
    return fp


def time_one_target(pan: float, frames: int = 60, drift: bool = True) -> tuple[float, float, tuple[float, float]]:
    """Median wall and CPU ms per update after the warm-up, one 2 px target; the warm-up
    frames' median and the slowest (the model's start) in ms."""
    spec = TargetSpec((WIDTH * 0.4, HEIGHT * 0.4), (pan + 0.7, 0.2), 2.0, 5.0, -1)
    scene = SkyScene([spec], n_frames=frames, width=WIDTH, height=HEIGHT, pan_rate_px=pan, seed=11, fps=FPS,
                     background_scale=1.0)
    imgs = [scene.render(k) for k in range(frames)]
    det = SkyDetector()
    wall, cpu = [], []
    for img, h, pose in zip(imgs, scene.homographies, scene.poses):
        horizon = horizon_line(scene.camera, pose) if drift else None
        w0, c0 = time.perf_counter(), time.process_time()
        det.update(img, h, horizon=horizon)
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    n0 = det.config.min_age_frames + 3
    return (1e3 * float(np.median(wall[n0:])), 1e3 * float(np.median(cpu[n0:])),
            (1e3 * float(np.median(wall[:n0 - 4])), 1e3 * float(max(wall))))


def table(title: str, pd: np.ndarray) -> None:
    print(f"\n{title}")
    print("  size px \\ CNR " + "".join(f"{c:>7.0f}" for c in CNRS))
    for i, s in enumerate(SIZES):
        print(f"  {s:>13.0f} " + "".join("    n/a" if np.isnan(p) else f"{100 * p:>6.1f}%" for p in pd[i]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=240, help="frames per run (30 per second)")
    parser.add_argument("--sky-frames", type=int, default=450, help="frames per run of sky without targets "
                        "(false alarms only; 0: none)")
    parser.add_argument("--runs", type=int, default=len(RUNS))
    parser.add_argument("--speed", default="0.3,1.5", help="targets' speed range, px/frame (0.1,0.3: a distant "
                        "drone crossing a wide field of view at 3-9 px/s)")
    parser.add_argument("--mog2", action="store_true", help="also run OpenCV's MOG2 on the still runs (slow)")
    parser.add_argument("--half-res-sky", action="store_true", help="render the sky at half resolution, "
                        "enlarged (the simulator's default for speed)")
    parser.add_argument("--no-drift", action="store_true", help="do not give the detector the horizon line "
                        "(its background then does not follow the clouds' drift)")
    args = parser.parse_args()
    try:
        speeds = tuple(float(x) for x in args.speed.split(","))
        if len(speeds) != 2 or not 0 <= speeds[0] <= speeds[1]:
            raise ValueError
    except ValueError:
        parser.error(f"--speed: give LO,HI px/frame with 0 <= LO <= HI, got {args.speed!r}")
    cv2.setNumThreads(1)
    ours, base, mog = Tally(), Tally(), Tally()
    times_still: list[float] = []
    times_pan: list[float] = []
    start = time.perf_counter()
    for seed, cover, pan, polarity in RUNS[:args.runs]:
        scene = make_run(seed, cover, pan, polarity, args.frames, speeds, 0.5 if args.half_res_sky else 1.0)
        det, fd = SkyDetector(), FrameDifference()
        mg = Mog2() if (args.mog2 and pan == 0.0) else None
        prev = [np.zeros((0, 2))] * 3
        for k in range(scene.n_frames):
            img = scene.render(k)
            h = scene.homographies[k]
            horizon = None if args.no_drift else horizon_line(scene.camera, scene.poses[k])
            t0 = time.perf_counter()
            dets = det.update(img, h, horizon=horizon)
            dt = time.perf_counter() - t0
            if k >= WARMUP:
                (times_pan if pan else times_still).append(dt)
            clouds = [cloud_near(scene, k, tr.centres[k]) for tr in scene.truths] if k >= WARMUP else []
            pts = np.array([[d.u, d.v] for d in dets]).reshape(-1, 2)
            prev[0] = score(ours, scene, k, pts, prev[0], h, clouds)
            prev[1] = score(base, scene, k, fd.update(img, h), prev[1], h, clouds)
            if mg is not None:
                prev[2] = score(mog, scene, k, mg.update(img, h), prev[2], h, clouds)
        print(f"run seed {seed}: cloud cover {cover:.2f}, pan {pan:.1f} px/frame, "
              f"{'dark' if polarity < 0 else 'bright'} targets, {scene.n_frames} frames; "
              f"false alarms so far {ours.false_events} ({time.perf_counter() - start:.0f} s)")

    sky = Tally()
    for seed, cover, pan in SKY_RUNS if args.sky_frames > 0 else []:
        scene = SkyScene([], n_frames=args.sky_frames, width=WIDTH, height=HEIGHT, cloud_cover=cover,
                         pan_rate_px=pan, seed=seed, fps=FPS, background_scale=0.5 if args.half_res_sky else 1.0)
        det = SkyDetector()
        prev_sky = np.zeros((0, 2))
        for k in range(scene.n_frames):
            img = scene.render(k)
            h = scene.homographies[k]
            horizon = None if args.no_drift else horizon_line(scene.camera, scene.poses[k])
            pts = np.array([[d.u, d.v] for d in det.update(img, h, horizon=horizon)]).reshape(-1, 2)
            prev_sky = score(sky, scene, k, pts, prev_sky, h, [])
        print(f"sky run seed {seed}: cloud cover {cover:.2f}, pan {pan:.1f} px/frame, no targets, "
              f"{scene.n_frames} frames; false alarms so far {sky.false_events} ({time.perf_counter() - start:.0f} s)")

    minutes = ours.n_frames / FPS / 60.0
    print(f"\nscored {ours.n_frames} frames ({minutes:.2f} min of 1280x960 video at 30 frames/s), "
          f"25 targets each; for false alarms also {sky.n_frames} frames of sky without targets "
          f"({sky.n_frames / FPS / 60.0:.2f} min)")
    table("Pd, SkyDetector, all frames", ours.pd())
    table("Pd, SkyDetector, target against clear sky", ours.pd(0))
    table("Pd, SkyDetector, target in front of or within 8 px of a cloud", ours.pd(1))
    table("Pd, baseline (global threshold on frame difference)", base.pd())
    if mog.n_frames:
        table("Pd, baseline MOG2 (still runs)", mog.pd())
    i, j = SIZES.index(TARGET["size"]), CNRS.index(TARGET["cnr"])
    both = Tally(false_dets=ours.false_dets + sky.false_dets, false_events=ours.false_events + sky.false_events,
                 n_frames=ours.n_frames + sky.n_frames)
    fa = both.per_minute(both.false_events)
    print(f"\nfalse alarms per minute (events / false detections): SkyDetector "
          f"{fa:.2f} / {both.per_minute(both.false_dets):.2f} ({both.false_events} in "
          f"{both.n_frames / FPS / 60.0:.2f} min; {ours.false_events} with the targets, {sky.false_events} "
          f"on sky alone); baseline {base.per_minute(base.false_events):.1f}"
          f" / {base.per_minute(base.false_dets):.1f}"
          + (f"; MOG2 {mog.per_minute(mog.false_events):.1f} / {mog.per_minute(mog.false_dets):.1f}"
             if mog.n_frames else ""))
    pd_t, pd_clear = ours.pd()[i, j], ours.pd(0)[i, j]
    pd_b = base.pd()[i, j]
    print(f"target: Pd >= {100 * TARGET['pd']:.0f}% for a {TARGET['size']:.0f} px target at CNR "
          f"{TARGET['cnr']:.0f} with <= {TARGET['fa_per_min']:.0f} false alarm per minute: Pd {100 * pd_t:.1f}% "
          f"(clear sky {100 * pd_clear:.1f}%), {fa:.2f} false alarms/min: "
          f"{'met' if pd_t >= TARGET['pd'] and fa <= TARGET['fa_per_min'] else 'NOT met'}")
    fa_ratio = base.per_minute(base.false_events) / max(fa, both.per_minute(1))
    print(f"baseline ratio (Pd SkyDetector / frame difference at {TARGET['size']:.0f} px, CNR "
          f"{TARGET['cnr']:.0f}): {pd_t / pd_b if pd_b > 0 else float('inf'):.2f}; false alarms "
          f"frame difference / SkyDetector: {fa_ratio:.0f}x" + (" or more" if both.false_events == 0 else ""))
    for name, ts in (("still", times_still), ("panning", times_pan)):
        if ts:
            print(f"SkyDetector.update on {WIDTH}x{HEIGHT}, 25 targets, {name}: median {1e3 * np.median(ts):.2f} ms, "
                  f"p90 {1e3 * np.percentile(ts, 90):.2f} ms per frame {TIME_NOTE}")
    for pan in (0.0, 2.0):
        wall, cpu, warm = time_one_target(pan, drift=not args.no_drift)
        print(f"SkyDetector.update on {WIDTH}x{HEIGHT}, one target, {'panning 2 px/frame' if pan else 'still'}: "
              f"median {wall:.2f} ms wall, {cpu:.2f} ms CPU per frame {TIME_NOTE}; "
              f"warm-up frames {warm[0]:.0f} ms median, model start {warm[1]:.0f} ms once")
    print(f"bench time {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
