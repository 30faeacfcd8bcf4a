"""Rendered camera views: targets land where the engine projects them, occlusion, terrain,
noise statistics and determinism, bad input.

Expectations come from the engine (kinematics.world_to_pixel / pixel_to_world_ray) or from
the documented physics (flux = contrast x area, shot variance = signal / gain), never from
the renderer's own projection.
"""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from ols_app.engine.camera_model import CameraModel
from ols_app.engine.kinematics import (
    UnitGeometry,
    camera_pose,
    direction_to_local_azel,
    pixel_to_world_ray,
    world_to_pixel,
)
from ols_app.errors import ConfigError, GeometryError
from ols_app.sim.render import (
    LIGHT_REFERENCE_RANGE,
    SHAPE_MIN_PX,
    Box,
    Clouds,
    Environment,
    Noise,
    Renderer,
    SceneObject,
)

T0 = 1.7e9
PINHOLE = CameraModel.from_datasheet(1280, 960, 3.75e-6, 7e-3)
DISTORTED = CameraModel(
    width=1280, height=960, fx=1874.0, fy=1869.0, cx=652.3, cy=471.8,
    dist=(-0.12, 0.08, 0.0005, -0.0003, 0.0),
)
GEOM_A = UnitGeometry(
    position=np.array([120.0, -40.0, 3.5]), heading=math.radians(35.0),
    level_pitch=math.radians(0.7), level_roll=math.radians(-0.4),
    link_ground_azi=np.array([0.0, 0.0, 0.3]), link_azi_ele=np.array([0.05, 0.0, 0.12]),
    link_ele_cam=np.array([0.1, 0.02, 0.05]), link_cam_focus=np.array([0.06, 0.0, 0.0]),
    azimuth_offset=math.radians(0.5), roll_offset=math.radians(1.2),
    elevation_offset=math.radians(-0.3),
)
GEOM_B = UnitGeometry(
    position=np.array([-800.0, 600.0, 12.0]), heading=math.radians(250.0),
    level_pitch=math.radians(-1.1), level_roll=math.radians(0.9),
    link_ground_azi=np.array([0.02, -0.01, 0.25]), link_azi_ele=np.array([0.0, 0.04, 0.1]),
    link_ele_cam=np.array([0.08, 0.0, 0.06]), link_cam_focus=np.array([0.04, 0.01, 0.0]),
    azimuth_offset=math.radians(-0.8), roll_offset=math.radians(-2.0),
    elevation_offset=math.radians(0.6),
)
CLEAR = Environment(clouds=None)
CLOUDY = Environment(clouds=Clouds(cover=0.4), sun_direction=[0.3, -0.6, 0.5])


def target_at(geom, cam, pan, tilt, uv, rng):
    """World point at range rng (m) along the ray through pixel uv (engine's inverse chain)."""
    origin, direction = pixel_to_world_ray(geom, cam, pan, tilt, np.asarray(uv, float))
    return origin + rng * direction


def blob_centroid(img, guess, dark, half=5, search=4):
    """Intensity-weighted centroid of a blob near guess, background-subtracted in a small
    window: a plane fitted to the window's border, weights above 2.5 sigma of the border."""
    f = img.astype(float)
    sign = -1.0 if dark else 1.0
    gu, gv = int(round(guess[0])), int(round(guess[1]))
    area = f[gv - search - 1:gv + search + 2, gu - search - 1:gu + search + 2]
    sm = (area[:-2, :-2] + area[1:-1, :-2] + area[2:, :-2] + area[:-2, 1:-1] + area[1:-1, 1:-1]
          + area[2:, 1:-1] + area[:-2, 2:] + area[1:-1, 2:] + area[2:, 2:])
    pv, pu = np.unravel_index(np.argmax(sign * (sm - np.median(sm))), sm.shape)
    cu, cv = gu - search + pu, gv - search + pv
    win = f[cv - half:cv + half + 1, cu - half:cu + half + 1]
    yy, xx = np.mgrid[-half:half + 1, -half:half + 1]
    border = (np.abs(xx) == half) | (np.abs(yy) == half)
    a = np.stack([np.ones(border.sum()), xx[border], yy[border]], axis=1)
    coef, *_ = np.linalg.lstsq(a, win[border], rcond=None)
    plane = coef[0] + coef[1] * xx + coef[2] * yy
    resid = sign * (win - plane)
    sigma = np.std(resid[border])
    w = np.clip(resid - 2.5 * sigma, 0.0, None)
    assert w.sum() > 0, "no blob found"
    return np.array([cu + (w * xx).sum() / w.sum(), cv + (w * yy).sum() / w.sum()])


