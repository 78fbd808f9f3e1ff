"""Joint trajectory references (JointTrajectoryController semantics), sampled at absolute simulated times.

:func:`trajectory_points` checks a JointTrajectory's points (as ``(time_from_start, positions[,
velocities])`` tuples) and :class:`TrajectoryReference` interpolates them: linearly between points,
cubic Hermite where every point carries velocities, starting from the state at the start time and
holding the final positions after the last point. No PyBullet, no ROS.
"""
from __future__ import annotations

import numpy as np

from projective_servo.errors import InputError

__all__ = ['TrajectoryReference', 'trajectory_points']


class TrajectoryReference:
    """The reference positions of a subset of the joints (``index``) from ``t0`` on.

    Parameters
    ----------
    index : (m,) int
        The joints the reference drives (indices into the world's joints).
    t0 : float
        Absolute time of ``time_from_start = 0``, where the reference starts at ``q0`` with ``v0``.
    q0, v0 : (m,)
        Positions and velocities of those joints at ``t0``.
    times : (K,)
        ``time_from_start`` of the points, strictly increasing.
    positions : (K, m)
    velocities : (K, m) or None
        With velocities: cubic Hermite interpolation; without: linear.
    """

    def __init__(self, index, t0, q0, v0, times, positions, velocities):
        self.index = index                               # (m,) joint indices
        self.times = np.concatenate([[t0], t0 + times])  # (K+1,)
        self.positions = np.vstack([q0, positions])      # (K+1, m)
        self.velocities = None if velocities is None else np.vstack([v0, velocities])
        self.end = float(self.times[-1])

    def sample(self, t: float) -> np.ndarray:
        """Reference positions (m,) at absolute time t (held outside the time span)."""
        times, pos = self.times, self.positions
        if t <= times[0]:
            return pos[0].copy()
        if t >= times[-1]:
            return pos[-1].copy()
        k = int(np.searchsorted(times, t, side='right')) - 1
        h = times[k + 1] - times[k]
        if h <= 0:
            return pos[k + 1].copy()
        s = (t - times[k]) / h
        if self.velocities is None:
            return pos[k] + s * (pos[k + 1] - pos[k])
        v = self.velocities
        h00, h10 = 2 * s ** 3 - 3 * s ** 2 + 1, s ** 3 - 2 * s ** 2 + s
        h01, h11 = -2 * s ** 3 + 3 * s ** 2, s ** 3 - s ** 2
        return h00 * pos[k] + h10 * h * v[k] + h01 * pos[k + 1] + h11 * h * v[k + 1]


def _point(k: int, p, m: int):
    """(time, positions (m,), velocities (m,) or None) of trajectory point k, checked."""
    if len(p) not in (2, 3):
        raise InputError(f'trajectory point {k}: expected (time, positions[, velocities])')
    t = float(p[0])
    pos = np.asarray(p[1], dtype=float).reshape(-1)
    if not np.isfinite(t) or t < 0:
        raise InputError(f'trajectory point {k}: time_from_start {t} must be finite and >= 0')
    if pos.shape != (m,) or not np.isfinite(pos).all():
        raise InputError(f'trajectory point {k}: positions must be {m} finite values, got {pos.tolist()}')
    vel = None
    if len(p) == 3 and p[2] is not None and len(p[2]):
        vel = np.asarray(p[2], dtype=float).reshape(-1)
        if vel.shape != (m,) or not np.isfinite(vel).all():
            raise InputError(f'trajectory point {k}: velocities must be {m} finite values')
    return t, pos, vel


def trajectory_points(points, lower, upper, velocity_limits):
    """Checked points: (times (K,), positions (K, m), velocities (K, m) or None).

    ``lower``, ``upper``, ``velocity_limits`` (m,) are the limits of the joints the points refer to:
    positions are clamped into the position limits, velocities into the velocity limits. Velocities
    are kept only when every point has them. ``points`` must not be empty.

    Raises InputError for a malformed point, non-finite values or times that do not increase.
    """
    m = len(lower)
    times, positions, velocities = [], [], []
    for k, p in enumerate(points):
        t, pos, vel = _point(k, p, m)
        if times and t <= times[-1]:
            raise InputError(f'trajectory point {k}: time_from_start {t} is not after {times[-1]}')
        times.append(t)
        positions.append(np.clip(pos, lower, upper))
        velocities.append(vel)
    vel = None
    if all(v is not None for v in velocities):
        vel = np.clip(np.vstack(velocities), -velocity_limits, velocity_limits)
    return np.array(times), np.vstack(positions), vel
