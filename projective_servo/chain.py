"""The articulated chain in projective space: product of exponentials and image Jacobians.

Section 5.3-6 of the paper. With generators ``G_k`` of the joints at the zero reference
(eq. 33), the element displacement of element i is

    HH_i(q) = exp(q_1 G_1) ... exp(q_i G_i)                                   (34)

and a point M0 on the tip element moves to ``M(q) = HH_n(q) M0``. Its derivative w.r.t. joint k
is (eqs. 37, 39, 44, ERRATA)

    dM/dq_k = HH_{k-1}(q) G_k HH_{k-1}(q)^-1 M(q) = HH_{k-1}(q) G_k exp(q_k G_k) ... exp(q_n G_n) M0,

evaluated here without any matrix inverse, from prefix and suffix products of the joint
exponentials. The pixel Jacobian of the perspective map (45, :mod:`.projection`) gives the stereo stack (46).

Here ``q`` is always the displacement from the zero reference; :class:`projective_servo.model.ProjectiveModel`
subtracts the zero reference for callers. Points are rows ``(N, 4)``; all markers ride on the tip.
"""
from __future__ import annotations

import numpy as np

from .errors import InputError
from .joints import joint_exp
from .projection import perspective_jacobian, pixels, project, stack_views

# project and stack_views live in projection; named here too, where the chain's users look for them
__all__ = ['element_displacements', 'tip_displacement', 'point_jacobian', 'image_jacobian', 'images_and_jacobian',
           'project', 'stack_views']


def _check_chain(generators, kinds, q):
    G = np.asarray(generators, dtype=float)
    q = np.asarray(q, dtype=float)
    q = q.reshape(-1) if q.ndim < 2 else q
    if G.ndim != 3 or G.shape[1:] != (4, 4):
        raise InputError(f'generators must have shape (n, 4, 4), got {G.shape}')
    if len(kinds) != len(G) or q.shape[-1] != len(G):
        raise InputError(f'{len(G)} generators, {len(kinds)} joint kinds and {q.shape[-1]} joint values')
    if not np.isfinite(q).all():
        raise InputError(f'joint values contain NaN or inf: {q}')
    return G, q


def element_displacements(generators, kinds, q) -> np.ndarray:
    """``HH_1(q) ... HH_n(q)``, the p-displacements of every element (eq. 34).

    Parameters
    ----------
    generators : ndarray, shape (n, 4, 4)
    kinds : sequence of str, length n
    q : array_like, shape (n,)
        Displacements from the zero reference.

    Returns
    -------
    ndarray, shape (n, 4, 4)
        ``out[i] = exp(q_1 G_1) ... exp(q_{i+1} G_{i+1})``.

    Examples
    --------
    >>> from projective_servo.joints import prot_generator
    >>> G = np.stack([prot_generator(np.eye(4))] * 2)
    >>> HH = element_displacements(G, ['revolute'] * 2, [0.1, 0.2])
    >>> from projective_servo.joints import prot_exp
    >>> bool(np.allclose(HH[1], prot_exp(G[0], 0.3)))
    True
    """
    G, q = _check_chain(generators, kinds, q)
    return np.array(_prefix_products(joint_exp(G, q, kinds))[1:])


def tip_displacement(generators, kinds, q, generators_sq=None, *, check: bool = True) -> np.ndarray:
    """``HH_n(q) = exp(q_1 G_1) ... exp(q_n G_n)``, the p-displacement of the tip element (eq. 34), (4, 4);
    for ``q`` of shape (..., n) several configurations at once, (..., 4, 4).

    Parameters as for :func:`element_displacements`; ``check=False`` skips the input checks (the fast
    path of :meth:`~projective_servo.model.ProjectiveModel.predict_stack`, whose model checks its own).

    >>> from projective_servo.joints import prot_generator
    >>> G = np.stack([prot_generator(np.eye(4))] * 2)
    >>> HH = element_displacements(G, ['revolute'] * 2, [0.1, 0.2])
    >>> bool(np.allclose(tip_displacement(G, ['revolute'] * 2, [[0.1, 0.2], [0.0, 0.0]]), [HH[-1], np.eye(4)]))
    True
    """
    if check:
        generators, q = _check_chain(generators, kinds, q)
    E = joint_exp(generators, q, kinds, generators_sq)
    H = E[..., 0, :, :]
    for k in range(1, E.shape[-3]):
        H = H @ E[..., k, :, :]
    return H


