"""The control steps (projective_servo.control): error, Jacobian, the law (eq. 47), safety scales, progress."""
import numpy as np
import pytest

from projective_servo.chain import image_jacobian
from projective_servo.control import (
    MIN_SLOW_DOWN,
    ProgressMonitor,
    combine_jacobians,
    condition_number,
    damped_pseudo_inverse,
    damped_solve,
    diverging,
    error_norms,
    image_error,
    joint_limit_scaling,
    moving_toward_singularity,
    null_space_motion,
    scale_to_limits,
    servo_law,
    singularity_scaling,
    slow_down,
    task_rank,
    visible_markers,
)
from projective_servo.errors import InputError
from projective_servo.features import StereoFeatures
from sim_bridge.testing.synthetic import projective_scene


def test_plain_pseudo_inverse_when_well_conditioned():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(12, 6))
    e = rng.normal(size=12)
    qdot = servo_law(J, e, gain=0.7, singular_threshold=0.02, max_damping=0.02).qdot
    np.testing.assert_allclose(qdot, -0.7 * np.linalg.pinv(J) @ e, rtol=1e-12)


def test_zero_reference_singularity_is_bounded():
    """At the PUMA's stretched zero reference joints 4 and 6 are aligned: J is singular."""
    rng = np.random.default_rng(2)
    P_l, P_r, G, M0, _ = projective_scene(rng)
    J = image_jacobian(P_l, P_r, G, ['revolute'] * 6, np.zeros(6), M0)
    assert condition_number(J) > 1e8
    e = rng.normal(size=len(J))
    plain = np.linalg.pinv(J, rcond=1e-15) @ e
    damped = servo_law(J, e, gain=1.0, singular_threshold=0.02, max_damping=0.02).qdot
    assert np.abs(plain).max() > 1e3 * np.abs(damped).max()
    assert np.isfinite(damped).all()
    # the damped law still reduces the error to first order
    assert np.linalg.norm(e + J @ damped) < np.linalg.norm(e)


def _redundant_jacobian(rng, rows=28, n=7, rank=6, noise=0.0):
    """J (rows, n) of rank ``rank`` (a redundant arm's image Jacobian), plus ``noise`` x sigma_max."""
    U, _ = np.linalg.qr(rng.normal(size=(rows, rows)))
    V, _ = np.linalg.qr(rng.normal(size=(n, n)))
    sigma = np.concatenate([np.linspace(400.0, 40.0, rank), np.zeros(n - rank)])
    J = U[:, :n] @ np.diag(sigma) @ V.T
    return J + noise * 400.0 * rng.normal(size=J.shape), V[:, rank:]


def test_redundant_arm_law_leaves_the_null_space_out():
    """7 joints, 6 tool motions: with the task rank, cond(J) is finite, the command is the
    minimum-norm solution (no motion along the null directions), and it reduces the error as the
    plain pseudo-inverse does; without it, cond(J) is infinite (the servo would halt)."""
    rng = np.random.default_rng(5)
    J, _ = _redundant_jacobian(rng, noise=1e-7)
    null = np.linalg.svd(J)[2][6:].T                       # the noisy J's own null direction
    e = J @ rng.normal(size=7) + 0.01 * rng.normal(size=28)
    assert condition_number(J) > 1e5
    assert condition_number(J, rank=task_rank(7)) == pytest.approx(10.0, rel=1e-3)
    out = servo_law(J, e, gain=1.0, rank=6)
    assert np.abs(null.T @ out.qdot).max() < 1e-9 * np.abs(out.qdot).max()
    exact = np.linalg.pinv(J, rcond=1e-4) @ e
    np.testing.assert_allclose(-out.qdot, exact, rtol=1e-6, atol=1e-9)
    x, _ = damped_solve(J, e, 0.002, 0.005, rank=6)
    J_pinv, _ = damped_pseudo_inverse(J, 0.002, 0.005, rank=6)
    np.testing.assert_allclose(x, J_pinv @ e, rtol=1e-9, atol=1e-12)