# ---------------------------------------------------------------------- projection
@pytest.mark.parametrize("geom, cam", [(GEOM_A, PINHOLE), (GEOM_B, DISTORTED)], ids=["A-pinhole", "B-distorted"])
@pytest.mark.parametrize("env", [CLEAR, CLOUDY], ids=["clear", "cloudy"])
def test_target_centroid_is_where_the_engine_projects(geom, cam, env):
    """Every target is drawn where the engine projects it.

    Noise-free (frame with minus frame without the target, same noise draw): a drone as a
    sub-pixel spot (2.9 px span) and resolved (8 px), within 0.1 px, clouds or not. With
    the default noise against a clear sky, the background-subtracted centroid of the
    resolved drone and of a sub-pixel light within 0.3 px. (A daylight drone spot of
    2.9 px carries only ~100-200 DN px² against ~2.5 DN of noise per pixel: its centroid
    scatters by ~0.1 px per axis, so 1 % of them land beyond 0.3 px whatever the
    renderer does; cloud edges in the window would bias a plane-fit background.)
    """
    renderer = Renderer(cam, env)
    clean = Renderer(cam, env, Noise(read_noise_dn=1.0, shot=False))  # noise dithers the rounding
    poses = [(0.0, 0.35), (0.6, 0.5), (-1.2, 0.45), (2.5, 0.8)]  # the whole image is sky
    pixels = [(230.4, 170.7), (1050.2, 790.6), (640.0, 480.0), (320.8, 700.3), (980.6, 210.1)]
    noisy, exact = [], []
    frame = 0
    for pan, tilt in poses:
        pose = camera_pose(geom, pan, tilt)
        for i, uv in enumerate(pixels):
            t = T0 + frame / 30
            frame += 1
            spot = SceneObject(target_at(geom, cam, pan, tilt, uv, 385.0), 0.6, -150.0, "drone",
                               velocity=[3.0, -2.0, 0.5], id=i)
            drone = SceneObject(target_at(geom, cam, pan, tilt, uv, 140.0), 0.6, -150.0, "drone",
                                velocity=[3.0, -2.0, 0.5], id=i)
            light = SceneObject(target_at(geom, cam, pan, tilt, uv, 1000.0), 0.05, 80.0, "led", id=i)
            for obj, half in ((spot, 3), (drone, 8)):
                expected = world_to_pixel(geom, cam, pan, tilt, obj.position)
                d = clean.render(pose, t, [], frame_index=frame).astype(float) - clean.render(
                    pose, t, [obj], frame_index=frame)
                u, v = np.round(expected).astype(int)
                w = d[v - half - 2:v + half + 3, u - half - 2:u + half + 3]
                yy, xx = np.mgrid[-half - 2:half + 3, -half - 2:half + 3]
                c = np.array([(w * xx).sum(), (w * yy).sum()]) / w.sum() + (u, v)
                exact.append(np.linalg.norm(c - expected))
            if env is CLEAR:
                for obj, half, dark in ((drone, 8, True), (light, 3, False)):
                    expected = world_to_pixel(geom, cam, pan, tilt, obj.position)
                    img = renderer.render(pose, t, [obj], frame_index=frame)
                    got = blob_centroid(img, expected, dark=dark, half=half, search=3)
                    noisy.append(np.linalg.norm(got - expected))
    # exact but for rounding a faint blob to whole DN (and, for the silhouette, sampling
    # its thin parts at 1/16 px)
    assert max(exact) < 0.1, exact
    assert np.median(exact) < 0.04, exact
    if env is CLEAR:
        assert max(noisy) < 0.3, noisy
        assert np.median(noisy) < 0.12, noisy


