"""Calibration test data from the simulator (sim_bridge): observations and held-out errors.

Tests may use ground truth; the calibrator never does. Poses are clamped into the joint limits
and a pose leaving markers outside an image simply has NaN there (as a real acquisition would).
"""
from __future__ import annotations

import numpy as np

from projective_servo.calibration.protocol import default_amplitudes, trial_poses
from projective_servo.observations import Observations

from .scenes import held_out_rms


class SimRig:
    """A sim_bridge world (no rendering) with a zero reference and trial amplitudes."""

    @staticmethod
    def open(scene_file, zero_task='home', prismatic_amplitude=0.05, amplitudes=None):
        from sim_bridge.world import StereoArmWorld
        world = StereoArmWorld(scene_file, render=False)
        rig = SimRig.__new__(SimRig)
        rig.world = world
        rig.kinds = list(world.joint_kinds)
        rig.names = list(world.joint_names)
        rig.zero_reference = world.task(zero_task)[0]
        amp = default_amplitudes(rig.kinds)
        amp[np.array(rig.kinds) != 'revolute'] = prismatic_amplitude
        rig.amplitudes = amp if amplitudes is None else np.asarray(amplitudes, float)
        return rig

    def close(self):
        self.world.close()

    def clamp(self, poses):
        return np.clip(poses, self.world.lower_limits, self.world.upper_limits)

    def protocol(self, fractions):
        return self.clamp(trial_poses(self.zero_reference, self.kinds, self.amplitudes, fractions))

    def project(self, q):
        self.world.set_joint_positions(q)
        return self.world.true_projections()

    def observations(self, poses, sigma, rng, missing=0.0):
        lefts, rights = [], []
        for q in poses:
            self.world.set_joint_positions(q)
            f = self.world.ideal_features(sigma, rng)
            left, right = f.left.copy(), f.right.copy()
            if missing > 0:
                for img in (left, right):
                    drop = rng.random(len(img)) < missing
                    if (~drop).sum() >= 6:
                        img[drop] = np.nan
            lefts.append(left)
            rights.append(right)
        return Observations(list(zip(self.names, self.kinds)), self.zero_reference.copy(), np.array(poses),
                            np.array(lefts), np.array(rights))

    def random_poses(self, count, rng, scale=1.0):
        u = rng.uniform(-1, 1, size=(count, len(self.kinds)))
        return self.clamp(self.zero_reference + scale * u * self.amplitudes)

    def held_out_rms(self, model, poses):
        """RMS pixel error of ``model`` against the true projections at ``poses``."""
        return held_out_rms(model, self, poses)

    def truth_state(self):
        """The true shared-rig state: cameras, unit twists and markers in the world frame."""
        from projective_servo.calibration.bundle import RigState
        w = self.world
        q0 = self.zero_reference
        n = len(self.kinds)
        w.set_joint_positions(q0)
        X0 = w.marker_positions()
        axes, points = np.zeros((n, 3)), np.zeros((n, 3))
        eps = 1e-6
        for k in range(n):
            # the joint's instantaneous motion of three tool points gives its twist
            q = q0.copy()
            q[k] += eps
            w.set_joint_positions(q)
            Xp = w.marker_positions()
            q[k] -= 2 * eps
            w.set_joint_positions(q)
            Xm = w.marker_positions()
            V = (Xp - Xm) / (2 * eps)           # velocity of each marker (N, 3) = w x X + v
            if self.kinds[k] == 'revolute':
                A = np.zeros((3 * len(X0), 6))
                for j, x in enumerate(X0):
                    A[3 * j:3 * j + 3, :3] = -np.array([[0, -x[2], x[1]], [x[2], 0, -x[0]], [-x[1], x[0], 0]])
                    A[3 * j:3 * j + 3, 3:] = np.eye(3)
                sol = np.linalg.lstsq(A, V.ravel(), rcond=None)[0]
                om, v = sol[:3], sol[3:]
                axes[k] = om / np.linalg.norm(om)
                points[k] = np.cross(om, v) / (om @ om)
            else:
                axes[k] = V.mean(axis=0)
        w.set_joint_positions(q0)
        P_l, P_r = w.camera_matrices()
        return RigState(P_l.copy(), P_r.copy(), list(self.kinds), axes, points, X0).normalized()

    def truth_started_model(self, obs):
        """Bundle adjustment of ``obs`` started from the truth, as a ProjectiveModel (the data's limit)."""
        from projective_servo.calibration.bundle import bundle_adjust, twist_generators
        from projective_servo.model import JointSpec, ProjectiveModel
        st = self.truth_state()
        c = st.X.mean(axis=0)
        d = np.sqrt(((st.X - c) ** 2).sum(axis=1)).mean()
        st = st.similarity(1.0 / d, c)
        st, info = bundle_adjust(st, obs.q - obs.zero_reference, obs.left, obs.right)
        model = ProjectiveModel(joints=[JointSpec(n, k) for n, k in obs.joints], zero_reference=obs.zero_reference,
                                P_left=st.Q_left, P_right=st.Q_right, generators=twist_generators(st),
                                points=np.c_[st.X, np.ones(len(st.X))], quality={'rms_px': info['rms']})
        return model, info
