"""The deployment file: stations, their devices and geometry, landmarks and options.

One TOML file describes a deployment. Angles are degrees (``_deg``) or milliradians
(``_mrad``) and lengths of the camera in mm/µm in the file; the objects built here hold
SI units (rad, m). Validation errors are ConfigError naming the file, the key path
(``stations[2].camera.focal_length_mm``, indices from 0) and what was expected.

    [deployment]  name = "...", origin = {lat=, lon=, alt=}     (origin: default = overview)
    [options]     pixel_sigma_px, ptu_resolution_deg, heading_sigma_mrad, level_sigma_mrad,
                  frame_rate_hz
    [[stations]]  id, role = "overview"|"tracking", address, position = {lat, lon, alt},
                  heading_deg, heading_sigma_mrad,
                  level = {pitch_deg, roll_deg, pitch_sigma_mrad, roll_sigma_mrad}
      [stations.devices]        ptu, camera, gps, inclinometer, zoom   (device URIs)
      [stations.links]          ground_azi_m, azi_ele_m, ele_cam_m, cam_focus_m  ([x, y, z])
      [stations.camera]         width, height, pixel_size_um, focal_length_mm, cx, cy, fx, fy, dist,
                                reprojection_rms_px, fx_sigma_px, fy_sigma_px, cx_sigma_px, cy_sigma_px
      [stations.rectification]  azimuth_offset_mrad, roll_offset_deg, elevation_offset_deg,
                                azimuth_offset_sigma_mrad, roll_offset_sigma_mrad, elevation_offset_sigma_mrad
      [stations.limits]         pan_deg = [min, max], tilt_deg = [min, max]
    [[landmarks]] name, lat, lon, alt

The ``*_sigma_*`` keys (and ``reprojection_rms_px``) are optional: the 1-sigmas of what the
deployment wizards measured, written with the values. Angle sigmas are mrad whatever the
value's own unit (as in [options]); the camera's are pixels at its width x height. A
station without them falls back to [options] (:meth:`Deployment.pointing_sigma`).

Heights are ellipsoidal (WGS84, HAE) in metres, not above sea level. A station's
``lat``/``lon``/``alt`` are the truth for its position; ``geometry.position`` is derived
from them in the deployment's world frame.
"""
from __future__ import annotations

import dataclasses
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import tomli_w

from ols_app.config import schema
from ols_app.config.schema import Section, read_toml
from ols_app.devices.uri import DeviceURI, parse_device_uri
from ols_app.engine.camera_model import CameraModel
from ols_app.engine.errors import GeometryError
from ols_app.engine.geodesy import LocalFrame
from ols_app.engine.kinematics import UnitGeometry
from ols_app.errors import ConfigError

__all__ = [
    "Options",
    "StationSigmas",
    "Station",
    "Landmark",
    "Deployment",
    "load_deployment",
    "deployment_from_dict",
    "deployment_to_dict",
    "save_deployment",
]


@dataclass(frozen=True)
class Options:
    """Deployment-wide settings, SI units."""

    pixel_sigma_px: float = 0.5  # detection noise, pixels (1 sigma)
    ptu_resolution: float = math.radians(0.0129)  # rad per PTU step (nominal; a unit reports its own)
    heading_sigma: float = 0.3e-3  # rad, 1 sigma of a stationing heading
    level_sigma: float = 0.2e-3  # rad, 1 sigma of an inclinometer axis
    frame_rate: float = 33.3  # Hz

    # The file's units, for display and for code written against the file's key names.
    @property
    def ptu_resolution_deg(self) -> float:
        return math.degrees(self.ptu_resolution)

    @property
    def heading_sigma_mrad(self) -> float:
        return self.heading_sigma * 1e3

    @property
    def level_sigma_mrad(self) -> float:
        return self.level_sigma * 1e3

    @property
    def frame_rate_hz(self) -> float:
        return self.frame_rate