def test_project_matches_engine():
    renderer = Renderer(DISTORTED, CLEAR)
    pts = np.array([[100.0, 900.0, 150.0], [-300.0, 500.0, 60.0], [800.0, -20.0, 5.0]])
    for pan, tilt in [(0.1, 0.1), (-2.0, 0.2)]:
        got = renderer.project(camera_pose(GEOM_B, pan, tilt), pts)
        np.testing.assert_allclose(got, world_to_pixel(GEOM_B, DISTORTED, pan, tilt, pts), atol=1e-9, equal_nan=True)


def test_scaled_renderer_projects_through_the_scaled_camera():
    renderer = Renderer(PINHOLE, CLEAR, scale=0.5)
    small = PINHOLE.scaled(0.5)
    pan, tilt = 0.3, 0.3
    pose = camera_pose(GEOM_A, pan, tilt)
    p = target_at(GEOM_A, PINHOLE, pan, tilt, (700.3, 400.6), 300.0)
    img = renderer.render(pose, T0, [SceneObject(p, 0.6, -150.0, "drone")])
    assert img.shape == (480, 640) and img.dtype == np.uint8
    expected = world_to_pixel(GEOM_A, small, pan, tilt, p)
    assert np.linalg.norm(blob_centroid(img, expected, dark=True) - expected) < 0.3


# ---------------------------------------------------------------------- target photometry
def _flux(renderer, pose, obj, frame=0, exposure_s=0.01, half=20):
    """Integrated contrast (DN px²) of obj: with-target minus without (same noise)."""
    with_ = renderer.render(pose, T0, [obj], frame_index=frame, exposure_s=exposure_s).astype(float)
    without = renderer.render(pose, T0, [], frame_index=frame, exposure_s=exposure_s).astype(float)
    uv = renderer.project(pose, obj.position)
    u, v = int(round(uv[0])), int(round(uv[1]))
    d = (with_ - without)[v - half:v + half + 1, u - half:u + half + 1]
    return d, uv - (u - half, v - half)


def test_flux_scales_with_projected_area_and_is_continuous_across_the_shape_threshold():
    dark_sky = Environment(clouds=None, sky_zenith=30.0, sky_horizon=40.0)
    renderer = Renderer(PINHOLE, dark_sky, noise=Noise(read_noise_dn=1.0, shot=False))
    pan, tilt = 0.2, 0.5
    pose = camera_pose(GEOM_A, pan, tilt)
    size = 0.6
    threshold = size * PINHOLE.fx / SHAPE_MIN_PX  # range at which it spans SHAPE_MIN_PX
    fluxes = {}
    for rng in (100.0, 200.0, 0.995 * threshold, 1.005 * threshold, 600.0):
        p = target_at(GEOM_A, PINHOLE, pan, tilt, (640.0, 480.0), rng)
        obj = SceneObject(p, size, 200.0, "drone", id="x")
        total = np.mean([_flux(renderer, pose, obj, frame=k)[0].sum() for k in range(4)])
        fluxes[rng] = total * rng**2  # contrast x area, and area ~ 1/range²
    values = np.array(list(fluxes.values()))
    # The same shape seen from the same direction: flux x range² is constant, across the
    # switch from silhouette to Gaussian spot too (rounding to whole DN adds a little noise).
    assert np.all(np.abs(values / values.mean() - 1.0) < 0.04), fluxes


