"""Scan patterns, epipolar cue search and the rate servo, checked on the shipped deployment."""
import math
from pathlib import Path

import numpy as np
import pytest

from ols_app.config.deployment import load_deployment
from ols_app.engine import kinematics as kin
from ols_app.engine.errors import GeometryError
from ols_app.engine.steering import RateServo, ScanConfig, ray_search_points, scan_pattern

ROOT = Path(__file__).resolve().parents[2]
DEP = load_deployment(ROOT / "resources" / "deployments" / "equilateral.toml")


@pytest.mark.parametrize("sid", ["T1", "O"])
def test_scan_covers_the_sector_with_overlapping_reachable_stares(sid):
    st = DEP.station(sid)
    cfg = ScanConfig()
    stares = scan_pattern(st.geometry, st.camera, cfg)
    hfov, vfov, _ = st.camera.field_of_view()
    # the optical axis of every stare, in the station's own az/el
    axes = np.array([kin.camera_pose(st.geometry, s.pan, s.tilt)[:3, 0] for s in stares])
    az, el = kin.direction_to_local_azel(st.geometry, axes)
    rel = (az - st.geometry.heading + math.pi) % (2 * math.pi) - math.pi
    # every direction of the sector lies inside some stare's field of view (checked on a grid)
    for a in np.linspace(-cfg.half_width, cfg.half_width, 25):
        for e in np.linspace(cfg.el_min, cfg.el_max, 9):
            d = kin.local_azel_to_direction(st.geometry, st.geometry.heading + a, e)
            seen = False
            for s in stares:
                uv = kin.world_to_pixel(st.geometry, st.camera, s.pan, s.tilt, st.geometry.position + 1e4 * d)
                if np.all(np.isfinite(uv)) and 0 <= uv[0] < st.camera.width and 0 <= uv[1] < st.camera.height:
                    seen = True
                    break
            assert seen, (sid, math.degrees(a), math.degrees(e))
    assert np.all(np.abs(rel) <= cfg.half_width + 1e-9)
    assert all(st.geometry.pan_limits[0] <= s.pan <= st.geometry.pan_limits[1] for s in stares)


def test_scan_outside_the_reach_is_an_error():
    st = DEP.station("T1")
    with pytest.raises(GeometryError, match="joint limits"):
        scan_pattern(st.geometry, st.camera, ScanConfig(el_min=math.radians(80), el_max=math.radians(89)))
    with pytest.raises(GeometryError, match="el_min"):
        ScanConfig(el_min=0.5, el_max=0.2)


def test_ray_search_points_lie_on_the_ray_about_a_field_of_view_apart():
    t1, t2 = DEP.station("T1"), DEP.station("T2")
    target = np.array([600.0, 300.0, 200.0])
    o = t1.geometry.position
    d = (target - o) / np.linalg.norm(target - o)
    pts = ray_search_points(o, d, t2.geometry.position, t2.camera, 200.0, 4000.0)
    vfov = t2.camera.field_of_view()[1]
    for p in pts:  # on the ray
        r = p - o
        assert np.linalg.norm(r - (r @ d) * d) < 1e-6 * np.linalg.norm(r)
    dirs = np.array([(p - t2.geometry.position) / np.linalg.norm(p - t2.geometry.position) for p in pts])
    order = np.argsort([np.linalg.norm(p - o) for p in pts])
    gaps = [math.acos(min(1, dirs[a] @ dirs[b])) for a, b in zip(order[:-1], order[1:])]
    assert max(gaps) <= vfov  # neighbouring stares overlap: nothing along the ray is skipped
    # the true target lies within half a field of view of some stare
    to_t = (target - t2.geometry.position) / np.linalg.norm(target - t2.geometry.position)
    assert min(math.acos(min(1, u @ to_t)) for u in dirs) < vfov / 2


def test_servo_follows_a_crossing_target_with_feed_forward():
    """A target moving at constant joint rates: the loop locks on and the error settles
    to well under a pixel (the feed-forward removes the lag a pure P loop would have)."""
    servo = RateServo()
    dt, latency = 0.1, 0.03  # frame period; exposure -> command
    rate = np.array([math.radians(2.0), math.radians(-0.5)])
    wanted0 = np.array([0.3, 0.1])
    ptu = np.array([0.25, 0.12])  # joint angles at the command time
    cmd = np.zeros(2)
    errs = []
    for k in range(120):
        t = k * dt  # exposure of frame k
        now = t + latency
        cmd = np.array(servo.update(t, tuple(wanted0 + rate * t), now, tuple(ptu)))
        ptu = ptu + cmd * dt  # the unit runs at that rate until the next command
        errs.append(np.abs(wanted0 + rate * (now + dt) - ptu))  # off-centre at the next command
    app = DEP.station("T1").camera.angle_per_pixel
    assert np.max(errs[-30:]) < 0.5 * app
    assert np.allclose(servo.rate, rate, rtol=0.05)


def test_ray_search_looks_where_drones_fly_first():
    """A low bearing ray climbs with range: its far end is high above anything a drone
    does. The stares at drone heights come first."""
    t1, t2 = DEP.station("T1"), DEP.station("T2")
    target = np.array([600.0, 300.0, 200.0])
    o = t1.geometry.position
    d = (target - o) / np.linalg.norm(target - o)
    pts = ray_search_points(o, d, t2.geometry.position, t2.camera, 200.0, 8000.0)
    heights = np.array([p[2] for p in pts])
    inside = (heights >= 20.0) & (heights <= 600.0)
    assert inside.any() and not inside.all()  # the ray leaves the band
    first_out = int(np.argmin(inside))
    assert inside[:first_out].all() and not inside[first_out:].any()  # all the band's stares first
    outside = np.maximum(20.0 - heights, heights - 600.0)[first_out:]
    assert np.all(np.diff(outside) >= 0.0)  # then the nearest to it
