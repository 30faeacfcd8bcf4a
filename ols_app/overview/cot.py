"""Cursor-on-Target (CoT 2.0) track events over UDP, for TAK and other C2 displays.

Coordinates go out at full precision: the shortest decimal that reads back to the same
float (well below 1e-7 degrees), never a fixed number of places.

The `how` of an event says how its position was obtained. The CoT type catalogue
(MITRE CoTtypes.xml) has no "triangulated" code: "h-t" there is *human transcribed*
(retyped), "m-g" is GPS, "m-i" mensurated, "m-f" *fused*. A position computed by a
machine from several stations' bearings and filtered over time is a fusion of sensor
data, so OLS sends "m-f" (HOW_TRIANGULATED); callers can pass another code.

`ce` and `le` are, per the CoT schema, the one-sigma circular (horizontal) and linear
(vertical) errors in metres; 9999999 means unknown.
"""
from __future__ import annotations

import ipaddress
import math
import re
import socket
import time
from datetime import datetime, timezone
from typing import Any
from urllib.parse import urlsplit
from xml.etree import ElementTree as ET

import numpy as np

from ols_app.errors import OlsError
from ols_app.overview.exports import exact_decimal

HOW_TRIANGULATED = "m-f"       # machine, fused (see module docstring)
TYPE_UNKNOWN_AIR = "a-u-A"     # atom, unknown affiliation, air
UNKNOWN_ERROR_M = 9999999.0    # CoT's value for an unknown ce/le/hae
_TYPE_RE = re.compile(r"^\w+(-\w+)*(;[^;]*)?$")
_HOW_RE = re.compile(r"^\w(-\w+)*$")


class CotError(OlsError, ValueError):
    """A CoT event or sender is misconfigured, or sending failed: the message says which."""


