"""The PTU-D46 driver against the emulator through a real pty or TCP socket."""
import math
import queue
import threading
import time

import pytest

from ols_app.devices.health import Health
from ols_app.devices.ptu import (
    AngleHistoryError, PtuD46, PtuEmulator, PtuError, PtuProfile, open_ptu,
)
from ols_app.devices.ptu.profiles import D46_17, D46_70
from ols_app.errors import ConfigError, DeviceError, UnreachableError

ARCSEC = math.pi / 648000.0


def rad_per_step(arcsec):
    return arcsec * ARCSEC


def tokens(data: bytes) -> list[str]:
    return data.decode("ascii").split()


@pytest.fixture(params=["socket", "pty"])
def transport(request):
    return request.param


def emulator(profile="d46-70", transport="socket", **kw):
    return PtuEmulator(profile, pty=transport == "pty", tcp_port=0 if transport == "socket" else None, **kw)


@pytest.fixture
def emu70():
    with emulator("d46-70") as emu:
        yield emu


@pytest.fixture
def ptu70(emu70):
    ptu = PtuD46(emu70.uri, poll_hz=50)
    ptu.open()
    yield ptu
    ptu.close()


def test_handshake_on_the_wire(transport):
    with emulator("d46-17", transport, banner_delay=0.05) as emu:
        with PtuD46(emu.uri, poll_hz=0) as ptu:
            sent = tokens(emu.received_bytes())
            if transport == "socket":  # a pty drops what came before the port was opened
                assert "Initializing" in ptu.banner
        assert sent[:4] == ["FT", "ED", "CI", "I"]
        queries = ["PR", "TR", "PN", "PX", "TN", "TX", "PU", "PL", "TU", "TL"]
        assert sent[4:14] == queries
        assert sent[-2:] == ["PP", "TP"]
        assert not emu.echo and not emu.verbose and not emu.velocity_mode


def test_resolution_and_limits_are_queried_and_used():
    odd = PtuProfile("odd", pan_resolution=100.0, tilt_resolution=25.0, pan_min=-1500, pan_max=1500,
                     tilt_min=-400, tilt_max=300, upper_speed=4000, lower_speed=100, base_speed=100,
                     speed=2000, acceleration=20000, max_acceleration=40000)
    with emulator(odd) as emu, PtuD46(emu.uri, poll_hz=0) as ptu:
        lim = ptu.limits
        assert lim.pan.resolution == pytest.approx(100 * ARCSEC)
        assert lim.tilt.resolution == pytest.approx(25 * ARCSEC)
        assert (lim.pan.min_position, lim.pan.max_position) == pytest.approx((-1500 * 100 * ARCSEC, 1500 * 100 * ARCSEC))
        assert (lim.tilt.min_position, lim.tilt.max_position) == pytest.approx((-400 * 25 * ARCSEC, 300 * 25 * ARCSEC))
        assert lim.tilt.max_speed == pytest.approx(4000 * 25 * ARCSEC)
        assert lim.pan.min_speed == pytest.approx(100 * 100 * ARCSEC)
        ptu.move_to(math.radians(10.0), math.radians(-1.0), wait=True)
        # 10 deg at 100"/step = 360 steps; -1 deg at 25"/step = -144 steps
        assert emu.counted_steps() == (360, -144)
        pan, tilt, _ = ptu.angles()
        assert (pan, tilt) == pytest.approx((math.radians(10.0), math.radians(-1.0)))


def _move_time(d, b, v, a):
    t_a = (v - b) / a
    d_a = b * t_a + 0.5 * a * t_a ** 2
    if 2 * d_a <= d:
        return 2 * t_a + (d - 2 * d_a) / v
    return 2 * (-b + math.sqrt(b * b + a * d)) / a


def test_move_reaches_the_angle_in_the_trapezoid_time(emu70, ptu70):
    p = D46_70
    pan, tilt = math.radians(10.0), math.radians(-4.0)
    steps = (round(pan / rad_per_step(p.pan_resolution)), round(tilt / rad_per_step(p.tilt_resolution)))
    expected = max(_move_time(abs(s), p.base_speed, p.speed, p.acceleration) for s in steps)
    t0 = time.monotonic()
    ptu70.move_to(pan, tilt, wait=True)
    elapsed = time.monotonic() - t0
    assert emu70.counted_steps() == steps
    assert expected - 0.01 < elapsed < expected + 0.25
    got = ptu70.angles()
    assert got[:2] == pytest.approx((pan, tilt), abs=rad_per_step(p.pan_resolution))
    assert ptu70.health.health is Health.OK


def test_move_by_is_relative_to_the_target(emu70, ptu70):
    ptu70.move_to(0.05, 0.0, wait=True)
    ptu70.move_by(0.02, -0.01, wait=True)
    r = rad_per_step(D46_70.pan_resolution)
    assert emu70.counted_steps() == (round(0.05 / r) + round(0.02 / r), round(-0.01 / r))
    assert "PO" in tokens(emu70.received_bytes())  # asked the unit for its target


