"""tracker_node against sim_node, two processes: rendered images in, /stereo/features out, in lockstep
(the simulator's synchronous mode waits for the tracker's features), compared per stamp with the
simulator's /ground_truth/features while the arm moves from the paper task's start to its goal."""
from __future__ import annotations

import numpy as np
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from projective_servo.launching import NodeProcess
from projective_servo.nodes.conversions import features_from_msg
from projective_servo.resources import config_file
from projective_servo.testing import spin_until
from sim_bridge.scene import load_scene
from sim_bridge.world import StereoArmWorld

FRAMES = 40


def test_tracker_follows_simulated_arm(ros_context, tmp_path):
    with StereoArmWorld(load_scene(), render=False) as w:  # the task's joint values, radians
        q0, q1 = w.task('paper')
        joints = list(w.joint_names)
    sim = NodeProcess('sim_bridge.sim_node', '--ros-args', '-p', 'synchronous:=true',
                      '-p', 'sync_topics:=["/stereo/features"]', '-p', 'sync_timeout:=5.0',
                      '-p', 'real_time_factor:=0.0', '-p', 'parallel_render:=false', '-p', 'start_task:=paper',
                      log_path=tmp_path / 'sim.log')
    tracker = NodeProcess('projective_servo.nodes.tracker_node', '--ros-args', '--params-file',
                          str(config_file('tracker_node.yaml')), log_path=tmp_path / 'tracker.log')
    node = Node('tracker_sim_probe', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    measured, truth = {}, {}
    qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)

    def keep(store):
        def cb(msg):
            f = features_from_msg(msg)
            store[round(f.stamp * 1e6)] = f
        return cb

    node.create_subscription(PointCloud2, '/stereo/features', keep(measured), qos)
    node.create_subscription(PointCloud2, '/ground_truth/features', keep(truth), qos)
    traj_pub = node.create_publisher(JointTrajectory, '/joint_trajectory_controller/joint_trajectory', 10)
    try:
        # both streams flowing (discovery of each topic can take several frames on a loaded machine)
        assert spin_until(executor, lambda: len(set(measured) & set(truth)) >= 2, timeout=60.0), \
            (sim.output(), tracker.output())
        # move the arm start -> goal over 1.5 s of simulated time (30 frames at 20 Hz)
        assert spin_until(executor, lambda: traj_pub.get_subscription_count() > 0, timeout=10.0)
        traj = JointTrajectory(joint_names=joints)
        for k, s in enumerate(np.linspace(0.0, 1.0, 7)[1:]):
            point = JointTrajectoryPoint(positions=list(q0 + (q1 - q0) * (3 * s * s - 2 * s ** 3)))
            point.time_from_start.nanosec = int(250_000_000 * (k + 1)) % 1_000_000_000
            point.time_from_start.sec = int(0.25 * (k + 1))
            traj.points.append(point)
        traj_pub.publish(traj)
        assert spin_until(executor, lambda: len(set(measured) & set(truth)) >= FRAMES, timeout=90.0), \
            (len(measured), len(truth), tracker.output())
    finally:
        tracker_rc = tracker.stop()
        sim.stop()
        executor.shutdown()
        node.destroy_node()
    assert tracker_rc in (0, -2, 130), tracker.output()
    common = sorted(set(measured) & set(truth))
    assert len(common) >= FRAMES - 2
    errors, moved = [], 0.0
    first = truth[common[0]]
    for key in common:
        got, true = measured[key], truth[key]
        assert got.ids.tolist() == true.ids.tolist()
        for a, b in ((got.left, true.left), (got.right, true.right)):
            e = np.linalg.norm(a - b, axis=1)
            d = np.linalg.norm(a[:, None] - b[None], axis=2)
            d[np.isnan(d)] = np.inf
            assert not (np.isfinite(e) & (np.argmin(d, axis=1) != np.arange(len(e)))).any()  # no swaps
            errors.append(e)
        moved = max(moved, float(np.nanmax(np.linalg.norm(true.left - first.left, axis=1))))
    e = np.concatenate(errors)
    assert moved > 50  # the arm did move across the images
    assert np.isfinite(e).mean() > 0.9
    assert np.nanmedian(e) <= 0.25 and np.nanpercentile(e, 99) <= 1.0
