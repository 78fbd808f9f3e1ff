"""The pure servo controller (projective_servo.servo): the law, its states and its safety layer.

The plant (sim_bridge/testing/servo_plant.py) is the synthetic PUMA-like scene seen through its own exact
model (pixels = model.predict(q) + noise), integrated as q += qdot dt, one frame per 50 ms.
"""
import itertools
import math

import numpy as np
import pytest

from projective_servo.errors import InputError
from projective_servo.features import StereoFeatures
from projective_servo.servo import (
    ERROR,
    OK,
    WARN,
    AdaptiveGain,
    ModelMismatchError,
    ServoConfig,
    ServoConfigError,
    ServoController,
    ServoState,
    average_frames,
    fit_configuration,
    minimum_markers,
)
from sim_bridge.testing.servo_plant import JOINTS, Q_GOAL, Q_START, frame, plant_model

DT = 0.05


@pytest.fixture
def model():
    return plant_model()


def controller(model, rng, q_goal=Q_GOAL, goal_q=True, **settings):
    """A controller on the synthetic plant; no velocity limits unless given (the plant has none: the law alone)."""
    cfg = ServoConfig(joints=JOINTS, **{'velocity_limits': None, **settings})
    ctl = ServoController(cfg, model)
    ctl.set_goal(frame(model, q_goal, rng), q_goal if goal_q else None)
    return ctl


def run(ctl, model, rng, q, frames=200, sigma=0.0, plant_sign=1.0, t0=0.0, hide=lambda i: ()):
    """Closed loop until the controller leaves RUNNING; returns (outputs, final q)."""
    outs = []
    for i in range(frames):
        now = t0 + i * DT
        out = ctl.step(frame(model, q, rng, sigma, hide(i), now), q, now)
        outs.append(out)
        assert np.isfinite(out.command).all()
        if out.state != ServoState.RUNNING:
            break
        q = q + plant_sign * out.command * DT
    return outs, q


# -- configuration ---------------------------------------------------------------------------
@pytest.mark.parametrize('settings, match', [
    ({'gain': 0.0}, 'gain'),
    ({'gain': float('nan')}, 'gain'),
    ({'gain_zero': 1.0, 'gain_inf': 2.0}, 'gain_inf'),
    ({'jacobian': 'sideways'}, 'jacobian'),
    ({'velocity_limits': [1.0, 2.0]}, 'velocity_limits'),
    ({'velocity_limits': [-1.0]}, 'velocity_limits'),
    ({'position_lower': [-1.0] * 6}, 'position_lower and position_upper'),
    ({'position_lower': [1.0] * 6, 'position_upper': [0.0] * 6}, 'lower must be below upper'),
    ({'limit_slow_margin': 0.01, 'limit_halt_margin': 0.02}, 'limit_halt_margin'),
    ({'singularity_slow_threshold': 500.0, 'singularity_halt_threshold': 400.0}, 'singularity_halt_threshold'),
    ({'min_markers': 2}, 'min_markers'),
    ({'settle_frames': 0}, 'settle_frames'),
    ({'input_timeout': -1.0}, 'input_timeout'),
    ({'markers': [1, 1]}, 'markers'),
    ({'stall_frames': -1}, 'stall_frames'),
])
def test_bad_settings_name_the_setting(settings, match):
    with pytest.raises(ServoConfigError, match=match):
        ServoConfig(joints=JOINTS, **settings)


def test_config_broadcasts_per_joint_values():
    cfg = ServoConfig(joints=JOINTS, velocity_limits=0.5, position_lower=-math.inf, position_upper=[1.0] * 6)
    assert cfg.velocity_limits == (0.5,) * 6 and cfg.position_lower == (-math.inf,) * 6
    assert cfg.required_markers == 3
    assert cfg.replace(gain=2.0).gain == 2.0
    with pytest.raises(ServoConfigError, match='gain'):
        cfg.replace(gain=-2.0)


def test_minimum_markers_counts_rigid_body_freedom():
    assert [minimum_markers(n) for n in range(1, 8)] == [1, 1, 1, 2, 2, 3, 3]


