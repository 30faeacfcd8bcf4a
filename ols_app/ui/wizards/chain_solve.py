"""Rectification offsets solved together through the kinematic chain (no Qt).

The camera sits 40° up on the tilt joint, and the chain applies the offsets in the order
azimuth (Z), roll (X), elevation (Y). Then neither rectification measurement sees one
offset alone: a ``roll_offset`` r rolls the image by about ``r cos 40°`` and turns the
view sideways by ``r sin 40°``; an ``azimuth_offset`` b turns the view sideways by about
``b cos 40°`` and rolls the image by ``b sin 40°``. The level line (image roll) and the
target cross (sideways pointing) are therefore solved together here: for a trial
``azimuth_offset`` the roll comes from
:func:`~ols_app.engine.rectification.roll_offset_from_line`, and the azimuth offset is
the root that puts the cross on the clicked column; the rulers' elevation offset
(:func:`~ols_app.engine.rectification.elevation_offset_from_rulers`) is iterated with
them. 1-sigmas are propagated by re-solving with each measurement moved by its sigma.

The target cross hangs on the line of the bracket's alignment axis: at ``distance`` m
along the direction the camera would look at the recorded joint angles with no azimuth
or roll offset and the bracket's nominal mount elevation (``nominal_elevation``).
With the crosshair on the principal point and no other offsets, its pixel offset is the
image angle ``atan(offset x pixel size / focal length)``
(:func:`~ols_app.engine.rectification.pixel_offset_angle`), which is ``b cos 40°``.

(Pure computation on ``engine``: it belongs in ``engine.rectification`` in time.)
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import brentq

from ols_app.engine.camera_model import CameraModel
from ols_app.engine.errors import GeometryError
from ols_app.engine.kinematics import UnitGeometry, pixel_to_world_ray, world_to_pixel
from ols_app.engine.rectification import elevation_offset_from_rulers, roll_offset_from_line

__all__ = ["LineObservation", "CrossObservation", "RulerObservation", "RectificationSolution",
           "cross_point", "solve_rectification"]


@dataclass(frozen=True)
class LineObservation:
    """A level line at ``distance`` m seen at image ``angle`` (rad, 1-sigma ``sigma``)
    through ``pixel`` (u, v) at joint angles ``pan``, ``tilt``, in images of ``camera``."""

    pan: float
    tilt: float
    angle: float
    sigma: float
    pixel: tuple[float, float]
    distance: float
    camera: CameraModel


@dataclass(frozen=True)
class CrossObservation:
    """The target cross clicked at pixel (``u``, ``v``) (1-sigma ``pixel_sigma`` px) at
    joint angles ``pan``, ``tilt``; the cross is ``distance`` m out on the bracket axis."""

    pan: float
    tilt: float
    u: float
    v: float
    pixel_sigma: float
    distance: float
    camera: CameraModel


@dataclass(frozen=True)
class RulerObservation:
    """Crosshair on the aligned marks of two rulers at joint angles ``pan``, ``tilt``:
    ``front``/``rear`` (horizontal distance m, mark height m), ``mark_sigma`` m."""

    pan: float
    tilt: float
    front: tuple[float, float]
    rear: tuple[float, float]
    mark_sigma: float
    camera: CameraModel


@dataclass(frozen=True)
class RectificationSolution:
    """Offsets (rad) and their 1-sigmas (rad; NaN for an offset no measurement gave)."""

    roll_offset: float
    azimuth_offset: float
    elevation_offset: float
    sigma_roll: float
    sigma_azimuth: float
    sigma_elevation: float
    iterations: int

    def apply(self, geom: UnitGeometry) -> UnitGeometry:
        return geom.replace(roll_offset=self.roll_offset, azimuth_offset=self.azimuth_offset,
                            elevation_offset=self.elevation_offset)


def cross_point(geom: UnitGeometry, camera: CameraModel, pan: float, tilt: float, distance: float,
                nominal_elevation: float) -> np.ndarray:
    """World ENU (m) of the target cross: ``distance`` m along the bracket axis (no azimuth
    or roll offset, elevation offset ``nominal_elevation``) at (pan, tilt)."""
    g = geom.replace(azimuth_offset=0.0, roll_offset=0.0, elevation_offset=nominal_elevation)
    o, d = pixel_to_world_ray(g, camera, pan, tilt, np.array([camera.cx, camera.cy]))
    return o + float(distance) * d


def _solve_once(geom: UnitGeometry, line: LineObservation | None, cross: CrossObservation | None,
                rulers: RulerObservation | None, nominal_elevation: float, max_iter: int = 8
                ) -> tuple[UnitGeometry, int]:
    g = geom
    for it in range(1, max_iter + 1):
        before = np.array([g.roll_offset, g.azimuth_offset, g.elevation_offset])
        if rulers is not None:
            eps = elevation_offset_from_rulers(g, rulers.camera, rulers.pan, rulers.tilt, rulers.front, rulers.rear,
                                               mark_sigma=rulers.mark_sigma).elevation_offset
            g = g.replace(elevation_offset=eps)
        if cross is not None:
            point = cross_point(g, cross.camera, cross.pan, cross.tilt, cross.distance, nominal_elevation)

            def roll_for(beta: float) -> float:
                if line is None:
                    return g.roll_offset
                return roll_offset_from_line(g.replace(azimuth_offset=beta), line.camera, line.pan, line.tilt,
                                             line.angle, pixel=line.pixel, distance=line.distance)

            def miss(beta: float) -> float:
                gg = g.replace(azimuth_offset=beta, roll_offset=roll_for(beta))
                return float(world_to_pixel(gg, cross.camera, cross.pan, cross.tilt, point)[0]) - cross.u

            lo, hi = g.azimuth_offset - 0.1, g.azimuth_offset + 0.1
            if miss(lo) * miss(hi) > 0:
                raise GeometryError("no azimuth offset within ±0.1 rad puts the cross where it was clicked: "
                                    "check the cross's distance and that the right cross was clicked")
            beta = float(brentq(miss, lo, hi, xtol=1e-13, rtol=1e-13))
            g = g.replace(azimuth_offset=beta, roll_offset=roll_for(beta))
        elif line is not None:
            g = g.replace(roll_offset=roll_offset_from_line(g, line.camera, line.pan, line.tilt, line.angle,
                                                            pixel=line.pixel, distance=line.distance))
        after = np.array([g.roll_offset, g.azimuth_offset, g.elevation_offset])
        if np.max(np.abs(after - before)) < 1e-10:
            return g, it
    return g, max_iter


def solve_rectification(geom: UnitGeometry, *, line: LineObservation | None = None,
                        cross: CrossObservation | None = None, rulers: RulerObservation | None = None,
                        nominal_elevation: float | None = None) -> RectificationSolution:
    """The offsets that explain every given measurement through the chain.

    ``geom`` the unit's model (its level should come from the inclinometer first); offsets
    no measurement gives are kept from it. ``nominal_elevation`` (rad) the bracket's mount
    elevation the cross is placed by (default ``geom.elevation_offset``).
    """
    if line is None and cross is None and rulers is None:
        raise GeometryError("no rectification measurement yet: measure the line, click the cross or enter the rulers")
    nominal = geom.elevation_offset if nominal_elevation is None else float(nominal_elevation)
    g, iterations = _solve_once(geom, line, cross, rulers, nominal)
    base = np.array([g.roll_offset, g.azimuth_offset, g.elevation_offset])
    var = np.zeros(3)
    # Linear propagation: each measurement moved by its 1-sigma, the shift of the solution.
    perturbed = []
    if line is not None:
        perturbed.append((replace(line, angle=line.angle + line.sigma), cross, rulers))
    if cross is not None:
        perturbed.append((line, replace(cross, u=cross.u + cross.pixel_sigma), rulers))
    if rulers is not None:
        s = rulers.mark_sigma
        perturbed.append((line, cross, replace(rulers, front=(rulers.front[0], rulers.front[1] + s))))
        perturbed.append((line, cross, replace(rulers, rear=(rulers.rear[0], rulers.rear[1] + s))))
    for ln, cr, ru in perturbed:
        gp, _ = _solve_once(g, ln, cr, ru, nominal)
        var += (np.array([gp.roll_offset, gp.azimuth_offset, gp.elevation_offset]) - base) ** 2
    sig = np.sqrt(var)
    nan = float("nan")
    return RectificationSolution(
        g.roll_offset, g.azimuth_offset, g.elevation_offset,
        float(sig[0]) if line is not None else nan,
        float(sig[1]) if cross is not None else nan,
        float(sig[2]) if rulers is not None else nan,
        iterations,
    )

