"""Kinematic joint control at a fixed physics step: the simulator's ros2_control (no PyBullet, no ROS).

Every physics step (``1 / physics_rate`` s) the commanded motion is integrated in numpy, limited by
the joint velocity limits and clamped to the position limits. Two controllers, as in ros2_control:

* velocity: :meth:`JointController.command_velocity` holds the velocities until the next command
  (JointGroupVelocityController); a joint stops at its position limit;
* trajectory: :meth:`JointController.command_trajectory` follows a
  :class:`~sim_bridge.trajectory.TrajectoryReference` (JointTrajectoryController) under the velocity
  limits; after the last point the final positions are held.

A new command of either kind replaces the current one. Time is counted in whole physics steps, so a
run is exactly reproducible.
"""
from __future__ import annotations

import numpy as np

from projective_servo.errors import InputError

from .trajectory import TrajectoryReference, trajectory_points

__all__ = ['JointController']


class JointController:
    """Joint positions, velocities and the active command of ``names`` (n joints).

    Parameters
    ----------
    names : list of str
    lower, upper, velocity_limits : (n,)
        Position limits (rad or m; +-inf for a continuous joint) and velocity limits (> 0).
    physics_rate : float
        Integration steps per simulated second.
    """

    def __init__(self, names, lower, upper, velocity_limits, physics_rate: float):
        self.names = list(names)
        self.n = len(self.names)
        self.lower, self.upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        self.velocity_limits = np.asarray(velocity_limits, dtype=float)
        self.physics_rate = float(physics_rate)
        self.steps = 0
        self.q = np.zeros(self.n)
        self.velocity = np.zeros(self.n)
        self._cmd_velocity = np.zeros(self.n)
        self._trajectory: TrajectoryReference | None = None
        self._hold = np.zeros(self.n)

    @property
    def time(self) -> float:
        """Simulated time in seconds (an exact multiple of the physics step)."""
        return self.steps / self.physics_rate

    @property
    def trajectory_active(self) -> bool:
        """A trajectory is being followed and its last point's time has not passed yet."""
        return self._trajectory is not None and self.time < self._trajectory.end - 1e-12

    def vector(self, values, what: str) -> np.ndarray:
        """``values`` as a finite (n,) float vector; InputError naming ``what`` otherwise."""
        v = np.asarray(values, dtype=float).reshape(-1)
        if v.shape != (self.n,):
            raise InputError(f'{what}: expected {self.n} values ({self.names}), got {v.size}')
        if not np.isfinite(v).all():
            raise InputError(f'{what}: non-finite values {v.tolist()}')
        return v

    def outside_limits(self, q) -> list:
        """Names of the joints whose value in ``q`` (n,) lies outside the position limits."""
        q = np.asarray(q, dtype=float)
        return [self.names[k] for k in np.flatnonzero((q < self.lower - 1e-9) | (q > self.upper + 1e-9))]

    def set_positions(self, q) -> None:
        """Teleport the joints to ``q`` (n,) and cancel every command (the robot then holds still)."""
        q = self.vector(q, 'set_joint_positions')
        bad = self.outside_limits(q)
        if bad:
            raise InputError(f'set_joint_positions: outside the position limits of {bad}')
        self.q = np.clip(q, self.lower, self.upper)
        self.velocity[:] = 0.0
        self._cmd_velocity[:] = 0.0
        self._trajectory = None

    def command_velocity(self, qdot) -> np.ndarray:
        """Hold joint velocities ``qdot`` (n,) until the next command; returns them clamped to the limits."""
        v = self.vector(qdot, 'command_velocity')
        v = np.clip(v, -self.velocity_limits, self.velocity_limits)
        self._cmd_velocity = v
        self._trajectory = None
        return v.copy()

    def command_trajectory(self, points, joint_names=None, start_time: float | None = None) -> None:
        """Follow ``points`` for ``joint_names`` from ``start_time`` (see StereoArmWorld.command_trajectory)."""
        names = list(self.names) if joint_names is None else [str(n) for n in joint_names]
        unknown = [n for n in names if n not in self.names]
        if unknown:
            raise InputError(f'trajectory: unknown joint(s) {unknown}; joints: {self.names}')
        if len(set(names)) != len(names) or not names:
            raise InputError(f'trajectory: joint names must be distinct and non-empty, got {names}')
        index = np.array([self.names.index(n) for n in names], dtype=int)
        points = list(points)
        if not points:
            self._cmd_velocity[:] = 0.0
            self._trajectory = None
            return
        times, positions, vel = trajectory_points(points, self.lower[index], self.upper[index],
                                                  self.velocity_limits[index])
        t0 = self.time if start_time is None else float(start_time)
        if not np.isfinite(t0):
            raise InputError(f'trajectory: start time {start_time} is not finite')
        self._trajectory = TrajectoryReference(index, t0, self.q[index].copy(), self.velocity[index].copy(),
                                               times, positions, vel)
        self._hold = self.q.copy()
        self._cmd_velocity[:] = 0.0

    def advance(self, n: int) -> None:
        """Integrate ``n`` physics steps of the active command."""
        lo, hi, vmax, h = self.lower, self.upper, self.velocity_limits, 1.0 / self.physics_rate
        q = self.q
        for _ in range(n):
            t_next = (self.steps + 1) / self.physics_rate
            if self._trajectory is not None:
                traj = self._trajectory
                target = self._hold.copy()
                target[traj.index] = traj.sample(t_next)
                delta = np.clip(target - q, -vmax * h, vmax * h)
            else:
                delta = self._cmd_velocity * h
            q_new = np.clip(q + delta, lo, hi)
            self.velocity = (q_new - q) / h
            q = q_new
            self.steps += 1
        self.q = q