def test_resolved_drone_spans_size_over_range():
    renderer = Renderer(PINHOLE, CLEAR, noise=Noise(read_noise_dn=1.0, shot=False))
    geom = UnitGeometry(position=np.zeros(3), heading=0.0)
    pose = camera_pose(geom, 0.0, math.radians(85.0))
    size, rng = 1.0, 60.0
    p = target_at(geom, PINHOLE, 0.0, math.radians(85.0), (640.0, 480.0), rng)
    d, _ = _flux(renderer, pose, SceneObject(p, size, -100.0, "drone", id="h"), half=40)
    mask = d < -25.0
    rows, cols = np.nonzero(mask)
    extent = max(np.ptp(rows), np.ptp(cols)) + 1
    # seen almost from below: about the tip-to-tip span, somewhat less along an axis
    expected = size / rng * PINHOLE.fx
    assert 0.6 * expected < extent < 1.1 * expected, (extent, expected)


def test_motion_blur_streaks_along_the_motion_and_keeps_the_centroid():
    renderer = Renderer(PINHOLE, CLEAR, noise=Noise(read_noise_dn=1.0, shot=False))
    pan, tilt = -0.4, 0.3
    pose = camera_pose(GEOM_A, pan, tilt)
    p = target_at(GEOM_A, PINHOLE, pan, tilt, (500.2, 600.7), 800.0)
    exposure = 0.02
    v = np.cross(p - GEOM_A.position, [0.0, 0.0, 1.0])
    v *= 250.0 / np.linalg.norm(v)  # fast, across the line of sight
    ends = world_to_pixel(GEOM_A, PINHOLE, pan, tilt, np.array([p - v * exposure / 2, p + v * exposure / 2]))
    length = float(np.linalg.norm(ends[1] - ends[0]))
    moments = []
    for vel in (np.zeros(3), v):
        d, uv = _flux(renderer, pose, SceneObject(p, 3.0, -150.0, "drone", velocity=vel, id="m"),
                      exposure_s=exposure)
        w = np.clip(-d, 0.0, None)
        yy, xx = np.mgrid[:w.shape[0], :w.shape[1]]
        c = np.array([(w * xx).sum(), (w * yy).sum()]) / w.sum()
        axis = (ends[1] - ends[0]) / length
        along = (xx - c[0]) * axis[0] + (yy - c[1]) * axis[1]
        moments.append(((w * along**2).sum() / w.sum(), c, uv))
    (var0, c0, uv0), (var1, c1, uv1) = moments
    assert length > 8.0
    assert np.linalg.norm(c1 - uv1) < 0.15 and np.linalg.norm(c0 - uv0) < 0.15
    # a uniform streak of length L adds L²/12 to the variance along it
    assert abs((var1 - var0) - length**2 / 12.0) < 0.1 * length**2 / 12.0


def test_light_is_a_point_with_inverse_square_flux():
    renderer = Renderer(PINHOLE, Environment(clouds=None, sky_zenith=40.0, sky_horizon=60.0),
                        noise=Noise(read_noise_dn=1.0, shot=False), psf_sigma_px=0.8)
    pan, tilt = 0.5, 0.2
    pose = camera_pose(GEOM_A, pan, tilt)
    for rng in (1500.0, 3000.0):
        p = target_at(GEOM_A, PINHOLE, pan, tilt, (800.4, 300.3), rng)
        d, uv = _flux(renderer, pose, SceneObject(p, 0.05, 120.0, "led", id="L"))
        expected = 120.0 * 2 * math.pi * 0.8**2 * (LIGHT_REFERENCE_RANGE / rng) ** 2
        assert d.sum() == pytest.approx(expected, rel=0.05)
        w = np.clip(d, 0, None)
        yy, xx = np.mgrid[:w.shape[0], :w.shape[1]]
        assert np.hypot((w * xx).sum() / w.sum() - uv[0], (w * yy).sum() / w.sum() - uv[1]) < 0.1


@pytest.mark.parametrize("kind, size, rng", [("aircraft", 30.0, 3000.0), ("bird", 0.6, 60.0),
                                             ("landmark", 40.0, 1500.0)])
