"""Trial motions that need no tuning: grown outward while every marker stays in view (issue 13).

The paper's trial amplitudes (30 to 60 deg) take the markers of a close rig out of the images; hand
halving them per rig is what this replaces. A :class:`TrialPlan` visits, for each joint and each side
of the zero reference, the protocol's fractions of the robot profile's largest amplitude in growing
order (e.g. +1/2 then +1, then -1/2 then -1). After each view it is asked :meth:`TrialPlan.judge`:
a view is kept when every marker seen in both images at the zero reference is still seen in both,
at least ``margin_px`` inside the image when the image size is known. With the image size, a marker
that is lost although its position extrapolated from the zero reference and the last kept view of
that side (linear in the angle) lies well inside both images is taken as hidden (by the arm or
another marker), not as leaving the view: the view is kept. When a view fails, the larger
poses of that joint and side are dropped, and if that side has no view yet, the plan tries half the
failed amplitude (down to ``min_fraction`` of the largest) before it moves on. What each joint
reached is :meth:`TrialPlan.amplitudes_used`.

Two things save moves that could only fail or repeat a view (issue 13: an acquisition in seconds).
Given the robot profile's position limits, each pose is clamped into them (an arm held at its
limit would otherwise be waited for until it counts as stopped short), and a pose that the clamp
makes equal to the zero reference or to the pose before it on that side is left out. With the image
size, once a view of a side is kept, the next larger pose of that side is left out (and the larger
ones after it) when some marker's position extrapolated to it, linearly in the joint displacement
from the zero reference through that view, lies outside an image: that pose would fail, and the
poses after a failed one are dropped anyway; the views kept are the same, one move sooner.

Example
-------
>>> import numpy as np
>>> plan = TrialPlan(np.zeros(1), ['revolute'], [0.4], fractions=(-1.0, -0.5, 0.5, 1.0))
>>> plan.poses[:, 0].tolist()
[0.0, 0.2, 0.4, -0.2, -0.4]
>>> seen = np.zeros((2, 2)); lost = np.array([[0.0, 0.0], [np.nan, np.nan]])
>>> [plan.judge(i, seen, seen)[0] for i in (0, 1)]
[True, True]
>>> plan.judge(2, lost, lost)[0]     # +0.4 lost marker 1: +0.2 stays the largest on that side
False
>>> [plan.judge(i, seen, seen)[0] for i in (3, 4)]
[True, True]
>>> [a.round(2).tolist() for a in plan.amplitudes_used()]
[[-0.4], [0.2]]
"""
from __future__ import annotations

import numpy as np

from ..errors import InputError

__all__ = ['TrialPlan', 'in_view']


def in_view(left, right, image_size=None, margin_px: float = 0.0) -> np.ndarray:
    """(M,) bool: markers seen in both images and, given ``image_size`` (w, h), at least ``margin_px``
    inside both borders."""
    seen = np.isfinite(left).all(axis=1) & np.isfinite(right).all(axis=1)
    if image_size is not None:
        w, h = image_size
        m = margin_px
        for px in (left, right):
            with np.errstate(invalid='ignore'):
                seen &= (px[:, 0] >= m) & (px[:, 0] <= w - 1 - m) & (px[:, 1] >= m) & (px[:, 1] <= h - 1 - m)
    return seen


