"""PTU-D46 driver over a serial-like port (RS-232 tty, pty, or TCP via pyserial).

One lock serialises every write+read exchange, so any thread may call any method; a
poller thread queries PP/TP at `poll_hz` into a ring buffer for angles_at(). Exchanges
that time out or return garbage are resynchronised (flush, a harmless query) and retried
once; a second failure marks the device FAILED and raises PtuLinkError.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass

from ols_app.devices.health import LastGood, Reading
from ols_app.devices.ptu.history import AngleHistory
from ols_app.devices.ptu.interface import (
    AxisLimits, LimitEvent, PanTilt, PanTiltLimits, PtuError, PtuLinkError, check_angle, check_axis,
)
from ols_app.devices.ptu.protocol import (
    ARCSEC, LimitHit, Reply, ReplyParser, format_line, parse_number, trapezoid_duration,
)
from ols_app.devices.uri import DeviceURI, open_serial_port, parse_device_uri
from ols_app.errors import ConfigError, DeviceError

_log = logging.getLogger(__name__)
_READ_SLICE = 0.01  # s a single port read may block
_AXIS_KEY = {"pan": "P", "tilt": "T"}


class _LinkTrouble(Exception):
    """Internal: this exchange got no (valid) reply; resynchronise and maybe retry."""


@dataclass
class _AxisConfig:
    resolution: float  # arc-seconds per step
    sign: int
    min_steps: int
    max_steps: int
    min_speed: int  # steps/s
    max_speed: int
    speed: int  # position-mode target speed, steps/s
    acceleration: int
    base_speed: int

    @property
    def rad_per_step(self) -> float:
        return self.resolution * ARCSEC

    def to_rad(self, steps: float) -> float:
        return self.sign * steps * self.rad_per_step

    def to_steps(self, angle: float) -> int:
        return int(round(self.sign * angle / self.rad_per_step))

    def limits(self) -> AxisLimits:
        a, b = self.to_rad(self.min_steps), self.to_rad(self.max_steps)
        return AxisLimits(min(a, b), max(a, b), self.min_speed * self.rad_per_step,
                          self.max_speed * self.rad_per_step, self.rad_per_step)


class PtuD46(PanTilt):
    """A FLIR / Directed Perception PTU-D46 speaking its ASCII protocol.

    uri: serial:///dev/ttyUSB0?baud=9600, socket://host:4000 or rfc2217://.
    timeout: s to wait for a reply. poll_hz: position polls a second (0: no poller; samples
    then come only from exchanges that read positions). pan_sign/tilt_sign: +1 when the
    unit's positive steps turn the joint the conventional way (pan clockwise, tilt up).
    startup_timeout: s the first reply may take (a unit may still be sweeping after power-up).
    history_s: seconds of position samples kept for angles_at; max_extrapolation: s beyond
    the newest sample angles_at still answers.
    """

    def __init__(self, uri: str | DeviceURI, *, baud: int = 9600, timeout: float = 0.5,
                 poll_hz: float = 20.0, pan_sign: int = 1, tilt_sign: int = 1,
                 startup_timeout: float = 5.0, banner_quiet: float = 0.15, quiet: float = 0.05,
                 history_s: float = 60.0, max_extrapolation: float = 0.1, max_gap: float = 0.5,
                 reset_timeout: float = 60.0, on_close=None, clock=time.time):
        super().__init__()
        self._clock = clock  # time base of the position stream (the station's shared clock)
        self._uri = parse_device_uri(uri, kind="PTU", allowed=("serial", "socket", "rfc2217")) \
            if isinstance(uri, str) else uri
        for name, value in (("timeout", timeout), ("startup_timeout", startup_timeout),
                            ("reset_timeout", reset_timeout)):
            if not (isinstance(value, (int, float)) and value > 0):
                raise ConfigError(f"PTU {self._uri.text!r}: {name} must be positive seconds, got {value!r}")
        if not (isinstance(poll_hz, (int, float)) and 0 <= poll_hz <= 200):
            raise ConfigError(f"PTU {self._uri.text!r}: poll_hz must be 0..200, got {poll_hz!r}")
        for name, value in (("pan_sign", pan_sign), ("tilt_sign", tilt_sign)):
            if value not in (1, -1):
                raise ConfigError(f"PTU {self._uri.text!r}: {name} must be 1 or -1, got {value!r}")
        self._baud = baud
        self.timeout = float(timeout)
        self.poll_hz = float(poll_hz)
        self._signs = {"pan": pan_sign, "tilt": tilt_sign}
        self._startup_timeout = float(startup_timeout)
        self._banner_quiet = banner_quiet
        self._quiet = quiet
        self._reset_timeout = float(reset_timeout)
        self._on_close = on_close
        self._lock = threading.RLock()
        self._port = None
        self._parser = ReplyParser()
        self._axes: dict[str, _AxisConfig] = {}
        self._limits: PanTiltLimits | None = None
        self._mode: str | None = None  # 'CI', 'CV' or None when unknown
        self._rates = {"pan": 0, "tilt": 0}  # last commanded velocity (steps/s)
        self._soft_stopped = {"pan": False, "tilt": False}
        self._in_reset = False
        n = max(16, int(history_s * max(poll_hz, 20.0)))
        self._history = AngleHistory(n, max_extrapolation, max_gap)
        max_age = max(1.0, 5.0 / poll_hz) if poll_hz > 0 else float("inf")
        self._health: LastGood[tuple[float, float]] = LastGood(max_age=max_age, clock=clock)
        self._poller: threading.Thread | None = None
        self._stop = threading.Event()
        self._closed = False
        self.banner = ""  # what the unit printed before the handshake
        self.bytes_written = 0
        self.bytes_read = 0
        self.resyncs = 0
        self.stray_replies = 0
        self.emulator = None  # set by open_ptu for sim://

    # ----- lifecycle ------------------------------------------------------------------
    def open(self) -> None:
        if self._port is not None:
            return
        self._closed = False
        self._stop.clear()
        self._port = open_serial_port(self._uri, baud=self._baud, timeout=_READ_SLICE)
        try:
            with self._lock:
                try:
                    banner = self._drain(self._banner_quiet, self._startup_timeout, flush=False)
                    self.banner = banner.decode("ascii", "replace")
                    first = self._sync("FT", self._startup_timeout)
                except _LinkTrouble as exc:
                    self._fail(f"PTU {self._uri.text!r}: no valid reply at start-up: {exc}")
                if not first.ok:
                    raise PtuError(f"PTU {self._uri.text!r} refused 'FT' (terse mode): {first.text}",
                                   "FT", first.text)
                self._handshake()
        except BaseException as exc:
            self._health.error(str(exc), failed=True)
            self._close_port()
            raise
        if self.poll_hz > 0:
            self._poller = threading.Thread(target=self._poll_loop, name=f"ptu-poll {self._uri.text}",
                                            daemon=True)
            self._poller.start()

    def close(self) -> None:
        self._closed = True
        self._stop.set()
        if self._poller is not None and self._poller is not threading.current_thread():
            self._poller.join(timeout=5.0)
        self._poller = None
        with self._lock:
            self._close_port()
        if self._on_close is not None:
            cb, self._on_close = self._on_close, None
            cb()

    def _close_port(self) -> None:
        if self._port is not None:
            try:
                self._port.close()
            except Exception:
                pass
            self._port = None

    def _handshake(self) -> None:
        self._exchange([("ED", None), ("CI", None), ("I", None)])
        self._mode = "CI"
        q = ["PR", "TR", "PN", "PX", "TN", "TX", "PU", "PL", "TU", "TL"]
        v = dict(zip(q, self._exchange([(c, float if c[1] == "R" else int) for c in q])))
        s = ["PS", "TS", "PA", "TA", "PB", "TB"]
        w = dict(zip(s, self._exchange([(c, int) for c in s])))
        for axis, k in _AXIS_KEY.items():
            cfg = _AxisConfig(v[k + "R"], self._signs[axis], v[k + "N"], v[k + "X"], v[k + "L"],
                              v[k + "U"], w[k + "S"], w[k + "A"], w[k + "B"])
            if not cfg.resolution > 0:
                raise PtuError(f"PTU {self._uri.text!r} reported a {axis} resolution of "
                               f"{cfg.resolution} arc-seconds per step; expected a positive value")
            if not cfg.min_steps < cfg.max_steps:
                raise PtuError(f"PTU {self._uri.text!r} reported {axis} limits "
                               f"{cfg.min_steps}..{cfg.max_steps}; expected min < max")
            if not 0 <= cfg.min_speed < cfg.max_speed:
                raise PtuError(f"PTU {self._uri.text!r} reported {axis} speed bounds "
                               f"{cfg.min_speed}..{cfg.max_speed}; expected 0 <= lower < upper")
            self._axes[axis] = cfg
        self._limits = PanTiltLimits(self._axes["pan"].limits(), self._axes["tilt"].limits())
        self._poll_locked()

    # ----- low-level I/O --------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        try:
            self._port.write(data)
        except Exception as exc:  # pyserial raises SerialException / OSError / timeouts
            raise _LinkTrouble(f"write failed: {exc}") from exc
        self.bytes_written += len(data)

    def _read_items(self) -> list[Reply | LimitHit]:
        """Whatever arrives within one read slice, parsed."""
        try:
            data = self._port.read(self._port.in_waiting or 1)
        except Exception as exc:
            raise _LinkTrouble(f"read failed: {exc}") from exc
        if data:
            self.bytes_read += len(data)
            self._parser.feed(data, self._clock())
            return self._parser.items()
        return self._parser.items(final=True)

    def _dispatch(self, item: LimitHit) -> None:
        if self._in_reset:
            return  # the calibration sweep touches every limit on purpose
        self._emit_limit(LimitEvent(item.axis, item.t, "device"))

    def _drain(self, quiet: float, max_time: float, flush: bool = True) -> bytes:
        """Discard input until the line has been quiet for `quiet` s (at most `max_time` s)
        and return what came. Limit hits in the discarded bytes are still reported."""
        got = bytearray()
        if flush:
            try:
                self._port.reset_input_buffer()
            except Exception as exc:
                raise _LinkTrouble(f"flush failed: {exc}") from exc
        self._parser.clear()
        start = last = time.monotonic()
        while True:
            now = time.monotonic()
            if now - last >= quiet or now - start >= max_time:
                break
            try:
                data = self._port.read(self._port.in_waiting or 1)
            except Exception as exc:
                raise _LinkTrouble(f"read failed: {exc}") from exc
            if data:
                self.bytes_read += len(data)
                got.extend(data)
                last = time.monotonic()
                self._parser.feed(data, self._clock())
                for item in self._parser.items():
                    if isinstance(item, LimitHit):
                        self._dispatch(item)
        self._parser.clear()
        return bytes(got)

    def _sync(self, command: str, timeout: float) -> Reply:
        """Send `command` on a flushed line and return the last reply once the line is quiet;
        late replies to earlier commands are absorbed on the way."""
        self._drain(self._quiet, timeout)
        received_before = self.bytes_read
        self._write(format_line([command]))
        deadline = time.monotonic() + timeout
        last: Reply | None = None
        last_at = 0.0
        while True:
            now = time.monotonic()
            if last is not None and now - last_at >= self._quiet:
                break
            if now >= deadline:
                break
            for item in self._read_items():
                if isinstance(item, LimitHit):
                    self._dispatch(item)
                else:
                    last, last_at = item, time.monotonic()
        if last is None:
            noise = self.bytes_read - received_before
            raise _LinkTrouble(
                f"no reply to {command!r} within {timeout:.2f} s"
                + (f" ({noise} bytes of noise received: wrong baud rate, or not a PTU?)" if noise else
                   " (the line is silent: check power, cable and port)"))
        if not last.clean:
            raise _LinkTrouble(f"garbled reply to {command!r}: {last.text!r} (wrong baud rate or line noise?)")
        return last

    def _transact(self, commands: list[tuple[str, type | None]], timeout: float):
        """One line out, one reply per command back. Returns (values, t_write, reply_times)."""
        # Settle what arrived unasked since the last exchange: limit hits, stray late replies.
        try:
            waiting = self._port.in_waiting
        except Exception as exc:
            raise _LinkTrouble(f"port failed: {exc}") from exc
        while waiting:
            for item in self._read_items():
                if isinstance(item, LimitHit):
                    self._dispatch(item)
                else:
                    self.stray_replies += 1
            try:
                waiting = self._port.in_waiting
            except Exception as exc:
                raise _LinkTrouble(f"port failed: {exc}") from exc
        received_before = self.bytes_read
        t_write = self._clock()
        self._write(format_line([c for c, _ in commands]))
        deadline = time.monotonic() + timeout
        replies: list[Reply] = []
        while len(replies) < len(commands):
            if time.monotonic() >= deadline:
                names = " ".join(c for c, _ in commands)
                noise = self.bytes_read - received_before
                raise _LinkTrouble(
                    f"{len(replies)} of {len(commands)} replies to {names!r} within {timeout:.2f} s"
                    + (f" ({noise} bytes received)" if noise else " (nothing received)"))
            for item in self._read_items():
                if isinstance(item, LimitHit):
                    self._dispatch(item)
                elif len(replies) < len(commands):
                    replies.append(item)
                else:
                    self.stray_replies += 1
        values = []
        error: PtuError | None = None
        for (cmd, kind), rep in zip(commands, replies):
            if not rep.clean:
                raise _LinkTrouble(f"garbled reply to {cmd!r}: {rep.text!r}")
            if not rep.ok:
                if error is None:
                    error = PtuError(f"PTU {self._uri.text!r} rejected {cmd!r}: {rep.text}", cmd, rep.text)
                values.append(None)
                continue
            if kind is None:
                values.append(rep.text)
                continue
            try:
                values.append(parse_number(rep.text, kind))
            except ValueError:
                raise _LinkTrouble(f"garbled reply to {cmd!r}: {rep.text!r}") from None
        if error is not None:
            raise error
        return values, t_write, [r.t for r in replies]

    def _exchange_timed(self, commands: list[tuple[str, type | None]], timeout: float | None = None,
                        retry: bool = True):
        """_transact with resync and one retry; FAILED health and PtuLinkError after that."""
        if self._port is None:
            raise DeviceError(f"PTU {self._uri.text!r} is not open")
        timeout = self.timeout if timeout is None else timeout
        with self._lock:
            try:
                return self._transact(commands, timeout)
            except _LinkTrouble as first:
                problem = str(first)
            names = " ".join(c for c, _ in commands)
            self.resyncs += 1
            _log.warning("PTU %s: %s; resynchronising", self._uri.text, problem)
            try:
                self._resync()
            except _LinkTrouble as exc:
                self._fail(f"PTU {self._uri.text!r} did not answer {names!r}: {problem}; "
                           f"resynchronising failed too: {exc}")
            if not retry:
                self._fail(f"PTU {self._uri.text!r}: {problem} (not retried)", failed=False)
            try:
                return self._transact(commands, timeout)
            except _LinkTrouble as second:
                self._fail(f"PTU {self._uri.text!r} did not answer {names!r} after a resync and a retry: "
                           f"{second} (first attempt: {problem})")

    def _exchange(self, commands, timeout=None, retry=True) -> list:
        return self._exchange_timed(commands, timeout, retry)[0]

    def _resync(self) -> None:
        reply = self._sync("PP", self.timeout)
        try:
            parse_number(reply.text, int)
        except ValueError:
            raise _LinkTrouble(f"garbled reply to the resync query 'PP': {reply.text!r}") from None
        if not reply.ok:
            raise _LinkTrouble(f"the resync query 'PP' was refused: {reply.text!r}")

    def _fail(self, message: str, failed: bool = True) -> None:
        self._health.error(message, failed=failed)
        self._mode = None  # the unit's state is unknown now: re-send modes next time
        raise PtuLinkError(message)

    # ----- positions -----------------------------------------------------------------
    def _record(self, pan_steps: int, tilt_steps: int, t: float) -> tuple[float, float, float]:
        pan = self._axes["pan"].to_rad(pan_steps)
        tilt = self._axes["tilt"].to_rad(tilt_steps)
        self._history.add(t, pan, tilt)
        self._health.update((pan, tilt), t)
        if self._mode == "CV" and (self._soft.pan is not None or self._soft.tilt is not None):
            self._watch_soft_limits(pan, tilt, t)
        return pan, tilt, t

    def _poll_locked(self) -> tuple[float, float, float]:
        (p, q), t_write, times = self._exchange_timed([("PP", int), ("TP", int)])
        return self._record(p, q, 0.5 * (t_write + times[-1]))

    def poll(self) -> tuple[float, float, float]:
        """Query the positions now: (pan rad, tilt rad, host time s)."""
        with self._lock:
            return self._poll_locked()

    def _poll_loop(self) -> None:
        period = 1.0 / self.poll_hz
        delay = period
        while not self._stop.wait(delay):
            delay = period
            latest = self._history.latest()
            if latest is not None and self._clock() - latest[2] < 0.8 * period:
                continue  # another exchange has just read the positions
            if not self._lock.acquire(timeout=period):
                continue
            try:
                if self._closed or self._port is None:
                    return
                self._poll_locked()
            except DeviceError as exc:
                _log.warning("PTU %s: poll failed: %s", self._uri.text, exc)
                delay = max(period, 1.0)  # back off while the unit is unwell
            except Exception:
                _log.exception("PTU %s: poller error", self._uri.text)
                delay = max(period, 1.0)
            finally:
                self._lock.release()

    def angles(self) -> tuple[float, float, float]:
        latest = self._history.latest()
        if latest is None:
            raise DeviceError(f"PTU {self._uri.text!r}: no position has been read yet")
        return latest

    def angles_at(self, t: float) -> tuple[float, float]:
        return self._history.at(float(t))

    @property
    def health(self) -> Reading:
        return self._health.get()

    @property
    def limits(self) -> PanTiltLimits:
        if self._limits is None:
            raise DeviceError(f"PTU {self._uri.text!r} is not open: limits are queried at open")
        return self._limits

    def _cfg(self, axis: str) -> _AxisConfig:
        if not self._axes:
            raise DeviceError(f"PTU {self._uri.text!r} is not open")
        return self._axes[axis]

    # ----- modes ------------------------------------------------------------------------
    def _to_position_mode(self) -> list[str]:
        """Commands that put the unit in position mode with our position-mode speeds."""
        if self._mode == "CI":
            return []
        return ["CI", f"PS{self._axes['pan'].speed}", f"TS{self._axes['tilt'].speed}", "I"]

    # ----- motion ---------------------------------------------------------------------
    def _targets(self, pan: float | None, tilt: float | None) -> dict[str, int]:
        out = {}
        for axis, value in (("pan", pan), ("tilt", tilt)):
            if value is None:
                continue
            self._soft.check(axis, value)
            out[axis] = self._cfg(axis).to_steps(value)
        return out

    def _move_estimate(self, targets: dict[str, int]) -> float:
        """Seconds a move to `targets` (steps) should take, from the current positions."""
        latest = self._history.latest()
        worst = 0.0
        for axis, steps in targets.items():
            cfg = self._axes[axis]
            here = cfg.to_steps(latest[0 if axis == "pan" else 1]) if latest else 0
            worst = max(worst, trapezoid_duration(steps - here, cfg.base_speed, cfg.speed, cfg.acceleration))
        return worst

    def move_to(self, pan: float | None, tilt: float | None, wait: bool = False,
                timeout: float | None = None) -> None:
        pan = check_angle("move_to: pan", pan, allow_none=True)
        tilt = check_angle("move_to: tilt", tilt, allow_none=True)
        with self._lock:
            targets = self._targets(pan, tilt)
            self._send_targets(targets)
            if wait:
                self._wait_for(targets, timeout)

    def _send_targets(self, targets: dict[str, int]) -> None:
        cmds = [(c, None) for c in self._to_position_mode()]
        cmds += [(f"{_AXIS_KEY[a]}P{n}", None) for a, n in targets.items()]
        if cmds:
            self._exchange(cmds)
            self._mode = "CI"

    def _wait_for(self, targets: dict[str, int], timeout: float | None) -> None:
        if timeout is None:
            timeout = 1.5 * self._move_estimate(targets) + 1.0 + 2 * self.timeout
        deadline = time.monotonic() + timeout
        pause = max(0.01, min(0.05, 1.0 / self.poll_hz if self.poll_hz else 0.05))
        while True:
            (p, q), t_write, times = self._exchange_timed([("PP", int), ("TP", int)])
            self._record(p, q, 0.5 * (t_write + times[-1]))
            at = {"pan": p, "tilt": q}
            if all(at[a] == n for a, n in targets.items()):
                return
            if time.monotonic() >= deadline:
                raise DeviceError(
                    f"PTU {self._uri.text!r}: move to {targets} steps did not finish within "
                    f"{timeout:.1f} s (at pan {p}, tilt {q} steps)")
            # let other threads use the link between polls
            self._lock.release()
            try:
                time.sleep(pause)
            finally:
                self._lock.acquire()

    def move_by(self, dpan: float = 0.0, dtilt: float = 0.0, wait: bool = False,
                timeout: float | None = None) -> None:
        dpan = check_angle("move_by: dpan", dpan)
        dtilt = check_angle("move_by: dtilt", dtilt)
        with self._lock:
            # Relative moves are made absolute here: a retried PO would move twice, and the
            # soft limits need the absolute target anyway.
            if self._mode == "CI":
                p, q = self._exchange([("PO", int), ("TO", int)])
            else:
                p, q = self._exchange([("PP", int), ("TP", int)])
            pan_cfg, tilt_cfg = self._axes["pan"], self._axes["tilt"]
            targets = self._targets(pan_cfg.to_rad(p) + dpan, tilt_cfg.to_rad(q) + dtilt)
            self._send_targets(targets)
            if wait:
                self._wait_for(targets, timeout)

    def slaved_move(self, pan: float, tilt: float, timeout: float | None = None) -> None:
        pan = check_angle("slaved_move: pan", pan)
        tilt = check_angle("slaved_move: tilt", tilt)
        with self._lock:
            targets = self._targets(pan, tilt)
            if timeout is None:
                timeout = 1.5 * self._move_estimate(targets) + 2.0 + self.timeout
            cmds = [(c, None) for c in self._to_position_mode()]
            cmds += [("S", None), (f"PP{targets['pan']}", None), (f"TP{targets['tilt']}", None),
                     ("A", None), ("I", None)]
            # The unit answers A only when the move has ended: the whole line gets the long timeout.
            self._exchange(cmds, timeout=timeout)
            self._mode = "CI"
            self._poll_locked()

    def set_velocity(self, pan_rate: float, tilt_rate: float) -> tuple[float, float, float]:
        rates = {"pan": check_angle("set_velocity: pan_rate", pan_rate),
                 "tilt": check_angle("set_velocity: tilt_rate", tilt_rate)}
        steps = {}
        for axis, rate in rates.items():
            cfg = self._cfg(axis)
            n = int(round(cfg.sign * rate / cfg.rad_per_step))
            if abs(n) > cfg.max_speed:
                raise ValueError(
                    f"set_velocity: {axis}_rate {rate:.4f} rad/s ({math.degrees(rate):.2f} deg/s) exceeds "
                    f"the unit's speed bound {cfg.max_speed * cfg.rad_per_step:.4f} rad/s")
            steps[axis] = n
        with self._lock:
            latest = self._history.latest()
            for i, axis in enumerate(("pan", "tilt")):
                if latest is not None and self._soft.outward(axis, latest[i], rates[axis]):
                    steps[axis] = 0  # pushing past a client soft limit: hold the axis
                    if not self._soft_stopped[axis]:
                        self._soft_stopped[axis] = True
                        self._emit_limit(LimitEvent(axis, latest[2], "soft"))
                else:
                    self._soft_stopped[axis] = False
            cmds = [] if self._mode == "CV" else [("CV", None)]
            cmds += [(f"PS{steps['pan']}", None), (f"TS{steps['tilt']}", None), ("PP", int), ("TP", int)]
            values, _, times = self._exchange_timed(cmds)
            self._mode = "CV"
            self._rates = dict(steps)
            # the positions were sampled between the last speed reply and the last position reply
            return self._record(values[-2], values[-1], 0.5 * (times[-3] + times[-1]))

    def _watch_soft_limits(self, pan: float, tilt: float, t: float) -> None:
        for axis, angle in (("pan", pan), ("tilt", tilt)):
            rate = self._rates[axis] * self._axes[axis].sign
            if rate and self._soft.outward(axis, angle, rate) and not self._soft_stopped[axis]:
                self._soft_stopped[axis] = True
                self._rates[axis] = 0
                self._exchange([(f"{_AXIS_KEY[axis]}S0", None)])
                self._emit_limit(LimitEvent(axis, t, "soft"))

    def set_speed(self, pan: float | None = None, tilt: float | None = None) -> None:
        with self._lock:
            new = {}
            for axis, value in (("pan", pan), ("tilt", tilt)):
                value = check_angle(f"set_speed: {axis}", value, allow_none=True)
                if value is None:
                    continue
                cfg = self._cfg(axis)
                n = int(round(value / cfg.rad_per_step))
                if not cfg.min_speed <= n <= cfg.max_speed:
                    raise ValueError(
                        f"set_speed: {axis} {value:.4f} rad/s is outside the unit's speed bounds "
                        f"[{cfg.min_speed * cfg.rad_per_step:.4f}, {cfg.max_speed * cfg.rad_per_step:.4f}] rad/s")
                new[axis] = n
            if self._mode == "CI" and new:  # in velocity mode PS is the velocity: keep for later
                self._exchange([(f"{_AXIS_KEY[a]}S{n}", None) for a, n in new.items()])
            for axis, n in new.items():
                self._axes[axis].speed = n

    def set_acceleration(self, pan: float | None = None, tilt: float | None = None) -> None:
        with self._lock:
            new = {}
            for axis, value in (("pan", pan), ("tilt", tilt)):
                value = check_angle(f"set_acceleration: {axis}", value, allow_none=True)
                if value is None:
                    continue
                if not value > 0:
                    raise ValueError(f"set_acceleration: {axis} must be positive rad/s², got {value}")
                new[axis] = max(1, int(round(value / self._cfg(axis).rad_per_step)))
            if new:
                self._exchange([(f"{_AXIS_KEY[a]}A{n}", None) for a, n in new.items()])
            for axis, n in new.items():
                self._axes[axis].acceleration = n

    def halt(self, axis: str | None = None) -> None:
        cmd = "H" if axis is None else "H" + _AXIS_KEY[check_axis(axis)]
        with self._lock:
            self._exchange([(cmd, None)])
            for a in (("pan", "tilt") if axis is None else (axis,)):
                self._rates[a] = 0

    def reset(self, timeout: float | None = None) -> None:
        with self._lock:
            self._in_reset = True
            try:
                self._exchange([("R", None)], timeout=timeout or self._reset_timeout, retry=False)
            finally:
                self._in_reset = False
            self._history.clear()
            self._mode = None
            self._rates = {"pan": 0, "tilt": 0}
            self._exchange([(c, None) for c in self._to_position_mode()])
            self._mode = "CI"
            self._poll_locked()

    # ----- extras of the D46 -----------------------------------------------------------
    def set_device_limits(self, enabled: bool) -> None:
        """Enable (LE) or disable (LD) the unit's own limit enforcement. Disabled, it can
        drive into its hard stops and lose steps."""
        self._exchange([("LE" if enabled else "LD", None)])

    def status(self) -> dict:
        """Firmware version and the O reading (supply voltage, temperatures) as the unit says them."""
        version, env = self._exchange([("V", None), ("O", None)])
        numbers = [float(x) for x in env.replace(",", " ").split() if _is_number(x)]
        return {"version": version, "environment": env,
                "supply_voltage": numbers[0] if numbers else None}

    def command(self, text: str, timeout: float | None = None) -> str:
        """Send one raw command (e.g. 'PD') and return its reply text; PtuError on `!`."""
        if not text or any(ch.isspace() for ch in text):
            raise ValueError(f"command: expected one command without spaces, got {text!r}")
        return self._exchange([(text, None)], timeout=timeout)[0]


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False
