"""Teaching by showing without ROS: GoalCapture averages frames into the controller's goal."""
import numpy as np
import pytest

from projective_servo.errors import InputError
from projective_servo.goal import GoalCapture, average_frames
from projective_servo.servo import ServoConfig, ServoController
from sim_bridge.testing.servo_plant import JOINTS, Q_GOAL, Q_START, frame, plant_model


@pytest.fixture
def model():
    return plant_model()


def test_capture_averages_frames_and_joint_values_into_the_goal(model):
    rng = np.random.default_rng(30)
    ctl = ServoController(ServoConfig(joints=JOINTS, jacobian='desired'), model)
    capture = GoalCapture(frames=4, deadline=10.0)
    frames = [frame(model, Q_GOAL, rng, sigma=0.5) for _ in range(4)]
    qs = [Q_GOAL + rng.normal(scale=1e-4, size=6) for _ in range(4)]
    assert [capture.add(f, q) for f, q in zip(frames, qs)] == [False, False, False, True]
    assert capture.add(frame(model, Q_START, rng), Q_START)           # later frames are ignored
    assert len(capture.frames) == 4 and capture.expired(100.0) is None
    ok, message = capture.apply(ctl)
    assert ok and 'goal captured from 4 frames: markers [0, 1, 2, 3, 4, 5, 6]' == message
    np.testing.assert_allclose(ctl.goal.stack(), average_frames(frames).stack())
    np.testing.assert_allclose(ctl.goal_configuration, np.mean(qs, axis=0))
    assert ctl.start(Q_START)[0]


def test_capture_without_joint_values_for_every_frame_leaves_them_to_the_fit(model):
    rng = np.random.default_rng(31)
    ctl = ServoController(ServoConfig(joints=JOINTS), model)
    capture = GoalCapture(frames=2)
    capture.add(frame(model, Q_GOAL, rng), Q_GOAL)
    capture.add(frame(model, Q_GOAL, rng), np.full(6, np.nan))        # a NaN joint state
    ok, message = capture.apply(ctl)
    assert ok and 'no joint values' in message and ctl.goal_configuration is None


def test_a_refused_capture_keeps_the_previous_goal(model):
    rng = np.random.default_rng(32)
    ctl = ServoController(ServoConfig(joints=JOINTS, markers=(0, 1, 2)), model)
    ctl.set_goal(frame(model, Q_GOAL, rng))
    before = ctl.goal.stack().copy()
    capture = GoalCapture(frames=1)
    capture.add(frame(model, Q_START, rng, hide=(1,)))
    ok, message = capture.apply(ctl)
    assert not ok and message.startswith('capture_goal:') and 'need 3' in message
    np.testing.assert_array_equal(ctl.goal.stack(), before)


def test_capture_deadline_and_bad_settings(model):
    rng = np.random.default_rng(33)
    capture = GoalCapture(frames=3, deadline=1.0)
    capture.add(frame(model, Q_GOAL, rng))
    assert capture.expired(0.5) is None
    assert capture.expired(1.5) == 'only 1 of 3 frames arrived in time'
    with pytest.raises(InputError, match='2 of 3|1 of 3'):
        capture.goal()
    for bad in (0, -1, 2.5, True):
        with pytest.raises(InputError, match='frames'):
            GoalCapture(frames=bad)
