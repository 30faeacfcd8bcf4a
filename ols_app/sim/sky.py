"""Background of a rendered sky-camera view: sky gradient, sun glow, drifting clouds, terrain.

Everything here is computed from the world direction of each pixel's ray. The directions
are evaluated on a coarse grid of nodes (every few pixels, one node beyond each image
edge) and the derived fields (sky brightness, cloud-layer and terrain texture
coordinates, distance above the skyline) are interpolated to pixels with
``cv2.warpAffine``; the textures are periodic fractal-noise tiles sampled with
``cv2.remap``.

- Sky: brighter toward the horizon, with a glow round the sun; the solar disc saturates
  and its glare is dimmed by a cloud in front of it.
- Clouds: a horizontal layer at ``Clouds.altitude`` drifting with time, fading with
  distance into the haze; far off, where a pixel spans many texels of the layer, drawn
  from the texture blurred to match (point samples there alias into crawling specks).
- Terrain: below the skyline (``Environment.horizon_*``), textured as ground receding
  in perspective to the skyline, hazier close to it.

Brightness is in DN of an 8-bit image (0..255, float). Angles are radians, lengths metres,
directions are world ENU.
"""
from __future__ import annotations

import functools
import math
import numbers
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from ols_app.engine.camera_model import CameraModel
from ols_app.errors import ConfigError, GeometryError

F32 = NDArray[np.float32]

#: Side of the periodic texture tiles (texels, a power of two so wrapping is a bit mask).
TILE = 1024
_TILE_MASK = TILE - 1
# cv2.remap works on int16 texel coordinates: keep every coordinate inside this.
_MAX_TEXEL = 30000.0
SUN_RADIUS = 4.65e-3  # angular radius of the solar disc, rad
# Glare round the sun (lens flare): DN at the disc's edge, its angular fall-off (a core
# and a halo five times wider) and how far out it is drawn (rad); the disc itself
# saturates. Clouds and terrain before the sun hide the disc and dim the glare.
SUN_GLARE_DN = 300.0
SUN_GLARE_WIDTH = 0.01
SUN_GLARE_REACH = 0.2
# Look of the clouds: spectral slope of the fractal field, how fast a cloud edge turns
# opaque (fraction of the depth range), how thick cores darken, and the relief's DN.
CLOUD_BETA = 2.8
CLOUD_EDGE = 0.2
CLOUD_SHADE_POW = 0.7
CLOUD_RELIEF = 18.0
# Terrain is textured as ground seen from this height (m) receding to the skyline, in
# texels of this size (m); rays closer to the skyline than TERRAIN_MIN_DEPRESSION (rad)
# sample the ground at its farthest.
TERRAIN_EYE_HEIGHT = 20.0
TERRAIN_TEXEL = 0.6
TERRAIN_MIN_DEPRESSION = 0.003


