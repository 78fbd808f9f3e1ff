"""The simulator node in-process: parameters, published frames, commands (good and bad), synchronous mode."""
from __future__ import annotations

import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from projective_servo import topics
from projective_servo.errors import InputError
from projective_servo.launching import NodeProcess
from projective_servo.nodes.conversions import (
    features_from_msg,
    image_from_msg,
    stamp_to_sec,
)
from projective_servo.nodes.testing import listening
from projective_servo.resources import config_file
from projective_servo.testing import spin_until
from sim_bridge.messages import camera_matrix_from_info, markers_from_msg
from sim_bridge.sim_node import StereoArmSimNode

FAST = [Parameter('parallel_render', value=False), Parameter('real_time_factor', value=0.0)]


def _sim(context, *overrides):
    return StereoArmSimNode(context=context, parameter_overrides=[*FAST, *overrides])


def _publish_until(ex, pub, msg, condition, timeout=10.0):
    """Publish ``msg`` every 0.1 s while spinning until ``condition()`` (survives discovery races)."""
    import time
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pub.publish(msg)
        if spin_until(ex, condition, 0.1):
            return True
    return bool(condition())


class Probe(Node):
    """Subscribes to everything the simulator publishes; publishes commands."""

    def __init__(self, context):
        super().__init__('sim_probe', context=context)
        self.got = {k: [] for k in ('clock', 'joints', 'left', 'right', 'features', 'markers', 'truth', 'info')}
        for key, typ, topic in (('clock', Clock, '/clock'), ('joints', JointState, '/joint_states'),
                                ('left', Image, '/stereo/left/image_raw'), ('right', Image, '/stereo/right/image_raw'),
                                ('features', PointCloud2, '/stereo/features'),
                                ('markers', PointCloud2, '/ground_truth/markers'),
                                ('truth', PointCloud2, '/ground_truth/features'),
                                ('info', CameraInfo, '/ground_truth/left/camera_info')):
            # deep queues: in one executor with a free-running simulator (five joint states a frame), a
            # subscription takes one message per wait while the simulator's timer is always ready
            self.create_subscription(typ, topic, lambda m, k=key: self.got[k].append(m), 100)
        self.velocity = self.create_publisher(Float64MultiArray, topics.VELOCITY_COMMANDS, 10)
        self.trajectory = self.create_publisher(JointTrajectory, topics.TRAJECTORY, 10)


def test_parameters_declared_and_yaml_matches(ros_context):
    sim = _sim(ros_context, Parameter('publish_images', value=False))
    overridden = {'publish_images', 'parallel_render', 'real_time_factor'}
    try:
        assert sim.get_name() == 'stereo_arm_sim'
        assert sim.get_parameter('mode').value == 'images'
        assert sim.get_parameter('camera_rate').value == 20.0
        assert sim.get_parameter('sync_topics').value == [topics.VELOCITY_COMMANDS]
        assert sim.command_joints == sim.world.joint_names
        params = yaml.safe_load(config_file('sim_node.yaml').read_text())['stereo_arm_sim']['ros__parameters']
        for name, value in params.items():
            assert sim.has_parameter(name), name
            if name in overridden:
                continue
            declared = sim.get_parameter(name).value
            assert declared == value or (isinstance(declared, (list, tuple)) and list(declared) == list(value)), name
        assert sim.describe_parameters(['pixel_noise_sigma'])[0].description
        # validation of dynamic parameters
        assert not sim.set_parameters([Parameter('mode', value='bogus')])[0].successful
        assert sim.set_parameters([Parameter('mode', value='ideal_features')])[0].successful
        assert not sim.set_parameters([Parameter('camera_rate', value=5.0)])[0].successful  # read-only
        start, _ = sim.world.task('paper')
        assert np.allclose(sim.world.joint_positions(), start)
    finally:
        sim.destroy_node()
    q = [0.1, 0.5, -1.5, 0.2, -0.7, 1.0]
    sim = _sim(ros_context, Parameter('publish_images', value=False), Parameter('start_configuration', value=q))
    try:
        assert np.allclose(sim.world.joint_positions(), q)
    finally:
        sim.destroy_node()
    sim = _sim(ros_context, Parameter('publish_images', value=False), Parameter('start_task', value='rotate'))
    try:
        assert np.allclose(sim.world.joint_positions(), sim.world.task('rotate')[0])
    finally:
        sim.destroy_node()
    sim = _sim(ros_context)  # images on, but nobody subscribes: nothing is rendered
    try:
        sim.advance()
        assert sim.frames_published == 1 and sim.pairs_published == 0
    finally:
        sim.destroy_node()
    with pytest.raises(InputError, match='joints'):
        _sim(ros_context, Parameter('joints', value=['joint1', 'nope']))
    with pytest.raises(InputError, match='mode'):
        _sim(ros_context, Parameter('mode', value='wrong'))