class TrialPlan:
    """The poses of an acquisition, revised as views are judged (see the module docstring).

    Parameters
    ----------
    zero_reference : (n,) array
    kinds : sequence of 'revolute' / 'prismatic'
    amplitudes : (n,) array
        Largest trial motion per joint (the robot profile's).
    fractions : sequence of float
        The protocol's multiples of the amplitude (signs give the sides).
    return_to_zero : bool
        Visit the zero reference again after each joint.
    image_size : (width, height) or None
        With it, a marker closer than ``margin_px`` to the border fails a view.
    min_markers : int
        A view with fewer markers seen in both images fails too (the estimation needs that many).
    lower, upper : (n,) array or None
        Position limits (the robot profile's): poses are clamped into them.
    predict : bool
        Leave out a pose whose extrapolated markers leave an image (with ``image_size``).
    """

    def __init__(self, zero_reference, kinds, amplitudes, fractions=(-1.0, -0.5, 0.5, 1.0),
                 return_to_zero: bool = False, image_size=None, margin_px: float = 10.0,
                 min_fraction: float = 0.125, min_markers: int = 5, lower=None, upper=None, predict: bool = True):
        self.q0 = np.asarray(zero_reference, dtype=float).reshape(-1)
        n = len(self.q0)
        self.amp = np.asarray(amplitudes, dtype=float).reshape(-1)
        if len(kinds) != n or self.amp.shape != (n,) or not np.isfinite(self.amp).all() or (self.amp == 0).any():
            raise InputError(f'trial plan: expected {n} joint types and {n} finite non-zero amplitudes')
        fr = [float(f) for f in fractions]
        if not fr or any(f == 0 or not np.isfinite(f) for f in fr):
            raise InputError(f'fractions: expected non-zero finite values, got {fr}')
        self.image_size = None if image_size is None or len(image_size) == 0 else tuple(map(float, image_size))
        self.margin_px = float(margin_px)
        self.min_fraction = float(min_fraction)
        self.min_markers = int(min_markers)
        self.predict = bool(predict)
        self.lower = np.full(n, -np.inf) if lower is None else np.asarray(lower, dtype=float).reshape(-1)
        self.upper = np.full(n, np.inf) if upper is None else np.asarray(upper, dtype=float).reshape(-1)
        if self.lower.shape != (n,) or self.upper.shape != (n,) or (self.lower > self.upper).any():
            raise InputError(f'trial plan: expected {n} lower and {n} upper position limits, lower <= upper')
        # tags: None for a zero-reference pose, else (joint, side, fraction of the amplitude)
        self.tags: list = [None]
        for k in range(n):
            for side in (s for s in (1.0, -1.0) if any(np.sign(f) == s for f in fr)):
                before = 0.0
                for f in sorted(abs(f) for f in fr if np.sign(f) == side):
                    d = self.displacement((k, side, f))
                    if abs(d - before) > 1e-9 * max(1.0, abs(self.amp[k])):   # not clamped onto the one before
                        self.tags.append((k, side, f))
                    before = d
            if return_to_zero:
                self.tags.append(None)
        self._reached: dict = {}
        self._reference: np.ndarray | None = None
        self._reference_px: tuple | None = None
        self._last_kept: dict = {}      # (joint, side) -> (fraction, left, right) of its last kept view
        self.notes: list[str] = []

    def pose(self, tag) -> np.ndarray:
        """The joint values of a tag: the zero reference, one joint displaced (clamped into the limits)."""
        q = self.q0.copy()
        if tag is not None:
            k, side, f = tag
            q[k] = np.clip(q[k] + side * f * self.amp[k], self.lower[k], self.upper[k])
        return q

    def displacement(self, tag) -> float:
        """The displaced joint's motion from the zero reference at a (joint, side, fraction) tag."""
        k = tag[0]
        return float(self.pose(tag)[k] - self.q0[k])

    @property
    def poses(self) -> np.ndarray:
        return np.array([self.pose(t) for t in self.tags])

    def _leaving(self, markers, key, f) -> np.ndarray:
        """Of the lost ``markers``, those whose extrapolated position nears the border (or all, no size)."""
        if self.image_size is None or self._reference_px is None:
            return markers
        w, h = self.image_size
        m = self.margin_px
        out = []
        for i in markers:
            near = False
            for side_px, ref in enumerate(self._reference_px):
                p = ref[i]
                last = self._last_kept.get(key)
                if last is not None and np.isfinite(last[1 + side_px][i]).all():
                    p = ref[i] + (last[1 + side_px][i] - ref[i]) * (f / last[0])     # f, last[0]: displacements
                near |= bool(not np.isfinite(p).all() or p[0] < 2 * m or p[0] > w - 1 - 2 * m
                             or p[1] < 2 * m or p[1] > h - 1 - 2 * m)
            if near:
                out.append(i)
        return np.array(out, dtype=int)

    def judge(self, index: int, left, right) -> tuple[bool, str]:
        """Judge the view measured at pose ``index``; revises the poses after it. (kept, reason)."""
        left, right = np.asarray(left, dtype=float), np.asarray(right, dtype=float)
        tag = self.tags[index]
        seen = in_view(left, right, self.image_size, self.margin_px)
        if tag is None:
            if self._reference is None:
                self._reference = seen
                self._reference_px = (left, right)
            return True, ''
        reference = self._reference if self._reference is not None else seen
        k, side, f = tag
        found = np.isfinite(left).all(axis=1) & np.isfinite(right).all(axis=1)
        at_border = np.flatnonzero(reference & found & ~seen)       # seen, but within the margin
        lost = self._leaving(np.flatnonzero(reference & ~found), (k, side), self.displacement(tag))
        missing = np.union1d(at_border, lost).astype(int)
        few = int(seen.sum()) < min(self.min_markers, int(reference.sum()))
        if few:
            missing = np.union1d(missing, np.flatnonzero(reference & ~seen)).astype(int)
        if len(missing) == 0:
            self._reached[(k, side)] = max(self._reached.get((k, side), 0.0), f)
            self._last_kept[(k, side)] = (self.displacement(tag), left, right)
            self._skip_predicted(index, k, side)
            return True, ''
        what = 'near the image border or lost' if self.image_size is not None else 'lost'
        reason = (f'joint {k + 1} at {self.displacement(tag):+.4f}: marker(s) {missing.tolist()} {what}; '
                  f'no larger trial motion on this side')
        later = self._later(index, k, side)
        for i in reversed(later):
            del self.tags[i]
        if ((k, side) not in self._reached and f / 2 >= self.min_fraction
                and abs(self.displacement((k, side, f / 2)) - self.displacement(tag)) > 1e-9):
            self.tags.insert(index + 1, (k, side, f / 2))
            reason += f'; trying {self.displacement((k, side, f / 2)):+.4f}'
        self.notes.append(reason)
        return False, reason

    def leave_out(self, index: int) -> None:
        """Leave out the pose ``index``, a visit of the zero reference (the acquisition measured it well enough)."""
        if self.tags[index] is not None:
            raise InputError(f'trial plan: pose {index + 1} is a trial motion, not the zero reference')
        del self.tags[index]

    def _later(self, index: int, k: int, side: float) -> list:
        """Indices of the tags of joint ``k``, side ``side`` after ``index``."""
        return [i for i in range(index + 1, len(self.tags))
                if self.tags[i] is not None and self.tags[i][:2] == (k, side)]

    def _skip_predicted(self, index: int, k: int, side: float) -> None:
        """After a kept view: leave out the next pose of the side if a marker would leave an image there."""
        later = self._later(index, k, side)
        if not self.predict or self.image_size is None or self._reference_px is None or not later:
            return
        w, h = self.image_size
        d_last, *last = self._last_kept[(k, side)]
        d_next = self.displacement(self.tags[later[0]])
        outside = []
        for ref, px in zip(self._reference_px, last):
            p = ref + (px - ref) * (d_next / d_last)
            with np.errstate(invalid='ignore'):
                out = (p[:, 0] < 0) | (p[:, 0] > w - 1) | (p[:, 1] < 0) | (p[:, 1] > h - 1)
            outside.extend(np.flatnonzero(out & self._reference).tolist())
        if outside:
            for i in reversed(later):
                del self.tags[i]
            self.notes.append(f'joint {k + 1} at {d_next:+.4f} left out: marker(s) {sorted(set(outside))} would '
                              f'leave the image (extrapolated from {d_last:+.4f})')

    def amplitudes_used(self) -> tuple[np.ndarray, np.ndarray]:
        """(largest negative, largest positive) trial motion reached per joint (0 where none)."""
        n = len(self.q0)
        def reached(k, side):
            f = self._reached.get((k, side))
            return 0.0 if f is None else self.displacement((k, side, f)) * np.sign(self.amp[k])
        neg = np.array([reached(k, -1.0) for k in range(n)])
        pos = np.array([reached(k, 1.0) for k in range(n)])
        return neg, pos
