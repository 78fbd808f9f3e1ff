"""Simulator throughput: rendering and publishing 768 x 576 stereo pairs per wall-clock second.

Measures (medians over many frames, this machine), for the PUMA and the KUKA scenes:
  * world.render() alone, serial and with the parallel right-camera helper, the arm moving; and with the
    arm standing still (the images kept from the last render of the same state, sim_bridge.rendering);
  * the node's whole frame (step + render + image messages + publishing clock, joint states,
    ground truth and both images) with a subscriber in another process receiving the images.
Writes the 'sim' section of BENCHMARKS.md.

    python benchmarks/bench_sim.py [--frames 100]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from projective_servo.resources import config_file

_SUBSCRIBER = r'''
import sys, time, rclpy
from rclpy.node import Node
from sensor_msgs.msg import Image
rclpy.init()
node = Node('bench_image_sink')
count = [0]
node.create_subscription(Image, '/stereo/left/image_raw', lambda m: count.__setitem__(0, count[0] + 1), 5)
node.create_subscription(Image, '/stereo/right/image_raw', lambda m: None, 5)
import signal
signal.signal(signal.SIGTERM, lambda *a: (print(count[0], flush=True), sys.exit(0)))
end = time.monotonic() + float(sys.argv[1])
try:
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
except Exception:
    pass
print(count[0], flush=True)
'''


SCENES = (('PUMA', 'scene_puma.yaml'), ('KUKA iiwa', 'scene_kuka.yaml'))


def _world_render(scene: str, parallel: bool, frames: int, still: bool = False) -> list:
    from sim_bridge.world import StereoArmWorld
    with StereoArmWorld(str(config_file(scene)), render=True, parallel=parallel) as world:
        start, goal = world.task(world.scene.tasks[0].name)
        world.set_joint_positions(start)
        if not still:
            world.command_velocity((goal - start) / (frames * world.frame_period))
        world.render()  # warm-up (the helper starts)
        times = []
        for _ in range(frames):
            world.step()
            t = time.perf_counter()
            world.render()
            times.append(time.perf_counter() - t)
    return times


def _node_frames(scene: str, frames: int) -> tuple[list, int]:
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from projective_servo.testing import DomainLease  # a ROS_DOMAIN_ID no test is using
    from sim_bridge.sim_node import StereoArmSimNode
    lease = DomainLease()
    domain = lease.__enter__()
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    sink = subprocess.Popen([sys.executable, '-c', _SUBSCRIBER, str(frames * 0.2 + 20)], env=env,
                            stdout=subprocess.PIPE, text=True)
    context = Context()
    rclpy.init(context=context, domain_id=domain)
    node = StereoArmSimNode(context=context, parameter_overrides=[Parameter('real_time_factor', value=0.0),
                                                                  Parameter('scene', value=str(config_file(scene)))])
    node.destroy_timer(node._timer)  # drive the frames by hand
    world = node.world
    start, goal = world.task(world.scene.tasks[0].name)
    world.command_velocity((goal - start) / ((frames + 2) * world.frame_period))   # moving: every frame rendered
    try:
        deadline = time.monotonic() + 15
        while node._pub_left.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)
        node.advance()
        times = []
        for _ in range(frames):
            t = time.perf_counter()
            node.advance()
            times.append(time.perf_counter() - t)
        time.sleep(1.0)  # let the sink take the last frames
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        sink.terminate()
        lease.__exit__(None, None, None)
    try:
        received = int((sink.communicate(timeout=10)[0] or '0').strip().splitlines()[-1])
    except (ValueError, IndexError, subprocess.TimeoutExpired):
        sink.kill()
        received = -1
    return times, received


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--frames', type=int, default=100)
    args = parser.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('FASTRTPS_DEFAULT_PROFILES_FILE', str(config_file('fastdds_profile.xml')))
    os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='bench_sim_log'))
    load_before = os.getloadavg()[0]
    lines = ['| scene | what | median ms | p90 ms | pairs per wall second (median) |', '|---|---|---|---|---|']
    received = []
    for name, scene in SCENES:
        node, got = _node_frames(scene, args.frames)
        received.append(f'{got} of {args.frames + 1} ({name})')
        rows = [('world.render(), serial (both cameras in one process)', _world_render(scene, False, args.frames)),
                ('world.render(), parallel (right camera in a helper process)',
                 _world_render(scene, True, args.frames)),
                ('world.render(), parallel, the arm standing still (images kept from the last render)',
                 _world_render(scene, True, args.frames, still=True)),
                ('node frame: step + render + publish (clock, joint states, ground truth, 2 images)', node)]
        for what, t in rows:
            t = np.asarray(t) * 1e3
            lines.append(f'| {name} | {what} | {np.median(t):.1f} | {np.percentile(t, 90):.1f} | '
                         f'{1e3 / np.median(t):.1f} |')
    load_after = os.getloadavg()[0]
    body = '\n'.join(lines) + (
        f'\n\n768 x 576 rgb8 pairs of config/scene_puma.yaml and config/scene_kuka.yaml (their first tasks, start '
        f'to goal), TinyRenderer, {args.frames} frames each; the node frames with the arm moving. A subscriber in '
        f'another process received {", ".join(received)} left images published in the node runs. Load average '
        f'(1 min) {load_before:.1f} before, {load_after:.1f} after, on 2 cores: the parallel helper only helps when '
        'a second core is free. Target: >= 20 pairs per wall second.')
    print(body)
    from benchmarks.report import write_section
    write_section('sim', 'Simulator: stereo pairs per second', body, command=f'python benchmarks/bench_sim.py --frames {args.frames}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