def test_frames_arrive_with_one_stamp(ros_context):
    sim = _sim(ros_context, Parameter('mode', value='ideal_features'), Parameter('pixel_noise_sigma', value=0.0))
    probe = Probe(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sim)
    ex.add_node(probe)
    try:
        got = probe.got
        assert spin_until(ex, lambda: all(len(got[k]) >= 3 for k in got) and len(got['joints']) >= 15, 20), \
            {k: len(v) for k, v in got.items()}
        # pair by stamp: left, right, features, joints of one frame share it
        stamps = {k: {stamp_to_sec(m.header.stamp) for m in got[k]} for k in ('left', 'right', 'features', 'joints')}
        common = set.intersection(*stamps.values())
        assert common, {k: sorted(v) for k, v in stamps.items()}
        t = max(common)
        left = next(m for m in got['left'] if stamp_to_sec(m.header.stamp) == t)
        assert left.encoding == 'rgb8' and (left.width, left.height) == (768, 576)
        assert image_from_msg(left).shape == (576, 768, 3)
        js = got['joints'][0]
        assert list(js.name) == sim.world.joint_names and len(js.position) == 6
        # ideal features at sigma 0 equal the ground-truth projections; the layout is the tracker's
        feats = features_from_msg(got['features'][-1])
        truth = features_from_msg(next(m for m in got['truth'] if m.header.stamp == got['features'][-1].header.stamp))
        assert np.array_equal(feats.ids, sim.world.marker_ids)
        assert np.allclose(feats.left, truth.left) and np.allclose(feats.right, truth.right)
        ids, positions, _ = markers_from_msg(got['markers'][-1])
        P = camera_matrix_from_info(got['info'][-1])
        h = np.hstack([positions, np.ones((len(ids), 1))]) @ P.T
        assert np.allclose(h[:, :2] / h[:, 2:], truth.left, atol=1e-6)
        assert sim.pairs_published >= 3
        clocks = [stamp_to_sec(c.clock) for c in got['clock']]
        assert np.allclose(np.diff(clocks), 0.01)  # a tick per joint state (100 Hz), frames on every fifth
    finally:
        ex.shutdown()
        probe.destroy_node()
        sim.destroy_node()


def test_bad_commands_rejected_good_ones_applied(ros_context):
    sim = _sim(ros_context, Parameter('publish_images', value=False))
    try:
        w = sim.world
        q0 = w.joint_positions()
        for data in ([0.1] * 5, [0.1, 0.1, np.nan, 0, 0, 0], [np.inf] * 6):
            sim._on_velocity(Float64MultiArray(data=data))
        assert sim.rejected_commands == 3
        sim.advance()
        assert np.array_equal(w.joint_positions(), q0)
        bad_trajectories = [
            JointTrajectory(joint_names=['joint1', 'elbow_of_nothing'],
                            points=[JointTrajectoryPoint(positions=[0.0, 0.0], time_from_start=Duration(sec=1))]),
            JointTrajectory(joint_names=['joint1'],
                            points=[JointTrajectoryPoint(positions=[0.0, 1.0], time_from_start=Duration(sec=1))]),
            JointTrajectory(joint_names=['joint1'],
                            points=[JointTrajectoryPoint(positions=[float('nan')], time_from_start=Duration(sec=1))]),
        ]
        for msg in bad_trajectories:
            sim._on_trajectory(msg)
        assert sim.rejected_commands == 6
        sim.advance()
        assert np.array_equal(w.joint_positions(), q0)
        # values past the velocity limit are clamped, not rejected
        sim._on_velocity(Float64MultiArray(data=[100.0, 0, 0, 0, 0, 0]))
        sim.advance()
        assert w.joint_positions()[0] == pytest.approx(q0[0] + w.velocity_limits[0] * 0.05)
        # a trajectory by name reaches its point and holds
        target = w.joint_positions()[2] + 0.1
        sim._on_trajectory(JointTrajectory(joint_names=['joint3'], points=[
            JointTrajectoryPoint(positions=[target], time_from_start=Duration(nanosec=500_000_000))]))
        for _ in range(15):
            sim.advance()
        assert w.joint_positions()[2] == pytest.approx(target)
        assert sim.rejected_commands == 6
    finally:
        sim.destroy_node()


