"""The headless station worker: capture -> detect/track -> steer -> report.

One loop per frame on the worker's main thread: read a frame (exposure time stamped by the
camera), take the PTU angles AT that exposure time from the driver's position stream,
detect and track with ego-motion compensation (the PTU motion between frames gives a
rotation-only homography), steer the PTU, publish observations (world bearings with
their angular sigma), previews and status, and obey the overview's commands.

Modes: idle (PTU still, detection only), scan (step-stare over the sector; a confirmed
detection starts a track), track (rate servo keeps the target centred), manual (rates
from the console, which must refresh them), cue (slew to the overview's predicted
direction or search along another station's bearing ray, by appearance and detection),
halted (after a halt command or when the overview link is lost while it was in contact).
"""
from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from ols_app.config.deployment import Deployment, Station
from ols_app.engine import kinematics as kin
from ols_app.engine.errors import GeometryError, OlsError
from ols_app.engine.precision import AngularBudget
from ols_app.engine.steering import RateServo, ScanConfig, ServoConfig, Stare, ray_search_points, scan_pattern
from ols_app.engine.vision.appearance import AppearanceModel
from ols_app.engine.vision.detection import Detection, DetectorConfig, SkyDetector, detect_blobs
from ols_app.engine.vision.moving_blobs import moving_blobs
from ols_app.engine.vision.clouddrift import horizon_line
from ols_app.engine.vision.egomotion import rotation_homography
from ols_app.engine.vision.skymask import horizon_mask
from ols_app.engine.vision.tracker import LongTermTracker, TrackResult, TrackState
from ols_app.link.messages import Command, Hello, Observation, Preview, Reply, Status
from ols_app.station.devices import StationDevices

_log = logging.getLogger(__name__)

MODES = ("idle", "scan", "track", "manual", "cue", "halted")
SOFTWARE = "ols-worker 1"
# frames kept for the sky behind an operator's box: every RECENT_STEP-th of them, 2-10
# frames old, make its median (a slow target then still moves off its place)
RECENT_FRAMES = 11
RECENT_STEP = 2


@dataclass
class WorkerOptions:
    start_mode: str = "scan"
    preview_hz: float = 8.0
    preview_width: int = 480  # px of the JPEG preview
    preview_quality: int = 70
    status_hz: float = 4.0
    link_timeout_s: float = 5.0  # halt when the overview has been silent this long (after first contact)
    manual_timeout_s: float = 0.7  # manual rates expire unless the console refreshes them
    lost_timeout_s: float = 3.0  # a lost track gives up after this long
    min_elevation: float = math.radians(1.0)  # detections below this (ground, skyline, LEDs) are ignored
    settle_rad: float = math.radians(0.05)  # scan: the PTU has arrived when this close
    cue_dwell_s: float = 2.5
    stare_detect_frames: int = 12  # frames a stare keeps after the detector's warm-up
    move_timeout_s: float = 8.0  # a slew not finished by then is commanded again
    cue_timeout_s: float = 40.0
    track_box_min_px: float = 9.0
    # significance (in local sigmas) a confirmed detection needs to start a track on its
    # own while scanning; cloud texture confirms now and then at 5-8, a drone in view
    # scores well above; a cued search, which knows where to look, accepts less
    auto_track_score: float = 12.0
    acquire_margin_px: float = 24.0  # a scan starts tracks only this far inside the frame and the sky
    reject_s: float = 45.0  # a lock the overview rejected is not taken again for this long
    reject_radius_rad: float = math.radians(2.0)  # ... within this angle (clouds drift slowly)
    cue_track_score: float = 6.0  # near a predicted position (a 2-D constraint)
    ray_cue_track_score: float = 9.0  # anywhere along another station's bearing (1-D: needs more)
    scan: ScanConfig | None = None
    servo: ServoConfig = field(default_factory=ServoConfig)


