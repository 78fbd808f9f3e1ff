"""The study at scale: random tasks on every shipped scene, the paper's noise protocol, workers and wall time.

Usage: python benchmarks/bench_study.py [--random 200] [--seeds 5] [--scenes scene_puma ...] [--order random ...]

Writes the 'study' section of BENCHMARKS.md part by part: a part run now replaces its earlier text, the parts
not run are kept as they were (each part names its own command), so the parts can be run apart (the success
rates at ``nice -n 19``, the timings under the machine-wide lock):

1. ``random``: ``--random`` random tasks per shipped scene at sigma 0.5 px, every marker of the scene, noise in
   the loop: success rate, iterations and final error/bound per method and scene, and why the failed runs failed
   (sim_bridge/study/diagnosis.py: joint-limit halts against the straight path's distance to the limits, local
   minima of the image error);
   ``untaught``: the same tasks with ``projective-model-untaught`` (the model law without the taught goal's
   joint values), to show what of ``projective-model``'s success those values give;
2. ``acquisition``: noise in the acquisition only (``--noise acquisition``) on the paper-like task
   ``bent_paper``: median |dq| per joint after exactly 20 iterations beside the paper's table, for the paper's
   protocol (7 views) and the multi-angle one, on 3 and 7 markers, at the default gain and at a gain that reaches
   the goal within 20 iterations;
3. ``default``: the default study (``projective-servo reproduce`` without arguments) with ``--jobs`` of
   ``--default-jobs`` (default 2 then 1): its wall time, and with two job counts their ratio and whether the
   records (results.json's runs without the calibrations' wall-clock seconds) are bit-identical.
"""
from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.report import BENCHMARKS_MD, write_section
from sim_bridge.study import MODEL_LAW_UNTAUGHT, Case, StudySettings, StudyTask, method_names, run_cases
from sim_bridge.study.report import (
    FAILURE_NOTE,
    dq20_rows,
    dq20_table,
    failure_rows,
    failure_table,
    success_rows,
    success_table,
)
from sim_bridge.study.tasks import random_tasks, shipped_scenes, task_criteria
from sim_bridge.world import StereoArmWorld

TITLE = 'The study at scale: random tasks per scene, the paper\'s noise protocol, workers'
PARTS = ('random', 'untaught', 'acquisition', 'default')
#: Kept in the section but never written by the script: findings written by hand after reading the parts.
HAND_PART = 'findings'
METHODS_NOTE = (
    'Methods (one loop, one goal, one noise stream; only the image Jacobian or the law differs): `calibrated` = the '
    'true cameras and kinematics, eq. (47)\'s law; `broyden` = the plain uncalibrated baseline (exploratory motions, '
    'then rank-one Broyden updates, Jagersand & Nelson 1996); `broyden-rls` = the strongest uncalibrated baseline '
    'implemented: exponentially weighted recursive-least-squares Broyden (Hosoda & Asada 1994; Piepmeier et al. '
    '2004) with a trust region on the joint step (Jagersand et al. 1997); `projective-paper` / `projective-multi` = '
    'the projective servo with the model learned from the paper\'s 7 views / the 25 multi-angle views and eq. '
    '(47)\'s image law `qdot = -lambda J^+ e`; `projective-model` = the multi-angle model with the model law '
    '(doc/model_law.md: each frame the joint step Delta with m(q + Delta) - m(q) = s* - s on the whole learned '
    'model, its first solve started from the joint values the goal was taught at, as the servo node records them '
    'when it captures a goal). A calibrated system could use its exact model the same way (its cameras and '
    'kinematics predict the images of every configuration); the `calibrated` row is the classical IBVS. Success = converged with every '
    'joint within 5 per-frame Cramer-Rao bounds of the goal (for a 7-joint arm: the part of the joint error the '
    'images see).')
_PART = re.compile(r'<!-- part:(\w+) -->\n(.*?)<!-- /part:\1 -->\n', re.S)


def _saved_parts() -> dict:
    """The parts of the study section BENCHMARKS.md holds now, by name."""
    text = BENCHMARKS_MD.read_text() if BENCHMARKS_MD.exists() else ''
    section = re.search(r'<!-- bench:study -->.*?<!-- /bench:study -->', text, re.S)
    return {m.group(1): m.group(2) for m in _PART.finditer(section.group(0))} if section else {}


def publish(name: str, text: str, command: str) -> None:
    """Replace part ``name`` of the study section (keeping the others), headed by ``command``."""
    parts = _saved_parts()
    parts[name] = f'Part command: `{command}`\n\n{text.strip()}\n'
    body = '\n'.join([METHODS_NOTE + '\n'] + [f'<!-- part:{k} -->\n{parts[k]}<!-- /part:{k} -->\n'
                                              for k in (*PARTS, HAND_PART) if k in parts])
    write_section('study', TITLE, body, command=command)


