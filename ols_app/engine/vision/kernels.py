"""Fused per-pixel passes of the sky background, compiled with numba.

The background's work per frame is a chain of whole-frame steps: the residual against
the mean, its blur correction, its flattening, the matched filter, the significance,
the threshold and the per-cell sums the deviation learns from. Done one OpenCV call at
a time, each step reads and writes a frame-sized float array, and the chain is bound
by memory traffic (about 0.4 ms a step for 1280 x 960 on one core). These kernels do
it in two passes over the frame, row by row, with the same arithmetic
(``tests/engine/vision/test_kernels.py`` compares them with the OpenCV steps).

Conventions: ``row_of`` / ``col_of`` map pixel rows / columns to block (or cell) rows /
columns (non-decreasing); ``mask`` is a uint8 0/1 image, or a 0 x 0 array for none.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

F32 = NDArray[np.float32]


def block_map(n_px: int, n_blocks: int) -> NDArray[np.int64]:
    """Block index of each of n_px pixels along one axis, n_blocks blocks of (nearly)
    equal size tiling it: pixel i is in block i * n_blocks // n_px."""
    return (np.arange(n_px, dtype=np.int64) * n_blocks) // n_px


def block_counts(row_of: NDArray[np.int64], col_of: NDArray[np.int64], rows: int, cols: int) -> F32:
    """Pixels per block of the (rows, cols) block grid."""
    return np.outer(np.bincount(row_of, minlength=rows), np.bincount(col_of, minlength=cols)).astype(np.float32)


def linear_taps(n_dst: int, n_src: int) -> tuple[NDArray[np.int64], F32]:
    """Bilinear resampling of an n_src grid to n_dst pixels along one axis, as OpenCV's
    INTER_LINEAR resize does it (pixel centres aligned, edges clamped): the destination
    pixels between source samples c and c + 1 are first[c]:first[c + 1], and each has
    the weight of sample c + 1 (0 where clamped to an edge)."""
    x = (np.arange(n_dst, dtype=np.float64) + 0.5) * (n_src / n_dst) - 0.5
    i0 = np.floor(x).astype(np.int64)
    w = (x - i0).astype(np.float32)
    low = i0 < 0
    i0[low], w[low] = 0, 0.0
    high = i0 >= n_src - 1
    i0[high], w[high] = n_src - 1, 0.0
    return first_pixels(i0, n_src), w


@njit(cache=True, nogil=True)
def _laplacian_at(mean: F32, i: int, j: int) -> np.float32:
    # the 4-neighbour Laplacian (OpenCV's ksize=1) with OpenCV's default border,
    # reflect-101 (... 2 1 | 0 1 2 ... n-2 n-1 | n-2 ...); frames of 2 x 2 px or more
    rows, cols = mean.shape
    up = i - 1 if i > 0 else 1
    down = i + 1 if i < rows - 1 else rows - 2
    left = j - 1 if j > 0 else 1
    right = j + 1 if j < cols - 1 else cols - 2
    return (mean[up, j] + mean[down, j] + mean[i, left] + mean[i, right]) - np.float32(4.0) * mean[i, j]


@njit(cache=True, nogil=True)
def sharpen_sums(image: NDArray, mean: F32, step: int) -> tuple[float, float]:
    """(sum r.l, sum l.l) over every step-th pixel of every step-th row, r the residual
    image - mean and l the mean's Laplacian: kappa = -r.l / l.l is the blur that
    predicts the frame best from the mean less kappa times its Laplacian."""
    rows, cols = mean.shape
    rl = 0.0
    ll = 0.0
    for i in range(0, rows, step):
        for j in range(0, cols, step):
            lap = _laplacian_at(mean, i, j)
            r = np.float32(image[i, j]) - mean[i, j]
            rl += r * lap
            ll += lap * lap
    return rl, ll


@njit(cache=True, nogil=True)
def _add_blocks(row: F32, first: NDArray[np.int64], out: F32) -> None:
    # out[b] += the sum of row over block b's columns first[b]:first[b + 1]
    for b in range(out.shape[0]):
        acc = np.float32(0.0)
        for j in range(first[b], first[b + 1]):
            acc += row[j]
        out[b] += acc