def test_other_kinds_are_drawn_near_their_position(kind, size, rng):
    renderer = Renderer(PINHOLE, CLEAR, noise=Noise(read_noise_dn=1.0, shot=False))
    pan, tilt = 1.0, 0.12
    pose = camera_pose(GEOM_A, pan, tilt)
    p = target_at(GEOM_A, PINHOLE, pan, tilt, (640.0, 400.0), rng)
    v = np.cross(p - GEOM_A.position, [0.0, 0.0, 1.0])
    v *= 40.0 / np.linalg.norm(v)  # flying across the view, seen side-on
    d, uv = _flux(renderer, pose, SceneObject(p, size, -80.0, kind, velocity=v, id=kind), half=40)
    span = size / rng * PINHOLE.fx
    rows, cols = np.nonzero(d < -15.0)
    assert len(rows) > 0.05 * span**2
    # within the object's span of its position
    assert np.max(np.hypot(cols - uv[0], rows - uv[1])) < 1.2 * span + 3
    if kind == "landmark":  # a mast hanging below the sighting point
        assert rows.max() - uv[1] > 0.7 * span


# ---------------------------------------------------------------------- occlusion, terrain
@pytest.mark.parametrize("cam", [PINHOLE, DISTORTED], ids=["pinhole", "distorted"])
def test_building_hides_what_is_behind_it_and_not_what_is_in_front(cam):
    geom = GEOM_A
    pan, tilt = 0.3, 0.03
    pose = camera_pose(geom, pan, tilt)
    origin, axis = pixel_to_world_ray(geom, cam, pan, tilt, np.array([cam.cx, cam.cy]))
    centre = origin + 200.0 * axis
    box = Box(centre, (40.0, 20.0, 30.0), yaw=0.4, brightness=60.0)
    renderer = Renderer(cam, Environment(clouds=None, buildings=(box,)))
    behind = SceneObject(origin + 800.0 * axis, 2.0, -120.0, "drone", id="behind")
    front = SceneObject(origin + 80.0 * axis + [0.0, 0.0, 3.0], 0.5, 120.0, "drone", id="front")
    # 400 px to the side the ray passes 0.2 rad off axis: 40 m clear of the box at 200 m
    side_p = target_at(geom, cam, pan, tilt, (cam.cx + 400.0, cam.cy), 800.0)
    side = SceneObject(side_p, 4.0, -120.0, "drone", id="side")

    empty = renderer.render(pose, T0, [], frame_index=3).astype(int)
    hidden = renderer.render(pose, T0, [behind], frame_index=3).astype(int)
    uv = world_to_pixel(geom, cam, pan, tilt, behind.position)
    u, v = np.round(uv).astype(int)
    win = np.s_[v - 10:v + 11, u - 10:u + 11]
    assert np.array_equal(hidden[win], empty[win])  # no trace of the target
    # ... and what is there is the building (walls 0.55..1.25 x 60 DN), not the sky
    assert np.all(empty[win] < 100) and np.median(Renderer(cam, CLEAR).render(pose, T0, [])[win]) > 150
    # the building covers the hull of its corners as the engine projects them
    corners = world_to_pixel(geom, cam, pan, tilt, box.corners())
    hull = np.zeros(empty.shape, np.uint8)
    cv2.fillConvexPoly(hull, cv2.convexHull(np.round(corners).astype(np.int32)), 1)
    no_box = Renderer(cam, Environment(clouds=None)).render(pose, T0, [], frame_index=3)
    building = empty != no_box
    iou = np.sum(building & (hull > 0)) / np.sum(building | (hull > 0))
    assert iou > 0.98, iou

    for obj, dark in ((side, True), (front, False)):
        img = renderer.render(pose, T0, [obj], frame_index=3).astype(int)
        uv = world_to_pixel(geom, cam, pan, tilt, obj.position)
        u, v = np.round(uv).astype(int)
        diff = (img - empty)[v - 10:v + 11, u - 10:u + 11]
        assert np.abs(diff).sum() > 200, obj.id
        assert np.linalg.norm(blob_centroid(img, uv, dark=dark, half=8) - uv) < 0.3, obj.id