def test_redundant_arm_damping_follows_sigma_r():
    """The damping looks at the task's smallest singular value, not the null space's zero: a
    well-conditioned task gets none (the law equals the truncated pseudo-inverse)."""
    rng = np.random.default_rng(6)
    J, _ = _redundant_jacobian(rng)
    e = rng.normal(size=28)
    undamped = np.linalg.pinv(J, rcond=1e-6) @ e
    np.testing.assert_allclose(damped_solve(J, e, 0.02, 0.02, rank=6)[0], undamped, rtol=1e-8, atol=1e-12)
    full = damped_solve(J, e, 0.02, 0.02)[0]               # rank n: damped by the null space's zero
    assert np.linalg.norm(full - undamped) > 1e-3 * np.linalg.norm(undamped)


def test_null_space_motion_moves_no_feature():
    rng = np.random.default_rng(7)
    J, null = _redundant_jacobian(rng)
    q, q_rest = rng.normal(size=7), rng.normal(size=7)
    dq = null_space_motion(J, q, q_rest, 0.5, rank=6)
    assert np.linalg.norm(J @ dq) < 1e-9 * np.linalg.norm(J) * np.linalg.norm(dq)
    np.testing.assert_allclose(dq, 0.5 * null @ (null.T @ (q_rest - q)), rtol=1e-9, atol=1e-12)
    assert np.abs(dq).max() > 0
    assert not null_space_motion(J, q, q_rest, 0.5, rank=7).any()
    assert not null_space_motion(J, q, q_rest, 0.0, rank=6).any()
    law = servo_law(J, np.zeros(28), gain=1.0, rank=6, null_motion=dq)
    np.testing.assert_allclose(law.qdot, dq, rtol=1e-12)


def test_task_rank():
    assert [task_rank(n) for n in (1, 6, 7, 8)] == [1, 6, 6, 6]
    assert task_rank(7, 5) == 5 and task_rank(4, 5) == 4 and task_rank(7, 0) == 6


def test_damping_is_continuous_at_threshold():
    U, _ = np.linalg.qr(np.random.default_rng(1).normal(size=(4, 4)))
    for smin in (0.0201, 0.0199):
        J = U @ np.diag([1.0, 0.5, 0.3, smin])
        Jp, _ = damped_pseudo_inverse(J, 0.02, 0.02)
        assert abs(np.linalg.norm(Jp, 2) - 1 / smin) / (1 / smin) < 0.01


def test_velocity_limits_scale_whole_vector():
    qdot, scale = scale_to_limits(np.array([2.0, -1.0, 0.5]), [1.0, 1.0, 1.0])
    np.testing.assert_allclose(qdot, [1.0, -0.5, 0.25])
    assert scale == 0.5
    out = servo_law(np.eye(2), [1.0, 3.0], gain=1.0, velocity_limits=(0.1, 0.1))
    np.testing.assert_allclose(out.qdot, [-1 / 30, -0.1])
    assert np.abs(out.qdot).max() <= 0.1 + 1e-15 and out.scale == pytest.approx(1 / 30)


def test_zero_error_gives_zero_velocity():
    assert not servo_law(np.eye(3), np.zeros(3)).qdot.any()


@pytest.mark.parametrize('J, e, match', [
    (np.eye(3), np.zeros(2), 'rows'),
    (np.full((3, 3), np.nan), np.zeros(3), 'Jacobian contains NaN'),
    (np.eye(3), [0, np.inf, 0], 'error stack contains'),
    (np.zeros((0, 3)), np.zeros(0), 'non-empty'),
    (np.zeros((3, 3)), np.ones(3), 'identically zero'),
])
def test_bad_input(J, e, match):
    with pytest.raises(InputError, match=match):
        servo_law(J, e)


