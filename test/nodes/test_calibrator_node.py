"""Node ``calibrator``: in-process, with a test double of the arm and the camera.

The double follows each trajectory point at once and publishes /joint_states (with velocities)
and /stereo/features of an analytic PUMA-like scene (sim_bridge/testing/scenes.py, seeded noise)
on the same clock, so the node runs the whole protocol: move, settle, average, estimate, publish.
"""
from __future__ import annotations

import re

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from sensor_msgs.msg import PointCloud2 as PointCloud2Type
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from projective_servo import topics
from projective_servo.calibration import calibrate, default_amplitudes, paper_protocol, trial_poses
from projective_servo.features import StereoFeatures
from projective_servo.model import ProjectiveModel
from projective_servo.nodes.calibrator_node import SETTINGS, CalibratorNode
from projective_servo.nodes.conversions import features_to_msg
from projective_servo.nodes.testing import call, serving
from projective_servo.observations import Observations
from projective_servo.settings import settings_of
from projective_servo.testing import spin_until
from sim_bridge.testing.scenes import held_out_rms, puma_scene


class ArmDouble(Node):
    """Follows trajectory points at once (from the header's start stamp); publishes joint states and ideal
    features."""

    def __init__(self, scene, sigma, rng, blind=False, stuck=None, nan_every=0, controller=True, **kw):
        super().__init__('arm_double', **kw)
        self.scene, self.sigma, self.rng, self.blind, self.stuck = scene, sigma, rng, blind, stuck
        self.nan_every = nan_every      # every so many joint states, one with a NaN position
        self.q = scene.zero_reference.copy()
        self.trajectories = 0
        self._pending = None
        if controller:                  # without: an arm whose trajectory controller is not running
            self.create_subscription(JointTrajectory, '/joint_trajectory_controller/joint_trajectory',
                                     self._on_traj, 10)
        self.js_pub = self.create_publisher(JointState, '/joint_states', 10)
        self.f_pub = self.create_publisher(PointCloud2Type, '/stereo/features', 10)
        self.create_timer(0.01, self._tick)
        self._n = 0

    def _on_traj(self, msg):
        index = {n: i for i, n in enumerate(msg.joint_names)}
        q = np.array([msg.points[-1].positions[index[n]] for n in self.scene.names])
        if self.stuck is not None:
            q[self.stuck] = self.q[self.stuck]
        start = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self._pending = (start, q)      # a zero stamp: now; else from then on (a JointTrajectoryController's start)
        self.trajectories += 1
        self._follow()

    def _follow(self):
        if self._pending is not None and self.get_clock().now().nanoseconds * 1e-9 >= self._pending[0]:
            self.q, self._pending = self._pending[1], None

    def _tick(self):
        self._follow()
        stamp = self.get_clock().now().to_msg()
        js = JointState()
        js.header.stamp = stamp
        js.name = list(reversed(self.scene.names))              # mapped by name, not order
        js.position = [float(x) for x in self.q[::-1]]
        js.velocity = [0.0] * len(self.q)
        self._n += 1
        if self.nan_every and self._n % self.nan_every == 0:
            js.position[2] = float('nan')
        self.js_pub.publish(js)
        if self._n % 2 == 0:
            left, right = self.scene.project(self.q)
            left = left + self.sigma * self.rng.standard_normal(left.shape)
            right = right + self.sigma * self.rng.standard_normal(right.shape)
            if self.blind:
                left[:], right[:] = np.nan, np.nan
            f = StereoFeatures(0.0, np.arange(len(left)) + 10, left, right)
            self.f_pub.publish(features_to_msg(f, stamp=stamp))


def _node(ros_context, scene, tmp_path, **params):
    # overlap off unless a test says: the double's frames come from a wall-clock timer, and on a loaded
    # machine a frame later than the next pose's start makes the pose be asked for again (one trajectory
    # more; the views stay right): test_overlap_... checks the overlap with the double
    values = {'joints': scene.names, 'joint_types': scene.kinds, 'frames_per_pose': 2, 'settle_samples': 2,
              'model_path': str(tmp_path / 'MODEL.yaml'), 'observations_path': str(tmp_path / 'OBS.json'),
              'pose_timeout': 20.0, 'overlap': False, **params}
    overrides = [Parameter(k, value=v) for k, v in values.items()]
    return CalibratorNode(context=ros_context, parameter_overrides=overrides)


def test_declared_defaults(ros_context):
    node = CalibratorNode(context=ros_context)
    try:
        assert node.get_parameter('fractions').value == [1.0]
        assert node.get_parameter('frames_per_pose').value == 5
        for name in (s.name for schema in SETTINGS for s in settings_of(schema)):
            assert node.describe_parameter(name).description
        # invalid values are refused by the validation callback
        assert not node.set_parameters([Parameter('fractions', value=[0.0])])[0].successful
        assert not node.set_parameters([Parameter('zero_reference', value=[0.0, 1.0])])[0].successful
    finally:
        node.destroy_node()


