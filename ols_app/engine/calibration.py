"""Intrinsic camera calibration from views of a chessboard or a ChArUco board.

A :class:`CalibrationSession` collects views (live frames or image files read by the
caller), finds the board in each (``cv2.findChessboardCornersSB`` or the ChArUco
detector), keeps a coverage grid of the image cells the board's corners have reached
(lens distortion is only measured where corners have been) and, once enough views are
in, calibrates with ``cv2.calibrateCameraExtended``: a :class:`CalibrationResult` with
the :class:`CameraModel`, the RMS reprojection error, per-view errors and the standard
deviations of fx, fy, cx, cy.

:func:`render_board` draws a board as a given :class:`CameraModel` would see it at a
given pose (exactly, distortion included, anti-aliased by supersampling), and
:func:`board_poses` makes a varied set of poses that keep the whole board in view; tests
and the simulator use them to calibrate against a known camera.

Board poses follow OpenCV: ``x_cam = R(rvec) @ X_board + tvec`` in OpenCV's camera frame
(x right, y down, z forward), board points on its z = 0 plane, metres.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import RectBivariateSpline

from ols_app.engine.camera_model import CameraModel
from ols_app.engine.errors import GeometryError
from ols_app.engine.vision.errors import VisionError

__all__ = [
    "ChessboardSpec",
    "CharucoSpec",
    "ViewResult",
    "CalibrationResult",
    "CalibrationSession",
    "MIN_VIEWS",
    "RECOMMENDED_VIEWS",
    "TARGET_COVERAGE",
    "render_board",
    "board_poses",
]

FloatArray = NDArray[np.float64]

#: Fewest views with the board found that calibrate() accepts.
MIN_VIEWS = 6
#: Views a good calibration should have (progress reaches 1 with these and the coverage).
RECOMMENDED_VIEWS = 12
#: Fraction of the coverage grid's cells the corners should have reached.
TARGET_COVERAGE = 0.7


def _int(name: str, value: Any, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < lo:
        raise GeometryError(f"{name} must be an integer >= {lo}, got {value!r}")
    return int(value)


def _length(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (math.isfinite(value) and value > 0):
        raise GeometryError(f"{name} must be a positive length in metres, got {value!r}")
    return float(value)


# ---------------------------------------------------------------------- boards
@dataclass(frozen=True)
class ChessboardSpec:
    """A chessboard: ``cols`` x ``rows`` INNER corners, squares ``square`` m wide.

    The printed board has (cols + 1) x (rows + 1) squares; its first inner corner is the
    origin, x along the columns, y along the rows.
    """

    cols: int
    rows: int
    square: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "cols", _int("cols (inner corners)", self.cols, 3))
        object.__setattr__(self, "rows", _int("rows (inner corners)", self.rows, 3))
        object.__setattr__(self, "square", _length("square", self.square))

    @property
    def corner_count(self) -> int:
        return self.cols * self.rows

    def object_points(self) -> FloatArray:
        """Board coordinates (N, 3) m of the inner corners, row by row."""
        j, i = np.mgrid[0:self.rows, 0:self.cols]
        return np.stack([i.ravel() * self.square, j.ravel() * self.square, np.zeros(i.size)], axis=-1)

    def extent(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) m of the printed squares in board coordinates."""
        s = self.square
        return (-s, -s, self.cols * s, self.rows * s)


_ARUCO_DICTS = {name: getattr(cv2.aruco, name) for name in dir(cv2.aruco) if name.startswith("DICT_")}


