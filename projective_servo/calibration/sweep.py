"""The continuous acquisition: each joint swept smoothly, every frame a view (issue 13, an option).

Where the stop-and-go :class:`~projective_servo.calibration.acquisition.Acquisition` stops at
each trial pose, :class:`SweepAcquisition` measures the zero reference at rest, then sweeps each
joint in turn without stopping: from the zero reference out to its largest trial motion on one
side, across to the other side and back (rest-to-rest trapezoids at the robot profile's limits,
:func:`~projective_servo.robot.trapezoid_points`, sent as one trajectory), and measures the zero
reference at rest again. Every feature frame of a sweep is paired with the joint values
interpolated at the frame's stamp (:class:`~projective_servo.latency.JointHistory`; a frame waits
until a joint reading at or after its stamp arrived).

The trial motions grow as in the stop-and-go plan (:mod:`projective_servo.calibration.trials`),
but continuously: a frame is in view when every marker seen in both images at the zero reference is
seen at least ``margin_px`` inside both images (a marker lost in mid-image is hidden, not leaving)
and at least ``min_markers`` are seen. The first frame of a side that is not in view reverses the
sweep at once (the arm brakes at the profile's acceleration, then goes on to the other side); the
frames out of view are not used. Of the frames in view, ``views_per_side`` per side of each joint
become views, those nearest to evenly spaced fractions of the largest motion reached on that side
(the estimation's time grows with the views; a sweep gives some twenty frames per joint and side).

The pairing rests on the image stamps: an image exposed ``dt`` s away from its stamp is measured
``dt`` times the joint speed away from where it was taken (``sweep_speed`` scales the profile's
speed limits down), and both images of a pair must be exposed together.
"""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..features import StereoFeatures
from ..latency import JointHistory
from ..robot import trapezoid_points
from .acquisition import Acquisition, AcquisitionSettings, MeasuredViews
from .trials import in_view

__all__ = ['SweepAcquisition']