def cot_time(t: float) -> str:
    """UTC seconds -> CoT time, e.g. 2024-05-01T12:00:00.250Z (millisecond resolution)."""
    ms = round(float(t) * 1000.0)
    dt = datetime.fromtimestamp(ms // 1000, tz=timezone.utc)
    return dt.strftime("%Y-%m-%dT%H:%M:%S") + f".{ms % 1000:03d}Z"


def _finite(name: str, value: Any, lo: float | None = None, hi: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise CotError(f"{name}: expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v) or (lo is not None and v < lo) or (hi is not None and v > hi):
        rng = "" if lo is None else f" in [{lo}, {hi if hi is not None else 'inf'}]"
        raise CotError(f"{name}: expected a finite number{rng}, got {value!r}")
    return v


def cot_event(track_id: str, t: float, lat: float, lon: float, hae: float,
              ce: float | None, le: float | None, speed: float | None = None,
              course: float | None = None, stale_s: float = 10.0,
              cot_type: str = TYPE_UNKNOWN_AIR, how: str = HOW_TRIANGULATED,
              now: float | None = None, uid_prefix: str = "OLS-",
              callsign: str | None = None, remarks: str | None = None) -> bytes:
    """One CoT 2.0 <event> as UTF-8 XML bytes.

    t: UTC s of the position (start; stale = t + stale_s); now: UTC s the event is made
    (time; default the clock). lat/lon degrees WGS84, hae metres above the ellipsoid,
    ce/le one-sigma horizontal/vertical errors in metres (None = unknown). speed m/s and
    course rad clockwise from true north (ground track; sent as degrees); both or neither.
    """
    if not isinstance(track_id, (str, int)) or isinstance(track_id, bool) or str(track_id) == "":
        raise CotError(f"track_id: expected a non-empty string, got {track_id!r}")
    t = _finite("t", t, 0.0)
    lat = _finite("lat", lat, -90.0, 90.0)
    lon = _finite("lon", lon, -180.0, 180.0)
    hae = _finite("hae", hae)
    ce = UNKNOWN_ERROR_M if ce is None else _finite("ce", ce, 0.0)
    le = UNKNOWN_ERROR_M if le is None else _finite("le", le, 0.0)
    stale_s = _finite("stale_s", stale_s, 0.0)
    if stale_s <= 0:
        raise CotError(f"stale_s: expected a positive number of seconds, got {stale_s!r}")
    if not isinstance(cot_type, str) or not _TYPE_RE.match(cot_type):
        raise CotError(f"cot_type: expected a CoT type such as 'a-u-A', got {cot_type!r}")
    if not isinstance(how, str) or not _HOW_RE.match(how):
        raise CotError(f"how: expected a CoT how code such as 'm-f', got {how!r}")
    if (speed is None) != (course is None):
        raise CotError("speed, course: give both (m/s, rad) or neither")
    now = time.time() if now is None else _finite("now", now, 0.0)

    event = ET.Element("event", {
        "version": "2.0", "uid": f"{uid_prefix}{track_id}", "type": cot_type, "how": how,
        "time": cot_time(now), "start": cot_time(t), "stale": cot_time(t + stale_s),
    })
    ET.SubElement(event, "point", {
        "lat": exact_decimal(lat), "lon": exact_decimal(lon), "hae": exact_decimal(hae),
        "ce": exact_decimal(ce), "le": exact_decimal(le),
    })
    detail = ET.SubElement(event, "detail")
    if speed is not None:
        speed = _finite("speed", speed, 0.0)
        course_deg = math.degrees(_finite("course", course)) % 360.0
        ET.SubElement(detail, "track", {"course": exact_decimal(course_deg),
                                        "speed": exact_decimal(speed)})
    ET.SubElement(detail, "contact", {"callsign": callsign or f"{uid_prefix}{track_id}"})
    if remarks:
        ET.SubElement(detail, "remarks").text = remarks
    return ET.tostring(event, encoding="utf-8", xml_declaration=True)


def errors_from_covariance(covariance: Any) -> tuple[float, float]:
    """(ce, le) one-sigma metres from a 3x3 ENU covariance (m^2).

    ce is the standard deviation along the worst horizontal direction (square root of
    the larger eigenvalue of the east-north block): a circle that honest about the
    ellipse's long axis; le is the standard deviation of up.
    """
    cov = np.asarray(covariance, dtype=float)
    if cov.shape != (3, 3) or not np.all(np.isfinite(cov)):
        raise CotError(f"covariance: expected a finite 3x3 ENU matrix (m^2), got shape {cov.shape}")
    h = 0.5 * (cov[:2, :2] + cov[:2, :2].T)
    ce = math.sqrt(max(float(np.linalg.eigvalsh(h)[-1]), 0.0))
    le = math.sqrt(max(float(cov[2, 2]), 0.0))
    return ce, le


def parse_udp_address(address: str) -> tuple[str, int]:
    """'udp://host:port' -> (host, port); raises CotError naming what is wrong."""
    if not isinstance(address, str):
        raise CotError(f"address: expected 'udp://host:port', got {address!r}")
    parts = urlsplit(address)
    try:
        port = parts.port
    except ValueError:
        port = -1
    if parts.scheme != "udp" or not parts.hostname or port is None or not 0 < port < 65536 \
            or parts.path not in ("", "/"):
        raise CotError(f"address: expected 'udp://host:port' with a port in 1..65535, got {address!r}")
    return parts.hostname, port


class CotSender:
    """Sends CoT track events as UDP datagrams to one address ('udp://host:port').

    A multicast group (e.g. the SA group 239.2.3.1:6969) gets `ttl` hops.
    """

    def __init__(self, address: str, uid_prefix: str = "OLS-", stale_s: float = 10.0,
                 cot_type: str = TYPE_UNKNOWN_AIR, how: str = HOW_TRIANGULATED, ttl: int = 1):
        host, port = parse_udp_address(address)
        try:
            family, kind, proto, _, sockaddr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        except socket.gaierror as exc:
            raise CotError(f"address: cannot resolve host {host!r} of {address!r}: {exc}") from exc
        self.address = address
        self.sockaddr = sockaddr
        self.uid_prefix = uid_prefix
        self.stale_s = stale_s
        self.cot_type = cot_type
        self.how = how
        self.sent = 0
        self._sock = socket.socket(family, kind, proto)
        try:
            ip = ipaddress.ip_address(sockaddr[0])
            if ip.is_multicast:
                if family == socket.AF_INET6:
                    self._sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, int(ttl))
                else:
                    self._sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, int(ttl))
        except ValueError:
            pass

    def send_event(self, data: bytes) -> None:
        """Send one encoded event (one datagram)."""
        try:
            self._sock.sendto(data, self.sockaddr)
        except OSError as exc:
            raise CotError(f"CoT send to {self.address} failed: {exc.strerror or exc}") from exc
        self.sent += 1

    def send(self, track: Any, now: float | None = None) -> bytes:
        """Send a track (duck-typed: .id, .t, .lat, .lon, .alt, and .covariance (3x3 ENU
        m^2) or .sigma_m, and .velocity_enu or .speed + .heading); returns the bytes sent.
        """
        cov = getattr(track, "covariance", None)
        if cov is not None:
            ce, le = errors_from_covariance(cov)
        else:
            sigma = getattr(track, "sigma_m", None)
            ce = le = None if sigma is None else float(sigma)
        speed = course = None
        vel = getattr(track, "velocity_enu", None)
        if vel is not None:
            v = np.asarray(vel, dtype=float).reshape(-1)
            if v.shape == (3,) and np.all(np.isfinite(v)):
                speed = math.hypot(v[0], v[1])                  # ground speed
                course = math.atan2(v[0], v[1]) % (2 * math.pi)  # clockwise from north
        elif getattr(track, "speed", None) is not None and getattr(track, "heading", None) is not None:
            speed, course = float(track.speed), float(track.heading)
        stations = getattr(track, "stations", None)
        remarks = f"OLS track {track.id}" + (f" from {', '.join(stations)}" if stations else "")
        data = cot_event(track.id, track.t, track.lat, track.lon, track.alt, ce, le,
                         speed=speed, course=course, stale_s=self.stale_s,
                         cot_type=self.cot_type, how=self.how, now=now,
                         uid_prefix=self.uid_prefix, remarks=remarks)
        self.send_event(data)
        return data

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> CotSender:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["cot_event", "CotSender", "CotError", "HOW_TRIANGULATED", "TYPE_UNKNOWN_AIR",
           "errors_from_covariance", "parse_udp_address", "cot_time", "UNKNOWN_ERROR_M"]
