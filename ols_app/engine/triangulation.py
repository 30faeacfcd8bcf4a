"""Triangulation of bearing rays by weighted least squares on their angular residuals.

Every station reports a ray: an origin (its optical centre, ENU metres), a direction and
an isotropic angular 1-sigma (rad). For a candidate point X and ray i, ``v = X - o_i``;
the residual is the angular deviation of ``v`` from ``d_i`` in ``d_i``'s tangent plane,
``r_i = (e_az·v, e_el·v) / (d_i·v)`` (the tangent of the angle, i.e. rad for small
angles), where ``e_az`` is horizontal toward increasing azimuth and ``e_el`` toward
increasing elevation. The estimate minimises ``sum |r_i / sigma_i|^2``: a weighted
midpoint gives the start, Gauss-Newton with analytic Jacobians refines it, and the
covariance is the inverse of the information matrix ``J^T W J`` at the solution.

All work is vectorised over epochs: inputs shaped (E, N, 3) are solved together with
batched 3x3 algebra; only the Gauss-Newton iterations (and robust re-solves) loop.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2 as _chi2_dist

from ols_app.engine.errors import GeometryError

__all__ = [
    "TriangulationStatus",
    "Triangulation",
    "triangulate",
    "fisher_information",
    "cramer_rao",
    "outvoted",
]

_ZERO_LENGTH = 1e-9  # a direction shorter than this cannot be normalised meaningfully
_EIG_FLOOR = 1e-18  # eigenvalues below this fraction of the largest count as zero
_STEP_MAHALANOBIS2 = 1e-14  # converged: the last step is ~1e-7 sigma long
_STEP_RELATIVE = 1e-12  # ... or tiny against the distance to the stations
_LINE_SEARCH_HALVINGS = 12


class TriangulationStatus(enum.IntEnum):
    """Outcome of one epoch's triangulation (stored as int codes in arrays).

    When several apply, the first of TOO_FEW_RAYS, BEHIND, ILL_CONDITIONED,
    NOT_CONVERGED is reported.
    """

    OK = 0
    TOO_FEW_RAYS = 1  # fewer than 2 usable rays: no position
    ILL_CONDITIONED = 2  # near-parallel rays: the position is not trustworthy
    BEHIND = 3  # the solution lies behind the origin of a used ray
    NOT_CONVERGED = 4  # Gauss-Newton still moving after max_iterations


@dataclass
class Triangulation:
    """Result of :func:`triangulate`. Fields are shaped (E, ...) for a batch and
    squeezed (no epoch axis; scalars for status, condition, chi2, dof) for one epoch.

    position: (E,3) ENU m (NaN when TOO_FEW_RAYS). covariance: (E,3,3) m².
    residuals: (E,N,2) rad, the direction from each ray's origin to the solution relative
    to the measured ray: [..., 0] toward increasing azimuth, [..., 1] toward increasing
    elevation (NaN for unusable rays; given for dropped rays too).
    used: (E,N) rays in the final solution. dropped: (E,N) rays rejected by robust mode.
    status: (E,) TriangulationStatus codes. condition: (E,) condition number of the
    information matrix. chi2: (E,) sum of squared normalised residuals of the used rays.
    dof: (E,) 2 * used - 3 (0 when too few rays).
    """

    position: np.ndarray
    covariance: np.ndarray
    residuals: np.ndarray
    used: np.ndarray
    dropped: np.ndarray
    status: np.ndarray | int
    condition: np.ndarray | float
    chi2: np.ndarray | float
    dof: np.ndarray | int

    @property
    def ok(self) -> np.ndarray | bool:
        """True where status is OK (a bool for one epoch)."""
        result = np.asarray(self.status) == TriangulationStatus.OK
        return bool(result) if result.ndim == 0 else result


# ---------------------------------------------------------------------------- helpers


def _tangent_basis(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors (e_az, e_el) perpendicular to unit directions d (..., 3).

    e_az is horizontal toward increasing azimuth (clockwise from north), e_el toward
    increasing elevation. For a vertical ray the azimuth is undefined; north stands in
    for up as the reference so the basis stays orthonormal.
    """
    up = np.array([0.0, 0.0, 1.0])
    north = np.array([0.0, 1.0, 0.0])
    e_az = np.cross(d, up)
    norm = np.linalg.norm(e_az, axis=-1, keepdims=True)
    vertical = norm[..., 0] < 1e-9
    if np.any(vertical):
        e_az = np.where(vertical[..., None], np.cross(d, north), e_az)
        norm = np.linalg.norm(e_az, axis=-1, keepdims=True)
    e_az = e_az / norm
    e_el = np.cross(e_az, d)
    return e_az, e_el