def test_below_the_horizon_profile_is_ground():
    az = np.radians(np.arange(0.0, 360.0, 10.0))
    el = 0.04 + 0.02 * np.sin(3 * az)
    env = Environment(clouds=None, sky_zenith=150.0, sky_horizon=200.0, ground=60.0,
                      horizon_azimuths=az, horizon_elevations=el)
    renderer = Renderer(PINHOLE, env)
    geom = GEOM_A
    for pan in (0.0, 1.3, -2.4):
        tilt = 0.05
        img = renderer.render(camera_pose(geom, pan, tilt), T0, []).astype(float)
        cols = np.arange(40, 1280, 120)
        rows = np.arange(0, 960)
        uv = np.stack(np.meshgrid(cols, rows), axis=-1).astype(float)
        _, d = pixel_to_world_ray(geom, PINHOLE, pan, tilt, uv)
        ray_az, ray_el = direction_to_local_azel(geom, d)
        skyline = np.interp(ray_az, az, el, period=2 * np.pi)
        above = (ray_el - skyline) * PINHOLE.fy  # pixels above the skyline
        values = img[rows[:, None], cols[None, :]]
        assert np.any(above < -3) and np.any(above > 3)  # the skyline crosses the view
        assert np.all(values[above < -3] < 130.0)
        assert np.all(values[above > 3] > 150.0)


def test_terrain_hides_targets_beyond_its_range():
    env = Environment(clouds=None, horizon_azimuths=[0.0], horizon_elevations=[0.05], horizon_range=3000.0)
    renderer = Renderer(PINHOLE, env, noise=Noise(read_noise_dn=1.0, shot=False))
    geom = UnitGeometry(position=np.zeros(3), heading=0.0)
    pose = camera_pose(geom, 0.0, 0.04)
    low = [0.0, 5000.0, 5000.0 * math.tan(0.03)]  # below the skyline
    near_low = [0.0, 1000.0, 1000.0 * math.tan(0.03)]
    far_high = [0.0, 5000.0, 5000.0 * math.tan(0.08)]  # above it
    assert np.abs(_flux(renderer, pose, SceneObject(low, 10.0, -80.0, "drone"))[0]).sum() == 0
    assert np.abs(_flux(renderer, pose, SceneObject(near_low, 10.0, 80.0, "drone"))[0]).sum() > 50
    assert np.abs(_flux(renderer, pose, SceneObject(far_high, 10.0, -80.0, "drone"))[0]).sum() > 50


def test_sun_is_saturated_where_it_projects():
    sun = np.array([0.2, 0.8, 0.4])
    sun /= np.linalg.norm(sun)
    renderer = Renderer(PINHOLE, Environment(clouds=None, sun_direction=sun))
    geom = UnitGeometry(position=np.zeros(3), heading=0.0)
    pan, tilt = math.atan2(sun[0], sun[1]) - 0.05, math.asin(sun[2]) + 0.03
    img = renderer.render(camera_pose(geom, pan, tilt), T0, [])
    uv = world_to_pixel(geom, PINHOLE, pan, tilt, 1e6 * sun)
    u, v = np.round(uv).astype(int)
    assert np.all(img[v - 4:v + 5, u - 4:u + 5] == 255)
    assert img[v, u + 60] < 255 and img[v, u + 60] > img[v, u + 400]  # glow falls off


# ---------------------------------------------------------------------- noise
def test_same_seed_and_frame_give_the_same_image_and_frames_differ():
    pose = camera_pose(GEOM_A, 0.4, 0.3)
    objs = [SceneObject([200.0, 900.0, 400.0], 0.6, -90.0, "drone", velocity=[5.0, 0.0, 0.0])]
    a = Renderer(PINHOLE, CLOUDY, Noise(seed=7))
    b = Renderer(PINHOLE, CLOUDY, Noise(seed=7))
    img1 = a.render(pose, T0, objs, frame_index=12)
    assert np.array_equal(img1, b.render(pose, T0, objs, frame_index=12))
    assert np.array_equal(img1, a.render(pose, T0, objs, frame_index=12))
    other_frame = a.render(pose, T0, objs, frame_index=13)
    other_seed = Renderer(PINHOLE, CLOUDY, Noise(seed=8)).render(pose, T0, objs, frame_index=12)
    for other in (other_frame, other_seed):
        diff = img1.astype(int) - other
        assert np.mean(diff != 0) > 0.5
        assert abs(diff.mean()) < 0.1  # only noise changed


