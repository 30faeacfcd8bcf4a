"""Appearance model of one target: normalised positive and negative patches (P-N learning).

A target selected on one stream is described by what it looks like, so that another
station can search its own frames for it (thesis 2.4). The model holds

- positive and negative examples as small square patches (``patch_size`` px a side),
  each resampled from a box in the image and stretched to 0..255 (normalised
  cross-correlation ignores gain and offset, so nothing is lost);
- a reference image of the target at image scale (for template search with
  ``cv2.matchTemplate``) and its nominal size in pixels;
- the target's polarity (brighter or darker than the sky).

Similarity follows TLD: NCC to the nearest positive and nearest negative, mapped to
0..1, gives the relative similarity ``S+ / (S+ + S-)``.

``to_bytes`` packs it into a small versioned binary record (no pickle): a fixed header,
the uint8 patches and a CRC-32; ``from_bytes`` checks every field.
"""
from __future__ import annotations

import math
import struct
import time
import zlib
from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from ols_app.engine.vision.errors import VisionError

Box = tuple[float, float, float, float]

MAGIC = b"OLSAPM"
VERSION = 1
#: magic, version, patch side, #positives, #negatives, reference h, w, nominal w, h (px),
#: reference scale (reference px per image px), created (UTC s), visible extent (px),
#: polarity (-1, 0, +1)
_HEADER = struct.Struct("<6sHHHHHHddddd b3x")
_CRC = struct.Struct("<I")
PATCH_SIZE = 15
MAX_REFERENCE_PX = 48       # the reference image is downsampled to at most this long side
_MAX_COUNT = 1000           # sanity bound on patch counts read from bytes
_FLAT = 1e-3                # a patch with less spread than this (DN) carries no shape


def _gray(image: NDArray) -> NDArray:
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if img.ndim == 3 and img.shape[2] == 1:
        return img[:, :, 0]
    if img.ndim != 2:
        raise VisionError(f"image must be a 2-D grey or 3-channel colour array, got shape {img.shape}")
    return img


def crop_padded(image: NDArray, x0: int, y0: int, w: int, h: int) -> NDArray:
    """Rows y0..y0+h-1, columns x0..x0+w-1 of ``image``, edge-replicated where outside it."""
    H, W = image.shape[:2]
    if 0 <= x0 and 0 <= y0 and x0 + w <= W and y0 + h <= H:
        return image[y0:y0 + h, x0:x0 + w]
    rows = np.clip(np.arange(y0, y0 + h), 0, H - 1)
    cols = np.clip(np.arange(x0, x0 + w), 0, W - 1)
    return image[np.ix_(rows, cols)]


