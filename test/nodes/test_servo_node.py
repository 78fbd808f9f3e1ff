"""Node ``servo``: in-process, with the simulator's world in ideal-features mode stepped by the test.

Each cycle the test publishes the world's joint states (in reversed, i.e. not the servo's, order)
and a noisy ideal feature frame (sigma = 0.5 px, seeded), spins until the servo's status for that
frame arrives, applies the command the servo published to the world and steps it by one frame:
deterministic, and fast (no rendering, no second process). The model is the world's exact
projective model (sim_bridge/testing/truth.py) published on /projective_model.
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger

from projective_servo.features import StereoFeatures
from projective_servo.model import ProjectiveModel
from projective_servo.nodes.conversions import features_to_msg, sec_to_stamp
from projective_servo.nodes.running import EXIT_CONFIGURATION
from projective_servo.nodes.servo_node import SETTINGS, ServoNode
from projective_servo.resources import config_file
from projective_servo.servo import ServoController, ServoState
from projective_servo.settings import settings_of
from projective_servo.testing import spin_until
from sim_bridge.testing.truth import cramer_rao_bound, true_model

SIGMA = 0.5
INPUT_TIMEOUT = 2.0     # s; the staleness tests do not depend on the value


@pytest.fixture(scope='module')
def model(world):
    return true_model(world, np.random.default_rng(0))


class Rig:
    """The servo node, a test I/O node and the world, on one executor."""

    def __init__(self, context, world, model=None, overrides=(), seed=0):
        self.world = world
        self.rng = np.random.default_rng(seed)
        # a generous staleness timeout: a hiccup of the loaded test machine must not halt the servo; the
        # full velocity limits (the node's plumbing is under test here, not the tuning of velocity_scale)
        params = [Parameter('input_timeout', value=INPUT_TIMEOUT), Parameter('velocity_scale', value=1.0)]
        params += [Parameter(k, value=v) for k, v in overrides]
        self.servo = ServoNode(context=context, parameter_overrides=params)
        self.io = Node('servo_test_io', context=context)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.model_pub = self.io.create_publisher(String, '/projective_model', latched)
        self.features_pub = self.io.create_publisher(PointCloud2, '/stereo/features', 10)
        self.joints_pub = self.io.create_publisher(JointState, '/joint_states', 10)
        self.goal_pub = self.io.create_publisher(PointCloud2, '/servo/goal_features', 10)
        self.commands, self.statuses, self.errors, self.measured_errors = [], [], [], []
        self.io.create_subscription(Float64MultiArray, '/joint_velocity_controller/commands',
                                    lambda m: self.commands.append(np.array(m.data)), 100)
        self.io.create_subscription(DiagnosticStatus, '/servo/status', self.statuses.append, 100)
        self.io.create_subscription(Float64MultiArray, '/servo/error', lambda m: self.errors.append(np.array(m.data)),
                                    100)
        self.io.create_subscription(Float64MultiArray, '/servo/measured_error',
                                    lambda m: self.measured_errors.append(np.array(m.data)), 100)
        self.clients = {name: self.io.create_client(Trigger, f'/servo/{name}')
                        for name in ('capture_goal', 'start', 'stop')}
        self.clients['pause'] = self.io.create_client(SetBool, '/servo/pause')
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.servo)
        self.executor.add_node(self.io)
        assert spin_until(self.executor, lambda: all(p.get_subscription_count() > 0 for p in (
            self.features_pub, self.joints_pub, self.model_pub)) and all(c.service_is_ready()
                                                                         for c in self.clients.values()), 10.0)
        if model is not None:
            self.publish_model(model)

    # -- helpers ------------------------------------------------------------------------------
    def publish_model(self, model):
        n = self.servo.published_statuses
        self.model_pub.publish(String(data=model.to_yaml()))
        assert spin_until(self.executor, lambda: self.servo.published_statuses > n, 5.0)
        self.sync()

    def status(self, k=-1) -> dict:
        s = self.statuses[k]
        return {'level': s.level[0] if isinstance(s.level, bytes) else s.level, 'message': s.message,
                **{kv.key: kv.value for kv in s.values}}

    def publish_joints(self, q=None):
        q = self.world.joint_positions() if q is None else q
        msg = JointState()
        msg.header.stamp = sec_to_stamp(self.world.time)
        msg.name = list(self.world.joint_names)[::-1]                 # not the servo's order
        msg.position = [float(v) for v in np.asarray(q)[::-1]]
        self.joints_pub.publish(msg)

    def frame(self, hide=()):
        f = self.world.ideal_features(SIGMA, self.rng)
        if hide:
            left, right = f.left.copy(), f.right.copy()
            left[list(hide)] = np.nan
            f = StereoFeatures(f.stamp, f.ids, left, right)
        self.last_frame = f
        return f

    def sync(self, timeout=5.0):
        """Spin until everything the servo published so far has arrived here."""
        assert spin_until(self.executor, lambda: len(self.statuses) >= self.servo.published_statuses and
                          len(self.commands) >= self.servo.published_commands, timeout), 'servo output missing'

    def cycle(self, hide=(), q=None, plant_sign=1.0, apply=True, features=None, stamp=None):
        """One frame: joint states + features out, the servo's update in, its command to the world.

        ``features`` replaces the world's frame; ``stamp`` (s) the image stamp (default: now).
        """
        n_cmd, n_js, n_up = self.servo.published_commands, self.servo.joint_states_received, self.servo.updates
        self.publish_joints(q)
        assert spin_until(self.executor, lambda: self.servo.joint_states_received > n_js, 5.0)
        if features is None:
            features = self.frame(hide)
        msg = features_to_msg(features)
        msg.header.stamp = (self.servo.get_clock().now().to_msg() if stamp is None   # image stamp = now
                            else sec_to_stamp(stamp))
        self.features_pub.publish(msg)
        assert spin_until(self.executor, lambda: self.servo.updates > n_up, 5.0), 'no update from the servo'
        self.sync()
        if apply:
            if self.servo.published_commands > n_cmd:
                self.world.command_velocity(plant_sign * self.commands[-1])
            self.world.step()
        return self.status()['state']

    def spin(self, seconds):
        end = time.monotonic() + seconds
        self.executor.spin_once(timeout_sec=0.0)
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.005)

    def call(self, name, data=None, publish_frames=False):
        req = SetBool.Request(data=data) if name == 'pause' else Trigger.Request()
        future = self.clients[name].call_async(req)
        deadline = time.monotonic() + 10.0
        while not future.done() and time.monotonic() < deadline:
            if publish_frames:
                self.cycle(apply=False)
            else:
                self.executor.spin_once(timeout_sec=0.01)
        assert future.done(), f'~/{name} did not answer'
        self.sync()
        return future.result()

    def teach(self, q_goal):
        self.world.set_joint_positions(q_goal)
        res = self.call('capture_goal', publish_frames=True)
        assert res.success, res.message
        return res

    def run(self, frames=200, **kw):
        states = []
        for _ in range(frames):
            states.append(self.cycle(**kw))
            if states[-1] != 'running':
                break
        return states

    def close(self):
        self.executor.shutdown()
        self.servo.destroy_node()
        self.io.destroy_node()


@pytest.fixture
def make_rig(ros_context, world, model):
    rigs = []

    def make(with_model=True, **kw):
        rig = Rig(ros_context, world, model if with_model else None, **kw)
        rigs.append(rig)
        return rig
    yield make
    for rig in rigs:
        rig.close()


def start_on(rig, task):
    q_start, q_goal = rig.world.task(task)
    rig.teach(q_goal)
    rig.world.set_joint_positions(q_start)
    res = rig.call('start')
    assert res.success, res.message
    return q_start, q_goal


def assert_halted_with_zeros(rig, state, n_commands_before_halt):
    assert rig.status()['state'] == state, rig.status()
    assert rig.status()['level'] == 2
    assert len(rig.commands) > n_commands_before_halt and not rig.commands[-1].any()


# -- parameters and graph ----------------------------------------------------------------------
def test_declared_parameters_match_the_config_file(make_rig):
    rig = make_rig(with_model=False)
    params = yaml.safe_load(config_file('servo_node.yaml').read_text())['servo']['ros__parameters']
    declared = {s.name for schema in SETTINGS for s in settings_of(schema)}
    from projective_servo.robot import PROFILE_KEYS  # the robot profile's, in config/robots/ (issue 13)
    profile = declared & set(PROFILE_KEYS)
    assert profile == {'robot_name', 'joints', 'velocity_limits', 'acceleration_limits', 'position_limits_lower',
                       'position_limits_upper'}
    assert set(params) == declared - profile
    for name in declared:
        d = rig.servo.describe_parameter(name)
        assert d.description, name
    assert rig.servo.get_parameter('gain').value == 4.0
    assert rig.servo.get_parameter('joints').value == [f'joint{k}' for k in range(1, 7)]
    # validation callback: a bad value is refused with a reason naming it, the old one stays
    result = rig.servo.set_parameters([Parameter('singularity_halt_threshold', value=100.0)])[0]
    assert not result.successful and 'singularity_halt_threshold' in result.reason
    result = rig.servo.set_parameters([Parameter('velocity_limits', value=[1.0, 2.0])])[0]
    assert not result.successful and 'velocity_limits' in result.reason
    assert rig.servo.set_parameters([Parameter('gain', value=3.0)])[0].successful
    assert rig.servo.controller.config.gain == 3.0
    assert rig.servo.set_parameters([Parameter('markers', value=[0, 1, 2])])[0].successful
    assert rig.servo.controller.config.markers == (0, 1, 2)
    assert not rig.servo.set_parameters([Parameter('markers', value=['a'])])[0].successful


def test_subscribes_only_its_non_metric_inputs(make_rig):
    rig = make_rig(with_model=False)
    topics = {s.topic_name for s in rig.servo.subscriptions}
    assert topics == {'/projective_model', '/stereo/features', '/joint_states', '/servo/goal_features'}
    graph = {name for name, _ in rig.io.get_subscriber_names_and_types_by_node('servo', '/')}
    assert graph == topics
    for t in topics:
        assert not any(bad in t for bad in ('camera_info', 'ground_truth', 'tf', 'robot_description'))
    assert rig.servo.count_subscribers('/joint_velocity_controller/commands') >= 1   # the test listens


def test_model_with_other_joint_names_is_refused(make_rig, model):
    rig = make_rig(with_model=False)
    data = model.to_dict()
    data['joints'][5]['name'] = 'wrist_roll'
    rig.publish_model(ProjectiveModel.from_dict(data))
    st = rig.status()
    assert st['level'] == 2 and "missing from the model: ['joint6']" in st['message']
    assert "not in the servo joints: ['wrist_roll']" in st['message']
    assert rig.servo.controller.model is None
    res = rig.call('start')
    assert not res.success and 'no projective model' in res.message


def test_model_path_parameter(make_rig, model, tmp_path):
    path = model.save(tmp_path / 'MODEL.yaml')
    rig = make_rig(with_model=False, overrides=[('model_path', str(path))])
    assert rig.servo.controller.model is not None
    assert rig.servo.controller.model.joint_names == model.joint_names


@pytest.mark.parametrize('content, message', [
    (b'\xff\xfe' + 'format: x'.encode('utf-16-le'), 'UTF-16'),
    (bytes(range(256)), 'binary'),
])
def test_unreadable_model_path_is_logged_and_the_node_runs(make_rig, tmp_path, capfd, content, message):
    path = tmp_path / 'MODEL.yaml'
    path.write_bytes(content)
    rig = make_rig(with_model=False, overrides=[('model_path', str(path))])
    assert rig.servo.controller.model is None
    assert message in capfd.readouterr().err


def test_a_frame_naming_a_marker_twice_is_ignored(make_rig, model, capfd):
    from projective_servo.features import StereoFeatures
    from projective_servo.nodes.conversions import features_to_msg
    rig = make_rig()
    left, right = model.predict(model.zero_reference)
    msg = features_to_msg(StereoFeatures(0.0, model.marker_ids, left, right))
    data = bytearray(msg.data)
    data[36:40] = data[0:4]                          # the second point gets the first point's id
    msg.data = bytes(data)
    before = rig.servo.updates
    rig.servo._on_features(msg)
    assert rig.servo.updates == before               # no control update from it (the last copy is not used)
    assert 'appear more than once' in capfd.readouterr().err


def test_markers_given_as_integers_are_accepted(make_rig, model):
    ids = [int(i) for i in model.marker_ids[:3]]
    rig = make_rig(overrides=[('markers', ids)])   # rclpy hands an integer array as array.array
    assert list(rig.servo.controller.config.markers) == ids


# -- servoing ----------------------------------------------------------------------------------
def test_converges_from_start_to_a_taught_goal(make_rig, model):
    rig = make_rig(overrides=[('tolerance_px', 1.5)])
    res = rig.call('start')
    assert not res.success and 'no goal' in res.message
    q_start, q_goal = rig.world.task('translate')
    res = rig.teach(q_goal)
    assert 'markers [0, 1, 2, 3, 4, 5, 6]' in res.message
    np.testing.assert_allclose(rig.servo.controller.goal_configuration, q_goal, atol=1e-9)
    rig.world.set_joint_positions(q_start)
    assert rig.call('start').success
    states = rig.run()
    assert states[-1] == 'converged' and 20 <= len(states) <= 60
    st = rig.status()
    assert float(st['error_max_px']) < 1.5 and st['markers_used'] == '0,1,2,3,4,5,6'
    assert int(st['iteration']) == len(states) and float(st['condition_number']) > 1
    assert not rig.commands[-1].any()                       # explicit zeros at convergence
    assert all(len(c) == 6 for c in rig.commands)
    assert len(rig.errors[-1]) == 28
    bound = cramer_rao_bound(model, q_goal, sigma=SIGMA)
    assert (np.abs(rig.world.joint_positions() - q_goal) / bound).max() < 3.0
    # no command while idle after convergence (a forward controller must not be fought)
    n = len(rig.commands)
    assert rig.cycle() == 'converged' and len(rig.commands) == n


def test_goal_published_on_the_goal_topic(make_rig):
    rig = make_rig(overrides=[('jacobian', 'mean'), ('tolerance_px', 1.5)])
    q_start, q_goal = rig.world.task('translate')
    rig.world.set_joint_positions(q_goal)
    left, right = rig.world.true_projections()
    n = rig.servo.published_statuses
    rig.goal_pub.publish(features_to_msg(StereoFeatures(0.0, rig.world.marker_ids, left, right)))
    assert spin_until(rig.executor, lambda: rig.servo.published_statuses > n, 5.0)
    rig.sync()
    assert rig.status()['message'] == 'goal received'
    rig.world.set_joint_positions(q_start)
    rig.publish_joints()
    rig.spin(0.05)
    res = rig.call('start')                  # 'mean' fits the goal's joint values from the start
    assert res.success, res.message
    np.testing.assert_allclose(rig.servo.controller.goal_configuration, q_goal, atol=1e-6)
    assert rig.run()[-1] == 'converged'


def test_pause_zeros_and_resume_from_the_measured_state(make_rig):
    rig = make_rig()
    start_on(rig, 'translate')
    for _ in range(5):
        assert rig.cycle() == 'running'
    moving = rig.commands[-1].copy()
    assert np.abs(moving).max() > 0.01
    res = rig.call('pause', data=True)
    assert res.success and rig.status()['state'] == 'paused' and not rig.commands[-1].any()
    n = len(rig.commands)
    assert rig.cycle() == 'paused' and len(rig.commands) == n      # nothing more while paused
    rig.world.set_joint_positions(rig.world.task('depth')[0])       # the arm was moved meanwhile
    assert rig.call('pause', data=False).success
    assert rig.cycle(apply=False) == 'running'
    # the first command after resuming is the law at the new state, not the remembered one
    ctl = rig.servo.controller
    fresh = ServoController(ctl.config, ctl.model)
    fresh.set_goal(ctl.goal, ctl.goal_configuration)
    fresh.start()
    expected = fresh.step(rig.last_frame, rig.world.joint_positions(), 0.0).command
    np.testing.assert_allclose(rig.commands[-1], expected, rtol=1e-9, atol=1e-12)
    assert np.linalg.norm(rig.commands[-1] - moving) > 0.1 * np.linalg.norm(moving)
    assert not rig.call('pause', data=False).success                 # not paused: nothing to resume
    res = rig.call('stop')
    assert res.success and rig.status()['state'] == 'idle' and not rig.commands[-1].any()


# -- each halt: zeros and the matching status -------------------------------------------------
def wait_for_halt(rig, keep_publishing, timeout=INPUT_TIMEOUT + 10.0) -> float:
    """Publish only ``keep_publishing`` ('joints' or 'frames') until the servo leaves RUNNING; returns the time."""
    deadline = time.monotonic() + timeout
    while rig.servo.controller.state == ServoState.RUNNING and time.monotonic() < deadline:
        if keep_publishing == 'joints':
            rig.publish_joints()
        else:
            rig.features_pub.publish(features_to_msg(rig.frame()))
        rig.spin(0.05)
    rig.sync()
    return time.monotonic()


def test_stale_frames_halt_once_with_zeros(make_rig):
    rig = make_rig()
    start_on(rig, 'translate')
    for _ in range(2):
        assert rig.cycle() == 'running'
    before_last_frame = time.monotonic()
    assert rig.cycle() == 'running'
    n = len(rig.commands)
    assert np.abs(rig.commands[-1]).max() > 0
    halted = wait_for_halt(rig, keep_publishing='joints')    # frames stop arriving, joint states do not
    assert halted - before_last_frame >= INPUT_TIMEOUT       # never before the timeout (receive times)
    assert_halted_with_zeros(rig, 'halted_stale_input', n)
    assert 'feature frames' in rig.status()['message']
    rig.spin(0.2)                                            # ~10 more watchdog ticks
    rig.sync()
    assert len(rig.commands) == n + 1                        # the zeros were published once
    assert rig.cycle() == 'halted_stale_input'               # latched until ~/start
    assert len(rig.commands) == n + 1


def test_on_simulated_time_ages_are_the_clocks_and_a_stopped_clock_halts(make_rig):
    """use_sim_time: a simulator slowed down (its /clock at a fifth of real time) is not a stopped camera:
    frames missing for longer than input_timeout of wall time do not halt while the simulated time they
    are measured on stays within it; once the simulated time passes it, the servo halts. A /clock that
    stops advancing halts the servo too (the ages on it would never grow)."""
    from rosgraph_msgs.msg import Clock
    rig = make_rig(overrides=[('use_sim_time', True)])
    clock_pub = rig.io.create_publisher(Clock, '/clock', 10)

    def clock_at(t):
        clock_pub.publish(Clock(clock=sec_to_stamp(t)))
        assert spin_until(rig.executor, lambda: abs(rig.servo.get_clock().now().nanoseconds * 1e-9 - t) < 1e-6, 5.0)

    clock_at(100.0)
    start_on(rig, 'translate')
    assert rig.cycle() == 'running'
    t, wall = 100.0, time.monotonic()
    while time.monotonic() - wall < INPUT_TIMEOUT + 0.5:        # wall time past the timeout, sim time not
        t += 0.01
        clock_at(t)
        rig.publish_joints()
        rig.spin(0.05)
    assert rig.servo.controller.state == ServoState.RUNNING, rig.servo.controller.message
    assert t - 100.0 < INPUT_TIMEOUT
    clock_at(100.0 + INPUT_TIMEOUT + 0.1)
    rig.publish_joints()
    rig.spin(0.2)
    rig.sync()
    assert rig.status()['state'] == 'halted_stale_input' and 'feature frames' in rig.status()['message']
    assert not rig.commands[-1].any()
    # restarted, then /clock stops: halted on the wall clock, after max(CLOCK_STALL, input_timeout)
    assert rig.call('start').success
    assert rig.cycle() == 'running'
    clock_at(100.0 + INPUT_TIMEOUT + 0.2)                      # its last advance
    stopped = time.monotonic()
    while rig.servo.controller.state == ServoState.RUNNING and time.monotonic() - stopped < INPUT_TIMEOUT + 5.0:
        rig.spin(0.05)
    rig.sync()
    assert time.monotonic() - stopped >= INPUT_TIMEOUT
    assert rig.status()['state'] == 'halted_stale_input' and 'has not advanced' in rig.status()['message']
    assert not rig.commands[-1].any()


def test_stale_joint_states_halt(make_rig):
    rig = make_rig()
    start_on(rig, 'translate')
    before_last_joint_state = time.monotonic()
    assert rig.cycle() == 'running'
    n = len(rig.commands)
    halted = wait_for_halt(rig, keep_publishing='frames')    # frames keep coming, joint states do not
    assert halted - before_last_joint_state >= INPUT_TIMEOUT
    assert_halted_with_zeros(rig, 'halted_stale_input', n)
    assert 'joint states' in rig.status()['message']
    # the frames meanwhile were servoed on (the joint state was still fresh), then one zero, then nothing
    moving = [k for k, c in enumerate(rig.commands) if c.any()]
    assert moving and moving[-1] == len(rig.commands) - 2
    assert rig.cycle(q=None) == 'halted_stale_input' and len(rig.commands) == moving[-1] + 2


def test_lost_markers_halt(make_rig):
    rig = make_rig()
    start_on(rig, 'translate')
    assert rig.cycle(hide=(3, 4, 5, 6)) == 'running'       # 3 left: enough for 6 joints
    assert rig.status()['markers_used'] == '0,1,2'
    n = len(rig.commands)
    assert rig.cycle(hide=(2, 3, 4, 5, 6)) == 'halted_lost_markers'
    assert_halted_with_zeros(rig, 'halted_lost_markers', n - 1)
    assert 'need 3' in rig.status()['message']


def test_nan_joint_state_halts(make_rig):
    rig = make_rig()
    start_on(rig, 'translate')
    rig.cycle()
    n = len(rig.commands)
    q = rig.world.joint_positions()
    q[2] = math.nan
    assert rig.cycle(q=q) == 'halted_invalid_input'
    assert_halted_with_zeros(rig, 'halted_invalid_input', n)
    assert all(np.isfinite(c).all() for c in rig.commands)


def test_joint_limit_halts(make_rig):
    lower = [math.radians(9.0)] + [-math.inf] * 5          # joint1 travels 15 -> 3 deg: limit at 9
    rig = make_rig(overrides=[('position_limits_lower', lower), ('position_limits_upper', [math.inf]),
                              ('limit_slow_margin', [0.06]), ('limit_halt_margin', [0.02])])
    start_on(rig, 'translate')
    states = rig.run()
    assert states[-1] == 'halted_joint_limit'
    assert_halted_with_zeros(rig, 'halted_joint_limit', 0)
    assert "'joint1'" in rig.status()['message']
    assert rig.world.joint_positions()[0] > math.radians(9.0)
    assert any('near its limit' in s.message for s in rig.statuses)   # it slowed first (level WARN)


def test_singularity_halts(make_rig):
    """'depth' starts on the stretched-elbow singularity; on the paper's 3 markers the path nears another."""
    rig = make_rig(overrides=[('markers', [0, 1, 2])])
    start_on(rig, 'depth')
    states = rig.run()
    assert states[-1] == 'halted_singularity'
    assert_halted_with_zeros(rig, 'halted_singularity', 0)
    assert float(rig.status()['condition_number']) >= 3000
    assert any('approaching a singularity' in s.message for s in rig.statuses)