@njit(cache=True, nogil=True)
def _residual_row(image: NDArray, mean: F32, kappa: float, i: int, out: F32) -> None:
    # row i of image - mean + kappa * Laplacian(mean)
    rows, cols = mean.shape
    m = mean[i]
    im = image[i]
    if kappa != 0.0 and cols > 1 and rows > 1:
        k = np.float32(kappa)
        four = np.float32(4.0)
        mu = mean[i - 1] if i > 0 else mean[1]
        md = mean[i + 1] if i < rows - 1 else mean[rows - 2]
        for j in range(1, cols - 1):
            out[j] = (np.float32(im[j]) - m[j]) + k * ((mu[j] + md[j] + m[j - 1] + m[j + 1]) - four * m[j])
        out[0] = (np.float32(im[0]) - m[0]) + k * _laplacian_at(mean, i, 0)
        out[cols - 1] = (np.float32(im[cols - 1]) - m[cols - 1]) + k * _laplacian_at(mean, i, cols - 1)
    else:
        for j in range(cols):
            out[j] = np.float32(im[j]) - m[j]


@njit(cache=True, nogil=True)
def _into_blocks(row: F32, mask: NDArray[np.uint8], i: int, row_of: NDArray[np.int64],
                 col_first: NDArray[np.int64], acc: F32, block_sum: F32) -> None:
    # pixel row i (times the mask's, when there is one) into the block row's column
    # sums; a complete block row's sums into its blocks
    cols = row.shape[0]
    if mask.shape[0] > 0:
        mi = mask[i]
        for j in range(cols):
            acc[j] += row[j] * mi[j]
    else:
        for j in range(cols):
            acc[j] += row[j]
    if i == row_of.shape[0] - 1 or row_of[i + 1] != row_of[i]:
        _add_blocks(acc, col_first, block_sum[row_of[i]])
        acc[:] = 0.0


@njit(cache=True, nogil=True)
def residual(image: NDArray, mean: F32, kappa: float, mask: NDArray[np.uint8],
             row_of: NDArray[np.int64], col_first: NDArray[np.int64], r: F32, block_sum: F32) -> None:
    """r = image - mean + kappa * Laplacian(mean); block_sum (zeroed here) gets the sum
    of r over each block (r * mask with a mask: off the sky counts as zero).
    ``col_first``: the blocks' first columns and one past the last (:func:`first_pixels`)."""
    rows, cols = mean.shape
    block_sum[:, :] = 0.0
    acc = np.zeros(cols, np.float32)  # the block row's column sums so far
    for i in range(rows):
        _residual_row(image, mean, kappa, i, r[i])
        _into_blocks(r[i], mask, i, row_of, col_first, acc, block_sum)


@njit(cache=True, nogil=True)
def block_sums(src: F32, mask: NDArray[np.uint8], row_of: NDArray[np.int64], col_first: NDArray[np.int64],
               block_sum: F32) -> None:
    """block_sum (zeroed here) = the sum of src (src * mask with a mask) over each block."""
    rows, cols = src.shape
    block_sum[:, :] = 0.0
    acc = np.zeros(cols, np.float32)  # the block row's column sums so far
    for i in range(rows):
        _into_blocks(src[i], mask, i, row_of, col_first, acc, block_sum)


@njit(cache=True, nogil=True)
def _wide(small: F32, x_first: NDArray[np.int64], wx: F32, cols: int) -> F32:
    # the small grid's rows resampled bilinearly to the pixels' columns (linear_taps),
    # sample pair by pair
    sr, sc = small.shape
    out = np.empty((sr, cols), np.float32)
    for a in range(sr):
        row, o = small[a], out[a]
        for c in range(sc):
            lo = row[c]
            d = row[c + 1] - lo if c + 1 < sc else np.float32(0.0)
            for j in range(x_first[c], x_first[c + 1]):
                o[j] = lo + wx[j] * d
    return out


@njit(cache=True, nogil=True)
def _upsampled_row(wide: F32, y_first: NDArray[np.int64], wy: F32, i: int, out: F32) -> None:
    # pixel row i of the small grid resampled bilinearly: between two rows of _wide
    y0 = np.searchsorted(y_first, i, side="right") - 1
    a, b = wide[y0], wide[min(y0 + 1, wide.shape[0] - 1)]
    w = wy[i]
    for j in range(out.shape[0]):
        out[j] = a[j] + w * (b[j] - a[j])


