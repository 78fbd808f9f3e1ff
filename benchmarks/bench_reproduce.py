"""The paper's reproduction study over seeds: projective servo vs calibrated IBVS vs Broyden.

Usage: python benchmarks/bench_reproduce.py [--seeds N] [--tasks bent_paper bent_depth]
Writes the 'reproduce' section of BENCHMARKS.md: per task, method, noise level and number of servo
markers, the median final joint error per joint against the per-frame Cramer-Rao bound, the median
iterations to converge and the success rate (sim_bridge/study/). The same table (with decay
plots) comes from ``projective-servo reproduce``.
"""
from __future__ import annotations

import argparse
import sys
import time

from benchmarks.report import write_section
from sim_bridge.study import (
    StudySettings,
    findings,
    markdown_table,
    run_study,
    summarize,
)
from sim_bridge.world import StereoArmWorld


def _calibration_lines(results):
    seen, lines = {}, []
    for r in results:
        if r.method.startswith('projective-') and 'calibration_rms_px' in r.info:
            seen.setdefault((r.method, r.sigma), []).append(r.info)
    for (method, sigma), infos in seen.items():
        rms = sorted(i['calibration_rms_px'] for i in infos)
        sec = sorted(i['seconds'] for i in infos)
        lines.append(f'- {method}, sigma {sigma:g}: {infos[0]["views"]} views, calibration RMS median '
                     f'{rms[len(rms) // 2]:.3f} px, {sec[len(sec) // 2]:.1f} s median')
    return lines


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--seeds', type=int, default=10)
    parser.add_argument('--tasks', nargs='+', default=['bent_paper', 'bent_depth'])
    parser.add_argument('--sigma', type=float, nargs='+', default=[0.5, 0.1])
    parser.add_argument('--markers', type=int, nargs='+', default=[3, 7])
    parser.add_argument('--far-zero-task', default='home',
                        help='zero reference of the robustness runs (far from the tasks; "" = none)')
    parser.add_argument('--far-seeds', type=int, default=5)
    parser.add_argument('--gains', type=float, nargs='*', default=[8.0],
                        help='further servo gains (1/s) for a speed-accuracy table on the first task')
    args = parser.parse_args()
    settings = StudySettings()
    parts = []
    t0 = time.perf_counter()
    with StereoArmWorld(render=False) as world:
        models: dict = {}
        for task in args.tasks:
            results = run_study(seeds=tuple(range(args.seeds)), sigmas=tuple(args.sigma), markers=tuple(args.markers),
                                task=task, settings=settings, world=world, models=models,
                                log=lambda line: print(line, flush=True))
            q0, q1 = world.task(task)
            parts.append(f'### Task `{task}` (start {[round(float(v)) for v in q0 * 57.29578]} deg, goal '
                         f'{[round(float(v)) for v in q1 * 57.29578]} deg), {args.seeds} seeds\n')
            rows = summarize(results)
            parts.append(markdown_table(rows, settings))
            parts.append('\n'.join(line for line in findings(rows) if line.startswith("- The paper's")) + '\n')
            if task == args.tasks[0]:
                parts.append('Calibrations (zero reference `bent_home`, shared by the tasks):\n')
                parts.append('\n'.join(_calibration_lines(results)) + '\n')
        if args.far_zero_task:
            far = StudySettings(zero_task=args.far_zero_task)
            results, far_models = [], {}
            for task in args.tasks:
                results += run_study(seeds=tuple(range(args.far_seeds)), sigmas=(0.5,), markers=tuple(args.markers),
                                     task=task, methods=('calibrated', 'projective-paper', 'projective-multi'),
                                     settings=far, world=world, models=far_models,
                                     log=lambda line: print(line, flush=True))
            z = world.task(args.far_zero_task)[0]
            parts.append(f'### Robustness: zero reference far from the tasks (`{args.far_zero_task}`, '
                         f'{[round(float(v)) for v in z * 57.29578]} deg: the stretched elbow, 45-65 deg from the '
                         f'tasks\' joint 3), sigma 0.5 px, {args.far_seeds} seeds, tasks {args.tasks} pooled\n')
            parts.append(markdown_table(summarize(results), far))
        for gain in args.gains:
            fast = StudySettings(gain=gain)
            results = run_study(seeds=tuple(range(args.seeds)), sigmas=tuple(args.sigma), markers=tuple(args.markers),
                                task=args.tasks[0], methods=('calibrated', 'projective-paper'), settings=fast,
                                world=world, models=models, log=lambda line: print(line, flush=True))
            parts.append(f'### Speed against accuracy: gain {gain:g}/s ({gain * 0.05:.2f} per frame) instead of '
                         f'{settings.gain:g}/s, task `{args.tasks[0]}`, {args.seeds} seeds\n')
            parts.append(markdown_table(summarize(results), fast))
    seconds = time.perf_counter() - t0
    body = ('Each run: acquisition on the protocol with ideal features (the projective methods), '
            'calibration, goal taught by showing (10 frames averaged), servo from the start with '
            '`ServoController` (gain 4/s at 20 frames/s); the methods share the loop, the goal and the '
            'noise stream and differ only in the image Jacobian: `calibrated` = ground-truth cameras and '
            'kinematics, `broyden` = exploratory motions + rank-one updates (Jagersand & Nelson 1996), '
            '`projective-paper` / `projective-multi` = the model learned from the paper\'s 7 views / 25 '
            'multi-angle views. Medians over seeds; the paper\'s row gives its final errors (3 markers, '
            'its own scene and task, so compare orders of magnitude, not joint by joint; '
            'see doc/servo_accuracy.md).\n\n'
            + '\n'.join(parts) + f'\nTotal wall time {seconds:.0f} s.')
    write_section('reproduce', 'Reproduction study: projective servo vs calibrated IBVS vs Broyden', body,
                  command='python benchmarks/bench_reproduce.py ' + ' '.join(sys.argv[1:]))
    print(body)


if __name__ == '__main__':
    main()
