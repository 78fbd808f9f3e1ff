"""Calibration accuracy and speed (issue 5): held-out prediction RMS vs the truth-started limit.

Usage: python benchmarks/bench_calibration.py [--seeds N] [--timing-runs N]
Writes the 'calibration' section of BENCHMARKS.md.

For each seed, sigma and protocol: ideal features of the simulated paper rig (sim_bridge,
config/scene_puma.yaml, zero reference = its 'home' task) with Gaussian pixel noise, the
calibration from the observations alone, and the same bundle adjustment started from the
simulator's truth (the limit the data allow). Held-out RMS = pixel error of the model's
predictions against the true projections for 50 random configurations within the trial range
(every joint uniform in +- its amplitude) not used for calibration. A second table does the same
on the test suite's analytic PUMA-like scene (rig 2.2 m away) with the paper's full amplitudes.
Medians over seeds.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.report import write_section
from projective_servo.calibration import calibrate
from projective_servo.resources import config_file

SIGMAS = (0.1, 0.5, 1.0)
PROTOCOLS = {'paper (1 motion per joint)': (1.0,), 'multi-angle (+-1/2, +-1)': (-1.0, -0.5, 0.5, 1.0)}


def _sim_case(rig, fractions, sigma, seed):
    obs = rig.observations(rig.protocol(fractions), sigma, np.random.default_rng(seed))
    t0 = time.perf_counter()
    result = calibrate(obs, rng=np.random.default_rng(seed))
    secs = time.perf_counter() - t0
    test = rig.random_poses(50, np.random.default_rng(10_000 + seed))
    truth, _ = rig.truth_started_model(obs)
    return rig.held_out_rms(result.model, test), rig.held_out_rms(truth, test), secs, obs.n_views


def _analytic_case(scene, fractions, sigma, seed):
    from projective_servo.calibration import trial_poses
    from sim_bridge.testing.scenes import held_out_rms, truth_started_model
    obs = scene.observations(trial_poses(scene.zero_reference, scene.kinds, scene.amplitudes, fractions), sigma,
                             np.random.default_rng(seed))
    t0 = time.perf_counter()
    result = calibrate(obs, rng=np.random.default_rng(seed))
    secs = time.perf_counter() - t0
    test = scene.random_poses(50, np.random.default_rng(10_000 + seed))
    truth, _ = truth_started_model(scene, obs)
    return held_out_rms(result.model, scene, test), held_out_rms(truth, scene, test), secs, obs.n_views


def _table(run, seeds, log):
    rows = ['| protocol | views | sigma (px) | held-out RMS (px) | truth-started (px) | ratio | worst ratio '
            '| within 10 % | median time (s) |',
            '| --- | --- | --- | --- | --- | --- | --- | --- | --- |']
    verdict = []
    for pname, fractions in PROTOCOLS.items():
        for sigma in SIGMAS:
            res = np.array([run(fractions, sigma, seed)[:4] for seed in range(seeds)])
            held, limit, secs, views = np.median(res, axis=0)
            ratios = res[:, 0] / res[:, 1]
            within = int((ratios <= 1.10).sum())
            rows.append(f'| {pname} | {int(views)} | {sigma} | {held:.3f} | {limit:.3f} | {held / limit:.3f} | '
                        f'{ratios.max():.2f} | {within}/{seeds} | {secs:.2f} |')
            verdict.append((pname, sigma, held, limit))
            log(rows[-1])
    return rows, verdict


def _timing(runs):
    """40 poses x 7 markers: 6 angles per joint (36) + the zero reference 4 times, sigma = 0.5."""
    from sim_bridge.testing.sim_rig import SimRig
    rig = SimRig.open(str(config_file('scene_puma.yaml')), zero_task='home')
    rig.amplitudes = rig.amplitudes * 0.5
    poses = rig.protocol((-1.0, -2 / 3, -1 / 3, 1 / 3, 2 / 3, 1.0))
    poses = np.vstack([poses, np.repeat(poses[:1], 3, axis=0)])
    times, held = [], []
    for seed in range(runs):
        obs = rig.observations(poses, 0.5, np.random.default_rng(100 + seed))
        t0 = time.perf_counter()
        result = calibrate(obs)
        times.append(time.perf_counter() - t0)
        held.append(rig.held_out_rms(result.model, rig.random_poses(50, np.random.default_rng(seed))))
    rig.close()
    return len(poses), obs.n_markers, times, held, result.stages


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--seeds', type=int, default=20)
    parser.add_argument('--timing-runs', type=int, default=7)
    parser.add_argument('--skip-analytic', action='store_true')
    args = parser.parse_args()
    from sim_bridge.testing.scenes import puma_scene
    from sim_bridge.testing.sim_rig import SimRig

    log = print
    rig = SimRig.open(str(config_file('scene_puma.yaml')), zero_task='home')
    rig.amplitudes = rig.amplitudes * 0.5       # the paper's 30-60 deg take markers out of this rig's view
    amp_deg = np.round(np.degrees(rig.amplitudes), 1).tolist()
    sim_rows, sim_verdict = _table(lambda f, s, seed: _sim_case(rig, f, s, seed), args.seeds, log)
    rig.close()
    body = [f'Simulated paper rig (`config/scene_puma.yaml`: 1 m away, 20 cm baseline, f = 1000 px, 7 markers), '
            f'zero reference = task `home`, trial amplitudes {amp_deg} deg (half the paper\'s 30, 20, 30, 40, 60, 60: '
            f'with the full ones joint 2 takes the markers out of the images of this rig). {args.seeds} seeds, '
            f'50 held-out configurations each.', '', *sim_rows, '']
    if not args.skip_analytic:
        scene = puma_scene('paper')
        an_rows, an_verdict = _table(lambda f, s, seed: _analytic_case(scene, f, s, seed), args.seeds, log)
        body += ['Analytic PUMA-like scene of the tests (`sim_bridge/testing/scenes.py`: rig 2.2 m away, 0.3 m '
                 'baseline, f = 1000 px), the paper\'s full trial amplitudes 30, 20, 30, 40, 60, 60 deg.', '',
                 *an_rows, '']
    else:
        an_verdict = []
    n_poses, n_markers, times, held, stages = _timing(args.timing_runs)
    med = float(np.median(times))
    stage_times = ', '.join(f'{s["name"]} {s["seconds"]:.2f} s' for s in stages)
    body += [f'Calibration time, {n_poses} poses x {n_markers} markers (6 angles per joint + the zero reference 4 '
             f'times, sigma = 0.5 px), {args.timing_runs} runs: median **{med:.2f} s** (min {min(times):.2f}, max '
             f'{max(times):.2f}); held-out RMS median {np.median(held):.3f} px. Stages of the last run: {stage_times}. '
             f'Target <= 5 s: {"met" if med <= 5 else "NOT met"}.', '']
    multi = [(s, h, lim) for p, s, h, lim in sim_verdict + an_verdict if p.startswith('multi')]
    ok_sigma = all(h <= s for s, h, _ in multi)
    ok_limit = all(h <= 1.10 * lim for _, _, h, lim in sim_verdict + an_verdict)
    body += [f'Targets: multi-angle held-out <= 1.0 x sigma: {"met" if ok_sigma else "NOT met"}; every median within '
             f'10 % of its truth-started limit: {"met" if ok_limit else "NOT met"}. The paper\'s one motion per joint '
             'leaves the model under-determined (its truth-started limit is several times sigma): more angles per '
             'joint, not a better solver, is what brings the error down to the noise.']
    text = '\n'.join(body)
    write_section('calibration', 'Calibration: held-out prediction error and time (issue 5)', text,
                  command=f'python benchmarks/bench_calibration.py --seeds {args.seeds}')
    print(text)


if __name__ == '__main__':
    main()
