"""Extraction of a recorded run (acquisition views, servo phase) and the offline analysis.

The run is simulated without ROS (sim_bridge/testing/run_bag.py): the acquisition's true views are known, so the
views rebuilt from the bag must equal them, and the calibration re-run on them must reproduce the
model recorded in the run.
"""
from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from projective_servo.bag import BagWriter, qos_profile
from projective_servo.bag.extract import (
    ClockTrack,
    CommandTrack,
    FeatureTrack,
    JointTrack,
    RunData,
    acquisition_observations,
    load_run,
    stationary_segments,
)
from projective_servo.bag.servoing import capture_log_times, servo_phase, servo_window
from projective_servo.cli import main as cli
from projective_servo.commands.analyze import analyze
from projective_servo.errors import BagError
from sim_bridge.testing.run_bag import COMMAND_DELAY_NS, FEATURE_DELAY_NS, JOINT_DELAY_NS, T0, write_run_bag


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp('run') / 'bag'
    return write_run_bag(path, np.random.default_rng(11))


def test_views_rebuilt_from_the_bag_equal_the_acquisition(recorded, caplog):
    with caplog.at_level(logging.WARNING, logger='projective_servo.bag'):
        run = load_run(recorded.path)
    assert '/mystery' in run.skipped  # unknown type: skipped, the rest extracted
    truth = recorded.observations
    obs = acquisition_observations(run)
    assert obs.joint_names == truth.joint_names and obs.kinds == truth.kinds
    np.testing.assert_allclose(obs.zero_reference, truth.zero_reference)
    np.testing.assert_allclose(obs.q, truth.q, atol=1e-12)  # the poses, in order, and only them
    # a pose lasts until the next motion, so a frame or two after the calibrator's may be averaged
    # in: the views agree far inside the noise (sigma 0.3 px per frame)
    np.testing.assert_allclose(obs.left, truth.left, atol=0.1)
    np.testing.assert_allclose(obs.right, truth.right, atol=0.1)
    # with the calibrator's frame count, the very frames it averaged
    exact = acquisition_observations(run, frames_per_pose=recorded.hold_frames)
    np.testing.assert_allclose(exact.left, truth.left, atol=1e-9)
    np.testing.assert_allclose(exact.right, truth.right, atol=1e-9)


def test_views_named_by_the_model_are_the_calibrators(recorded):
    """A model whose quality names the frames of each view it kept (the calibrator's view_stamps) gives
    exactly those views: a dropped pose stays out, each view averages only its named frames."""
    import copy
    run = load_run(recorded.path)
    three = acquisition_observations(run, frames_per_pose=3)          # the still stretches' first 3 frames
    stamps = run.features.stamps
    windows = []
    for q in recorded.observations.q:                                  # each view's first 3 frame stamps
        js = run.joints
        still = np.flatnonzero(np.all(np.abs(js.position - q) < 1e-12, axis=1) & (np.abs(js.velocity) < 1e-9).all(1))
        held = stamps[(stamps >= js.stamps[still].min()) & (stamps <= js.stamps[still].max())]
        windows.append([float(held[0]), float(held[2])])
    model = copy.deepcopy(recorded.model)
    keep = [i for i in range(len(windows)) if i != 2]                  # the calibrator dropped pose 3
    model.quality['view_stamps'] = [windows[i] for i in keep]
    obs = acquisition_observations(run, model=model)
    np.testing.assert_allclose(obs.q, recorded.observations.q[keep], atol=1e-12)
    np.testing.assert_allclose(obs.left, three.left[keep], atol=1e-9)
    np.testing.assert_allclose(obs.right, three.right[keep], atol=1e-9)
    model.quality['view_stamps'] = 'not stamps'                        # unreadable: every still stretch
    assert acquisition_observations(run, model=model).n_views == len(windows)


