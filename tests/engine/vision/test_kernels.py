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
    K.block_sums(r, mask if masked else NO_MASK, row_of, col_first, again)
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


@pytest.mark.parametrize("rows, cols, cell", [(96, 128, 4), (61, 83, 4)])
@pytest.mark.parametrize("masked", [False, True])
def test_significance_pass_equals_the_opencv_chain(rows, cols, cell, masked):
    rng = np.random.default_rng(5)
    r = rng.normal(0.0, 2.0, (rows, cols)).astype(np.float32)
    r[30, 40] += 40.0  # a target or two
    r[10:12, 70:72] -= 30.0
    bh, bw = rows // 6, cols // 6
    small = rng.normal(0.0, 0.5, (bh, bw)).astype(np.float32)
    ch, cw = -(-rows // cell), -(-cols // cell)
    cell_row, cell_col = K.block_map(rows, ch), K.block_map(cols, cw)
    inv_var = (1.0 / rng.uniform(0.5, 2.0, (ch, cw))).astype(np.float32)
    _, _, mask = _frame(rows, cols)
    m = mask if masked else NO_MASK
    rf, z2 = np.empty_like(r), np.empty_like(r)
    cand = np.full((rows, cols), 7, np.uint8)
    points = np.empty((1000, 2), np.int32)
    cell_sum = np.full((ch, cw), 5.0, np.float32)
    flat = r - cv2.resize(small, (cols, rows), interpolation=cv2.INTER_LINEAR)
    n = K.significance(r, small, *K.linear_taps(rows, bh), *K.linear_taps(cols, bw), m, inv_var, cell_row,
                       cell_col, K.first_pixels(cell_col, cw), 9.0, 9.0, rf, z2, cand, points, cell_sum)
    np.testing.assert_allclose(r, flat, atol=1e-4)
    rf_cv = cv2.sepFilter2D(flat, cv2.CV_32F, BINOMIAL, BINOMIAL, borderType=cv2.BORDER_REPLICATE)
    np.testing.assert_allclose(rf, rf_cv, atol=1e-4)
    z2_np = rf_cv * rf_cv * inv_var[cell_row[:, None], cell_col[None, :]]
    np.testing.assert_allclose(z2, z2_np, rtol=1e-4, atol=1e-5)
    above = (z2 > 9.0) & (mask.astype(bool) if masked else True)
    assert np.array_equal(cand, np.where(above, 255, 0).astype(np.uint8))
    assert n == int(above.sum()) and n > 2
    listed = {tuple(p) for p in points[:n].tolist()}
    assert listed == {(int(u), int(v)) for v, u in zip(*np.nonzero(above))}
    clipped = np.minimum(z2, 9.0) * (mask if masked else 1)
    np.testing.assert_allclose(cell_sum, _block_sum_numpy(clipped, cell_row, cell_col, ch, cw), rtol=1e-4, atol=1e-3)
    # more candidate pixels than the list holds: all counted, as many listed as fit
    few = np.empty((2, 2), np.int32)
    r2 = rng.normal(0.0, 2.0, (rows, cols)).astype(np.float32)
    n2 = K.significance(r2, small, *K.linear_taps(rows, bh), *K.linear_taps(cols, bw), m, inv_var, cell_row,
                        cell_col, K.first_pixels(cell_col, cw), 0.01, 9.0, rf, z2, cand, few, cell_sum)
    assert n2 == int(np.count_nonzero(cand)) > 2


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
