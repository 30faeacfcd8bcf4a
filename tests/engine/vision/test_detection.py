"""The sky detector on simulated sequences (truth from the renderer's projection) and on
the labelled drone clips: targets found where they are with an honest centroid sigma,
ego-motion compensated while the PTU pans, no false alarms from clouds, flicker and
single-frame spikes rejected by the temporal confirmation, and bad input refused."""
from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import pytest

from ols_app.engine.kinematics import pixel_to_world_ray
from ols_app.engine.vision.clouddrift import horizon_line
from ols_app.engine.vision.detection import Detection, DetectorConfig, SkyDetector, detect_blobs
from ols_app.engine.vision.errors import VisionError
from ols_app.engine.vision.image import as_gray
from ols_app.engine.vision.skymask import sky_mask
from ols_app.sim.sequences import SkyScene, TargetSpec, make_sequence

CLIPS = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "drone-clips"
W, H = 480, 360
WARMUP = 16  # the model starts after 12 frames; 3 more to confirm


def _run(seq, det=None, mask=None):
    det = det or SkyDetector()
    return [det.update(f, h, mask) for f, h in zip(seq.frames, seq.homographies)]


def _nearest(dets, c):
    if not dets:
        return None, np.inf
    d = [np.hypot(x.u - c[0], x.v - c[1]) for x in dets]
    i = int(np.argmin(d))
    return dets[i], d[i]


def test_finds_the_target_where_it_is_with_an_honest_sigma():
    found, z, vel = 0, [], []
    frames = 0
    for seed, (size, cnr) in enumerate(((2.0, 6.0), (3.0, 5.0), (2.5, 8.0))):
        seq = make_sequence(n_frames=60, width=W, height=H, target_px=size, cnr=cnr, clouds=False,
                            seed=seed + 10, velocity_px=(0.7, -0.3))
        out = _run(seq)
        for k in range(WARMUP, 60):
            frames += 1
            d, dist = _nearest(out[k], seq.centres[k])
            if dist < 2.0:
                found += 1
                z += [(d.u - seq.centres[k][0]) / d.sigma_px, (d.v - seq.centres[k][1]) / d.sigma_px]
                assert d.contrast < 0.0  # a dark target
                assert d.score > 4.5 and d.hits >= 3
                assert 1.0 < d.size_px < 6.0
                vel.append(d.velocity)
    assert found / frames > 0.95
    # its image motion, px/frame, as the sequence moves it
    assert np.allclose(np.median(np.array(vel), axis=0), (0.7, -0.3), atol=0.05)
    z = np.array(z)
    # normalised errors per axis: unit variance if sigma_px is honest (chi2 with N dof)
    assert 0.6 < float(np.mean(z * z)) < 1.6
    assert abs(float(np.mean(z))) < 0.3


def test_positions_hold_while_the_camera_pans_and_clouds_give_no_false_alarm():
    seq = make_sequence(n_frames=70, width=W, height=H, target_px=3.0, cnr=7.0, clouds=True, pan_rate_px=2.0,
                        velocity_px=(2.6, 0.3), seed=21, cloud_cover=0.5)
    out = _run(seq)
    found = 0
    for k in range(WARMUP, 70):
        d, dist = _nearest(out[k], seq.centres[k])
        found += dist < 1.5
        # nothing else is confirmed: no false alarm from the moving background
        assert all(np.hypot(x.u - seq.centres[k][0], x.v - seq.centres[k][1]) < 4.0 for x in out[k])
    # (the first frames after the model starts may miss it: see the bench)
    assert found / (70 - WARMUP) > 0.75


@pytest.mark.parametrize("pan, seed, drift", [(0.0, 31, False), (0.0, 32, False), (2.0, 31, False),
                                              (2.0, 33, False), (0.0, 31, True), (0.0, 34, True),
                                              (2.0, 33, True), (1.0, 35, True)])
def test_drifting_clouds_alone_raise_no_alarm(pan, seed, drift):
    """Without the horizon line the background lags behind the clouds; with it, it
    follows their drift: neither confirms cloud texture."""
    scene = SkyScene([], n_frames=90, width=W, height=H, cloud_cover=0.55, pan_rate_px=pan, seed=seed)
    det = SkyDetector()
    confirmed = 0
    for k in range(90):
        horizon = horizon_line(scene.camera, scene.poses[k]) if drift else None
        confirmed += len(det.update(scene.render(k), scene.homographies[k], horizon=horizon))
    assert confirmed == 0


