"""The ZeroMQ transport over real sockets on 127.0.0.1: streams, sequence numbers and replay,
heartbeats and loss, restart on the same port, commands, previews, CURVE."""
import contextlib
import dataclasses
import socket
import threading
import time

import pytest

from ols_app.link.errors import LinkError
from ols_app.link.keys import LinkSecurity, generate_keypair
from ols_app.link.messages import Heartbeat, Hello, Observation, Preview, Reply, Status
from ols_app.link.transport import (
    Gap, StationClient, StationServer, endpoints, free_port_block, parse_address,
)

from conftest import make_samples, wait_for

pytestmark = pytest.mark.timeout(60)

FAST = dict(heartbeat_s=0.05)
QUICK = dict(lost_after_s=0.3, keepalive_s=0.1, retry_s=0.3)
S = make_samples("st1")


def obs(i, **kw):
    return dataclasses.replace(S["observation"], frame_id=i, t=S["observation"].t + i * 0.03, **kw)


@contextlib.contextmanager
def link(address, server_kw=None, client_kw=None, station="st1"):
    server = StationServer(station, address, **{**FAST, **(server_kw or {})})
    client = StationClient(station, address, **{**QUICK, **(client_kw or {})})
    try:
        yield server, client
    finally:
        client.close()
        server.close()


def observations(client, n, timeout=3.0):
    """The next n observations from the client (fewer if the timeout passes)."""
    got = []
    end = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < end:
        m = client.recv(0.05)
        if isinstance(m, Observation):
            got.append(m)
    return got


def drain(client, duration):
    out = []
    end = time.monotonic() + duration
    while time.monotonic() < end:
        m = client.recv(0.02)
        if m is not None:
            out.append(m)
    return out


@contextlib.contextmanager
def responder(server, answer=None):
    """A worker stand-in: answers every command (answer(cmd) -> Reply) until the block ends."""
    seen = []
    stop = threading.Event()

    def run():
        while not stop.is_set():
            got = server.poll_command(0.02)
            if got:
                ident, cmd = got
                seen.append(cmd)
                server.reply(ident, answer(cmd) if answer else Reply.answer(cmd, result={"did": cmd.action}))

    th = threading.Thread(target=run, daemon=True)
    th.start()
    try:
        yield seen
    finally:
        stop.set()
        th.join(2)


# ---------------------------------------------------------------- addresses
def test_addresses_and_ports():
    assert parse_address("tcp://127.0.0.1:5000") == ("127.0.0.1", 5000)
    assert endpoints("tcp://station-3.local:7000") == (
        "tcp://station-3.local:7000", "tcp://station-3.local:7001", "tcp://station-3.local:7002")
    for bad in ("udp://h:1", "tcp://h", "tcp://h:0", "tcp://h:65534", 5000, "tcp://a b:1"):
        with pytest.raises(LinkError, match="station address"):
            parse_address(bad)
    with pytest.raises(LinkError, match="not '\\*'"):
        StationClient("st1", "tcp://*:5000")
    base = free_port_block(3)
    held = [socket.create_server(("127.0.0.1", p)) for p in range(base, base + 3)]  # all bindable
    for s in held:
        s.close()


# ---------------------------------------------------------------- streams
def test_stream_messages_arrive_stamped_with_session_and_sequence(address):
    with link(address) as (server, client):
        assert wait_for(lambda: client.alive)
        sent = [server.publish(S["hello"])]
        sent += [server.publish(obs(i)) for i in range(5)]
        sent.append(server.publish(S["status"]))
        got = drain(client, 0.4)
        got = [m for m in got if not isinstance(m, Heartbeat)]
        assert got == sent  # what publish() returned is what arrived, in order
        assert [m.seq for m in got if isinstance(m, Observation)] == [1, 2, 3, 4, 5]
        assert all(m.session == server.session for m in got)
        assert got[0].seq_last == 0 and got[-1].seq_last == 5
        # the payload is the sender's, apart from the stamped numbers
        assert got[3] == dataclasses.replace(obs(2), seq=3, session=server.session)
        assert server.next_seq == 6
        assert client.hello == got[0] and client.missing == [] and client.rejected == {}


def test_heartbeats_come_at_the_set_interval(address):
    with link(address) as (server, client):
        assert wait_for(lambda: client.alive)
        drain(client, 0.05)
        beats = [m for m in drain(client, 0.6) if isinstance(m, Heartbeat)]
        assert 7 <= len(beats) <= 14, len(beats)  # 0.6 s / 0.05 s = 12
        assert all(b.session == server.session and b.station == "st1" for b in beats)


