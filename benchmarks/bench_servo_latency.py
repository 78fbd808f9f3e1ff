"""Latency of the servo node: image stamp -> command publish, measured inside the node.

The servo runs as its own process (``python -m projective_servo.nodes.servo_node``) with the exact
projective model of the simulator's PUMA scene; this process plays the camera side: it publishes
joint states and ideal feature frames (0.5 px noise) at ``--rate`` Hz, each stamped with the system
clock just before publishing, after teaching a goal with ``~/capture_goal`` and starting the servo.
The robot is held still (commands are not applied), so every frame gives one full control update.

Figures (each frame while servoing):

* ``stamp -> publish``: the node's own figure (status key ``stamp_latency_ms``: its ROS clock at the
  command's publication minus the frame's header stamp; both are this machine's system clock
  here), i.e. transport of the frame + the control update: the issue's figure;
* ``received -> publish``: the node's status key ``latency_ms`` (monotonic clock, from the entry of
  its frame callback to the command's publication), the update alone;
* ``stamp -> command received``: stamp -> publish plus the command's way back to this process.

Usage: python benchmarks/bench_servo_latency.py [--frames N] [--rate HZ]
Writes the 'servo_latency' section of BENCHMARKS.md. Targets: median <= 5 ms, p99 <= 20 ms.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.report import write_section


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--frames', type=int, default=1000)
    parser.add_argument('--rate', type=float, default=50.0)
    parser.add_argument('--no-write', action='store_true', help='print only, do not update BENCHMARKS.md')
    args = parser.parse_args()

    import os

    import rclpy
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState, PointCloud2
    from std_msgs.msg import Float64MultiArray
    from std_srvs.srv import Trigger

    from projective_servo.launching import NodeProcess
    from projective_servo.nodes.conversions import features_to_msg, stamp_to_sec
    from projective_servo.testing import DomainLease, ros_environment, spin_until
    from sim_bridge.testing.truth import true_model
    from sim_bridge.world import StereoArmWorld

    world = StereoArmWorld(render=False)
    rng = np.random.default_rng(0)
    model = true_model(world, rng)
    q_start, q_goal = world.task('bent_paper')
    tmp = Path(tempfile.mkdtemp(prefix='bench_servo_'))
    model_path = model.save(tmp / 'MODEL.yaml')

    with DomainLease() as domain:
        env = ros_environment(domain, tmp / 'roslog')
        os.environ.update(env)
        servo = NodeProcess('projective_servo.nodes.servo_node', '--ros-args',
                            '-p', f'model_path:={model_path}', '-p', 'stall_frames:=0', '-p', 'input_timeout:=0.5',
                            '-p', 'velocity_limits:=[1000.0]', env=env, log_path=tmp / 'servo.log')
        context = Context()
        rclpy.init(context=context, domain_id=domain)
        node = Node('servo_latency_bench', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        latencies, in_node, round_trips, states = [], [], [], []
        pending = {}
        try:
            features_pub = node.create_publisher(PointCloud2, '/stereo/features', 10)
            joints_pub = node.create_publisher(JointState, '/joint_states', 10)

            def on_status(msg):
                values = {kv.key: kv.value for kv in msg.values}
                states.append(values['state'])
                if values['state'] == 'running' and values['stamp_latency_ms'] != 'nan':
                    latencies.append(float(values['stamp_latency_ms']))
                if values['state'] == 'running' and values['latency_ms'] != 'nan':
                    in_node.append(float(values['latency_ms']))

            def on_command(msg):
                now = time.time()
                if pending:
                    stamp = pending.pop('stamp')
                    round_trips.append((now - stamp) * 1e3)

            node.create_subscription(DiagnosticStatus, '/servo/status', on_status, 100)
            node.create_subscription(Float64MultiArray, '/joint_velocity_controller/commands', on_command, 100)
            capture = node.create_client(Trigger, '/servo/capture_goal')
            start = node.create_client(Trigger, '/servo/start')
            assert spin_until(executor, lambda: features_pub.get_subscription_count() > 0 and
                              capture.service_is_ready() and start.service_is_ready(), 30.0), \
                f'servo did not come up:\n{servo.output()}'

            def publish_frame():
                js = JointState()
                js.name = list(world.joint_names)[::-1]
                js.position = world.joint_positions()[::-1].tolist()
                joints_pub.publish(js)
                msg = features_to_msg(world.ideal_features(0.5, rng))
                msg.header.stamp = node.get_clock().now().to_msg()
                pending['stamp'] = stamp_to_sec(msg.header.stamp)
                features_pub.publish(msg)

            def spin_for(seconds):
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    executor.spin_once(timeout_sec=max(0.0, min(0.005, end - time.monotonic())))

            period = 1.0 / args.rate
            world.set_joint_positions(q_goal)
            future = capture.call_async(Trigger.Request())
            while not future.done():
                publish_frame()
                spin_for(period)
            assert future.result().success, future.result().message
            world.set_joint_positions(q_start)
            for _ in range(3):
                publish_frame()
                spin_for(period)
            future = start.call_async(Trigger.Request())
            assert spin_until(executor, future.done, 5.0) and future.result().success, future.result()
            latencies.clear()
            in_node.clear()
            round_trips.clear()
            for _ in range(args.frames + 20):
                publish_frame()
                spin_for(period)
            spin_for(0.2)
        finally:
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown(context=context)
            servo.stop()
    # the pure controller update alone, in this process, for the breakdown
    from projective_servo.servo import ServoConfig, ServoController, average_frames
    world.set_joint_positions(q_goal)
    goal = average_frames([world.ideal_features(0.5, rng) for _ in range(10)])
    world.set_joint_positions(q_start)
    ctl = ServoController(ServoConfig(joints=tuple(world.joint_names), stall_frames=0), model)
    ctl.set_goal(goal, q_goal)
    ctl.start()
    frames = [world.ideal_features(0.5, rng) for _ in range(50)]
    q = world.joint_positions()
    steps = []
    for k in range(2000):
        t0 = time.perf_counter()
        ctl.step(frames[k % 50], q, 0.0)
        steps.append((time.perf_counter() - t0) * 1e3)
    world.close()
    lat = np.array(latencies[20:])
    rt = np.array(round_trips[20:])
    rp = np.array(in_node[20:])
    if len(lat) < args.frames // 2:
        raise SystemExit(f'only {len(lat)} running updates measured (states {sorted(set(states))})')
    rows = ['| figure | frames | median (ms) | p90 (ms) | p99 (ms) | max (ms) |',
            '| --- | --- | --- | --- | --- | --- |']
    for name, xs in (('stamp -> publish (inside the node)', lat), ('received -> publish (inside the node)', rp),
                     ('stamp -> command received', rt),
                     ('ServoController.step alone (in-process)', np.array(steps[100:]))):
        rows.append(f'| {name} | {len(xs)} | {np.median(xs):.2f} | {np.percentile(xs, 90):.2f} | '
                    f'{np.percentile(xs, 99):.2f} | {xs.max():.2f} |')
    med, p99 = np.median(lat), np.percentile(lat, 99)
    met = med <= 5.0 and p99 <= 20.0
    body = (f'servo_node in its own process (7 markers, 6 joints, exact model of the PUMA scene, safety layer on), '
            f'fed ideal feature frames + joint states at {args.rate:g} Hz from a second process; every frame one '
            f'control update (robot held still).\n\n' + '\n'.join(rows) +
            f'\n\nTarget: median <= 5 ms, p99 <= 20 ms (stamp -> publish). Measured: median {med:.2f} ms, '
            f'p99 {p99:.2f} ms ({"met" if met else "NOT met"}).')
    print(body)
    if not args.no_write:
        write_section('servo_latency', 'Servo: image stamp to command publish (issue 6)', body,
                      command='python benchmarks/bench_servo_latency.py')


if __name__ == '__main__':
    main()
