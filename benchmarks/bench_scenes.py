"""Every shipped scene end to end (issue 13): `projective-servo demo` on each scene and task meant to
converge, each run on its own ROS domain, several at once.

Per row: converged runs, the final joint errors against 4x the Cramér–Rao bound of one stereo frame at
the goal (``sim_bridge.evaluation.joint_error_bound``, the tracker's sigma 0.25 px as in
test/test_demo.py and doc/servo_accuracy.md), ``acquisition_seconds`` and the calibration RMS. For an
arm with more joints than the tool motions the images see (the KUKA iiwa: 7 joints, 6 motions; the
prismatic arm: 7 joints, 5), only the part of the joint error in the row space of the true image
Jacobian is bounded: ``sim_bridge.evaluation.goal_manifold_error`` finds the configuration q* nearest
q_final whose exact images are the goal's, the error the images see is q_final - q*, bounded at q* (the
bound's pseudo-inverse covers that part); q* - q_goal is the self-motion (null-space drift), reported as
its largest joint component. Runs with ``--no-record``: the bag's
offline analysis is not what is measured here.

    python benchmarks/bench_scenes.py --runs 1 --parallel 5
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from benchmarks.report import write_section

REPO = Path(__file__).resolve().parent.parent

TITLE = 'Every shipped scene end to end (`projective-servo demo`, issue 13)'
SIGMA = 0.25   # px: the tracker's specified median error, the bound's sigma (test/test_demo.py)
#: (scene file, task): the tasks meant to converge. The 'home' tasks (start = goal) converge at the
#: first frame and say nothing; the PUMA's other tasks are test/test_demo.py's and bench_study's.
ROWS = [('scene_puma.yaml', 'bent_paper'), ('scene_kuka.yaml', 'sweep'), ('scene_kuka.yaml', 'rotate'),
        ('scene_prismatic.yaml', 'sweep'), ('scene_prismatic.yaml', 'lift')]


def run_demo(scene: str, task: str, out: Path, domain: int, timeout: float) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_LOG_DIR=str(out.parent / f'{out.name}-log'))
    args = [sys.executable, '-m', 'projective_servo.cli', 'demo', '--scene', str(REPO / 'config' / scene),
            '--task', task, '--out', str(out), '--no-record']
    t0 = time.monotonic()
    try:
        proc = subprocess.run(args, cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)
        code = proc.returncode
    except subprocess.TimeoutExpired:
        code = 'timeout'
    wall = time.monotonic() - t0
    summary = json.loads((out / 'demo.json').read_text()) if (out / 'demo.json').is_file() else {}
    return {'scene': scene, 'task': task, 'code': code, 'wall_s': wall, **summary, 'out': str(out)}


def judge(result: dict) -> dict:
    """The run's joint errors against 4x the bound: the seen part, and the null-space drift."""
    from projective_servo.model import ProjectiveModel
    from sim_bridge.evaluation import RANK_TOLERANCE, goal_manifold_error, joint_error_bound, true_image_jacobian
    from sim_bridge.world import StereoArmWorld
    model_file = Path(result['out']) / 'MODEL.yaml'
    result['rms_px'] = float(ProjectiveModel.load(model_file).quality['rms_px']) if model_file.is_file() else None
    if not result.get('q_final') or not result.get('q_goal'):
        return result
    with StereoArmWorld(str(REPO / 'config' / result['scene']), render=False) as world:
        seen, q_star = goal_manifold_error(world, result['q_final'], result['q_goal'])
        bound = joint_error_bound(world, q_star, SIGMA, frames=1)
        s = np.linalg.svd(true_image_jacobian(world, q_star), compute_uv=False)
    rank = int((s > RANK_TOLERANCE * s[0]).sum())
    drift = q_star - np.asarray(result['q_goal'], dtype=float)
    result.update(rank=rank, ratio=float(np.max(np.abs(seen) / (4 * bound))), drift=float(np.abs(drift).max()),
                  within=bool((np.abs(seen) < 4 * bound).all()))
    return result


