from pathlib import Path

import cv2
import numpy as np
import pytest

from ols_app.engine.vision.errors import VisionError
from ols_app.engine.vision.labels import box_centre, frame_success, read_labels
from ols_app.engine.vision.tracker import LongTermTracker, TrackerConfig, TrackState
from ols_app.sim.sequences import make_sequence

CLIPS = Path(__file__).resolve().parents[4] / "shared" / "data" / "drone-clips"
needs_clips = pytest.mark.skipif(not CLIPS.is_dir(), reason="drone-clips data folder not present")


def clip_frames(name: str, first: int = 0, last: int | None = None) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(CLIPS / f"{name}.mp4"))
    frames, k = [], 0
    while True:
        ok, frame = cap.read()
        if not ok or (last is not None and k > last):
            break
        if k >= first:
            frames.append(frame)
        k += 1
    return frames


def track(frames, box, homographies=None, first=0):
    tracker = LongTermTracker()
    out = [tracker.init(frames[0], box, frame=first)]
    for k in range(1, len(frames)):
        h = homographies[k] if homographies is not None else None
        out.append(tracker.update(frames[k], h))
    return tracker, out


def centre_err(result, truth_uv) -> float:
    return float(np.hypot(result.u - truth_uv[0], result.v - truth_uv[1]))


# ---------------------------------------------------------------------- real clips
@needs_clips
@pytest.mark.parametrize("name", ["V_DRONE_017", "IR_DRONE_001", "IR_DRONE_151"])
def test_follows_the_labelled_drone_through_a_real_clip(name):
    labels = read_labels(CLIPS / f"{name}.csv")
    frames = clip_frames(name, 0, 199)  # two thirds of the clip keeps the test quick
    _, results = track(frames, labels[0][0])
    judged = [(r, labels[r.frame][0]) for r in results[1:]]
    success = np.mean([frame_success(r.box, truth) for r, truth in judged])
    errors = [np.hypot(r.u - box_centre(t)[0], r.v - box_centre(t)[1]) for r, t in judged if r.box]
    assert success >= 0.8, f"{name}: success {success:.2f}"
    assert np.median(errors) < 3.0
    assert sum(r.state == TrackState.LOST for r, _ in judged) <= 0.05 * len(judged)


@needs_clips
def test_refinds_the_bird_after_the_scene_cut():
    # V_BIRD_001 is two recordings spliced: between frames 53 and 54 the bird jumps ~190 px
    labels = read_labels(CLIPS / "V_BIRD_001.csv")
    frames = clip_frames("V_BIRD_001", 30, 130)
    _, results = track(frames, labels[30][0], first=30)
    by_frame = {r.frame: r for r in results}
    before = [frame_success(by_frame[k].box, labels[k][0]) for k in range(31, 54)]
    assert np.mean(before) > 0.9
    # after the cut it does not keep claiming the old place: it says it lost the bird ...
    assert any(by_frame[k].state == TrackState.LOST for k in range(54, 70))
    # ... and finds it again where it now is
    back = [k for k in range(54, 131) if by_frame[k].state == TrackState.REACQUIRED]
    assert back, "never re-acquired"
    first = back[0]
    assert frame_success(by_frame[first].box, labels[first][0])
    after = [frame_success(by_frame[k].box, labels[k][0]) for k in range(first, min(first + 25, 131))]
    assert np.mean(after) > 0.8


# ---------------------------------------------------------------------- synthetic sky
def loose_box(uv, size=12.0):
    return (uv[0] - size / 2, uv[1] - size / 2, size, size)


