"""Calibration on every shipped scene with the trial motions the calibrator chooses itself (issue 13).

Usage: python benchmarks/bench_calibration_scenes.py [--seeds N]
Writes the 'calibration_scenes' section of BENCHMARKS.md.

On every shipped scene: the calibrator's trial plan (calibration.trials.TrialPlan) from the robot
profile's amplitudes, the multi-angle protocol with the returns to the zero reference, each view
judged on the simulator's ideal features with the image size and the 10 px margin (as the
calibrator node judges the tracker's), around the start of the task the demo runs; then the
held-out RMS against the truth-started limit, as benchmarks/bench_calibration.py measures it
(held-out configurations: every joint uniform within the trial motions it used).

A second table sets the two acquisitions side by side, driven in-process as the calibrator node and
the simulator run them (sim_bridge.testing.acquisition_driver: the robot profile's limits, joint
readings at 100 Hz, frames at 20 Hz delivered 60 ms late, each frame with its own noise): stop and go
(the default: the trial plan's poses, frames averaged at each) and continuous
(calibration.sweep: each joint swept, 8 views per side from the frames on the way). Its seconds are
simulated: what the acquisition's motions and waits take at real time, without the estimation.
"""
from __future__ import annotations

import argparse

import numpy as np

from benchmarks.report import write_section
from projective_servo.calibration import calibrate
from projective_servo.resources import config_file

#: the multi-angle protocol (bench_calibration's 'multi-angle (+-1/2, +-1)')
MULTI_ANGLE = (-1.0, -0.5, 0.5, 1.0)


#: (scene file, the task whose start is the zero reference: the demo's, bench_scenes' first row per scene)
SCENES = (('scene_puma.yaml', 'bent_paper'), ('scene_puma_tags.yaml', 'bent_paper'), ('scene_kuka.yaml', 'sweep'),
          ('scene_prismatic.yaml', 'sweep'))
SCENE_SIGMA = 0.25      # px, the tracker's specified error (bench_scenes, test_demo)


def _scene_views(rig, plan, sigma, rng):
    """Run ``plan`` as the calibrator does on the rig's ideal features: the kept views as Observations."""
    from projective_servo.observations import Observations
    kept, i, seed, zeros = [], 0, int(rng.integers(2 ** 31)), 0
    while i < len(plan.tags):
        tag = plan.tags[i]
        zeros += tag is None
        q = rig.clamp(plan.pose(tag))     # an arm stops at its limit: measured there
        rig.world.set_joint_positions(q)
        # each pose's noise drawn for that pose (not from one stream): a pose the plan leaves out changes
        # no other view's noise, so that plans with the same views give the same figures
        who = [0, zeros] if tag is None else [tag[0] + 1, int(tag[1] > 0), round(1000 * tag[2])]
        f = rig.world.ideal_features(sigma, np.random.default_rng([seed, *who]))
        if plan.judge(i, f.left, f.right)[0]:
            kept.append((q, f.left, f.right))
        i += 1
    return Observations(list(zip(rig.names, rig.kinds)), rig.zero_reference.copy(), np.array([v[0] for v in kept]),
                        np.array([v[1] for v in kept]), np.array([v[2] for v in kept]))