def test_model_with_other_joint_names_is_refused_naming_the_difference(model):
    ctl = ServoController(ServoConfig(joints=('joint1', 'joint2', 'joint3', 'joint4', 'joint5', 'wrist')))
    with pytest.raises(ModelMismatchError, match=r"missing from the model: \['wrist'\].*not in the servo joints: "
                                                  r"\['joint6'\]"):
        ctl.set_model(model)
    assert ctl.model is None


def test_command_order_may_differ_from_the_chain_order(model):
    """The velocity controller lists the joints in its own order: the law is permuted by name."""
    rng = np.random.default_rng(21)
    order = [4, 0, 5, 2, 1, 3]
    names = tuple(JOINTS[k] for k in order)
    straight = controller(model, rng)
    shuffled = ServoController(ServoConfig(joints=names, velocity_limits=None), model)
    shuffled.set_goal(frame(model, Q_GOAL, rng), Q_GOAL[order])
    straight.start()
    shuffled.start()
    a = straight.step(frame(model, Q_START, rng), Q_START, 0.0)
    b = shuffled.step(frame(model, Q_START, rng), Q_START[order], 0.0)
    np.testing.assert_allclose(b.command, a.command[order], rtol=1e-12)
    # per-joint velocity limits follow the names too
    limits = np.array([0.01, 0.02, 0.03, 0.04, 0.05, 0.06])
    a = controller(model, rng, velocity_limits=limits)
    b = ServoController(ServoConfig(joints=names, velocity_limits=limits[order]), model)
    b.set_goal(frame(model, Q_GOAL, rng), Q_GOAL[order])
    a.start()
    b.start()
    a = a.step(frame(model, Q_START, rng), Q_START, 0.0)
    b = b.step(frame(model, Q_START, rng), Q_START[order], 0.0)
    assert a.scale < 1 and (np.abs(a.command) <= limits * (1 + 1e-12)).all()
    np.testing.assert_allclose(b.command, a.command[order], rtol=1e-12)
    for mode in ('desired', 'mean'):
        c = ServoController(ServoConfig(joints=names, jacobian=mode), model)
        c.set_goal(frame(model, Q_GOAL, rng))
        assert c.start(Q_START[order])[0]
        np.testing.assert_allclose(c.goal_configuration, Q_GOAL[order], atol=1e-8)


def test_markers_absent_from_the_model_are_refused(model):
    with pytest.raises(ModelMismatchError, match=r'\[9\]'):
        ServoController(ServoConfig(joints=JOINTS, markers=(0, 1, 9)), model)


def test_start_needs_model_and_goal(model):
    ctl = ServoController(ServoConfig(joints=JOINTS))
    ok, msg = ctl.start()
    assert not ok and 'no projective model' in msg
    ctl.set_model(model)
    ok, msg = ctl.start()
    assert not ok and 'no goal' in msg and ctl.state == ServoState.IDLE


def test_goal_with_too_few_markers_is_refused(model):
    rng = np.random.default_rng(0)
    ctl = ServoController(ServoConfig(joints=JOINTS, markers=(0, 1, 2)), model)
    with pytest.raises(InputError, match='need 3'):
        ctl.set_goal(frame(model, Q_GOAL, rng, hide=(1,)))


# -- the law and convergence -----------------------------------------------------------------
def test_first_command_is_the_damped_law(model):
    rng = np.random.default_rng(1)
    ctl = controller(model, rng, velocity_limits=None, law='image')    # eq. (47) alone, not scaled to limits
    ctl.start()
    out = ctl.step(frame(model, Q_START, rng), Q_START, 0.0)
    J = model.image_jacobian(Q_START)
    e = frame(model, Q_START, rng).stack() - frame(model, Q_GOAL, rng).stack()
    np.testing.assert_allclose(out.command, -4.0 * np.linalg.pinv(J) @ e, rtol=1e-6)
    np.testing.assert_allclose(out.error, e)
    assert out.markers_used == tuple(range(7)) and out.gain == 4.0 and out.level == OK
    assert out.condition_number == pytest.approx(np.linalg.cond(J), rel=1e-6)
    assert out.error_max_px == pytest.approx(np.abs(e).max())