@dataclass(frozen=True)
class CharucoSpec:
    """A ChArUco board: ``squares_x`` x ``squares_y`` squares of ``square`` m with ArUco
    markers of ``marker`` m from ``dictionary`` (an OpenCV name such as "DICT_5X5_100").
    Its corners can be found when part of the board is hidden."""

    squares_x: int
    squares_y: int
    square: float
    marker: float
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self) -> None:
        object.__setattr__(self, "squares_x", _int("squares_x", self.squares_x, 3))
        object.__setattr__(self, "squares_y", _int("squares_y", self.squares_y, 3))
        object.__setattr__(self, "square", _length("square", self.square))
        object.__setattr__(self, "marker", _length("marker", self.marker))
        if self.marker >= self.square:
            raise GeometryError(f"marker ({self.marker} m) must be smaller than square ({self.square} m)")
        if self.dictionary not in _ARUCO_DICTS:
            raise GeometryError(f"unknown ArUco dictionary {self.dictionary!r}; e.g. DICT_4X4_50, DICT_5X5_100, "
                                "DICT_6X6_250")
        markers = (self.squares_x * self.squares_y) // 2
        capacity = int(self.dictionary.rsplit("_", 1)[1]) if self.dictionary.rsplit("_", 1)[1].isdigit() else 1 << 30
        if markers > capacity:
            raise GeometryError(f"{self.dictionary} has {capacity} markers; the board needs {markers}")

    @property
    def board(self) -> Any:
        """The cv2.aruco.CharucoBoard (made on each call; cheap)."""
        d = cv2.aruco.getPredefinedDictionary(_ARUCO_DICTS[self.dictionary])
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square, self.marker, d)

    @property
    def corner_count(self) -> int:
        return (self.squares_x - 1) * (self.squares_y - 1)

    def object_points(self) -> FloatArray:
        """Board coordinates (N, 3) m of the chessboard corners, in ChArUco id order."""
        return np.asarray(self.board.getChessboardCorners(), dtype=float).reshape(-1, 3)

    def extent(self) -> tuple[float, float, float, float]:
        return (0.0, 0.0, self.squares_x * self.square, self.squares_y * self.square)


Board = ChessboardSpec | CharucoSpec


def _check_board(board: Any) -> Board:
    if not isinstance(board, (ChessboardSpec, CharucoSpec)):
        raise GeometryError(f"board must be a ChessboardSpec or a CharucoSpec, got {type(board).__name__}")
    return board


def _gray8(image: Any, name: str = "image") -> NDArray[np.uint8]:
    if not isinstance(image, np.ndarray):
        raise VisionError(f"{name} must be a numpy array (grey or BGR), got {type(image).__name__}")
    if image.size == 0 or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (1, 3, 4)):
        raise VisionError(f"{name} must be (H, W) grey or (H, W, 1|3|4) colour, got shape {image.shape}")
    img = image
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype in (np.float32, np.float64):
        img = np.clip(img, 0, 255).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise VisionError(f"{name} must have dtype uint8, uint16 or float, got {img.dtype}")
    if img.ndim == 3:
        if img.shape[2] == 1:
            img = img[:, :, 0]
        else:
            code = cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
            img = cv2.cvtColor(np.ascontiguousarray(img), code)
    return np.ascontiguousarray(img)


# ---------------------------------------------------------------------- session
@dataclass(frozen=True)
class ViewResult:
    """What one added view gave: ``found`` whether the board was found, ``corners`` (N, 2)
    px and ``ids`` (N,) indices into the board's object points, ``accepted`` whether the
    view is kept for calibration, ``new_cells`` coverage cells it reached first,
    ``coverage`` the session's coverage after it, ``message`` for the technician."""

    found: bool
    accepted: bool
    corners: FloatArray
    ids: NDArray[np.intp]
    new_cells: int
    coverage: float
    message: str


@dataclass(frozen=True)
class CalibrationResult:
    """Result of a calibration: the ``camera`` model, ``rms`` reprojection error (px),
    ``per_view_errors`` (px, RMS per view in the order added), ``std`` 1-sigma (px) of
    fx, fy, cx, cy, ``dist_std`` of the distortion coefficients, ``views`` used and the
    grid ``coverage`` reached."""

    camera: CameraModel
    rms: float
    per_view_errors: tuple[float, ...]
    std: dict[str, float]
    dist_std: tuple[float, ...]
    views: int
    coverage: float

    def summary(self) -> str:
        c = self.camera
        return (f"fx {c.fx:.2f} ± {self.std['fx']:.2f} px, fy {c.fy:.2f} ± {self.std['fy']:.2f} px, "
                f"cx {c.cx:.2f} ± {self.std['cx']:.2f}, cy {c.cy:.2f} ± {self.std['cy']:.2f} px; "
                f"dist {', '.join(f'{d:.4g}' for d in c.dist)}; reprojection rms {self.rms:.3f} px over "
                f"{self.views} views, coverage {self.coverage:.0%}")


_DISTORTION_FLAGS = {
    "none": cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST,
    "radial2": cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST,
    "k1k2p1p2": cv2.CALIB_FIX_K3,
    "k1k2p1p2k3": 0,
}


