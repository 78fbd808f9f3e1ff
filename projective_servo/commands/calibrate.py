"""Estimate the projective model offline from recorded observations (no ROS).

``projective-servo calibrate --observations OBS.json --out MODEL.yaml`` reads an observations file
(``projective_servo/observations/v1``); ``--bag RUN`` takes the observations from a recorded
acquisition instead (a bag directory or ``.mcap`` file: each stretch where the joint readings
stand still is a view, its features the mean of its frames, its marker ids those of the recorded
feature frames). The model keeps the observations' marker ids. The estimation is the calibrator
node's (:func:`projective_servo.calibration.calibrate`); the model file gets the quality figures.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from .checks import nonnegative_int, output_file, positive_int

HELP = 'estimate the projective model from observations (OBS.json) or a recorded acquisition (bag)'

__all__ = ['HELP', 'add_arguments', 'run']


def add_arguments(parser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument('--observations', type=Path, metavar='OBS.json', help='observations file')
    src.add_argument('--bag', type=Path, metavar='RUN', help='recorded acquisition (bag directory or .mcap)')
    parser.add_argument('--out', type=Path, required=True, metavar='MODEL.yaml', help='model file to write')
    parser.add_argument('--save-observations', type=Path, default=None, metavar='OBS.json',
                        help='also write the observations used (useful with --bag)')
    parser.add_argument('--frames-per-pose', type=positive_int, default=None,
                        help='with --bag: average only the first N frames of each pose (N >= 1)')
    parser.add_argument('--seed', type=nonnegative_int, default=0, help='seed of the random generator (>= 0)')
    parser.add_argument('--quiet', action='store_true', help='no progress messages')


def _bag_observations(path, frames_per_pose, say):
    """The acquisition's observations of a recorded run, with the recorded marker ids.

    The extraction's feature columns are the markers of ``run.features.ids`` (the ids the tracker
    published), so those are the observations' (and the model's) ``marker_ids``. A damaged or
    partial bag is said, with what it lacks, before its views are used.
    """
    import dataclasses

    from ..bag.extract import acquisition_observations, load_run
    run = load_run(path)
    if run.bag is not None and run.bag.state != 'finished':
        for problem in run.bag.problems:
            say(f'warning: the bag is {run.bag.state}: {problem}')
    obs = acquisition_observations(run, frames_per_pose=frames_per_pose)
    return dataclasses.replace(obs, marker_ids=[int(i) for i in run.features.ids])


def run(args) -> int:
    from ..calibration import calibrate
    from ..observations import Observations

    say = (lambda _m: None) if args.quiet else (lambda m: print(f'calibrate: {m}'))
    output_file(args.out, '--out')  # before the work, not after it
    if args.save_observations is not None:
        output_file(args.save_observations, '--save-observations')
    if args.observations is not None:
        obs = Observations.load(args.observations)
    else:
        obs = _bag_observations(args.bag, args.frames_per_pose, lambda m: print(f'calibrate: {m}', file=sys.stderr))
    if args.save_observations is not None:
        obs.save(args.save_observations)
    say(f'{obs.n_views} views, {obs.n_markers} markers, joints {obs.joint_names}')
    result = calibrate(obs, rng=np.random.default_rng(args.seed), log=say)
    result.model.save(args.out)
    q = result.model.quality
    for warning in q.get('warnings', []) if args.quiet else ():   # (else logged by the calibration)
        print(f'calibrate: warning: {warning}', file=sys.stderr)
    worst = {name: round(v['max_abs_difference'], 4) for name, v in q['joint_angles'].items()}
    say(f'wrote {args.out}: reprojection RMS {q["rms_px"]:.3f} px over {q["views"]} views in {q["seconds"]:.2f} s; '
        f'max |estimated - encoder| per joint {json.dumps(worst)}')
    return 0
