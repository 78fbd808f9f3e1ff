"""Time one control cycle of the core: image Jacobian (eq. 46) + servo law, 6 joints x 7 points.

The laws are the controller's, called as `ServoController.step` calls them (its default damping,
scaled velocity limits and task rank): `projective_servo.model_law.model_law` (the default, ``law:
model``), warm-started from the previous frame's joint target and with the horizon search on (the
controller's ``divergence_growth_px``), along servo runs toward a goal (a new random start every 40
frames, 30 frames per second), and `projective_servo.control.servo_law` (eq. 47,
``law: image``) on random configurations and errors.

Usage: python benchmarks/bench_control_cycle.py [--repeats N]
Writes the 'control_cycle' section of BENCHMARKS.md.
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np

from benchmarks.report import write_section
from projective_servo.control import servo_law
from projective_servo.model import ProjectiveModel
from projective_servo.model_law import model_law
from projective_servo.projection import stack_views
from projective_servo.servo import ServoConfig
from sim_bridge.testing.synthetic import projective_scene

WARM_UP = 100
RUN_FRAMES = 40      # frames of one servo run before a new random start
FRAME_DT = 1 / 30


def _image_law_cycles(model, cfg, markers, repeats, rng) -> dict:
    qs = rng.uniform(-0.5, 0.5, (64, model.n_joints))
    errors = rng.normal(size=(64, 4 * len(markers)))
    times: dict = {'jacobian': [], 'image law': [], 'cycle, image law': []}
    for i in range(repeats):
        q, e = qs[i % 64], errors[i % 64]
        t0 = time.perf_counter()
        J = model.image_jacobian(q, markers)
        t1 = time.perf_counter()
        servo_law(J, e, cfg.gain, cfg.singular_threshold, cfg.max_damping, cfg.scaled_velocity_limits, cfg.rank)
        t2 = time.perf_counter()
        times['jacobian'].append(t1 - t0)
        times['image law'].append(t2 - t1)
        times['cycle, image law'].append(t2 - t0)
    return times


def _model_law_cycles(model, cfg, markers, repeats, rng) -> tuple[dict, float, float]:
    """The default cycle along servo runs; also the fractions of frames whose solve converged and that took a
    shorter horizon."""
    n = model.n_joints
    q_goal = rng.uniform(-0.3, 0.3, n)
    goal = stack_views(*model.predict(q_goal, markers))
    times: dict = {'model law': [], 'cycle, model law (the default)': []}
    converged = shorter = 0
    q = target = None
    for i in range(repeats):
        if i % RUN_FRAMES == 0:
            q, target = q_goal + rng.uniform(-0.5, 0.5, n), None
        e = stack_views(*model.predict(q, markers)) - goal
        t0 = time.perf_counter()
        J = model.image_jacobian(q, markers)
        t1 = time.perf_counter()
        law, step = model_law(model, q, e, markers, J, cfg.gain, cfg.scaled_velocity_limits, cfg.rank, None,
                              None if target is None else target - q, cfg.singular_threshold, cfg.max_damping,
                              None, cfg.divergence_growth_px)
        t2 = time.perf_counter()
        target = q + step.delta
        converged += bool(step.converged)
        shorter += step.horizon < 1
        q = q + FRAME_DT * law.qdot
        times['model law'].append(t2 - t1)
        times['cycle, model law (the default)'].append(t2 - t0)
    return times, converged / repeats, shorter / repeats


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--repeats', type=int, default=20000)
    args = parser.parse_args()
    load = os.getloadavg()[0]
    rng = np.random.default_rng(0)
    P_l, P_r, G, M0, _ = projective_scene(rng)
    model = ProjectiveModel(joints=[{'name': f'j{k}', 'type': 'revolute'} for k in range(6)],
                            zero_reference=np.zeros(6), P_left=P_l, P_right=P_r, generators=G, points=M0)
    cfg = ServoConfig(joints=tuple(f'j{k}' for k in range(6)), velocity_limits=1.0)
    markers = list(range(7))
    times = _image_law_cycles(model, cfg, markers, args.repeats, rng)
    model_times, converged, shorter = _model_law_cycles(model, cfg, markers, args.repeats, rng)
    times.update(model_times)
    rows = ['| part | median (us) | p90 (us) | p99 (us) |', '| --- | --- | --- | --- |']
    for name, ts in times.items():
        us = np.array(ts[WARM_UP:]) * 1e6
        rows.append(f'| {name} | {np.median(us):.1f} | {np.percentile(us, 90):.1f} | {np.percentile(us, 99):.1f} |')
    med = np.median(np.array(times['cycle, model law (the default)'][WARM_UP:])) * 1e6
    med_image = np.median(np.array(times['cycle, image law'][WARM_UP:])) * 1e6
    body = (f'`ProjectiveModel.image_jacobian(q, 7 markers)` + the law, 6 joints, {args.repeats} cycles of each law '
            f'after {WARM_UP} warm-up cycles, one process; load average {load:.1f} at the start (the machine is '
            f'shared). The model law (`model_law`, the controller\'s default) along servo runs, warm-started from '
            f'the previous frame\'s target as the controller does (a new random start every {RUN_FRAMES} frames; '
            f'{100 * converged:.1f} % of its solves converged, the others fell back to eq. 47 within the cycle; '
            f'the horizon search on, as the controller runs it: {100 * shorter:.1f} % of the frames took a shorter '
            f'horizon); '
            f'the image law (`servo_law`, eq. 47: damped least squares, velocity limits) on random configurations '
            f'and errors.\n\n' + '\n'.join(rows) +
            f'\n\nTarget: median <= 100 us per cycle. Measured median: {med:.1f} us with the default model law '
            f'({"met" if med <= 100 else "NOT met"}), {med_image:.1f} us with the image law '
            f'({"met" if med_image <= 100 else "NOT met"}).')
    write_section('control_cycle', 'Control cycle: image Jacobian + servo law (issue 2)', body,
                  command='python benchmarks/bench_control_cycle.py')
    print(body)


if __name__ == '__main__':
    main()
