"""How old the servo's inputs get between arrivals, idle and beside CPU-bound processes: the basis of
the default ``input_timeout`` of config/servo_node.yaml.

Starts sim_node (rendered images, real time) and tracker_node as processes with their YAML files,
and a listener node with ``use_sim_time`` (as the servo runs against the simulator) that records, for
/stereo/features and /joint_states, the gaps between arrivals on the node's clock (simulated time)
and on the wall clock: the largest age the servo's watchdog sees is the largest gap. Rows for 0 and
2 background processes spinning a CPU each (this machine has 2 cores).

Usage: python benchmarks/bench_input_ages.py [--seconds 30] [--loads 0,2]
Writes the 'input_ages' section of BENCHMARKS.md.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.report import write_section
from projective_servo import topics
from projective_servo.launching import Launcher, NodeSpec
from projective_servo.testing import DomainLease, ros_environment

BURNER = 'while True: pass'


def listen(seconds: float, env: dict) -> dict:
    """Arrival times of features and joint states (sim clock, wall clock) for ``seconds`` of wall time."""
    import os

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState, PointCloud2

    os.environ.update(env)
    rclpy.init()
    node = Node('input_ages', parameter_overrides=[Parameter('use_sim_time', value=True)])
    got: dict = {'features': [], 'joints': []}

    def stamp(key):
        def callback(_msg):
            got[key].append((node.get_clock().now().nanoseconds * 1e-9, time.monotonic()))
        return callback

    node.create_subscription(PointCloud2, topics.FEATURES, stamp('features'),
                             QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE))
    node.create_subscription(JointState, topics.JOINT_STATES, stamp('joints'), 10)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        deadline = time.monotonic() + 120.0          # the first frames (the simulator renders its scene first)
        while len(got['features']) < 5 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        got = {'features': [], 'joints': []}
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown()
    return got


def gaps(arrivals) -> tuple[np.ndarray, np.ndarray]:
    a = np.array(arrivals)
    if len(a) < 3:
        return np.array([np.nan]), np.array([np.nan])
    return np.diff(a[:, 0]), np.diff(a[:, 1])


def measure(load: int, seconds: float) -> dict:
    burners = [subprocess.Popen([sys.executable, '-c', BURNER]) for _ in range(load)]
    try:
        with DomainLease() as domain, tempfile.TemporaryDirectory() as tmp:
            env = ros_environment(domain, Path(tmp) / 'roslog')
            with Launcher(Path(tmp), env) as launcher:
                launcher.start(NodeSpec('sim_node', {}))
                launcher.start(NodeSpec('tracker_node', {'use_sim_time': True}))
                got = listen(seconds, env)
    finally:
        for p in burners:
            p.kill()
            p.wait()
    out = {'load': load}
    for key in ('features', 'joints'):
        sim, wall = gaps(got[key])
        out[key] = {'n': len(got[key]), 'sim_median': float(np.median(sim)), 'sim_max': float(np.max(sim)),
                    'wall_median': float(np.median(wall)), 'wall_max': float(np.max(wall)),
                    'wall_p99': float(np.percentile(wall, 99))}
    f = np.array(got['features'])
    out['real_time_factor'] = float((f[-1, 0] - f[0, 0]) / (f[-1, 1] - f[0, 1])) if len(f) > 2 else float('nan')
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--seconds', type=float, default=30.0)
    parser.add_argument('--loads', default='0,2')
    args = parser.parse_args()
    rows = ['| background CPU processes | input | arrivals | median gap, sim (s) | largest gap, sim (s) | '
            'median gap, wall (s) | p99 gap, wall (s) | largest gap, wall (s) | sim s per wall s |',
            '| --- | --- | --- | --- | --- | --- | --- | --- | --- |']
    for load in (int(x) for x in args.loads.split(',')):
        r = measure(load, args.seconds)
        print(r, flush=True)
        for key in ('features', 'joints'):
            g = r[key]
            rows.append(f'| {load} | /{"stereo/features" if key == "features" else "joint_states"} | {g["n"]} | '
                        f'{g["sim_median"]:.3f} | {g["sim_max"]:.3f} | {g["wall_median"]:.3f} | '
                        f'{g["wall_p99"]:.3f} | {g["wall_max"]:.3f} | {r["real_time_factor"]:.2f} |')
    body = (f'sim_node (rendered images, real time) and tracker_node as processes with their YAML files; a '
            f'listener with use_sim_time records {args.seconds:g} s of arrivals. The largest gap between '
            f'two arrivals is the largest input age the servo\'s watchdog sees (input ages are measured on the '
            f'node\'s clock: simulated time here).\n\n' + '\n'.join(rows))
    write_section('input_ages', 'Servo input ages, idle and under load (the default input_timeout)', body,
                  command='python benchmarks/bench_input_ages.py')
    print(body)


if __name__ == '__main__':
    main()
