"""Box CSV files and the evaluation of a tracker against labelled boxes.

Two conventions meet here:

- OURS (everything in ``ols_app.engine.vision``): OpenCV pixels, origin at the centre of
  the top-left pixel; a box ``(x, y, w, h)`` has its top-left corner at ``(x, y)``.
- LABEL (the drone-clip label CSVs, MATLAB spatial coordinates): the centre of the
  top-left pixel is ``(1, 1)``, so ``x_ours = x_label - 1`` and ``y_ours = y_label - 1``.

Files on disk are always in the LABEL convention (so our output compares directly with
the label files); values in memory are always in OURS.

Label CSV: ``frame,x,y,w,h`` (one row per labelled object, several rows may share a frame).
Our box CSV: ``frame,x,y,w,h,cx,cy,sigma_px,confidence,state``; a frame where the tracker
has no box (state LOST) leaves ``x,y,w,h`` empty.
"""
from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ols_app.engine.vision.errors import VisionError

Box = tuple[float, float, float, float]

#: Offset between the label files' 1-based pixel centres and ours.
LABEL_OFFSET = 1.0
#: Boxes whose larger side is under this many pixels are judged by centre error, not IoU.
SMALL_BOX_PX = 16.0
#: IoU a frame needs to count as a success for boxes of SMALL_BOX_PX and more.
IOU_SUCCESS = 0.5

LABEL_COLUMNS = ("frame", "x", "y", "w", "h")
BOX_COLUMNS = ("frame", "x", "y", "w", "h", "cx", "cy", "sigma_px", "confidence", "state")


def label_to_ours(box: Box) -> Box:
    """A box from the label convention (1-based pixel centres) to ours (0-based)."""
    x, y, w, h = box
    return (x - LABEL_OFFSET, y - LABEL_OFFSET, w, h)


def ours_to_label(box: Box) -> Box:
    """A box from our convention (0-based pixel centres) to the label files' (1-based)."""
    x, y, w, h = box
    return (x + LABEL_OFFSET, y + LABEL_OFFSET, w, h)


def check_box(box, name: str = "box") -> Box:
    """``box`` as four finite floats with positive width and height, else VisionError."""
    try:
        vals = tuple(float(b) for b in box)
    except (TypeError, ValueError):
        raise VisionError(f"{name} must be four numbers (x, y, w, h), got {box!r}") from None
    if len(vals) != 4 or not all(math.isfinite(v) for v in vals):
        raise VisionError(f"{name} must be four finite numbers (x, y, w, h), got {box!r}")
    if vals[2] <= 0 or vals[3] <= 0:
        raise VisionError(f"{name} must have positive width and height, got w={vals[2]:g}, h={vals[3]:g}")
    return vals  # type: ignore[return-value]