@pytest.mark.parametrize("noise", [Noise(), Noise(read_noise_dn=3.0, shot=False), Noise(read_noise_dn=1.0, gain=10.0)])
def test_noise_has_the_shot_and_read_variance(noise):
    env = Environment(clouds=None)
    pose = camera_pose(GEOM_A, 0.0, 1.2)  # sky only
    clean = Renderer(PINHOLE, env, Noise(read_noise_dn=0.0, shot=False)).render(pose, T0, []).astype(float)
    noisy = Renderer(PINHOLE, env, noise)
    f1 = noisy.render(pose, T0, [], frame_index=1).astype(float)
    f2 = noisy.render(pose, T0, [], frame_index=2).astype(float)
    var = noise.read_noise_dn**2 + (clean / noise.gain if noise.shot else 0.0)
    # two independent draws, each rounded to whole DN (+1/12 each)
    expected = math.sqrt(np.mean(2 * var) + 2 / 12)
    assert np.std(f1 - f2) == pytest.approx(expected, rel=0.05)
    # neighbouring pixels are independent
    d = f1 - f2
    corr = np.corrcoef(d[:, :-1].ravel(), d[:, 1:].ravel())[0, 1]
    assert abs(corr) < 0.02


def test_blur_softens_the_image():
    pose = camera_pose(GEOM_A, 0.3, 0.05)
    env = Environment(clouds=Clouds(cover=0.5))
    quiet = dict(read_noise_dn=0.0, shot=False)
    sharp = Renderer(PINHOLE, env, Noise(**quiet)).render(pose, T0, []).astype(float)
    soft = Renderer(PINHOLE, env, Noise(**quiet, blur_sigma_px=2.0)).render(pose, T0, []).astype(float)
    assert np.abs(np.diff(soft, axis=0)).mean() < 0.8 * np.abs(np.diff(sharp, axis=0)).mean()


def test_clouds_drift_with_the_layer():
    """Looking up, the cloud pattern moves by the drift carried through the camera chain."""
    drift = np.array([10.0, -4.0])
    clouds = Clouds(cover=0.5, drift=tuple(drift), altitude=1500.0)
    r = Renderer(PINHOLE, Environment(clouds=clouds), Noise(read_noise_dn=0.0, shot=False))
    geom = UnitGeometry(position=np.array([0.0, 0.0, 2.0]), heading=0.3)
    pan, tilt, dt = 0.2, 1.45, 10.0
    pose = camera_pose(geom, pan, tilt)
    a = r.render(pose, T0, []).astype(np.float32)
    b = r.render(pose, T0 + dt, []).astype(np.float32)
    # where a point of the layer straight above the camera goes in dt
    above = world_to_pixel(geom, PINHOLE, pan, tilt, np.array([[0.0, 0.0, 1500.0],
                                                               [drift[0] * dt, drift[1] * dt, 1500.0]]))
    expected = above[1] - above[0]
    window = cv2.createHanningWindow(a.shape[::-1], cv2.CV_32F)
    (du, dv), _ = cv2.phaseCorrelate(a, b, window)
    assert np.hypot(*expected) > 50.0
    assert np.hypot(du - expected[0], dv - expected[1]) < 0.05 * np.hypot(*expected)


