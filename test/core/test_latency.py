"""Latency compensation (projective_servo.latency): the joint-state history and the model's correction."""
import numpy as np
import pytest

from projective_servo.errors import InputError
from projective_servo.latency import JointHistory, JointPredictor, estimate_actuation_delay, latency_correction
from sim_bridge.testing.servo_plant import Q_GOAL, Q_START, frame, plant_model


def test_history_interpolates_between_samples():
    h = JointHistory(horizon=1.0)
    for t in np.arange(0.0, 0.5, 0.01):
        assert h.add(t, [t, 2 * t, -t])
    np.testing.assert_allclose(h.at(0.123), [0.123, 0.246, -0.123])
    np.testing.assert_allclose(h.at(0.0), [0.0, 0.0, 0.0])
    np.testing.assert_allclose(h.at(3.0), h.latest[1])            # after the newest: the newest
    assert h.at(-0.01) is None and JointHistory().at(0.0) is None  # before the oldest, or empty: unknown


def test_history_keeps_its_horizon_and_refuses_what_would_mix_it_up():
    h = JointHistory(horizon=0.1)
    for t in np.arange(0.0, 1.0, 0.01):
        h.add(t, [t])
    assert len(h) in (10, 11, 12) and h.at(0.85) is None and h.at(0.95) is not None
    assert not h.add(0.95, [0.5])                # older than the newest
    assert not h.add(2.0, [1.0, 2.0])            # other length
    assert not h.add(2.0, [np.nan]) and not h.add(np.inf, [1.0])
    assert h.latest[0] == pytest.approx(0.99)
    assert h.add(h.latest[0], [7.0]) and h.latest[1].tolist() == [7.0]    # same stamp: replaced
    assert h.add(0.2, [3.0]) and len(h) == 1 and h.at(0.2).tolist() == [3.0]   # the clock jumped back: restart
    h.clear()
    assert len(h) == 0 and h.latest is None
    with pytest.raises(InputError, match='horizon'):
        JointHistory(0.0)


def test_correction_moves_the_measured_features_to_now():
    """With the exact model, s(q_image) + m(q_now) - m(q_image) is s(q_now)."""
    model = plant_model()
    rng = np.random.default_rng(0)
    markers = list(model.marker_ids)
    s_image = frame(model, Q_START, rng).stack()
    s_now = frame(model, Q_GOAL, rng).stack()
    corr = latency_correction(model, Q_GOAL, Q_START, markers)
    np.testing.assert_allclose(s_image + corr, s_now, atol=1e-9)
    assert not latency_correction(model, Q_START, Q_START, markers).any()     # at rest: nothing
    sub = latency_correction(model, Q_GOAL, Q_START, [4, 1])
    np.testing.assert_allclose(sub, corr.reshape(-1, 4)[[4, 1]].reshape(-1), atol=1e-12)


# -- the joints when the command acts: the actuation delay and the prediction ------------------------

def _delayed_arm(delay, command_times, commands, rate=100.0, end=2.0, q0=0.0):
    """Joint states (t, q, v) of a 2-joint arm whose velocity follows each command ``delay`` s after it."""
    ct = np.asarray(command_times, float)
    c = np.asarray(commands, float)
    t = np.arange(0.0, end, 1.0 / rate)
    k = np.searchsorted(ct + delay, t, side='right') - 1
    v = np.where(k[:, None] >= 0, c[np.maximum(k, 0)], 0.0)
    q = q0 + np.concatenate([[np.zeros(2)], np.cumsum(v[:-1] / rate, axis=0)])
    return t, q, v


def test_actuation_delay_is_found_from_the_velocities_against_the_commands():
    ct = [0.0, 0.3, 0.55, 0.9, 1.2]
    c = [[0.1, 0.0], [0.4, -0.2], [0.2, -0.1], [0.0, 0.3], [0.05, 0.0]]
    for delay in (0.0, 0.037, 0.12, 0.26):
        t, _q, v = _delayed_arm(delay, ct, c)
        tau = estimate_actuation_delay(ct, c, t, v)
        assert delay - 0.011 <= tau <= delay + 1e-9, (delay, tau)      # within a joint-state period, never past it
    # from rest, the first command's showing bounds the delay from below
    t, _q, v = _delayed_arm(0.1, [0.0], [[0.3, 0.1]])
    assert 0.089 <= estimate_actuation_delay([0.0, 0.5], [[0.3, 0.1], [0.3, 0.1]], t, v) <= 0.1
    # a velocity that never changed cannot tell a delay: None
    assert estimate_actuation_delay([0.0, 0.5], [[0.3, 0.1], [0.3, 0.1]], t, np.tile([0.3, 0.1], (len(t), 1))) is None
    assert estimate_actuation_delay([0.0], [[0.3, 0.1]], t, v) is None