def _kept_rows(part: str, scenes_now) -> tuple[list, dict]:
    """With ``--keep-scenes``: the earlier run's scene sizes and table rows (by table) of the scenes not run now."""
    text = _saved_parts().get(part, '')
    line = next((x for x in text.splitlines() if x.startswith('Scenes: ')), '').split(';')[0]
    sizes = [m.group(0) for m in re.finditer(r'(\w+) \(\d+ tasks, \d+ markers\)', line) if m.group(1) not in scenes_now]
    rows: dict = {}
    for k, table in enumerate(re.findall(r'(?:^\|.*\|\n)+', text, re.M)):
        rows[k] = [line for line in table.splitlines()[2:] if line.split(' | ')[0][2:] not in scenes_now]
    return sizes, rows


def _merge(table: str, kept: list) -> str:
    """``table`` (markdown) with the ``kept`` rows before its own."""
    lines = table.splitlines()
    return '\n'.join(lines[:2] + kept + lines[2:]) + '\n'


def random_part(args, settings, command, part='random', methods=None) -> str:
    """One scene after the other, the part published after each (a cut run keeps the scenes done); with
    ``--keep-scenes`` the rows of the scenes not run now are kept from the part's earlier run."""
    methods = method_names() if methods is None else methods
    results, sizes, seconds = [], [], 0.0
    text = ''
    scenes = [s for s in shipped_scenes() if not args.scenes or s.stem in args.scenes]
    scenes.sort(key=lambda s: args.scenes.index(s.stem) if args.scenes else 0)
    names = []
    for scene in scenes:
        with StereoArmWorld(scene, render=False) as world:
            tasks = random_tasks(world, args.random, 0, settings)
            markers = world.n_markers
            names.append(world.scene.name)
        sizes.append(f'{world.scene.name} ({len(tasks)} tasks, {markers} markers)')
    kept_sizes, kept = _kept_rows(part, names) if args.keep_scenes else ([], {})
    for scene, name in zip(scenes, names):
        with StereoArmWorld(scene, render=False) as world:
            tasks = random_tasks(world, args.random, 0, settings)
            markers = world.n_markers
        cases = [Case(str(scene), t, 0.5, markers, seed, 'loop', methods, settings)
                 for t in tasks for seed in range(args.random_seeds)]
        t0 = time.perf_counter()
        results += run_cases(cases, jobs=args.jobs)
        seconds += time.perf_counter() - t0
        title = (f'{args.random} random tasks per shipped scene, sigma 0.5 px, every marker, noise in the loop'
                 if part == 'random' else f'The same tasks, `{"`, `".join(methods)}`')
        earlier = (f' (rows of {", ".join(s.split(" ")[0] for s in kept_sizes)} from an earlier run of this part)'
                   if kept_sizes else '')
        text = (f'### {title}\n\n'
                f'Scenes: {", ".join(kept_sizes + sizes)}; {args.random_seeds} seed(s) per task; {len(results)} '
                f'runs of {", ".join(names[:names.index(name) + 1])} in {seconds:.0f} s with '
                f'{args.jobs or "all"} jobs{earlier} (a success-rate run, not a timing: `nice -n 19`, other work on '
                f'the machine).' + (f' Random tasks: {task_criteria()}.' if part == 'random' else '') + '\n\n'
                + _merge(success_table(success_rows(results, by=('scene',)), by=('scene',)), kept.get(0, []))
                + '\n#### Why runs failed\n\n'
                + _merge(failure_table(failure_rows(results, by=('scene',)), by=('scene',)), kept.get(1, []))
                + ('\n' + FAILURE_NOTE + '\n' if part == 'random' else ''))
        publish(part, text, command)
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


def _runs(folder: Path) -> list:
    """results.json's runs without the calibrations' wall-clock seconds (what must not depend on the workers)."""
    runs = json.loads((folder / 'results.json').read_text())['runs']
    for r in runs:
        r['info'].pop('seconds', None)
    return runs


#: What names a run: the same key in two studies is the same run.
RUN_KEY = ('scene', 'noise', 'task', 'task_family', 'sigma', 'markers', 'seed', 'method')


def run_key(record: dict) -> tuple:
    return tuple(record[k] for k in RUN_KEY)


def compare_records(first: list, second: list) -> tuple[int, list, int]:
    """(runs bit-identical, keys of the runs whose records differ, runs of either without a run of that key in the
    other): the runs matched by :data:`RUN_KEY`, not by their position."""
    a = {run_key(r): json.dumps(r, sort_keys=True) for r in first}
    b = {run_key(r): json.dumps(r, sort_keys=True) for r in second}
    if len(a) != len(first) or len(b) != len(second):
        raise ValueError('two runs of one study share a key: RUN_KEY does not name a run')
    differ = [k for k in a if k in b and a[k] != b[k]]
    return sum(a[k] == b.get(k) for k in a), differ, len(a.keys() ^ b.keys())


def differ_groups(keys) -> list:
    """[(scene, method, sigma, seed), count] of differing runs, most first."""
    groups: dict = {}
    for k in keys:
        g = (k[0], k[7], k[4], k[6])
        groups[g] = groups.get(g, 0) + 1
    return sorted(groups.items(), key=lambda kv: (-kv[1], str(kv[0])))


