"""The wizards' station access on the simulator, and the printed targets a technician sets up.

For the simulated technician (``ols sim wizards``) and the tests only: the console never
imports this module (it would pull the simulator into the operator's program).

`SimStationAccess` drives one SimStation of ols_app.sim.world on a PAUSED SimClock: the
real PTU driver talks to the station's PTU emulator over TCP and the real inclinometer
driver reads its twin; the access steps the clock while a move runs or readings come in,
and one frame period per frame. Frames are rendered at the PTU's TRUE joint angles (the
scenario's step-scale error included) and tagged with the angles the PTU reports.

`Board` is a flat printed target (a white sheet with black marks) standing in the
world; `render_boards` ray-traces every (supersampled) pixel of a frame through the
TRUE camera pose onto the boards, so a mark lands where the true chain puts it. The
rectification targets of thesis 5.2 are made from it: a level line, a cross.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ols_app.config.deployment import Station
from ols_app.devices.inclinometer import open_inclinometer
from ols_app.devices.ptu import open_ptu
from ols_app.engine.camera_model import CameraModel
from ols_app.errors import DeviceError
from ols_app.sim.world import FrameTruth, SimStation
from ols_app.ui.wizards.access import StationAccess

__all__ = ["SimStationAccess", "Board", "facing_board", "render_boards", "level_stripe", "cross_marks",
           "truth_pixel", "angle_wrap"]

MOVE_STEP_S = 0.05  # simulated seconds per clock step while the PTU moves
MOVE_LIMIT_S = 60.0


class SimStationAccess(StationAccess):
    """A wizard's access to a simulated station (see the module docstring).

    ``scene(image, truth, access) -> image`` may draw more into each frame (printed
    targets); ``truth`` is the frame's FrameTruth (true pose and joint angles).
    """

    def __init__(self, sim_station: SimStation, deployment_station: Station,
                 scene: Callable[[np.ndarray, FrameTruth, "SimStationAccess"], np.ndarray] | None = None):
        self.sim = sim_station
        self.station_id = sim_station.id
        self.station = deployment_station
        self.clock = sim_station.world.clock
        if not self.clock.paused:
            raise ValueError("SimStationAccess needs a paused SimClock (the access steps it)")
        self.scene = scene
        uris = sim_station.device_uris()
        self.ptu = open_ptu(uris["ptu"], clock=self.clock)
        self.inclinometer = open_inclinometer(uris["inclinometer"], clock=self.clock)
        self.resolution = max(self.ptu.limits.pan.resolution, self.ptu.limits.tilt.resolution)
        self.moves: list[tuple[float, float]] = []

    @property
    def geometry(self):
        return self.station.geometry

    @property
    def camera(self) -> CameraModel:
        return self.sim.renderer.camera

    @property
    def image_scale(self) -> float:
        return self.sim.renderer.camera.width / self.station.camera.width

    def frame(self):
        self.clock.step(1.0 / self.sim.frame_rate)
        t = self.clock.now()
        pan, tilt, _ = self.ptu.poll()
        image = self.sim.render(t).copy()
        if self.scene is not None:
            image = self.scene(image, self.sim.last_frame, self)
        return image, t, pan, tilt

    def move_to(self, pan: float, tilt: float) -> None:
        self.moves.append((pan, tilt))
        self.ptu.move_to(pan, tilt)
        half = 0.51 * self.resolution
        waited = 0.0
        while waited < MOVE_LIMIT_S:
            self.clock.step(MOVE_STEP_S)
            waited += MOVE_STEP_S
            p, q, _ = self.ptu.poll()
            if abs(p - pan) <= half and abs(q - tilt) <= half:
                return
        raise DeviceError(f"simulated PTU of {self.station_id} did not reach pan {pan:.4f}, tilt {tilt:.4f} rad")

    def inclinometer_samples(self, n: int) -> list[tuple[float, float]]:
        out = []
        for _ in range(n):
            seen = self.inclinometer.stats.readings
            self.clock.step(0.1)  # the twin sends 10 readings a simulated second
            deadline = time.monotonic() + 2.0
            while self.inclinometer.stats.readings == seen:
                if time.monotonic() > deadline:
                    raise DeviceError(f"inclinometer of {self.station_id}: no reading")
                time.sleep(0.001)
            tilt = self.inclinometer.latest().value
            out.append((tilt.x_rad, tilt.y_rad))
        return out

    def true_angles(self) -> tuple[float, float]:
        return self.sim.true_joint_angles()

    def close(self) -> None:
        self.ptu.close()
        self.inclinometer.close()


# ---------------------------------------------------------------------- printed targets
@dataclass
class Board:
    """A flat target: a ``2 half_w`` x ``2 half_h`` m sheet centred on ``centre`` (world
    ENU m), spanned by unit vectors ``right`` and ``up``; ``marks(x, y)`` -> True where
    the sheet is black, at board coordinates (m, x along right, y along up)."""

    centre: np.ndarray
    right: np.ndarray
    up: np.ndarray
    half_w: float
    half_h: float
    marks: Callable[[np.ndarray, np.ndarray], np.ndarray]
    white: float = 215.0
    black: float = 25.0
    normal: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.normal = np.cross(self.right, self.up)


def facing_board(eye: np.ndarray, centre: np.ndarray, local_up: np.ndarray, half_w: float, half_h: float,
                 marks) -> Board:
    """A vertical board at ``centre`` turned square to the horizontal line from ``eye``."""
    d = centre - eye
    d = d - (d @ local_up) * local_up
    d /= np.linalg.norm(d)
    right = np.cross(d, local_up)
    return Board(np.asarray(centre, float), right / np.linalg.norm(right), local_up, half_w, half_h, marks)


def render_boards(image: np.ndarray, pose: np.ndarray, camera: CameraModel, boards: list[Board], ss: int = 3,
                  noise_dn: float = 1.5, seed: int = 0) -> np.ndarray:
    """The frame with the boards drawn in: each supersampled pixel's ray (the camera's own
    pixel_to_ray, so distortion is exact) from the TRUE pose meets the nearest board."""
    h, w = image.shape
    big = camera.scaled(ss)
    rot, origin = pose[:3, :3], pose[:3, 3]
    out = image.astype(np.float32)
    # Trace only the image region the boards can cover (their corners' bounding box).
    c0, c1, rows0, rows1 = 0, w, 0, h
    corners = np.array([b.centre + sx * b.half_w * b.right + sy * b.half_h * b.up
                        for b in boards for sx in (-1, 1) for sy in (-1, 1)])
    if len(corners):
        uv = camera.ray_to_pixel((corners - origin) @ rot)
        if np.all(np.isfinite(uv)):
            c0, c1 = max(0, int(uv[:, 0].min()) - 2), min(w, int(uv[:, 0].max()) + 3)
            rows0, rows1 = max(0, int(uv[:, 1].min()) - 2), min(h, int(uv[:, 1].max()) + 3)
    if c0 >= c1 or rows0 >= rows1:
        return image
    cw = c1 - c0
    cols = np.arange(c0 * ss, c1 * ss, dtype=float)
    hit_any = np.zeros((h, w), bool)
    chunk = max(1, 60 // ss)  # image rows per chunk
    for r0 in range(rows0, rows1, chunk):
        r1 = min(rows1, r0 + chunk)
        vv, uu = np.meshgrid(np.arange(r0 * ss, r1 * ss, dtype=float), cols, indexing="ij")
        rays = big.pixel_to_ray(np.stack([uu, vv], axis=-1)) @ rot.T
        value = np.full(rays.shape[:2], np.nan)
        depth = np.full(rays.shape[:2], np.inf)
        for b in boards:
            denom = rays @ b.normal
            with np.errstate(divide="ignore", invalid="ignore"):
                s = ((b.centre - origin) @ b.normal) / denom
            hit = origin + s[..., None] * rays
            x = (hit - b.centre) @ b.right
            y = (hit - b.centre) @ b.up
            on = (s > 0) & (s < depth) & (np.abs(x) <= b.half_w) & (np.abs(y) <= b.half_h)
            level = np.where(b.marks(x, y), b.black, b.white)
            value = np.where(on, level, value)
            depth = np.where(on, s, depth)
        covered = np.isfinite(value)
        mean = np.where(covered, value, 0.0).reshape(r1 - r0, ss, cw, ss).mean(axis=(1, 3))
        frac = covered.reshape(r1 - r0, ss, cw, ss).mean(axis=(1, 3))
        seg = out[r0:r1, c0:c1]
        seg[:] = np.where(frac > 0, mean + (1.0 - frac) * seg, seg)
        hit_any[r0:r1, c0:c1] = frac > 0
    if noise_dn > 0:
        rng = np.random.default_rng(seed)
        out = np.where(hit_any, out + rng.normal(0.0, noise_dn, out.shape), out)
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def level_stripe(y0: float, width: float):
    """Marks of a black level stripe ``width`` m wide at height ``y0`` on the board."""
    return lambda x, y: np.abs(y - y0) < width / 2


def cross_marks(x0: float, y0: float, arm: float, width: float):
    """Marks of a black cross (arms ``arm`` m from its centre, ``width`` m wide)."""
    return lambda x, y: ((np.abs(x - x0) < width / 2) & (np.abs(y - y0) < arm)) | \
        ((np.abs(y - y0) < width / 2) & (np.abs(x - x0) < arm))


def ruler_marks(true_geometry, eye: np.ndarray, direction: np.ndarray, distances, rng: np.random.Generator,
                sigma_m: float) -> list[tuple[float, float]]:
    """(distance, height) of the marks a technician reads on levelled rulers standing
    ``distances`` m out (horizontally): where the TRUE crosshair ray (from ``eye`` along
    ``direction``, world frame) meets them, in the station's level frame, plus reading
    noise of ``sigma_m``."""
    local_o = true_geometry.local_to_world.T @ (eye - true_geometry.position)
    local_d = true_geometry.local_to_world.T @ direction
    horiz = math.hypot(local_d[0], local_d[1])
    return [(float(dist), float(local_o[2] + (dist / horiz) * local_d[2] + rng.normal(0.0, sigma_m)))
            for dist in distances]


def truth_pixel(access: SimStationAccess, point: np.ndarray) -> np.ndarray:
    """Where the last frame (its TRUE pose) shows a world point, px."""
    return access.sim.renderer.project(access.sim.last_frame.pose, np.asarray(point, float))


def angle_wrap(a: float) -> float:
    """An angle difference (rad) wrapped into [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi
