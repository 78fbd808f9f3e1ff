"""The study at scale: random tasks on every shipped scene, the paper's noise protocol, workers and wall time.

Usage: python benchmarks/bench_study.py [--random 200] [--seeds 5] [--scenes scene_puma ...] [--order random ...]

Writes the 'study' section of BENCHMARKS.md, part by part (a part that finishes is kept if a later one is
cut short):

1. ``--random`` random tasks per shipped scene at sigma 0.5 px, every marker of the scene, noise in the
   loop: success rate, iterations and final error/bound per method and scene (sim_bridge/study);
2. noise in the acquisition only (``--noise acquisition``) on the paper-like task ``bent_paper``: median
   |dq| per joint after exactly 20 iterations beside the paper's table, for the paper's protocol (7
   views) and the multi-angle one, on 3 and 7 markers, at the default gain and at a gain that reaches
   the goal within 20 iterations;
3. the same small study with ``--jobs 1`` and ``--jobs 2``: the wall-time ratio and whether the records
   agree;
4. the wall time of the default study (``projective-servo reproduce`` without arguments).
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time

from benchmarks.report import write_section
from sim_bridge.study import Case, StudySettings, StudyTask, method_names, run_cases
from sim_bridge.study.report import dq20_rows, dq20_table, success_rows, success_table
from sim_bridge.study.tasks import random_tasks, shipped_scenes
from sim_bridge.world import StereoArmWorld

TITLE = 'The study at scale: random tasks per scene, the paper\'s noise protocol, workers'
METHODS_NOTE = (
    'Methods (one loop, one goal, one noise stream; only the image Jacobian differs): `calibrated` = the true '
    'cameras and kinematics; `broyden` = the plain uncalibrated baseline (exploratory motions, then rank-one '
    'Broyden updates, Jagersand & Nelson 1996); `broyden-rls` = the strongest uncalibrated baseline implemented: '
    'exponentially weighted recursive-least-squares Broyden (Hosoda & Asada 1994; Piepmeier et al. 2004) with a '
    'trust region on the joint step (Jagersand et al. 1997); `projective-paper` / `projective-multi` = the '
    'projective servo with the model learned from the paper\'s 7 views / the 25 multi-angle views. Success = '
    'converged with every joint within 5 per-frame Cramer-Rao bounds of the goal (for a 7-joint arm: the part of '
    'the joint error the images see).')


def _same(a, b) -> bool:
    """Records equal, floats within 1e-6 relative (the calibration's own reproducibility)."""
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float):
        return a == b or abs(a - b) <= 1e-6 * max(abs(a), abs(b)) + 1e-9 or (a != a and b != b)
    return a == b


def random_part(args, settings, publish) -> str:
    """One scene after the other, the table published after each (a cut run keeps the scenes done)."""
    results, sizes, seconds = [], [], 0.0
    text = ''
    scenes = [s for s in shipped_scenes() if not args.scenes or s.stem in args.scenes]
    scenes.sort(key=lambda s: args.scenes.index(s.stem) if args.scenes else 0)
    for scene in scenes:
        with StereoArmWorld(scene, render=False) as world:
            tasks = random_tasks(world, args.random, 0, settings)
            markers = world.n_markers
        sizes.append(f'{world.scene.name} ({len(tasks)} tasks, {markers} markers)')
        cases = [Case(str(scene), t, 0.5, markers, seed, 'loop', method_names(), settings)
                 for t in tasks for seed in range(args.random_seeds)]
        t0 = time.perf_counter()
        results += run_cases(cases, jobs=args.jobs)
        seconds += time.perf_counter() - t0
        text = (f'### {args.random} random tasks per shipped scene, sigma 0.5 px, every marker, noise in the loop\n\n'
                f'Scenes: {", ".join(sizes)}; {args.random_seeds} seed(s) per task; {len(results)} runs in '
                f'{seconds:.0f} s with {args.jobs or "all"} jobs.\n\n'
                + success_table(success_rows(results, by=('scene',)), by=('scene',)))
        publish(text)
    return text