@njit(cache=True, nogil=True)
def subtract_upsampled(r: F32, small: F32, y_first: NDArray[np.int64], wy: F32,
                       x_first: NDArray[np.int64], wx: F32) -> None:
    """r -= small resampled bilinearly to r's size (taps from :func:`linear_taps`)."""
    rows, cols = r.shape
    wide = _wide(small, x_first, wx, cols)
    row = np.empty(cols, np.float32)
    for i in range(rows):
        _upsampled_row(wide, y_first, wy, i, row)
        ri = r[i]
        for j in range(cols):
            ri[j] -= row[j]


@njit(cache=True, nogil=True)
def _clear(cand: NDArray[np.uint8], points: NDArray[np.int32], n: int) -> None:
    # zero the n listed pixels of cand, or all of it when they were not all listed
    if n > points.shape[0]:
        cand[:, :] = 0
        return
    for p in range(n):
        cand[points[p, 1], points[p, 0]] = 0


@njit(cache=True, nogil=True)
def significance(r: F32, small: F32, y_first: NDArray[np.int64], wy: F32,
                 x_first: NDArray[np.int64], wx: F32, mask: NDArray[np.uint8],
                 inv_var: F32, cell_row: NDArray[np.int64], cell_col: NDArray[np.int64],
                 cell_col_first: NDArray[np.int64], threshold2: float, clip2: float, rf: F32, z2: F32,
                 cand: NDArray[np.uint8], points: NDArray[np.int32], point_z2: F32, n_before: int,
                 cell_sum: F32, write_maps: bool) -> int:
    """The flattened residual's significance, in one pass.

    The flattened residual: r (the residual, :func:`residual`) less ``small`` (its
    smooth part per block) resampled to the pixels; rf = its 3x3 binomial (border
    replicated); z2 = rf^2 * inv_var of the pixel's cell. ``write_maps``: r is
    flattened in place and rf and z2 written; else they are left as they are (the
    few pixels needed come from :func:`maps_window`), which spares three frame-sized
    writes. Always: cand = 255 where z2 exceeds threshold2 (and the mask is set),
    else 0, and those pixels' (u, v) in points and their z2 in point_z2 (as many as
    fit); cell_sum (zeroed here) = the sum over each cell of min(z2, clip2) (times
    the mask). Returns the number of candidate pixels (possibly more than points
    holds). ``cand`` must hold the last call's result, whose count was ``n_before``:
    only those pixels are cleared (all of it when they did not fit)."""
    rows, cols = r.shape
    has_mask = mask.shape[0] > 0
    capacity = points.shape[0]
    t2 = np.float32(threshold2)
    c2 = np.float32(clip2)
    q, h = np.float32(0.25), np.float32(0.5)
    cell_sum[:, :] = 0.0
    _clear(cand, points, n_before)
    wide = _wide(small, x_first, wx, cols)
    row = np.empty(cols, np.float32)
    vert = np.empty(cols + 2, np.float32)  # with the replicated border at both ends
    inv_row = np.empty(cols, np.float32)
    clipped = np.zeros(cols, np.float32)  # the cell row's column sums so far
    inv_of = -1
    n = 0
    ring = np.empty((3, cols), np.float32)  # the flat rows k-1, k, k+1 when r stays raw
    rf_row = np.empty(cols, np.float32)
    z2_row = np.empty(cols, np.float32)
    for i in range(rows + 1):
        if i < rows:  # flatten row i
            ri = r[i]
            flat = ri if write_maps else ring[i % 3]
            _upsampled_row(wide, y_first, wy, i, row)
            for j in range(cols):
                flat[j] = ri[j] - row[j]
        if i == 0:
            continue
        k = i - 1  # filter row k: rows k-1, k, k+1 are flat now
        k0, k2 = max(k - 1, 0), min(k + 1, rows - 1)
        if write_maps:
            a, b, c = r[k0], r[k], r[k2]
        else:
            a, b, c = ring[k0 % 3], ring[k % 3], ring[k2 % 3]
        for j in range(cols):
            vert[j + 1] = q * a[j] + h * b[j] + q * c[j]
        vert[0] = vert[1]
        vert[cols + 1] = vert[cols]
        ci = cell_row[k]
        if ci != inv_of:
            inv_of = ci
            for j in range(cols):
                inv_row[j] = inv_var[ci, cell_col[j]]
        rk, zk = (rf[k], z2[k]) if write_maps else (rf_row, z2_row)
        for j in range(cols):
            f = q * vert[j] + h * vert[j + 1] + q * vert[j + 2]
            rk[j] = f
            zk[j] = f * f * inv_row[j]
        if has_mask:
            mk = mask[k]
            for j in range(cols):
                clipped[j] += min(zk[j], c2) * mk[j]
        else:
            for j in range(cols):
                clipped[j] += min(zk[j], c2)
        # candidates are rare: counted first (no branch), listed only in rows that hold one
        count = np.int32(0)
        for j in range(cols):
            count += np.int32(zk[j] > t2)
        if count:
            ck = cand[k]
            for j in range(cols):
                if zk[j] > t2 and (not has_mask or mask[k, j]):
                    ck[j] = 255
                    if n < capacity:
                        points[n, 0] = j
                        points[n, 1] = k
                        point_z2[n] = zk[j]
                    n += 1
        if k == rows - 1 or cell_row[k + 1] != ci:  # the cell row is complete
            _add_blocks(clipped, cell_col_first, cell_sum[ci])
            clipped[:] = 0.0
    return n