def test_servo_phase(recorded):
    run = load_run(recorded.path)
    phase = servo_phase(run)
    assert len(phase.commands) == recorded.commands
    assert phase.final_state == recorded.servo_states[-1].name.lower()
    assert phase.error_norm[-1] < phase.error_norm[0] / 20
    assert phase.goal is not None and 'error' in phase.goal_source
    # the goal rebuilt from frame - error sits where the servo converged
    last = phase.features.frame(len(phase.features) - 1).select(phase.goal.ids)
    assert np.nanmax(np.abs(last.left - phase.goal.left)) < 3.0
    # frame received -> command received: COMMAND_DELAY of the fixture; stamp -> command received:
    # the stamps are simulated time, placed on the log clock by /clock (received at the instant)
    np.testing.assert_allclose(phase.latencies_ms, COMMAND_DELAY_NS * 1e-6, atol=1e-6)
    assert phase.stamp_clock == 'simulated (/clock)' and len(phase.stamp_latencies_ms) == len(phase.commands)
    np.testing.assert_allclose(phase.stamp_latencies_ms, (FEATURE_DELAY_NS + COMMAND_DELAY_NS) * 1e-6, atol=1e-6)
    assert phase.joints is not None and len(phase.joints) >= len(phase.commands) - 1


def test_analyze_reproduces_the_recorded_model_and_writes_the_report(recorded, tmp_path, capsys):
    out = tmp_path / 'report'
    assert cli(['analyze', str(recorded.path), '--out', str(out)]) == 0
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['acquisition']['views'] == recorded.observations.n_views
    assert summary['calibration']['prediction_gap_px'] < 0.05  # ~ the same views -> the same model
    assert summary['servo']['final_state'] == 'converged'
    assert summary['servo']['error_final_px'] < summary['servo']['error_initial_px']
    for fig in ('fig2_features.png', 'fig4_joints.png', 'fig5_error.png', 'calibration_residuals.png', 'latency.png'):
        assert (out / fig).stat().st_size > 5000 and fig in summary['figures']
        assert f']({fig})' in (out / 'report.md').read_text()
    assert '/mystery' in summary['skipped_topics']
    assert summary['analysis_seconds'] < 120
    stamp_lat = summary['servo']['latency_stamp_to_command_ms']
    frame_lat = summary['servo']['latency_frame_to_command_ms']
    assert stamp_lat['median'] == pytest.approx(6.0, abs=1e-6) and stamp_lat['clock'] == 'simulated (/clock)'
    assert frame_lat['median'] == pytest.approx(2.0, abs=1e-6)
    assert stamp_lat['count'] == frame_lat['count'] == recorded.commands
    report = (out / 'report.md').read_text()
    assert 'frame header stamp -> command received' in report and 'feature frame received -> command received' in report


@pytest.mark.parametrize('clock, wall_stamps, expected_clock, expected_ms', [
    (False, True, 'wall clock', (FEATURE_DELAY_NS + COMMAND_DELAY_NS) * 1e-6),
    # simulated stamps without /clock: the joint states (received JOINT_DELAY after the instant)
    (False, False, 'simulated (joint states)', (FEATURE_DELAY_NS + COMMAND_DELAY_NS - JOINT_DELAY_NS) * 1e-6),
])
def test_stamp_latency_on_each_clock(recorded, tmp_path, clock, wall_stamps, expected_clock, expected_ms):
    run = write_run_bag(tmp_path / 'bag', np.random.default_rng(5), hold_frames=4, move_frames=4, servo_frames=15,
                        model=recorded.model, clock=clock, wall_stamps=wall_stamps)
    phase = servo_phase(load_run(run.path))
    assert phase.stamp_clock == expected_clock
    assert len(phase.stamp_latencies_ms) == len(phase.commands) == run.commands
    np.testing.assert_allclose(phase.stamp_latencies_ms, expected_ms, atol=1e-3)
    np.testing.assert_allclose(phase.latencies_ms, COMMAND_DELAY_NS * 1e-6, atol=1e-6)