class StationWorker:
    """Runs one station. ``server`` is the link's StationServer; ``clock`` the shared UTC clock."""

    def __init__(self, deployment: Deployment, station_id: str, devices: StationDevices, server,
                 clock: Callable[[], float] = time.time, options: WorkerOptions | None = None):
        self.deployment = deployment
        self.config: Station = deployment.station(station_id)
        self.id = station_id
        self.devices = devices
        self.server = server
        self.clock = clock
        self.options = options or WorkerOptions()
        if self.options.start_mode not in MODES:
            raise OlsError(f"worker: start mode must be one of {MODES}, got {self.options.start_mode!r}")
        self.geom = self.config.geometry
        width = devices.camera.width
        base = self.config.camera
        self.camera = base if width == base.width else base.scaled(width / base.width)
        opts = deployment.options
        budget = AngularBudget.from_parts(pixel_sigma_px=0.0, angle_per_pixel=self.camera.angle_per_pixel,
                                          ptu_resolution=opts.ptu_resolution, heading_sigma=opts.heading_sigma,
                                          level_sigma=opts.level_sigma)
        self._sigma_other = float(budget.total)
        self.detector = SkyDetector(detector_config_for(devices.camera.frame_rate or 30.0))
        self.tracker: LongTermTracker | None = None
        self.servo = RateServo(self.options.servo)
        self.mode = "idle"
        self._resume_mode: str | None = None
        self._set_mode(self.options.start_mode)
        self._pose_prev: np.ndarray | None = None
        # the last frames and the camera pose of each: the sky behind what moves in an
        # operator's box (references: every frame is a fresh array)
        self._recent: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=RECENT_FRAMES)
        self._shape: tuple[int, ...] | None = None
        self._mask: np.ndarray | None = None
        self._rejected: list[tuple[np.ndarray, float]] = []  # (world direction, until) the overview rejected
        self._stare_seen: dict = {}  # debug log: what the current scan or cue stare has seen
        self._mask_pose: np.ndarray | None = None
        self._last_image: np.ndarray | None = None
        self._last_frame_id = -1
        self._last_t = 0.0
        self._angles = (0.0, 0.0)
        self._rates = (0.0, 0.0)
        self._detections: list[Detection] = []
        self._track: TrackResult | None = None
        self._track_id = 0
        self._target: str | None = None
        self._lost_since: float | None = None
        self._manual_until = 0.0
        self._last_contact: float | None = None
        self._scan: list[Stare] = []
        self._scan_i = 0
        self._goal: tuple[float, float] | None = None
        self._goal_t = 0.0
        self._settled_at: float | None = None
        self._stare_looked = 0  # frames the detector has looked at since the PTU settled
        self._cue: dict | None = None
        self._cue_points: list[np.ndarray] = []
        self._appearance: AppearanceModel | None = None
        self._next_preview = 0.0
        self._next_status = 0.0
        self._fps = 0.0
        self._frames = 0
        self.observations = 0
        self.hello = Hello(station=self.id, t=self.clock(), role=self.config.role, software=SOFTWARE,
                           protocol=1, capabilities=tuple(["ptu", "camera"] + [k for k in ("gps", "inclinometer", "zoom")
                                                                            if getattr(devices, k) is not None]),
                           camera=self.camera.to_dict(), width=int(self.camera.width), height=int(self.camera.height),
                           seq_last=-1)

    # ------------------------------------------------------------------ main loop
    def run(self, stop: threading.Event, duration: float | None = None) -> None:
        """Loop until ``stop`` is set (or ``duration`` s of the clock have passed)."""
        self.server.publish(self.hello)
        t_end = None if duration is None else self.clock() + duration
        try:
            while not stop.is_set() and (t_end is None or self.clock() < t_end):
                self.step()
        finally:
            self._halt_ptu()

    def step(self) -> None:
        """One frame: commands, capture, vision, steering, reports."""
        self._commands()
        frame = self.devices.camera.read(timeout=2.0)
        t = frame.t_exposure
        image = frame.image if frame.image.ndim == 2 else cv2.cvtColor(frame.image, cv2.COLOR_BGR2GRAY)
        try:
            pan, tilt = self.devices.ptu.angles_at(t)
        except OlsError:
            pan, tilt, _ = self.devices.ptu.angles()
        self._angles = (float(pan), float(tilt))
        pose = kin.camera_pose(self.geom, pan, tilt)
        if self._shape is not None and image.shape != self._shape:
            self.detector.reset()
            self._pose_prev = None
            self._recent.clear()
        self._shape = image.shape
        homography = None if self._pose_prev is None else rotation_homography(self.camera, self._pose_prev, pose)
        self._pose_prev = pose
        self._recent.append((image, pose))
        # Detection runs while looking for something: not while a track holds the view (the
        # tracker carries it) nor while slewing between stares (the background restarts on
        # arrival), which also keeps a station's CPU for the frames that matter.
        slewing = self.mode in ("scan", "cue") and self._goal is not None and not self._arrived(t)
        if self.mode in ("track", "halted") or slewing:
            self._detections = []
        else:
            mask = self._sky_mask(pose, image.shape)
            # the horizon line lets the detector's background follow the clouds' drift
            self._detections = self.detector.update(image, homography=homography, mask=mask,
                                                    horizon=horizon_line(self.camera, pose))
            self._stare_looked += 1
        self._last_image, self._last_frame_id, self._last_t = image, frame.frame_id, t
        self._count_fps(t)
        if self.tracker is not None:
            self._update_track(image, homography, t, pan, tilt)
        self._steer(t, pan, tilt)
        self._link_watch()
        now = self.clock()
        if now >= self._next_preview:
            self._next_preview = now + 1.0 / self.options.preview_hz
            self._publish_preview(image, t, frame.frame_id)
        if now >= self._next_status:
            self._next_status = now + 1.0 / self.options.status_hz
            self.server.publish(self.status())

    # ------------------------------------------------------------------ vision
    def _sky_mask(self, pose: np.ndarray, shape) -> np.ndarray:
        """Geometric sky mask; recomputed only when the view has turned by a pixel or so."""
        if self._mask is None or self._mask.shape != shape or self._mask_pose is None or \
                _angle_between(self._mask_pose[:3, 0], pose[:3, 0]) > 0.5 * self.camera.angle_per_pixel or \
                _angle_between(self._mask_pose[:3, 2], pose[:3, 2]) > 0.5 * self.camera.angle_per_pixel:
            self._mask = horizon_mask(self.camera, pose, shape, self.options.min_elevation)
            self._mask_pose = pose
        return self._mask

    def _start_track(self, image: np.ndarray, box, t: float, target: str | None = None,
                     loose: bool = False, det: Detection | None = None) -> None:
        """Track what ``box`` holds. ``det``: the detection the box came from; its polarity
        and size tell the tracker what it is (a 2 px dark dot beside a dark cloud lane is
        otherwise ambiguous). ``loose``: an operator's box, centred on the target but maybe
        several times its size: the compact blob nearest its centre, in its central half,
        is taken for the target when there is one (cloud edges elsewhere in the box can outshine a
        2 px drone), else the box's content decides."""
        tracker, first = None, None
        x, y, w, h = (float(b) for b in box)
        search_box = loose and det is None and max(w, h) > 2 * self.options.track_box_min_px
        if search_box:
            det = self._moving_in(box)
            if det is not None:
                box = self._box_for(det)
        if search_box and det is None:
            inner = (x + w / 4, y + h / 4, w / 2, h / 2)
            blobs = [b for b in detect_blobs(image, k_sigma=5.0, region=inner, max_size_px=10.0)
                     if inner[0] <= b.u <= inner[0] + inner[2] and inner[1] <= b.v <= inner[1] + inner[3]]
            if blobs:  # the one nearest the box's centre: the operator centred the box on it
                cx, cy = x + w / 2, y + h / 2
                det = min(blobs, key=lambda b: (b.u - cx) ** 2 + (b.v - cy) ** 2)
                box = self._box_for(det)
            else:
                probe = LongTermTracker()
                got = probe.init(image, inner, frame=self._last_frame_id)
                if probe.point_mode:
                    tracker, first = probe, got
        if tracker is None:
            tracker = LongTermTracker()
            hints = {}
            if det is not None:
                hints = {"polarity": -1 if det.contrast < 0 else 1,
                         "point_px": float(det.size_px) if det.size_px < tracker.config.point_target_px else None}
            # frame numbers let the tracker's motion model step over frames this station dropped
            first = tracker.init(image, box, frame=self._last_frame_id, **hints)  # a bad box raises here
        self.tracker, self._track = tracker, first
        self._track_id += 1
        self._target = target
        self._lost_since = None
        self.servo.reset()
        self._set_mode("track")
        why = "" if det is None else (f" on a detection of score {det.score:.1f}, seen {det.hits} frames, moving "
                                      f"({det.velocity[0]:.2f}, {det.velocity[1]:.2f}) px/frame"
                                      f"{', on clear sky' if det.clear_sky else ''}")
        axis = _azel(kin.camera_pose(self.geom, *self._angles)[:3, 0])
        _log.info("station %s: tracking #%d at (%.1f, %.1f)%s%s; t %.2f, axis az %.1f el %.1f deg", self.id,
                  self._track_id, self._track.u, self._track.v, f" as {target}" if target else "", why, t,
                  math.degrees(axis[0]), math.degrees(axis[1]))
        self._report(self._track, t, *self._angles)

    def _update_track(self, image, homography, t: float, pan: float, tilt: float) -> None:
        result = self.tracker.update(image, homography=homography, frame=self._last_frame_id)
        self._track = result
        if result.state is TrackState.LOST:
            if self._lost_since is None:
                self._lost_since = t
            elif t - self._lost_since > self.options.lost_timeout_s:
                _log.info("station %s: track #%d lost", self.id, self._track_id)
                self._appearance = self.tracker.appearance()
                self.tracker = None
                self._track = None
                if self.mode == "track":
                    self._set_mode(self._resume_after_track())
            return
        self._lost_since = None
        self._report(result, t, pan, tilt)

    def _report(self, result: TrackResult, t: float, pan: float, tilt: float) -> None:
        uv = np.array([result.u, result.v])
        _, d = kin.pixel_to_world_ray(self.geom, self.camera, pan, tilt, uv)
        az, el = _azel(d)
        sigma = math.hypot(result.sigma_px * self.camera.angle_per_pixel, self._sigma_other)
        box = result.box if result.box is not None else (result.u - 4, result.v - 4, 8.0, 8.0)
        obs = Observation(station=self.id, t=t, seq=0, frame_id=int(self._last_frame_id), exposure_s=0.0,
                          az=az, el=el, sigma_rad=sigma, u=float(result.u), v=float(result.v),
                          box=tuple(float(x) for x in box), pan=float(pan), tilt=float(tilt),
                          track_id=self._track_id, score=float(result.confidence),
                          state="reacquired" if result.state is TrackState.REACQUIRED else "tracking",
                          target=self._target, size_px=float(max(box[2], box[3])))
        self.server.publish(obs)
        self.observations += 1

    # ------------------------------------------------------------------ steering
    def _steer(self, t: float, pan: float, tilt: float) -> None:
        now = self.clock()
        if self.mode == "track" and self._track is not None and self._track.state is not TrackState.LOST:
            uv = np.array([self._track.u, self._track.v])
            _, d = kin.pixel_to_world_ray(self.geom, self.camera, pan, tilt, uv)
            a = kin.aim(self.geom, self.camera, direction=d, near=(pan, tilt))
            if a.reachable:
                current = self._current_angles()
                self._command_rates(*self.servo.update(t, (a.pan, a.tilt), now, current))
            else:
                self._command_rates(0.0, 0.0)
        elif self.mode == "track":
            self._command_rates(*(0.5 * self.servo.rate))  # coast gently while the tracker searches
        elif self.mode == "manual":
            if now > self._manual_until and self._rates != (0.0, 0.0):
                self._command_rates(0.0, 0.0)
        elif self.mode == "scan":
            self._scan_step(t)
        elif self.mode == "cue":
            self._cue_step(t)

    def _current_angles(self) -> tuple[float, float]:
        try:
            p, q, _ = self.devices.ptu.angles()
            return float(p), float(q)
        except OlsError:
            return self._angles

    def _command_rates(self, pan_rate: float, tilt_rate: float) -> None:
        try:
            self.devices.ptu.set_velocity(pan_rate, tilt_rate)
            self._rates = (pan_rate, tilt_rate)
        except (OlsError, ValueError) as exc:
            _log.warning("station %s: set_velocity(%.4f, %.4f) refused: %s", self.id, pan_rate, tilt_rate, exc)

    def _go(self, pan: float, tilt: float) -> None:
        self._goal = (pan, tilt)
        self._goal_t = self.clock()
        self._settled_at = None
        self._stare_looked = 0
        self._stare_seen = {}  # a new stare (the debug log's)
        self._rates = (0.0, 0.0)
        try:
            self.devices.ptu.move_to(pan, tilt, wait=False)
        except OlsError as exc:
            _log.warning("station %s: move_to refused: %s", self.id, exc)

    def _arrived(self, t: float) -> bool:
        """True once the PTU has reached the goal and the background model has restarted."""
        if self._goal is None:
            return False
        p, q = self._current_angles()
        if abs(p - self._goal[0]) < self.options.settle_rad and abs(q - self._goal[1]) < self.options.settle_rad:
            if self._settled_at is None:
                self._settled_at = t
                self.detector.reset()
            return True
        if self.clock() - self._goal_t > self.options.move_timeout_s:  # a lost command: ask again
            _log.warning("station %s: PTU not at (%.4f, %.4f) after %.0f s: moving again", self.id,
                         *self._goal, self.options.move_timeout_s)
            self._go(*self._goal)
        return False

    def _scan_step(self, t: float) -> None:
        if not self._scan:
            self._scan = scan_pattern(self.geom, self.camera, self._scan_config())
            self._scan_i = 0
            self._go(self._scan[0].pan, self._scan[0].tilt)
            return
        if not self._arrived(t):
            return
        strong = [d for d in self._lockable() if d.score >= self.options.auto_track_score]
        if strong:
            det = max(strong, key=lambda d: d.score)
            self._start_track(self._last_image, self._box_for(det), t, det=det)
            return
        debug = _log.isEnabledFor(logging.DEBUG)
        if debug:
            self._note_stare_detections()
        if self._stare_over(t, self._scan[self._scan_i].dwell):
            if debug:
                axis = _azel(kin.camera_pose(self.geom, *self._angles)[:3, 0])
                _log.debug("station %s: scan stare %d/%d at t %.2f, axis az %.1f el %.1f deg, %d detections, "
                           "best (score, az, el deg, clear sky, frames seen) %s",
                           self.id, self._scan_i + 1, len(self._scan), t,
                           math.degrees(axis[0]), math.degrees(axis[1]), len(self._stare_seen),
                           sorted(self._stare_seen.values(), reverse=True)[:4])
            self._scan_i = (self._scan_i + 1) % len(self._scan)
            s = self._scan[self._scan_i]
            self._go(s.pan, s.tilt)

    def _note_stare_detections(self) -> None:
        """For the debug log: the best score of each object seen during this stare (by
        direction, to 0.2 deg), with its direction and whether it stayed on clear sky."""
        for d in self._detections:
            az, el = (round(math.degrees(x), 2) for x in _azel(self._direction(d.u, d.v)))
            key = (round(az / 0.2), round(el / 0.2))
            seen = self._stare_seen.get(key)
            if seen is None or seen[0] < d.score or seen[4] < d.hits:
                best = d.score if seen is None else max(seen[0], d.score)
                hits = d.hits if seen is None else max(seen[4], d.hits)
                self._stare_seen[key] = (round(best, 1), az, el, d.clear_sky, hits)

    def _note_cue_detections(self) -> None:
        """For the debug log: each object a cue stare has seen (by pixel, to 8 px: the view
        is still), with its least distance from where the cue says, best score, frames and
        last image motion (px/frame)."""
        for d in self._detections:
            key = (round(d.u / 8.0), round(d.v / 8.0))
            miss, score, hits, _ = self._stare_seen.get(key, (math.inf, 0.0, 0, None))
            self._stare_seen[key] = (min(miss, round(self._gate_distance(d), 1)), max(score, round(d.score, 1)),
                                     max(hits, d.hits), tuple(round(x, 2) for x in d.velocity))

    def _scan_config(self) -> ScanConfig:
        if self.options.scan is not None:
            return self.options.scan
        if self.config.role == "overview":  # the centre station looks all round
            lo, hi = self.geom.pan_limits
            return ScanConfig(half_width=min(math.pi, 0.5 * (hi - lo)), centre=0.5 * (hi + lo))
        return ScanConfig()

    def _lockable(self) -> list[Detection]:
        """This frame's detections a scan may start a track on: inside the frame and the
        sky, not where the overview rejected a lock."""
        dets = [d for d in self._detections if self._interior(d)]
        return [d for d in dets if not self._is_rejected(d)] if self._rejected else dets

    def _best_detection(self) -> Detection | None:
        """The strongest of this frame's detections, not where the overview rejected a lock."""
        dets = [d for d in self._detections if not self._is_rejected(d)] if self._rejected else self._detections
        return max(dets, key=lambda d: d.score) if dets else None

    def _direction(self, u: float, v: float) -> np.ndarray:
        """World ENU unit direction of pixel (u, v) at the unit's current angles."""
        _, d = kin.pixel_to_world_ray(self.geom, self.camera, *self._angles, np.array([u, v]))
        return np.asarray(d, float).ravel()

    def _reject_current(self) -> None:
        """Remember where the current track points, so a scan does not lock onto it again."""
        if self._track is None or self._track.state is TrackState.LOST:
            return
        self._rejected.append((self._direction(self._track.u, self._track.v), self.clock() + self.options.reject_s))
        _log.info("station %s: track #%d rejected by the overview", self.id, self._track_id)
        self.tracker, self._track = None, None

    def _is_rejected(self, det: Detection) -> bool:
        now = self.clock()
        self._rejected = [(d, until) for d, until in self._rejected if until > now]
        if not self._rejected:
            return False
        d = self._direction(det.u, det.v)
        return any(_angle_between(d, r) < self.options.reject_radius_rad for r, _ in self._rejected)

    def _interior(self, det: Detection) -> bool:
        """Well inside the frame and the sky: what a scan may lock onto unprompted. The
        frame's edges (a partial background) and the skyline (trees, roofs, their shimmer)
        are where false alarms gather; a real target there is caught by the next stare."""
        m = self.options.acquire_margin_px
        mask = self._mask
        h, w = self._shape or (0, 0)
        if not (m <= det.u < w - m and m <= det.v < h - m):
            return False
        if mask is None:
            return True
        u, v, k = int(det.u), int(det.v), int(m)
        return bool(mask[v - k, u] and mask[v + k, u] and mask[v, u - k] and mask[v, u + k])

    def _moving_in(self, box) -> Detection | None:
        """The strongest blob in ``box`` of the latest frame that moves against the sky
        (the last frames' median, warped by the unit's motion since), or None."""
        if len(self._recent) < 1 + 3 * RECENT_STEP:  # three earlier frames at least
            return None
        image, pose = self._recent[-1]
        earlier = [(img, rotation_homography(self.camera, p, pose))
                   for img, p in list(self._recent)[-1 - RECENT_STEP::-RECENT_STEP]]
        try:
            found = moving_blobs(image, earlier, box, k_sigma=4.5, max_size_px=10.0)
        except OlsError as exc:  # a box off the frame: the single-frame search says so
            _log.debug("station %s: no moving blob search in %s: %s", self.id, box, exc)
            return None
        # the target at full contrast; its ghost where the sky's frames saw it is fainter
        return max(found, key=lambda d: d.score) if found else None

    def _box_for(self, det: Detection) -> tuple[float, float, float, float]:
        x, y, w, h = det.box
        side = max(self.options.track_box_min_px, w, h)
        return (det.u - side / 2, det.v - side / 2, side, side)

    # ------------------------------------------------------------------ cueing
    def _start_cue(self, args: dict) -> bool:
        """Search for a cued target; False when the station already tracks that target (a
        refresh of the cue sent before the overview heard of the lock must not end it)."""
        if self.mode == "track" and self.tracker is not None and args.get("target") is not None \
                and args.get("target") == self._target:
            return False
        if self.mode == "cue" and self._cue is not None and args.get("target") == self._cue["target"]:
            self._refresh_cue(args)
            return True
        reachable = self._cue_stares(args)
        self._cue = {"target": args.get("target"), "points": reachable, "i": 0, "t0": self.clock(),
                     "velocity": args.get("velocity"), "gate": self._cue_gate(args)}
        if args.get("appearance"):
            try:
                self._appearance = AppearanceModel.from_bytes(bytes(args["appearance"]))
            except OlsError as exc:
                _log.warning("station %s: cue appearance rejected: %s", self.id, exc)
        self.tracker = None
        self._track = None
        self._set_mode("cue")
        self._go(reachable[0][1].pan, reachable[0][1].tilt)
        return True

    def _refresh_cue(self, args: dict) -> None:
        """Newer geometry of the target searched for: the target has moved since the cue
        (tens of metres in a few seconds), so the stares follow the new ray or position;
        the search carries on from the stare it is at."""
        cue = self._cue
        cue["gate"] = self._cue_gate(args)
        try:
            stares = self._cue_stares(args)
        except OlsError:
            return  # out of reach now: keep searching where it was
        i = min(cue["i"], len(stares) - 1)
        cue["points"], cue["i"] = stares, i
        cue["velocity"] = args.get("velocity")
        pan, tilt = stares[i][1].pan, stares[i][1].tilt
        quarter = 0.25 * self.camera.field_of_view()[1]
        if self._goal is None or max(abs(pan - self._goal[0]), abs(tilt - self._goal[1])) > quarter:
            self._go(pan, tilt)

    def _cue_stares(self, args: dict) -> list:
        """(world point, aim) of each stare a cue asks for: the predicted position, the
        points along another station's bearing ray one field of view apart, or a direction."""
        eye = kin.camera_pose(self.geom, *self._angles)[:3, 3]
        points: list[np.ndarray] = []
        if args.get("position") is not None:
            p = np.asarray(args["position"], float)
            v = np.asarray(args.get("velocity") or (0.0, 0.0, 0.0), float)
            points = [p + v * 1.0]  # lead by about the slew time
        elif args.get("ray") is not None:
            ray = args["ray"]
            points = ray_search_points(ray["origin"], ray["direction"], eye, self.camera,
                                       float(ray.get("range_min", 200.0)), float(ray.get("range_max", 4000.0)))
        elif args.get("az") is not None and args.get("el") is not None:
            az, el = float(args["az"]), float(args["el"])
            points = [eye + 1e5 * np.array([math.cos(el) * math.sin(az), math.cos(el) * math.cos(az), math.sin(el)])]
        if not points:
            raise OlsError("cue: give position [e,n,u], a ray {origin, direction} or az/el")
        reachable = []
        for p in points:
            a = kin.aim(self.geom, self.camera, point=p, near=self._angles)
            if a.reachable:
                reachable.append((p, a))
        if not reachable:
            raise OlsError(f"cue: station {self.id} cannot reach the cued direction within its joint limits")
        return reachable

    @staticmethod
    def _cue_gate(args: dict) -> dict:
        """What a detection must agree with to be the cued target: the world points it must
        project near (a sampled bearing ray, or the predicted position), and how near."""
        if args.get("position") is not None:
            p = np.asarray(args["position"], float)
            v = np.asarray(args.get("velocity") or (0.0, 0.0, 0.0), float)
            return {"points": np.array([p + v * k for k in np.linspace(0.0, 1.0, 5)]), "min_px": 15.0}
        if args.get("ray") is not None:
            ray = args["ray"]
            o, d = np.asarray(ray["origin"], float), np.asarray(ray["direction"], float)
            d = d / np.linalg.norm(d)
            r = np.geomspace(float(ray.get("range_min", 200.0)), float(ray.get("range_max", 4000.0)), 400)
            return {"points": o + r[:, None] * d, "min_px": 15.0, "ray": True}
        return {"points": None, "min_px": math.inf}

    def _gate_distance(self, det: Detection) -> float:
        """Pixels from a detection to the cue's projected points (inf when the cue has none
        in view, 0 when the cue gives no geometry)."""
        gate = self._cue["gate"] if self._cue else None
        if gate is None or gate["points"] is None:
            return 0.0
        uv = kin.world_to_pixel(self.geom, self.camera, *self._angles, gate["points"])
        ok = np.all(np.isfinite(uv), axis=1)
        if not np.any(ok):
            return math.inf
        uv = uv[ok]
        if len(uv) == 1:
            return float(np.hypot(*(uv[0] - (det.u, det.v))))
        a, b = uv[:-1], uv[1:]
        p = np.array([det.u, det.v])
        ab = b - a
        tt = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0, 1)
        return float(np.min(np.linalg.norm(a + tt[:, None] * ab - p, axis=1)))

    def _stare_over(self, t: float, nominal: float) -> bool:
        """A stare ends after its nominal time and once the detector has looked at its
        warm-up plus ``stare_detect_frames`` frames since the PTU settled. Counted in
        frames, not time at a frame rate: a loaded station drops frames (the demo's four
        stations and console on two cores had a third of a stare's frames left and found
        nothing, while the rate, measured over cheap slewing frames too, looked normal)."""
        frames = self.detector.config.min_age_frames + self.options.stare_detect_frames
        return t - self._settled_at >= nominal and self._stare_looked >= frames

    def _cue_step(self, t: float) -> None:
        cue = self._cue
        if cue is None or self.clock() - cue["t0"] > self.options.cue_timeout_s:
            _log.info("station %s: cue %s not found", self.id, cue and cue["target"])
            self._cue = None
            self._set_mode(self._resume_mode if self._resume_mode in ("scan", "idle") else "scan")
            return
        if not self._arrived(t):
            return
        point, _ = cue["points"][cue["i"]]
        det = self._pick_cued()
        if det is not None:
            self._start_track(self._last_image, self._box_for(det), t, target=cue["target"], det=det)
            self._cue = None
            return
        debug = _log.isEnabledFor(logging.DEBUG)
        if debug:
            self._note_cue_detections()
        if self._stare_over(t, self.options.cue_dwell_s):
            if debug:
                axis = _azel(kin.camera_pose(self.geom, *self._angles)[:3, 0])
                _log.debug("station %s: cue stare %d/%d at t %.2f, axis az %.1f el %.1f deg, at %.0f m, "
                           "%d frames, %d objects, nearest the cue (px off, score, frames seen, px/frame) %s",
                           self.id, cue["i"] + 1, len(cue["points"]), t, math.degrees(axis[0]),
                           math.degrees(axis[1]), float(np.linalg.norm(point - self.geom.position)),
                           self._stare_looked, len(self._stare_seen), sorted(self._stare_seen.values())[:3])
            cue["i"] = (cue["i"] + 1) % len(cue["points"])
            _, a = cue["points"][cue["i"]]
            self._go(a.pan, a.tilt)

    def _pick_cued(self) -> Detection | None:
        """The detection that best fits the cue: near the predicted pixel (or the projected
        ray) and, when an appearance came with the cue, looking like it."""
        if not self._detections:
            return None
        diag = math.hypot(self.camera.width, self.camera.height)
        best, best_cost = None, math.inf
        gate_px = self._cue["gate"]["min_px"] if self._cue else math.inf
        min_score = self.options.ray_cue_track_score if self._cue and self._cue["gate"].get("ray") \
            else self.options.cue_track_score
        for d in self._detections:
            if d.score < min_score:
                continue
            miss = self._gate_distance(d)
            if miss > gate_px:
                continue  # not where the cue says the target is: cloud texture, a bird, another target
            cost = miss / diag
            if self._appearance is not None and self._last_image is not None:
                x, y, w, h = self._box_for(d)
                pad = 2 * max(w, h)
                region = (x - pad, y - pad, w + 2 * pad, h + 2 * pad)
                try:
                    matches = self._appearance.match(self._last_image, region=region)
                except OlsError:
                    matches = []
                if matches:
                    cost -= 0.2 * float(matches[0][1])
            cost -= 0.01 * d.score
            if cost < best_cost:
                best, best_cost = d, cost
        return best

    # ------------------------------------------------------------------ commands
    def _commands(self) -> None:
        for _ in range(50):
            got = self.server.poll_command(0.0)
            if got is None:
                return
            ident, cmd = got
            self._touch()
            try:
                result = self.handle(cmd) or {}
                reply = Reply(station=self.id, t=self.clock(), id=cmd.id, ok=True, error=None, result=result)
            except (OlsError, ValueError) as exc:
                reply = Reply(station=self.id, t=self.clock(), id=cmd.id, ok=False, error=str(exc), result={})
            self.server.reply(ident, reply)

    def _touch(self) -> None:
        first = self._last_contact is None
        self._last_contact = self.clock()
        if self.mode == "halted" and self._resume_mode is not None and not first:
            _log.info("station %s: overview back, resuming %s", self.id, self._resume_mode)
            self._set_mode(self._resume_mode)
            self._resume_mode = None

    def _link_watch(self) -> None:
        if self._last_contact is None or self.mode in ("halted", "idle"):
            return
        if self.clock() - self._last_contact > self.options.link_timeout_s:
            _log.warning("station %s: overview silent for %.1f s: halting", self.id, self.options.link_timeout_s)
            resume = self.mode if self.mode in ("scan", "track", "cue") else None
            self._set_mode("halted")
            self._resume_mode = resume

    def handle(self, cmd: Command) -> dict | None:
        """Apply one command; raise OlsError/ValueError with the reason to refuse it."""
        a = cmd.args
        if cmd.action == "ping":
            return {"mode": self.mode}
        if cmd.action == "mode":
            mode = a.get("mode")
            if mode not in MODES:
                raise OlsError(f"mode: expected one of {MODES}, got {mode!r}")
            if mode == "track" and self.tracker is None:
                det = self._best_detection()
                if det is None:
                    raise OlsError("mode track: nothing to track (select a box or wait for a detection)")
                self._start_track(self._last_image, self._box_for(det), self._last_t, det=det)
                return {"track_id": self._track_id}
            if a.get("reject"):
                self._reject_current()
            self._resume_mode = None
            self._set_mode(mode)
            return {"mode": self.mode}
        if cmd.action == "rates":
            pr, tr = float(a.get("pan_rate", 0.0)), float(a.get("tilt_rate", 0.0))
            if self.mode != "manual":
                self.tracker, self._track = None, None
                self._set_mode("manual")
            self._manual_until = self.clock() + self.options.manual_timeout_s
            self._command_rates(pr, tr)
            return {"pan_rate": self._rates[0], "tilt_rate": self._rates[1]}
        if cmd.action == "halt":
            self._set_mode("halted")
            self._resume_mode = None
            return {"mode": "halted"}
        if cmd.action == "goto":
            d = np.array([math.cos(a["el"]) * math.sin(a["az"]), math.cos(a["el"]) * math.cos(a["az"]), math.sin(a["el"])])
            aimed = kin.aim_or_raise(self.geom, self.camera, direction=d, near=self._angles)
            self.tracker, self._track = None, None
            self._set_mode("manual")
            self._go(aimed.pan, aimed.tilt)
            return {"pan": aimed.pan, "tilt": aimed.tilt}
        if cmd.action == "cue":
            if not self._start_cue(a):
                return {"stares": 0, "tracking": True}
            return {"stares": len(self._cue["points"])}
        if cmd.action == "select":
            if self._last_image is None:
                raise OlsError("select: no frame yet")
            box = tuple(float(x) for x in a["box"])
            self._start_track(self._last_image, box, self._last_t, target=a.get("target"), loose=True)
            app = self.tracker.appearance()
            return {"track_id": self._track_id, "appearance": app.to_bytes(), "az": None}
        if cmd.action == "zoom":
            if self.devices.zoom is None:
                raise OlsError(f"zoom: station {self.id} has no zoom lens")
            self.devices.zoom.set_zoom(float(a["position"]))
            return {"position": float(a["position"])}
        if cmd.action == "appearance":
            if self.tracker is None:
                raise OlsError("appearance: no track")
            return {"appearance": self.tracker.appearance().to_bytes()}
        raise OlsError(f"unknown action {cmd.action!r}")

    def _set_mode(self, mode: str) -> None:
        if mode == self.mode:
            return
        _log.info("station %s: mode %s -> %s", self.id, self.mode, mode)
        old, self.mode = self.mode, mode
        if mode in ("halted", "idle"):
            self._halt_ptu()
        if mode == "scan":
            self._scan = []  # restart the pattern from its first stare
        if mode != "track" and old == "track":
            self.servo.reset()
            if mode in ("scan", "idle"):  # searching again: the old track no longer reports
                self.tracker, self._track = None, None
        if mode in ("scan", "idle", "halted", "manual") and mode != old:
            self._goal = None

    def _resume_after_track(self) -> str:
        return "scan" if self.options.start_mode == "scan" else "idle"

    def _halt_ptu(self) -> None:
        try:
            self.devices.ptu.halt()
        except OlsError as exc:
            _log.warning("station %s: halt failed: %s", self.id, exc)
        self._rates = (0.0, 0.0)

    # ------------------------------------------------------------------ reports
    def _count_fps(self, t: float) -> None:
        self._frames += 1
        if self._frames > 1:
            dt = t - self._fps_t
            if dt > 0:
                self._fps = 0.9 * self._fps + 0.1 / dt if self._fps else 1.0 / dt
        self._fps_t = t

    def status(self) -> Status:
        pan, tilt = self._current_angles()
        az, el = _azel(kin.camera_pose(self.geom, pan, tilt)[:3, 0])
        gps = None
        if self.devices.gps is not None:
            r = self.devices.gps.latest()
            if r.value is not None:
                f = r.value
                gps = {"fix": f.mode >= 2 and not r.stale, "lat": f.lat_deg, "lon": f.lon_deg,
                       "alt": f.alt_m if f.alt_m is not None else float("nan"),
                       "sigma_h": f.sigma_h_m if f.sigma_h_m is not None else float("nan")}
        track = None
        if self._track is not None:
            track = {"id": self._track_id, "state": self._track.state.value, "confidence": float(self._track.confidence),
                     "target": self._target}
        zoom = None
        if self.devices.zoom is not None:
            try:
                zoom = float(self.devices.zoom.get_zoom())
            except OlsError:
                zoom = None
        return Status(station=self.id, t=self.clock(), mode=self.mode, devices=self.devices.health(), gps=gps,
                      clock={"source": "sim" if "sim" in type(self.clock).__name__.lower() else "host",
                             "offset_s": 0.0, "quality": "ok"},
                      pan=pan, tilt=tilt, pan_rate=self._rates[0], tilt_rate=self._rates[1], az=az, el=el,
                      fps=float(self._fps), track=track, seq_last=int(self.server.next_seq - 1), zoom=zoom)

    def _publish_preview(self, image: np.ndarray, t: float, frame_id: int) -> None:
        scale = min(1.0, self.options.preview_width / image.shape[1])
        small = image if scale == 1.0 else cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        ok, jpeg = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, self.options.preview_quality])
        if not ok:
            return
        overlay = {"detections": [[d.u, d.v, d.size_px] for d in self._detections[:50]],
                   "box": list(self._track.box) if self._track is not None and self._track.box is not None else None,
                   "track_id": self._track_id if self._track is not None else None,
                   "state": self._track.state.value if self._track is not None else None,
                   "mode": self.mode}
        pan, tilt = self._angles
        az, el = _azel(kin.camera_pose(self.geom, pan, tilt)[:3, 0])
        self.server.publish_preview(Preview(
            station=self.id, t=t, frame_id=int(frame_id), jpeg=jpeg.tobytes(), width=int(small.shape[1]),
            height=int(small.shape[0]), scale=float(scale), overlay=overlay,
            az=az, el=el, pan=pan, tilt=tilt))


def detector_config_for(fps: float) -> DetectorConfig:
    """The detector's defaults are frame counts and per-frame motions at 30 frames/s;
    a slower camera sees the same target move further per frame and needs fewer frames
    for the same time, so the windows shrink and the motion gates grow with 30/fps."""
    k = max(1.0, 30.0 / float(fps))
    d = DetectorConfig()
    return dataclasses.replace(
        d, window_frames=max(8, round(d.window_frames / k)), moving_window_frames=max(4, round(d.moving_window_frames / k)),
        min_age_frames=max(4, round(d.min_age_frames / k)), max_speed_px=d.max_speed_px * k,
        gate_px=d.gate_px * math.sqrt(k), move_rate_px=d.move_rate_px * k)


def _azel(d: np.ndarray) -> tuple[float, float]:
    """World ENU direction -> (azimuth clockwise from north in [0, 2pi), elevation), rad."""
    return math.atan2(d[0], d[1]) % (2 * math.pi), math.atan2(d[2], math.hypot(d[0], d[1]))


def _angle_between(a: np.ndarray, b: np.ndarray) -> float:
    c = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.acos(max(-1.0, min(1.0, c)))


__all__ = ["StationWorker", "WorkerOptions", "MODES", "GeometryError"]
