"""Display conversions for the console: the edge where SI values become operator text.

Angles are stored in radians and shown in degrees; times are UTC seconds shown as
``HH:MM:SS UTC``; positions are shown in WGS84 degrees, UTM and MGRS through
:mod:`ols_app.engine.geodesy` (pyproj and mgrs underneath, nothing hand-rolled).
"""
from __future__ import annotations

import math
import re
from datetime import datetime, timezone

from ols_app.engine import geodesy
from ols_app.errors import OlsError

_BAND = re.compile(r"^(\d{1,2})([C-X])")


def deg(angle_rad: float | None, decimals: int = 1) -> str:
    """Radians -> '123.4°' ('–' for a missing value)."""
    if angle_rad is None or not math.isfinite(angle_rad):
        return "–"
    return f"{math.degrees(angle_rad):.{decimals}f}°"


def azimuth_deg(angle_rad: float | None, decimals: int = 1) -> str:
    """An azimuth in radians -> degrees in [0, 360)."""
    if angle_rad is None or not math.isfinite(angle_rad):
        return "–"
    value = round(math.degrees(angle_rad) % 360.0, decimals) % 360.0  # 359.96 -> 0.0, not 360.0
    return f"{value:.{decimals}f}°"


def utc_time(t: float | None, seconds_decimals: int = 0) -> str:
    """UTC seconds -> 'HH:MM:SS UTC' ('–' when unknown)."""
    if t is None or not math.isfinite(t) or t <= 0:
        return "–"
    stamp = datetime.fromtimestamp(t, tz=timezone.utc)
    text = stamp.strftime("%H:%M:%S")
    if seconds_decimals:
        text += f"{stamp.microsecond / 1e6:.{seconds_decimals}f}"[1:]
    return text + " UTC"


def utc_datetime(t: float | None) -> str:
    """UTC seconds -> 'YYYY-MM-DD HH:MM:SS UTC'."""
    if t is None or not math.isfinite(t) or t <= 0:
        return "–"
    return datetime.fromtimestamp(t, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")


def duration(seconds: float | None) -> str:
    """Seconds -> '4.2 s', '3 min 12 s', '2 h 05 min'."""
    if seconds is None or not math.isfinite(seconds):
        return "–"
    s = max(0.0, float(seconds))
    if s < 60.0:
        return f"{s:.1f} s"
    if s < 3600.0:
        return f"{int(s // 60)} min {int(s % 60):02d} s"
    return f"{int(s // 3600)} h {int(s % 3600 // 60):02d} min"


def latlon(lat_deg: float, lon_deg: float, decimals: int = 6) -> str:
    """'49.150000 N, 16.650000 E'."""
    ns = "N" if lat_deg >= 0 else "S"
    ew = "E" if lon_deg >= 0 else "W"
    return f"{abs(lat_deg):.{decimals}f} {ns}, {abs(lon_deg):.{decimals}f} {ew}"


def utm(lat_deg: float, lon_deg: float) -> str:
    """UTM with the MGRS latitude band, e.g. '33U 620416 E 5445385 N' (1 m)."""
    try:
        easting, northing, zone, _north = geodesy.to_utm(lat_deg, lon_deg)
        band = _BAND.match(geodesy.to_mgrs(lat_deg, lon_deg, precision=0))
    except OlsError:
        return "outside UTM"
    letter = band.group(2) if band else ""
    return f"{zone}{letter} {float(easting):.0f} E {float(northing):.0f} N"


def mgrs(lat_deg: float, lon_deg: float, precision: int = 5) -> str:
    """MGRS reference with spaces: '33U XQ 20319 45441'."""
    try:
        text = geodesy.to_mgrs(lat_deg, lon_deg, precision=precision)
    except OlsError:
        return "–"
    m = _BAND.match(text)
    if not m or precision == 0:
        return text
    rest = text[m.end():]
    square, digits = rest[:2], rest[2:]
    half = len(digits) // 2
    return f"{m.group(0)} {square} {digits[:half]} {digits[half:]}"