def _cloud_near(scene: SkyScene, k: int, uv, radius: float = 8.0) -> bool:
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    pts = np.vstack([uv, np.asarray(uv) + radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)])
    origin, dirs = pixel_to_world_ray(scene.geometry, scene.camera, scene.pans[k], scene.tilts[k], pts)
    return any(scene.renderer.background.cloud_opacity(d, origin[0], float(scene.times[k])) > 0.02 for d in dirs)


def test_small_targets_in_front_of_drifting_clouds_are_found_when_the_background_follows_them():
    """2 px targets at a contrast-to-noise ratio of 5 crossing a half-clouded sky whose
    clouds drift at a few tenths of a pixel a frame, the camera still (as in a station's
    stare): against a background that follows the drift (the horizon line given) they
    are found in most frames near a cloud too. A background that lags behind the clouds
    judges them against the cloud texture: 32 % of these frames."""
    pan = 0.0
    rng = np.random.default_rng(41)
    specs = []
    for i in range(8):
        ang = rng.uniform(0, 2 * np.pi)
        speed = rng.uniform(0.4, 1.0)
        start = (60.0 + 50.0 * i, rng.uniform(60.0, H - 60.0))
        specs.append(TargetSpec(start, (pan + speed * np.cos(ang), speed * np.sin(ang)), 2.0, 5.0, -1,
                                range_m=2000.0))
    n = 90
    scene = SkyScene(specs, n_frames=n, width=W, height=H, cloud_cover=0.5, cloud_drift=(8.0, 3.0),
                     pan_rate_px=pan, seed=42)
    det = SkyDetector()
    hits = frames = false = 0
    for k in range(n):
        dets = det.update(scene.render(k), scene.homographies[k], horizon=horizon_line(scene.camera, scene.poses[k]))
        if k < 20:
            continue
        for tr in scene.truths:
            c = tr.centres[k]
            if not (30 <= c[0] < W - 30 and 30 <= c[1] < H - 30) or not _cloud_near(scene, k, c):
                continue
            frames += 1
            hits += any(np.hypot(d.u - c[0], d.v - c[1]) <= 2.5 for d in dets)
        false += sum(all(np.hypot(d.u - tr.centres[k][0], d.v - tr.centres[k][1]) > 4.0 for tr in scene.truths)
                     for d in dets)
    assert frames > 150  # the targets spend much of the run near clouds
    assert hits / frames > 0.7, f"found in {hits} of {frames} frames near a cloud"
    assert false == 0


def test_flicker_and_single_frame_spikes_are_not_confirmed_a_steady_target_is():
    rng = np.random.default_rng(7)
    det = SkyDetector()
    spot = np.zeros((7, 7))
    spot[2:5, 2:5] = -30.0
    steady = []
    for k in range(50):
        f = 140.0 + rng.normal(0.0, 2.0, (H, W))
        # a blinking light: on every other frame at one place
        if k % 2 == 0:
            f[100:107, 100:107] += spot
        # spikes: five 3x3 blobs at random places, one frame each
        for _ in range(5):
            x, y = rng.integers(20, W - 27), rng.integers(20, H - 27)
            f[y:y + 7, x:x + 7] += spot
        # a steady target moving 0.8 px/frame
        x = 200.0 + 0.8 * k
        xi = int(x)
        f[250:257, xi:xi + 7] += spot
        out = det.update(np.clip(np.round(f), 0, 255).astype(np.uint8))
        if k >= WARMUP:
            steady.append(any(abs(d.v - 253.0) < 1.5 and abs(d.u - (xi + 3.0)) < 1.5 for d in out))
            # only the steady target is ever confirmed
            assert all(abs(d.v - 253.0) < 2.0 for d in out), [(d.u, d.v) for d in out]
    assert np.mean(steady) > 0.95
    assert det.candidates  # the unconfirmed are still visible as candidates