def _scene_rows(seeds, log):
    """Per shipped scene: automatic amplitudes, views, held-out RMS vs the truth-started limit."""
    import tempfile
    from pathlib import Path

    from projective_servo.calibration import MIN_MARKERS
    from projective_servo.calibration.trials import TrialPlan
    from projective_servo.robot import RobotProfile
    from sim_bridge.profiles import image_size, profile_for_scene
    from sim_bridge.scene import load_scene
    from sim_bridge.testing.sim_rig import SimRig
    rows = ['| scene | zero reference (task start) | views kept / poses | trial motions used per joint (-/+, deg or mm) '
            '| held-out RMS (px) | truth-started (px) | ratio | worst ratio | within 10 % |',
            '| --- | --- | --- | --- | --- | --- | --- | --- | --- |']
    verdict = []
    for scene_file, task in SCENES:
        scene = load_scene(config_file(scene_file))
        with tempfile.TemporaryDirectory() as tmp:
            profile = RobotProfile.load(profile_for_scene(scene, Path(tmp)))
        rig = SimRig.open(str(config_file(scene_file)), zero_task=task, amplitudes=profile.amplitudes)
        res, used, views = [], None, None
        for seed in range(seeds):
            rng = np.random.default_rng(seed)
            plan = TrialPlan(rig.zero_reference, rig.kinds, rig.amplitudes, MULTI_ANGLE,
                             return_to_zero=True, image_size=image_size(scene), margin_px=10.0,
                             min_markers=MIN_MARKERS, lower=profile.position_limits_lower,
                             upper=profile.position_limits_upper)
            obs = _scene_views(rig, plan, SCENE_SIGMA, rng)
            neg, pos = plan.amplitudes_used()
            test = np.clip(rig.zero_reference + rng.uniform(0, 1, (50, len(neg))) * (pos - neg) + neg,
                           rig.world.lower_limits, rig.world.upper_limits)
            model = calibrate(obs, rng=np.random.default_rng(seed)).model
            truth, _ = rig.truth_started_model(obs)
            res.append((rig.held_out_rms(model, test), rig.held_out_rms(truth, test)))
            used, views = (neg, pos), (obs.n_views, len(plan.tags))
        rig.close()
        res = np.array(res)
        held, limit = np.median(res, axis=0)
        ratios = res[:, 0] / res[:, 1]
        scale = np.where(np.array(rig.kinds) == 'revolute', 180 / np.pi, 1000.0)
        motions = ', '.join(f'{a * k:.0f}/{b * k:+.0f}' for a, b, k in zip(*used, scale))
        rows.append(f'| {scene_file} | {task} | {views[0]} / {views[1]} | {motions} | {held:.3f} | {limit:.3f} | '
                    f'{held / limit:.3f} | {ratios.max():.2f} | {int((ratios <= 1.10).sum())}/{seeds} |')
        verdict.append(held <= 1.10 * limit)
        log(rows[-1])
    return rows, all(verdict)


def _driven(scene_file, task, profile, mode, seed):
    """One acquisition of ``mode`` ('stop and go' or 'continuous') driven in-process on the scene's world."""
    from projective_servo.calibration import MIN_MARKERS
    from projective_servo.calibration.acquisition import Acquisition, AcquisitionSettings
    from projective_servo.calibration.sweep import SweepAcquisition
    from projective_servo.calibration.trials import TrialPlan
    from sim_bridge.profiles import image_size
    from sim_bridge.scene import load_scene
    from sim_bridge.testing.acquisition_driver import drive
    from sim_bridge.testing.sim_rig import SimRig
    scene = load_scene(config_file(scene_file))
    rig = SimRig.open(str(config_file(scene_file)), zero_task=task, amplitudes=profile.amplitudes)
    w, q0 = rig.world, rig.zero_reference
    w.set_joint_positions(q0)
    rng = np.random.default_rng(seed)
    joints = list(zip(rig.names, rig.kinds))
    # the calibrator's defaults: up to 5 frames per pose, the next pose asked for once the arm settled
    settings = AcquisitionSettings(blocked_after=3.0, overlap=True)
    lo, hi = profile.position_limits_lower, profile.position_limits_upper
    if mode == 'continuous':
        acq = SweepAcquisition(joints, q0, profile.amplitudes, lo, hi, profile.velocity_limits,
                               profile.acceleration_limits, settings, 0.0, image_size=image_size(scene),
                               min_markers=MIN_MARKERS, views_per_side=8)
    else:
        plan = TrialPlan(q0, rig.kinds, profile.amplitudes, MULTI_ANGLE, True, image_size=image_size(scene),
                         min_markers=MIN_MARKERS, lower=lo, upper=hi)
        acq = Acquisition(joints, q0, None, settings, 0.0, plan=plan)
    seconds = drive(acq, lambda pts, start: w.command_trajectory([(t, list(q), list(v)) for t, q, v in pts],
                                                                  start_time=start), w.step,
                    lambda: (round(w.time, 6), w.joint_positions(), w.joint_velocities()),
                    lambda: w.ideal_features(SCENE_SIGMA, rng), profile.velocity_limits, profile.acceleration_limits)
    return rig, acq, seconds