def test_first_command_of_the_model_law_is_gain_times_the_joint_step(model):
    """law 'model' (the default): 4/s times the joint step whose predicted images close the error;
    on the exact model that is the straight step to the goal."""
    rng = np.random.default_rng(1)
    ctl = controller(model, rng, velocity_limits=None)
    assert ctl.config.law == 'model'
    ctl.start()
    out = ctl.step(frame(model, Q_START, rng), Q_START, 0.0)
    np.testing.assert_allclose(out.command, 4.0 * (Q_GOAL - Q_START), atol=1e-6)
    assert out.level == OK and out.warnings == ()


def test_converges_then_commands_zeros(model):
    rng = np.random.default_rng(2)
    ctl = controller(model, rng, settle_frames=5, tolerance_px=0.05)
    assert ctl.start()[0]
    outs, q = run(ctl, model, rng, Q_START)
    last = outs[-1]
    assert last.state == ServoState.CONVERGED and not last.command.any()
    assert 'converged' in last.message.lower() and last.iteration == len(outs)
    assert all(o.error_max_px < 0.05 for o in outs[-5:]) and outs[-6].error_max_px >= 0.05
    assert len(outs) < 60
    np.testing.assert_allclose(q, Q_GOAL, atol=1e-3)
    # the error decays exponentially: the law of eq. (47) with exact J
    rms = [o.error_rms_px for o in outs]
    assert all(b < a for a, b in itertools.pairwise(rms[5:31]))
    # after convergence it stays at zero
    again = ctl.step(frame(model, q, rng), q, 100.0)
    assert again.state == ServoState.CONVERGED and not again.command.any()


@pytest.mark.parametrize('mode', ['desired', 'mean'])
def test_desired_and_mean_jacobians_converge(model, mode):
    rng = np.random.default_rng(4)
    ctl = controller(model, rng, jacobian=mode, tolerance_px=0.05)
    assert ctl.start()[0]
    outs, q = run(ctl, model, rng, Q_START)
    assert outs[-1].state == ServoState.CONVERGED
    np.testing.assert_allclose(q, Q_GOAL, atol=2e-3)


def test_desired_jacobian_fits_the_goal_configuration_when_not_given(model):
    rng = np.random.default_rng(5)
    ctl = controller(model, rng, goal_q=False, jacobian='desired')
    ok, msg = ctl.start(Q_START)
    assert ok, msg
    np.testing.assert_allclose(ctl.goal_configuration, Q_GOAL, atol=1e-8)
    _, rms = fit_configuration(model, frame(model, Q_GOAL, rng), Q_START, range(7))
    assert rms < 1e-6
    # without a joint state to fit from, start is refused with a reason
    ctl2 = controller(model, rng, goal_q=False, jacobian='mean')
    ok, msg = ctl2.start()
    assert not ok and 'joint' in msg


def test_adaptive_gain_follows_visps_law(model):
    g = AdaptiveGain(6.0, 2.0, 0.1)
    assert g(0.0) == pytest.approx(6.0) and g(1e5) == pytest.approx(2.0)
    x = 30.0
    assert g(x) == pytest.approx(4.0 * math.exp(-0.1 * x / 4.0) + 2.0)
    h = 1e-6
    assert (g(h) - g(0.0)) / h == pytest.approx(-0.1, rel=1e-4)     # slope at zero is -lambda_0'
    rng = np.random.default_rng(6)
    ctl = controller(model, rng, adaptive_gain=True, gain_zero=6.0, gain_inf=2.0, gain_slope=0.1,
                     tolerance_px=0.5)
    ctl.start()
    outs, _ = run(ctl, model, rng, Q_START)
    running = [o for o in outs if o.state == ServoState.RUNNING]
    assert all(o.gain == pytest.approx(g(o.error_max_px)) for o in running)
    assert running[0].gain < 3.5 and running[-1].gain > 5.5       # low far away, high near the goal
    assert outs[-1].state == ServoState.CONVERGED


def test_velocity_limits_scale_the_whole_vector(model):
    rng = np.random.default_rng(7)
    free = controller(model, rng)
    free.start()
    raw = free.step(frame(model, Q_START, rng), Q_START, 0.0).command
    ctl = controller(model, rng, velocity_limits=0.2, velocity_scale=0.25)
    ctl.start()
    out = ctl.step(frame(model, Q_START, rng), Q_START, 0.0)
    # the servo uses velocity_scale of the hardware limits
    assert np.abs(out.command).max() == pytest.approx(0.05)
    np.testing.assert_allclose(out.command / np.abs(out.command).max(), raw / np.abs(raw).max(), rtol=1e-9)
    assert out.scale < 1 and out.level == WARN and 'velocity limits' in out.message
    full = controller(model, rng, velocity_limits=0.2)
    full.start()
    assert np.abs(full.step(frame(model, Q_START, rng), Q_START, 0.0).command).max() == pytest.approx(0.2)


