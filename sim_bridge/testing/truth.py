"""Ground-truth projective models of a simulated world, for the servo's tests (tests may know the truth).

The model is built the way the acquisition phase would find it, but exactly: the cameras are the
world's metric 3x4 matrices, each generator is the metric twist of its joint at the zero reference
(``logm(T_k T_0^-1) / theta`` from the tool pose after moving joint k alone), the points are the
markers' positions at the zero reference; all expressed in a random projective frame ``H_PE`` if an
rng is given (``P H``, ``H^-1 T H``, ``H^-1 N``, eqs. 4, 24).
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import logm

from projective_servo.model import ProjectiveModel
from projective_servo.testing import random_projective_frame


def _pose(world):
    pos, R = world.tool_pose()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, pos
    return T


def true_model(world, rng=None, zero_reference=None, trial=0.2) -> ProjectiveModel:
    """The exact projective model of ``world`` (StereoArmWorld); its joint state is restored."""
    q_saved = world.joint_positions()
    q0 = np.zeros(world.n_joints) if zero_reference is None else np.asarray(zero_reference, float)
    try:
        world.set_joint_positions(q0)
        T0 = _pose(world)
        N0 = world.marker_positions()
        twists = []
        for k in range(world.n_joints):
            q = q0.copy()
            step = trial if q0[k] + trial <= world.upper_limits[k] else -trial
            q[k] += step
            world.set_joint_positions(q)
            twists.append(np.real(logm(_pose(world) @ np.linalg.inv(T0))) / step)
    finally:
        world.set_joint_positions(q_saved)
    P_l, P_r = world.camera_matrices()
    H = np.eye(4) if rng is None else random_projective_frame(rng)
    Hinv = np.linalg.inv(H)
    G = np.stack([Hinv @ t @ H for t in twists])
    M0 = np.hstack([N0, np.ones((len(N0), 1))]) @ Hinv.T
    M0 /= np.linalg.norm(M0, axis=1, keepdims=True)
    return ProjectiveModel(joints=[{'name': n, 'type': k} for n, k in zip(world.joint_names, world.joint_kinds)],
                           zero_reference=q0, P_left=P_l @ H, P_right=P_r @ H, generators=G, points=M0,
                           marker_ids=np.asarray(world.marker_ids, dtype=int))


def cramer_rao_bound(model, q, markers=None, sigma=1.0) -> np.ndarray:
    """Per-joint lower bound ``sigma sqrt(((J^T J)^-1)_kk)`` on std(q) from one stereo frame (n,)."""
    J = model.image_jacobian(q, markers)
    return sigma * np.sqrt(np.diag(np.linalg.inv(J.T @ J)))
