"""moving_blobs: what moves against the sky in a box, on the default scenario's frames of
T2 following the drone across textured cloud (where a single frame's blob search sees the
dark gaps between bright puffs as well as the drone)."""
import math
from pathlib import Path

import numpy as np
import pytest

from ols_app.engine.vision.detection import detect_blobs
from ols_app.engine.vision.errors import VisionError
from ols_app.engine.vision.moving_blobs import moving_blobs
from ols_app.sim.follow import follow_target
from ols_app.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[3]
AGES = (2, 4, 6, 8, 10)  # as a station takes them


@pytest.fixture(scope="module")
def seq():
    return follow_target(load_scenario(ROOT / "resources" / "scenarios" / "default.toml"), "T2", 32.9, 48)


def _earlier(seq, now):
    """(frame, homography from it to frame ``now``) at the station's ages."""
    out, h = {}, np.eye(3)
    for age in range(1, max(AGES) + 1):
        h = h @ seq[now - age + 1][1]
        out[age] = (seq[now - age][0], h.copy())
    return [out[a] for a in AGES]


def test_finds_the_drone_in_front_of_clouds_where_a_single_frame_does_not(seq):
    moving = single = 0
    frames = range(max(AGES), len(seq))
    for now in frames:
        image, _, (u, v) = seq[now]
        found = moving_blobs(image, _earlier(seq, now), (u - 16, v - 16, 32, 32), k_sigma=4.5)
        best = max(found, key=lambda d: d.score) if found else None
        moving += best is not None and math.hypot(best.u - u, best.v - v) < 1.5
        blobs = detect_blobs(image, k_sigma=5.0, region=(u - 8, v - 8, 16, 16), max_size_px=10.0)
        near = min(blobs, key=lambda b: (b.u - u) ** 2 + (b.v - v) ** 2) if blobs else None
        single += near is not None and math.hypot(near.u - u, near.v - v) < 1.5
    n = len(frames)
    assert moving >= 0.6 * n, f"the drone was the strongest moving blob in {moving} of {n} frames"
    assert moving >= 3 * max(single, 1), f"moving {moving}, single-frame {single} of {n}"


def test_found_blobs_are_in_the_frame_s_pixels_with_the_drone_s_polarity(seq):
    now = len(seq) - 1
    image, _, (u, v) = seq[now]
    found = moving_blobs(image, _earlier(seq, now), (u - 40, v - 30, 80, 60), k_sigma=4.5)
    best = max(found, key=lambda d: d.score)
    assert math.hypot(best.u - u, best.v - v) < 1.5 and best.contrast < 0  # a dark drone
    x, y, w, h = best.box
    assert x <= best.u <= x + w and y <= best.v <= y + h


def test_bad_input_is_refused_and_frames_that_saw_other_sky_are_left_out(seq):
    image, _, (u, v) = seq[-1]
    earlier = _earlier(seq, len(seq) - 1)
    with pytest.raises(VisionError, match="at least 3 earlier frames"):
        moving_blobs(image, earlier[:2], (u - 16, v - 16, 32, 32))
    with pytest.raises(VisionError, match="outside"):
        moving_blobs(image, earlier, (5000.0, 10.0, 32.0, 32.0))
    with pytest.raises(VisionError, match="earlier\\[1\\]"):
        moving_blobs(image, [earlier[0], (image[::2, ::2], np.eye(3)), earlier[2]], (u - 16, v - 16, 32, 32))
    # frames from before a turn of a frame's width did not see this sky: fewer than three left, nothing
    turned = np.array([[1.0, 0.0, 1500.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    far = [(f, h @ turned) for f, h in earlier[:3]]
    assert moving_blobs(image, far + earlier[3:], (u - 16, v - 16, 32, 32)) == []
