"""Run the whole suite on the simulated paper set-up: acquisition, teach-by-showing, servoing.

Starts ``sim_node`` (rendered stereo images), ``tracker_node``, ``calibrator_node``,
``servo_node`` and ``recorder_node`` as separate processes on the current ROS domain, drives them
through their services like a user would (``demo_driver``), stops them, and analyses the bag.
Everything lands in one run folder: node logs, MODEL.yaml, the MCAP bag, demo.json, the report.
"""
from __future__ import annotations

import _thread
import json
import os
import threading
import time
from pathlib import Path

from ..errors import ProjectiveServoError
from .checks import nonnegative_float, output_folder, positive_float

HELP = 'run the simulated end-to-end demo (calibrate, teach a goal, servo) and analyse it'


def add_arguments(parser):
    parser.add_argument('--out', type=Path, default=None, help='run folder (default runs/demo-<time>)')
    parser.add_argument('--scene', default=None, help='scene YAML (default config/scene_puma.yaml)')
    parser.add_argument('--task', default=None,
                        help="task name in the scene (default: 'bent_paper' if the scene has it, else the first)")
    parser.add_argument('--ideal-features', action='store_true',
                        help='the simulator publishes analytic features (no rendering, no tracker)')
    parser.add_argument('--noise', type=nonnegative_float, default=0.0,
                        help='pixel noise sigma added to the features (px, >= 0)')
    parser.add_argument('--no-record', action='store_true', help='do not record a bag')
    parser.add_argument('--no-analyze', action='store_true', help='do not analyse the bag afterwards')
    parser.add_argument('--servo-timeout', type=positive_float, default=120.0, help='seconds allowed for servoing')
    parser.add_argument('--input-timeout', type=positive_float, default=0.5,
                        help="the servo's staleness timeout on features and joint states (s, > 0)")


def _task(scene_path, task_name):
    from sim_bridge.scene import load_scene
    from sim_bridge.world import StereoArmWorld
    scene = load_scene(scene_path)
    with StereoArmWorld(scene, render=False) as world:
        names = [t.name for t in scene.tasks]
        name = task_name or ('bent_paper' if 'bent_paper' in names else (names[0] if names else None))
        if name is None:
            raise SystemExit(f'scene {scene_path or "scene_puma.yaml"} defines no task')
        start, goal = world.task(name)
        return list(world.joint_names), start, goal, name


class _Watchdog:
    """Interrupts the demo at once when one of the launcher's node processes exits.

    A thread polls the processes every ``period`` s; on the first that is gone it records it and
    raises KeyboardInterrupt in the main thread (which drives the nodes), so that a node that died
    at start-up or half-way is reported then, not after a whole acquisition against it.
    """

    def __init__(self, launcher, period: float = 0.2):
        self.launcher, self.period, self.dead = launcher, period, None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, name='demo-watchdog', daemon=True)

    def _watch(self):
        while not self._stop.wait(self.period):
            gone = [p for p in list(self.launcher.processes) if not p.alive()]
            if gone:
                self.dead = gone[0]
                _thread.interrupt_main()
                return

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        return False


def _drive(launcher, q_start, q_goal, joints, servo_timeout):
    from ..nodes.demo_driver import run_demo
    dog = _Watchdog(launcher)
    try:
        with dog:
            time.sleep(2.0)
            launcher.check_alive()
            outcome = run_demo(q_start, q_goal, joints, servo_timeout=servo_timeout)
            launcher.check_alive()
            return outcome
    except (KeyboardInterrupt, RuntimeError) as exc:
        if isinstance(exc, KeyboardInterrupt) and dog.dead is None:
            raise
        try:
            launcher.check_alive()
        except RuntimeError as died:
            raise ProjectiveServoError(f'a node died, the demo is stopped: {died}') from None
        raise


def run(args) -> int:
    from ..launching import Launcher, NodeSpec
    from ..resources import config_file

    out = output_folder((args.out or Path('runs') / time.strftime('demo-%Y%m%d-%H%M%S')).resolve(), '--out')
    joints, q_start, q_goal, task = _task(args.scene, args.task)
    env = {}
    if 'FASTRTPS_DEFAULT_PROFILES_FILE' not in os.environ:
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(config_file('fastdds_profile.xml'))
        os.environ.update(env)
    os.environ.setdefault('ROS_LOG_DIR', str(out / 'ros_log'))
    print(f'demo: task {task!r}, joints {joints}; run folder {out}')

    sim_params = {'mode': 'ideal_features' if args.ideal_features else 'images',
                  'pixel_noise_sigma': float(args.noise) if args.ideal_features else 0.0,
                  'start_task': task}
    if args.scene:
        sim_params['scene'] = str(Path(args.scene).resolve())
    with Launcher(out / 'logs', env) as launcher:
        if not args.no_record:
            launcher.start(NodeSpec('recorder_node', {'output': str(out / 'bag')}))
            time.sleep(1.0)
        launcher.start(NodeSpec('sim_node', sim_params))
        if not args.ideal_features:
            launcher.start(NodeSpec('tracker_node', {'pixel_noise_sigma': float(args.noise)}))
        launcher.start(NodeSpec('calibrator_node', {'model_path': str(out / 'MODEL.yaml'), 'joints': joints}))
        # five nodes share two cores here: allow three frame periods (20 Hz) of input silence before the
        # staleness halt instead of the servo's default 0.1 s, which a busy machine exceeds now and then
        launcher.start(NodeSpec('servo_node', {'joints': joints, 'input_timeout': args.input_timeout,
                                               'use_sim_time': True}))     # input ages on the simulator's clock
        outcome = _drive(launcher, q_start, q_goal, joints, args.servo_timeout)
    summary = {'task': task, 'joints': joints, 'q_start': list(map(float, q_start)), **outcome.__dict__,
               'joint_error_deg': outcome.joint_error_deg}
    (out / 'demo.json').write_text(json.dumps(summary, indent=2))
    if not args.no_record and not args.no_analyze:
        try:
            from . import analyze
        except ImportError:
            analyze = None
        if analyze is not None:
            print(f'demo: analysing {out / "bag"} ...')
            analyze.run(analyze.build_args(out / 'bag', out / 'report'))
    print(f'demo: {outcome.servo_state or "not servoed"}; results in {out}')
    return 0 if outcome.servo_state.lower() == 'converged' else 1
