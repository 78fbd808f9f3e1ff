"""Time the feature tracker on 768 x 576 stereo pairs rendered by the simulator; measure its accuracy.

Renders every task of config/scene_puma.yaml along a smooth joint-space path (start -> goal),
then, per pair, times ``StereoTracker.update`` (the deployed config/tracker_node.yaml settings):
the first pair is a full-frame acquisition, every later one is ROI tracking. Also times the node's
per-pair work (image decoding, tracking, features message) and compares the 'binary' and 'soft'
centroids with the analytic projections of the marker centres (ground truth, evaluation only).

Usage: python benchmarks/bench_tracker.py [--frames N] [--passes K]
Writes the 'tracker' section of BENCHMARKS.md.
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import yaml

from benchmarks.report import write_section
from projective_servo.nodes.conversions import (
    features_to_msg,
    image_from_msg,
    image_to_msg,
    sec_to_stamp,
)
from projective_servo.resources import config_file
from projective_servo.tracking import StereoTracker, tracker_from_parameters
from sim_bridge.world import StereoArmWorld


def render_tasks(world, frames):
    out = []
    for task in world.scene.task_names:
        q0, q1 = world.task(task)
        s = np.linspace(0.0, 1.0, frames)
        s = 3 * s ** 2 - 2 * s ** 3
        seq = []
        for q in q0 + (q1 - q0) * s[:, None]:
            world.set_joint_positions(q)
            left, right = world.render()
            tl, tr = world.true_projections()
            seq.append((left, right, tl, tr))
        out.append((task, seq))
    return out


def accuracy(tasks, make):
    errors, swaps, reported, total = [], 0, 0, 0
    for _, seq in tasks:
        trk = make()
        for left, right, tl, tr in seq:
            f = trk.update(left, right)
            for got, true in ((f.left, tl), (f.right, tr)):
                e = np.linalg.norm(got - true, axis=1)
                d = np.linalg.norm(got[:, None] - true[None], axis=2)
                d[np.isnan(d)] = np.inf
                swaps += int((np.isfinite(e) & (np.argmin(d, axis=1) != np.arange(len(e)))).sum())
                errors.append(e[np.isfinite(e)])
                reported += int(np.isfinite(e).sum())
                total += len(e)
    e = np.concatenate(errors)
    return np.median(e), np.percentile(e, 99), e.max(), swaps, reported, total


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--frames', type=int, default=40, help='frames per task')
    parser.add_argument('--passes', type=int, default=5, help='timing passes over the rendered frames')
    args = parser.parse_args()
    params = yaml.safe_load(config_file('tracker_node.yaml').read_text())['feature_tracker']['ros__parameters']
    with StereoArmWorld() as world:
        tasks = render_tasks(world, args.frames)
    acquire, track, node = [], [], []
    for _ in range(args.passes):
        for _, seq in tasks:
            trk = tracker_from_parameters(params)
            for k, (left, right, _, _) in enumerate(seq):
                t0 = time.perf_counter()
                trk.update(left, right)
                (acquire if k == 0 else track).append(time.perf_counter() - t0)
            # the node's per-pair work: decode both images, track, build the features message
            trk = tracker_from_parameters(params)
            msgs = [(image_to_msg(left, sec_to_stamp(k * 0.05), 'left'),
                     image_to_msg(right, sec_to_stamp(k * 0.05), 'right'))
                    for k, (left, right, _, _) in enumerate(seq)]
            for k, (ml, mr) in enumerate(msgs):
                t0 = time.perf_counter()
                f = trk.update(image_from_msg(ml), image_from_msg(mr), k * 0.05)
                features_to_msg(f, 'stereo', ml.header.stamp)
                if k:
                    node.append(time.perf_counter() - t0)
    ms = {name: np.array(v) * 1e3 for name, v in (('acquire', acquire), ('track', track), ('node', node))}
    rows = ['| step | median (ms) | p90 (ms) | max (ms) | samples |', '| --- | --- | --- | --- | --- |']
    labels = {'track': 'ROI tracking, `StereoTracker.update` (both images)',
              'node': 'node per pair: decode 2 Images + track + features message',
              'acquire': 'full-frame acquisition (first pair, 7 markers x 2 images)'}
    for name in ('track', 'node', 'acquire'):
        v = ms[name]
        rows.append(f'| {labels[name]} | {np.median(v):.2f} | {np.percentile(v, 90):.2f} | {v.max():.2f} | {len(v)} |')
    base = tracker_from_parameters(params)
    acc_rows = ['| centroid | median error (px) | p99 (px) | max (px) | identity swaps | reported |',
                '| --- | --- | --- | --- | --- | --- |']
    for centroid in ('binary', 'soft'):
        cfg = dataclasses.replace(base.config, centroid=centroid)
        med, p99, mx, swaps, rep, tot = accuracy(tasks, lambda cfg=cfg: StereoTracker(base.markers, cfg))
        acc_rows.append(f'| {centroid}{" (deployed)" if centroid == base.config.centroid else ""} | {med:.3f} | '
                        f'{p99:.3f} | {mx:.3f} | {swaps} | {rep}/{tot} ({100 * rep / tot:.1f} %) |')
    med_track = float(np.median(ms['track']))
    body = (f'Stereo pairs of 768 x 576 rendered by `sim_bridge` (TinyRenderer) along a smooth path from start to '
            f'goal of each of the {len(tasks)} tasks of `config/scene_puma.yaml`, {args.frames} pairs per task, '
            f'{args.passes} timing passes; tracker settings from `config/tracker_node.yaml`. One process.\n\n'
            + '\n'.join(rows) +
            f'\n\nTarget: <= 5 ms median per stereo pair with ROI tracking. Measured median: {med_track:.2f} ms '
            f'({"met" if med_track <= 5 else "NOT met"}).\n\n'
            'Accuracy against the analytic projection of the marker centres (`world.true_projections()`), '
            'over every reported marker image of the same frames (markers partly hidden, e.g. behind '
            'another marker or the gripper, are not reported by design):\n\n' + '\n'.join(acc_rows))
    write_section('tracker', 'Feature tracker: detection on a 768 x 576 stereo pair (issue 4)', body,
                  command='python benchmarks/bench_tracker.py')
    print(body)


if __name__ == '__main__':
    main()