@pytest.mark.parametrize("seed", [1, 2])
def test_occlusion_lost_while_hidden_reacquired_after_at_the_right_place(seed):
    hidden = (20, 34)
    seq = make_sequence(n_frames=45, target_px=4.0, cnr=5.0, pan_rate_px=2.0, seed=seed, occlusion=hidden)
    _, results = track(seq.frames, loose_box(seq.centres[0]), seq.homographies)
    states = [r.state for r in results]
    for k in range(1, hidden[0]):
        assert states[k] == TrackState.TRACKING and centre_err(results[k], seq.centres[k]) < 1.0
    during = states[hidden[0]:hidden[1] + 1]
    # coasting a few frames on the motion model (a noise blob on the predicted spot may pass
    # for one more), then honestly lost; never re-acquired on clutter
    assert during.count(TrackState.LOST) >= len(during) - TrackerConfig().max_coast_frames - 1
    assert TrackState.REACQUIRED not in during
    for k, s in enumerate(during, start=hidden[0]):
        if s == TrackState.TRACKING:  # coasting: still where the hidden target is
            assert centre_err(results[k], seq.centres[k]) < 2.0
    again = [k for k in range(hidden[1] + 1, 45) if states[k] == TrackState.REACQUIRED]
    assert again and again[0] <= hidden[1] + 3
    for k in range(again[0], 45):
        assert states[k] != TrackState.LOST and centre_err(results[k], seq.centres[k]) < 1.0


def test_occlusion_of_an_extended_target_is_bridged_by_the_detector():
    hidden = (10, 39)
    seq = make_sequence(n_frames=45, target_px=20.0, cnr=8.0, seed=1, occlusion=hidden)
    tracker, results = track(seq.frames, loose_box(seq.centres[0], 30.0), seq.homographies)
    assert not tracker.point_mode
    states = [r.state for r in results]
    assert all(s == TrackState.TRACKING for s in states[:hidden[0]])
    during = states[hidden[0]:hidden[1] + 1]
    assert during.count(TrackState.LOST) >= len(during) - TrackerConfig().max_coast_frames
    assert TrackState.REACQUIRED not in during  # look-alike clouds are not taken for it
    k = hidden[1] + 1
    assert states[k] == TrackState.REACQUIRED and centre_err(results[k], seq.centres[k]) < 1.5
    assert all(centre_err(r, c) < 1.5 for r, c in zip(results[k:], seq.centres[k:]))


@pytest.mark.parametrize("seed", [4, 5])
def test_a_target_crossing_a_cloud_edge_is_not_traded_for_the_edge(seed):
    seq = make_sequence(n_frames=60, target_px=4.0, cnr=8.0, seed=seed, cloud_edge_distractor=True)
    _, results = track(seq.frames, loose_box(seq.centres[0]), seq.homographies)
    # the edge in each frame (clouds drift slowly; frame 0's position is close enough over 60 frames
    # for "where the edge is" versus "where the target is", which part ways by tens of px)
    edge = np.array(seq.distractor)
    for k, r in enumerate(results):
        if r.state == TrackState.LOST:
            continue
        # whenever it claims the target, it is on the target
        assert centre_err(r, seq.centres[k]) < 2.5, f"frame {k}: {r}"
    late = results[-10:]
    assert all(r.state != TrackState.LOST for r in late)
    assert all(centre_err(r, seq.centres[k]) < 1.5 for k, r in zip(range(50, 60), late))
    # the track left the edge behind with the target
    assert np.hypot(late[-1].u - edge[0], late[-1].v - edge[1]) > 15.0


def test_sigma_is_honest_against_synthetic_truth():
    z = []
    for seed, px in ((1, 3.0), (2, 5.0), (1, 2.0)):
        seq = make_sequence(n_frames=40, target_px=px, cnr=5.0, pan_rate_px=2.0, seed=seed)
        _, results = track(seq.frames, loose_box(seq.centres[0]), seq.homographies)
        for k, r in enumerate(results[1:], start=1):
            assert r.state == TrackState.TRACKING
            z.extend([(r.u - seq.centres[k][0]) / r.sigma_px, (r.v - seq.centres[k][1]) / r.sigma_px])
    z = np.array(z)
    rms = float(np.sqrt(np.mean(z ** 2)))
    assert 0.6 < rms < 1.5, f"normalised error RMS {rms:.2f}"
    inside = float(np.mean(np.abs(z) < 2.0))  # 95.4 % for a Gaussian
    assert 0.85 < inside <= 1.0


