"""Node ``demo_driver``: drives a running suite through the paper's two phases, as a user would.

It does only what a user does with ``ros2 service call`` and ``ros2 topic pub``: calls the
calibrator's ``~/acquire``, teaches the goal by showing (moves the arm to the goal configuration
with a trajectory, calls the servo's ``~/capture_goal``), moves back to the start, calls
``~/start`` and watches ``/servo/status`` until the servo converges, halts or times out.
Joint configurations come from the caller (the demo reads them from the scene's task).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import rclpy
import rclpy.context
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState, PointCloud2
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from .. import topics
from .graph import listened_to, recorder_subscribes

__all__ = ['DemoDriver', 'DemoOutcome', 'move_arm', 'run_demo']

SERVO_STATUS = topics.private(topics.SERVO_NODE, topics.STATUS)
ACQUIRE = topics.private(topics.CALIBRATOR_NODE, topics.CALIBRATOR_ACQUIRE)
CAPTURE_GOAL = topics.private(topics.SERVO_NODE, topics.SERVO_CAPTURE_GOAL)
START = topics.private(topics.SERVO_NODE, topics.SERVO_START)
STOP = topics.private(topics.SERVO_NODE, topics.SERVO_STOP)
# what the offline analysis rebuilds the acquisition from (bag/extract.py): recorded before it starts
RECORDED_FOR_ANALYSIS = (topics.FEATURES, topics.JOINT_STATES, topics.TRAJECTORY)


@dataclass
class DemoOutcome:
    calibration: str = ''
    calibration_ok: bool = False
    goal_ok: bool = False
    servo_state: str = ''
    iterations: int = 0
    error_rms_px: float = float('nan')
    error_max_px: float = float('nan')
    q_goal: list = field(default_factory=list)
    q_final: list = field(default_factory=list)
    servo_seconds: float = float('nan')
    acquisition_seconds: float = float('nan')     # wall time of the ~/acquire call (trial motions + estimation)
    # the same span on the joint states' clock (the simulator's): below the wall time when it runs slower
    acquisition_sim_seconds: float = float('nan')
    log: list = field(default_factory=list)

    @property
    def joint_error_deg(self) -> list:
        if not self.q_goal or not self.q_final:
            return []
        return np.degrees(np.abs(np.subtract(self.q_final, self.q_goal))).round(3).tolist()


class DemoDriver(Node):
    """Service client and trajectory sender for the demo (no parameters; see :func:`run_demo`)."""

    def __init__(self, joints, **kwargs):
        super().__init__('demo_driver', **kwargs)
        self.joints = list(joints)
        self.q = None
        self.qdot = None
        self.stamp = float('nan')       # header stamp of the latest joint state (s)
        self.features = 0
        self.status: dict = {}
        self.create_subscription(JointState, topics.JOINT_STATES, self._on_joints, 10)
        self.create_subscription(PointCloud2, topics.FEATURES, self._on_features, 10)
        self.create_subscription(DiagnosticStatus, SERVO_STATUS, self._on_status, 10)
        self.trajectory_pub = self.create_publisher(JointTrajectory, topics.TRAJECTORY, 10)
        self.executor_ = SingleThreadedExecutor(context=self.context)
        self.executor_.add_node(self)

    def _on_joints(self, msg):
        index = {n: k for k, n in enumerate(msg.name)}
        self.stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        if all(j in index for j in self.joints):
            self.q = np.array([msg.position[index[j]] for j in self.joints])
            if len(msg.velocity) == len(msg.name):
                self.qdot = np.array([msg.velocity[index[j]] for j in self.joints])

    def _on_features(self, _msg):
        self.features += 1

    def _on_status(self, msg):
        self.status = {'level': msg.level, 'message': msg.message, **{kv.key: kv.value for kv in msg.values}}

    def spin_until(self, condition, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            self.executor_.spin_once(timeout_sec=0.05)
        return bool(condition())

    def recording(self, topic_names) -> list[str]:
        """The topics of ``topic_names`` the bag recorder (node ``bag_recorder``) does not subscribe to yet."""
        return [t for t in topic_names if not recorder_subscribes(self, t)]

    def call_trigger(self, service: str, timeout: float) -> tuple[bool, str]:
        client = self.create_client(Trigger, service)
        try:
            if not self.spin_until(client.service_is_ready, 30.0):
                return False, f'service {service} not available'
            future = client.call_async(Trigger.Request())
            if not self.spin_until(future.done, timeout):
                return False, f'service {service} did not answer within {timeout:.0f} s'
            result = future.result()
            return bool(result.success), result.message
        finally:
            self.destroy_client(client)

    def move_to(self, q, duration: float, settle_tolerance: float = 2e-3, timeout: float = 60.0,
                resend_after: float = 1.5) -> bool:
        """Send a one-point trajectory and wait until /joint_states shows the arm settled there.

        It is sent once a subscriber other than the bag recorder has matched (:func:`.graph.listened_to`),
        and again while the arm has not started toward the target ``resend_after`` s after it: a
        subscriber that is not the arm's controller (a recorder of another name, a probe) may have
        matched first, and the message then went out before the controller had matched and was lost
        (issue 11: ``ros2 topic pub --once`` failed so, 2 times of 2).
        """
        msg = JointTrajectory()
        msg.joint_names = self.joints
        sec = int(duration)
        msg.points = [JointTrajectoryPoint(positions=[float(v) for v in q], velocities=[0.0] * len(q),
                                           time_from_start=Duration(sec=sec, nanosec=int((duration - sec) * 1e9)))]
        if not self.spin_until(lambda: self.q is not None and listened_to(self, self.trajectory_pub), 10.0):
            return False
        target = np.asarray(q, float)

        def distance():
            return float(np.abs(self.q - target).max())

        def settled():
            return distance() < settle_tolerance and (self.qdot is None or np.abs(self.qdot).max() < 1e-3)
        deadline = time.monotonic() + timeout
        while not settled() and time.monotonic() < deadline:
            before = distance()
            self.trajectory_pub.publish(msg)
            wait = min(resend_after, max(0.0, deadline - time.monotonic()))
            if self.spin_until(lambda b=before: settled() or distance() < b - 1e-4, wait):      # on its way
                return self.spin_until(settled, max(0.0, deadline - time.monotonic()))
        return settled()


def move_arm(joints, q, duration: float = 4.0, timeout: float = 60.0) -> tuple[bool, list | None]:
    """``DemoDriver.move_to`` on the current ROS graph (domain from the environment): (whether the arm got
    there, the last joint values received or None)."""
    context = rclpy.context.Context()
    rclpy.init(context=context)
    try:
        node = DemoDriver(joints, context=context)
        ok = node.move_to(q, duration, timeout=timeout)
        return ok, None if node.q is None else [float(v) for v in node.q]
    finally:
        rclpy.try_shutdown(context=context)


def run_demo(q_start, q_goal, joints, *, acquire_timeout=600.0, servo_timeout=120.0, say=print,
             recorded: bool = False) -> DemoOutcome:
    """Drive the two phases on the current ROS graph (domain from the environment).

    ``recorded``: a bag recorder runs; the acquisition starts only once it records the topics the offline
    analysis rebuilds the acquisition from (its discovery subscribes a topic some time after the topic's
    first publisher appears: on a loaded machine the first view's frames were missing from the bag).
    """
    context = rclpy.context.Context()
    rclpy.init(context=context)
    try:
        return _drive(DemoDriver(joints, context=context), q_start, q_goal, acquire_timeout, servo_timeout, say,
                      RECORDED_FOR_ANALYSIS if recorded else ())
    finally:
        rclpy.try_shutdown(context=context)


def _drive(node, q_start, q_goal, acquire_timeout, servo_timeout, say, recorded=()) -> DemoOutcome:
    out = DemoOutcome(q_goal=list(map(float, q_goal)))

    def note(text):
        out.log.append(text)
        say(text)
    try:
        if not node.spin_until(lambda: node.q is not None and node.features > 0, 90.0):
            note('no /joint_states or /stereo/features: is the suite running?')
            return out
        if recorded and not node.spin_until(lambda: not node.recording(recorded), 60.0):
            note(f'the bag recorder does not record {node.recording(recorded)}: is recorder_node running?')
            return out
        note('acquisition: calling /calibrator/acquire (trial motions of every joint) ...')
        t_acquire, stamp_acquire = time.monotonic(), node.stamp
        out.calibration_ok, out.calibration = node.call_trigger(ACQUIRE, acquire_timeout)
        out.acquisition_seconds = time.monotonic() - t_acquire
        out.acquisition_sim_seconds = node.stamp - stamp_acquire
        note(('calibrated: ' if out.calibration_ok else 'calibration FAILED: ') + out.calibration)
        if not out.calibration_ok:
            return out
        note('teaching the goal: moving to the goal configuration ...')
        node.move_to(q_goal, 4.0)
        node.spin_until(lambda: False, 1.0)
        out.goal_ok, message = node.call_trigger(CAPTURE_GOAL, 30.0)
        note(('goal captured: ' if out.goal_ok else 'goal capture FAILED: ') + message)
        if not out.goal_ok:
            return out
        note('moving back to the start configuration ...')
        node.move_to(q_start, 4.0)
        node.spin_until(lambda: False, 1.0)
        ok, message = node.call_trigger(START, 10.0)
        note(('servoing: ' if ok else 'servo start FAILED: ') + message)
        if not ok:
            return out
        t0 = time.monotonic()
        node.status = {}
        done = node.spin_until(lambda: node.status.get('state', '').lower() not in ('', 'running', 'idle'),
                               servo_timeout)
        out.servo_seconds = time.monotonic() - t0
        out.servo_state = node.status.get('state', '') if done else 'timeout'
        out.iterations = int(float(node.status.get('iteration', 0) or 0))
        out.error_rms_px = float(node.status.get('error_rms_px', 'nan') or 'nan')
        out.error_max_px = float(node.status.get('error_max_px', 'nan') or 'nan')
        node.spin_until(lambda: False, 0.5)
        out.q_final = node.q.tolist() if node.q is not None else []
        note(f'servo {out.servo_state} after {out.iterations} iterations, {out.servo_seconds:.1f} s; '
             f'image error rms {out.error_rms_px:.2f} px, max {out.error_max_px:.2f} px; '
             f'joint error vs taught goal {out.joint_error_deg} deg')
        if out.servo_state == 'timeout':
            node.call_trigger(STOP, 10.0)
        return out
    finally:
        node.executor_.remove_node(node)
        node.destroy_node()


def main(args=None):  # pragma: no cover - used through `projective-servo demo`
    raise SystemExit('demo_driver is run by `projective-servo demo`')