def test_without_auto_heartbeat_only_tick_sends_them(address):
    with link(address, server_kw={"auto_heartbeat": False}) as (server, client):
        assert wait_for(lambda: server.publish(S["status"]) and client.alive)  # until subscribed
        drain(client, 0.1)
        assert not [m for m in drain(client, 0.3) if isinstance(m, Heartbeat)]
        assert server.tick() is True and server.tick() is False  # not due again at once
        assert [m for m in drain(client, 0.2) if isinstance(m, Heartbeat)]


def test_lost_within_the_set_time_and_rejoins_after_a_restart_on_the_same_port(address):
    client = StationClient("st1", address, **QUICK)
    try:
        assert client.state == "never" and not client.alive and client.last_heard is None
        first = StationServer("st1", address, **FAST)
        assert wait_for(lambda: client.alive)
        assert abs(client.last_heard - time.time()) < 1.0
        for i in range(3):
            first.publish(obs(i))
        assert [o.seq for o in observations(client, 3)] == [1, 2, 3]
        old_session = client.session
        assert old_session == first.session

        first.close()  # the station process dies
        t_close = time.monotonic()
        assert wait_for(lambda: client.state == "lost", timeout=2.0)
        lost_after = time.monotonic() - t_close
        assert lost_after <= QUICK["lost_after_s"] + 0.2, lost_after

        second = StationServer("st1", address, **FAST)  # restarted, same port
        try:
            t_start = time.monotonic()
            for i in range(5):  # published before the client has reconnected
                second.publish(obs(10 + i))
            got = observations(client, 5, timeout=4.0)
            rejoin = time.monotonic() - t_start
            assert sorted(o.seq for o in got) == [1, 2, 3, 4, 5]
            assert {o.session for o in got} == {second.session} != {old_session}
            assert sorted(o.frame_id for o in got) == [10, 11, 12, 13, 14]
            assert client.state == "up" and client.session == second.session
            stats = client.stats
            assert stats["restarts"] == 1 and client.missing == [] and client.pending == 0
            assert rejoin < 3.0
        finally:
            second.close()
    finally:
        client.close()


def test_observations_published_before_the_client_listened_are_backfilled(address):
    server = StationServer("st1", address, **FAST)
    try:
        for i in range(20):
            server.publish(obs(i))
        time.sleep(0.3)  # let the server's I/O thread send them (to no one)
        with contextlib.closing(StationClient("st1", address, **QUICK)) as client:
            got = observations(client, 20)
            assert sorted(o.seq for o in got) == list(range(1, 21))  # each exactly once
            assert [o.frame_id for o in sorted(got, key=lambda o: o.seq)] == list(range(20))
            assert client.stats["refilled"] == 20 and client.missing == []
            assert not observations(client, 1, timeout=0.2)  # no duplicates follow
    finally:
        server.close()


def test_what_the_replay_buffer_no_longer_holds_is_reported(address):
    server = StationServer("st1", address, replay=5, **FAST)
    try:
        for i in range(20):
            server.publish(obs(i))
        time.sleep(0.3)  # let the server's I/O thread send them (to no one)
        with contextlib.closing(StationClient("st1", address, **QUICK)) as client:
            got = observations(client, 5)
            assert sorted(o.seq for o in got) == [16, 17, 18, 19, 20]
            assert wait_for(lambda: client.missing) == [Gap(1, 15, server.session)]
            assert client.pending == 0 and client.stats["missing"] == 15
    finally:
        server.close()


def test_without_backfill_a_client_starts_at_the_present(address):
    server = StationServer("st1", address, **FAST)
    try:
        for i in range(10):
            server.publish(obs(i))
        time.sleep(0.3)
        with contextlib.closing(StationClient("st1", address, backfill=False, **QUICK)) as client:
            assert wait_for(lambda: client.alive)
            drain(client, 0.1)
            for i in range(3):
                server.publish(obs(100 + i))
            assert [o.seq for o in observations(client, 3)] == [11, 12, 13]
            assert client.missing == [] and client.stats["refilled"] == 0
    finally:
        server.close()


