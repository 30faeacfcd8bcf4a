"""A station's devices opened from their URIs, with one health summary for the status.

The PTU and the camera are required (a station without them cannot work: a clear
DeviceError naming the device and its URI); GPS, inclinometer and zoom are optional and a
failure to open one is reported in the health instead of stopping the station.
"""
from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from ols_app.devices.camera import Camera, open_camera
from ols_app.devices.gps import open_gps
from ols_app.devices.health import Health
from ols_app.devices.inclinometer import open_inclinometer
from ols_app.devices.ptu import open_ptu
from ols_app.devices.zoom import open_zoom
from ols_app.errors import DeviceError, OlsError

_log = logging.getLogger(__name__)

OPTIONAL = ("gps", "inclinometer", "zoom")


@dataclass
class StationDevices:
    ptu: object
    camera: Camera
    gps: object | None = None
    inclinometer: object | None = None
    zoom: object | None = None
    uris: dict[str, str] = field(default_factory=dict)
    failures: dict[str, str] = field(default_factory=dict)  # optional device -> why it is absent

    @classmethod
    def open(cls, uris: dict[str, str], clock: Callable[[], float] = time.time,
             camera: Camera | None = None, zoom_calibration=None) -> "StationDevices":
        """Open every device in ``uris`` (kind -> URI); ``camera`` replaces the camera URI
        (a rendered camera of the simulator lives in this process); ``zoom_calibration``
        is the lens's position -> focal length table (a real lens needs its own)."""
        opened: list = []

        def required(kind: str, opener):
            if kind not in uris and not (kind == "camera" and camera is not None):
                raise DeviceError(f"station: no {kind} URI is configured (devices.{kind})")
            try:
                dev = opener()
            except OlsError as exc:
                for d in opened:
                    _close(d)
                raise DeviceError(f"station: cannot open the {kind} at {uris.get(kind, '<in process>')!r}: {exc}") \
                    from exc
            opened.append(dev)
            return dev

        ptu = required("ptu", lambda: open_ptu(uris["ptu"], clock=clock))
        if camera is None:
            cam = required("camera", lambda: open_camera(uris["camera"]))
        else:
            cam = camera
            cam.open()
        devs = cls(ptu=ptu, camera=cam, uris=dict(uris))
        for kind, opener in (("gps", lambda u: open_gps(u, clock=clock)),
                             ("inclinometer", lambda u: open_inclinometer(u, clock=clock)),
                             ("zoom", lambda u: open_zoom(u, calibration=zoom_calibration, clock=clock))):
            if kind not in uris:
                continue
            try:
                setattr(devs, kind, opener(uris[kind]))
            except OlsError as exc:
                devs.failures[kind] = str(exc)
                _log.warning("station: %s at %r not available: %s", kind, uris[kind], exc)
        return devs

    def health(self) -> dict[str, dict]:
        """kind -> {'state': ok|stale|failed|absent|unknown, 'detail': text} for the status."""
        out: dict[str, dict] = {}
        out["ptu"] = _reading_state(_value(self.ptu.health))
        out["camera"] = _reading_state(_value(self.camera.health))
        for kind in OPTIONAL:
            dev = getattr(self, kind)
            if dev is None:
                if kind in self.failures:
                    out[kind] = {"state": "failed", "detail": self.failures[kind][:200]}
                continue
            reading = getattr(dev, "latest", None)
            if kind == "zoom":
                out[kind] = {"state": "ok", "detail": ""}
            elif reading is not None:
                out[kind] = _reading_state(_value(reading))
        return out

    def close(self) -> None:
        for dev in (self.camera, self.zoom, self.inclinometer, self.gps, self.ptu):
            if dev is not None:
                _close(dev)


def _value(attr):
    """A Reading whether the device exposes it as a property or a method."""
    return attr() if callable(attr) else attr


def _reading_state(reading) -> dict:
    health = getattr(reading, "health", Health.UNKNOWN)
    state = {Health.OK: "ok", Health.STALE: "stale", Health.FAILED: "failed"}.get(health, "unknown")
    return {"state": state, "detail": (getattr(reading, "error", None) or "")[:200]}


def _close(dev) -> None:
    try:
        dev.close()
    except Exception:  # closing must never hide the error that made us close
        _log.exception("station: error closing %r", dev)
