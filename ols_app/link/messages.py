"""The messages a station and the overview exchange: frozen dataclasses, SI units.

Angles are radians, times UTC seconds (POSIX epoch; `t` is the time of the event, for an
observation the exposure time), rates rad/s, pixels sensor pixels unless named otherwise.
Every message validates its fields on construction, so a bad value is caught where it is
made (on the sender) and where it arrives (the codec builds messages through the same
constructors). An error names the message kind, the field and what was expected.

Ranges (inclusive): azimuth [0, 2π] (2π is north again), elevation [-π/2, π/2], pan
[-2π, 2π], tilt [-π, π], rates |r| <= 20 rad/s, `t` in [0, 1e10] s, angular sigma in
(0, π], pixel coordinates |x| <= 1e5. Optional numbers take None or NaN for "unknown"
(NaN travels as None). Nested dicts have fixed keys (listed by each field); missing
optional keys are filled with their defaults (or left out where a receiver applies its
own default: a cue's az/el, a ray's range_min/range_max), unknown keys are rejected.

`session` (Hello, Status, Observation, Heartbeat) and `seq` / `seq_last` are stamped by the
station's server when it publishes; a sender may leave them at their defaults / 0.
"""
from __future__ import annotations

import math
import numbers
import time
from dataclasses import dataclass, field, fields
from typing import Any, Callable, ClassVar, Mapping

from ols_app.engine.camera_model import CameraModel
from ols_app.link.errors import LinkError

PROTOCOL_VERSION = 1

MODES = ("idle", "scan", "track", "manual", "cue", "halted", "fault")
COMMAND_MODES = ("idle", "scan", "track", "manual")  # what a 'mode' command may ask for
DEVICE_STATES = ("ok", "stale", "failed", "absent", "unknown")
OBSERVATION_STATES = ("tracking", "reacquired", "detected")
# 'replay', 'hello' and 'keepalive' are answered by the station's server itself (the client
# sends them on its own), the rest by the worker.
ACTIONS = (
    "mode", "rates", "goto", "cue", "select", "halt", "zoom", "replay", "ping",
    "stationing", "rectification", "appearance", "hello", "keepalive",
)
SERVER_ACTIONS = ("replay", "hello", "keepalive")

MAX_NAME_LEN = 64          # station names, target ids, short labels
MAX_TEXT_LEN = 4096        # details, error texts
MAX_PREVIEW_JPEG = 2_000_000
MAX_APPEARANCE_BYTES = 200_000
MAX_REPLAY_SPAN = 100_000  # seqs one 'replay' command may ask for
MAX_PIXEL = 1e5
MAX_RATE = 20.0            # rad/s
MAX_T = 1e10               # UTC s (year 2286)
INT64 = 2**63 - 1
TWO_PI = 2.0 * math.pi


class _FieldError(Exception):
    """Raised by a field validator; the message class turns it into a LinkError."""

    def __init__(self, path: str, expected: str, value: Any) -> None:
        super().__init__(path)
        self.path, self.expected, self.value = path, expected, value


_MISSING = object()


def _short(value: Any) -> str:
    """A bounded repr for error texts (a fuzzed field may be megabytes long)."""
    if value is _MISSING:
        return "nothing (the key is missing)"
    if isinstance(value, (bytes, bytearray)):
        return f"{type(value).__name__} of {len(value)} bytes"
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


Validator = Callable[[str, Any], Any]


