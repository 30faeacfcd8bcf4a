"""Fuzzing: 10,000 bad messages through decode() and 10,000 through real sockets are all
rejected and counted, nothing crashes, and the link works afterwards."""
import contextlib
import dataclasses
import math
import random
import socket
import threading
import time

import msgpack
import pytest
import zmq
from hypothesis import given, settings
from hypothesis import strategies as st

from ols_app.link.codec import MAX_MESSAGE_BYTES, decode, encode
from ols_app.link.errors import LinkError
from ols_app.link.messages import MESSAGE_TYPES, Heartbeat, Observation, Reply
from ols_app.link.transport import STREAM_KINDS, StationClient, StationServer, endpoints

from conftest import make_samples, wait_for

pytestmark = pytest.mark.timeout(120)

REASONS = {"not_bytes", "oversize", "malformed", "not_map", "version", "unknown_kind", "unexpected_kind",
           "missing_field", "unknown_field", "bad_field"}
# values no top-level field of any message accepts (NaN is not one: optional numbers take it as unknown)
UNIVERSALLY_BAD = [math.inf, -math.inf, [[]], 2**64 - 1, -(2**63), b"\xff\xff\xff"]
HEADERS = [b"\xdb", b"\xc6", b"\xdd", b"\xdf"]  # str32, bin32, array32, map32


def wire(msg):
    return msgpack.unpackb(encode(msg), raw=False)


def pack(obj):
    return msgpack.packb(obj, use_bin_type=True)


def required_fields(kind):
    return [n for n, f in MESSAGE_TYPES[kind].__dataclass_fields__.items()
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]


class Fuzzer:
    """Bad messages by category; each one is invalid whatever socket it reaches.

    kinds: the kinds the receiving end accepts (sets the oversize threshold);
    foreign: valid messages that are wrong for that end (other kinds, other stations).
    """

    def __init__(self, seed, kinds=None, foreign=(), max_oversize=1_000_000):
        self.rng = random.Random(seed)
        self.samples = list(make_samples().values())
        self.valid = [encode(m) for m in self.samples]
        allowed = kinds or tuple(MESSAGE_TYPES)
        self.limit = max(MAX_MESSAGE_BYTES[k] for k in allowed)
        self.max_oversize = max_oversize
        self.foreign = list(foreign)
        self.categories = [
            self.random_bytes, self.truncated, self.trailing, self.wrong_type, self.huge_length,
            self.bad_version, self.unknown_kind, self.missing_field, self.unknown_field, self.not_map,
            self.bad_utf8, self.first_byte, self.too_deep,
        ] + ([self.foreign_message] if self.foreign else [])

    def one(self):
        cat = self.rng.choice(self.categories)
        return cat.__name__, cat()

    def oversize(self):
        return self.rng.randbytes(self.limit + self.rng.randint(1, 4000))

    def random_bytes(self):
        return self.rng.randbytes(self.rng.randint(0, 300))

    def truncated(self):
        v = self.rng.choice(self.valid)
        return v[: self.rng.randrange(0, len(v))]

    def trailing(self):
        return self.rng.choice(self.valid) + self.rng.randbytes(self.rng.randint(1, 8))

    def wrong_type(self):
        w = wire(self.rng.choice(self.samples))
        key = self.rng.choice(sorted(w["d"]))
        w["d"][key] = self.rng.choice(UNIVERSALLY_BAD)
        return pack(w)

    def huge_length(self):
        claim = self.rng.randint(2**24, 2**32 - 1).to_bytes(4, "big")
        junk = self.rng.randbytes(self.rng.randint(0, 40))
        if self.rng.random() < 0.5:
            return self.rng.choice(HEADERS) + claim + junk
        return b"\x83\xa1v\x01\xa1k\xa6status\xa1d" + self.rng.choice(HEADERS) + claim + junk

    def bad_version(self):
        w = wire(self.rng.choice(self.samples))
        w["v"] = self.rng.choice([0, 2, 99, -1, "1", None, 1.0, True])
        return pack(w)

    def unknown_kind(self):
        w = wire(self.rng.choice(self.samples))
        w["k"] = self.rng.choice(["", "observatio", "OBSERVATION", "teleport", "status ", "x" * 100])
        return pack(w)

    def missing_field(self):
        w = wire(self.rng.choice(self.samples))
        del w["d"][self.rng.choice(required_fields(w["k"]))]
        return pack(w)

    def unknown_field(self):
        w = wire(self.rng.choice(self.samples))
        w["d"][f"x_{self.rng.randrange(1000)}"] = 1
        return pack(w)

    def not_map(self):
        return pack(self.rng.choice([[1, "observation", {}], 42, "status", None, 3.5, b"\x00" * 5]))

    def bad_utf8(self):
        return b"\x83\xa1v\x01\xa1k\xa4\xff\xfe\xfd\xfc\xa1d\x80"

    def first_byte(self):
        v = self.rng.choice(self.valid)
        return bytes([self.rng.choice([0xc1, 0x90, 0x93, 0xa3, 0x00, 0x7f, 0xc0, 0xc3, 0xcb])]) + v[1:]

    def too_deep(self):
        deep = {"a": 1}
        for _ in range(self.rng.randint(12, 60)):
            deep = {"a": deep}
        return pack(wire(Reply("st1", 1.0, 1, True)) | {"d": {**wire(Reply("st1", 1.0, 1, True))["d"],
                                                             "result": deep}})

    def foreign_message(self):
        return encode(self.rng.choice(self.foreign))