@dataclass(frozen=True)
class StationSigmas:
    """1-sigmas of a station's measured values, SI: rad for the geometry's angles (fields
    named as in :class:`~ols_app.engine.kinematics.UnitGeometry`), px (at the camera's
    width x height) for the camera's ``fx``, ``fy``, ``cx``, ``cy`` and the calibration's
    ``reprojection_rms``. None: not measured (not in the file)."""

    heading: float | None = None
    level_pitch: float | None = None
    level_roll: float | None = None
    azimuth_offset: float | None = None
    roll_offset: float | None = None
    elevation_offset: float | None = None
    reprojection_rms: float | None = None
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None

    #: The fields that are 1-sigmas of a UnitGeometry field of the same name, and the camera's.
    GEOMETRY: ClassVar[tuple[str, ...]] = ("heading", "level_pitch", "level_roll", "azimuth_offset",
                                           "roll_offset", "elevation_offset")
    CAMERA: ClassVar[tuple[str, ...]] = ("reprojection_rms", "fx", "fy", "cx", "cy")

    def __post_init__(self) -> None:
        # A NaN or negative sigma would be written into a file that then does not load.
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) \
                    or not math.isfinite(float(value)) or float(value) < 0:
                raise ConfigError(f"the 1-sigma {f.name} must be a finite number >= 0 or None, got {value!r}")
            object.__setattr__(self, f.name, float(value))

    def replace(self, **changes: Any) -> "StationSigmas":
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True, eq=False)
class Station:
    """One camera station. lat/lon in degrees and alt in HAE metres (the file's values);
    geometry and camera in SI units; ``sigmas`` the 1-sigmas the wizards saved."""

    id: str
    role: str
    address: str | None
    devices: dict[str, DeviceURI]
    lat: float
    lon: float
    alt: float
    geometry: UnitGeometry
    camera: CameraModel
    sigmas: StationSigmas = field(default_factory=StationSigmas)

    @property
    def is_overview(self) -> bool:
        return self.role == "overview"

    def replace(self, **changes: Any) -> "Station":
        return dataclasses.replace(self, **changes)

    def pointing_sigma(self, defaults: "Options") -> float:
        """1-sigma (rad) of where the station's stationing makes it point: the hypotenuse of
        its heading's 1-sigma and one level axis's: the rms of pitch's and roll's (a sight
        near the horizon at azimuth a moves by pitch cos a + roll sin a, whose variance
        averaged over a is that mean square). Each is the saved one, else
        ``defaults.heading_sigma`` / ``defaults.level_sigma``."""
        s = self.sigmas
        heading = s.heading if s.heading is not None else defaults.heading_sigma
        pitch = s.level_pitch if s.level_pitch is not None else defaults.level_sigma
        roll = s.level_roll if s.level_roll is not None else defaults.level_sigma
        return math.hypot(heading, math.sqrt(0.5 * (pitch * pitch + roll * roll)))


@dataclass(frozen=True, eq=False)
class Landmark:
    """A surveyed point for stationing: lat/lon degrees, alt HAE metres, enu in world m."""

    name: str
    lat: float
    lon: float
    alt: float
    enu: np.ndarray = field(repr=False)


