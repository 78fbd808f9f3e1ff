"""How a servo run moved: overshoot, path deviation, growth of the error, settling (issue 11).

Pure functions of the recorded joint track and image error stacks, used by
``projective-servo analyze``, the demo's ``demo.json`` and ``benchmarks/bench_live_loop.py``. The
definitions are those of ``doc/live_loop.md``:

* **overshoot of joint k**: with q(0) the first joint reading of the servo phase and q* the goal
  configuration, ``max_t (q_k(t) - q_k(0)) / (q*_k - q_k(0)) - 1`` floored at 0, for joints whose
  travel ``|q*_k - q_k(0)|`` exceeds ``min_travel`` (2 deg by default); NaN for the others;
* **path deviation**: over the error stacks e(t) (starting at the first one whose norm is above half
  the largest), with u = e(0)/|e(0)|, the largest distance from the straight line to the goal,
  ``max_t |e(t) - (e(t).u) u|`` (px), and how far the stack ran past zero, ``max(0, -min_t e(t).u)``;
* **growths**: after the first ``skip`` frames, the frames whose |e| grew by more than ``rel`` of the
  previous |e| plus ``abs_px``;
* **settling time**: from the first error to the first one after which |e| stays below a tolerance.

Example
-------
>>> import numpy as np
>>> q = np.array([[0.0, 0.0], [0.5, 0.1], [1.2, 0.2], [1.0, 0.2]])
>>> joint_overshoot(q, q_goal=np.array([1.0, 0.0]), min_travel=0.01).round(3)
array([0.2, nan])
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

__all__ = ['LoopQuality', 'error_growths', 'joint_overshoot', 'joint_path_ratio', 'loop_quality',
           'path_deviation', 'settling_time']


def joint_overshoot(q, q_goal, min_travel: float = np.deg2rad(2.0)) -> np.ndarray:
    """Largest overshoot of each joint as a fraction of its travel (NaN: travel below ``min_travel``).

    Parameters
    ----------
    q : (T, n) array
        Joint readings over the servo phase; the first row is the start q(0).
    q_goal : (n,) array
        The goal configuration q*.
    """
    q = np.asarray(q, dtype=float)
    q_goal = np.asarray(q_goal, dtype=float)
    if q.ndim != 2 or len(q) == 0 or q.shape[1] != q_goal.shape[0]:
        raise ValueError(f'q must be (T, {q_goal.shape[0]}) with T >= 1, got {q.shape}')
    travel = q_goal - q[0]
    out = np.full(q.shape[1], np.nan)
    moving = np.abs(travel) > min_travel
    if moving.any():
        progress = (q[:, moving] - q[0, moving]) / travel[moving]
        out[moving] = np.maximum(np.nanmax(progress, axis=0) - 1.0, 0.0)
    return out


def joint_path_ratio(q) -> float:
    """Length of the joint path over the straight distance from its first to its last reading."""
    q = np.asarray(q, dtype=float)
    straight = float(np.linalg.norm(q[-1] - q[0]))
    path = float(np.linalg.norm(np.diff(q, axis=0), axis=1).sum())
    return path / straight if straight > 0 else float('nan')


def _active_stacks(errors) -> np.ndarray:
    errors = np.asarray(errors, dtype=float)
    if errors.ndim != 2 or len(errors) == 0:
        raise ValueError(f'errors must be (T, 4N) stacks with T >= 1, got shape {errors.shape}')
    norms = np.linalg.norm(errors, axis=1)
    first = int(np.argmax(norms > 0.5 * norms.max()))
    return errors[first:]


def path_deviation(errors) -> tuple[float, float]:
    """(largest distance from the straight line to the goal, distance run past zero), both px.

    Parameters
    ----------
    errors : (T, 4N) array
        Image error stacks s - s* of one marker set (rows (u_l, v_l, u_r, v_r) per marker), in order.
    """
    e = _active_stacks(errors)
    n0 = np.linalg.norm(e[0])
    if n0 == 0:
        return 0.0, 0.0
    u = e[0] / n0
    along = e @ u
    perpendicular = np.linalg.norm(e - along[:, None] * u[None, :], axis=1)
    return float(perpendicular.max()), float(max(0.0, -along.min()))


def error_growths(norms, skip: int = 5, rel: float = 0.05, abs_px: float = 0.5) -> int:
    """Frames after the first ``skip`` whose |e| grew by more than ``rel`` x the previous + ``abs_px``."""
    n = np.asarray(norms, dtype=float)[skip:]
    if len(n) < 2:
        return 0
    return int(np.sum(n[1:] > n[:-1] * (1.0 + rel) + abs_px))


def settling_time(times, norms, tolerance: float) -> float:
    """Seconds from the first error to the first one after which |e| stays below ``tolerance``.

    NaN if the error does not end below the tolerance.
    """
    t = np.asarray(times, dtype=float)
    n = np.asarray(norms, dtype=float)
    if len(n) == 0 or not n[-1] < tolerance:
        return float('nan')
    above = np.flatnonzero(~(n < tolerance))
    k = above[-1] + 1 if len(above) else 0
    return float(t[k] - t[0])


@dataclass(frozen=True)
class LoopQuality:
    """The figures of one servo run (see the module docstring for the definitions)."""
    overshoot: list            # per joint, fraction of its travel (None: travel under 2 deg)
    max_overshoot: float       # largest of them (0 when no joint moved enough)
    joint_path_ratio: float    # joint path length / straight distance
    deviation_px: float        # largest distance of the error stack from the straight line to the goal
    past_zero_px: float        # how far the error stack ran past zero
    growths: int               # frames after the 5th whose |e| grew by > 5 % + 0.5 px
    settling_s: float          # seconds until |e| stays under the tolerance (NaN: never)

    def as_dict(self) -> dict:
        d = asdict(self)
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in d.items()}


def loop_quality(q, q_goal, error_times, errors, tolerance_px: float,
                 min_travel: float = np.deg2rad(2.0)) -> LoopQuality:
    """All figures of a servo run from its joint readings ``q`` (T, n) and error stacks (T', 4N).

    The error stacks must share one length (one marker set). The settling time compares the largest
    component ``max |s - s*|`` with ``tolerance_px``, as the servo's own convergence test does.
    """
    errors = np.asarray(errors, dtype=float)
    over = joint_overshoot(q, q_goal, min_travel)
    dev, past = path_deviation(errors)
    norms = np.linalg.norm(errors, axis=1)
    worst = np.abs(errors).max(axis=1)
    return LoopQuality(
        overshoot=[None if not np.isfinite(x) else float(x) for x in over],
        max_overshoot=float(np.nanmax(over)) if np.isfinite(over).any() else 0.0,
        joint_path_ratio=joint_path_ratio(q),
        deviation_px=dev, past_zero_px=past, growths=error_growths(norms),
        settling_s=settling_time(error_times, worst, tolerance_px))
