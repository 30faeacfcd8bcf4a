"""Shared pieces of the link tests: one valid message of each kind, free addresses, waiting."""
import math
import time

import pytest

from ols_app.engine.camera_model import CameraModel
from ols_app.link.messages import Command, Heartbeat, Hello, Observation, Preview, Reply, Status
from ols_app.link.transport import free_port_block

T0 = 1_750_000_000.0  # a UTC time in 2025
JPEG = b"\xff\xd8\xff\xe0" + bytes(range(256)) * 4 + b"\xff\xd9"  # markers are all the codec checks


def camera_dict():
    return CameraModel(width=1920, height=1080, fx=2000.0, fy=2000.0, cx=959.5, cy=539.5).to_dict()


def make_samples(station="st1"):
    """One valid message of each kind, with every optional part filled in."""
    return {
        "hello": Hello(station, T0, "station", "ols 0.1", 1, ("track", "cue", "zoom"), camera_dict(),
                       1920, 1080, 0),
        "status": Status(station, T0 + 1, "track",
                         {"ptu": {"state": "ok", "detail": ""}, "camera": {"state": "stale", "detail": "late"}},
                         {"fix": True, "lat": 47.5, "lon": 8.25, "alt": 450.0, "sigma_h": 2.5},
                         {"source": "gps-pps", "offset_s": 1e-4, "quality": "good"},
                         0.5, 0.1, 0.01, -0.02, 1.2, 0.1, 30.0,
                         {"id": 3, "state": "tracking", "confidence": 0.9, "target": "T7"}, 0, zoom=0.25),
        "observation": Observation(station, T0 + 2, 0, 1234, 0.005, 1.2, 0.15, 2e-4, 961.25, 540.5,
                                   (950.0, 530.0, 22.5, 21.0), 0.51, 0.12, 3, 0.87, "tracking", "T7", 21.5),
        "preview": Preview(station, T0 + 3, 1234, JPEG, 480, 270, 0.25,
                           {"box": [950, 530, 22.5, 21], "detections": [[961.25, 540.5, 21.5]],
                            "track_id": 3, "state": "tracking"},
                           1.2, 0.15, 0.51, 0.12),
        "command": Command(station, T0 + 4, 17, "cue",
                           {"az": 2.0, "el": 0.3, "target": "T7", "appearance": b"\x01\x02\x03",
                            "position": [100.0, 2000.0, 300.0], "velocity": [5.0, -3.0, 0.0]}),
        "reply": Reply(station, T0 + 5, 17, True, None, {"slewing": True, "eta_s": 1.5, "path": [1, 2]}),
        "heartbeat": Heartbeat(station, T0 + 6, 0),
    }


@pytest.fixture
def samples():
    return make_samples()


@pytest.fixture
def address():
    return f"tcp://127.0.0.1:{free_port_block(3)}"


def wait_for(predicate, timeout=3.0, step=0.005):
    """Poll predicate() until it is true; return its last value."""
    end = time.monotonic() + timeout
    while True:
        value = predicate()
        if value or time.monotonic() > end:
            return value
        time.sleep(step)


@pytest.fixture
def waiter():
    return wait_for


TAU = 2 * math.pi
