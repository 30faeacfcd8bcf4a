"""Simulated video of small targets on sky, with the truth a detector or tracker is scored on.

One camera (1280 x 960 by default, the 7 mm lens on 3.75 um pixels, field of view kept
when the size changes) on a pan-tilt unit at the origin looks up at the sky; the frames
are drawn by :class:`ols_app.sim.render.Renderer`, so the sky gradient, drifting clouds,
optional terrain, PSF and sensor noise are the renderer's. The pan-tilt unit may pan and
tilt at constant rates, which moves the background; the homography between consecutive
frames (prev -> cur) is the rotation homography of the known joint angles. The unit has
no link offsets, so the camera only rotates and that homography is exact for everything
in view (distortion-free camera).

Targets are drawn as a uniform disc of ``diameter_px`` pixels (before the optics' blur),
blurred by the PSF, integrated over the pixels and smeared by its motion over the
exposure. Its contrast is set every frame so that

    CNR = |peak of the noise-free target signal| / sigma_noise

where sigma_noise is the per-pixel noise deviation of the 8-bit frame at the target's
background level (shot noise, read noise and rounding to whole DN:
``sqrt(bg / gain + read_noise^2 + 1/12)``). This is a PEAK contrast-to-noise ratio: a
2 px target at CNR 5 against a sky of ~146 DN (sigma ~2.45 DN) has a peak of ~12 DN.

``make_sequence`` renders one target's sequence eagerly (the vision contract);
:class:`SkyScene` renders any number of targets frame by frame (for long runs).
"""
from __future__ import annotations

import math
import numbers
from collections.abc import Iterator, Sequence as Seq
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ols_app.engine.camera_model import CameraModel
from ols_app.engine.kinematics import UnitGeometry, camera_pose, pixel_to_world_ray, world_to_pixel
from ols_app.engine.vision.egomotion import rotation_homography, warp_points
from ols_app.errors import ConfigError
from ols_app.sim.render import Clouds, Environment, Noise, Renderer, SceneObject

__all__ = ["TargetSpec", "TargetTruth", "Sequence", "SkyScene", "DiscTarget", "make_sequence",
           "sequence_camera", "T0"]

T0 = 1.7e9  # UTC s of frame 0
SENSOR_WIDTH_M = 1280 * 3.75e-6
FOCAL_LENGTH_M = 7e-3
FloatArray = NDArray[np.float64]
Box = tuple[float, float, float, float]


def sequence_camera(width: int = 1280, height: int = 960) -> CameraModel:
    """The sequences' pinhole camera: a 7 mm lens on a 4.8 mm wide sensor of ``width`` px."""
    return CameraModel.from_datasheet(width, height, SENSOR_WIDTH_M / width, FOCAL_LENGTH_M)


def _number(name: str, value: Any, lo: float | None = None, hi: float | None = None,
            lo_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite number, got {value!r}")
    v = float(value)
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise ConfigError(f"{name} must be {'>' if lo_open else '>='} {lo}, got {v!r}")
    if hi is not None and v > hi:
        raise ConfigError(f"{name} must be <= {hi}, got {v!r}")
    return v


def _int(name: str, value: Any, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < lo:
        raise ConfigError(f"{name} must be an integer >= {lo}, got {value!r}")
    return int(value)


def _pair(name: str, value: Any) -> tuple[float, float]:
    try:
        a, b = value
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be a pair of numbers, got {value!r}") from exc
    return _number(f"{name}[0]", a), _number(f"{name}[1]", b)


# ---------------------------------------------------------------------- targets
@dataclass(frozen=True)
class TargetSpec:
    """One simulated target.

    ``start_px`` its pixel (u, v) in frame 0; ``velocity_px`` its own motion in px/frame
    (an angular rate: the image motion it would have with the pan-tilt unit still);
    ``diameter_px`` the disc's diameter before the PSF blur; ``cnr`` its peak
    contrast-to-noise ratio (module docstring); ``polarity`` -1 darker than the sky
    (a drone against daylight), +1 brighter (thermal IR); ``range_m`` its distance;
    ``hidden`` (first, last) frames, inclusive, in which it is behind an opaque cloud or
    obstacle and not drawn.
    """

    start_px: tuple[float, float]
    velocity_px: tuple[float, float] = (0.8, -0.3)
    diameter_px: float = 3.0
    cnr: float = 5.0
    polarity: int = -1
    range_m: float = 1500.0
    hidden: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "start_px", _pair("start_px", self.start_px))
        set_(self, "velocity_px", _pair("velocity_px", self.velocity_px))
        set_(self, "diameter_px", _number("diameter_px", self.diameter_px, 0.0, 200.0, lo_open=True))
        set_(self, "cnr", _number("cnr", self.cnr, 0.0))
        if self.polarity not in (-1, 1):
            raise ConfigError(f"polarity must be -1 (dark) or +1 (bright), got {self.polarity!r}")
        set_(self, "range_m", _number("range_m", self.range_m, 1.0))
        if self.hidden is not None:
            try:
                first, last = self.hidden
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"hidden must be (first, last) frames, got {self.hidden!r}") from exc
            first, last = _int("hidden[0]", first, 0), _int("hidden[1]", last, 0)
            if last < first:
                raise ConfigError(f"hidden must have first <= last, got {self.hidden!r}")
            set_(self, "hidden", (first, last))