def test_replayed_duplicates_are_not_delivered_twice(address):
    with link(address) as (server, client):
        assert wait_for(lambda: client.alive)
        for i in range(3):
            server.publish(obs(i))
        assert len(observations(client, 3)) == 3
        reply = client.command("replay", from_seq=1, to_seq=5)
        assert reply.ok and reply.result["replayed"] == 3 and reply.result["missing"] == [[4, 5]]
        assert reply.result["session"] == server.session
        assert not observations(client, 1, timeout=0.2)
        assert client.stats["duplicates"] == 3
        ended = client.command("replay", from_seq=1, to_seq=2, session="0123456789abcdef")
        assert not ended.ok and "has ended" in ended.error


# ---------------------------------------------------------------- commands
def test_commands_reach_the_worker_and_replies_come_back(address):
    def answer(cmd):
        if cmd.action == "zoom":
            return Reply.answer(cmd, ok=False, error="this station has no zoom lens")
        return Reply.answer(cmd, result={"did": cmd.action, "args": dict(cmd.args)})

    with link(address) as (server, client), responder(server, answer) as seen:
        reply = client.command("goto", az=1.0, el=0.2)
        assert reply.ok and reply.result == {"did": "goto", "args": {"az": 1.0, "el": 0.2}}
        assert seen[-1].station == "st1" and seen[-1].args == {"az": 1.0, "el": 0.2}
        failed = client.command("zoom", position=0.5)  # a refusal is a reply, not an exception
        assert not failed.ok and failed.error == "this station has no zoom lens"
        ident = client.send_command("halt")
        replies = [m for m in drain(client, 0.3) if isinstance(m, Reply)]
        assert [r.id for r in replies] == [ident] and replies[0].ok
        assert [c.action for c in seen] == ["goto", "zoom", "halt"]  # server-handled ones are not here
        assert server.rejected == {} and client.rejected == {}


def test_bad_arguments_fail_on_the_sender(address):
    with link(address) as (server, client):
        assert wait_for(lambda: client.alive)
        with pytest.raises(LinkError, match=r"command.args.az \('goto'\): expected a finite number in \[0, 2π\]"):
            client.command("goto", az=9.0, el=0.0)
        with pytest.raises(LinkError, match="command.action"):
            client.send_command("explode")
        assert server.poll_command(0.2) is None and server.rejected == {}


def test_an_unanswered_command_times_out_naming_station_and_action(address):
    with link(address) as (server, client):
        assert wait_for(lambda: client.alive)
        start = time.monotonic()
        with pytest.raises(LinkError, match=r"station st1: no reply to 'ping' \(command \d+\) within 0.3 s"):
            client.command("ping", timeout=0.3)
        assert 0.25 <= time.monotonic() - start < 1.0
        assert server.poll_command(0.5).__class__ is tuple  # it did arrive; the worker was slow


def test_commands_to_an_absent_station(address):
    with contextlib.closing(StationClient("st1", address, send_timeout_s=0.3, **QUICK)) as client:
        with pytest.raises(LinkError, match=r"no reply to 'halt'.*the link is never"):
            client.command("halt", timeout=0.3)
        ident = client.send_command("halt")
        reply = client.recv(2.0)
        assert isinstance(reply, Reply) and reply.id == ident and not reply.ok
        assert "not delivered within 0.3 s" in reply.error


def test_a_client_of_another_station_is_refused(address):
    server = StationServer("st1", address, **FAST)
    try:
        with contextlib.closing(StationClient("st2", address, **QUICK)) as client:
            assert wait_for(lambda: client.rejected.get("wrong_station", 0) >= 2)
            assert client.state == "never" and client.recv(0.1) is None
            reply = client.command("ping", timeout=1.0)
            assert not reply.ok and "this is station 'st1'" in reply.error
            assert server.rejected.get("wrong_station", 0) >= 1
    finally:
        server.close()


# ---------------------------------------------------------------- previews
def test_previews_latest_frame_wins(address):
    with link(address) as (server, client):
        assert wait_for(lambda: client.alive)
        first = dataclasses.replace(S["preview"], frame_id=0)
        assert wait_for(lambda: server.publish_preview(first) or client.latest_preview() is not None)
        for i in range(1, 41):
            server.publish_preview(dataclasses.replace(S["preview"], frame_id=i))
        assert wait_for(lambda: client.latest_preview().frame_id == 40)
        assert client.latest_preview() == dataclasses.replace(S["preview"], frame_id=40)
        assert client.latest_preview().frame_id == 40  # it stays ...
        assert client.new_preview().frame_id == 40 and client.new_preview() is None  # ... new_preview once
        assert not [m for m in drain(client, 0.1) if isinstance(m, Preview)]  # never in the stream
        assert client.stats["received"]["preview"] <= 41


