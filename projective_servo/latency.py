"""Latency compensation with the learned model: the features predicted at the time the command acts.

A camera pipeline delivers a frame 30-150 ms after its exposure, while the joint encoders are read
almost at once. The servo knows the joint values at the exposure (a short, time-indexed history of
joint states, :class:`JointHistory`) and now, and its model predicts the images of any joint values
(``m(q) = P M(q)``, ``M(q) = prod_k exp((q_k - q0_k) G_k) M0``: eqs. 26, 34, 3). So it can move the
measured features forward to the time its command acts:

    s_effect = s_meas + m(q_effect) - m(q_image)

(:func:`latency_correction` gives ``m(q_effect) - m(q_image)``). The model's errors largely cancel in
the difference, and the measurement still anchors the absolute value: at rest the correction is
zero and the servo converges on the measured images, exactly as without compensation.

``q_effect`` is where the joints will be when the command computed now takes effect
(:class:`JointPredictor`): the newest joint state, moved on by its measured velocity and by the
commands already sent but not yet acting, over the actuation delay (command transport, the
controller's cycle), which :func:`estimate_actuation_delay` measures from the joint states'
velocities against the commands sent: a Smith predictor whose dead time is learned online. Without
it the loop oscillates once that delay nears the frame period (on a loaded 2-core machine the
simulated graph's command acted 60-320 ms after the servo's newest joint state: overshoot past the
goal, growths of |e|, a divergence halt; doc/latency_compensation.md).

Nothing metric is needed: the prediction is the same projective model the servo already uses. A
calibrated position-based servo could only do this with a hand-eye calibration (the camera-to-robot
transform, to move the measured target pose by the arm's motion); here it comes with the model.
"""
from __future__ import annotations

import bisect
import math
from collections import deque

import numpy as np

from .errors import InputError

__all__ = ['DELAY_STEP', 'DELAY_WINDOWS', 'HISTORY_HORIZON', 'MAX_ACTUATION_DELAY', 'JointHistory', 'JointPredictor',
           'estimate_actuation_delay', 'latency_correction']

#: how far back the nodes' joint-state histories reach (s): more than any camera pipeline's latency,
#: and more than a frame delayed by a stalled, loaded machine (0.57 s seen on the simulated graph)
HISTORY_HORIZON = 2.0
#: the longest actuation delay (s) :func:`estimate_actuation_delay` considers, and its resolution
MAX_ACTUATION_DELAY = 0.5
DELAY_STEP = 0.001
#: the coarse search's grid, in DELAY_STEPs (then refined on DELAY_STEP below the shortest coarse fit): finer
#: than a joint-state period (10 ms), so that a coarse delay falls in every span of delays that fit exactly
COARSE = 5
#: the spans of the newest joint states the delay is fitted on first (s), shortest first: a few frames of
#: commands, so that a delay that changes is followed within them (:func:`estimate_actuation_delay`)
DELAY_WINDOWS = (0.25, 0.5, 1.0)
#: a window tells the delays apart when its best fit is below this fraction of its worst (the commands'
#: changes in it explain 90 % of the misfit of the worst delay; else the next window is tried)
WINDOW_CONTRAST = 0.1


