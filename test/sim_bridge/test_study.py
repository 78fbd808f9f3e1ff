"""The reproduction study: acquisition -> calibration -> teaching -> servoing -> evaluation, and its report."""
import io
import json
import sys

import numpy as np
import pytest

from projective_servo.cli import main as cli_main
from projective_servo.resources import config_file
from sim_bridge.study import (
    PAPER_ERRORS_DEG,
    Case,
    DaskMissingError,
    Progress,
    RunResult,
    StudySettings,
    StudyTask,
    acquire,
    image_path_deviation,
    markdown_table,
    noise_floor_ratio,
    run_case,
    run_cases,
    servo_markers,
    stream,
    summarize,
    write_report,
)
from sim_bridge.study.report import dq20_rows, dq20_table, success_rows, success_table
from sim_bridge.world import StereoArmWorld


@pytest.fixture(scope='module')
def paper_case(world):
    """bent_paper at 0.5 px on the paper's 3 face markers: ground truth vs the two protocols' models."""
    return run_case(world, 'bent_paper', 0.5, 3, 0, methods=('calibrated', 'projective-paper', 'projective-multi'))


def test_projective_servo_reaches_the_goal_within_the_noise_bound(paper_case):
    calibrated, projective, multi = paper_case
    for r in paper_case:
        assert r.converged and r.success, r.state
        assert 20 <= r.iterations <= 60
        assert r.ratio.max() < 2.0, (r.method, r.joint_error_deg, r.bound_deg)
        # Fig. 5: the noise-free image error decays exponentially from ~200 px to below the noise
        e = np.asarray(r.true_error_rms_px)
        assert e[0] > 100 and e[-1] < 0.5
        assert np.all(e[1:20] < 0.9 * e[:19])
    # a model error moves the path, not the fixed point: both end at the same noise-set place
    for r in (projective, multi):
        np.testing.assert_allclose(r.joint_error_deg, calibrated.joint_error_deg, atol=0.2)
    # Fig. 2: the image path bends little more than the exact Jacobian's (the image manifold is curved)
    assert calibrated.image_path_deviation_px < 0.05 * e0_norm(calibrated)
    assert projective.image_path_deviation_px < calibrated.image_path_deviation_px + 5.0
    assert len(projective.q_path_deg) == projective.iterations
    info = projective.info
    assert info['views'] == 7 and info['calibration_rms_px'] < 0.6
    assert info['model_error_px'] < 2.0
    # more angles per joint, a better model (doc/measurements.md); one view lost the markers
    assert multi.info['views'] == 25 and multi.info['model_error_px'] < 0.5 * info['model_error_px']


def e0_norm(r):
    return np.linalg.norm(r.components_px[0])


def test_image_path_deviation():
    line = np.outer(np.linspace(1, 0, 5), [3.0, 4.0])
    assert image_path_deviation(line) == pytest.approx(0.0, abs=1e-12)
    bent = line + np.array([[0, 0], [0.8, -0.6], [0, 0], [0, 0], [0, 0]])     # 1 px off, perpendicular
    assert image_path_deviation(bent) == pytest.approx(1.0)
    assert np.isnan(image_path_deviation(np.zeros((0, 4))))


def test_acquisition_replaces_poses_that_lose_the_markers(world):
    q0 = world.task('bent_home')[0]
    obs, changes = acquire(world, q0, 'multi', 0.5, np.random.default_rng(0))
    # at -20 deg of joint 2 the gripper leaves the images: +20 is visited already, so -15 replaces it
    assert obs.n_views == 25 and not changes['dropped']
    ((planned, visited),) = changes['replaced']
    assert np.isclose(planned[1], 35.0) and np.isclose(visited[1], 40.0)
    assert (obs.visible.sum(axis=1) >= 5).all()
    obs7, changes7 = acquire(world, q0, 'paper', 0.5, np.random.default_rng(0))
    assert obs7.n_views == 7 and not changes7['replaced'] and not changes7['dropped']
    # the stretched 'home': the paper's +20 deg of joint 2 loses the markers, -20 deg is used
    home = world.task('home')[0]
    obs_h, changes_h = acquire(world, home, 'paper', 0.5, np.random.default_rng(0))
    ((planned, visited),) = changes_h['replaced']
    assert obs_h.n_views == 7 and np.isclose(visited[1] - planned[1], -40.0)