@njit(cache=True, nogil=True)
def maps_window(r: F32, small: F32, y_first: NDArray[np.int64], wy: F32, x_first: NDArray[np.int64], wx: F32,
                inv_var: F32, cell_row: NDArray[np.int64], cell_col: NDArray[np.int64],
                c0: int, r0: int, c1: int, r1: int, r_out: F32, rf_out: F32, z2_out: F32) -> None:
    """The maps :func:`significance` writes with ``write_maps``, over the pixels
    [r0:r1, c0:c1] only (r the raw residual; the same arithmetic, so the same values),
    into the same pixels of r_out, rf_out and z2_out."""
    rows, cols = r.shape
    sr, sc = small.shape
    c0, r0, c1, r1 = max(c0, 0), max(r0, 0), min(c1, cols), min(r1, rows)
    if c1 <= c0 or r1 <= r0:
        return
    e0, e1 = max(r0 - 1, 0), min(r1 + 1, rows)  # the rows and columns the filter reaches
    f0, f1 = max(c0 - 1, 0), min(c1 + 1, cols)
    seg = np.empty(f1 - f0, np.int64)  # each column's pair of small samples
    for j in range(f0, f1):
        seg[j - f0] = np.searchsorted(x_first, j, side="right") - 1
    flat = np.empty((e1 - e0, f1 - f0), np.float32)
    for i in range(e0, e1):
        y0 = np.searchsorted(y_first, i, side="right") - 1
        y1 = min(y0 + 1, sr - 1)
        w = wy[i]
        for j in range(f0, f1):
            c = seg[j - f0]
            lo_a, lo_b = small[y0, c], small[y1, c]
            d_a = small[y0, c + 1] - lo_a if c + 1 < sc else np.float32(0.0)
            d_b = small[y1, c + 1] - lo_b if c + 1 < sc else np.float32(0.0)
            a = lo_a + wx[j] * d_a
            b = lo_b + wx[j] * d_b
            flat[i - e0, j - f0] = r[i, j] - (a + w * (b - a))
    q, h = np.float32(0.25), np.float32(0.5)
    vert = np.empty(f1 - f0, np.float32)
    for k in range(r0, r1):
        ka, kc = max(k - 1, 0) - e0, min(k + 1, rows - 1) - e0
        for j in range(f1 - f0):
            vert[j] = q * flat[ka, j] + h * flat[k - e0, j] + q * flat[kc, j]
        for j in range(c0, c1):
            jl, jr = max(j - 1, 0) - f0, min(j + 1, cols - 1) - f0
            f = q * vert[jl] + h * vert[j - f0] + q * vert[jr]
            r_out[k, j] = flat[k - e0, j - f0]
            rf_out[k, j] = f
            z2_out[k, j] = f * f * inv_var[cell_row[k], cell_col[j]]


