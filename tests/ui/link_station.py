"""A station's end of the real link, run in-process for the console's live tests.

Each LinkStation binds a real StationServer (ZeroMQ on 127.0.0.1) and, on its own thread,
publishes Hello, Status, JPEG Preview frames and (when it sees a target) Observations,
the way a worker does. Its pan-tilt unit integrates the commanded rates, so what the
console's keys do comes back through the link as the unit's angles. Commands are
recorded and answered.
"""
from __future__ import annotations

import dataclasses
import math
import threading
import time

import cv2
import numpy as np

from ols_app.config.deployment import Deployment
from ols_app.engine import geodesy
from ols_app.engine import kinematics as kin
from ols_app.link.messages import PROTOCOL_VERSION, Hello, Observation, Preview, Reply, Status
from ols_app.link.transport import StationServer, free_port_block

SELECT_TRACK_ID = 5


def with_free_addresses(deployment: Deployment) -> Deployment:
    """The deployment with every station on a free block of local ports."""
    stations = [dataclasses.replace(st, address=f"tcp://127.0.0.1:{free_port_block(3)}")
                for st in deployment.stations]
    return dataclasses.replace(deployment, stations=stations)


def optical_axis_azel(geom, pan: float, tilt: float) -> tuple[float, float]:
    d = kin.camera_pose(geom, pan, tilt)[:3, 0]
    az, el, _ = geodesy.enu_to_aer(d)
    return float(az), float(el)


