"""Message construction: every field's type and range is checked, errors name kind, field, expectation."""
import dataclasses
import math
import time

import numpy as np
import pytest

from ols_app.errors import OlsError
from ols_app.link.errors import LinkError
from ols_app.link.messages import ACTION_ARGS, ACTIONS, MESSAGE_TYPES, Command, Heartbeat, Reply


def bad(msg, **changes):
    """Rebuild msg with changes; return the LinkError it raises."""
    with pytest.raises(LinkError) as info:
        dataclasses.replace(msg, **changes)
    return info.value


def test_samples_are_valid_and_link_error_is_an_ols_error(samples):
    assert set(samples) == set(MESSAGE_TYPES)
    assert issubclass(LinkError, OlsError)
    for kind, msg in samples.items():
        assert msg.KIND == kind


def test_numbers_are_normalised_to_python_types(samples):
    obs = dataclasses.replace(samples["observation"], az=np.float32(1.5), frame_id=np.int64(9), u=961,
                              box=[1, 2, 3, 4])
    assert type(obs.az) is float and obs.az == pytest.approx(1.5)
    assert type(obs.frame_id) is int and obs.frame_id == 9
    assert type(obs.u) is float and obs.box == (1.0, 2.0, 3.0, 4.0)


@pytest.mark.parametrize("field, value, expected", [
    ("az", 7.0, "[0, 2π]"),
    ("az", -0.1, "[0, 2π]"),
    ("az", math.nan, "finite"),
    ("el", math.pi / 2 + 1e-9, "[-π/2, π/2]"),
    ("sigma_rad", 0.0, "(0, π]"),
    ("sigma_rad", math.inf, "finite"),
    ("pan", 7.0, "[-2π, 2π]"),
    ("tilt", -3.2, "[-π, π]"),
    ("t", -1.0, "UTC s"),
    ("seq", -1, "integer"),
    ("seq", True, "integer"),
    ("frame_id", 1.5, "integer"),
    ("u", "961", "finite number"),
    ("box", (1, 2, 3), "box"),
    ("box", (1, 2, -3, 4), "w >= 0"),
    ("state", "flying", "'tracking', 'reacquired', 'detected'"),
    ("target", 5, "string"),
    ("target", "x" * 65, "at most 64"),
    ("station", "", "non-empty"),
    ("exposure_s", 61.0, "[0, 60]"),
    ("score", math.nan, "finite"),
    ("track_id", -2, "[-1,"),
])
def test_observation_field_errors_name_kind_field_and_expectation(samples, field, value, expected):
    err = bad(samples["observation"], **{field: value})
    text = str(err)
    assert text.startswith(f"observation.{field}"), text
    assert expected in text
    assert err.reason == "bad_field" and err.kind == "observation" and err.field.startswith(field)


def test_angle_ranges_follow_the_conventions(samples):
    obs = samples["observation"]
    # the edges are inside: azimuth 0 and 2π are both north, elevation ±π/2 the zenith and nadir
    for az in (0.0, 2 * math.pi):
        assert dataclasses.replace(obs, az=az).az == az
    for el in (-math.pi / 2, math.pi / 2):
        assert dataclasses.replace(obs, el=el).el == el


@pytest.mark.parametrize("changes, path, expected", [
    ({"mode": "flying"}, "status.mode", "'idle'"),
    ({"devices": {"ptu": {"state": "broken"}}}, "status.devices['ptu'].state", "'ok', 'stale'"),
    ({"devices": {"ptu": {"state": "ok", "colour": "red"}}}, "status.devices['ptu']", "unknown key 'colour'"),
    ({"devices": {"": {"state": "ok"}}}, "status.devices", "bad key"),
    ({"gps": {"fix": True, "lat": None, "lon": 8.0, "alt": 400.0}}, "status.gps.lat", "when fix is true"),
    ({"gps": {"fix": True, "lat": 91.0, "lon": 8.0, "alt": 400.0}}, "status.gps.lat", "[-90, 90] deg"),
    ({"gps": {"lat": 1.0}}, "status.gps.fix", "the key is missing"),
    ({"clock": {"offset_s": 0.0}}, "status.clock.source", "the key is missing"),
    ({"track": {"id": 1, "state": "tracking", "confidence": 1.5}}, "status.track.confidence", "[0, 1]"),
    ({"fps": -1.0}, "status.fps", "[0, 100000]"),
    ({"pan_rate": 25.0}, "status.pan_rate", "rad/s"),
    ({"zoom": math.inf}, "status.zoom", "finite"),
])
def test_status_nested_fields_are_checked(samples, changes, path, expected):
    text = str(bad(samples["status"], **changes))
    assert text.startswith(path) and expected in text, text