def table(results: list) -> str:
    lines = ['| scene | task | runs | converged | within 4x CRB | worst seen error / 4x CRB | null-space drift '
             '(max joint, rad or m) | iterations | acquisition_seconds | calibration RMS px |',
             '|---|---|---|---|---|---|---|---|---|---|']
    for scene, task in dict.fromkeys((r['scene'], r['task']) for r in results):
        rows = [r for r in results if r['scene'] == scene and r['task'] == task]
        conv = [r for r in rows if r.get('servo_state') == 'converged']

        def med(key, fmt, rs=rows):
            values = [r[key] for r in rs if r.get(key) is not None]
            return format(float(np.median(values)), fmt) if values else '-'
        within = sum(bool(r.get('within')) for r in conv)
        lines.append(f'| {scene} | {task} | {len(rows)} | {len(conv)} | {within} | {med("ratio", ".2f", conv)} | '
                     f'{med("drift", ".3f", conv)} | {med("iterations", ".0f", conv)} | '
                     f'{med("acquisition_seconds", ".0f")} | {med("rms_px", ".3f")} |')
    return '\n'.join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--runs', type=int, default=1, help='demo runs per scene and task')
    parser.add_argument('--parallel', type=int, default=5, help='demos at once, each on its own ROS domain')
    parser.add_argument('--timeout', type=float, default=1500.0, help='seconds allowed per demo')
    parser.add_argument('--rows', nargs='*', default=None, help='scene:task pairs (default: every row)')
    parser.add_argument('--from-runs', type=Path, nargs='+', default=None,
                        help="the runs.json of earlier invocations: judge and write those runs together")
    args = parser.parse_args()
    rows = [tuple(r.split(':')) for r in args.rows] if args.rows else ROWS
    if args.from_runs:
        saved = [json.loads(path.read_text()) for path in args.from_runs]
        results = [r for one in saved for r in one['results']]
        wall = sum(one['wall'] for one in saved)
        load_before, load_after, uptime = saved[0]['load'][0], saved[-1]['load'][1], saved[-1]['uptime']
        args.runs = sum(one.get('runs', 1) for one in saved)
        args.parallel = saved[0].get('parallel', args.parallel)
    else:
        load_before = os.getloadavg()
        work = Path(tempfile.mkdtemp(prefix='bench_scenes-'))
        jobs = [(scene, task, work / f'{Path(scene).stem}-{task}-{k}', 160 + i)
                for i, (scene, task, k) in enumerate((s, t, k) for s, t in rows for k in range(args.runs))]
        t0 = time.monotonic()
        with ThreadPoolExecutor(args.parallel) as pool:
            results = list(pool.map(lambda j: run_demo(*j, args.timeout), jobs))
        wall = time.monotonic() - t0
        load_after = os.getloadavg()
        uptime = subprocess.run(['uptime'], capture_output=True, text=True).stdout.strip()
        (work / 'runs.json').write_text(json.dumps({'results': results, 'wall': wall, 'uptime': uptime,
                                                    'load': [load_before, load_after], 'runs': args.runs,
                                                    'parallel': args.parallel}))
        print(f'bench_scenes: runs in {work} (runs.json: judge again with --from-runs)')
    results = [judge(r) for r in results]
    failed = [f'{r["scene"]} {r["task"]}: {r.get("servo_state") or "no servo"} (exit {r["code"]})'
              for r in results if r.get('servo_state') != 'converged']
    body = (f'{args.runs} run(s) per row, {args.parallel} demos at once (each on its own ROS domain, rendered '
            f'images and the tracker, `--no-record`), {wall / 60:.1f} min wall time in all. Machine load: '
            f'1/5/15-min load averages {", ".join(f"{x:.1f}" for x in load_before)} at the start and '
            f'{", ".join(f"{x:.1f}" for x in load_after)} at the end (`uptime`: {uptime}); the acquisition '
            'times are those of that load, not of an idle machine.\n\n'
            f'{table(results)}\n\n'
            'Medians over the runs of a row (errors and iterations over its converged runs). Worst seen error: '
            'the largest component of q_final - q*, q* the configuration nearest q_final with the goal\'s exact '
            'images (for the 6-joint PUMA q* = q_goal), divided by 4x the per-frame Cramér–Rao bound at q* '
            '(sigma 0.25 px); < 1 is within. Null-space drift: the largest joint component of q* - q_goal, a '
            'self-motion no image can see (the servo takes the minimum-norm '
            'motion, `null_space_gain` 0); demo.json reports the same split from the learned model as '
            '`joint_drift`. The scenes\' `home` tasks (start = goal) converge at the first frame and are left '
            'out; `scene_puma_tags.yaml` (the PUMA with tags) is not among the rows. The acquisition target of '
            'issue 13 (<= 25 s on an idle machine) cannot be judged from these loaded runs.\n')
    if failed:
        body += '\nNot converged: ' + '; '.join(failed) + '.\n'
    # the command that ran the demos (--from-runs only judges them again; its paths stay out of the section)
    command = (f'python benchmarks/bench_scenes.py --runs 1 --parallel {args.parallel}'
               + (f' (run {len(args.from_runs)} times, judged together with --from-runs)' if args.from_runs
                  and len(args.from_runs) > 1 else '') if args.from_runs else
               'python benchmarks/bench_scenes.py ' + ' '.join(sys.argv[1:]))
    write_section('scenes', TITLE, body, command=command)
    print(body)


if __name__ == '__main__':
    main()