# -- safety ----------------------------------------------------------------------------------
def test_stale_inputs_halt_with_zeros(model):
    rng = np.random.default_rng(8)
    ctl = controller(model, rng, input_timeout=0.1)
    ctl.start()
    f = frame(model, Q_START, rng)
    assert ctl.step(f, Q_START, 1.0, features_received=0.95, joints_received=0.92).state == ServoState.RUNNING
    out = ctl.step(f, Q_START, 1.0, features_received=1.0, joints_received=0.85)
    assert out.state == ServoState.HALTED_STALE_INPUT and not out.command.any()
    assert 'joint states' in out.message and '0.150 s old' in out.message and out.level == ERROR
    # latched: fresh input does not restart it; start() does
    assert ctl.step(f, Q_START, 2.0).state == ServoState.HALTED_STALE_INPUT
    assert ctl.start()[0] and ctl.step(f, Q_START, 2.0).state == ServoState.RUNNING


def test_watchdog_halts_once_when_frames_stop(model):
    rng = np.random.default_rng(9)
    ctl = controller(model, rng, input_timeout=0.1)
    ctl.start()
    ctl.step(frame(model, Q_START, rng), Q_START, 1.0)
    assert ctl.check_inputs(1.05, 1.0, 1.04) is None
    out = ctl.check_inputs(1.2, 1.0, 1.19)
    assert out.state == ServoState.HALTED_STALE_INPUT and 'feature frames' in out.message
    assert not out.command.any()
    assert ctl.check_inputs(1.3, 1.0, 1.29) is None          # once
    idle = controller(model, rng)
    assert idle.check_inputs(5.0, None, None) is None        # only a running controller halts


@pytest.mark.parametrize('q_bad', [np.array([0.1, np.nan, 0, 0, 0, 0]), np.array([0, 0, 0, -np.inf, 0, 0]),
                                   np.zeros(5)])
def test_invalid_joint_values_halt(model, q_bad):
    rng = np.random.default_rng(10)
    ctl = controller(model, rng)
    ctl.start()
    out = ctl.step(frame(model, Q_START, rng), q_bad, 0.0)
    assert out.state == ServoState.HALTED_INVALID_INPUT and not out.command.any()
    assert np.isfinite(out.command).all() and 'joint' in out.message


@pytest.mark.filterwarnings('error::RuntimeWarning')
@pytest.mark.parametrize('limits', [None, 1.0])
@pytest.mark.parametrize('value', [1e300, -1e300, 1e154])
def test_absurd_pixel_values_give_a_finite_command(model, value, limits):
    """A finite but absurd pixel value (a broken tracker): finite figures, a finite (limited) command."""
    rng = np.random.default_rng(12)
    ctl = controller(model, rng, velocity_limits=limits)
    ctl.start()
    f = frame(model, Q_START, rng)
    f.left[2, 1] = value
    out = ctl.step(f, Q_START, 0.0)
    assert np.isfinite(out.command).all()
    assert math.isfinite(out.error_rms_px) and out.error_rms_px == pytest.approx(abs(value) / math.sqrt(28), rel=1e-6)
    if limits is not None:
        assert out.state == ServoState.RUNNING
        assert np.abs(out.command).max() == pytest.approx(ctl.config.velocity_scale * limits)


def test_fail_halts_a_running_controller_only(model):
    rng = np.random.default_rng(13)
    ctl = controller(model, rng)
    out = ctl.fail('broken')
    assert out.state == ServoState.IDLE and not out.command.any()
    ctl.start()
    out = ctl.fail('the control update failed (LinAlgError: SVD did not converge)')
    assert out.state == ServoState.HALTED_INVALID_INPUT and not out.command.any() and 'LinAlgError' in out.message
    assert ctl.step(frame(model, Q_START, rng), Q_START, 0.0).state == ServoState.HALTED_INVALID_INPUT  # latched