def acquisition_part(args) -> str:
    from projective_servo.resources import config_file
    scene = str(config_file('scene_puma.yaml'))
    with StereoArmWorld(scene, render=False) as world:
        task = StudyTask.named(world, 'bent_paper')
    parts = []
    methods = ('calibrated', 'projective-paper', 'projective-multi')
    cases = [Case(scene, task, sigma, m, seed, 'acquisition', methods, StudySettings(gain=gain))
             for gain in args.acq_gains for sigma in (0.5, 0.1) for m in (3, 7) for seed in range(args.seeds)]
    everything = run_cases(cases, jobs=args.jobs)         # the gains share the learned models
    per_gain = len(everything) // len(args.acq_gains)
    for k, gain in enumerate(args.acq_gains):
        results = everything[k * per_gain:(k + 1) * per_gain]
        it = sorted(r.iterations for r in results if r.converged)
        rows = dq20_rows(results)
        spread = {m: max(max(r['dq20_deg']) for r in rows if r['method'] == m) for m in methods}
        parts.append(f'### Noise in the acquisition only, `bent_paper`, gain {gain:g}/s ({gain * 0.05:g} per '
                     f'frame), {args.seeds} seeds\n\nMedian iterations to converge (0.05 px): '
                     f'{it[len(it) // 2] if it else "-"}. Largest median |dq| after 20 iterations over joints, '
                     f'noise levels and marker counts: '
                     + ', '.join(f'{m} {v:.4f} deg' for m, v in spread.items()) + '.\n\n' + dq20_table(rows))
    parts.append('With exact servo images and an exact goal image, the servo\'s fixed point is the goal itself '
                 'whatever the Jacobian: the learned model only shapes the path. So |dq| after 20 iterations '
                 'measures how far the (nearly exponential) decay has got, the same for the exact and the learned '
                 'Jacobians, and falls to the convergence tolerance once the gain brings the servo there within 20 '
                 'iterations. The paper\'s nonzero figures at 0.1 px therefore need noise in the servo frames '
                 'too (the `loop` protocol, whose final errors are those of the reproduction study above).\n')
    return '\n'.join(parts)


def ratio_part(args, settings) -> str:
    from projective_servo.resources import config_file
    scene = str(config_file('scene_puma.yaml'))
    with StereoArmWorld(scene, render=False) as world:
        tasks = [StudyTask.named(world, 'bent_paper')] + random_tasks(world, args.ratio_random, 1, settings)
    cases = [Case(scene, t, 0.5, m, seed, 'loop', method_names(), settings)
             for t in tasks for m in (3, 7) for seed in range(2)]
    times, records = {}, {}
    for jobs in (1, 2):
        t0 = time.perf_counter()
        records[jobs] = [r.record() for r in run_cases(cases, jobs=jobs, progress=False)]
        times[jobs] = time.perf_counter() - t0
    exact = sum(a == b for a, b in zip(records[1], records[2]))
    close = sum(_same(a, b) for a, b in zip(records[1], records[2]))
    return (f'### `--jobs 2` against `--jobs 1`\n\nThe same {len(cases)} cases ({len(records[1])} runs: `bent_paper` '
            f'and {args.ratio_random} random PUMA tasks, sigma 0.5 px, 3 and 7 markers, 2 seeds, every method): '
            f'--jobs 1 {times[1]:.0f} s, --jobs 2 {times[2]:.0f} s, ratio {times[1] / times[2]:.2f} (the machine is '
            f'shared: other processes used the same 2 cores). Records: {exact} of {len(records[1])} bit-identical, '
            f'{close} equal with floats to 1e-6 relative (calibrate() itself is reproducible only to about 1e-6 '
            f'of its parameters).\n')


def default_part() -> str:
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, '-m', 'projective_servo.cli', 'reproduce', '--quiet', '--out', out],
                              capture_output=True, text=True)
        seconds = time.perf_counter() - t0
    summary = done.stdout.strip().splitlines()[:1]
    return (f'### The default study\n\n`projective-servo reproduce` (every shipped scene, its named and hard tasks, '
            f'10 random tasks, sigma 0.5 and 0.1 px, 3 and 7 markers, 3 seeds, every method, all cores): '
            f'{seconds / 60:.1f} min wall time, exit code {done.returncode}; {" ".join(summary)}\n')


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--random', type=int, default=200, help='random tasks per scene (part 1)')
    parser.add_argument('--random-seeds', type=int, default=1, help='noise seeds per random task (part 1)')
    parser.add_argument('--seeds', type=int, default=5, help='seeds of the acquisition-noise table (part 2)')
    parser.add_argument('--acq-gains', type=float, nargs='+', default=[4.0, 10.0])
    parser.add_argument('--ratio-random', type=int, default=4, help='random tasks of the --jobs study (part 3)')
    parser.add_argument('--jobs', type=int, default=None)
    parser.add_argument('--scenes', nargs='*', default=None,
                        help='scene file stems of part 1, in this order (default: every shipped scene)')
    parser.add_argument('--order', nargs='+', default=['acquisition', 'ratio', 'random', 'default'],
                        choices=('random', 'acquisition', 'ratio', 'default'), help='the parts to run, in order')
    args = parser.parse_args()
    settings = StudySettings()
    command = 'python benchmarks/bench_study.py ' + ' '.join(sys.argv[1:])
    parts = [METHODS_NOTE + '\n']
    t0 = time.perf_counter()

    def publish(text=None):
        body = '\n'.join(parts + ([text] if text else [])) + f'\nBenchmark wall time so far {time.perf_counter() - t0:.0f} s.'
        write_section('study', TITLE, body, command=command)

    steps = {'acquisition': lambda: acquisition_part(args), 'ratio': lambda: ratio_part(args, settings),
             'random': lambda: random_part(args, settings, publish), 'default': default_part}
    for name in args.order:
        parts.append(steps[name]())
        publish()
        print(parts[-1], flush=True)


if __name__ == '__main__':
    main()
