"""`ols track`, `ols detect`, `ols eval`: the vision engine on video files.

Boxes on the command line and in CSV files are in the convention of the drone-clip label
files (MATLAB's 1-based pixel centres: the top-left pixel's centre is (1, 1)); the engine
works in OpenCV's 0-based one and ``ols_app.engine.vision.labels`` converts.
"""
from __future__ import annotations

import argparse
import csv
import math
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ols_app.commands.progress import ProgressLine
from ols_app.errors import OlsError


def register(sub: argparse._SubParsersAction) -> None:
    t = sub.add_parser(
        "track", help="track one target through a video from a box (long-term tracker)",
        description="Tracks the target inside --box from --start-frame on and writes one row per "
        "frame: frame,x,y,w,h,cx,cy,sigma_px,confidence,state (box and centre in the label "
        "convention, 1-based pixel centres; x,y,w,h empty while the target is LOST).")
    t.add_argument("video", type=Path, help="video file")
    t.add_argument("--box", required=True, help="x,y,w,h of the target in --start-frame (label convention)")
    _frame_options(t)
    t.add_argument("--out", required=True, type=Path, help="output CSV of boxes")
    t.set_defaults(func=run_track)

    d = sub.add_parser(
        "detect", help="detect small aerial objects in a video (sky background model)",
        description="Runs the sky detector over the video and writes every confirmed detection: "
        "frame,u,v,size_px,score,sigma_px,x,y,w,h (centroid and box in the label convention).")
    d.add_argument("video", type=Path, help="video file")
    _frame_options(d)
    d.add_argument("--sky-mask", action="store_true",
                   help="search only the sky found in the image (ground and terrain below the skyline excluded)")
    d.add_argument("--out", required=True, type=Path, help="output CSV of detections")
    d.set_defaults(func=run_detect)

    e = sub.add_parser(
        "eval", help="score a tracker against labelled boxes",
        description="Runs the tracker from the first labelled box (at or after --start-frame) unless "
        "--boxes gives its output already, and prints the success rate (IoU >= 0.5, or for boxes "
        "under 16 px a centre error within the box size), the centre error and the lost frames, "
        "over the frames after the first.")
    e.add_argument("video", type=Path, help="video file")
    e.add_argument("labels", type=Path, help="label CSV frame,x,y,w,h")
    e.add_argument("--boxes", type=Path, default=None, help="a box CSV from `ols track` to score instead")
    _frame_options(e)
    e.add_argument("--out", type=Path, default=None, help="also write the tracker's boxes here")
    e.set_defaults(func=run_eval)


def _frame_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--start-frame", type=int, default=0, help="first frame (0-based index of decoded frames)")
    p.add_argument("--frames", type=int, default=None, help="process at most this many frames")


# ---------------------------------------------------------------------- video
def _check_frame_options(args: argparse.Namespace) -> None:
    if args.start_frame < 0:
        raise OlsError(f"--start-frame must be >= 0, got {args.start_frame}")
    if args.frames is not None and args.frames < 1:
        raise OlsError(f"--frames must be >= 1, got {args.frames}")


