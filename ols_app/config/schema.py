"""Validation of parsed TOML tables, with errors that name file, key path and expectation.

A :class:`Section` wraps one table at a key path such as ``stations[2].camera``. Each
getter both reads a key and declares it known, so after the last getter
:meth:`Section.finish` can reject whatever was not asked for, suggesting the closest
known key. Array indices in key paths count from 0, in file order.

The deployment file's own vocabulary (key names, defaults, ranges) is at the bottom.
"""
from __future__ import annotations

import difflib
import math
import os
import re
import tomllib
from pathlib import Path
from typing import Any, Iterable

from ols_app.errors import ConfigError

_MISSING = object()


def _type_name(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, dict):
        return "a table"
    return type(value).__name__


def _interval_text(lo: float | None, hi: float | None, lo_open: bool, hi_open: bool) -> str:
    if lo is None and hi is None:
        return ""
    if hi is None:
        return f" {'>' if lo_open else '>='} {lo:g}"
    if lo is None:
        return f" {'<' if hi_open else '<='} {hi:g}"
    return f" in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"


class Section:
    """One TOML table being validated. `source` names the file in messages."""

    def __init__(self, data: Any, path: str, source: str, what: str = "a table"):
        self.path = path
        self.source = source
        self._known: list[str] = []
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: {path or '(top level)'}: expected {what}, got {_type_name(data)}")
        self._data = data

    # ------------------------------------------------------------------ basics
    def key_path(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def error(self, key: str | None, message: str) -> ConfigError:
        where = self.key_path(key) if key is not None else (self.path or "(top level)")
        return ConfigError(f"{self.source}: {where}: {message}")

    def has(self, key: str) -> bool:
        return key in self._data

    def _take(self, key: str, default: Any, form: str) -> tuple[bool, Any]:
        """(present, value): the file's value, or the default when absent."""
        if key not in self._known:
            self._known.append(key)
        if key in self._data:
            return True, self._data[key]
        if default is _MISSING:
            raise self.error(key, f"missing required key; expected {form}")
        return False, default

    def _wrong(self, key: str, form: str, value: Any) -> ConfigError:
        return self.error(key, f"expected {form}, got {value!r} ({_type_name(value)})")

    # ------------------------------------------------------------------ scalars
    def number(self, key: str, default: Any = _MISSING, *, lo: float | None = None,
               hi: float | None = None, lo_open: bool = False, hi_open: bool = False,
               unit: str = "") -> float:
        """A finite float (TOML integers accepted) within the given bounds."""
        form = f"a number{_interval_text(lo, hi, lo_open, hi_open)}{f' ({unit})' if unit else ''}"
        present, value = self._take(key, default, form)
        if not present:
            return value
        return self._check_number(key, value, form, lo, hi, lo_open, hi_open)

    def _check_number(self, key: str, value: Any, form: str, lo, hi, lo_open, hi_open) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self._wrong(key, form, value)
        value = float(value)
        if not math.isfinite(value):
            raise self.error(key, f"expected {form}, got {value!r} (not finite)")
        below = lo is not None and (value <= lo if lo_open else value < lo)
        above = hi is not None and (value >= hi if hi_open else value > hi)
        if below or above:
            raise self.error(key, f"out of range: expected {form}, got {value!r}")
        return value

    def integer(self, key: str, default: Any = _MISSING, *, lo: int | None = None,
                hi: int | None = None, unit: str = "") -> int:
        form = f"an integer{_interval_text(lo, hi, False, False)}{f' ({unit})' if unit else ''}"
        present, value = self._take(key, default, form)
        if not present:
            return value
        if isinstance(value, bool) or not isinstance(value, int):
            raise self._wrong(key, form, value)
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise self.error(key, f"out of range: expected {form}, got {value!r}")
        return value

    def string(self, key: str, default: Any = _MISSING, *, choices: Iterable[str] | None = None,
               pattern: str | None = None, form: str | None = None) -> Any:
        choices = tuple(choices) if choices is not None else None
        if form is None:
            form = ("one of " + ", ".join(repr(c) for c in choices)) if choices else "a string"
        present, value = self._take(key, default, form)
        if not present:
            return value
        if not isinstance(value, str):
            raise self._wrong(key, form, value)
        if choices is not None and value not in choices:
            close = difflib.get_close_matches(value, choices, n=1, cutoff=0.5)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise self.error(key, f"expected {form}, got {value!r}{hint}")
        if pattern is not None and not re.fullmatch(pattern, value):
            raise self.error(key, f"expected {form}, got {value!r}")
        return value

    # ------------------------------------------------------------------ arrays
    def numbers(self, key: str, default: Any = _MISSING, *, length: int | Iterable[int],
                lo: float | None = None, hi: float | None = None, unit: str = "") -> Any:
        """An array of finite numbers with one of the allowed lengths -> tuple of floats."""
        lengths = (length,) if isinstance(length, int) else tuple(length)
        count = " or ".join(str(n) for n in lengths)
        form = (f"an array of {count} numbers{_interval_text(lo, hi, False, False)}"
                f"{f' ({unit})' if unit else ''}")
        present, value = self._take(key, default, form)
        if not present:
            return value
        if not isinstance(value, list):
            raise self._wrong(key, form, value)
        if len(value) not in lengths:
            raise self.error(key, f"expected {form}, got {len(value)} element(s): {value!r}")
        element = f"a number{_interval_text(lo, hi, False, False)}{f' ({unit})' if unit else ''}"
        return tuple(self._check_number(f"{key}[{i}]", v, element, lo, hi, False, False)
                     for i, v in enumerate(value))

    def interval(self, key: str, default: Any = _MISSING, *, lo: float, hi: float,
                 unit: str = "") -> Any:
        """A pair [min, max] with lo <= min < max <= hi."""
        pair = self.numbers(key, default, length=2, lo=lo, hi=hi, unit=unit)
        if not self.has(key):
            return pair
        if not pair[0] < pair[1]:
            raise self.error(key, f"expected [min, max] with min < max ({unit}), got {list(pair)!r}")
        return pair

    # ------------------------------------------------------------------ nesting
    def table(self, key: str, required: bool = False, form: str = "a table") -> "Section":
        """Sub-table (an empty one when absent and not required)."""
        _, value = self._take(key, _MISSING if required else {}, form)
        if not isinstance(value, dict):
            raise self._wrong(key, form, value)
        return Section(value, self.key_path(key), self.source, form)

    def tables(self, key: str, required: bool = False, form: str | None = None) -> list["Section"]:
        """An array of tables ([[key]] blocks)."""
        form = form or f"an array of tables ([[{key}]] blocks)"
        _, value = self._take(key, _MISSING if required else [], form)
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self._wrong(key, form, value)
        if required and not value:
            raise self.error(key, f"expected {form}, got none")
        return [Section(v, f"{self.key_path(key)}[{i}]", self.source) for i, v in enumerate(value)]

    def finish(self) -> None:
        """Reject keys that no getter asked for, suggesting the closest known key."""
        for key in self._data:
            if key in self._known:
                continue
            close = difflib.get_close_matches(key, self._known, n=1, cutoff=0.6)
            hint = f"did you mean {close[0]!r}? " if close else ""
            known = ", ".join(self._known) if self._known else "none"
            raise self.error(key, f"unknown key; {hint}known keys here: {known}")


# ---------------------------------------------------------------------- vocabulary
ROLES = ("overview", "tracking")
STATION_ID_PATTERN = r"[A-Za-z0-9_-]+"
STATION_ID_FORM = "a non-empty id of letters, digits, '_' or '-'"

# A station's ZeroMQ endpoint.
ADDRESS_PATTERN = r"tcp://(\*|[A-Za-z0-9_.-]+|\[[0-9A-Fa-f:.]+\]):([0-9]{1,5})|ipc://.+|inproc://.+"
ADDRESS_FORM = "an endpoint such as 'tcp://127.0.0.1:5601' (or ipc://path, inproc://name)"

# Device kinds, their default URI (None: the device is absent unless given) and the
# URI schemes that make sense for each.
DEVICES: dict[str, tuple[str | None, tuple[str, ...]]] = {
    "ptu": ("sim://", ("serial", "socket", "rfc2217", "sim")),
    "camera": ("sim://", ("gige", "cv", "file", "sim")),
    "gps": ("sim://", ("serial", "socket", "rfc2217", "gpsd", "file", "sim")),
    "inclinometer": ("sim://", ("serial", "socket", "rfc2217", "sim")),
    "zoom": (None, ("serial", "socket", "rfc2217", "sim")),  # only stations with a zoom lens
}

LINKS = ("ground_azi_m", "azi_ele_m", "ele_cam_m", "cam_focus_m")
LINK_LIMIT_M = 5.0  # a link of a camera unit is centimetres; metres means a typo

# name: (default, lo, hi, lo_open, unit)
OPTIONS: dict[str, tuple[float, float, float, bool, str]] = {
    "pixel_sigma_px": (0.5, 0.0, 100.0, True, "pixels, > 0"),
    "ptu_resolution_deg": (0.0129, 0.0, 1.0, True, "degrees per step, > 0"),
    "heading_sigma_mrad": (0.3, 0.0, 1000.0, False, "mrad"),
    "level_sigma_mrad": (0.2, 0.0, 1000.0, False, "mrad"),
    "frame_rate_hz": (33.3, 0.0, 1000.0, True, "Hz, > 0"),
}

CAMERA_DEFAULTS = {"width": 1280, "height": 960, "pixel_size_um": 3.75, "focal_length_mm": 7.0}

# Optional 1-sigmas of what the deployment wizards measured, file key -> field of
# ``StationSigmas``, by the table they sit in (a [[stations]] block, its level, its
# rectification, its camera). Angles are mrad whatever the value's own unit, like the
# [options] sigmas; the camera's are pixels of its own width x height.
SIGMAS_STATION = {"heading_sigma_mrad": "heading"}
SIGMAS_LEVEL = {"pitch_sigma_mrad": "level_pitch", "roll_sigma_mrad": "level_roll"}
SIGMAS_RECTIFICATION = {"azimuth_offset_sigma_mrad": "azimuth_offset", "roll_offset_sigma_mrad": "roll_offset",
                        "elevation_offset_sigma_mrad": "elevation_offset"}
SIGMAS_CAMERA = {"reprojection_rms_px": "reprojection_rms", "fx_sigma_px": "fx", "fy_sigma_px": "fy",
                 "cx_sigma_px": "cx", "cy_sigma_px": "cy"}
SIGMA_MAX_MRAD = 1000.0
SIGMA_MAX_PX = 10000.0
DIST_LENGTHS = (4, 5, 8, 12, 14)  # what OpenCV accepts

# PTU-D46 factory ranges (pan +-3090, tilt -907..+604 steps at 185.1428"/step);
# a real unit reports its own and the deployment file may narrow them.
PAN_LIMITS_DEG = (-159.0, 159.0)
TILT_LIMITS_DEG = (-47.0, 31.0)

HEIGHT_RANGE_M = (-1000.0, 10000.0)  # ellipsoidal heights a ground station can have
LEVEL_LIMIT_DEG = 45.0


def read_toml(path: str | os.PathLike, what: str) -> dict:
    """Parse a TOML file; a missing, unreadable, non-UTF-8 or malformed file is a ConfigError
    naming the file (and the line, where TOML or UTF-8 says which). `what` names the kind of file."""
    source = str(path)
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{source}: no such {what} file") from None
    except OSError as exc:
        raise ConfigError(f"{source}: cannot read the {what} file: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise ConfigError(f"{source}: line {line}: not UTF-8 text (byte {raw[exc.start]:#04x})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        # the message ends in "(at line N, column M)"
        raise ConfigError(f"{source}: not valid TOML: {exc}") from None
