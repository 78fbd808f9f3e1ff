"""Joint control and trajectory references on their own (no PyBullet): the simulator's ros2_control."""
from __future__ import annotations

import numpy as np
import pytest

from projective_servo.errors import InputError
from sim_bridge.joint_control import JointController
from sim_bridge.trajectory import TrajectoryReference, trajectory_points


def _controller(rate=100.0):
    return JointController(['a', 'b'], [-1.0, -np.inf], [1.0, np.inf], [0.5, 2.0], rate)


def test_trajectory_reference_passes_through_its_points_and_holds_outside():
    ref = TrajectoryReference(np.array([0, 1]), 2.0, [0.0, 0.0], [0.0, 0.0], np.array([1.0, 3.0]),
                              np.array([[1.0, 2.0], [3.0, -1.0]]), None)
    assert np.allclose(ref.sample(1.0), [0, 0]) and np.allclose(ref.sample(3.0), [1, 2])
    assert np.allclose(ref.sample(4.0), [2, 0.5])  # linear halfway between the points
    assert np.allclose(ref.sample(9.0), [3, -1]) and ref.end == 5.0


def test_hermite_reference_has_the_given_velocities():
    ref = TrajectoryReference(np.array([0]), 0.0, [0.0], [0.0], np.array([1.0]), np.array([[1.0]]),
                              np.array([[2.0]]))
    h = 1e-6
    assert (ref.sample(1.0) - ref.sample(1.0 - h))[0] / h == pytest.approx(2.0, rel=1e-4)
    assert (ref.sample(h) - ref.sample(0.0))[0] / h == pytest.approx(0.0, abs=1e-4)


def test_trajectory_points_clamp_and_refuse():
    times, pos, vel = trajectory_points([(0.5, [5.0]), (1.0, [-5.0])], np.array([-1.0]), np.array([1.0]),
                                        np.array([0.5]))
    assert times.tolist() == [0.5, 1.0] and pos.ravel().tolist() == [1.0, -1.0] and vel is None
    _, _, vel = trajectory_points([(1.0, [0.0], [9.0])], np.array([-1.0]), np.array([1.0]), np.array([0.5]))
    assert vel.ravel().tolist() == [0.5]
    with pytest.raises(InputError, match='not after'):
        trajectory_points([(1.0, [0.0]), (1.0, [0.0])], np.array([-1.0]), np.array([1.0]), np.array([0.5]))
    with pytest.raises(InputError, match='finite'):
        trajectory_points([(1.0, [np.nan])], np.array([-1.0]), np.array([1.0]), np.array([0.5]))


def test_velocity_command_is_clamped_and_stops_at_the_limit():
    c = _controller()
    assert c.command_velocity([9.0, -1.0]).tolist() == [0.5, -1.0]
    c.advance(300)  # 3 s: joint a would reach 1.5 but stops at its limit 1.0
    assert c.time == pytest.approx(3.0)
    assert c.q[0] == pytest.approx(1.0) and c.velocity[0] == 0.0 and c.q[1] == pytest.approx(-3.0)


def test_trajectory_is_tracked_under_the_velocity_limits_then_held():
    c = _controller()
    c.command_trajectory([(0.1, [0.9])], joint_names=['a'])  # asks 9 rad/s, allowed 0.5
    assert c.trajectory_active
    c.advance(10)
    assert c.q[0] == pytest.approx(0.05) and c.q[1] == 0.0
    c.advance(300)
    assert c.q[0] == pytest.approx(0.9) and not c.trajectory_active
    with pytest.raises(InputError, match='unknown'):
        c.command_trajectory([(1.0, [0.0])], joint_names=['z'])
    with pytest.raises(InputError, match='outside the position limits'):
        c.set_positions([2.0, 0.0])