class CalibrationSession:
    """Collects views of one board from one camera and calibrates it.

    ``board`` a :class:`ChessboardSpec` or :class:`CharucoSpec`; ``grid`` (columns, rows)
    of the coverage grid; ``min_corners`` corners a (ChArUco) view needs to count
    (default: all of a chessboard, 8 of a ChArUco board); ``pixel_size`` (m) is passed to
    the resulting CameraModel (so it knows its focal length in metres).
    """

    def __init__(self, board: Board, grid: tuple[int, int] = (8, 6), min_corners: int | None = None,
                 pixel_size: float | None = None):
        self.board = _check_board(board)
        try:
            gc, gr = grid
        except (TypeError, ValueError):
            raise GeometryError(f"grid must be (columns, rows), got {grid!r}") from None
        self.grid = (_int("grid columns", gc, 1), _int("grid rows", gr, 1))
        if min_corners is None:
            min_corners = board.corner_count if isinstance(board, ChessboardSpec) else 8
        self.min_corners = _int("min_corners", min_corners, 4)
        self.pixel_size = None if pixel_size is None else _length("pixel_size", pixel_size)
        self.image_size: tuple[int, int] | None = None  # (width, height)
        self._object = board.object_points()
        self._views: list[tuple[FloatArray, NDArray[np.intp]]] = []
        self._cells = np.zeros((self.grid[1], self.grid[0]), dtype=bool)
        if isinstance(board, CharucoSpec):
            # Contour refinement of the markers' corners gives the best ChArUco corners.
            params = cv2.aruco.DetectorParameters()
            params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_CONTOUR
            self._detector = cv2.aruco.CharucoDetector(board.board, cv2.aruco.CharucoParameters(), params)

    # ------------------------------------------------------------------ state
    @property
    def views(self) -> int:
        """Views kept for calibration."""
        return len(self._views)

    def coverage(self) -> float:
        """Fraction of the coverage grid's cells that some kept view's corners reached."""
        return float(self._cells.mean())

    def coverage_grid(self) -> NDArray[np.bool_]:
        """(rows, columns) bool grid of the cells reached, for drawing over the stream."""
        return self._cells.copy()

    @property
    def progress(self) -> float:
        """0..1: the lesser of views / RECOMMENDED_VIEWS and coverage / TARGET_COVERAGE."""
        return float(min(1.0, self.views / RECOMMENDED_VIEWS, self.coverage() / TARGET_COVERAGE))

    @property
    def ready(self) -> bool:
        """Whether calibrate() has enough views (MIN_VIEWS)."""
        return self.views >= MIN_VIEWS

    def _cell_mask(self, corners: FloatArray) -> NDArray[np.bool_]:
        w, h = self.image_size  # type: ignore[misc]
        gc, gr = self.grid
        cols = np.clip(((corners[:, 0] + 0.5) / w * gc).astype(int), 0, gc - 1)
        rows = np.clip(((corners[:, 1] + 0.5) / h * gr).astype(int), 0, gr - 1)
        mask = np.zeros_like(self._cells)
        mask[rows, cols] = True
        return mask

    def _recompute_cells(self) -> None:
        self._cells[:] = False
        for corners, _ in self._views:
            self._cells |= self._cell_mask(corners)

    # ------------------------------------------------------------------ views
    def detect(self, image: Any) -> tuple[FloatArray, NDArray[np.intp]]:
        """Find the board: (corners (N, 2) px, ids (N,)); empty arrays when not found.

        Chessboard corners are refined with cv2.cornerSubPix in a window of 0.4 x the
        closest corner spacing: findChessboardCornersSB's own estimates are off by up to
        half a pixel on boards turned far from the camera, which biased the focal length
        by ~0.5 %. (ChArUco corners are refined by their detector: a wider window would
        reach the markers' edges; with only a few markers in view, as on a board half out
        of the picture, they can be off by most of a pixel.)
        """
        gray = _gray8(image)
        none = (np.zeros((0, 2)), np.zeros(0, dtype=np.intp))
        if isinstance(self.board, CharucoSpec):
            corners, ids, _, _ = self._detector.detectBoard(gray)
            if corners is None or ids is None or len(ids) == 0:
                return none
            return corners.reshape(-1, 2).astype(float), ids.reshape(-1).astype(np.intp)
        flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE
        ok, corners = cv2.findChessboardCornersSB(gray, (self.board.cols, self.board.rows), flags=flags)
        if not ok or corners is None:
            return none
        pts = corners.reshape(-1, 1, 2).astype(np.float32)
        d = np.linalg.norm(pts[:, None, 0, :] - pts[None, :, 0, :], axis=-1)
        np.fill_diagonal(d, np.inf)
        half = int(np.clip(0.4 * float(d.min()), 2, 10))
        criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
        pts = cv2.cornerSubPix(gray, pts, (half, half), (-1, -1), criteria)
        return pts.reshape(-1, 2).astype(float), np.arange(self.board.corner_count, dtype=np.intp)

    def add_view(self, image: Any) -> ViewResult:
        """Find the board in ``image`` (grey or BGR) and keep the view when it is usable."""
        gray = _gray8(image)
        size = (gray.shape[1], gray.shape[0])
        if self.image_size is not None and size != self.image_size:
            raise VisionError(f"image is {size[0]}x{size[1]} px but this session's views are "
                              f"{self.image_size[0]}x{self.image_size[1]}: one camera, one resolution")
        corners, ids = self.detect(gray)
        found = len(ids) > 0
        if len(ids) < self.min_corners:
            msg = ("board not found: show the whole board, sharp and evenly lit" if not found else
                   f"only {len(ids)} corners found (need {self.min_corners}): show more of the board")
            return ViewResult(found, False, corners, ids, 0, self.coverage(), msg)
        if self.image_size is None:
            self.image_size = size
        mask = self._cell_mask(corners)
        new = int((mask & ~self._cells).sum())
        self._views.append((corners, ids))
        self._cells |= mask
        msg = f"view {self.views}: {len(ids)} corners, {new} new cells, coverage {self.coverage():.0%}"
        if new == 0:
            msg += " (move the board to uncovered parts of the image)"
        return ViewResult(True, True, corners, ids, new, self.coverage(), msg)

    def remove_view(self, index: int) -> None:
        """Drop a kept view (e.g. one with a large per-view error)."""
        if isinstance(index, bool) or not isinstance(index, numbers.Integral) or not -self.views <= index < self.views:
            raise GeometryError(f"index must be a view index in [0, {self.views}), got {index!r}")
        del self._views[index]
        self._recompute_cells()

    # ------------------------------------------------------------------ calibration
    def calibrate(self, distortion: str = "k1k2p1p2", fix_aspect: bool = False) -> CalibrationResult:
        """Calibrate from the kept views with cv2.calibrateCameraExtended.

        ``distortion``: "none", "radial2" (k1, k2), "k1k2p1p2" (default) or "k1k2p1p2k3"
        (k3 overfits unless the views reach the image corners). ``fix_aspect`` holds
        fx/fy at 1 (square pixels). Raises GeometryError with fewer than MIN_VIEWS views.
        """
        if distortion not in _DISTORTION_FLAGS:
            raise GeometryError(f"distortion must be one of {', '.join(_DISTORTION_FLAGS)}, got {distortion!r}")
        if self.views < MIN_VIEWS:
            raise GeometryError(
                f"calibration needs at least {MIN_VIEWS} views with the board found, got {self.views} "
                f"({RECOMMENDED_VIEWS} recommended, covering {TARGET_COVERAGE:.0%} of the image)"
            )
        assert self.image_size is not None
        obj = [self._object[ids].astype(np.float32).reshape(-1, 1, 3) for _, ids in self._views]
        img = [c.astype(np.float32).reshape(-1, 1, 2) for c, _ in self._views]
        flags = _DISTORTION_FLAGS[distortion]
        k0 = None
        if fix_aspect:
            # OpenCV keeps the input's fx/fy ratio (values ignored without an intrinsic guess).
            flags |= cv2.CALIB_FIX_ASPECT_RATIO
            k0 = np.eye(3)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
        try:
            out = cv2.calibrateCameraExtended(obj, img, self.image_size, k0, None, flags=flags, criteria=criteria)
        except cv2.error as exc:
            raise GeometryError(f"calibration failed in OpenCV: {exc.err}; add views with the board tilted "
                                "towards and away from the camera") from None
        rms, k, dist, _, _, std_in, _, per_view = out
        std_in = np.asarray(std_in, dtype=float).ravel()
        dist5 = np.zeros(5)
        d = np.asarray(dist, dtype=float).ravel()
        dist5[: min(5, d.size)] = d[:5]
        w, h = self.image_size
        camera = CameraModel.from_calibration(k, dist5, w, h, pixel_size=self.pixel_size)
        std = dict(zip(("fx", "fy", "cx", "cy"), (float(x) for x in std_in[:4])))
        return CalibrationResult(camera, float(rms), tuple(float(e) for e in np.asarray(per_view).ravel()), std,
                                 tuple(float(x) for x in std_in[4:9]), self.views, self.coverage())