@njit(cache=True, nogil=True)
def redo_cells(z2: F32, mask: NDArray[np.uint8], boxes: NDArray[np.int64], fill: float, clip2: float,
               cell_row0: NDArray[np.int64], cell_col0: NDArray[np.int64], cell_row: NDArray[np.int64],
               cell_col: NDArray[np.int64], cell_sum: F32) -> None:
    """Redo the sums of the cells the boxes (c0, r0, c1, r1, end exclusive) touch, with
    ``fill`` instead of min(z2, clip2) at the boxes' pixels (times the mask).
    cell_row0 / cell_col0: each cell's first pixel row / column, and one past the last."""
    rows, cols = z2.shape
    has_mask = mask.shape[0] > 0
    ch, cw = cell_sum.shape
    done = np.zeros((ch, cw), np.uint8)
    c2 = np.float32(clip2)
    fill32 = np.float32(fill)
    for b in range(boxes.shape[0]):
        bc0, br0 = max(boxes[b, 0], 0), max(boxes[b, 1], 0)
        bc1, br1 = min(boxes[b, 2], cols), min(boxes[b, 3], rows)
        if bc1 <= bc0 or br1 <= br0:
            continue
        for ci in range(cell_row[br0], cell_row[br1 - 1] + 1):
            for cj in range(cell_col[bc0], cell_col[bc1 - 1] + 1):
                if done[ci, cj]:
                    continue
                done[ci, cj] = 1
                s = np.float32(0.0)
                for i in range(cell_row0[ci], cell_row0[ci + 1]):
                    for j in range(cell_col0[cj], cell_col0[cj + 1]):
                        inside = False
                        for o in range(boxes.shape[0]):
                            if boxes[o, 0] <= j < boxes[o, 2] and boxes[o, 1] <= i < boxes[o, 3]:
                                inside = True
                                break
                        v = fill32 if inside else min(z2[i, j], c2)
                        if has_mask:
                            v *= mask[i, j]
                        s += v
                cell_sum[ci, cj] = s


def first_pixels(block_of: NDArray[np.int64], n_blocks: int) -> NDArray[np.int64]:
    """Each block's first pixel index along one axis, and one past the last pixel."""
    return np.searchsorted(block_of, np.arange(n_blocks + 1), side="left").astype(np.int64)


@njit(cache=True, nogil=True)
def block_means(image: NDArray, row_of: NDArray[np.int64], col_first: NDArray[np.int64], counts: F32,
                out: F32) -> None:
    """out = the mean of the image over each block (an area-averaged reduction)."""
    rows, cols = image.shape
    out[:, :] = 0.0
    acc = np.zeros(cols, np.float32)
    for i in range(rows):
        im = image[i]
        for j in range(cols):
            acc[j] += np.float32(im[j])
        if i == rows - 1 or row_of[i + 1] != row_of[i]:  # the block row is complete
            _add_blocks(acc, col_first, out[row_of[i]])
            acc[:] = 0.0
    bh, bw = out.shape
    for a in range(bh):
        for b in range(bw):
            out[a, b] /= counts[a, b]


# ---------------------------------------------------------------------- cloud drift
@njit(cache=True, nogil=True)
def drift_terms(cur: F32, line: NDArray[np.float64], e1: NDArray[np.float64], e2: NDArray[np.float64],
                margin: int, sky: F32) -> tuple[F32, F32, F32, NDArray[np.float64], float]:
    """The cloud drift's Gauss-Newton terms on a small frame
    (:meth:`~ols_app.engine.vision.clouddrift.CloudDrift`): per pixel the weight (above
    the horizon, the gradient's square over 9 times its median over every other pixel of
    every other row, ``margin`` px off the edges, wholly on the sky where ``sky`` (each
    pixel's fraction on it) is given), and the weighted image change of a unit step
    along e1 and e2 (j1, j2); the normal matrix of (j1, j2) and the weights' sum."""
    rows, cols = cur.shape
    gx = np.empty((rows, cols), np.float32)
    gy = np.empty((rows, cols), np.float32)
    g2 = np.empty((rows, cols), np.float32)
    for i in range(rows):  # np.gradient's differences: central inside, one-sided at the edges
        for j in range(cols):
            if cols == 1:
                dx = np.float32(0.0)
            elif j == 0:
                dx = cur[i, 1] - cur[i, 0]
            elif j == cols - 1:
                dx = cur[i, j] - cur[i, j - 1]
            else:
                dx = np.float32(0.5) * (cur[i, j + 1] - cur[i, j - 1])
            if rows == 1:
                dy = np.float32(0.0)
            elif i == 0:
                dy = cur[1, j] - cur[0, j]
            elif i == rows - 1:
                dy = cur[i, j] - cur[i - 1, j]
            else:
                dy = np.float32(0.5) * (cur[i + 1, j] - cur[i - 1, j])
            gx[i, j], gy[i, j] = dx, dy
            g2[i, j] = dx * dx + dy * dy
    level = np.float32(9.0) * np.float32(np.median(g2[::2, ::2]))
    has_sky = sky.shape[0] > 0
    w = np.zeros((rows, cols), np.float32)
    j1 = np.zeros((rows, cols), np.float32)
    j2 = np.zeros((rows, cols), np.float32)
    a = np.zeros((2, 2))
    n = 0.0
    for i in range(margin, rows - margin):
        for j in range(margin, cols - margin):
            depth = line[0] * j + line[1] * i + line[2]  # l.p: 0 on the horizon
            if depth <= 0.0 or g2[i, j] <= level or (has_sky and sky[i, j] < 1.0):
                continue
            f1x, f1y = depth * (e1[0] - j * e1[2]), depth * (e1[1] - i * e1[2])
            f2x, f2y = depth * (e2[0] - j * e2[2]), depth * (e2[1] - i * e2[2])
            v1 = np.float32(gx[i, j] * f1x + gy[i, j] * f1y)
            v2 = np.float32(gx[i, j] * f2x + gy[i, j] * f2y)
            w[i, j], j1[i, j], j2[i, j] = 1.0, v1, v2
            a[0, 0] += float(v1) * v1
            a[0, 1] += float(v1) * v2
            a[1, 1] += float(v2) * v2
            n += 1.0
    a[1, 0] = a[0, 1]
    return w, j1, j2, a, n


