"""Rectification offsets solved together through the chain (``solve_rectification``).

The measurements are made by forward simulation: a unit with known roll, azimuth and
elevation offsets (and a tilted base plate) looks at a level line, the target cross and
two rulers; pixels come from its camera pose through a pinhole written out here (not
through the kinematics' own projection). The solver, started from the nominal offsets,
must give the known ones back, and its 1-sigmas must match the small-rotation algebra
of the 40° mount.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from ols_app.engine.camera_model import CameraModel
from ols_app.engine.errors import GeometryError
from ols_app.engine.kinematics import UnitGeometry, camera_pose
from ols_app.engine.rectification import (
    CrossObservation,
    LineObservation,
    RulerObservation,
    cross_point,
    roll_offset_from_line,
    solve_rectification,
)

CAM = CameraModel.from_datasheet(1280, 960, 3.75e-6, 7e-3)
MOUNT_UP = math.radians(40.0)  # the cameras sit 40 degrees up on the tilt joint
PAN, TILT = 0.3, -MOUNT_UP  # the joystick points the camera level
TRUE = UnitGeometry(
    position=np.array([10.0, -5.0, 241.5]), heading=0.3, level_pitch=3e-3, level_roll=-4e-3,
    roll_offset=math.radians(1.0), azimuth_offset=5e-3, elevation_offset=MOUNT_UP + 5e-3,
    link_azi_ele=np.array([0.0, 0.0, 0.12]), link_ele_cam=np.array([0.03, -0.06, 0.05]),
    link_cam_focus=np.array([0.04, 0.0, 0.0]))
MODEL = TRUE.replace(roll_offset=0.0, azimuth_offset=0.0, elevation_offset=MOUNT_UP)  # what the file says
LINE_SIGMA, PIXEL_SIGMA, MARK_SIGMA = 1e-4, 0.1, 0.5e-3


def project(geom: UnitGeometry, pan: float, tilt: float, point) -> np.ndarray:
    """Pinhole projection of a world point (undistorted CAM: X forward, Y left, Z up)."""
    pose = camera_pose(geom, pan, tilt)
    x, y, z = pose[:3, :3].T @ (np.asarray(point, dtype=float) - pose[:3, 3])
    return np.array([CAM.cx - CAM.fx * y / x, CAM.cy - CAM.fy * z / x])


def axis(geom: UnitGeometry, pan: float, tilt: float) -> tuple[np.ndarray, np.ndarray]:
    """Optical centre and optical axis (world) of the camera."""
    pose = camera_pose(geom, pan, tilt)
    return pose[:3, 3], pose[:3, 0]


def observe_line(distance: float = 30.0) -> LineObservation:
    """A level line square to the line of sight, ``distance`` m out, seen by the true unit."""
    o, d = axis(TRUE, PAN, TILT)
    right = np.cross(d, TRUE.local_to_world[:, 2])
    right /= np.linalg.norm(right)
    centre = o + distance * d
    a, b = project(TRUE, PAN, TILT, centre - right), project(TRUE, PAN, TILT, centre + right)
    angle = -math.atan2(b[1] - a[1], b[0] - a[0])  # counter-clockwise on screen, v down
    return LineObservation(PAN, TILT, angle, LINE_SIGMA, tuple(project(TRUE, PAN, TILT, centre)), distance, CAM)


def observe_cross(distance: float = 25.0) -> CrossObservation:
    """The cross on the bracket's axis (nominal mount, no azimuth or roll offset)."""
    o, d = axis(TRUE.replace(azimuth_offset=0.0, roll_offset=0.0, elevation_offset=MOUNT_UP), PAN, TILT)
    u, v = project(TRUE, PAN, TILT, o + distance * d)
    return CrossObservation(PAN, TILT, float(u), float(v), PIXEL_SIGMA, distance, CAM)


def observe_rulers(distances=(4.0, 9.0)) -> RulerObservation:
    """Mark heights (station's local up) where the true crosshair ray meets two rulers."""
    o, d = axis(TRUE, PAN, TILT)
    lo = TRUE.local_to_world.T @ (o - TRUE.position)
    ld = TRUE.local_to_world.T @ d
    horiz = math.hypot(ld[0], ld[1])
    front, rear = ((dist, float(lo[2] + (dist / horiz) * ld[2])) for dist in distances)
    return RulerObservation(PAN, TILT, front, rear, MARK_SIGMA, CAM)


def test_cross_point_lies_on_the_bracket_axis():
    nominal = TRUE.replace(azimuth_offset=0.0, roll_offset=0.0, elevation_offset=MOUNT_UP)
    o, d = axis(nominal, PAN, TILT)
    got = cross_point(TRUE, CAM, PAN, TILT, 25.0, MOUNT_UP)
    assert np.allclose(got, o + 25.0 * d, atol=1e-9)
    with pytest.raises(GeometryError, match="distance"):
        cross_point(TRUE, CAM, PAN, TILT, -1.0, MOUNT_UP)


