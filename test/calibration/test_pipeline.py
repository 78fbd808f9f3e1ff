"""The staged calibration pipeline on analytic and simulated scenes (ground truth on the test side).

The pipeline must find the optimum the data allow: its held-out prediction error is compared with
that of the same bundle adjustment started from the truth.
"""
import numpy as np
import pytest

from projective_servo.calibration import calibrate, multi_angle_protocol, paper_protocol
from projective_servo.errors import CalibrationError
from projective_servo.model import ProjectiveModel
from projective_servo.observations import Observations
from sim_bridge.testing.scenes import (
    held_out_rms,
    planar_scene,
    puma_scene,
    rail_puma_scene,
    truth_started_model,
)

MULTI = (-1.0, -0.5, 0.5, 1.0)


def _run(scene, protocol, sigma, seed, missing=0.0):
    poses = protocol(scene.zero_reference, scene.kinds, scene.amplitudes)
    obs = scene.observations(poses, sigma, np.random.default_rng(seed), missing=missing)
    result = calibrate(obs, rng=np.random.default_rng(seed))
    test = scene.random_poses(40, np.random.default_rng(100 + seed))
    truth_model, _ = truth_started_model(scene, obs)
    return result, held_out_rms(result.model, scene, test), held_out_rms(truth_model, scene, test)


@pytest.mark.parametrize('name, scene, protocol, missing', [
    ('paper rig, multi-angle', puma_scene('paper'), multi_angle_protocol, 0.0),
    ('paper rig, paper protocol', puma_scene('paper'), paper_protocol, 0.0),
    ('far rig (markers span ~30 px)', puma_scene('far'), multi_angle_protocol, 0.0),
    ('missing markers', puma_scene('paper'), multi_angle_protocol, 0.12),
    ('prismatic rail', rail_puma_scene(), multi_angle_protocol, 0.0),
])
def test_pipeline_reaches_the_truth_started_optimum(name, scene, protocol, missing):
    result, held_out, limit = _run(scene, protocol, 0.5, seed=3, missing=missing)
    assert held_out <= 1.10 * limit + 0.01, (name, held_out, limit)
    assert result.rms < 0.55
    names = [s['name'] for s in result.stages]
    assert names == ['epipolar', 'generators', 'upgrade', 'twists', 'bundle']
    assert all('seconds' in s for s in result.stages)
    assert result.stages[-1]['robust_rms_px'] is not None   # CalibrationSettings.robust by default


def test_multi_angle_protocol_reaches_the_per_frame_noise():
    result, held_out, _ = _run(puma_scene('paper'), multi_angle_protocol, 0.5, seed=4)
    assert held_out <= 0.5
    q = result.model.quality
    assert len(q['per_view_rms_px']) == 25 and max(q['per_view_rms_px']) < 1.5
    # per-joint consistency of estimated and encoder angles: well under a degree
    for name, figures in q['joint_angles'].items():
        assert figures['unit'] == 'deg'
        assert figures['max_abs_difference'] < 1.0, name


def test_all_axes_parallel_is_handled():
    scene = planar_scene()
    result, held_out, limit = _run(scene, multi_angle_protocol, 0.5, seed=5)
    assert result.rms < 0.5
    assert held_out <= 1.10 * limit + 0.05
    assert result.stages[-1]['axes_parallel']


def test_model_file_round_trip_keeps_predictions_and_quality(tmp_path):
    scene = puma_scene('paper')
    obs = scene.observations(paper_protocol(scene.zero_reference, scene.kinds, scene.amplitudes), 0.0,
                             np.random.default_rng(0))
    result = calibrate(obs)
    assert result.rms < 1e-6
    path = result.model.save(tmp_path / 'MODEL.yaml')
    model = ProjectiveModel.load(path)
    q = scene.random_poses(1, np.random.default_rng(1))[0]
    np.testing.assert_allclose(model.predict(q)[0], scene.project(q)[0], atol=1e-4)
    assert model.quality['stages'][-1]['name'] == 'bundle'


def _degenerate(kind):
    scene = puma_scene('paper')
    obs = scene.observations(paper_protocol(scene.zero_reference, scene.kinds, scene.amplitudes), 0.3,
                             np.random.default_rng(0))
    left, right, q = obs.left.copy(), obs.right.copy(), obs.q.copy()
    if kind == 'still joint':
        q[3] = obs.zero_reference
    elif kind == 'few markers':
        left[2, :3] = np.nan
    elif kind == 'all nan':
        left[:] = np.nan
        right[:] = np.nan
    elif kind == 'no baseline':
        right = left.copy()                      # both images from one camera
    elif kind == 'coplanar markers':
        # the right image a 2D homography of the left one: what a scene of coplanar points gives
        H = np.array([[0.95, 0.02, 30.0], [-0.03, 1.01, -12.0], [1e-5, -2e-5, 1.0]])
        m = np.concatenate([left, np.ones(left.shape[:2] + (1,))], axis=2) @ H.T
        right = m[..., :2] / m[..., 2:]
    return Observations(obs.joints, obs.zero_reference, q, left, right)