class LinkStation:
    """`image`: the sensor frame (grey uint8) whose preview is sent at `preview_scale`.
    `target`: an ENU point (m), or a function of UTC time giving one, that this station
    observes with `sigma_rad` noise, or None; `pan`, `tilt` where its unit starts (rad);
    `box`: the tracked box (sensor px) its overlay shows, or None;
    `label`: the global target id its observations carry (as after a cue)."""

    def __init__(self, deployment: Deployment, station_id: str, image: np.ndarray, preview_scale: float = 0.25,
                 rate_hz: float = 20.0, target=None, sigma_rad: float = 3e-4, mode: str = "scan", seed: int = 0,
                 label: str | None = None, pan: float = 0.0, tilt: float = 0.0, box=None):
        self.cfg = deployment.station(station_id)
        self.id = station_id
        self.geom = self.cfg.geometry
        self.image = image
        self.scale = preview_scale
        self.period = 1.0 / rate_hz
        self.target = target if callable(target) or target is None else np.asarray(target, float)
        self.sigma = sigma_rad
        self.label = label
        self.mode = mode
        self.rng = np.random.default_rng(seed)
        self.lock = threading.Lock()
        self.pan, self.tilt = float(pan), float(tilt)
        self.box = None if box is None else [float(v) for v in box]
        self.rates = (0.0, 0.0)
        self.zoom = 0.3 if self.cfg.is_overview else None
        self.commands: list[tuple[str, dict]] = []
        self.selected: dict | None = None
        self.frame_id = 0
        self.server = StationServer(station_id, self.cfg.address, heartbeat_s=0.2)
        small = cv2.resize(image, None, fx=preview_scale, fy=preview_scale, interpolation=cv2.INTER_AREA)
        ok, jpeg = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 95])
        assert ok
        self.preview_image = cv2.imdecode(jpeg, cv2.IMREAD_UNCHANGED)  # what the console should show
        self.jpeg = jpeg.tobytes()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"link-station-{station_id}", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ queries for tests
    def commands_of(self, action: str) -> list[dict]:
        with self.lock:
            return [args for a, args in self.commands if a == action]

    def angles(self) -> tuple[float, float]:
        with self.lock:
            return self.pan, self.tilt

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=3.0)
        self.server.close()

    # ------------------------------------------------------------------ the station loop
    def _run(self) -> None:
        cam = self.cfg.camera
        self.server.publish(Hello(self.id, time.time(), "station", "link-station test", PROTOCOL_VERSION,
                                  ("track", "cue", "zoom") if self.zoom is not None else ("track", "cue"),
                                  cam.to_dict(), cam.width, cam.height, 0))
        last = time.monotonic()
        next_frame = last
        while not self._stop.is_set():
            got = self.server.poll_command(max(0.0, min(0.01, next_frame - time.monotonic())))
            if got is not None:
                self._on_command(*got)
            now = time.monotonic()
            if now < next_frame:
                continue
            next_frame = now + self.period
            with self.lock:
                dt, last = now - last, now
                self.pan += self.rates[0] * dt
                self.tilt += self.rates[1] * dt
                self.frame_id += 1
            self._publish(time.time())

    def _publish(self, t: float) -> None:
        with self.lock:
            pan, tilt, rates, mode, zoom, fid = self.pan, self.tilt, self.rates, self.mode, self.zoom, self.frame_id
            selected = self.selected
        az, el = optical_axis_azel(self.geom, pan, tilt)
        tracking = selected or self.box is not None
        track = {"id": SELECT_TRACK_ID, "state": "tracking", "confidence": 0.9,
                 "target": selected["target"] if selected else self.label} if tracking else None
        self.server.publish(Status(
            self.id, t, mode, {"ptu": {"state": "ok", "detail": ""}, "camera": {"state": "ok", "detail": ""}},
            {"fix": True, "lat": self.cfg.lat, "lon": self.cfg.lon, "alt": self.cfg.alt, "sigma_h": 0.8},
            {"source": "host", "offset_s": 0.0, "quality": "ok"}, pan, tilt, rates[0], rates[1], az, el,
            1.0 / self.period, track, 0, zoom=zoom))
        box = selected["box"] if selected else self.box
        detections = [[box[0] + box[2] / 2 - 0.5, box[1] + box[3] / 2 - 0.5, max(box[2], box[3]) / 2]] if box else []
        overlay = {"detections": detections, "box": box, "track_id": SELECT_TRACK_ID if box else None,
                   "state": "tracking" if box else None}
        h, w = self.preview_image.shape[:2]
        self.server.publish_preview(Preview(self.id, t, fid, self.jpeg, w, h, self.scale, overlay, az, el, pan, tilt))
        if self.target is not None or selected:
            if callable(self.target):
                point = self.target(t)
            elif self.target is not None:
                point = self.target
            else:
                point = self.geom.position + geodesy.aer_to_enu(az, el, 1000.0)
            eye = kin.camera_pose(self.geom, 0.0, 0.0)[:3, 3]
            d = np.asarray(point) - eye
            obs_az, obs_el, _ = geodesy.enu_to_aer(d)
            obs_az = float(obs_az) + self.rng.normal(0.0, self.sigma) / max(math.cos(float(obs_el)), 1e-3)
            obs_el = float(obs_el) + self.rng.normal(0.0, self.sigma)
            self.server.publish(Observation(
                self.id, t, 0, fid, 0.005, obs_az % (2 * math.pi), obs_el, self.sigma, 640.0, 480.0,
                (630.0, 470.0, 20.0, 20.0), pan, tilt, SELECT_TRACK_ID if tracking else 1, 0.9, "tracking",
                selected["target"] if selected else self.label, 8.0))

    def _on_command(self, ident: bytes, cmd) -> None:
        args = dict(cmd.args)
        result: dict = {}
        with self.lock:
            self.commands.append((cmd.action, args))
            if cmd.action == "rates":
                self.rates = (float(args["pan_rate"]), float(args["tilt_rate"]))
                self.mode = "manual"
            elif cmd.action == "halt":
                self.rates = (0.0, 0.0)
                self.mode = "halted"
            elif cmd.action == "mode":
                self.mode = args["mode"]
            elif cmd.action == "zoom":
                self.zoom = float(args["position"])
            elif cmd.action == "select":
                self.selected = {"box": list(args["box"]), "target": args.get("target")}
                self.mode = "track"
                result = {"track_id": SELECT_TRACK_ID}
            elif cmd.action == "cue":
                self.mode = "cue"
                self.label = args.get("target") or self.label
        self.server.reply(ident, Reply(self.id, time.time(), cmd.id, True, None, result))