_TIMED = ('import subprocess, sys, time; t = time.perf_counter(); r = subprocess.run(sys.argv[1:]); '
          'print("wall", time.perf_counter() - t, flush=True); sys.exit(r.returncode)')


def default_part(args) -> str:
    """The default study at each of ``--default-jobs``: wall time; with two counts their ratio and the records."""
    times, records, lines = {}, {}, []
    with tempfile.TemporaryDirectory() as work:
        for jobs in args.default_jobs:
            out = Path(work) / f'jobs{jobs}'
            study = [sys.executable, '-m', 'projective_servo.cli', 'reproduce', '--quiet', '--out', str(out),
                     '--jobs', str(jobs)] + args.default_args
            # timed in a child that holds the lock (--lock): the wait for the lock is not the study's time
            timed = [sys.executable, '-c', _TIMED, *study]
            done = subprocess.run((['flock', str(args.lock)] if args.lock else []) + timed, capture_output=True,
                                  text=True)
            wall = [line for line in done.stdout.splitlines() if line.startswith('wall ')]
            times[jobs] = float(wall[-1].split()[1]) if wall else float('nan')
            if done.returncode != 0:
                lines.append(f'- `--jobs {jobs}`: exit code {done.returncode}: {done.stderr.strip()[-300:]}')
                continue
            records[jobs] = _runs(out)
            lines.append(f'- `--jobs {jobs}`: {times[jobs] / 60:.1f} min wall time ({times[jobs]:.0f} s, the whole '
                         f'command: tasks, calibrations, runs, report); {done.stdout.strip().splitlines()[0].split("; report ")[0]}')
    what = (f'`projective-servo reproduce {" ".join(args.default_args)}`' if args.default_args else
            '`projective-servo reproduce` without arguments (every shipped scene, its named and hard tasks and the '
            'default random set, sigma 0.5 and 0.1 px, 3 and 7 markers, 3 seeds, every method)')
    lock = 'while holding the machine-wide lock LOCK (no other heavy job)' if args.lock else 'NOT under the lock'
    text = f'### The default study, and `--jobs`\n\n{what}, each run timed {lock}.\n\n' + '\n'.join(lines) + '\n'
    if len(records) >= 2:
        one, many = min(records), max(records)
        same, differ, missing = compare_records(records[one], records[many])
        for key in differ:
            print('differs:', dict(zip(RUN_KEY, key)), file=sys.stderr)
        text += (f'\nSpeed-up of `--jobs {many}` over `--jobs {one}`: {times[one] / times[many]:.2f}x. Records (matched '
                 f'by scene, noise, task, sigma, markers, seed and method): {same} of {len(records[one])} runs '
                 f'bit-identical'
                 + ('' if len(records[one]) == len(records[many]) else
                    f' ({len(records[many])} runs with --jobs {many})') + '.\n')
        if differ or missing:
            text += (f'\nDiffering: {len(differ)} records, {missing} without a match; by (scene, method, sigma, seed): '
                     + ', '.join(f'{k} x{n}' for k, n in differ_groups(differ)) + '.\n')
    return text


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--random', type=int, default=200, help='random tasks per scene (part random)')
    parser.add_argument('--random-seeds', type=int, default=1, help='noise seeds per random task (part random)')
    parser.add_argument('--seeds', type=int, default=5, help='seeds of the acquisition-noise table (part acquisition)')
    parser.add_argument('--acq-gains', type=float, nargs='+', default=[4.0, 10.0])
    parser.add_argument('--default-jobs', type=int, nargs='+', default=[2, 1],
                        help='--jobs of the default study runs (part default)')
    parser.add_argument('--default-args', nargs='*', default=[],
                        help='more arguments of the default study runs (part default; e.g. a subset)')
    parser.add_argument('--lock', type=Path, default=None,
                        help='a lock file (flock) held by each timed run of part default, e.g. the machine-wide one')
    parser.add_argument('--jobs', type=int, default=None, help='--jobs of parts random and acquisition')
    parser.add_argument('--keep-scenes', action='store_true',
                        help='parts random/untaught: keep the rows of the scenes not run now from the earlier run')
    parser.add_argument('--scenes', nargs='*', default=None,
                        help='scene file stems of part random, in this order (default: every shipped scene)')
    parser.add_argument('--order', nargs='+', default=list(PARTS), choices=PARTS, help='the parts to run, in order')
    args = parser.parse_args()
    settings = StudySettings()
    shown = [('LOCK' if args.lock and a == str(args.lock) else a) for a in sys.argv[1:]]   # no path of this machine
    command = 'python benchmarks/bench_study.py ' + ' '.join(shown)
    steps = {'acquisition': lambda: acquisition_part(args), 'default': lambda: default_part(args),
             'random': lambda: random_part(args, settings, command),
             'untaught': lambda: random_part(args, settings, command, 'untaught', (MODEL_LAW_UNTAUGHT,))}
    for name in args.order:
        text = steps[name]()
        publish(name, text, command)
        print(text, flush=True)


if __name__ == '__main__':
    main()
