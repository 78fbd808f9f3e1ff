"""Recorder throughput: two 768 x 576 rgb8 image streams at 30 Hz plus the small topics.

A publisher (this process) sends, for ``--seconds``, the demo's traffic: /stereo/left/image_raw and
/stereo/right/image_raw (sensor_msgs/Image rgb8, 768 x 576, one stamp per pair, reliable depth 5
like the simulator), /stereo/features (PointCloud2, 7 markers), /joint_states and /clock at the
frame rate, and /joint_velocity_controller/commands at the frame rate. The frames are synthetic
renders (smooth shaded background, a moving arm-like polygon and seven coloured markers), so
that zstd sees image statistics like the simulator's. The recorder runs as its own process
(``python -m projective_servo.nodes.recorder_node``), exactly as deployed.

Reported: recorder CPU (user + system time of its process over the run, in % of one core),
drops counted by the recorder's queue, messages published vs recorded per topic (losses before
the queue would show there), bag size and compression ratio. Writes the 'recorder' section of
BENCHMARKS.md.

    python benchmarks/bench_recorder.py [--seconds 20] [--rate 30]
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from benchmarks.report import write_section
from projective_servo.testing import DomainLease, ros_environment

W, H = 768, 576
TOPICS = ['/stereo/left/image_raw', '/stereo/right/image_raw', '/stereo/features', '/joint_states',
          '/clock', '/joint_velocity_controller/commands']


def synthetic_frames(n: int, rng: np.random.Generator, shift: int = 0) -> list[bytes]:
    """n rgb8 frames: shaded background, a grey arm polygon moving, 7 coloured disc markers."""
    yy, xx = np.mgrid[0:H, 0:W]
    base = np.stack([60 + 40 * yy / H, 70 + 30 * xx / W, 80 + 20 * (xx + yy) / (W + H)], axis=2)
    colours = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 0], [255, 0, 255],
                        [0, 255, 255], [255, 128, 0]], float)
    frames = []
    for k in range(n):
        img = base + rng.normal(0, 1.5, base.shape)  # sensor-like noise, as a renderer's shading
        cx, cy = 300 + 80 * np.cos(0.1 * k) + shift, 280 + 60 * np.sin(0.1 * k)
        arm = (np.abs(xx - cx) < 40) & (yy > cy) & (yy < cy + 200)
        img[arm] = (150, 150, 155)
        for j, c in enumerate(colours):
            mx, my = cx + 30 * np.cos(j), cy + 30 * np.sin(j)
            img[(xx - mx) ** 2 + (yy - my) ** 2 < 64] = c
        frames.append(np.clip(img, 0, 255).astype(np.uint8).tobytes())
    return frames


def cpu_seconds(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=20.0)
    ap.add_argument('--rate', type=float, default=30.0)
    args = ap.parse_args()

    with DomainLease() as domain, tempfile.TemporaryDirectory() as tmp:
        env = ros_environment(domain, Path(tmp) / 'log')
        os.environ.update(env)
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import Image, JointState
        from std_msgs.msg import Float64MultiArray

        from projective_servo.bag import BagReader
        from projective_servo.features import StereoFeatures
        from projective_servo.nodes.conversions import features_to_msg, sec_to_stamp

        rng = np.random.default_rng(0)
        left, right = synthetic_frames(30, rng), synthetic_frames(30, rng, shift=-40)
        bag = Path(tmp) / 'bench_bag'
        rclpy.init(domain_id=domain)
        node = Node('bench_recorder_traffic')
        frame_qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
        pubs = {'/stereo/left/image_raw': node.create_publisher(Image, '/stereo/left/image_raw', frame_qos),
                '/stereo/right/image_raw': node.create_publisher(Image, '/stereo/right/image_raw', frame_qos),
                '/stereo/features': node.create_publisher(type(features_to_msg(StereoFeatures(
                    0.0, np.arange(1), np.zeros((1, 2)), np.zeros((1, 2))))), '/stereo/features', frame_qos),
                '/joint_states': node.create_publisher(JointState, '/joint_states', 10),
                '/clock': node.create_publisher(Clock, '/clock', 10),
                '/joint_velocity_controller/commands': node.create_publisher(
                    Float64MultiArray, '/joint_velocity_controller/commands', 10)}
        status = []
        node.create_subscription(DiagnosticStatus, '/bag_recorder/status', status.append, 10)
        recorder = subprocess.Popen(
            [sys.executable, '-m', 'projective_servo.nodes.recorder_node', '--ros-args', '-p',
             f'output:={bag}', '-p', 'topics:=[' + ','.join(TOPICS) + ']', '-p', 'status_period:=0.5'],
            env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            start_new_session=True)
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        spin = threading.Event()

        def spin_status():
            while not spin.is_set():
                ex.spin_once(timeout_sec=0.05)

        spinner = threading.Thread(target=spin_status, daemon=True)
        spinner.start()
        deadline = time.monotonic() + 60
        while any(p.get_subscription_count() == 0 for p in pubs.values()):
            if time.monotonic() > deadline:
                raise SystemExit('recorder never subscribed to every topic')
            time.sleep(0.05)
        sent = dict.fromkeys(TOPICS, 0)
        features = StereoFeatures(0.0, np.arange(7), rng.uniform(0, 700, (7, 2)), rng.uniform(0, 700, (7, 2)))
        period = 1.0 / args.rate
        cpu0, wall0 = cpu_seconds(recorder.pid), time.monotonic()
        k, late = 0, 0
        while time.monotonic() - wall0 < args.seconds:
            target = wall0 + k * period
            now = time.monotonic()
            if now < target:
                time.sleep(target - now)
            elif now - target > period:
                late += 1
            stamp = sec_to_stamp(100.0 + k * period)
            for topic, frames in (('/stereo/left/image_raw', left), ('/stereo/right/image_raw', right)):
                img = Image(height=H, width=W, encoding='rgb8', step=3 * W)
                img.header.stamp, img.header.frame_id = stamp, topic.split('/')[2]
                img.data = frames[k % len(frames)]
                pubs[topic].publish(img)
            pubs['/stereo/features'].publish(features_to_msg(features, stamp=stamp))
            js = JointState(name=[f'joint{i}' for i in range(1, 7)], position=[0.01 * k] * 6, velocity=[0.1] * 6)
            js.header.stamp = stamp
            pubs['/joint_states'].publish(js)
            pubs['/clock'].publish(Clock(clock=stamp))
            pubs['/joint_velocity_controller/commands'].publish(Float64MultiArray(data=[0.01] * 6))
            for t in TOPICS:
                sent[t] += 1
            k += 1
        time.sleep(1.5)  # let the queue drain
        cpu1, wall1 = cpu_seconds(recorder.pid), time.monotonic()
        final = {kv.key: kv.value for kv in status[-1].values} if status else {}
        recorder.send_signal(signal.SIGTERM)
        out, _ = recorder.communicate(timeout=60)
        spin.set()
        spinner.join(2)
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()

        info = BagReader(bag).info
        recorded = {t: info.topics[t].message_count if t in info.topics else 0 for t in TOPICS}
        size = sum(f.stat().st_size for f in info.files)
        payload = sum(int(final.get(f'{t}/bytes', 0)) for t in TOPICS)
        drops = int(final.get('drops', -1))
        cpu_pct = 100.0 * (cpu1 - cpu0) / (wall1 - wall0)
        rows = '\n'.join(f'| {t} | {sent[t]} | {recorded[t]} | {final.get(f"{t}/drops", "?")} |' for t in TOPICS)
        lost = sum(sent[t] - recorded[t] for t in TOPICS)
        body = f"""Recorder process (`recorder_node`, zstd chunks of 768 KiB) against {args.seconds:.0f} s of the demo's
traffic at {args.rate:.0f} Hz: two 768 x 576 rgb8 image streams ({2 * 3 * W * H * args.rate / 1e6:.1f} MB/s raw)
plus features, joint states, clock and velocity commands, published from another process.

| topic | published | recorded | queue drops |
|---|---|---|---|
{rows}

- recorder CPU: **{cpu_pct:.0f} % of one core** (user + system over the run; the machine has {os.cpu_count()} cores)
- queue drops: **{drops}**; messages published but not recorded: **{lost}**; publisher frames late: {late}
- payload {payload / 1e6:.0f} MB -> bag {size / 1e6:.0f} MB on disk (ratio {payload / max(size, 1):.1f}), {info.chunk_count} chunks
- bag finished by SIGTERM: {'yes' if info.complete else 'NO'}

Target: zero drops at 2 x 768 x 576 rgb8 at 30 Hz. {'Met' if drops == 0 and lost == 0 else 'NOT met'}.
"""
        print(body)
        if recorder.returncode != 0:
            print(out)
        write_section('recorder', 'Recorder: two rgb8 image streams at 30 Hz (issue 7)', body)
    return 0


if __name__ == '__main__':
    sys.exit(main())