def test_line_cross_and_rulers_give_the_offsets_back_with_their_sigmas():
    line, cross, rulers = observe_line(), observe_cross(), observe_rulers()
    # The line alone, azimuth offset held at the file's 0, misses the roll by ~0.24°.
    alone = roll_offset_from_line(MODEL.replace(elevation_offset=TRUE.elevation_offset), CAM, PAN, TILT,
                                  line.angle, pixel=line.pixel, distance=line.distance)
    assert abs(alone - TRUE.roll_offset) > math.radians(0.2)
    sol = solve_rectification(MODEL, line=line, cross=cross, rulers=rulers, nominal_elevation=MOUNT_UP)
    assert sol.roll_offset == pytest.approx(TRUE.roll_offset, abs=1e-9)
    assert sol.azimuth_offset == pytest.approx(TRUE.azimuth_offset, abs=1e-9)
    assert sol.elevation_offset == pytest.approx(TRUE.elevation_offset, abs=1e-9)
    applied = sol.apply(MODEL)
    assert (applied.roll_offset, applied.azimuth_offset, applied.elevation_offset) == \
        (sol.roll_offset, sol.azimuth_offset, sol.elevation_offset)
    # Small rotations about the mount: image roll rho = r cos e + b sin e, sideways
    # psi = b cos e - r sin e (e the mount elevation). The line measures rho (1-sigma
    # LINE_SIGMA), the cross psi (PIXEL_SIGMA / fx at the principal point); inverting the
    # orthogonal map gives the offsets' sigmas.
    c, s = math.cos(TRUE.elevation_offset), math.sin(TRUE.elevation_offset)
    s_rho, s_psi = LINE_SIGMA, PIXEL_SIGMA / CAM.fx
    assert sol.sigma_roll == pytest.approx(math.hypot(c * s_rho, s * s_psi), rel=0.02)
    assert sol.sigma_azimuth == pytest.approx(math.hypot(s * s_rho, c * s_psi), rel=0.02)
    # Two marks read with MARK_SIGMA each, 5 m apart, on a level line of sight.
    assert sol.sigma_elevation == pytest.approx(math.sqrt(2.0) * MARK_SIGMA / 5.0, rel=0.02)
    assert 1 <= sol.iterations <= 8


def test_one_measurement_keeps_the_other_offsets_and_has_no_sigma_for_them():
    # Azimuth offset and elevation as they truly are: the line alone then gives the roll.
    start = TRUE.replace(roll_offset=0.0)
    sol = solve_rectification(start, line=observe_line())
    assert sol.roll_offset == pytest.approx(TRUE.roll_offset, abs=1e-9)
    assert (sol.azimuth_offset, sol.elevation_offset) == (start.azimuth_offset, start.elevation_offset)
    # The line alone: rho = r cos e with the azimuth offset held.
    assert sol.sigma_roll == pytest.approx(LINE_SIGMA / math.cos(TRUE.elevation_offset), rel=0.02)
    assert math.isnan(sol.sigma_azimuth) and math.isnan(sol.sigma_elevation)


def test_bad_measurements_are_named():
    cross = observe_cross()
    with pytest.raises(GeometryError, match="no rectification measurement"):
        solve_rectification(MODEL)
    # A cross 400 px off at 0.5 m: no azimuth offset explains it.
    with pytest.raises(GeometryError, match="right cross was clicked"):
        solve_rectification(MODEL, nominal_elevation=MOUNT_UP,
                            cross=CrossObservation(PAN, TILT, cross.u + 400.0, cross.v, 0.1, 0.5, CAM))
    with pytest.raises(GeometryError, match="cross.distance"):
        solve_rectification(MODEL, cross=CrossObservation(PAN, TILT, cross.u, cross.v, 0.1, 0.0, CAM))
    with pytest.raises(GeometryError, match="cross.pixel_sigma"):
        solve_rectification(MODEL, cross=CrossObservation(PAN, TILT, cross.u, cross.v, -0.1, 25.0, CAM))
    with pytest.raises(GeometryError, match=r"line.angle"):
        solve_rectification(MODEL, line=LineObservation(PAN, TILT, float("nan"), 1e-4, (640.0, 480.0), 30.0, CAM))
    with pytest.raises(GeometryError, match="rulers must be a RulerObservation"):
        solve_rectification(MODEL, rulers=((4.0, 0.0), (9.0, 0.1)))
    with pytest.raises(GeometryError, match="farther than the front"):
        solve_rectification(MODEL, rulers=RulerObservation(PAN, TILT, (9.0, 0.0), (4.0, 0.1), 0.5e-3, CAM))
    with pytest.raises(GeometryError, match="geom must be a UnitGeometry"):
        solve_rectification("T1", cross=cross)
