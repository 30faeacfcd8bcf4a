"""The sky background's fused kernels against the OpenCV and numpy steps they replace."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from ols_app.engine.vision import kernels as K

NO_MASK = np.zeros((0, 0), np.uint8)
BINOMIAL = np.array([0.25, 0.5, 0.25], np.float32)


def _frame(rows: int, cols: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:rows, 0:cols]
    sky = 120.0 + 0.05 * xx - 0.03 * yy + 15.0 * np.sin(xx / 37.0) * np.cos(yy / 23.0)
    image = np.clip(sky + rng.normal(0.0, 2.0, (rows, cols)), 0, 255).astype(np.uint8)
    mean = (sky + rng.normal(0.0, 0.5, (rows, cols))).astype(np.float32)
    mask = np.ones((rows, cols), np.uint8)
    mask[rows * 3 // 4:, : cols // 3] = 0  # some ground
    return image, mean, mask


def _blocks(rows: int, cols: int, bh: int, bw: int):
    row_of, col_of = K.block_map(rows, bh), K.block_map(cols, bw)
    return row_of, col_of, K.first_pixels(col_of, bw), K.block_counts(row_of, col_of, bh, bw)


def _block_sum_numpy(a: np.ndarray, row_of: np.ndarray, col_of: np.ndarray, bh: int, bw: int) -> np.ndarray:
    out = np.zeros((bh, bw), np.float64)
    np.add.at(out, (row_of[:, None], col_of[None, :]), a.astype(np.float64))
    return out


@pytest.mark.parametrize("rows, cols", [(96, 128), (61, 83)])
@pytest.mark.parametrize("kappa", [0.0, 0.4])
@pytest.mark.parametrize("masked", [False, True])
def test_residual_is_the_frame_less_the_sharpened_mean_with_its_block_sums(rows, cols, kappa, masked):
    image, mean, mask = _frame(rows, cols)
    bh, bw = rows // 6, cols // 6
    row_of, col_of, col_first, _ = _blocks(rows, cols, bh, bw)
    r = np.empty((rows, cols), np.float32)
    sums = np.full((bh, bw), 99.0, np.float32)  # zeroed by the kernel
    K.residual(image, mean, kappa, mask if masked else NO_MASK, row_of, col_first, r, sums)
    lap = cv2.Laplacian(mean, cv2.CV_32F, ksize=1)
    expected = image.astype(np.float32) - mean + np.float32(kappa) * lap
    np.testing.assert_allclose(r, expected, atol=1e-4)
    src = expected * mask if masked else expected
    np.testing.assert_allclose(sums, _block_sum_numpy(src, row_of, col_of, bh, bw), atol=2e-3)
    # block_sums does the same for any float image
    again = np.zeros_like(sums)
    K.block_sums(expected, mask if masked else NO_MASK, row_of, col_first, again)
    np.testing.assert_allclose(again, sums, atol=2e-3)


def test_sharpen_sums_are_the_sparse_grids_dot_products():
    image, mean, _ = _frame(97, 131)
    rl, ll = K.sharpen_sums(image, mean, 4)
    lap = cv2.Laplacian(mean, cv2.CV_32F, ksize=1)[::4, ::4].astype(np.float64)
    r = (image.astype(np.float32) - mean)[::4, ::4].astype(np.float64)
    assert rl == pytest.approx(float((r * lap).sum()), rel=1e-5)
    assert ll == pytest.approx(float((lap * lap).sum()), rel=1e-5)


@pytest.mark.parametrize("rows, cols, sr, sc", [(960, 1280, 160, 213), (100, 90, 16, 15), (37, 53, 5, 8)])
def test_upsampling_matches_opencvs_bilinear_resize(rows, cols, sr, sc):
    rng = np.random.default_rng(3)
    small = rng.normal(0.0, 5.0, (sr, sc)).astype(np.float32)
    r = rng.normal(0.0, 1.0, (rows, cols)).astype(np.float32)
    expected = r - cv2.resize(small, (cols, rows), interpolation=cv2.INTER_LINEAR)
    K.subtract_upsampled(r, small, *K.linear_taps(rows, sr), *K.linear_taps(cols, sc))
    np.testing.assert_allclose(r, expected, atol=1e-4)


def _significance(image, mean, kappa, small, mask, inv_var, cell_row, cell_col, threshold2, cand, points,
                  n_before, r, rf, z2, cell_sum, write_maps=True, point_z2=None):
    """The background's two passes: the residual, then its significance."""
    rows, cols = mean.shape
    sr, sc = small.shape
    row_of, _, col_first, _ = _blocks(rows, cols, sr, sc)
    K.residual(image, mean, kappa, mask, row_of, col_first, r, np.zeros_like(small))
    if point_z2 is None:
        point_z2 = np.empty(len(points), np.float32)
    return K.significance(r, small, *K.linear_taps(rows, sr), *K.linear_taps(cols, sc), mask,
                          inv_var, cell_row, cell_col, K.first_pixels(cell_col, inv_var.shape[1]), threshold2, 9.0,
                          rf, z2, cand, points, point_z2, n_before, cell_sum, write_maps)


