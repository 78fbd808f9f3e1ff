"""Moving the arm for teaching by showing (issue 11): the trajectory must reach the arm the first time.

``ros2 topic pub --once`` on the trajectory topic was lost 2 times of 2 while the recorder ran: the
recorder matched first, the message went out, and the simulator matched after it. Here an arm whose
trajectory subscription appears 1 s after a recorder's: ``DemoDriver.move_to`` (what
``projective-servo move-to`` runs) sends the trajectory again until the arm moves, and returns once
the arm is there; sent once, the trajectory is lost the same way.
"""
import argparse
import contextlib
import threading
import time

import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from projective_servo import topics
from projective_servo.commands import move
from projective_servo.nodes.demo_driver import DemoDriver

JOINTS = ['j1', 'j2']
TARGET = [0.3, -0.2]


class LateArm(Node):
    """Joint states at 50 Hz; the trajectory subscription only after ``delay`` s; moves to a received target."""

    def __init__(self, context, delay: float):
        super().__init__('late_arm', context=context)
        self.q = np.zeros(2)
        self.target = None
        self.received = 0
        self.pub = self.create_publisher(JointState, topics.JOINT_STATES, 10)
        self.create_timer(0.02, self._tick)
        self._late = self.create_timer(delay, self._subscribe)

    def _subscribe(self):
        self.destroy_timer(self._late)
        self.create_subscription(JointTrajectory, topics.TRAJECTORY, self._on_trajectory, 10)

    def _on_trajectory(self, msg):
        self.received += 1
        self.target = np.array(msg.points[-1].positions)

    def _tick(self):
        if self.target is not None:
            self.q = self.q + np.clip(self.target - self.q, -0.02, 0.02)
        msg = JointState(name=JOINTS, position=self.q.tolist(), velocity=[0.0, 0.0])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub.publish(msg)


@contextlib.contextmanager
def _spun(ros_context, recorder_name):
    """A subscriber named ``recorder_name`` from the start and a late arm, spun in a thread."""
    recorder = Node(recorder_name, context=ros_context)
    seen = []
    recorder.create_subscription(JointTrajectory, topics.TRAJECTORY, seen.append, 10)
    arm = LateArm(ros_context, delay=1.0)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(recorder)
    executor.add_node(arm)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        yield arm, seen
    finally:
        executor.shutdown()
        thread.join(5)
        arm.destroy_node()
        recorder.destroy_node()


@pytest.fixture
def graph(ros_context):
    """A recorder-like subscriber (not the bag recorder's name) from the start and a late arm."""
    with _spun(ros_context, 'recorder_like') as spun:
        yield spun


def test_move_to_resends_until_the_arm_moves_and_waits_until_it_is_there(ros_context, graph):
    arm, seen = graph
    driver = DemoDriver(JOINTS, context=ros_context)
    assert driver.move_to(TARGET, 1.0, timeout=20.0)
    np.testing.assert_allclose(arm.q, TARGET, atol=2e-3)
    assert len(seen) >= 2 and arm.received >= 1      # the first one went to the recorder only
    driver.destroy_node()


def test_sent_once_the_trajectory_is_lost(ros_context, graph):
    arm, seen = graph
    driver = DemoDriver(JOINTS, context=ros_context)
    t0 = time.monotonic()
    assert not driver.move_to(TARGET, 1.0, timeout=3.0, resend_after=100.0)
    assert time.monotonic() - t0 < 10.0
    assert len(seen) == 1 and arm.received == 0 and not np.any(arm.q)
    driver.destroy_node()


def test_with_the_bag_recorder_listening_first_the_trajectory_is_sent_once_the_arm_listens(ros_context):
    """The bag recorder (node ``bag_recorder``) alone is nobody to send a trajectory to: move_to waits for
    the arm's subscription, so that even sent once the trajectory reaches the arm."""
    with _spun(ros_context, topics.RECORDER_NODE) as (arm, seen):
        driver = DemoDriver(JOINTS, context=ros_context)
        try:
            assert driver.move_to(TARGET, 1.0, timeout=20.0, resend_after=100.0)
            np.testing.assert_allclose(arm.q, TARGET, atol=2e-3)
            assert arm.received == 1 and len(seen) == 1
        finally:
            driver.destroy_node()


def test_the_command_line_names_what_does_not_fit():
    parser = argparse.ArgumentParser()
    move.add_arguments(parser)
    args = parser.parse_args(['--q', '1', '2', '--joints', 'a'])
    with pytest.raises(SystemExit, match='--q has 2 values: give as many --joints names'):
        move.target(args)
    args = parser.parse_args(['--q', '10', '-20', '--joints', 'a', 'b', '--deg'])
    assert move.target(args) == (['a', 'b'], pytest.approx(np.radians([10.0, -20.0]).tolist()))


def test_the_driver_sees_which_topics_the_recorder_does_not_record_yet(ros_context):
    """The demo starts the acquisition only once the recorder records what the analysis rebuilds it from.

    The recorder subscribes a topic at its next look at the graph after the topic's first publisher; on a
    loaded machine the first view's frames went out before (CI: the bag rebuilt 29 views of the model's 30).
    """
    from sensor_msgs.msg import PointCloud2

    from projective_servo.nodes.demo_driver import RECORDED_FOR_ANALYSIS
    driver = DemoDriver(JOINTS, context=ros_context)
    other = Node('listener', context=ros_context)            # a subscriber that is not the recorder
    other.create_subscription(PointCloud2, topics.FEATURES, lambda _m: None, 10)
    assert driver.spin_until(lambda: driver.count_subscribers(topics.FEATURES) > 0, 10.0)
    assert driver.recording(RECORDED_FOR_ANALYSIS) == list(RECORDED_FOR_ANALYSIS)
    recorder = Node(topics.RECORDER_NODE, context=ros_context)
    recorder.create_subscription(PointCloud2, topics.FEATURES, lambda _m: None, 10)
    recorder.create_subscription(JointState, topics.JOINT_STATES, lambda _m: None, 10)
    assert driver.spin_until(lambda: driver.recording(RECORDED_FOR_ANALYSIS) == [topics.TRAJECTORY], 10.0)
    recorder.create_subscription(JointTrajectory, topics.TRAJECTORY, lambda _m: None, 10)
    assert driver.spin_until(lambda: not driver.recording(RECORDED_FOR_ANALYSIS), 10.0)
    for node in (recorder, other, driver):
        node.destroy_node()
