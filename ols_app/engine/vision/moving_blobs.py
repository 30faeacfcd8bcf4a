"""Blobs that move against the sky, in one region of the latest frame, from a few earlier
frames and the camera's motion since each (homographies).

For a box an operator drags on a stream: a 2 px drone in front of textured clouds is, in
one frame, one dark spot among the gaps between bright puffs, and the single-frame blob
search may find only those. Against the sky behind it (the median of the earlier frames
warped into this one, in which the drone was elsewhere) only what moves is left.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ols_app.engine.vision.detection import Detection, detect_blobs
from ols_app.engine.vision.egomotion import check_homography, warped_median
from ols_app.engine.vision.errors import VisionError
from ols_app.engine.vision.image import Box, as_gray, box_pixels

__all__ = ["moving_blobs"]

# pixels round the region the blob search's local background reads
MARGIN_PX = 24


def moving_blobs(current, earlier: list[tuple[np.ndarray, np.ndarray]], region: Box, k_sigma: float = 5.0,
                 max_size_px: float = 10.0) -> list[Detection]:
    """Blobs inside ``region`` (x, y, w, h) of ``current`` that are not in the sky behind
    them, strongest first, in ``current``'s pixels. ``earlier``: (frame, homography from
    that frame's pixels to ``current``'s), at least three, old enough for a target to have
    moved off its place (a target holding still against the sky is not found: the
    single-frame search is for that); those that did not see the region are left out, and
    with fewer than three left nothing is found. Their ``contrast`` is against that sky."""
    cur = as_gray(current, "current")
    if len(earlier) < 3:
        raise VisionError(f"moving_blobs needs at least 3 earlier frames for a median, got {len(earlier)}")
    rows, cols = cur.shape
    px = box_pixels(region, (rows, cols))
    if px is None:
        raise VisionError(f"region {region!r} lies outside the {cols}x{rows} frame")
    c0, r0, c1, r1 = px
    a0, b0 = max(0, c0 - MARGIN_PX), max(0, r0 - MARGIN_PX)
    a1, b1 = min(cols, c1 + MARGIN_PX), min(rows, r1 + MARGIN_PX)
    w, h = a1 - a0, b1 - b0
    shift = np.array([[1.0, 0.0, -a0], [0.0, 1.0, -b0], [0.0, 0.0, 1.0]])
    sources = []
    for k, (frame, hom) in enumerate(earlier):
        img = as_gray(frame, f"earlier[{k}]")
        if img.shape != cur.shape or img.dtype != cur.dtype:
            raise VisionError(f"earlier[{k}] is {img.shape[1]}x{img.shape[0]} {img.dtype}, the current frame "
                              f"{cols}x{rows} {cur.dtype}")
        sources.append((img, shift @ check_homography(hom)))
    # frames that did not see this part of the sky (the camera has turned since) are left out
    sky = warped_median(sources, (h, w))
    if sky is None:
        return []
    # the difference, on the middle of the frame's own scale (the blob search takes whole DN)
    mid = 128.0 if cur.dtype == np.uint8 else 32768.0
    top = 255.0 if cur.dtype == np.uint8 else 65535.0
    diff = np.clip(cur[b0:b1, a0:a1].astype(np.float32) - sky + mid, 0.0, top).astype(cur.dtype)
    found = detect_blobs(diff, k_sigma=k_sigma, region=(c0 - a0 - 0.5, r0 - b0 - 0.5, c1 - c0, r1 - r0),
                         max_size_px=max_size_px)
    out = []
    for d in found:
        x, y, bw, bh = d.box
        out.append(replace(d, u=d.u + a0, v=d.v + b0, box=(x + a0, y + b0, bw, bh)))
    return out