@pytest.mark.parametrize("rows, cols, cell", [(96, 128, 4), (61, 83, 4)])
@pytest.mark.parametrize("kappa", [0.0, 0.3])
@pytest.mark.parametrize("masked", [False, True])
def test_significance_pass_equals_the_opencv_chain(rows, cols, cell, kappa, masked):
    rng = np.random.default_rng(5)
    image, mean, mask = _frame(rows, cols)
    image[30, 40] = 250  # a target or two
    image[10:12, 70:72] = 40
    bh, bw = rows // 6, cols // 6
    small = rng.normal(0.0, 0.5, (bh, bw)).astype(np.float32)
    ch, cw = -(-rows // cell), -(-cols // cell)
    cell_row, cell_col = K.block_map(rows, ch), K.block_map(cols, cw)
    inv_var = (1.0 / rng.uniform(0.5, 2.0, (ch, cw))).astype(np.float32)
    m = mask if masked else NO_MASK
    r, rf, z2 = (np.empty((rows, cols), np.float32) for _ in range(3))
    cand = np.full((rows, cols), 7, np.uint8)  # cleared: its pixels were not all listed
    points = np.empty((1000, 2), np.int32)
    cell_sum = np.full((ch, cw), 5.0, np.float32)
    n = _significance(image, mean, kappa, small, m, inv_var, cell_row, cell_col, 9.0, cand, points, 10**9,
                      r, rf, z2, cell_sum)
    lap = cv2.Laplacian(mean, cv2.CV_32F, ksize=1)
    flat = (image.astype(np.float32) - mean + np.float32(kappa) * lap
            - cv2.resize(small, (cols, rows), interpolation=cv2.INTER_LINEAR))
    np.testing.assert_allclose(r, flat, atol=1e-4)
    rf_cv = cv2.sepFilter2D(flat, cv2.CV_32F, BINOMIAL, BINOMIAL, borderType=cv2.BORDER_REPLICATE)
    np.testing.assert_allclose(rf, rf_cv, atol=1e-4)
    z2_np = rf_cv * rf_cv * inv_var[cell_row[:, None], cell_col[None, :]]
    np.testing.assert_allclose(z2, z2_np, rtol=1e-4, atol=1e-4)
    above = (z2 > 9.0) & (mask.astype(bool) if masked else True)
    assert np.array_equal(cand, np.where(above, 255, 0).astype(np.uint8))
    assert n == int(above.sum()) and n > 2
    listed = {tuple(p) for p in points[:n].tolist()}
    assert listed == {(int(u), int(v)) for v, u in zip(*np.nonzero(above))}
    clipped = np.minimum(z2, 9.0) * (mask if masked else 1)
    np.testing.assert_allclose(cell_sum, _block_sum_numpy(clipped, cell_row, cell_col, ch, cw), rtol=1e-4, atol=1e-3)
    # the next frame clears the listed pixels of the last one before marking its own
    image1, mean1, _ = _frame(rows, cols, seed=1)
    n1 = _significance(image1, mean1, kappa, small, m, inv_var, cell_row, cell_col, 9.0, cand, points, n,
                       r, rf, z2, cell_sum)
    above1 = (z2 > 9.0) & (mask.astype(bool) if masked else True)
    assert np.array_equal(cand, np.where(above1, 255, 0).astype(np.uint8)) and n1 == int(above1.sum())
    # more candidate pixels than the list holds: all counted, as many listed as fit
    few = np.empty((2, 2), np.int32)
    n2 = _significance(image, mean, kappa, small, m, inv_var, cell_row, cell_col, 0.01, cand, few, n1,
                       r, rf, z2, cell_sum)
    assert n2 == int(np.count_nonzero(cand)) > 2
    # and the frame after that clears it all
    flat_sky = np.round(mean).clip(0, 255).astype(np.uint8)
    _significance(flat_sky, flat_sky.astype(np.float32), 0.0, np.zeros_like(small), m, inv_var, cell_row, cell_col,
                  9.0, cand, few, n2, r, rf, z2, cell_sum)
    assert not cand.any()


@pytest.mark.parametrize("kappa, masked", [(0.0, False), (0.3, True)])
def test_the_maps_made_in_windows_are_the_whole_frames_maps(kappa, masked):
    """The search pass writes no maps; windows of them made afterwards hold the very
    values the whole-frame pass writes, at the frame's edges too; so do the listed
    candidates' z2, and the candidates and cell sums are the same."""
    rows, cols, cell = 96, 130, 4
    rng = np.random.default_rng(11)
    image, mean, mask = _frame(rows, cols, seed=4)
    image[40:42, 50:52] = 30
    bh, bw = rows // 6, cols // 6
    small = rng.normal(0.0, 0.5, (bh, bw)).astype(np.float32)
    ch, cw = rows // cell, -(-cols // cell)
    cell_row, cell_col = K.block_map(rows, ch), K.block_map(cols, cw)
    inv_var = (1.0 / rng.uniform(0.5, 2.0, (ch, cw))).astype(np.float32)
    m = mask if masked else NO_MASK
    whole = [np.empty((rows, cols), np.float32) for _ in range(3)]
    cand_w, cand_s = np.zeros((rows, cols), np.uint8), np.zeros((rows, cols), np.uint8)
    pts_w, pts_s = np.empty((500, 2), np.int32), np.empty((500, 2), np.int32)
    pz_s = np.empty(500, np.float32)
    sums_w, sums_s = np.empty((ch, cw), np.float32), np.empty((ch, cw), np.float32)
    n_w = _significance(image, mean, kappa, small, m, inv_var, cell_row, cell_col, 4.0, cand_w, pts_w, 0,
                        *whole, sums_w)
    raw = np.empty((rows, cols), np.float32)
    untouched = [np.full((rows, cols), -7.0, np.float32) for _ in range(2)]
    n_s = _significance(image, mean, kappa, small, m, inv_var, cell_row, cell_col, 4.0, cand_s, pts_s, 0,
                        raw, *untouched, sums_s, write_maps=False, point_z2=pz_s)
    assert all((u == -7.0).all() for u in untouched)
    assert n_s == n_w > 3
    assert np.array_equal(cand_s, cand_w) and np.array_equal(pts_s[:n_s], pts_w[:n_w])
    assert np.array_equal(sums_s, sums_w)
    assert np.array_equal(pz_s[:n_s], whole[2][pts_w[:n_w, 1], pts_w[:n_w, 0]])
    made = [np.full((rows, cols), np.nan, np.float32) for _ in range(3)]
    windows = [(0, 0, 9, 7), (cols - 5, rows - 8, cols + 3, rows), (44, 35, 60, 47), (-4, 20, 3, 30)]
    for c0, r0, c1, r1 in windows:
        K.maps_window(raw, small, *K.linear_taps(rows, bh), *K.linear_taps(cols, bw), inv_var, cell_row, cell_col,
                      c0, r0, c1, r1, *made)
    for c0, r0, c1, r1 in windows:
        sl = np.s_[max(r0, 0):min(r1, rows), max(c0, 0):min(c1, cols)]
        for got, want in zip(made, whole):
            assert np.array_equal(got[sl], want[sl])
    outside = np.isnan(made[0])
    assert outside.sum() > rows * cols * 0.8  # nothing else was written


def test_redo_cells_fills_the_boxes_pixels_once_where_boxes_overlap():
    rng = np.random.default_rng(8)
    rows, cols, cell = 40, 48, 4
    z2 = rng.chisquare(1, (rows, cols)).astype(np.float32)
    _, _, mask = _frame(rows, cols)
    ch, cw = rows // cell, cols // cell
    cell_row, cell_col = K.block_map(rows, ch), K.block_map(cols, cw)
    boxes = np.array([[5, 6, 14, 13], [10, 9, 20, 18], [-3, 30, 3, 45]], np.int64)  # overlapping, clipped
    cell_sum = _block_sum_numpy(np.minimum(z2, 9.0) * mask, cell_row, cell_col, ch, cw).astype(np.float32)
    K.redo_cells(z2, mask, boxes, 0.8, 9.0, K.first_pixels(cell_row, ch), K.first_pixels(cell_col, cw),
                 cell_row, cell_col, cell_sum)
    filled = np.minimum(z2, 9.0)
    for c0, r0, c1, r1 in boxes:
        filled[max(r0, 0):r1, max(c0, 0):c1] = 0.8
    np.testing.assert_allclose(cell_sum, _block_sum_numpy(filled * mask, cell_row, cell_col, ch, cw), rtol=1e-5)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
def test_block_means_equal_opencvs_area_resize_on_whole_blocks(dtype):
    rng = np.random.default_rng(9)
    image = rng.integers(0, 250, (96, 128)).astype(dtype)
    row_of, col_of, col_first, counts = _blocks(96, 128, 12, 16)
    out = np.empty((12, 16), np.float32)
    K.block_means(image, row_of, col_first, counts, out)
    expected = cv2.resize(image.astype(np.float32), (16, 12), interpolation=cv2.INTER_AREA)
    np.testing.assert_allclose(out, expected, rtol=1e-5)


@pytest.mark.parametrize("n", [1, 2, 7, 8, 11])
@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
def test_median_of_frames_is_numpys_median(n, dtype):
    rng = np.random.default_rng(n)
    stack = rng.integers(0, 255, (n, 13, 17)).astype(dtype)
    if dtype == np.float32:
        stack += rng.random(stack.shape).astype(np.float32)
    out = np.empty((13, 17), np.float32)
    K.median_of_frames(stack, out)
    np.testing.assert_allclose(out, np.median(stack.astype(np.float32), axis=0), rtol=1e-6)


def _spatial_maps_opencv(f, floor_var):
    """The spatial detector's maps step by step with OpenCV (the kernel's reference; the
    window sums in float64, as the kernel takes them)."""
    ff32 = cv2.sepFilter2D(f, cv2.CV_32F, BINOMIAL, BINOMIAL, borderType=cv2.BORDER_REPLICATE)
    ff = ff32.astype(np.float64)
    q, o = 15, 12
    n = float(q * q)
    ramp = np.arange(-(q // 2), q // 2 + 1, dtype=np.float64)
    ones = np.ones(q)
    sxx = float(q * np.sum(ramp * ramp))
    m = cv2.blur(ff, (q, q), borderType=cv2.BORDER_REFLECT)
    m2 = cv2.blur(ff * ff, (q, q), borderType=cv2.BORDER_REFLECT)
    gx = cv2.sepFilter2D(ff, cv2.CV_64F, ramp, ones, borderType=cv2.BORDER_REFLECT)
    gy = cv2.sepFilter2D(ff, cv2.CV_64F, ones, ramp, borderType=cv2.BORDER_REFLECT)
    bx, by = gx / sxx, gy / sxx
    var = ((m2 - m * m) - (bx * gx + by * gy) / n) * (n / (n - 3.0))
    ff = ff32
    h, w = f.shape
    planes = [cv2.copyMakeBorder(a, o, o, o, o, cv2.BORDER_REFLECT) for a in (var, m, bx, by)]
    v1 = vsum = best = None
    for dy in (-o, o):
        for dx in (-o, o):
            vv, mm, xx, yy = (a[o + dy:o + dy + h, o + dx:o + dx + w] for a in planes)
            pm = mm - dx * xx - dy * yy
            if v1 is None:
                v1, vsum, best = vv.copy(), vv.copy(), pm
                continue
            best = np.where(vv < v1, pm, best)
            v1 = np.minimum(vv, v1)
            vsum = vsum + vv
    var = np.maximum(vsum * np.float32(1.54 / 4.0), np.float32(floor_var))
    rf = ff - best
    return f - best, rf, rf * rf / var, var


@pytest.mark.parametrize("rows, cols", [(120, 160), (41, 37), (9, 13)])
def test_spatial_maps_equal_the_opencv_steps(rows, cols):
    image, _, _ = _frame(rows, cols, seed=2)
    f = image.astype(np.float32)
    f[rows // 2, cols // 3] -= 40.0
    from ols_app.engine.vision.background import spatial_maps
    got = spatial_maps(f, 1.0)
    want = _spatial_maps_opencv(f, 1.0)
    for g, w_ in zip(got, want):
        np.testing.assert_allclose(g, w_, rtol=2e-3, atol=2e-3)