def test_ego_motion_homography_carries_the_track_while_the_unit_pans():
    seq = make_sequence(n_frames=31, target_px=3.0, cnr=6.0, pan_rate_px=8.0, seed=1)
    tracker, results = track(seq.frames[:30], loose_box(seq.centres[0]), seq.homographies)
    assert all(r.state == TrackState.TRACKING for r in results)
    assert max(centre_err(r, c) for r, c in zip(results, seq.centres)) < 1.0
    # the motion model alone (no image) predicts the next frame through the homography:
    # the background moves 8 px a frame, the target itself under 1 px
    u, v = tracker.predict(seq.homographies[30])
    assert np.hypot(u - seq.centres[30][0], v - seq.centres[30][1]) < 1.0
    assert tracker.last.frame == 29  # predict() left the state alone
    u0, v0 = tracker.predict()  # without the homography it misses by the pan
    assert np.hypot(u0 - seq.centres[30][0], v0 - seq.centres[30][1]) > 6.0


# ---------------------------------------------------------------------- bad input
def test_bad_input_is_refused_with_a_reason():
    img = np.full((100, 120), 120, np.uint8)
    img[40:44, 50:54] = 60
    t = LongTermTracker()
    with pytest.raises(VisionError, match="before init"):
        t.update(img)
    with pytest.raises(VisionError, match="outside the 120x100 frame"):
        t.init(img, (110.0, 40.0, 20.0, 10.0))
    with pytest.raises(VisionError, match="positive width"):
        t.init(img, (10.0, 40.0, 0.0, 10.0))
    with pytest.raises(VisionError, match="four numbers"):
        t.init(img, "a box")
    with pytest.raises(VisionError, match="blank"):
        t.init(np.full((100, 120), 7, np.uint8), (10.0, 10.0, 10.0, 10.0))
    with pytest.raises(VisionError, match="empty"):
        t.init(np.zeros((0, 0), np.uint8), (0.0, 0.0, 1.0, 1.0))
    with pytest.raises(VisionError, match="dtype"):
        t.init(img.astype(np.float64), (45.0, 35.0, 14.0, 14.0))
    t.init(img, (45.0, 35.0, 14.0, 14.0))
    with pytest.raises(VisionError, match="frame size changed"):
        t.update(np.full((50, 60), 120, np.uint8))
    with pytest.raises(VisionError, match="3x3"):
        t.update(img, homography=np.eye(2))
    with pytest.raises(VisionError, match="search_region"):
        t.search_region = (0, 0, -5, 5)
    with pytest.raises(VisionError, match="AppearanceModel"):
        LongTermTracker.from_appearance(b"bytes")  # type: ignore[arg-type]
    with pytest.raises(VisionError, match="lk_window must be odd"):
        TrackerConfig(lk_window=8)
    with pytest.raises(VisionError, match="gate_sigmas must be positive"):
        TrackerConfig(gate_sigmas=-1.0)
    with pytest.raises(VisionError, match="point_background_frames must be at least 3"):
        TrackerConfig(point_background_frames=2)
    TrackerConfig(point_history_frames=0)  # 0 turns the sky behind a point target off


def test_a_point_target_handed_over_is_found_inside_the_search_region():
    seq = make_sequence(n_frames=12, target_px=3.0, cnr=6.0, seed=1)
    source, _ = track(seq.frames[:5], loose_box(seq.centres[0]))
    model = source.appearance()
    tracker = LongTermTracker.from_appearance(model)
    assert tracker.point_mode and tracker.state == TrackState.LOST
    u, v = seq.centres[6]
    tracker.search_region = (u - 20.0, v - 15.0, 40.0, 30.0)  # where another station's bearing points
    r = tracker.update(seq.frames[6])
    assert r.state == TrackState.REACQUIRED and centre_err(r, seq.centres[6]) < 1.0
    for k in range(7, 12):
        r = tracker.update(seq.frames[k])
        assert r.state == TrackState.TRACKING and centre_err(r, seq.centres[k]) < 1.0