# ---------------------------------------------------------------- usage, binding, closing
def test_server_usage_errors(address):
    server = StationServer("st1", address, **FAST)
    with pytest.raises(LinkError, match="publish_preview"):
        server.publish(S["preview"])
    with pytest.raises(LinkError, match="expected Hello, Status, Observation or Heartbeat"):
        server.publish(S["command"])
    with pytest.raises(LinkError, match=r"observation.station: expected 'st1'"):
        server.publish(dataclasses.replace(S["observation"], station="st9"))
    with pytest.raises(LinkError, match="ident must be"):
        server.reply("abc", S["reply"])
    with pytest.raises(LinkError, match="cannot bind"):
        StationServer("st1", address)
    with pytest.raises(LinkError, match="replay"):
        StationServer("st1", "tcp://127.0.0.1:1", replay=-1)
    server.close()
    server.close()  # idempotent
    with pytest.raises(LinkError, match="closed"):
        server.publish(S["status"])
    assert server.poll_command(0.1) is None
    StationServer("st1", address).close()  # the port is free again


def test_close_is_prompt_and_releases_a_waiting_command(address):
    server = StationServer("st1", address, **FAST)
    client = StationClient("st1", address, **QUICK)
    assert wait_for(lambda: client.alive)
    errors = []

    def wait():
        try:
            client.command("ping", timeout=5.0)
        except LinkError as exc:
            errors.append(str(exc))

    th = threading.Thread(target=wait)
    th.start()
    time.sleep(0.1)
    start = time.monotonic()
    client.close()
    th.join(2)
    assert time.monotonic() - start < 1.0 and not th.is_alive()
    assert errors and "closed" in errors[0]
    start = time.monotonic()
    server.close()
    assert time.monotonic() - start < 1.0


def test_the_station_knows_when_its_clients_fall_silent(address):
    server = StationServer("st1", address, **FAST)
    try:
        assert server.client_silence_s is None
        client = StationClient("st1", address, **QUICK)
        assert wait_for(lambda: server.client_silence_s is not None)
        assert wait_for(lambda: client.stats["rtt_s"] is not None)
        assert server.client_silence_s < 0.3 and client.stats["rtt_s"] < 0.1
        client.close()
        time.sleep(0.4)
        assert server.client_silence_s > 0.35
    finally:
        server.close()


# ---------------------------------------------------------------- CURVE
@pytest.fixture
def keys(tmp_path):
    generate_keypair(tmp_path / "station", "st1")
    generate_keypair(tmp_path / "overview", "overview")
    generate_keypair(tmp_path / "intruder", "intruder")
    allow = tmp_path / "allow"
    allow.mkdir()
    (allow / "overview.key").write_bytes((tmp_path / "overview" / "overview.key").read_bytes())
    return {
        "server": LinkSecurity.server(tmp_path / "station" / "st1.key_secret", allow),
        "client": LinkSecurity.client(tmp_path / "overview" / "overview.key_secret",
                                      tmp_path / "station" / "st1.key"),
        "intruder": LinkSecurity.client(tmp_path / "intruder" / "intruder.key_secret",
                                        tmp_path / "station" / "st1.key"),
        "dir": tmp_path,
    }


def test_an_allowed_key_gets_streams_and_commands(address, keys):
    server = StationServer("st1", address, keys["server"], **FAST)
    client = StationClient("st1", address, keys["client"], **QUICK)
    try:
        with responder(server):
            assert wait_for(lambda: client.alive)
            server.publish(obs(0))
            assert [o.seq for o in observations(client, 1)] == [1]
            assert client.command("ping").ok
    finally:
        client.close()
        server.close()