# ---------------------------------------------------------------------- validation helpers
def checked_number(name: str, value: Any, lo: float | None = None, hi: float | None = None,
                   lo_open: bool = False) -> float:
    """``value`` as a float, else ConfigError naming ``name`` and the range expected."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite number, got {value!r}")
    value = float(value)
    if lo is not None and (value < lo or (lo_open and value == lo)):
        raise ConfigError(f"{name} must be {'>' if lo_open else '>='} {lo}, got {value!r}")
    if hi is not None and value > hi:
        raise ConfigError(f"{name} must be <= {hi}, got {value!r}")
    return value


def checked_vector(name: str, value: Any, size: int) -> NDArray[np.float64]:
    """``value`` as a finite read-only float vector of ``size``, else GeometryError naming ``name``."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"{name} must be a {size}-vector of numbers, got {value!r}") from exc
    if arr.shape != (size,):
        raise GeometryError(f"{name} must have shape ({size},), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"{name} must be finite, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


def _seed(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise ConfigError(f"{name} must be a non-negative integer, got {value!r}")
    return int(value)


# ---------------------------------------------------------------------- scene description
@dataclass(frozen=True)
class Clouds:
    """A horizontal cloud layer.

    ``cover`` is the fraction of the layer that is cloud (0 clear .. 1 overcast);
    ``altitude`` the layer's height (world ENU z, m); ``drift`` its horizontal velocity
    (east, north) m/s; ``scale`` the typical size of a cloud (m); ``seed`` picks the
    pattern. ``brightness`` is the DN of a thin sunlit cloud, ``shade`` how much darker
    its thickest parts are; ``visibility`` (m) is the haze distance over which distant
    clouds fade into the sky.
    """

    cover: float = 0.4
    altitude: float = 1500.0
    drift: tuple[float, float] = (6.0, 2.0)
    seed: int = 0
    scale: float = 900.0
    brightness: float = 238.0
    shade: float = 80.0
    visibility: float = 25000.0

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "cover", checked_number("clouds.cover", self.cover, 0.0, 1.0))
        set_(self, "altitude", checked_number("clouds.altitude", self.altitude))
        set_(self, "drift", tuple(checked_vector("clouds.drift", self.drift, 2).tolist()))
        set_(self, "seed", _seed("clouds.seed", self.seed))
        set_(self, "scale", checked_number("clouds.scale", self.scale, 0.0, lo_open=True))
        set_(self, "brightness", checked_number("clouds.brightness", self.brightness, 0.0, 255.0))
        set_(self, "shade", checked_number("clouds.shade", self.shade, 0.0, 255.0))
        set_(self, "visibility", checked_number("clouds.visibility", self.visibility, 0.0, lo_open=True))


@dataclass(frozen=True, eq=False)
class Box:
    """A building: an upright box that hides what is behind it.

    ``centre`` is the box's geometric centre (ENU, m; its base is at ``centre[2] - h/2``),
    ``size`` = (w, d, h) its extent along its own x (width), y (depth) and up axes (m),
    ``yaw`` the right-handed rotation about Up of its x axis from East (rad, REP-103),
    ``brightness`` the DN of its walls (the roof and the faces toward the sun are lighter).
    """

    centre: ArrayLike
    size: ArrayLike
    yaw: float = 0.0
    brightness: float = 60.0

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "centre", checked_vector("box.centre", self.centre, 3))
        size = checked_vector("box.size", self.size, 3)
        if np.any(size <= 0.0):
            raise GeometryError(f"box.size (w, d, h) must be positive metres, got {size.tolist()}")
        set_(self, "size", size)
        yaw = self.yaw
        if isinstance(yaw, bool) or not isinstance(yaw, numbers.Real) or not math.isfinite(yaw):
            raise GeometryError(f"box.yaw must be a finite angle (rad), got {yaw!r}")
        set_(self, "yaw", float(yaw))
        set_(self, "brightness", checked_number("box.brightness", self.brightness, 0.0, 255.0))

    @property
    def axes(self) -> NDArray[np.float64]:
        """Rows: the box's x, y, z unit axes in world."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])

    def corners(self) -> NDArray[np.float64]:
        """The 8 corners (8,3) in world, index bits (x, y, z) = (i & 1, i >> 1 & 1, i >> 2)."""
        half = self.size / 2.0
        signs = np.array([[(i & 1) * 2 - 1, (i >> 1 & 1) * 2 - 1, (i >> 2) * 2 - 1] for i in range(8)])
        return self.centre + (signs * half) @ self.axes

    def entry_distance(self, origin: ArrayLike, direction: ArrayLike) -> float:
        """Distance (m) along a unit ray at which it enters the box; inf when it misses."""
        o = (np.asarray(origin, float) - self.centre) @ self.axes.T
        d = np.asarray(direction, float) @ self.axes.T
        half = self.size / 2.0
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-half - o) / d
            t2 = (half - o) / d
        lo = np.where(d == 0.0, np.where(np.abs(o) <= half, -np.inf, np.inf), np.minimum(t1, t2))
        hi = np.where(d == 0.0, np.where(np.abs(o) <= half, np.inf, -np.inf), np.maximum(t1, t2))
        near, far = float(np.max(lo)), float(np.min(hi))
        if near > far or far < 0.0:
            return math.inf
        return max(near, 0.0)

    def nearest_distance(self, point: ArrayLike) -> float:
        """Distance (m) from a point to the closest point of the box (0 inside)."""
        o = (np.asarray(point, float) - self.centre) @ self.axes.T
        return float(np.linalg.norm(np.maximum(np.abs(o) - self.size / 2.0, 0.0)))


@dataclass(frozen=True, eq=False)
class Environment:
    """What the camera sees behind the targets.

    Sky: ``sky_zenith`` and ``sky_horizon`` DN (a clear sky is brighter near the horizon);
    ``sun_direction`` a world unit vector toward the sun (None: no sun glow), with
    ``sun_glow`` DN of added brightness close to it. ``clouds`` a cloud layer or None.
    Terrain: the skyline as ``horizon_azimuths`` (rad, clockwise from north) and
    ``horizon_elevations`` (rad) seen from the station (linearly interpolated, periodic;
    None: a flat horizon at elevation 0); below it ground of brightness ``ground`` DN,
    textured (pattern from ``seed``). ``horizon_range`` (m), when given, is how far the
    skyline terrain is: targets farther than that and below the skyline are hidden
    (None: targets are always in front of the terrain). ``buildings`` are boxes.
    """

    sky_zenith: float = 125.0
    sky_horizon: float = 200.0
    sun_direction: ArrayLike | None = None
    sun_glow: float = 45.0
    clouds: Clouds | None = field(default_factory=Clouds)
    horizon_azimuths: ArrayLike | None = None
    horizon_elevations: ArrayLike | None = None
    horizon_range: float | None = None
    ground: float = 80.0
    buildings: tuple[Box, ...] = ()
    seed: int = 0

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "sky_zenith", checked_number("sky_zenith", self.sky_zenith, 0.0, 255.0))
        set_(self, "sky_horizon", checked_number("sky_horizon", self.sky_horizon, 0.0, 255.0))
        set_(self, "sun_glow", checked_number("sun_glow", self.sun_glow, 0.0, 255.0))
        set_(self, "ground", checked_number("ground", self.ground, 0.0, 255.0))
        set_(self, "seed", _seed("seed", self.seed))
        if self.sun_direction is not None:
            sun = checked_vector("sun_direction", self.sun_direction, 3)
            norm = float(np.linalg.norm(sun))
            if norm == 0.0:
                raise GeometryError("sun_direction must be a non-zero vector toward the sun")
            sun = sun / norm
            sun.setflags(write=False)
            set_(self, "sun_direction", sun)
        if self.clouds is not None and not isinstance(self.clouds, Clouds):
            raise ConfigError(f"clouds must be a Clouds or None, got {type(self.clouds).__name__}")
        if (self.horizon_azimuths is None) != (self.horizon_elevations is None):
            raise GeometryError("horizon_azimuths and horizon_elevations must be given together")
        if self.horizon_azimuths is not None:
            az = np.array(self.horizon_azimuths, dtype=float).ravel()
            el = np.array(self.horizon_elevations, dtype=float).ravel()
            if az.size == 0 or az.size != el.size:
                raise GeometryError(
                    f"horizon_azimuths and horizon_elevations must be non-empty and of equal length, "
                    f"got {az.size} and {el.size}"
                )
            if not (np.all(np.isfinite(az)) and np.all(np.isfinite(el))):
                raise GeometryError("horizon profile must be finite (rad)")
            if np.any(np.abs(el) >= math.pi / 2):
                raise GeometryError("horizon_elevations must lie within (-pi/2, pi/2) rad")
            order = np.argsort(np.mod(az, 2 * math.pi))
            az, el = np.mod(az, 2 * math.pi)[order], el[order]
            az.setflags(write=False)
            el.setflags(write=False)
            set_(self, "horizon_azimuths", az)
            set_(self, "horizon_elevations", el)
        if self.horizon_range is not None:
            set_(self, "horizon_range", checked_number("horizon_range", self.horizon_range, 0.0, lo_open=True))
        boxes = tuple(self.buildings)
        for i, b in enumerate(boxes):
            if not isinstance(b, Box):
                raise ConfigError(f"buildings[{i}] must be a Box, got {type(b).__name__}")
        set_(self, "buildings", boxes)

    def horizon_elevation(self, azimuth: ArrayLike) -> NDArray[np.float64]:
        """Elevation (rad) of the skyline at azimuths (rad)."""
        az = np.asarray(azimuth, dtype=float)
        if self.horizon_azimuths is None:
            return np.zeros_like(az)
        return np.interp(np.mod(az, 2 * math.pi), self.horizon_azimuths, self.horizon_elevations,
                         period=2 * math.pi)

    def sky_brightness(self, elevation: ArrayLike) -> NDArray[np.float64]:
        """Clear-sky brightness (DN) at elevations (rad): horizon value at and below 0."""
        el = np.maximum(np.asarray(elevation, dtype=float), 0.0)
        return self.sky_zenith + (self.sky_horizon - self.sky_zenith) * np.exp(-el / 0.28)


# ---------------------------------------------------------------------- textures
def fractal_tile(n: int, beta: float, seed: int, smallest: float = 2.0) -> NDArray[np.float64]:
    """Periodic (n, n) fractal noise, zero mean and unit deviation.

    White noise shaped in the Fourier domain to a power spectrum ~ f^-beta, with features
    smaller than ``smallest`` texels removed; periodic in both axes by construction.
    """
    rng = np.random.default_rng(seed)
    spec = np.fft.rfft2(rng.standard_normal((n, n)))
    fy = np.fft.fftfreq(n)[:, None]
    fx = np.fft.rfftfreq(n)[None, :]
    f = np.hypot(fx, fy)
    f[0, 0] = 1.0
    amp = f ** (-beta / 2.0) * np.exp(-((f * smallest) ** 2) * 4.0)
    amp[0, 0] = 0.0
    tile = np.fft.irfft2(spec * amp, s=(n, n))
    return (tile - tile.mean()) / tile.std()


def _periodic_blur(field: NDArray[np.float64], sigma: float) -> NDArray[np.float64]:
    """Gaussian blur (sigma texels) of a periodic tile, wrapping round its edges."""
    fy = np.fft.fftfreq(field.shape[0])[:, None]
    fx = np.fft.rfftfreq(field.shape[1])[None, :]
    gain = np.exp(-2.0 * (math.pi * sigma) ** 2 * (fx**2 + fy**2))
    return np.fft.irfft2(np.fft.rfft2(field) * gain, s=field.shape)


@functools.lru_cache(maxsize=8)
def cloud_texture(clouds: Clouds) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """Cloud tile and its opacity table.

    Returns a (TILE, TILE, 2) uint8 tile: cloud depth q (0 clear .. 255 thickest) and
    cloud brightness (DN: thin edges bright, thick cores greyer, relief lit from one side),
    and the 256-entry float32 table of opacity (0..1) indexed by q. Cached and read-only:
    renderers share them.
    """
    noise = fractal_tile(TILE, CLOUD_BETA, clouds.seed, smallest=2.0)
    # Cover is the fraction of the tile that is cloud: threshold at that quantile.
    thr = float(np.quantile(noise, 1.0 - clouds.cover)) if clouds.cover < 1.0 else float(noise.min()) - 1.0
    depth = np.clip((noise - thr) / 2.0, 0.0, 1.0)
    # Relief: the slope of the (smoothed) field toward the light brightens one flank.
    smooth = _periodic_blur(noise, 6.0)
    slope = (np.roll(smooth, -3, axis=1) - np.roll(smooth, 3, axis=1)
             + np.roll(smooth, -3, axis=0) - np.roll(smooth, 3, axis=0)) / 12.0
    bright = clouds.brightness - clouds.shade * depth**CLOUD_SHADE_POW + CLOUD_RELIEF * np.tanh(slope * 8.0)
    tile = np.empty((TILE, TILE, 2), np.uint8)
    tile[..., 0] = np.round(depth * 255.0)
    tile[..., 1] = np.round(np.clip(bright, 0.0, 255.0))
    q = np.arange(256) / 255.0
    opacity = (np.clip(q / CLOUD_EDGE, 0.0, 1.0) ** 0.7).astype(np.float32)
    tile.setflags(write=False)
    opacity.setflags(write=False)
    return tile, opacity


@functools.lru_cache(maxsize=8)
def terrain_texture(ground: float, seed: int) -> NDArray[np.uint8]:
    """(TILE, TILE) uint8 ground brightness (DN): a patchwork of fields of different tone
    with sharp borders, darker woods and a fine grain, around ``ground``. Cached and
    read-only."""
    rng = np.random.default_rng(seed + 7919)
    # fields: a smooth field cut into bands; each band gets its own tone
    bands = np.floor(fractal_tile(TILE, 3.4, seed + 1, smallest=2.0) * 2.2).astype(int)
    tones = rng.uniform(0.75, 1.3, bands.max() - bands.min() + 1)
    fields = tones[bands - bands.min()]
    woods = np.clip((fractal_tile(TILE, 2.6, seed + 2, smallest=2.0) - 1.0) * 3.0, 0.0, 1.0)
    fine = fractal_tile(TILE, 1.2, seed + 3, smallest=1.5)
    value = ground * (fields * (1.0 - 0.45 * woods) + 0.07 * fine)
    tile = np.round(np.clip(value, 0.0, 255.0)).astype(np.uint8)
    tile.setflags(write=False)
    return tile


#: Blur (texels, Gaussian sigma) of the cloud tile's levels: far clouds are drawn from
#: the level their pixel's footprint on the layer calls for.
CLOUD_LEVEL_SIGMAS = (0.0, 1.0, 2.0, 4.0, 8.0, 16.0)


@functools.lru_cache(maxsize=8)
def cloud_levels(clouds: Clouds) -> tuple[NDArray[np.uint8], ...]:
    """The cloud tile (:func:`cloud_texture`) blurred by each of CLOUD_LEVEL_SIGMAS
    (wrapping round the tile), the first one itself. Cached and read-only."""
    tile, _ = cloud_texture(clouds)
    out = [tile]
    for sigma in CLOUD_LEVEL_SIGMAS[1:]:
        level = np.empty_like(tile)
        for c in range(2):
            level[..., c] = np.round(np.clip(_periodic_blur(tile[..., c].astype(np.float64), sigma), 0.0, 255.0))
        level.setflags(write=False)
        out.append(level)
    return tuple(out)


def _level_of(footprint: NDArray[np.floating]) -> NDArray[np.float64]:
    """Fractional cloud level for a pixel footprint (texels across, the larger of its
    two directions). A pixel averages over its footprint, a blur of about 0.3 of its
    width; the level's blur is half that (level 1, 1 texel, at a footprint of 6.7
    texels; 2 at 13; ...; the footprint is long in depth and narrow across, and a full
    blur of the long side smooths the far clouds more than a camera does), and below
    3.3 texels the tile is sampled as it is. That leaves the near clouds as they were
    and takes the specks out where the footprint grows large, near the horizon."""
    sigma = 0.3 * np.asarray(footprint, dtype=float)
    lv = np.log2(np.maximum(sigma, 1e-9))  # sigma 2 -> level 1 (blur 1), 4 -> 2 (blur 2) ...
    return np.clip(lv, 0.0, len(CLOUD_LEVEL_SIGMAS) - 1.0)


def _wrapped_maps(coords: F32) -> tuple[NDArray[np.int16], NDArray[np.uint16]]:
    """Texel coordinates (H, W, 2) -> cv2 fixed-point remap maps wrapped into one tile.

    Converting first and masking the integer part keeps cv2.remap on its fast in-range
    path (out-of-range coordinates take its slow border path).
    """
    m1, m2 = cv2.convertMaps(coords, None, cv2.CV_16SC2)
    np.bitwise_and(m1, _TILE_MASK, out=m1)
    return m1, m2


# ---------------------------------------------------------------------- the background
class Background:
    """Renders the background (float32 DN) of one camera for a pose and a time.

    ``camera`` is the model of the image to produce (already scaled to the background's
    resolution); ``step`` the spacing of the coarse ray grid in pixels.
    """

    def __init__(self, camera: CameraModel, environment: Environment, step: int = 8):
        if not isinstance(environment, Environment):
            raise ConfigError(f"environment must be an Environment, got {type(environment).__name__}")
        self.camera = camera
        self.env = environment
        self.step = int(step)
        w, h, s = camera.width, camera.height, self.step
        self.nx = math.ceil((w - 1) / s) + 3  # one node left of x = 0, one right of x = w-1
        self.ny = math.ceil((h - 1) / s) + 3
        u = -s + s * np.arange(self.nx, dtype=float)
        v = -s + s * np.arange(self.ny, dtype=float)
        uv = np.stack(np.meshgrid(u, v), axis=-1)
        rays = camera.pixel_to_ray(uv)
        bad = ~np.all(np.isfinite(rays), axis=-1)
        if np.any(bad):  # beyond the fold of the distortion model: pinhole rays there
            m = (uv[bad] - (camera.cx, camera.cy)) / (camera.fx, camera.fy)
            r = np.stack([np.ones(len(m)), -m[:, 0], -m[:, 1]], axis=-1)
            rays[bad] = r / np.linalg.norm(r, axis=-1, keepdims=True)
        self.rays = rays  # body frame, (ny, nx, 3)
        # Half-widths (tan) of a frustum a little wider than the image: beyond it the
        # distortion polynomial may fold far directions back into the image.
        self.tan_y = float(np.max(np.abs(rays[..., 1] / rays[..., 0]))) * 1.05
        self.tan_z = float(np.max(np.abs(rays[..., 2] / rays[..., 0]))) * 1.05
        # warpAffine with WARP_INVERSE_MAP: pixel x samples node coordinate x / s + 1.
        self._node_map = np.array([[1.0 / s, 0.0, 1.0], [0.0, 1.0 / s, 1.0]])
        self._px_per_rad = camera.fy
        self.cloud_tex = None if environment.clouds is None or environment.clouds.cover == 0.0 \
            else cloud_texture(environment.clouds)
        self.terrain_tex = terrain_texture(environment.ground, environment.seed)
        self.out = np.empty((h, w), np.float32)
        self.ground_alpha = np.zeros((h, w), np.float32)
        self.has_ground = False

    # -- helpers
    def _warp(self, nodes: NDArray[np.floating], box: tuple[int, int, int, int]) -> F32:
        """Coarse node fields (ny, nx[, c]) -> pixels of box (x0, y0, x1, y1), float32."""
        x0, y0, x1, y1 = box
        m = self._node_map.copy()
        m[0, 2] += x0 / self.step
        m[1, 2] += y0 / self.step
        return cv2.warpAffine(
            np.ascontiguousarray(nodes, dtype=np.float32), m, (x1 - x0, y1 - y0),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE,
        )

    def _box(self, mask: NDArray[np.bool_]) -> tuple[int, int, int, int] | None:
        """Pixel box covering the coarse cells that touch any True node (None if none)."""
        if not mask.any():
            return None
        rows, cols = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
        s = self.step
        x0 = max(0, (cols[0] - 2) * s)
        x1 = min(self.camera.width, cols[-1] * s)
        y0 = max(0, (rows[0] - 2) * s)
        y1 = min(self.camera.height, rows[-1] * s)
        if x1 <= x0 or y1 <= y0:
            return None
        return int(x0), int(y0), int(x1), int(y1)

    # -- the frame
    def render(self, rotation: NDArray[np.float64], position: NDArray[np.float64], t: float) -> F32:
        """Background (H, W) float32 DN for a camera rotation (body->world 3x3) and
        position (ENU m) at time t (s). Also sets ``ground_alpha`` (1 = terrain) and
        ``has_ground``. The returned array is reused by the next call."""
        env, cam = self.env, self.camera
        d = self.rays @ rotation.T  # world directions at the nodes
        el = np.arcsin(np.clip(d[..., 2], -1.0, 1.0))
        az = np.arctan2(d[..., 0], d[..., 1])
        sky = env.sky_brightness(el)
        if env.sun_direction is not None:
            ang = np.arccos(np.clip(d @ env.sun_direction, -1.0, 1.0))
            sky = sky + env.sun_glow * (0.65 * np.exp(-ang / 0.07) + 0.35 * np.exp(-ang / 0.6))
        out = self.out
        cv2.warpAffine(sky.astype(np.float32), self._node_map, (cam.width, cam.height), dst=out,
                       flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)

        sun_px = self._sun_pixel(rotation)
        if sun_px is not None:
            self._sun(sun_px, disc=True)
        if self.cloud_tex is not None:
            self._clouds(d, position, t)

        margin = (el - env.horizon_elevation(az)) * self._px_per_rad  # px above the skyline
        self.has_ground = False
        gbox = self._box(margin < 1.0 + 1.5 * self.step)
        if gbox is not None:
            self._terrain(d, az, el, margin, gbox)
        if sun_px is not None:  # glare arises in the lens: over everything, if the sun shines
            sun = env.sun_direction
            assert sun is not None
            shining = 1.0 - self.cloud_opacity(sun, position, t)
            if math.asin(float(sun[2])) < float(env.horizon_elevation(math.atan2(sun[0], sun[1]))):
                shining = 0.0
            if shining > 0.0:
                self._sun(sun_px, disc=False, gain=shining)
        return out

    def cloud_opacity(self, direction: ArrayLike, position: ArrayLike, t: float) -> float:
        """Opacity (0..1) of the cloud layer along one world direction from position at t."""
        if self.cloud_tex is None:
            return 0.0
        d = np.asarray(direction, dtype=float)[None, :]
        alpha, cu, cv_ = self._layer(d, np.asarray(position, dtype=float), t)
        if alpha[0] <= 0.0:
            return 0.0
        q = self.cloud_tex[0][int(math.floor(cv_[0])) & _TILE_MASK, int(math.floor(cu[0])) & _TILE_MASK, 0]
        return float(alpha[0] * self.cloud_tex[1][q])

    def _sun_pixel(self, rotation: NDArray[np.float64]) -> tuple[float, float] | None:
        """Pixel of the sun when it is in front of the camera and its glare reaches the image."""
        env, cam = self.env, self.camera
        if env.sun_direction is None:
            return None
        body = env.sun_direction @ rotation
        if body[0] <= 0.0:
            return None
        margin = math.tan(SUN_GLARE_REACH)
        if abs(body[1] / body[0]) > self.tan_y + margin or abs(body[2] / body[0]) > self.tan_z + margin:
            return None
        us, vs = cam.ray_to_pixel(body)
        reach = SUN_GLARE_REACH * cam.fx
        if not (-reach < us < cam.width + reach and -reach < vs < cam.height + reach):
            return None
        return float(us), float(vs)

    def _sun(self, sun_px: tuple[float, float], disc: bool, gain: float = 1.0) -> None:
        """Add the solar disc (saturating) or the glare round it (scaled by gain)."""
        cam = self.camera
        us, vs = sun_px
        f = cam.fx
        reach = (SUN_RADIUS if disc else SUN_GLARE_REACH) * f + 1.0
        x0, x1 = max(0, int(us - reach)), min(cam.width, int(us + reach) + 2)
        y0, y1 = max(0, int(vs - reach)), min(cam.height, int(vs + reach) + 2)
        if x1 <= x0 or y1 <= y0:
            return
        xs = (np.arange(x0, x1, dtype=np.float32) - np.float32(us)) / np.float32(f)
        ys = (np.arange(y0, y1, dtype=np.float32) - np.float32(vs)) / np.float32(f)
        ang = np.hypot(xs[None, :], ys[:, None])  # rad from the sun (small angles)
        if disc:
            add = np.where(ang <= SUN_RADIUS, np.float32(600.0), np.float32(0.0))
        else:
            off = np.minimum(np.float32(SUN_RADIUS) - ang, np.float32(0.0))
            add = np.float32(gain * SUN_GLARE_DN) * (
                np.float32(0.6) * np.exp(off / np.float32(SUN_GLARE_WIDTH))
                + np.float32(0.4) * np.exp(off / np.float32(5.0 * SUN_GLARE_WIDTH)))
        self.out[y0:y1, x0:x1] += add.astype(np.float32)

    def _layer(self, d: NDArray[np.float64], position: NDArray[np.float64],
               t: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Where rays d (..., 3) meet the cloud layer: haze-and-angle weight (0 where they
        do not) and texel coordinates (relative to a tile-aligned point: small numbers)."""
        clouds = self.env.clouds
        assert clouds is not None
        height = clouds.altitude - position[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            dist = height / d[..., 2]
        texel = 8.0 * clouds.scale / TILE  # a tile spans 8 cloud sizes
        horiz = np.hypot(d[..., 0], d[..., 1])
        max_dist = min(8.0 * clouds.visibility,
                       _MAX_TEXEL * 0.5 * texel / max(float(np.max(horiz)), 1e-9))
        valid = np.isfinite(dist) & (dist > 0.0)
        dist = np.where(valid, np.minimum(dist, max_dist), 0.0)
        alpha = np.where(valid, np.exp(-dist / clouds.visibility), 0.0)
        # Fade where the layer is seen edge-on (the clamp above freezes the pattern there).
        alpha *= np.clip(np.abs(d[..., 2]) / 0.03, 0.0, 1.0)
        drift = np.asarray(clouds.drift) * t
        origin = np.mod((position[:2] - drift) / texel, TILE)
        return alpha, origin[0] + dist * d[..., 0] / texel, origin[1] + dist * d[..., 1] / texel

    def _clouds(self, d: NDArray[np.float64], position: NDArray[np.float64], t: float) -> None:
        assert self.cloud_tex is not None
        alpha, cu, cv_ = self._layer(d, position, t)
        box = self._box(alpha > 0.004)
        if box is None:
            return
        x0, y0, x1, y1 = box
        coords = self._warp(np.stack([cu, cv_], axis=-1), box)
        a = self._warp(alpha, box)
        # A pixel sees the average of the layer over its footprint there (texels across:
        # the nodes' spacing on the layer per pixel), many texels near the horizon: drawn
        # from the tile's matching blurred level. Sampled at one point instead, texture
        # finer than the footprint aliases into specks that crawl as the view turns.
        s = float(self.step)
        fx = np.hypot(np.gradient(cu, axis=1), np.gradient(cv_, axis=1)) / s
        fy = np.hypot(np.gradient(cu, axis=0), np.gradient(cv_, axis=0)) / s
        levels = self._warp(_level_of(np.maximum(fx, fy)), box)
        m1, m2 = _wrapped_maps(coords)
        if float(levels.max()) <= 0.0:
            tex = cv2.remap(self.cloud_tex[0], m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
            q, col = cv2.split(tex)
            col = col.astype(np.float32)
        else:
            q, col = self._levels_blend(m1, m2, levels)
        a *= cv2.LUT(q, self.cloud_tex[1])
        region = self.out[y0:y1, x0:x1]
        col -= region
        col *= a
        region += col

    def _levels_blend(self, m1: NDArray[np.int16], m2: NDArray[np.uint16], levels: F32) -> tuple[NDArray[np.uint8], F32]:
        """Cloud depth (uint8, for the opacity table) and brightness (float32) at the
        remap's points, blended between the two tile levels round each pixel's level;
        each level is sampled over the rows that use it only."""
        assert self.env.clouds is not None
        tiles = cloud_levels(self.env.clouds)
        q_acc = np.zeros(levels.shape, np.float32)
        col_acc = np.zeros(levels.shape, np.float32)
        row_lo, row_hi = levels.min(axis=1), levels.max(axis=1)
        for lv in range(int(math.floor(float(levels.min()))), int(math.ceil(float(levels.max()))) + 1):
            used = np.nonzero((row_hi > lv - 1.0) & (row_lo < lv + 1.0))[0]
            if used.size == 0:
                continue
            r0, r1 = int(used[0]), int(used[-1]) + 1
            w = np.maximum(np.float32(1.0) - np.abs(levels[r0:r1] - np.float32(lv)), np.float32(0.0))
            tex = cv2.remap(tiles[lv], m1[r0:r1], m2[r0:r1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
            q_acc[r0:r1] += w * tex[..., 0]
            col_acc[r0:r1] += w * tex[..., 1]
        return np.round(q_acc).astype(np.uint8), col_acc

    def _terrain(self, d: NDArray[np.float64], az: NDArray[np.float64], el: NDArray[np.float64],
                 margin: NDArray[np.float64], box: tuple[int, int, int, int]) -> None:
        env = self.env
        x0, y0, x1, y1 = box
        # Ground seen in perspective, receding to the skyline: a point delta rad below the
        # skyline lies TERRAIN_EYE_HEIGHT / delta away (the haze hides the far, aliased part).
        delta = np.maximum(-margin / self._px_per_rad, TERRAIN_MIN_DEPRESSION)
        dist = TERRAIN_EYE_HEIGHT / delta / TERRAIN_TEXEL  # texels
        tu = dist * np.sin(az)
        tv = dist * np.cos(az)
        coords = self._warp(np.stack([tu, tv], axis=-1), box)
        fields = self._warp(np.stack([margin, np.zeros_like(margin)], axis=-1), box)
        m = fields[..., 0]
        m1, m2 = _wrapped_maps(coords)
        col = cv2.remap(self.terrain_tex, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        col = col.astype(np.float32)
        # Aerial perspective: ground just below a distant skyline fades toward the haze.
        haze = np.float32(0.85 * env.sky_horizon) - col
        below = np.minimum(m, 0.0)
        w = cv2.exp(below * np.float32(1.0 / (0.01 * self._px_per_rad)))
        haze *= w
        haze *= np.float32(0.5)
        col += haze
        alpha = np.clip(np.float32(0.5) - m, 0.0, 1.0)
        region = self.out[y0:y1, x0:x1]
        col -= region
        col *= alpha
        region += col
        self.ground_alpha[...] = 0.0
        self.ground_alpha[y0:y1, x0:x1] = alpha
        self.has_ground = True