_F_DEGENERATE = (r'^the fundamental matrix cannot be estimated from the 49 correspondences: fundamental_matrix: '
                 r'the 8-point design matrix has rank 6 < 8')


@pytest.mark.parametrize('kind, message', [
    ('still joint', r"^joint 'joint_3' did not move: every view has it at the zero reference 0$"),
    ('few markers', r'^view 2 \(q = \[0\.0, 0\.3491, 0\.0, 0\.0, 0\.0, 0\.0\]\) has only 4 marker\(s\) seen in '
                    r'both images; at least 5 are needed$'),
    ('all nan', r'^all features are NaN: no marker was seen in any view$'),
    ('no baseline', _F_DEGENERATE),
    ('coplanar markers', _F_DEGENERATE),
])
def test_degenerate_acquisitions_get_clear_errors(kind, message):
    with pytest.raises(CalibrationError, match=message):
        calibrate(_degenerate(kind))


def test_outlier_features_are_dropped_and_do_not_spoil_the_model():
    scene = puma_scene('paper')
    poses = multi_angle_protocol(scene.zero_reference, scene.kinds, scene.amplitudes)
    rng = np.random.default_rng(9)
    clean = scene.observations(poses, 0.5, rng)
    left = clean.left.copy()
    bad = [(3, 1), (8, 4), (15, 0), (20, 6)]
    for v, j in bad:
        left[v, j] += [25.0, -18.0]                      # misdetected markers
    obs = Observations(clean.joints, clean.zero_reference, clean.q, left, clean.right)
    result = calibrate(obs, rng=np.random.default_rng(0))
    assert result.stages[0]['outliers'] >= len(bad)
    test = scene.random_poses(40, np.random.default_rng(10))
    truth_model, _ = truth_started_model(scene, clean)
    assert held_out_rms(result.model, scene, test) <= 1.15 * held_out_rms(truth_model, scene, test)


def test_views_moving_several_joints_join_the_bundle_adjustment():
    scene = puma_scene('paper')
    poses = np.vstack([paper_protocol(scene.zero_reference, scene.kinds, scene.amplitudes),
                       scene.random_poses(10, np.random.default_rng(3))])
    obs = scene.observations(poses, 0.5, np.random.default_rng(1))
    result = calibrate(obs)
    test = scene.random_poses(40, np.random.default_rng(9))
    truth_model, _ = truth_started_model(scene, obs)
    held_out = held_out_rms(result.model, scene, test)
    assert held_out <= 1.10 * held_out_rms(truth_model, scene, test)
    assert held_out < 0.5            # far better than the paper's 7 views alone (about 1.4 px)
    assert len(result.model.quality['per_view_rms_px']) == 17


def _sub_chain(idx, kinds=None):
    from sim_bridge.testing.scenes import Scene
    base = puma_scene('paper')
    k = [base.kinds[i] for i in idx] if kinds is None else kinds
    amp = base.amplitudes[idx] if kinds is None else np.where(np.array(k) == 'revolute', 0.4, 0.1)
    return Scene(k, base.axes[idx].copy(), base.points_on_axes[idx], base.markers, base.P_left, base.P_right, amp)


@pytest.mark.parametrize('name, idx, kinds', [
    ('one revolute joint', [2], None),
    ('two parallel revolute joints', [1, 2], None),
    ('two prismatic joints only', [0, 1], ['prismatic', 'prismatic']),
    ('revolute + prismatic', [1, 2], ['revolute', 'prismatic']),
])
def test_short_chains(name, idx, kinds):
    scene = _sub_chain(idx, kinds)
    result, held_out, limit = _run(scene, multi_angle_protocol, 0.5, seed=0)
    assert held_out <= 1.10 * limit + 0.01, (name, held_out, limit)


@pytest.mark.parametrize('offset_px', [0.0, 2e-12, 1e-10, 1e-8])
def test_one_revolute_joint_is_not_decided_by_rounding(offset_px):
    """One p-rotation leaves the rig frame loosely determined: the Jordan-frame starts make the
    result independent of last-bit differences in the input (2e-12 px sent it to 12 px before)."""
    scene = _sub_chain([2])
    poses = multi_angle_protocol(scene.zero_reference, scene.kinds, scene.amplitudes)
    obs = scene.observations(poses, 0.5, np.random.default_rng(0))
    obs = type(obs)(obs.joints, obs.zero_reference, obs.q, obs.left + offset_px, obs.right, obs.marker_ids)
    result = calibrate(obs, rng=np.random.default_rng(0))
    test = scene.random_poses(40, np.random.default_rng(100))
    truth_model, _ = truth_started_model(scene, obs)
    assert held_out_rms(result.model, scene, test) <= 1.10 * held_out_rms(truth_model, scene, test) + 0.01
