"""The servo's safety scales and motion limit, as free functions (moveit_servo's ``utils/common``).

Each returns a :class:`Scaling` (a factor in [0, 1] on the whole command, a halt reason or a
warning) from the current state, so the controller's step only multiplies them:
:func:`singularity_scaling` (with :func:`.control.moving_toward_singularity`), :func:`joint_limit_scaling`;
:func:`limit_acceleration` and :class:`MotionLimiter` keep each joint's change of speed within its
acceleration limit (a smooth start, a ramp down on stop). :mod:`projective_servo.control` re-exports
them beside the error, Jacobian and law steps.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

__all__ = ['MIN_SLOW_DOWN', 'MotionLimiter', 'Scaling', 'joint_limit_scaling', 'limit_acceleration',
           'singularity_scaling', 'slow_down']

#: the slowest a slow-down scales the command (at the halt threshold or margin): it reaches the halt
#: in finite time rather than creeping toward it forever
MIN_SLOW_DOWN = 0.1


class Scaling(NamedTuple):
    """A safety scale: multiply the command by ``scale``; ``halt`` (a reason) stops the servo instead."""

    scale: float = 1.0
    warning: str | None = None
    halt: str | None = None


def slow_down(fraction: float) -> float:
    """Scale for the remaining fraction (1 at the slow threshold, 0 at the halt one): 1 down to MIN_SLOW_DOWN.

    >>> slow_down(1.0), slow_down(0.0), slow_down(-3.0)
    (1.0, 0.1, 0.1)
    """
    return MIN_SLOW_DOWN + (1.0 - MIN_SLOW_DOWN) * min(max(fraction, 0.0), 1.0)


def singularity_scaling(cond: float, approaching: bool, slow_threshold: float, halt_threshold: float) -> Scaling:
    """Slow down, then halt, when moving toward a higher condition number (moveit_servo's
    ``velocityScalingFactorForSingularity``); motion toward lower cond is never slowed.

    >>> singularity_scaling(200.0, True, 300.0, 3000.0).scale
    1.0
    >>> singularity_scaling(1650.0, True, 300.0, 3000.0).scale
    0.55
    >>> singularity_scaling(5000.0, False, 300.0, 3000.0).halt is None
    True
    """
    if not cond > slow_threshold or not approaching:
        return Scaling()
    if cond >= halt_threshold:
        return Scaling(0.0, halt=f'cond(J) = {cond:.0f} >= singularity_halt_threshold {halt_threshold:g}')
    s = slow_down((halt_threshold - cond) / (halt_threshold - slow_threshold))
    return Scaling(s, warning=f'approaching a singularity: cond(J) = {cond:.0f}, scaled by {s:.3f}')


def joint_limit_scaling(q, qdot, lower, upper, slow_margin, halt_margin, names) -> Scaling:
    """Joint-limit margins (moveit_servo's ``jointLimitVelocityScalingFactor`` and halt).

    A joint outside its limits, or within ``halt_margin`` of one and moving toward it, halts; within
    ``slow_margin`` of a limit and moving toward it, the command is slowed linearly from 1 down to
    :data:`MIN_SLOW_DOWN` at the halt margin (the nearest joint decides). All arrays (n,); ``names``
    name the joints in the messages.

    >>> round(joint_limit_scaling([0.95], [1.0], [-1.0], [1.0], [0.1], [0.0], ['j']).scale, 6)
    0.55
    >>> joint_limit_scaling([0.95], [-1.0], [-1.0], [1.0], [0.1], [0.02], ['j']).scale
    1.0
    """
    q, qdot = np.asarray(q, dtype=float), np.asarray(qdot, dtype=float)
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    slow, halt = np.asarray(slow_margin, dtype=float), np.asarray(halt_margin, dtype=float)
    distance = np.where(qdot > 0, upper - q, np.where(qdot < 0, q - lower, np.inf))
    hit = (q < lower) | (q > upper) | ((distance <= halt) & (qdot != 0))
    if hit.any():
        k = int(np.flatnonzero(hit)[0])
        return Scaling(0.0, halt=f'joint {names[k]!r} at {q[k]:.4f} within {halt[k]:g} of its limits '
                                 f'[{lower[k]:g}, {upper[k]:g}] (moving toward it)')
    near = distance < slow
    if not near.any():
        return Scaling()
    factors = (distance[near] - halt[near]) / (slow[near] - halt[near])
    k = int(np.flatnonzero(near)[np.argmin(factors)])
    s = slow_down(float(factors.min()))
    return Scaling(s, warning=f'joint {names[k]!r} near its limit: scaled by {s:.3f}')


def limit_acceleration(qdot, previous, acceleration_limits, dt: float) -> np.ndarray:
    """The command nearest ``qdot`` on the straight line from ``previous`` that no joint reaches faster
    than its acceleration limit: ``|qdot_k - previous_k| <= a_k dt`` (moveit_servo's acceleration
    limits: a smooth start, no velocity step at the first command, a ramp down on a stop).

    Parameters
    ----------
    qdot, previous : ndarray, shape (n,)
        The wanted command and the last one sent (zeros at rest).
    acceleration_limits : ndarray, shape (n,) or None
        rad/s^2 or m/s^2 (inf = none); None = no limits.
    dt : float
        Time since the last command (s), >= 0.

    >>> limit_acceleration([1.0, 0.5], [0.0, 0.0], [2.0, 2.0], 0.1).tolist()
    [0.2, 0.1]
    >>> limit_acceleration([0.0, 0.0], [0.2, 0.1], [2.0, 2.0], 0.05).tolist()
    [0.1, 0.05]
    """
    qdot = np.asarray(qdot, dtype=float)
    if acceleration_limits is None:
        return qdot
    previous = np.asarray(previous, dtype=float)
    delta = qdot - previous
    allowed = np.asarray(acceleration_limits, dtype=float) * max(float(dt), 0.0)
    with np.errstate(divide='ignore', invalid='ignore'):
        ratio = np.where(delta == 0, 0.0, np.abs(delta) / allowed)
    worst = float(np.max(ratio, initial=0.0))
    if worst <= 1.0:
        return qdot
    return previous + delta / worst


class MotionLimiter:
    """The last command sent and its time: acceleration-limits the next one, and ramps down to rest.

    Parameters
    ----------
    acceleration_limits : sequence (n,) or None
        rad/s^2 or m/s^2 per joint (inf = none); None = no limits (then every stop is immediate).
    n_joints : int

    :meth:`command` passes a running servo's command through :func:`limit_acceleration`;
    :meth:`brake` gives the next command of a ramp from the last one down to zero (a stop where
    stopping gently is safe); :meth:`stop_now` forgets the last command (a halt that must send
    zero at once). The interval credited to one step is at most :attr:`MAX_INTERVAL` (a late frame
    does not allow a larger jump); the first command after :meth:`start` without a time uses it.
    """

    #: the longest interval (s) one step may use to change the command
    MAX_INTERVAL = 0.1

    def __init__(self, acceleration_limits, n_joints: int):
        self.limits = None if acceleration_limits is None else np.asarray(acceleration_limits, dtype=float)
        self.last = np.zeros(n_joints)
        self.time = -math.inf

    @property
    def moving(self) -> bool:
        """Whether the last command was not zero."""
        return bool(self.last.any())

    def start(self, now: float | None) -> None:
        """A new run starts at ``now`` (None: unknown); the last command stays the starting point."""
        if now is not None and math.isfinite(now):
            self.time = float(now)

    def _interval(self, now: float | None) -> float:
        if now is None:
            return 0.0
        if not math.isfinite(self.time):
            return self.MAX_INTERVAL
        return min(max(float(now) - self.time, 0.0), self.MAX_INTERVAL)

    def _send(self, qdot: np.ndarray, now: float | None) -> np.ndarray:
        self.last = qdot
        if now is not None and math.isfinite(now):
            self.time = float(now)
        return qdot.copy()

    def command(self, qdot, now: float | None) -> np.ndarray:
        """The command to send for the wanted ``qdot`` at ``now`` (s)."""
        return self._send(limit_acceleration(qdot, self.last, self.limits, self._interval(now)), now)

    def brake(self, now: float | None) -> np.ndarray:
        """The next command of the ramp to rest (zeros at once without limits)."""
        if self.limits is None:
            return self.stop_now()
        return self._send(limit_acceleration(np.zeros_like(self.last), self.last, self.limits,
                                             self._interval(now)), now)

    def stop_now(self) -> np.ndarray:
        """Zero at once; returns the zero command."""
        self.last = np.zeros_like(self.last)
        return self.last.copy()


# -- 5. progress ----------------------------------------------------------------------------------