@dataclass(eq=False)
class Deployment:
    path: Path | None
    name: str
    frame: LocalFrame
    options: Options
    stations: list[Station]
    landmarks: list[Landmark]
    origin_explicit: bool = True  # False: the origin is the overview station's position

    def station(self, station_id: str) -> Station:
        for st in self.stations:
            if st.id == station_id:
                return st
        known = ", ".join(st.id for st in self.stations)
        raise ConfigError(f"{self._where()}: no station with id {station_id!r}; stations are: {known}")

    def landmark(self, name: str) -> Landmark:
        for lm in self.landmarks:
            if lm.name == name:
                return lm
        known = ", ".join(lm.name for lm in self.landmarks) or "none"
        raise ConfigError(f"{self._where()}: no landmark named {name!r}; landmarks are: {known}")

    @property
    def overview(self) -> Station:
        return next(st for st in self.stations if st.is_overview)

    @property
    def tracking(self) -> list[Station]:
        return [st for st in self.stations if not st.is_overview]

    def pointing_sigma(self, station_id: str) -> float:
        """1-sigma (rad) of a station's pointing from its stationing (heading and level):
        its saved sigmas where the file has them, else the [options] ones
        (:meth:`Station.pointing_sigma`). Without saved sigmas this is
        ``hypot(options.heading_sigma, options.level_sigma)``."""
        return self.station(station_id).pointing_sigma(self.options)

    def with_station(self, station: Station) -> "Deployment":
        """Copy with the station of the same id replaced (e.g. after a stationing wizard)."""
        self.station(station.id)  # raises for an unknown id
        stations = [station if st.id == station.id else st for st in self.stations]
        return dataclasses.replace(self, stations=stations)

    def _where(self) -> str:
        return str(self.path) if self.path is not None else f"deployment {self.name!r}"


# ---------------------------------------------------------------------- loading
# The file's decimal units convert by dividing by powers of ten (exact doubles), so
# 3.75 um becomes the double nearest 3.75e-6, as the literal would.

def load_deployment(path: str | os.PathLike) -> Deployment:
    """Read and validate a deployment file. Raises ConfigError naming file, key and form."""
    path = Path(path)
    return deployment_from_dict(read_toml(path, "deployment"), source=str(path), path=path)


def deployment_from_dict(data: dict, source: str = "<deployment>", path: Path | None = None) -> Deployment:
    """Validate parsed TOML (nested dicts) and build the Deployment; `source` names it in errors."""
    top = Section(data, "", source, "a table of [deployment], [options], [[stations]], [[landmarks]]")
    head = top.table("deployment", required=True, form="a [deployment] table with name = \"...\"")
    name = head.string("name", form="a non-empty string naming the deployment")
    if not name.strip():
        raise head.error("name", "expected a non-empty string naming the deployment, got ''")
    origin = _read_position(head.table("origin", form="a table {lat = , lon = , alt = }")) \
        if head.has("origin") else None
    head.finish()

    options = _read_options(top.table("options"))
    raw_stations = [_read_station(s) for s in top.tables("stations", required=True)]
    _check_stations(top, raw_stations)
    landmark_sections = top.tables("landmarks")
    raw_landmarks = [_read_landmark(s) for s in landmark_sections]
    _check_unique(top, "landmarks", [lm["name"] for lm in raw_landmarks], "name")
    top.finish()

    overview = next(st for st in raw_stations if st["role"] == "overview")
    origin_explicit = origin is not None
    lat0, lon0, h0 = origin if origin is not None else overview["position"]
    frame = LocalFrame(lat0, lon0, h0)

    stations = [_build_station(raw, frame) for raw in raw_stations]
    landmarks = [
        Landmark(lm["name"], lm["lat"], lm["lon"], lm["alt"], _frozen(frame.to_enu(lm["lat"], lm["lon"], lm["alt"])))
        for lm in raw_landmarks
    ]
    return Deployment(path, name, frame, options, stations, landmarks, origin_explicit)


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float)
    arr.setflags(write=False)
    return arr


def _read_position(s: Section) -> tuple[float, float, float]:
    lat = s.number("lat", lo=-90.0, hi=90.0, unit="degrees")
    lon = s.number("lon", lo=-180.0, hi=180.0, unit="degrees")
    alt = s.number("alt", lo=schema.HEIGHT_RANGE_M[0], hi=schema.HEIGHT_RANGE_M[1],
                   unit="m, ellipsoidal height (HAE)")
    s.finish()
    return lat, lon, alt


def _read_options(s: Section) -> Options:
    values = {}
    for key, (default, lo, hi, lo_open, unit) in schema.OPTIONS.items():
        values[key] = s.number(key, default, lo=lo, hi=hi, lo_open=lo_open, unit=unit)
    s.finish()
    return Options(
        pixel_sigma_px=values["pixel_sigma_px"],
        ptu_resolution=math.radians(values["ptu_resolution_deg"]),
        heading_sigma=values["heading_sigma_mrad"] / 1e3,
        level_sigma=values["level_sigma_mrad"] / 1e3,
        frame_rate=values["frame_rate_hz"],
    )