def test_commands_over_topics_move_the_robot(ros_context):
    sim = _sim(ros_context, Parameter('publish_images', value=False),
               Parameter('joints', value=['joint2', 'joint1', 'joint3', 'joint4', 'joint5', 'joint6']))
    probe = Probe(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sim)
    ex.add_node(probe)
    try:
        q0 = sim.world.joint_positions()
        assert spin_until(ex, lambda: sim.count_publishers(topics.VELOCITY_COMMANDS) > 0 and probe.got['joints'], 10)
        assert _publish_until(ex, probe.velocity, Float64MultiArray(data=[0.0, 0.2, 0, 0, 0, 0]),  # joint1 is 2nd
                              lambda: sim.world.joint_velocities()[0] == pytest.approx(0.2))
        assert _publish_until(ex, probe.velocity, Float64MultiArray(data=[0.0] * 6),
                              lambda: not sim.world.joint_velocities().any())
        moved = sim.world.joint_positions() - q0
        assert moved[0] > 0 and np.allclose(moved[1:], 0)
        back = JointTrajectory(joint_names=['joint1'], points=[
            JointTrajectoryPoint(positions=[q0[0]], time_from_start=Duration(sec=1))])
        assert _publish_until(ex, probe.trajectory, back, lambda: sim.world.trajectory_active)
        assert spin_until(ex, lambda: sim.world.joint_positions()[0] == pytest.approx(q0[0]), 10)
        # joint states report what the world did
        reached = sim.world.time
        assert spin_until(ex, lambda: stamp_to_sec(probe.got['joints'][-1].header.stamp) >= reached + 0.2, 5)
        assert probe.got['joints'][-1].position[0] == pytest.approx(q0[0])
    finally:
        ex.shutdown()
        probe.destroy_node()
        sim.destroy_node()



def test_the_newest_velocity_command_is_taken_not_a_queue(ros_context):
    """A burst of commands (frames answered together) must not become a lag: with the frame timer always
    ready (here: as fast as possible; live: a simulator behind real time) the executor takes one message
    a wait, so a queue of commands was applied one frame after the other, each burst a lasting delay."""
    sim = _sim(ros_context, Parameter('publish_images', value=False))
    probe = Probe(ros_context)
    listener = Node('burst_listener', context=ros_context)
    heard = []
    listener.create_subscription(Float64MultiArray, topics.VELOCITY_COMMANDS, heard.append, 10)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sim)
    ex.add_node(probe)
    ex_listener = SingleThreadedExecutor(context=ros_context)
    ex_listener.add_node(listener)
    try:
        assert spin_until(ex, lambda: sim.count_publishers(topics.VELOCITY_COMMANDS) > 0 and probe.got['joints'], 10)
        assert spin_until(ex_listener, lambda: probe.velocity.get_subscription_count() >= 2, 10)
        burst = [0.01, 0.02, 0.03, 0.04, 0.05]
        for v in burst:
            probe.velocity.publish(Float64MultiArray(data=[v, 0, 0, 0, 0, 0]))
        assert spin_until(ex_listener, lambda: len(heard) == len(burst), 10)      # delivered to this process
        seen = []
        def newest_applied():
            v = float(sim.world.joint_velocities()[0])
            if v and (not seen or seen[-1] != v):
                seen.append(v)
            return v == pytest.approx(burst[-1])
        assert spin_until(ex, newest_applied, 10)
        assert seen == [pytest.approx(burst[-1])], seen         # the newest at once, not the queue in turn
        qos = [s.qos_profile.depth for s in sim.subscriptions if s.topic_name == topics.VELOCITY_COMMANDS]
        assert qos == [1]
    finally:
        ex.shutdown()
        ex_listener.shutdown()
        listener.destroy_node()
        probe.destroy_node()
        sim.destroy_node()