@njit(cache=True, nogil=True)
def drift_step_sums(warped: F32, cur: F32, w: F32, j1: F32, j2: F32) -> tuple[float, float]:
    """(j1 . e, j2 . e), e the weighted change (warped - cur) * w."""
    s1 = 0.0
    s2 = 0.0
    rows, cols = cur.shape
    for i in range(rows):
        for j in range(cols):
            if w[i, j] != 0.0:
                e = float((warped[i, j] - cur[i, j]) * w[i, j])
                s1 += j1[i, j] * e
                s2 += j2[i, j] * e
    return s1, s2


# ---------------------------------------------------------------------- measurement
@njit(cache=True, nogil=True)
def _gaussian(out: NDArray[np.float64], offset: float, inv2: float) -> None:
    # out[k] = exp(-(k + offset)^2 * inv2): a 1-D Gaussian window's weights
    for k in range(out.shape[0]):
        d = k + offset
        out[k] = math.exp(-d * d * inv2)


@njit(cache=True, nogil=True)
def windowed_centroid(win: NDArray[np.float64], x0: int, y0: int, pu: int, pv: int, half: int,
                      sw: float) -> tuple[bool, float, float, float, float, float, float]:
    """The Gaussian-windowed centroid of ``win`` (a blob's residual, sign made positive;
    its pixel [0, 0] at x0, y0), iterated from the peak pixel (pu, pv) (at most 10
    times, until it moves less than 2e-3 px; it fails when the weights' sum is not
    positive or the centroid leaves the window by ``half`` - 1 px from the peak).
    Returns (ok, cu, cv, den_u, den_v, num_u, num_v): the linearised per-axis variance
    of the centroid is num / den^2 times the per-pixel noise variance."""
    rows, cols = win.shape
    inv2 = 1.0 / (2.0 * sw * sw)
    gx = np.empty(cols)
    gy = np.empty(rows)
    cu, cv = float(pu), float(pv)
    ok = False
    for _ in range(10):
        _gaussian(gx, x0 - cu, inv2)
        _gaussian(gy, y0 - cv, inv2)
        s = 0.0
        su = 0.0
        sv = 0.0
        for i in range(rows):
            for j in range(cols):
                wgt = gy[i] * win[i, j] * gx[j]
                s += wgt
                su += wgt * (x0 + j)
                sv += wgt * (y0 + i)
        if s <= 0.0:
            break
        nu, nv = su / s, sv / s
        if abs(nu - pu) > half - 1 or abs(nv - pv) > half - 1:
            break
        ok = True
        done = abs(nu - cu) < 2e-3 and abs(nv - cv) < 2e-3
        cu, cv = nu, nv
        if done:
            break
    if not ok:
        return False, float(pu), float(pv), 0.0, 0.0, 0.0, 0.0
    # the centroid solves sum w (x - c) I = 0: var = s_pix^2 sum w^2 (x - c)^2 / (sum I w (1 - (x - c)^2 / sw^2))^2
    _gaussian(gx, x0 - cu, inv2)
    _gaussian(gy, y0 - cv, inv2)
    sw2 = sw * sw
    den_u = 0.0
    den_v = 0.0
    for i in range(rows):
        dy = y0 + i - cv
        for j in range(cols):
            dx = x0 + j - cu
            v = win[i, j] * gx[j] * gy[i]
            den_u += v * (1.0 - dx * dx / sw2)
            den_v += v * (1.0 - dy * dy / sw2)
    sx2 = 0.0
    wx2 = 0.0
    for j in range(cols):
        dx = x0 + j - cu
        sx2 += gx[j] * gx[j]
        wx2 += gx[j] * gx[j] * dx * dx
    sy2 = 0.0
    wy2 = 0.0
    for i in range(rows):
        dy = y0 + i - cv
        sy2 += gy[i] * gy[i]
        wy2 += gy[i] * gy[i] * dy * dy
    return True, cu, cv, den_u, den_v, wx2 * sy2, wy2 * sx2


