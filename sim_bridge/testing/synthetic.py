"""Synthetic metric scenes for core tests: rigid motions, twists, a PUMA-like chain and a rig.

Tests may know the truth; this module builds it with plain linear algebra (no simulator).
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from projective_servo.testing import random_projective_frame


def random_rigid(rng, translation_scale=0.5):
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.normal(scale=translation_scale, size=3)
    return T


def skew(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def revolute_twist(axis, point):
    """se(3) twist of a unit rotation about the line through ``point`` along ``axis`` (eqs. 9, 14)."""
    w = np.asarray(axis, float) / np.linalg.norm(axis)
    T = np.zeros((4, 4))
    T[:3, :3] = skew(w)
    T[:3, 3] = -np.cross(w, point)
    return T


def prismatic_twist(direction):
    T = np.zeros((4, 4))
    T[:3, 3] = np.asarray(direction, float) / np.linalg.norm(direction)
    return T


def random_revolute_twist(rng):
    return revolute_twist(rng.normal(size=3), rng.normal(scale=0.3, size=3))


def conjugate(H_PE, twist):
    """Projective generator H_PE^-1 T̂ H_PE (eq. 24 with H_J = T H_PE)."""
    return np.linalg.solve(H_PE, twist @ H_PE)


def look_at(eye, target, up=(0, 0, 1)):
    """Camera extrinsics [R|t] (world -> camera) looking from ``eye`` at ``target``, z forward."""
    eye, target, up = (np.asarray(v, float) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return np.hstack([R, (-R @ eye)[:, None]])


def paper_rig(target=(0.0, 0.0, 1.25), distance=1.0, baseline=0.2, vergence_deg=20.0, f=1000.0):
    """Metric 3x4 cameras of a verged stereo pair (20 cm, 20 deg, f = 1000 px, 768 x 576)."""
    K = np.array([[f, 0, 384.0], [0, f, 288.0], [0, 0, 1]])
    target = np.asarray(target, float)
    half = np.radians(vergence_deg) / 2
    centre = target + np.array([-distance, 0.0, 0.0])
    side = np.array([0.0, 1.0, 0.0])
    cams = []
    for sign in (+1, -1):
        eye = centre + sign * side * baseline / 2
        look = eye + np.array([np.cos(half), -sign * np.sin(half), 0.0])
        cams.append(K @ look_at(eye, look))
    return cams[0], cams[1]


def puma_twists(q_zero_points=None):
    """Metric twists of a PUMA-like arm at its zero reference (arm stretched up, z up)."""
    d1, a2, d4 = 0.36, 0.48, 0.40
    twists = [
        revolute_twist([0, 0, 1], [0, 0, 0]),
        revolute_twist([0, 1, 0], [0, 0, d1]),
        revolute_twist([0, 1, 0], [0, 0, d1 + a2]),
        revolute_twist([0, 0, 1], [0, 0, d1 + a2]),
        revolute_twist([0, 1, 0], [0, 0, d1 + a2 + d4]),
        revolute_twist([0, 0, 1], [0, 0, d1 + a2 + d4]),
    ]
    return np.stack(twists)


def gripper_points(rng=None, tip=(0.0, 0.0, 1.34), spread=0.05, n=7):
    rng = rng or np.random.default_rng(0)
    return np.asarray(tip) + rng.uniform(-spread, spread, size=(n, 3))


def metric_chain_points(twists, q, N0):
    """Metric points N(q) = prod expm(q_k T_k) N0 (rows (N, 3))."""
    T = np.eye(4)
    for tw, qk in zip(twists, q):
        T = T @ expm(qk * tw)
    Nh = np.hstack([N0, np.ones((len(N0), 1))])
    return (Nh @ T.T)[:, :3]


def pixels(P, N):
    m = np.hstack([N, np.ones((len(N), 1))]) @ P.T
    return m[:, :2] / m[:, 2:3]


def projective_scene(rng, n_markers=7):
    """A PUMA-like arm seen by the paper rig, expressed in a random projective frame.

    Returns (P_left, P_right, generators, M0, truth) where the projective quantities are
    the metric ones moved by a random H_PE (N = H_PE M), so P = P_metric H_PE,
    G = H_PE^-1 T̂ H_PE and M0 = H_PE^-1 N0.
    """
    H_PE = random_projective_frame(rng)
    P_l, P_r = paper_rig()
    twists = puma_twists()
    N0 = gripper_points(rng, n=n_markers)
    G = np.stack([conjugate(H_PE, t) for t in twists])
    M0 = np.linalg.solve(H_PE, np.hstack([N0, np.ones((len(N0), 1))]).T).T
    M0 /= np.linalg.norm(M0, axis=1, keepdims=True)
    truth = dict(H_PE=H_PE, twists=twists, N0=N0, P_left_metric=P_l, P_right_metric=P_r)
    return P_l @ H_PE, P_r @ H_PE, G, M0, truth
