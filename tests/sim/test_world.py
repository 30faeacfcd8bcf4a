import csv
import math
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from ols_app.cli import main
from ols_app.devices.gps import open_gps
from ols_app.devices.inclinometer import open_inclinometer
from ols_app.devices.ptu import open_ptu
from ols_app.engine.geodesy import LocalFrame
from ols_app.engine.kinematics import aim
from ols_app.sim.clock import SimClock
from ols_app.sim.scenario import load_scenario
from ols_app.sim.world import LED_HEIGHT_M, SimWorld

ROOT = Path(__file__).resolve().parents[2]
DEFAULT = ROOT / "resources" / "scenarios" / "default.toml"


@pytest.fixture(scope="module")
def world():
    sc = load_scenario(DEFAULT)
    with SimWorld(sc, clock=sc.clock(rate=1.0)) as w:
        yield w


def test_a_worker_reaches_the_twins_through_field_uris(world):
    st = world.station("T2")
    uris = st.device_uris()
    assert uris["ptu"].startswith("socket://127.0.0.1:") and uris["inclinometer"].startswith("serial://")
    truth = world.truth.geometry("T2")
    gps = open_gps(uris["gps"], clock=world.clock)
    inc = open_inclinometer(uris["inclinometer"], clock=world.clock)
    try:
        fixes = list(gps.fixes(duration=4.0, idle_timeout=3.0))
        assert fixes, "no GPS fix from the twin"
        enu = np.array([world.scenario.deployment.frame.to_enu(f.lat_deg, f.lon_deg, f.alt_m) for f in fixes])
        err = enu.mean(axis=0) - truth.position
        # the TRUE position (with the scenario's GPS error), not the configured one
        assert np.all(np.abs(err[:2]) < 4 * 0.8 / math.sqrt(len(fixes)) + 0.05)
        tilt = inc.read_tilt(timeout=2.0)
        assert tilt.x_rad == pytest.approx(truth.level_pitch, abs=3e-4)
        assert tilt.y_rad == pytest.approx(truth.level_roll, abs=3e-4)
    finally:
        gps.close()
        inc.close()


def test_the_camera_sees_what_the_ptu_really_points_at(world):
    # T1 aims its PTU (real driver, emulator over TCP) at the overview station's LED: the
    # rendered frame shows the LED where the TRUE chain at the TRUE joint angles puts it.
    st = world.station("T1")
    led = world.truth.eye("O") + np.array([0.0, 0.0, LED_HEIGHT_M])
    configured = st.config.geometry
    a = aim(configured, st.config.camera, point=led)
    assert a.reachable
    ptu = open_ptu(st.device_uris()["ptu"], clock=world.clock)
    try:
        ptu.move_to(a.pan, a.tilt, wait=True, timeout=30)
        time.sleep(0.5)  # the driver reports arrival on whole steps; the shafts finish the last fraction
        t_done = world.clock()
        frame = st.camera.read(timeout=5.0)
        while frame.t_exposure <= t_done:  # a frame exposed before the move ended may be queued
            frame = st.camera.read(timeout=5.0)
    finally:
        ptu.close()
    truth = st.last_frame
    assert frame.t_exposure == pytest.approx(truth.t, abs=1e-6)
    pan_true, tilt_true = st.true_joint_angles()
    assert (truth.pan, truth.tilt) == pytest.approx((pan_true, tilt_true), abs=1e-6)
    # the step-scale error of the scenario is what separates the reported from the true angle
    reported = st.truth.reported_joint_angles(pan_true, tilt_true)
    assert reported[0] == pytest.approx(st.ptu.counted_angles()[0], abs=5e-4)

    uv = st.renderer.project(truth.pose, led)
    img = frame.image.astype(float)
    x, y = int(round(uv[0])), int(round(uv[1]))
    # the same exposure rendered without the LED (same noise draw) is the exact background
    others = [o for o in world.objects(truth.t, "T1") if o.id != "led-O"]
    bg_img = st.renderer.render(truth.pose, truth.t, others, frame_index=st._frames - 1).astype(float)
    win = img[y - 4:y + 5, x - 4:x + 5]
    w = np.clip(win - bg_img[y - 4:y + 5, x - 4:x + 5], 0, None)
    assert w.max() > 40, "the LED is not visible"
    yy, xx = np.mgrid[y - 4:y + 5, x - 4:x + 5]
    c = np.array([(w * xx).sum() / w.sum(), (w * yy).sum() / w.sum()])
    assert np.hypot(*(c - uv)) < 0.5
    # and the configured (wrong) geometry would put it elsewhere: the field errors are real
    assert np.hypot(uv[0] - st.renderer.camera.cx, uv[1] - st.renderer.camera.cy) > 0.5


def test_same_seed_same_frames():
    sc = load_scenario(DEFAULT)
    imgs = []
    for _ in range(2):
        clock = SimClock(sc.start_utc + 5.0, paused=True)
        with SimWorld(sc, clock=clock, scale=0.5) as w:
            st = w.station("O")
            imgs.append(st.render(clock.now()))
    assert np.array_equal(imgs[0], imgs[1])


def test_sim_render_writes_frames_and_truth(tmp_path, capsys):
    rc = main(["sim", "render", "--scenario", str(DEFAULT), "--station", "T1", "--seconds", "0.5",
               "--scale", "0.5", "--png", "--out", str(tmp_path)])
    assert rc == 0
    pngs = sorted(tmp_path.glob("T1_*.png"))
    sc = load_scenario(DEFAULT)
    assert len(pngs) == round(0.5 * sc.camera.frame_rate_hz)
    img = cv2.imread(str(pngs[-1]), cv2.IMREAD_UNCHANGED)
    assert img.shape == (480, 640) and img.std() > 2  # a sky, not a flat page
    with open(tmp_path / "frames.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(pngs) and rows[0]["target"] == "drone1"
    with open(tmp_path / "truth_targets.csv") as fh:
        truth = list(csv.DictReader(fh))
    assert len(truth) == len(pngs)
    frame = LocalFrame(*sc.deployment.frame.origin)
    e, n, u = (float(truth[0][k]) for k in ("e", "n", "u"))
    lat, lon, h = frame.to_geodetic(np.array([e, n, u]))
    assert float(truth[0]["lat"]) == pytest.approx(float(lat), abs=1e-7)
    assert "render T1" in capsys.readouterr().err


def test_sim_render_bad_station_names_the_known_ones(tmp_path, capsys):
    rc = main(["sim", "render", "--scenario", str(DEFAULT), "--station", "NOPE", "--out", str(tmp_path)])
    assert rc == 1
    err = capsys.readouterr().err
    assert "NOPE" in err and "T1" in err
