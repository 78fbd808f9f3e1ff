"""Analytic test scenes for the calibrator: a metric POE chain + a pinhole stereo rig (ground truth).

Tests may know the truth; the calibrator may not. A scene is a chain of joints given at the zero
reference by (kind, axis, point) in a metric world frame, marker positions on the tip at the zero
reference, and two 3x4 pinhole cameras. ``observations(...)`` projects a list of poses, adds
Gaussian pixel noise and drops markers at random.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from projective_servo.observations import Observations

from .synthetic import look_at as extrinsics_looking_at

DEG = np.pi / 180


def _rodrigues(w, theta):
    w = np.asarray(w, float) / np.linalg.norm(w)
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K


def look_at(center, target, f=1000.0, size=(768, 576), up=(0, 0, 1)):
    """3x4 pinhole camera at ``center`` looking at ``target`` (x right, y down in the image)."""
    K = np.array([[f, 0, size[0] / 2], [0, f, size[1] / 2], [0, 0, 1]])
    return K @ extrinsics_looking_at(center, target, up)


@dataclass
class Scene:
    kinds: list
    axes: np.ndarray        # (n, 3) unit axis (revolute) or direction (prismatic)
    points_on_axes: np.ndarray  # (n, 3)
    markers: np.ndarray     # (N, 3) at the zero reference
    P_left: np.ndarray
    P_right: np.ndarray
    amplitudes: np.ndarray  # (n,) trial amplitudes (rad or m)
    zero_reference: np.ndarray = field(default=None)
    names: list = field(default=None)

    def __post_init__(self):
        n = len(self.kinds)
        if self.zero_reference is None:
            self.zero_reference = np.zeros(n)
        if self.names is None:
            self.names = [f'joint_{k + 1}' for k in range(n)]

    @property
    def n_joints(self):
        return len(self.kinds)

    def marker_positions(self, q):
        """Metric marker positions (N, 3) at joint values q."""
        dq = np.asarray(q, float) - self.zero_reference
        X = self.markers.copy()
        for k in reversed(range(self.n_joints)):
            if self.kinds[k] == 'revolute':
                R = _rodrigues(self.axes[k], dq[k])
                X = (X - self.points_on_axes[k]) @ R.T + self.points_on_axes[k]
            else:
                X = X + dq[k] * self.axes[k]
        return X

    def project(self, q):
        X = np.hstack([self.marker_positions(q), np.ones((len(self.markers), 1))])
        out = []
        for P in (self.P_left, self.P_right):
            m = X @ P.T
            out.append(m[:, :2] / m[:, 2:])
        return out[0], out[1]

    def observations(self, poses, sigma=0.0, rng=None, missing=0.0, min_visible=6):
        """Observations of ``poses`` (V, n) with noise ``sigma`` px and a marker dropout rate."""
        rng = np.random.default_rng(0) if rng is None else rng
        poses = np.atleast_2d(np.asarray(poses, float))
        lefts, rights = [], []
        for q in poses:
            left, right = self.project(q)
            left = left + sigma * rng.standard_normal(left.shape)
            right = right + sigma * rng.standard_normal(right.shape)
            if missing > 0:
                for img in (left, right):
                    drop = rng.random(len(img)) < missing
                    if (~drop).sum() < min_visible:
                        drop[:] = False
                    img[drop] = np.nan
            lefts.append(left)
            rights.append(right)
        return Observations(list(zip(self.names, self.kinds)), self.zero_reference.copy(), poses,
                            np.array(lefts), np.array(rights))

    def random_poses(self, count, rng, scale=1.0):
        """Random configurations within the trial range (+- amplitude per joint)."""
        u = rng.uniform(-1, 1, size=(count, self.n_joints))
        return self.zero_reference + scale * u * self.amplitudes


def held_out_rms(model, scene, poses):
    """RMS pixel error of ``model`` predictions against the true projections at ``poses``."""
    errs = []
    for q in poses:
        pl, pr = model.predict(q)
        tl, tr = scene.project(q)
        errs.append(np.concatenate([(pl - tl).ravel(), (pr - tr).ravel()]))
    e = np.concatenate(errs)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e ** 2)))


def _gripper_markers(center, spread, rng_seed=3, count=7):
    rng = np.random.default_rng(rng_seed)
    offs = rng.uniform(-1, 1, size=(count, 3)) * spread
    return np.asarray(center, float) + offs


PAPER_TRIALS = np.array([30, 20, 30, 40, 60, 60]) * DEG


def puma_chain():
    kinds = ['revolute'] * 6
    axes = np.array([[0, 0, 1], [0, 1, 0], [0, 1, 0], [0, 0, 1], [0, 1, 0], [0, 0, 1]], float)
    points = np.array([[0, 0, 0], [0, 0.24, 0.66], [0, 0.15, 1.09], [0, 0.13, 1.09],
                       [0, 0.13, 1.52], [0, 0.13, 1.52]], float)
    markers = _gripper_markers([0.0, 0.13, 1.62], np.array([0.08, 0.08, 0.06]))
    return kinds, axes, points, markers


def puma_scene(rig='paper'):
    """The paper-like PUMA arm (stretched zero reference) before a stereo rig.

    rig='paper': about 2.2 m away, 0.3 m baseline, f = 1000 px, 768 x 576;
    rig='far': about 6 m away, so that the markers span some 30 px.
    """
    kinds, axes, points, markers = puma_chain()
    target = np.array([0.0, 0.13, 1.45])
    if rig == 'paper':
        dist, base = 2.2, 0.3
    elif rig == 'far':
        dist, base = 6.0, 0.6
        markers = _gripper_markers([0.0, 0.13, 1.62], np.array([0.06, 0.06, 0.05]))
    else:
        raise ValueError(rig)
    view = np.array([1.0, -0.35, 0.15])
    view /= np.linalg.norm(view)
    side = np.cross(view, [0, 0, 1])
    side /= np.linalg.norm(side)
    c = target + dist * view
    P_left = look_at(c - base / 2 * side, target)
    P_right = look_at(c + base / 2 * side, target)
    return Scene(kinds, axes, points, markers, P_left, P_right, PAPER_TRIALS.copy())


def rail_puma_scene():
    """A prismatic rail (along x) carrying the PUMA: 7 joints, the first prismatic."""
    s = puma_scene('paper')
    kinds = ['prismatic'] + s.kinds
    axes = np.vstack([[1.0, 0.3, 0.0], s.axes])
    axes[0] /= np.linalg.norm(axes[0])
    points = np.vstack([[0, 0, 0], s.points_on_axes])
    return Scene(kinds, axes, points, s.markers, s.P_left, s.P_right, np.r_[0.15, s.amplitudes],
                 zero_reference=np.r_[0.1, np.zeros(6)])


def planar_scene():
    """A planar 3R arm (all axes parallel to z) seen from the side and above."""
    kinds = ['revolute'] * 3
    axes = np.tile([0.0, 0, 1], (3, 1))
    points = np.array([[0, 0, 0.5], [0.4, 0.0, 0.5], [0.7, 0.1, 0.5]])
    markers = _gripper_markers([0.85, 0.1, 0.55], np.array([0.07, 0.07, 0.06]))
    target = np.array([0.5, 0.0, 0.5])
    c = target + np.array([0.3, -1.8, 1.2])
    side = np.array([1.0, 0.0, 0.0])
    P_left = look_at(c - 0.15 * side, target)
    P_right = look_at(c + 0.15 * side, target)
    return Scene(kinds, axes, points, markers, P_left, P_right, np.array([30, 40, 50]) * DEG,
                 zero_reference=np.array([0.2, -0.3, 0.4]))


def truth_state(scene):
    """The shared-rig state of the true scene (for truth-started reference fits)."""
    from projective_servo.calibration.bundle import RigState
    return RigState(scene.P_left.copy(), scene.P_right.copy(), list(scene.kinds), scene.axes.copy(),
                    scene.points_on_axes.copy(), scene.markers.copy()).normalized()


def truth_started_model(scene, obs):
    """The bundle adjustment of ``obs`` started from the truth, as a ProjectiveModel."""
    from projective_servo.calibration.bundle import bundle_adjust, twist_generators
    from projective_servo.model import JointSpec, ProjectiveModel
    st = truth_state(scene)
    c = st.X.mean(axis=0)
    st = st.similarity(1.0, c)
    dq = obs.q - obs.zero_reference
    st, info = bundle_adjust(st, dq, obs.left, obs.right)
    model = ProjectiveModel(joints=[JointSpec(n, k) for n, k in obs.joints], zero_reference=obs.zero_reference,
                            P_left=st.Q_left, P_right=st.Q_right, generators=twist_generators(st),
                            points=np.c_[st.X, np.ones(len(st.X))], quality={'rms_px': info['rms']})
    return model, info