@dataclass(frozen=True, eq=False)
class DiscTarget(SceneObject):
    """A SceneObject the sequences' renderer draws as a PSF-blurred disc of ``diameter_px``
    whose peak is ``cnr`` noise deviations (sign of ``brightness``: its polarity)."""

    diameter_px: float = 2.0
    cnr: float = 5.0


@dataclass
class TargetTruth:
    """Where one target is: ``centres`` (n, 2) projected pixel of its centre in every frame
    (also when hidden), ``visible`` (n,) bool, ``boxes`` (x, y, w, h) of its disc
    (diameter_px square, corner convention) or None when hidden, ``noise_sigma`` (n,) the
    per-pixel noise deviation (DN) at it (NaN until the frame is rendered or when hidden),
    ``peak_dn`` (n,) its signed peak contrast (DN)."""

    spec: TargetSpec
    centres: FloatArray
    visible: NDArray[np.bool_]
    boxes: list[Box | None]
    positions: FloatArray  # (n, 3) ENU m
    noise_sigma: FloatArray
    peak_dn: FloatArray


class _DiscRenderer(Renderer):
    """The renderer, drawing DiscTargets with their contrast set from the local noise."""

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.last_sigma: dict[int, float] = {}
        self.last_peak: dict[int, float] = {}

    def _draw_object(self, o: SceneObject, rot: FloatArray, cam_pos: FloatArray, t: float,
                     exposure: float, boxes: list[Any]) -> None:
        if not isinstance(o, DiscTarget):
            super()._draw_object(o, rot, cam_pos, t, exposure, boxes)
            return
        rel = o.position - cam_pos
        rng = float(np.linalg.norm(rel))
        half_move = o.velocity * (exposure / 2.0)
        body = (np.array([o.position, o.position - half_move, o.position + half_move]) - cam_pos) @ rot
        if np.any(body[:, 0] <= 0.0):
            return
        uv = self.camera.ray_to_pixel(body)
        if not np.all(np.isfinite(uv)):
            return
        got = disc_patch(uv[0], o.diameter_px, self.psf_sigma, (uv[2] - uv[1]) / 2.0)
        patch, x0, y0 = got
        h, w = self._signal.shape
        cu = int(np.clip(round(uv[0][0]), 0, w - 1))
        cv_ = int(np.clip(round(uv[0][1]), 0, h - 1))
        bg = max(float(self._signal[cv_, cu]), 0.0)
        nz = self.noise
        var = nz.read_noise_dn**2 + 1.0 / 12.0 + (bg / nz.gain if nz.shot else 0.0)
        sigma = math.sqrt(var)
        peak = math.copysign(o.cnr * sigma, o.brightness)
        self.last_sigma[id(o)] = sigma
        self.last_peak[id(o)] = peak
        patch *= np.float32(peak)
        self._composite(patch, x0, y0, o, rng, rel / rng, cam_pos, boxes)


