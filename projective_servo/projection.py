"""The perspective map of the rig and the small operations every geometric estimator shares (eqs. 3, 45, 46).

One implementation of each: the input checks, homogeneous coordinates, the cross-product matrix
``[v]x``, the projection ``m ~ P M`` (eq. 3) and its derivative (eq. 45), the stacking of a stereo
measurement per point as ``(u_l, v_l, u_r, v_r)`` (eq. 46), stereo reprojection residuals and the
similarity conditioning of a point cloud (Hartley & Zisserman 4.4.4). :mod:`.epipolar`,
:mod:`.displacement`, :mod:`.chain` and :mod:`.calibration` call these.

Conventions
-----------
* Pixel arrays are rows ``(N, 2)`` = (u, v); projective points are rows ``(N, 4)``; finite points of
  a metric-like frame rows ``(N, 3)`` (read as ``[X, 1]``).
* A row holding a NaN is missing and stays NaN; the checks refuse infinite values.
* ``check=False`` skips the input checks (the fast path for inner loops whose inputs are known good).
"""
from __future__ import annotations

import numpy as np

from .errors import DegenerateError, InputError

__all__ = [
    'MarkerIndex',
    'check_camera',
    'check_matrix',
    'check_pair',
    'check_points',
    'dehomogenize',
    'homogeneous',
    'perspective_jacobian',
    'pixels',
    'project',
    'reprojection_residuals',
    'similarity_conditioner',
    'skew',
    'stack_rows',
    'stack_views',
]


# ------------------------------------------------------------------------------------------ checks

def check_matrix(A, name: str, shape: tuple) -> np.ndarray:
    """Validate a finite float matrix of the given shape and return it (InputError naming ``name``)."""
    dims = 'x'.join(str(d) for d in shape)
    try:
        A = np.asarray(A, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f'{name} must be a numeric {dims} matrix: {exc}') from None
    if A.shape != tuple(shape):
        raise InputError(f'{name} must be a finite {dims} matrix, got shape {A.shape}')
    if not np.isfinite(A).all():
        raise InputError(f'{name} must be a finite {dims} matrix: it contains NaN or inf')
    return A


def check_points(x, name: str, dim: int = 2) -> np.ndarray:
    """Validate an ``(N, dim)`` float array (NaN allowed: a missing row; inf not) and return it."""
    try:
        x = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f'{name} must be a numeric array of shape (N, {dim}): {exc}') from None
    if x.ndim != 2 or x.shape[1] != dim:
        raise InputError(f'{name} must have shape (N, {dim}), got {x.shape}')
    if np.isinf(x).any():
        rows = np.flatnonzero(np.isinf(x).any(axis=1))
        raise InputError(f'{name} contains infinite values (rows {rows[:10].tolist()})')
    return x


def check_pair(x_left, x_right, dim: int = 2):
    """Validate two ``(N, dim)`` arrays of corresponding rows (see :func:`check_points`)."""
    x_left = check_points(x_left, 'x_left', dim)
    x_right = check_points(x_right, 'x_right', dim)
    if x_left.shape != x_right.shape:
        raise InputError(f'x_left and x_right must have the same shape, got {x_left.shape} and {x_right.shape}')
    return x_left, x_right


def check_camera(P, name: str) -> np.ndarray:
    """Validate a finite 3x4 camera matrix of rank 3 and return it."""
    P = check_matrix(P, name, (3, 4))
    s = np.linalg.svd(P, compute_uv=False)
    if s[0] == 0 or s[2] < 1e-12 * s[0]:
        raise DegenerateError(f'{name} has rank < 3: it is not a camera matrix')
    return P


# ------------------------------------------------------------------------------ small operations

def homogeneous(x: np.ndarray) -> np.ndarray:
    """Rows ``(..., d)`` -> ``(..., d + 1)`` with a last coordinate 1."""
    return np.concatenate([x, np.ones(x.shape[:-1] + (1,))], axis=-1)


def dehomogenize(M: np.ndarray) -> np.ndarray:
    """Rows ``(..., d + 1)`` -> ``(..., d)``: divided by their last coordinate."""
    return M[..., :-1] / M[..., -1:]