def test_an_unknown_key_gets_nothing_and_commands_nothing(address, keys):
    server = StationServer("st1", address, keys["server"], **FAST)
    intruder = StationClient("st1", address, keys["intruder"], **QUICK)
    plain = StationClient("st1", address, **QUICK)
    try:
        with responder(server) as seen:
            for i in range(10):
                server.publish(obs(i))
                server.publish_preview(S["preview"])
                time.sleep(0.02)
            with pytest.raises(LinkError, match=r"station st1: no reply to 'halt'"):
                intruder.command("halt", timeout=0.5)
            with pytest.raises(LinkError, match=r"no reply to 'mode'"):
                plain.command("mode", timeout=0.3, mode="idle")
            for c in (intruder, plain):
                assert c.recv(0.05) is None and c.state == "never" and c.latest_preview() is None
                assert c.stats["received"] == {}
            assert seen == []  # the worker never saw a command
        assert wait_for(lambda: server.rejected.get("unauthorised", 0) >= 1)
        assert server.rejected.get("handshake", 0) >= 1  # the plain-text client
    finally:
        intruder.close()
        plain.close()
        server.close()


class Relay:
    """A TCP relay that records what the station sends, to look at the bytes on the wire."""

    def __init__(self, listen_port, target_port):
        self.srv = socket.create_server(("127.0.0.1", listen_port))
        self.srv.settimeout(0.1)
        self.target = target_port
        self.captured = bytearray()
        self.stop = threading.Event()
        self.threads = [threading.Thread(target=self._accept, daemon=True)]
        self.threads[0].start()

    def _accept(self):
        while not self.stop.is_set():
            try:
                down, _ = self.srv.accept()
            except OSError:
                continue
            up = socket.create_connection(("127.0.0.1", self.target))
            for src, dst, rec in ((down, up, False), (up, down, True)):
                t = threading.Thread(target=self._pump, args=(src, dst, rec), daemon=True)
                t.start()
                self.threads.append(t)

    def _pump(self, src, dst, record):
        src.settimeout(0.1)
        while not self.stop.is_set():
            try:
                data = src.recv(65536)
            except socket.timeout:
                continue
            except OSError:
                break
            if not data:
                break
            if record:
                self.captured += data
            try:
                dst.sendall(data)
            except OSError:
                break
        for s in (src, dst):
            with contextlib.suppress(OSError):
                s.close()

    def close(self):
        self.stop.set()
        self.srv.close()
        for t in self.threads:
            t.join(1)


@pytest.mark.parametrize("secure", [False, True])
def test_curve_encrypts_the_stream_on_the_wire(keys, secure):
    station_base, relay_base = free_port_block(3), free_port_block(3)
    marker = "MARKER-4711"
    server = StationServer("st1", f"tcp://127.0.0.1:{station_base}", keys["server"] if secure else None, **FAST)
    relay = Relay(relay_base + 1, station_base + 1)  # only the stream socket goes through it
    client = StationClient("st1", f"tcp://127.0.0.1:{relay_base}", keys["client"] if secure else None, **QUICK)
    try:
        assert wait_for(lambda: client.alive)
        got = []
        for i in range(50):
            server.publish(obs(i, target=marker))
            got += observations(client, 1, timeout=0.05)
            if got:
                break
        assert got and got[0].target == marker  # the observation did cross the relay
        assert (marker.encode() in relay.captured) is (not secure)
        assert (b"CURVE" in relay.captured) is secure  # the mechanism named in the greeting
    finally:
        client.close()
        relay.close()
        server.close()


def test_curve_settings_errors(address, keys, tmp_path):
    with pytest.raises(LinkError, match="allow_dir"):
        StationServer("st1", address, LinkSecurity(secret_path=keys["server"].secret_path))
    with pytest.raises(LinkError, match="server_public_path"):
        StationClient("st1", address, LinkSecurity(secret_path=keys["client"].secret_path))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(LinkError, match="holds no"):
        StationServer("st1", address, LinkSecurity.server(keys["server"].secret_path, empty))
    with pytest.raises(LinkError, match="does not exist"):
        StationServer("st1", address, LinkSecurity.server(tmp_path / "none.key_secret", keys["server"].allow_dir))
    StationServer("st1", address).close()  # nothing was left bound by the failures


