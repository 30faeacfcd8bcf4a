"""The long-term tracker on the default scenario's own frames: the 1.5 m drone at 0.6-1 km,
2-3 px dark on cloud texture, seen by a station whose pan-tilt unit follows it a little
unsteadily (as the servo does), with the unit's motion given as homographies and the
track started from a detection-sized box with the detection's polarity and size.

These are the moments where the tracker used to slide onto cloud texture drifting past
the drone (O at 100 s: the drone in front of a cloud band; T2 at 60 s: at the end of a
dark cloud lane): whenever it claims the target it must be on it, and it must hold it
for most of the run.
"""
import math
import random
from pathlib import Path

import numpy as np
import pytest

from ols_app.engine.vision.tracker import LongTermTracker, TrackerConfig, TrackState
from ols_app.sim.follow import follow_target
from ols_app.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = load_scenario(ROOT / "resources" / "scenarios" / "default.toml")
FPS = 8.0


def _follow(station: str, t0: float, frames: int):
    return follow_target(SCENARIO, station, t0, frames, fps=FPS)


def _held(seq, config=None) -> tuple[int, list[tuple[int, float]]]:
    """Frames the tracker claims the drone, and those it claims it more than 3 px off."""
    image, _, (u, v) = seq[0]
    tracker = LongTermTracker(config)
    tracker.init(image, (u - 5, v - 5, 10, 10), polarity=-1, point_px=3.0)
    held, off = 0, []
    for k, (image, h, (u, v)) in enumerate(seq[1:], start=1):
        r = tracker.update(image, homography=h)
        if r.state is not TrackState.LOST:
            held += 1
            err = math.hypot(r.u - u, r.v - v)
            if err >= 3.0:
                off.append((k, round(err, 1)))
    return held, off


@pytest.mark.parametrize("t0", [32.9, 38.0])
def test_a_drone_crossing_cloud_texture_is_held_against_the_sky_behind_it(t0):
    # T2 as the demo's back end cued it: the drone, 2-3 px and 1 km off, crosses from clear
    # sky onto textured cloud, the unit following it. Frame by frame the dark gaps between
    # bright puffs look like it; against the sky behind it (recent frames in which it was
    # elsewhere, warped by the unit's motion) only the drone is left. Without that sky the
    # tracker slid onto the texture within 5 s in both (frames 37 and 40).
    seq = _follow("T2", t0, 60)
    held, off = _held(seq)
    assert not off, f"T2 at {t0} s: off the drone in frames {off}"
    assert held >= 0.95 * (len(seq) - 1), f"T2 at {t0} s: held {held} of {len(seq) - 1} frames"
    _, off_alone = _held(seq, TrackerConfig(point_history_frames=0))
    assert off_alone, "the frame-by-frame tracker held this drone too: the case no longer tests the sky behind it"


@pytest.mark.parametrize("station,t0,frames,held_share", [("O", 100.0, 64, 0.8), ("T2", 60.0, 24, 0.6)])
def test_the_drone_in_front_of_clouds_is_held_and_never_traded_for_cloud_texture(station, t0, frames, held_share):
    seq = _follow(station, t0, frames)
    image, _, (u, v) = seq[0]
    tracker = LongTermTracker()
    # what the detector hands over: a 9-10 px box round a dark blob of about 3 px
    tracker.init(image, (u - 5, v - 5, 10, 10), polarity=-1, point_px=3.0)
    assert tracker.point_mode
    held = 0
    for k, (image, h, (u, v)) in enumerate(seq[1:], start=1):
        r = tracker.update(image, homography=h)
        if r.state is TrackState.LOST:
            continue
        err = math.hypot(r.u - u, r.v - v)
        assert err < 3.0, f"{station} frame {k}: {r.state.value} {err:.1f} px off the drone"
        held += 1
    assert held >= held_share * (len(seq) - 1), f"{station}: held {held} of {len(seq) - 1} frames"


def test_a_loaded_station_dropping_frames_keeps_the_drone():
    # T1 just after its scan's lock 10 s in: the drone crosses its view at 2.5 px a frame.
    # A loaded station (the demo's four on two cores) hands the tracker one frame in two
    # or more; given the camera's frame numbers, its motion model steps over the gaps.
    # (Stepping one frame per update it fell 16 px behind and slid onto cloud texture.)
    seq = _follow("T1", 10.35, 60)
    image, _, (u, v) = seq[0]
    tracker = LongTermTracker()
    tracker.init(image, (u - 5, v - 5, 10, 10), polarity=-1, point_px=3.0, frame=0)
    h_since = np.eye(3)
    held, given = 0, 0
    drops = random.Random(3)  # half the frames dropped, at random
    for k, (image, h, (u, v)) in enumerate(seq[1:], start=1):
        h_since = (np.eye(3) if h is None else h) @ h_since  # the unit's motion since the last frame given
        if drops.random() > 0.5:
            continue
        r = tracker.update(image, homography=h_since, frame=k)
        h_since = np.eye(3)
        given += 1
        if r.state is TrackState.LOST:
            continue
        err = math.hypot(r.u - u, r.v - v)
        assert err < 3.0, f"frame {k}: {r.state.value} {err:.1f} px off the drone"
        held += 1
    assert held >= 0.9 * given, f"held {held} of {given} frames"


def test_hints_are_checked():
    img = np.full((100, 120), 120, np.uint8)
    img[40:43, 50:53] = 60
    t = LongTermTracker()
    from ols_app.engine.vision.errors import VisionError

    with pytest.raises(VisionError, match="polarity"):
        t.init(img, (46.0, 36.0, 10.0, 10.0), polarity=0)
    with pytest.raises(VisionError, match="point_px"):
        t.init(img, (46.0, 36.0, 10.0, 10.0), point_px=-2.0)
    r = t.init(img, (46.0, 36.0, 10.0, 10.0), polarity=-1, point_px=3.0)
    assert t.point_mode and math.hypot(r.u - 51.0, r.v - 41.0) < 0.3


def test_following_an_unknown_station_or_target_is_refused_by_name():
    from ols_app.errors import ConfigError

    with pytest.raises(ConfigError, match="T9"):
        follow_target(SCENARIO, "T9", 10.0, 2)
    with pytest.raises(ConfigError, match="no target 3"):
        follow_target(SCENARIO, "T1", 10.0, 2, target=3)