# ---------------------------------------------------------------------- synthetic views
_RAY_CACHE: dict[tuple[CameraModel, int], FloatArray] = {}


def _normalised_grid(camera: CameraModel, ss: int) -> FloatArray:
    """Undistorted normalised (x, y) (H*ss, W*ss, 2) of every supersampled pixel.

    With distortion, the camera's exact pixel_to_ray runs on a grid every 4 pixels and is
    interpolated (bicubic spline) in between: the map is smooth, the interpolation error
    is far below a thousandth of a pixel, and it is ~16x faster.
    """
    key = (camera, ss)
    if key in _RAY_CACHE:
        return _RAY_CACHE[key]
    cam = camera.scaled(ss) if ss != 1 else camera
    w, h = cam.width, cam.height
    if camera.has_distortion:
        step = 4
        gu = np.arange(-2 * step, w + 3 * step, step, dtype=float)
        gv = np.arange(-2 * step, h + 3 * step, step, dtype=float)
        uu, vv = np.meshgrid(gu, gv)
        rays = cam.pixel_to_ray(np.stack([uu, vv], axis=-1))
        coarse = np.stack([-rays[..., 1] / rays[..., 0], -rays[..., 2] / rays[..., 0]], axis=-1)
        if not np.all(np.isfinite(coarse)):
            raise GeometryError("the camera's distortion model cannot be inverted over the whole image")
        # (cv2.remap interpolates at 1/32 of a cell: too coarse here; a spline is exact enough.)
        fu, fv = np.arange(w, dtype=float), np.arange(h, dtype=float)
        xy = np.stack([RectBivariateSpline(gv, gu, coarse[..., c], kx=3, ky=3)(fv, fu) for c in range(2)], axis=-1)
    else:
        v, u = np.mgrid[0:h, 0:w].astype(float)
        xy = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy], axis=-1)
    if len(_RAY_CACHE) >= 2:  # tens of MB each: keep the last couple of cameras only
        _RAY_CACHE.clear()
    _RAY_CACHE[key] = xy
    return xy


