"""The codec: wire layout, round trips, and named refusals (version, kind, fields, sizes)."""
import dataclasses
import math
import time

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ols_app.link.codec import MAX_MESSAGE_BYTES, decode, encode
from ols_app.link.errors import LinkError
from ols_app.link.messages import PROTOCOL_VERSION, Observation, Status

from conftest import T0, make_samples


def raw(msg):
    """The wire map, unpacked by msgpack alone (no codec)."""
    return msgpack.unpackb(encode(msg), raw=False)


def pack(obj):
    return msgpack.packb(obj, use_bin_type=True)


def refused(data, **kw):
    with pytest.raises(LinkError) as info:
        decode(data, **kw)
    return info.value


def test_wire_layout_is_a_versioned_map_with_the_fields(samples):
    wire = raw(samples["observation"])
    assert set(wire) == {"v", "k", "d"}
    assert wire["v"] == PROTOCOL_VERSION == 1 and wire["k"] == "observation"
    obs = samples["observation"]
    assert wire["d"]["v"] == obs.v and wire["d"]["u"] == obs.u  # a field named 'v' is safe under 'd'
    assert wire["d"]["box"] == list(obs.box)
    assert isinstance(raw(samples["preview"])["d"]["jpeg"], bytes)  # bin type, not str


def test_every_kind_round_trips(samples):
    for kind, msg in samples.items():
        assert decode(encode(msg)) == msg, kind


_angle = st.floats(0.0, 2 * math.pi)
_elev = st.floats(-math.pi / 2, math.pi / 2)
_px = st.floats(-1e5, 1e5)


@settings(max_examples=150, deadline=None)
@given(t=st.floats(0.0, 1e10), seq=st.integers(0, 2**63 - 1), az=_angle, el=_elev,
       sigma=st.floats(1e-9, math.pi), u=_px, v=_px, w=st.floats(0, 1e5), target=st.none() | st.text(max_size=64),
       state=st.sampled_from(["tracking", "reacquired", "detected"]), station=st.text(min_size=1, max_size=64))
def test_observation_round_trip_is_exact_over_the_valid_ranges(t, seq, az, el, sigma, u, v, w, target, state,
                                                               station):
    obs = Observation(station, t, seq, 7, 0.01, az, el, sigma, u, v, (u, v, w, w), -1.0, 0.5, -1, 0.0, state,
                      target or None, w)
    back = decode(encode(obs))
    assert back == obs
    assert back.az == az and back.t == t  # float64 bits survive


def test_version_mismatch_is_named(samples):
    wire = raw(samples["status"])
    err = refused(pack({**wire, "v": 2}))
    assert err.reason == "version" and "version 2" in str(err) and "speaks version 1" in str(err)
    assert err.kind == "status"
    assert refused(pack({"k": "status", "d": wire["d"]})).reason == "version"
    assert refused(pack({**wire, "v": "1"})).reason == "version"
    assert refused(pack({**wire, "v": True})).reason == "version"


def test_unknown_and_unexpected_kinds_are_named(samples):
    wire = raw(samples["status"])
    err = refused(pack({**wire, "k": "teleport"}))
    assert err.reason == "unknown_kind" and "'teleport'" in str(err) and "observation" in str(err)
    err = refused(encode(samples["observation"]), kinds=("command",))
    assert err.reason == "unexpected_kind" and "'observation'" in str(err) and "command" in str(err)


def test_missing_unknown_and_bad_fields_are_named(samples):
    wire = raw(samples["observation"])
    body = dict(wire["d"])
    del body["sigma_rad"]
    err = refused(pack({**wire, "d": body}))
    assert (err.reason, err.kind, err.field) == ("missing_field", "observation", "sigma_rad")
    assert "observation.sigma_rad: missing field" in str(err)
    err = refused(pack({**wire, "d": {**wire["d"], "colour": "red"}}))
    assert (err.reason, err.field) == ("unknown_field", "colour")
    err = refused(pack({**wire, "d": {**wire["d"], "el": 3.0}}))
    assert err.reason == "bad_field" and str(err).startswith("observation.el: expected")
    err = refused(pack({**wire, "d": {**wire["d"], "seq": True}}))  # a bool is not an integer
    assert err.reason == "bad_field" and err.field == "seq"
    err = refused(pack({**wire, "extra": 1}))
    assert err.reason == "unknown_field"
    assert refused(pack({**wire, "d": [1, 2]})).reason == "not_map"
    # session and zoom have defaults: a sender may omit them
    body = dict(raw(samples["status"])["d"])
    del body["zoom"], body["session"]
    assert decode(pack({"v": 1, "k": "status", "d": body})).zoom is None