def _read_station(s: Section) -> dict[str, Any]:
    """Validate one [[stations]] block into plain SI values (geometry is built later)."""
    out: dict[str, Any] = {"section": s}
    out["id"] = s.string("id", pattern=schema.STATION_ID_PATTERN, form=schema.STATION_ID_FORM)
    out["role"] = s.string("role", choices=schema.ROLES)
    address = s.string("address", None, pattern=schema.ADDRESS_PATTERN, form=schema.ADDRESS_FORM)
    if address is not None and address.startswith("tcp://"):
        port = int(address.rsplit(":", 1)[1])
        if not 1 <= port <= 65535:
            raise s.error("address", f"port {port} is out of range: expected 1..65535")
    out["address"] = address
    out["position"] = _read_position(s.table("position", required=True,
                                             form="a table {lat = , lon = , alt = } (degrees, HAE m)"))
    out["heading"] = math.radians(s.number("heading_deg", 0.0, lo=-360.0, hi=360.0,
                                           unit="degrees clockwise from true north"))
    sigmas: dict[str, float] = {}
    out["sigmas"] = sigmas
    _read_sigmas(s, schema.SIGMAS_STATION, sigmas)
    level = s.table("level", form="a table {pitch_deg = , roll_deg = }")
    lim = schema.LEVEL_LIMIT_DEG
    out["level_pitch"] = math.radians(level.number("pitch_deg", 0.0, lo=-lim, hi=lim, unit="degrees"))
    out["level_roll"] = math.radians(level.number("roll_deg", 0.0, lo=-lim, hi=lim, unit="degrees"))
    _read_sigmas(level, schema.SIGMAS_LEVEL, sigmas)
    level.finish()

    devices_section = s.table("devices")
    devices: dict[str, DeviceURI] = {}
    for kind, (default, allowed) in schema.DEVICES.items():
        text = devices_section.string(kind, default, form=f"a {kind} device URI such as "
                                      f"{'sim://' if kind != 'camera' else 'gige://<id>'!r}")
        if text is None:
            continue
        try:
            uri = parse_device_uri(text, kind=kind)
        except ConfigError as exc:
            raise devices_section.error(kind, str(exc)) from None
        if uri.scheme not in allowed:
            raise devices_section.error(kind, f"a {kind} is not reached by {uri.scheme}:// ({text!r}); "
                                        "expected one of " + ", ".join(f"{x}://" for x in allowed))
        devices[kind] = uri
    devices_section.finish()
    out["devices"] = devices

    links = s.table("links")
    limit = schema.LINK_LIMIT_M
    out["links"] = {key: links.numbers(key, (0.0, 0.0, 0.0), length=3, lo=-limit, hi=limit,
                                       unit="metres, [x, y, z] in the parent joint's frame")
                    for key in schema.LINKS}
    links.finish()

    out["camera"] = _read_camera(s.table("camera"), sigmas)

    rect = s.table("rectification")
    out["azimuth_offset"] = rect.number("azimuth_offset_mrad", 0.0, lo=-1000.0, hi=1000.0, unit="mrad") / 1e3
    out["roll_offset"] = math.radians(rect.number("roll_offset_deg", 0.0, lo=-180.0, hi=180.0, unit="degrees"))
    out["elevation_offset"] = math.radians(rect.number("elevation_offset_deg", 0.0, lo=-90.0, hi=90.0,
                                                       unit="degrees"))
    _read_sigmas(rect, schema.SIGMAS_RECTIFICATION, sigmas)
    rect.finish()

    limits = s.table("limits")
    pan = limits.interval("pan_deg", schema.PAN_LIMITS_DEG, lo=-360.0, hi=360.0, unit="degrees")
    tilt = limits.interval("tilt_deg", schema.TILT_LIMITS_DEG, lo=-90.0, hi=90.0, unit="degrees")
    limits.finish()
    out["pan_limits"] = (math.radians(pan[0]), math.radians(pan[1]))
    out["tilt_limits"] = (math.radians(tilt[0]), math.radians(tilt[1]))
    s.finish()
    return out


