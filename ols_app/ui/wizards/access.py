"""What a deployment wizard needs of a station: frames with their joint angles, moves,
inclinometer readings, and the station's geometry and camera model.

:class:`StationAccess` is the interface. :class:`OverviewStationAccess` reaches a running
station through the overview back end (its latest preview and the ``goto`` command); it
is thinner than a station's own devices: a preview is a scaled JPEG, and the link does
not carry inclinometer readings. The simulator's implementation is
:class:`ols_app.commands.wizard_sim_access.SimStationAccess`, for the simulated technician
(``ols sim wizards``) and the tests; the console never imports it (nor the simulator).

Angles are radians (pan clockwise, tilt up, the physical joint angles of
docs/conventions.md), times UTC seconds of the exposure, pixels (u, v) of the image
:meth:`StationAccess.frame` returns, whose model is :attr:`StationAccess.camera`.
"""
from __future__ import annotations

import abc
import math
import time
from typing import Any

import numpy as np

from ols_app.engine.camera_model import CameraModel
from ols_app.engine.geodesy import enu_to_aer
from ols_app.engine.kinematics import UnitGeometry, camera_pose
from ols_app.errors import DeviceError, OlsError

__all__ = ["StationAccess", "OverviewStationAccess", "Frame"]

#: (image, t UTC s, pan rad, tilt rad): a frame and the joint angles at its exposure.
Frame = tuple[np.ndarray, float, float, float]


class StationAccess(abc.ABC):
    """One station as a wizard drives it."""

    station_id: str

    @property
    @abc.abstractmethod
    def geometry(self) -> UnitGeometry:
        """The geometry the station itself works with (what it aims by)."""

    @property
    @abc.abstractmethod
    def camera(self) -> CameraModel:
        """The camera model of the images :meth:`frame` returns (scaled when they are previews)."""

    @property
    def image_scale(self) -> float:
        """Image px per sensor px of the frames (1 for the sensor's own images)."""
        return 1.0

    @abc.abstractmethod
    def frame(self) -> Frame:
        """The newest frame: (image (H, W) or (H, W, 3) uint8, exposure t UTC s, pan rad, tilt rad)."""

    @abc.abstractmethod
    def move_to(self, pan: float, tilt: float) -> None:
        """Turn the unit to the joint angles (rad) and return once it stands there."""

    @abc.abstractmethod
    def inclinometer_samples(self, n: int) -> list[tuple[float, float]]:
        """``n`` fresh inclinometer readings (x_rad = level_pitch, y_rad = level_roll)."""

    def close(self) -> None:
        """Release what the access opened (default: nothing)."""


def _axis_azel(geom: UnitGeometry, pan: float, tilt: float) -> tuple[float, float]:
    """World azimuth and elevation (rad) of the optical axis at the joint angles."""
    d = camera_pose(geom, pan, tilt)[:3, 0]
    az, el, _ = enu_to_aer(d)
    return float(az), float(el)


class OverviewStationAccess(StationAccess):
    """A station reached through the overview back end.

    ``overview`` has ``snapshot()`` (its ``stations[id]`` views carry the decoded
    preview ``image``, the ``preview`` with its exposure time, joint angles and scale,
    and the ``status``) and ``command(station, action, timeout=, **args)``. A move is the
    ``goto`` command with the optical axis's world azimuth and elevation at the wanted
    joint angles under the station's own geometry, so the station's aiming gives those
    angles back; when the reply names the angles the station chose, the access waits
    (up to ``settle_timeout`` s) until the status reports them.
    """

    def __init__(self, overview: Any, station_id: str, *, command_timeout: float = 2.0,
                 settle_timeout: float = 20.0, tolerance: float = 1e-3):
        self.overview = overview
        self.station_id = station_id
        self.deployment = overview.deployment
        self._station = self.deployment.station(station_id)  # ConfigError naming the known ids
        self.command_timeout = float(command_timeout)
        self.settle_timeout = float(settle_timeout)
        self.tolerance = float(tolerance)

    def _view(self) -> Any:
        snap = self.overview.snapshot()
        view = snap.stations.get(self.station_id)
        if view is None:
            raise OlsError(f"station {self.station_id}: not in the overview's snapshot")
        return view

    @property
    def geometry(self) -> UnitGeometry:
        geom = getattr(self._view(), "geometry", None)
        return geom if isinstance(geom, UnitGeometry) else self._station.geometry

    @property
    def image_scale(self) -> float:
        view = self._view()
        preview = getattr(view, "preview", None)
        if preview is not None and getattr(preview, "scale", None):
            return float(preview.scale)
        image = getattr(view, "image", None)
        return 1.0 if image is None else image.shape[1] / self._station.camera.width

    @property
    def camera(self) -> CameraModel:
        scale = self.image_scale
        cam = self._station.camera
        return cam if math.isclose(scale, 1.0) else cam.scaled(scale)

    def frame(self) -> Frame:
        view = self._view()
        if getattr(view, "link", "up") != "up":
            raise DeviceError(f"station {self.station_id}: link {view.link}: no live frames")
        image, preview = getattr(view, "image", None), getattr(view, "preview", None)
        if image is None or preview is None:
            raise DeviceError(f"station {self.station_id}: no preview frame has arrived yet")
        return image, float(preview.t), float(preview.pan), float(preview.tilt)

    def move_to(self, pan: float, tilt: float) -> None:
        az, el = _axis_azel(self.geometry, float(pan), float(tilt))
        reply = self.overview.command(self.station_id, "goto", timeout=self.command_timeout, az=az, el=el)
        if not getattr(reply, "ok", True):
            raise DeviceError(f"station {self.station_id}: goto refused: {getattr(reply, 'error', '')}")
        result = getattr(reply, "result", None) or {}
        if "pan" not in result or "tilt" not in result:
            return  # the station does not say where it goes: nothing to wait for
        want = (float(result["pan"]), float(result["tilt"]))
        deadline = time.monotonic() + self.settle_timeout
        while True:
            status = getattr(self._view(), "status", None)
            if status is not None and abs(status.pan - want[0]) < self.tolerance \
                    and abs(status.tilt - want[1]) < self.tolerance:
                return
            if time.monotonic() > deadline:
                raise DeviceError(f"station {self.station_id}: did not reach pan {math.degrees(want[0]):.3f}°, "
                                  f"tilt {math.degrees(want[1]):.3f}° within {self.settle_timeout:g} s")
            time.sleep(0.05)

    def inclinometer_samples(self, n: int) -> list[tuple[float, float]]:
        raise DeviceError(f"station {self.station_id}: the link does not carry inclinometer readings; "
                          "read the level at the station (or enter it) instead")