def parse_box_text(text: str, name: str = "--box") -> Box:
    """``"x,y,w,h"`` -> a checked box (same convention as the text)."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 4:
        raise VisionError(f"{name} must be x,y,w,h (four comma-separated numbers), got {text!r}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise VisionError(f"{name} must be x,y,w,h (four numbers), got {text!r}") from None
    return check_box(values, name)


# ---------------------------------------------------------------------- reading and writing
def _rows(path: Path, required: tuple[str, ...]) -> Iterable[tuple[int, dict[str, str]]]:
    try:
        fh = open(path, newline="")
    except OSError as exc:
        raise VisionError(f"cannot read box file {path}: {exc.strerror or exc}") from None
    with fh:
        reader = csv.DictReader(fh)
        header = reader.fieldnames or []
        missing = [c for c in required if c not in header]
        if missing:
            raise VisionError(f"{path}: missing column(s) {', '.join(missing)}; expected a header "
                              f"{','.join(required)}")
        for lineno, row in enumerate(reader, start=2):
            yield lineno, row


def _number(path: Path, lineno: int, row: dict[str, str], key: str) -> float:
    text = (row.get(key) or "").strip()
    try:
        value = float(text)
    except ValueError:
        raise VisionError(f"{path} line {lineno}: column {key} must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise VisionError(f"{path} line {lineno}: column {key} must be finite, got {text!r}")
    return value


def _frame(path: Path, lineno: int, row: dict[str, str]) -> int:
    text = (row.get("frame") or "").strip()
    try:
        frame = int(text)
    except ValueError:
        raise VisionError(f"{path} line {lineno}: column frame must be an integer, got {text!r}") from None
    if frame < 0:
        raise VisionError(f"{path} line {lineno}: column frame must be >= 0, got {frame}")
    return frame


def read_labels(path: str | Path) -> dict[int, list[Box]]:
    """Label CSV ``frame,x,y,w,h`` (label convention) -> ``{frame: [box, ...]}`` in OURS."""
    path = Path(path)
    out: dict[int, list[Box]] = {}
    for lineno, row in _rows(path, LABEL_COLUMNS):
        frame = _frame(path, lineno, row)
        box = tuple(_number(path, lineno, row, k) for k in ("x", "y", "w", "h"))
        if box[2] <= 0 or box[3] <= 0:
            raise VisionError(f"{path} line {lineno}: w and h must be positive, got {box[2]:g} x {box[3]:g}")
        out.setdefault(frame, []).append(label_to_ours(box))  # type: ignore[arg-type]
    return out


@dataclass(frozen=True)
class BoxRow:
    """One row of our box CSV, in OUR convention (``box`` None where the tracker had none)."""

    frame: int
    box: Box | None
    u: float
    v: float
    sigma_px: float
    confidence: float
    state: str


def write_boxes(path: str | Path, results: Iterable) -> int:
    """Write tracker results (objects with ``frame, box, u, v, sigma_px, confidence, state``,
    e.g. TrackResult, in OUR convention) as our box CSV in the LABEL convention. Returns rows written."""
    n = 0
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(BOX_COLUMNS)
        for r in results:
            state = getattr(r.state, "value", r.state)
            if r.box is None:
                cells = ["", "", "", ""]
            else:
                bx, by, bw, bh = ours_to_label(r.box)
                cells = [f"{bx:.3f}", f"{by:.3f}", f"{bw:.3f}", f"{bh:.3f}"]
            cu = "" if not math.isfinite(r.u) else f"{r.u + LABEL_OFFSET:.3f}"
            cv_ = "" if not math.isfinite(r.v) else f"{r.v + LABEL_OFFSET:.3f}"
            sig = "" if not math.isfinite(r.sigma_px) else f"{r.sigma_px:.3f}"
            w.writerow([int(r.frame), *cells, cu, cv_, sig, f"{r.confidence:.3f}", str(state)])
            n += 1
    return n


def read_boxes(path: str | Path) -> list[BoxRow]:
    """Our box CSV (label convention on disk) -> rows in OUR convention."""
    path = Path(path)
    rows = []
    for lineno, row in _rows(path, BOX_COLUMNS):
        frame = _frame(path, lineno, row)
        if all(not (row.get(k) or "").strip() for k in ("x", "y", "w", "h")):
            box = None
        else:
            box = label_to_ours(tuple(_number(path, lineno, row, k) for k in ("x", "y", "w", "h")))  # type: ignore[arg-type]

        def optional(key: str) -> float:
            return _number(path, lineno, row, key) if (row.get(key) or "").strip() else math.nan

        u, v = optional("cx") - LABEL_OFFSET, optional("cy") - LABEL_OFFSET
        rows.append(BoxRow(frame, box, u, v, optional("sigma_px"), _number(path, lineno, row, "confidence"),
                           (row.get("state") or "").strip()))
    return rows


# ---------------------------------------------------------------------- metrics
def box_centre(box: Box) -> tuple[float, float]:
    """Centre (u, v) of a box (x, y, w, h)."""
    return (box[0] + box[2] / 2.0, box[1] + box[3] / 2.0)


def iou(a: Box, b: Box) -> float:
    """Intersection over union of two boxes (0 when disjoint)."""
    ix = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = a[2] * a[3] + b[2] * b[3] - inter
    return inter / union if union > 0 else 0.0


def centre_error(a: Box, b: Box) -> float:
    """Distance between the two boxes' centres, px."""
    (ua, va), (ub, vb) = box_centre(a), box_centre(b)
    return math.hypot(ua - ub, va - vb)


def frame_success(pred: Box | None, truth: Box) -> bool:
    """One frame's success: IoU >= 0.5; for a truth box whose larger side is under 16 px, the
    centre error at most that larger side (IoU is meaningless for a few-pixel box)."""
    if pred is None:
        return False
    size = max(truth[2], truth[3])
    if size < SMALL_BOX_PX:
        return centre_error(pred, truth) <= size
    return iou(pred, truth) >= IOU_SUCCESS


@dataclass(frozen=True)
class Evaluation:
    """Scores of predicted boxes against labels over the labelled frames."""

    frames: int               # labelled frames judged
    successes: int
    lost_frames: int          # labelled frames where the tracker gave no box
    mean_centre_error: float  # px, over frames with a box (NaN if none)
    median_centre_error: float

    @property
    def success_rate(self) -> float:
        return self.successes / self.frames if self.frames else math.nan


def evaluate(predicted: Mapping[int, Box | None], labels: Mapping[int, list[Box]],
             frames: Iterable[int] | None = None) -> Evaluation:
    """Score ``predicted`` ({frame: box or None}) against ``labels`` ({frame: [box, ...]}).

    Judged frames: ``frames`` if given, else every labelled frame with a prediction entry.
    A frame with several labelled boxes is judged against the one nearest the prediction.
    A frame without a prediction entry among ``frames`` counts as lost.
    """
    keys = sorted(frames) if frames is not None else sorted(k for k in labels if k in predicted)
    n = ok = lost = 0
    errors = []
    for k in keys:
        truths = labels.get(k)
        if not truths:
            continue
        n += 1
        pred = predicted.get(k)
        if pred is None:
            lost += 1
            continue
        truth = min(truths, key=lambda t: centre_error(pred, t))
        errors.append(centre_error(pred, truth))
        ok += frame_success(pred, truth)
    mean = float(np.mean(errors)) if errors else math.nan
    median = float(np.median(errors)) if errors else math.nan
    return Evaluation(n, ok, lost, mean, median)