class Responder(Node):
    """A deterministic consumer: answers each features frame (matched by stamp to its joint state)
    with a velocity command computed from both (a joint-space P law plus a feature-driven term)."""

    def __init__(self, context, goal, frames, delay_rng=None):
        super().__init__('sim_responder', context=context)
        self.goal, self.frames, self.delay_rng = goal, frames, delay_rng
        self.joints, self.features, self.log = {}, {}, []
        self.pub = self.create_publisher(Float64MultiArray, topics.VELOCITY_COMMANDS, 10)
        self.create_subscription(JointState, '/joint_states', self._on_joints, 10)
        self.create_subscription(PointCloud2, '/stereo/features', self._on_features, 10)

    def _on_joints(self, msg):
        self.joints[stamp_to_sec(msg.header.stamp)] = np.array(msg.position)
        self._answer(stamp_to_sec(msg.header.stamp))

    def _on_features(self, msg):
        self.features[stamp_to_sec(msg.header.stamp)] = features_from_msg(msg)
        self._answer(stamp_to_sec(msg.header.stamp))

    def _answer(self, t):
        if t in self.joints and t in self.features and len(self.log) < self.frames:
            q, f = self.joints.pop(t), self.features.pop(t)
            self.log.append((t, q.copy(), f.left.copy()))
            seen = f.left[np.isfinite(f.left[:, 0]), 0]
            feature_term = 1e-3 * (seen.mean() - 384.0) if len(seen) else 0.0
            qdot = 0.8 * (self.goal - q) + feature_term
            msg = Float64MultiArray(data=qdot.tolist())
            if self.delay_rng is None:
                self.pub.publish(msg)
                return
            # a slow consumer: answer 1-40 ms later (the sim keeps spinning meanwhile)
            timer = None

            def later():
                timer.cancel()
                self.pub.publish(msg)
            timer = self.create_timer(float(self.delay_rng.uniform(0.001, 0.04)), later)


def _synchronous_run(context, frames=30, delay_rng=None):
    sim = _sim(context, Parameter('mode', value='ideal_features'), Parameter('publish_images', value=False),
               Parameter('synchronous', value=True), Parameter('sync_timeout', value=10.0),
               Parameter('pixel_noise_sigma', value=0.5), Parameter('seed', value=11))
    goal = sim.world.task('paper')[1]
    responder = Responder(context, goal, frames, delay_rng)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(sim)
    ex.add_node(responder)
    try:
        assert spin_until(ex, lambda: len(responder.log) >= frames, 60)
        assert sim.sync_timeouts == 0
        return responder.log, sim.world.joint_positions()
    finally:
        ex.shutdown()
        responder.destroy_node()
        sim.destroy_node()


def test_synchronous_mode_is_deterministic(ros_context):
    run_a, _ = _synchronous_run(ros_context)
    run_b, _ = _synchronous_run(ros_context, delay_rng=np.random.default_rng(2))  # a slow, jittery consumer
    assert [t for t, _, _ in run_a] == pytest.approx([0.05 * (k + 1) for k in range(len(run_a))])
    for (ta, qa, fa), (tb, qb, fb) in zip(run_a, run_b):
        assert ta == tb and np.array_equal(qa, qb) and np.array_equal(fa, fb)
    # the commands did move the robot frame by frame
    assert np.linalg.norm(run_a[-1][1] - run_a[0][1]) > 0.1


def test_runs_as_a_module(ros_domain, tmp_path):
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    proc = NodeProcess('sim_bridge.sim_node', '--ros-args', '--params-file', str(config_file('sim_node.yaml')),
                       '-p', 'publish_images:=false', '-p', 'parallel_render:=false', '-p', 'start_task:=bent_home',
                       log_path=tmp_path / 'sim.log')
    try:
        with listening(context, JointState, '/joint_states') as (ex, got):
            assert spin_until(ex, lambda: len(got) >= 3, 30), proc.output()
            assert list(got[-1].name) == [f'joint{k}' for k in range(1, 7)]
            assert np.degrees(got[-1].position) == pytest.approx([0, 55, -150, 0, -45, 90])
    finally:
        rclpy.try_shutdown(context=context)
        assert proc.stop() in (0, -2), proc.output()


