"""Plain snapshot records the console (and reports) read from the back end; no Qt."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class LogEntry:
    t: float
    level: str  # 'info', 'warning', 'error'
    source: str
    text: str


@dataclass
class StationView:
    id: str
    role: str
    link: str  # 'up', 'lost', 'never'
    last_heard: float | None
    latency_s: float | None  # exposure -> arrival of the newest observation/preview
    status: object | None  # link.messages.Status
    hello: object | None
    image: np.ndarray | None  # decoded preview (grey or BGR)
    preview: object | None  # link.messages.Preview (overlay, scale, frame id)
    fps: float
    position_enu: np.ndarray
    geometry: object  # UnitGeometry
    camera: object  # CameraModel
    observations: int = 0
    missing: list = field(default_factory=list)  # sequence ranges the link could not refill
    down_since: float | None = None


@dataclass
class TrackView:
    id: str
    t: float
    position_enu: np.ndarray
    velocity_enu: np.ndarray
    covariance: np.ndarray  # 3x3 position, m^2
    lat: float
    lon: float
    alt: float
    utm: str
    mgrs: str
    speed: float
    heading: float  # rad clockwise from north
    sigma_m: float  # 1-sigma radial (sqrt of the covariance trace)
    stations: tuple[str, ...]
    age_s: float
    status: str
    history: np.ndarray  # (n, 5) [t, e, n, u, sigma_m]
    label: str | None = None  # the global target id the stations' observations carry


@dataclass
class RayView:
    station: str
    t: float
    origin: np.ndarray
    direction: np.ndarray
    target: str | None


@dataclass
class OverviewSnapshot:
    t: float
    stations: dict[str, StationView]
    tracks: list[TrackView]
    rays: list[RayView]
    log: list[LogEntry]
    recording: dict | None
    events: list[dict] = field(default_factory=list)  # handoff/cue events, newest last