def skew(v) -> np.ndarray:
    """The cross-product matrix ``[v]x`` (3, 3) of a 3-vector: ``[v]x u = v x u``.

    Examples
    --------
    >>> skew([1.0, 2.0, 3.0]) @ [4.0, 5.0, 6.0]          # (1, 2, 3) x (4, 5, 6)
    array([-3.,  6., -3.])
    """
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def similarity_conditioner(X: np.ndarray) -> np.ndarray:
    """The similarity ``T`` ((d+1, d+1)) moving finite points ``X`` (N, d) to centroid 0 and mean
    distance ``sqrt(d)`` from it (Hartley & Zisserman 4.4.4); ``homogeneous(X) @ T.T`` applies it.

    Points that all coincide get scale 1 (the caller decides whether that is degenerate).

    Examples
    --------
    >>> similarity_conditioner(np.array([[0.0, 0.0], [2.0, 0.0]]))
    array([[ 1.41421356,  0.        , -1.41421356],
           [ 0.        ,  1.41421356, -0.        ],
           [ 0.        ,  0.        ,  1.        ]])
    """
    d = X.shape[1]
    c = X.mean(axis=0)
    spread = np.linalg.norm(X - c, axis=1).mean()
    s = np.sqrt(d) / spread if spread > 0 else 1.0
    T = np.eye(d + 1)
    T[:d, :d] *= s
    T[:d, d] = -s * c
    return T


# -------------------------------------------------------------------------------------- the map

def project(P, M, *, check: bool = True) -> np.ndarray:
    """Pixels of points: ``m ~ P M`` (eq. 3), dehomogenized, over any leading axes.

    Parameters
    ----------
    P : array_like, shape (3, 4)
    M : array_like, shape (..., 4) or (..., 3)
        Projective points, or finite points of the camera's frame read as ``[X, 1]``.
        NaN rows give NaN rows.
    check : bool
        Validate the shapes (``False``: the fast path for known-good arrays).

    Returns
    -------
    ndarray, shape (..., 2)
        (u, v); a point on the camera's principal plane (``m_3 = 0``) gives NaN.

    Examples
    --------
    >>> project(np.hstack([np.eye(3), np.zeros((3, 1))]), [[1., 0.5, 2., 1.], [1., 1., 0., 1.]])
    array([[0.5 , 0.25],
           [ nan,  nan]])
    """
    if check:
        P = check_matrix(P, 'P', (3, 4))
        M = np.asarray(M, dtype=float)
        if M.ndim < 1 or M.shape[-1] not in (3, 4):
            raise InputError(f'points must have shape (..., 4) or (..., 3), got {M.shape}')
    return pixels(M @ P.T if M.shape[-1] == 4 else M @ P[:, :3].T + P[:, 3])


def pixels(m: np.ndarray) -> np.ndarray:
    """Pixels ``(m_1 / m_3, m_2 / m_3)`` (..., 2) of image points ``m = P M`` (..., 3), the last step of
    :func:`project` (eq. 3); NaN where not finite (a point on the camera's principal plane, ``m_3 = 0``).

    >>> pixels(np.array([[2.0, 4.0, 2.0], [1.0, 1.0, 0.0]]))
    array([[ 1.,  2.],
           [nan, nan]])
    """
    with np.errstate(divide='ignore', invalid='ignore'):
        s = m[..., :2] / m[..., 2:3]
    s[~np.isfinite(s).all(axis=-1)] = np.nan
    return s


def perspective_jacobian(m: np.ndarray):
    """Pixels ``s = C(m) = (m_1 / m_3, m_2 / m_3)`` of image points ``m`` (..., 3) and the
    derivative ``J_C = ds/dm`` (..., 2, 3) of eq. (45): ``J_C = [[1, 0, -u], [0, 1, -v]] / m_3``.

    The chain rule gives every other derivative: ``ds/dM = J_C P``, ``ds/dq = J_C P dM/dq`` (46).

    Examples
    --------
    >>> s, J = perspective_jacobian(np.array([[2.0, 4.0, 2.0]]))
    >>> s
    array([[1., 2.]])
    >>> J
    array([[[ 0.5,  0. , -0.5],
            [ 0. ,  0.5, -1. ]]])
    """
    inv = 1.0 / m[..., 2]
    s = m[..., :2] * inv[..., None]
    J = np.zeros(m.shape[:-1] + (2, 3))
    J[..., 0, 0] = inv
    J[..., 1, 1] = inv
    J[..., :, 2] = -s * inv[..., None]
    return s, J