def test_runs_are_deterministic(world):
    a = run_case(world, 'bent_small', 0.5, 7, 3, methods=('calibrated',))[0]
    b = run_case(world, 'bent_small', 0.5, 7, 3, methods=('calibrated',))[0]
    assert a.q_final_deg == b.q_final_deg and a.iterations == b.iterations
    c = run_case(world, 'bent_small', 0.5, 7, 4, methods=('calibrated',))[0]
    assert c.q_final_deg != a.q_final_deg
    # the streams differ by purpose and noise level
    draws = {(p, s): stream(3, s, p).normal() for p in ('goal', 'servo') for s in (0.5, 0.1)}
    assert len(set(draws.values())) == 4


def test_noise_floor_and_markers(world):
    # goal averaged over 10 frames, gain 0.2 per frame: sqrt(0.1 + 0.2 / 1.8)
    assert noise_floor_ratio(10, 0.2) == pytest.approx(0.4595, abs=1e-4)
    assert servo_markers(3, world) == (0, 1, 2)
    assert servo_markers(7, world) == tuple(range(7))
    with pytest.raises(ValueError):
        servo_markers(8, world)
    assert StudySettings().tolerance_px(0.1) == pytest.approx(0.3 * np.sqrt(1.1))


def test_report_table_and_plots(paper_case, tmp_path):
    rows = summarize(paper_case)
    assert [r['method'] for r in rows] == ['calibrated', 'projective-paper', 'projective-multi']
    assert rows[0]['success_rate'] == 1.0 and len(rows[0]['joint_error_deg']) == 6
    table = markdown_table(rows)
    assert '| paper (Ruf & Horaud 1999) | 0.5 | 3 |' in table
    assert ', '.join(f'{v:.2f}' for v in PAPER_ERRORS_DEG[0.5]) in table
    assert '| projective-paper | 0.5 | 3 | 100% (1) |' in table
    path = write_report(paper_case, tmp_path, command='test')
    text = path.read_text()
    assert "Why the ``bent_*`` tasks: the scene's ``paper`` task" in text     # which task and why
    assert '| puma560_paper | named | loop | projective-multi | 0.5 | 1 | 100.0% | 100.0% |' in text
    assert '- projective-paper at 0.5 px, 3 markers: success 100% (calibrated 100%)' in text
    assert '## Noise in the acquisition only' not in text                   # no such runs
    names = ['decay_puma560_paper_sigma0.5_markers3.png', 'joints_puma560_paper_sigma0.5_markers3.png',
             'success.png', 'error_bound.png']
    for name in names:
        assert f']({name})' in text
        assert (tmp_path / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    data = json.loads((tmp_path / 'results.json').read_text())
    assert len(data['runs']) == 3 and data['summary'][1]['method'] == 'projective-paper'
    assert data['runs'][0]['scene'] == 'puma560_paper' and data['runs'][0]['noise'] == 'loop'
    assert len(data['runs'][0]['dq20_deg']) == 6
    assert data['runs'][0]['components_px'] and data['runs'][0]['q_path_deg']      # a named task keeps its traces
    random_run = RunResult(**{**data['runs'][0], 'task_family': 'random'})
    write_report([random_run], tmp_path / 'random')
    kept = json.loads((tmp_path / 'random' / 'results.json').read_text())['runs'][0]
    assert kept['components_px'] == [] and kept['q_path_deg'] == [] and kept['error_rms_px']
    RunResult(**data['runs'][0])                          # round trip of the stored runs


def test_reproduce_command(tmp_path, capsys):
    out = tmp_path / 'rep'
    puma = str(config_file('scene_puma.yaml'))
    rc = cli_main(['reproduce', '--scene', puma, '--seeds', '1', '--sigma', '0.5', '--markers', '7', '--protocol',
                   'paper', '--methods', 'calibrated', 'projective-paper', '--task', 'bent_small', '--out', str(out),
                   '--quiet', '--jobs', '1', '--random', '0', '--no-hard'])
    assert rc == 0
    assert (out / 'report.md').is_file() and (out / 'decay_puma560_paper_sigma0.5_markers7.png').is_file()
    line = 'puma560_paper loop noise projective-paper  sigma 0.5  markers 7: success 100% of 1'
    assert line in capsys.readouterr().out
    assert cli_main(['reproduce', '--scene', puma, '--task', 'nowhere', '--out', str(out)]) == 2
    assert "no task 'nowhere' in scene 'puma560_paper'" in capsys.readouterr().err
    # the default scenes are every shipped one: a PUMA task is not in the KUKA's scene
    assert cli_main(['reproduce', '--task', 'bent_small', '--out', str(out)]) == 2
    assert "no task 'bent_small' in scene 'kuka_iiwa_7r'" in capsys.readouterr().err
    assert cli_main(['reproduce', '--jobs', '0', '--out', str(out)]) == 2
    assert '--jobs must be >= 1' in capsys.readouterr().err
    assert cli_main(['reproduce', '--seeds', '0', '--out', str(out)]) == 2
    assert cli_main(['reproduce', '--gain', '0', '--out', str(out)]) == 2
    assert '--gain must be' in capsys.readouterr().err


def test_records_do_not_depend_on_the_number_of_workers():
    """1 job, 2 jobs and a local Dask cluster give the same records, in the same order."""
    pytest.importorskip('dask.distributed', reason='dask[distributed] is in requirements-dev.txt')
    scene = str(config_file('scene_puma.yaml'))
    settings = StudySettings(max_frames=40)
    with StereoArmWorld(scene, render=False) as w:
        small = StudyTask.named(w, 'bent_small')
    cases = [Case(scene, small, 0.5, 7, seed, noise, ('calibrated', 'projective-paper'), settings)
             for seed, noise in ((0, 'loop'), (1, 'acquisition'), (0, 'acquisition'))]
    out = io.StringIO()
    serial = run_cases(cases, jobs=1, stream=out)
    assert 'runs: 6/6 done' in out.getvalue() and 'calibrations: 2/2 done' in out.getvalue()
    assert [(r.seed, r.noise, r.method) for r in serial] == [
        (0, 'loop', 'calibrated'), (0, 'loop', 'projective-paper'), (1, 'acquisition', 'calibrated'),
        (1, 'acquisition', 'projective-paper'), (0, 'acquisition', 'calibrated'),
        (0, 'acquisition', 'projective-paper')]
    assert all(r.scene == 'puma560_paper' and r.task_family == 'named' for r in serial)
    for r in serial:
        assert len(r.dq20_deg) == 6 and r.converged
        if r.noise == 'acquisition':      # exact servo frames and goal: what the servo measures is the truth
            assert r.info['tolerance_px'] == 0.05
            np.testing.assert_allclose(r.error_rms_px, r.true_error_rms_px, rtol=1e-6, atol=1e-3)
        else:
            assert abs(r.error_rms_px[-1] - r.true_error_rms_px[-1]) > 0.01
    assert len({json.dumps(r.record()) for r in serial}) == 6          # the cases differ
    # and the model law on a redundant arm (a record judged from the goal's self-motion manifold)
    kuka = str(config_file('scene_kuka.yaml'))
    with StereoArmWorld(kuka, render=False) as w:
        sweep = StudyTask.named(w, 'sweep')
    cases.append(Case(kuka, sweep, 0.5, 7, 0, 'loop', ('calibrated', 'projective-model'), settings))
    serial += run_cases(cases[-1:], jobs=1, progress=False)
    assert [r.method for r in serial[-2:]] == ['calibrated', 'projective-model']
    assert any(r.converged for r in serial[-2:])
    assert all('null_space_drift_deg' in r.info for r in serial[-2:] if r.converged)
    for kwargs in ({'jobs': 2}, {'jobs': 2, 'scheduler': 'local'}):
        other = run_cases(cases, progress=False, **kwargs)
        assert [json.dumps(r.record()) for r in other] == [json.dumps(r.record()) for r in serial], kwargs


def test_calibration_does_not_depend_on_what_the_heap_held():
    """The same acquisition gives the same model to the last bit whatever memory the process freed before (the
    study's records are compared bit for bit across workers). scipy's MINPACK 'lm', once the per-joint generator
    fit's solver, did not: on the tag scene's paper protocol at 0.5 px, seed 0 (the 50 records of the default study
    that differed between --jobs 1 and 2), freed blocks of ones changed its joint 1 fit in the last digits."""
    from sim_bridge.study import learn_model
    digests = set()
    with StereoArmWorld(config_file('scene_puma_tags.yaml'), render=False) as tags:
        for value in (0.0, 1.0, 1e200):
            junk = [np.full(1000, value) for _ in range(50)]        # freed, left in the heap
            del junk
            model, _ = learn_model(tags, 'paper', 0.5, 0, StudySettings())
            digests.add(b''.join(np.ascontiguousarray(v).tobytes() for v in vars(model).values()
                                 if isinstance(v, np.ndarray)))
    assert len(digests) == 1


def test_progress_lines_without_a_terminal():
    out = io.StringIO()
    p = Progress(4, 'runs', out, every=0.0)
    p.update(1)
    p.update(3, failures=1)
    lines = out.getvalue().splitlines()
    assert lines[0].startswith('runs: 1/4 done, 0 failures') and 's left' in lines[0]
    assert lines[1].startswith('runs: 4/4 done, 1 failures')


def test_a_missing_dask_is_said_clearly(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, 'dask.distributed', None)          # import dask.distributed fails
    with pytest.raises(DaskMissingError, match=r'--scheduler needs dask.distributed.*pip install'):
        run_cases([], scheduler='local')
    puma = str(config_file('scene_puma.yaml'))
    rc = cli_main(['reproduce', '--scene', puma, '--task', 'bent_small', '--random', '0', '--no-hard', '--seeds',
                   '1', '--sigma', '0.5', '--markers', '7', '--methods', 'calibrated', '--scheduler', 'local',
                   '--out', str(tmp_path / 'r'), '--quiet'])
    assert rc == 2 and 'dask.distributed, which is not installed' in capsys.readouterr().err
    assert not (tmp_path / 'r').exists()                                  # refused before anything is done


def test_cases_share_the_models_they_can():
    """A model depends on (scene, protocol, sigma, seed, zero task) only: not on the gain, task or noise mode."""
    from sim_bridge.study.runner import model_keys
    task = StudyTask('t', 'named', (0.0,) * 6, (0.1,) * 6)
    methods = ('calibrated', 'projective-paper', 'projective-multi')
    cases = [Case('s', task, 0.5, m, 0, noise, methods, StudySettings(gain=g))
             for g in (4.0, 10.0) for noise in ('loop', 'acquisition') for m in (3, 7)]
    assert model_keys(cases) == [('s', 'paper', 0.5, 0, None), ('s', 'multi', 0.5, 0, None)]
    other = Case('s', task, 0.5, 3, 1, 'loop', methods, StudySettings(zero_task='home'))
    assert model_keys(cases + [other])[2:] == [('s', 'paper', 0.5, 1, 'home'), ('s', 'multi', 0.5, 1, 'home')]


def _run(method, seed, dq20, noise='acquisition', success=True, scene='s', family='random'):
    return RunResult(method=method, task='t', sigma=0.5, markers=3, seed=seed, state='converged', converged=True,
                     success=success, iterations=20 + seed, exploration_frames=0, q_start_deg=[0.0] * 6,
                     q_goal_deg=[1.0] * 6, q_final_deg=[1.0] * 6, joint_error_deg=[0.1 * (seed + 1)] * 6,
                     bound_deg=[0.1] * 6, scene=scene, noise=noise, task_family=family, dq20_deg=dq20)


def test_tables_of_the_study_at_scale():
    runs = [_run('projective-multi', k, [k * 0.01] * 6) for k in range(3)]
    runs += [_run('calibrated', 0, [0.5] * 6, noise='loop', success=False)]        # not an acquisition run
    rows = dq20_rows(runs)
    assert len(rows) == 1 and rows[0]['runs'] == 3 and rows[0]['dq20_deg'] == pytest.approx([0.01] * 6)
    table = dq20_table(rows)
    assert table.splitlines()[2] == '| paper (Ruf & Horaud 1999) | its own | its own | 0.5 | 3 | 1 | ' \
        '0.04, 0.15, 0.23, 0.31, 0.10, 1.50 |'
    assert '| s | t | projective-multi | 0.5 | 3 | 3 | 0.0100, 0.0100' in table
    by_scene = success_rows(runs, by=('scene',))
    assert [(r['noise'], r['method'], r['runs'], r['success_rate']) for r in by_scene] == [
        ('acquisition', 'projective-multi', 3, 1.0), ('loop', 'calibrated', 1, 0.0)]
    assert by_scene[0]['ratio_max_median'] == pytest.approx(2.0) and by_scene[0]['iterations'] == 21
    assert '| s | acquisition | projective-multi | 0.5 | 3 | 100.0% | 100.0% | 21 | 2.00; 2.80 |' in \
        success_table(by_scene, by=('scene',))


def test_progress_bar_on_a_terminal():
    out = io.StringIO()
    p = Progress(3, 'runs', out, bar=True)
    p.update(2, failures=1)
    p.close()
    assert '2/3' in out.getvalue() and 'failures 1' in out.getvalue()


def test_the_model_law_is_its_own_method_row(world):
    """``projective-model``: the multi-angle model with the model law; ``projective-<protocol>``: eq. (47)."""
    from sim_bridge.study import MODEL_LAW_METHOD, method_law, method_names, method_protocol
    from sim_bridge.study.runner import model_keys
    assert method_names() == ('calibrated', 'broyden', 'broyden-rls', 'projective-paper', 'projective-multi',
                              MODEL_LAW_METHOD)
    assert MODEL_LAW_METHOD not in method_names(('paper',))
    from sim_bridge.study import MODEL_LAW_UNTAUGHT
    assert method_names(untaught=True) == method_names() + (MODEL_LAW_UNTAUGHT,)
    assert method_protocol(MODEL_LAW_UNTAUGHT) == 'multi' and method_law(MODEL_LAW_UNTAUGHT, StudySettings()) == 'model'
    assert [method_protocol(m) for m in method_names()] == [None, None, None, 'paper', 'multi', 'multi']
    assert [method_law(m, StudySettings()) for m in method_names()] == [None, None, None, 'image', 'image', 'model']
    task = StudyTask('t', 'named', (0.0,) * 6, (0.1,) * 6)
    case = Case('s', task, 0.5, 7, 0, 'loop', ('projective-multi', MODEL_LAW_METHOD), StudySettings())
    assert case.protocols() == ['multi'] and model_keys([case]) == [('s', 'multi', 0.5, 0, None)]   # one model
    # noise-free bent_paper: the image law's joint path bends (joint 5 overshoots its goal), the model law's not
    image, model = run_case(world, 'bent_paper', 0.0, 7, 0, methods=('projective-multi', MODEL_LAW_METHOD))
    assert image.converged and model.converged and model.info['views'] == image.info['views'] == 25
    overshoot = {}
    for r in (image, model):
        Q, q0, q1 = np.array(r.q_path_deg), np.array(r.q_start_deg), np.array(r.q_goal_deg)
        travel = np.abs(q1 - q0)
        past = np.max((Q - q1) * np.sign(q1 - q0), axis=0)            # how far past the goal, per joint
        overshoot[r.method] = float(np.max(np.where(travel > 1.0, past / np.maximum(travel, 1e-9), 0.0)))
    assert overshoot['projective-multi'] > 0.05 and overshoot[MODEL_LAW_METHOD] < 0.01, overshoot


def test_failed_runs_say_why(world):
    """A local minimum (the 3 face markers on bent_translate, noise-free) and a joint-limit halt are told apart,
    with the limit distances of the straight path and of the servo's path."""
    from sim_bridge.study.diagnosis import LOCAL_MINIMUM_RATIO, limit_margins
    from sim_bridge.study.report import failure_rows, failure_table
    (stalled,) = run_case(world, 'bent_translate', 0.0, 3, 0, methods=('calibrated',))
    assert stalled.state == 'halted_stalled' and not stalled.success
    lm = stalled.info['local_minimum']
    assert lm['gradient_ratio'] < LOCAL_MINIMUM_RATIO and lm['markers'] == [0, 1, 2] and lm['error_px'] > 0.5
    assert len(lm['marker_errors_px']) == 3
    lo, hi = world.lower_limits, world.upper_limits
    mid = (lo + hi) / 2
    near = mid.copy()
    near[4] = hi[4] - 0.01 * (hi[4] - lo[4])
    m = limit_margins(world, mid, mid, [mid, near])
    assert m['straight'] == pytest.approx(0.5) and m['path'] == pytest.approx(0.01) and m['path_joint'] == 5
    halted = RunResult(**{**stalled.to_dict(), 'state': 'halted_joint_limit',
                          'info': {'limit_margin': {'straight': 0.2, 'straight_joint': 4, 'path': 0.004,
                                                    'path_joint': 4}}})
    (row,) = failure_rows([stalled, halted], by=('scene',))
    assert (row['failures'], row['limit_halts'], row['local_minima']) == (2, 1, 1)
    assert row['straight_margin'] == 0.2 and row['limit_joints'] == {4: 1}
    assert row['worst_markers'] == {lm['markers'][int(np.argmax(lm['marker_errors_px']))]: 1}
    assert '| puma560_paper | loop | calibrated | 2 | 2 | 1 | 20.0 | 0.4 | joint 4: 1 | 1 |' in failure_table([row])


def test_a_redundant_arm_is_judged_from_the_goals_self_motion_manifold():
    """KUKA (7 joints, the images see 6 directions): a converged run's error is q_final - q*, q* the nearest
    configuration with the goal's exact images, not the row-space part of q_final - q_goal (which keeps part of a
    curved self-motion of tens of degrees); the servo takes the robot profile's settings."""
    from sim_bridge.evaluation import joint_error_bound, true_image_jacobian
    from sim_bridge.study import servo_config
    from sim_bridge.study.tasks import random_tasks
    with StereoArmWorld(config_file('scene_kuka.yaml'), render=False) as kuka:
        for task in random_tasks(kuka, 6):
            # without the taught goal's joint values the null-space motion draws toward the start's: a self-motion
            # away from the goal's, which the images cannot see
            (r,) = run_case(kuka, task, 0.5, 7, 0, methods=('calibrated',), settings=StudySettings(goal_joints=False))
            if r.converged and r.info['null_space_drift_deg'] > 10.0:
                break
        else:
            pytest.fail('no KUKA task with a self-motion drift above 10 deg among the first 6')
        assert r.success and r.ratio.max() <= 5.0
        q_goal, q_final = np.radians(r.q_goal_deg), np.radians(r.q_final_deg)
        _, s, Vt = np.linalg.svd(true_image_jacobian(kuka, q_goal))
        seen = Vt[:6]
        old = np.degrees(np.abs(seen.T @ seen @ (q_final - q_goal))) / np.degrees(
            joint_error_bound(kuka, q_goal, 0.5))
        assert old.max() > 5.0                        # the old measure would have failed this run
    with StereoArmWorld(config_file('scene_prismatic.yaml'), render=False) as arm:
        config = servo_config(arm, range(7), 0.5, StudySettings())
        assert config.rank == 5 and config.limit_halt_margin[1] == 0.002      # config/robots/prismatic_arm.yaml


def test_a_redundant_arm_takes_the_self_motion_to_the_taught_goal(monkeypatch):
    """Prismatic arm (7 joints, task rank 5): the minimum-norm motion (null_space_gain 0) weighs metres and radians
    alike and runs the short prismatic joints into their limits on tasks whose straight joint path keeps 15 % of
    their range; the default null-space motion toward the taught goal's joint values reaches the goal on them."""
    import sim_bridge.study.core as core
    from sim_bridge.study.tasks import random_tasks
    shared = core.servo_config

    def minimum_norm(*args, **kwargs):
        return shared(*args, **kwargs).replace(null_space_gain=0.0)

    with StereoArmWorld(config_file('scene_prismatic.yaml'), render=False) as arm:
        assert core.servo_config(arm, arm.marker_ids, 0.5, StudySettings()).null_space_gain == 4.0
        tasks = random_tasks(arm, 5)
        with monkeypatch.context() as m:
            m.setattr(core, 'servo_config', minimum_norm)
            before = [run_case(arm, t, 0.5, 7, 0, methods=('calibrated',))[0] for t in tasks]
        failed = [t for t, r in zip(tasks, before) if r.state == 'halted_joint_limit']
        assert failed, [r.state for r in before]
        for task in failed:
            (r,) = run_case(arm, task, 0.5, 7, 0, methods=('calibrated',))
            assert r.success, (task.name, r.state)
            assert np.abs(np.array(r.q_final_deg) - np.array(r.q_goal_deg)).max() < 1.0    # the taught self-motion


def test_the_model_law_keeps_a_redundant_arm_off_its_limits():
    """Prismatic arm (7 joints, task rank 5), `projective-model`: the minimum-norm step of the model law put its
    target up to 0.6 m beyond the 0.15 m stroke of joint 5 (`extend`; metres weigh as radians, and a prismatic
    joint moves the images more per metre than most joints per radian), and the servo halted at that joint's limit
    on random-14 and random-16, whose straight joint paths keep 13-17 % of every range (10 of the study's 200
    tasks). The step nearest the taught goal's joint values takes the straight path there."""
    from sim_bridge.study import MODEL_LAW_METHOD
    from sim_bridge.study.tasks import random_tasks
    with StereoArmWorld(config_file('scene_prismatic.yaml'), render=False) as arm:
        tasks = random_tasks(arm, 17)
        models: dict = {}
        for task in (tasks[14], tasks[16]):
            (r,) = run_case(arm, task, 0.5, 7, 0, methods=(MODEL_LAW_METHOD,), models=models)
            assert r.success, (task.name, r.state, r.info['message'])
            assert r.info['limit_margin']['path'] > 0.1, r.info['limit_margin']     # the straight path's margins
            assert np.abs(np.array(r.q_final_deg) - np.array(r.q_goal_deg)).max() < 1.0    # at the taught goal


def test_the_model_law_does_not_follow_a_joint_path_whose_images_move_away_first():
    """KUKA (7 joints), `projective-model`, random-116: the straight joint path to the taught goal first moves the
    images away from the goal's (the RMS error grew from 39 to 60 px over 5 frames) and the servo halted as
    diverging; the law now takes the image law's step while the model predicts that, and reaches the goal."""
    from sim_bridge.study import MODEL_LAW_METHOD
    from sim_bridge.study.tasks import random_tasks
    with StereoArmWorld(config_file('scene_kuka.yaml'), render=False) as kuka:
        task = random_tasks(kuka, 117)[116]
        (r,) = run_case(kuka, task, 0.5, 7, 0, methods=(MODEL_LAW_METHOD,))
    assert r.success, (r.state, r.info['message'])
    rms = r.error_rms_px
    assert not any(all(b > a for a, b in zip(rms[k:k + 5], rms[k + 1:k + 6])) for k in range(len(rms) - 5))