def test_config_file_is_accepted(ros_context):
    from rclpy.parameter import parameter_dict_from_yaml_file

    from projective_servo.resources import config_file
    params = parameter_dict_from_yaml_file(str(config_file('calibrator_node.yaml')), target_nodes=['calibrator'])
    overrides = [Parameter.from_parameter_msg(p) for p in params.values()]
    node = CalibratorNode(context=ros_context, parameter_overrides=overrides)
    try:
        assert list(node.get_parameter('fractions').value) == [-1.0, -0.5, 0.5, 1.0]
        assert node._kinds() == ['revolute'] * 6
    finally:
        node.destroy_node()


def _acquiring(ros_context, node, arm):
    """The calibrator and the arm double on one executor, a client of ~/acquire once the node has joint states."""
    return serving(ros_context, (node, arm), '/calibrator/acquire', Trigger, lambda: node._measured()[0] is not None)


def _call(executor, client, timeout):
    return call(executor, client, Trigger.Request(), timeout)


def test_acquire_runs_the_protocol_and_publishes_the_model(ros_context, tmp_path):
    scene = puma_scene('paper')
    node = _node(ros_context, scene, tmp_path)
    arm = ArmDouble(scene, 0.3, np.random.default_rng(0), context=ros_context)
    statuses = []
    with _acquiring(ros_context, node, arm) as (executor, client, probe):
        probe.create_subscription(DiagnosticStatus, '/calibrator/status', statuses.append, 50)
        response = _call(executor, client, timeout=90.0)
        assert response.success, response.message
        assert 'reprojection RMS' in response.message
        assert arm.trajectories == 13                  # zero, then each joint's trial motion and back
        model = ProjectiveModel.load(tmp_path / 'MODEL.yaml')
        # per joint: the estimated trial angle vs the encoder's, e.g. 'joint_1 30.02 deg (encoder 30.00)'
        for k, name in enumerate(scene.names):
            found = re.search(rf'{name} (-?\d+\.\d\d) deg \(encoder (-?\d+\.\d\d)\)', response.message)
            assert found, (name, response.message)
            estimated, encoder = float(found.group(1)), float(found.group(2))
            assert encoder == pytest.approx(np.degrees(default_amplitudes(scene.kinds)[k]), abs=0.006)   # the trial
            assert estimated == pytest.approx(model.quality['joint_angles'][name]['estimated'][0], abs=0.006)
            assert abs(estimated - encoder) < 1.0
        assert model.marker_ids.tolist() == list(range(10, 17))
        assert held_out_rms(model, scene, scene.random_poses(20, np.random.default_rng(1))) < 3.0
        assert Observations.load(tmp_path / 'OBS.json').marker_ids.tolist() == list(range(10, 17))
        assert any(s.message.startswith('pose 13/13') for s in statuses)
        # a late subscriber still gets the model (transient local)
        got = []
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        probe.create_subscription(String, '/projective_model', got.append, qos)
        assert spin_until(executor, lambda: got, timeout=10.0)
        assert ProjectiveModel.from_yaml(got[-1].data).quality['rms_px'] == pytest.approx(model.quality['rms_px'])


def test_overlap_starts_each_next_pose_at_a_stamp_and_measures_every_pose_where_it_was(ros_context, tmp_path):
    scene = puma_scene('paper')
    node = _node(ros_context, scene, tmp_path, overlap=True)
    arm = ArmDouble(scene, 0.3, np.random.default_rng(0), context=ros_context)
    starts = []
    with _acquiring(ros_context, node, arm) as (executor, client, probe):
        probe.create_subscription(JointTrajectory, '/joint_trajectory_controller/joint_trajectory',
                                  lambda m: starts.append(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9), 50)
        response = _call(executor, client, timeout=90.0)
        assert response.success, response.message
        obs = Observations.load(tmp_path / 'OBS.json')
        poses = trial_poses(scene.zero_reference, scene.kinds, default_amplitudes(scene.kinds), (1.0,), True)
        np.testing.assert_allclose(obs.q, poses, atol=1e-9)         # every view where its pose is (the double is exact)
        assert arm.trajectories >= 13 and sum(s > 0 for s in starts) >= 6    # most poses started at a stamp


def test_without_a_trajectory_controller_the_acquisition_is_refused_by_name(ros_context, tmp_path):
    # the acquisition commands nothing before its trajectory topic has a subscriber other than the bag
    # recorder: a first command published before the controller's subscription matched would be lost (the
    # arm double once counted 12 of the 13 trajectories when its subscription matched after the zero
    # reference was commanded); a recorder that records the topic is no controller
    scene = puma_scene('paper')
    node = _node(ros_context, scene, tmp_path, pose_timeout=1.0)
    arm = ArmDouble(scene, 0.3, np.random.default_rng(0), controller=False, context=ros_context)
    recorder = Node(topics.RECORDER_NODE, context=ros_context)
    recorded = []
    recorder.create_subscription(JointTrajectory, topics.TRAJECTORY, recorded.append, 10)
    with _acquiring(ros_context, node, arm) as (executor, client, probe):
        executor.add_node(recorder)
        assert spin_until(executor, lambda: node.trajectory_pub.get_subscription_count() > 0, timeout=10.0)
        response = _call(executor, client, timeout=30.0)
        assert not response.success
        assert f'no subscriber of {topics.TRAJECTORY} other than a bag recorder has matched' in response.message
        assert 'not moved' in response.message and not recorded
        assert not (tmp_path / 'MODEL.yaml').exists() and not (tmp_path / 'OBS.json').exists()
        executor.remove_node(recorder)
    recorder.destroy_node()