def resample_patch(image: NDArray, box: Box, size: int = PATCH_SIZE) -> NDArray:
    """The box's content resampled to ``size`` x ``size`` float32 (pixel-centre convention)."""
    x, y, w, h = box
    # pixel-centre coordinates of the box's first and last sample columns/rows
    x0, y0 = int(math.floor(x)), int(math.floor(y))
    x1, y1 = int(math.ceil(x + w)), int(math.ceil(y + h))
    crop = crop_padded(image, x0, y0, max(1, x1 - x0 + 1), max(1, y1 - y0 + 1)).astype(np.float32)
    sx, sy = w / size, h / size
    if sx > 1.5 or sy > 1.5:
        # shrinking: INTER_AREA averages, on the integer-aligned pixels the box covers (the
        # sub-pixel misalignment is negligible at this much reduction)
        xi, yi = int(round(x + 0.5)) - x0, int(round(y + 0.5)) - y0
        sub = crop[yi:yi + max(1, int(round(h))), xi:xi + max(1, int(round(w)))]
        return cv2.resize(sub, (size, size), interpolation=cv2.INTER_AREA)
    # patch column j samples the image at u = x + (j + 0.5) sx (x is the box's left edge)
    m = np.array([[sx, 0.0, x + 0.5 * sx - x0], [0.0, sy, y + 0.5 * sy - y0]])
    return cv2.warpAffine(crop, m, (size, size), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


def normalise(patches: NDArray) -> NDArray:
    """Patches (n, s, s) or (s, s) -> rows (n, s*s) with zero mean and unit norm (flat -> zeros)."""
    p = np.asarray(patches, dtype=np.float32)
    p = p.reshape(1, -1) if p.ndim == 2 else p.reshape(p.shape[0], -1)
    p = p - p.mean(axis=1, keepdims=True)
    norm = np.linalg.norm(p, axis=1, keepdims=True)
    flat = norm[:, 0] < _FLAT * math.sqrt(p.shape[1])
    p = p / np.where(norm > 0, norm, 1.0)
    p[flat] = 0.0
    return p


def to_uint8(patch: NDArray) -> NDArray:
    """Stretch a patch to 0..255 uint8 (NCC is blind to gain and offset)."""
    p = np.asarray(patch, dtype=np.float32)
    lo, hi = float(p.min()), float(p.max())
    if hi - lo < _FLAT:
        return np.full(p.shape, 128, np.uint8)
    return np.clip(np.rint((p - lo) * (255.0 / (hi - lo))), 0, 255).astype(np.uint8)


class AppearanceModel:
    """Positive/negative normalised patches, a reference image and the nominal size of a target."""

    def __init__(self, positives: NDArray, negatives: NDArray | None, size: tuple[float, float],
                 reference: NDArray, reference_scale: float = 1.0, polarity: int = 0,
                 created: float | None = None, patch_size: int = PATCH_SIZE,
                 max_positives: int = 40, max_negatives: int = 60, extent_px: float | None = None):
        """``positives``/``negatives`` (n, patch_size, patch_size) uint8; ``size`` (w, h) px of the
        target in its image; ``reference`` 2-D uint8 image of the target at ``reference_scale``
        reference px per image px; ``polarity`` +1 brighter / -1 darker than the sky / 0 unknown;
        ``created`` UTC seconds; ``extent_px`` the target's visible extent (px, at most the
        size: a point target's patches hold some sky round it), default the larger side."""
        self.patch_size = int(patch_size)
        s = self.patch_size
        pos = np.asarray(positives, dtype=np.uint8).reshape(-1, s, s)
        neg = (np.zeros((0, s, s), np.uint8) if negatives is None
               else np.asarray(negatives, dtype=np.uint8).reshape(-1, s, s))
        if len(pos) == 0:
            raise VisionError("appearance model needs at least one positive patch")
        w, h = (float(size[0]), float(size[1]))
        if not (math.isfinite(w) and math.isfinite(h) and w > 0 and h > 0):
            raise VisionError(f"appearance model size must be positive (w, h) px, got {size!r}")
        self.size = (w, h)
        self.extent_px = float(max(w, h) if extent_px is None else extent_px)
        if not (math.isfinite(self.extent_px) and self.extent_px > 0):
            raise VisionError(f"appearance model extent_px must be positive, got {extent_px!r}")
        self.reference = np.ascontiguousarray(np.asarray(reference, dtype=np.uint8))
        if self.reference.ndim != 2 or min(self.reference.shape) < 1:
            raise VisionError(f"appearance reference must be a 2-D image, got shape {self.reference.shape}")
        self.reference_scale = float(reference_scale)
        self.polarity = int(np.sign(polarity))
        self.created = float(time.time() if created is None else created)
        self.max_positives = int(max_positives)
        self.max_negatives = int(max_negatives)
        self._pos = list(pos)
        self._neg = list(neg)
        self._next_pos = 1  # replacement cursor; the first positive (the selection) is kept
        self._next_neg = 0
        self._pos_mat = normalise(pos)
        self._neg_mat = normalise(neg) if len(neg) else np.zeros((0, s * s), np.float32)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_image(cls, image: NDArray, box: Box, polarity: int = 0, created: float | None = None,
                   patch_size: int = PATCH_SIZE, **kw) -> "AppearanceModel":
        """A model with one positive: the content of ``box`` (x, y, w, h px, ours) in ``image``."""
        gray = _gray(image)
        patch = resample_patch(gray, box, patch_size)
        x, y, w, h = box
        scale = min(1.0, MAX_REFERENCE_PX / max(w, h))
        rw, rh = max(1, int(round(w * scale))), max(1, int(round(h * scale)))
        ref = resample_patch_rect(gray, box, rw, rh)
        return cls(to_uint8(patch)[None], None, (w, h), to_uint8(ref), scale, polarity, created, patch_size, **kw)

    @property
    def positives(self) -> NDArray:
        return np.array(self._pos, np.uint8)

    @property
    def negatives(self) -> NDArray:
        s = self.patch_size
        return np.array(self._neg, np.uint8) if self._neg else np.zeros((0, s, s), np.uint8)

    # ------------------------------------------------------------------ similarity
    def features(self, image: NDArray, boxes: Sequence[Box]) -> NDArray:
        """Normalised patch rows (n, s*s) of ``boxes`` in a grey ``image``."""
        s = self.patch_size
        if not len(boxes):
            return np.zeros((0, s * s), np.float32)
        return normalise(np.stack([resample_patch(image, b, s) for b in boxes]))

    def similarity(self, feats: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """(relative, positive, negative) similarities of feature rows, each 0..1.

        positive/negative = (1 + NCC to the nearest positive/negative) / 2; relative =
        positive / (positive + negative), the negative taken as 0.5 (NCC 0) without negatives.
        """
        feats = np.asarray(feats, np.float32).reshape(-1, self.patch_size ** 2)
        sp = 0.5 * (1.0 + (feats @ self._pos_mat.T).max(axis=1))
        if len(self._neg_mat):
            sn = 0.5 * (1.0 + (feats @ self._neg_mat.T).max(axis=1))
        else:
            sn = np.full(len(feats), 0.5, np.float32)
        sr = sp / np.maximum(sp + sn, 1e-9)
        return sr, sp, sn

    # ------------------------------------------------------------------ learning
    def add_positive(self, feat_or_patch: NDArray) -> None:
        """Learn a positive example (a (s, s) patch)."""
        self._add(feat_or_patch, positive=True)

    def add_negative(self, patch: NDArray) -> None:
        """Learn a negative example (a (s, s) patch)."""
        self._add(patch, positive=False)

    def _add(self, patch: NDArray, positive: bool) -> None:
        s = self.patch_size
        p = to_uint8(np.asarray(patch, np.float32).reshape(s, s))
        row = normalise(p)
        if positive:
            if len(self._pos) < self.max_positives:
                self._pos.append(p)
                self._pos_mat = np.vstack([self._pos_mat, row])
            else:
                k = self._next_pos
                self._pos[k], self._pos_mat[k] = p, row[0]
                self._next_pos = 1 + (k % (self.max_positives - 1)) if self.max_positives > 1 else 0
        else:
            if len(self._neg) < self.max_negatives:
                self._neg.append(p)
                self._neg_mat = np.vstack([self._neg_mat, row])
            elif self.max_negatives > 0:
                k = self._next_neg
                self._neg[k], self._neg_mat[k] = p, row[0]
                self._next_neg = (k + 1) % self.max_negatives

    # ------------------------------------------------------------------ search
    def template(self, scale: float = 1.0) -> NDArray:
        """The reference image resampled to ``scale`` x the nominal size (uint8, >= 3 px a side)."""
        w = max(3, int(round(self.size[0] * scale)))
        h = max(3, int(round(self.size[1] * scale)))
        interp = cv2.INTER_AREA if w < self.reference.shape[1] else cv2.INTER_LINEAR
        return cv2.resize(self.reference, (w, h), interpolation=interp)

    def match(self, image: NDArray, region: Box | None = None, scale_hint: float | None = None,
              max_results: int = 5) -> list[tuple[Box, float]]:
        """Search ``image`` for the target: template NCC over ``region`` (x, y, w, h px; whole
        image if None) at a few scales around ``scale_hint`` (image px per model px; 0.5..2 if
        None), candidates verified by the patch classifier. Returns (box, score) best first:
        score is the NCC (0..1) to the nearest positive patch; candidates nearer a negative
        than any positive are dropped."""
        gray = _gray(image)
        H, W = gray.shape
        if region is None:
            rx0, ry0, rx1, ry1 = 0, 0, W, H
        else:
            rx, ry, rw, rh = (float(v) for v in region)
            rx0, ry0 = max(0, int(math.floor(rx))), max(0, int(math.floor(ry)))
            rx1, ry1 = min(W, int(math.ceil(rx + rw)) + 1), min(H, int(math.ceil(ry + rh)) + 1)
            if rx1 <= rx0 or ry1 <= ry0:
                raise VisionError(f"search region {region!r} lies outside the {W}x{H} image")
        if scale_hint is None:
            scales = list(np.geomspace(0.5, 2.0, 7))
        else:
            if not (math.isfinite(scale_hint) and scale_hint > 0):
                raise VisionError(f"scale_hint must be a positive number, got {scale_hint!r}")
            scales = [scale_hint / 1.15, scale_hint, scale_hint * 1.15]
        sub = gray[ry0:ry1, rx0:rx1]
        sub8 = sub if sub.dtype == np.uint8 else sub.astype(np.float32)
        cands: list[Box] = []
        for sc in scales:
            tpl = self.template(sc)
            th, tw = tpl.shape
            if th > sub.shape[0] or tw > sub.shape[1]:
                continue
            t = tpl if sub8.dtype == np.uint8 else tpl.astype(np.float32)
            res = cv2.matchTemplate(sub8, t, cv2.TM_CCOEFF_NORMED)
            for (px, py), _ in peaks(res, max(3, min(tw, th) // 2), 3):
                cands.append((rx0 + px - 0.5, ry0 + py - 0.5, float(tw), float(th)))
        if not cands:
            return []
        _, sp, sn = self.similarity(self.features(gray, cands))
        ncc_p = 2.0 * sp - 1.0
        ncc_n = 2.0 * sn - 1.0 if len(self._neg) else np.full(len(cands), -1.0)
        order = np.argsort(-ncc_p)
        out: list[tuple[Box, float]] = []
        for k in order:
            b = cands[k]
            if ncc_p[k] <= ncc_n[k]:
                continue  # looks more like something the target was told apart from
            if any(_overlap(b, o[0]) > 0.3 for o in out):
                continue
            out.append((b, float(max(ncc_p[k], 0.0))))
            if len(out) >= max_results:
                break
        return out

    # ------------------------------------------------------------------ bytes
    def to_bytes(self) -> bytes:
        """Compact versioned record: header, positives, negatives, reference (uint8), CRC-32."""
        pos, neg = self.positives, self.negatives
        rh, rw = self.reference.shape
        head = _HEADER.pack(MAGIC, VERSION, self.patch_size, len(pos), len(neg), rh, rw, self.size[0],
                            self.size[1], self.reference_scale, self.created, self.extent_px, self.polarity)
        body = head + pos.tobytes() + neg.tobytes() + self.reference.tobytes()
        return body + _CRC.pack(zlib.crc32(body))

    @classmethod
    def from_bytes(cls, data: bytes) -> "AppearanceModel":
        """Inverse of to_bytes; VisionError naming the field on malformed data."""
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise VisionError(f"appearance data must be bytes, got {type(data).__name__}")
        data = bytes(data)
        if len(data) < _HEADER.size + _CRC.size:
            raise VisionError(f"appearance data too short: {len(data)} bytes, a record has at least "
                              f"{_HEADER.size + _CRC.size}")
        (magic, version, s, npos, nneg, rh, rw, w, h, rscale, created, extent, polarity) = _HEADER.unpack_from(data)
        if magic != MAGIC:
            raise VisionError(f"appearance data: bad magic {magic!r}, expected {MAGIC!r}")
        if version != VERSION:
            raise VisionError(f"appearance data: unsupported version {version}, this build reads {VERSION}")
        if not 4 <= s <= 64:
            raise VisionError(f"appearance data: patch size {s} outside 4..64")
        if not 1 <= npos <= _MAX_COUNT or nneg > _MAX_COUNT:
            raise VisionError(f"appearance data: patch counts {npos} positive / {nneg} negative out of range")
        if not (1 <= rh <= 4 * MAX_REFERENCE_PX and 1 <= rw <= 4 * MAX_REFERENCE_PX):
            raise VisionError(f"appearance data: reference size {rw}x{rh} out of range")
        expect = _HEADER.size + (npos + nneg) * s * s + rh * rw + _CRC.size
        if len(data) != expect:
            raise VisionError(f"appearance data: {len(data)} bytes, the header announces {expect}")
        (crc,) = _CRC.unpack_from(data, len(data) - _CRC.size)
        if crc != zlib.crc32(data[:-_CRC.size]):
            raise VisionError("appearance data: CRC mismatch (corrupted in transit)")
        for name, val in (("size w", w), ("size h", h), ("reference scale", rscale), ("extent", extent)):
            if not (math.isfinite(val) and val > 0):
                raise VisionError(f"appearance data: {name} must be positive, got {val!r}")
        if not math.isfinite(created):
            raise VisionError(f"appearance data: created time not finite: {created!r}")
        if polarity not in (-1, 0, 1):
            raise VisionError(f"appearance data: polarity must be -1, 0 or 1, got {polarity}")
        off = _HEADER.size
        buf = np.frombuffer(data, np.uint8)
        pos = buf[off:off + npos * s * s].reshape(npos, s, s)
        off += npos * s * s
        neg = buf[off:off + nneg * s * s].reshape(nneg, s, s)
        off += nneg * s * s
        ref = buf[off:off + rh * rw].reshape(rh, rw)
        return cls(pos.copy(), neg.copy(), (w, h), ref.copy(), rscale, polarity, created, s, extent_px=extent)


def resample_patch_rect(image: NDArray, box: Box, out_w: int, out_h: int) -> NDArray:
    """The box's content resampled to out_w x out_h float32."""
    x, y, w, h = box
    x0, y0 = int(math.floor(x)) - 1, int(math.floor(y)) - 1
    cw, ch = int(math.ceil(w)) + 3, int(math.ceil(h)) + 3
    crop = crop_padded(image, x0, y0, cw, ch).astype(np.float32)
    sx, sy = w / out_w, h / out_h
    if sx > 1.5 or sy > 1.5:
        xi, yi = int(round(x + 0.5)) - x0, int(round(y + 0.5)) - y0
        sub = crop[yi:yi + max(1, int(round(h))), xi:xi + max(1, int(round(w)))]
        return cv2.resize(sub, (out_w, out_h), interpolation=cv2.INTER_AREA)
    m = np.array([[sx, 0.0, x + 0.5 * sx - x0], [0.0, sy, y + 0.5 * sy - y0]])
    return cv2.warpAffine(crop, m, (out_w, out_h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


def peaks(score: NDArray, radius: int, count: int, threshold: float = -1.0
          ) -> list[tuple[tuple[int, int], float]]:
    """Up to ``count`` local maxima of a 2-D score map above ``threshold``, at least ``radius``
    px apart (Chebyshev), best first: [((x, y), value)]."""
    s = np.nan_to_num(np.asarray(score, np.float32), nan=-1e9, posinf=-1e9, neginf=-1e9)
    r = max(1, int(radius))
    dil = cv2.dilate(s, np.ones((2 * r + 1, 2 * r + 1), np.uint8))
    ys, xs = np.nonzero((s >= dil) & (s > threshold))
    if len(ys) == 0:
        return []
    vals = s[ys, xs]
    order = np.argsort(-vals, kind="stable")
    out: list[tuple[tuple[int, int], float]] = []
    taken = np.zeros(s.shape, bool)  # squares round the maxima kept so far
    for k in order:
        x, y = int(xs[k]), int(ys[k])
        if taken[y, x]:
            continue  # a plateau: equal neighbours are all "maxima"
        out.append(((x, y), float(vals[k])))
        if len(out) >= count:
            break
        taken[max(0, y - r):y + r + 1, max(0, x - r):x + r + 1] = True
    return out


def _overlap(a: Box, b: Box) -> float:
    ix = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = a[2] * a[3] + b[2] * b[3] - inter
    return inter / union if union > 0 else 0.0