def test_optional_numbers_take_nan_as_unknown(samples):
    st = dataclasses.replace(samples["status"], zoom=math.nan, seq_last=-1,
                             gps={"fix": True, "lat": 47.0, "lon": 8.0, "alt": math.nan, "sigma_h": math.nan})
    assert st.zoom is None and st.gps["alt"] is None and st.gps["sigma_h"] is None  # a 2D fix
    assert dataclasses.replace(samples["status"], devices={"gps": {"state": "unknown"}}).devices["gps"]["state"] \
        == "unknown"


def test_status_fills_optional_keys_and_accepts_absent_parts(samples):
    st = dataclasses.replace(samples["status"], gps=None, track=None, zoom=None,
                             devices={"ptu": {"state": "absent"}}, clock={"source": "system"})
    assert st.devices == {"ptu": {"state": "absent", "detail": ""}}
    assert st.clock == {"source": "system", "offset_s": None, "quality": "unknown", "sigma_s": None}
    gps = dataclasses.replace(samples["status"], gps={"fix": False}).gps
    assert gps["fix"] is False and gps["lat"] is None


def test_hello_checks_the_camera_model_and_capabilities(samples):
    hello = samples["hello"]
    cam = dict(hello.camera)
    del cam["fx"]
    assert "hello.camera" in str(bad(hello, camera=cam)) and "fx" in str(bad(hello, camera=cam))
    assert "hello.camera" in str(bad(hello, camera={**hello.camera, "width": -5}))
    assert "hello.capabilities[1]" in str(bad(hello, capabilities=("track", 3)))
    assert "hello.width" in str(bad(hello, width=0))
    assert dataclasses.replace(hello, capabilities=["a", "b"]).capabilities == ("a", "b")


def test_preview_checks_jpeg_bytes_and_overlay(samples):
    pv = samples["preview"]
    assert "JPEG" in str(bad(pv, jpeg=b"\x89PNG\r\n\x1a\n"))
    assert "JPEG" in str(bad(pv, jpeg=b"\xff\xd8" + bytes(2_000_000)))
    assert "preview.scale" in str(bad(pv, scale=0.0))
    assert "preview.overlay.detections[0]" in str(bad(pv, overlay={"detections": [[1.0, 2.0]]}))
    assert "unknown key 'label'" in str(bad(pv, overlay={"label": "x"}))
    filled = dataclasses.replace(pv, overlay={}).overlay
    assert filled == {"box": None, "detections": [], "track_id": None, "state": None, "target": None, "mode": None}


@pytest.mark.parametrize("action, args", [
    ("mode", {"mode": "scan"}), ("rates", {"pan_rate": 0.1, "tilt_rate": -0.2}),
    ("goto", {"az": 0.0, "el": 0.5}), ("select", {"box": [10, 20, 30, 40], "frame_id": 5}),
    ("halt", {}), ("zoom", {"position": 0.5}), ("replay", {"from_seq": 1, "to_seq": 10}),
    ("ping", {}), ("hello", {}), ("keepalive", {}),
    ("stationing", {"method": "sun", "points": [[1.0, 2.0]], "note": None}),
    ("rectification", {"beta": 0.001, "enable": True}),
    ("cue", {"az": 1.0, "el": 0.2, "target": "T1"}),
    ("cue", {"target": "T1", "position": [1.0, 2.0, 3.0], "velocity": [0.0, 1.0, 0.0], "appearance": None}),
    ("cue", {"target": "T1", "ray": {"origin": [0.0, 0.0, 2.0], "direction": [0.0, 1.0, 0.1],
                                     "range_min": 200.0, "range_max": 4000.0}}),
    ("appearance", {}),
])
def test_every_action_accepts_its_arguments(action, args):
    cmd = Command("st1", 1.0, 1, action, args)
    assert cmd.action == action
    for key, value in args.items():
        got = cmd.args[key]
        assert got == (tuple(value) if key == "box" else value)