def test_bad_gain_and_limits():
    with pytest.raises(InputError, match='gain'):
        servo_law(np.eye(2), np.ones(2), gain=-1)
    with pytest.raises(InputError, match='limits'):
        servo_law(np.eye(2), np.ones(2), velocity_limits=[1.0, 0.0])


@pytest.mark.parametrize('shape, smin', [((28, 6), 0.5), ((28, 6), 1e-4), ((28, 6), 0.0), ((4, 6), 0.3)])
def test_damped_solve_equals_the_damped_pseudo_inverse(shape, smin):
    rng = np.random.default_rng(5)
    U, _ = np.linalg.qr(rng.normal(size=(shape[0], shape[0])))
    V, _ = np.linalg.qr(rng.normal(size=(shape[1], shape[1])))
    k = min(shape)
    S = np.zeros(shape)
    S[np.arange(k), np.arange(k)] = np.r_[np.linspace(3.0, 1.0, k - 1), smin]
    J = U @ S @ V.T
    e = rng.normal(size=shape[0])
    x, sigma = damped_solve(J, e, 0.02, 0.02)
    J_pinv, sigma_ref = damped_pseudo_inverse(J, 0.02, 0.02)
    np.testing.assert_allclose(x, J_pinv @ e, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sigma, sigma_ref, atol=1e-7)
    assert np.isfinite(x).all()


def test_the_law_returns_the_singular_values_it_used():
    rng = np.random.default_rng(6)
    J = rng.normal(size=(12, 6))
    out = servo_law(J, rng.normal(size=12))
    np.testing.assert_allclose(out.sigma, np.linalg.svd(J, compute_uv=False), rtol=1e-9)
    assert condition_number(J, out.sigma) == pytest.approx(np.linalg.cond(J), rel=1e-9)


def test_condition_number():
    rng = np.random.default_rng(7)
    J = rng.normal(size=(8, 3))
    assert condition_number(J) == pytest.approx(np.linalg.cond(J), rel=1e-12)
    assert condition_number(np.ones((4, 2))) == np.inf            # rank 1
    assert condition_number(np.ones((1, 3))) == np.inf            # fewer rows than columns
    assert condition_number(J, [1.0, 4.0, 2.0]) == 4.0             # given singular values, any order


def test_error_stack_over_the_visible_markers():
    nan = np.nan
    f = StereoFeatures(0.0, [0, 1, 2], [[1.0, 2.0], [nan, nan], [5.0, 6.0]], [[3.0, 4.0], [0.0, 0.0], [7.0, 8.0]])
    goal = StereoFeatures(0.0, [2, 1, 0], np.zeros((3, 2)), np.ones((3, 2)))
    used = visible_markers(f, [2, 1, 0, 9])
    assert used == (2, 0)
    np.testing.assert_array_equal(image_error(f, goal, used), [5, 6, 6, 7, 1, 2, 2, 3])
    assert error_norms([3.0, -4.0]) == (pytest.approx(np.sqrt(12.5)), 4.0)
    rms, peak = error_norms([1e300, 0.0])                          # no overflow
    assert peak == 1e300 and rms == pytest.approx(1e300 / np.sqrt(2))
    assert error_norms([0.0, 0.0]) == (0.0, 0.0)


def test_combine_jacobians():
    Jc, Jd = np.eye(2), 3 * np.eye(2)
    np.testing.assert_array_equal(combine_jacobians(Jc, None, 'current'), Jc)
    np.testing.assert_array_equal(combine_jacobians(Jc, Jd, 'desired'), Jd)
    np.testing.assert_array_equal(combine_jacobians(Jc, Jd, 'mean'), 2 * np.eye(2))
    with pytest.raises(InputError, match='desired'):
        combine_jacobians(Jc, None, 'desired')
    with pytest.raises(ValueError):
        combine_jacobians(Jc, Jd, 'sideways')


def test_slow_down_is_linear_and_bounded():
    assert slow_down(1.0) == 1.0 and slow_down(2.0) == 1.0
    assert slow_down(0.0) == MIN_SLOW_DOWN and slow_down(-1.0) == MIN_SLOW_DOWN
    assert slow_down(0.5) == pytest.approx(MIN_SLOW_DOWN + 0.5 * (1 - MIN_SLOW_DOWN))