def _read_sigmas(s: Section, keys: dict[str, str], into: dict[str, float]) -> None:
    """The optional 1-sigma keys of one table, into ``into`` by StationSigmas field (SI)."""
    for key, name in keys.items():
        if key.endswith("_mrad"):
            value = s.number(key, None, lo=0.0, hi=schema.SIGMA_MAX_MRAD, unit="mrad, a 1-sigma >= 0")
            if value is not None:
                into[name] = value / 1e3
        else:
            value = s.number(key, None, lo=0.0, hi=schema.SIGMA_MAX_PX, unit="pixels, >= 0")
            if value is not None:
                into[name] = value


def _read_camera(s: Section, sigmas: dict[str, float]) -> CameraModel:
    """The camera model of a [stations.camera] table; its calibration's sigmas go into ``sigmas``."""
    d = schema.CAMERA_DEFAULTS
    width = s.integer("width", d["width"], lo=1, hi=100000, unit="pixels")
    height = s.integer("height", d["height"], lo=1, hi=100000, unit="pixels")
    pixel_size = s.number("pixel_size_um", d["pixel_size_um"], lo=0.0, hi=1000.0, lo_open=True, unit="µm") / 1e6
    focal_length = s.number("focal_length_mm", d["focal_length_mm"], lo=0.0, hi=10000.0, lo_open=True,
                            unit="mm") / 1e3
    cx = s.number("cx", None, lo=0.0, hi=width - 1.0, unit="pixels, principal point")
    cy = s.number("cy", None, lo=0.0, hi=height - 1.0, unit="pixels, principal point")
    fx = s.number("fx", None, lo=0.0, hi=1e6, lo_open=True, unit="pixels, overrides focal_length_mm")
    fy = s.number("fy", None, lo=0.0, hi=1e6, lo_open=True, unit="pixels, overrides focal_length_mm")
    dist = s.numbers("dist", None, length=schema.DIST_LENGTHS, lo=-1e3, hi=1e3,
                     unit="OpenCV k1, k2, p1, p2[, k3, ...]")
    _read_sigmas(s, schema.SIGMAS_CAMERA, sigmas)
    s.finish()
    try:
        if fx is None and fy is None:
            return CameraModel.from_datasheet(width, height, pixel_size, focal_length, cx, cy, dist)
        fx = fx if fx is not None else fy  # one calibrated focal length: square pixels
        fy = fy if fy is not None else fx
        return CameraModel(
            width=width, height=height, fx=fx, fy=fy,
            cx=(width - 1) / 2.0 if cx is None else cx,
            cy=(height - 1) / 2.0 if cy is None else cy,
            dist=(0.0,) * 5 if dist is None else dist,
            pixel_size=pixel_size,
        )
    except GeometryError as exc:
        raise s.error(None, f"invalid camera model: {exc}") from None


def _read_landmark(s: Section) -> dict[str, Any]:
    name = s.string("name", form="a non-empty string naming the landmark")
    if not name.strip():
        raise s.error("name", "expected a non-empty string naming the landmark, got ''")
    lat = s.number("lat", lo=-90.0, hi=90.0, unit="degrees")
    lon = s.number("lon", lo=-180.0, hi=180.0, unit="degrees")
    alt = s.number("alt", lo=schema.HEIGHT_RANGE_M[0], hi=schema.HEIGHT_RANGE_M[1],
                   unit="m, ellipsoidal height (HAE)")
    s.finish()
    return {"name": name, "lat": lat, "lon": lon, "alt": alt}