def test_capture_log_times_interpolates_between_clock_messages():
    # /clock at 0, 0 (repeated), 0.1, 0.2 s received at T0 + 1, 2, 11, 21 ms
    clock = ClockTrack(np.array([T0 + 1_000_000, T0 + 2_000_000, T0 + 11_000_000, T0 + 21_000_000]),
                       np.array([0, 0, 100_000_000, 200_000_000]))
    run = RunData(None, None, None, None, [], None, {}, [], {}, 'test', clock)
    times, how = capture_log_times(run, [0.0, 0.05, 0.2, 0.3], ref_ns=T0)
    assert how == 'simulated (/clock)'
    np.testing.assert_allclose(times[:3], [1_000_000, 6_000_000, 21_000_000])  # first receipt of a value
    assert np.isnan(times[3])  # after the last /clock: unknown


def test_bag_without_acquisition_is_a_clear_error(tmp_path):
    bag = tmp_path / 'servo_only'
    with BagWriter(bag) as w:
        w.add_topic('/chatter', 'std_msgs/msg/String', [qos_profile()])
        w.write('/chatter', b'\x00\x01\x00\x00\x03\x00\x00\x00hi\x00', 1)
    with pytest.raises(BagError, match='no feature frames'):
        acquisition_observations(load_run(bag))
    with pytest.raises(BagError, match='no servo phase'):
        servo_phase(load_run(bag))
    with pytest.raises(BagError, match='no feature frames|no acquisition'):
        analyze(bag, tmp_path / 'out')
    empty = tmp_path / 'empty'
    BagWriter(empty).close()
    with pytest.raises(BagError, match='holds no messages'):
        load_run(empty)


def test_run_without_trial_motions_names_what_is_missing(recorded, tmp_path):
    run = load_run(recorded.path)
    run.trajectory_commands.log_times = run.trajectory_commands.log_times[:0]
    run.trajectory_commands.values = []
    with pytest.raises(BagError, match='no acquisition phase.*joint_trajectory'):
        acquisition_observations(run)


def test_stationary_segments():
    t = np.arange(20) * 0.1
    pos = np.concatenate([np.zeros(6), np.linspace(0, 1, 6), np.ones(8)])[:, None]
    vel = np.concatenate([np.zeros(6), np.ones(6), np.zeros(8)])[:, None]
    js = JointTrack(t, (t * 1e9).astype(np.int64), ['j'], pos, vel)
    assert stationary_segments(js) == [(0, 6), (12, 20)]
    assert stationary_segments(js, min_duration=0.6) == [(12, 20)]


def test_run_folder_uses_its_model_file(recorded, tmp_path):
    import shutil
    run_dir = tmp_path / 'demo-run'
    shutil.copytree(recorded.path, run_dir / 'bag')
    recorded.model.save(run_dir / 'MODEL.yaml')
    summary = analyze(run_dir, calibrate=False, log=lambda *_: None)
    assert summary['recorded_model'].endswith('MODEL.yaml')
    assert (run_dir / 'report' / 'report.md').exists() and 'calibration' not in summary
    assert summary['servo']['final_state'] == 'converged'
    with pytest.raises(BagError, match='neither a run folder'):
        analyze(tmp_path, calibrate=False)


def _commands_run(times, values, statuses=()):
    empty = CommandTrack(np.zeros(0, np.int64), [])
    return RunData(None, None, CommandTrack(np.array(times, np.int64), [np.array(v, float) for v in values]),
                   empty, [], empty, {'/servo/status': list(statuses)}, [], {}, 'test')


def test_servo_window_from_status_or_nonzero_commands():
    # zeros on every frame while idle (publish_when_idle), commands before their statuses
    times = [10, 20, 30, 40, 50, 60, 70]
    values = [[0.0], [0.0], [1.0], [0.5], [0.0], [0.0], [0.0]]
    assert servo_window(_commands_run(times, values)) == (30, 40)
    statuses = [(t + 1, 0, '', {'state': s}) for t, s in
                zip(times, ['idle', 'idle', 'running', 'running', 'converged', 'idle', 'idle'])]
    start, end = servo_window(_commands_run(times, values, statuses))
    assert [t for t in times if start <= t <= end] == [30, 40, 50]  # the stretch and how it ended
    with pytest.raises(BagError, match='every command'):
        servo_window(_commands_run(times, [[0.0]] * 7))


