"""Snapshots of the back end's own types (overview.views, link.messages), built from real
numbers: a real deployment, real images, tracks with known covariances.

`SnapshotOverview` serves one such snapshot and records the commands the console sends,
with the back end's signatures: the panels can be checked against exactly known state,
while test_console_live.py runs the console on the real back end and link.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ols_app.config.deployment import Deployment
from ols_app.engine import geodesy
from ols_app.link.messages import Preview, Status
from ols_app.overview.views import LogEntry, OverviewSnapshot, RayView, StationView, TrackView  # noqa: F401

T0 = 1781517600.0  # 2026-06-15T10:00:00Z, the default scenario's start


def block_image(width: int, height: int, blocks: int = 4, seed: int = 0) -> np.ndarray:
    """A grey image of blocks x blocks tiles of distinct levels (robust to display scaling)."""
    rng = np.random.default_rng(seed)
    levels = rng.permutation(np.linspace(30, 230, blocks * blocks).astype(np.uint8)).reshape(blocks, blocks)
    rows = np.arange(height) * blocks // height
    cols = np.arange(width) * blocks // width
    return levels[rows[:, None], cols[None, :]].copy()


def station_view(deployment: Deployment, sid: str, image: np.ndarray | None, t: float = T0, link: str = "up",
                 az: float | None = None, el: float = 0.3, overlay: dict | None = None, frame_id: int = 1,
                 mode: str = "scan", zoom: float | None = None, track: dict | None = None) -> StationView:
    st = deployment.station(sid)
    geom = st.geometry
    az = geom.heading if az is None else az
    status = Status(station=sid, t=t, mode=mode,
                    devices={"ptu": {"state": "ok", "detail": ""}, "camera": {"state": "ok", "detail": ""},
                             "gps": {"state": "ok", "detail": ""}},
                    gps={"fix": True, "lat": st.lat, "lon": st.lon, "alt": st.alt, "sigma_h": 0.8},
                    clock={"source": "ntp", "offset_s": 0.0004, "quality": "good"},
                    pan=0.1, tilt=0.2, pan_rate=0.0, tilt_rate=0.0, az=az % (2 * math.pi), el=el, fps=25.0,
                    track=track, seq_last=0, zoom=zoom)
    preview = None
    if image is not None:
        scale = image.shape[1] / st.camera.width
        preview = Preview(station=sid, t=t, frame_id=frame_id, jpeg=b"\xff\xd8\xff\xd9", width=image.shape[1],
                          height=image.shape[0], scale=scale, overlay=dict(overlay or {}), az=az % (2 * math.pi),
                          el=el, pan=0.1, tilt=0.2)
    down = link != "up"
    last_heard = None if link == "never" else t - (125.0 if down else 0.05)
    return StationView(id=sid, role=st.role, link=link, last_heard=last_heard,
                       latency_s=None if down else 0.012, status=None if link == "never" else status,
                       hello=None, image=image, preview=preview, fps=25.0, position_enu=np.asarray(geom.position),
                       geometry=geom, camera=st.camera, down_since=t - 124.0 if link == "lost" else None)


def track_view(deployment: Deployment, tid: str, position_enu, covariance, t: float = T0,
               velocity=(10.0, 5.0, 0.0), stations=("O", "T1"), n_history: int = 30) -> TrackView:
    p = np.asarray(position_enu, float)
    v = np.asarray(velocity, float)
    lat, lon, alt = deployment.frame.to_geodetic(p)
    times = t - np.arange(n_history)[::-1] * 1.0
    hist = np.column_stack([times, p[None, :] + (times - t)[:, None] * v[None, :]])
    cov = np.asarray(covariance, float)
    return TrackView(id=tid, t=t, position_enu=p, velocity_enu=v, covariance=cov, lat=float(lat), lon=float(lon),
                     alt=float(alt), utm="", mgrs=geodesy.to_mgrs(float(lat), float(lon)),
                     speed=float(np.hypot(v[0], v[1])), heading=float(math.atan2(v[0], v[1]) % (2 * math.pi)),
                     sigma_m=float(math.sqrt(np.trace(cov))), stations=tuple(stations), age_s=12.0,
                     status="confirmed", history=hist)


class SnapshotOverview:
    """Serves `snapshot` and records commands with the back end's signatures."""

    def __init__(self, deployment: Deployment, snapshot: OverviewSnapshot):
        self.deployment = deployment
        self.frame = deployment.frame
        self._snapshot = snapshot
        self.calls: list[tuple] = []
        self.recording_dir: Path | None = None

    def snapshot(self) -> OverviewSnapshot:
        return self._snapshot

    def set_snapshot(self, snapshot: OverviewSnapshot) -> None:
        self._snapshot = snapshot

    def calls_of(self, name: str) -> list[tuple]:
        return [c[1:] for c in self.calls if c[0] == name]

    def set_rates(self, station, pan_rate, tilt_rate):
        self.calls.append(("set_rates", station, pan_rate, tilt_rate))

    def halt(self, station):
        self.calls.append(("halt", station))

    def set_mode(self, station, mode):
        self.calls.append(("set_mode", station, mode))

    def goto(self, station, az, el):
        self.calls.append(("goto", station, az, el))

    def zoom(self, station, position):
        self.calls.append(("zoom", station, position))

    def select(self, station, box, frame_id):
        self.calls.append(("select", station, tuple(box), frame_id))
        return f"tgt-{len(self.calls_of('select'))}"

    def start_recording(self, directory):
        self.calls.append(("start_recording", Path(directory)))
        self.recording_dir = Path(directory)

    def stop_recording(self):
        self.calls.append(("stop_recording",))

    def export(self, path, fmt):
        self.calls.append(("export", Path(path), fmt))
