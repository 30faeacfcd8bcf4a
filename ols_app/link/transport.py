"""ZeroMQ transport of the station link: the station's server and the overview's client.

A station at ``tcp://HOST:PORT`` binds three sockets: ROUTER at PORT (commands in,
replies out, plus replayed observations for the client that asked), PUB at PORT+1
(hello, status, observation, heartbeat) and PUB at PORT+2 (previews only). A client
connects DEALER, SUB and SUB to them; ZeroMQ reconnects by itself when a station restarts.

Each end runs one I/O thread that owns all its sockets (ZeroMQ sockets are not
thread-safe); the public methods hand work to it through a queue and a wake-up pipe, so
they may be called from any thread.

No observation is lost silently: the server numbers observations 1, 2, ... per session
(a random id per server instance) and keeps the last `replay` of them. The client tracks
the numbers; a gap (seen from a later observation or from `seq_last` in a heartbeat,
status or hello) is asked for with a 'replay' command, and whatever the station no longer
holds is reported in `StationClient.missing`. A new session id means the station
restarted: the old session's unfilled gaps are reported and numbering starts again.

Malformed or unauthorised traffic never crashes either end: it is dropped and counted by
reason in `rejected`.
"""
from __future__ import annotations

import itertools
import logging
import os
import queue
import random
import re
import secrets
import socket
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, replace
from typing import Any, Callable, NamedTuple

import zmq
from zmq.utils.monitor import recv_monitor_message

from ols_app.link.codec import MAX_MESSAGE_BYTES, decode, encode
from ols_app.link.errors import LinkError
from ols_app.link.keys import LinkSecurity, allowed_keys
from ols_app.link.messages import (
    MAX_TEXT_LEN, STATION, Command, Heartbeat, Hello, Message, Observation, Preview, Reply,
    Status, _FieldError,
)

log = logging.getLogger(__name__)

STREAM_KINDS = ("hello", "status", "observation", "heartbeat")
DEALER_KINDS = ("reply", "observation", "hello")  # what a station sends one client directly

_RECONNECT_MS = 100
_RECONNECT_MAX_MS = 500
_AUTH_EVENTS = (zmq.EVENT_HANDSHAKE_FAILED_AUTH | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
                | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL)
_ADDRESS = re.compile(r"^tcp://(?P<host>\*|\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(?P<port>[0-9]{1,5})$")


# ---------------------------------------------------------------- addresses
def parse_address(address: str) -> tuple[str, int]:
    """(host, port) of ``tcp://HOST:PORT``; PORT+2 must still be a valid port."""
    m = _ADDRESS.match(address) if isinstance(address, str) else None
    if not m:
        raise LinkError(f"station address {address!r}: expected 'tcp://HOST:PORT'", reason="address")
    port = int(m.group("port"))
    if not 1 <= port <= 65533:
        raise LinkError(f"station address {address!r}: port must be 1..65533 (PORT+1 and PORT+2 "
                        "are used too)", reason="address")
    return m.group("host"), port


def endpoints(address: str) -> tuple[str, str, str]:
    """(commands, streams, previews) endpoints: PORT, PORT+1, PORT+2."""
    host, port = parse_address(address)
    return tuple(f"tcp://{host}:{port + i}" for i in range(3))  # type: ignore[return-value]


def free_port_block(count: int = 3, host: str = "127.0.0.1", attempts: int = 200) -> int:
    """A random base port whose `count` consecutive ports are free now (for tests and demos)."""
    rng = random.SystemRandom()
    for _ in range(attempts):
        base = rng.randrange(20000, 60000 - count)
        held = []
        try:
            for p in range(base, base + count):
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                held.append(s)
                s.bind((host, p))
            return base
        except OSError:
            continue
        finally:
            for s in held:
                s.close()
    raise LinkError(f"no block of {count} free ports found on {host}", reason="address")


def _station_name(name: Any) -> str:
    try:
        return STATION("station", name)
    except _FieldError as exc:
        raise LinkError(f"station name: expected {exc.expected}, got {name!r}",
                        reason="bad_field", field="station") from None


class Gap(NamedTuple):
    """Observation seqs first..last (inclusive) of a session that could not be refilled."""

    first: int
    last: int
    session: str


# ---------------------------------------------------------------- shared machinery
class _Waker:
    """A pipe the I/O thread polls, so other threads can wake it without touching a socket."""

    def __init__(self) -> None:
        self.r, self.w = os.pipe()
        os.set_blocking(self.r, False)
        os.set_blocking(self.w, False)
        self._lock = threading.Lock()
        self._closed = False

    def wake(self) -> None:
        with self._lock:
            if self._closed:
                return
            try:
                os.write(self.w, b"x")
            except BlockingIOError:  # pipe full: a wake-up is pending anyway
                pass

    def drain(self) -> None:
        try:
            while os.read(self.r, 4096):
                pass
        except BlockingIOError:
            pass

    def close(self) -> None:
        with self._lock:
            if not self._closed:
                self._closed = True
                os.close(self.r)
                os.close(self.w)


class _Counters:
    """Thread-safe counters by reason."""

    def __init__(self) -> None:
        self._c: Counter[str] = Counter()
        self._lock = threading.Lock()

    def add(self, reason: str, n: int = 1) -> None:
        with self._lock:
            self._c[reason] += n

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._c)