def test_servo_phase_counts_the_closing_command_the_recorder_logged_late():
    """The recorder takes topics in its own order: the closing update's command (published before its
    status) may be logged after that status and the next one. The servo's count of published commands
    in its status (``commands``) still gives the stretch every command it published, and no other."""
    ids = np.array([0])
    features = FeatureTrack(np.arange(8) * 0.05, np.array([10, 20, 30, 40, 50, 60, 70, 80], np.int64), ids,
                            np.zeros((8, 1, 2)), np.zeros((8, 1, 2)))
    # commands of the updates at 30 and 40, the closing (converged) one logged late at 58, then a later
    # stretch's first command
    commands = CommandTrack(np.array([31, 41, 58, 95], np.int64), [np.array([v]) for v in (1.0, 0.5, 0.0, 0.2)])
    states = [(21, 'idle', 0), (25, 'running', 0), (32, 'running', 1), (42, 'running', 2), (51, 'converged', 3),
              (55, 'converged', 3), (90, 'idle', 3)]
    statuses = [(t, 0, '', {'state': st, 'commands': str(c)}) for t, st, c in states]
    empty = CommandTrack(np.zeros(0, np.int64), [])
    run = RunData(features, None, commands, empty, [], empty, {'/servo/status': statuses}, [], {}, 'test')
    phase = servo_phase(run)
    assert phase.commands.log_times.tolist() == [31, 41, 58] and phase.final_state == 'converged'
    for _t, _l, _m, values in statuses:        # a bag without the count: receive times only, the late one lost
        del values['commands']
    assert servo_phase(run).commands.log_times.tolist() == [31, 41]


def _compensated_run(measured: bool) -> RunData:
    """A servo phase of 20 frames whose published (compensated) stacks swing while the measured ones decay."""
    n = 20
    t = np.arange(n, dtype=np.int64) * 100 + 100
    features = FeatureTrack(t * 1e-9, t, np.array([0]), np.zeros((n, 1, 2)), np.zeros((n, 1, 2)))
    joints = JointTrack(t * 1e-9, t + 1, ['j1'], np.linspace(0.0, 0.2, n)[:, None], np.zeros((n, 1)))
    commands = CommandTrack(t + 3, [np.array([0.1])] * n)
    states = [(50, 'idle', 0)] + [(int(t[k]) + 5, 'running' if k < n - 1 else 'converged', k + 1) for k in range(n)]
    statuses = [(time, 0, '', {'state': st, 'commands': str(c), 'markers_used': '0'}) for time, st, c in states]
    decay = [100.0 * 0.8 ** k * np.array([1.0, 0.5, 1.0, 0.5]) for k in range(n)]
    swings = [e * (1.6 if k % 2 and k > 6 else 1.0) for k, e in enumerate(decay)]   # the prediction's growths
    empty = CommandTrack(np.zeros(0, np.int64), [])
    stacks = CommandTrack(t + 7, swings)
    return RunData(features, joints, commands, empty, [], stacks, {'/servo/status': statuses}, [], {}, 'test',
                   servo_measured_errors=CommandTrack(t + 8, decay) if measured else empty)