# ---------------------------------------------------------------- field validators
def _is_int(v: Any) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _is_real(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and not _is_bool_like(v)


def _is_bool_like(v: Any) -> bool:
    return type(v).__name__ == "bool_"  # numpy's bool is not a number here


def _optional(check: Validator) -> Validator:
    def run(path: str, v: Any) -> Any:
        return None if v is None else check(path, v)

    run.expected = getattr(check, "expected", "") + " or None"  # type: ignore[attr-defined]
    return run


def real(lo: float = -math.inf, hi: float = math.inf, *, lo_open: bool = False,
         unit: str = "", optional: bool = False, shown: str | None = None) -> Validator:
    """A finite number in [lo, hi] (or (lo, hi] with lo_open), returned as float.

    `shown` is how the range reads in error texts (e.g. "[0, 2π]")."""
    left = "(" if lo_open else "["
    rng = "" if (lo == -math.inf and hi == math.inf) else f" in {left}{lo:g}, {hi:g}]"
    if shown:
        rng = f" in {shown}"
    expected = f"a finite number{rng}{' ' + unit if unit else ''}"

    def check(path: str, v: Any) -> float:
        if not _is_real(v):
            raise _FieldError(path, expected, v)
        try:
            x = float(v)
        except (OverflowError, ValueError, TypeError):
            raise _FieldError(path, expected, v) from None
        if not math.isfinite(x) or x > hi or x < lo or (lo_open and x == lo):
            raise _FieldError(path, expected, v)
        return x

    check.expected = expected  # type: ignore[attr-defined]
    if not optional:
        return check

    def unknown_or_number(path: str, v: Any) -> float | None:
        # an optional number may be None or NaN for "unknown"; both travel as None
        if v is None or (_is_real(v) and math.isnan(float(v))):
            return None
        return check(path, v)

    unknown_or_number.expected = expected + " or None (NaN: unknown)"  # type: ignore[attr-defined]
    return unknown_or_number


def integer(lo: int = -INT64 - 1, hi: int = INT64, *, optional: bool = False) -> Validator:
    """An integer in [lo, hi], returned as int."""
    expected = f"an integer in [{lo}, {hi}]"

    def check(path: str, v: Any) -> int:
        if not _is_int(v) or not lo <= int(v) <= hi:
            raise _FieldError(path, expected, v)
        return int(v)

    check.expected = expected  # type: ignore[attr-defined]
    return _optional(check) if optional else check


def text(max_len: int = MAX_NAME_LEN, *, choices: tuple[str, ...] | None = None,
         empty: bool = False, optional: bool = False) -> Validator:
    """A str of at most max_len characters (non-empty unless empty=True), or one of choices."""
    if choices:
        expected = "one of " + ", ".join(repr(c) for c in choices)
    else:
        expected = f"a {'' if empty else 'non-empty '}string of at most {max_len} characters"

    def check(path: str, v: Any) -> str:
        if not isinstance(v, str):
            raise _FieldError(path, expected, v)
        if choices is not None:
            if v not in choices:
                raise _FieldError(path, expected, v)
        elif len(v) > max_len or (not empty and not v):
            raise _FieldError(path, expected, v)
        return str(v)

    check.expected = expected  # type: ignore[attr-defined]
    return _optional(check) if optional else check


def boolean() -> Validator:
    expected = "a bool (true/false)"

    def check(path: str, v: Any) -> bool:
        if isinstance(v, bool):
            return v
        if _is_bool_like(v):
            return bool(v)
        raise _FieldError(path, expected, v)

    check.expected = expected  # type: ignore[attr-defined]
    return check


def binary(max_len: int, *, min_len: int = 0, magic: bytes | None = None,
           what: str = "bytes", optional: bool = False) -> Validator:
    """bytes of min_len..max_len bytes, starting with magic when given."""
    expected = f"{what} of {min_len}..{max_len} bytes"

    def check(path: str, v: Any) -> bytes:
        if not isinstance(v, (bytes, bytearray, memoryview)):
            raise _FieldError(path, expected, v)
        b = bytes(v)
        if not min_len <= len(b) <= max_len or (magic is not None and not b.startswith(magic)):
            raise _FieldError(path, expected, v)
        return b

    check.expected = expected  # type: ignore[attr-defined]
    return _optional(check) if optional else check


def sequence(item: Validator, *, length: int | None = None, max_items: int = 1000,
             optional: bool = False, as_tuple: bool = True, what: str = "") -> Validator:
    """A list/tuple of items (exactly `length` of them when given)."""
    count = f"{length}" if length is not None else f"at most {max_items}"
    expected = what or f"a list of {count} items, each {getattr(item, 'expected', 'valid')}"

    def check(path: str, v: Any) -> Any:
        if not isinstance(v, (list, tuple)):
            raise _FieldError(path, expected, v)
        if (length is not None and len(v) != length) or len(v) > max_items:
            raise _FieldError(path, expected, v)
        out = [item(f"{path}[{i}]", x) for i, x in enumerate(v)]
        return tuple(out) if as_tuple else out

    check.expected = expected  # type: ignore[attr-defined]
    return _optional(check) if optional else check


_REQUIRED = object()
_OMIT = object()  # default meaning "leave the key out" (receivers use .get(key, their default))


def record(schema: Mapping[str, tuple[Validator, Any]], *, optional: bool = False,
           rule: Callable[[str, dict], None] | None = None) -> Validator:
    """A dict with exactly these str keys; schema: key -> (validator, default or _REQUIRED)."""
    keys = ", ".join(schema)
    expected = f"a map with keys {keys}" if schema else "an empty map"

    def check(path: str, v: Any) -> dict:
        if not isinstance(v, Mapping):
            raise _FieldError(path, expected, v)
        unknown = [k for k in v if k not in schema]
        if unknown:
            raise _FieldError(path, f"{expected} (unknown key {_short(unknown[0])})", v)
        out: dict[str, Any] = {}
        for key, (val, default) in schema.items():
            sub = f"{path}.{key}"
            if key in v:
                out[key] = val(sub, v[key])
            elif default is _REQUIRED:
                raise _FieldError(sub, getattr(val, "expected", "a value"), _MISSING)
            elif default is not _OMIT:
                out[key] = default() if callable(default) else default
        if rule is not None:
            rule(path, out)
        return out

    check.expected = expected  # type: ignore[attr-defined]
    return _optional(check) if optional else check


def mapping(value: Validator, *, max_items: int = 64, key_len: int = MAX_NAME_LEN) -> Validator:
    """A dict of str keys (non-empty, bounded) to values checked by `value`."""
    expected = f"a map of at most {max_items} string keys to {getattr(value, 'expected', 'values')}"

    def check(path: str, v: Any) -> dict:
        if not isinstance(v, Mapping) or len(v) > max_items:
            raise _FieldError(path, expected, v)
        out = {}
        for k, x in v.items():
            if not isinstance(k, str) or not k or len(k) > key_len:
                raise _FieldError(path, f"{expected} (bad key {_short(k)})", v)
            out[k] = value(f"{path}[{k!r}]", x)
        return out

    check.expected = expected  # type: ignore[attr-defined]
    return check


def plain(*, max_depth: int = 8, max_items: int = 10_000) -> Validator:
    """A JSON-like value: None, bool, int64, finite float, str, bytes, lists and str-keyed maps.

    Used for free-form payloads (reply results, stationing and rectification arguments).
    """
    expected = (f"plain data (None, bool, int, finite float, str <= {MAX_TEXT_LEN}, bytes, "
                f"lists, string-keyed maps; nesting <= {max_depth})")

    def walk(path: str, v: Any, depth: int, budget: list[int]) -> Any:
        budget[0] -= 1
        if budget[0] < 0 or depth > max_depth:
            raise _FieldError(path, expected + f", at most {max_items} values", v)
        if v is None or isinstance(v, bool):
            return v
        if _is_int(v):
            if not -INT64 - 1 <= int(v) <= INT64:
                raise _FieldError(path, expected, v)
            return int(v)
        if _is_real(v):
            if not math.isfinite(float(v)):
                raise _FieldError(path, expected, v)
            return float(v)
        if isinstance(v, str):
            if len(v) > MAX_TEXT_LEN:
                raise _FieldError(path, expected, v)
            return v
        if isinstance(v, (bytes, bytearray)):
            if len(v) > MAX_APPEARANCE_BYTES:
                raise _FieldError(path, expected, v)
            return bytes(v)
        if isinstance(v, (list, tuple)):
            return [walk(f"{path}[{i}]", x, depth + 1, budget) for i, x in enumerate(v)]
        if isinstance(v, Mapping):
            out = {}
            for k, x in v.items():
                if not isinstance(k, str) or len(k) > MAX_NAME_LEN * 2:
                    raise _FieldError(path, expected + " (map keys are strings)", k)
                out[k] = walk(f"{path}[{k!r}]", x, depth + 1, budget)
            return out
        raise _FieldError(path, expected, v)

    def check(path: str, v: Any) -> dict:
        if not isinstance(v, Mapping):
            raise _FieldError(path, "a map of " + expected, v)
        return walk(path, v, 0, [max_items])

    check.expected = "a map of " + expected  # type: ignore[attr-defined]
    return check


# ---------------------------------------------------------------- common fields
STATION = text(MAX_NAME_LEN)
TIME = real(0.0, MAX_T, unit="UTC s")
AZ = real(0.0, TWO_PI, unit="rad (azimuth)", shown="[0, 2π]")
EL = real(-math.pi / 2, math.pi / 2, unit="rad (elevation)", shown="[-π/2, π/2]")
PAN = real(-TWO_PI, TWO_PI, unit="rad (pan)", shown="[-2π, 2π]")
TILT = real(-math.pi, math.pi, unit="rad (tilt)", shown="[-π, π]")
RATE = real(-MAX_RATE, MAX_RATE, unit="rad/s")
SEQ = integer(0, INT64)
SEQ_LAST = integer(-1, INT64)  # -1 or 0: no observation yet
PIXEL = real(-MAX_PIXEL, MAX_PIXEL, unit="px")
SIZE_PX = real(0.0, MAX_PIXEL, unit="px")
IMAGE_SIZE = integer(1, 100_000)
SESSION = text(MAX_NAME_LEN, empty=True)
TARGET = text(MAX_NAME_LEN, optional=True)
BOX = sequence(real(-MAX_PIXEL, MAX_PIXEL), length=4,
               what="a box [x, y, w, h] of 4 finite numbers (px), |x| <= 1e5, w and h >= 0")


def _box_rule(path: str, box: tuple[float, ...]) -> tuple[float, ...]:
    if box[2] < 0 or box[3] < 0:
        raise _FieldError(path, "a box [x, y, w, h] with w >= 0 and h >= 0 (px)", list(box))
    return box


def box(optional: bool = False) -> Validator:
    def check(path: str, v: Any) -> tuple[float, ...]:
        return _box_rule(path, BOX(path, v))

    check.expected = BOX.expected  # type: ignore[attr-defined]
    return _optional(check) if optional else check


def _camera(path: str, v: Any) -> dict:
    if not isinstance(v, Mapping):
        raise _FieldError(path, "a camera model map (CameraModel.to_dict())", v)
    try:
        return CameraModel.from_dict(v).to_dict()
    except Exception as exc:  # GeometryError, TypeError, ...: all mean a bad camera map
        raise _FieldError(path, f"a valid camera model map ({exc})", dict(v)) from None


_camera.expected = "a camera model map (CameraModel.to_dict())"  # type: ignore[attr-defined]


def _gps_rule(path: str, gps: dict) -> None:
    if gps["fix"]:  # a 2D fix has no altitude: only the position is required
        for key in ("lat", "lon"):
            if gps[key] is None:
                raise _FieldError(f"{path}.{key}", "a value when fix is true", None)


GPS = record({
    "fix": (boolean(), _REQUIRED),
    "lat": (real(-90.0, 90.0, unit="deg", optional=True), None),
    "lon": (real(-180.0, 180.0, unit="deg", optional=True), None),
    "alt": (real(-1000.0, 100_000.0, unit="m (HAE)", optional=True), None),
    "sigma_h": (real(0.0, 1e6, unit="m", optional=True), None),
    "sigma_v": (real(0.0, 1e6, unit="m", optional=True), None),
    "satellites": (integer(0, 1000, optional=True), None),
}, optional=True, rule=_gps_rule)

CLOCK = record({
    "source": (text(MAX_NAME_LEN), _REQUIRED),
    "offset_s": (real(-1e9, 1e9, unit="s", optional=True), None),
    "quality": (text(MAX_NAME_LEN), "unknown"),
    "sigma_s": (real(0.0, 1e6, unit="s", optional=True), None),
})

DEVICE = record({
    "state": (text(choices=DEVICE_STATES), _REQUIRED),
    "detail": (text(MAX_TEXT_LEN, empty=True), ""),
})

TRACK = record({
    "id": (integer(-1, INT64), _REQUIRED),
    "state": (text(MAX_NAME_LEN), _REQUIRED),
    "confidence": (real(0.0, 1.0), 0.0),
    "target": (TARGET, None),
}, optional=True)

OVERLAY = record({
    "box": (box(optional=True), None),
    "detections": (sequence(sequence(PIXEL, length=3, as_tuple=False), max_items=1000,
                            as_tuple=False,
                            what="a list of at most 1000 [u, v, size] triples (px)"), list),
    "track_id": (integer(-1, INT64, optional=True), None),
    "state": (text(MAX_NAME_LEN, optional=True), None),
    "target": (TARGET, None),
    "mode": (text(MAX_NAME_LEN, optional=True), None),
})

ENU3 = sequence(real(-1e8, 1e8), length=3, optional=True, as_tuple=False,
                what="a list [e, n, u] of 3 finite numbers (m or m/s)")


def _ray_rule(path: str, ray: dict) -> None:
    if ray["origin"] is None or ray["direction"] is None:
        raise _FieldError(path, "a ray with origin [e, n, u] m and direction [e, n, u]", ray)
    if math.hypot(*ray["direction"]) < 1e-9:
        raise _FieldError(f"{path}.direction", "a non-zero direction vector", ray["direction"])
    lo, hi = ray.get("range_min", 0.0), ray.get("range_max", math.inf)
    if lo is not None and hi is not None and lo > hi:
        raise _FieldError(f"{path}.range_max", f"range_min <= range_max ({lo:g} m)", hi)


# A bearing to search along: the line origin + r * direction, range_min <= r <= range_max (m).
RAY = record({
    "origin": (ENU3, _REQUIRED), "direction": (ENU3, _REQUIRED),
    "range_min": (real(0.0, 1e7, unit="m", optional=True), _OMIT),
    "range_max": (real(0.0, 1e7, unit="m", optional=True), _OMIT),
}, optional=True, rule=_ray_rule)


def _cue_rule(path: str, args: dict) -> None:
    if ("az" in args) != ("el" in args):
        raise _FieldError(f"{path}.{'el' if 'az' in args else 'az'}", "az and el given together", _MISSING)
    if args["position"] is None and args["ray"] is None and "az" not in args:
        raise _FieldError(path, "a cue with position [e, n, u], a ray {origin, direction} or az/el",
                          {k: v for k, v in args.items() if k != "appearance"})

# Arguments of each command action (validated by Command).
ACTION_ARGS: dict[str, Validator] = {
    # reject: the object tracked now is not a target (a wrong or unconfirmed lock): the
    # station leaves it alone for a while
    "mode": record({"mode": (text(choices=COMMAND_MODES), _REQUIRED), "reject": (boolean(), False)}),
    "rates": record({"pan_rate": (RATE, _REQUIRED), "tilt_rate": (RATE, _REQUIRED)}),
    "goto": record({"az": (AZ, _REQUIRED), "el": (EL, _REQUIRED)}),
    "cue": record({
        "target": (text(MAX_NAME_LEN), _REQUIRED),
        "az": (AZ, _OMIT), "el": (EL, _OMIT),
        "position": (ENU3, None), "velocity": (ENU3, None), "ray": (RAY, None),
        "appearance": (binary(MAX_APPEARANCE_BYTES, optional=True), None),
    }, rule=_cue_rule),
    "select": record({"box": (box(), _REQUIRED), "frame_id": (SEQ, _REQUIRED),
                      "target": (TARGET, None)}),
    "halt": record({}),
    "zoom": record({"position": (real(-1e9, 1e9), _REQUIRED)}),
    "replay": record({"from_seq": (SEQ, _REQUIRED), "to_seq": (SEQ, _REQUIRED),
                      "session": (text(MAX_NAME_LEN, optional=True), None)},
                     rule=lambda p, a: _replay_rule(p, a)),
    "ping": record({}),
    "appearance": record({}),
    "hello": record({}),
    "keepalive": record({}),
    "stationing": plain(),
    "rectification": plain(),
}


def _replay_rule(path: str, args: dict) -> None:
    span = args["to_seq"] - args["from_seq"]
    if not 0 <= span < MAX_REPLAY_SPAN:
        raise _FieldError(f"{path}.to_seq",
                          f"from_seq <= to_seq < from_seq + {MAX_REPLAY_SPAN}", args["to_seq"])


# ---------------------------------------------------------------- message classes
class _Message:
    """Shared behaviour: validate and normalise every field on construction."""

    KIND: ClassVar[str]
    _SCHEMA: ClassVar[dict[str, Validator]]

    def __post_init__(self) -> None:
        for f in fields(self):  # type: ignore[arg-type]
            check = self._SCHEMA[f.name]
            try:
                value = check(f.name, getattr(self, f.name))
            except _FieldError as exc:
                raise LinkError(
                    f"{self.KIND}.{exc.path}: expected {exc.expected}, got {_short(exc.value)}",
                    reason="bad_field", kind=self.KIND, field=exc.path,
                    msg_id=self._id_hint()) from None
            object.__setattr__(self, f.name, value)
        self._check_whole()

    def _id_hint(self) -> int | None:
        ident = getattr(self, "id", None)
        return int(ident) if _is_int(ident) and 0 <= int(ident) <= INT64 else None

    def _check_whole(self) -> None:
        """Cross-field rules (overridden where a message has them)."""

    def fields_dict(self) -> dict[str, Any]:
        """The fields as a plain dict (what the codec packs)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}  # type: ignore[arg-type]


@dataclass(frozen=True)
class Hello(_Message):
    """A station introduces itself: role, software, protocol, capabilities, camera model."""

    KIND: ClassVar[str] = "hello"
    station: str
    t: float
    role: str               # 'station', 'replay', 'sim', ...
    software: str
    protocol: int
    capabilities: tuple[str, ...]
    camera: dict            # CameraModel.to_dict()
    width: int              # delivered image size, px
    height: int
    seq_last: int           # last observation seq of this session (stamped by the server; -1/0: none)
    session: str = ""       # random id of this server instance (stamped by the server)

    _SCHEMA: ClassVar[dict[str, Validator]] = {
        "station": STATION, "t": TIME, "role": text(MAX_NAME_LEN),
        "software": text(256), "protocol": integer(1, 1_000_000),
        "capabilities": sequence(text(MAX_NAME_LEN), max_items=64),
        "camera": _camera, "width": IMAGE_SIZE, "height": IMAGE_SIZE, "seq_last": SEQ_LAST,
        "session": SESSION,
    }


@dataclass(frozen=True)
class Status(_Message):
    """Station health and pointing: mode, devices, GPS fix, clock, PTU angles and rates."""

    KIND: ClassVar[str] = "status"
    station: str
    t: float
    mode: str                         # one of MODES
    devices: dict[str, dict]          # name -> {'state': DEVICE_STATES, 'detail': str}
    gps: dict | None                  # {'fix', 'lat' deg, 'lon' deg, 'alt' m, 'sigma_h' m, ...}
    clock: dict                       # {'source', 'offset_s', 'quality', 'sigma_s'}
    pan: float
    tilt: float
    pan_rate: float
    tilt_rate: float
    az: float                         # optical axis in world, rad
    el: float
    fps: float
    track: dict | None                # {'id', 'state', 'confidence' 0..1, 'target'}
    seq_last: int
    zoom: float | None = None
    session: str = ""

    _SCHEMA: ClassVar[dict[str, Validator]] = {
        "station": STATION, "t": TIME, "mode": text(choices=MODES),
        "devices": mapping(DEVICE, max_items=32), "gps": GPS, "clock": CLOCK,
        "pan": PAN, "tilt": TILT, "pan_rate": RATE, "tilt_rate": RATE, "az": AZ, "el": EL,
        "fps": real(0.0, 100_000.0, unit="frames/s"), "track": TRACK, "seq_last": SEQ_LAST,
        "zoom": real(-1e9, 1e9, optional=True), "session": SESSION,
    }


@dataclass(frozen=True)
class Observation(_Message):
    """One bearing: the world direction of a tracked object at the exposure time `t`."""

    KIND: ClassVar[str] = "observation"
    station: str
    t: float                 # exposure time, UTC s
    seq: int                 # assigned by the server, 1, 2, ... per session
    frame_id: int
    exposure_s: float
    az: float                # world bearing, rad
    el: float
    sigma_rad: float         # isotropic angular 1-sigma about the ray
    u: float                 # pixel centre, px
    v: float
    box: tuple[float, float, float, float]
    pan: float               # PTU angles at exposure time, rad
    tilt: float
    track_id: int            # local track id (-1: none)
    score: float
    state: str               # one of OBSERVATION_STATES
    target: str | None       # global target id when cued
    size_px: float
    session: str = ""

    _SCHEMA: ClassVar[dict[str, Validator]] = {
        "station": STATION, "t": TIME, "seq": SEQ, "frame_id": SEQ,
        "exposure_s": real(0.0, 60.0, unit="s"), "az": AZ, "el": EL,
        "sigma_rad": real(0.0, math.pi, lo_open=True, unit="rad", shown="(0, π]"), "u": PIXEL, "v": PIXEL,
        "box": box(), "pan": PAN, "tilt": TILT, "track_id": integer(-1, INT64),
        "score": real(-1e9, 1e9), "state": text(choices=OBSERVATION_STATES), "target": TARGET,
        "size_px": SIZE_PX, "session": SESSION,
    }


@dataclass(frozen=True)
class Preview(_Message):
    """A scaled JPEG of a frame with overlay data (overlay coordinates in sensor px)."""

    KIND: ClassVar[str] = "preview"
    station: str
    t: float
    frame_id: int
    jpeg: bytes
    width: int               # preview size, px
    height: int
    scale: float             # preview px / sensor px
    overlay: dict            # {'box', 'detections' [[u, v, size]...], 'track_id', 'state', 'target'}
    az: float
    el: float
    pan: float
    tilt: float

    _SCHEMA: ClassVar[dict[str, Validator]] = {
        "station": STATION, "t": TIME, "frame_id": SEQ,
        "jpeg": binary(MAX_PREVIEW_JPEG, min_len=4, magic=b"\xff\xd8",
                       what="JPEG bytes (starting FF D8)"),
        "width": IMAGE_SIZE, "height": IMAGE_SIZE,
        "scale": real(0.0, 1000.0, lo_open=True), "overlay": OVERLAY,
        "az": AZ, "el": EL, "pan": PAN, "tilt": TILT,
    }


def _command_args(path: str, v: Any) -> dict:
    return v  # checked per action in Command._check_whole


_command_args.expected = "a map"  # type: ignore[attr-defined]


@dataclass(frozen=True)
class Command(_Message):
    """A request to a station; `args` depend on `action` (see ACTION_ARGS)."""

    KIND: ClassVar[str] = "command"
    station: str
    t: float
    id: int
    action: str
    args: dict = field(default_factory=dict)

    _SCHEMA: ClassVar[dict[str, Validator]] = {
        "station": STATION, "t": TIME, "id": SEQ, "action": text(choices=ACTIONS),
        "args": _command_args,
    }

    def _check_whole(self) -> None:
        try:
            args = ACTION_ARGS[self.action]("args", self.args)
        except _FieldError as exc:
            raise LinkError(
                f"command.{exc.path} ('{self.action}'): expected {exc.expected}, "
                f"got {_short(exc.value)}",
                reason="bad_field", kind=self.KIND, field=exc.path, msg_id=self.id) from None
        object.__setattr__(self, "args", args)


@dataclass(frozen=True)
class Reply(_Message):
    """The answer to Command `id`: ok, or an error text naming what was wrong; a result map."""

    KIND: ClassVar[str] = "reply"
    station: str
    t: float
    id: int
    ok: bool
    error: str | None = None
    result: dict = field(default_factory=dict)

    _SCHEMA: ClassVar[dict[str, Validator]] = {
        "station": STATION, "t": TIME, "id": SEQ, "ok": boolean(),
        "error": text(MAX_TEXT_LEN, optional=True), "result": plain(),
    }

    def _check_whole(self) -> None:
        if not self.ok and not self.error:
            raise LinkError("reply.error: expected a text saying what failed when ok is false, "
                            "got None", reason="bad_field", kind=self.KIND, field="error",
                            msg_id=self.id)

    @classmethod
    def answer(cls, command: Command, ok: bool = True, error: str | None = None,
               result: Mapping[str, Any] | None = None, t: float | None = None) -> "Reply":
        """The reply to `command` (same station and id); `t` defaults to now (UTC s)."""
        return cls(station=command.station, t=time.time() if t is None else t, id=command.id,
                   ok=ok, error=error, result=dict(result or {}))


@dataclass(frozen=True)
class Heartbeat(_Message):
    """Sent by the station's server every heartbeat interval; `seq_last` exposes tail gaps."""

    KIND: ClassVar[str] = "heartbeat"
    station: str
    t: float
    seq_last: int
    session: str = ""

    _SCHEMA: ClassVar[dict[str, Validator]] = {
        "station": STATION, "t": TIME, "seq_last": SEQ_LAST, "session": SESSION,
    }


Message = Hello | Status | Observation | Preview | Command | Reply | Heartbeat

MESSAGE_TYPES: dict[str, type] = {
    cls.KIND: cls for cls in (Hello, Status, Observation, Preview, Command, Reply, Heartbeat)
}


__all__ = [
    "PROTOCOL_VERSION", "MODES", "COMMAND_MODES", "DEVICE_STATES", "OBSERVATION_STATES",
    "ACTIONS", "SERVER_ACTIONS", "ACTION_ARGS", "MESSAGE_TYPES", "Message",
    "Hello", "Status", "Observation", "Preview", "Command", "Reply", "Heartbeat",
]