def test_failed_acquisition_keeps_the_previous_model(ros_context, tmp_path):
    scene = puma_scene('paper')
    obs = scene.observations(paper_protocol(scene.zero_reference, scene.kinds, scene.amplitudes), 0.0,
                             np.random.default_rng(0))
    previous = calibrate(obs).model
    previous.save(tmp_path / 'MODEL.yaml')
    before = (tmp_path / 'MODEL.yaml').read_text()
    node = _node(ros_context, scene, tmp_path, return_to_zero=False)
    assert node.model is not None                     # loaded at start-up
    arm = ArmDouble(scene, 0.3, np.random.default_rng(0), blind=True, context=ros_context)
    got = []
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    with _acquiring(ros_context, node, arm) as (executor, client, probe):
        probe.create_subscription(String, '/projective_model', got.append, qos)
        assert spin_until(executor, lambda: got, timeout=10.0)     # the start-up model is published (latched)
        response = _call(executor, client, timeout=60.0)
        assert not response.success
        assert 'all features are NaN' in response.message
        assert (tmp_path / 'MODEL.yaml').read_text() == before
        assert len(got) == 1 and got[0].data == previous.to_yaml()


def test_a_joint_that_does_not_follow_fails_the_acquisition_by_name_and_saves_the_views_measured(ros_context,
                                                                                                tmp_path):
    scene = puma_scene('paper')
    # the pose timeout (5 s: the other poses take well under 1 s, even on a loaded machine) before the
    # 'stopped short' rule (move_duration + 1 s), which would take the view where the arm stopped
    node = _node(ros_context, scene, tmp_path, return_to_zero=False, pose_timeout=5.0, move_duration=20.0)
    arm = ArmDouble(scene, 0.3, np.random.default_rng(0), stuck=2, context=ros_context)
    with _acquiring(ros_context, node, arm) as (executor, client, _):
        response = _call(executor, client, timeout=30.0)
        assert not response.success
        assert 'pose 4/7 not reached' in response.message and "'joint_3'" in response.message
        assert f'the 3 view(s) measured are in {tmp_path / "OBS.json"}' in response.message
        saved = Observations.load(tmp_path / 'OBS.json')
        assert saved.n_views == 3 and saved.marker_ids.tolist() == list(range(10, 17))
        assert not (tmp_path / 'MODEL.yaml').exists()
        assert spin_until(executor, lambda: np.allclose(arm.q, scene.zero_reference), timeout=5.0)


def test_a_second_acquire_is_refused_at_once_and_never_moves_the_arm(ros_context, tmp_path):
    scene = puma_scene('paper')
    node = _node(ros_context, scene, tmp_path)
    arm = ArmDouble(scene, 0.3, np.random.default_rng(0), context=ros_context)
    with _acquiring(ros_context, node, arm) as (executor, client, _):
        first = client.call_async(Trigger.Request())
        assert spin_until(executor, lambda: node._future is not None, timeout=10.0)   # the first is running
        second = client.call_async(Trigger.Request())
        assert spin_until(executor, lambda: second.done() or first.done(), timeout=90.0)
        assert second.done() and not first.done()          # answered while the first still runs
        assert not second.result().success and 'already running' in second.result().message
        assert spin_until(executor, first.done, timeout=90.0) and first.result().success, first.result().message
        assert arm.trajectories == 13
        spin_until(executor, lambda: arm.trajectories > 13, timeout=2.0)   # nothing queued starts afterwards
        assert arm.trajectories == 13 and node._acq is None


def test_nan_joint_readings_are_skipped(ros_context, tmp_path):
    scene = puma_scene('paper')
    node = _node(ros_context, scene, tmp_path)
    arm = ArmDouble(scene, 0.3, np.random.default_rng(0), nan_every=3, context=ros_context)
    with _acquiring(ros_context, node, arm) as (executor, client, _):
        response = _call(executor, client, timeout=90.0)     # the node survives and calibrates
        assert response.success, response.message
        obs = Observations.load(tmp_path / 'OBS.json')
        assert np.isfinite(obs.q).all() and obs.n_views == 13


@pytest.mark.parametrize('content, message', [
    (None, 'is a directory'),
    (b'\xff\xfe' + 'format: x'.encode('utf-16-le'), 'UTF-16'),
    (bytes(range(256)), 'binary'),
])
def test_a_bad_model_path_is_logged_and_the_node_runs(ros_context, tmp_path, capfd, content, message):
    path = tmp_path / 'MODEL.yaml'
    if content is None:
        path.mkdir()
    else:
        path.write_bytes(content)
    scene = puma_scene('paper')
    node = _node(ros_context, scene, tmp_path)
    try:
        assert node.model is None
        assert message in capfd.readouterr().err
    finally:
        node.destroy_node()