def _check_unique(top: Section, key: str, values: list[str | None], what: str) -> None:
    """Each non-None value at most once; the error names the second occurrence."""
    first: dict[str, int] = {}
    for i, value in enumerate(values):
        if value is None:
            continue
        if value in first:
            raise top.error(f"{key}[{i}].{what}", f"duplicate {what} {value!r} (already used by "
                            f"{key}[{first[value]}]); expected each {what} once")
        first[value] = i


def _check_stations(top: Section, stations: list[dict[str, Any]]) -> None:
    _check_unique(top, "stations", [st["id"] for st in stations], "id")
    _check_unique(top, "stations", [st["address"] for st in stations], "address")
    overviews = [i for i, st in enumerate(stations) if st["role"] == "overview"]
    if not overviews:
        raise top.error("stations", 'no station has role = "overview"; expected exactly one overview '
                        "station (the others are tracking stations)")
    if len(overviews) > 1:
        first, second = overviews[:2]
        raise top.error(f"stations[{second}].role", f'a second "overview" station (stations[{first}], '
                        f"id {stations[first]['id']!r}, is one already); expected exactly one")


def _build_station(raw: dict[str, Any], frame: LocalFrame) -> Station:
    lat, lon, alt = raw["position"]
    links = raw["links"]
    try:
        geometry = UnitGeometry(
            position=frame.to_enu(lat, lon, alt),
            heading=raw["heading"],
            level_pitch=raw["level_pitch"],
            level_roll=raw["level_roll"],
            link_ground_azi=np.array(links["ground_azi_m"]),
            link_azi_ele=np.array(links["azi_ele_m"]),
            link_ele_cam=np.array(links["ele_cam_m"]),
            link_cam_focus=np.array(links["cam_focus_m"]),
            azimuth_offset=raw["azimuth_offset"],
            roll_offset=raw["roll_offset"],
            elevation_offset=raw["elevation_offset"],
            pan_limits=raw["pan_limits"],
            tilt_limits=raw["tilt_limits"],
            local_to_world=frame.rotation_to_world(lat, lon),
        )
    except GeometryError as exc:
        raise raw["section"].error(None, f"invalid station geometry: {exc}") from None
    return Station(raw["id"], raw["role"], raw["address"], raw["devices"], lat, lon, alt,
                   geometry, raw["camera"], StationSigmas(**raw["sigmas"]))


# ---------------------------------------------------------------------- saving

def _rounded(x: float) -> float:
    # degrees(radians(x)) may come back as 2.9999999999999996; 12 significant digits are
    # far below any angle we measure (1e-12 rad) and keep the file readable.
    return float(f"{x:.12g}")


def _sigmas_to_dict(sigmas: StationSigmas, keys: dict[str, str]) -> dict[str, float]:
    """The 1-sigmas of ``keys`` (file key -> field) that are known, in the file's units."""
    out = {}
    for key, name in keys.items():
        value = getattr(sigmas, name)
        if value is not None:
            out[key] = _rounded(value * 1e3) if key.endswith("_mrad") else _rounded(value)
    return out


def _camera_to_dict(cam: CameraModel) -> dict[str, Any]:
    out: dict[str, Any] = {"width": cam.width, "height": cam.height}
    ps = cam.pixel_size
    datasheet_f = None
    if ps is not None:
        out["pixel_size_um"] = _rounded(ps * 1e6)
        out["focal_length_mm"] = _rounded(cam.fx * ps * 1e3)
        datasheet_f = (out["focal_length_mm"] / 1e3) / (out["pixel_size_um"] / 1e6)
    if not (math.isclose(cam.cx, (cam.width - 1) / 2.0, abs_tol=1e-9)
            and math.isclose(cam.cy, (cam.height - 1) / 2.0, abs_tol=1e-9)):
        out["cx"], out["cy"] = cam.cx, cam.cy
    if datasheet_f is None or not (math.isclose(cam.fx, datasheet_f, rel_tol=1e-9)
                                   and math.isclose(cam.fy, datasheet_f, rel_tol=1e-9)):
        out["fx"], out["fy"] = cam.fx, cam.fy
    if any(cam.dist):
        out["dist"] = list(cam.dist)
    return out


