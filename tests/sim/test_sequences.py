"""Simulated sequences: the stated contrast-to-noise ratio is what lands in the pixels, the
truth is where the engine projects the target, the homographies are the PTU's rotation,
occlusion hides the target, the cloud-edge option puts its path across a cloud edge.

The CNR is measured independently of the generator's own bookkeeping: the signal as the
difference of frames rendered with and without the target (same noise draw), the noise
as the temporal deviation of the sky in frames without it.
"""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from ols_app.engine.kinematics import world_to_pixel
from ols_app.engine.vision.egomotion import warp_points
from ols_app.errors import ConfigError
from ols_app.sim.sequences import SkyScene, TargetSpec, make_sequence, sequence_camera

W, H = 320, 240


def _with_and_without(spec: TargetSpec, n: int, **kw):
    with_t = SkyScene([spec], n_frames=n, width=W, height=H, **kw)
    without = SkyScene([], n_frames=n, width=W, height=H, **kw)
    return with_t, without


@pytest.mark.parametrize("diameter, cnr", [(1.0, 3.0), (2.0, 5.0), (6.0, 8.0)])
def test_peak_contrast_over_noise_is_the_stated_cnr(diameter, cnr):
    spec = TargetSpec((160.3, 120.6), (0.0, 0.0), diameter, cnr, polarity=-1)
    n = 40
    a, b = _with_and_without(spec, n, clouds=False)
    diff = np.zeros((H, W))
    sky = []
    for k in range(n):
        fa, fb = a.render(k).astype(float), b.render(k).astype(float)
        diff += fb - fa  # dark target: positive difference
        sky.append(fb[20:100, 20:300])
    diff /= n
    # noise: temporal deviation of the target-free sky (its mean over frames removed)
    sky = np.array(sky)
    sigma = float(np.sqrt(np.mean((sky - sky.mean(axis=0)) ** 2)) * math.sqrt(n / (n - 1)))
    measured = float(diff.max()) / sigma
    assert measured == pytest.approx(cnr, rel=0.06)
    # and the generator's own record of the noise deviation agrees with the measured one
    assert float(np.nanmean(a.truths[0].noise_sigma)) == pytest.approx(sigma, rel=0.05)


def test_target_signal_is_centred_on_the_engine_projection():
    spec = TargetSpec((150.37, 101.81), (0.6, -0.25), 3.0, 10.0, polarity=1)
    n = 12
    a, b = _with_and_without(spec, n, clouds=True, pan_rate_px=1.5)
    truth = a.truths[0]
    for k in (0, 5, 11):
        d = a.render(k).astype(float) - b.render(k).astype(float)
        expected = world_to_pixel(a.geometry, a.camera, a.pans[k], a.tilts[k], truth.positions[k])
        assert np.allclose(expected, truth.centres[k], atol=1e-9)
        u, v = np.round(expected).astype(int)
        win = d[v - 6:v + 7, u - 6:u + 7]
        yy, xx = np.mgrid[v - 6:v + 7, u - 6:u + 7]
        c = np.array([(win * xx).sum(), (win * yy).sum()]) / win.sum()
        assert np.hypot(*(c - expected)) < 0.05  # rounding to whole DN only


def test_homographies_carry_sky_points_between_frames():
    seq = make_sequence(n_frames=6, width=W, height=H, pan_rate_px=2.0, tilt_rate_px=0.5, seed=3)
    assert seq.homographies[0] is None
    far = np.array([[0.3, 5000.0, 2200.0], [-800.0, 4000.0, 1900.0], [600.0, 6000.0, 2500.0]])
    for k in range(1, 6):
        prev = world_to_pixel(seq.geometry, seq.camera, seq.pans[k - 1], seq.tilts[k - 1], far)
        cur = world_to_pixel(seq.geometry, seq.camera, seq.pans[k], seq.tilts[k], far)
        assert np.allclose(warp_points(seq.homographies[k], prev), cur, atol=1e-6)
    # the background moves by about pan_rate_px per frame at the centre
    c = np.array([(W - 1) / 2, (H - 1) / 2])
    step = warp_points(seq.homographies[3], c) - c
    assert step[0] == pytest.approx(-2.0, abs=0.1)