def test_lost_markers_halt(model):
    rng = np.random.default_rng(11)
    ctl = controller(model, rng, markers=(0, 1, 2, 3))
    ctl.start()
    out = ctl.step(frame(model, Q_START, rng, hide=(3,)), Q_START, 0.0)
    assert out.state == ServoState.RUNNING and out.markers_used == (0, 1, 2)
    assert len(out.error) == 12
    out = ctl.step(frame(model, Q_START, rng, hide=(3, 1)), Q_START, 0.05)
    assert out.state == ServoState.HALTED_LOST_MARKERS and not out.command.any()
    assert 'lost [1, 3]' in out.message and 'need 3' in out.message
    # the halt keeps the latest error figures (issue 11: the demo printed 'image error rms nan px' for it)
    assert out.markers_used == (0, 2) and np.isfinite(out.error_rms_px) and len(out.error) == 12
    nan_frame = StereoFeatures(0.0, model.marker_ids, np.full((7, 2), np.nan), np.full((7, 2), np.nan))
    ctl.start()
    assert ctl.step(nan_frame, Q_START, 0.1).state == ServoState.HALTED_LOST_MARKERS


def test_singularity_slows_then_halts(model):
    """Servoing toward the stretched elbow (joint 3 at 0) with the wrist nearly aligned (joint 5 ~ 0)."""
    rng = np.random.default_rng(12)
    q_goal = np.radians([0.0, 5.0, 0.0, 20.0, 0.05, -20.0])
    q_start = np.radians([0.0, 15.0, -5.0, 30.0, 15.0, -30.0])
    ctl = controller(model, rng, q_goal=q_goal, singularity_slow_threshold=200.0,
                     singularity_halt_threshold=1000.0, tolerance_px=0.001)
    ctl.start()
    outs, _ = run(ctl, model, rng, q_start, frames=400)
    assert outs[-1].state == ServoState.HALTED_SINGULARITY and not outs[-1].command.any()
    assert outs[-1].condition_number >= 1000 and 'cond(J)' in outs[-1].message
    slowed = [o for o in outs if any('singularity' in w for w in o.warnings)]
    assert len(slowed) > 3 and all(200 < o.condition_number < 1000 for o in slowed)
    scales = [o.scale for o in slowed]
    assert all(b < a for a, b in itertools.pairwise(scales)) and 0.1 <= scales[-1] < 0.5   # slower and slower


def test_leaving_a_singularity_is_not_halted(model):
    rng = np.random.default_rng(13)
    q_start = np.radians([0.0, 5.0, 0.0, 20.0, 0.3, -20.0])         # near-singular wrist
    ctl = controller(model, rng, q_goal=Q_START, tolerance_px=0.5, singularity_halt_threshold=1000.0)
    ctl.start()
    first = ctl.step(frame(model, q_start, rng), q_start, 0.0)
    assert first.condition_number > 1000 and first.state == ServoState.RUNNING
    outs, _ = run(ctl, model, rng, q_start, frames=300, t0=0.05)
    assert outs[-1].state == ServoState.CONVERGED


def test_joint_limit_slows_then_halts(model):
    rng = np.random.default_rng(14)
    upper = np.full(6, np.inf)
    upper[3] = Q_START[3] + np.radians(8.0)     # joint 4 must travel +15 deg: it cannot get there
    ctl = controller(model, rng, position_lower=-np.inf, position_upper=upper, limit_slow_margin=0.08,
                     limit_halt_margin=0.02)
    ctl.start()
    outs, q = run(ctl, model, rng, Q_START, frames=300)
    last = outs[-1]
    assert last.state == ServoState.HALTED_JOINT_LIMIT and not last.command.any()
    assert "'joint4'" in last.message
    assert q[3] < upper[3] - 0.02 + 1e-9 + np.abs([o.command[3] for o in outs]).max() * DT
    assert q[3] <= upper[3]
    slowed = [o for o in outs if any('joint4' in w for w in o.warnings)]
    assert slowed and all(0.1 - 1e-12 <= o.scale < 1 for o in slowed)
    # moving away from the limit is allowed, even inside the halt margin
    q_in = Q_START.copy()
    q_in[3] = upper[3] - 0.01
    away = controller(model, rng, q_goal=Q_START, position_lower=-np.inf, position_upper=upper)
    away.start()
    assert away.step(frame(model, q_in, rng), q_in, 0.0).state == ServoState.RUNNING


