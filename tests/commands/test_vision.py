import csv
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

import ols_app.cli as cli

CLIPS = Path(__file__).resolve().parents[3] / "shared" / "data" / "drone-clips"
needs_clips = pytest.mark.skipif(not CLIPS.is_dir(), reason="drone-clips data folder not present")


@pytest.fixture
def ols(monkeypatch):
    """`ols` with the vision commands registered (whether or not cli lists them yet)."""
    if "ols_app.commands.vision" not in cli.COMMAND_MODULES:
        monkeypatch.setattr(cli, "COMMAND_MODULES", cli.COMMAND_MODULES + ("ols_app.commands.vision",))
    return cli.main


def read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def label_rows(name):
    return {int(r["frame"]): tuple(float(r[k]) for k in "xywh") for r in read_csv(CLIPS / f"{name}.csv")}


def iou(a, b):
    ix = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    return ix * iy / (a[2] * a[3] + b[2] * b[3] - ix * iy)


@needs_clips
def test_track_writes_boxes_in_the_label_convention_that_eval_scores(ols, tmp_path, capsys):
    labels = label_rows("V_DRONE_017")
    start = 40
    box = ",".join(f"{v:.3f}" for v in labels[start])
    out = tmp_path / "boxes.csv"
    rc = ols(["track", str(CLIPS / "V_DRONE_017.mp4"), "--box", box, "--start-frame", str(start),
              "--frames", "60", "--out", str(out)])
    assert rc == 0
    captured = capsys.readouterr()
    assert "track [" in captured.err and "tracked 60 frames" in captured.out
    rows = read_csv(out)
    assert list(rows[0]) == ["frame", "x", "y", "w", "h", "cx", "cy", "sigma_px", "confidence", "state"]
    assert [int(r["frame"]) for r in rows] == list(range(start, start + 60))
    # the written boxes compare directly with the label file (same convention): IoU by hand
    ious = [iou(tuple(float(r[k]) for k in "xywh"), labels[int(r["frame"])]) for r in rows if r["x"]]
    assert len(ious) == 60 and np.mean(np.array(ious) >= 0.5) >= 0.9
    assert all(r["state"] in ("TRACKING", "REACQUIRED") for r in rows)
    for r in rows:  # the centre is the box's centre, the sigma positive
        assert float(r["cx"]) == pytest.approx(float(r["x"]) + float(r["w"]) / 2, abs=2e-3)
        assert float(r["sigma_px"]) > 0 and 0 <= float(r["confidence"]) <= 1

    rc = ols(["eval", str(CLIPS / "V_DRONE_017.mp4"), str(CLIPS / "V_DRONE_017.csv"), "--boxes", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    judged = ious[1:]  # eval judges the frames after the first
    rate = float(re.search(r"success rate ([0-9.]+) \((\d+)/(\d+)", text).group(1))
    assert rate == pytest.approx(np.mean(np.array(judged) >= 0.5), abs=1e-3)
    assert "lost frames 0" in text


@needs_clips
def test_eval_runs_the_tracker_from_the_first_label(ols, tmp_path, capsys):
    out = tmp_path / "b.csv"
    rc = ols(["eval", str(CLIPS / "IR_DRONE_151.mp4"), str(CLIPS / "IR_DRONE_151.csv"), "--start-frame", "100",
              "--frames", "80", "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    m = re.search(r"success rate ([0-9.]+) \((\d+)/(\d+) frames\)", text)
    assert m and int(m.group(3)) == 79 and float(m.group(1)) >= 0.8
    rows = read_csv(out)
    assert int(rows[0]["frame"]) == 100 and len(rows) == 80
    # small boxes: judged by centre error against the label centre, here computed by hand
    labels = label_rows("IR_DRONE_151")
    errs = [np.hypot(float(r["cx"]) - (labels[int(r["frame"])][0] + labels[int(r["frame"])][2] / 2),
                     float(r["cy"]) - (labels[int(r["frame"])][1] + labels[int(r["frame"])][3] / 2)) for r in rows]
    mean = float(re.search(r"centre error mean ([0-9.]+)", text).group(1))
    assert mean == pytest.approx(np.mean(errs[1:]), abs=0.02)


@needs_clips
def test_detect_writes_detections_in_the_label_convention(ols, tmp_path, capsys):
    out = tmp_path / "dets.csv"
    rc = ols(["detect", str(CLIPS / "V_DRONE_105.mp4"), "--frames", "30", "--out", str(out)])
    assert rc == 0
    assert "detect [" in capsys.readouterr().err
    rows = read_csv(out)
    assert list(rows[0]) == ["frame", "u", "v", "size_px", "score", "sigma_px", "x", "y", "w", "h"]
    labels = label_rows("V_DRONE_105")

    def in_label(r) -> bool:  # both in the label convention: compared as they are
        x, y, w, h = labels[int(r["frame"])]
        return x <= float(r["u"]) <= x + w and y <= float(r["v"]) <= y + h

    # the drone is among the confirmed detections once confirmed, inside its label box
    assert len({int(r["frame"]) for r in rows if in_label(r)}) >= 10
    for r in rows:  # 1-based: the 640x512 frame spans 0.5 .. 640.5 and 0.5 .. 512.5
        assert 0.5 <= float(r["u"]) <= 640.5 and 0.5 <= float(r["v"]) <= 512.5
        assert 0.5 <= float(r["x"]) and float(r["x"]) + float(r["w"]) <= 640.5 + 1e-6
    # with the sky mask: no more detections than without, the drone still among them
    masked = tmp_path / "masked.csv"
    assert ols(["detect", str(CLIPS / "V_DRONE_105.mp4"), "--frames", "30", "--sky-mask", "--out", str(masked)]) == 0
    kept = read_csv(masked)
    assert len(kept) <= len(rows)
    assert len({int(r["frame"]) for r in kept if in_label(r)}) >= 10


def write_video(path, frames, fps=30.0):
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    assert vw.isOpened()
    for f in frames:
        vw.write(cv2.cvtColor(f, cv2.COLOR_GRAY2BGR))
    vw.release()
    return path


def one_error_line(err: str, command: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith(f"ols {command}: error:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def test_bad_input_gives_one_clear_error_line(ols, tmp_path, capsys):
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"this is not a video")
    assert ols(["track", str(junk), "--box", "1,1,5,5", "--out", str(tmp_path / "o.csv")]) == 1
    assert "cannot read video" in one_error_line(capsys.readouterr().err, "track")

    assert ols(["detect", str(tmp_path / "missing.mp4"), "--out", str(tmp_path / "o.csv")]) == 1
    assert "no such file" in one_error_line(capsys.readouterr().err, "detect")

    sky = np.full((120, 160), 130, np.uint8)
    sky[50:54, 70:74] = 60
    video = write_video(tmp_path / "sky.avi", [sky] * 5)
    assert ols(["track", str(video), "--box", "150,100,20,20", "--out", str(tmp_path / "o.csv")]) == 1
    line = one_error_line(capsys.readouterr().err, "track")
    assert "--box 150,100,20,20 lies outside the 160x120 frame" in line

    assert ols(["track", str(video), "--box", "1,2,3", "--out", str(tmp_path / "o.csv")]) == 1
    assert "four comma-separated" in one_error_line(capsys.readouterr().err, "track")

    assert ols(["track", str(video), "--box", "60,40,20,20", "--start-frame", "9", "--out",
                str(tmp_path / "o.csv")]) == 1
    assert "has only 5 frames" in one_error_line(capsys.readouterr().err, "track")

    blank = write_video(tmp_path / "blank.avi", [np.zeros((120, 160), np.uint8)] * 3)
    assert ols(["track", str(blank), "--box", "60,40,20,20", "--out", str(tmp_path / "o.csv")]) == 1
    assert "blank" in one_error_line(capsys.readouterr().err, "track")

    labels = tmp_path / "labels.csv"
    labels.write_text("frame,x,y,w,h\n0,61,41,oops,20\n")
    assert ols(["eval", str(video), str(labels)]) == 1
    assert "column w must be a number" in one_error_line(capsys.readouterr().err, "eval")