def test_singularity_scaling():
    assert singularity_scaling(299.0, True, 300.0, 3000.0) == (1.0, None, None)
    assert singularity_scaling(2000.0, False, 300.0, 3000.0).scale == 1.0       # leaving it: never slowed
    mid = singularity_scaling(1650.0, True, 300.0, 3000.0)
    assert mid.scale == pytest.approx(0.55) and mid.halt is None and 'cond(J) = 1650' in mid.warning
    near = singularity_scaling(2999.0, True, 300.0, 3000.0)
    assert MIN_SLOW_DOWN <= near.scale < mid.scale
    halt = singularity_scaling(3000.0, True, 300.0, 3000.0)
    assert halt.scale == 0 and 'singularity_halt_threshold 3000' in halt.halt


def test_moving_toward_singularity():
    """J = diag(1, q2): cond = 1/q2 grows as q2 decreases toward 0."""
    def jac(q):
        return np.diag([1.0, q[1]])
    q = np.array([0.0, 0.1])
    assert moving_toward_singularity(jac, q, [0.0, -1.0], 10.0)
    assert not moving_toward_singularity(jac, q, [0.0, 1.0], 10.0)
    assert moving_toward_singularity(jac, q, [0.0, 0.0], 10.0)                    # no motion: the safe side

    def broken(q):
        raise InputError('no Jacobian here')
    assert moving_toward_singularity(broken, q, [0.0, 1.0], 10.0)


def test_joint_limit_scaling():
    names = ['a', 'b']
    lower, upper, slow, halt = [-1.0, -1.0], [1.0, 1.0], [0.1, 0.1], [0.02, 0.02]
    assert joint_limit_scaling([0.0, 0.0], [1.0, -1.0], lower, upper, slow, halt, names) == (1.0, None, None)
    near = joint_limit_scaling([0.95, 0.0], [1.0, 1.0], lower, upper, slow, halt, names)
    assert near.scale == pytest.approx(slow_down((0.05 - 0.02) / 0.08)) and "'a'" in near.warning
    # the nearest joint decides
    both = joint_limit_scaling([0.95, -0.93], [1.0, -1.0], lower, upper, slow, halt, names)
    assert both.scale == near.scale
    hit = joint_limit_scaling([0.0, -0.99], [0.0, -1.0], lower, upper, slow, halt, names)
    assert hit.halt is not None and "'b'" in hit.halt and 'moving toward it' in hit.halt
    away = joint_limit_scaling([0.0, -0.99], [0.0, 1.0], lower, upper, slow, halt, names)
    assert away.halt is None and away.scale == 1.0                               # leaving the margin is allowed
    outside = joint_limit_scaling([1.5, 0.0], [0.0, 0.0], lower, upper, slow, halt, names)
    assert outside.halt is not None and "'a'" in outside.halt


def test_diverging():
    assert diverging([1.0, 2.0, 3.0, 4.0], 3, 2.0)
    assert not diverging([1.0, 2.0, 3.0, 2.9], 3, 1.0)                # one decrease
    assert not diverging([1.0, 1.1, 1.2, 1.3], 3, 2.0)                # too little growth (noise)
    assert not diverging([1.0, 5.0, 9.0], 3, 2.0)                     # too few frames
    assert diverging([9.0, 1.0, 2.0, 3.0, 4.0], 3, 2.0)               # the last frames count


def test_progress_monitor_converges_after_settling():
    m = ProgressMonitor(tolerance_px=1.0, settle_frames=3, divergence_frames=5, divergence_growth_px=2.0,
                        stall_frames=0)
    verdicts = [m.update(x, x, (0, 1, 2)) for x in (5.0, 0.5, 0.4, 2.0, 0.5, 0.4)]
    assert verdicts == [None] * 6
    v = m.update(0.3, 0.3, (0, 1, 2))
    assert v.kind == 'converged' and 'for 3 frames' in v.detail