def video_frames(path: Path, start: int = 0, limit: int | None = None) -> tuple[int, Iterator[tuple[int, np.ndarray]]]:
    """(frames expected, iterator of (index, frame)) of a video from frame ``start``.

    OlsError when the file is missing or not a decodable video, when ``start`` lies beyond
    its end, or when a frame comes back empty.
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise OlsError(f"video {path}: no such file")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise OlsError(f"cannot read video {path}: OpenCV cannot open it as a video")
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    ok, frame = cap.read()
    if not ok or frame is None:
        cap.release()
        raise OlsError(f"cannot read video {path}: no frame could be decoded")
    index = 0
    while index < start:  # decode rather than seek: seeking is inexact with B-frames
        ok, frame = cap.read()
        index += 1
        if not ok or frame is None:
            cap.release()
            raise OlsError(f"--start-frame {start}: video {path} has only {index} frames")
    total = max(count - start, 1) if count > 0 else 1
    if limit is not None:
        total = min(total, limit)

    def frames() -> Iterator[tuple[int, np.ndarray]]:
        nonlocal frame, index
        try:
            done = 0
            while True:
                if frame.size == 0:
                    raise OlsError(f"video {path}: frame {index} is empty")
                yield index, frame
                done += 1
                if limit is not None and done >= limit:
                    return
                ok, frame = cap.read()
                index += 1
                if not ok or frame is None:
                    return
        finally:
            cap.release()

    return total, frames()


def _box_in_frame(text: str, shape: tuple[int, ...]) -> tuple[float, float, float, float]:
    """``--box`` text (label convention) -> a box in ours, checked against the frame."""
    from ols_app.engine.vision.labels import label_to_ours, parse_box_text

    box = parse_box_text(text, "--box")
    h, w = shape[:2]
    x, y, bw, bh = box
    # label convention: the image spans 0.5 .. W + 0.5
    if x < 0.5 or y < 0.5 or x + bw > w + 0.5 + 1e-6 or y + bh > h + 0.5 + 1e-6:
        raise OlsError(f"--box {text} lies outside the {w}x{h} frame (in the label convention x and y "
                       f"start at 0.5 and x + w <= {w + 0.5:g}, y + h <= {h + 0.5:g})")
    return label_to_ours(box)


# ---------------------------------------------------------------------- track
def track_video(video: Path, box_text: str | None, start: int, limit: int | None, label: str = "track",
                box_ours: tuple[float, float, float, float] | None = None) -> tuple[list, list[float]]:
    """Run the long-term tracker; returns its TrackResults (video frame indices) and the
    seconds each update took."""
    from ols_app.engine.vision.tracker import LongTermTracker

    total, frames = video_frames(video, start, limit)
    progress = ProgressLine(label)
    tracker = LongTermTracker()
    results, times = [], []
    for k, (index, frame) in enumerate(frames):
        if k == 0:
            box = box_ours if box_ours is not None else _box_in_frame(box_text, frame.shape)
            results.append(tracker.init(frame, box, frame=index))
        else:
            t0 = time.perf_counter()
            results.append(tracker.update(frame, frame=index))
            times.append(time.perf_counter() - t0)
        progress(k + 1, max(total, k + 1))
    if len(results) < total:  # the container announced more frames than it held
        progress(len(results), len(results))
    return results, times


def run_track(args: argparse.Namespace) -> int:
    from ols_app.engine.vision.labels import write_boxes

    _check_frame_options(args)
    results, times = track_video(args.video, args.box, args.start_frame, args.frames)
    write_boxes(args.out, results)
    states = [r.state.value for r in results[1:]]
    lost = sum(s == "LOST" for s in states)
    ms = 1e3 * float(np.median(times)) if times else math.nan
    print(f"tracked {len(results)} frames ({results[0].frame}..{results[-1].frame}): lost in {lost}, "
          f"re-acquired {states.count('REACQUIRED')} times, median {ms:.2f} ms/frame")
    print(f"wrote {args.out}")
    return 0


# ---------------------------------------------------------------------- detect
DETECTION_COLUMNS = ("frame", "u", "v", "size_px", "score", "sigma_px", "x", "y", "w", "h")
SKY_MASK_EVERY = 15  # frames between sky masks (--sky-mask)


def run_detect(args: argparse.Namespace) -> int:
    from ols_app.engine.vision.detection import SkyDetector
    from ols_app.engine.vision.image import as_gray
    from ols_app.engine.vision.labels import LABEL_OFFSET
    from ols_app.engine.vision.skymask import sky_mask

    _check_frame_options(args)
    total, frames = video_frames(args.video, args.start_frame, args.frames)
    progress = ProgressLine("detect")
    detector = SkyDetector()
    n_frames = n_dets = 0
    times = []
    mask = None
    with open(args.out, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(DETECTION_COLUMNS)
        for k, (index, frame) in enumerate(frames):
            gray = as_gray(frame)
            if args.sky_mask and k % SKY_MASK_EVERY == 0:  # the view changes slowly
                mask = sky_mask(gray)
            t0 = time.perf_counter()
            dets = detector.update(gray, mask=mask)
            times.append(time.perf_counter() - t0)
            for d in dets:
                x, y, bw, bh = d.box
                w.writerow([index, f"{d.u + LABEL_OFFSET:.3f}", f"{d.v + LABEL_OFFSET:.3f}", f"{d.size_px:.2f}",
                            f"{d.score:.2f}", f"{d.sigma_px:.3f}", f"{x + LABEL_OFFSET:.3f}",
                            f"{y + LABEL_OFFSET:.3f}", f"{bw:.3f}", f"{bh:.3f}"])
            n_frames += 1
            n_dets += len(dets)
            progress(k + 1, max(total, k + 1))
    if n_frames < total:
        progress(n_frames, n_frames)
    print(f"{n_frames} frames, {n_dets} confirmed detections "
          f"({n_dets / max(n_frames, 1):.2f} per frame), median {1e3 * float(np.median(times)):.2f} ms/frame")
    print(f"wrote {args.out}")
    return 0


# ---------------------------------------------------------------------- eval
def run_eval(args: argparse.Namespace) -> int:
    from ols_app.engine.vision.labels import evaluate, read_boxes, read_labels, write_boxes

    _check_frame_options(args)
    labels = read_labels(args.labels)
    if not labels:
        raise OlsError(f"{args.labels}: no labelled boxes")
    if args.boxes is not None:
        rows = read_boxes(args.boxes)
        if not rows:
            raise OlsError(f"{args.boxes}: no rows")
        rows = [r for r in rows if r.frame >= args.start_frame]
        if args.frames is not None:
            rows = rows[:args.frames]
        if not rows:
            raise OlsError(f"{args.boxes}: no rows at or after --start-frame {args.start_frame}")
        predicted = {r.frame: r.box for r in rows}
        first = rows[0].frame
        source = str(args.boxes)
    else:
        starts = sorted(k for k in labels if k >= args.start_frame)
        if not starts:
            raise OlsError(f"{args.labels}: no labelled frame at or after --start-frame {args.start_frame}")
        first = starts[0]
        results, _ = track_video(args.video, None, first, args.frames, label="eval", box_ours=labels[first][0])
        if args.out is not None:
            write_boxes(args.out, results)
        predicted = {r.frame: r.box for r in results}
        source = "the long-term tracker"
    judged = [k for k in sorted(predicted) if k != first]
    ev = evaluate(predicted, labels, frames=judged)
    if ev.frames == 0:
        raise OlsError("no labelled frames to judge after the first one")
    print(f"{source} on {args.video.name}, frames {first + 1}..{judged[-1]} ({ev.frames} labelled):")
    print(f"success rate {ev.success_rate:.3f} ({ev.successes}/{ev.frames} frames)")
    print(f"centre error mean {ev.mean_centre_error:.2f} px, median {ev.median_centre_error:.2f} px")
    print(f"lost frames {ev.lost_frames}")
    if args.out is not None and args.boxes is None:
        print(f"wrote {args.out}")
    return 0
