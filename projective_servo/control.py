"""The servo's control steps as pure functions: error, Jacobian, law (eq. 47), safety scales, progress.

One control update of :class:`projective_servo.servo.ServoController` is a list of these steps, each
of which a user can call, test and replace on its own (as ViSP's ``vpServo::computeError``,
``computeInteractionMatrix``, ``computeControlLaw`` and moveit_servo's ``utils``):

1. :func:`visible_markers`, :func:`image_error`, :func:`error_norms`: the error stack ``e = s - s*``;
2. :func:`combine_jacobians`: J of eq. (46) at the current or the desired configuration, or the mean;
3. :func:`servo_law`: ``qdot = -lambda J^+ e`` (47), damped, with the whole vector scaled to the
   velocity limits; :class:`AdaptiveGain` for lambda;
4. the safety scales: :func:`singularity_scaling` (with :func:`moving_toward_singularity`),
   :func:`joint_limit_scaling`, and the motion limit :func:`limit_acceleration`;
5. :class:`ProgressMonitor`: convergence, divergence (:func:`diverging`) and stall.

The law::

    qdot = -lambda J^+ (s - s*)                                               (47)

``J^+`` is a damped pseudo-inverse: with the singular values sigma_i of J and the smallest
sigma_min, the damping factor (Nakamura & Hanafusa; Maciejewski & Klein)

    mu^2 = (1 - (sigma_min / eps)^2) mu_max^2   if sigma_min < eps,  else 0

replaces ``1 / sigma_i`` by ``sigma_i / (sigma_i^2 + mu^2)``, so the law is the plain
pseudo-inverse away from singularities and stays bounded at them (the zero reference of a
PUMA-like arm is singular: joints 4 and 6 are aligned). ``eps`` and ``mu_max`` are fractions of
the largest singular value, so the settings do not depend on the pixel scale of J.
The whole vector is scaled to respect per-joint velocity limits, keeping its direction.

A redundant arm (more joints than independent tool motions the images see: a 7-joint arm and the
rigid body's 6, or fewer when the joints' axes leave a direction unreachable) gives J a null space:
the ``n - r`` smallest singular values are zero up to the noise of the model, whatever the pose.
With the task rank ``r`` (:func:`task_rank`), the damping and cond(J) use ``sigma_r`` instead of
``sigma_n``, and the pseudo-inverse leaves the null directions out (the minimum-norm joint motion;
Siciliano, "Kinematic control of redundant robot manipulators", 1990). :func:`null_space_motion`
adds the optional secondary task ``(I - J^+ J) k (q_0 - q)``: a drift back toward a rest
configuration that the images do not see.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import Enum
from itertools import pairwise
from typing import Callable, NamedTuple

import numpy as np

from .errors import InputError, ProjectiveServoError
from .features import StereoFeatures

# the safety scales and the motion limit are steps of the law too; they live in .safety
from .safety import (
    MIN_SLOW_DOWN,
    MotionLimiter,
    Scaling,
    joint_limit_scaling,
    limit_acceleration,
    singularity_scaling,
    slow_down,
)

__all__ = [
    'MIN_SLOW_DOWN',
    'AdaptiveGain',
    'JacobianMode',
    'LawOutput',
    'MotionLimiter',
    'Progress',
    'ProgressMonitor',
    'Scaling',
    'combine_jacobians',
    'condition_number',
    'damped_pseudo_inverse',
    'damped_solve',
    'diverging',
    'error_norms',
    'image_error',
    'joint_limit_scaling',
    'limit_acceleration',
    'moving_toward_singularity',
    'null_space_motion',
    'scale_to_limits',
    'servo_law',
    'singularity_scaling',
    'slow_down',
    'task_rank',
    'visible_markers',
]


# -- 1. the error ---------------------------------------------------------------------------------
def visible_markers(features: StereoFeatures, candidates) -> tuple:
    """The ids of ``candidates`` seen in both images of ``features``, in the order of ``candidates``.

    >>> f = StereoFeatures(0.0, [3, 5], [[1.0, 2.0], [np.nan, 0.0]], [[1.0, 2.0], [0.0, 0.0]])
    >>> visible_markers(f, [5, 3, 7])
    (3,)
    """
    candidates = list(candidates)
    frame = features.select(candidates)
    return tuple(m for m, ok in zip(candidates, frame.visible) if ok)


def image_error(features: StereoFeatures, goal: StereoFeatures, markers) -> np.ndarray:
    """``e = s - s*`` (4 k,) over ``markers``, stacked per marker as (u_l, v_l, u_r, v_r)."""
    markers = list(markers)
    return features.select(markers).stack() - goal.select(markers).stack()


def error_norms(error) -> tuple[float, float]:
    """(RMS, max |e|) of the error stack in px, without overflow for huge finite values.

    >>> error_norms([3.0, -4.0])
    (3.5355339059327378, 4.0)
    """
    x = np.asarray(error, dtype=float)
    peak = float(np.abs(x).max()) if x.size else math.nan
    if not peak > 0 or not math.isfinite(peak):
        return (float(np.sqrt(np.mean(x ** 2))) if peak == 0 else peak), peak
    return peak * float(np.sqrt(np.mean((x / peak) ** 2))), peak


# -- 2. the Jacobian ------------------------------------------------------------------------------
class JacobianMode(str, Enum):
    """Where J of eq. (46) is evaluated (ViSP's ``vpServo::vpServoIteractionMatrixType``)."""

    CURRENT = 'current'   #: at the measured joint values (the paper's choice)
    DESIRED = 'desired'   #: at the goal's joint values (constant while the marker set is)
    MEAN = 'mean'         #: the mean of both Jacobians (Malis 2004)


def combine_jacobians(J_current, J_desired, mode) -> np.ndarray:
    """The J the law uses: the current one, the desired one, or their mean (:class:`JacobianMode`).

    ``J_desired`` may be None for the 'current' mode.

    >>> combine_jacobians(np.eye(2), 3 * np.eye(2), 'mean').tolist()
    [[2.0, 0.0], [0.0, 2.0]]
    """
    mode = JacobianMode(mode)
    if mode == JacobianMode.CURRENT:
        return np.asarray(J_current, dtype=float)
    if J_desired is None:
        raise InputError(f'the {mode.value!r} Jacobian needs the Jacobian at the goal')
    if mode == JacobianMode.DESIRED:
        return np.asarray(J_desired, dtype=float)
    return 0.5 * (np.asarray(J_current, dtype=float) + np.asarray(J_desired, dtype=float))


def task_rank(n_joints: int, rank: int | None = None) -> int:
    """The number of independent tool motions J can show: ``rank`` if given (> 0), else
    ``min(n_joints, 6)`` (a rigid body has 6); at most ``n_joints``.

    >>> task_rank(6), task_rank(7), task_rank(7, 5), task_rank(3, 5)
    (6, 6, 5, 3)
    """
    r = int(rank) if rank else 6
    return max(1, min(int(n_joints), r))


def condition_number(J, sigma=None, rank: int | None = None) -> float:
    """sigma_max / sigma_r of J (m, n) with ``r`` = ``rank`` (None: n); inf when rank-deficient (fewer
    than r singular values, or sigma_r <= 1e-12 sigma_max). ``sigma``: J's singular values, if already
    known (no second SVD).

    >>> condition_number(np.diag([4.0, 2.0])), condition_number(np.ones((2, 2)))
    (2.0, inf)
    >>> condition_number(np.diag([4.0, 2.0, 0.0]), rank=2)
    2.0
    """
    n = np.shape(J)[1] if rank is None else int(rank)
    if sigma is None:
        sigma = np.linalg.svd(np.asarray(J, dtype=float), compute_uv=False)
    sigma = np.sort(np.asarray(sigma, dtype=float))[::-1]
    if len(sigma) < n or not sigma[n - 1] > 1e-12 * sigma[0]:
        return float('inf')
    return float(sigma[0] / sigma[n - 1])


# -- 3. the law (47) ------------------------------------------------------------------------------
def _check_system(J, error):
    J = np.asarray(J, dtype=float)
    e = np.asarray(error, dtype=float).reshape(-1)
    if J.ndim != 2 or J.shape[0] == 0 or J.shape[1] == 0:
        raise InputError(f'Jacobian must be a non-empty 2-D array, got shape {J.shape}')
    if e.shape[0] != J.shape[0]:
        raise InputError(f'error stack has {e.shape[0]} rows but the Jacobian {J.shape[0]}')
    if not np.isfinite(J).all():
        raise InputError('Jacobian contains NaN or inf')
    if not np.isfinite(e).all():
        raise InputError('error stack contains NaN or inf')
    return J, e


def damped_pseudo_inverse(J, singular_threshold: float = 0.02, max_damping: float = 0.02, rank: int | None = None):
    """Damped pseudo-inverse of J (n x m from m x n) and its singular values.

    Parameters
    ----------
    J : ndarray, shape (m, n)
    singular_threshold : float
        ``eps / sigma_max``: damping starts when ``sigma_min < eps``.
    max_damping : float
        ``mu_max / sigma_max``: the damping reached at an exact singularity.
    rank : int, optional
        The task rank r (None: n): the damping looks at sigma_r, and the ``n - r`` smallest singular
        directions (the null space of a redundant arm) are left out.

    Returns
    -------
    J_pinv : ndarray, shape (n, m)
    sigma : ndarray, singular values in decreasing order
    """
    m, n = J.shape
    if m >= n:
        eig, V = _normal_eigen(J)
        inv2 = _inverse_squares(eig, singular_threshold, max_damping, rank)
        return ((V * inv2) @ V.T @ J.T), np.sqrt(eig[::-1])
    U, sigma, Vt = np.linalg.svd(J, full_matrices=False)
    if sigma[0] <= 0:
        raise InputError('Jacobian is identically zero')
    r = len(sigma) if rank is None else max(1, min(int(rank), len(sigma)))
    # fewer rows than joints: sigma_n = 0 unless the task rank is within the rows
    s2_r = sigma[r - 1] ** 2 if rank is not None and int(rank) <= len(sigma) else 0.0
    mu2 = _damping(sigma[0] ** 2, s2_r, singular_threshold, max_damping)
    inv = sigma / (sigma ** 2 + mu2) if mu2 > 0 else np.divide(1.0, sigma, out=np.zeros_like(sigma),
                                                              where=sigma > 0)
    inv[r:] = 0.0
    return (Vt.T * inv) @ U.T, sigma


def _normal_eigen(J):
    """Eigenvalues (ascending, clipped at 0) and vectors of J^T J: the squared singular values of a
    tall J and its right singular vectors, cheaper than an SVD for 4 rows per marker."""
    eig, V = np.linalg.eigh(J.T @ J)
    eig = np.maximum(eig, 0.0)
    if eig[-1] <= 0:
        raise InputError('Jacobian is identically zero')
    return eig, V


def _inverse_squares(eig, singular_threshold: float, max_damping: float, rank: int | None) -> np.ndarray:
    """``1 / (sigma_i^2 + mu^2)`` for the ascending eigenvalues of J^T J, 0 for the null directions
    (the ``n - rank`` smallest, and exact zeros)."""
    n = len(eig)
    r = n if rank is None else max(1, min(int(rank), n))
    mu2 = _damping(eig[-1], eig[n - r], singular_threshold, max_damping)
    d = eig + mu2
    inv2 = np.divide(1.0, d, out=np.zeros_like(d), where=d > 0)
    inv2[:n - r] = 0.0
    return inv2


def _damping(s2_max: float, s2_min: float, singular_threshold: float, max_damping: float) -> float:
    """mu^2 of the variable damping, from the extreme squared singular values."""
    eps2 = singular_threshold ** 2 * s2_max
    if s2_min >= eps2:
        return 0.0
    return (1.0 - s2_min / eps2) * max_damping ** 2 * s2_max


def damped_solve(J, error, singular_threshold: float = 0.02, max_damping: float = 0.02, rank: int | None = None):
    """``J^+ error`` with the damped pseudo-inverse, without forming it; returns (x, sigma).

    Same result as ``damped_pseudo_inverse(J, ..., rank)[0] @ error`` (the fast path of the servo law).
    """
    J = np.asarray(J, dtype=float)
    m, n = J.shape
    if m < n:
        J_pinv, sigma = damped_pseudo_inverse(J, singular_threshold, max_damping, rank)
        return J_pinv @ error, sigma
    eig, V = _normal_eigen(J)
    y = V.T @ (J.T @ error)
    return V @ (_inverse_squares(eig, singular_threshold, max_damping, rank) * y), np.sqrt(eig[::-1])


def scale_to_limits(qdot, velocity_limits) -> tuple[np.ndarray, float]:
    """Scale the whole vector so every ``|qdot_k| <= limit_k`` (direction kept); returns (qdot, scale)."""
    qdot = np.asarray(qdot, dtype=float)
    if velocity_limits is None:
        return qdot, 1.0
    limits = np.asarray(velocity_limits, dtype=float)
    if np.isnan(limits).any() or (limits <= 0).any():
        raise InputError(f'velocity limits must be positive, got {limits}')
    worst = float((np.abs(qdot) / limits).max(initial=0.0))
    scale = 1.0 / worst if worst > 1.0 else 1.0
    return qdot * scale, scale


class LawOutput(NamedTuple):
    """What :func:`servo_law` returns."""

    qdot: np.ndarray     #: (n,) joint velocities, finite
    scale: float         #: the velocity-limit scaling applied (1 = none)
    sigma: np.ndarray    #: singular values of J, decreasing


def servo_law(J, error, gain: float = 4.0, singular_threshold: float = 0.002, max_damping: float = 0.005,
              velocity_limits=None, rank: int | None = None, null_motion=None) -> LawOutput:
    """Joint velocities ``-gain J^+ (s - s*)`` (eq. 47), damped and limited: the controller's law.

    Parameters
    ----------
    J : ndarray, shape (m, n)
        Stereo image Jacobian (eq. 46), rows matching ``error``.
    error : ndarray, shape (m,)
        ``s - s*`` stacked per marker as (u_l, v_l, u_r, v_r).
    gain : float
        lambda > 0 (1/s when qdot is a velocity).
    singular_threshold, max_damping : float
        See :func:`damped_pseudo_inverse`.
    velocity_limits : float or ndarray, shape (n,), optional
        Per-joint limits (inf = none); the whole vector is scaled so that none is exceeded.
    rank : int, optional
        The task rank (:func:`task_rank`; None: n): a redundant arm's null space is left out.
    null_motion : ndarray, shape (n,), optional
        A secondary joint velocity (e.g. :func:`null_space_motion`) added before the velocity limits.

    Returns
    -------
    LawOutput
        ``(qdot, scale, sigma)``; InputError for NaN/inf input or mismatched shapes.

    Examples
    --------
    >>> J = np.array([[2.0, 0.0], [0.0, 1.0]])
    >>> servo_law(J, [1.0, 1.0], gain=0.5).qdot.round(3).tolist()
    [-0.25, -0.5]
    >>> servo_law(J, [1.0, 1.0], gain=0.5, velocity_limits=0.1).scale
    0.2
    """
    J, e = _check_system(J, error)
    if not np.isfinite(gain) or gain <= 0:
        raise InputError(f'gain must be positive, got {gain}')
    x, sigma = damped_solve(J, e, singular_threshold, max_damping, rank)
    qdot = -gain * x
    if null_motion is not None:
        qdot = qdot + np.asarray(null_motion, dtype=float)
    qdot, scale = scale_to_limits(qdot, velocity_limits)
    return LawOutput(qdot, scale, sigma)


def null_space_motion(J, q, q_rest, gain: float, rank: int) -> np.ndarray:
    """The secondary task ``(I - J^+ J) gain (q_rest - q)``: a joint velocity toward ``q_rest`` within
    the null space of J's ``rank`` leading singular directions, which changes no image feature to first
    order (Siciliano 1990). Zero for ``rank >= n`` or ``gain == 0``.

    Parameters
    ----------
    J : ndarray, shape (m, n)
    q, q_rest : ndarray, shape (n,)
        The joint values and the rest configuration (rad or m).
    gain : float
        >= 0, 1/s.
    rank : int
        The task rank r: the null space is spanned by the ``n - r`` smallest right singular vectors.

    >>> J = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    >>> null_space_motion(J, [0.0, 0.0, 0.0], [1.0, 1.0, 1.0], 2.0, 2).tolist()
    [0.0, 0.0, 2.0]
    """
    J = np.asarray(J, dtype=float)
    n = J.shape[1]
    if gain == 0 or rank >= n:
        return np.zeros(n)
    _, _, Vt = np.linalg.svd(J, full_matrices=True)
    N = Vt[rank:].T                                       # (n, n - r): the null directions
    dq = np.asarray(q_rest, dtype=float) - np.asarray(q, dtype=float)
    return gain * (N @ (N.T @ dq))


@dataclass(frozen=True)
class AdaptiveGain:
    """ViSP's ``vpAdaptiveGain``: ``lambda(x) = (l0 - linf) exp(-l0' x / (l0 - linf)) + linf``.

    Parameters
    ----------
    gain_zero : float
        ``l0``, the gain at zero error (1/s).
    gain_inf : float
        ``linf``, the gain for a very large error (1/s), ``0 < linf <= l0``.
    slope : float
        ``l0'``, minus the slope of lambda at zero error (1/(s px)).

    ``x`` is the infinity norm of the error stack in pixels, as ViSP's ``operator()(vpColVector)``.

    >>> g = AdaptiveGain(4.0, 1.0, 0.1)
    >>> round(g(0.0), 6), round(g(1e6), 6)
    (4.0, 1.0)
    """

    gain_zero: float
    gain_inf: float
    slope: float

    def __call__(self, x: float) -> float:
        span = self.gain_zero - self.gain_inf
        if span <= 0:
            return self.gain_zero
        return span * math.exp(-self.slope * x / span) + self.gain_inf


# -- 4. the safety scales -------------------------------------------------------------------------
def moving_toward_singularity(jacobian_at: Callable[[np.ndarray], np.ndarray], q, qdot, cond: float,
                              step: float = 1e-3, rank: int | None = None) -> bool:
    """Whether a small step along ``qdot`` from ``q`` raises cond(J) above ``cond``.

    ``jacobian_at(q)`` gives J at joint values q; a step of ``step`` (rad or m) on the fastest joint;
    ``rank``: the task rank of :func:`condition_number`.
    A failed evaluation counts as approaching (the safe side); a zero command approaches nothing
    it was not at already, and counts as approaching too (so that a halt threshold still halts).
    """
    qdot = np.asarray(qdot, dtype=float)
    peak = float(np.abs(qdot).max(initial=0.0))
    if not peak > 0:
        return True
    try:
        return not condition_number(jacobian_at(np.asarray(q, dtype=float) + step * qdot / peak), rank=rank) < cond
    except ProjectiveServoError:
        return True


def diverging(history, frames: int, growth_px: float) -> bool:
    """The RMS error grew in each of the last ``frames`` frames and by more than ``growth_px`` in total
    (noise alone cannot do both); ``history`` holds at least the last ``frames + 1`` values.

    >>> diverging([1.0, 2.0, 3.5], 2, 2.0), diverging([1.0, 2.0, 2.5], 2, 2.0), diverging([3.0, 9.0], 2, 2.0)
    (True, False, False)
    """
    h = list(history)[-(frames + 1):]
    return len(h) == frames + 1 and all(b > a for a, b in pairwise(h)) and h[-1] - h[0] > growth_px


class Progress(NamedTuple):
    """A verdict of :class:`ProgressMonitor`: ``kind`` 'converged', 'diverged' or 'stalled', and why."""

    kind: str
    detail: str


class ProgressMonitor:
    """Convergence, divergence and stall of a running servo, from its error figures frame by frame.

    Parameters
    ----------
    tolerance_px, settle_frames :
        Converged: max |e| below ``tolerance_px`` for ``settle_frames`` frames in a row.
    divergence_frames, divergence_growth_px :
        Diverged: :func:`diverging` over the RMS errors since the marker set last changed.
    stall_frames :
        Stalled: the RMS error has not improved on its best by 1 % for this many frames while
        above the tolerance (0 = never).
    """

    def __init__(self, tolerance_px: float, settle_frames: int, divergence_frames: int,
                 divergence_growth_px: float, stall_frames: int):
        self.tolerance_px, self.settle_frames = tolerance_px, settle_frames
        self.divergence_frames, self.divergence_growth_px = divergence_frames, divergence_growth_px
        self.stall_frames = stall_frames
        self.reset()

    def reset(self) -> None:
        """Forget the history (a new start, goal, resume or settings)."""
        self.settled = 0
        self.history: deque = deque(maxlen=self.divergence_frames + 1)
        self.markers: tuple = ()
        self.best_rms = math.inf
        self.since_best = 0

    def update(self, error_max_px: float, error_rms_px: float, markers: tuple) -> Progress | None:
        """Take one frame's figures; a verdict, or None to keep servoing."""
        if error_max_px < self.tolerance_px:
            self.settled += 1
            if self.settled >= self.settle_frames:
                return Progress('converged', f'max {error_max_px:.2f} px < {self.tolerance_px:g} px for '
                                             f'{self.settle_frames} frames')
        else:
            self.settled = 0
        if markers != self.markers:          # a new marker set restarts the divergence and stall counts
            self.history.clear()
            self.markers = markers
        self.history.append(error_rms_px)
        h = self.history
        if diverging(h, self.divergence_frames, self.divergence_growth_px):
            return Progress('diverged', f'RMS error grew for {self.divergence_frames} frames from {h[0]:.2f} to '
                                        f'{h[-1]:.2f} px')
        if len(h) == 1 or error_rms_px < 0.99 * self.best_rms:
            self.best_rms = error_rms_px
            self.since_best = 0
        else:
            self.since_best += 1
            if self.stall_frames and self.since_best >= self.stall_frames:
                return Progress('stalled', f'RMS error {error_rms_px:.2f} px, best {self.best_rms:.2f} px '
                                           f'{self.since_best} frames ago; max {error_max_px:.2f} px > tolerance '
                                           f'{self.tolerance_px:g} px')
        return None
