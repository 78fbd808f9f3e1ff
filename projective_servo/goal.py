"""The goal of the servo, taught by showing: frames averaged into goal images (section 6).

:class:`GoalCapture` collects the next few feature frames (and the joint values at them) and
averages them into the goal (:func:`average_frames`: the mean of k frames divides the goal's pixel
noise by sqrt(k)); :func:`fit_configuration` finds the joint values whose predicted images fit a
goal given without them (eqs. 34, 3, 46), which the 'desired' and 'mean' Jacobians need.
Pure numpy, no ROS: the servo node drives a :class:`GoalCapture` from its frame callback and
its watchdog timer.

Examples
--------
>>> capture = GoalCapture(frames=2, deadline=10.0)      # doctest: +SKIP
>>> capture.add(features, q)                             # doctest: +SKIP
>>> ok, message = capture.apply(controller)              # doctest: +SKIP
"""
from __future__ import annotations

import math

import numpy as np

from .control import damped_pseudo_inverse
from .errors import InputError, ProjectiveServoError
from .features import StereoFeatures
from .projection import stack_views

__all__ = ['GoalCapture', 'average_frames', 'fit_configuration']


def average_frames(frames, min_fraction: float = 0.5) -> StereoFeatures:
    """The mean of several feature frames (a goal taught by showing).

    Parameters
    ----------
    frames : sequence of StereoFeatures
        Same markers in each (matched by id; the first frame's order is kept, ids seen only later
        are appended).
    min_fraction : float
        A marker seen (in both images) in fewer than this fraction of the frames is NaN in the result.

    Returns
    -------
    StereoFeatures
        Stamp of the last frame; per marker the mean of the frames in which it was seen.

    Averaging k frames divides the goal's pixel noise by sqrt(k).
    """
    frames = list(frames)
    if not frames:
        raise InputError('average_frames: no frames')
    ids: list[int] = []
    for f in frames:
        for i in f.ids:
            if int(i) not in ids:
                ids.append(int(i))
    sel = [f.select(ids) for f in frames]
    stack = np.stack([np.hstack([f.left, f.right]) for f in sel])           # (k, N, 4)
    seen = np.isfinite(stack).all(axis=2)                                   # (k, N)
    count = seen.sum(axis=0)
    total = np.where(seen[:, :, None], stack, 0.0).sum(axis=0)
    with np.errstate(invalid='ignore', divide='ignore'):
        mean = total / count[:, None]
    mean[count < max(1, min_fraction * len(frames))] = np.nan
    return StereoFeatures(frames[-1].stamp, np.array(ids, dtype=np.uint32), mean[:, :2], mean[:, 2:])


def fit_configuration(model, features: StereoFeatures, q_init, markers, iterations: int = 100,
                      max_step: float = 0.1):
    """Joint values whose predicted images best fit ``features`` (Gauss-Newton on eqs. 34, 3, 46).

    Parameters
    ----------
    model : ProjectiveModel
    features : StereoFeatures
    q_init : ndarray, shape (n,)
        Start (e.g. the measured joint values).
    markers : sequence of int
        Marker ids to fit (seen in ``features``, reconstructed in the model).
    iterations : int
    max_step : float
        Largest change of any joint per iteration (rad or m).

    Returns
    -------
    q : ndarray, shape (n,)
    rms : float
        RMS pixel residual at ``q``.
    """
    markers = list(markers)
    target = features.select(markers).stack()
    if not np.isfinite(target).all():
        raise InputError(f'fit_configuration: markers {markers} are not all seen in the frame')
    q = np.asarray(q_init, dtype=float).copy()

    def residual(qq):
        left, right = model.predict(qq, markers)
        return stack_views(left, right) - target

    r = residual(q)
    for _ in range(iterations):
        J = model.image_jacobian(q, markers)
        J_pinv, _ = damped_pseudo_inverse(J, 1e-4, 1e-4)    # Gauss-Newton, damped only at singularities
        step = -J_pinv @ r
        # steps of at most max_step: follow the path from q_init to the nearest solution rather than
        # jumping to another inverse-kinematic branch (a flipped wrist has the same images)
        peak = np.abs(step).max()
        if peak > max_step:
            step = step * (max_step / peak)
        # backtracking: never accept a step that increases the residual
        for _ in range(10):
            q_new = q + step
            r_new = residual(q_new)
            if np.isfinite(r_new).all() and r_new @ r_new < r @ r:
                break
            step = step / 2
        else:
            break
        done = np.abs(q_new - q).max() < 1e-10
        q, r = q_new, r_new
        if done:
            break
    return q, float(np.sqrt(np.mean(r ** 2)))


class GoalCapture:
    """Teaching by showing: the next ``frames`` feature frames, averaged into the goal.

    Parameters
    ----------
    frames : int
        How many frames to average (>= 1).
    deadline : float
        The time (s, the caller's clock) by which they must have arrived; ``inf`` = no deadline.

    The joint values at the goal are the mean of those given with the frames, if every frame had
    finite ones (the 'desired' and 'mean' Jacobians need them; otherwise they are fitted at start).

    >>> capture = GoalCapture(frames=3, deadline=1.0)
    >>> capture.expired(2.0)
    'only 0 of 3 frames arrived in time'
    """

    def __init__(self, frames: int, deadline: float = math.inf):
        if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < 1:
            raise InputError(f'goal capture: frames must be an integer >= 1, got {frames!r}')
        self.wanted = int(frames)
        self.deadline = float(deadline)
        self.frames: list[StereoFeatures] = []
        self.joint_values: list[np.ndarray] = []

    @property
    def complete(self) -> bool:
        return len(self.frames) >= self.wanted

    def add(self, features: StereoFeatures, q=None) -> bool:
        """Take one frame (and the joint values at it, or None); returns whether the capture is complete.

        Frames after completion are ignored.
        """
        if not self.complete:
            self.frames.append(features)
            if q is not None:
                q = np.asarray(q, dtype=float).reshape(-1)
                if np.isfinite(q).all():
                    self.joint_values.append(q)
        return self.complete

    def expired(self, now: float) -> str | None:
        """Why the capture failed, if ``now`` is past the deadline before it was complete; else None."""
        if self.complete or not now > self.deadline:
            return None
        return f'only {len(self.frames)} of {self.wanted} frames arrived in time'

    def goal(self) -> tuple[StereoFeatures, np.ndarray | None]:
        """(the averaged goal images, the mean joint values or None); InputError before it is complete."""
        if not self.complete:
            raise InputError(f'goal capture: {len(self.frames)} of {self.wanted} frames so far')
        q_goal = None
        if len(self.joint_values) == len(self.frames) and len({len(q) for q in self.joint_values}) == 1:
            q_goal = np.mean(self.joint_values, axis=0)
        return average_frames(self.frames), q_goal

    def apply(self, controller) -> tuple[bool, str]:
        """Give the captured goal to ``controller`` (a ServoController); returns (success, message).

        A goal the controller refuses (too few markers) leaves its previous goal in place.
        """
        try:
            goal, q_goal = self.goal()
            controller.set_goal(goal, q_goal)
        except ProjectiveServoError as exc:
            return False, f'capture_goal: {exc}'
        seen = [int(i) for i, ok in zip(goal.ids, goal.visible) if ok]
        return True, (f'goal captured from {len(self.frames)} frames: markers {seen}'
                      f'{"" if q_goal is not None else " (no joint values: not all joints seen)"}')
