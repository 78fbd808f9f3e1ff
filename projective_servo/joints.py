"""Projective joints: p-rotations and p-translations, their exponentials and logarithms (section 5).

A revolute joint seen by a weakly calibrated rig moves points by a *p-rotation*
``H_R(theta) = exp(theta G)`` whose generator ``G = H_J^-1 Ĵ_R H_J`` (eq. 24) satisfies
``G^3 = -G``; a prismatic joint by a *p-translation* ``H_T(tau) = I + tau G`` with ``G^2 = 0``
(section 5.2). Both exponentials have the common closed form

    exp(q G) = I + s(q) G + c(q) G^2,   s = sin q, c = 1 - cos q   (revolute, eq. 26)
                                        s = q,     c = 0           (prismatic)

which :func:`joint_exp` evaluates for any number of joints at once.

Examples
--------
>>> import numpy as np
>>> G = prot_generator(np.eye(4))            # rotation about the z axis of the frame
>>> H = prot_exp(G, 0.5)
>>> G2, theta = prot_log(H)
>>> bool(np.allclose(G2, G)), round(theta, 6)
(True, 0.5)
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import logm

from .displacement import normalize_displacement
from .errors import DegenerateError, InputError
from .projection import check_matrix

__all__ = ['REVOLUTE', 'PRISMATIC', 'JOINT_TYPES', 'J_ROTATION', 'J_TRANSLATION',
           'prot_generator', 'ptrans_generator', 'prot_exp', 'prot_log', 'ptrans_exp', 'ptrans_log',
           'joint_exp', 'joint_log', 'exp_coefficients', 'revolute_mask', 'check_generator']

REVOLUTE = 'revolute'
PRISMATIC = 'prismatic'
JOINT_TYPES = (REVOLUTE, PRISMATIC)

#: Ĵ_R of eq. (23): the se(3) generator of rotations about z.
J_ROTATION = np.array([[0., -1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]])
#: The generator of unit translations along z (eq. 30, ERRATA): 1 at row 3, column 4.
J_TRANSLATION = np.array([[0., 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 0, 0]])

#: |sin(theta)| below which the logarithm of eq. (27) is refused.
SIN_TOLERANCE = 1e-6

_EYE4 = np.eye(4)
_EYE4.flags.writeable = False        # shared by every evaluation: never written


def prot_generator(H_J: np.ndarray) -> np.ndarray:
    """Generator ``G = H_J^-1 Ĵ_R H_J`` of the p-rotation with Jordan frame ``H_J`` (eqs. 20, 24).

    Equivalently ``G = k2 h1^T - k1 h2^T`` (eq. 25, ERRATA), h_j the rows of H_J and k_i the
    columns of its inverse.
    """
    H_J = check_matrix(H_J, 'H_J', (4, 4))
    try:
        return np.linalg.solve(H_J, J_ROTATION @ H_J)
    except np.linalg.LinAlgError as exc:
        raise DegenerateError('prot_generator: H_J is singular') from exc


def ptrans_generator(H_J: np.ndarray) -> np.ndarray:
    """Generator ``G = H_J^-1 Ĵ_T H_J = k3 h4^T`` of a p-translation (eq. 30, ERRATA)."""
    H_J = check_matrix(H_J, 'H_J', (4, 4))
    try:
        return np.linalg.solve(H_J, J_TRANSLATION @ H_J)
    except np.linalg.LinAlgError as exc:
        raise DegenerateError('ptrans_generator: H_J is singular') from exc


def exp_coefficients(q, kinds) -> tuple[np.ndarray, np.ndarray]:
    """The coefficients ``(s, c)`` of ``exp(q G) = I + s G + c G^2`` per joint.

    Parameters
    ----------
    q : array_like, shape (n,)
        Joint displacements from the zero reference (rad or m).
    kinds : sequence of str, length n
        ``'revolute'`` or ``'prismatic'`` per joint (or :func:`revolute_mask`'s boolean mask).

    ``q`` may have leading axes, ``(..., n)``: several configurations at once.
    """
    q = np.asarray(q, dtype=float)
    revolute = revolute_mask(kinds)
    s = np.where(revolute, np.sin(q), q)
    c = np.where(revolute, 1.0 - np.cos(q), 0.0)
    return s, c


def revolute_mask(kinds) -> np.ndarray:
    """``True`` per revolute joint, shape (n,): ``kinds`` as strings, or already such a mask (returned as it is;
    a model keeps its mask so that every evaluation does not compare the strings again)."""
    kinds = np.asarray(kinds)
    return kinds if kinds.dtype == bool else kinds == REVOLUTE


def joint_exp(generators, q, kinds, generators_sq=None) -> np.ndarray:
    """``exp(q_k G_k)`` for every joint at once (eq. 26 and section 5.2).

    Parameters
    ----------
    generators : ndarray, shape (n, 4, 4)
    q : array_like, shape (n,) or (..., n)
        Several configurations at once over leading axes.
    kinds : sequence of str, length n
        Or :func:`revolute_mask`'s mask.
    generators_sq : ndarray, shape (n, 4, 4), optional
        Precomputed ``G_k @ G_k`` (saves a batched product per call).

    Returns
    -------
    ndarray, shape (n, 4, 4) or (..., n, 4, 4)
    """
    G = np.asarray(generators, dtype=float)
    G2 = G @ G if generators_sq is None else generators_sq
    s, c = exp_coefficients(q, kinds)
    return _EYE4 + s[..., None, None] * G + c[..., None, None] * G2


def prot_exp(G: np.ndarray, theta, *, check: bool = True) -> np.ndarray:
    """Rodrigues form of a p-rotation, ``I + sin(theta) G + (1 - cos(theta)) G^2`` (eq. 26).

    ``theta`` may be a scalar (returns (4, 4)) or an array (returns ``theta.shape + (4, 4)``).
    With ``check=False`` (the fast path, no validation) ``G`` may be any square matrix with
    ``G^3 = -G``: ``prot_exp(skew(w), theta, check=False)`` is the rotation by theta about a unit
    axis w of a metric frame (the Rodrigues formula; eq. 14).

    Examples
    --------
    >>> from projective_servo.projection import skew
    >>> prot_exp(skew([0.0, 0.0, 1.0]), np.pi / 2, check=False).round(12) + 0.0
    array([[ 0., -1.,  0.],
           [ 1.,  0.,  0.],
           [ 0.,  0.,  1.]])
    """
    if check:
        G = check_matrix(G, 'G', (4, 4))
    theta = np.asarray(theta, dtype=float)
    s = np.sin(theta)[..., None, None]
    c = (1.0 - np.cos(theta))[..., None, None]
    return np.eye(G.shape[-1]) + s * G + c * (G @ G)


def prot_log(H: np.ndarray) -> tuple[np.ndarray, float]:
    """Generator and angle of a p-rotation: eqs. (21) and (27), with theta in [0, pi].

    ``H`` is first normalized (eq. 12); ``cos(theta) = (trace H - 2) / 2`` is clamped to
    [-1, 1] (ERRATA), then ``G = (H - H^-1) / (2 sin theta)``.

    Raises
    ------
    DegenerateError
        Where ``|sin(theta)| < 1e-6`` (theta ~ 0 or pi): the logarithm is not defined there.
    """
    H = normalize_displacement(H)
    cos_theta = float(np.clip((np.trace(H) - 2.0) / 2.0, -1.0, 1.0))
    theta = float(np.arccos(cos_theta))
    sin_theta = np.sin(theta)
    if abs(sin_theta) < SIN_TOLERANCE:
        raise DegenerateError(f'prot_log: rotation angle {np.degrees(theta):.4g} deg has sin(theta) ~ 0; '
                              'the p-rotation logarithm (eq. 27) is undefined there')
    G = (H - np.linalg.inv(H)) / (2.0 * sin_theta)
    return G, theta


def ptrans_exp(G: np.ndarray, tau, *, check: bool = True) -> np.ndarray:
    """p-translation ``I + tau G`` (section 5.2; exact because G^2 = 0); ``check=False`` skips the checks."""
    if check:
        G = check_matrix(G, 'G', (4, 4))
    tau = np.asarray(tau, dtype=float)
    return np.eye(4) + tau[..., None, None] * G


def ptrans_log(H: np.ndarray, tau: float) -> np.ndarray:
    """Generator ``(H - I) / tau`` of a p-translation by ``tau`` joint units (section 5.2, ERRATA)."""
    tau = float(tau)
    if not np.isfinite(tau) or abs(tau) < 1e-12:
        raise DegenerateError(f'ptrans_log: translation {tau} is zero or not finite')
    return (normalize_displacement(H) - np.eye(4)) / tau


def joint_log(H: np.ndarray, q: float, kind: str) -> np.ndarray:
    """The generator ``G`` of a joint from one trial displacement ``H = exp(q G)`` (eq. 27 generalized).

    ``H`` is normalized (eq. 12). For a revolute joint ``G = log(H) / q``, the real part of the
    principal matrix logarithm over the encoder's displacement (ERRATA: unlike the angle of eq. 21,
    the logarithm also gives a usable start from a noisy H that is not exactly a p-rotation); for a
    prismatic joint ``G = (H - I) / q`` (:func:`ptrans_log`).

    Examples
    --------
    >>> G = prot_generator(np.eye(4))
    >>> bool(np.allclose(joint_log(prot_exp(G, -0.4), -0.4, REVOLUTE), G))
    True
    """
    q = float(q)
    if kind == REVOLUTE:
        if not np.isfinite(q) or abs(q) < 1e-12:
            raise DegenerateError(f'joint_log: the revolute trial displacement {q} is zero or not finite')
        return np.real(logm(normalize_displacement(H))) / q
    if kind == PRISMATIC:
        return ptrans_log(H, q)
    raise InputError(f'joint kind must be one of {JOINT_TYPES}, got {kind!r}')


def check_generator(G: np.ndarray, kind: str, rtol: float = 1e-6) -> np.ndarray:
    """Validate that ``G`` is a p-rotation (G^3 = -G, rank 2) or p-translation (G^2 = 0) generator.

    Returns ``G``; raises InputError naming the violated identity.
    """
    G = check_matrix(G, 'generator', (4, 4))
    norm = float(np.linalg.norm(G))
    if kind == REVOLUTE:
        err = np.linalg.norm(G @ G @ G + G) / max(norm ** 3 + norm, 1e-300)
        if err > rtol or norm == 0:
            raise InputError(f'revolute generator violates G^3 = -G (relative error {err:.3g})')
    elif kind == PRISMATIC:
        err = np.linalg.norm(G @ G) / max(norm ** 2, 1e-300)
        if err > rtol or norm == 0:
            raise InputError(f'prismatic generator violates G^2 = 0 (relative error {err:.3g})')
    else:
        raise InputError(f'joint kind must be one of {JOINT_TYPES}, got {kind!r}')
    return G
