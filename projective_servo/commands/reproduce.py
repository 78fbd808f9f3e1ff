"""Reproduce the paper's servoing study (section 6) offline and compare it with alternatives.

For every scene, task, noise level, number of servo markers and seed: an acquisition on the paper's
7-view protocol and/or the multi-angle protocol -> calibration -> a goal taught by showing -> servoing
from the task's start, by the projective servo (learned model) and, through the same loop with the
same features and noise, by a metric stereo IBVS with the true cameras and kinematics
("calibrated") and by online-estimated Jacobians: plain Broyden ("broyden", Jagersand & Nelson 1996) and
the exponentially weighted RLS Broyden with a trust region ("broyden-rls"); and the projective servo with the
model law ("projective-model": the joint step the whole learned model predicts, not eq. 47's J^+ e).
Final joint errors are compared with the per-frame Cramer-Rao bound and with the paper's figures.

Writes ``report.md`` (tables, figures), ``results.json`` and PNGs into ``--out``. Runs on the
simulator's geometry only (no ROS, no rendering), in ``--jobs`` worker processes or on a Dask cluster
(``--scheduler``); deterministic for given arguments, whatever the number of workers.
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

from .checks import output_folder

HELP = 'reproduce the paper\'s servo study offline and compare with calibrated IBVS and Broyden'

PROTOCOL_CHOICES = ('paper', 'multi')
NOISE_CHOICES = ('loop', 'acquisition')


def add_arguments(parser):
    parser.add_argument('--scene', action='append', type=Path, default=None,
                        help='scene file (repeatable; default: every config/scene_*.yaml shipped)')
    parser.add_argument('--seeds', type=int, default=3, help='number of seeds (0 .. N-1), default 3')
    parser.add_argument('--sigma', type=float, nargs='+', default=[0.5, 0.1],
                        help='pixel noise levels (px), default 0.5 0.1')
    parser.add_argument('--noise', nargs='+', choices=NOISE_CHOICES, default=['loop'],
                        help='loop: noise in every servo frame and the taught goal (default); acquisition: '
                             'noise in the acquisition only, exact servo frames and goal (the paper\'s)')
    parser.add_argument('--protocol', nargs='+', choices=PROTOCOL_CHOICES, default=list(PROTOCOL_CHOICES),
                        help='acquisition protocols of the projective servo: paper (7 views), multi (25)')
    parser.add_argument('--markers', type=int, nargs='+', default=[3, 7],
                        help='servo marker counts: 3 = the paper\'s face markers, 7 = all; default 3 7')
    parser.add_argument('--task', action='append', default=None,
                        help='scene task (repeatable; default bent_paper where the scene has it, else its tasks '
                             'that move: the PUMA\'s "paper" task straddles the elbow singularity)')
    parser.add_argument('--random', type=int, default=20, metavar='N',
                        help='N random start/goal pairs per scene (tasks random-<k>, drawn from --task-seed; '
                             'default 20: the default study, every shipped scene, within 15 min on 2 cores)')
    parser.add_argument('--task-seed', type=int, default=0, help='seed of the random tasks (default 0)')
    parser.add_argument('--no-hard', action='store_true',
                        help='leave out the named hard cases (large rotation about an optical axis, large motion in '
                             'depth, start near a singularity, the 3-marker local minima)')
    parser.add_argument('--zero-task', default=None,
                        help='scene task whose start is the acquisition\'s zero reference (default bent_home, '
                             'else home)')
    parser.add_argument('--methods', nargs='+', default=None,
                        help='subset of: calibrated broyden broyden-rls projective-paper projective-multi '
                             'projective-model (the model law on the multi-angle model) projective-model-untaught '
                             '(the same without the taught goal\'s joint values; default: all for the chosen protocols '
                             'but this one)')
    parser.add_argument('--gain', type=float, default=4.0,
                        help='servo gain lambda of eq. (47), 1/s (the camera runs at 20 frames/s); default 4')
    parser.add_argument('--max-frames', type=int, default=200, help='control updates allowed per run')
    parser.add_argument('--jobs', type=int, default=None,
                        help='worker processes (default: the machine\'s cores; 1 = this process)')
    parser.add_argument('--scheduler', default=None,
                        help='run on Dask: "local" (a LocalCluster of --jobs workers for this run) or the '
                             'address of a running dask.distributed scheduler (needs dask[distributed])')
    parser.add_argument('--out', type=Path, default=None, help='output folder (default runs/reproduce-<time>)')
    parser.add_argument('--quiet', action='store_true', help='no progress bar or progress lines')


def _check(args):
    from ..errors import InputError
    if args.seeds < 1:
        raise InputError(f'--seeds must be >= 1, got {args.seeds}')
    bad = [s for s in args.sigma if not (math.isfinite(s) and s >= 0)]
    if bad:
        raise InputError(f'--sigma: noise levels must be finite and >= 0, got {bad}')
    if any(m < 1 for m in args.markers):
        raise InputError(f'--markers: counts must be >= 1, got {args.markers}')
    if not (math.isfinite(args.gain) and args.gain > 0):
        raise InputError(f'--gain must be a finite number > 0, got {args.gain}')
    if args.max_frames < 1:
        raise InputError(f'--max-frames must be >= 1, got {args.max_frames}')
    if args.random < 0:
        raise InputError(f'--random must be >= 0, got {args.random}')
    if args.jobs is not None and args.jobs < 1:
        raise InputError(f'--jobs must be >= 1, got {args.jobs}')
    for scene in args.scene or ():
        if not scene.is_file():
            raise InputError(f'--scene: no scene file {scene}')


def _check_scene(world, args):
    """The named tasks and marker counts against one scene (which names what is missing)."""
    from ..errors import InputError
    names = world.scene.task_names
    for value in [*(args.task or ()), *([args.zero_task] if args.zero_task else [])]:
        if value not in names:
            raise InputError(f'--task/--zero-task: no task {value!r} in scene {world.scene.name!r}; tasks: {names}')
    too_many = [m for m in args.markers if m > world.n_markers]        # a tag scene's markers are tag corners
    if too_many:
        raise InputError(f'--markers: {too_many} exceed the {world.n_markers} markers of scene '
                         f'{world.scene.name!r}')


def _cases(args, methods, settings, workers):
    """Every case; the scenes' tasks (hard and random ones take seconds each) chosen on the workers, the models
    learned there meanwhile (they do not depend on the tasks)."""
    from sim_bridge.study import Case, method_protocol
    from sim_bridge.study.runner import tasks_job
    from sim_bridge.study.tasks import shipped_scenes
    from sim_bridge.world import StereoArmWorld

    from ..errors import InputError
    scenes = [str(Path(scene).resolve()) for scene in args.scene or shipped_scenes()]
    for scene in scenes:
        with StereoArmWorld(scene, render=False) as world:
            _check_scene(world, args)
    choosing = [workers.submit(tasks_job, scene, args.task, not args.no_hard, args.random, args.task_seed, settings)
                for scene in scenes]
    protocols = list(dict.fromkeys(p for p in map(method_protocol, methods) if p is not None))
    for scene in scenes:
        for sigma in args.sigma:
            for seed in range(args.seeds):
                for protocol in protocols:
                    workers.model((scene, protocol, float(sigma), seed, settings.zero_task))
    cases = []
    for scene, future in zip(scenes, choosing):
        tasks = future.result()
        if isinstance(tasks, Exception):
            raise InputError(f'--random: {tasks}')
        cases += [Case(scene, task, float(sigma), int(m), seed, noise, methods, settings)
                  for noise in args.noise for task in tasks for sigma in args.sigma for seed in range(args.seeds)
                  for m in args.markers]
    return cases


def run(args) -> int:
    _check(args)
    from sim_bridge.study import StudySettings, method_names, run_cases, write_report
    from sim_bridge.study.report import success_rows
    from sim_bridge.study.runner import Workers, default_jobs, require_dask

    from ..errors import InputError

    methods = tuple(args.methods) if args.methods else method_names(tuple(args.protocol))
    known = method_names(PROTOCOL_CHOICES, untaught=True)
    unknown = [m for m in methods if m not in known]
    if unknown:
        raise InputError(f'--methods: unknown {unknown}; expected some of {list(known)}')
    if args.scheduler is not None:
        require_dask()
    out = output_folder((args.out or Path('runs') / time.strftime('reproduce-%Y%m%d-%H%M%S')).resolve(), '--out')
    settings = StudySettings(max_frames=args.max_frames, zero_task=args.zero_task, gain=args.gain)
    with Workers(args.jobs or default_jobs(), args.scheduler) as workers:       # one pool for all of it
        t0 = time.perf_counter()
        cases = _cases(args, methods, settings, workers)
        results = run_cases(cases, progress=not args.quiet, workers=workers)
        seconds = time.perf_counter() - t0
        command = 'projective-servo ' + ' '.join(sys.argv[1:]) if sys.argv[1:] else 'projective-servo reproduce'
        path = write_report(results, out, settings, command=command, workers=workers if workers.local else None)
    print(f'reproduce: {len(results)} runs in {seconds:.0f} s (tasks, calibrations, runs); report {path}')
    for r in success_rows(results, by=('scene', 'markers')):
        print(f'  {r["scene"]} {r["noise"]} noise {r["method"]:17s} sigma {r["sigma"]:<4g} markers {r["markers"]}: '
              f'success {100 * r["success_rate"]:.0f}% of {r["runs"]}, iterations {r["iterations"]:.0f}, '
              f'error/bound (median of max) {r["ratio_max_median"]:.2f}')
    return 0