def test_predictor_moves_the_newest_joint_state_on_by_its_velocity_and_the_commands_not_yet_acting():
    delay = 0.08
    ct, c = [0.0, 0.3, 0.6], [[0.2, 0.0], [-0.1, 0.3], [0.4, 0.1]]
    t, q, v = _delayed_arm(delay, ct, c, end=0.655)
    p = JointPredictor()
    for k in range(len(t)):
        p.add_joint_state(t[k], q[k], v[k])
        for i in np.flatnonzero(np.isclose(ct, t[k])):
            p.add_command(ct[i], c[i])
    now = 0.66                            # the newest joint state is at 0.65; the command of 0.6 acts at 0.68
    predicted = p.at_effect(now)
    assert delay - 0.011 <= p.delay <= delay
    # by hand: c1 until 0.6 + delay, then c2 until now + delay, from q at 0.65
    expected = q[-1] + np.array(c[1]) * (0.6 + p.delay - 0.65) + np.array(c[2]) * (now - 0.6)
    np.testing.assert_allclose(predicted, expected, atol=1e-12)
    true_then = np.array(c[0]) * 0.3 + np.array(c[1]) * 0.3 + np.array(c[2]) * (now + delay - 0.6 - delay)
    np.testing.assert_allclose(predicted, true_then, atol=0.011 * 0.5)      # the truth, within the delay's step
    np.testing.assert_allclose(p.at_image(0.3 + delay), q[int(round((0.3 + delay) * 100))], atol=1e-12)


def test_predictor_without_measured_velocities_or_commands():
    p = JointPredictor()
    assert p.at_effect(11.0) is None                                      # no joint state yet
    p.add_joint_state(11.0, [0.5], None)
    np.testing.assert_allclose(p.at_effect(11.2), [0.5])                  # no command known: standing
    p.add_command(10.9, [1.0])                                            # the command in force then moves it
    np.testing.assert_allclose(p.at_effect(11.2), [0.7])
    p.add_command(11.1, [-1.0])                                           # ... until the next one (no delay known)
    np.testing.assert_allclose(p.at_effect(11.2), [0.5 + 0.1 - 0.1])
    assert p.delay == 0.0
    p.add_command(0.2, [3.0])                                             # the clock jumped back: both restart
    p.add_joint_state(0.2, [0.0], [0.0])
    np.testing.assert_allclose(p.at_effect(0.3), [0.3])


def test_predictor_refuses_joint_states_of_another_clock():
    """Joint states stamped far from the commands' clock (another machine's, or simulated time against a
    wall clock): no prediction (None), the servo then uses the measured joints."""
    p = JointPredictor()
    p.add_joint_state(3.0, [0.0], [0.0])
    p.add_command(1.7e9, [1.0])
    assert p.at_effect(1.7e9 + 0.05) is None
    assert p.at_effect(2.9) is None                       # 'now' before the newest reading
    np.testing.assert_allclose(p.at_effect(3.5), [0.0])   # the same clock: standing (the command is not of it)


def _slowing_arm(sigma=0.0, seed=0):
    """A servo run's commands at 20 Hz (a ramp, then an exponential decay toward the goal) acting 60 ms
    after their sending until 1 s, 200 ms after (the simulated graph's delay grew so near the goal on a
    loaded machine), joint velocities at 100 Hz with noise ``sigma``."""
    ct = np.arange(0.0, 2.0, 0.05)
    j = np.arange(len(ct))
    size = np.minimum(j / 6, 1.0) * 0.85 ** np.maximum(j - 12, 0)
    c = np.stack([0.4 * size * np.cos(0.2 * j), -0.3 * size], axis=1)
    delay = np.where(ct < 1.0, 0.06, 0.2)
    t = np.arange(0.0, 2.0, 0.01)
    k = np.searchsorted(ct + delay, t, side='right') - 1
    v = np.where(k[:, None] >= 0, c[np.maximum(k, 0)], 0.0)
    return ct, c, t, v + np.random.default_rng(seed).normal(0.0, sigma, v.shape)


def test_actuation_delay_follows_a_delay_that_grows_near_the_goal():
    """The newest commands decide, small as they are: a fit over the whole history gave 51 ms here,
    led by the large changes of the start."""
    ct, c, t, v = _slowing_arm()
    assert np.linalg.norm(np.diff(c[-8:], axis=0), axis=1).max() < 0.004          # small changes only
    assert 0.189 <= estimate_actuation_delay(ct, c, t, v) <= 0.2
    assert 0.189 <= estimate_actuation_delay(ct, c, t, _slowing_arm(0.005)[3]) <= 0.211   # noise ~ the changes
    # noise 10-30 times the newest changes: they cannot tell, the longer history does (not a random delay)
    for seed in range(4):
        assert 0.05 <= estimate_actuation_delay(ct, c, t, _slowing_arm(0.05, seed)[3]) <= 0.061, seed
    # only the start's delay when the newest samples show no command's start (arm at rest since)
    held = np.vstack([c[:30], np.repeat(c[29:30], 10, axis=0)])
    k = np.searchsorted(ct + 0.06, t, side='right') - 1
    v_held = np.where(k[:, None] >= 0, held[np.maximum(k, 0)], 0.0)
    assert 0.049 <= estimate_actuation_delay(ct, held, t, v_held) <= 0.06 + 1e-9
