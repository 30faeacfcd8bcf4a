import csv
import math

import pytest

from ols_app.engine.vision.errors import VisionError
from ols_app.engine.vision.labels import (
    BoxRow, evaluate, frame_success, iou, parse_box_text, read_boxes, read_labels, write_boxes,
)
from ols_app.engine.vision.tracker import TrackResult, TrackState


def write(path, text):
    path.write_text(text)
    return path


def test_read_labels_shifts_matlab_one_based_pixels_to_opencv(tmp_path):
    p = write(tmp_path / "l.csv", "frame,x,y,w,h\n0,124.5,22.25,75.0,39.0\n3,1.0,1.0,9.0,7.0\n3,50,60,10,12\n")
    labels = read_labels(p)
    assert sorted(labels) == [0, 3]
    assert labels[0] == [(123.5, 21.25, 75.0, 39.0)]
    # the label file's top-left pixel centre (1, 1) is our (0, 0): a box starting there
    # at its pixel centre keeps the same relation in our frame
    assert labels[3][0] == (0.0, 0.0, 9.0, 7.0)
    assert len(labels[3]) == 2  # several objects in one frame


def test_boxes_written_in_the_label_convention_and_read_back(tmp_path):
    results = [
        TrackResult(7, (10.0, 20.0, 8.0, 6.0), 14.0, 23.0, 0.25, 0.9, TrackState.TRACKING),
        TrackResult(8, None, 15.0, 24.0, 2.0, 0.0, TrackState.LOST),
        TrackResult(9, (12.5, 21.0, 8.0, 6.0), 16.5, 24.0, 0.3, 0.7, TrackState.REACQUIRED),
    ]
    p = tmp_path / "b.csv"
    assert write_boxes(p, results) == 3
    with open(p, newline="") as fh:
        raw = list(csv.DictReader(fh))
    assert list(raw[0]) == ["frame", "x", "y", "w", "h", "cx", "cy", "sigma_px", "confidence", "state"]
    # on disk: 1-based pixel centres, as in the label files
    assert float(raw[0]["x"]) == pytest.approx(11.0) and float(raw[0]["cx"]) == pytest.approx(15.0)
    assert raw[1]["x"] == "" and raw[1]["state"] == "LOST"
    back = read_boxes(p)
    assert back[0] == BoxRow(7, (10.0, 20.0, 8.0, 6.0), 14.0, 23.0, 0.25, 0.9, "TRACKING")
    assert back[1].box is None and back[1].state == "LOST" and back[1].u == pytest.approx(15.0)
    assert back[2].box == pytest.approx((12.5, 21.0, 8.0, 6.0))
    # read_boxes and read_labels agree on the convention: a written box reads back as a label
    labels = read_labels(write(tmp_path / "as_labels.csv", "frame,x,y,w,h\n" + "".join(
        f"{r['frame']},{r['x']},{r['y']},{r['w']},{r['h']}\n" for r in raw if r["x"])))
    assert labels[7][0] == pytest.approx(back[0].box)


def test_iou_and_the_small_box_rule():
    a = (0.0, 0.0, 10.0, 10.0)
    assert iou(a, a) == pytest.approx(1.0)
    assert iou(a, (5.0, 0.0, 10.0, 10.0)) == pytest.approx(50.0 / 150.0)  # half overlap
    assert iou(a, (20.0, 20.0, 5.0, 5.0)) == 0.0
    big = (100.0, 100.0, 40.0, 20.0)
    assert frame_success((104.0, 100.0, 40.0, 20.0), big)  # IoU 36*20 / (2*800 - 720) = 0.82
    assert not frame_success((120.0, 100.0, 40.0, 20.0), big)  # IoU 1/3
    small = (50.0, 50.0, 9.0, 7.0)  # under 16 px: centre error within 9 px counts
    assert frame_success((58.0, 50.0, 9.0, 7.0), small)
    assert not frame_success((59.5, 50.0, 9.0, 7.0), small)
    assert not frame_success(None, small)


def test_evaluate_counts_successes_errors_and_lost_frames():
    labels = {0: [(0.0, 0.0, 20.0, 20.0)], 1: [(0.0, 0.0, 20.0, 20.0)], 2: [(10.0, 0.0, 20.0, 20.0)],
              3: [(0.0, 0.0, 20.0, 20.0)]}
    predicted = {0: (0.0, 0.0, 20.0, 20.0), 1: (3.0, 4.0, 20.0, 20.0), 2: None, 3: (30.0, 0.0, 20.0, 20.0)}
    ev = evaluate(predicted, labels)
    assert (ev.frames, ev.successes, ev.lost_frames) == (4, 2, 1)
    assert ev.success_rate == pytest.approx(0.5)
    assert ev.mean_centre_error == pytest.approx((0.0 + 5.0 + 30.0) / 3)
    # judged frames without a prediction count as lost
    ev = evaluate({0: (0.0, 0.0, 20.0, 20.0)}, labels, frames=[0, 1])
    assert (ev.frames, ev.successes, ev.lost_frames) == (2, 1, 1)
    assert math.isnan(evaluate({}, labels).success_rate)


@pytest.mark.parametrize("text, words", [
    ("frame,x,y,w\n0,1,2,3\n", "missing column(s) h"),
    ("frame,x,y,w,h\n0,1,two,3,4\n", "line 2: column y must be a number"),
    ("frame,x,y,w,h\n0,1,2,3,4\nx,1,2,3,4\n", "line 3: column frame must be an integer"),
    ("frame,x,y,w,h\n0,1,2,-3,4\n", "w and h must be positive"),
    ("frame,x,y,w,h\n0,1,nan,3,4\n", "must be finite"),
])
def test_bad_label_files_say_what_and_where(tmp_path, text, words):
    with pytest.raises(VisionError, match=words.replace("(", r"\(").replace(")", r"\)")):
        read_labels(write(tmp_path / "bad.csv", text))


def test_missing_file_and_bad_box_text(tmp_path):
    with pytest.raises(VisionError, match="cannot read box file"):
        read_labels(tmp_path / "nope.csv")
    with pytest.raises(VisionError, match="four comma-separated"):
        parse_box_text("1,2,3")
    with pytest.raises(VisionError, match="positive width"):
        parse_box_text("1,2,0,4")
    assert parse_box_text(" 1.5, 2,3 ,4") == (1.5, 2.0, 3.0, 4.0)