def test_far_clouds_look_as_a_camera_integrating_over_its_pixels_sees_them(monkeypatch):
    """Low in the sky a pixel's footprint on the cloud layer spans many texels. Sampled
    at one point there the texture aliases into specks (which crawl as the view turns:
    they made every false alarm of the detector's bench while panning); drawn from the
    blurred level the footprint calls for, the far clouds come out close to what a
    camera averaging over each pixel sees (the same view rendered 4 x 4 finer and
    averaged), the near ones as they were."""
    from ols_app.sim import sky
    from ols_app.sim.sequences import sequence_camera

    env = Environment(clouds=Clouds(cover=0.5, drift=(0.0, 0.0), altitude=1500.0, seed=5), seed=5)
    geom = UnitGeometry(position=np.array([0.0, 0.0, 2.0]), heading=0.0)
    pose = camera_pose(geom, 0.0, 0.45)  # the lowest rows some 4 deg above the horizon
    quiet = Noise(read_noise_dn=0.0, shot=False)

    def view(w: int, h: int) -> np.ndarray:
        return Renderer(sequence_camera(w, h), env, quiet, background_scale=1.0).render(pose, T0, []).astype(np.float32)

    truth = cv2.resize(view(1280, 960), (320, 240), interpolation=cv2.INTER_AREA)
    low, high = np.s_[180:236, 4:316], np.s_[4:60, 4:316]  # far clouds low in the view, near ones high

    def error(img: np.ndarray, rows) -> float:
        return float(np.sqrt(np.mean((img[rows] - truth[rows]) ** 2)))

    filtered = view(320, 240)
    monkeypatch.setattr(sky, "_level_of", lambda footprint: np.zeros_like(np.asarray(footprint, dtype=float)))
    point = view(320, 240)
    assert error(point, low) > 1.0  # the specks
    # closer to the averaging camera by a fifth (the level's blur is isotropic, the
    # footprint is not: detail across it is lost either way)
    assert error(filtered, low) < 0.85 * error(point, low)
    assert error(filtered, high) == pytest.approx(error(point, high), rel=0.05, abs=0.05)


# ---------------------------------------------------------------------- bad input
def test_bad_inputs_raise_clear_errors():
    r = Renderer(PINHOLE, CLEAR)
    pose = camera_pose(GEOM_A, 0.0, 0.2)
    with pytest.raises(GeometryError, match="4x4"):
        r.render(np.eye(3), T0, [])
    nan_pose = pose.copy()
    nan_pose[0, 3] = np.nan
    with pytest.raises(GeometryError, match="NaN"):
        r.render(nan_pose, T0, [])
    skew = pose.copy()
    skew[:3, :3] *= 1.1
    with pytest.raises(GeometryError, match="rotation"):
        r.render(skew, T0, [])
    with pytest.raises(GeometryError, match="t must be"):
        r.render(pose, float("nan"), [])
    with pytest.raises(ConfigError, match="exposure_s"):
        r.render(pose, T0, [], exposure_s=-0.01)
    with pytest.raises(ConfigError, match="frame_index"):
        r.render(pose, T0, [], frame_index=-1)
    with pytest.raises(ConfigError, match=r"objects\[0\]"):
        r.render(pose, T0, [(1.0, 2.0, 3.0)])
    with pytest.raises(GeometryError, match="points"):
        r.project(pose, [1.0, 2.0])
    with pytest.raises(GeometryError, match="object.position"):
        SceneObject([0.0, np.nan, 10.0], 1.0, -50.0)
    with pytest.raises(GeometryError, match="size_m"):
        SceneObject([0.0, 1.0, 10.0], 0.0, -50.0)
    with pytest.raises(ConfigError, match="kind"):
        SceneObject([0.0, 1.0, 10.0], 1.0, -50.0, kind="ufo")
    with pytest.raises(ConfigError, match="read_noise_dn"):
        Noise(read_noise_dn=-1.0)
    with pytest.raises(ConfigError, match="gain"):
        Noise(gain=0.0)
    with pytest.raises(GeometryError, match="horizon_azimuths"):
        Environment(horizon_azimuths=[0.0, 1.0], horizon_elevations=[0.0])
    with pytest.raises(ConfigError, match="clouds.cover"):
        Clouds(cover=1.5)
    with pytest.raises(GeometryError, match="box.size"):
        Box([0.0, 0.0, 0.0], [1.0, -1.0, 1.0])
    with pytest.raises(GeometryError, match="sun_direction"):
        Environment(sun_direction=[0.0, 0.0, 0.0])
    with pytest.raises(ConfigError, match="scale"):
        Renderer(PINHOLE, CLEAR, scale=0.0)
