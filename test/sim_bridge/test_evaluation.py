"""Ground-truth evaluation helpers: exact image Jacobian, Cramér–Rao bound, tool pose error."""
import numpy as np
import pytest

from projective_servo.features import StereoFeatures
from sim_bridge.evaluation import (
    feature_errors,
    goal_manifold_error,
    joint_error_bound,
    tool_pose_error,
    true_image_jacobian,
)


def _stack(world, q):
    world.set_joint_positions(q)
    left, right = world.true_projections()
    return np.hstack([left, right]).reshape(-1)


def test_jacobian_predicts_small_motions(world):
    q = world.task('paper')[1]
    world.set_joint_positions(q)
    J = true_image_jacobian(world, q)
    assert J.shape == (4 * world.n_markers, world.n_joints)
    assert np.array_equal(world.joint_positions(), q)  # state left alone
    rng = np.random.default_rng(5)
    dq = rng.normal(scale=1e-4, size=world.n_joints)
    predicted = J @ dq
    actual = _stack(world, q + dq) - _stack(world, q)
    assert np.linalg.norm(predicted - actual) <= 1e-2 * np.linalg.norm(actual)
    # rows per marker are (u_l, v_l, u_r, v_r)
    J3 = true_image_jacobian(world, q, markers=[3])
    assert np.allclose(J3, J[12:16])


def test_bound_scales_with_noise_and_frames(world):
    q = world.task('paper')[1]
    b = joint_error_bound(world, q, 0.5)
    assert b.shape == (6,) and np.isfinite(b).all() and (b > 0).all()
    assert np.allclose(joint_error_bound(world, q, 1.0), 2 * b)
    assert np.allclose(joint_error_bound(world, q, 0.5, frames=4), b / 2)
    assert (joint_error_bound(world, q, 0.5, markers=[0, 1, 2]) >= b - 1e-12).all()


def test_tool_pose_error(world):
    q = world.task('paper')[0]
    assert tool_pose_error(world, q, q) == pytest.approx((0.0, 0.0), abs=1e-6)
    q2 = q.copy()
    q2[5] += np.radians(30)  # the tool point lies on joint 6's axis
    dist, angle = tool_pose_error(world, q, q2)
    assert dist == pytest.approx(0.0, abs=1e-6) and angle == pytest.approx(30.0, abs=1e-6)


def test_feature_errors(world):
    world.set_joint_positions(world.task('small')[0])
    truth = world.ideal_features(0.0, np.random.default_rng(0))
    noisy = world.ideal_features(1.0, np.random.default_rng(0))
    assert np.array_equal(feature_errors(truth, truth), np.zeros((world.n_markers, 2)))
    e = feature_errors(noisy, truth)
    assert (e > 0).all() and e.mean() < 4
    partial = StereoFeatures(0.0, truth.ids[:3], truth.left[:3], truth.right[:3])
    assert np.isnan(feature_errors(partial, truth)[3:]).all()


def test_goal_manifold_error_splits_a_redundant_arms_error():
    """KUKA iiwa (7 joints, 6 tool motions): a self-motion from the goal is no seen error; a small
    seen error on top of it is found again; for the 6-joint PUMA q_star is the goal."""
    from sim_bridge.world import StereoArmWorld
    with StereoArmWorld('config/scene_kuka.yaml', render=False) as kuka:
        q_goal = kuka.task('sweep')[1]
        _, _, Vt = np.linalg.svd(true_image_jacobian(kuka, q_goal))
        q_self = q_goal + 0.05 * Vt[6]          # along the null direction: the images change to 2nd order
        seen, q_star = goal_manifold_error(kuka, q_self, q_goal)
        assert np.abs(seen).max() < 1e-2 * 0.05 and np.linalg.norm(q_star - q_goal) > 0.04
        nudge = 1e-3 * Vt[0]                    # the direction the images see best
        seen_nudged, _ = goal_manifold_error(kuka, q_self + nudge, q_goal)
        np.testing.assert_allclose(seen_nudged - seen, nudge, atol=2e-5)


def test_goal_manifold_error_of_a_full_rank_arm_is_the_joint_error(world):
    q_goal = world.task('paper')[1]
    dq = np.radians([0.1, -0.05, 0.02, 0.1, -0.1, 0.05])
    seen, q_star = goal_manifold_error(world, q_goal + dq, q_goal)
    np.testing.assert_allclose(q_star, q_goal, atol=1e-8)
    np.testing.assert_allclose(seen, dq, atol=1e-8)
