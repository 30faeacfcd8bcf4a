"""The overview back end: links to every station, fusion into 3-D tracks, tasking and
handoff, recording and outputs. No Qt: the console reads :meth:`Overview.snapshot` on a
timer and sends commands through it; `ols sim run` uses it headless.

One background thread owns every station link (ZeroMQ sockets are single-threaded);
commands from other threads are queued to it. Previews are decoded here, off the GUI
thread; the newest decoded image per station is kept (latest frame wins).
"""
from __future__ import annotations

import collections
import dataclasses
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from ols_app.config.deployment import Deployment
from ols_app.engine import geodesy
from ols_app.engine import kinematics as kin
from ols_app.engine.fusion import Bearing, Fuser, FusionConfig
from ols_app.engine.precision import point_covariance
from ols_app.engine.triangulation import outvoted, triangulate
from ols_app.errors import OlsError
from ols_app.link.errors import LinkError
from ols_app.link.messages import Heartbeat, Hello, Observation, Reply, Status
from ols_app.link.transport import StationClient
from ols_app.overview.tasking import Tasker
from ols_app.overview.views import LogEntry, OverviewSnapshot, RayView, StationView, TrackView

_log = logging.getLogger(__name__)

HISTORY_POINTS = 2000
#: White-acceleration spectral density (m²/s³) of the back end's track filter (see Overview).
BACKEND_Q = 8.0


class _Pending:
    """A command queued for the link thread, with a slot for its reply."""

    def __init__(self, station: str, action: str, args: dict):
        self.station, self.action, self.args = station, action, args
        self.done = threading.Event()
        self.reply: Reply | None = None
        self.error: str | None = None