def test_divergence_halts(model):
    """A sign error between model and plant makes the error grow: halted before it runs away."""
    rng = np.random.default_rng(15)
    ctl = controller(model, rng, divergence_frames=5, divergence_growth_px=2.0)
    ctl.start()
    outs, _ = run(ctl, model, rng, Q_START, plant_sign=-1.0)
    last = outs[-1]
    assert last.state == ServoState.HALTED_DIVERGED and not last.command.any()
    assert len(outs) == 6 and 'grew for 5 frames' in last.message
    assert last.error_rms_px < 3 * outs[0].error_rms_px


def test_noise_at_the_goal_does_not_look_like_divergence(model):
    rng = np.random.default_rng(16)
    ctl = controller(model, rng, q_goal=Q_START, tolerance_px=0.01, stall_frames=0)   # never converges
    ctl.start()
    outs, _ = run(ctl, model, rng, Q_START, frames=400, sigma=0.5)
    assert len(outs) == 400 and outs[-1].state == ServoState.RUNNING


def test_a_tolerance_below_the_noise_stalls(model):
    rng = np.random.default_rng(20)
    ctl = controller(model, rng, tolerance_px=0.2, stall_frames=40)
    ctl.start()
    outs, _ = run(ctl, model, rng, Q_START, frames=400, sigma=0.5)
    last = outs[-1]
    assert last.state == ServoState.HALTED_STALLED and not last.command.any()
    assert 'tolerance 0.2 px' in last.message and last.error_max_px > 0.2
    best = min(range(len(outs) - 1), key=lambda k: outs[k].error_rms_px)
    assert len(outs) - 1 - best >= 40
    # it did converge as far as the noise allows first
    assert last.error_rms_px < 1.0 < outs[0].error_rms_px / 10


def test_pause_commands_zeros_and_resume_continues_from_the_measured_state(model):
    rng = np.random.default_rng(17)
    ctl = controller(model, rng)
    ctl.start()
    _, q = run(ctl, model, rng, Q_START, frames=5)
    applied, out = ctl.pause(True)
    assert applied and out.state == ServoState.PAUSED and not out.command.any()
    paused = ctl.step(frame(model, q, rng), q, 1.0)
    assert paused.state == ServoState.PAUSED and not paused.command.any() and paused.error_rms_px > 0
    q_moved = q + np.radians([3.0, -2.0, 1.0, -4.0, 2.0, 5.0])       # someone moved the arm meanwhile
    applied, _ = ctl.pause(False)
    assert applied and ctl.state == ServoState.RUNNING
    resumed = ctl.step(frame(model, q_moved, rng), q_moved, 2.0)
    fresh = controller(model, rng)
    fresh.start()
    expected = fresh.step(frame(model, q_moved, rng), q_moved, 2.0)
    np.testing.assert_allclose(resumed.command, expected.command, rtol=1e-12)
    assert not ctl.pause(False)[0]                                     # resume only from PAUSED
    stopped = ctl.stop()
    assert stopped.state == ServoState.IDLE and not stopped.command.any()
    assert not ctl.pause(True)[0]


def test_idle_controller_reports_the_error_but_commands_nothing(model):
    rng = np.random.default_rng(18)
    ctl = controller(model, rng)
    out = ctl.step(frame(model, Q_START, rng), Q_START, 0.0)
    assert out.state == ServoState.IDLE and not out.command.any() and out.error_max_px > 10


def test_average_frames_divides_the_noise(model):
    rng = np.random.default_rng(19)
    truth = frame(model, Q_GOAL, rng)
    frames = [frame(model, Q_GOAL, rng, sigma=0.5) for _ in range(25)]
    frames[3] = frame(model, Q_GOAL, rng, sigma=0.5, hide=(2,))
    goal = average_frames(frames)
    residual = goal.stack() - truth.stack()
    assert np.isfinite(residual).all()
    assert 0.05 < residual.std() < 0.2                 # 0.5 / sqrt(25) = 0.1
    rare = average_frames([frame(model, Q_GOAL, rng, hide=(2,)) for _ in range(3)] + [truth])
    assert not rare.visible[2] and rare.visible[[0, 1, 3]].all()
    with pytest.raises(InputError):
        average_frames([])