def test_console_script_entry_point():
    import re
    from pathlib import Path

    from sim_bridge import sim_node
    setup = (Path(__file__).resolve().parents[2] / 'setup.py').read_text()
    assert re.search(r"'sim_node = sim_bridge\.sim_node:main'", setup)
    assert callable(sim_node.main)


def _stepped(context, *overrides):
    """A simulator stepped by hand (``advance()``) and a probe spun on its own, both matched."""
    sim = _sim(context, Parameter('publish_ground_truth', value=False), *overrides)
    probe = Probe(context)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(probe)
    pubs = (sim._pub_joints, sim._pub_left, sim._pub_right, sim._pub_clock, sim._pub_features)
    assert spin_until(ex, lambda: all(p.get_subscription_count() > 0 for p in pubs), 10)
    return sim, probe, ex


def _stamps(messages):
    return np.array([stamp_to_sec(m.header.stamp) for m in messages])


def test_joint_states_have_a_rate_of_their_own(ros_context):
    for rate, camera_rate, frames in ((100.0, 20.0, 4), (50.0, 10.0, 3)):
        sim, probe, ex = _stepped(ros_context, Parameter('publish_images', value=False),
                                  Parameter('joint_state_rate', value=rate),
                                  Parameter('camera_rate', value=camera_rate))
        try:
            n = round(frames * rate / camera_rate)
            for _ in range(frames):
                sim.advance()
            got = probe.got
            assert spin_until(ex, lambda got=got, n=n: len(got['joints']) >= n and len(got['clock']) >= n, 10)
            stamps = _stamps(got['joints'])
            assert np.allclose(stamps, np.arange(1, n + 1) / rate)  # on simulated time, every one of them
            assert sim.world.time == pytest.approx(frames / camera_rate) and sim.frames_published == frames
            assert [stamp_to_sec(c.clock) for c in got['clock']] == pytest.approx(stamps.tolist())
        finally:
            ex.shutdown()
            probe.destroy_node()
            sim.destroy_node()


@pytest.mark.parametrize('mode', ['images', 'ideal_features'])
def test_image_latency_publishes_late_with_the_exposure_stamp(ros_context, mode):
    sim, probe, ex = _stepped(ros_context, Parameter('image_latency', value=0.1), Parameter('mode', value=mode))
    topic = 'left' if mode == 'images' else 'features'
    try:
        got = probe.got
        for k in range(1, 4):
            sim.advance()  # returns once frame k is published: at its exposure + 0.1 s
            assert sim.world.time == pytest.approx(0.05 * k + 0.1)
            assert spin_until(ex, lambda k=k: len(got[topic]) >= k and len(got['joints']) >= 5 * k + 10, 10)
            assert stamp_to_sec(got[topic][-1].header.stamp) == pytest.approx(0.05 * k)
        # the joint states ran ahead of the images: fresher than the newest image by the latency
        assert stamp_to_sec(got['joints'][-1].header.stamp) - stamp_to_sec(got[topic][-1].header.stamp) == \
            pytest.approx(0.1)
        if mode == 'images':
            assert np.allclose(_stamps(got['right']), _stamps(got['left']))
    finally:
        ex.shutdown()
        probe.destroy_node()
        sim.destroy_node()