def _safe_divisor(c: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """c kept away from zero (sign preserved) so a point beside an origin cannot divide by 0."""
    tiny = 1e-12 * (scale + 1.0)
    return np.where(np.abs(c) < tiny, np.where(c < 0, -tiny, tiny), c)


def _project(X, o, d, e1, e2):
    """Components (a, b, c, |v|) of v = X - o along e1, e2, d for X (M,3), rays (M,N,3)."""
    v = X[:, None, :] - o
    a = np.einsum("mni,mni->mn", e1, v)
    b = np.einsum("mni,mni->mn", e2, v)
    c = np.einsum("mni,mni->mn", d, v)
    return a, b, c, np.linalg.norm(v, axis=-1)


def _cost(X, o, d, e1, e2, w):
    a, b, c, vn = _project(X, o, d, e1, e2)
    c = _safe_divisor(c, vn)
    return np.sum(w * w * (a * a + b * b) / (c * c), axis=1)


def _normal_equations(X, o, d, e1, e2, w):
    """Residuals (rad), ranges d·v (m), information J^T W J, gradient J^T W r, Jacobians."""
    a, b, c_raw, vn = _project(X, o, d, e1, e2)
    c = _safe_divisor(c_raw, vn)
    ra, rb = a / c, b / c
    # d(a/c)/dX = (e1 - (a/c) d) / c, likewise for b; whitened by 1/sigma
    scale = (w / c)[..., None]
    Ja = (e1 - ra[..., None] * d) * scale
    Jb = (e2 - rb[..., None] * d) * scale
    H = np.einsum("mni,mnj->mij", Ja, Ja) + np.einsum("mni,mnj->mij", Jb, Jb)
    g = np.einsum("mni,mn->mi", Ja, ra * w) + np.einsum("mni,mn->mi", Jb, rb * w)
    return np.stack([ra, rb], axis=-1), c_raw, H, g, np.stack([Ja, Jb], axis=-2)


def _solve_regularised(H: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Batched H x = rhs for symmetric PSD 3x3 H; a tiny ridge keeps singular H solvable."""
    ridge = 1e-14 * np.trace(H, axis1=-2, axis2=-1) + 1e-300
    Hr = H + ridge[:, None, None] * np.eye(3)
    return np.linalg.solve(Hr, rhs[..., None])[..., 0]


def _invert_information(H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Covariance (inverse) and condition number of symmetric PSD matrices (...,3,3).

    Eigenvalues below 1e-18 of the largest are floored there, so a singular matrix (all
    rays parallel) gives an enormous but finite variance along the blind direction and a
    condition number of 1e18 instead of an exception.
    """
    lam, V = np.linalg.eigh(H)
    lam_max = np.maximum(lam[..., -1:], 1e-300)
    lam_min = lam[..., :1]
    cond = (lam_max / np.maximum(lam_min, _EIG_FLOOR * lam_max))[..., 0]
    lam = np.maximum(lam, _EIG_FLOOR * lam_max)
    cov = np.einsum("...ik,...k,...jk->...ij", V, 1.0 / lam, V)
    return cov, cond


def _weighted_midpoint(o, d, weight):
    """argmin_X sum weight_i |(I - d d^T)(X - o_i)|^2 for rays (M,N,3), weight (M,N)."""
    wsum = weight.sum(axis=1)
    A = wsum[:, None, None] * np.eye(3) - np.einsum("mn,mni,mnj->mij", weight, d, d)
    do = np.einsum("mni,mni->mn", d, o)
    rhs = np.einsum("mn,mni->mi", weight, o - d * do[..., None])
    return _solve_regularised(A, rhs)


def _linear_start(o, d, sigma, active):
    """Weighted midpoint with w = 1/sigma², then once more with w = 1/(sigma·range)²."""
    w0 = np.where(active, 1.0 / sigma**2, 0.0)
    X0 = _weighted_midpoint(o, d, w0)
    rng = np.abs(np.einsum("mni,mni->mn", d, X0[:, None, :] - o))
    # a range of ~0 (point at an origin) would take all the weight: floor it
    floor = np.maximum(1e-3 * np.max(np.where(active, rng, 0.0), axis=1, keepdims=True), 1e-9)
    w1 = np.where(active, 1.0 / (sigma * np.maximum(rng, floor)) ** 2, 0.0)
    return _weighted_midpoint(o, d, w1)


def _gauss_newton(X, o, d, e1, e2, w, max_iterations):
    """Refine X (M,3) in place over the epochs still moving; returns (X, converged)."""
    M = X.shape[0]
    converged = np.zeros(M, dtype=bool)
    scale = 1.0 + np.max(np.linalg.norm(X[:, None, :] - o, axis=-1), axis=1)
    for _ in range(max_iterations):
        idx = np.flatnonzero(~converged)
        if idx.size == 0:
            break
        Xa, oa, da, e1a, e2a, wa = X[idx], o[idx], d[idx], e1[idx], e2[idx], w[idx]
        _, _, H, g, _ = _normal_equations(Xa, oa, da, e1a, e2a, wa)
        step = -_solve_regularised(H, g)
        cost0 = _cost(Xa, oa, da, e1a, e2a, wa)
        t = np.ones(idx.size)
        worse = np.ones(idx.size, dtype=bool)
        for _ in range(_LINE_SEARCH_HALVINGS):
            trial = Xa + t[:, None] * step
            worse = _cost(trial, oa, da, e1a, e2a, wa) > cost0 * (1.0 + 1e-12) + 1e-300
            if not worse.any():
                break
            t[worse] *= 0.5
        taken = t[:, None] * step
        Xa = np.where(worse[:, None], Xa, Xa + taken)
        mahal2 = t * t * np.einsum("mi,mij,mj->m", step, H, step)
        small = (mahal2 < _STEP_MAHALANOBIS2) | (
            np.linalg.norm(taken, axis=1) < _STEP_RELATIVE * scale[idx]
        )
        X[idx] = Xa
        # a step that cannot lower the cost at all means we sit at the minimum
        converged[idx] = small | worse
    return X, converged


# ----------------------------------------------------------------------- input checks


def _as_float(name: str, value) -> np.ndarray:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"{name} must be an array of numbers ({exc})") from None


def _prepare(origins, directions, sigmas):
    """Check shapes, broadcast to (E,N,3)/(E,N) and return (o, d, sigma, single)."""
    o = _as_float("origins", origins)
    d = _as_float("directions", directions)
    s = _as_float("sigmas", sigmas)
    if d.ndim not in (2, 3) or d.shape[-1] != 3:
        raise GeometryError(
            f"directions must be shaped (N,3) or (E,N,3), got {d.shape}"
        )
    single = d.ndim == 2
    if single:
        d = d[None]
    E, N = d.shape[:2]
    if o.shape[-1:] != (3,) or o.ndim not in (2, 3) or (single and o.ndim != 2):
        raise GeometryError(
            f"origins must be shaped like directions {d.shape[1:] if single else d.shape}"
            f", got {o.shape}"
        )
    if o.shape[-2] != N or (o.ndim == 3 and o.shape[0] != E):
        raise GeometryError(
            f"origins shaped {o.shape} do not match directions shaped "
            f"{d.shape[1:] if single else d.shape} (one origin per ray)"
        )
    o = np.broadcast_to(o, (E, N, 3)) if o.ndim == 2 else o
    if s.ndim == 0:
        s = np.full((E, N), float(s))
    elif s.ndim == 1 and s.shape[0] == N:
        s = np.broadcast_to(s, (E, N))
    elif s.ndim == 2 and not single and s.shape == (E, N):
        pass
    else:
        expected = f"({N},)" if single else f"({N},) or ({E},{N})"
        raise GeometryError(f"sigmas must be shaped {expected} (one per ray), got {s.shape}")
    return o, d, s, single


def _ray_problems(o, d, s):
    """Per-ray usability (E,N) and a reason text for each unusable ray."""
    o_bad = ~np.all(np.isfinite(o), axis=-1)
    d_bad = ~np.all(np.isfinite(d), axis=-1)
    with np.errstate(invalid="ignore"):
        d_norm = np.linalg.norm(np.where(d_bad[..., None], 0.0, d), axis=-1)
    d_zero = ~d_bad & (d_norm < _ZERO_LENGTH)
    s_bad = ~np.isfinite(s) | ~(s > 0)
    usable = ~(o_bad | d_bad | d_zero | s_bad)
    return usable, o_bad, d_bad, d_zero, s_bad, d_norm


def _describe_single(o_bad, d_bad, d_zero, s_bad, s, usable) -> str:
    reasons = []
    for i in range(usable.shape[0]):
        if o_bad[i]:
            reasons.append(f"ray {i}: origin has NaN or inf")
        if d_bad[i]:
            reasons.append(f"ray {i}: direction has NaN or inf")
        if d_zero[i]:
            reasons.append(f"ray {i}: direction has zero length")
        if s_bad[i]:
            reasons.append(f"ray {i}: sigma must be a positive angle in rad, got {float(s[i])!r}")
    count = int(usable.sum())
    text = f"triangulate needs at least 2 usable rays, got {count} of {usable.shape[0]}"
    return text + (": " + "; ".join(reasons) if reasons else "")


# ------------------------------------------------------------------------- the solver


def _solve(o, d, e1, e2, sigma, active, max_condition, max_iterations):
    """Solve epochs (M,N,...) that all have >= 2 active rays. Returns a dict of arrays."""
    X = _linear_start(o, d, sigma, active)
    w = np.where(active, 1.0 / sigma, 0.0)
    X, converged = _gauss_newton(X, o, d, e1, e2, w, max_iterations)
    res, c, H, _, jac = _normal_equations(X, o, d, e1, e2, w)
    cov, cond = _invert_information(H)
    n_used = active.sum(axis=1)
    norm_res = res / sigma[..., None]
    chi2 = np.sum(np.where(active[..., None], norm_res**2, 0.0), axis=(1, 2))
    behind = np.any(active & (c <= 0), axis=1)
    status = np.full(X.shape[0], TriangulationStatus.OK, dtype=np.int8)
    status[~converged] = TriangulationStatus.NOT_CONVERGED
    status[cond > max_condition] = TriangulationStatus.ILL_CONDITIONED
    status[behind] = TriangulationStatus.BEHIND
    return {
        "position": X,
        "covariance": cov,
        "residuals": res,
        "condition": cond,
        "chi2": chi2,
        "dof": 2 * n_used - 3,
        "status": status,
        "jacobian": jac,
    }


def _standardised_residuals2(res, sigma, jac, cov, active):
    """Baarda's normalised residuals, squared: r_i^T Q_i^-1 r_i per ray (M,N).

    A ray's fitted residual is shrunk by its own leverage (a close station pulls the
    point toward its ray), so it is divided by its own covariance
    Q_i = I - J_i C J_i^T rather than by sigma alone. Under no outlier the value is
    chi² with 2 degrees of freedom; it is the drop in chi² when the ray is removed.
    Directions that the other rays cannot check (Q eigenvalue ~0) do not count.
    """
    z = res / sigma[..., None]
    lev = np.einsum("mnai,mij,mnbj->mnab", jac, cov, jac)
    q = np.eye(2) - lev
    mu, U = np.linalg.eigh(q)
    proj = np.einsum("mnka,mnk->mna", U, z)
    testable = mu > 1e-9
    stat = np.sum(np.where(testable, proj**2 / np.where(testable, mu, 1.0), 0.0), axis=-1)
    return np.where(active, stat, -np.inf)


def triangulate(
    origins,
    directions,
    sigmas,
    *,
    robust: bool = False,
    max_condition: float = 1e5,
    outlier_sigma: float = 4.0,
    max_iterations: int = 10,
) -> Triangulation:
    """Least-squares intersection of bearing rays, for one epoch or many at once.

    origins: (N,3) or (E,N,3) ray origins, ENU m ((N,3) is shared by all E epochs).
    directions: (N,3) or (E,N,3) ray directions (normalised here; unit expected).
    sigmas: (N,) or (E,N) isotropic angular 1-sigma per ray, rad (a scalar is shared).
    robust: while an epoch keeps >= 3 rays, drop the ray with the largest normalised
        residual (Baarda's: the 2-D residual over its own standard deviation, which
        allows for the ray's leverage) if that exceeds ``outlier_sigma`` or the chi² test
        fails (chi² above its quantile at exp(-outlier_sigma²/2), the false-alarm rate
        of one ray's test), then re-solve; dropped rays are flagged in ``dropped``.
    max_condition: information-matrix condition number above which the epoch is
        ILL_CONDITIONED (near-parallel rays).
    max_iterations: Gauss-Newton iterations after the linear start.

    A ray with any NaN/inf, a zero-length direction or a non-positive sigma is unusable
    and masked in its epoch. One epoch (2-D input) with fewer than 2 usable rays raises
    GeometryError naming each problem; in a batch such epochs get status TOO_FEW_RAYS.
    Mismatched shapes always raise GeometryError.
    """
    if not max_condition > 0:
        raise GeometryError(f"max_condition must be > 0, got {max_condition!r}")
    if not outlier_sigma > 0:
        raise GeometryError(f"outlier_sigma must be > 0, got {outlier_sigma!r}")
    if int(max_iterations) < 1:
        raise GeometryError(f"max_iterations must be >= 1, got {max_iterations!r}")
    o, d, s, single = _prepare(origins, directions, sigmas)
    E, N = d.shape[:2]
    usable, o_bad, d_bad, d_zero, s_bad, d_norm = _ray_problems(o, d, s)
    n_usable = usable.sum(axis=1)
    if single and n_usable[0] < 2:
        raise GeometryError(
            _describe_single(o_bad[0], d_bad[0], d_zero[0], s_bad[0], s[0], usable[0])
        )

    # unusable rays get harmless placeholders (they carry zero weight)
    o_c = np.where(usable[..., None], o, 0.0)
    d_c = np.where(usable[..., None], d, [0.0, 0.0, 1.0])
    d_c = d_c / np.where(usable, d_norm, 1.0)[..., None]
    s_c = np.where(usable, s, 1.0)
    e1, e2 = _tangent_basis(d_c)

    position = np.full((E, 3), np.nan)
    covariance = np.full((E, 3, 3), np.nan)
    residuals = np.full((E, N, 2), np.nan)
    condition = np.full(E, np.nan)
    chi2 = np.full(E, np.nan)
    dof = np.zeros(E, dtype=int)
    status = np.full(E, TriangulationStatus.TOO_FEW_RAYS, dtype=np.int8)
    active = usable.copy()
    dropped = np.zeros((E, N), dtype=bool)
    jacobian = np.zeros((E, N, 2, 3))

    def solve_into(epochs: np.ndarray) -> None:
        out = _solve(
            o_c[epochs], d_c[epochs], e1[epochs], e2[epochs], s_c[epochs],
            active[epochs], max_condition, int(max_iterations),
        )
        jacobian[epochs] = out["jacobian"]
        position[epochs] = out["position"]
        covariance[epochs] = out["covariance"]
        residuals[epochs] = out["residuals"]
        condition[epochs] = out["condition"]
        chi2[epochs] = out["chi2"]
        dof[epochs] = out["dof"]
        status[epochs] = out["status"]

    solvable = np.flatnonzero(n_usable >= 2)
    if solvable.size:
        solve_into(solvable)

    if robust and solvable.size:
        alpha = np.exp(-0.5 * outlier_sigma**2)  # P(|2-D normalised residual| > k)
        for _ in range(N - 2):
            n_active = active.sum(axis=1)
            candidates = np.flatnonzero(n_active >= 3)
            if candidates.size == 0:
                break
            stat = np.full((E, N), -np.inf)
            stat[candidates] = _standardised_residuals2(
                residuals[candidates], s_c[candidates], jacobian[candidates],
                covariance[candidates], active[candidates],
            )
            worst = np.argmax(stat, axis=1)
            worst_norm = np.sqrt(np.maximum(stat[np.arange(E), worst], 0.0))
            dof_ok = np.maximum(dof, 1)
            chi2_fail = (dof > 0) & (chi2 > _chi2_dist.isf(alpha, dof_ok))
            todo = np.flatnonzero(
                (n_active >= 3) & ((worst_norm > outlier_sigma) | chi2_fail)
            )
            if todo.size == 0:
                break
            active[todo, worst[todo]] = False
            dropped[todo, worst[todo]] = True
            solve_into(todo)

    residuals[~usable] = np.nan
    result = Triangulation(
        position=position,
        covariance=covariance,
        residuals=residuals,
        used=active,
        dropped=dropped,
        status=status,
        condition=condition,
        chi2=chi2,
        dof=dof,
    )
    if single:
        result = Triangulation(
            position=position[0],
            covariance=covariance[0],
            residuals=residuals[0],
            used=active[0],
            dropped=dropped[0],
            status=int(status[0]),
            condition=float(condition[0]),
            chi2=float(chi2[0]),
            dof=int(dof[0]),
        )
    return result


# ----------------------------------------------------------------- information bounds


def fisher_information(points, origins, sigmas) -> np.ndarray:
    """Fisher information (m⁻², (...,3,3)) of the angular ray model at true points.

    points: (...,3) ENU m; origins: (...,N,3) station origins, ENU m; sigmas: (...,N)
    angular 1-sigma, rad (leading axes broadcast; +inf marks a station that contributes
    nothing, e.g. one that cannot see the point). Each ray looks exactly at the point,
    so its residual is zero and its Jacobian is the tangent basis over the range,
    the same J^T W J the estimator's covariance uses.
    """
    X = _as_float("points", points)
    o = _as_float("origins", origins)
    s = _as_float("sigmas", sigmas)
    if X.ndim < 1 or X.shape[-1] != 3:
        raise GeometryError(f"points must be shaped (...,3), got {X.shape}")
    if o.ndim < 2 or o.shape[-1] != 3:
        raise GeometryError(f"origins must be shaped (...,N,3), got {o.shape}")
    N = o.shape[-2]
    if s.ndim == 0:
        s = np.full(N, float(s))
    if s.shape[-1] != N:
        raise GeometryError(f"sigmas must be shaped (...,{N}) (one per origin), got {s.shape}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(o))):
        raise GeometryError("points and origins must be finite (found NaN or inf)")
    if not np.all(s > 0):  # also rejects NaN
        raise GeometryError("sigmas must be positive angles in rad (inf: no information)")
    try:
        v = X[..., None, :] - o
        s = np.broadcast_to(s, v.shape[:-1])
    except ValueError:
        raise GeometryError(
            f"points {X.shape}, origins {o.shape} and sigmas {s.shape} do not broadcast"
        ) from None
    rng = np.linalg.norm(v, axis=-1)
    if np.any((rng < _ZERO_LENGTH) & np.isfinite(s)):
        raise GeometryError("a point coincides with a station origin (zero range)")
    rng = np.where(rng < _ZERO_LENGTH, 1.0, rng)  # only where sigma is inf (weight 0)
    d = v / rng[..., None]
    d = np.where(np.linalg.norm(d, axis=-1, keepdims=True) < 0.5, [0.0, 0.0, 1.0], d)
    e1, e2 = _tangent_basis(d)
    w = 1.0 / (s * rng) ** 2
    return np.einsum("...n,...ni,...nj->...ij", w, e1, e1) + np.einsum(
        "...n,...ni,...nj->...ij", w, e2, e2
    )


def cramer_rao(points, origins, sigmas) -> np.ndarray:
    """Cramér-Rao bound (m², (...,3,3)): the inverse of :func:`fisher_information`.

    A singular information matrix (a single station, or all stations on a line through
    the point) yields enormous but finite variances along the unobservable direction.
    """
    cov, _ = _invert_information(fisher_information(points, origins, sigmas))
    return cov


def outvoted(origins, directions, sigmas, index: int, outlier_sigma: float = 3.5) -> bool:
    """True when ray ``index`` is the one the others outvote: with three or more rays, a
    robust triangulation (:func:`triangulate`, Baarda's test, which allows for each
    ray's leverage) drops it. Fewer than three rays cannot tell which one is wrong: False.
    A station whose tracker slides off a target pulls a fused track with it, so a check
    against the track itself catches the slide late; the others' own intersection does not
    move with it."""
    d = np.asarray(directions, float)
    if d.ndim != 2 or d.shape[0] < 3:
        return False
    if not 0 <= int(index) < d.shape[0]:
        raise GeometryError(f"outvoted: index {index!r} outside the {d.shape[0]} rays")
    tri = triangulate(origins, d, sigmas, robust=True, outlier_sigma=outlier_sigma)
    return bool(tri.ok and tri.dropped[int(index)])