class SweepAcquisition(MeasuredViews):
    """Sequencer of one continuous acquisition (see the module docstring).

    Parameters
    ----------
    joints : list of (name, type)
    zero_reference : (n,) array
    amplitudes : (n,) array
        Largest trial motion per joint (the robot profile's).
    lower, upper : (n,) arrays
        Position limits: the sweep's ends are clamped into them.
    velocity_limits, acceleration_limits : (n,) arrays
        The profile's (finite); the sweep runs at ``sweep_speed`` times the speed limits.
    settings : AcquisitionSettings
        How the views at rest (the zero reference) are measured, and ``pose_timeout``.
    now : float
        Start time (caller's clock, s).
    image_size, margin_px, min_markers
        As :class:`~projective_servo.calibration.trials.TrialPlan`'s.
    views_per_side : int
    return_to_zero : bool
        Measure the zero reference at rest after each joint's sweep (always before the first).
    """

    def __init__(self, joints, zero_reference, amplitudes, lower, upper, velocity_limits, acceleration_limits,
                 settings: AcquisitionSettings, now: float, image_size=None, margin_px: float = 10.0,
                 min_markers: int = 5, views_per_side: int = 4, return_to_zero: bool = True,
                 sweep_speed: float = 1.0):
        self.joints = list(joints)
        n = len(self.joints)
        self.zero_reference = np.asarray(zero_reference, dtype=float).reshape(-1)
        amp = np.abs(np.asarray(amplitudes, dtype=float).reshape(-1))
        self.lower = np.broadcast_to(np.asarray(lower, dtype=float), (n,))
        self.upper = np.broadcast_to(np.asarray(upper, dtype=float), (n,))
        vel = np.broadcast_to(np.asarray(velocity_limits, dtype=float), (n,))
        acc = np.broadcast_to(np.asarray(acceleration_limits, dtype=float), (n,))
        if not (np.isfinite(vel).all() and np.isfinite(acc).all() and (acc > 0).all() and (vel > 0).all()):
            raise InputError('continuous acquisition: the robot profile must give finite velocity_limits and '
                             'acceleration_limits for every joint')
        if not 0 < sweep_speed <= 1:
            raise InputError(f'sweep_speed: expected a fraction in (0, 1], got {sweep_speed}')
        if amp.shape != (n,) or not (amp > 0).all() or self.zero_reference.shape != (n,):
            raise InputError(f'continuous acquisition: expected {n} zero-reference values and {n} non-zero amplitudes')
        self.velocity_limits = vel * float(sweep_speed)
        self.acceleration_limits = acc
        self.settings = settings
        self.image_size = None if image_size is None or len(image_size) == 0 else tuple(map(float, image_size))
        self.margin_px = float(margin_px)
        self.min_markers = int(min_markers)
        self.views_per_side = int(views_per_side)
        self.return_to_zero = bool(return_to_zero)
        q0 = self.zero_reference
        # the sweep's ends per joint: (positive end, negative end), clamped into the limits
        self.ends = [(float(np.clip(q0[k] + amp[k], self.lower[k], self.upper[k])),
                      float(np.clip(q0[k] - amp[k], self.lower[k], self.upper[k]))) for k in range(n)]
        # steps: ('rest', None) measures the zero reference at rest, ('sweep', k) sweeps joint k
        self.steps: list = [('rest', None)]
        for k in range(n):
            self.steps.append(('sweep', k))
            if self.return_to_zero or k == n - 1:
                self.steps.append(('rest', None))
        self.index = 0
        self.phase = 'moving'
        self.error: str | None = None
        self.warnings: list[str] = []
        self.notes: list[str] = []
        self.views: list = []              # (q, left, right) per view, in order
        self.view_stamps: list[tuple[float, float]] = []
        self.frames_used: list[int] = []   # frames averaged per view at rest
        self.ids: np.ndarray | None = None
        self.command_serial = 1
        self._points: list = []            # the current command's trajectory points
        self._history = JointHistory(horizon=2.0)
        self._pending: list = []           # (stamp, features) waiting for a joint reading at or after the stamp
        self._reference: np.ndarray | None = None
        self._reached = np.zeros((n, 2))   # largest displacement in view per joint: (positive, negative)
        self._noise = (0.0, 0)
        self._rest: Acquisition | None = None
        self._start(now, q_now=None)

    # -- state ------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.phase in ('done', 'failed')

    @property
    def step_count(self) -> int:
        return len(self.steps)

    def progress(self) -> str:
        kind, k = self.steps[min(self.index, len(self.steps) - 1)]
        what = 'zero reference at rest' if kind == 'rest' else f'sweep of {self.joints[k][0]}'
        return f'step {min(self.index + 1, len(self.steps))}/{len(self.steps)} ({what}): {self.phase}'

    def trajectory(self) -> list:
        """The current command: ``[(time_from_start, positions (n,), velocities (n,))]``."""
        return self._points

    def _fail(self, message: str):
        self.phase = 'failed'
        self.error = message

    # -- steps ------------------------------------------------------------------------------
    def _start(self, now: float, q_now) -> None:
        kind, k = self.steps[self.index]
        self._step_start = now
        q0 = self.zero_reference
        here = q0 if q_now is None else np.asarray(q_now, dtype=float)
        if kind == 'rest':
            self._rest = Acquisition(self.joints, q0, q0[None, :], self.settings, now)
            self._rest.inherit_noise(*self._noise)   # its frames: as few as the noise measured so far needs
            self._points = trapezoid_points(here, q0, self.velocity_limits, self.acceleration_limits)
            self.phase = 'moving'
            return
        self._rest = None
        self._side = 0                 # 0: out to the positive end, 1: across to the negative end, 2: back
        self._frames: list = []        # (displacement, q, left, right, stamp) of the frames in view
        self._last_seen: tuple | None = None
        self._plan_sweep(here, np.zeros(len(q0)), first=0)
        self.phase = 'sweeping'

    def _plan_sweep(self, q_now, v_now, first: int) -> None:
        """Trajectory from (q_now, v_now) through the remaining ends of the sweep, from segment ``first``."""
        k = self.steps[self.index][1]
        q0 = self.zero_reference
        pos, neg = self.ends[k]
        labels = [0, 1, 2][first:]      # heading to: 0 the positive end, 1 the negative end, 2 the zero reference
        targets = [pos, neg, q0[k]][first:]
        points, t, ends = [], 0.0, []
        here = np.array(q0, dtype=float)
        here[k] = q_now[k]
        speed = float(v_now[k])
        if abs(speed) > 1e-9:           # brake at the profile's acceleration first
            brake = abs(speed) / self.acceleration_limits[k]
            here[k] += speed * brake / 2
            t = float(brake)
            points.append((t, here.copy(), np.zeros(len(q0))))
        for target in targets:
            goal = np.array(q0, dtype=float)
            goal[k] = target
            segment = trapezoid_points(here, goal, self.velocity_limits, self.acceleration_limits, start=t)
            points.extend(segment)
            t = segment[-1][0]
            ends.append(t)
            here = goal
        self._points = points
        self._sweep_end = t
        self._segments = list(zip(ends, labels))     # (end time from the command, what it heads to)
        self._sent_at: float | None = None

    def _next(self, now: float, q_now) -> None:
        self.index += 1
        self.command_serial += 1
        if self.index >= len(self.steps):
            self.phase = 'done'
            self._points = []
            return
        self._start(now, q_now)

    # -- inputs -----------------------------------------------------------------------------
    def on_joint_state(self, q, velocity, stamp: float, now: float):
        """A joint reading (positions in the order of ``joints``; velocity may be None)."""
        if self.done:
            return
        q = np.asarray(q, dtype=float)
        self._history.add(stamp, q)
        self._latest = (q, None if velocity is None else np.asarray(velocity, dtype=float), stamp)
        self._flush(now)
        if self.done:
            return
        kind, k = self.steps[self.index]
        if self._rest is not None:
            self._rest.on_joint_state(q, velocity, stamp, now)
            self._check_rest(now, q)
            return
        if self._sent_at is None:
            self._sent_at = stamp
        if now - self._step_start > self.settings.pose_timeout + self._sweep_end:
            self._fail(f'{self.progress()}: not finished within {self.settings.pose_timeout:g} s after its planned '
                       f'{self._sweep_end:.2f} s (did joint {self.joints[k][0]!r} move?)')
            return
        if stamp - self._sent_at >= self._sweep_end:       # the trajectory's time has run out
            self._finish_sweep(now, q)

    def on_features(self, features: StereoFeatures, stamp: float, now: float):
        """A feature frame (its stamp on the joint readings' clock)."""
        if self.done:
            return
        if self._rest is not None:
            self._rest.on_features(features, stamp, now)
            self._check_rest(now, None)
            return
        self._pending.append((float(stamp), features))
        self._flush(now)

    def tick(self, now: float):
        """Timer: catches a step that never ends even without joint readings."""
        if self.done:
            return
        if self._rest is not None:
            self._rest.tick(now)
            self._check_rest(now, None)
        elif now - self._step_start > self.settings.pose_timeout + self._sweep_end:
            self._fail(f'{self.progress()}: not finished within {self.settings.pose_timeout:g} s after its planned '
                       f'{self._sweep_end:.2f} s')

    # -- the views at rest ------------------------------------------------------------------
    def _check_rest(self, now: float, q_now) -> None:
        rest = self._rest
        if rest is None or not rest.done:
            return
        if rest.phase == 'failed':
            self._fail(f'{self.progress()}: {rest.error}')
            return
        q, left, right = rest.views[0]
        if self.ids is None and rest.ids is not None:
            self.ids = rest.ids.copy()
        elif rest.ids is not None and self.ids is not None and not np.array_equal(rest.ids, self.ids):
            frames = [StereoFeatures(0.0, rest.ids, left, right).select(self.ids)]
            left, right = frames[0].left, frames[0].right
        if self._reference is None:
            self._reference = in_view(left, right, self.image_size, self.margin_px)
            self._reference_px = (left, right)
        self.views.append((q, left, right))
        self.view_stamps.append(rest.view_stamps[0])
        self.frames_used.append(rest.frames_used[0])
        self.warnings.extend(rest.warnings)
        self._noise = rest.noise_state
        self._next(now, q if q_now is None else q_now)

    # -- the frames of a sweep --------------------------------------------------------------
    def _flush(self, now: float) -> None:
        """Pair the waiting frames whose stamp the joint readings have reached."""
        latest = self._history.latest
        if latest is None or not self._pending:
            return
        ready = [p for p in self._pending if p[0] <= latest[0]]
        self._pending = [p for p in self._pending if p[0] > latest[0]]
        for stamp, features in ready:
            if self.steps[self.index][0] != 'sweep' or self._reference is None:
                continue
            q = self._history.at(stamp)
            if q is not None:
                self._sweep_frame(q, features, stamp, now)

    def _leaving(self, lost) -> bool:
        """Whether a marker lost in this frame was last seen near an image border (or, without the size, any)."""
        if not len(lost):
            return False
        if self.image_size is None:
            return True
        w, h = self.image_size
        m = 2 * self.margin_px
        last = self._last_seen
        for px in (last if last is not None else self._reference_px):
            p = px[lost]
            with np.errstate(invalid='ignore'):
                if ((p[:, 0] < m) | (p[:, 0] > w - 1 - m) | (p[:, 1] < m) | (p[:, 1] > h - 1 - m)).any():
                    return True
        return False

    def _sweep_frame(self, q, features: StereoFeatures, stamp: float, now: float) -> None:
        k = self.steps[self.index][1]
        f = features.select(self.ids)
        d = float(q[k] - self.zero_reference[k])
        if abs(d) < 1e-6:
            return
        side = 0 if d > 0 else 1
        reference = self._reference
        assert reference is not None        # frames of a sweep are taken only after the first rest
        found = np.isfinite(f.left).all(axis=1) & np.isfinite(f.right).all(axis=1)
        seen = in_view(f.left, f.right, self.image_size, self.margin_px)
        at_border = np.flatnonzero(reference & found & ~seen)
        lost = np.flatnonzero(reference & ~found)
        few = int(seen.sum()) < min(self.min_markers, int(reference.sum()))
        if len(at_border) or few or self._leaving(lost):
            if self._heading(stamp) == side:    # the first frame out of view on the side ahead: reverse now
                self.notes.append(f'{self.joints[k][0]} sweep reversed at {d:+.4f}: markers leave the view')
                q_now, v_now = self._state()
                self._plan_sweep(q_now, v_now, first=side + 1)
                self.command_serial += 1
            return
        self._last_seen = (np.where(found[:, None], f.left, np.nan), np.where(found[:, None], f.right, np.nan))
        self._frames.append((d, q.copy(), f.left.copy(), f.right.copy(), stamp))

    def _heading(self, stamp: float) -> int:
        """What the current command heads to at ``stamp``: 0 the positive end, 1 the negative one, 2 back."""
        elapsed = 0.0 if self._sent_at is None else stamp - self._sent_at
        for end, label in self._segments:
            if elapsed <= end:
                return label
        return 2

    def _state(self):
        """The latest joint reading and velocity (from the reading, else differenced in the history)."""
        q, v, stamp = self._latest
        if v is None or len(v) != len(q):
            before = self._history.at(stamp - 0.02)
            v = np.zeros(len(q)) if before is None else (q - before) / 0.02
        return q, v

    def _finish_sweep(self, now: float, q_now) -> None:
        """The sweep's time has run out: choose its views, then the next step."""
        k = self.steps[self.index][1]
        for side in (0, 1):
            frames = sorted((fr for fr in self._frames if (fr[0] > 0) == (side == 0)), key=lambda fr: abs(fr[0]))
            if not frames:
                self.warnings.append(f'{self.joints[k][0]}: no frame in view on the {"+-"[side]} side of its sweep')
                continue
            largest = abs(frames[-1][0])
            self._reached[k, side] = largest
            chosen: list = []
            for i in range(1, self.views_per_side + 1):
                want = largest * i / self.views_per_side
                j = int(np.argmin([abs(abs(fr[0]) - want) for fr in frames]))
                if j not in chosen:
                    chosen.append(j)
            for j in chosen:
                d, q, left, right, stamp = frames[j]
                self.views.append((q, left, right))
                self.view_stamps.append((stamp, stamp))
        self._next(now, q_now)

    # -- result -----------------------------------------------------------------------------
    def amplitudes_used(self) -> tuple[np.ndarray, np.ndarray]:
        """(largest negative, largest positive) displacement in view per joint (0 where none)."""
        return -self._reached[:, 1].copy(), self._reached[:, 0].copy()