def _mode_rows(seeds, log):
    """Per shipped scene and acquisition: simulated seconds, views, held-out RMS (the same configurations)."""
    import tempfile
    import time
    from pathlib import Path

    from projective_servo.robot import RobotProfile
    from sim_bridge.profiles import profile_for_scene
    from sim_bridge.scene import load_scene
    rows = ['| scene | acquisition | simulated s (median) | views | returns left out | estimation s | held-out RMS (px) | '
            'truth-started (px) | ratio | held-out / stop and go |',
            '| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |']
    for scene_file, task in SCENES:
        with tempfile.TemporaryDirectory() as tmp:
            profile = RobotProfile.load(profile_for_scene(load_scene(config_file(scene_file)), Path(tmp)))
        figures: dict = {}
        for seed in range(seeds):
            test = None
            for mode in ('stop and go', 'continuous'):
                rig, acq, seconds = _driven(scene_file, task, profile, mode, seed)
                obs = acq.observations()
                if test is None:        # the held-out configurations: within the default's trial motions
                    neg, pos = acq.amplitudes_used()
                    u = np.random.default_rng(100 + seed).uniform(0, 1, (50, len(neg)))
                    test = np.clip(rig.zero_reference + neg + u * (pos - neg), rig.world.lower_limits,
                                   rig.world.upper_limits)
                t0 = time.perf_counter()
                model = calibrate(obs, rng=np.random.default_rng(seed)).model
                est = time.perf_counter() - t0
                truth, _ = rig.truth_started_model(obs)
                figures.setdefault(mode, []).append((seconds, obs.n_views, est, rig.held_out_rms(model, test),
                                                     rig.held_out_rms(truth, test),
                                                     acq.returns_left_out if mode == 'stop and go' else np.nan))
                rig.close()
        base = np.median(np.array(figures['stop and go'])[:, 3])
        for mode, values in figures.items():
            a = np.median(np.array(values), axis=0)
            left_out = '-' if np.isnan(a[5]) else f'{a[5]:.0f}'
            rows.append(f'| {scene_file} | {mode} | {a[0]:.1f} | {a[1]:.0f} | {left_out} | {a[2]:.1f} | {a[3]:.3f} | '
                        f'{a[4]:.3f} | {a[3] / a[4]:.3f} | {a[3] / base:.2f} |')
            log(rows[-1])
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--seeds', type=int, default=10)
    parser.add_argument('--mode-seeds', type=int, default=3, help='seeds of the stop-and-go / continuous table')
    args = parser.parse_args()
    seeds = args.seeds
    rows, ok = _scene_rows(seeds, print)
    modes = _mode_rows(args.mode_seeds, print)
    body = '\n'.join([
        f'Every shipped scene, the trial motions chosen by the calibrator\'s trial plan from the robot profile\'s '
        f'amplitudes (no tuning), the multi-angle protocol with the returns to the zero reference, ideal features '
        f'with Gaussian noise sigma = {SCENE_SIGMA} px (the tracker\'s specified error), {seeds} seeds, 50 held-out '
        f'configurations each within the motions used. Views kept / poses: the plan drops a pose that takes a '
        f'marker within 10 px of an image border and tries half of it once on that side.', '', *rows, '',
        f'Target: every median within 10 % of its truth-started limit: {"met" if ok else "NOT met"}.', '',
        f'Stop and go (the default) and continuous, driven in-process at the robot profile\'s limits, sigma '
        f'{SCENE_SIGMA} px per frame, {args.mode_seeds} seeds; held-out configurations within the stop-and-go '
        f'trial motions, the same for both. Returns left out: stop and go leaves out a return to the zero '
        f'reference once the frames averaged there give it within mean_error_px (calibration.acquisition, '
        f'step 4; the simulator\'s identical renders: all but the last), none with this noise:', '', *modes])
    write_section('calibration_scenes', 'Calibration on every shipped scene with automatic trial amplitudes '
                  '(issue 13)', body, command=f'python benchmarks/bench_calibration_scenes.py --seeds {seeds} '
                  f'--mode-seeds {args.mode_seeds}')
    print(body)


if __name__ == '__main__':
    main()