def test_the_loop_figures_are_taken_on_the_measured_error_when_recorded():
    """The compensated stack (/servo/error) is the servo's prediction: its growths are not the images'. The
    figures take /servo/measured_error when the bag has it, else (an older servo's bag) /servo/error."""
    from projective_servo.bag.servoing import phase_quality
    from projective_servo.commands.analyze import loop_figures
    run = _compensated_run(measured=True)
    phase = servo_phase(run)
    assert len(phase.measured_errors) == len(phase.errors) == 20
    quality, _ = phase_quality(run, phase, 2.0, q_goal=[0.2])
    assert quality.growths == 0
    loop = loop_figures(run, phase, [0.2], 2.0)['loop']
    assert loop['error_stack'].startswith('measured (/servo/measured_error)') and loop['growths'] == 0
    older = _compensated_run(measured=False)
    quality, _ = phase_quality(older, servo_phase(older), 2.0, q_goal=[0.2])
    assert quality.growths >= 4
    assert loop_figures(older, servo_phase(older), [0.2], 2.0)['loop']['error_stack'].endswith('(/servo/error)')
    # Fig. 5 plots the same stacks
    from projective_servo.commands.analyze import error_series
    t, comps, norms, which = error_series(phase)
    assert which.startswith('measured') and comps.shape == (20, len(phase.measured_errors.values[0]))
    np.testing.assert_allclose(norms, [np.linalg.norm(e) for e in phase.measured_errors.values])
    assert not np.allclose(norms, [np.linalg.norm(e) for e in phase.errors.values])
    assert error_series(servo_phase(older))[3].endswith('(/servo/error)')


def test_the_summary_error_norms_are_those_of_the_figures(tmp_path):
    """summary.json's initial and final error norms (and the report's line) are of the stacks Fig. 5 and the
    loop figures are taken on: the measured ones when recorded, not the compensated prediction."""
    from projective_servo.commands.analyze import _servo_section
    for measured in (True, False):
        run = _compensated_run(measured)
        phase = servo_phase(run)
        stacks = phase.measured_errors if measured else phase.errors
        summary, lines = {}, []
        _servo_section(run, tmp_path, summary, lines, lambda _msg: None, '', q_goal=[0.2], tolerance_px=2.0)
        servo = summary['servo']
        assert servo['error_initial_px'] == pytest.approx(np.linalg.norm(stacks.values[0]))
        assert servo['error_final_px'] == pytest.approx(np.linalg.norm(stacks.values[-1]))
        assert servo['error_stack'] == servo['loop']['error_stack']
        assert servo['error_stack'].endswith('(/servo/measured_error)' if measured else '(/servo/error)')
        assert any(line.startswith(f'Image error norm, {servo["error_stack"]}: ') for line in lines)
        if measured:    # the compensated (published) final stack is 1.6 times the measured one
            assert servo['error_final_px'] == pytest.approx(np.linalg.norm(phase.errors.values[-1]) / 1.6)


@pytest.mark.parametrize('frames', [0, -1, 2.5, True])
def test_frames_per_pose_must_be_a_whole_number_of_frames(recorded, frames):
    from projective_servo.errors import InputError
    with pytest.raises(InputError, match='frames_per_pose must be a whole number >= 1'):
        acquisition_observations(load_run(recorded.path), frames_per_pose=frames)


def test_loop_figures_of_the_servo_phase(recorded, tmp_path):
    """Overshoot against the taught configuration, deviation and growths as loop_quality computes them."""
    from projective_servo.bag.servoing import goal_configuration, phase_errors, phase_quality, stage_latencies
    from projective_servo.loop_quality import error_growths, joint_overshoot, path_deviation
    run = load_run(recorded.path)
    phase = servo_phase(run)
    q_star, source = goal_configuration(run, phase)
    assert source == 'the joint reading when the goal was captured'
    np.testing.assert_allclose(q_star, recorded.q_goal, atol=1e-12)   # the arm stood at the goal then
    quality, _ = phase_quality(run, phase, 2.0)
    expected = joint_overshoot(phase.joints.position, recorded.q_goal)
    np.testing.assert_allclose([np.nan if x is None else x for x in quality.overshoot], expected, equal_nan=True)
    _times, errors = phase_errors(phase)
    assert len(errors) == recorded.commands
    assert (quality.deviation_px, quality.past_zero_px) == path_deviation(errors)
    assert quality.growths == error_growths(np.linalg.norm(errors, axis=1))
    assert quality.settling_s > 0
    # the given q_goal wins, the final reading is the last resort
    assert goal_configuration(run, phase, q_goal=[0.0] * 6)[1].startswith('given')
    stages = stage_latencies(run, phase)
    assert 'image_left' not in stages     # no images in this bag
    np.testing.assert_allclose(stages['features'], FEATURE_DELAY_NS * 1e-6, atol=1e-6)
    np.testing.assert_allclose(stages['command'], (FEATURE_DELAY_NS + COMMAND_DELAY_NS) * 1e-6, atol=1e-6)


