"""A recorded run as arrays: feature frames, joint states, commands, models, servo figures.

This is the layer that offline analysis (``projective-servo analyze``) and offline calibration
(``projective-servo calibrate --bag``) share. It reads a bag with :class:`.reader.BagReader`
(rosbags' decoder) and returns plain numpy arrays and dataclasses; nothing here imports ROS.

Times: ``stamp`` is a message's header stamp in seconds (simulated time when the simulator runs
the clock); ``log_time`` is when the recorder received it, in ns (wall clock). Unstamped topics
(commands, model) only have a log time; :meth:`RunData.stamp_of_log_time` maps a log time onto the
stamp axis through the joint states, which carry both, and :func:`capture_log_times` maps stamps
onto the log-time axis (through ``/clock`` when it was recorded).

The two phases of the paper are found from what the nodes published, never from their internals
(the servoing's figures are in :mod:`.servoing`):

* acquisition (section 6, Fig. 3): the calibrator's trial motions on
  ``/joint_trajectory_controller/joint_trajectory`` up to the model it then publishes on
  ``/projective_model``; the model's ``quality.view_stamps`` name the frames the calibrator
  averaged into each view it kept, so the same views are rebuilt (the joints: the mean of the
  still stretch around them); a model without them (written before they were recorded) gives one
  view per stretch in which the joint readings stand still, the mean of the frames stamped inside it
  (:func:`acquisition_observations`);
* servoing: the stretch in which velocity commands are published (:func:`.servoing.servo_phase`).
"""
from __future__ import annotations

import logging
import struct
from dataclasses import dataclass, field

import numpy as np

from .. import topics
from ..calibration.problem import MIN_MARKERS
from ..errors import BagError, InputError, ProjectiveServoError
from ..features import StereoFeatures, unpack_points
from .reader import BagInfo, BagReader, DecodedMessage

_log = logging.getLogger('projective_servo.bag')

__all__ = [
    'IMAGE_TOPICS',
    'TOPICS',
    'ClockTrack',
    'CommandTrack',
    'FeatureTrack',
    'JointTrack',
    'RunData',
    'acquisition_observations',
    'acquisition_window',
    'header_stamp_of_cdr',
    'load_run',
    'observations_from_bag',
    'stationary_segments',
]

#: default topic names of the suite
TOPICS = {
    'features': topics.FEATURES,
    'joints': topics.JOINT_STATES,
    'velocity': topics.VELOCITY_COMMANDS,
    'trajectory': topics.TRAJECTORY,
    'model': topics.MODEL,
    'servo_error': topics.private(topics.SERVO_NODE, topics.SERVO_ERROR),
    'servo_measured_error': topics.private(topics.SERVO_NODE, topics.SERVO_MEASURED_ERROR),
    'servo_status': topics.private(topics.SERVO_NODE, topics.STATUS),
    'servo_goal': topics.private(topics.SERVO_NODE, topics.SERVO_GOAL_FEATURES),
    'calibrator_status': topics.private(topics.CALIBRATOR_NODE, topics.STATUS),
    'clock': topics.CLOCK,
}

#: the camera images, of which only the header stamps are read
IMAGE_TOPICS = (topics.LEFT_IMAGE, topics.RIGHT_IMAGE)