EXPECTED_REASON = {
    "truncated": {"malformed"}, "trailing": {"malformed"}, "wrong_type": {"bad_field"},
    "huge_length": {"malformed"}, "bad_version": {"version"}, "unknown_kind": {"unknown_kind"},
    "missing_field": {"missing_field"}, "unknown_field": {"unknown_field"},
    "not_map": {"not_map", "malformed"}, "bad_utf8": {"malformed"}, "first_byte": {"malformed", "not_map"},
    "too_deep": {"bad_field"},
}


# ---------------------------------------------------------------- decode()
def test_ten_thousand_bad_messages_through_decode_are_all_refused_by_name():
    fuzz = Fuzzer(seed=1)
    seen: dict[str, int] = {}
    for _ in range(10_000):
        cat, data = fuzz.one()
        with pytest.raises(LinkError) as info:
            decode(data)
        reason = info.value.reason
        assert reason in REASONS, (cat, reason)
        assert reason in EXPECTED_REASON.get(cat, REASONS), (cat, reason, str(info.value))
        seen[cat] = seen.get(cat, 0) + 1
    assert len(seen) == len(fuzz.categories)  # every category was exercised
    for _ in range(20):
        with pytest.raises(LinkError) as info:
            decode(fuzz.rng.randbytes(MAX_MESSAGE_BYTES["preview"] + 1))
        assert info.value.reason == "oversize"


def test_random_mutations_never_raise_anything_but_link_error():
    rng = random.Random(2)
    valid = [encode(m) for m in make_samples().values()]
    accepted = 0
    for _ in range(3000):
        data = bytearray(rng.choice(valid))
        for _ in range(rng.randint(1, 4)):
            data[rng.randrange(len(data))] = rng.randrange(256)
        try:
            msg = decode(bytes(data))
        except LinkError as exc:
            assert exc.reason in REASONS
            continue
        accepted += 1  # a flip that stayed valid (e.g. in a float's mantissa) is a valid message
        assert decode(encode(msg)) == msg
    assert accepted < 3000


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600))
def test_arbitrary_bytes_decode_or_raise_link_error(data):
    try:
        msg = decode(data)
    except LinkError as exc:
        assert exc.reason in REASONS
    else:
        assert msg.KIND in MESSAGE_TYPES


# ---------------------------------------------------------------- real sockets
def _station_responder(server, stop_after):
    end = time.monotonic() + stop_after
    while time.monotonic() < end:
        got = server.poll_command(0.02)
        if got:
            server.reply(got[0], Reply.answer(got[1]))
            return got[1]
    return None


def _check_server_still_works(server, address):
    samples = make_samples()
    with contextlib.closing(StationClient("st1", address, lost_after_s=0.5, keepalive_s=0.1)) as client:
        assert wait_for(lambda: client.alive)
        server.publish(samples["observation"])
        got = None
        end = time.monotonic() + 3
        while got is None and time.monotonic() < end:
            m = client.recv(0.05)
            got = m if isinstance(m, Observation) else None
        assert got is not None and got.frame_id == samples["observation"].frame_id
        box = []
        th = threading.Thread(target=lambda: box.append(_station_responder(server, 3.0)))
        th.start()
        assert client.command("ping", timeout=3.0).ok
        th.join(4)
        assert box and box[0].action == "ping"


def test_six_thousand_bad_commands_at_the_station_are_counted_and_it_keeps_working(address):
    samples = make_samples()
    foreign = [samples[k] for k in MESSAGE_TYPES if k != "command"]  # right socket, wrong kinds
    foreign.append(dataclasses.replace(samples["command"], station="st9"))  # someone else's command
    fuzz = Fuzzer(seed=3, kinds=("command",), foreign=foreign)
    server = StationServer("st1", address, heartbeat_s=0.05)
    ctx = zmq.Context()
    dealer = ctx.socket(zmq.DEALER)
    dealer.setsockopt(zmq.LINGER, 0)
    dealer.setsockopt(zmq.SNDTIMEO, 5000)
    dealer.connect(endpoints(address)[0])
    try:
        n = 6000
        for i in range(n):
            r = fuzz.rng.random()
            if r < 0.02:
                dealer.send_multipart([fuzz.random_bytes() or b"x" for _ in range(fuzz.rng.randint(2, 4))])
            elif r < 0.03:
                dealer.send(fuzz.oversize())
            else:
                dealer.send(fuzz.one()[1])
        assert wait_for(lambda: sum(server.rejected.values()) >= n, timeout=20)
        time.sleep(0.1)
        counts = server.rejected
        assert sum(counts.values()) == n, counts  # each one counted exactly once
        assert counts.get("frames", 0) > 0 and counts.get("oversize", 0) > 0
        assert counts.get("unexpected_kind", 0) > 0 and counts.get("wrong_station", 0) > 0
        assert set(counts) <= REASONS | {"frames", "wrong_station"}
        assert server.poll_command(0.05) is None  # nothing reached the worker
        _check_server_still_works(server, address)
    finally:
        dealer.close()
        ctx.term()
        server.close()


