"""The calibration on the simulator's scenes: the paper's PUMA, pybullet_data's KUKA iiwa (7R) and a
7-joint arm with two prismatic joints, ideal features with noise; held-out predictions against the
simulator's true projections, beside the truth-started bundle adjustment."""
import numpy as np
import pytest

from projective_servo.calibration import calibrate
from projective_servo.resources import config_file
from sim_bridge.testing.sim_rig import SimRig

MULTI = (-1.0, -0.5, 0.5, 1.0)


@pytest.mark.parametrize('scene', ['puma', 'kuka', 'prismatic'])
def test_simulated_scene_reaches_the_truth_started_optimum(scene):
    rig = SimRig.open(str(config_file(f'scene_{scene}.yaml')), zero_task='home')
    try:
        rig.amplitudes = rig.amplitudes * 0.5      # the rig is 1 m away: keep every marker in view
        obs = rig.observations(rig.protocol(MULTI), 0.5, np.random.default_rng(7))
        assert obs.visible.sum(axis=1).min() >= 6
        result = calibrate(obs, rng=np.random.default_rng(7))
        test = rig.random_poses(30, np.random.default_rng(8))
        held_out = rig.held_out_rms(result.model, test)
        truth_model, _ = rig.truth_started_model(obs)
        limit = rig.held_out_rms(truth_model, test)
        assert held_out <= 1.10 * limit + 0.01, (held_out, limit)
        assert held_out <= 0.5                      # the multi-angle target: <= sigma
        if scene == 'prismatic':
            kinds = result.model.kinds
            assert kinds.count('prismatic') == 2
            for G, kind in zip(result.model.generators, kinds):
                if kind == 'prismatic':
                    np.testing.assert_allclose(G @ G, 0, atol=1e-9)   # a p-translation generator
    finally:
        rig.close()
