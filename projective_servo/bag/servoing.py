"""The servoing stretch of a recorded run, with what the paper's Figs. 2, 4, 5 and the latencies need.

:func:`servo_phase` finds the stretch in which velocity commands were published (from
``/servo/status`` when recorded, see :func:`servo_window`) in a :class:`.extract.RunData`, and
:func:`capture_log_times` places header stamps (possibly simulated time) on the recorder's
log-time axis. Nothing here imports ROS.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from ..errors import BagError
from ..features import StereoFeatures
from .extract import IMAGE_TOPICS as TOPICS_IMAGES
from .extract import TOPICS, CommandTrack, FeatureTrack, JointTrack, RunData

__all__ = ['GOAL_CAPTURED', 'STAGES', 'WALL_CLOCK_AGREEMENT_S', 'ServoPhase', 'capture_log_times', 'goal_configuration',
           'phase_errors', 'phase_quality', 'servo_phase', 'servo_window', 'stack_norms', 'stage_latencies']

#: header stamps within this many seconds of their receive times are on the recorder's (wall) clock
WALL_CLOCK_AGREEMENT_S = 10.0


def _first_log_time(values_ns, log_times_ns, query_ns, ref_ns: int) -> np.ndarray:
    """Receive time (ns after ``ref_ns``) at which a clock first showed each queried value.

    ``values_ns`` / ``log_times_ns``: a clock's readings and when they were received. A queried
    value between two readings is interpolated linearly; outside the readings: NaN.
    """
    order = np.argsort(log_times_ns, kind='stable')
    values, logs = np.asarray(values_ns, np.int64)[order], np.asarray(log_times_ns, np.int64)[order]
    uvals, first = np.unique(values, return_index=True)  # a value repeated: its first receipt
    rel = (logs[first] - ref_ns).astype(float)
    return np.interp(np.asarray(query_ns, float), uvals.astype(float), rel, left=np.nan, right=np.nan)


def capture_log_times(run: RunData, stamps, ref_ns: int = 0) -> tuple[np.ndarray, str]:
    """When the instants ``stamps`` (header stamps, s) happened, on the recorder's (log-time) clock.

    Header stamps and log times may be on different clocks: the simulator stamps its frames with
    simulated time (published on ``/clock``), the recorder logs wall-clock receive times. The
    instant a stamp names is placed on the log-time axis, in this order of preference:

    1. ``'simulated (/clock)'``: ``/clock`` was recorded: the receive time of the first ``/clock``
       message that showed the stamp's value (the simulator publishes the frame's time on
       ``/clock`` just before the frame; interpolated between two ``/clock`` messages);
    2. ``'wall clock'``: the feature frames' stamps are within :data:`WALL_CLOCK_AGREEMENT_S` of
       their receive times: the stamps are on the recorder's clock already and are used as they are;
    3. ``'simulated (joint states)'``: the receive time of the first joint state stamped with that
       value (later than the instant by the joint states' own transport delay, so latencies from
       it are short by that much);
    4. ``'unknown'``: NaN.

    Parameters
    ----------
    run : RunData
    stamps : array_like (K,)
        Header stamps, s.
    ref_ns : int
        Returned times are ns after this log time (keeps float precision for epoch times).

    Returns
    -------
    times : ndarray (K,) float
        ns after ``ref_ns``; NaN where the instant cannot be placed.
    clock : str
        Which of the four cases above applied.
    """
    stamps = np.asarray(stamps, float)
    query = np.round(stamps * 1e9)
    if run.clock is not None and len(run.clock):
        times = _first_log_time(run.clock.values, run.clock.log_times, query, ref_ns)
        if np.isfinite(times).any():
            return times, 'simulated (/clock)'
    if run.features is not None and len(run.features):
        offset = np.median(run.features.log_times.astype(float) * 1e-9 - run.features.stamps)
        if abs(offset) < WALL_CLOCK_AGREEMENT_S:
            sec = np.floor(stamps)
            return (sec.astype(np.int64) * 1_000_000_000 - ref_ns) + np.round((stamps - sec) * 1e9), 'wall clock'
    if run.joints is not None and len(run.joints):
        js_ns = np.round(run.joints.stamps * 1e9).astype(np.int64)
        return _first_log_time(js_ns, run.joints.log_times, query, ref_ns), 'simulated (joint states)'
    return np.full(len(stamps), np.nan), 'unknown'


@dataclass
class ServoPhase:
    """The servoing stretch of a run.

    Attributes
    ----------
    start_ns, end_ns : int  receive-time window (first to last velocity command)
    features : FeatureTrack  frames in the window
    joints : JointTrack or None  joint states in the window
    commands : CommandTrack  velocity commands in the window (see :func:`servo_window`)
    errors : CommandTrack  ``/servo/error`` stacks in the window (may be empty): as the law used them
        (with the latency compensation, predicted for when the command acts)
    error_norm : ndarray (E,)  Euclidean norm of each error stack (px, :func:`stack_norms`)
    error_times : ndarray (E,)  their stamps (s)
    initial : StereoFeatures  first frame of the window
    goal : StereoFeatures or None  the goal (published, or frame minus error), if it can be known
    goal_source : str
    latencies_ms : ndarray (C,)  frame received -> command received: for each command, ms since
        the last feature frame before it was received (the pipeline after the camera: transport
        of the features, the servo's update, transport of the command)
    final_state : str  last ``state`` the servo reported, if recorded
    stamp_latencies_ms : ndarray (C,)  stamp -> command received: for each command, ms from the
        instant its frame was captured (the header stamp of the last feature frame received
        before it, placed on the log-time axis by :func:`capture_log_times`) to its receipt: the
        age of the image data when the robot gets the command (rendering or exposure, tracking,
        transport, the servo's update); NaN where the instant cannot be placed
    stamp_clock : str  how the stamps were placed on the log-time axis (see :func:`capture_log_times`)
    measured_errors : CommandTrack  ``/servo/measured_error`` stacks in the window: as the frames measured
        them, before the compensation (empty in a bag of a servo that did not publish them)

    A command is attributed to the last frame the *recorder* received before it (the bag does not
    say which frame the servo used). When the next frame reaches the recorder while the servo is
    still computing on the previous one, the command is attributed to the newer frame: its
    frame -> command latency is then near 0 and its stamp -> command latency one frame period
    short. Both histograms are therefore lower bounds at their low end.
    """

    start_ns: int
    end_ns: int
    features: FeatureTrack
    joints: JointTrack | None
    commands: CommandTrack
    errors: CommandTrack
    error_norm: np.ndarray
    error_times: np.ndarray
    initial: StereoFeatures
    goal: StereoFeatures | None
    goal_source: str
    latencies_ms: np.ndarray
    final_state: str = ''
    stamp_latencies_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    stamp_clock: str = 'unknown'
    measured_errors: CommandTrack = field(default_factory=lambda: CommandTrack(np.zeros(0, np.int64), []))

    @property
    def loop_errors(self) -> tuple[CommandTrack, str]:
        """(the stacks the live-loop figures are taken on, which they are): as measured when recorded (what
        the cameras saw; the compensated stack is the servo's prediction), else as the law used them."""
        return _loop_stack(self.measured_errors, self.errors)


def _loop_stack(measured: CommandTrack, errors: CommandTrack) -> tuple[CommandTrack, str]:
    """(``measured`` if it has stacks, else ``errors``; which of the two): see :attr:`ServoPhase.loop_errors`."""
    if len(measured):
        return measured, f'measured ({TOPICS["servo_measured_error"]})'
    return errors, f'as the law used it ({TOPICS["servo_error"]})'


def stack_norms(track: CommandTrack) -> np.ndarray:
    """(E,) Euclidean norm (px) of each error stack of ``track``; NaN for an empty stack (no marker seen)."""
    return np.array([float(np.linalg.norm(e)) if len(e) else np.nan for e in track.values])


def servo_window(run: RunData) -> tuple[int, int]:
    """(start, end) receive times (ns) of the (last) servoing stretch.

    From ``/servo/status`` when recorded: the last run of ``state == running`` statuses and the
    update after it (whose status says how it ended). Otherwise the span of the non-zero
    velocity commands (a servo publishes zeros whenever it is not running, possibly on every frame).
    """
    statuses = run.status.get(TOPICS['servo_status'], [])
    states = [(t, v.get('state', '').lower()) for t, _lvl, _msg, v in statuses]
    running = [k for k, (_t, st) in enumerate(states) if st == 'running']
    if running:
        last = running[-1]
        first = last
        while first > 0 and states[first - 1][1] == 'running':
            first -= 1
        # a node publishes an update's command, then its status, then its error: the window opens
        # just after the status before the stretch and closes half-way from the closing status to
        # the next one
        margin = 100_000_000
        start = states[first - 1][0] + 1 if first > 0 else states[first][0] - margin
        closing = states[min(last + 1, len(states) - 1)][0]
        if last + 2 < len(states):
            end = closing + (states[last + 2][0] - closing) // 2
        else:
            end = closing + margin
        return int(start), int(end)
    vel = run.velocity_commands
    moving = [t for t, v in zip(vel.log_times, vel.values) if np.any(np.asarray(v) != 0)]
    if not moving:
        raise BagError(f'{run.path}: no servo phase: every command on {TOPICS["velocity"]} is zero')
    return int(min(moving)), int(max(moving))


def _counted_commands(run: RunData, start: int, end: int) -> np.ndarray | None:
    """Indices of the stretch's velocity commands by the servo's own count, or None (not recorded).

    The servo's status carries ``commands``, how many commands it has published. The stretch's are
    those it published after the status before the stretch and up to its closing status (the
    update that ended it publishes its command before its status): on the command topic, whose
    messages the recorder keeps in order, the first ``N`` logged after the stretch opened. Receive
    times alone cannot say it: the recorder takes messages of different topics in its own order, so
    the closing update's command may be logged after its status, even after the next one.
    """
    statuses = run.status.get(TOPICS['servo_status'], [])
    times = [t for t, *_ in statuses]
    first = int(np.searchsorted(times, start))          # the stretch's first status (start = status before + 1)
    closing = int(np.searchsorted(times, end, side='right')) - 1
    if first == 0 or closing < first:
        return None
    try:
        n = int(statuses[closing][3]['commands']) - int(statuses[first - 1][3]['commands'])
    except (KeyError, ValueError):
        return None
    after = np.flatnonzero(run.velocity_commands.log_times >= start)
    return after[:max(n, 0)]


def _used_markers(values: dict) -> list[int] | None:
    text = values.get('markers_used', '')
    ids = [int(x) for x in re.findall(r'\d+', text)]
    return ids or None


def servo_phase(run: RunData) -> ServoPhase:
    """The stretch in which the servo published velocity commands, with what Figs. 2, 4, 5 need.

    Raises
    ------
    BagError
        No velocity commands or no feature frames in the run.
    """
    vel = run.velocity_commands
    if len(vel) == 0:
        raise BagError(f'{run.path}: no servo phase: no commands on {TOPICS["velocity"]} were recorded')
    if run.features is None:
        raise BagError(f'{run.path}: no feature frames on {TOPICS["features"]}')
    start, end = servo_window(run)
    cmask = (vel.log_times >= start) & (vel.log_times <= end)
    counted = _counted_commands(run, start, end)
    if counted is not None:         # the servo's count: exact whatever order the recorder logged in
        cmask = np.zeros(len(vel), bool)
        cmask[counted] = True
        if len(counted):
            end = max(end, int(vel.log_times[counted[-1]]))
    fmask = (run.features.log_times >= start) & (run.features.log_times <= end)
    if not fmask.any():
        raise BagError(f'{run.path}: no feature frames were recorded while the servo commanded')
    feats = run.features.window(fmask)
    joints = None
    if run.joints is not None:
        jm = (run.joints.log_times >= start) & (run.joints.log_times <= end)
        # the last command still moves the arm for a frame: extend to the first reading at rest after it
        after = np.flatnonzero((run.joints.log_times > end) & (run.joints.log_times <= end + 2_000_000_000))
        vel_after = run.joints.velocity[after] if run.joints.velocity is not None else None
        if len(after) and vel_after is not None and np.isfinite(vel_after).all():
            rest = after[np.abs(vel_after).max(axis=1) < 1e-9]
            if len(rest):
                jm[after[0]:rest[0] + 1] = True
        joints = JointTrack(run.joints.stamps[jm], run.joints.log_times[jm], run.joints.names,
                            run.joints.position[jm], run.joints.velocity[jm])
    errors, measured = (_window(track, start, end) for track in (run.servo_errors, run.servo_measured_errors))
    norms = stack_norms(errors)
    statuses = [s for s in run.status.get(TOPICS['servo_status'], []) if start <= s[0] <= end]
    final_state = statuses[-1][3].get('state', statuses[-1][2]) if statuses else ''
    # the goal: published on ~/goal_features, else the frame an error was computed on minus it
    goal, source = None, 'unknown'
    published = [g for t, g in run.goal_features if t <= end]
    if published:
        goal, source = published[-1], 'published on /servo/goal_features'
    elif len(errors):
        used = None
        for s in reversed(statuses):
            used = _used_markers(s[3])
            if used:
                break
        first, _which = _loop_stack(measured, errors)       # the measured stack is the frame's own
        before = np.nonzero(run.features.log_times <= first.log_times[0])[0]
        if used and len(before) and len(first.values[0]) == 4 * len(used):
            frame = run.features.frame(before[-1]).select(used)
            e = first.values[0].reshape(-1, 4)
            left = frame.left - e[:, 0:2]
            right = frame.right - e[:, 2:4]
            goal = StereoFeatures(frame.stamp, np.asarray(used), left, right)
            source = 'first frame minus the first error'
    # command latencies: each command answers the last frame received before it; from that frame's
    # receipt, and from the instant its stamp names (both on the recorder's clock)
    flog = run.features.log_times
    in_window = vel.log_times[cmask]
    idx = np.searchsorted(flog, in_window, side='right') - 1
    ok = idx >= 0
    lat = (in_window[ok] - flog[idx[ok]]) * 1e-6
    ref = int(in_window[0]) if len(in_window) else 0
    captured, stamp_clock = capture_log_times(run, run.features.stamps[idx[ok]], ref)
    stamp_lat = ((in_window[ok] - ref).astype(float) - captured) * 1e-6
    return ServoPhase(start, end, feats, joints,
                      CommandTrack(in_window, [c for c, k in zip(vel.values, cmask) if k]), errors, norms,
                      run.stamp_of_log_time(errors.log_times) if len(errors) else np.zeros(0),
                      feats.frame(0), goal, source, lat, final_state, stamp_lat, stamp_clock, measured)


def _window(track: CommandTrack, start: int, end: int) -> CommandTrack:
    """The messages of ``track`` received from ``start`` to ``end`` (ns)."""
    mask = (track.log_times >= start) & (track.log_times <= end)
    return CommandTrack(track.log_times[mask], [v for v, k in zip(track.values, mask) if k])


#: the start of the servo's status message after ~/capture_goal succeeded (projective_servo.goal)
GOAL_CAPTURED = 'goal captured'


def goal_configuration(run: RunData, phase: ServoPhase, q_goal=None) -> tuple[np.ndarray | None, str]:
    """The goal configuration q* the overshoot is measured against, and where it comes from.

    In this order: ``q_goal`` when given (the demo's ``demo.json``: the configuration the goal was
    taught at); else the joint reading received last before the servo's last "goal captured" status
    before the servo phase (teaching by showing: the arm stood at the goal); else the final joint
    reading of the phase (then the overshoot is measured against where the arm ended).
    """
    if q_goal is not None:
        return np.asarray(q_goal, float), 'given (demo.json q_goal)'
    if phase.joints is None or len(phase.joints) == 0:
        return None, 'unknown: no joint states in the servo phase'
    captured = [t for t, _lvl, msg, _v in run.status.get(TOPICS['servo_status'], [])
                if msg.startswith(GOAL_CAPTURED) and t < phase.start_ns]
    if captured and run.joints is not None:
        before = np.flatnonzero(run.joints.log_times <= captured[-1])
        if len(before):
            return run.joints.position[before[-1]].copy(), 'the joint reading when the goal was captured'
    return phase.joints.position[-1].copy(), 'the final joint reading (the bag does not show the goal configuration)'


def phase_errors(phase: ServoPhase) -> tuple[np.ndarray, np.ndarray]:
    """(times s, stacks (E, 4N)) of the phase's error stacks of its most frequent marker set, finite ones:
    those of :attr:`ServoPhase.loop_errors` (as measured when recorded).

    The receive times (log time) are used: they are on one clock with each other whatever the stamps are.
    """
    track, _which = phase.loop_errors
    lengths = [len(e) for e in track.values if len(e)]
    if not lengths:
        return np.zeros(0), np.zeros((0, 0))
    common = max(set(lengths), key=lengths.count)
    keep = [k for k, e in enumerate(track.values) if len(e) == common and np.isfinite(e).all()]
    return (track.log_times[keep] * 1e-9, np.array([track.values[k] for k in keep]).reshape(-1, common))


def phase_quality(run: RunData, phase: ServoPhase, tolerance_px: float, q_goal=None):
    """(:class:`projective_servo.loop_quality.LoopQuality` or None, goal configuration source).

    None when the phase has no joint states or no error stacks to measure.
    """
    from ..loop_quality import loop_quality
    q_star, source = goal_configuration(run, phase, q_goal)
    times, errors = phase_errors(phase)
    joints = phase.joints
    if q_star is None or joints is None or len(joints) == 0 or len(errors) == 0:
        return None, source
    if len(q_star) != joints.position.shape[1]:
        raise BagError(f'the goal configuration has {len(q_star)} joints, the joint states '
                       f'{joints.position.shape[1]} ({", ".join(joints.names)})')
    return loop_quality(joints.position, q_star, times, errors, tolerance_px), source


#: the latency stages, in the order of the pipeline: (key, label)
STAGES = (('image_left', 'image stamp -> left image received'),
          ('image_right', 'image stamp -> right image received'),
          ('features', 'image stamp -> features received'),
          ('command', 'image stamp -> command received'))


def stage_latencies(run: RunData, phase: ServoPhase) -> dict:
    """Latency (ms) of each stage of :data:`STAGES` over the servo phase, from the header stamps.

    Every stage starts at the instant the image's stamp names (placed on the recorder's clock by
    :func:`capture_log_times`) and ends when the recorder received the message of that stage: the
    images (their stamps and receive times, :attr:`RunData.image_stamps`; absent with ideal
    features), the feature frames, the velocity commands (:attr:`ServoPhase.stamp_latencies_ms`).
    The recorder's receipt stands for publication: each figure includes one transport.
    """
    ref = phase.start_ns
    out = {}
    for key, topic in (('image_left', TOPICS_IMAGES[0]), ('image_right', TOPICS_IMAGES[1])):
        if topic not in run.image_stamps:
            continue
        stamps, logs = run.image_stamps[topic]
        m = (logs >= phase.start_ns) & (logs <= phase.end_ns)
        if m.any():
            captured, _clock = capture_log_times(run, stamps[m], ref)
            out[key] = ((logs[m] - ref).astype(float) - captured) * 1e-6
    captured, _clock = capture_log_times(run, phase.features.stamps, ref)
    out['features'] = ((phase.features.log_times - ref).astype(float) - captured) * 1e-6
    out['command'] = np.asarray(phase.stamp_latencies_ms, float)
    return out
