"""The live-loop figures (projective_servo.loop_quality) on tracks whose answers are known."""
import numpy as np
import pytest

from projective_servo.loop_quality import (
    error_growths,
    joint_overshoot,
    joint_path_ratio,
    loop_quality,
    path_deviation,
    settling_time,
)


def test_overshoot_is_the_fraction_of_travel_past_the_goal():
    q = np.array([[0.0, 1.0, 0.0], [0.6, 0.5, 0.0], [1.3, -0.2, 0.001], [1.0, 0.0, 0.0]])
    goal = np.array([1.0, 0.0, 0.0])
    over = joint_overshoot(q, goal, min_travel=0.01)
    assert over[0] == pytest.approx(0.3)        # 1.3 of a travel of 1
    assert over[1] == pytest.approx(0.2)        # travel -1, reached -1.2 (sign handled)
    assert np.isnan(over[2])                    # did not have to move


def test_no_overshoot_when_the_goal_is_approached_from_one_side():
    t = np.linspace(0, 1, 50)[:, None]
    q = np.hstack([1 - np.exp(-5 * t), -2 * (1 - np.exp(-5 * t))])
    assert np.all(joint_overshoot(q, np.array([1.0, -2.0])) == 0.0)


def test_path_deviation_of_a_straight_decay_is_zero_and_of_a_detour_is_its_size():
    e0 = np.array([30.0, -40.0, 10.0, 5.0])
    straight = np.array([e0 * a for a in np.linspace(1, 0, 20)])
    dev, past = path_deviation(straight)
    assert dev == pytest.approx(0.0, abs=1e-9) and past == pytest.approx(0.0, abs=1e-9)
    u = e0 / np.linalg.norm(e0)
    side = np.array([4.0, 3.0, 0.0, 0.0])       # perpendicular to e0
    assert side @ u == pytest.approx(0.0)
    detour = np.vstack([straight[:10], straight[10] + 2 * side, -0.25 * e0, np.zeros(4)])
    dev, past = path_deviation(detour)
    assert dev == pytest.approx(10.0)            # |2 * side|
    assert past == pytest.approx(0.25 * np.linalg.norm(e0))


def test_growths_count_only_real_increases_after_the_first_frames():
    norms = [100, 120, 80, 60, 50, 40, 30, 31, 35, 20, 10, 12]
    # after the first 5: 40, 30, 31 (+1: under 5 % + 0.5), 35 (+4: counted), 20, 10, 12 (+2: counted)
    assert error_growths(norms) == 2
    assert error_growths(norms, skip=0) == 2 + 1    # 100 -> 120


def test_settling_time_is_when_the_error_stays_under_the_tolerance():
    t = np.arange(10) * 0.05
    n = np.array([50, 20, 8, 1.5, 2.5, 1.0, 0.5, 0.4, 0.3, 0.2])
    assert settling_time(t, n, 2.0) == pytest.approx(0.25)
    assert np.isnan(settling_time(t, n + 5, 2.0))


def test_loop_quality_reports_every_figure_and_json_safe_values():
    q = np.array([[0.0, 0.0], [0.5, 0.0], [1.1, 0.0], [1.0, 0.0]])
    e0 = np.array([10.0, 0.0, 10.0, 0.0])
    errors = np.array([e0 * a for a in (1.0, 0.5, 0.1, 0.01)])
    quality = loop_quality(q, np.array([1.0, 0.0]), np.arange(4) * 0.05, errors, tolerance_px=2.0)
    assert quality.max_overshoot == pytest.approx(0.1)
    assert quality.overshoot[1] is None
    assert quality.joint_path_ratio == pytest.approx(1.2)
    assert quality.settling_s == pytest.approx(0.10)
    d = quality.as_dict()
    assert set(d) >= {'overshoot', 'deviation_px', 'past_zero_px', 'growths', 'settling_s'}


def test_bad_shapes_are_refused_with_the_shape():
    with pytest.raises(ValueError, match='q must be'):
        joint_overshoot(np.zeros((0, 2)), np.zeros(2))
    with pytest.raises(ValueError, match='errors must be'):
        path_deviation(np.zeros(4))
    assert np.isnan(joint_path_ratio(np.zeros((3, 2))))