def test_velocity_mode_moves_the_right_way_and_stops_on_halt(emu70, ptu70):
    p0, t0, _ = ptu70.set_velocity(0.3, -0.2)
    time.sleep(0.3)
    p1, t1, _ = ptu70.angles()
    assert p1 > p0 + 0.03 and t1 < t0 - 0.02
    assert emu70.velocity_mode
    ptu70.halt()
    time.sleep(0.4)  # deceleration from 0.3 rad/s at ~2 rad/s² takes ~0.15 s
    a = ptu70.poll()
    time.sleep(0.1)
    b = ptu70.poll()
    assert a[:2] == b[:2]
    sent = tokens(emu70.received_bytes())
    assert "CV" in sent and "H" in sent
    # steps/s on the wire match the rate: 0.3 rad/s / rad per step
    assert f"PS{round(0.3 / rad_per_step(D46_70.pan_resolution))}" in sent


def test_switching_back_to_position_mode_restores_the_move_speed(emu70, ptu70):
    ptu70.set_velocity(0.1, 0.0)
    time.sleep(0.05)
    ptu70.move_to(0.0, 0.0, wait=True)
    assert emu70.counted_steps() == (0, 0)
    sent = tokens(emu70.received_bytes())
    i = sent.index("CI", 4)
    assert sent[i + 1:i + 3] == [f"PS{D46_70.speed}", f"TS{D46_70.speed}"]


def test_slaved_move_returns_when_the_move_has_ended(transport):
    with emulator("d46-70", transport) as emu, PtuD46(emu.uri, poll_hz=20) as ptu:
        ptu.slaved_move(math.radians(5.0), math.radians(3.0))
        r = rad_per_step(D46_70.pan_resolution)
        assert emu.counted_steps() == (round(math.radians(5.0) / r), round(math.radians(3.0) / r))
        sent = tokens(emu.received_bytes())
        i = sent.index("S")
        assert sent[i + 3:i + 5] == ["A", "I"] and not emu.slaved


def test_device_limit_rejection_raises_with_its_text(emu70, ptu70):
    beyond = (D46_70.pan_max + 10) * rad_per_step(D46_70.pan_resolution)
    with pytest.raises(PtuError) as err:
        ptu70.move_to(beyond, 0.0)
    assert f"Maximum allowable Pan position is {D46_70.pan_max}" == err.value.device_text
    assert err.value.command.startswith("PP")
    assert ptu70.health.health is Health.OK  # a refusal is not a link failure
    ptu70.move_to(0.01, 0.0, wait=True)  # and the link is still in step


def test_soft_limits_refuse_before_sending(emu70, ptu70):
    ptu70.set_soft_limits(pan=(-0.1, 0.1), tilt=(-0.05, 0.2))
    emu70.clear_log()
    with pytest.raises(UnreachableError, match="pan 11.459 deg is outside the soft limits"):
        ptu70.move_to(0.2, 0.0)
    with pytest.raises(UnreachableError, match="tilt"):
        ptu70.slaved_move(0.0, -0.06)
    assert not any(t.startswith(("PP", "TP", "S")) and len(t) > 2 for t in tokens(emu70.received_bytes()))


def test_soft_limit_stops_a_velocity_move_with_an_event(emu70, ptu70):
    ptu70.set_soft_limits(pan=(-1.0, 0.04))
    ptu70.set_velocity(0.3, 0.0)
    ev = ptu70.limit_events.get(timeout=2.0)
    assert (ev.axis, ev.source) == ("pan", "soft")
    time.sleep(0.3)
    pan = emu70.counted_angles()[0]
    assert 0.04 <= pan < 0.04 + 0.05  # stopped just past it (poll period plus deceleration)
    assert ptu70.set_velocity(0.3, 0.0)  # pushing further out is held at zero
    assert "PS0" in tokens(emu70.received_bytes())[-4:]


def test_unsolicited_limit_hit_arrives_as_an_event():
    small = PtuProfile("small", 185.1428, 185.1428, -300, 300, -200, 200, 2902, 57, 57, 1000, 10000, 20000)
    with emulator(small, "pty") as emu, PtuD46(emu.uri, poll_hz=50) as ptu:
        seen = queue.Queue()
        ptu.add_limit_listener(seen.put)
        ptu.set_velocity(-1.5, 0.0)
        ev = ptu.limit_events.get(timeout=3.0)
        assert (ev.axis, ev.source) == ("pan", "device")
        assert seen.get(timeout=1.0) == ev
        assert emu.counted_steps()[0] == -300
        time.sleep(0.1)
        assert ptu.angles()[0] == pytest.approx(-300 * rad_per_step(185.1428))
        assert ptu.stray_replies == 0 and ptu.resyncs == 0  # !P was not taken for a reply


