"""Projective displacements: 4x4 homographies between projective reconstructions (section 4.1).

The projective coordinates of rigidly moving points before and after a motion are related by one
4x4 homography, M(t) ~ H_RT M(0) (eq. 10), similar to the Euclidean displacement up to the
scale gamma of eq. (11). This module estimates H_RT from at least 5 points in general position
(normalized DLT), refines it on the image reprojection error of both views, and normalizes it to
a p-displacement (eq. 12).

Point arrays are rows ``(N, 4)`` (projective points) and ``(N, 2)`` (pixels); a row with a NaN
is a missing point.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from .errors import DegenerateError, InputError
from .projection import (
    check_camera,
    check_matrix,
    check_pair,
    check_points,
    perspective_jacobian,
    reprojection_residuals,
    similarity_conditioner,
)

__all__ = ['DisplacementResult', 'displacement_from_points', 'normalize_displacement', 'refine_displacement']

_RANK_TOL = 1e-10
_LOSSES = ('linear', 'soft_l1', 'huber', 'cauchy', 'arctan')


@dataclass(frozen=True, eq=False)
class DisplacementResult:
    """Outcome of :func:`refine_displacement`.

    Attributes
    ----------
    H : ndarray, shape (4, 4)
        The refined homography, normalized by eq. (12) (det 1, trace >= 0).
    rms : float
        Root mean square of the reprojection residuals, pixels per image coordinate, over every
        observed coordinate. With exact M0 and Gaussian pixel noise sigma its expectation at the
        optimum is ``sigma * sqrt(1 - 15 / n_residuals)`` (H&Z Result 5.2: 15 parameters).
    n_points : int
        Points that took part (finite M0 and seen in at least one image).
    n_residuals : int
        Number of residual coordinates (2 per point per image it is seen in).
    residuals : ndarray, shape (N, 4)
        Final residuals (u_l, v_l, u_r, v_r), predicted minus observed, NaN where not observed.
    """

    H: np.ndarray
    rms: float
    n_points: int
    n_residuals: int
    residuals: np.ndarray


def normalize_displacement(H: np.ndarray) -> np.ndarray:
    """Scale a 4x4 homography to unit determinant with non-negative trace (eq. 12, see ERRATA).

    gamma = sign(trace H) |det H|^(1/4); returns H / gamma. For a p-rotation the result has
    trace 2 + 2 cos(theta), for a p-translation trace 4. H and -H (and any nonzero multiple)
    give the same result, so the normalized matrix is a canonical representative of the
    projective transformation, similar to the Euclidean displacement itself (eq. 11, gamma = 1).

    Parameters
    ----------
    H : array_like, shape (4, 4)

    Returns
    -------
    ndarray, shape (4, 4)

    Raises
    ------
    InputError
        If H is not a finite 4x4 matrix.
    DegenerateError
        If H is singular.

    Examples
    --------
    >>> H = normalize_displacement(-3.0 * np.eye(4))
    >>> H
    array([[1., 0., 0., 0.],
           [0., 1., 0., 0.],
           [0., 0., 1., 0.],
           [0., 0., 0., 1.]])
    """
    H = check_matrix(H, 'H', (4, 4))
    det = np.linalg.det(H)
    if not np.isfinite(det) or abs(det) < 1e-300 or abs(det) < 1e-14 * np.abs(H).max() ** 4:
        raise DegenerateError('normalize_displacement: the homography is singular (det ~ 0)')
    sign = 1.0 if np.trace(H) >= 0 else -1.0
    return H / (sign * abs(det) ** 0.25)


# ----------------------------------------------------------------------------------------- helpers

def _projective_points(M, name: str) -> np.ndarray:
    """:func:`check_points` for (N, 4) projective points, refusing all-zero rows too (points at
    infinity are finite homogeneous vectors with last coordinate 0)."""
    M = check_points(M, name, 4)
    zero = np.isfinite(M).all(axis=1) & ~np.any(M, axis=1)
    if zero.any():
        raise InputError(f'{name} has all-zero rows {np.flatnonzero(zero)[:10].tolist()}: not projective points')
    return M


def _conditioner(M: np.ndarray) -> np.ndarray:
    """4x4 projective conditioning T of points ``M`` (n, 4), all finite and nonzero.

    Finite points (|w| not tiny against the vector, no point far outside the cloud): the
    similarity moving the centroid of the dehomogenized points to 0 and their mean distance to
    sqrt(3) (H&Z 4.4.4). Otherwise (points at or near infinity, where dehomogenizing is
    unstable): the whitening T = S^(-1/2) of the second-moment matrix S of the unit-norm
    homogeneous vectors, which treats every homogeneous coordinate alike.
    """
    U = M / np.linalg.norm(M, axis=1, keepdims=True)
    w = U[:, 3]
    if np.all(np.abs(w) > 1e-6):
        X = U[:, :3] / w[:, None]
        c = X.mean(axis=0)
        r = np.linalg.norm(X - c, axis=1)
        d = r.mean()
        if d > 1e-12 * max(1.0, np.abs(c).max()) and r.max() <= 1e3 * d:
            return similarity_conditioner(X)
    S = U.T @ U / U.shape[0]
    lam, Q = np.linalg.eigh(S)
    lam = np.maximum(lam, 1e-12 * lam.max())
    return (Q / np.sqrt(lam)) @ Q.T


def _dlt_design(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Rows of A_i x (H B_i) = 0 for each pair (j, k) of coordinates, linear in vec(H): (6n, 16).

    (H B)_k = sum_l H_kl B_l, so a_j (H b)_k - a_k (H b)_j has coefficient a_j b_l on H_kl and
    -a_k b_l on H_jl. Each point gives 6 equations of rank 3.
    """
    n = A.shape[0]
    rows = np.zeros((n, 6, 4, 4))
    for r, (j, k) in enumerate(((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))):
        rows[:, r, k, :] = A[:, j:j + 1] * B
        rows[:, r, j, :] = -A[:, k:k + 1] * B
    return rows.reshape(6 * n, 16)


