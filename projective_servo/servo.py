"""The non-metric visual servo controller (section 6), as a pure state machine without ROS.

One call of :meth:`ServoController.step` per stereo feature frame runs the named steps of
:mod:`projective_servo.control`:

1. the error stack ``e = s - s*`` over the markers in use (configured, in the goal, reconstructed
   in the model, and seen in both images now), stacked per marker as (u_l, v_l, u_r, v_r); given
   the joint values at the frame's exposure, moved forward with the model to when the command acts,
   ``s + m(q_effect) - m(q_image)`` (:mod:`projective_servo.latency`); the output keeps both
   (``error``, the stack the law acts on, and ``measured_error``, the images' as measured);
2. the image Jacobian ``J`` of eq. (46) at the measured joint values (``q_effect`` when compensated;
   or at the goal's, or the mean of both: ViSP's ``vpServo::CURRENT``, ``DESIRED``, ``MEAN``);
3. the law (``law``): the servo law of eq. (47), ``qdot = -lambda J^+ e``
   (:func:`~projective_servo.control.servo_law`: damped least squares, the whole vector scaled to the
   velocity limits), or the model law ``qdot = lambda Delta`` with ``m(q + Delta) - m(q) = -e``
   (:func:`~projective_servo.model_law.model_law`: the joint step the whole model predicts, eq. 47's
   step for a frame where its solve fails), with a constant or an adaptive gain (ViSP's ``vpAdaptiveGain``);
4. the safety scales, in the manner of MoveIt Servo: slow-down then halt before a singularity
   (condition number of J at the measured joint values) and before a joint limit; besides them,
   halts on stale input (ages computed from the times the messages were *received*, never from
   their header stamps), on invalid input and on too few visible markers; then the acceleration
   limits (:class:`~projective_servo.control.MotionLimiter`);
5. the progress monitor: convergence (``max |e| < tolerance_px`` for ``settle_frames`` frames in a
   row), divergence (the error growing for several frames) and stall.

The command is always finite; it is exactly zero in every state but RUNNING, except for the ramp
to rest after a gentle stop with acceleration limits (``ServoOutput.braking``; a stop, pause,
convergence, stall or singularity halt: :meth:`ServoController.brake` continues it between frames).
A halt is latched: the controller stays halted (and commands zeros, or finishes its ramp) until
:meth:`ServoController.start` re-arms it.
The law is memoryless (the model law's solve only starts from the last frame's joint target), so
resuming after a pause continues from the measured state.

Examples
--------
>>> cfg = ServoConfig(joints=('j1', 'j2', 'j3', 'j4', 'j5', 'j6'))   # doctest: +SKIP
>>> ctl = ServoController(cfg, model)                                 # doctest: +SKIP
>>> ctl.set_goal(goal_features); ctl.start(now)                       # doctest: +SKIP
>>> out = ctl.step(features, q, now)                                  # doctest: +SKIP
>>> out.command, out.state, out.error_max_px                         # doctest: +SKIP
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from .control import (
    AdaptiveGain,
    JacobianMode,
    MotionLimiter,
    ProgressMonitor,
    Scaling,
    combine_jacobians,
    condition_number,
    error_norms,
    image_error,
    joint_limit_scaling,
    moving_toward_singularity,
    null_space_motion,
    servo_law,
    singularity_scaling,
    visible_markers,
)
from .errors import InputError, ProjectiveServoError
from .features import StereoFeatures
from .goal import average_frames, fit_configuration
from .latency import latency_correction
from .model_law import model_law
from .servo_config import ServoConfig, ServoConfigError, minimum_markers
from .servo_status import ERROR, OK, WARN, ServoOutput, ServoState

__all__ = [
    'ERROR',
    'OK',
    'WARN',
    'AdaptiveGain',
    'JacobianMode',
    'ModelMismatchError',
    'ServoConfig',
    'ServoConfigError',
    'ServoController',
    'ServoOutput',
    'ServoState',
    'average_frames',
    'fit_configuration',
    'minimum_markers',
]

class ModelMismatchError(InputError):
    """The model does not fit the controller (joint names, markers); the message names the difference."""


class ServoController:
    """The servo state machine; see the module docstring. Not thread-safe (one caller).

    Parameters
    ----------
    config : ServoConfig
    model : ProjectiveModel, optional
        May be given later with :meth:`set_model`.
    """

    def __init__(self, config: ServoConfig, model=None):
        if not isinstance(config, ServoConfig):
            raise ServoConfigError(f'config: expected a ServoConfig, got {type(config).__name__}')
        self.config = config
        self.model: Any = None          # a ProjectiveModel once set_model succeeded
        self.goal: StereoFeatures | None = None
        self.goal_configuration: np.ndarray | None = None
        self._goal_q_given = False
        self._started_at = -math.inf
        self._rest: np.ndarray | None = None     # joint values at the start (the null-space task's rest)
        self.state = ServoState.IDLE
        self.message = ServoState.IDLE.description
        self.iteration = 0
        self._reset_histories()
        self._desired_cache: dict = {}
        self._last_output: ServoOutput | None = None
        self._perm = np.arange(config.n_joints)
        self._motion = MotionLimiter(config.acceleration_limits, config.n_joints)
        if model is not None:
            self.set_model(model)

    # -- set-up -----------------------------------------------------------------------------
    def set_model(self, model) -> None:
        """Use ``model``; ModelMismatchError naming the difference if its joints or markers do not fit.

        Replacing the model while running stops the controller (state IDLE, zeros).
        """
        if self.config.law == 'model' and not callable(getattr(model, 'predict', None)):
            raise ModelMismatchError(f"law 'model' needs a model that predicts images ({type(model).__name__} "
                                     f"gives only a Jacobian): use law 'image'")
        names = list(model.joint_names)
        want = list(self.config.joints)
        if sorted(names) != sorted(want):
            missing = [j for j in want if j not in names]
            extra = [j for j in names if j not in want]
            detail = '; '.join(p for p in (f'missing from the model: {missing}' if missing else '',
                                           f'not in the servo joints: {extra}' if extra else '') if p)
            raise ModelMismatchError(f'model joints {names} do not match the servo joints {want} ({detail})')
        known = {int(i) for i, ok in zip(model.marker_ids, model.known) if ok}
        if self.config.markers is not None:
            absent = [m for m in self.config.markers if m not in known]
            if absent:
                raise ModelMismatchError(f'configured markers {absent} have no reconstructed point in the model '
                                         f'(reconstructed: {sorted(known)})')
        if len(known) < self.config.required_markers:
            raise ModelMismatchError(f'the model reconstructs {len(known)} markers, fewer than the '
                                     f'{self.config.required_markers} needed for {len(want)} joints')
        was_running = self.state in (ServoState.RUNNING, ServoState.PAUSED)
        self.model = model
        # the chain's order (model) may differ from the command's (config): x_model = x_config[perm]
        self._perm = np.array([want.index(name) for name in names], dtype=int)
        self._desired_cache = {}
        if self.goal is not None and not self._goal_q_given:
            self.goal_configuration = None
        if was_running:
            self._motion.stop_now()
            self._set_state(ServoState.IDLE, 'stopped: the model was replaced while servoing')

    def reconfigure(self, config: ServoConfig) -> None:
        """Apply new settings (same joints); the model and goal are checked against them first.

        ServoConfigError / ModelMismatchError / InputError leave the controller as it was. The
        state is kept; convergence and divergence histories restart.
        """
        self.check_config(config)
        self.config = config
        self._motion.limits = None if config.acceleration_limits is None else np.array(config.acceleration_limits)
        self._desired_cache = {}
        self._reset_histories()

    def check_config(self, config: ServoConfig) -> None:
        """Raise what :meth:`reconfigure` would raise for ``config``, changing nothing."""
        if not isinstance(config, ServoConfig):
            raise ServoConfigError(f'config: expected a ServoConfig, got {type(config).__name__}')
        if config.joints != self.config.joints:
            raise ServoConfigError(f'joints cannot change on a running controller ({list(self.config.joints)} -> '
                                   f'{list(config.joints)})')
        trial = ServoController(config)
        if self.model is not None:
            trial.set_model(self.model)
        if self.goal is not None:
            trial.set_goal(self.goal, self.goal_configuration if self._goal_q_given else None)

    def _candidate_markers(self, goal: StereoFeatures | None = None) -> list:
        """Configured markers that the goal has and the model reconstructs, in configured order."""
        goal = goal if goal is not None else self.goal
        if self.config.markers is not None:
            ids = list(self.config.markers)
        else:
            ids = [int(i) for i in goal.ids] if goal is not None else []
        if goal is not None:
            g = goal.select(ids)
            ids = [m for m, ok in zip(ids, g.visible) if ok]
        if self.model is not None:
            known = {int(i) for i, ok in zip(self.model.marker_ids, self.model.known) if ok}
            ids = [m for m in ids if m in known]
        return ids

    def set_goal(self, goal: StereoFeatures, q_goal=None) -> None:
        """Servo toward the images ``goal``; ``q_goal`` (n,) = the joint values where it was taken, if known.

        InputError if the goal has fewer usable markers than needed. Setting a goal while running
        keeps running toward the new goal (histories restart).
        """
        if not isinstance(goal, StereoFeatures):
            raise InputError(f'goal: expected StereoFeatures, got {type(goal).__name__}')
        ids = self._candidate_markers(goal)
        need = self.config.required_markers
        if len(ids) < need:
            wanted = list(self.config.markers) if self.config.markers is not None else [int(i) for i in goal.ids]
            raise InputError(f'goal has {len(ids)} usable markers {ids} of {wanted} (seen in both images'
                             f'{" and reconstructed in the model" if self.model is not None else ""}); '
                             f'need {need} for {self.config.n_joints} joints')
        if q_goal is not None:
            q_goal = np.asarray(q_goal, dtype=float).reshape(-1)
            if q_goal.shape != (self.config.n_joints,) or not np.isfinite(q_goal).all():
                raise InputError(f'q_goal: expected {self.config.n_joints} finite values, got {q_goal.tolist()}')
        self.goal = StereoFeatures(goal.stamp, goal.ids.copy(), goal.left.copy(), goal.right.copy())
        self.goal_configuration = q_goal
        self._goal_q_given = q_goal is not None
        self._desired_cache = {}
        self._reset_histories()

    def start(self, q_measured=None, now: float | None = None) -> tuple[bool, str]:
        """Arm the controller (from IDLE, PAUSED, CONVERGED or a halt). Returns (success, message).

        ``now`` (receiver's clock) starts the staleness clock: inputs older than the start, or none
        at all, count as stale only ``input_timeout`` after it.

        With the 'desired' or 'mean' Jacobian and a goal given without joint values, the goal's
        joint values are fitted to its images from ``q_measured`` (:func:`fit_configuration`).
        """
        if self.model is None:
            return False, 'cannot start: no projective model yet'
        if self.goal is None:
            return False, 'cannot start: no goal (capture one or publish it)'
        if self.config.jacobian != JacobianMode.CURRENT.value and self.goal_configuration is None:
            if q_measured is None:
                return False, (f'cannot start: the {self.config.jacobian!r} Jacobian needs the goal\'s joint '
                               f'values; no joint state to fit them from')
            try:
                q_fit, rms = fit_configuration(self.model, self.goal, self._to_model(q_measured),
                                               self._candidate_markers())
            except ProjectiveServoError as exc:
                return False, f'cannot start: fitting the goal\'s joint values failed ({exc})'
            if not rms <= self.config.goal_fit_tolerance_px:
                return False, (f'cannot start: the goal images fit no configuration of the model (RMS '
                               f'{rms:.2f} px > goal_fit_tolerance_px {self.config.goal_fit_tolerance_px})')
            self.goal_configuration = self._to_config(q_fit)
        self.iteration = 0
        self._started_at = -math.inf if now is None else float(now)
        rest = None if q_measured is None else np.asarray(q_measured, dtype=float).reshape(-1)
        self._rest = rest.copy() if rest is not None and rest.shape == (self.config.n_joints,) and \
            np.isfinite(rest).all() else None
        self._motion.start(now)
        self._reset_histories()
        self._set_state(ServoState.RUNNING, ServoState.RUNNING.description)
        return True, 'servoing started'

    def stop(self, message: str = 'stopped on request', now: float | None = None, brake: bool = True) -> ServoOutput:
        """Stop (state IDLE, ``message``). With acceleration limits and ``brake``, the output's command
        is the first step of the ramp to rest (continue it with :meth:`brake`); else zeros."""
        if not brake:
            self._motion.stop_now()
        self._set_state(ServoState.IDLE, message)
        return self._moving(self._idle_output(), now)

    def fail(self, detail: str) -> ServoOutput:
        """An update failed outside the controller's own checks (e.g. an unexpected numerical error).

        Halts a running controller (HALTED_INVALID_INPUT, latched like every halt); returns a
        zero-command output in any state.
        """
        if self.state == ServoState.RUNNING:
            return self._halt(ServoState.HALTED_INVALID_INPUT, detail)
        self._motion.stop_now()
        return self._idle_output()

    def pause(self, paused: bool = True, now: float | None = None) -> tuple[bool, ServoOutput]:
        """Pause (True) or resume (False); returns (whether it applied, an output: zeros, or with
        acceleration limits the first step of the ramp to rest).

        Resuming only applies from PAUSED and continues from the next measured frame.
        """
        if paused:
            if self.state != ServoState.RUNNING:
                return False, self._idle_output(f'cannot pause: state is {self.state.value}')
            self._set_state(ServoState.PAUSED, ServoState.PAUSED.description)
            return True, self._moving(self._idle_output(), now)
        if self.state != ServoState.PAUSED:
            return False, self._idle_output(f'cannot resume: state is {self.state.value}')
        self._reset_histories()
        self._set_state(ServoState.RUNNING, 'resumed: servoing from the measured state')
        return True, self._idle_output()

    def halt_stale(self, detail: str) -> ServoOutput | None:
        """Halt a running controller on stale input found by the caller (zeros at once); else None."""
        if self.state != ServoState.RUNNING:
            return None
        return self._halt(ServoState.HALTED_STALE_INPUT, detail)

    def brake(self, now: float) -> ServoOutput | None:
        """The next step of a ramp to rest after a gentle stop, for a caller between frames (a timer);
        None when there is none (running, or at rest). The last step commands zeros."""
        if self.state == ServoState.RUNNING or not self._motion.moving:
            return None
        return self._moving(self._idle_output(), now)

    def status(self, message: str | None = None) -> ServoOutput:
        """A zero-command output of the current state (the latest error figures), e.g. for a status report."""
        return self._idle_output(message)

    # -- internals --------------------------------------------------------------------------
    def _set_state(self, state: ServoState, message: str):
        self.state, self.message = state, message

    def _describe(self) -> str:
        """The current message; for IDLE before any stop, what the controller is waiting for."""
        if self.state != ServoState.IDLE or self.message != ServoState.IDLE.description:
            return self.message
        missing = [what for what, ok in (('a model', self.model is not None), ('a goal', self.goal is not None))
                   if not ok]
        if not missing:
            return f'{self.message}: model and goal set, waiting for start'
        return f'{self.message}: waiting for {", ".join(missing)} and start'

    def _moving(self, out: ServoOutput, now: float | None) -> ServoOutput:
        """``out`` with the command the motion limits allow: a running command acceleration-limited,
        any other the next step of the ramp to rest (zeros once at rest or without limits)."""
        if out.state == ServoState.RUNNING:
            command = self._motion.command(out.command, now)
        elif self._motion.moving:
            command = self._motion.brake(now)
        else:
            return out
        out = replace(out, command=command, braking=out.state != ServoState.RUNNING and bool(command.any()))
        self._last_output = out
        return out

    @staticmethod
    def _monitor(config: ServoConfig) -> ProgressMonitor:
        return ProgressMonitor(config.tolerance_px, config.settle_frames, config.divergence_frames,
                               config.divergence_growth_px, config.stall_frames)

    def _reset_histories(self):
        self._progress = self._monitor(self.config)
        self._target, self._target_markers, self._law_note = None, (), None   # the model law's warm start

    def _last_figures(self) -> dict[str, Any]:
        """The latest output's error figures, for an output without a frame of its own (none before the first)."""
        last = self._last_output
        return {} if last is None else {k: getattr(last, k) for k in (
            'error', 'measured_error', 'error_rms_px', 'error_max_px', 'condition_number', 'markers_used')}

    def _idle_output(self, message=None) -> ServoOutput:
        out = ServoOutput(np.zeros(self.config.n_joints), self.state, message or self._describe(),
                          self.iteration, **self._last_figures())
        self._last_output = out
        return out

    def _halt(self, state: ServoState, detail: str, gentle: bool = False, **figures) -> ServoOutput:
        """Halt (latched): zeros at once, or with ``gentle`` the ramp to rest. Without an error of this
        update (stale input, lost markers), the output keeps the latest error figures."""
        if not gentle:
            self._motion.stop_now()
        self._set_state(state, f'{state.description}: {detail}')
        if 'error' not in figures:
            figures = {**self._last_figures(), **figures}
        out = ServoOutput(np.zeros(self.config.n_joints), state, self.message, self.iteration, **figures)
        self._last_output = out
        return out

    def _to_model(self, x) -> np.ndarray:
        """Joint vector in the command's order -> the model's (chain) order."""
        return np.asarray(x, dtype=float)[self._perm]

    def _to_config(self, x) -> np.ndarray:
        """Joint vector in the model's order -> the command's order."""
        out = np.empty(len(self._perm))
        out[self._perm] = x
        return out

    def _desired_jacobian(self, markers: tuple) -> np.ndarray:
        J = self._desired_cache.get(markers)
        if J is None:
            J = self.model.image_jacobian(self._to_model(self.goal_configuration), list(markers))
            self._desired_cache = {markers: J}
        return J

    def _stale(self, now, features_received, joints_received) -> str | None:
        timeout = self.config.input_timeout
        for what, t in (('feature frames', features_received), ('joint states', joints_received)):
            never = t is None or not math.isfinite(t)
            age = now - max(-math.inf if never else t, self._started_at)
            if not age <= timeout:
                if never:
                    return f'no {what} received (input_timeout {timeout:g} s)'
                return f'the latest {what} are {now - t:.3f} s old (input_timeout {timeout:g} s)'
        return None

    # -- the update -------------------------------------------------------------------------
    def check_inputs(self, now: float, features_received: float | None,
                     joints_received: float | None) -> ServoOutput | None:
        """Watchdog between frames: halts a running controller whose inputs went stale.

        Returns the (zero-command) halt output once, else None. Times are the receiver's clock (s).
        """
        if self.state != ServoState.RUNNING:
            return None
        reason = self._stale(now, features_received, joints_received)
        if reason is None:
            return None
        return self._halt(ServoState.HALTED_STALE_INPUT, reason)

    def step(self, features: StereoFeatures, q_measured, now: float, features_received: float | None = None,
             joints_received: float | None = None, q_at_image=None, q_at_effect=None) -> ServoOutput:
        """One control update for one feature frame: the named steps of :mod:`projective_servo.control`.

        Parameters
        ----------
        features : StereoFeatures
            The current frame (NaN rows = marker not seen).
        q_measured : ndarray, shape (n,)
            Joint values in the order of ``config.joints`` (rad or m).
        now : float
            Receiver's clock, seconds (monotonic).
        features_received, joints_received : float, optional
            When the frame and the latest joint state were received (same clock); default ``now``;
            ``-inf`` = never received.
        q_at_image : ndarray, shape (n,), optional
            Joint values at the frame's exposure (e.g. :class:`~projective_servo.latency.JointHistory`
            at its stamp): with ``latency_compensation`` the error is moved forward to ``q_at_effect``.
        q_at_effect : ndarray, shape (n,), optional
            Joint values predicted for when this update's command acts (``JointPredictor.at_effect``;
            default ``q_measured``): the error is moved there and the law linearised there, the safety
            checks stay on ``q_measured``.

        Returns
        -------
        ServoOutput
            Always; its command is finite, and zero unless the state is RUNNING (or braking).
        """
        return self._moving(self._update(features, q_measured, now, features_received, joints_received,
                                         q_at_image, q_at_effect), now)

    def _update(self, features, q_measured, now, features_received, joints_received, q_at_image,
                q_at_effect) -> ServoOutput:
        running = self.state == ServoState.RUNNING
        q, problem = self._check_step_inputs(q_measured, now, features_received, joints_received, running)
        if problem is not None:
            return self._halt(*problem) if running else self._idle_output()
        if self.model is None or self.goal is None:
            return self._idle_output()
        candidates = self._candidate_markers()
        used = visible_markers(features, candidates)                                  # 1. the error
        if len(used) < self.config.required_markers:
            lost = [m for m in candidates if m not in used]
            detail = (f'{len(used)} of markers {candidates} seen in both images (lost {lost}); need '
                      f'{self.config.required_markers} for {self.config.n_joints} joints')
            if running:
                return self._halt(ServoState.HALTED_LOST_MARKERS, detail, markers_used=used)
            return self._report(markers_used=used)
        try:
            error = measured = image_error(features, self.goal, used)
            compensate, q_law = self._compensation(q_at_image, q_at_effect, q)    # q_law: when the command acts
            if compensate is not None:
                error = measured + latency_correction(self.model, self._to_model(q_law), compensate, used)
            rms, peak = error_norms(error)
            J, J_current = self._jacobians(q_law, used)                              # 2. the Jacobian
            gain = float(self.config.gain_law()(peak))
            scaled = self.config.scaled_velocity_limits
            limits = None if scaled is None else self._to_model(scaled)
            law = self._law(J, q_law, error, used, gain, limits, running)               # 3. the law
        except ProjectiveServoError as exc:
            if running:
                return self._halt(ServoState.HALTED_INVALID_INPUT, str(exc), markers_used=used)
            return self._idle_output()
        cond = condition_number(J_current, law.sigma if J is J_current else None, self.config.rank)
        figures = {'error': error, 'measured_error': measured, 'error_rms_px': rms, 'error_max_px': peak,
                   'condition_number': cond, 'markers_used': used, 'compensated': compensate is not None}
        if not running:
            return self._report(**figures)
        self.iteration += 1
        verdict = self._progress.update(peak, rms, used)                               # 5. progress
        if verdict is not None:
            return self._conclude(verdict, figures)
        return self._command(q, law, gain, cond, used, figures)                      # 4. safety

    def _check_step_inputs(self, q_measured, now, features_received, joints_received, running):
        """(q as an (n,) array, None) or (q, (halt state, detail)) for stale input or bad joint values."""
        n = self.config.n_joints
        if running:
            reason = self._stale(now, now if features_received is None else features_received,
                                 now if joints_received is None else joints_received)
            if reason is not None:
                return None, (ServoState.HALTED_STALE_INPUT, reason)
        q = np.asarray(q_measured, dtype=float).reshape(-1) if q_measured is not None else np.zeros(0)
        if q.shape != (n,) or not np.isfinite(q).all():
            detail = (f'joint values {q.tolist()} for joints {list(self.config.joints)}'
                      if q.shape == (n,) else f'{q.size} joint values for {n} joints')
            return q, (ServoState.HALTED_INVALID_INPUT, detail)
        return q, None

    def _compensation(self, q_at_image, q_at_effect, q: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
        """(the joint values at the image in the model's order, or None: not compensated; the joint values
        the law is linearised at, in the command's order: those when the command acts if known, else ``q``)."""
        q_image = None if q_at_image is None else np.asarray(q_at_image, dtype=float).reshape(-1)
        if not self.config.latency_compensation or q_image is None or q_image.shape != q.shape \
                or not np.isfinite(q_image).all():
            return None, q
        q_effect = q if q_at_effect is None else np.asarray(q_at_effect, dtype=float).reshape(-1)
        return self._to_model(q_image), q_effect if q_effect.shape == q.shape and np.isfinite(q_effect).all() else q

    def _null_rest(self, q, running: bool) -> np.ndarray | None:
        """A redundant arm's rest configuration (model order): :attr:`goal_configuration` when the controller
        has it (taught by showing, or fitted to the goal images for a desired/mean Jacobian), else the joint
        values at the start; None without a null-space task (``null_space_gain`` 0, no redundancy)."""
        if not running or self.config.null_space_gain == 0 or self.config.rank >= self.config.n_joints:
            return None
        if self._rest is None:
            self._rest = q.copy()
        return self._to_model(self.goal_configuration if self.goal_configuration is not None else self._rest)

    def _law(self, J, q, error, used: tuple, gain: float, limits, running: bool):
        """The law's output (model order): eq. (47) with the null-space motion toward the rest, or the model law
        warm-started from the last frame's joint target, its ``Delta`` the one nearest the rest (its fallback to
        eq. 47 noted for :meth:`_command`)."""
        cfg, rest = self.config, self._null_rest(q, running)
        qm = self._to_model(q)
        null = None if rest is None else null_space_motion(J, qm, rest, cfg.null_space_gain, cfg.rank)
        if cfg.law == 'image':
            return servo_law(J, error, gain, cfg.singular_threshold, cfg.max_damping, limits, cfg.rank, null)
        target = self._target if self._target_markers == used else None
        if target is None and self.goal_configuration is not None:     # taught by showing: start from there
            target = self._to_model(self.goal_configuration)
        law, step = model_law(self.model, qm, error, used, J, gain, limits, cfg.rank, null,
                              None if target is None else target - qm, cfg.singular_threshold, cfg.max_damping,
                              rest, cfg.divergence_growth_px)
        self._target, self._target_markers = qm + step.delta, used      # a partial solve: the next one's start
        self._law_note = None if step.converged else f'model law: {step.detail}; image law step'
        return law

    def _jacobians(self, q, used: tuple) -> tuple[np.ndarray, np.ndarray]:
        """(J the law uses, J at the measured joint values): eq. (46), by ``config.jacobian``."""
        J_current = self.model.image_jacobian(self._to_model(q), list(used))
        if not np.isfinite(J_current).all():
            raise InputError('the image Jacobian is not finite at the measured joint values')
        if self.config.jacobian == JacobianMode.CURRENT.value:
            return J_current, J_current
        return combine_jacobians(J_current, self._desired_jacobian(used), self.config.jacobian), J_current

    def _conclude(self, verdict, figures) -> ServoOutput:
        """The output for a verdict of the progress monitor: converged (zeros), or a halt."""
        if verdict.kind == 'converged':
            self._set_state(ServoState.CONVERGED, f'{ServoState.CONVERGED.description}: {verdict.detail}, '
                            f'after {self.iteration} iterations')
            return self._report(**figures)
        if verdict.kind == 'diverged':          # moving the wrong way: zero at once
            return self._halt(ServoState.HALTED_DIVERGED, verdict.detail, **figures)
        return self._halt(ServoState.HALTED_STALLED, verdict.detail, gentle=True, **figures)

    def _command(self, q, law, gain: float, cond: float, used: tuple, figures) -> ServoOutput:
        """The law's command through the safety scales: velocity limits (in the law), singularity, joint limits."""
        cfg = self.config
        qdot = self._to_config(law.qdot)
        singularity = Scaling()
        if cond > cfg.singularity_slow_threshold:
            approaching = moving_toward_singularity(
                lambda qq: self.model.image_jacobian(self._to_model(qq), list(used)), q, qdot, cond,
                rank=cfg.rank)
            singularity = singularity_scaling(cond, approaching, cfg.singularity_slow_threshold,
                                              cfg.singularity_halt_threshold)
        limits = Scaling() if cfg.position_lower is None else joint_limit_scaling(
            q, qdot, cfg.position_lower, cfg.position_upper, cfg.limit_slow_margin, cfg.limit_halt_margin, cfg.joints)
        if singularity.halt is not None:        # decelerating is safe there (the damped law is bounded)
            return self._halt(ServoState.HALTED_SINGULARITY, singularity.halt, gentle=True, **figures)
        if limits.halt is not None:             # a ramp would run past the margin: zero at once
            return self._halt(ServoState.HALTED_JOINT_LIMIT, limits.halt, **figures)
        qdot = qdot * singularity.scale * limits.scale
        if not np.isfinite(qdot).all():
            return self._halt(ServoState.HALTED_INVALID_INPUT, 'the command was not finite', **figures)
        velocity = f'velocity limits: scaled by {law.scale:.3f}' if law.scale < 1.0 else None
        warnings = tuple(w for w in (self._law_note, velocity, singularity.warning, limits.warning) if w)
        message = self.message if not warnings else f'{ServoState.RUNNING.description} ({"; ".join(warnings)})'
        out = ServoOutput(qdot, ServoState.RUNNING, message, self.iteration, gain=gain,
                          scale=law.scale * singularity.scale * limits.scale, warnings=warnings, **figures)
        self._last_output = out
        return out

    def _report(self, **figures) -> ServoOutput:
        """A zero-command output of the current state with this frame's figures."""
        out = ServoOutput(np.zeros(self.config.n_joints), self.state, self._describe(), self.iteration, **figures)
        self._last_output = out
        return out