def _set_common(sock: zmq.Socket) -> None:
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.RECONNECT_IVL, _RECONNECT_MS)
    sock.setsockopt(zmq.RECONNECT_IVL_MAX, _RECONNECT_MAX_MS)
    # ZMTP heartbeats notice a peer that vanished without closing its TCP connection
    sock.setsockopt(zmq.HEARTBEAT_IVL, 1000)
    sock.setsockopt(zmq.HEARTBEAT_TIMEOUT, 3000)


def _count_monitor_events(mon: zmq.Socket, rejected: _Counters) -> None:
    while True:
        try:
            event = recv_monitor_message(mon, zmq.NOBLOCK)
        except zmq.Again:
            return
        except zmq.ZMQError:
            return
        kind = event.get("event")
        if kind == zmq.EVENT_HANDSHAKE_FAILED_AUTH:
            rejected.add("unauthorised")
        elif kind in (zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL, zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL):
            rejected.add("handshake")


def _error_text(text: str) -> str:
    return text if len(text) <= MAX_TEXT_LEN else text[: MAX_TEXT_LEN - 3] + "..."


# ---------------------------------------------------------------- station side
class StationServer:
    """The station's end of the link (used inside the worker); all methods are thread-safe.

    station: the station's name (every message carries it); address: ``tcp://HOST:PORT``
    to bind (HOST may be ``*``); security: CURVE settings with `allow_dir`, or None for
    plain TCP; replay: how many recent observations are kept for 'replay';
    heartbeat_s: interval of heartbeats, s; auto_heartbeat: send them from the I/O thread
    (False: only when tick() is called, so a hung worker stops heartbeating).
    """

    def __init__(self, station: str, address: str, security: LinkSecurity | None = None,
                 replay: int = 10000, *, heartbeat_s: float = 0.5,
                 auto_heartbeat: bool = True) -> None:
        self.station = _station_name(station)
        if isinstance(replay, bool) or not isinstance(replay, int) or replay < 0:
            raise LinkError(f"replay: expected a count >= 0 of observations to keep, got {replay!r}",
                            reason="bad_field", field="replay")
        if not isinstance(heartbeat_s, (int, float)) or not 0.001 <= heartbeat_s <= 3600:
            raise LinkError(f"heartbeat_s: expected seconds in [0.001, 3600], got {heartbeat_s!r}",
                            reason="bad_field", field="heartbeat_s")
        self.address = address
        self.heartbeat_s = float(heartbeat_s)
        self._auto_heartbeat = bool(auto_heartbeat)
        self.session = secrets.token_hex(8)
        cmd_ep, stream_ep, preview_ep = endpoints(address)

        self._lock = threading.Lock()       # seq numbering, replay buffer, outgoing order
        self._seq = 0
        self._buffer: deque[tuple[int, bytes]] = deque(maxlen=replay)
        self._hello: bytes | None = None
        self._out: deque[tuple[str, list[bytes]]] = deque()
        self._commands: queue.Queue[tuple[bytes, Command]] = queue.Queue(maxsize=1000)
        self._rejected = _Counters()
        self._dropped = _Counters()
        self._last_heartbeat = 0.0
        self._last_client = None  # monotonic time of the last valid command
        self._closed = False
        self._stop = threading.Event()
        self._waker = _Waker()
        self._ctx = zmq.Context()  # own context: one ZAP authenticator per context
        self._auth = None
        self._monitors: list[zmq.Socket] = []
        self._socks: dict[str, zmq.Socket] = {}
        try:
            curve = None
            if security is not None:
                if security.allow_dir is None:
                    raise LinkError("server security needs allow_dir (a directory of the clients' "
                                    "*.key public certificates)", reason="key")
                allowed_keys(security.allow_dir)  # clear error if missing or empty
                curve = security.keypair()
                from zmq.auth.thread import ThreadAuthenticator

                self._auth = ThreadAuthenticator(self._ctx, log=logging.getLogger(__name__ + ".auth"))
                self._auth.start()
                self._auth.configure_curve(domain="*", location=str(security.allow_dir))
            for name, kind, endpoint in (("router", zmq.ROUTER, cmd_ep), ("stream", zmq.PUB, stream_ep),
                                         ("preview", zmq.PUB, preview_ep)):
                sock = self._ctx.socket(kind)
                self._socks[name] = sock
                _set_common(sock)
                if name == "router":
                    sock.setsockopt(zmq.ROUTER_MANDATORY, 1)  # unroutable replies raise, are counted
                    sock.setsockopt(zmq.SNDHWM, 50_000)       # room for a replay burst
                    sock.setsockopt(zmq.RCVHWM, 10_000)
                    sock.setsockopt(zmq.MAXMSGSIZE, 4 * MAX_MESSAGE_BYTES["command"])
                elif name == "stream":
                    sock.setsockopt(zmq.SNDHWM, 100_000)
                else:
                    # latest frame wins: the queue to each viewer holds only the newest frame
                    # (a full queue with a plain HWM would drop the newest instead)
                    sock.setsockopt(zmq.CONFLATE, 1)
                if curve is not None:
                    sock.curve_server = True
                    sock.curve_publickey, sock.curve_secretkey = curve
                mon = sock.get_monitor_socket(_AUTH_EVENTS)
                self._monitors.append(mon)
                try:
                    sock.bind(endpoint)
                except zmq.ZMQError as exc:
                    raise LinkError(f"station {self.station}: cannot bind {endpoint} ({exc})",
                                    reason="address") from None
        except BaseException:
            self._teardown()
            raise
        self._thread = threading.Thread(target=self._run, name=f"link-server-{self.station}",
                                        daemon=True)
        self._thread.start()

    # ------------------------------------------------------------ public API
    @property
    def next_seq(self) -> int:
        """The seq the next published observation gets."""
        with self._lock:
            return self._seq + 1

    @property
    def rejected(self) -> dict[str, int]:
        """Malformed or unauthorised incoming traffic, by reason."""
        return self._rejected.snapshot()

    @property
    def dropped(self) -> dict[str, int]:
        """Outgoing messages ZeroMQ would not take (full queues, vanished peers), by socket."""
        return self._dropped.snapshot()

    @property
    def client_silence_s(self) -> float | None:
        """Seconds since the last valid command (clients send keepalives), None if never."""
        last = self._last_client
        return None if last is None else time.monotonic() - last

    def publish(self, msg: Hello | Status | Observation | Heartbeat) -> Message:
        """Publish on the stream socket; returns the message as sent.

        Observations get the next seq and the session id; Hello, Status and Heartbeat get
        the session id and seq_last (the last observation seq) stamped.
        """
        if isinstance(msg, Preview):
            raise LinkError("publish: previews go through publish_preview", reason="usage")
        if not isinstance(msg, (Hello, Status, Observation, Heartbeat)):
            raise LinkError(f"publish: expected Hello, Status, Observation or Heartbeat, got "
                            f"{type(msg).__name__} (replies go through reply())", reason="usage")
        self._check_open_and_station(msg)
        with self._lock:
            if isinstance(msg, Observation):
                seq = self._seq + 1
                msg = replace(msg, seq=seq, session=self.session)
                data = encode(msg)
                self._seq = seq
                self._buffer.append((seq, data))
            else:
                msg = replace(msg, seq_last=self._seq, session=self.session)
                data = encode(msg)
                if isinstance(msg, Hello):
                    self._hello = data
                elif isinstance(msg, Heartbeat):
                    self._last_heartbeat = time.monotonic()
            self._out.append(("stream", [data]))
        self._waker.wake()
        return msg

    def publish_preview(self, msg: Preview) -> None:
        """Publish a preview frame (a slow subscriber gets only the newest ones)."""
        if not isinstance(msg, Preview):
            raise LinkError(f"publish_preview: expected a Preview, got {type(msg).__name__}",
                            reason="usage")
        self._check_open_and_station(msg)
        data = encode(msg)
        with self._lock:
            self._out.append(("preview", [data]))
        self._waker.wake()

    def poll_command(self, timeout: float) -> tuple[bytes, Command] | None:
        """The next command (ident, command) within `timeout` s, or None.

        'replay', 'hello' and 'keepalive' are answered by the server and never show here.
        """
        if self._closed:
            return None
        try:
            if timeout is None or timeout > 0:
                return self._commands.get(timeout=timeout)
            return self._commands.get_nowait()
        except queue.Empty:
            return None

    def reply(self, ident: bytes, reply: Reply) -> None:
        """Send `reply` to the client that sent the command (ident from poll_command)."""
        if not isinstance(reply, Reply):
            raise LinkError(f"reply: expected a Reply, got {type(reply).__name__}", reason="usage")
        if not isinstance(ident, (bytes, bytearray)):
            raise LinkError("reply: ident must be the bytes poll_command returned", reason="usage")
        self._check_open_and_station(reply)
        data = encode(reply)
        with self._lock:
            self._out.append(("router", [bytes(ident), data]))
        self._waker.wake()

    def tick(self) -> bool:
        """Publish a heartbeat if one is due; True if it did (the I/O thread also does it
        unless auto_heartbeat=False)."""
        if self._closed or time.monotonic() - self._last_heartbeat < self.heartbeat_s:
            return False
        self.publish(Heartbeat(self.station, time.time(), 0))
        return True

    def close(self) -> None:
        """Stop the I/O thread and close the sockets (pending messages are discarded)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._waker.wake()
        self._thread.join(timeout=2.0)
        self._teardown()

    def __enter__(self) -> "StationServer":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ------------------------------------------------------------ internals
    def _check_open_and_station(self, msg: Message) -> None:
        if self._closed:
            raise LinkError(f"station {self.station}: the link server is closed", reason="closed")
        if msg.station != self.station:
            raise LinkError(f"{msg.KIND}.station: expected {self.station!r} (this server's "
                            f"station), got {msg.station!r}", reason="usage", kind=msg.KIND,
                            field="station")

    def _teardown(self) -> None:
        for name, sock in self._socks.items():
            try:
                sock.disable_monitor()
            except zmq.ZMQError:
                pass
        for mon in self._monitors:
            mon.close(linger=0)
        for sock in self._socks.values():
            sock.close(linger=0)
        if self._auth is not None:
            try:
                self._auth.stop()
            except Exception:  # a failing stop must not hide the close
                log.exception("stopping the authenticator")
        self._ctx.destroy(linger=0)  # closes anything left open, so it cannot hang
        self._waker.close()

    def _run(self) -> None:
        router = self._socks["router"]
        poller = zmq.Poller()
        poller.register(router, zmq.POLLIN)
        for mon in self._monitors:
            poller.register(mon, zmq.POLLIN)
        poller.register(self._waker.r, zmq.POLLIN)
        while not self._stop.is_set():
            wait = 0.2
            if self._auto_heartbeat:
                wait = max(0.0, min(wait, self._last_heartbeat + self.heartbeat_s - time.monotonic()))
            try:
                ready = dict(poller.poll(int(wait * 1000) + 1))
            except zmq.ZMQError:
                if self._stop.is_set():
                    break
                continue
            try:
                if router in ready:
                    self._drain_router(router)
                for mon in self._monitors:
                    if mon in ready:
                        _count_monitor_events(mon, self._rejected)
                if self._waker.r in ready:
                    self._waker.drain()
                if self._auto_heartbeat:
                    self.tick()
                self._flush()
            except Exception:  # never let one bad moment kill the station's link
                log.exception("station %s: link server error", self.station)
                self._rejected.add("internal")

    def _flush(self) -> None:
        while True:
            with self._lock:
                if not self._out:
                    return
                name, frames = self._out.popleft()
            self._send(name, frames)

    def _send(self, name: str, frames: list[bytes]) -> bool:
        try:
            self._socks[name].send_multipart(frames, zmq.NOBLOCK)
            return True
        except zmq.Again:
            self._dropped.add(name)
        except zmq.ZMQError:  # EHOSTUNREACH: the client that asked is gone
            self._dropped.add(f"{name}_unroutable")
        return False

    def _answer(self, ident: bytes, command_id: int, ok: bool, error: str | None = None,
                result: dict | None = None, station: str | None = None) -> None:
        reply = Reply(station or self.station, time.time(), command_id, ok,
                      None if error is None else _error_text(error), result or {})
        self._send("router", [ident, encode(reply)])

    def _drain_router(self, router: zmq.Socket) -> None:
        for _ in range(1000):
            try:
                frames = router.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                return
            self._on_request(frames)

    def _on_request(self, frames: list[bytes]) -> None:
        if len(frames) != 2:  # identity + one message frame
            self._rejected.add("frames")
            return
        ident, data = frames
        try:
            cmd = decode(data, kinds=("command",))
        except LinkError as exc:
            self._rejected.add(exc.reason)
            if exc.kind == "command" and exc.msg_id is not None:
                self._answer(ident, exc.msg_id, False, f"station {self.station} rejected the "
                             f"command: {exc}")
            return
        if cmd.station != self.station:
            self._rejected.add("wrong_station")
            # answered in the asker's name so its client accepts the explanation
            self._answer(ident, cmd.id, False, f"this is station {self.station!r}, not "
                         f"{cmd.station!r}", station=cmd.station)
            return
        self._last_client = time.monotonic()
        if cmd.action == "replay":
            self._serve_replay(ident, cmd)
        elif cmd.action == "hello":
            self._serve_hello(ident, cmd)
        elif cmd.action == "keepalive":
            self._answer(ident, cmd.id, True)
        else:
            try:
                self._commands.put_nowait((ident, cmd))
            except queue.Full:
                self._dropped.add("commands")
                self._answer(ident, cmd.id, False, f"station {self.station} is busy: "
                             f"{self._commands.maxsize} commands wait unanswered")

    def _serve_hello(self, ident: bytes, cmd: Command) -> None:
        with self._lock:
            hello = self._hello
        if hello is None:
            self._answer(ident, cmd.id, False, f"station {self.station} has not said hello yet")
            return
        self._send("router", [ident, hello])
        self._answer(ident, cmd.id, True, result={"session": self.session})

    def _serve_replay(self, ident: bytes, cmd: Command) -> None:
        first, last = cmd.args["from_seq"], cmd.args["to_seq"]
        asked = cmd.args.get("session")
        if asked is not None and asked != self.session:
            self._answer(ident, cmd.id, False,
                         f"session {asked} of station {self.station} has ended (it restarted; "
                         f"this is session {self.session})",
                         result={"session": self.session, "missing": [[first, last]]})
            return
        with self._lock:
            held = list(self._buffer)
            seq_last = self._seq
        sent: list[int] = []
        if held:
            base = held[0][0]  # the buffer holds consecutive seqs
            lo, hi = max(first, base), min(last, held[-1][0])
            for seq, data in itertools.islice(held, max(0, lo - base), max(0, hi - base + 1)):
                if not self._send("router", [ident, data]):
                    break
                sent.append(seq)
        missing = []
        if sent:
            if sent[0] > first:
                missing.append([first, sent[0] - 1])
            if sent[-1] < last:
                missing.append([sent[-1] + 1, last])
        else:
            missing.append([first, last])
        self._answer(ident, cmd.id, True, result={"replayed": len(sent), "missing": missing,
                                                   "session": self.session, "seq_last": seq_last})


# ---------------------------------------------------------------- sequence tracking
class SequenceTracker:
    """Which observation seqs of the station's current session arrived, are awaited, or are lost.

    Not thread-safe by itself (the client calls it under its lock). backfill: on the first
    session heard, also want the observations published before this client was listening
    (from seq 1); otherwise start where the station is now. max_asks: how many replays
    may come back without a seq before it is given up.
    """

    def __init__(self, backfill: bool = True, max_pending: int = 100_000, max_asks: int = 3) -> None:
        self.backfill = backfill
        self.max_pending = max_pending
        self.max_asks = max_asks
        self.session: str | None = None
        self.expected = 1
        self.pending: set[int] = set()
        self._asks: dict[int, int] = {}
        self._ended: set[str] = set()
        self.missing: list[Gap] = []
        self.gaps = self.refilled = self.duplicates = self.restarts = self.stale = 0

    def _enter(self, session: str, expected_if_first: int) -> bool:
        """Follow a session change; False if `session` is one that already ended."""
        if session == self.session:
            return True
        if session in self._ended:
            self.stale += 1
            return False
        if self.session is None:
            self.expected = 1 if self.backfill else expected_if_first
        else:
            self.restarts += 1
            self._give_up(sorted(self.pending), self.session)
            self._ended.add(self.session)
            self.expected = 1
        self.session = session
        return True

    def _want(self, first: int, last: int) -> None:
        """Seqs first..last were not seen: await them (beyond max_pending: give them up)."""
        self.gaps += 1
        if last - first + 1 > self.max_pending:
            cut = last - self.max_pending
            self._add_missing(first, cut, self.session or "")
            first = cut + 1
        self.pending.update(range(first, last + 1))

    def observe(self, session: str, seq: int) -> bool:
        """An observation arrived: True if it is new (deliver it), False if seen or stale."""
        if not self._enter(session, max(1, seq)):
            return False
        if seq >= self.expected:
            if seq > self.expected:
                self._want(self.expected, seq - 1)
            self.expected = seq + 1
            return True
        if seq in self.pending:
            self.pending.discard(seq)
            self._asks.pop(seq, None)
            self.refilled += 1
            return True
        self.duplicates += 1
        return False

    def seq_last(self, session: str, last: int) -> bool:
        """The station said its last seq is `last`; False if the session already ended."""
        if not self._enter(session, max(1, last + 1)):
            return False
        if last >= self.expected:
            self._want(self.expected, last)
            self.expected = last + 1
        return True

    def next_request(self, max_len: int) -> tuple[int, int] | None:
        """The lowest run of awaited seqs (at most max_len long) to ask a replay for."""
        if not self.pending:
            return None
        first = min(self.pending)
        last = first
        while last + 1 in self.pending and last - first + 1 < max_len:
            last += 1
        return first, last

    def answered(self, session: str, first: int, last: int, missing: list[tuple[int, int]]) -> None:
        """A replay of first..last came back; `missing` are the ranges the station no longer holds."""
        if session != self.session:
            return
        for a, b in missing:
            lo, hi = max(a, first), min(b, last)
            if lo <= hi:
                self._give_up([s for s in range(lo, hi + 1) if s in self.pending], session)
        lost = []
        for s in range(first, last + 1):
            if s in self.pending:
                self._asks[s] = self._asks.get(s, 0) + 1
                if self._asks[s] >= self.max_asks:
                    lost.append(s)
        self._give_up(lost, session)

    def failed(self, session: str, first: int, last: int) -> None:
        """The station refused the replay of first..last: those seqs are lost."""
        if session == self.session:
            self._give_up([s for s in range(first, last + 1) if s in self.pending], session)

    def _give_up(self, seqs: list[int], session: str) -> None:
        run: list[int] = []
        for s in seqs:
            self.pending.discard(s)
            self._asks.pop(s, None)
            if run and s == run[-1] + 1:
                run.append(s)
                continue
            if run:
                self._add_missing(run[0], run[-1], session)
            run = [s]
        if run:
            self._add_missing(run[0], run[-1], session)

    def _add_missing(self, first: int, last: int, session: str) -> None:
        if self.missing and self.missing[-1].session == session and self.missing[-1].last + 1 == first:
            self.missing[-1] = Gap(self.missing[-1].first, last, session)
        else:
            self.missing.append(Gap(first, last, session))


# ---------------------------------------------------------------- overview side
@dataclass
class _Waiter:
    event: threading.Event
    reply: Reply | None = None


@dataclass
class _Outgoing:
    data: bytes
    deadline: float                        # monotonic
    on_fail: Callable[[], None] | None = None


class StationClient:
    """The overview's (or a console's) end of the link to one station; thread-safe.

    station: the station's name; address: its ``tcp://HOST:PORT``; security: CURVE
    settings with `server_public_path` (the station's .key, or a folder of <station>.key),
    or None; lost_after_s: the station counts as lost
    when nothing valid was heard for this long, s. backfill: also fetch observations
    published before this client listened; keepalive_s: interval of keepalive commands
    (the station halts when its clients fall silent); retry_s: when an unanswered replay
    or hello request is asked again, s; send_timeout_s: how long send_command waits for a
    live connection, s; queue_size: stream messages held for recv().
    """

    def __init__(self, station: str, address: str, security: LinkSecurity | None = None,
                 lost_after_s: float = 2.0, *, backfill: bool = True, keepalive_s: float = 0.5,
                 retry_s: float = 1.0, send_timeout_s: float = 2.0, replay_chunk: int = 1000,
                 queue_size: int = 100_000) -> None:
        self.station = _station_name(station)
        for name, value in (("lost_after_s", lost_after_s), ("keepalive_s", keepalive_s),
                            ("retry_s", retry_s), ("send_timeout_s", send_timeout_s)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.001 <= value <= 3600:
                raise LinkError(f"{name}: expected seconds in [0.001, 3600], got {value!r}",
                                reason="bad_field", field=name)
        host, _ = parse_address(address)
        if host == "*":
            raise LinkError(f"station address {address!r}: a client needs a host name or IP, not '*'",
                            reason="address")
        self.address = address
        self.lost_after_s = float(lost_after_s)
        self.keepalive_s = float(keepalive_s)
        self.retry_s = float(retry_s)
        self.send_timeout_s = float(send_timeout_s)
        self.replay_chunk = max(1, int(replay_chunk))
        cmd_ep, stream_ep, preview_ep = endpoints(address)

        self._lock = threading.Lock()
        self._tracker = SequenceTracker(backfill=backfill)
        self._stream: queue.Queue[Message] = queue.Queue(maxsize=queue_size)
        self._preview: Preview | None = None
        self._preview_new = False
        self._hello: Hello | None = None
        self._hello_sessions: set[str] = set()
        self._waiters: dict[int, _Waiter] = {}
        self._user_ids: set[int] = set()
        self._internal: dict[int, tuple[Any, ...]] = {}   # id -> ('replay', session, a, b) | ('hello',) | ...
        self._replay_inflight: tuple[int, float, str] | None = None   # (id, sent at, session)
        self._hello_asked = -1e9
        self._keepalive_sent = -1e9
        self._rtt: float | None = None
        self._ids = itertools.count(1)
        self._out: deque[_Outgoing] = deque()
        self._waiting: list[_Outgoing] = []   # I/O thread only: not yet taken by ZeroMQ
        self._rejected = _Counters()
        self._dropped = _Counters()
        self._received = _Counters()
        self._heard_mono: float | None = None
        self._heard_wall: float | None = None
        self._closed = False
        self._stop = threading.Event()
        self._waker = _Waker()
        self._ctx = zmq.Context()
        self._socks: dict[str, zmq.Socket] = {}
        try:
            curve = None
            if security is not None:
                curve = (*security.keypair(), security.server_key_for(self.station))
            for name, kind, endpoint in (("dealer", zmq.DEALER, cmd_ep), ("stream", zmq.SUB, stream_ep),
                                         ("preview", zmq.SUB, preview_ep)):
                sock = self._ctx.socket(kind)
                self._socks[name] = sock
                _set_common(sock)
                if name == "dealer":
                    sock.setsockopt(zmq.IMMEDIATE, 1)  # queue commands only on a live connection
                    sock.setsockopt(zmq.RCVHWM, 100_000)
                    sock.setsockopt(zmq.MAXMSGSIZE, 4 * MAX_MESSAGE_BYTES["reply"])
                elif name == "stream":
                    sock.setsockopt(zmq.RCVHWM, 100_000)
                    sock.setsockopt(zmq.MAXMSGSIZE, 16 * MAX_MESSAGE_BYTES["observation"])
                else:
                    sock.setsockopt(zmq.CONFLATE, 1)  # latest frame wins (single-part messages)
                    sock.setsockopt(zmq.MAXMSGSIZE, 4 * MAX_MESSAGE_BYTES["preview"])
                if kind == zmq.SUB:
                    sock.setsockopt(zmq.SUBSCRIBE, b"")
                if curve is not None:
                    sock.curve_publickey, sock.curve_secretkey, sock.curve_serverkey = curve
                sock.connect(endpoint)
        except BaseException:
            self._teardown()
            raise
        self._thread = threading.Thread(target=self._run, name=f"link-client-{self.station}",
                                        daemon=True)
        self._thread.start()

    # ------------------------------------------------------------ public API
    def recv(self, timeout: float | None) -> Message | None:
        """The next stream message (Hello, Status, Observation, Heartbeat, or a Reply to
        send_command) within `timeout` s (None: wait), else None."""
        try:
            if timeout is None or timeout > 0:
                return self._stream.get(timeout=timeout)
            return self._stream.get_nowait()
        except queue.Empty:
            return None

    def latest_preview(self) -> Preview | None:
        """The newest preview frame received (non-blocking; older frames are dropped).
        It stays until a newer one arrives: compare frame_id, or use new_preview()."""
        return self._preview

    def new_preview(self) -> Preview | None:
        """The newest preview frame if it arrived since the last new_preview() call, else None."""
        with self._lock:
            frame, self._preview_new = (self._preview if self._preview_new else None), False
        return frame

    @property
    def hello(self) -> Hello | None:
        """The station's latest Hello (camera model, capabilities), if heard."""
        return self._hello

    def command(self, action: str, timeout: float = 2.0, **args: Any) -> Reply:
        """Send a command and wait for its reply (which may say ok=False and why).

        Raises LinkError for bad arguments (before sending) and when no reply comes
        within `timeout` s, naming the station and action."""
        if isinstance(timeout, bool) or not isinstance(timeout, (int, float)) or not 0 < timeout <= 3600:
            raise LinkError(f"command timeout: expected seconds in (0, 3600], got {timeout!r}",
                            reason="usage")
        cmd = self._make_command(action, args)
        waiter = _Waiter(threading.Event())
        with self._lock:
            self._waiters[cmd.id] = waiter
        self._submit(_Outgoing(encode(cmd), time.monotonic() + timeout))
        got = waiter.event.wait(timeout)
        with self._lock:
            self._waiters.pop(cmd.id, None)
        if not got or waiter.reply is None:
            why = "the client was closed" if self._closed else f"the link is {self.state}"
            raise LinkError(f"station {self.station}: no reply to '{action}' (command {cmd.id}) "
                            f"within {timeout:g} s ({why})", reason="timeout")
        return waiter.reply

    def send_command(self, action: str, **args: Any) -> int:
        """Send a command without waiting; returns its id. Its Reply comes through recv();
        if it cannot be handed to a live connection within send_timeout_s, recv() gets a
        local Reply with ok=False saying so."""
        cmd = self._make_command(action, args)
        with self._lock:
            self._user_ids.add(cmd.id)

        def undelivered() -> None:
            with self._lock:
                self._user_ids.discard(cmd.id)
            self._push(Reply(self.station, time.time(), cmd.id, False,
                             f"command '{action}' not delivered within {self.send_timeout_s:g} s: "
                             f"station {self.station} is not connected"))

        self._submit(_Outgoing(encode(cmd), time.monotonic() + self.send_timeout_s, undelivered))
        return cmd.id

    @property
    def last_heard(self) -> float | None:
        """UTC time (s) of the last valid message from the station, None if never."""
        return self._heard_wall

    @property
    def alive(self) -> bool:
        """True if a valid message arrived within lost_after_s."""
        heard = self._heard_mono
        return heard is not None and time.monotonic() - heard < self.lost_after_s

    @property
    def state(self) -> str:
        """'never' (nothing heard yet), 'up' (alive) or 'lost'."""
        if self._heard_mono is None:
            return "never"
        return "up" if self.alive else "lost"

    @property
    def session(self) -> str | None:
        """The station's current session id (changes when it restarts)."""
        with self._lock:
            return self._tracker.session

    @property
    def missing(self) -> list[Gap]:
        """Observation ranges that were lost and could not be refilled."""
        with self._lock:
            return list(self._tracker.missing)

    @property
    def pending(self) -> int:
        """Observations known missing and still being asked for."""
        with self._lock:
            return len(self._tracker.pending)

    @property
    def rejected(self) -> dict[str, int]:
        """Malformed or foreign incoming messages, by reason."""
        return self._rejected.snapshot()

    @property
    def stats(self) -> dict[str, Any]:
        """Counters: received by kind, gaps, refilled, duplicates, restarts, pending,
        missing (seqs), dropped by reason, rtt_s (keepalive round trip)."""
        with self._lock:
            t = self._tracker
            out: dict[str, Any] = {
                "gaps": t.gaps, "refilled": t.refilled, "duplicates": t.duplicates,
                "restarts": t.restarts, "stale": t.stale, "pending": len(t.pending),
                "missing": sum(g.last - g.first + 1 for g in t.missing),
            }
        out["received"] = self._received.snapshot()
        out["dropped"] = self._dropped.snapshot()
        out["rtt_s"] = self._rtt
        return out

    def close(self) -> None:
        """Stop the I/O thread, close the sockets; waiting command() calls raise LinkError."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._waker.wake()
        self._thread.join(timeout=2.0)
        with self._lock:
            waiters = list(self._waiters.values())
        for w in waiters:
            w.event.set()
        self._teardown()

    def __enter__(self) -> "StationClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ------------------------------------------------------------ internals
    def _make_command(self, action: str, args: dict[str, Any]) -> Command:
        if self._closed:
            raise LinkError(f"station {self.station}: the link client is closed", reason="closed")
        return Command(self.station, time.time(), next(self._ids), action, args)

    def _submit(self, item: _Outgoing) -> None:
        with self._lock:
            self._out.append(item)
        self._waker.wake()

    def _push(self, msg: Message) -> None:
        try:
            self._stream.put_nowait(msg)
        except queue.Full:
            self._dropped.add("queue_full")

    def _teardown(self) -> None:
        for sock in self._socks.values():
            sock.close(linger=0)
        self._ctx.destroy(linger=0)
        self._waker.close()

    def _run(self) -> None:
        socks = self._socks
        poller = zmq.Poller()
        for name in ("dealer", "stream", "preview"):
            poller.register(socks[name], zmq.POLLIN)
        poller.register(self._waker.r, zmq.POLLIN)
        handlers = {socks["dealer"]: self._on_dealer, socks["stream"]: self._on_stream,
                    socks["preview"]: self._on_preview}
        while not self._stop.is_set():
            wait_ms = 10 if self._waiting else 50
            try:
                ready = dict(poller.poll(wait_ms))
            except zmq.ZMQError:
                if self._stop.is_set():
                    break
                continue
            try:
                for sock, handle in handlers.items():
                    if sock in ready:
                        for _ in range(2000):
                            try:
                                frames = sock.recv_multipart(zmq.NOBLOCK)
                            except zmq.Again:
                                break
                            handle(frames)
                if self._waker.r in ready:
                    self._waker.drain()
                self._housekeeping()
                self._send_waiting()
            except Exception:  # keep the link alive whatever one message did
                log.exception("station %s: link client error", self.station)
                self._rejected.add("internal")

    def _decode(self, frames: list[bytes], kinds: tuple[str, ...]) -> Message | None:
        if len(frames) != 1:
            self._rejected.add("frames")
            return None
        try:
            msg = decode(frames[0], kinds=kinds)
        except LinkError as exc:
            self._rejected.add(exc.reason)
            return None
        if msg.station != self.station:
            self._rejected.add("wrong_station")
            return None
        self._heard_mono = time.monotonic()
        self._heard_wall = time.time()
        self._received.add(msg.KIND)
        return msg

    def _on_stream(self, frames: list[bytes]) -> None:
        msg = self._decode(frames, STREAM_KINDS)
        if msg is not None:
            self._deliver(msg)

    def _on_preview(self, frames: list[bytes]) -> None:
        msg = self._decode(frames, ("preview",))
        if msg is not None:
            with self._lock:
                self._preview = msg  # type: ignore[assignment]
                self._preview_new = True

    def _on_dealer(self, frames: list[bytes]) -> None:
        msg = self._decode(frames, DEALER_KINDS)
        if msg is None:
            return
        if not isinstance(msg, Reply):
            self._deliver(msg)  # a replayed observation or a requested hello
            return
        with self._lock:
            internal = self._internal.pop(msg.id, None)
            waiter = self._waiters.get(msg.id)
            user = msg.id in self._user_ids
            self._user_ids.discard(msg.id)
        if internal is not None:
            self._on_internal_reply(internal, msg)
        elif waiter is not None:
            waiter.reply = msg
            waiter.event.set()
        elif user:
            self._push(msg)
        else:
            self._dropped.add("late_reply")

    def _deliver(self, msg: Message) -> None:
        with self._lock:
            if isinstance(msg, Observation):
                fresh = self._tracker.observe(msg.session, msg.seq)
            else:
                fresh = self._tracker.seq_last(msg.session, msg.seq_last)  # type: ignore[union-attr]
                if fresh and isinstance(msg, Hello):
                    if msg == self._hello:  # the one asked for and the one streamed: deliver once
                        self._dropped.add("duplicate_hello")
                        return
                    self._hello = msg
                    self._hello_sessions.add(msg.session)
        if fresh:
            self._push(msg)
        else:
            self._dropped.add("duplicate" if isinstance(msg, Observation) else "stale_session")

    def _on_internal_reply(self, internal: tuple[Any, ...], reply: Reply) -> None:
        what = internal[0]
        if what == "keepalive":
            self._rtt = time.monotonic() - internal[1]
            return
        if what == "hello":
            return  # the Hello itself came just before the reply
        _, session, first, last = internal
        with self._lock:
            if self._replay_inflight and self._replay_inflight[0] == reply.id:
                self._replay_inflight = None
            if not reply.ok:
                self._tracker.failed(session, first, last)
                return
            ranges = reply.result.get("missing", [])
            good = isinstance(ranges, list) and all(
                isinstance(r, list) and len(r) == 2 and all(isinstance(x, int) for x in r)
                for r in ranges)
            if not good:
                self._rejected.add("bad_replay_reply")
                ranges = []
            self._tracker.answered(session, first, last, [tuple(r) for r in ranges])

    def _internal_command(self, action: str, record: tuple[Any, ...], **args: Any) -> int:
        """Queue a command the client sends on its own (I/O thread only); unsent ones are
        forgotten quietly (the station is not connected)."""
        cmd = Command(self.station, time.time(), next(self._ids), action, args)
        with self._lock:
            self._internal[cmd.id] = record

        def forget() -> None:
            with self._lock:
                self._internal.pop(cmd.id, None)

        self._waiting.append(_Outgoing(encode(cmd), time.monotonic() + self.retry_s, forget))
        return cmd.id

    def _housekeeping(self) -> None:
        now = time.monotonic()
        with self._lock:
            session = self._tracker.session
            need_hello = session is not None and session not in self._hello_sessions
            inflight = self._replay_inflight
            if inflight is not None and (now - inflight[1] > self.retry_s or inflight[2] != session):
                self._internal.pop(inflight[0], None)  # unanswered: ask again
                inflight = self._replay_inflight = None
            request = None
            if inflight is None and session is not None:
                request = self._tracker.next_request(self.replay_chunk)
            if len(self._internal) > 1000:  # replies that never came
                self._internal.clear()
        if request is not None:
            first, last = request
            ident = self._internal_command("replay", ("replay", session, first, last),
                                           from_seq=first, to_seq=last, session=session)
            with self._lock:
                self._replay_inflight = (ident, now, session)
        if need_hello and now - self._hello_asked > self.retry_s:
            self._hello_asked = now
            self._internal_command("hello", ("hello",))
        if self._heard_mono is not None and now - self._keepalive_sent > self.keepalive_s:
            self._keepalive_sent = now
            self._internal_command("keepalive", ("keepalive", now))

    def _send_waiting(self) -> None:
        with self._lock:
            while self._out:
                self._waiting.append(self._out.popleft())
        if not self._waiting:
            return
        dealer = self._socks["dealer"]
        now = time.monotonic()
        keep = []
        for item in self._waiting:
            try:
                dealer.send(item.data, zmq.NOBLOCK)
                continue
            except zmq.Again:  # no live connection (IMMEDIATE) or its queue is full
                pass
            except zmq.ZMQError:
                pass
            if now < item.deadline:
                keep.append(item)
            elif item.on_fail is not None:
                item.on_fail()
            else:
                self._dropped.add("unsent")
        self._waiting = keep


__all__ = ["StationServer", "StationClient", "SequenceTracker", "Gap", "parse_address",
           "endpoints", "free_port_block", "STREAM_KINDS", "DEALER_KINDS"]