# ---------------------------------------------------------------- sequence bookkeeping
def test_tracker_follows_gaps_refills_and_restarts():
    from ols_app.link.transport import SequenceTracker

    t = SequenceTracker()
    assert t.observe("a", 1) and t.observe("a", 3)
    assert t.pending == {2} and t.gaps == 1
    assert t.observe("a", 2) and t.refilled == 1 and not t.pending
    assert not t.observe("a", 2) and t.duplicates == 1
    assert t.seq_last("a", 6) and t.pending == {4, 5, 6}  # a tail gap, seen from seq_last
    assert t.next_request(2) == (4, 5)
    t.answered("a", 4, 5, [(4, 4)])  # the station no longer holds 4; 5 did not come back
    assert t.missing == [Gap(4, 4, "a")] and t.pending == {5, 6}
    t.answered("a", 5, 5, [])
    t.answered("a", 5, 5, [])  # asked max_asks = 3 times in all: given up
    assert t.missing == [Gap(4, 5, "a")] and t.pending == {6}
    assert t.observe("b", 2)  # the station restarted: its old gap is lost, numbering restarts
    assert t.restarts == 1 and t.missing == [Gap(4, 6, "a")] and t.pending == {1}  # merged ranges
    assert not t.observe("a", 7) and not t.seq_last("a", 9) and t.stale == 2  # late words of the old session
    t.failed("b", 1, 1)
    assert t.missing[-1] == Gap(1, 1, "b") and not t.pending


def test_tracker_caps_what_it_waits_for_and_can_start_at_the_present():
    from ols_app.link.transport import SequenceTracker

    t = SequenceTracker(max_pending=100)
    t.seq_last("a", 250)
    assert t.missing == [Gap(1, 150, "a")] and t.pending == set(range(151, 251))
    late = SequenceTracker(backfill=False)
    assert late.seq_last("a", 10) and not late.pending and late.expected == 11
    assert late.observe("a", 11) and not late.pending
    late2 = SequenceTracker(backfill=False)
    assert late2.observe("a", 40) and not late2.pending and late2.expected == 41


def test_one_console_key_folder_serves_several_stations(tmp_path):
    from ols_app.link.keys import client_security, server_security

    console = tmp_path / "console"
    pub_console, _ = generate_keypair(console, "overview")
    servers, clients = [], []
    try:
        for sid in ("st1", "st2"):
            folder = tmp_path / sid
            pub, _ = generate_keypair(folder, sid)
            (folder / "allowed").mkdir()
            (folder / "allowed" / "overview.key").write_bytes(pub_console.read_bytes())
            (console / f"{sid}.key").write_bytes(pub.read_bytes())
        security = client_security(console)
        for sid in ("st1", "st2"):
            address = f"tcp://127.0.0.1:{free_port_block(3)}"
            servers.append(StationServer(sid, address, server_security(tmp_path / sid, sid), **FAST))
            clients.append(StationClient(sid, address, security, **QUICK))
        assert wait_for(lambda: all(c.alive for c in clients))
    finally:
        for c in clients:
            c.close()
        for s in servers:
            s.close()


STATION_PROCESS = """
import dataclasses, sys, time
sys.path.insert(0, {tests!r})
from conftest import make_samples
from ols_app.link.transport import StationServer
server = StationServer("st1", {address!r}, heartbeat_s=0.05)
obs = make_samples()["observation"]
i = 0
while True:
    server.publish(dataclasses.replace(obs, frame_id=i))
    i += 1
    time.sleep(0.01)
"""


def test_a_killed_station_process_is_lost_and_its_successor_rejoins(address):
    import os
    import signal
    import subprocess
    import sys

    code = STATION_PROCESS.format(tests=os.path.dirname(__file__), address=address)
    client = StationClient("st1", address, **QUICK)
    procs = []
    try:
        procs.append(subprocess.Popen([sys.executable, "-c", code]))
        first = observations(client, 20, timeout=10.0)
        assert len(first) == 20
        session = client.session
        os.kill(procs[0].pid, signal.SIGKILL)  # no goodbye: the kernel resets the connections
        procs[0].wait(5)
        t_kill = time.monotonic()
        assert wait_for(lambda: client.state == "lost", timeout=3.0)
        assert time.monotonic() - t_kill <= QUICK["lost_after_s"] + 0.3
        drain(client, 0.05)
        procs.append(subprocess.Popen([sys.executable, "-c", code]))
        again = []
        end = time.monotonic() + 10
        while time.monotonic() < end and len(again) < 20:
            m = client.recv(0.05)
            if isinstance(m, Observation) and m.session != session:
                again.append(m)
        assert len(again) == 20 and client.state == "up" and client.stats["restarts"] == 1
        assert sorted(o.seq for o in again)[:5] == [1, 2, 3, 4, 5]  # from its first observation on
        assert wait_for(lambda: client.pending == 0)
        # anything of the killed process that never arrived is reported, never silently lost
        assert all(g.session == session for g in client.missing)
    finally:
        client.close()
        for p in procs:
            p.kill()
            p.wait(5)