class JointHistory:
    """Joint values over the last ``horizon`` seconds, interpolated linearly at any time in that span.

    Parameters
    ----------
    horizon : float
        How far back the history reaches (s); older samples are dropped as new ones arrive.

    Times are those of the joint states' stamps (the clock the image stamps are on). Samples are
    kept in time order; one older than the newest is dropped (joint states out of order), unless it
    is older by more than the horizon: the clock jumped back (a restarted simulator, another clock),
    and the history restarts from it.

    >>> h = JointHistory(1.0)
    >>> h.add(0.0, [0.0, 1.0]); h.add(0.1, [1.0, 1.0])
    True
    True
    >>> h.at(0.025).tolist(), h.at(5.0).tolist(), h.at(-1.0)
    ([0.25, 1.0], [1.0, 1.0], None)
    """

    def __init__(self, horizon: float = 1.0):
        if not (isinstance(horizon, (int, float)) and math.isfinite(horizon) and horizon > 0):
            raise InputError(f'joint history: horizon must be a positive number of seconds, got {horizon!r}')
        self.horizon = float(horizon)
        self._times: deque = deque()
        self._values: deque = deque()

    def __len__(self) -> int:
        return len(self._times)

    @property
    def latest(self) -> tuple[float, np.ndarray] | None:
        """(time, q) of the newest sample, or None."""
        return (self._times[-1], self._values[-1]) if self._times else None

    def clear(self) -> None:
        self._times.clear()
        self._values.clear()

    def add(self, t: float, q) -> bool:
        """Record joint values ``q`` (n,) at time ``t``; returns whether they were kept.

        Non-finite times or values, a different length than the samples held, and samples older
        than the newest (within the horizon) are refused (False): the history is never mixed up.
        """
        q = np.array(q, dtype=float).reshape(-1)
        if not math.isfinite(t) or not np.isfinite(q).all():
            return False
        if self._times and t < self._times[-1] - self.horizon:
            self.clear()                            # the clock jumped back: a new time line
        if self._times:
            if t < self._times[-1] or len(q) != len(self._values[-1]):
                return False
            if t == self._times[-1]:
                self._values[-1] = q
                return True
        self._times.append(float(t))
        self._values.append(q)
        while self._times[0] < t - self.horizon:
            self._times.popleft()
            self._values.popleft()
        return True

    def at(self, t: float, extrapolate: float = 0.0) -> np.ndarray | None:
        """Joint values at time ``t``: interpolated between the samples around it; for a time after
        the newest sample, the newest (the joints are read more often than the images arrive), or
        within ``extrapolate`` s after it the last two samples' line continued (a reading that has
        not arrived yet: topics of different publishers are not ordered); None for a time before the
        oldest (the history does not reach that far back) or an empty history.

        >>> h = JointHistory(1.0)
        >>> h.add(0.0, [0.0]); h.add(0.1, [1.0])
        True
        True
        >>> h.at(0.15, extrapolate=0.2).tolist(), h.at(0.5, extrapolate=0.2).tolist()
        ([1.5], [1.0])
        """
        if not self._times or not math.isfinite(t) or t < self._times[0]:
            return None
        if t >= self._times[-1]:
            ahead = t - self._times[-1]
            if 0 < ahead <= extrapolate and len(self._times) >= 2:
                t0, t1 = self._times[-2], self._times[-1]
                return self._values[-1] + (ahead / (t1 - t0)) * (self._values[-1] - self._values[-2])
            return self._values[-1].copy()
        times = list(self._times)
        k = bisect.bisect_right(times, t)          # times[k - 1] <= t < times[k]
        t0, t1 = times[k - 1], times[k]
        w = (t - t0) / (t1 - t0)
        return (1.0 - w) * self._values[k - 1] + w * self._values[k]


class _Commands:
    """The commands sent, by time: piecewise constant, each in force from its time to the next one's."""

    def __init__(self, horizon: float):
        self.horizon = horizon
        self.times: deque = deque()
        self.values: deque = deque()

    def clear(self) -> None:
        self.times.clear()
        self.values.clear()

    def add(self, t: float, qdot) -> None:
        qdot = np.array(qdot, dtype=float).reshape(-1)
        if not math.isfinite(t) or not np.isfinite(qdot).all():
            return
        if self.times and (t < self.times[-1] or len(qdot) != len(self.values[-1])):
            self.clear()                # the clock jumped back, or other joints: a new time line
        if self.times and t == self.times[-1]:
            self.values[-1] = qdot
            return
        self.times.append(float(t))
        self.values.append(qdot)
        while len(self.times) > 1 and self.times[1] < t - self.horizon:    # keep the one in force then
            self.times.popleft()
            self.values.popleft()

    def in_force(self, t) -> tuple[np.ndarray, np.ndarray]:
        """(index of the command in force at each time of ``t`` (K,), or -1 before the first; the array
        of commands (C, n))."""
        index = np.searchsorted(np.asarray(self.times), np.asarray(t, dtype=float), side='right') - 1
        return index, np.asarray(self.values)


