"""Ground-truth evaluation helpers (metric; for tests, benchmarks and reports, never for the servo itself).

* :func:`true_image_jacobian` — the exact stereo image Jacobian of the markers, d(u_l, v_l, u_r, v_r)/dq,
  by central differences of the analytic projections; rows per marker as in
  :meth:`projective_servo.model.ProjectiveModel.image_jacobian`.
* :func:`joint_error_bound` — the Cramér–Rao bound std(q_k) >= sigma sqrt(((J^T J)^-1)_kk) of the
  configuration given ``frames`` stereo frames with independent Gaussian pixel noise sigma (the
  inverse Fisher information of the linearised projections): what a servo's final accuracy should
  be judged against.
* :func:`tool_pose_error` — metric distance between the tool frames at two configurations.
* :func:`feature_errors` — per-marker pixel errors of a measured frame against the truth.
"""
from __future__ import annotations

import numpy as np

from projective_servo.errors import InputError
from projective_servo.features import StereoFeatures

from .world import StereoArmWorld

__all__ = ['RANK_TOLERANCE', 'feature_errors', 'goal_manifold_error', 'joint_error_bound', 'tool_pose_error',
           'true_image_jacobian']

#: Singular values of a true image Jacobian below this fraction of the largest are zero (central
#: differences leave ~1e-10 where the true value is 0).
RANK_TOLERANCE = 1e-7


def _stack(world: StereoArmWorld, q, markers) -> np.ndarray:
    m = world.marker_positions(q)[markers]
    left, right = world.cameras[0].project(m, clip=False), world.cameras[1].project(m, clip=False)
    return np.hstack([left, right]).reshape(-1)


def true_image_jacobian(world: StereoArmWorld, q, markers=None, eps: float = 1e-6) -> np.ndarray:
    """Exact image Jacobian (4 * len(markers), n) at q: rows (u_l, v_l, u_r, v_r) per marker.

    Central differences with step ``eps`` (rad or m) of the pinhole projections (the world's state is
    not touched). ``markers``: indices into the scene's marker list (default: all).
    """
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape != (world.n_joints,) or not np.isfinite(q).all():
        raise InputError(f'true_image_jacobian: q must be {world.n_joints} finite values')
    markers = np.arange(world.n_markers) if markers is None else np.asarray(markers, dtype=int)
    J = np.empty((4 * len(markers), world.n_joints))
    for k in range(world.n_joints):
        dq = np.zeros(world.n_joints)
        dq[k] = eps
        J[:, k] = (_stack(world, q + dq, markers) - _stack(world, q - dq, markers)) / (2 * eps)
    return J


def joint_error_bound(world: StereoArmWorld, q, sigma: float, markers=None, frames: int = 1) -> np.ndarray:
    """Cramér–Rao lower bound (n,) on the std of each joint estimated from ``frames`` stereo frames.

    std(q_k) >= sigma / sqrt(frames) * sqrt(((J^T J)^-1)_kk), J = :func:`true_image_jacobian`. For a
    redundant arm (rank J < n) the pseudo-inverse: the bound on the part of q the images determine (the
    row space of J).
    """
    if not np.isfinite(sigma) or sigma < 0 or frames < 1:
        raise InputError(f'joint_error_bound: need sigma >= 0 and frames >= 1, got {sigma}, {frames}')
    J = true_image_jacobian(world, q, markers)
    _, s, Vt = np.linalg.svd(J, full_matrices=False)
    keep = s > RANK_TOLERANCE * s[0]
    if keep.all():
        variance = np.diag(np.linalg.inv(J.T @ J))
    else:      # (J^T J)^+ = V S^-2 V^T over the directions the images see
        variance = ((Vt[keep] / s[keep, None]) ** 2).sum(axis=0)
    return sigma / np.sqrt(frames) * np.sqrt(variance)


def goal_manifold_error(world: StereoArmWorld, q, q_goal, iterations: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """(seen error (n,), q_star (n,)): a redundant arm's joint error split along its self-motion.

    ``q_star`` is the configuration nearest ``q`` (Gauss-Newton with the pseudo-inverse from ``q``) whose
    exact marker images are those of ``q_goal``: the goal reached up to a self-motion the images cannot
    see. ``q - q_star`` is the error the images see, the one :func:`joint_error_bound` at ``q_star``
    bounds; ``q_star - q_goal`` is the null-space drift. For an arm whose J has full column rank,
    ``q_star`` is ``q_goal`` (for q near it) and the seen error is ``q - q_goal``.
    """
    q = np.asarray(q, dtype=float).reshape(-1)
    markers = np.arange(world.n_markers)
    target = _stack(world, np.asarray(q_goal, dtype=float).reshape(-1), markers)
    q_star = q.copy()
    for _ in range(iterations):
        step = np.linalg.pinv(true_image_jacobian(world, q_star), rcond=1e3 * RANK_TOLERANCE) @ (
            _stack(world, q_star, markers) - target)
        q_star = q_star - step
        if np.abs(step).max() < 1e-12:
            break
    return q - q_star, q_star


def tool_pose_error(world: StereoArmWorld, q, q_ref) -> tuple[float, float]:
    """(translation metres, rotation degrees) between the tool frames at q and at q_ref."""
    poses = [world.tool_pose(np.asarray(value, dtype=float).reshape(-1)) for value in (q, q_ref)]
    (p0, R0), (p1, R1) = poses
    cos = np.clip((np.trace(R0.T @ R1) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.linalg.norm(p0 - p1)), float(np.degrees(np.arccos(cos)))


def feature_errors(measured: StereoFeatures, truth: StereoFeatures) -> np.ndarray:
    """Pixel error norms (N, 2) [left, right] of ``measured`` against ``truth`` (matched by id).

    NaN where either frame lacks the marker.
    """
    m = measured.select(truth.ids)
    return np.column_stack([np.linalg.norm(m.left - truth.left, axis=1),
                            np.linalg.norm(m.right - truth.right, axis=1)])
