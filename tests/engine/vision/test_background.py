"""The per-pixel sky model: the deviation it learns is the noise the frames have (also
locally), the mean follows the view when the PTU turns (warped by the homography), new
pixels are not searched until they have a history, a held target is not absorbed, and a
stream that changes size or gets a bad homography is refused."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from ols_app.engine.vision.background import FILTER_VARIANCE_GAIN, SkyBackground, spatial_maps
from ols_app.engine.vision.errors import VisionError

H, W = 240, 320


def _noise(rng, sigma, base=140.0, shape=(H, W)):
    return np.clip(np.round(base + rng.normal(0.0, sigma, shape)), 0, 255).astype(np.uint8)


def _run(bg, frames, homographies=None, hold=(), exclude=()):
    out = []
    for k, f in enumerate(frames):
        bg.begin(f, None if homographies is None else homographies[k])
        if bg.ready:
            out.append(bg.significance(f))
        bg.update(f, hold, exclude)
    return out


def test_learnt_deviation_is_the_frames_noise_and_local():
    rng = np.random.default_rng(1)
    sigma = np.full((H, W), 2.0)
    sigma[:, W // 2:] = 4.0  # the right half twice as noisy
    frames = [np.clip(np.round(140.0 + rng.normal(0.0, 1.0, (H, W)) * sigma), 0, 255).astype(np.uint8)
              for _ in range(60)]
    bg = SkyBackground(min_age_frames=12)
    _run(bg, frames)
    # per pixel, rounding to whole DN included
    left = np.median([bg.pixel_sigma(u, v) for u in range(20, 140, 8) for v in range(20, 220, 8)])
    right = np.median([bg.pixel_sigma(u, v) for u in range(180, 300, 8) for v in range(20, 220, 8)])
    assert left == pytest.approx(math.sqrt(2.0**2 + 1 / 12), rel=0.08)
    assert right == pytest.approx(math.sqrt(4.0**2 + 1 / 12), rel=0.08)
    # the significance of a fresh noise frame is a unit-variance quantity on both halves
    f = np.clip(np.round(140.0 + rng.normal(0.0, 1.0, (H, W)) * sigma), 0, 255).astype(np.uint8)
    bg.begin(f)
    _, _, z2 = bg.significance(f)
    inner = z2[8:-8, 8:-8]
    assert float(inner[:, : W // 2 - 16].mean()) == pytest.approx(1.0, abs=0.2)
    assert float(inner[:, W // 2 + 16:].mean()) == pytest.approx(1.0, abs=0.2)


def _sky_pattern(rng, shape):
    """A smooth random sky (clouds of a few tens of px) in DN."""
    field = cv2.GaussianBlur(rng.normal(0.0, 1.0, shape).astype(np.float32), (0, 0), 6.0)
    return 140.0 + 30.0 * field / field.std()


def test_mean_follows_the_view_when_the_ptu_turns():
    rng = np.random.default_rng(2)
    big = _sky_pattern(rng, (H + 100, W + 200))
    step = np.array([2.0, 1.0])  # the view moves right/down: content moves left/up
    frames, hs = [], []
    for k in range(40):
        x0, y0 = int(step[0] * k), int(step[1] * k)
        frames.append(np.clip(np.round(big[y0:y0 + H, x0:x0 + W] + rng.normal(0, 2.0, (H, W))), 0, 255)
                      .astype(np.uint8))
        hs.append(None if k == 0 else np.array([[1.0, 0, -step[0]], [0, 1.0, -step[1]], [0, 0, 1.0]]))
    warped = _run(SkyBackground(min_age_frames=12), frames, hs)
    still = _run(SkyBackground(min_age_frames=12), frames, None)
    r_w = warped[-1][0][20:-60, 20:-60]  # away from the strips that entered the view
    r_s = still[-1][0][20:-60, 20:-60]
    assert float(r_w.std()) < 3.0  # the noise (2 DN) and a little resampling blur
    assert float(r_s.std()) > 3.0 * float(r_w.std())


def test_pixels_entering_the_view_are_searched_only_once_they_have_a_history():
    rng = np.random.default_rng(3)
    big = _sky_pattern(rng, (H, W + 300))
    bg = SkyBackground(min_age_frames=12, moving_window_frames=10)
    shift = 4.0
    for k in range(30):
        x0 = int(shift * k)
        f = np.clip(np.round(big[:, x0:x0 + W] + rng.normal(0, 2.0, (H, W))), 0, 255).astype(np.uint8)
        bg.begin(f, None if k == 0 else np.array([[1.0, 0, -shift], [0, 1.0, 0], [0, 0, 1.0]]))
        if bg.ready:
            bg.significance(f)
        bg.update(f)
    # the strip that entered over the last 12 frames (48 px at the right edge) is not
    # searchable yet, the middle is
    assert not bg.searchable(W - 3, H / 2)
    assert not bg.searchable(W - 30, H / 2)
    assert bg.searchable(W / 2, H / 2)
    assert bg.searchable(W - 80, H / 2)


def test_a_held_target_is_not_absorbed():
    rng = np.random.default_rng(4)
    frames = []
    for _ in range(70):
        f = _noise(rng, 2.0).astype(np.float32)
        f[118:123, 158:163] -= 25.0  # a still, dark 5 px target
        frames.append(np.clip(np.round(f), 0, 255).astype(np.uint8))
    box = (156, 116, 165, 125)
    held = _run(SkyBackground(min_age_frames=12, window_frames=30), frames, hold=[box], exclude=[box])
    free = _run(SkyBackground(min_age_frames=12, window_frames=30), frames)
    # the median start contains it either way; in-painted by the caller or not, the held
    # mean does not learn further while the free one keeps it: compare against a model
    # that was told to redraw it once
    bg = SkyBackground(min_age_frames=12, window_frames=30)
    rf_peak = []
    for k, f in enumerate(frames):
        bg.begin(f)
        if bg.ready:
            _, rf, _ = bg.significance(f)
            rf_peak.append(float(rf[118:123, 158:163].min()))
        paint = [(*box, -1.0)] if k == 12 else []
        bg.update(f, hold=[box] if k >= 12 else [], exclude=[box], inpaint=paint)
    assert rf_peak[3] < -15.0  # redrawn: the target stands out
    # and is still there 55 frames later: the held mean learns at hold_factor (0.1) of the
    # window's rate, so it has faded by 1 - (1 - 0.1 / 30)^55 (17 %); a few % more for the
    # residual's smooth part, taken out over blocks the target shares
    fade = 1.0 - (1.0 - 0.1 / 30.0) ** (len(rf_peak) - 4)
    assert rf_peak[-1] < (1.0 - fade - 0.06) * rf_peak[3]
    # the free model keeps the target in its mean: nothing to see
    assert float(free[-1][1][118:123, 158:163].min()) > -6.0
    assert len(held) == len(free)


def test_spatial_maps_background_follows_a_gradient_beside_an_edge():
    rng = np.random.default_rng(5)
    yy, xx = np.mgrid[0:120, 0:160].astype(np.float32)
    img = 90.0 - 3.0 * yy / 4.0 + rng.normal(0, 1.5, (120, 160))  # a steep sky gradient
    img[70:, :] = 200.0  # a bright horizon band below
    img[64:66, 80:82] += 25.0  # a small bright target 4 px above it
    r, rf, z2, var = spatial_maps(img.astype(np.float32), 0.1)
    # away from the band the significance is plain noise
    assert float(np.median(z2[10:50, 30:130])) == pytest.approx(0.455, abs=0.15)
    # the target's residual is its contrast, not the band's
    assert 15.0 < float(r[64:66, 80:82].mean()) < 35.0


def test_stream_changes_and_bad_homographies_are_refused():
    rng = np.random.default_rng(6)
    bg = SkyBackground()
    bg.begin(_noise(rng, 2.0))
    bg.update(_noise(rng, 2.0))
    with pytest.raises(VisionError, match="size changed"):
        bg.begin(_noise(rng, 2.0, shape=(H, W + 2)))
    with pytest.raises(VisionError, match="dtype"):
        bg.begin(np.zeros((H, W), np.uint16))
    with pytest.raises(VisionError, match="homography"):
        bg.begin(_noise(rng, 2.0), np.array([[1, 0, np.nan], [0, 1, 0], [0, 0, 1]]))
    with pytest.raises(VisionError, match="window_frames"):
        SkyBackground(window_frames=0)
    with pytest.raises(VisionError, match="hold_factor"):
        SkyBackground(hold_factor=2.0)
    bg.reset()
    bg.begin(_noise(rng, 2.0, shape=(H, W + 2)))  # a new stream may have another size
    assert FILTER_VARIANCE_GAIN == pytest.approx(0.140625)


def test_texture_is_found_at_a_cloud_edge_and_not_on_noisy_clear_sky():
    rng = np.random.default_rng(8)
    sky = np.linspace(130.0, 150.0, W)[None, :] * np.ones((H, 1))  # a smooth gradient
    cloud = sky.copy()
    cloud[:, W // 2:] += 12.0  # a cloud's edge down the middle, 12 DN (about 6 sigma)
    frames = [np.clip(np.round(cloud + rng.normal(0.0, 2.0, (H, W))), 0, 255).astype(np.uint8)
              for _ in range(40)]
    bg = SkyBackground(min_age_frames=12)
    _run(bg, frames)
    clear = [bg.textured(u, v) for u in range(20, W // 2 - 30, 7) for v in range(20, H - 20, 7)]
    edge = [bg.textured(W / 2 + du, v) for du in (-6.0, 0.0, 6.0) for v in range(20, H - 20, 11)]
    assert np.mean(clear) < 0.02  # noise alone is not structure
    assert all(edge)