def estimate_actuation_delay(command_times, commands, times, velocities, max_delay: float = MAX_ACTUATION_DELAY,
                             step: float = DELAY_STEP, windows=DELAY_WINDOWS) -> float | None:
    """The delay from a command's sending to its showing in the measured joint velocities (s), or None.

    The delay ``tau`` on a grid of ``step`` over ``[0, max_delay]`` (searched on a coarse grid of
    :data:`COARSE` steps first, then refined below its shortest fit) whose commands, delayed by it, fit
    the velocities best: the mean over samples of ``|v(t_k) - c(t_k - tau)|^2``, ``c`` the command in
    force (piecewise constant); samples before the first command (delayed) do not count. Among the
    delays that fit (within 1 % of the best fit: joint states sampled every 10 ms leave a span of
    delays that fit exactly), the shortest: the prediction then falls short of the truth by at most a
    joint-state period, never past it (a prediction too far ahead changes the loop as much as one too
    short).

    The delay can change within the history (on a loaded machine the simulated graph's grew from 60
    to 110-210 ms within one servo run), and a fit over all of it follows the large velocity changes
    of the motion's start. So the newest samples decide: the fit is made on the samples of the last
    ``windows[0]`` s, and only when their commands did not change enough to tell the delays apart (a
    best fit above :data:`WINDOW_CONTRAST` of the worst: velocities at rest or at the speed limit, or
    changes of the command below the velocities' noise; or no change of the command in force in the
    window at the delay found) on the next longer window, the whole history last. None when even the
    whole history cannot tell (no command changed in the span: every delay fits alike).

    Parameters
    ----------
    command_times : (C,) increasing, commands : (C, n)
        When each command was sent (the clock of the joint states' stamps) and its joint velocities.
    times : (K,) increasing, velocities : (K, n)
        The joint states' stamps and measured velocities.
    windows : sequence of float
        The spans of newest samples tried before the whole history (s), shortest first.

    >>> ct, c = [0.0, 0.1, 0.2], [[0.0], [1.0], [0.5]]
    >>> t = np.arange(0.0, 0.4, 0.01); v = np.where(t < 0.13, 0.0, np.where(t < 0.23, 1.0, 0.5))[:, None]
    >>> round(estimate_actuation_delay(ct, c, t, v), 3)        # (0.02, 0.03] fit (10 ms samples): the shortest
    0.021
    >>> estimate_actuation_delay([0.0], [[1.0]], t, np.ones((len(t), 1))) is None
    True
    """
    ct = np.asarray(command_times, dtype=float)
    c = np.asarray(commands, dtype=float).reshape(len(ct), -1)
    t = np.asarray(times, dtype=float)
    v = np.asarray(velocities, dtype=float).reshape(len(t), -1)
    if len(ct) < 2 or len(t) == 0 or v.shape[1] != c.shape[1]:
        return None
    pairs = np.sum((v[:, None, :] - c[None, :, :]) ** 2, axis=2)                     # (K, C): sample k, command j

    def fits(delays, rows):
        index = np.searchsorted(ct, t[rows][None, :] - delays[:, None], side='right') - 1     # (D, K')
        known = index >= 0
        counts = known.sum(axis=1)
        total = np.where(known, pairs[rows[None, :], np.maximum(index, 0)], 0.0).sum(axis=1)
        return np.where(counts > 0, total / np.maximum(counts, 1), np.nan)

    coarse = np.arange(0.0, max_delay + 1e-12, COARSE * step)
    for span in [w for w in windows if t[-1] - w > t[0]] + [math.inf]:
        rows = np.flatnonzero(t >= t[-1] - span)
        fit = fits(coarse, rows)
        if not np.isfinite(fit).any():
            continue
        best, worst = np.nanmin(fit), np.nanmax(fit)
        if not worst - best > 1e-12 + 0.1 * worst:      # the commands did not change: any delay fits
            continue
        if span < math.inf and best > WINDOW_CONTRAST * worst:
            continue            # too little excitation to tell the delays apart: a longer window
        # the shortest fitting delay on the coarse grid, then refined on ``step`` below it
        tolerance = 1.01 * best + 1e-9 * worst + 1e-15
        first = coarse[np.flatnonzero(fit <= tolerance)[0]]
        seen = np.searchsorted(ct, t[rows] - first, side='right') - 1
        if span < math.inf and not np.ptp(c[seen[seen >= 0]], axis=0).any():
            continue            # no command's start in the window: it bounds the delay from below only
        fine = np.arange(max(first - COARSE * step, 0.0), first + 1e-12, step)
        fine_fit = fits(fine, rows)
        return float(fine[np.flatnonzero(fine_fit <= tolerance)[0]]) if (fine_fit <= tolerance).any() \
            else float(first)
    return None


