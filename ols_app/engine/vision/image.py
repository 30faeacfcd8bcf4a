"""Small image helpers shared by the vision code: checked grey conversion, masks, boxes.

Images are 2-D numpy arrays of uint8 or uint16 grey levels (DN). Pixel coordinates follow
OpenCV: (u, v) = (x right, y down), origin at the centre of the top-left pixel. Boxes are
(x, y, w, h) with (x, y) the top-left CORNER, so the box covering pixel columns c0..c1 has
x = c0 - 0.5 and w = c1 - c0 + 1.
"""
from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ols_app.engine.vision.errors import VisionError

GRAY_DTYPES = (np.uint8, np.uint16)

Box = tuple[float, float, float, float]


def as_gray(image: Any, name: str = "image") -> NDArray[np.uint8] | NDArray[np.uint16]:
    """The image as a 2-D uint8/uint16 grey array (no copy when it already is one).

    Accepts (H, W), (H, W, 1), (H, W, 3) BGR and (H, W, 4) BGRA arrays of uint8 or uint16;
    anything else (empty, other dtypes, other shapes, not an array) raises VisionError
    naming ``name``.
    """
    if not isinstance(image, np.ndarray):
        raise VisionError(f"{name} must be a numpy array (uint8 or uint16 grey), got {type(image).__name__}")
    if image.dtype not in GRAY_DTYPES:
        raise VisionError(f"{name} must have dtype uint8 or uint16, got {image.dtype}")
    if image.size == 0:
        raise VisionError(f"{name} is empty (shape {image.shape})")
    if image.ndim == 2:
        return image
    if image.ndim == 3:
        channels = image.shape[2]
        if channels == 1:
            return image[:, :, 0]
        if channels == 3:
            return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGR2GRAY)
        if channels == 4:
            return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGRA2GRAY)
    raise VisionError(
        f"{name} must be 2-D grey (H, W) or (H, W, 1|3|4) colour, got shape {image.shape}"
    )


def check_mask(mask: Any, shape: tuple[int, int], name: str = "mask") -> NDArray[np.bool_]:
    """A boolean (H, W) mask of the given image shape, else VisionError."""
    if not isinstance(mask, np.ndarray):
        raise VisionError(f"{name} must be a numpy bool array of shape {shape}, got {type(mask).__name__}")
    if mask.shape != tuple(shape):
        raise VisionError(f"{name} must have the image's shape {tuple(shape)}, got {mask.shape}")
    if mask.dtype != np.bool_:
        raise VisionError(f"{name} must have dtype bool, got {mask.dtype}")
    return mask


def default_noise_floor(dtype: np.dtype) -> float:
    """Smallest per-pixel noise deviation (DN) worth believing for an image dtype.

    Compressed video can look noiseless; thresholds in units of deviation need a floor.
    uint16 images are assumed to hold 12-bit data shifted left by 4 (x16).
    """
    return 1.0 if np.dtype(dtype) == np.uint8 else 16.0


def pixel_box(col0: int, row0: int, cols: int, rows: int) -> Box:
    """Corner-convention box (x, y, w, h) covering ``cols`` x ``rows`` pixels from (col0, row0)."""
    return (col0 - 0.5, row0 - 0.5, float(cols), float(rows))


def box_pixels(box: Box, shape: tuple[int, int]) -> tuple[int, int, int, int] | None:
    """Integer pixel range (c0, r0, c1, r1), end exclusive, of the pixels whose centres lie
    inside a corner-convention box (half-open: x <= u < x + w), clipped to an image of ``shape``; None if empty."""
    x, y, w, h = box
    c0 = max(0, math.ceil(x - 1e-9))
    r0 = max(0, math.ceil(y - 1e-9))
    c1 = min(shape[1], math.ceil(x + w - 1e-9))
    r1 = min(shape[0], math.ceil(y + h - 1e-9))
    if c1 <= c0 or r1 <= r0:
        return None
    return c0, r0, c1, r1