def test_detect_blobs_finds_every_size_and_honours_region_and_polarity():
    specs = [TargetSpec((60.0 + 90.0 * i + 0.3, 120.0 + 0.6 * i), (0.0, 0.0), d, 10.0, polarity=-1)
             for i, d in enumerate((1.0, 2.0, 3.0, 5.0, 10.0))]
    scene = SkyScene(specs, n_frames=1, width=W, height=H, clouds=False, seed=3)
    img = scene.render(0)
    dets = detect_blobs(img, k_sigma=5.0)
    sizes = []
    for tr in scene.truths:
        d, dist = _nearest(dets, tr.centres[0])
        assert dist < max(0.5, 4 * d.sigma_px), (tr.spec.diameter_px, dist)
        assert d.contrast < 0
        sizes.append(d.size_px)
    assert sizes == sorted(sizes) and sizes[-1] > 8.0
    c = scene.truths[2].centres[0]
    only = detect_blobs(img, k_sigma=5.0, region=(c[0] - 10, c[1] - 10, 20, 20))
    assert len(only) == 1 and np.hypot(only[0].u - c[0], only[0].v - c[1]) < 0.5
    assert detect_blobs(img, k_sigma=5.0, region=(c[0] - 10, c[1] - 10, 20, 20), polarity=1) == []
    assert isinstance(only[0], Detection)


@pytest.mark.skipif(not CLIPS.is_dir(), reason="drone clips not available")
@pytest.mark.parametrize("clip, frames", [("IR_DRONE_151", 301), ("V_DRONE_105", 210)])
def test_finds_the_labelled_drone_in_the_clips(clip, frames):
    """IR_DRONE_151: a faint, almost still drone just above the horizon of a compressed
    thermal video (the detector loses it for a while after it moves off the place where
    it was found still); V_DRONE_105: a small drone on blue sky over a treeline."""
    boxes = {}
    with open(CLIPS / f"{clip}.csv") as fh:
        for row in csv.DictReader(fh):
            # MATLAB 1-based labels: x_ours = x_label - 1
            boxes[int(row["frame"])] = (float(row["x"]) - 1, float(row["y"]) - 1, float(row["w"]), float(row["h"]))
    cap = cv2.VideoCapture(str(CLIPS / f"{clip}.mp4"))
    det = SkyDetector()
    found = n = k = 0
    mask = None
    while k < frames:  # the visible clip's first seven seconds keep the test short
        ok, frame = cap.read()
        if not ok:
            break
        gray = as_gray(frame)
        if mask is None:
            mask = sky_mask(gray)
        out = det.update(gray, mask=mask)
        if k >= 30:
            x, y, w, h = boxes[k]
            n += 1
            found += any(x - 2 <= d.u <= x + w + 2 and y - 2 <= d.v <= y + h + 2 for d in out)
        k += 1
    cap.release()
    assert n == frames - 30
    assert found / n > 0.75


def test_bad_input_is_refused_with_a_clear_error():
    det = SkyDetector()
    with pytest.raises(VisionError, match="empty"):
        det.update(np.zeros((0, 10), np.uint8))
    with pytest.raises(VisionError, match="dtype"):
        det.update(np.zeros((20, 20), np.float64))
    with pytest.raises(VisionError, match="shape"):
        det.update(np.zeros((20, 20, 2), np.uint8))
    with pytest.raises(VisionError, match="numpy array"):
        det.update([[1, 2], [3, 4]])
    det.update(np.full((40, 60), 100, np.uint8))
    with pytest.raises(VisionError, match="size changed"):
        det.update(np.full((40, 61), 100, np.uint8))
    with pytest.raises(VisionError, match="homography"):
        det.update(np.full((40, 60), 100, np.uint8), np.full((3, 3), np.nan))
    with pytest.raises(VisionError, match="mask"):
        det.update(np.full((40, 60), 100, np.uint8), mask=np.ones((40, 61), bool))
    with pytest.raises(VisionError, match="mask"):
        det.update(np.full((40, 60), 100, np.uint8), mask=np.ones((40, 60), np.uint8))
    det.reset()
    det.update(np.full((40, 61, 3), 100, np.uint8))  # a new stream, BGR: converted
    with pytest.raises(VisionError, match="k_sigma"):
        DetectorConfig(k_sigma=-1.0)
    with pytest.raises(VisionError, match="confirm_m"):
        DetectorConfig(confirm_m=5, confirm_n=4)
    with pytest.raises(VisionError, match="config"):
        SkyDetector("fast")  # type: ignore[arg-type]
    with pytest.raises(VisionError, match="region"):
        detect_blobs(np.full((40, 60), 100, np.uint8), region=(100, 100, 5, 5))
    with pytest.raises(VisionError, match="polarity"):
        detect_blobs(np.full((40, 60), 100, np.uint8), polarity=2)
