"""Rectification: mirrored blend and line angle (roll), azimuth/elevation offset from a
click, default elevation from two rulers. Truth comes from the kinematic chain: images
and pixels are made by projecting world targets through a unit with known offsets."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import erf

from ols_app.engine.camera_model import CameraModel
from ols_app.engine.errors import GeometryError
from ols_app.engine.kinematics import UnitGeometry, aim, camera_pose, pixel_to_world_ray, world_to_pixel
from ols_app.engine.rectification import (
    azimuth_offset_from_click,
    elevation_offset_from_click,
    elevation_offset_from_rulers,
    line_alignment_angle,
    mirrored_blend,
    pixel_offset_angle,
    roll_from_sightings,
    roll_instruction,
    roll_offset_from_line,
)
from ols_app.engine.stationing import Sighting
from ols_app.engine.vision.errors import VisionError

CAM = CameraModel.from_datasheet(1280, 960, 3.75e-6, 7e-3)
DISTORTED = CameraModel.from_datasheet(1280, 960, 3.75e-6, 7e-3, dist=(-0.12, 0.05, 0.0004, -0.0003, 0.0))
SMALL = CAM.scaled(0.375)  # 480 x 360, for rendered images
MOUNT_UP = math.radians(40.0)  # the deployment's cameras sit 40 degrees up on the tilt joint


def unit(**changes) -> UnitGeometry:
    base = dict(position=np.array([10.0, -5.0, 241.5]), heading=0.3, elevation_offset=MOUNT_UP,
                link_azi_ele=np.array([0.0, 0.0, 0.12]), link_ele_cam=np.array([0.03, -0.06, 0.05]),
                link_cam_focus=np.array([0.04, 0.0, 0.0]))
    base.update(changes)
    return UnitGeometry(**base)


# ---------------------------------------------------------------------- (a) roll
def test_mirrored_blend_is_symmetric_and_keeps_dtype():
    rng = np.random.default_rng(0)
    for img in (rng.integers(0, 256, (48, 64), dtype=np.uint8),
                rng.integers(0, 4096, (30, 41, 3), dtype=np.uint16)):
        blend = mirrored_blend(img)
        assert blend.shape == img.shape and blend.dtype == img.dtype
        assert np.array_equal(blend, blend[:, ::-1])
        avg = (img.astype(float) + img[:, ::-1].astype(float)) / 2
        assert np.abs(blend - avg).max() <= 0.5
    # A level line stays one line; a tilted one becomes an X (mirror of itself differs).
    level = np.full((40, 80), 200, np.uint8)
    level[18:21, :] = 20
    assert np.array_equal(mirrored_blend(level), level)
    # Mirrored about another column (the principal point): symmetric about that column.
    ramp = np.tile(np.arange(80, dtype=np.float32), (10, 1))
    about = mirrored_blend(ramp, axis_u=30.0)
    assert np.allclose(about[:, 20:41], 30.0, atol=1e-4)  # u and 60 - u average to 30
    with pytest.raises(GeometryError, match="axis_u"):
        mirrored_blend(ramp, axis_u=200.0)
    with pytest.raises(VisionError):
        mirrored_blend(np.zeros((4, 4, 2), np.uint8))


def edge_image(alpha: float, w=640, h=480, offset=250.0, blur=1.0, noise=2.0, line_width=None, seed=0):
    """A level edge (sky over ground) or dark line turned counter-clockwise on screen by alpha."""
    v, u = np.mgrid[0:h, 0:w].astype(float)
    d = (v - offset) * math.cos(alpha) + (u - (w - 1) / 2) * math.sin(alpha)  # distance below the line
    s = math.sqrt(2) * blur
    if line_width is None:
        img = 180 - 120 * 0.5 * (1 + erf(d / s))
    else:
        img = 200 - 150 * 0.5 * (erf((d + line_width / 2) / s) - erf((d - line_width / 2) / s))
    img = img + np.random.default_rng(seed).normal(0, noise, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("deg", [-2.0, -0.4, 0.0, 0.7, 3.0])
def test_line_angle_recovers_a_turned_horizon_within_0_1_deg(deg):
    a = math.radians(deg)
    for width in (None, 4.0):  # a horizon edge; a target's black line
        m = line_alignment_angle(edge_image(a, line_width=width, seed=int(deg * 10) + 50))
        assert m.orientation == "horizontal"
        assert abs(m.angle - a) < math.radians(0.1)
        assert abs(m.angle - a) < max(5 * m.sigma, math.radians(0.01))
        assert m.offset == pytest.approx(250.0, abs=0.3)


def test_line_angle_of_a_plumb_line_and_the_sign():
    a = math.radians(0.8)
    # The transpose of a horizon turned counter-clockwise is a vertical edge turned clockwise.
    m = line_alignment_angle(np.ascontiguousarray(edge_image(a).T))
    assert m.orientation == "vertical" and abs(m.angle + a) < math.radians(0.02)
    # Rising to the right on screen (v falls as u grows) is counter-clockwise: positive.
    img = edge_image(math.radians(1.0))
    left, right = img[:, 20].astype(int), img[:, -20].astype(int)
    assert np.argmax(np.abs(np.diff(right))) < np.argmax(np.abs(np.diff(left)))
    assert line_alignment_angle(img).angle > 0
    assert "counter-clockwise" in roll_instruction(math.radians(0.5))
    assert roll_instruction(math.radians(-0.5)).startswith("Turn the camera clockwise")
    assert roll_instruction(1e-5).startswith("Aligned")


def test_line_angle_errors_and_roi():
    rng = np.random.default_rng(1)
    with pytest.raises(VisionError, match="no line"):
        line_alignment_angle(np.clip(100 + rng.normal(0, 2, (120, 160)), 0, 255).astype(np.uint8))
    with pytest.raises(VisionError, match="orientation"):
        line_alignment_angle(edge_image(0.0), orientation="diagonal")
    with pytest.raises(VisionError, match="roi"):
        line_alignment_angle(edge_image(0.0), roi=(600, 0, 100, 100))
    img = edge_image(math.radians(0.5))
    m = line_alignment_angle(img, roi=(100, 150, 400, 200))
    assert abs(m.angle - math.radians(0.5)) < math.radians(0.05)
    assert m.offset == pytest.approx(250.0, abs=0.3)


def render_level_line(geom: UnitGeometry, cam: CameraModel, pan: float, tilt: float, distance=30.0,
                      width=0.08, ss=3) -> np.ndarray:
    """What the camera sees of a white board square to the line of sight with a black level
    stripe through the crosshair's ray, by tracing every (supersampled) pixel's ray."""
    pose = camera_pose(geom, pan, tilt)
    origin, axis = pixel_to_world_ray(geom, cam, pan, tilt, np.array([cam.cx, cam.cy]))
    n = np.array([axis[0], axis[1], 0.0])
    n /= np.linalg.norm(n)
    z0 = axis[2] * distance / (axis @ n)  # the stripe's height above the camera
    big = cam.scaled(ss)
    v, u = np.mgrid[0:big.height, 0:big.width].astype(float)
    rays = big.pixel_to_ray(np.stack([u, v], axis=-1)) @ pose[:3, :3].T
    z = rays[..., 2] * distance / (rays @ n)
    img = np.where(np.abs(z - z0) < width / 2, 25.0, 215.0)
    img = img.reshape(cam.height, ss, cam.width, ss).mean(axis=(1, 3))
    img = img + np.random.default_rng(0).normal(0, 1.5, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def test_roll_offset_from_a_rendered_target_within_0_1_deg():
    """A camera mounted 40° up and rolled 1° on its mount, on a unit with a small known
    level error, looks at a levelled target line; the measured image angle, through the
    chain, gives the roll offset back."""
    rho = math.radians(1.0)
    model = unit(level_pitch=0.004, level_roll=-0.003)
    true = model.replace(roll_offset=rho)
    tilt = -MOUNT_UP + 0.05
    img = render_level_line(true, SMALL, 0.2, tilt)
    m = line_alignment_angle(img)
    # Mounted 40° up, the mount's roll rolls the image by about rho cos 40°.
    assert m.angle > 0 and abs(m.angle - rho * math.cos(MOUNT_UP)) < math.radians(0.15)
    est = roll_offset_from_line(model, SMALL, 0.2, tilt, m.angle, distance=30.0)
    assert abs(est - rho) < math.radians(0.1)
    # With the true roll in the model, the prediction matches the picture: nothing to turn.
    assert abs(roll_offset_from_line(true, SMALL, 0.2, tilt, m.angle, distance=30.0) - rho) < math.radians(0.1)
    blend = mirrored_blend(img)
    assert np.array_equal(blend, blend[:, ::-1])


def test_roll_from_a_pan_sweep():
    rho = math.radians(1.0)
    true = unit(roll_offset=rho)
    model = true.replace(roll_offset=0.0)
    star = np.array([math.sin(0.9), math.cos(0.9), math.tan(0.04)])  # a distant point
    rng = np.random.default_rng(2)
    sightings = []
    for u in np.linspace(120, 1160, 6):
        a = aim(true, CAM, direction=star, pixel=(u, CAM.cy + 30))
        uv = world_to_pixel(true, CAM, a.pan, a.tilt, true.position + 1e7 * star) + rng.normal(0, 0.3, 2)
        sightings.append(Sighting("point", a.pan, a.tilt, float(uv[0]), float(uv[1])))
    fit = roll_from_sightings(model, CAM, sightings)
    assert abs(fit.roll_offset - rho) < math.radians(0.1)
    assert abs(fit.roll_offset - rho) < 4 * fit.sigma
    assert fit.apply(model).roll_offset == fit.roll_offset
    with pytest.raises(GeometryError, match="at least 2"):
        roll_from_sightings(model, CAM, sightings[:1])
    narrow = [Sighting("p", s.pan, s.tilt, 640.0 + i, 480.0) for i, s in enumerate(sightings)]
    with pytest.raises(GeometryError, match="a quarter of the width"):
        roll_from_sightings(model, CAM, narrow)


# ---------------------------------------------------------------------- (b) offsets from a click
@pytest.mark.parametrize("cam", [CAM, DISTORTED], ids=["pinhole", "distorted"])
@pytest.mark.parametrize("beta", [5e-3, -3.2e-3])
def test_azimuth_offset_from_the_click_on_the_right_cross(cam, beta):
    """Thesis 5.2.2: the telescope on the pan axis meets the left cross 25 m away; the
    camera sits d_ao to the right, so its axis should meet the right cross."""
    d_ao = 0.085
    true = UnitGeometry(position=np.zeros(3), heading=0.4, link_azi_ele=np.array([0.0, 0.0, 0.1]),
                        link_ele_cam=np.array([0.0, -d_ao, 0.0]), azimuth_offset=beta)
    pan, tilt = 0.2, 0.0
    ele = camera_pose(true.replace(link_ele_cam=np.zeros(3), azimuth_offset=0.0), pan, tilt)
    left_cross = ele[:3, 3] + 25.0 * ele[:3, 0]  # along the telescope
    right_cross = left_cross - d_ao * ele[:3, 1]  # d_ao to the right (-Y)
    u, v = world_to_pixel(true, cam, pan, tilt, right_cross)
    est = azimuth_offset_from_click(cam, u, row_v=v)
    assert est == pytest.approx(beta, abs=1e-9)
    # The camera points right (beta > 0): the cross appears left of the crosshair.
    assert (u < cam.cx) == (beta > 0)
    if not cam.has_distortion:  # the corrected thesis formula, offset in metres on the sensor
        offset_px = cam.cx - u
        assert est == pytest.approx(math.atan(offset_px * cam.pixel_size / cam.focal_length), abs=1e-12)
        assert pixel_offset_angle(cam, offset_px) == pytest.approx(est, abs=1e-12)
    # 0.1 px of click noise stays within 0.2 mrad.
    assert abs(azimuth_offset_from_click(cam, u + 0.1, row_v=v) - beta) < 0.2e-3


def test_elevation_offset_from_a_click():
    eps = 4.0e-3
    true = unit(elevation_offset=MOUNT_UP + eps)
    nominal = true.replace(elevation_offset=MOUNT_UP)
    pan, tilt = 0.1, -0.6
    o, d = pixel_to_world_ray(nominal, CAM, pan, tilt, np.array([CAM.cx, CAM.cy]))
    target = o + 1e5 * d  # where the nominal model says the crosshair points (far: no parallax)
    u, v = world_to_pixel(true, CAM, pan, tilt, target)
    assert v > CAM.cy  # the camera points higher: the target appears below the crosshair
    assert elevation_offset_from_click(CAM, v, column_u=u) == pytest.approx(eps, abs=1e-6)
    with pytest.raises(GeometryError, match="pixel_size"):
        pixel_offset_angle(CameraModel(100, 100, 80.0, 80.0, 49.5, 49.5), 3.0)
    with pytest.raises(GeometryError, match="clicked_u"):
        azimuth_offset_from_click(CAM, float("nan"))


# ---------------------------------------------------------------------- (c) rulers
def ruler_marks(geom: UnitGeometry, cam: CameraModel, pan: float, tilt: float, distances):
    """Heights (m, station's local up, from the station's ground joint) where the
    crosshair ray crosses vertical rulers at the given horizontal distances."""
    o, d = pixel_to_world_ray(geom, cam, pan, tilt, np.array([cam.cx, cam.cy]))
    local_o = geom.local_to_world.T @ (o - geom.position)
    local_d = geom.local_to_world.T @ d
    horiz = math.hypot(local_d[0], local_d[1])
    out = []
    for dist in distances:
        s = (dist - 0.0) / horiz  # distance along the ray from the optical centre
        out.append((dist, local_o[2] + s * local_d[2]))
    return out


def test_default_elevation_from_two_rulers():
    eps_true = MOUNT_UP + 6e-3
    true = unit(elevation_offset=eps_true, level_pitch=0.003, level_roll=-0.004, azimuth_offset=2e-3,
                roll_offset=math.radians(0.5))
    pan = 0.35
    tilt = -eps_true + 0.002  # where the technician found the marks aligned
    front, rear = ruler_marks(true, CAM, pan, tilt, (4.0, 9.0))
    got = elevation_offset_from_rulers(true.replace(elevation_offset=MOUNT_UP), CAM, pan, tilt, front, rear,
                                       mark_sigma=0.5e-3)
    assert got.elevation_offset == pytest.approx(eps_true, abs=1e-9)
    assert got.apply(true).elevation_offset == got.elevation_offset
    # A level unit without other offsets: elevation_offset = atan2(dh, dd) - tilt.
    plain = UnitGeometry(position=np.zeros(3), heading=1.0, elevation_offset=MOUNT_UP)
    f, r = (3.0, 0.200), (8.0, 0.215)
    simple = elevation_offset_from_rulers(plain, CAM, 0.0, -0.69, f, r)
    assert simple.elevation_offset == pytest.approx(math.atan2(0.015, 5.0) + 0.69, abs=1e-12)
    # The stated sigma matches the scatter from misread marks.
    rng = np.random.default_rng(0)
    draws = [elevation_offset_from_rulers(plain, CAM, 0.0, -0.69, (3.0, 0.2 + rng.normal(0, 1e-3)),
                                          (8.0, 0.215 + rng.normal(0, 1e-3)), mark_sigma=1e-3)
             for _ in range(300)]
    spread = np.std([g.elevation_offset for g in draws])
    assert spread == pytest.approx(draws[0].sigma, rel=0.15)
    with pytest.raises(GeometryError, match="farther than the front"):
        elevation_offset_from_rulers(plain, CAM, 0.0, -0.69, (8.0, 0.2), (3.0, 0.2))
    with pytest.raises(GeometryError, match="front"):
        elevation_offset_from_rulers(plain, CAM, 0.0, -0.69, (3.0,), (8.0, 0.2))