def stack_views(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """(N, 2) left and right pixels -> (4N,) ordered per point as (u_l, v_l, u_r, v_r) (eq. 46); over any
    leading axes, (..., N, 2) -> (..., 4N).

    Examples
    --------
    >>> stack_views(np.array([[1., 2.], [5., 6.]]), np.array([[3., 4.], [7., 8.]]))
    array([1., 2., 3., 4., 5., 6., 7., 8.])
    """
    left = np.asarray(left)
    return np.concatenate([left, right], axis=-1).reshape(left.shape[:-2] + (-1,))


def stack_rows(positions) -> np.ndarray:
    """Rows (4k,) of a :func:`stack_views` stack, or of a stereo image Jacobian, for point positions (k,).

    >>> stack_rows([2, 0]).tolist()
    [8, 9, 10, 11, 0, 1, 2, 3]
    """
    idx = np.asarray(positions, dtype=int).reshape(-1)
    return (4 * idx[:, None] + np.arange(4)).reshape(-1)


class MarkerIndex:
    """Marker ids -> their positions in ``ids`` (rows of the points; :func:`stack_rows` for a stack).

    The model and the study's Jacobian providers select markers by id through this.

    >>> index = MarkerIndex([5, 7, 9], 'the model')
    >>> index([9, 5]).tolist(), index().tolist()
    ([2, 0], [0, 1, 2])
    >>> index([6])
    Traceback (most recent call last):
    ...
    projective_servo.errors.InputError: marker id 6 is not in the model (ids [5, 7, 9])
    """

    def __init__(self, ids, owner: str):
        self.ids = np.asarray(ids, dtype=int).reshape(-1)
        self.owner = owner
        self._position = {int(m): k for k, m in enumerate(self.ids)}
        self._last: tuple = (None, None)      # the last query and its answer: a servo asks for the same ids often

    def __call__(self, markers=None) -> np.ndarray:
        """Positions (k,) of the ids ``markers`` (None: all, in order); InputError naming an unknown id.
        The array returned is read-only (it may be the answer to the last query, kept)."""
        if markers is None:
            return np.arange(len(self.ids))
        key, last = tuple(markers), self._last
        if key == last[0]:
            return last[1]
        try:
            rows = np.array([self._position[int(m)] for m in key], dtype=int)
        except KeyError as exc:
            raise InputError(f'marker id {exc.args[0]} is not in {self.owner} (ids {self.ids.tolist()})') from None
        rows.flags.writeable = False
        self._last = (key, rows)
        return rows


def reprojection_residuals(P_left, P_right, M, x_left, x_right) -> np.ndarray:
    """Predicted minus observed pixels of projective points in both images (eq. 3).

    Parameters
    ----------
    P_left, P_right : array_like, shape (3, 4)
    M : array_like, shape (N, 4)
        Projective points (NaN row = unknown point).
    x_left, x_right : array_like, shape (N, 2)
        Observed pixels (NaN row = not seen).

    Returns
    -------
    ndarray, shape (N, 4)
        Rows (u_l, v_l, u_r, v_r) of ``project(P, M) - x``, the order of :func:`stack_views` and of
        the image Jacobian rows (eq. 46); NaN where the point or the observation is missing or
        the point projects to infinity.

    Examples
    --------
    >>> P_left = np.hstack([np.eye(3), np.zeros((3, 1))])
    >>> P_right = np.hstack([np.eye(3), [[-1.], [0.], [0.]]])
    >>> reprojection_residuals(P_left, P_right, [[1., 0.5, 2., 1.]], [[0.5, 0.25]], [[0.1, 0.25]])
    array([[ 0. ,  0. , -0.1,  0. ]])
    """
    M = check_points(M, 'M', 4)
    x_left, x_right = check_pair(x_left, x_right)
    if M.shape[0] != x_left.shape[0]:
        raise InputError(f'M has {M.shape[0]} rows but the images have {x_left.shape[0]}')
    out = np.concatenate([project(P_left, M) - x_left, project(P_right, M) - x_right], axis=1)
    out[~np.isfinite(x_left).all(axis=1), :2] = np.nan           # a partly NaN row is a missing point
    out[~np.isfinite(x_right).all(axis=1), 2:] = np.nan
    return out
