"""Node ``servo`` as its own process: a signal (SIGINT, SIGTERM) leaves a zero command behind.

A ros2_control forward velocity controller holds the last command forever, so a servo stopped by
a signal while it is commanding non-zero velocities must publish zeros before its context goes
away (rclpy's own signal handlers shut the context down first: the node installs its own). The
test plays the camera and the robot driver: it publishes joint states and ideal feature frames of
the simulator's world (the arm held still, so every frame gives a non-zero command), teaches a
goal with ``~/capture_goal``, starts the servo, keeps publishing frames while it signals the
process, and checks what arrived on ``/joint_velocity_controller/commands``. (That an idle node
publishes nothing on its way out is checked in-process: test_servo_node.py, stop_for_exit.)
"""
from __future__ import annotations

import signal
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from projective_servo.launching import NodeProcess
from projective_servo.nodes.conversions import features_to_msg
from projective_servo.testing import spin_until
from sim_bridge.testing.truth import true_model


@pytest.fixture(scope='module')
def model_path(world, tmp_path_factory):
    return true_model(world, np.random.default_rng(0)).save(tmp_path_factory.mktemp('servo_model') / 'MODEL.yaml')


class Camera:
    """The test side: features and joint states out, commands and statuses in, the servo's services."""

    def __init__(self, context, world, proc):
        self.world, self.proc = world, proc
        self.rng = np.random.default_rng(1)
        self.node = Node('servo_shutdown_test', context=context)
        self.features_pub = self.node.create_publisher(PointCloud2, '/stereo/features', 10)
        self.joints_pub = self.node.create_publisher(JointState, '/joint_states', 10)
        self.commands, self.statuses = [], []
        self.node.create_subscription(Float64MultiArray, '/joint_velocity_controller/commands',
                                      lambda m: self.commands.append(np.array(m.data)), 100)
        self.node.create_subscription(DiagnosticStatus, '/servo/status',
                                      lambda m: self.statuses.append({kv.key: kv.value for kv in m.values}), 100)
        self.clients = {n: self.node.create_client(Trigger, f'/servo/{n}') for n in ('capture_goal', 'start')}
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        up = spin_until(self.executor, lambda: self.features_pub.get_subscription_count() > 0 and
                        self.joints_pub.get_subscription_count() > 0 and
                        self.node.count_publishers('/joint_velocity_controller/commands') > 0 and
                        all(c.service_is_ready() for c in self.clients.values()), 30.0)
        assert up, f'the servo process did not come up:\n{proc.output()}'

    def frame(self):
        js = JointState()
        js.name = list(self.world.joint_names)[::-1]                  # not the servo's order
        js.position = [float(v) for v in self.world.joint_positions()[::-1]]
        self.joints_pub.publish(js)
        msg = features_to_msg(self.world.ideal_features(0.5, self.rng))
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.features_pub.publish(msg)

    def frames_for(self, seconds, period=0.02):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.frame()
            spin_until(self.executor, lambda: False, period)

    def frames_until(self, condition, timeout, period=0.02) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            self.frame()
            spin_until(self.executor, lambda: False, period)
        return bool(condition())

    def call(self, name):
        future = self.clients[name].call_async(Trigger.Request())
        assert self.frames_until(future.done, 20.0), f'~/{name} did not answer:\n{self.proc.output()}'
        return future.result()

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture
def servo_process(ros_context, world, model_path, tmp_path):
    made = []

    def make(*params):
        args = ['--ros-args', '-p', f'model_path:={model_path}', '-p', 'goal_frames:=3', '-p', 'input_timeout:=2.0',
                '-p', 'stall_frames:=0']
        for p in params:
            args += ['-p', p]
        proc = NodeProcess('projective_servo.nodes.servo_node', *args, log_path=tmp_path / 'servo.log')
        made.append(proc)
        camera = Camera(ros_context, world, proc)
        made.append(camera)
        return proc, camera
    yield make
    for thing in reversed(made):
        if isinstance(thing, Camera):
            thing.close()
        else:
            thing.stop(signal.SIGKILL)


def stop_with(proc, camera, sig) -> int:
    """Signal the servo; keep the frames coming until it exits; collect what it sent last."""
    proc.proc.send_signal(sig)
    deadline = time.monotonic() + 15.0
    while proc.proc.poll() is None and time.monotonic() < deadline:
        camera.frame()
        spin_until(camera.executor, lambda: False, 0.02)
    assert proc.proc.poll() is not None, f'the servo did not exit on {sig.name}:\n{proc.output()}'
    # what was still in flight: the zero command and the idle status (acknowledged before the exit), waited
    # for as a condition, not for a fixed time
    spin_until(camera.executor, lambda: bool(camera.statuses) and camera.statuses[-1]['state'] == 'idle', 30.0)
    spin_until(camera.executor, lambda: False, 0.3)
    return proc.proc.returncode


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_a_signal_while_servoing_leaves_one_zero_command(servo_process, world, sig):
    proc, camera = servo_process()
    q_start, q_goal = world.task('translate')
    world.set_joint_positions(q_goal)
    res = camera.call('capture_goal')
    assert res.success, res.message
    world.set_joint_positions(q_start)                      # held there: every frame a non-zero command
    res = camera.call('start')
    assert res.success, res.message
    assert camera.frames_until(lambda: sum(bool(np.abs(c).max() > 1e-3) for c in camera.commands) >= 3, 10.0), \
        f'no motion commanded:\n{proc.output()}'
    assert camera.statuses[-1]['state'] == 'running'
    code = stop_with(proc, camera, sig)
    assert code == 0, proc.output()
    last_moving = max(k for k, c in enumerate(camera.commands) if c.any())
    tail = camera.commands[last_moving + 1:]
    assert len(tail) == 1, f'{len(tail)} zero commands after the last motion (want exactly one)'
    assert tail[0].shape == (6,) and not tail[0].any()
    assert all(np.isfinite(c).all() for c in camera.commands)
    assert camera.statuses[-1]['state'] == 'idle'
    out = proc.output()
    assert f'{sig.name} received' in out and 'zero command published' in out, out