def _prefix_products(E) -> list:
    """``[I, E_0, E_0 E_1, ..., E_0 ... E_{n-1}]``: prefix[k] is HH_{k-1} (0-based, eq. 34)."""
    prefix = [np.eye(4)]
    for k in range(len(E)):
        prefix.append(prefix[-1] @ E[k])
    return prefix


def _joint_factors(G, G2, kinds, q):
    """Per joint k: ``A_k = HH_{k-1} G_k S_k`` with ``S_k = E_k ... E_n``, and ``HH_n``."""
    E = joint_exp(G, q, kinds, G2)
    n = len(E)
    prefix = _prefix_products(E)
    suffix = [E[n - 1]]                # reversed: suffix[j] = E_{n-1-j} ... E_{n-1}
    for k in range(n - 2, -1, -1):
        suffix.append(E[k] @ suffix[-1])
    return np.array(prefix[:-1]) @ G @ np.array(suffix[::-1]), prefix[-1]


def point_jacobian(generators, kinds, q, M0, generators_sq=None, *, check: bool = True):
    """Points of the tip element at ``q`` and their derivatives (eqs. 34, 39-44).

    Parameters
    ----------
    generators, kinds, q
        The chain and its joint values, as for :func:`element_displacements`.
    M0 : ndarray, shape (N, 4)
        Projective points at the zero reference.
    generators_sq : ndarray, shape (n, 4, 4), optional
        Precomputed squares of the generators.
    check : bool
        Validate the inputs (``False``: the fast path for known-good arrays).

    Returns
    -------
    M : ndarray, shape (N, 4)
        ``HH_n(q) M0``.
    dM : ndarray, shape (N, 4, n)
        ``dM[p, :, k] = dM_p / dq_k``.
    """
    if check:
        generators, q = _check_chain(generators, kinds, q)
        M0 = np.asarray(M0, dtype=float)
        if M0.ndim != 2 or M0.shape[1] != 4:
            raise InputError(f'points must have shape (N, 4), got {M0.shape}')
    G2 = generators @ generators if generators_sq is None else generators_sq
    A, tip = _joint_factors(generators, G2, kinds, q)
    return M0 @ tip.T, (A @ M0.T).transpose(2, 1, 0)


def _image_points_and_jacobian(P_left, P_right, generators, kinds, q, M0, generators_sq, check: bool):
    """``P M`` per point and camera (N, 2, 3) and the stereo image Jacobian (4N, n) at ``q`` (eqs. 45, 46)."""
    M, dM = point_jacobian(generators, kinds, q, M0, generators_sq, check=check)
    cameras = np.concatenate([np.asarray(P_left, float), np.asarray(P_right, float)])   # (6, 4)
    N, n = len(M), dM.shape[2]
    m = (M @ cameras.T).reshape(N, 2, 3)                  # per point, per camera: P M
    dm = (cameras @ dM).reshape(N, 2, 3, n)               # P dM/dq
    _, J_C = perspective_jacobian(m)                      # eq. 45
    return m, (J_C @ dm).reshape(4 * N, n)


def image_jacobian(P_left, P_right, generators, kinds, q, M0, generators_sq=None, *, check: bool = True) -> np.ndarray:
    """The stereo image Jacobian of eq. (46), rows per point ``(u_left, v_left, u_right, v_right)``.

    Parameters
    ----------
    P_left, P_right : ndarray, shape (3, 4)
    generators, kinds, q, M0, generators_sq, check
        The chain, its joint values (displacements from the zero reference) and the zero-reference
        points, as for :func:`point_jacobian`.

    Returns
    -------
    ndarray, shape (4N, n)
        ``d s / d q`` with ``s`` stacked as :func:`~projective_servo.projection.stack_views` orders it.
    """
    return _image_points_and_jacobian(P_left, P_right, generators, kinds, q, M0, generators_sq, check)[1]


def images_and_jacobian(P_left, P_right, generators, kinds, q, M0, generators_sq=None, *, check: bool = True):
    """The stacked pixels ``s(q)`` (4N,) (eqs. 34, 3) and the image Jacobian (4N, n) (eq. 46) from one product
    of exponentials: what a Gauss-Newton iterate needs. Parameters as for :func:`image_jacobian`; the pixels
    are :func:`~projective_servo.projection.project`'s, NaN for a point on a camera's principal plane.
    """
    with np.errstate(divide='ignore', invalid='ignore'):
        m, J = _image_points_and_jacobian(P_left, P_right, generators, kinds, q, M0, generators_sq, check)
    return pixels(m).reshape(-1), J            # per point (u_l, v_l, u_r, v_r), as stack_views stacks them
