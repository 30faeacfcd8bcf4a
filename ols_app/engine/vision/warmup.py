"""Compile the sky detector's numba kernels ahead of their first frame.

numba compiles a kernel at its first call and caches the machine code beside the
module; compiling all of them takes several seconds of CPU. A station that did that on
its first stare fell seconds behind, and four of them starting together on two cores
starved the console (the overview fell silent and the stations halted). ``warm_up``
runs the detector's code paths on a small synthetic sky (panning, drifting clouds, a
sky mask, a moving dot), so every kernel is compiled, or loaded from the cache, with
the argument types a station gives it; then it calls any kernel those frames left out.
``scripts/setup.sh`` runs it once (``python -m ols_app.engine.vision.warmup``), a
worker at its start (from the cache, a fraction of a second).
"""
from __future__ import annotations

import time

import numpy as np

from ols_app.engine.vision import kernels
from ols_app.engine.vision.detection import SkyDetector, detect_blobs

_W, _H = 320, 240


def _sky(k: int, rng: np.random.Generator) -> np.ndarray:
    """Frame k: smooth clouds drifting right, the view panning left, a dark dot crossing."""
    yy, xx = np.mgrid[0:_H, 0:_W].astype(np.float32)
    shift = 1.3 * k
    clouds = 30.0 * np.exp(-(((xx + shift - 120.0) / 40.0) ** 2 + ((yy - 60.0) / 25.0) ** 2))
    clouds += 25.0 * np.exp(-(((xx + shift - 250.0) / 30.0) ** 2 + ((yy - 150.0) / 35.0) ** 2))
    clouds += 6.0 * np.sin((xx + shift) / 5.0) * np.sin(yy / 7.0) * (clouds > 5.0)
    img = 120.0 + clouds + rng.normal(0.0, 2.0, (_H, _W))
    u, v = 60.0 + 1.5 * k, 120.0 + 0.3 * k
    img -= 40.0 * np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / 2.0)
    return np.clip(img, 0, 255).astype(np.uint8)


def warm_up(frames: int = 28) -> float:
    """Compile (or load) every kernel; returns the seconds it took."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(0)
    det = SkyDetector()
    h = np.array([[1.0, 0.0, -1.3], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # the unit panning
    horizon = np.array([0.0, -1.0, 260.0])  # below the frame: all of it above the horizon
    mask = np.ones((_H, _W), bool)
    mask[_H - 12:, :40] = False  # a rooftop in a corner
    for k in range(frames):
        det.update(_sky(k, rng), None if k == 0 else h, mask=mask, horizon=horizon)
    detect_blobs(_sky(0, rng), max_count=5)
    _call_the_rest()
    return time.perf_counter() - t0


def _call_the_rest() -> None:
    """Kernels the frames may not have reached (no texture to fit, no track to hold),
    called once on tiny arrays of the types the detector passes."""
    f32 = np.ones((16, 16), np.float32)
    u8 = np.ones((16, 16), np.uint8)
    kernels.drift_step_sums(f32, f32, f32, f32, f32)
    kernels.drift_terms(f32, np.array([0.0, -1.0, 20.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]),
                        2, f32)
    kernels.drift_terms(f32, np.array([0.0, -1.0, 20.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]),
                        2, np.zeros((0, 0), np.float32))
    row = kernels.block_map(16, 4)
    first = kernels.first_pixels(row, 4)
    kernels.redo_cells(f32, u8, np.array([[1, 1, 5, 5]], np.int64), 0.5, 9.0, first, first, row, row,
                       np.zeros((4, 4), np.float32))
    kernels.redo_cells(f32, np.zeros((0, 0), np.uint8), np.array([[1, 1, 5, 5]], np.int64), 0.5, 9.0, first,
                       first, row, row, np.zeros((4, 4), np.float32))
    kernels.windowed_centroid(np.ones((7, 7)), 0, 0, 3, 3, 3, 1.0)
    kernels.median_of_frames(np.ones((3, 4, 4), np.uint8), np.empty((4, 4), np.float32))
    kernels.median_of_frames(np.ones((3, 4, 4), np.float32), np.empty((4, 4), np.float32))


def unready() -> list[str]:
    """The kernels (the module's public ones: its helpers compile into them) not
    compiled in this process yet."""
    return sorted(name for name in dir(kernels) if not name.startswith("_")
                  and hasattr(getattr(kernels, name), "signatures") and not getattr(kernels, name).signatures)


if __name__ == "__main__":
    took = warm_up()
    print(f"sky detector kernels ready in {took:.1f} s")