def disc_patch(centre: FloatArray, diameter: float, psf_sigma: float,
               streak: FloatArray | None = None) -> tuple[NDArray[np.float32], int, int]:
    """A uniform disc (diameter px) centred at ``centre`` (u, v), blurred by a Gaussian PSF
    (sigma px) and smeared along +-streak (px), integrated over pixels, normalised to a peak
    of 1: (patch, x0, y0) with pixel (x0, y0) its top-left. The disc's edge is
    anti-aliased on a 1/ss px grid, so its centroid is the centre to ~1e-3 px."""
    streak = np.zeros(2) if streak is None else np.asarray(streak, dtype=float)
    length = float(np.linalg.norm(streak))
    radius = diameter / 2.0
    half = int(math.ceil(radius + 4.0 * psf_sigma + length)) + 2
    x0 = int(math.floor(centre[0])) - half
    y0 = int(math.floor(centre[1])) - half
    size = 2 * half + 2
    ss = 8 if diameter < 6 else 4
    # sample j of the patch sits at pixel coordinate x0 + (j + 0.5) / ss - 0.5
    s = (np.arange(size * ss) + 0.5) / ss - 0.5
    n = 1 if length < 0.05 else min(32, int(math.ceil(2.0 * length / 0.25)) + 1)
    offsets = ((2.0 * np.arange(n) + 1.0) / n - 1.0) if n > 1 else np.zeros(1)
    cov = np.zeros((size * ss, size * ss), np.float32)
    for f in offsets:
        cu = centre[0] + f * streak[0] - x0
        cv_ = centre[1] + f * streak[1] - y0
        d = np.hypot(s[None, :] - cu, s[:, None] - cv_)
        cov += np.clip(0.5 + (radius - d) * ss, 0.0, 1.0).astype(np.float32)
    cov /= np.float32(len(offsets))
    if psf_sigma > 0.0:
        cov = cv2.GaussianBlur(cov, (0, 0), psf_sigma * ss, borderType=cv2.BORDER_CONSTANT)
    patch = cov.reshape(size, ss, size, ss).mean(axis=(1, 3))
    peak = float(patch.max())
    if peak > 0.0:
        patch /= np.float32(peak)
    return patch.astype(np.float32), x0, y0


# ---------------------------------------------------------------------- the scene
@dataclass
class Sequence:
    """A rendered sequence (the vision contract) and its truth.

    ``frames`` uint8 (H, W); ``boxes``/``centres``/``visible`` of the (first) target;
    ``homographies[k]`` maps frame k-1's pixels to frame k's (None for frame 0; identity
    when the unit is still); ``poses`` the 4x4 camera poses; ``pans``/``tilts`` the joint
    angles (rad); ``times`` UTC s; ``targets`` every target's truth; ``distractor`` the
    pixel (u, v) of frame 0 at the cloud edge the target crosses, when asked for.
    """

    frames: list[NDArray[np.uint8]]
    boxes: list[Box | None]
    centres: FloatArray
    visible: NDArray[np.bool_]
    homographies: list[FloatArray | None]
    camera: CameraModel
    poses: list[FloatArray]
    fps: float
    times: FloatArray
    pans: FloatArray
    tilts: FloatArray
    geometry: UnitGeometry
    targets: list[TargetTruth] = field(default_factory=list)
    distractor: tuple[float, float] | None = None

    def __len__(self) -> int:
        return len(self.frames)


class SkyScene:
    """Targets on sky seen by one panning camera, rendered frame by frame.

    ``pan_rate_px``/``tilt_rate_px`` turn the unit so that the background moves by about
    that many px per frame at the image centre (positive pan turns clockwise: the
    background moves left; positive tilt raises the view: it moves down). ``tilt`` is the
    elevation of the optical axis in frame 0 (rad); ``horizon`` adds a terrain skyline
    ``horizon_px`` px above the bottom edge of frame 0 (the unit then looks lower).
    ``background_scale``: the resolution the sky is rendered at, relative to the image
    (the renderer's default half resolution is cheap, enlarged bilinearly; 1.0 renders
    it at the camera's own, finer cloud texture included).
    """

    def __init__(
        self,
        targets: Seq[TargetSpec],
        n_frames: int = 60,
        width: int = 1280,
        height: int = 960,
        clouds: bool = True,
        cloud_cover: float = 0.45,
        cloud_drift: tuple[float, float] = (6.0, 2.0),
        pan_rate_px: float = 0.0,
        tilt_rate_px: float = 0.0,
        tilt: float = 0.35,
        horizon: bool = False,
        horizon_px: float = 200.0,
        fps: float = 30.0,
        seed: int = 0,
        noise: Noise | None = None,
        psf_sigma_px: float = 0.7,
        exposure_s: float = 0.01,
        background_scale: float = 0.5,
    ):
        self.n_frames = _int("n_frames", n_frames, 1)
        width, height = _int("width", width, 16), _int("height", height, 16)
        self.fps = _number("fps", fps, 0.0, lo_open=True)
        self.exposure_s = _number("exposure_s", exposure_s, 0.0, 1.0 / self.fps)
        self.seed = _int("seed", seed, 0)
        targets = list(targets)
        for i, spec in enumerate(targets):
            if not isinstance(spec, TargetSpec):
                raise ConfigError(f"targets[{i}] must be a TargetSpec, got {type(spec).__name__}")
        self.specs = targets
        cam = sequence_camera(width, height)
        self.camera = cam
        self.geometry = UnitGeometry(position=np.array([0.0, 0.0, 2.0]), heading=0.0)
        tilt = _number("tilt", tilt, -1.5, 1.5)
        pan_rate = _number("pan_rate_px", pan_rate_px) / (cam.fx * max(math.cos(tilt), 0.05))
        tilt_rate = _number("tilt_rate_px", tilt_rate_px) / cam.fy
        az = el = None
        if horizon:
            # a gently rolling skyline; the view is lowered so it crosses frame 0 at
            # horizon_px above the bottom edge
            horizon_px = _number("horizon_px", horizon_px, 0.0, float(height))
            az = np.radians(np.arange(0.0, 360.0, 3.0))
            rng = np.random.default_rng([self.seed, 0x407])
            el = 0.012 + 0.006 * np.sin(3 * az + rng.uniform(0, 6.3)) + 0.003 * np.sin(17 * az + rng.uniform(0, 6.3))
            tilt = 0.012 + (height - horizon_px - cam.cy) / cam.fy
        clouds_obj = None
        if clouds:
            clouds_obj = Clouds(cover=_number("cloud_cover", cloud_cover, 0.0, 1.0),
                                drift=cloud_drift, seed=self.seed)
        self.environment = Environment(clouds=clouds_obj, horizon_azimuths=az, horizon_elevations=el,
                                       seed=self.seed)
        self.noise = Noise(seed=self.seed) if noise is None else noise
        self.renderer = _DiscRenderer(cam, self.environment, self.noise, psf_sigma_px=psf_sigma_px,
                                      background_scale=background_scale)
        k = np.arange(self.n_frames)
        self.pans = k * pan_rate
        self.tilts = tilt + k * tilt_rate
        self.times = T0 + k / self.fps
        self.poses = [camera_pose(self.geometry, p, t) for p, t in zip(self.pans, self.tilts)]
        self.homographies: list[FloatArray | None] = [None] + [
            rotation_homography(cam, self.poses[i - 1], self.poses[i]) for i in range(1, self.n_frames)]
        self.truths = [self._truth(spec) for spec in targets]

    def _truth(self, spec: TargetSpec) -> TargetTruth:
        geom, cam = self.geometry, self.camera
        n = self.n_frames
        # the target's direction turns at a constant angular rate, so that with the unit
        # still it moves velocity_px per frame at its start
        origin, d0 = pixel_to_world_ray(geom, cam, self.pans[0], self.tilts[0], np.asarray(spec.start_px))
        _, d1 = pixel_to_world_ray(geom, cam, self.pans[0], self.tilts[0],
                                   np.asarray(spec.start_px) + spec.velocity_px)
        axis = np.cross(d0, d1)
        ang = math.atan2(float(np.linalg.norm(axis)), float(d0 @ d1))
        k = np.arange(n, dtype=float)
        if ang > 0.0:
            axis = axis / np.linalg.norm(axis)
            a = k[:, None] * ang
            dirs = (d0 * np.cos(a) + np.cross(axis, d0) * np.sin(a) + axis * (axis @ d0) * (1 - np.cos(a)))
        else:
            dirs = np.repeat(d0[None, :], n, axis=0)
        positions = origin + spec.range_m * dirs
        centres = np.array([world_to_pixel(geom, cam, self.pans[i], self.tilts[i], positions[i])
                            for i in range(n)])
        visible = np.ones(n, bool)
        if spec.hidden is not None:
            visible[spec.hidden[0]:spec.hidden[1] + 1] = False
        d = spec.diameter_px
        boxes: list[Box | None] = [
            (float(c[0] - d / 2), float(c[1] - d / 2), float(d), float(d)) if vis else None
            for c, vis in zip(centres, visible)]
        return TargetTruth(spec, centres, visible, boxes, positions,
                           np.full(n, np.nan), np.full(n, np.nan))

    def _objects(self, k: int) -> list[DiscTarget]:
        objs = []
        for i, (spec, truth) in enumerate(zip(self.specs, self.truths)):
            if not truth.visible[k]:
                continue
            p = truth.positions
            j0, j1 = max(k - 1, 0), min(k + 1, self.n_frames - 1)
            vel = (p[j1] - p[j0]) / max(j1 - j0, 1) * self.fps if self.n_frames > 1 else np.zeros(3)
            size_m = spec.diameter_px * spec.range_m / self.camera.fx
            objs.append(DiscTarget(p[k], size_m, float(spec.polarity), "drone", velocity=vel, id=i,
                                   diameter_px=spec.diameter_px, cnr=spec.cnr))
        return objs

    def render(self, k: int) -> NDArray[np.uint8]:
        """Frame k (uint8); records the targets' noise deviation and peak contrast."""
        if isinstance(k, bool) or not isinstance(k, numbers.Integral) or not 0 <= k < self.n_frames:
            raise ConfigError(f"frame index must be an integer in [0, {self.n_frames}), got {k!r}")
        objs = self._objects(int(k))
        r = self.renderer
        r.last_sigma.clear()
        r.last_peak.clear()
        img = r.render(self.poses[k], float(self.times[k]), objs, exposure_s=self.exposure_s,
                       frame_index=int(k))
        for o in objs:
            truth = self.truths[int(o.id)]
            truth.noise_sigma[k] = r.last_sigma.get(id(o), np.nan)
            truth.peak_dn[k] = r.last_peak.get(id(o), np.nan)
        return img

    def frames(self) -> Iterator[NDArray[np.uint8]]:
        """Every frame in order."""
        for k in range(self.n_frames):
            yield self.render(k)

    def sequence(self, distractor: tuple[float, float] | None = None) -> Sequence:
        """All frames rendered, with the truth (the first target's in boxes/centres)."""
        frames = list(self.frames())
        first = self.truths[0] if self.truths else None
        n = self.n_frames
        return Sequence(
            frames=frames,
            boxes=list(first.boxes) if first else [None] * n,
            centres=first.centres.copy() if first else np.full((n, 2), np.nan),
            visible=first.visible.copy() if first else np.zeros(n, bool),
            homographies=list(self.homographies),
            camera=self.camera,
            poses=list(self.poses),
            fps=self.fps,
            times=self.times.copy(),
            pans=self.pans.copy(),
            tilts=self.tilts.copy(),
            geometry=self.geometry,
            targets=self.truths,
            distractor=distractor,
        )

    def background(self, k: int) -> NDArray[np.float32]:
        """Noise-free background of frame k (float32 DN, full resolution, no targets)."""
        r = self.renderer
        pose = self.poses[k]
        bg = r.background.render(pose[:3, :3], pose[:3, 3], float(self.times[k]))
        if bg.shape != (self.camera.height, self.camera.width):
            bg = cv2.resize(bg, (self.camera.width, self.camera.height), interpolation=cv2.INTER_LINEAR)
        return bg.copy()