def _unsynchronised_run(context, frames, seed):
    sim, probe, ex = _stepped(context, Parameter('right_stamp_offset', value=0.005),
                              Parameter('stamp_jitter', value=0.01), Parameter('drop_rate', value=0.25),
                              Parameter('seed', value=seed))
    sent = {'left': 0, 'right': 0}   # images the simulator published, per camera
    for side in sent:
        publisher = getattr(sim, f'_pub_{side}')

        def counting(msg, side=side, publish=publisher.publish):
            sent[side] += 1
            publish(msg)
        publisher.publish = counting
    try:
        sim.world.command_velocity([0.3, -0.2, 0.2, 0.0, 0.0, 0.0])
        for _ in range(frames):
            sim.advance()
        assert sim.frames_published == frames
        got = probe.got
        assert min(sent.values()) > 0
        # everything published has arrived (reliable, deep queues): waited for, not for a fixed time
        assert spin_until(ex, lambda: all(len(got[side]) == sent[side] for side in sent), 30.0), \
            (sent, {side: len(got[side]) for side in sent})
        return _stamps(got['left']), _stamps(got['right']), sim.pairs_published
    finally:
        ex.shutdown()
        probe.destroy_node()
        sim.destroy_node()


def test_right_camera_skew_jitter_and_drops(ros_context):
    frames = 40
    left, right, pairs = _unsynchronised_run(ros_context, frames, seed=3)
    # left exposures on the frame instants; frames lost at about the rate, per camera
    k_left = np.round(left / 0.05)
    assert np.allclose(left, 0.05 * k_left) and set(k_left) <= set(range(1, frames + 1))
    for stamps in (left, right):
        assert 0 < frames - len(stamps) <= 0.25 * frames + 4 * np.sqrt(frames * 0.25 * 0.75)
    # the right exposures: their own frame's instant + 5 ms +- 10 ms (on the 2.5 ms physics step)
    k_right = np.round(right / 0.05)
    skew = right - 0.05 * k_right
    assert np.all(skew >= -0.005 - 1.3e-3) and np.all(skew <= 0.015 + 1.3e-3) and skew.std() > 0.003
    assert len(set(k_right)) == len(k_right)
    assert pairs == len(set(k_left) & set(k_right)) < frames
    # seeded: the same drops and stamps again
    again = _unsynchronised_run(ros_context, frames, seed=3)
    assert np.array_equal(again[0], left) and np.array_equal(again[1], right)


def test_the_demo_passes_its_camera_options_on(ros_context, tmp_path):
    import argparse

    from projective_servo.commands import demo
    parser = argparse.ArgumentParser()
    demo.add_arguments(parser)
    args = parser.parse_args(['--image-latency', '0.1', '--stamp-jitter', '0.01', '--drop-rate', '0.05'])
    specs = {s.executable: s for s in demo.node_specs(args, tmp_path, ['joint1'], 'bent_paper')}
    sim_params = specs['sim_node'].parameters
    assert (sim_params['image_latency'], sim_params['stamp_jitter'], sim_params['drop_rate']) == (0.1, 0.01, 0.05)
    for name in ('tracker_node', 'calibrator_node', 'servo_node'):  # they run on the simulator's /clock
        assert specs[name].parameters['use_sim_time'] is True, name
    assert 'use_sim_time' not in specs['recorder_node'].parameters  # log times stay wall clock
    assert 'detector' not in specs['tracker_node'].parameters  # the sphere scene: the YAML's blobs
    tag_args = parser.parse_args(['--scene', str(config_file('scene_puma_tags.yaml'))])
    tracker = {s.executable: s for s in demo.node_specs(tag_args, tmp_path, ['joint1'], 'bent_paper')}['tracker_node']
    assert {k: tracker.parameters[k] for k in ('detector', 'tag_family', 'tag_ids')} == \
        {'detector': 'tags', 'tag_family': 'apriltag_36h11', 'tag_ids': [0, 1]}
    sim = _sim(ros_context, *[Parameter(k, value=v) for k, v in sim_params.items()])
    try:
        timing = sim._schedule.timing
        assert (timing.image_latency, timing.stamp_jitter, timing.drop_rate) == (0.1, 0.01, 0.05)
    finally:
        sim.destroy_node()


def test_bad_camera_timings_are_refused_by_name(ros_context):
    for overrides, needle in (([Parameter('stamp_jitter', value=0.02), Parameter('right_stamp_offset', value=0.01)],
                               'half the frame period'),
                              ([Parameter('joint_state_rate', value=300.0)], 'joint_state_rate'),
                              ([Parameter('synchronous', value=True), Parameter('drop_rate', value=0.1)],
                               'drop_rate')):
        with pytest.raises(InputError, match=needle):
            _sim(ros_context, *overrides)