def test_cue_fills_what_is_absent_but_leaves_out_az_el_and_ray_ranges():
    cmd = Command("st1", 1.0, 1, "cue", {"target": "T1", "ray": {"origin": [0, 0, 2], "direction": [0, 1, 0]}})
    assert cmd.args == {"target": "T1", "position": None, "velocity": None, "appearance": None,
                        "ray": {"origin": [0.0, 0.0, 2.0], "direction": [0.0, 1.0, 0.0]}}
    assert cmd.args["ray"].get("range_min", 200.0) == 200.0  # the receiver's default applies


def test_every_action_has_an_argument_schema():
    assert set(ACTION_ARGS) == set(ACTIONS)


@pytest.mark.parametrize("action, args, path, expected", [
    ("mode", {"mode": "fault"}, "command.args.mode", "'idle', 'scan', 'track', 'manual'"),
    ("mode", {}, "command.args.mode", "the key is missing"),
    ("rates", {"pan_rate": 0.1, "tilt_rate": math.inf}, "command.args.tilt_rate", "finite"),
    ("goto", {"az": 1.0, "el": 2.0}, "command.args.el", "[-π/2, π/2]"),
    ("cue", {"az": 1.0, "el": 0.1, "target": "T1", "position": [1.0, 2.0]}, "command.args.position", "[e, n, u]"),
    ("cue", {"az": 1.0, "el": 0.1, "target": "T1", "appearance": bytes(200_001)}, "command.args.appearance",
     "200000 bytes"),
    ("select", {"box": [1, 2, 3, 4], "frame_id": -1}, "command.args.frame_id", "integer"),
    ("cue", {"target": "T1"}, "command.args", "position [e, n, u], a ray {origin, direction} or az/el"),
    ("cue", {"target": "T1", "az": 1.0}, "command.args.el", "az and el given together"),
    ("cue", {"target": "T1", "ray": {"origin": [0, 0, 0], "direction": [0, 0, 0]}}, "command.args.ray.direction",
     "non-zero"),
    ("cue", {"target": "T1", "ray": {"origin": [0, 0, 0]}}, "command.args.ray.direction", "the key is missing"),
    ("cue", {"target": "T1", "ray": {"origin": [0, 0, 0], "direction": [0, 1, 0], "range_min": 500.0,
                                     "range_max": 100.0}}, "command.args.ray.range_max", "range_min <= range_max"),
    ("halt", {"now": True}, "command.args", "unknown key 'now'"),
    ("replay", {"from_seq": 10, "to_seq": 5}, "command.args.to_seq", "from_seq <= to_seq"),
    ("replay", {"from_seq": 1, "to_seq": 200_000}, "command.args.to_seq", "from_seq + 100000"),
    ("stationing", {"x": math.nan}, "command.args['x']", "finite float"),
    ("stationing", {"x": {1: 2}}, "command.args['x']", "map keys are strings"),
])
def test_command_arguments_are_checked_per_action(action, args, path, expected):
    with pytest.raises(LinkError) as info:
        Command("st1", 1.0, 42, action, args)
    text = str(info.value)
    assert text.startswith(path) and f"('{action}')" in text and expected in text, text
    assert info.value.msg_id == 42  # the station can still answer command 42 with the error


def test_unknown_action_and_deep_payloads_are_refused():
    with pytest.raises(LinkError, match=r"command.action: expected one of 'mode'"):
        Command("st1", 1.0, 1, "selfdestruct", {})
    deep = {"a": None}
    for _ in range(20):
        deep = {"a": deep}
    with pytest.raises(LinkError, match="nesting <= 8"):
        Command("st1", 1.0, 1, "stationing", deep)


def test_reply_needs_an_error_text_when_not_ok(samples):
    with pytest.raises(LinkError, match=r"reply.error: expected a text"):
        Reply("st1", 1.0, 3, False)
    cmd = samples["command"]
    answer = Reply.answer(cmd, ok=False, error="PTU failed", result={"code": 7})
    assert (answer.station, answer.id, answer.ok, answer.error, answer.result) == (cmd.station, cmd.id, False,
                                                                                  "PTU failed", {"code": 7})
    assert abs(Reply.answer(cmd).t - time.time()) < 5


def test_heartbeat_and_session_defaults(samples):
    hb = Heartbeat("st1", 1.0, 5)
    assert hb.session == "" and hb.seq_last == 5
    assert "heartbeat.seq_last" in str(bad(hb, seq_last=-3))
    assert "observation.session" in str(bad(samples["observation"], session="s" * 65))


def test_long_values_are_shortened_in_error_texts(samples):
    text = str(bad(samples["observation"], station="x" * 100_000))
    assert len(text) < 300