# ---------------------------------------------------------------------- the model's start
@njit(cache=True, nogil=True)
def median_of_frames(stack: NDArray, out: F32) -> None:
    """out = the per-pixel median of the (n, rows, cols) stack (the mean of the two
    middle values for an even n), as np.median over axis 0 gives it: the rows of the
    n frames sorted by an odd-even transposition network (whole rows at a time)."""
    n, rows, cols = stack.shape
    lo_i, hi_i = (n - 1) // 2, n // 2
    tmp = np.empty((n, cols), np.float32)
    half = np.float32(0.5)
    for i in range(rows):
        for k in range(n):
            src = stack[k, i]
            dst = tmp[k]
            for j in range(cols):
                dst[j] = src[j]
        for rnd in range(n):
            for k in range(rnd % 2, n - 1, 2):
                a, b = tmp[k], tmp[k + 1]
                for j in range(cols):
                    x, y = a[j], b[j]
                    a[j] = min(x, y)
                    b[j] = max(x, y)
        lo, hi = tmp[lo_i], tmp[hi_i]
        o = out[i]
        for j in range(cols):
            o[j] = (lo[j] + hi[j]) * half


# ---------------------------------------------------------------------- components
@njit(cache=True, nogil=True)
def component_peak(labels: NDArray[np.int32], zsub: F32, i: int, cx: int, cy: int, cw: int, chh: int,
                   area: int) -> tuple[int, int, float, float]:
    """Component i of ``labels`` within its box (cx, cy, cw, chh): the (column, row) of
    its largest zsub (the first in row order when tied), that value, and its elongation:
    the square root of the ratio of the eigenvalues of its pixels' 2 x 2 covariance
    (a pixel adds 1/12 per axis); 1 below 5 pixels."""
    best = -1.0
    bu, bv = cx, cy
    n = 0
    su = 0.0
    sv = 0.0
    for y in range(cy, cy + chh):
        for x in range(cx, cx + cw):
            if labels[y, x] == i:
                z = zsub[y, x]
                if z > best:
                    best, bu, bv = z, x, y
                n += 1
                su += x
                sv += y
    elong = 1.0
    if area >= 5 and n > 0:
        mu, mv = su / n, sv / n
        sxx = syy = sxy = 0.0
        for y in range(cy, cy + chh):
            for x in range(cx, cx + cw):
                if labels[y, x] == i:
                    dx, dy = x - mu, y - mv
                    sxx += dx * dx
                    syy += dy * dy
                    sxy += dx * dy
        sxx, syy, sxy = sxx / area, syy / area, sxy / area
        tr, det = sxx + syy, sxx * syy - sxy * sxy
        disc = math.sqrt(max(tr * tr / 4.0 - det, 0.0))
        lo, hi = tr / 2.0 - disc + 1.0 / 12.0, tr / 2.0 + disc + 1.0 / 12.0
        elong = math.sqrt(hi / lo)
    return bu, bv, best, elong


# ---------------------------------------------------------------------- spatial detector
@njit(cache=True, nogil=True)
def _reflect(p: int, n: int) -> int:
    # OpenCV's BORDER_REFLECT (... b a | a b c ... y z | z y ...), any overshoot
    period = 2 * n
    p %= period
    return p if p < n else period - 1 - p