def test_analyze_reports_the_loop_and_the_synchronous_decay(recorded, tmp_path):
    out = tmp_path / 'report'
    reference = {'method': 'projective-paper', 'task': 'translate', 'iterations': 3,
                 'error_norm_px': [100.0, 80.0, 64.0], 'deviation_px': 1.0}
    (tmp_path / 'sync.json').write_text(json.dumps(reference))
    q_goal = ','.join(map(str, recorded.q_goal))
    assert cli(['analyze', str(recorded.path), '--out', str(out), '--no-calibrate', '--q-goal', q_goal,
                '--reference', str(tmp_path / 'sync.json')]) == 0
    summary = json.loads((out / 'summary.json').read_text())
    loop = summary['servo']['loop']
    assert loop['goal_configuration'].startswith('given') and loop['tolerance_px'] == 2.0
    assert loop['growths'] >= 0 and loop['deviation_px'] >= 0 and len(loop['overshoot']) == 6
    stages = summary['servo']['latency_by_stage_ms']
    assert stages['features']['median'] == pytest.approx(FEATURE_DELAY_NS * 1e-6, abs=1e-6)
    assert summary['servo']['synchronous']['task'] == 'translate'
    assert 'decay.png' in summary['figures'] and (out / 'decay.png').stat().st_size > 5000
    report = (out / 'report.md').read_text()
    assert 'from the straight line to the goal' in report and 'image stamp -> features received' in report
    # a wrong-length goal configuration is said, the rest analysed
    out2 = tmp_path / 'report2'
    assert cli(['analyze', str(recorded.path), '--out', str(out2), '--no-calibrate', '--q-goal', '0.1,0.2']) == 0
    summary = json.loads((out2 / 'summary.json').read_text())
    assert summary['servo']['loop'] is None and 'decay.png' in summary['figures']
    assert 'goal configuration has 2 joints' in (out2 / 'report.md').read_text()


def test_analyze_refuses_a_bad_reference_or_goal(recorded, tmp_path, capsys):
    (tmp_path / 'bad.json').write_text('{"no": 1}')
    with pytest.raises(SystemExit) as exc:
        cli(['analyze', str(recorded.path), '--out', str(tmp_path / 'r'), '--q-goal', 'a,b'])
    assert exc.value.code == 2 and 'comma-separated joint values' in capsys.readouterr().err
    assert cli(['analyze', str(recorded.path), '--out', str(tmp_path / 'r'), '--reference',
                str(tmp_path / 'bad.json')]) != 0
    assert 'error_norm_px' in capsys.readouterr().err


def test_image_stamps_are_read_from_the_serialized_header(tmp_path):
    from projective_servo.bag.extract import IMAGE_TOPICS
    from projective_servo.bag.servoing import stage_latencies
    frame = bytes(4 * 4 * 3)
    rec = write_run_bag(tmp_path / 'bag', np.random.default_rng(3), hold_frames=3, move_frames=3, servo_frames=10,
                        images=([frame], [frame]), image_size=(4, 4))
    run = load_run(rec.path)
    stamps, logs = run.image_stamps[IMAGE_TOPICS[0]]
    np.testing.assert_allclose(stamps, run.joints.stamps, atol=1e-9)   # one image per frame, stamped as it
    stages = stage_latencies(run, servo_phase(run))
    np.testing.assert_allclose(stages['image_left'], 2.0, atol=1e-6)   # the fixture's image delay, 2 ms
    np.testing.assert_allclose(stages['image_right'], 2.0, atol=1e-6)