class JointPredictor:
    """The joint values at an image's exposure (measured) and when the next command acts (predicted).

    Parameters
    ----------
    horizon : float
        How far back joint states and commands are kept (s).
    max_delay : float
        The longest actuation delay considered (s).

    Feed it the joint states (stamp, positions, measured velocities if the driver gives them) and
    every command sent (on the same clock). :meth:`at_image` interpolates the joint values at a
    frame's stamp (:class:`JointHistory`); :meth:`at_effect` predicts them for a command sent at
    ``now``: from the newest joint state, its measured velocity (else the command in force then) up
    to the instant the first command not yet acting takes effect, then each command sent since, up to
    ``now + delay``, with ``delay`` the actuation delay estimated from the data
    (:func:`estimate_actuation_delay`; 0 until the commands have changed while joint velocities were
    measured). All vectors (n,) in one joint order.

    >>> p = JointPredictor()
    >>> p.add_joint_state(1.0, [0.0], [0.0]); p.add_command(1.0, [2.0])
    True
    >>> p.at_effect(1.1).round(6).tolist()          # no delay known yet: the command acts at once
    [0.2]
    """

    def __init__(self, horizon: float = HISTORY_HORIZON, max_delay: float = MAX_ACTUATION_DELAY):
        self.joints = JointHistory(horizon)
        self.max_delay = float(max_delay)
        self.delay = 0.0
        self._commands = _Commands(horizon)
        self._velocity_times: deque = deque()
        self._velocities: deque = deque()
        self._estimated_at: tuple = (-1, -1)   # (joint states, commands) counted when last estimated
        self._counts = [0, 0]

    def add_joint_state(self, t: float, q, velocity=None) -> bool:
        """Record a joint state; ``velocity`` (n,) if measured (None or non-finite: not). Returns
        whether the positions were kept (:meth:`JointHistory.add`)."""
        if not self.joints.add(t, q):
            return False
        v = None if velocity is None else np.array(velocity, dtype=float).reshape(-1)
        if v is not None and v.shape == np.shape(q) and np.isfinite(v).all():
            if self._velocity_times and t < self._velocity_times[-1]:
                self._velocity_times.clear()
                self._velocities.clear()
            if not self._velocity_times or t > self._velocity_times[-1]:
                self._velocity_times.append(float(t))
                self._velocities.append(v)
                while self._velocity_times[0] < t - self.joints.horizon:
                    self._velocity_times.popleft()
                    self._velocities.popleft()
                self._counts[0] += 1
        return True

    def add_command(self, t: float, qdot) -> None:
        """Record a command sent at ``t`` (joint velocities (n,), in force until the next one)."""
        self._commands.add(t, qdot)
        self._counts[1] += 1

    def at_image(self, t: float) -> np.ndarray | None:
        """The joint values at an image's stamp ``t`` (:meth:`JointHistory.at`; None: not reached)."""
        return self.joints.at(t)

    def _velocity_now(self, t: float) -> np.ndarray | None:
        """The measured velocity of the newest joint state (stamp ``t``), if measured then."""
        if self._velocity_times and self._velocity_times[-1] == t:
            return self._velocities[-1]
        return None

    def update_delay(self) -> float:
        """Re-estimate the actuation delay from the data kept (kept as it was when the data cannot tell)."""
        if self._estimated_at == tuple(self._counts):
            return self.delay
        self._estimated_at = tuple(self._counts)
        cmd = self._commands
        if len(cmd.times) >= 2 and self._velocity_times:
            tau = estimate_actuation_delay(np.asarray(cmd.times), np.asarray(cmd.values),
                                           np.asarray(self._velocity_times), np.asarray(self._velocities),
                                           self.max_delay)
            if tau is not None:
                self.delay = tau
        return self.delay

    def at_effect(self, now: float) -> np.ndarray | None:
        """The joint values predicted for when a command sent at ``now`` takes effect; None without
        joint states, or when the newest is not within the horizon of ``now`` (their stamps are on
        another clock than the commands: nothing to predict with). Re-estimates the delay first
        (:meth:`update_delay`; a constant offset of the commands' clock behind the stamps' is part of it)."""
        latest = self.joints.latest
        if latest is None or not math.isfinite(now):
            return None
        t0, q = latest
        delay = self.update_delay()
        end = now + delay
        if not 0.0 <= end - t0 <= self.joints.horizon:
            return None
        cmd = self._commands
        times = np.asarray(cmd.times)
        pending = np.flatnonzero((times + delay >= t0) & (times <= now)) if len(times) else np.zeros(0, int)
        first = times[pending[0]] + delay if len(pending) else end
        v = self._velocity_now(t0)
        if v is None:               # not measured: the command in force at the newest joint state
            index, values = cmd.in_force([t0 - delay])
            v = values[index[0]] if index[0] >= 0 else np.zeros_like(q)
        q = q + v * (min(first, end) - t0)
        for k, i in enumerate(pending):
            start = times[i] + delay
            stop = times[pending[k + 1]] + delay if k + 1 < len(pending) else end
            q = q + np.asarray(cmd.values[i]) * max(min(stop, end) - start, 0.0)
        return q


def latency_correction(model, q_now, q_image, markers) -> np.ndarray:
    """``m(q_now) - m(q_image)`` over ``markers``, stacked per marker as (u_l, v_l, u_r, v_r) (4 k,).

    Parameters
    ----------
    model : ProjectiveModel
        Its predictions ``m(q)`` (eqs. 26, 34, 3).
    q_now, q_image : ndarray, shape (n,)
        Joint values now and at the exposure of the frame, in the model's joint order.
    markers : sequence of int
        Marker ids (reconstructed in the model).

    Returns
    -------
    ndarray, shape (4 k,)
        Add it to the measured stack ``s`` to get the features predicted now. InputError if the
        prediction is not finite (a point at infinity of a camera).
    """
    markers = list(markers)
    now_l, now_r = model.predict(np.asarray(q_now, dtype=float), markers)
    then_l, then_r = model.predict(np.asarray(q_image, dtype=float), markers)
    correction = np.hstack([now_l - then_l, now_r - then_r]).reshape(-1)
    if not np.isfinite(correction).all():
        raise InputError(f'latency compensation: the model predicts no finite images of markers {markers}')
    return correction
