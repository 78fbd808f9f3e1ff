"""Epipolar geometry of the weakly calibrated rig and projective reconstruction (section 2, eq. 3).

The rig is known only through its fundamental matrix F, estimated from pixel correspondences
(Hartley-normalized 8-point algorithm, RANSAC, then a non-linear fit of the Sampson error). F fixes
the canonical camera pair P = [I|0], P' = [[e']x F | e'] (eq. 3; Hartley & Zisserman, Result 9.14),
and with it the projective camera frame in which every point is reconstructed by triangulation.

Conventions
-----------
* Pixel arrays are rows ``(N, 2)`` = (u, v); projective points are rows ``(N, 4)``.
* ``x_right^T F x_left = 0`` for a correspondence (homogeneous pixels, H&Z eq. 9.3): ``F`` maps a
  left point to its epipolar line in the right image.
* A row holding a NaN is a point that is missing in that image; it is skipped by the estimators
  and stays NaN in per-point outputs. Infinite values are always an error.
* F is returned with unit Frobenius norm and its largest-magnitude entry positive, so equal
  geometries give equal arrays.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from .errors import DegenerateError, InputError
from .projection import check_camera, check_matrix, check_pair, homogeneous, similarity_conditioner, skew

__all__ = [
    'FundamentalResult',
    'canonical_cameras',
    'fundamental_from_cameras',
    'fundamental_matrix',
    'sampson_distance',
    'triangulate',
]

_RANK_TOL = 1e-8          # relative singular value below which a design matrix counts as rank-deficient
_RANSAC_CONFIDENCE = 0.999
_RANSAC_BATCH = 64


@dataclass(frozen=True, eq=False)
class FundamentalResult:
    """Outcome of :func:`fundamental_matrix`.

    Attributes
    ----------
    F : ndarray, shape (3, 3)
        Fundamental matrix, rank 2, unit Frobenius norm, largest-magnitude entry positive;
        ``x_right^T F x_left = 0``.
    inliers : ndarray of bool, shape (N,)
        Correspondences consistent with F (Sampson distance <= ``ransac_threshold``); False for
        rows with a NaN.
    rms_sampson : float
        Root mean square of the Sampson distance (pixels) over the inliers. For the
        maximum-likelihood F under isotropic Gaussian pixel noise sigma, its expectation is
        ``sigma * sqrt(1 - 7 / n_inliers)`` (H&Z Result 5.2 with 4n measurements and 3n + 7
        parameters; the per-coordinate RMS is this value divided by 2).
    n_inliers : int
        Number of inliers.
    """

    F: np.ndarray
    inliers: np.ndarray
    rms_sampson: float
    n_inliers: int


# ----------------------------------------------------------------------------------------- helpers

def _sign_fix(A: np.ndarray) -> np.ndarray:
    """Scale by the sign that makes the largest-magnitude entry positive."""
    flat = A.ravel()
    return A if flat[np.argmax(np.abs(flat))] >= 0 else -A


def _normalize_F(F: np.ndarray) -> np.ndarray:
    return _sign_fix(F / np.linalg.norm(F))


def _hartley(x: np.ndarray, *, strict: bool = True) -> np.ndarray:
    """3x3 similarity moving the centroid of ``x`` (N, 2) to 0 and the mean distance to sqrt(2) (H&Z 4.4.4)."""
    c = x.mean(axis=0)
    if not np.linalg.norm(x - c, axis=1).mean() > 1e-12 * max(1.0, np.abs(c).max()):
        if strict:
            raise DegenerateError('all points coincide in one image: the epipolar geometry is undetermined')
        T = np.eye(3)
        T[:2, 2] = -c
        return T
    return similarity_conditioner(x)


def _design(xl_h: np.ndarray, xr_h: np.ndarray) -> np.ndarray:
    """Rows of the 8-point design matrix: x_r^T F x_l = row . vec(F) (row-major vec), shape (..., 9)."""
    return (xr_h[..., :, None] * xl_h[..., None, :]).reshape(xl_h.shape[:-1] + (9,))


def _rank2(F: np.ndarray) -> np.ndarray:
    """Closest rank-2 matrix (Frobenius), batched over leading axes (H&Z 11.1.1)."""
    u, s, vt = np.linalg.svd(F)
    s[..., 2] = 0.0
    return u @ (s[..., :, None] * vt)


def _eight_point_batch(xl_n: np.ndarray, xr_n: np.ndarray) -> np.ndarray:
    """Normalized 8-point F for a batch of minimal samples: (B, 8, 3) x2 -> (B, 3, 3) (H&Z Alg. 11.1)."""
    A = _design(xl_n, xr_n)                                  # (B, 8, 9)
    _, _, vt = np.linalg.svd(A, full_matrices=True)          # null vector = last row of vt (9, 9)
    return _rank2(vt[:, -1, :].reshape(-1, 3, 3))


def _eight_point(xl_n: np.ndarray, xr_n: np.ndarray, what: str) -> np.ndarray:
    """Least-squares 8-point F from K >= 8 normalized correspondences, with a rank check."""
    A = _design(xl_n, xr_n)
    _, s, vt = np.linalg.svd(A, full_matrices=A.shape[0] < 9)
    s8 = s[7] if s.size > 7 else 0.0
    if s[0] == 0 or s8 < _RANK_TOL * s[0]:
        rank = int(np.sum(s > _RANK_TOL * s[0])) if s[0] > 0 else 0
        raise DegenerateError(
            f'{what}: the 8-point design matrix has rank {rank} < 8, so the correspondences do not '
            'determine F (scene points coplanar or collinear, image points collinear, repeated '
            'correspondences, or no baseline)')
    return _rank2(vt[-1].reshape(3, 3))


def _sampson_signed(F: np.ndarray, xl_h: np.ndarray, xr_h: np.ndarray) -> np.ndarray:
    """Signed Sampson residual x_r^T F x_l / |grad|, batched over leading axes of F: (..., N)."""
    Fx = xl_h @ np.swapaxes(F, -1, -2)                   # (..., N, 3): rows F x_l
    Ftx = xr_h @ F                                        # (..., N, 3): rows F^T x_r
    num = np.sum(xr_h * Fx, axis=-1)
    den = Fx[..., 0] ** 2 + Fx[..., 1] ** 2 + Ftx[..., 0] ** 2 + Ftx[..., 1] ** 2
    # den == 0 only at a pair of epipoles (num is 0 there too); NaN propagates.
    return np.where(den == 0, 0.0, num / np.sqrt(np.where(den == 0, 1.0, den)))


# ------------------------------------------------------------------------------------------- public

def sampson_distance(F, x_left, x_right) -> np.ndarray:
    """First-order geometric distance of each correspondence to the epipolar geometry F.

    ``d = |x_r^T F x_l| / sqrt((F x_l)_1^2 + (F x_l)_2^2 + (F^T x_r)_1^2 + (F^T x_r)_2^2)``
    (the square root of the Sampson error, Hartley & Zisserman eq. 11.9). It approximates the
    distance in R^4 from the measured (u_l, v_l, u_r, v_r) to the nearest exactly corresponding
    pair, i.e. ``sqrt(d_left^2 + d_right^2)`` in pixels.

    Parameters
    ----------
    F : array_like, shape (3, 3)
        Fundamental matrix (any scale), ``x_right^T F x_left = 0``.
    x_left, x_right : array_like, shape (N, 2)
        Pixel coordinates; rows with a NaN give NaN.

    Returns
    -------
    ndarray, shape (N,)
        Distances in pixels.

    Examples
    --------
    >>> F = np.array([[0., 0., 0.], [0., 0., -1.], [0., 1., 0.]])   # rectified pair: v_l = v_r
    >>> sampson_distance(F, [[10., 20.]], [[30., 23.]])             # 3 px apart vertically
    array([2.12132034])
    """
    F = check_matrix(F, 'F', (3, 3))
    x_left, x_right = check_pair(x_left, x_right)
    return np.abs(_sampson_signed(F, homogeneous(x_left), homogeneous(x_right)))


def fundamental_matrix(x_left, x_right, *, ransac_threshold: float = 1.0, max_iterations: int = 2000,
                       rng: np.random.Generator | None = None, refine: bool = True) -> FundamentalResult:
    """Estimate the fundamental matrix from pixel correspondences (section 2, [9]).

    1. Rows with a NaN in either image are dropped (they are never inliers).
    2. RANSAC (MSAC scoring) over minimal samples of the Hartley-normalized 8-point algorithm
       (H&Z Algorithms 11.1 and 11.4), with the adaptive number of samples for 99.9 % confidence,
       capped by ``max_iterations``; inliers have a Sampson distance <= ``ransac_threshold``.
    3. The 8-point estimate from all inliers (re-iterated until the inlier set is stable).
    4. If ``refine``: non-linear least squares of the Sampson residuals of the inliers (H&Z
       11.4.3), with F kept exactly rank 2 by the orthonormal parametrization
       F = U diag(cos phi, sin phi, 0) V^T (U, V in SO(3), 7 parameters; Bartoli & Sturm 2004).
       The inlier set is then recomputed and the fit repeated if it changed.

    Parameters
    ----------
    x_left, x_right : array_like, shape (N, 2)
        Corresponding pixels (u, v) in the left and right image; NaN marks a missing point.
    ransac_threshold : float
        Inlier threshold on the Sampson distance, pixels. About 2-3 sigma of the pixel noise.
    max_iterations : int
        Upper bound on the number of RANSAC samples.
    rng : numpy.random.Generator, optional
        Source of the RANSAC samples; default ``np.random.default_rng(0)`` (deterministic).
    refine : bool
        Run step 4.

    Returns
    -------
    FundamentalResult
        ``F`` (3, 3) rank 2, unit Frobenius norm, largest-magnitude entry positive, with
        ``x_right^T F x_left = 0``; ``inliers`` (N,) bool; ``rms_sampson`` (pixels); ``n_inliers``.

    Raises
    ------
    InputError
        Shapes differ or are not (N, 2), infinite values, fewer than 8 finite correspondences,
        a bad parameter.
    DegenerateError
        The correspondences do not determine F (all points coincide, collinear image points,
        coplanar scene, no baseline), or fewer than 8 correspondences agree with any F.

    Examples
    --------
    >>> rng = np.random.default_rng(1)
    >>> X = rng.uniform([-0.2, -0.2, 0.9], [0.2, 0.2, 1.3], (30, 3))    # metres
    >>> x_left = 1000 * X[:, :2] / X[:, 2:] + 400                      # left camera at the origin
    >>> R = np.array([[0.94, 0., -0.342], [0., 1., 0.], [0.342, 0., 0.94]])
    >>> Xr = (X - [0.2, 0., 0.]) @ R                                    # right camera: moved, turned
    >>> x_right = 1000 * Xr[:, :2] / Xr[:, 2:] + 400
    >>> res = fundamental_matrix(x_left, x_right)
    >>> res.n_inliers, bool(res.rms_sampson < 1e-6)
    (30, True)
    """
    x_left, x_right = check_pair(x_left, x_right)
    if not (np.isfinite(ransac_threshold) and ransac_threshold > 0):
        raise InputError(f'ransac_threshold must be a positive number of pixels, got {ransac_threshold}')
    if int(max_iterations) < 1:
        raise InputError(f'max_iterations must be >= 1, got {max_iterations}')
    rng = np.random.default_rng(0 if rng is None else rng)

    index, data = _normalized(x_left, x_right)
    n = index.size
    xl, xr, Tl, Tr = data.xl, data.xr, data.Tl, data.Tr
    t2 = float(ransac_threshold) ** 2
    F = _ransac(data, t2, int(max_iterations), rng)
    F, inl = _refit_on_inliers(data, F, t2)
    if inl.sum() < 8:
        raise DegenerateError(f'fundamental_matrix: only {int(inl.sum())} of {n} correspondences agree with '
                              f'any epipolar geometry within {ransac_threshold} px (need 8)')

    if refine:
        for _ in range(3):
            F = _refine_sampson(F, xl[inl], xr[inl], Tl, Tr)
            new = _sampson_signed(F, xl, xr) ** 2 <= t2
            if np.array_equal(new, inl) or new.sum() < 8:
                break
            inl = new

    F = _normalize_F(F)
    d = np.abs(_sampson_signed(F, xl[inl], xr[inl]))
    mask = np.zeros(x_left.shape[0], dtype=bool)
    mask[index[inl]] = True
    F.setflags(write=False)
    mask.setflags(write=False)
    return FundamentalResult(F=F, inliers=mask, rms_sampson=float(np.sqrt(np.mean(d ** 2))),
                             n_inliers=int(mask.sum()))


@dataclass(frozen=True)
class _Normalized:
    """The finite correspondences, homogeneous in pixels and Hartley-normalized, with the two normalizations."""

    xl: np.ndarray
    xr: np.ndarray
    xl_n: np.ndarray
    xr_n: np.ndarray
    Tl: np.ndarray
    Tr: np.ndarray

    def to_pixels(self, Fn: np.ndarray) -> np.ndarray:
        return self.Tr.T @ Fn @ self.Tl


def _normalized(x_left: np.ndarray, x_right: np.ndarray):
    """The finite correspondences (their row indices) Hartley-normalized; refuses fewer than 8 and a
    degenerate configuration (which stays degenerate for every subset)."""
    finite = np.isfinite(x_left).all(axis=1) & np.isfinite(x_right).all(axis=1)
    index = np.flatnonzero(finite)
    if index.size < 8:
        raise InputError(f'fundamental_matrix needs at least 8 finite correspondences, got {index.size} '
                         f'(of {x_left.shape[0]} rows; rows with NaN are dropped)')
    xl = homogeneous(x_left[index])
    xr = homogeneous(x_right[index])
    Tl, Tr = _hartley(xl[:, :2]), _hartley(xr[:, :2])
    data = _Normalized(xl, xr, xl @ Tl.T, xr @ Tr.T, Tl, Tr)
    _eight_point(data.xl_n, data.xr_n, 'fundamental_matrix')
    return index, data


def _ransac(data: _Normalized, t2: float, max_iterations: int, rng: np.random.Generator) -> np.ndarray:
    """RANSAC with MSAC scores over batches of minimal 8-point samples (H&Z Alg. 11.4), adaptive
    number of samples for 99.9 % confidence, at most ``max_iterations``: the best F (pixels)."""
    n = data.xl.shape[0]
    best_score, best_F = np.inf, np.eye(3)                         # replaced by the first batch
    done, needed = 0, max_iterations
    while done < min(needed, max_iterations):
        b = min(_RANSAC_BATCH, max_iterations - done)
        samples = np.argsort(rng.random((b, n)), axis=1)[:, :8]
        Fs = data.to_pixels(_eight_point_batch(data.xl_n[samples], data.xr_n[samples]))
        d2 = _sampson_signed(Fs, data.xl, data.xr) ** 2               # (b, n)
        scores = np.minimum(d2, t2).sum(axis=1)
        k = int(np.argmin(scores))
        if scores[k] < best_score:
            best_score, best_F = scores[k], Fs[k]
            w = np.mean(d2[k] <= t2)
            if w >= 1.0:
                needed = 0
            elif w > 0.0:
                needed = int(np.ceil(np.log(1 - _RANSAC_CONFIDENCE) / np.log1p(-w ** 8)))
        done += b
    return best_F


def _refit_on_inliers(data: _Normalized, F: np.ndarray, t2: float):
    """The LO step: the 8-point F of the inliers, re-iterated until the inlier set is stable."""
    inl = _sampson_signed(F, data.xl, data.xr) ** 2 <= t2
    for _ in range(5):
        if inl.sum() < 8:
            break
        F = data.to_pixels(_eight_point(data.xl_n[inl], data.xr_n[inl], 'fundamental_matrix (inliers)'))
        new = _sampson_signed(F, data.xl, data.xr) ** 2 <= t2
        if np.array_equal(new, inl):
            break
        inl = new
    return F, inl


def _refine_sampson(F_pix: np.ndarray, xl: np.ndarray, xr: np.ndarray, Tl: np.ndarray, Tr: np.ndarray):
    """Minimize the Sampson residuals (pixels) over rank-2 F = Tr^T U diag(c, s, 0) V^T Tl."""
    Fn = np.linalg.inv(Tr).T @ F_pix @ np.linalg.inv(Tl)       # back to normalized coordinates
    U, s, Vt = np.linalg.svd(Fn / np.linalg.norm(Fn))
    V = Vt.T
    if np.linalg.det(U) < 0:
        U[:, 2] *= -1                                           # F does not depend on the third columns
    if np.linalg.det(V) < 0:
        V[:, 2] *= -1
    phi0 = np.arctan2(s[1], s[0])

    def build(p):
        Uc = U @ Rotation.from_rotvec(p[0:3]).as_matrix()
        Vc = V @ Rotation.from_rotvec(p[3:6]).as_matrix()
        phi = phi0 + p[6]
        return Tr.T @ ((Uc[:, :2] * [np.cos(phi), np.sin(phi)]) @ Vc[:, :2].T) @ Tl

    def residuals(p):
        return _sampson_signed(build(p), xl, xr)

    sol = least_squares(residuals, np.zeros(7), method='lm', xtol=1e-12, ftol=1e-12, gtol=1e-12)
    F_new = build(sol.x)
    # Keep the start if the fit did not improve it (it cannot do worse at the optimum).
    if np.sum(residuals(sol.x) ** 2) <= np.sum(residuals(np.zeros(7)) ** 2):
        return F_new
    return F_pix


def canonical_cameras(F):
    """The canonical projective camera pair of a fundamental matrix (eq. 3).

    ``P_left = [I | 0]``, ``P_right = [[e']x F | e']`` (Hartley & Zisserman Result 9.14), where e'
    is the right epipole, the left null vector of F (``F^T e' = 0``), scaled to unit norm with its
    largest-magnitude component positive; F is first scaled to unit Frobenius norm with its
    largest-magnitude entry positive. So every nonzero multiple of F gives the same pair. The pair's
    own fundamental matrix is F (up to scale) and it fixes the projective camera frame of section 2.

    Parameters
    ----------
    F : array_like, shape (3, 3)
        Rank-2 fundamental matrix with ``x_right^T F x_left = 0``.

    Returns
    -------
    P_left, P_right : ndarray, shape (3, 4)

    Raises
    ------
    InputError
        F not a finite 3x3 matrix, or not of rank 2 (sigma_3 > 1e-6 sigma_1: enforce rank 2 first).
    DegenerateError
        F has rank < 2.

    Examples
    --------
    >>> F = np.array([[0., 0., 0.], [0., 0., -1.], [0., 1., 0.]])
    >>> P_left, P_right = canonical_cameras(F)
    >>> P_left
    array([[1., 0., 0., 0.],
           [0., 1., 0., 0.],
           [0., 0., 1., 0.]])
    >>> P_right[:, 3]                                   # the right epipole, at infinity along u
    array([1., 0., 0.])
    """
    F = check_matrix(F, 'F', (3, 3))
    if not np.any(F):
        raise DegenerateError('F is the zero matrix')
    F = _normalize_F(F)
    U, s, _ = np.linalg.svd(F)
    if s[1] < 1e-12 * s[0]:
        raise DegenerateError('F has rank < 2: it is not a fundamental matrix')
    if s[2] > 1e-6 * s[0]:
        raise InputError(f'F is not of rank 2 (sigma3/sigma1 = {s[2] / s[0]:.2e}); '
                         'enforce rank 2 first (fundamental_matrix does)')
    e = _sign_fix(U[:, 2])
    P_left = np.hstack([np.eye(3), np.zeros((3, 1))])
    P_right = np.hstack([skew(e) @ F, e[:, None]])
    return P_left, P_right


def fundamental_from_cameras(P_left, P_right) -> np.ndarray:
    """The fundamental matrix of a camera pair: ``F = [e']x P_right P_left^+`` (H&Z eq. 9.1).

    Parameters
    ----------
    P_left, P_right : array_like, shape (3, 4)

    Returns
    -------
    ndarray, shape (3, 3)
        F with ``x_right^T F x_left = 0``, unit Frobenius norm, largest-magnitude entry positive.

    Raises
    ------
    DegenerateError
        The two cameras share their centre (no baseline, no epipolar geometry).

    Examples
    --------
    >>> P_left = np.hstack([np.eye(3), np.zeros((3, 1))])
    >>> P_right = np.hstack([np.eye(3), [[-1.], [0.], [0.]]])        # translated along u
    >>> fundamental_from_cameras(P_left, P_right).round(6) + 0.0
    array([[ 0.      ,  0.      ,  0.      ],
           [ 0.      ,  0.      ,  0.707107],
           [ 0.      , -0.707107,  0.      ]])
    """
    P_left = check_camera(P_left, 'P_left')
    P_right = check_camera(P_right, 'P_right')
    C = np.linalg.svd(P_left)[2][-1]                       # centre of the left camera: P_left C = 0
    e = P_right @ C
    if np.linalg.norm(e) < 1e-12 * np.linalg.norm(P_right) * np.linalg.norm(C):
        raise DegenerateError('the two cameras have the same centre: there is no epipolar geometry')
    return _normalize_F(skew(e) @ P_right @ np.linalg.pinv(P_left))


def _optimal_correction(F: np.ndarray, xl: np.ndarray, xr: np.ndarray, iterations: int = 8):
    """Move each correspondence to the nearest pair that satisfies x_r^T F x_l = 0 exactly.

    Iterated first-order (Sampson) correction (H&Z 12.4 / eq. 12.6, iterated as by Kanatani):
    X^_{k+1} = X - J_k^T (eps(X^_k) + J_k (X - X^_k)) / |J_k|^2, with X = (u_l, v_l, u_r, v_r) and
    J_k the gradient of eps = x_r^T F x_l at X^_k. Its fixed points satisfy the optimality
    conditions of min |X^ - X|^2 s.t. eps(X^) = 0; the first step is the Sampson correction.
    """
    X = np.concatenate([xl, xr], axis=1)                  # (N, 4)
    Xh = X.copy()
    for _ in range(iterations):
        hl, hr = homogeneous(Xh[:, :2]), homogeneous(Xh[:, 2:])
        Fx = hl @ F.T
        Ftx = hr @ F
        eps = np.sum(hr * Fx, axis=1)
        J = np.concatenate([Ftx[:, :2], Fx[:, :2]], axis=1)
        nrm = np.sum(J ** 2, axis=1)
        ok = nrm > 0
        lam = np.zeros_like(eps)
        lam[ok] = (eps[ok] + np.sum(J[ok] * (X[ok] - Xh[ok]), axis=1)) / nrm[ok]
        new = X - J * lam[:, None]
        step = np.max(np.abs(new - Xh)) if new.size else 0.0
        Xh = new
        if step < 1e-12 * (1.0 + np.abs(X).max()):
            break
    return Xh[:, :2], Xh[:, 2:]


def triangulate(P_left, P_right, x_left, x_right, *, optimal: bool = True) -> np.ndarray:
    """Projective points from their two images: solve m ~ P M, m' ~ P' M (eq. 3).

    Linear (DLT) triangulation, H&Z 12.2: for each point the 4x4 system
    ``[u p3 - p1; v p3 - p2; u' p3' - p1'; v' p3' - p2'] M = 0`` (rows of the cameras after
    Hartley normalization of each image, each equation scaled to unit norm) is solved by a batched
    SVD. With ``optimal=True`` the correspondences are first moved to the nearest pair that
    satisfies the epipolar constraint of the two cameras exactly (iterated Sampson correction,
    H&Z 12.4), so that the two rays meet and the point is the maximum-likelihood estimate under
    Gaussian pixel noise (H&Z 12.3) rather than the algebraic one.

    Parameters
    ----------
    P_left, P_right : array_like, shape (3, 4)
        Camera matrices, e.g. from :func:`canonical_cameras`.
    x_left, x_right : array_like, shape (N, 2)
        Pixels; a row with a NaN (point not seen in that image) gives a NaN row.
    optimal : bool
        Apply the epipolar correction before the linear solve.

    Returns
    -------
    ndarray, shape (N, 4)
        Homogeneous projective points, each of unit Euclidean norm, with the sign that makes
        ``(P_left @ M)[2] > 0`` (the homogeneous left image point has positive last coordinate;
        if that is 0, the largest-magnitude component of M is positive). NaN rows for missing
        points.

    Raises
    ------
    InputError
        Bad shapes or infinite values.
    DegenerateError
        A camera matrix of rank < 3, or (``optimal``) cameras that share their centre.

    Examples
    --------
    >>> P_left = np.hstack([np.eye(3), np.zeros((3, 1))])
    >>> P_right = np.hstack([np.eye(3), [[-1.], [0.], [0.]]])
    >>> M = triangulate(P_left, P_right, [[0.5, 0.25]], [[0.0, 0.25]])
    >>> M / M[:, 3:]                                              # the point (1, 0.5, 2)
    array([[1. , 0.5, 2. , 1. ]])
    """
    P_left = check_camera(P_left, 'P_left')
    P_right = check_camera(P_right, 'P_right')
    x_left, x_right = check_pair(x_left, x_right)
    n = x_left.shape[0]
    out = np.full((n, 4), np.nan)
    ok = np.isfinite(x_left).all(axis=1) & np.isfinite(x_right).all(axis=1)
    if not ok.any():
        return out
    xl, xr = x_left[ok], x_right[ok]
    if optimal:
        xl, xr = _optimal_correction(fundamental_from_cameras(P_left, P_right), xl, xr)
    Tl, Tr = _hartley(xl, strict=False), _hartley(xr, strict=False)
    Pl, Pr = Tl @ P_left, Tr @ P_right
    hl, hr = homogeneous(xl) @ Tl.T, homogeneous(xr) @ Tr.T
    A = np.stack([hl[:, 0:1] * Pl[2] - Pl[0], hl[:, 1:2] * Pl[2] - Pl[1],
                  hr[:, 0:1] * Pr[2] - Pr[0], hr[:, 1:2] * Pr[2] - Pr[1]], axis=1)     # (n, 4, 4)
    A /= np.linalg.norm(A, axis=2, keepdims=True)
    M = np.linalg.svd(A)[2][:, -1, :]
    M /= np.linalg.norm(M, axis=1, keepdims=True)
    depth = M @ P_left[2]
    big = M[np.arange(M.shape[0]), np.argmax(np.abs(M), axis=1)]
    sign = np.where(depth != 0, np.sign(depth), np.sign(big))
    out[ok] = M * sign[:, None]
    return out