# ------------------------------------------------------------------------------------------- public

def displacement_from_points(M0, M1) -> np.ndarray:
    """The 4x4 homography H with M1 ~ H M0 (eq. 10) by the normalized DLT, normalized by eq. (12).

    Each point pair gives the equations M1 x (H M0) = 0 (all 2x2 minors of [M1, H M0], rank 3
    per point, H&Z 4.1 extended to P^3), stacked and solved by SVD after conditioning each point
    set (:func:`_conditioner`: centroid and mean distance sqrt(3) for finite points, whitening
    of the homogeneous vectors when some point is at or near infinity). A 3D homography has 15
    degrees of freedom: at least 5 points, no 4 of them coplanar (section 4.1, see ERRATA).

    Parameters
    ----------
    M0, M1 : array_like, shape (N, 4)
        Homogeneous projective points before and after the motion (any scale, any sign per row).
        Rows with a NaN in either array are dropped.

    Returns
    -------
    ndarray, shape (4, 4)
        H normalized by eq. (12): det H = 1, trace H >= 0.

    Raises
    ------
    InputError
        Shapes differ or are not (N, 4), infinite values, all-zero rows, fewer than 5 points
        finite in both arrays.
    DegenerateError
        The points are not in general position (the design matrix has rank < 15: 4 of 5 points
        coplanar, all points on a plane or a line, repeated points).

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> M0 = rng.normal(size=(6, 4))
    >>> H = np.eye(4) + 0.3 * rng.normal(size=(4, 4))
    >>> M1 = (M0 @ H.T) * rng.uniform(0.5, 2, (6, 1))             # arbitrary scale per point
    >>> bool(np.allclose(displacement_from_points(M0, M1), normalize_displacement(H)))
    True
    """
    M0 = _projective_points(M0, 'M0')
    M1 = _projective_points(M1, 'M1')
    if M0.shape != M1.shape:
        raise InputError(f'M0 and M1 must have the same shape, got {M0.shape} and {M1.shape}')
    ok = np.isfinite(M0).all(axis=1) & np.isfinite(M1).all(axis=1)
    n = int(ok.sum())
    if n < 5:
        raise InputError(f'displacement_from_points needs at least 5 points finite in both M0 and M1, '
                         f'got {n} (of {M0.shape[0]} rows; rows with NaN are dropped)')
    A, B = M1[ok], M0[ok]
    A = A / np.linalg.norm(A, axis=1, keepdims=True)
    B = B / np.linalg.norm(B, axis=1, keepdims=True)
    T1, T0 = _conditioner(A), _conditioner(B)
    D = _dlt_design(A @ T1.T, B @ T0.T)
    D /= np.linalg.norm(D, axis=1, keepdims=True).clip(min=1e-300)
    _, s, vt = np.linalg.svd(D, full_matrices=False)
    if s[14] < _RANK_TOL * s[0]:
        rank = int(np.sum(s > _RANK_TOL * s[0]))
        raise DegenerateError(
            f'displacement_from_points: the points are not in general position (design matrix rank {rank} '
            '< 15): need 5 points with no 4 coplanar, none repeated')
    Ht = vt[-1].reshape(4, 4)
    return normalize_displacement(np.linalg.solve(T1, Ht @ T0))