@njit(cache=True, nogil=True)
def spatial_maps(f: F32, ff: F32, box: int, offset: int, floor_var: float, var_gain: float
                 ) -> tuple[F32, F32, F32, F32]:
    """The spatial detector's maps (:func:`~ols_app.engine.vision.background.spatial_maps`):
    f the frame, ff its 3x3 binomial; in each box x box window (borders reflected) a
    plane fitted to ff, the window's variance about it; per pixel the four windows
    centred ``offset`` px off it diagonally, the quietest one's plane extended to the
    pixel as the background, the four variances' mean times var_gain (at least
    floor_var) as the deviation. Returns (r, rf, z2, var): f and ff less the background,
    rf^2 / var, var."""
    rows, cols = f.shape
    half = box // 2
    n = float(box * box)
    sxx = 0.0
    for d in range(-half, half + 1):
        sxx += d * d
    sxx *= box
    inv_n = 1.0 / n
    inv_sxx = 1.0 / sxx
    corr = n / (n - 3.0)
    var = np.empty((rows, cols), np.float32)
    mean = np.empty((rows, cols), np.float32)
    bx = np.empty((rows, cols), np.float32)
    by = np.empty((rows, cols), np.float32)
    # the window's column sums, with reflected ends (float64: the variance is a small
    # difference of large sums)
    vs = np.empty(cols + 2 * half)
    vs2 = np.empty(cols + 2 * half)
    vgy = np.empty(cols + 2 * half)
    cidx = np.empty(cols + 2 * half, np.int64)
    for j in range(cols + 2 * half):
        cidx[j] = _reflect(j - half, cols)
    # running sums down the rows and along each row (a window's sums from the last
    # one's: what enters less what leaves; the ramp-weighted sums shift by the plain one)
    width = cols + 2 * half
    for j in range(width):
        vs[j] = vs2[j] = vgy[j] = 0.0
    for dy in range(-half, half + 1):
        row = ff[_reflect(dy, rows)]
        for j in range(width):
            v = float(row[cidx[j]])
            vs[j] += v
            vs2[j] += v * v
            vgy[j] += dy * v
    for y in range(rows):
        if y > 0:
            out_row = ff[_reflect(y - 1 - half, rows)]
            in_row = ff[_reflect(y + half, rows)]
            for j in range(width):
                a, b = float(out_row[cidx[j]]), float(in_row[cidx[j]])
                vs[j] += b - a
                vs2[j] += b * b - a * a
                # sum (k - y) v_k over the window: the old one's with every weight one
                # less (less the new plain sum), the leaving row's and the entering one's
                vgy[j] += half * a + (half + 1) * b - vs[j]
        s_ = 0.0
        s2 = 0.0
        gx = 0.0
        gy = 0.0
        for k in range(2 * half + 1):
            s_ += vs[k]
            s2 += vs2[k]
            gx += (k - half) * vs[k]
            gy += vgy[k]
        for x in range(cols):
            if x > 0:
                a, b = vs[x - 1], vs[x + 2 * half]
                s_ += b - a
                s2 += vs2[x + 2 * half] - vs2[x - 1]
                gy += vgy[x + 2 * half] - vgy[x - 1]
                gx += half * a + (half + 1) * b - s_
            m = s_ * inv_n
            b_x, b_y = gx * inv_sxx, gy * inv_sxx
            var[y, x] = ((s2 * inv_n - m * m) - (b_x * gx + b_y * gy) * inv_n) * corr
            mean[y, x], bx[y, x], by[y, x] = m, b_x, b_y
    r = np.empty((rows, cols), np.float32)
    rf = np.empty((rows, cols), np.float32)
    z2 = np.empty((rows, cols), np.float32)
    out_var = np.empty((rows, cols), np.float32)
    gain = np.float32(var_gain / 4.0)
    floor = np.float32(floor_var)
    for y in range(rows):
        ya, yb = _reflect(y - offset, rows), _reflect(y + offset, rows)
        for x in range(cols):
            xa, xb = _reflect(x - offset, cols), _reflect(x + offset, cols)
            v1 = np.float32(0.0)
            vsum = np.float32(0.0)
            best = np.float32(0.0)
            first = True
            for q in range(4):  # (dy, dx): (-o, -o), (-o, o), (o, -o), (o, o)
                yy = ya if q < 2 else yb
                xx = xa if q % 2 == 0 else xb
                dy = -offset if q < 2 else offset
                dx = -offset if q % 2 == 0 else offset
                vv = var[yy, xx]
                pm = (mean[yy, xx] + np.float32(-dx) * bx[yy, xx]) + np.float32(-dy) * by[yy, xx]
                if first:
                    v1, vsum, best, first = vv, vv, pm, False
                else:
                    if vv < v1:
                        best = pm
                    v1 = min(vv, v1)
                    vsum += vv
            vo = max(vsum * gain, floor)
            fr = ff[y, x] - best
            out_var[y, x] = vo
            rf[y, x] = fr
            r[y, x] = f[y, x] - best
            z2[y, x] = fr * fr / vo
    return r, rf, z2, out_var