def _cloud_edge(scene: SkyScene, k: int, region: tuple[int, int, int, int]) -> tuple[float, float]:
    """The pixel of frame k with the strongest cloud-edge gradient inside region (x0, y0, x1, y1)."""
    bg = scene.background(k)
    smooth = cv2.GaussianBlur(bg, (0, 0), 1.5)
    gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3)
    mag = cv2.magnitude(gx, gy)
    x0, y0, x1, y1 = region
    sub = mag[y0:y1, x0:x1]
    v, u = np.unravel_index(int(np.argmax(sub)), sub.shape)
    return float(u + x0), float(v + y0)


def make_sequence(
    n_frames: int = 60,
    width: int = 1280,
    height: int = 960,
    target_px: float = 3.0,
    cnr: float = 5.0,
    clouds: bool = True,
    pan_rate_px: float = 0.0,
    occlusion: tuple[int, int] | None = None,
    cloud_edge_distractor: bool = False,
    seed: int = 0,
    velocity_px: tuple[float, float] = (0.8, -0.3),
    start_px: tuple[float, float] | None = None,
    polarity: int = -1,
    tilt_rate_px: float = 0.0,
    cloud_cover: float = 0.45,
    horizon: bool = False,
    fps: float = 30.0,
) -> Sequence:
    """One target of ``target_px`` diameter at peak contrast-to-noise ``cnr`` on sky.

    It starts at ``start_px`` (default: a seed-dependent pixel in the central part of the
    frame, placed so that it stays in view) and moves ``velocity_px`` per frame on its own;
    ``pan_rate_px`` moves the background (unit panning), ``occlusion`` (first, last) hides
    it. With ``cloud_edge_distractor`` its path crosses the strongest cloud edge found in
    the middle of the frame halfway through the sequence (``Sequence.distractor`` gives
    that edge's pixel in frame 0; the cloud cover is raised to at least 0.5).
    """
    n_frames = _int("n_frames", n_frames, 1)
    vel = _pair("velocity_px", velocity_px)
    if start_px is None:
        rng = np.random.default_rng([int(seed), 0x5EC])
        # keep the whole path inside the middle of the frame, background motion included
        du = (vel[0] - pan_rate_px) * (n_frames - 1)
        dv = (vel[1] + tilt_rate_px) * (n_frames - 1)
        lo_u, hi_u = 0.25 * width - min(du, 0.0), 0.75 * width - max(du, 0.0)
        lo_v, hi_v = 0.25 * height - min(dv, 0.0), 0.75 * height - max(dv, 0.0)
        u = rng.uniform(lo_u, hi_u) if hi_u > lo_u else width / 2 - du / 2
        v = rng.uniform(lo_v, hi_v) if hi_v > lo_v else height / 2 - dv / 2
        if horizon:
            v = min(v, height - 260.0)
        start = (float(u), float(v))
    else:
        start = _pair("start_px", start_px)
    cover = max(cloud_cover, 0.5) if cloud_edge_distractor else cloud_cover
    kwargs = dict(n_frames=n_frames, width=width, height=height, clouds=clouds or cloud_edge_distractor,
                  cloud_cover=cover, pan_rate_px=pan_rate_px, tilt_rate_px=tilt_rate_px,
                  horizon=horizon, fps=fps, seed=seed)
    spec = TargetSpec(start, vel, target_px, cnr, polarity, hidden=occlusion)
    distractor = None
    if cloud_edge_distractor:
        probe = SkyScene([spec], **kwargs)
        mid = n_frames // 2
        # the edge in the middle of frame `mid`, the target placed to reach it then
        edge = _cloud_edge(probe, mid, (width // 4, height // 4, 3 * width // 4, 3 * height // 4))
        h_mid = np.eye(3)
        for h in probe.homographies[1:mid + 1]:
            h_mid = h @ h_mid  # frame 0 -> frame mid
        edge0 = warp_points(np.linalg.inv(h_mid), np.array(edge))
        start = (float(edge0[0] - vel[0] * mid), float(edge0[1] - vel[1] * mid))
        spec = TargetSpec(start, vel, target_px, cnr, polarity, hidden=occlusion)
        distractor = (float(edge0[0]), float(edge0[1]))
    return SkyScene([spec], **kwargs).sequence(distractor=distractor)