def test_occlusion_hides_the_target_and_says_so():
    seq = make_sequence(n_frames=10, width=W, height=H, target_px=4.0, cnr=8.0, occlusion=(3, 5), seed=2)
    ref = make_sequence(n_frames=10, width=W, height=H, target_px=4.0, cnr=8.0, seed=2)
    free = SkyScene([], n_frames=10, width=W, height=H, seed=2).sequence()
    for k in range(10):
        hidden = 3 <= k <= 5
        assert (seq.boxes[k] is None) == hidden
        assert seq.visible[k] == (not hidden)
        same_as_free = np.array_equal(seq.frames[k], free.frames[k])
        assert same_as_free == hidden
        assert np.array_equal(seq.frames[k], ref.frames[k]) == (not hidden)
    x, y, w, h = seq.boxes[0]
    assert (x + w / 2, y + h / 2) == pytest.approx(tuple(seq.centres[0]))
    assert w == h == 4.0


def test_cloud_edge_distractor_lies_on_the_path_at_a_strong_edge():
    n = 30
    seq = make_sequence(n_frames=n, width=W, height=H, target_px=3.0, cnr=6.0, cloud_edge_distractor=True,
                        seed=4, velocity_px=(0.7, 0.2))
    assert seq.distractor is not None
    mid = n // 2
    # the target passes the edge halfway (still camera: frame 0 coordinates hold)
    assert np.hypot(*(seq.centres[mid] - np.array(seq.distractor))) < 1.0
    free = SkyScene([], n_frames=1, width=W, height=H, cloud_cover=0.5, seed=4)
    bg = cv2.GaussianBlur(free.background(0), (0, 0), 1.5)
    gx, gy = cv2.Sobel(bg, cv2.CV_32F, 1, 0), cv2.Sobel(bg, cv2.CV_32F, 0, 1)
    mag = cv2.magnitude(gx, gy)
    u, v = np.round(seq.distractor).astype(int)
    assert mag[v - 2:v + 3, u - 2:u + 3].max() > 4.0 * np.median(mag)


def test_same_seed_same_frames_and_camera_keeps_the_field_of_view():
    a = make_sequence(n_frames=3, width=W, height=H, seed=9)
    b = make_sequence(n_frames=3, width=W, height=H, seed=9)
    assert all(np.array_equal(x, y) for x, y in zip(a.frames, b.frames))
    assert a.frames[0].dtype == np.uint8 and a.frames[0].shape == (H, W)
    big, small = sequence_camera(1280, 960), sequence_camera(320, 240)
    assert big.field_of_view()[0] == pytest.approx(small.field_of_view()[0], rel=1e-3)


def test_the_sky_can_be_rendered_at_the_cameras_own_resolution():
    """Half resolution by default (cheap); 1.0 renders the background as large as the
    image."""
    half = SkyScene([], n_frames=2, width=W, height=H, seed=4)
    full = SkyScene([], n_frames=2, width=W, height=H, seed=4, background_scale=1.0)
    assert half.renderer.background.render(np.eye(3), np.zeros(3), 0.0).shape == (H // 2, W // 2)
    assert full.renderer.background.render(np.eye(3), np.zeros(3), 0.0).shape == (H, W)
    a, b = half.render(1).astype(float), full.render(1).astype(float)
    assert a.shape == b.shape == (H, W) and abs(a.mean() - b.mean()) < 2.0  # the same sky
    with pytest.raises(ConfigError, match="background_scale"):
        SkyScene([], n_frames=2, width=W, height=H, background_scale=2.0)


def test_bad_input_is_refused_with_its_name():
    with pytest.raises(ConfigError, match="cnr"):
        TargetSpec((10.0, 10.0), cnr=-1.0)
    with pytest.raises(ConfigError, match="polarity"):
        TargetSpec((10.0, 10.0), polarity=0)
    with pytest.raises(ConfigError, match="hidden"):
        TargetSpec((10.0, 10.0), hidden=(5, 2))
    with pytest.raises(ConfigError, match="diameter_px"):
        TargetSpec((10.0, 10.0), diameter_px=0.0)
    with pytest.raises(ConfigError, match="n_frames"):
        make_sequence(n_frames=0, width=W, height=H)
    with pytest.raises(ConfigError, match="start_px"):
        make_sequence(n_frames=2, width=W, height=H, start_px=(1.0,))
    with pytest.raises(ConfigError, match="targets"):
        SkyScene(["not a spec"], n_frames=2, width=W, height=H)  # type: ignore[list-item]
    with pytest.raises(ConfigError, match="frame index"):
        SkyScene([], n_frames=2, width=W, height=H).render(2)