def test_divergence_halts(make_rig):
    """A sign error in the plant (a miswired controller): the error grows and the servo halts."""
    rig = make_rig()
    start_on(rig, 'translate')
    states = rig.run(plant_sign=-1.0)
    assert states[-1] == 'halted_diverged' and len(states) <= 10
    assert_halted_with_zeros(rig, 'halted_diverged', 0)


def test_replacing_the_model_while_servoing_stops_with_zeros(make_rig, model):
    rig = make_rig()
    start_on(rig, 'translate')
    rig.cycle()
    assert np.abs(rig.commands[-1]).max() > 0
    rig.publish_model(model)
    assert rig.status()['state'] == 'idle' and not rig.commands[-1].any()


def test_joint_states_are_mapped_by_name(make_rig):
    rig = make_rig()
    q = np.radians([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    msg = JointState()
    order = [3, 0, 5, 1, 4, 2]
    msg.name = ['gripper'] + [f'joint{k + 1}' for k in order]        # another order, and an extra joint
    msg.position = [0.5] + [float(q[k]) for k in order]
    n = rig.servo.joint_states_received
    rig.joints_pub.publish(msg)
    assert spin_until(rig.executor, lambda: rig.servo.joint_states_received > n, 5.0)
    measured, received = rig.servo._measured()
    np.testing.assert_array_equal(measured, q)
    assert math.isfinite(received)
    bad = JointState(name=['joint1', 'joint2'], position=[0.0])      # malformed: ignored
    rig.joints_pub.publish(bad)
    rig.spin(0.1)
    np.testing.assert_array_equal(rig.servo._measured()[0], q)


def test_publish_when_idle_answers_every_frame_with_zeros(make_rig):
    rig = make_rig(overrides=[('publish_when_idle', True)])
    for _ in range(3):
        n = rig.servo.published_commands
        assert rig.cycle(apply=False) == 'idle'
        assert rig.servo.published_commands == n + 1 and not rig.commands[-1].any()


def test_non_finite_and_absurd_inputs_never_give_a_non_finite_command(make_rig):
    """NaN / inf pixels (one coordinate of a marker), an absurd pixel value, inf and NaN joint values."""
    rig = make_rig()
    start_on(rig, 'translate')
    assert rig.cycle() == 'running'
    base = rig.frame()
    left, right = base.left.copy(), base.right.copy()
    left[0, 0] = math.nan                                   # one coordinate of a marker
    right[1, 1] = math.nan
    assert rig.cycle(features=StereoFeatures(base.stamp, base.ids, left, right)) == 'running'
    assert rig.status()['markers_used'] == '2,3,4,5,6'      # a marker with a NaN coordinate is unseen
    # infinite coordinates on the wire: the frame is refused (logged), no update, no command
    msg = features_to_msg(base)
    data = bytearray(msg.data)
    np.frombuffer(data, dtype='<f8', count=1, offset=2 * msg.point_step + 20)[:] = math.inf
    msg.data = bytes(data)
    n_up, n_cmd = rig.servo.updates, len(rig.commands)
    rig.features_pub.publish(msg)
    left[2, 0] = math.nan
    assert rig.cycle(features=StereoFeatures(base.stamp, base.ids, left, right)) == 'running'
    assert rig.servo.updates == n_up + 1 and len(rig.commands) == n_cmd + 1     # the inf frame came first
    assert rig.status()['markers_used'] == '3,4,5,6'
    assert np.abs(rig.commands[-1]).max() > 0
    left = base.left.copy()
    left[3, 0] = 1e300                                      # finite, absurd: the velocity limits bound it
    rig.cycle(features=StereoFeatures(base.stamp, base.ids, left, base.right))
    assert np.abs(rig.commands[-1]).max() <= 1.0 + 1e-12
    n = len(rig.commands)
    everything_nan = np.full_like(base.left, math.nan)
    assert rig.cycle(features=StereoFeatures(base.stamp, base.ids, everything_nan, everything_nan)) == \
        'halted_lost_markers'
    assert_halted_with_zeros(rig, 'halted_lost_markers', n)
    for value in (math.inf, math.nan):
        assert rig.call('start').success
        assert rig.cycle() == 'running'
        q = rig.world.joint_positions()
        q[4] = value
        n = len(rig.commands)
        assert rig.cycle(q=q) == 'halted_invalid_input'
        assert_halted_with_zeros(rig, 'halted_invalid_input', n)
    assert len(rig.commands) > 8 and all(np.isfinite(c).all() and c.shape == (6,) for c in rig.commands)


def test_a_failing_update_halts_with_zeros_and_the_node_lives(make_rig, monkeypatch):
    rig = make_rig()
    start_on(rig, 'translate')
    assert rig.cycle() == 'running'
    n = len(rig.commands)

    def broken(*args, **kwargs):
        raise np.linalg.LinAlgError('SVD did not converge')
    monkeypatch.setattr(rig.servo.controller, 'step', broken)
    assert rig.cycle() == 'halted_invalid_input'
    assert_halted_with_zeros(rig, 'halted_invalid_input', n)
    assert 'LinAlgError' in rig.status()['message']
    monkeypatch.undo()
    assert rig.call('start').success and rig.cycle() == 'running'


def test_latency_is_measured_from_reception_not_from_the_stamp(make_rig):
    """latency_ms: frame received -> command published (monotonic); stamp_latency_ms only when clocks agree."""
    rig = make_rig(overrides=[('publish_when_idle', True)])
    t0 = time.monotonic()
    rig.cycle(apply=False, stamp=rig.world.time + 12.5)     # a simulated-time stamp, read on a wall clock
    elapsed_ms = (time.monotonic() - t0) * 1e3
    st = rig.status()
    assert 0.0 <= float(st['latency_ms']) <= elapsed_ms     # within the cycle, whatever the stamp
    assert st['stamp_latency_ms'] == 'nan'                  # clocks disagree: not reported
    t0 = time.monotonic()
    rig.cycle(apply=False)                                  # stamped with the node's clock
    elapsed_ms = (time.monotonic() - t0) * 1e3
    st = rig.status()
    assert 0.0 <= float(st['latency_ms']) <= elapsed_ms
    assert 0.0 <= float(st['stamp_latency_ms']) <= elapsed_ms
    # an update that published no command has no command latency
    assert rig.servo.set_parameters([Parameter('publish_when_idle', value=False)])[0].successful
    rig.cycle(apply=False)
    assert rig.status()['latency_ms'] == 'nan' and rig.status()['stamp_latency_ms'] == 'nan'


def test_stop_for_exit_leaves_one_zero_only_when_needed(make_rig):
    """What main() does on SIGINT/SIGTERM (the signals themselves: test_servo_shutdown.py)."""
    rig = make_rig()
    assert rig.cycle() == 'idle'
    assert not rig.servo.stop_for_exit(ack_timeout=2.0) and rig.commands == []   # idle, never commanded
    start_on(rig, 'translate')
    assert rig.cycle() == 'running' and rig.commands[-1].any()
    n = len(rig.commands)
    assert rig.servo.stop_for_exit(ack_timeout=2.0)
    rig.sync()
    assert len(rig.commands) == n + 1 and not rig.commands[-1].any()
    assert rig.status()['state'] == 'idle' and 'shutting down' in rig.status()['message']
    assert not rig.servo.stop_for_exit(ack_timeout=2.0)      # zeros were the last: nothing more
    rig.sync()
    assert len(rig.commands) == n + 1
    # publish_when_idle: already publishing zeros, no extra one
    assert rig.servo.set_parameters([Parameter('publish_when_idle', value=True)])[0].successful
    rig.cycle(apply=False)
    n = len(rig.commands)
    assert not rig.servo.stop_for_exit(ack_timeout=2.0)
    rig.sync()
    assert len(rig.commands) == n


def test_executable_refuses_bad_parameters(ros_domain, tmp_path):
    from projective_servo.launching import NodeProcess
    log = tmp_path / 'servo.log'
    proc = NodeProcess('projective_servo.nodes.servo_node', '--ros-args', '-p', 'singularity_slow_threshold:=500.0',
                       '-p', 'singularity_halt_threshold:=400.0', log_path=log)
    try:
        code = proc.proc.wait(30)
    finally:
        proc.stop()
    assert code == EXIT_CONFIGURATION       # one log line naming the parameter, no traceback
    assert 'servo: cannot start: singularity_halt_threshold' in proc.output()
    assert 'Traceback' not in proc.output()


def test_with_the_simulator_node_in_synchronous_ideal_features_mode(ros_context, model):
    """End to end with sim_node (stereo_arm_sim) in-process: the simulator waits for every command."""
    from sim_bridge.sim_node import StereoArmSimNode
    sim = StereoArmSimNode(context=ros_context, parameter_overrides=[
        Parameter('mode', value='ideal_features'), Parameter('pixel_noise_sigma', value=SIGMA),
        Parameter('seed', value=3), Parameter('publish_images', value=False),
        Parameter('publish_ground_truth', value=False), Parameter('parallel_render', value=False),
        Parameter('real_time_factor', value=0.0), Parameter('synchronous', value=True),
        Parameter('start_task', value='bent_paper')])
    servo = ServoNode(context=ros_context, parameter_overrides=[
        Parameter('publish_when_idle', value=True), Parameter('input_timeout', value=INPUT_TIMEOUT),
        Parameter('tolerance_px', value=1.5)])
    io = Node('servo_sim_io', context=ros_context)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    model_pub = io.create_publisher(String, '/projective_model', latched)
    clients = {n: io.create_client(Trigger, f'/servo/{n}') for n in ('capture_goal', 'start')}
    executor = SingleThreadedExecutor(context=ros_context)
    for n in (sim, servo, io):
        executor.add_node(n)
    try:
        model_pub.publish(String(data=model.to_yaml()))
        assert spin_until(executor, lambda: servo.controller.model is not None and sim.frames_published > 3 and
                          all(c.service_is_ready() for c in clients.values()), 20.0)
        q_start, q_goal = sim.world.task('bent_paper')
        sim.world.set_joint_positions(q_goal)             # the test shows the goal to the cameras
        future = clients['capture_goal'].call_async(Trigger.Request())
        assert spin_until(executor, future.done, 20.0) and future.result().success, future.result()
        sim.world.set_joint_positions(q_start)
        frames = sim.frames_published
        assert spin_until(executor, lambda: sim.frames_published > frames + 2, 10.0)
        future = clients['start'].call_async(Trigger.Request())
        assert spin_until(executor, future.done, 10.0) and future.result().success
        assert spin_until(executor, lambda: servo.controller.state != ServoState.RUNNING, 60.0)
        assert servo.controller.state == ServoState.CONVERGED, servo.controller.message
        assert sim.sync_timeouts == 0
        bound = cramer_rao_bound(model, q_goal, sigma=SIGMA)
        assert (np.abs(sim.world.joint_positions() - q_goal) / bound).max() < 3.0
        assert 20 <= servo.controller.iteration <= 60
    finally:
        executor.shutdown()
        for n in (io, servo, sim):
            n.destroy_node()


# -- issue 11: status reports, latency compensation, motion limits ---------------------------
def test_idle_status_says_model_and_goal_are_set(make_rig, model):
    rig = make_rig(with_model=False)
    rig.cycle(apply=False)
    assert 'waiting for a model, a goal and start' in rig.status()['message']
    rig.publish_model(model)
    rig.cycle(apply=False)
    assert 'waiting for a goal and start' in rig.status()['message']
    rig.teach(rig.world.joint_positions())
    rig.cycle(apply=False)
    message = rig.status()['message']
    assert 'model and goal set, waiting for start' in message and 'a model' not in message


def test_reports_between_updates_publish_no_command_mid_motion(make_rig, model):
    rig = make_rig()
    start_on(rig, 'translate')
    for _ in range(3):
        assert rig.cycle() == 'running'
    moving = rig.commands[-1]
    assert np.abs(moving).max() > 0
    n = len(rig.commands)
    bad = ProjectiveModel.from_yaml(model.to_yaml())
    rig.model_pub.publish(String(data=bad.to_yaml().replace('joint6', 'wrist')))     # refused
    goal = rig.frame()
    rig.goal_pub.publish(features_to_msg(goal))                                        # accepted while running
    k = rig.servo.published_statuses
    assert spin_until(rig.executor, lambda: rig.servo.published_statuses >= k + 2, 5.0)
    rig.sync()
    assert 'refused' in ' '.join(s.message for s in rig.statuses[-2:])
    assert rig.status()['state'] == 'running' and len(rig.commands) == n          # no zero in the motion
    assert rig.cycle() == 'running' and np.abs(rig.commands[-1]).max() > 0


@pytest.mark.parametrize('compensate', [True, False])
def test_latency_compensation_uses_the_joint_states_at_the_image_stamp(make_rig, compensate):
    """Joint states stamped on the node's clock; a frame of the arm 0.1 s ago: the servo's error is now's."""
    def stamped(q, t):
        msg = JointState()
        msg.header.stamp = sec_to_stamp(t)
        msg.name = list(rig.world.joint_names)
        msg.position = [float(v) for v in q]
        msg.velocity = [0.0] * len(q)              # the arm stands (moved by hand between the readings)
        rig.joints_pub.publish(msg)

    rig = make_rig(overrides=[('latency_compensation', compensate)])
    start_on(rig, 'translate')
    q_then = rig.world.joint_positions()
    frame_then = rig.world.ideal_features(0.0, rig.rng)
    rig.world.set_joint_positions(q_then + np.radians([1.0, -1.0, 0.5, 2.0, -1.0, 1.5]))
    frame_now = rig.world.ideal_features(0.0, rig.rng)
    t = rig.servo.get_clock().now().nanoseconds * 1e-9
    n = rig.servo.joint_states_received
    stamped(q_then, t - 0.1)
    stamped(rig.world.joint_positions(), t)
    assert spin_until(rig.executor, lambda: rig.servo.joint_states_received >= n + 2, 5.0)
    m, k, j = rig.servo.updates, len(rig.errors), len(rig.measured_errors)
    msg = features_to_msg(frame_then)
    msg.header.stamp = sec_to_stamp(t - 0.1)
    rig.features_pub.publish(msg)
    assert spin_until(rig.executor, lambda: rig.servo.updates > m and len(rig.errors) > k
                      and len(rig.measured_errors) > j, 5.0)
    rig.sync()
    goal = rig.servo.controller.goal.stack()
    expected = (frame_now if compensate else frame_then).stack() - goal
    assert rig.status()['latency_compensated'] == ('true' if compensate else 'false')
    assert rig.status()['commands'] == str(rig.servo.published_commands) and rig.servo.published_commands > 0
    assert np.abs(rig.errors[-1] - expected).max() < 1e-3                 # the exact model: exactly now's
    # ~/measured_error: the frame's own stack, what the cameras saw, whether compensated or not
    assert np.abs(rig.measured_errors[-1] - (frame_then.stack() - goal)).max() < 1e-9
    assert np.abs(frame_now.stack() - frame_then.stack()).max() > 10       # px: the motion is large


def test_a_stop_ramps_down_and_a_stale_input_halts_at_once_with_acceleration_limits(make_rig):
    rig = make_rig(overrides=[('acceleration_limits', [2.0])])
    start_on(rig, 'translate')
    firsts = []
    for _ in range(6):
        assert rig.cycle() == 'running'
        firsts.append(np.abs(rig.commands[-1]).max())
    assert firsts[0] <= 2.0 * 0.1 + 1e-9 and all(b > a for a, b in zip(firsts, firsts[1:]))   # a smooth start
    n = len(rig.commands)
    res = rig.call('stop')
    assert res.success
    rig.spin(1.0)                                 # the watchdog timer sends the ramp's steps
    rig.sync()
    ramp = [np.abs(c).max() for c in rig.commands[n:]]
    assert len(ramp) >= 2 and ramp[-1] == 0 and ramp[0] > 0       # steps: as many as the watchdog ran
    assert all(b <= a for a, b in zip(ramp, ramp[1:]))
    assert rig.status()['state'] == 'idle'
    # a stale input: zero at once, no ramp
    start_on(rig, 'translate')
    for _ in range(4):
        assert rig.cycle() == 'running'
    n = len(rig.commands)
    assert np.abs(rig.commands[-1]).max() > 0
    wait_for_halt(rig, keep_publishing='joints')
    rig.spin(0.2)
    rig.sync()
    assert_halted_with_zeros(rig, 'halted_stale_input', n)
    assert len(rig.commands) == n + 1
    # the halt's status keeps the latest error figures (it printed 'image error rms nan px')
    assert rig.status()['error_rms_px'] != 'nan' and float(rig.status()['error_rms_px']) > 0
