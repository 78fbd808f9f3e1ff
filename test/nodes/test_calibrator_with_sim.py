"""Calibrator + simulator node (ideal-features mode), in one process: the whole acquisition on ROS.

The simulator runs its trajectory controller and publishes /joint_states and /stereo/features with
simulated stamps; the calibrator drives the paper's protocol (halved amplitudes: this rig is 1 m
away) and publishes the model. The model's predictions are compared with the world's true
projections at configurations not used for calibration.
"""
from __future__ import annotations

from contextlib import contextmanager

import numpy as np
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from projective_servo.calibration import default_amplitudes
from projective_servo.model import ProjectiveModel
from projective_servo.nodes.calibrator_node import CalibratorNode
from projective_servo.nodes.testing import call, serving

HELD_OUT = 20       # configurations not used for calibration, where the model is compared with the world


@contextmanager
def _calibrated(context, tmp_path, real_time_factor: float, **settings):
    """The simulator (ideal features, 0.3 px of noise, from its home task) and a calibrator with halved
    amplitudes and ``settings``, in one process; the acquisition run on ROS (it must succeed). Yields
    (world, model, q0, amplitudes)."""
    from sim_bridge.sim_node import StereoArmSimNode
    from sim_bridge.world import StereoArmWorld

    world = StereoArmWorld(render=False)
    try:
        names, kinds = list(world.joint_names), list(world.joint_kinds)
        q0 = world.task('home')[0]
        amp = 0.5 * default_amplitudes(kinds)
        sim = StereoArmSimNode(context=context, parameter_overrides=[
            Parameter('mode', value='ideal_features'), Parameter('pixel_noise_sigma', value=0.3),
            Parameter('publish_images', value=False), Parameter('publish_ground_truth', value=False),
            Parameter('parallel_render', value=False), Parameter('real_time_factor', value=real_time_factor),
            Parameter('start_configuration', value=q0.tolist())])
        cal = CalibratorNode(context=context, parameter_overrides=[
            Parameter('joints', value=names), Parameter('joint_types', value=kinds),
            Parameter('zero_reference', value=q0.tolist()), Parameter('amplitudes', value=amp.tolist()),
            Parameter('frames_per_pose', value=3), Parameter('model_path', value=str(tmp_path / 'MODEL.yaml'))]
            + [Parameter(name, value=value) for name, value in settings.items()])
        with serving(context, (sim, cal), '/calibrator/acquire', Trigger,
                     ready=lambda: cal._measured()[0] is not None) as (executor, client, _):
            response = call(executor, client, Trigger.Request(), timeout=120.0)
        assert response.success, response.message
        yield world, ProjectiveModel.load(tmp_path / 'MODEL.yaml'), q0, amp
    finally:
        world.close()


def _held_out_rms(world, model, q0, amp) -> float:
    """RMS (px) of the model's predictions against the world's true projections at :data:`HELD_OUT` random
    configurations within ``q0 +- amp`` (and the joint limits)."""
    rng = np.random.default_rng(1)
    errs = []
    for _ in range(HELD_OUT):
        q = np.clip(q0 + rng.uniform(-1, 1, len(q0)) * amp, world.lower_limits, world.upper_limits)
        world.set_joint_positions(q)
        tl, tr = world.true_projections()
        pl, pr = model.predict(q)
        errs.append(np.concatenate([(pl - tl).ravel(), (pr - tr).ravel()]))
    return float(np.sqrt(np.nanmean(np.concatenate(errs) ** 2)))


def test_acquisition_with_the_simulator(ros_context, tmp_path):
    with _calibrated(ros_context, tmp_path, 4.0, move_duration=1.0) as (world, model, q0, amp):
        assert _held_out_rms(world, model, q0, amp) < 1.0      # the paper's protocol at 0.3 px: about 0.5 px


def test_continuous_acquisition_with_the_simulator(ros_context, tmp_path):
    """The sweep on ROS: each joint one trajectory, views from the frames on the way (calibration.sweep)."""
    with _calibrated(ros_context, tmp_path, 2.0, velocity_limits=[1.0], acceleration_limits=[5.0], continuous=True,
                     sweep_views_per_side=4) as (world, model, q0, amp):
        n = model.n_joints
        assert model.quality['views'] >= (n + 1) + n * 2 * 3      # the rests and most of 4 views per side
        assert np.allclose(model.quality['trial_amplitudes_positive'], amp, atol=0.05)
        assert _held_out_rms(world, model, q0, amp) < 1.0