def test_angles_at_follows_the_emulators_trajectory(emu70):
    with PtuD46(emu70.uri, poll_hz=50) as ptu:
        ptu.set_velocity(0.4, -0.25)
        time.sleep(0.25)
        ptu.set_velocity(-0.2, 0.3)
        time.sleep(0.25)
        hist = emu70.history()  # (t, pan steps, tilt steps) on the emulator's clock = host time
        t_end = ptu.angles()[2]
        r = rad_per_step(D46_70.pan_resolution)
        ts = [h[0] for h in hist]
        worst = 0.0
        for k in range(40):
            t = t_end - 0.45 + k * 0.01
            i = next(j for j in range(1, len(ts)) if ts[j] >= t)
            w = (t - ts[i - 1]) / (ts[i] - ts[i - 1])
            truth = [(hist[i - 1][a] + w * (hist[i][a] - hist[i - 1][a])) * r for a in (1, 2)]
            got = ptu.angles_at(t)
            worst = max(worst, abs(got[0] - truth[0]), abs(got[1] - truth[1]))
        # half a step of rounding, a few ms of timestamp error at 0.4 rad/s, the chord at speed changes
        assert worst < 0.002
        with pytest.raises(AngleHistoryError, match="after the newest"):
            ptu.angles_at(time.time() + 2.0)
        ptu.halt()


def test_pan_sign_maps_the_units_direction(emu70):
    with PtuD46(emu70.uri, poll_hz=0, pan_sign=-1) as ptu:
        ptu.move_to(0.02, 0.01, wait=True)
        r = rad_per_step(D46_70.pan_resolution)
        assert emu70.counted_steps() == (-round(0.02 / r), round(0.01 / r))
        assert ptu.angles()[:2] == pytest.approx((0.02, 0.01), abs=r)
        lim = ptu.limits.pan
        assert lim.min_position < 0 < lim.max_position


def test_several_threads_share_the_link(emu70, ptu70):
    errors = []

    def worker(k):
        try:
            for i in range(15):
                if k == 0:
                    ptu70.move_to(0.001 * i, 0.0)
                else:
                    ptu70.poll()
        except Exception as exc:  # noqa: BLE001 - collected for the assertion
            errors.append(exc)

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=20)
    assert not errors
    assert ptu70.resyncs == 0 and ptu70.stray_replies == 0


def test_bad_input_is_named(ptu70):
    with pytest.raises(ValueError, match="move_to: pan must be finite"):
        ptu70.move_to(float("nan"), 0.0)
    with pytest.raises(ValueError, match="set_velocity: tilt_rate must be a number"):
        ptu70.set_velocity(0.0, "fast")
    with pytest.raises(ValueError, match="exceeds the unit's speed bound"):
        ptu70.set_velocity(2.0, 0.0)
    with pytest.raises(ValueError, match="outside the unit's speed bounds"):
        ptu70.set_speed(pan=0.001)
    with pytest.raises(ValueError, match="axis must be one of"):
        ptu70.halt("roll")
    with pytest.raises(ValueError, match="positive"):
        ptu70.set_acceleration(tilt=-1.0)


def test_speed_and_acceleration_settings_go_out_in_steps(emu70, ptu70):
    r = rad_per_step(D46_70.pan_resolution)
    ptu70.set_speed(pan=0.5, tilt=0.25)
    ptu70.set_acceleration(pan=3.0)
    sent = tokens(emu70.received_bytes())
    assert [f"PS{round(0.5 / r)}", f"TS{round(0.25 / r)}", f"PA{round(3.0 / r)}"] == \
        [t for t in sent if t[:2] in ("PS", "TS", "PA") and len(t) > 2][-3:]


def test_open_ptu_schemes_and_errors():
    with open_ptu("sim://d46-17?transport=pty&poll_hz=10") as ptu:
        assert ptu.emulator.profile is D46_17 and ptu.emulator.pty_path
        assert ptu.limits.pan.max_position == pytest.approx(3090 * rad_per_step(185.1428))
    assert ptu.emulator._thread is None  # closed with the driver
    with pytest.raises(ConfigError, match="expected one of serial://"):
        open_ptu("http://x")
    with pytest.raises(ConfigError, match="unknown parameter.*bogus"):
        open_ptu("sim://?bogus=1")
    with pytest.raises(ConfigError, match="d46-17, d46-70"):
        open_ptu("sim://d99")
    with pytest.raises(ConfigError, match="transport"):
        open_ptu("sim://?transport=carrier-pigeon")
    with pytest.raises(DeviceError, match="/dev/ttyNOPE0"):
        open_ptu("serial:///dev/ttyNOPE0")
    with pytest.raises(DeviceError, match="127.0.0.1:1"):
        open_ptu("socket://127.0.0.1:1")


def test_health_is_judged_on_the_stations_clock(emu70):
    # a station on a simulated (or any non-host) clock: its positions are fresh on that
    # clock, however far it is from the host's (the demo's runs in June)
    start = time.time()
    clock = lambda: time.time() - start + 1.78e9  # noqa: E731
    with PtuD46(emu70.uri, poll_hz=50, clock=clock) as ptu:
        time.sleep(0.3)
        h = ptu.health
        assert h.health is Health.OK, h
        assert abs(ptu.angles()[2] - clock()) < 1.0