def test_raw_tcp_junk_at_the_station_is_counted_and_harmless(address):
    server = StationServer("st1", address, heartbeat_s=0.05)
    rng = random.Random(4)
    try:
        host, base = "127.0.0.1", int(address.rsplit(":", 1)[1])
        for payload in (b"GET / HTTP/1.1\r\nHost: station\r\n\r\n", rng.randbytes(2000), b"\xff" * 64):
            for port in (base, base + 1, base + 2):
                with socket.create_connection((host, port)) as s:
                    s.sendall(payload)
                    time.sleep(0.02)
        assert wait_for(lambda: sum(server.rejected.values()) >= 1)
        _check_server_still_works(server, address)
    finally:
        server.close()


def test_four_thousand_bad_messages_at_a_client_are_counted_and_it_keeps_working(address):
    samples = make_samples()
    stream_foreign = [samples["command"], samples["reply"], samples["preview"],
                      dataclasses.replace(samples["heartbeat"], station="st9")]
    preview_foreign = [samples["observation"], samples["status"],
                       dataclasses.replace(samples["preview"], station="st9")]
    stream_fuzz = Fuzzer(seed=5, kinds=STREAM_KINDS, foreign=stream_foreign)
    preview_fuzz = Fuzzer(seed=6, kinds=("preview",), foreign=preview_foreign)
    _, stream_ep, preview_ep = endpoints(address)
    ctx = zmq.Context()
    pub, ppub = ctx.socket(zmq.PUB), ctx.socket(zmq.PUB)  # a fake station
    for s, ep in ((pub, stream_ep), (ppub, preview_ep)):
        s.setsockopt(zmq.LINGER, 0)
        s.setsockopt(zmq.SNDHWM, 0)  # queue everything: every message must reach the client
        s.bind(ep)
    client = StationClient("st1", address, lost_after_s=0.5, keepalive_s=0.1, retry_s=0.3)
    server = None
    try:
        beat = encode(Heartbeat("st1", time.time(), 0, session="fake"))
        assert wait_for(lambda: pub.send(beat) or client.alive)
        frame = encode(samples["preview"])
        assert wait_for(lambda: ppub.send(frame) or client.latest_preview() is not None)
        assert client.rejected == {}

        n_stream = 3500
        for i in range(n_stream):
            r = stream_fuzz.rng.random()
            if r < 0.02:
                pub.send_multipart([b"a", b"b"])
            elif r < 0.03:
                pub.send(stream_fuzz.oversize())
            else:
                pub.send(stream_fuzz.one()[1])
        assert wait_for(lambda: sum(client.rejected.values()) >= n_stream, timeout=20)

        # previews: one at a time, since the newest frame replaces an unread one by design
        n_preview = 500
        for i in range(n_preview):
            before = sum(client.rejected.values())
            ppub.send(preview_fuzz.oversize() if i % 50 == 0 else preview_fuzz.one()[1])
            assert wait_for(lambda: sum(client.rejected.values()) > before, timeout=2, step=0.0005), i
        time.sleep(0.1)
        counts = client.rejected
        assert sum(counts.values()) == n_stream + n_preview, counts
        assert counts.get("wrong_station", 0) > 0 and counts.get("unexpected_kind", 0) > 0
        assert counts.get("frames", 0) > 0 and counts.get("oversize", 0) > 0
        assert client.stats["received"].get("observation", 0) == 0  # nothing bad got through

        # still works: a valid observation from the fake station arrives ...
        good = dataclasses.replace(samples["observation"], seq=1, session="fake")
        pub.send(encode(good))
        m = client.recv(1.0)
        while isinstance(m, Heartbeat):
            m = client.recv(1.0)
        assert m == good
        # ... and a real station starting on the same port takes over
        pub.close()
        ppub.close()
        ctx.term()  # returns when the fake's listening sockets are really closed
        server = StationServer("st1", address, heartbeat_s=0.05)
        server.publish(dataclasses.replace(samples["observation"], frame_id=999))
        got = None
        end = time.monotonic() + 4
        while got is None and time.monotonic() < end:
            m = client.recv(0.05)
            got = m if isinstance(m, Observation) and m.session == server.session else None
        assert got is not None and got.frame_id == 999 and got.seq == 1
        assert client.stats["restarts"] == 1
    finally:
        client.close()
        if server is not None:
            server.close()
        if not ctx.closed:
            for s in (pub, ppub):
                s.close()
            ctx.term()
