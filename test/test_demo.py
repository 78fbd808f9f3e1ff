"""The main job end to end: `projective-servo demo`, every node in its own process, over DDS.

Acquisition (trial motions -> projective model), teach-by-showing, servoing to convergence,
bag recording and its offline analysis. Final joint errors are judged against the Cramér–Rao
bound of the same scene and noise (doc/servo_accuracy.md), not fixed degrees.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from projective_servo.model import ProjectiveModel

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.slow
@pytest.mark.parametrize('mode, sigma', [('ideal_features', 0.5), ('images', 0.25)])
def test_demo_calibrates_teaches_and_converges(ros_domain, tmp_path, mode, sigma):
    out = tmp_path / 'run'
    args = [sys.executable, '-m', 'projective_servo.cli', 'demo', '--out', str(out), '--servo-timeout', '60']
    if mode == 'ideal_features':
        args += ['--ideal-features', '--noise', str(sigma)]
    # images: rendered frames and the tracker, whose error is specified as 0.25 px (median); the
    # bound below uses that figure as its sigma
    proc = subprocess.run(args, cwd=REPO, env=dict(os.environ), capture_output=True, text=True, timeout=480)
    summary = json.loads((out / 'demo.json').read_text())
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert summary['calibration_ok'] and summary['goal_ok'] and summary['servo_state'] == 'converged'
    assert 10 <= summary['iterations'] <= 80
    model = ProjectiveModel.load(out / 'MODEL.yaml')
    assert model.joint_names == summary['joints'] and model.known.all()
    assert model.quality['rms_px'] < 2 * sigma

    from sim_bridge.evaluation import joint_error_bound
    from sim_bridge.world import StereoArmWorld
    with StereoArmWorld(render=False) as world:
        bound = joint_error_bound(world, summary['q_goal'], sigma, frames=1)   # per frame, at the goal
    error = np.abs(np.subtract(summary['q_final'], summary['q_goal']))
    assert (error < 4 * bound).all(), f'joint errors {np.degrees(error)} deg vs bound {np.degrees(bound)} deg'

    # how the servo moved, against the taught configuration, beside the synchronous study (doc/live_loop.md)
    loop = summary['loop']
    assert loop['goal_configuration'].startswith('given') and loop['settling_s'] > 0
    assert loop['error_stack'].startswith('measured')          # the servo's ~/measured_error, recorded
    assert len(loop['overshoot']) == len(summary['joints']) and loop['deviation_px'] > 0
    assert summary['synchronous']['state'] == 'converged' and summary['synchronous']['deviation_px'] > 0
    stages = summary['latency_by_stage_ms']
    assert {'features', 'command'} <= set(stages)
    assert stages['features']['median'] <= stages['command']['median']

    # the offline analysis of the run's bag agrees with what the nodes did
    report = out / 'report'
    assert (report / 'report.md').is_file() and (report / 'fig5_error.png').stat().st_size > 1000
    analysis = json.loads((report / 'summary.json').read_text())
    assert analysis['skipped_topics'] == {}
    views = int(summary['calibration'].split(' views')[0].split()[-1])
    # the bag holds every pose the arm stood at; the model names the frames of the views the calibrator
    # kept (quality.view_stamps: its trial plan dropped those that lost markers): the same views
    rebuilt = analysis['acquisition']['views']
    assert len(model.quality['view_stamps']) == views
    assert views == rebuilt, (f"the bag rebuilt {rebuilt} views of the model's {views} (frames "
                              f"{model.quality['view_stamps']}); demo log: {summary['log']}")
    assert analysis['acquisition']['joints'] == summary['joints']
    assert 0 < summary['acquisition_sim_seconds'] < summary['acquisition_seconds'] * 3
    calibration = analysis['calibration']
    assert 'error' not in calibration and calibration['prediction_gap_px'] < 0.05
    assert len(calibration['per_view_rms_px']) == rebuilt
    servo = analysis['servo']
    assert servo['final_state'] == 'converged' and servo['commands'] >= summary['iterations']
    assert servo['error_final_px'] < servo['error_initial_px'] / 20
    np.testing.assert_allclose(servo['q_final'], summary['q_final'], atol=1e-3)
    stamp_latency, frame_latency = servo['latency_stamp_to_command_ms'], servo['latency_frame_to_command_ms']
    # measured, in ms of the simulated clock: a units check, not a speed figure (that is bench_servo_latency's)
    assert stamp_latency['clock'] == 'simulated (/clock)' and 0 < stamp_latency['median'] < 10_000
    assert 0 <= frame_latency['median'] <= stamp_latency['median']
    assert {'fig2_features.png', 'fig4_joints.png', 'fig5_error.png', 'calibration_residuals.png',
            'latency.png'} <= set(analysis['figures'])


def test_shipped_params_give_the_nodes_only_what_the_readme_gives_them(tmp_path):
    import argparse

    from projective_servo.commands import demo
    parser = argparse.ArgumentParser()
    demo.add_arguments(parser)
    args = parser.parse_args(['--shipped-params', '--servo-param', 'latency_compensation=false'])
    specs = {s.executable: s for s in demo.node_specs(args, tmp_path, ['joint1'], 'bent_paper')}
    assert specs['sim_node'].parameters == {'start_task': 'bent_paper'}
    assert specs['tracker_node'].parameters == {'use_sim_time': True}
    assert specs['calibrator_node'].parameters == {'model_path': str(tmp_path / 'MODEL.yaml'), 'use_sim_time': True}
    # the servo: the shipped input_timeout, not the demo's; the user's --servo-param still applies
    assert specs['servo_node'].parameters == {'use_sim_time': True, 'latency_compensation': False}
    for name in ('calibrator_node', 'servo_node'):
        assert [p.name for p in specs[name].extra_params_files] == ['puma560.yaml'], name
    assert 'input_timeout' in demo.node_specs(parser.parse_args([]), tmp_path, ['joint1'], 'x')[-1].parameters
