"""Geodetic conversions: WGS84 geodetic, ECEF, local ENU, UTM, MGRS and geodesics.

Every datum conversion goes through pyproj (PROJ); nothing here re-derives ellipsoid
formulas. Latitude and longitude are in DEGREES at this API (it is the conversion edge);
heights are ellipsoidal (HAE) in metres; azimuth and elevation are in radians.
Array arguments broadcast; scalar arguments give scalar (0-d) results.

Frames (see docs/conventions.md): geodetic = EPSG:4979, ECEF = EPSG:4978, world = the
local East-North-Up tangent plane at a deployment origin (PROJ `topocentric`).
"""
from __future__ import annotations

import math
from functools import lru_cache

import mgrs as _mgrs
import numpy as np
from pyproj import Geod, Transformer
from pyproj.enums import TransformDirection

from ols_app.engine.errors import GeometryError

__all__ = [
    "geodetic_to_ecef",
    "ecef_to_geodetic",
    "LocalFrame",
    "aer_to_enu",
    "enu_to_aer",
    "utm_zone",
    "to_utm",
    "from_utm",
    "to_mgrs",
    "from_mgrs",
    "geodesic_inverse",
    "geodesic_direct",
    "format_dms",
]

TWO_PI = 2.0 * math.pi
_GEOD = Geod(ellps="WGS84")
_INVERSE = TransformDirection.INVERSE


# ---------------------------------------------------------------- cached transformers
# Building a Transformer costs milliseconds (database look-ups); using one costs
# microseconds, so each is built once. pyproj >= 3.1 Transformers are thread-safe.

@lru_cache(maxsize=None)
def _geodetic_ecef() -> Transformer:
    return Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)


@lru_cache(maxsize=256)
def _geodetic_enu(lat0: float, lon0: float, h0: float) -> Transformer:
    # (lon deg, lat deg, h) -> geocentric -> topocentric ENU at the origin.
    return Transformer.from_pipeline(
        "+proj=pipeline +step +proj=cart +ellps=WGS84 "
        f"+step +proj=topocentric +ellps=WGS84 +lat_0={lat0!r} +lon_0={lon0!r} +h_0={h0!r}"
    )


@lru_cache(maxsize=256)
def _ecef_enu(lat0: float, lon0: float, h0: float) -> Transformer:
    return Transformer.from_pipeline(
        f"+proj=topocentric +ellps=WGS84 +lat_0={lat0!r} +lon_0={lon0!r} +h_0={h0!r}"
    )


@lru_cache(maxsize=128)
def _utm(epsg: int) -> Transformer:
    return Transformer.from_crs("EPSG:4326", f"EPSG:{epsg}", always_xy=True)


# ---------------------------------------------------------------- argument helpers

def _as_float_arrays(*values, names: tuple[str, ...]) -> list[np.ndarray]:
    arrays = []
    for value, name in zip(values, names):
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise GeometryError(f"{name}: expected a number or an array of numbers, got {value!r}") from None
        if not np.all(np.isfinite(arr)):
            raise GeometryError(f"{name}: expected finite numbers, got {value!r}")
        arrays.append(arr)
    return list(np.broadcast_arrays(*arrays))


def _check_latlon(lat: np.ndarray, lon: np.ndarray) -> None:
    if np.any(np.abs(lat) > 90.0):
        raise GeometryError(f"lat_deg: expected latitudes in [-90, 90] degrees, got {lat[np.abs(lat) > 90.0].ravel()[0]!r}")
    if np.any(np.abs(lon) > 360.0):
        raise GeometryError(f"lon_deg: expected longitudes in [-360, 360] degrees, got {lon[np.abs(lon) > 360.0].ravel()[0]!r}")