def test_a_bad_command_still_yields_its_id(samples):
    wire = raw(samples["command"])
    err = refused(pack({**wire, "d": {**wire["d"], "args": {"az": 9.0}}}))
    assert err.kind == "command" and err.msg_id == 17 and "command.args" in str(err)


def test_malformed_bytes_are_refused(samples):
    good = encode(samples["heartbeat"])
    assert refused(good[:-1]).reason == "malformed"          # truncated
    assert refused(good + b"\x00").reason == "malformed"     # trailing bytes
    assert refused(b"").reason == "malformed"
    assert refused(b"\xc1").reason == "malformed"            # never-used msgpack byte
    assert refused(pack([1, 2, 3])).reason == "not_map"
    assert refused(msgpack.packb({"v": 1, "k": b"\xff\xfe", "d": {}}, use_bin_type=False)).reason == "malformed"
    assert refused(pack({"v": 1, "k": "heartbeat", "d": msgpack.ExtType(5, b"abc")})).reason == "malformed"
    assert refused(pack({1: 2})).reason == "malformed"       # map keys must be strings
    assert refused("not bytes").reason == "not_bytes"
    nested = b"\x91" * 5000 + b"\xc0"                        # arrays nested 5000 deep
    assert refused(nested).reason == "malformed"


@pytest.mark.parametrize("header", [b"\xdb", b"\xc6", b"\xdd", b"\xdf"])  # str32, bin32, array32, map32
def test_huge_length_headers_are_refused_without_allocating(header):
    start = time.perf_counter()
    err = refused(header + b"\xff\xff\xff\xf0" + b"a" * 32)
    assert err.reason == "malformed"
    # inside a well-formed envelope too
    env = b"\x83\xa1v\x01\xa1k\xa9heartbeat\xa1d" + header + b"\x7f\xff\xff\xff" + b"\x00" * 16
    assert refused(env).reason == "malformed"
    assert time.perf_counter() - start < 0.5


def test_oversize_is_refused_before_unpacking(samples):
    limit = MAX_MESSAGE_BYTES["command"]
    junk = b"\xc1" * (limit + 1)  # unpacking would call this malformed: the size check came first
    err = refused(junk, kinds=("command",))
    assert err.reason == "oversize" and str(limit) in str(err)
    assert refused(b"\xc1" * (limit + 1)).reason == "malformed"  # all kinds: the preview limit applies
    # a preview is fine as a preview but too large for a command socket
    big = encode(_preview_with(samples, 300_000))
    assert decode(big).KIND == "preview"
    assert refused(big, kinds=("command",)).reason == "oversize"


def test_per_kind_limit_applies_after_the_kind_is_known():
    big_status = msgpack.packb({"v": 1, "k": "status", "d": {"pad": "x" * 70_000}}, use_bin_type=True)
    err = refused(big_status)
    assert err.reason == "oversize" and err.kind == "status" and "65536" in str(err)


def _preview_with(samples, size):
    return dataclasses.replace(samples["preview"], jpeg=b"\xff\xd8" + bytes(size))


def test_encode_refuses_oversize_and_non_messages(samples):
    status = samples["status"]
    devices = {f"dev{i}": {"state": "ok", "detail": "d" * 4000} for i in range(20)}
    with pytest.raises(LinkError, match=r"status: encoded size \d+ bytes exceeds the limit of 65536"):
        encode(dataclasses.replace(status, devices=devices))
    with pytest.raises(LinkError, match="expected a link message"):
        encode({"k": "status"})


def test_decode_speed_is_fit_for_33_hz_streams():
    obs = make_samples()["observation"]
    data = encode(obs)
    n = 2000
    start = time.perf_counter()
    for _ in range(n):
        decode(data)
    per = (time.perf_counter() - start) / n
    assert per < 1e-3, f"{per * 1e6:.0f} us per observation decode"


def test_status_time_may_be_now():
    s = make_samples()["status"]
    assert decode(encode(Status(**{**s.fields_dict(), "t": time.time()}))).t > T0