# -- motion limits, latency compensation, reports ----------------------------------------------
def test_acceleration_limits_start_without_a_velocity_step(model):
    rng = np.random.default_rng(40)
    free = controller(model, rng, velocity_limits=1.0, velocity_scale=0.25)
    free.start(Q_START, 0.0)
    wanted = free.step(frame(model, Q_START, rng), Q_START, DT).command
    assert np.abs(wanted).max() == pytest.approx(0.25)                # 0.25 x the hardware limit
    ctl = controller(model, rng, velocity_limits=1.0, velocity_scale=0.25, acceleration_limits=2.0,
                     tolerance_px=0.05)
    ctl.start(Q_START, 0.0)
    outs, q = run(ctl, model, rng, Q_START, t0=DT)
    first = outs[0].command
    assert np.abs(first).max() == pytest.approx(2.0 * DT)             # a * dt, not the law's full step
    np.testing.assert_allclose(first / np.abs(first).max(), wanted / np.abs(wanted).max(), rtol=1e-9)
    steps = np.abs(np.diff([np.zeros(6)] + [o.command for o in outs], axis=0)).max(axis=1)
    assert steps.max() <= 2.0 * DT * (1 + 1e-9)                        # never a larger change
    assert outs[-1].state == ServoState.CONVERGED
    np.testing.assert_allclose(q, Q_GOAL, atol=2e-3)


@pytest.mark.parametrize('how', ['stop', 'pause'])
def test_a_requested_stop_ramps_down_at_the_acceleration_limit(model, how):
    rng = np.random.default_rng(41)
    ctl = controller(model, rng, velocity_limits=1.0, velocity_scale=0.25, acceleration_limits=1.0)
    ctl.start(Q_START, 0.0)
    outs, q = run(ctl, model, rng, Q_START, frames=12, t0=DT)
    last = outs[-1].command
    assert np.abs(last).max() > 0.2
    t = 12 * DT
    out = ctl.stop(now=t) if how == 'stop' else ctl.pause(True, now=t)[1]
    assert out.state != ServoState.RUNNING and out.braking
    ramp = [out.command]
    while True:
        t += 0.02
        nxt = ctl.brake(t)                                             # the node's timer between frames
        if nxt is None:
            break
        ramp.append(nxt.command)
        if not nxt.command.any():
            assert not nxt.braking
    assert not ramp[-1].any() and len(ramp) > 10 and ctl.brake(t + 1.0) is None
    changes = np.abs(np.diff(ramp, axis=0)).max(axis=1)
    assert changes.max() <= 1.0 * 0.02 * (1 + 1e-9)                  # a * dt per timer tick
    # every step keeps the direction of the last command and shrinks it
    norms = [np.abs(c).max() for c in ramp]
    assert all(b <= a for a, b in itertools.pairwise(norms))


@pytest.mark.parametrize('halt', ['stale', 'joint limit', 'invalid'])
def test_a_halt_on_a_fault_commands_zero_at_once_even_with_acceleration_limits(model, halt):
    rng = np.random.default_rng(42)
    settings = {'velocity_limits': 1.0, 'velocity_scale': 0.25, 'acceleration_limits': 1.0, 'input_timeout': 0.1}
    if halt == 'joint limit':
        upper = np.full(6, np.inf)
        upper[3] = Q_START[3] + np.radians(3.0)
        settings.update(position_lower=-np.inf, position_upper=upper, limit_slow_margin=0.04, limit_halt_margin=0.03)
    ctl = controller(model, rng, **settings)
    ctl.start(Q_START, 0.0)
    outs, q = run(ctl, model, rng, Q_START, frames=10 if halt != 'joint limit' else 300, t0=DT)
    if halt == 'stale':
        out = ctl.step(frame(model, q, rng), q, 10.0, features_received=9.0)
    elif halt == 'invalid':
        out = ctl.step(frame(model, q, rng), np.full(6, np.nan), 0.6)
    else:
        out = outs[-1]
    assert out.state.halted and not out.command.any() and not out.braking
    assert ctl.brake(11.0) is None