class Overview:
    def __init__(self, deployment: Deployment, security=None, record_dir: Path | None = None,
                 cot_address: str | None = None, clock: Callable[[], float] = time.time,
                 lost_after_s: float = 1.5, fuse_delay_s: float = 0.25, auto_cue: bool = True,
                 preview_record_s: float = 1.0, fuse_on_arrival: bool = True):
        self.deployment = deployment
        self.frame = deployment.frame
        self.clock = clock
        self.security = security
        self.lost_after_s = lost_after_s
        self.fuse_delay_s = fuse_delay_s
        self.fuse_on_arrival = fuse_on_arrival  # False: step every 0.2 s, fuse_delay_s behind (the old way)
        self.preview_record_s = preview_record_s
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._queue: "queue.Queue[_Pending]" = queue.Queue()
        self._pending: dict[tuple[str, int], _Pending] = {}
        self._last_sys = np.zeros((3, 3))
        self._inconsistent: dict[str, int] = {}  # station -> consecutive bearings off its target's track
        self._pings: set[tuple[str, int]] = set()  # our own link-watch pings: their replies are not news
        self._log: collections.deque[LogEntry] = collections.deque(maxlen=500)
        self._events: collections.deque[dict] = collections.deque(maxlen=200)
        self.stations_cfg = {st.id: st for st in deployment.stations if st.address}
        if not self.stations_cfg:
            raise OlsError(f"overview: deployment {deployment.name!r} lists no station with an address")
        eyes = {sid: kin.camera_pose(st.geometry, 0.0, 0.0)[:3, 3] for sid, st in self.stations_cfg.items()}
        # fusing on arrival, the other stations' newest bearings are up to a frame old: at
        # the field's 5-10 frames/s that is more than the default 0.1 s of extrapolation,
        # and an epoch short of a station cannot vote a drifting third ray out
        # The track filter's white acceleration: a multirotor turns at 3-5 m/s² for a
        # few seconds (q ~ a² T); the engine's default of 1 m²/s³ made coasting on one
        # station's bearings overconfident in turns (7 m off at a reported 1.7 m)
        self.fuser = Fuser(eyes, FusionConfig(max_extrapolation=0.2, q=BACKEND_Q))
        self.tasker = Tasker(self, auto_cue=auto_cue)
        self._clients: dict[str, StationClient] = {}
        self._views: dict[str, StationView] = {
            sid: StationView(id=sid, role=st.role, link="never", last_heard=None, latency_s=None, status=None,
                             hello=None, image=None, preview=None, fps=0.0, position_enu=eyes[sid],
                             geometry=st.geometry, camera=st.camera)
            for sid, st in self.stations_cfg.items()}
        self._rays: dict[str, RayView] = {}
        self._tracks: list[TrackView] = []
        self._history: dict[str, collections.deque] = {}
        self._first_seen: dict[str, float] = {}
        self._next_fuse = 0.0
        self._next_task = 0.0
        self._fused_t = -math.inf
        self._newest_obs_t: float | None = None
        self._next_ping = 0.0
        self._last_preview_rec: dict[str, float] = {}
        self.recorder = None
        self.record_dir = record_dir
        self.cot = None
        self.cot_address = cot_address
        self.observations: list[Observation] = []  # every observation received (for reports)
        self.keep_observations = True
        self.arrivals: list[tuple[str, float, float]] = []  # (station, exposure t, arrival t)
        # (t, id, pos, cov 3x3, the stations whose rays updated it: one = a bearing-only update)
        self.track_log: list[tuple[float, str, np.ndarray, np.ndarray, tuple[str, ...]]] = []
        self.fuse_latency: collections.deque[float] = collections.deque(maxlen=10000)  # exposure -> track, s
        self.on_tracks: list[Callable[[list[TrackView]], None]] = []

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> "Overview":
        for sid, st in self.stations_cfg.items():
            self._clients[sid] = StationClient(sid, st.address, security=self.security, lost_after_s=self.lost_after_s)
        if self.record_dir is not None:
            self.start_recording(self.record_dir)
        if self.cot_address:
            from ols_app.overview.cot import CotSender
            self.cot = CotSender(self.cot_address)
        self._thread = threading.Thread(target=self._run, name="overview-link", daemon=True)
        self._thread.start()
        self.log("info", "overview", f"watching {len(self._clients)} stations: {', '.join(self._clients)}")
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for c in self._clients.values():
            c.close()
        self.stop_recording()
        if self.cot is not None:
            self.cot.close()

    def __enter__(self) -> "Overview":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ public state
    def log(self, level: str, source: str, text: str) -> None:
        with self._lock:
            self._log.append(LogEntry(self.clock(), level, source, text))
        getattr(_log, "warning" if level == "warning" else "error" if level == "error" else "info")("%s: %s",
                                                                                                    source, text)

    def event(self, kind: str, **fields) -> None:
        e = {"t": self.clock(), "kind": kind, **fields}
        with self._lock:
            self._events.append(e)
        self._record("/events", e["t"], e)

    def snapshot(self) -> OverviewSnapshot:
        with self._lock:
            stations = {sid: dataclasses.replace(v) for sid, v in self._views.items()}
            return OverviewSnapshot(t=self.clock(), stations=stations, tracks=list(self._tracks),
                                    rays=list(self._rays.values()), log=list(self._log),
                                    recording=self._recording_stats(), events=list(self._events))

    # ------------------------------------------------------------------ commands
    def command(self, station: str, action: str, timeout: float = 1.0, **args) -> Reply:
        """Send a command and wait for its reply (LinkError on timeout or an unknown station)."""
        if station not in self.stations_cfg:
            raise LinkError(f"command {action}: unknown station {station!r}; known: {sorted(self.stations_cfg)}")
        p = _Pending(station, action, args)
        self._queue.put(p)
        if not p.done.wait(timeout):
            raise LinkError(f"station {station}: no reply to {action!r} within {timeout:g} s")
        if p.error:
            raise LinkError(p.error)
        return p.reply

    def send(self, station: str, action: str, **args) -> None:
        if station not in self.stations_cfg:
            raise LinkError(f"command {action}: unknown station {station!r}; known: {sorted(self.stations_cfg)}")
        self._queue.put(_Pending(station, action, args))

    def set_rates(self, station: str, pan_rate: float, tilt_rate: float) -> None:
        self.send(station, "rates", pan_rate=float(pan_rate), tilt_rate=float(tilt_rate))

    def halt(self, station: str) -> None:
        self.send(station, "halt")
        self.log("info", station, "halt")

    def set_mode(self, station: str, mode: str) -> None:
        self.send(station, "mode", mode=mode)
        self.log("info", station, f"mode {mode}")

    def goto(self, station: str, az: float, el: float) -> None:
        self.send(station, "goto", az=float(az), el=float(el))

    def zoom(self, station: str, position: float) -> None:
        self.send(station, "zoom", position=float(position))

    def select(self, station: str, box, frame_id: int | None = None, timeout: float = 2.0) -> str:
        """Manual selection: the station starts tracking the box (sensor px); its appearance
        and direction are cued to the others. Returns the new global target id."""
        target = self.tasker.new_target_id()
        reply = self.command(station, "select", timeout=timeout, box=[float(x) for x in box],
                             frame_id=int(frame_id or 0), target=target)
        if not reply.ok:
            raise LinkError(f"station {station}: select refused: {reply.error}")
        self.tasker.adopt(station, int(reply.result["track_id"]), target, reply.result.get("appearance"),
                          manual=True)
        self.log("info", station, f"operator selected target {target}")
        self.event("select", station=station, target=target, box=[float(x) for x in box])
        return target

    # ------------------------------------------------------------------ recording and exports
    def start_recording(self, directory: Path) -> None:
        from ols_app.overview.recording import Recorder
        with self._lock:
            if self.recorder is not None:
                return
            self.recorder = Recorder(Path(directory))
        self.log("info", "overview", f"recording to {directory}")

    def stop_recording(self) -> None:
        with self._lock:
            rec, self.recorder = self.recorder, None
        if rec is not None:
            rec.close()
            self.log("info", "overview", "recording stopped")

    def _recording_stats(self) -> dict | None:
        rec = self.recorder
        if rec is None:
            return None
        return {"path": str(rec.path), "bytes": rec.bytes, "messages": rec.messages}

    def _record(self, topic: str, t: float, payload: dict) -> None:
        rec = self.recorder
        if rec is not None:
            try:
                rec.record(topic, t, payload)
            except OlsError as exc:
                self.log("error", "recording", str(exc))

    def export(self, path: Path, fmt: str | None = None) -> Path:
        from ols_app.overview import exports
        path = Path(path)
        fmt = (fmt or path.suffix.lstrip(".")).lower()
        writers = {"geojson": exports.export_geojson, "json": exports.export_geojson, "kml": exports.export_kml,
                   "csv": exports.export_csv}
        if fmt not in writers:
            raise OlsError(f"export: format must be geojson, kml or csv, got {fmt!r}")
        with self._lock:
            tracks = list(self._tracks)
        writers[fmt](tracks, path, self.frame)
        self.log("info", "overview", f"exported {len(tracks)} tracks to {path}")
        return path

    # ------------------------------------------------------------------ the link thread
    def _run(self) -> None:
        while not self._stop.is_set():
            busy = False
            try:
                busy |= self._drain_commands()
                for sid, client in self._clients.items():
                    busy |= self._drain_station(sid, client)
                now = self.clock()
                if now >= self._next_ping:
                    self._next_ping = now + 0.5
                    for sid, client in self._clients.items():
                        if client.state != "up":
                            continue  # the link's own keepalive looks after a station not yet heard
                        try:
                            self._pings.add((sid, client.send_command("ping")))
                        except OlsError:
                            pass
                self._update_links(now)  # every pass: a vanished station shows within lost_after_s
                # fuse as soon as bearings arrive, at the newest exposure (the fuser
                # extrapolates the other stations' bearings a frame or so, with inflated
                # sigma); without new bearings keep stepping so tracks coast and end
                t_fuse = None
                if self.fuse_on_arrival and self._newest_obs_t is not None and self._newest_obs_t > self._fused_t:
                    t_fuse = self._newest_obs_t
                elif now >= self._next_fuse and now - self.fuse_delay_s > self._fused_t:
                    t_fuse = now - self.fuse_delay_s
                if t_fuse is not None:
                    self._next_fuse = now + 0.2
                    self._fused_t = t_fuse
                    self._fuse(t_fuse, now)
                if now >= self._next_task:
                    self._next_task = now + 0.2
                    self.tasker.step(now)
            except Exception:  # the link thread must survive anything one message does
                _log.exception("overview: link loop error")
            if not busy:
                time.sleep(0.003)

    def _drain_commands(self) -> bool:
        busy = False
        while True:
            try:
                p = self._queue.get_nowait()
            except queue.Empty:
                return busy
            busy = True
            client = self._clients.get(p.station)
            try:
                cid = client.send_command(p.action, **p.args)
                self._record("/commands", self.clock(), {"station": p.station, "action": p.action, "id": cid,
                                                         "args": _jsonable(p.args)})
                self._pending[(p.station, cid)] = p
            except OlsError as exc:
                p.error = f"station {p.station}: {p.action} not sent: {exc}"
                p.done.set()

    def _drain_station(self, sid: str, client: StationClient) -> bool:
        busy = False
        for _ in range(200):
            msg = client.recv(0.0)
            if msg is None:
                break
            busy = True
            self._handle(sid, msg)
        prev = client.new_preview()
        if prev is not None:
            busy = True
            self._handle_preview(sid, prev)
        return busy

    def _handle(self, sid: str, msg) -> None:
        now = self.clock()
        view = self._views[sid]
        with self._lock:
            view.last_heard = now
        if isinstance(msg, Observation):
            self._handle_observation(sid, msg, now)
        elif isinstance(msg, Status):
            with self._lock:
                view.status = msg
                view.fps = msg.fps
            self._record(f"/stations/{sid}/status", msg.t, _jsonable(dataclasses.asdict(msg)))
        elif isinstance(msg, Hello):
            with self._lock:
                view.hello = msg
            self.log("info", sid, f"hello: {msg.software}, {msg.width}x{msg.height}")
            self._record(f"/stations/{sid}/hello", msg.t, _jsonable(dataclasses.asdict(msg)))
        elif isinstance(msg, Reply):
            if (sid, msg.id) in self._pings:
                self._pings.discard((sid, msg.id))
                return
            p = self._pending.pop((sid, msg.id), None)
            if p is not None:
                p.reply = msg
                p.done.set()
            self.tasker.on_reply(sid, msg)
            if not msg.ok and (p is None or p.action != "ping"):
                self.log("warning", sid, f"refused: {msg.error}")
        elif isinstance(msg, Heartbeat):
            pass

    def _handle_observation(self, sid: str, obs: Observation, now: float) -> None:
        target = self.tasker.target_for(sid, obs)
        # A wrong lock is recorded and shown but not fused: even unlabelled, its bearing
        # can pass the gate of the track it was cued onto where two stations' geometry is
        # poor, and drag it.
        wrong_lock = target is not None and not self._consistent(sid, obs, target)
        if wrong_lock:
            target = None
        if self._newest_obs_t is None or obs.t > self._newest_obs_t:
            self._newest_obs_t = obs.t
        if not wrong_lock:
            self.fuser.add(Bearing(t=obs.t, station=sid, az=obs.az, el=obs.el, sigma=obs.sigma_rad, target=target,
                                   seq=obs.seq, track_id=obs.track_id))
        d = geodesy.aer_to_enu(obs.az, obs.el, 1.0)
        with self._lock:
            view = self._views[sid]
            view.observations += 1
            view.latency_s = now - obs.t
            self._rays[sid] = RayView(station=sid, t=obs.t, origin=view.position_enu, direction=np.asarray(d, float),
                                      target=target)
            if self.keep_observations:
                self.observations.append(obs)
                self.arrivals.append((sid, obs.t, now))
        self._record(f"/stations/{sid}/observations", obs.t, _jsonable(dataclasses.asdict(obs)))

    def _systematic(self, pos: np.ndarray, stations) -> np.ndarray:
        """Covariance of a fix from the stations' systematic errors (heading and level of
        each stationing): constant over a track, so the filter's averaging does not shrink
        it; added to the filter's covariance it keeps the reported error honest."""
        ids = [s for s in stations if s in self._views]
        if len(ids) < 2:  # a bearing-only update: the geometry of the stations that are up
            ids = [s for s, v in self._views.items() if v.link == "up"]
        if len(ids) < 2:
            return self._last_sys
        # each station's saved stationing 1-sigmas (the deployment's defaults where none)
        sigma = np.array([self.deployment.pointing_sigma(s) for s in ids])
        cov = point_covariance(pos, np.array([self._views[s].position_enu for s in ids]), sigma)
        if np.all(np.isfinite(cov)):
            self._last_sys = cov
        return self._last_sys

    def _consistent(self, sid: str, obs: Observation, target: str) -> bool:
        """Does a labelled bearing agree with the target's fused track (seen by others)?
        A station cued onto the wrong object (cloud texture, a bird) would otherwise bring
        the label with it and drag the track; its bearing is then not fused."""
        track = next((t for t in self._tracks if t.label == target), None)
        if track is None:
            return True
        # the other stations that hold it now (one fusion step may lack some of them: the
        # stations' frames are not simultaneous), and are not suspect themselves
        latest = self.tasker.latest(target)
        others = [s for s, o in latest.items() if s != sid and obs.t - o.t < 1.0 and s not in self._inconsistent]
        if len(others) < 2:
            return True
        dt = obs.t - track.t
        if abs(dt) > 2.0:
            return True
        p = track.position_enu + track.velocity_enu * dt
        v = p - self._views[sid].position_enu
        r = float(np.linalg.norm(v))
        d = np.asarray(geodesy.aer_to_enu(obs.az, obs.el, 1.0), float)
        miss = math.acos(max(-1.0, min(1.0, float(d @ v) / r)))
        # 3.5 sigma (2 axes: about 0.2 % of good bearings fall outside) and half a mrad for
        # the track's velocity error over dt; a tracker sliding onto cloud texture drifts
        # a few mrad a second and is caught within a few frames, before it drags the track
        allowed = 3.5 * math.hypot(obs.sigma_rad, track.sigma_m / r) + 0.5e-3
        if miss <= allowed and not self._outvoted(sid, obs, latest, others, track, p):
            self._inconsistent.pop(sid, None)
            return True
        n = self._inconsistent.get(sid, 0) + 1
        self._inconsistent[sid] = n
        if n == 1 or n % 50 == 0:
            self.log("warning", sid, f"bearing {miss * 1e3:.1f} mrad off target {target}'s track "
                                     f"(allowed {allowed * 1e3:.1f}): not fused")
        if n == 24:  # about 3 s of a wrong lock at 8 Hz: send it back to searching
            self.send(sid, "mode", mode="scan", reject=True)
            self.event("wrong_lock", station=sid, target=target, miss_mrad=miss * 1e3)
        return False

    def _outvoted(self, sid: str, obs: Observation, latest: dict, others: list[str], track,
                  predicted: np.ndarray) -> bool:
        """Do the other stations' own bearings, intersected without this one, outvote it?
        A tracker sliding onto cloud texture drags the fused track along and stays
        within the track's gate for a second or two; the others' intersection does not
        move with it. Their bearings are carried to this one's time along the track's
        velocity (the stations' frames are not simultaneous); each ray's sigma includes
        its station's pointing (heading and level) error. ``predicted``: the track at obs.t."""
        recent = [s for s in others if abs(obs.t - latest[s].t) < 0.3]
        if len(recent) < 2:
            return False
        origins, dirs, sigmas = [], [], []
        for s in recent + [sid]:
            o = latest[s] if s != sid else obs
            eye = self._views[s].position_enu
            d = np.asarray(geodesy.aer_to_enu(o.az, o.el, 1.0), float)
            if s != sid:  # the point on its ray at the track's range, moved on to obs.t
                then = track.position_enu + track.velocity_enu * (o.t - track.t)
                d = d * float(np.linalg.norm(then - eye)) + track.velocity_enu * (obs.t - o.t)
            origins.append(eye)
            dirs.append(d / np.linalg.norm(d))
            sigmas.append(math.hypot(o.sigma_rad, self.deployment.pointing_sigma(s)))
        origins, dirs, sigmas = np.array(origins), np.array(dirs), np.array(sigmas)
        try:
            # only others that agree with the track's past may outvote: a fresh wrong lock
            # among them would otherwise outvote the right station (three rays tell an
            # outlier apart poorly) and, that one now suspect, go unchecked itself
            fix = triangulate(origins[:-1], dirs[:-1], sigmas[:-1])
            if not fix.ok:
                return False
            e = np.asarray(fix.position, float) - predicted
            if float(e @ np.linalg.solve(fix.covariance + track.covariance, e)) > 16.3:  # chi2(3) 0.999
                return False
            # 3 sigma: a good bearing outvoted now and then is only not fused (a wrong lock
            # is sent back to scanning after 24 in a row); a slide is caught a mrad sooner
            return outvoted(origins, dirs, sigmas, len(recent), outlier_sigma=3.0)
        except (OlsError, np.linalg.LinAlgError):
            return False

    def _handle_preview(self, sid: str, prev) -> None:
        img = cv2.imdecode(np.frombuffer(prev.jpeg, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            self.log("warning", sid, f"preview frame {prev.frame_id}: JPEG does not decode")
            return
        now = self.clock()
        with self._lock:
            view = self._views[sid]
            view.image, view.preview, view.last_heard = img, prev, now
            if view.latency_s is None or view.status is None or view.status.track is None:
                view.latency_s = now - prev.t
        rec = self.recorder
        if rec is not None and now - self._last_preview_rec.get(sid, 0.0) >= self.preview_record_s:
            self._last_preview_rec[sid] = now
            try:
                rec.record_image(f"/stations/{sid}/preview", prev.t, prev.jpeg, frame_id=f"{sid}_camera")
            except OlsError as exc:
                self.log("error", "recording", str(exc))

    def _update_links(self, now: float) -> None:
        for sid, client in self._clients.items():
            state = client.state
            view = self._views[sid]
            if state != view.link:
                if state == "lost":
                    self.log("warning", sid, "link lost")
                    self.event("station_lost", station=sid)
                elif state == "up" and view.link == "lost":
                    self.log("info", sid, "link back")
                    self.event("station_back", station=sid)
                elif state == "up":
                    self.log("info", sid, "link up")
                with self._lock:
                    view.link = state
                    view.down_since = now if state == "lost" else None
            missing = list(getattr(client, "missing", []) or [])
            if missing != view.missing:
                with self._lock:
                    view.missing = missing
                self.log("warning", sid, f"observations the station could not replay: {missing}")

    # ------------------------------------------------------------------ fusion
    def _fuse(self, t: float, now: float) -> None:
        try:
            estimates = self.fuser.step(t)
        except OlsError as exc:
            self.log("error", "fusion", str(exc))
            return
        views = []
        for est in estimates:
            pos = np.asarray(est.position, float)
            vel = np.asarray(est.velocity, float)
            cov = np.asarray(est.covariance, float)[:3, :3] + self._systematic(pos, est.stations)
            lat, lon, alt = self.frame.to_geodetic(pos)
            lat, lon, alt = float(lat), float(lon), float(alt)
            try:
                e, n, zone, north = geodesy.to_utm(lat, lon)
                band = "CDEFGHJKLMNPQRSTUVWXX"[max(0, min(20, int((lat + 80.0) // 8)))]
                utm = f"{zone}{band} {float(e):.0f} E {float(n):.0f} N"
                mgrs = geodesy.to_mgrs(lat, lon)
            except OlsError:
                utm = mgrs = ""
            hist = self._history.setdefault(est.id, collections.deque(maxlen=HISTORY_POINTS))
            if not hist or est.t > hist[-1][0]:
                hist.append((est.t, pos[0], pos[1], pos[2], math.sqrt(float(np.trace(cov)))))
                self.track_log.append((est.t, est.id, pos.copy(), cov.copy(), tuple(est.stations)))
                self._record("/tracks", est.t, {"id": est.id, "t": est.t, "lat": lat, "lon": lon, "alt": alt,
                                                "enu": pos.tolist(), "velocity": vel.tolist(),
                                                "covariance": cov.tolist(), "stations": list(est.stations),
                                                "status": est.status})
                if self.recorder is not None:
                    try:
                        self.recorder.record_location(f"/tracks/{est.id}/location", est.t, lat, lon, alt, cov)
                    except OlsError as exc:
                        self.log("error", "recording", str(exc))
            first = self._first_seen.setdefault(est.id, now)
            views.append(TrackView(
                id=est.id, label=est.label, t=est.t, position_enu=pos, velocity_enu=vel, covariance=cov, lat=lat, lon=lon, alt=alt,
                utm=utm, mgrs=mgrs, speed=float(np.linalg.norm(vel[:2])),
                heading=float(math.atan2(vel[0], vel[1]) % (2 * math.pi)), sigma_m=float(math.sqrt(np.trace(cov))),
                stations=tuple(est.stations), age_s=now - first, status=est.status,
                history=np.array(hist, float)))
            if self.cot is not None and est.status == "confirmed":
                try:
                    self.cot.send(views[-1])
                except OSError as exc:
                    self.log("warning", "cot", f"send failed: {exc}")
        with self._lock:
            self._tracks = views
            self.fuse_latency.append(self.clock() - t)
        for cb in self.on_tracks:
            cb(views)


def _jsonable(value):
    """Message fields as JSON-friendly values (bytes become their length)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (bytes, bytearray, memoryview)):
        return {"bytes": len(value)}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
