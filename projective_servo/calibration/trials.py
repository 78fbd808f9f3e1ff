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

__all__ = ['TrialPlan']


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
    """

    def __init__(self, zero_reference, kinds, amplitudes, fractions=(-1.0, -0.5, 0.5, 1.0),
                 return_to_zero: bool = False, image_size=None, margin_px: float = 10.0,
                 min_fraction: float = 0.125, min_markers: int = 5):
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
        # tags: None for a zero-reference pose, else (joint, side, fraction of the amplitude)
        self.tags: list = [None]
        for k in range(n):
            for side in (s for s in (1.0, -1.0) if any(np.sign(f) == s for f in fr)):
                for f in sorted(abs(f) for f in fr if np.sign(f) == side):
                    self.tags.append((k, side, f))
            if return_to_zero:
                self.tags.append(None)
        self._reached: dict = {}
        self._reference: np.ndarray | None = None
        self._reference_px: tuple | None = None
        self._last_kept: dict = {}      # (joint, side) -> (fraction, left, right) of its last kept view
        self.notes: list[str] = []

    def pose(self, tag) -> np.ndarray:
        q = self.q0.copy()
        if tag is not None:
            k, side, f = tag
            q[k] += side * f * self.amp[k]
        return q

    @property
    def poses(self) -> np.ndarray:
        return np.array([self.pose(t) for t in self.tags])

    def _in_view(self, left, right) -> np.ndarray:
        seen = np.isfinite(left).all(axis=1) & np.isfinite(right).all(axis=1)
        if self.image_size is not None:
            w, h = self.image_size
            m = self.margin_px
            for px in (left, right):
                with np.errstate(invalid='ignore'):
                    seen &= (px[:, 0] >= m) & (px[:, 0] <= w - 1 - m) & (px[:, 1] >= m) & (px[:, 1] <= h - 1 - m)
        return seen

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
                    p = ref[i] + (last[1 + side_px][i] - ref[i]) * (f / last[0])
                near |= bool(not np.isfinite(p).all() or p[0] < 2 * m or p[0] > w - 1 - 2 * m
                             or p[1] < 2 * m or p[1] > h - 1 - 2 * m)
            if near:
                out.append(i)
        return np.array(out, dtype=int)

    def judge(self, index: int, left, right) -> tuple[bool, str]:
        """Judge the view measured at pose ``index``; revises the poses after it. (kept, reason)."""
        left, right = np.asarray(left, dtype=float), np.asarray(right, dtype=float)
        tag = self.tags[index]
        seen = self._in_view(left, right)
        if tag is None:
            if self._reference is None:
                self._reference = seen
                self._reference_px = (left, right)
            return True, ''
        reference = self._reference if self._reference is not None else seen
        k, side, f = tag
        found = np.isfinite(left).all(axis=1) & np.isfinite(right).all(axis=1)
        at_border = np.flatnonzero(reference & found & ~seen)       # seen, but within the margin
        lost = self._leaving(np.flatnonzero(reference & ~found), (k, side), f)
        missing = np.union1d(at_border, lost).astype(int)
        few = int(seen.sum()) < min(self.min_markers, int(reference.sum()))
        if few:
            missing = np.union1d(missing, np.flatnonzero(reference & ~seen)).astype(int)
        if len(missing) == 0:
            self._reached[(k, side)] = max(self._reached.get((k, side), 0.0), f)
            self._last_kept[(k, side)] = (f, left, right)
            return True, ''
        what = 'near the image border or lost' if self.image_size is not None else 'lost'
        reason = (f'joint {k + 1} at {side * f * self.amp[k]:+.4f}: marker(s) {missing.tolist()} {what}; '
                  f'no larger trial motion on this side')
        later = [i for i in range(index + 1, len(self.tags))
                 if self.tags[i] is not None and self.tags[i][:2] == (k, side)]
        for i in reversed(later):
            del self.tags[i]
        if (k, side) not in self._reached and f / 2 >= self.min_fraction:
            self.tags.insert(index + 1, (k, side, f / 2))
            reason += f'; trying {side * f / 2 * self.amp[k]:+.4f}'
        self.notes.append(reason)
        return False, reason

    def amplitudes_used(self) -> tuple[np.ndarray, np.ndarray]:
        """(largest negative, largest positive) trial motion reached per joint (0 where none)."""
        n = len(self.q0)
        neg = np.array([-self._reached.get((k, -1.0), 0.0) * abs(self.amp[k]) for k in range(n)])
        pos = np.array([self._reached.get((k, 1.0), 0.0) * abs(self.amp[k]) for k in range(n)])
        return neg, pos