def refine_displacement(H, M0, x_left, x_right, P_left, P_right, *, loss: str = 'linear',
                        f_scale: float = 1.0, max_nfev: int | None = None) -> DisplacementResult:
    """Refine H on the image reprojection error of the moved points in both views (eqs. 3, 10).

    Minimizes ``sum |pi(P H M0_i) - x_i|^2 + |pi(P' H M0_i) - x'_i|^2`` over H, with M0 and the
    cameras fixed (the maximum-likelihood H under Gaussian pixel noise when M0 is exact). H is
    parametrized with its 15 degrees of freedom as ``H = T^-1 (H0 + sum_k p_k B_k) T``, where T
    conditions M0, H0 is the conditioned start at unit Frobenius norm and B_k is an orthonormal
    basis of the matrices orthogonal to H0 (the scale gauge is fixed to first order). Analytic
    Jacobian; ``scipy.optimize.least_squares`` (trust region reflective).

    Parameters
    ----------
    H : array_like, shape (4, 4)
        Start, e.g. from :func:`displacement_from_points`.
    M0 : array_like, shape (N, 4)
        Projective points before the motion (NaN row = unknown point, skipped).
    x_left, x_right : array_like, shape (N, 2)
        Observed pixels after the motion (NaN row = not seen in that image).
    P_left, P_right : array_like, shape (3, 4)
        The cameras of the projective frame of M0 (eq. 3).
    loss : {'linear', 'soft_l1', 'huber', 'cauchy', 'arctan'}
        Robust loss of ``least_squares``; ``f_scale`` is its inlier scale in pixels.
    max_nfev : int, optional
        Bound on the cost evaluations (default: the solver's).

    Returns
    -------
    DisplacementResult
        ``H`` (4, 4) normalized by eq. (12), ``rms`` pixels per coordinate, ``n_points``,
        ``n_residuals``, ``residuals`` (N, 4).

    Raises
    ------
    InputError
        Bad shapes, infinite values, unknown loss, or too few observations (each point seen in
        both images fixes 3 of the 15 degrees of freedom, seen in one image 2).
    DegenerateError
        H singular, or a camera of rank < 3.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> P_left = np.hstack([np.eye(3), np.zeros((3, 1))])
    >>> P_right = np.hstack([np.eye(3), [[-1.], [0.], [0.]]])
    >>> M0 = np.c_[rng.uniform(-1, 1, (8, 2)), rng.uniform(4, 6, 8), np.ones(8)]
    >>> H = np.eye(4); H[0, 3] = 0.1                               # moved 0.1 along x
    >>> from projective_servo.projection import project
    >>> x_left, x_right = project(P_left, M0 @ H.T), project(P_right, M0 @ H.T)
    >>> res = refine_displacement(np.eye(4), M0, x_left, x_right, P_left, P_right)
    >>> bool(np.allclose(res.H, H)), bool(res.rms < 1e-9)
    (True, True)
    """
    H = normalize_displacement(H)
    M0 = _projective_points(M0, 'M0')
    x_left, x_right = check_pair(x_left, x_right)
    if M0.shape[0] != x_left.shape[0]:
        raise InputError(f'M0 has {M0.shape[0]} rows but the images have {x_left.shape[0]}')
    P_left = check_camera(P_left, 'P_left')
    P_right = check_camera(P_right, 'P_right')
    if loss not in _LOSSES:
        raise InputError(f'loss must be one of {_LOSSES}, got {loss!r}')
    if not (np.isfinite(f_scale) and f_scale > 0):
        raise InputError(f'f_scale must be a positive number of pixels, got {f_scale}')

    known = np.isfinite(M0).all(axis=1)
    seen_l = known & np.isfinite(x_left).all(axis=1)
    seen_r = known & np.isfinite(x_right).all(axis=1)
    both, single = int(np.sum(seen_l & seen_r)), int(np.sum(seen_l ^ seen_r))
    if 3 * both + 2 * single < 15:
        raise InputError(f'refine_displacement: too few observations to fix the 15 degrees of freedom of H '
                         f'({both} points seen in both images, {single} in one; need 3*both + 2*one >= 15)')
    H_new = _fit_displacement(H, M0, (P_left, P_right), (x_left[seen_l], x_right[seen_r]), (seen_l, seen_r),
                              dict(loss=loss, f_scale=f_scale, max_nfev=max_nfev))
    res = reprojection_residuals(P_left, P_right, M0 @ H_new.T, x_left, x_right)
    finite = res[np.isfinite(res)]
    H_new.setflags(write=False)
    res.setflags(write=False)
    return DisplacementResult(H=H_new, rms=float(np.sqrt(np.mean(finite ** 2))), n_points=int(np.sum(seen_l | seen_r)),
                              n_residuals=int(finite.size), residuals=res)