def test_velocity_scale_is_refused_outside_zero_to_one():
    for bad in (0.0, 1.5, float('nan'), True):
        with pytest.raises(ServoConfigError, match='velocity_scale'):
            ServoConfig(joints=JOINTS, velocity_scale=bad)
    with pytest.raises(ServoConfigError, match='acceleration_limits'):
        ServoConfig(joints=JOINTS, acceleration_limits=[1.0, -1.0, 1.0, 1.0, 1.0, 1.0])


def test_latency_compensation_servoes_on_the_features_predicted_now(model):
    """A frame taken at q_image, with the joints now at q: the compensated error is that of q."""
    rng = np.random.default_rng(43)
    q_image = Q_START
    q_now = Q_START + np.radians([1.0, -0.5, 0.7, 1.5, -1.0, 2.0])
    late = controller(model, rng)
    late.start()
    out = late.step(frame(model, q_image, rng), q_now, 0.0, q_at_image=q_image)
    fresh = controller(model, rng)
    fresh.start()
    expected = fresh.step(frame(model, q_now, rng), q_now, 0.0)
    assert out.compensated and not expected.compensated
    np.testing.assert_allclose(out.error, expected.error, atol=1e-9)
    np.testing.assert_allclose(out.command, expected.command, rtol=1e-7, atol=1e-12)
    # turned off, or with unknown joint values at the image: the measured error
    for ctl, q_at in ((controller(model, rng, latency_compensation=False), q_image),
                      (controller(model, rng), np.full(6, np.nan))):
        ctl.start()
        plain = ctl.step(frame(model, q_image, rng), q_now, 0.0, q_at_image=q_at)
        assert not plain.compensated
        np.testing.assert_allclose(plain.error, frame(model, q_image, rng).stack() - ctl.goal.stack())


def test_idle_status_says_what_it_waits_for(model):
    rng = np.random.default_rng(44)
    ctl = ServoController(ServoConfig(joints=JOINTS))
    assert 'waiting for a model, a goal and start' in ctl.status().message
    ctl.set_model(model)
    assert 'waiting for a goal and start' in ctl.status().message
    ctl.set_goal(frame(model, Q_GOAL, rng))
    msg = ctl.status().message
    assert 'model and goal set, waiting for start' in msg and 'a model' not in msg
    assert 'model and goal set' in ctl.step(frame(model, Q_START, rng), Q_START, 0.0).message
    assert ctl.stop('stopped on request').message == 'stopped on request'


def test_a_halt_keeps_the_latest_error_figures(model):
    rng = np.random.default_rng(45)
    ctl = controller(model, rng, input_timeout=0.1)
    ctl.start()
    running = ctl.step(frame(model, Q_START, rng), Q_START, 1.0)
    out = ctl.check_inputs(2.0, 1.0, 1.0)
    assert out.state == ServoState.HALTED_STALE_INPUT
    assert out.error_rms_px == running.error_rms_px and math.isfinite(out.error_rms_px)
    assert out.markers_used == running.markers_used


def test_the_output_keeps_the_error_as_measured_beside_the_compensated_one(model):
    """With the compensation the law acts on the prediction; ``measured_error`` is what the frame measured."""
    rng = np.random.default_rng(46)
    q_now = Q_START + np.radians([1.0, -0.5, 0.7, 1.5, -1.0, 2.0])
    ctl = controller(model, rng, input_timeout=0.1)
    ctl.start()
    measured = frame(model, Q_START, rng).stack() - ctl.goal.stack()
    out = ctl.step(frame(model, Q_START, rng), q_now, 1.0, q_at_image=Q_START)
    assert out.compensated and np.abs(out.error - measured).max() > 1.0     # the prediction moved it
    np.testing.assert_allclose(out.measured_error, measured, atol=1e-9)
    halted = ctl.check_inputs(2.0, 1.0, 1.0)       # an output without a frame keeps both
    np.testing.assert_array_equal(halted.measured_error, out.measured_error)
    np.testing.assert_array_equal(halted.error, out.error)
    plain = controller(model, rng, latency_compensation=False)
    plain.start()
    out = plain.step(frame(model, Q_START, rng), q_now, 0.0, q_at_image=Q_START)
    np.testing.assert_array_equal(out.measured_error, out.error)
