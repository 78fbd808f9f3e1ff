"""The acquisition's sequencing, without ROS: move, wait until settled, average, next pose (Fig. 3).

:class:`Acquisition` is fed joint readings and feature frames (with the caller's clock) and says
which pose to command next; the calibrator node is a thin shell around it. For each pose it

1. asks for the pose (``command`` becomes the target, ``command_serial`` increments),
2. waits until ``settle_samples`` consecutive joint readings lie within ``position_tol`` of the
   target (and report speeds below ``velocity_tol`` where speeds are given); or, once
   ``blocked_after`` seconds have passed, until the arm has stood still for ``settle_samples``
   readings wherever it stopped (a controller that stops short, e.g. at a joint limit): the view is
   then taken where the arm is, since the encoders, not the targets, are the measurement, and a
   warning names the joint that stopped short,
3. averages the next ``frames_per_pose`` feature frames stamped after the arm settled (a marker
   is kept when seen in at least half of them) and the joint readings meanwhile; or fewer, once the
   frames of the poses before have measured the frame-to-frame noise sigma of the pixels (pooled
   over the markers, both coordinates and images): ``ceil((sigma / mean_error_px)^2)`` frames give
   a mean within ``mean_error_px`` (one standard error), at least one and at most
   ``frames_per_pose`` (a still camera whose frames agree needs one; a noisy one gets them all),
4. leaves out a return to the zero reference between two trial motions once the frames averaged at
   the zero reference so far give its mean within ``mean_error_px`` (``sigma / sqrt(frames)``): such
   a view would only repeat it, so the arm goes from one joint's last trial pose straight to the next
   joint's first (one move of both joints). The return at the end stays; with noisy frames (a real
   camera) every return is measured as planned, since their frames are what averages the zero
   reference down (the simulator's identical renders need none),

With ``overlap``, the next pose is asked for as soon as the arm has settled, to start (``start_stamp``,
on the stamps' clock) halfway between the predicted exposure of the last frame this pose needs and
the one after it (the frames' period and phase from their stamps): the motion no longer waits for
the frames' delivery (rendering, tracking, transport: about 0.1 s a pose). A frame counts only when
it was exposed before that start and the joint readings at its stamp are within ``position_tol``
of the pose (a controller that started early is caught, not averaged in); should the start come
before any frame of the pose, the pose is asked for again without overlap, and settles only on joint
readings stamped from the frame that saw the start on (the arm has left by then: older readings, still
queued when the readings lag the frames, show it at the pose and would let the frames of its way back in).

and fails with a message naming the pose when a pose takes longer than ``pose_timeout``. Given a
:class:`~projective_servo.calibration.trials.TrialPlan`, the poses come from it and each view is
judged by it: a view that lost a marker is dropped and the plan revises the poses that follow.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import CalibrationError
from ..features import StereoFeatures
from ..latency import JointHistory
from ..observations import Observations
from .trials import TrialPlan

__all__ = ['Acquisition', 'AcquisitionSettings', 'MeasuredViews']


@dataclass(frozen=True)
class AcquisitionSettings:
    """How a pose is reached and measured (see the module docstring)."""

    frames_per_pose: int = 5
    mean_error_px: float = 0.02
    position_tol: float = 2e-3
    velocity_tol: float = 1e-2
    settle_samples: int = 3
    pose_timeout: float = 30.0
    blocked_after: float | None = None
    overlap: bool = False


@dataclass
class _View:
    q: list = field(default_factory=list)
    frames: list = field(default_factory=list)
    stamps: list = field(default_factory=list)


class MeasuredViews:
    """The views of an acquisition as Observations (stop and go, or the sweep of calibration/sweep.py).

    For classes with ``joints``, ``zero_reference``, ``views`` ((q, left, right) per view), ``ids``,
    ``phase`` ('done', 'failed', ...), ``error`` and ``progress()``.
    """

    joints: list
    zero_reference: np.ndarray
    views: list
    ids: np.ndarray | None
    phase: str
    error: str | None
    #: returns to the zero reference left out (stop and go, step 4; a sweep makes none)
    returns_left_out: int = 0

    def progress(self) -> str:      # pragma: no cover - each acquisition says where it is
        raise NotImplementedError

    def measured(self) -> Observations | None:
        """The views measured so far (also of a failed acquisition), or None before the first."""
        if not self.views:
            return None
        return Observations(self.joints, self.zero_reference, np.array([v[0] for v in self.views]),
                            np.array([v[1] for v in self.views]), np.array([v[2] for v in self.views]),
                            marker_ids=self.ids)

    def observations(self) -> Observations:
        """The measured views; CalibrationError if the acquisition failed, is not finished or has none."""
        if self.phase == 'failed':
            raise CalibrationError(self.error)
        if self.phase != 'done':
            raise CalibrationError(f'the acquisition is not finished ({self.progress()})')
        obs = self.measured()
        if obs is None:
            raise CalibrationError('the acquisition measured no view')
        return obs


class Acquisition(MeasuredViews):
    """Sequencer of one acquisition.

    Parameters
    ----------
    joints : list of (name, type)
    zero_reference : array_like (n,)
    poses : ndarray (V, n)
        Absolute joint targets in order; views at the zero reference may repeat (they are averaged
        by the estimation).
    settings : AcquisitionSettings
    now : float
        Start time (caller's clock, seconds).
    """

    def __init__(self, joints, zero_reference, poses, settings: AcquisitionSettings, now: float,
                 plan: TrialPlan | None = None):
        self.joints = list(joints)
        self.zero_reference = np.asarray(zero_reference, dtype=float)
        self.plan = plan
        self.poses = np.atleast_2d(np.asarray(plan.poses if plan is not None else poses, dtype=float))
        self.settings = settings
        self.index = 0
        self.phase = 'moving'
        self.error: str | None = None
        self.views: list = []
        self.ids: np.ndarray | None = None
        self._settled_count = 0
        self._settled_stamp: float = -np.inf
        self._settle_after: float = -np.inf     # readings stamped earlier do not settle a pose (asked again)
        self._pose_start = now
        self._current = _View()
        self._last_q: np.ndarray | None = None
        self._latest_q: np.ndarray | None = None
        self.command_serial = 1
        self.warnings: list[str] = []
        self._noise_sum = 0.0       # squared deviations of frames from their view's mean, pooled ...
        self._noise_dof = 0         # ... and their degrees of freedom
        self._zero_frames = 0       # frames averaged in the kept views at the zero reference
        self.returns_left_out = 0   # returns to the zero reference left out (step 4)
        self.frames_used: list[int] = []   # frames averaged per measured pose, in pose order
        self.view_stamps: list[tuple[float, float]] = []   # first and last frame stamp of each kept view
        # overlap: the next pose's start (stamps' clock) and the pose it starts from, once asked for early
        self.start_stamp: float | None = None
        self.start_from: np.ndarray | None = None
        self._early_index: int | None = None       # the pose the early command asked for
        self._no_overlap = False                   # this pose asked for again: no overlap
        self._frame_stamps: list[float] = []       # recent feature stamps: the frames' period and phase
        self._history = JointHistory(horizon=2.0)

    # -- state ------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.phase in ('done', 'failed')

    @property
    def command(self) -> np.ndarray:
        """The pose currently wanted (with an early command: the next one, from ``start_stamp`` on)."""
        if self._early_index is not None:
            return self.poses[min(self._early_index, len(self.poses) - 1)]
        return self.target

    @property
    def target(self) -> np.ndarray:
        """The pose being reached or measured."""
        return self.poses[min(self.index, len(self.poses) - 1)]

    def progress(self) -> str:
        return f'pose {min(self.index + 1, len(self.poses))}/{len(self.poses)}: {self.phase}'

    def _fail(self, message: str):
        self.phase = 'failed'
        self.error = message

    # -- inputs -----------------------------------------------------------------------------
    def on_joint_state(self, q, velocity, stamp: float, now: float):
        """A joint reading (positions in the order of ``joints``; velocity may be None)."""
        if self.done:
            return
        q = np.asarray(q, dtype=float)
        self._latest_q = q
        self._history.add(stamp, q)
        if now - self._pose_start > self.settings.pose_timeout:
            self._fail(self._timeout_message())
            return
        if self.phase == 'moving':
            if stamp < self._settle_after:
                return                          # taken before the arm left the pose asked for again
            still = (velocity is None or len(velocity) != len(q)
                     or np.all(np.abs(velocity) <= self.settings.velocity_tol))
            at_target = np.all(np.abs(q - self.target) <= self.settings.position_tol)
            blocked_after = self.settings.blocked_after
            stopped = (blocked_after is not None and now - self._pose_start >= blocked_after
                       and self._last_q is not None
                       and np.all(np.abs(q - self._last_q) <= 0.1 * self.settings.position_tol))
            self._last_q = q
            if still and (at_target or stopped):
                self._settled_count += 1
                if self._settled_count >= self.settings.settle_samples:
                    self.phase = 'averaging'
                    self._settled_stamp = stamp
                    self._settled_q = q
                    if not at_target:
                        far = np.abs(q - self.target)
                        k = int(np.argmax(far))
                        self.warnings.append(
                            f'pose {self.index + 1}/{len(self.poses)} stopped short of its target: joint '
                            f'{self.joints[k][0]!r} at {q[k]:.4f}, target {self.target[k]:.4f} '
                            '(measured where it stopped)')
                    self._ask_early(stamp)
            else:
                self._settled_count = 0
        elif self.phase == 'averaging':
            if ((self.start_stamp is None or stamp < self.start_stamp)
                    and np.all(np.abs(q - self._settled_q) <= self.settings.position_tol)):
                self._current.q.append(q)       # the readings while the arm stands where it settled

    def _period(self) -> float | None:
        """The frames' period from their recent stamps (median difference), or None before three."""
        diffs = np.diff(self._frame_stamps)
        diffs = diffs[diffs > 0]
        return float(np.median(diffs)) if len(diffs) >= 2 else None

    def _ask_early(self, settled: float) -> None:
        """Overlap: once settled, ask for the next pose to start after the frames this one needs."""
        period = self._period()
        if self.settings.overlap and not self._no_overlap:
            self._leave_out_return(self.index + 1)
        if (not self.settings.overlap or self._no_overlap or period is None
                or self.index + 1 >= len(self.poses)):
            return
        last = self._frame_stamps[-1]
        k = self.frames_needed()
        first = last + max(1, int(np.floor((settled - last) / period)) + 1) * period   # first exposure after
        self.start_stamp = first + (k - 1) * period + period / 2
        self.start_from = self.target.copy()
        self._early_index = self.index + 1
        self._early_target = self.poses[self.index + 1].copy()
        self.command_serial += 1

    def on_features(self, features: StereoFeatures, stamp: float, now: float):
        """A feature frame (its stamp on the same clock as the joint readings' stamps)."""
        if not self._frame_stamps or stamp > self._frame_stamps[-1]:
            self._frame_stamps = (self._frame_stamps + [float(stamp)])[-10:]
        if self.phase != 'averaging' or stamp < self._settled_stamp:
            return
        if self.start_stamp is not None:
            if stamp >= self.start_stamp:           # exposed after the next motion's start
                if self._current.frames:
                    self._finish_view(now)
                else:                               # no frame in time: this pose again, without overlap
                    self._early_index, self.start_stamp, self.start_from = None, None, None
                    self._no_overlap = True
                    self._settle_after = stamp      # the arm may be on its way: settle on later readings
                    self.phase = 'moving'
                    self._settled_count = 0
                    self._last_q = None
                    self.command_serial += 1
                return
            q = self._history.at(stamp)
            if q is None or np.any(np.abs(q - self._settled_q) > self.settings.position_tol):
                return                              # the arm was not where it settled at this frame
        if self.ids is None:
            self.ids = features.ids.copy()
        self._current.frames.append(features.select(self.ids))
        self._current.stamps.append(float(stamp))
        if len(self._current.frames) >= self.frames_needed():
            self._finish_view(now)

    @property
    def noise_state(self) -> tuple[float, int]:
        """(sum of squared deviations, degrees of freedom) of the frame-to-frame noise pooled so far."""
        return self._noise_sum, self._noise_dof

    def inherit_noise(self, total: float, dof: int) -> None:
        """Start from the noise another acquisition of the same camera measured (:attr:`noise_state`)."""
        self._noise_sum, self._noise_dof = float(total), int(dof)

    @property
    def step_count(self) -> int:
        """Poses to measure (as planned now)."""
        return len(self.poses)

    def trajectory(self) -> None:
        """None: each pose is one point, timed by the caller (the sweep's sequencer gives whole trajectories)."""
        return None

    def amplitudes_used(self):
        """The trial plan's (largest negative, largest positive) motions per joint, or None without a plan."""
        return None if self.plan is None else self.plan.amplitudes_used()

    def zero_reference_known(self) -> bool:
        """The frames averaged at the zero reference so far give its mean within ``mean_error_px`` (step 4)."""
        sigma, limit = self.noise_px(), self.settings.mean_error_px
        return sigma is not None and limit > 0 and self._zero_frames > 0 and sigma <= limit * np.sqrt(self._zero_frames)

    def _leave_out_return(self, i: int) -> None:
        """Leave out pose ``i`` if it is a return to the zero reference before another pose, not needed (step 4)."""
        if not 0 < i < len(self.poses) - 1 or not np.array_equal(self.poses[i], self.zero_reference):
            return
        if not self.zero_reference_known():
            return
        if self.plan is not None:
            self.plan.leave_out(i)
            self.poses = self.plan.poses
        else:
            self.poses = np.delete(self.poses, i, axis=0)
        self.returns_left_out += 1

    def noise_px(self) -> float | None:
        """The frame-to-frame pixel noise (standard deviation) measured so far, or None before any."""
        return float(np.sqrt(self._noise_sum / self._noise_dof)) if self._noise_dof else None

    def frames_needed(self) -> int:
        """Frames to average at this pose (see the module docstring, step 3)."""
        most = self.settings.frames_per_pose
        sigma = self.noise_px()
        if sigma is None or not self.settings.mean_error_px > 0:
            return most
        return int(np.clip(np.ceil((sigma / self.settings.mean_error_px) ** 2 - 1e-9), 1, most))

    def _pool_noise(self, left, right) -> None:
        """Add a view's frames (k, N, 2) each to the pooled frame-to-frame noise (markers seen in all)."""
        k = len(left)
        if k < 2:
            return
        for arr in (left, right):
            seen = np.isfinite(arr).all(axis=(0, 2))
            if seen.any():
                dev = arr[:, seen] - arr[:, seen].mean(axis=0)
                self._noise_sum += float((dev ** 2).sum())
                self._noise_dof += (k - 1) * int(seen.sum()) * 2

    def tick(self, now: float):
        """Timer: catches a pose that never settles even without joint readings."""
        if not self.done and now - self._pose_start > self.settings.pose_timeout:
            self._fail(self._timeout_message())

    def _timeout_message(self) -> str:
        head = f'pose {self.index + 1}/{len(self.poses)}'
        limit = f'{self.settings.pose_timeout:g} s'
        if self.phase == 'moving' and self._latest_q is not None:
            far = np.abs(self._latest_q - self.target)
            k = int(np.argmax(far))
            return (f'{head} not reached within {limit}: joint {self.joints[k][0]!r} at {self._latest_q[k]:.4f}, '
                    f'target {self.target[k]:.4f} (did it move?)')
        if self.phase == 'moving':
            return f'{head} not reached within {limit}: no joint states'
        return f'{head} not measured within {limit}: {len(self._current.frames)} of ' \
               f'{self.frames_needed()} feature frames after the arm settled'

    def _finish_view(self, now):
        frames = self._current.frames
        left = np.stack([f.left for f in frames])
        right = np.stack([f.right for f in frames])

        def mean(arr):
            seen = np.isfinite(arr).all(axis=2)
            out = np.full(arr.shape[1:], np.nan)
            keep = seen.sum(axis=0) * 2 >= len(arr)
            if keep.any():
                out[keep] = np.nanmean(arr[:, keep], axis=0)
            return out

        q = np.mean(self._current.q, axis=0) if self._current.q else self.target.copy()
        view = (q, mean(left), mean(right))
        at_zero = np.array_equal(self.target, self.zero_reference)
        self._pool_noise(left, right)
        self.frames_used.append(len(frames))
        kept = True
        if self.plan is not None:       # trial motions grown while the markers stay in view
            kept, reason = self.plan.judge(self.index, view[1], view[2])
            if not kept:
                self.warnings.append(f'pose {self.index + 1}: {reason}')
            self.poses = self.plan.poses    # revised: after a failed view, or a pose predicted to fail
        if kept:
            self._zero_frames += len(frames) if at_zero else 0
            self.views.append(view)
            self.view_stamps.append((self._current.stamps[0], self._current.stamps[-1]))
        asked = None if self._early_index is None else self._early_target
        self.index += 1
        self._current = _View()
        self._settled_count = 0
        self._last_q = None
        self._no_overlap = False
        self._early_index, self.start_stamp, self.start_from = None, None, None
        if asked is None or not np.array_equal(asked, self.target):   # not asked for (as it is) yet
            self._leave_out_return(self.index)
        if self.index >= len(self.poses):
            self.phase = 'done'
        else:
            self.phase = 'moving'
            self._pose_start = now
            if asked is None or not np.array_equal(asked, self.target):
                self.command_serial += 1        # not asked for yet, or the plan changed the pose meanwhile
