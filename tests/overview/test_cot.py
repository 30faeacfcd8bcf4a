"""Cursor-on-Target events over a real UDP socket."""
from __future__ import annotations

import math
import socket
from datetime import datetime, timezone
from types import SimpleNamespace
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from ols_app.overview.cot import (HOW_TRIANGULATED, CotError, CotSender, cot_event, cot_time,
                                  errors_from_covariance)

T0 = 1_714_564_800.25


def parse_time(text: str) -> float:
    return datetime.strptime(text, "%Y-%m-%dT%H:%M:%S.%fZ").replace(tzinfo=timezone.utc).timestamp()


@pytest.fixture
def receiver():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    yield sock
    sock.close()


def rotated_cov(angle: float, sd_major: float, sd_minor: float, sd_up: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    r = np.array([[c, -s], [s, c]])
    cov = np.zeros((3, 3))
    cov[:2, :2] = r @ np.diag([sd_major ** 2, sd_minor ** 2]) @ r.T
    cov[2, 2] = sd_up ** 2
    return cov


def test_track_event_arrives_over_udp(receiver):
    port = receiver.getsockname()[1]
    track = SimpleNamespace(id="T12", t=T0, lat=47.376887654321098, lon=-122.54167891234567,
                            alt=1234.5678901234, covariance=rotated_cov(0.5, 4.0, 1.5, 3.0),
                            velocity_enu=np.array([3.0, -4.0, 0.5]), stations=("north", "east"))
    with CotSender(f"udp://127.0.0.1:{port}", stale_s=15.0) as sender:
        sent = sender.send(track, now=T0 + 0.5)
        assert sender.sent == 1
    data, _ = receiver.recvfrom(65536)
    assert data == sent
    event = ET.fromstring(data)
    assert event.tag == "event"
    assert event.get("version") == "2.0" and event.get("uid") == "OLS-T12"
    assert event.get("type") == "a-u-A"
    assert event.get("how") == HOW_TRIANGULATED == "m-f"
    assert parse_time(event.get("start")) == pytest.approx(T0, abs=1e-3)
    assert parse_time(event.get("time")) == pytest.approx(T0 + 0.5, abs=1e-3)
    assert parse_time(event.get("stale")) - parse_time(event.get("start")) == pytest.approx(15.0, abs=1e-3)

    point = event.find("point")
    assert float(point.get("lat")) == track.lat            # full precision, bit for bit
    assert float(point.get("lon")) == track.lon
    assert float(point.get("hae")) == track.alt
    assert len(point.get("lat").split(".")[1]) > 7
    assert float(point.get("ce")) == pytest.approx(4.0, rel=1e-12)   # the ellipse's long axis
    assert float(point.get("le")) == pytest.approx(3.0, rel=1e-12)

    trk = event.find("detail/track")
    assert float(trk.get("speed")) == pytest.approx(5.0)             # ground speed of (3, -4)
    # (3 east, -4 north) heads south-east: 180 - atan(3/4) degrees from north.
    assert float(trk.get("course")) == pytest.approx(180.0 - math.degrees(math.atan(0.75)))
    assert "north, east" in event.find("detail/remarks").text


def test_event_without_motion_or_errors():
    ev = ET.fromstring(cot_event("7", T0, 0.0, 0.0, 0.0, None, None, now=T0))
    assert ev.find("detail/track") is None
    assert float(ev.find("point").get("ce")) == float(ev.find("point").get("le")) == 9999999.0
    assert ev.get("uid") == "OLS-7"
    ev = ET.fromstring(cot_event("7", T0, 1.0, 2.0, 3.0, 1.0, 2.0, speed=0.0, course=-math.pi / 2,
                                 how="m-a", cot_type="a-h-A-M-F-Q", now=T0))
    assert float(ev.find("detail/track").get("course")) == pytest.approx(270.0)
    assert ev.get("how") == "m-a" and ev.get("type") == "a-h-A-M-F-Q"


def test_sigma_fallback_and_speed_heading(receiver):
    port = receiver.getsockname()[1]
    track = SimpleNamespace(id="T3", t=T0, lat=1.0, lon=2.0, alt=3.0, sigma_m=2.5,
                            speed=10.0, heading=math.radians(30.0))
    with CotSender(f"udp://localhost:{port}") as sender:
        sender.send(track, now=T0)
    ev = ET.fromstring(receiver.recvfrom(65536)[0])
    assert float(ev.find("point").get("ce")) == float(ev.find("point").get("le")) == 2.5
    assert float(ev.find("detail/track").get("course")) == pytest.approx(30.0)
    assert float(ev.find("detail/track").get("speed")) == 10.0


def test_errors_from_covariance_matches_construction():
    for angle in np.linspace(0, math.pi, 7):
        ce, le = errors_from_covariance(rotated_cov(angle, 7.0, 2.0, 0.5))
        assert ce == pytest.approx(7.0, rel=1e-12) and le == pytest.approx(0.5, rel=1e-12)


def test_cot_time_format():
    assert cot_time(0.0) == "1970-01-01T00:00:00.000Z"
    assert cot_time(86400 * 365 + 3661.2346) == "1971-01-01T01:01:01.235Z"


def test_bad_input_is_named():
    for address in ("tcp://127.0.0.1:6969", "udp://127.0.0.1", "udp://127.0.0.1:70000",
                    "127.0.0.1:6969", "udp://:6969", 6969):
        with pytest.raises(CotError, match="address"):
            CotSender(address)
    cases = [
        (dict(lat=91.0), "lat"), (dict(lon=-181.0), "lon"), (dict(hae=math.nan), "hae"),
        (dict(ce=-1.0), "ce"), (dict(t=math.inf), "t"), (dict(speed=1.0), "speed, course"),
        (dict(how="triangulated!"), "how"), (dict(cot_type=""), "cot_type"),
        (dict(stale_s=0.0), "stale_s"), (dict(track_id=""), "track_id"),
    ]
    base = dict(track_id="T", t=T0, lat=1.0, lon=2.0, hae=3.0, ce=1.0, le=1.0)
    for change, name in cases:
        with pytest.raises(CotError, match=f"^{name}"):
            cot_event(**{**base, **change})
    with pytest.raises(CotError, match="covariance"):
        errors_from_covariance(np.eye(2))