def _texture(board: Board, px_per_square: int) -> tuple[NDArray[np.uint8], float, float, float]:
    """Board image (0 black .. 255 white), its origin (x0, y0) m and metres per texture pixel."""
    x0, y0, x1, y1 = board.extent()
    scale = board.square / px_per_square
    if isinstance(board, CharucoSpec):
        size = (board.squares_x * px_per_square, board.squares_y * px_per_square)
        tex = board.board.generateImage(size, marginSize=0, borderBits=1)
    else:
        jj, ii = np.mgrid[0:board.rows + 1, 0:board.cols + 1]
        cells = np.where((ii + jj) % 2 == 0, 0, 255).astype(np.uint8)  # the first square is black
        tex = np.kron(cells, np.ones((px_per_square, px_per_square), dtype=np.uint8))
    return tex, x0, y0, scale


def render_board(
    board: Board,
    camera: CameraModel,
    rvec: ArrayLike,
    tvec: ArrayLike,
    *,
    white: float = 220.0,
    black: float = 25.0,
    background: float = 120.0,
    margin: float | None = None,
    noise_dn: float = 0.0,
    blur_px: float = 0.0,
    supersample: int = 2,
    seed: int | None = None,
) -> NDArray[np.uint8]:
    """A mono8 image (camera.height, camera.width) of ``board`` seen by ``camera`` at the
    OpenCV pose (``rvec``, ``tvec``; board metres -> camera frame).

    Each supersampled pixel's ray (the camera's own pixel_to_ray, so distortion is exact)
    meets the board plane; the board (with a white quiet zone of ``margin`` m, default one
    square) is sampled there; pixels average over ``supersample``² samples; rays that miss
    the board see ``background``. ``blur_px`` Gaussian optics blur
    (px), ``noise_dn`` Gaussian read noise (DN) from ``seed``.
    """
    board = _check_board(board)
    if not isinstance(camera, CameraModel):
        raise GeometryError(f"camera must be a CameraModel, got {type(camera).__name__}")
    ss = _int("supersample", supersample, 1)
    r = np.asarray(rvec, dtype=float).reshape(-1)
    t = np.asarray(tvec, dtype=float).reshape(-1)
    if r.shape != (3,) or t.shape != (3,) or not (np.all(np.isfinite(r)) and np.all(np.isfinite(t))):
        raise GeometryError("rvec and tvec must be finite 3-vectors (OpenCV pose, m)")
    rot, _ = cv2.Rodrigues(r)
    xy = _normalised_grid(camera, ss)
    # Ray x_cam = s * (x, y, 1) in board coordinates: origin o = -R^T t, direction R^T (x, y, 1).
    o = -rot.T @ t
    d = xy[..., 0:1] * rot.T[:, 0] + xy[..., 1:2] * rot.T[:, 1] + rot.T[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -o[2] / d[..., 2]
    px = o[0] + s * d[..., 0]
    py = o[1] + s * d[..., 1]
    front = (s > 0) & np.isfinite(s)
    m = board.square if margin is None else _length("margin", margin)
    tex, tx0, ty0, scale = _texture(board, 96)
    x0, y0, x1, y1 = board.extent()
    on_board = front & (px >= x0 - m) & (px <= x1 + m) & (py >= y0 - m) & (py <= y1 + m)
    map_x = ((px - tx0) / scale - 0.5).astype(np.float32)
    map_y = ((py - ty0) / scale - 0.5).astype(np.float32)
    map_x[~front] = -1e6
    map_y[~front] = -1e6
    sample = cv2.remap(tex, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=255)
    val = black + (white - black) * (sample.astype(np.float32) / 255.0)
    img = np.where(on_board, val, np.float32(background)).astype(np.float32)
    if ss > 1:
        img = cv2.resize(img, (camera.width, camera.height), interpolation=cv2.INTER_AREA)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), float(blur_px))
    if noise_dn > 0:
        img = img + np.random.default_rng(seed).normal(0.0, float(noise_dn), img.shape).astype(np.float32)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def board_poses(board: Board, camera: CameraModel, count: int, *, seed: int = 0, fill: float = 0.6,
                max_tilt: float = math.radians(45.0)) -> list[tuple[FloatArray, FloatArray]]:
    """``count`` varied OpenCV poses (rvec, tvec) keeping the whole board (and its quiet
    zone) inside the image: the board's centre at spread-out image positions, turned up to
    ``max_tilt`` rad about its axes, spanning about ``fill`` of the image width."""
    board = _check_board(board)
    count = _int("count", count, 1)
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = board.extent()
    m = board.square
    outline = np.array([[x0 - m, y0 - m, 0], [x1 + m, y0 - m, 0], [x1 + m, y1 + m, 0], [x0 - m, y1 + m, 0]])
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    span = max(x1 - x0, y1 - y0) + 2 * m
    distance = span * camera.fx / (fill * camera.width)
    out: list[tuple[FloatArray, FloatArray]] = []
    centre_uv = np.array([camera.cx, camera.cy])
    tries = 60
    for k in range(count):
        # Aim points on a low-discrepancy pattern so the corners reach every part of the
        # image; a pose that does not fit is pulled toward the centre and farther away.
        g = np.array([(k * 0.618034 + 0.1) % 1.0, (k * 0.754878 + 0.3) % 1.0])
        aim = np.array([camera.width, camera.height]) * (0.15 + 0.7 * g)
        ax, ay = rng.uniform(-max_tilt, max_tilt, 2)
        az = rng.uniform(-0.4, 0.4)
        scale = rng.uniform(0.9, 1.1)
        rot = cv2.Rodrigues(np.array([ax, 0.0, 0.0]))[0] @ cv2.Rodrigues(np.array([0.0, ay, 0.0]))[0] \
            @ cv2.Rodrigues(np.array([0.0, 0.0, az]))[0]
        for attempt in range(tries):
            f = attempt / tries
            u, v = centre_uv + (aim - centre_uv) * (1.0 - f)
            ray = np.array([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0])
            t = distance * scale * (1.0 + 1.5 * f) * ray / np.linalg.norm(ray) - rot @ centre
            cam_pts = (rot @ outline.T).T + t
            if np.any(cam_pts[:, 2] <= 0):
                continue
            uv = camera.ray_to_pixel(np.stack([cam_pts[:, 2], -cam_pts[:, 0], -cam_pts[:, 1]], axis=-1))
            if np.all(np.isfinite(uv)) and np.all((uv[:, 0] > 2) & (uv[:, 0] < camera.width - 3)
                                                 & (uv[:, 1] > 2) & (uv[:, 1] < camera.height - 3)):
                out.append((cv2.Rodrigues(rot)[0].ravel(), t))
                break
        else:
            raise GeometryError("cannot place the board inside the image: use a smaller fill or max_tilt")
    return out