def _stamp(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


@dataclass
class FeatureTrack:
    """Every ``/stereo/features`` frame, aligned on one marker order.

    Attributes
    ----------
    stamps : ndarray (F,)  header stamps, s
    log_times : ndarray (F,) int  receive times, ns
    ids : ndarray (N,)  marker ids (sorted union over all frames)
    left, right : ndarray (F, N, 2)  pixels; NaN where a marker is not seen
    """

    stamps: np.ndarray
    log_times: np.ndarray
    ids: np.ndarray
    left: np.ndarray
    right: np.ndarray

    def __len__(self):
        return len(self.stamps)

    def frame(self, k: int) -> StereoFeatures:
        return StereoFeatures(float(self.stamps[k]), self.ids, self.left[k], self.right[k])

    def window(self, mask) -> FeatureTrack:
        return FeatureTrack(self.stamps[mask], self.log_times[mask], self.ids, self.left[mask], self.right[mask])


@dataclass
class JointTrack:
    """``/joint_states``, reordered to one joint order.

    Attributes
    ----------
    stamps : ndarray (J,) s;  log_times : ndarray (J,) int ns
    names : list of str, length n
    position, velocity : ndarray (J, n)  (velocity NaN where not published)
    """

    stamps: np.ndarray
    log_times: np.ndarray
    names: list
    position: np.ndarray
    velocity: np.ndarray

    def __len__(self):
        return len(self.stamps)


@dataclass
class CommandTrack:
    """Messages of a command topic: receive times (ns) and values (C, n); ``names`` if known."""

    log_times: np.ndarray
    values: list
    names: list = field(default_factory=list)

    def __len__(self):
        return len(self.log_times)


@dataclass
class ClockTrack:
    """``/clock`` as recorded: receive times (ns) and the clock's values (ns), in receive order."""

    log_times: np.ndarray
    values: np.ndarray

    def __len__(self):
        return len(self.log_times)


@dataclass
class RunData:
    """Everything :func:`load_run` extracted from a bag.

    Attributes
    ----------
    features : FeatureTrack or None
    joints : JointTrack or None
    velocity_commands : CommandTrack   (values: (n,) arrays)
    trajectory_commands : CommandTrack (values: (P, n) arrays of point positions; names set)
    models : list of (log_time ns, model YAML text)
    servo_errors : CommandTrack        (values: error stacks, shape (4 k,), as the servo's law used them)
    status : dict of topic -> list of (log_time ns, level, message, {key: value})
    goal_features : list of (log_time, StereoFeatures)  from ``/servo/goal_features``
    skipped : dict of topic -> why it could not be decoded
    path : the bag directory
    clock : ClockTrack or None         ``/clock`` (the simulator's time), if recorded
    bag : BagInfo                      the bag's state after the read: damaged chunks, missing messages
    image_stamps : dict of image topic -> (stamps s, log_times ns)  the camera images' header stamps and
        receive times (read from the serialized header, the pixels are never decoded)
    servo_measured_errors : CommandTrack  the error stacks as measured, before the latency compensation
        (empty in a bag of a servo that did not publish them)
    """

    features: FeatureTrack | None
    joints: JointTrack | None
    velocity_commands: CommandTrack
    trajectory_commands: CommandTrack
    models: list
    servo_errors: CommandTrack
    status: dict
    goal_features: list
    skipped: dict
    path: object = None
    clock: ClockTrack | None = None
    bag: BagInfo | None = None
    image_stamps: dict = field(default_factory=dict)
    servo_measured_errors: CommandTrack = field(default_factory=lambda: CommandTrack(np.zeros(0, np.int64), []))

    def stamp_of_log_time(self, log_times) -> np.ndarray:
        """Receive times (ns) -> the stamp axis (s), interpolated through the joint states."""
        log_times = np.asarray(log_times, dtype=float)
        if self.joints is None or len(self.joints) < 2:
            return log_times * 1e-9
        lt = self.joints.log_times.astype(float)
        order = np.argsort(lt)
        lt, st = lt[order], self.joints.stamps[order]
        slope = (st[-1] - st[0]) / max(lt[-1] - lt[0], 1.0)
        out = np.interp(log_times, lt, st)
        out = np.where(log_times < lt[0], st[0] + (log_times - lt[0]) * slope, out)
        return np.where(log_times > lt[-1], st[-1] + (log_times - lt[-1]) * slope, out)


def header_stamp_of_cdr(data: bytes) -> float:
    """The header stamp (s) of a serialized message whose first field is a ``std_msgs/Header``.

    CDR: a 4-byte encapsulation header (byte 1: 1 little-endian, 0 big-endian), then the stamp's
    ``int32 sec`` and ``uint32 nanosec``. NaN for bytes too short to hold them.
    """
    if len(data) < 12:
        return float('nan')
    sec, nsec = struct.unpack('<iI' if data[1] & 1 else '>iI', data[4:12])
    return sec + nsec * 1e-9


def _features(messages) -> FeatureTrack | None:
    frames, logs = [], []
    for m in messages:
        msg = m.msg
        try:
            frames.append(unpack_points(msg.fields, msg.point_step, msg.width, msg.height, msg.data,
                                        stamp=_stamp(msg.header), is_bigendian=bool(msg.is_bigendian)))
        except InputError:
            continue  # a malformed frame is skipped, as the nodes skip it
        logs.append(m.log_time)
    if not frames:
        return None
    ids = np.unique(np.concatenate([f.ids for f in frames]))
    sel = [f.select(ids) for f in frames]
    return FeatureTrack(np.array([f.stamp for f in frames]), np.array(logs, dtype=np.int64), ids,
                        np.stack([f.left for f in sel]), np.stack([f.right for f in sel]))


def _joints(messages, names=None) -> JointTrack | None:
    rows = []
    for m in messages:
        msg = m.msg
        rows.append((_stamp(msg.header), m.log_time, list(msg.name), np.asarray(msg.position, float),
                     np.asarray(msg.velocity, float)))
    if not rows:
        return None
    names = list(names) if names else rows[0][2]
    pos = np.full((len(rows), len(names)), np.nan)
    vel = np.full((len(rows), len(names)), np.nan)
    for k, (_s, _l, nm, p, v) in enumerate(rows):
        index = {n: i for i, n in enumerate(nm)}  # joint states are mapped by name, never by position
        for j, name in enumerate(names):
            i = index.get(name)
            if i is None:
                continue
            if i < len(p):
                pos[k, j] = p[i]
            if i < len(v):
                vel[k, j] = v[i]
    keep = np.isfinite(pos).all(axis=1)
    return JointTrack(np.array([r[0] for r in rows])[keep], np.array([r[1] for r in rows], np.int64)[keep],
                      names, pos[keep], vel[keep])


def load_run(path, topics: dict | None = None) -> RunData:
    """Read the run's topics from a bag (directory or ``.mcap``) into arrays.

    Topics that are absent are left empty; topics whose type cannot be decoded are listed in
    ``skipped`` (the rest is extracted); damaged chunks are skipped and, with what a cut bag lacks,
    described in ``bag`` (:class:`.reader.BagInfo`). ``topics`` overrides entries of :data:`TOPICS`.

    Raises
    ------
    BagError
        Not a bag, an empty file, no messages at all.
    """
    names = dict(TOPICS, **(topics or {}))
    reader = BagReader(path)
    if reader.info.message_count == 0:
        why = '; '.join(reader.info.problems)
        raise BagError(f'{reader.info.path} holds no ' + (f'readable messages: {why}' if why else 'messages'))
    skipped = reader.skipped_topics()
    # one pass over the bag for every topic of interest (images are never decoded)
    by_topic: dict[str, list] = {names[k]: [] for k in names}
    present = [t for t in by_topic if t in reader.info.topics]
    image_topics = [t for t in IMAGE_TOPICS if t in reader.info.topics]
    images: dict[str, list] = {t: [] for t in image_topics}
    for raw in reader.raw_messages([t for t in present if reader.decodable(t)] + image_topics):
        if raw.topic in images:  # only the header stamp of an image
            images[raw.topic].append((header_stamp_of_cdr(raw.data), raw.log_time))
            continue
        try:
            msg = reader.decode(raw)
        except BagError as exc:
            _log.warning('bag %s: skipping a message: %s', reader.path, exc)
            continue
        by_topic[raw.topic].append(DecodedMessage(raw.topic, raw.msgtype, raw.log_time, raw.publish_time, msg))
    if reader.info.damage:
        reader.verify()  # damaged chunks met on the way: count exactly what is lost, on every topic
    feats = _features(by_topic[names['features']])
    models = [(m.log_time, m.msg.data) for m in by_topic[names['model']]]
    joint_names = None
    for _t, text in models:
        try:
            from ..model import ProjectiveModel
            joint_names = ProjectiveModel.from_yaml(text).joint_names
            break
        except ProjectiveServoError:  # a malformed model message: the next one may do
            continue
    joints = _joints(by_topic[names['joints']], joint_names)

    def floats(topic):
        msgs = by_topic[topic]
        return CommandTrack(np.array([m.log_time for m in msgs], dtype=np.int64),
                            [np.asarray(m.msg.data, float) for m in msgs])

    vel, errs, measured = floats(names['velocity']), floats(names['servo_error']), floats(names['servo_measured_error'])
    traj_msgs = by_topic[names['trajectory']]
    traj = CommandTrack(np.array([m.log_time for m in traj_msgs], dtype=np.int64),
                        [np.array([np.asarray(p.positions, float) for p in m.msg.points]) for m in traj_msgs],
                        list(traj_msgs[-1].msg.joint_names) if traj_msgs else [])
    status = {names[key]: [(m.log_time, int(m.msg.level), m.msg.message, {kv.key: kv.value for kv in m.msg.values})
                           for m in by_topic[names[key]]]
              for key in ('servo_status', 'calibrator_status')}
    goals = []
    for m in by_topic[names['servo_goal']]:
        msg = m.msg
        try:
            goals.append((m.log_time, unpack_points(msg.fields, msg.point_step, msg.width, msg.height, msg.data,
                                                    stamp=_stamp(msg.header), is_bigendian=bool(msg.is_bigendian))))
        except InputError:
            continue
    clock_msgs = by_topic[names['clock']]
    clock = ClockTrack(np.array([m.log_time for m in clock_msgs], dtype=np.int64),
                       np.array([m.msg.clock.sec * 1_000_000_000 + m.msg.clock.nanosec for m in clock_msgs],
                                dtype=np.int64)) if clock_msgs else None
    image_stamps = {t: (np.array([st for st, _lt in rows], float), np.array([lt for _st, lt in rows], np.int64))
                    for t, rows in images.items() if rows}
    return RunData(feats, joints, vel, traj, models, errs, status, goals, skipped, reader.info.path, clock,
                   reader.info, image_stamps, measured)


def stationary_segments(joints: JointTrack, position_tol: float = 1e-4, velocity_tol: float = 1e-3,
                        min_duration: float = 0.2, min_samples: int = 3) -> list[tuple[int, int]]:
    """Stretches where the joints stand still: index ranges ``[i0, i1)`` into ``joints``.

    A sample belongs to the current stretch while every joint stays within ``position_tol`` of the
    stretch's first sample and (where published) ``|velocity| <= velocity_tol``. Stretches shorter
    than ``min_duration`` seconds (stamps) or ``min_samples`` samples are dropped.
    """
    out = []
    pos, vel, st = joints.position, joints.velocity, joints.stamps
    still = ~(np.abs(np.nan_to_num(vel, nan=0.0)) > velocity_tol).any(axis=1)
    i0 = None
    for i in range(len(pos) + 1):
        ok = i < len(pos) and still[i] and (i0 is None or np.all(np.abs(pos[i] - pos[i0]) <= position_tol))
        if ok and i0 is None:
            i0 = i
        elif not ok:
            if i0 is not None and i - i0 >= min_samples and st[i - 1] - st[i0] >= min_duration:
                out.append((i0, i))
            i0 = i if (i < len(pos) and still[i]) else None
    return out


def _recorded_model(run: RunData, after_ns: int | None = None):
    from ..model import ProjectiveModel
    for log_time, text in run.models:
        if after_ns is not None and log_time < after_ns:
            continue
        try:
            return log_time, ProjectiveModel.from_yaml(text)
        except ProjectiveServoError:  # not a model: look at the next one
            continue
    return None, None


def acquisition_window(run: RunData) -> tuple[int, int]:
    """(start, end) receive times (ns) of the acquisition: first trial motion -> next model.

    Raises
    ------
    BagError
        If the bag has no trial motions (no acquisition phase was recorded).
    """
    if len(run.trajectory_commands) == 0:
        raise BagError(f'{run.path}: no acquisition phase: no trial motions on '
                       f'{TOPICS["trajectory"]} were recorded')
    start = int(run.trajectory_commands.log_times.min())
    model_time, _ = _recorded_model(run, after_ns=start)
    if model_time is None:
        # no model came out (a failed acquisition): up to the first velocity command or the end
        later = run.velocity_commands.log_times[run.velocity_commands.log_times > start]
        end = int(later.min()) if len(later) else int(run.joints.log_times.max()) if run.joints else start
    else:
        end = int(model_time)
    return start, end


def acquisition_observations(run: RunData, model=None, min_frames: int = 1, frames_per_pose: int | None = None,
                             **segment_kw):
    """Rebuild the acquisition's views (section 6): joint readings and mean features of each pose.

    Parameters
    ----------
    run : RunData
    model : ProjectiveModel, optional
        Gives the joint names, types and the zero reference; by default the model the calibrator
        published after the acquisition, else all-revolute joints with the first pose as zero.
    min_frames : int
        Feature frames a pose needs to become a view.
    frames_per_pose : int, optional
        Average only the first so many frames of each pose (as a calibrator that averages a fixed
        number of frames once the arm has settled); default: every frame of the pose.
    **segment_kw
        Passed to :func:`stationary_segments`.

    Returns
    -------
    Observations
        One view per standing-still stretch inside the acquisition window, in time order.

    Raises
    ------
    BagError
        No features or joint states, no acquisition phase, or no pose with features.
    """
    from ..observations import Observations
    if frames_per_pose is not None and (isinstance(frames_per_pose, bool) or int(frames_per_pose) != frames_per_pose
                                        or frames_per_pose < 1):
        raise InputError(f'frames_per_pose must be a whole number >= 1, got {frames_per_pose!r}')
    if run.features is None:
        raise BagError(f'{run.path}: no feature frames on {TOPICS["features"]}: cannot rebuild observations')
    if run.joints is None:
        raise BagError(f'{run.path}: no joint states on {TOPICS["joints"]}: cannot rebuild observations')
    start, end = acquisition_window(run)
    if model is None:
        _t, model = _recorded_model(run, after_ns=start)
    inside_window = (run.joints.log_times >= start) & (run.joints.log_times <= end)
    js = JointTrack(run.joints.stamps[inside_window], run.joints.log_times[inside_window], run.joints.names,
                    run.joints.position[inside_window], run.joints.velocity[inside_window])
    views_q, views_l, views_r = [], [], []
    recorded = _view_stamps(model)
    segments = stationary_segments(js, **(segment_kw if recorded is None else {'min_duration': 0.0,
                                                                               'min_samples': 1, **segment_kw}))
    # the frames the calibrator averaged and the still stretch around them, or each still stretch
    windows = ([(t0, t1, *_stretch_around(js, segments, 0.5 * (t0 + t1))) for t0, t1 in recorded] if recorded
               else [(js.stamps[i0], js.stamps[i1 - 1], i0, i1) for i0, i1 in segments])
    for t0, t1, i0, i1 in windows:
        inside = (run.features.stamps >= t0) & (run.features.stamps <= t1)
        if frames_per_pose is not None:
            inside[np.flatnonzero(inside)[int(frames_per_pose):]] = False
        if inside.sum() < min_frames:
            continue
        with np.errstate(invalid='ignore'), _quiet():
            left = np.nanmean(run.features.left[inside], axis=0)
            right = np.nanmean(run.features.right[inside], axis=0)
        if (np.isfinite(left).all(axis=1) & np.isfinite(right).all(axis=1)).sum() < MIN_MARKERS:
            continue    # a pose the estimation cannot use (the calibrator's trial plan drops it too)
        views_l.append(left)
        views_r.append(right)
        views_q.append(js.position[i0:i1].mean(axis=0))
    if not views_q:
        raise BagError(f'{run.path}: no acquisition phase: the joints never stood still with features '
                       'between the first trial motion and the model')
    q = np.array(views_q)
    if model is not None:
        index = {n: i for i, n in enumerate(js.names)}
        missing = [n for n in model.joint_names if n not in index]
        if missing:
            raise BagError(f'{run.path}: the model names joints {missing} that /joint_states does not publish')
        q = q[:, [index[n] for n in model.joint_names]]
        joints = [(n, k) for n, k in zip(model.joint_names, model.kinds)]
        zero = np.asarray(model.zero_reference, float)
    else:
        joints = [(n, 'revolute') for n in js.names]
        zero = q[0]
    return Observations(joints, zero, q, np.array(views_l), np.array(views_r),
                        marker_ids=np.asarray(run.features.ids, dtype=int))


def _view_stamps(model) -> list | None:
    """The (first, last) frame stamps of each view the calibrator kept (its model's quality), or None."""
    stamps = (model.quality or {}).get('view_stamps') if model is not None else None
    try:
        out = np.asarray(stamps, dtype=float)
    except (TypeError, ValueError):
        return None
    if stamps is None or out.ndim != 2 or out.shape[1] != 2 or not np.isfinite(out).all() or len(out) == 0:
        return None
    return [(float(a), float(b)) for a, b in out]


def _stretch_around(js: JointTrack, segments, t: float) -> tuple[int, int]:
    """The still stretch of ``segments`` holding stamp ``t``, else the joint reading nearest ``t``."""
    for i0, i1 in segments:
        if js.stamps[i0] <= t <= js.stamps[i1 - 1]:
            return i0, i1
    i = int(np.argmin(np.abs(js.stamps - t)))
    return i, i + 1


class _quiet:
    """Silence numpy's 'mean of empty slice' for markers never seen in a pose (NaN is the answer)."""

    def __enter__(self):
        import warnings
        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter('ignore', RuntimeWarning)

    def __exit__(self, *exc):
        return self._ctx.__exit__(*exc)


def observations_from_bag(path, model=None, frames_per_pose: int | None = None, **segment_kw):
    """The acquisition's :class:`~projective_servo.observations.Observations` of a recorded run.

    What ``projective-servo calibrate --bag`` calibrates from: :func:`load_run` then
    :func:`acquisition_observations` (see there for the parameters and errors).
    """
    return acquisition_observations(load_run(path), model=model, frames_per_pose=frames_per_pose, **segment_kw)