def test_progress_monitor_divergence_restarts_with_a_new_marker_set():
    m = ProgressMonitor(0.1, 5, 3, 2.0, 0)
    assert [m.update(x, x, (0, 1, 2)) for x in (1.0, 2.0, 3.0)] == [None] * 3
    assert m.update(4.0, 4.0, (0, 1, 3)) is None                      # other markers: history restarts
    assert [m.update(x, x, (0, 1, 3)) for x in (5.0, 6.0)] == [None, None]
    v = m.update(7.0, 7.0, (0, 1, 3))
    assert v.kind == 'diverged' and 'from 4.00 to 7.00 px' in v.detail


def test_progress_monitor_stalls_without_improvement():
    m = ProgressMonitor(0.1, 5, 3, 2.0, stall_frames=4)
    assert m.update(10.0, 10.0, (0,)) is None
    assert [m.update(x, x, (0,)) for x in (9.95, 10.0, 9.92, 10.0)][:3] == [None] * 3
    m.reset()
    assert [m.update(x, x, (0,)) for x in (10.0, 9.0, 8.0, 7.0, 6.0)] == [None] * 5   # progress: no stall
    stalled = [m.update(6.0, 6.0, (0,)) for _ in range(4)]
    assert stalled[:3] == [None] * 3 and stalled[3].kind == 'stalled' and 'tolerance 0.1 px' in stalled[3].detail


def test_the_docstring_examples():
    import doctest

    from projective_servo import control
    result = doctest.testmod(control, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 10 and result.failed == 0


def test_limit_acceleration_keeps_the_direction_of_the_change():
    from projective_servo.control import limit_acceleration
    out = limit_acceleration([1.0, -0.5], [0.0, 0.0], [2.0, 2.0], 0.1)
    np.testing.assert_allclose(out, [0.2, -0.1])                     # the larger change is at its limit
    np.testing.assert_allclose(limit_acceleration([0.1, 0.1], [0.0, 0.0], [2.0, 2.0], 0.1), [0.1, 0.1])
    np.testing.assert_allclose(limit_acceleration([1.0, 1.0], [0.5, 0.0], [np.inf, 1.0], 0.1), [0.55, 0.1])
    np.testing.assert_array_equal(limit_acceleration([1.0], [0.0], None, 0.1), [1.0])
    np.testing.assert_array_equal(limit_acceleration([1.0], [0.3], [2.0], 0.0), [0.3])   # no time: hold


def test_motion_limiter_starts_smoothly_and_ramps_down():
    from projective_servo.control import MotionLimiter
    m = MotionLimiter([2.0, 2.0], 2)
    m.start(0.0)
    firsts = [m.command([1.0, 0.5], t) for t in (0.05, 0.10, 0.15)]
    np.testing.assert_allclose(firsts, [[0.1, 0.05], [0.2, 0.1], [0.3, 0.15]])   # no velocity step
    assert m.moving
    ramp = [m.brake(t) for t in (0.20, 0.25, 0.30, 0.35)]
    np.testing.assert_allclose(ramp, [[0.2, 0.1], [0.1, 0.05], [0.0, 0.0], [0.0, 0.0]], atol=1e-12)
    assert not m.moving
    # a long gap between commands credits at most MAX_INTERVAL
    m.command([1.0, 0.0], 10.0)
    np.testing.assert_allclose(m.last, [2.0 * MotionLimiter.MAX_INTERVAL, 0.0])
    np.testing.assert_array_equal(m.stop_now(), [0.0, 0.0])
    assert not m.moving
    free = MotionLimiter(None, 2)
    np.testing.assert_array_equal(free.command([1.0, 0.5], 0.0), [1.0, 0.5])
    np.testing.assert_array_equal(free.brake(0.01), [0.0, 0.0])       # without limits: zero at once