def _fit_displacement(H, M0, cameras, observed, seen, solver: dict) -> np.ndarray:
    """The least-squares fit of :func:`refine_displacement` in the conditioned frame of M0.

    ``observed`` are the pixels of the points ``seen`` (masks, left and right); returns H (4, 4)
    normalized by eq. (12).
    """
    seen_l, seen_r = seen
    T = _conditioner(M0[seen_l | seen_r])
    Tinv = np.linalg.inv(T)
    Mt = M0 @ T.T
    Mt_l, Mt_r = Mt[seen_l], Mt[seen_r]
    obs = np.concatenate(observed)                                     # (m, 2)
    Pl, Pr = (P @ Tinv for P in cameras)
    Pl, Pr = Pl / np.linalg.norm(Pl), Pr / np.linalg.norm(Pr)
    H0 = T @ H @ Tinv
    H0 /= np.linalg.norm(H0)
    basis = np.linalg.svd(H0.reshape(1, 16))[2][1:]                   # (15, 16), orthogonal to vec(H0)

    def view(Ht, P, Mv):
        uv, J = perspective_jacobian((Mv @ Ht.T) @ P.T)                 # moved points, imaged (k, 3)
        # dm_a / dH_kl = P_ak Mv_l  ->  (k, 3, 16)
        dm = (P[None, :, :, None] * Mv[:, None, None, :]).reshape(Mv.shape[0], 3, 16)
        return uv, J @ dm

    def build(p):
        return H0 + (p @ basis).reshape(4, 4)

    def fun(p):
        Ht = build(p)
        ul, _ = view(Ht, Pl, Mt_l)
        ur, _ = view(Ht, Pr, Mt_r)
        return (np.concatenate([ul, ur]) - obs).ravel()

    def jac(p):
        Ht = build(p)
        _, jl = view(Ht, Pl, Mt_l)
        _, jr = view(Ht, Pr, Mt_r)
        return np.concatenate([jl, jr]).reshape(-1, 16) @ basis.T

    with np.errstate(divide='ignore', invalid='ignore'):
        start = fun(np.zeros(15))
    if not np.isfinite(start).all():
        raise DegenerateError('refine_displacement: the start H maps a point onto a principal plane of a camera')
    sol = least_squares(fun, np.zeros(15), jac=jac, method='trf', x_scale='jac', xtol=1e-14, ftol=1e-14,
                        gtol=1e-14, **solver)
    return normalize_displacement(Tinv @ build(sol.x) @ T)
