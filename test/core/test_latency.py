"""Latency compensation (projective_servo.latency): the joint-state history and the model's correction."""
import numpy as np
import pytest

from projective_servo.errors import InputError
from projective_servo.latency import JointHistory, latency_correction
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