def _vectors(xyz, name: str) -> np.ndarray:
    try:
        arr = np.asarray(xyz, dtype=float)
    except (TypeError, ValueError):
        raise GeometryError(f"{name}: expected an array of shape (..., 3), got {xyz!r}") from None
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise GeometryError(f"{name}: expected an array of shape (..., 3), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"{name}: expected finite coordinates")
    return arr


def _scalar_or_array(arr: np.ndarray):
    """0-d results come back as numpy scalars so `float(x)` and formatting just work."""
    return arr[()] if arr.ndim == 0 else arr


def _run(transformer: Transformer, a: np.ndarray, b: np.ndarray, c: np.ndarray,
         inverse: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    shape = a.shape
    kwargs = {"direction": _INVERSE} if inverse else {}
    x, y, z = transformer.transform(a.ravel(), b.ravel(), c.ravel(), **kwargs)
    out = tuple(np.asarray(v, dtype=float).reshape(shape) for v in (x, y, z))
    if not all(np.all(np.isfinite(v)) for v in out):
        raise GeometryError("coordinate conversion failed (PROJ returned non-finite values)")
    return out  # type: ignore[return-value]


def _wrap_2pi(angle) -> np.ndarray:
    wrapped = np.mod(angle, TWO_PI)
    # np.mod of a tiny negative number rounds to exactly 2*pi; keep [0, 2*pi).
    return np.where(wrapped >= TWO_PI, 0.0, wrapped)


# ---------------------------------------------------------------- geodetic <-> ECEF

def geodetic_to_ecef(lat_deg, lon_deg, h=0.0) -> np.ndarray:
    """WGS84 geodetic (degrees, HAE metres) -> ECEF (EPSG:4978) metres, shape (..., 3)."""
    lat, lon, hh = _as_float_arrays(lat_deg, lon_deg, h, names=("lat_deg", "lon_deg", "h"))
    _check_latlon(lat, lon)
    x, y, z = _run(_geodetic_ecef(), lon, lat, hh)
    return np.stack([x, y, z], axis=-1)


def ecef_to_geodetic(xyz):
    """ECEF metres (..., 3) -> (lat_deg, lon_deg, h) with h the ellipsoidal height in metres."""
    arr = _vectors(xyz, "xyz")
    lon, lat, h = _run(_geodetic_ecef(), arr[..., 0], arr[..., 1], arr[..., 2], inverse=True)
    return _scalar_or_array(lat), _scalar_or_array(lon), _scalar_or_array(h)


# ---------------------------------------------------------------- local ENU frame

def _enu_basis(lat_deg, lon_deg) -> np.ndarray:
    """(..., 3, 3) whose columns are the east, north, up unit vectors in ECEF."""
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    lon = np.radians(np.asarray(lon_deg, dtype=float))
    lat, lon = np.broadcast_arrays(lat, lon)
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    zero = np.zeros_like(lat)
    east = np.stack([-so, co, zero], axis=-1)
    north = np.stack([-sl * co, -sl * so, cl], axis=-1)
    up = np.stack([cl * co, cl * so, sl], axis=-1)
    return np.stack([east, north, up], axis=-1)


class LocalFrame:
    """World frame: the East-North-Up tangent plane at a deployment origin.

    `lat0_deg`, `lon0_deg` in degrees, `h0` ellipsoidal height in metres. ENU
    coordinates are metres: x east, y north, z up along the origin's ellipsoid normal.
    """

    def __init__(self, lat0_deg: float, lon0_deg: float, h0: float = 0.0):
        lat, lon, h = (float(v) for v in _as_float_arrays(lat0_deg, lon0_deg, h0,
                                                          names=("lat0_deg", "lon0_deg", "h0")))
        if abs(lat) > 90.0:
            raise GeometryError(f"lat0_deg: expected a latitude in [-90, 90] degrees, got {lat!r}")
        if abs(lon) > 360.0:
            raise GeometryError(f"lon0_deg: expected a longitude in [-360, 360] degrees, got {lon!r}")
        self._origin = (lat, lon, h)
        self._to_enu = _geodetic_enu(lat, lon, h)
        self._ecef = _ecef_enu(lat, lon, h)
        self._basis = _enu_basis(lat, lon)  # columns: e, n, u of the origin in ECEF

    @property
    def origin(self) -> tuple[float, float, float]:
        """(lat0_deg, lon0_deg, h0)."""
        return self._origin

    def __repr__(self) -> str:
        lat, lon, h = self._origin
        return f"LocalFrame({lat!r}, {lon!r}, {h!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, LocalFrame) and self._origin == other._origin

    def __hash__(self) -> int:
        return hash(self._origin)

    def to_enu(self, lat_deg, lon_deg, h=0.0) -> np.ndarray:
        """Geodetic (degrees, HAE m) -> world ENU metres, shape (..., 3)."""
        lat, lon, hh = _as_float_arrays(lat_deg, lon_deg, h, names=("lat_deg", "lon_deg", "h"))
        _check_latlon(lat, lon)
        e, n, u = _run(self._to_enu, lon, lat, hh)
        return np.stack([e, n, u], axis=-1)

    def to_geodetic(self, enu):
        """World ENU metres (..., 3) -> (lat_deg, lon_deg, h)."""
        arr = _vectors(enu, "enu")
        lon, lat, h = _run(self._to_enu, arr[..., 0], arr[..., 1], arr[..., 2], inverse=True)
        return _scalar_or_array(lat), _scalar_or_array(lon), _scalar_or_array(h)

    def ecef_to_enu(self, xyz) -> np.ndarray:
        """ECEF metres (..., 3) -> world ENU metres (..., 3)."""
        arr = _vectors(xyz, "xyz")
        e, n, u = _run(self._ecef, arr[..., 0], arr[..., 1], arr[..., 2])
        return np.stack([e, n, u], axis=-1)

    def enu_to_ecef(self, enu) -> np.ndarray:
        """World ENU metres (..., 3) -> ECEF metres (..., 3)."""
        arr = _vectors(enu, "enu")
        x, y, z = _run(self._ecef, arr[..., 0], arr[..., 1], arr[..., 2], inverse=True)
        return np.stack([x, y, z], axis=-1)

    def rotation_to_world(self, lat_deg, lon_deg) -> np.ndarray:
        """Rotation R (..., 3, 3) with v_world = R @ v_local for an ENU vector at (lat, lon).

        A station's own north and up differ from the origin's by about 0.16 mrad per km
        of separation. Both ENU frames are rigid images of ECEF, so R is exact: the
        product of the two ENU bases (linear algebra, not a datum conversion).
        """
        lat, lon = _as_float_arrays(lat_deg, lon_deg, names=("lat_deg", "lon_deg"))
        _check_latlon(lat, lon)
        station = _enu_basis(lat, lon)
        return np.swapaxes(self._basis, -1, -2) @ station


# ---------------------------------------------------------------- azimuth / elevation

def aer_to_enu(az, el, r=1.0) -> np.ndarray:
    """Azimuth (rad, clockwise from north), elevation (rad) and range (m) -> ENU (..., 3)."""
    az, el, r = np.broadcast_arrays(np.asarray(az, float), np.asarray(el, float), np.asarray(r, float))
    ce = np.cos(el)
    return np.stack([r * ce * np.sin(az), r * ce * np.cos(az), r * np.sin(el)], axis=-1)


def enu_to_aer(enu):
    """ENU (..., 3) -> (az in [0, 2pi), el in [-pi/2, pi/2], r) in rad, rad, m.

    A zero vector gives az = el = 0, r = 0.
    """
    arr = np.asarray(enu, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise GeometryError(f"enu: expected an array of shape (..., 3), got shape {arr.shape}")
    e, n, u = arr[..., 0], arr[..., 1], arr[..., 2]
    horizontal = np.hypot(e, n)
    az = _wrap_2pi(np.arctan2(e, n))
    el = np.arctan2(u, horizontal)
    r = np.sqrt(horizontal * horizontal + u * u)
    return _scalar_or_array(az), _scalar_or_array(el), _scalar_or_array(r)


# ---------------------------------------------------------------- UTM and MGRS

def utm_zone(lat_deg: float, lon_deg: float) -> tuple[int, bool, int]:
    """UTM zone of a point: (zone 1..60, north hemisphere?, EPSG code 326zz / 327zz).

    Applies the grid's exceptions: zone 32V is widened over south-west Norway
    (56-64 N, 3-12 E) and Svalbard (72-84 N) uses zones 31X, 33X, 35X, 37X only.
    UTM covers 80 S to 84 N; beyond that (UPS) is a GeometryError.
    """
    lat, lon = float(lat_deg), float(lon_deg)
    if not (math.isfinite(lat) and math.isfinite(lon)):
        raise GeometryError(f"utm_zone: expected finite coordinates, got ({lat_deg!r}, {lon_deg!r})")
    if not -80.0 <= lat <= 84.0:
        raise GeometryError(f"lat_deg: UTM covers latitudes 80 S to 84 N, got {lat!r} (polar areas use UPS)")
    lon = (lon + 180.0) % 360.0 - 180.0
    zone = int((lon + 180.0) // 6.0) + 1
    zone = min(zone, 60)
    if 56.0 <= lat < 64.0 and 3.0 <= lon < 12.0:
        zone = 32
    elif lat >= 72.0 and 0.0 <= lon < 42.0:
        zone = 31 if lon < 9.0 else 33 if lon < 21.0 else 35 if lon < 33.0 else 37
    north = lat >= 0.0
    return zone, north, (32600 if north else 32700) + zone


def to_utm(lat_deg, lon_deg, zone: int | None = None):
    """Geodetic (degrees) -> (easting m, northing m, zone, north).

    Without `zone` the point's own zone is used (all points of an array must share it);
    with `zone` every point is projected into that zone (allowed a few degrees outside).
    The hemisphere follows the latitudes (all points must share it).
    """
    lat, lon = _as_float_arrays(lat_deg, lon_deg, names=("lat_deg", "lon_deg"))
    _check_latlon(lat, lon)
    north_flags = np.unique(lat.ravel() >= 0.0)
    if north_flags.size != 1:
        raise GeometryError("to_utm: the points lie in both hemispheres; convert them separately")
    north = bool(north_flags[0])
    if zone is None:
        zones = {utm_zone(a, b)[0] for a, b in zip(lat.ravel(), lon.ravel())}
        if len(zones) != 1:
            raise GeometryError(f"to_utm: the points span UTM zones {sorted(zones)}; pass zone=")
        zone = zones.pop()
    zone = _check_zone(zone)
    easting, northing = _utm((32600 if north else 32700) + zone).transform(lon.ravel(), lat.ravel())
    easting = np.asarray(easting, float).reshape(lat.shape)
    northing = np.asarray(northing, float).reshape(lat.shape)
    if not (np.all(np.isfinite(easting)) and np.all(np.isfinite(northing))):
        raise GeometryError(f"to_utm: the points cannot be projected into zone {zone}")
    return _scalar_or_array(easting), _scalar_or_array(northing), zone, north


def from_utm(easting, northing, zone: int, north: bool):
    """UTM (metres, zone 1..60, hemisphere) -> (lat_deg, lon_deg)."""
    e, n = _as_float_arrays(easting, northing, names=("easting", "northing"))
    zone = _check_zone(zone)
    lon, lat = _utm((32600 if north else 32700) + zone).transform(e.ravel(), n.ravel(), direction=_INVERSE)
    lat = np.asarray(lat, float).reshape(e.shape)
    lon = np.asarray(lon, float).reshape(e.shape)
    if not (np.all(np.isfinite(lat)) and np.all(np.isfinite(lon))):
        raise GeometryError(f"from_utm: ({easting!r}, {northing!r}) is not a valid position in zone {zone}")
    return _scalar_or_array(lat), _scalar_or_array(lon)


def _check_zone(zone) -> int:
    if isinstance(zone, bool) or not isinstance(zone, (int, np.integer)) or not 1 <= int(zone) <= 60:
        raise GeometryError(f"zone: expected an integer UTM zone 1..60, got {zone!r}")
    return int(zone)


_MGRS = _mgrs.MGRS()


def to_mgrs(lat_deg: float, lon_deg: float, precision: int = 5) -> str:
    """MGRS grid reference, e.g. '33UXQ2031945441'; `precision` 0..5 digits per axis
    (5 = 1 m, 4 = 10 m, ...)."""
    if isinstance(precision, bool) or not isinstance(precision, int) or not 0 <= precision <= 5:
        raise GeometryError(f"precision: expected an integer 0..5, got {precision!r}")
    lat, lon = float(lat_deg), float(lon_deg)
    if not (math.isfinite(lat) and math.isfinite(lon)) or abs(lat) > 90.0:
        raise GeometryError(f"to_mgrs: expected a latitude in [-90, 90] and a finite longitude, got ({lat_deg!r}, {lon_deg!r})")
    lon = (lon + 180.0) % 360.0 - 180.0
    if -1e-7 < lat < 0.0:
        # a hair south of the equator the mgrs library writes band M with northing 0, which
        # its own reader rejects; 1e-7 deg is 1 cm, far below the finest (1 m) reference
        lat = 0.0
    try:
        text = _MGRS.toMGRS(lat, lon, MGRSPrecision=precision)
    except Exception as exc:  # the mgrs package raises its own MGRSError
        raise GeometryError(f"to_mgrs: cannot convert ({lat_deg!r}, {lon_deg!r}): {exc}") from None
    return text.decode() if isinstance(text, bytes) else str(text)


def from_mgrs(text: str) -> tuple[float, float]:
    """MGRS reference (spaces allowed) -> (lat_deg, lon_deg) of the grid square's
    south-west corner (the MGRS convention: a reference names the square it truncates to)."""
    if not isinstance(text, str) or not text.strip():
        raise GeometryError(f"from_mgrs: expected an MGRS reference such as '33UXQ2031945441', got {text!r}")
    compact = "".join(text.split()).upper()
    try:
        lat, lon = _MGRS.toLatLon(compact)
    except Exception as exc:
        raise GeometryError(f"from_mgrs: {text!r} is not a valid MGRS reference ({exc})") from None
    return float(lat), float(lon)


# ---------------------------------------------------------------- geodesics

def geodesic_inverse(lat1, lon1, lat2, lon2):
    """Geodesic on the WGS84 ellipsoid between two points (degrees).

    Returns (distance m, azimuth at point 1 toward point 2, azimuth at point 2 toward
    point 1), azimuths in radians in [0, 2pi) clockwise from north.
    """
    a1, o1, a2, o2 = _as_float_arrays(lat1, lon1, lat2, lon2, names=("lat1", "lon1", "lat2", "lon2"))
    _check_latlon(a1, o1)
    _check_latlon(a2, o2)
    az12, az21, dist = _GEOD.inv(o1.ravel(), a1.ravel(), o2.ravel(), a2.ravel())
    shape = a1.shape
    dist = np.asarray(dist, float).reshape(shape)
    az12 = _wrap_2pi(np.radians(np.asarray(az12, float).reshape(shape)))
    az21 = _wrap_2pi(np.radians(np.asarray(az21, float).reshape(shape)))
    return _scalar_or_array(dist), _scalar_or_array(az12), _scalar_or_array(az21)


def geodesic_direct(lat, lon, azimuth_rad, distance_m):
    """Point reached from (lat, lon) (degrees) along a geodesic with initial azimuth
    (rad) over distance (m). Returns (lat2_deg, lon2_deg, back azimuth at point 2 toward
    the start, rad in [0, 2pi))."""
    a, o, az, d = _as_float_arrays(lat, lon, azimuth_rad, distance_m,
                                   names=("lat", "lon", "azimuth_rad", "distance_m"))
    _check_latlon(a, o)
    lon2, lat2, back = _GEOD.fwd(o.ravel(), a.ravel(), np.degrees(az.ravel()), d.ravel())
    shape = a.shape
    lat2 = np.asarray(lat2, float).reshape(shape)
    lon2 = np.asarray(lon2, float).reshape(shape)
    back = _wrap_2pi(np.radians(np.asarray(back, float).reshape(shape)))
    return _scalar_or_array(lat2), _scalar_or_array(lon2), _scalar_or_array(back)


# ---------------------------------------------------------------- display

def _dms(value: float, positive: str, negative: str, decimals: int) -> str:
    # Round once on the total so 59.96" carries into the minutes instead of printing 60.0".
    scale = 10 ** decimals
    total = round(abs(value) * 3600.0 * scale)
    degrees, rest = divmod(total, 3600 * scale)
    minutes, seconds = divmod(rest, 60 * scale)
    width = 3 + decimals if decimals else 2
    sec = f"{seconds / scale:0{width}.{decimals}f}"
    hemisphere = positive if value >= 0 or total == 0 else negative
    return f"{degrees}°{minutes:02d}'{sec}\"{hemisphere}"


def format_dms(lat_deg: float, lon_deg: float, decimals: int = 1) -> str:
    """Degrees, minutes, seconds, e.g. 49°11'40.6"N 16°35'58.6"E."""
    lat, lon = float(lat_deg), float(lon_deg)
    if not (math.isfinite(lat) and math.isfinite(lon)):
        raise GeometryError(f"format_dms: expected finite coordinates, got ({lat_deg!r}, {lon_deg!r})")
    lon = (lon + 180.0) % 360.0 - 180.0 if abs(lon) > 180.0 else lon
    return f"{_dms(lat, 'N', 'S', decimals)} {_dms(lon, 'E', 'W', decimals)}"