def deployment_to_dict(dep: Deployment) -> dict[str, Any]:
    """The deployment in the file's vocabulary and units (degrees, mrad, mm, µm)."""
    head: dict[str, Any] = {"name": dep.name}
    if dep.origin_explicit:
        lat0, lon0, h0 = dep.frame.origin
        head["origin"] = {"lat": lat0, "lon": lon0, "alt": h0}
    o = dep.options
    options = {
        "pixel_sigma_px": o.pixel_sigma_px,
        "ptu_resolution_deg": _rounded(math.degrees(o.ptu_resolution)),
        "heading_sigma_mrad": _rounded(o.heading_sigma * 1e3),
        "level_sigma_mrad": _rounded(o.level_sigma * 1e3),
        "frame_rate_hz": o.frame_rate,
    }
    stations = []
    for st in dep.stations:
        g = st.geometry
        entry: dict[str, Any] = {"id": st.id, "role": st.role}
        if st.address is not None:
            entry["address"] = st.address
        entry["position"] = {"lat": st.lat, "lon": st.lon, "alt": st.alt}
        entry["heading_deg"] = _rounded(math.degrees(g.heading))
        entry.update(_sigmas_to_dict(st.sigmas, schema.SIGMAS_STATION))
        entry["level"] = {"pitch_deg": _rounded(math.degrees(g.level_pitch)),
                          "roll_deg": _rounded(math.degrees(g.level_roll)),
                          **_sigmas_to_dict(st.sigmas, schema.SIGMAS_LEVEL)}
        entry["devices"] = {kind: uri.text for kind, uri in st.devices.items()}
        entry["links"] = {
            "ground_azi_m": [float(v) for v in g.link_ground_azi],
            "azi_ele_m": [float(v) for v in g.link_azi_ele],
            "ele_cam_m": [float(v) for v in g.link_ele_cam],
            "cam_focus_m": [float(v) for v in g.link_cam_focus],
        }
        entry["camera"] = {**_camera_to_dict(st.camera), **_sigmas_to_dict(st.sigmas, schema.SIGMAS_CAMERA)}
        entry["rectification"] = {
            "azimuth_offset_mrad": _rounded(g.azimuth_offset * 1e3),
            "roll_offset_deg": _rounded(math.degrees(g.roll_offset)),
            "elevation_offset_deg": _rounded(math.degrees(g.elevation_offset)),
            **_sigmas_to_dict(st.sigmas, schema.SIGMAS_RECTIFICATION),
        }
        entry["limits"] = {
            "pan_deg": [_rounded(math.degrees(a)) for a in g.pan_limits],
            "tilt_deg": [_rounded(math.degrees(a)) for a in g.tilt_limits],
        }
        stations.append(entry)
    out: dict[str, Any] = {"deployment": head, "options": options, "stations": stations}
    if dep.landmarks:
        out["landmarks"] = [{"name": lm.name, "lat": lm.lat, "lon": lm.lon, "alt": lm.alt}
                            for lm in dep.landmarks]
    return out


_HEADER = (
    "# OLS deployment file (written by ols; comments of an edited file are not kept).\n"
    "# Angles in degrees (_deg) or milliradians (_mrad); heights are WGS84 ellipsoidal (HAE) m.\n\n"
)


def save_deployment(dep: Deployment, path: str | os.PathLike) -> Path:
    """Write the deployment as TOML (atomically: a crash leaves the old file intact)."""
    path = Path(path)
    text = _HEADER + tomli_w.dumps(deployment_to_dict(dep))
    directory = path.parent if str(path.parent) else Path(".")
    try:
        mode = path.stat().st_mode & 0o777 if path.exists() else 0o644
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(text)
            os.chmod(tmp, mode)  # mkstemp makes 0600 files
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError as exc:
        raise ConfigError(f"{path}: cannot write the deployment file: {exc.strerror or exc}") from None
    return path
