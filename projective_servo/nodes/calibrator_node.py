"""Node ``calibrator`` (executable ``calibrator_node``): the acquisition phase (section 6, Fig. 3).

A thin shell around :class:`projective_servo.calibration.acquisition.Acquisition` (the sequencing)
and :func:`projective_servo.calibration.calibrate` (the estimation).

Services
    ``~/acquire`` (std_srvs/Trigger): moves the arm to the zero reference, then through each joint's
    trial motions (and back), waits at each pose until ``/joint_states`` shows the arm settled,
    averages ``frames_per_pose`` frames of ``/stereo/features``, then estimates the model. Answers
    with success and a one-paragraph summary (views, reprojection RMS, estimated vs encoder angle
    per joint), or success=false and the reason (a joint that did not move, too few markers, ...).
    A request during an acquisition is answered at once with success=false (the service runs in a
    reentrant callback group, so it is never queued behind the running one and never moves the arm).
    Nothing is commanded before the trajectory topic has a subscriber (a command published before the
    controller's subscription matched would be lost); none within ``pose_timeout``: success=false.
    With ``overlap`` each next pose is sent once the arm has settled, to start at a header stamp just
    after the last frame the pose needs; with ``continuous`` each joint is swept in one trajectory
    and its views are taken on the way (:mod:`projective_servo.calibration.sweep`).
Publishes
    ``/joint_trajectory_controller/joint_trajectory`` (trajectory_msgs/JointTrajectory, one point per
    pose); ``/projective_model`` (std_msgs/String holding the model YAML, reliable, transient local:
    the latched convention of the robot-description topic); ``~/status``
    (diagnostic_msgs/DiagnosticStatus, one message per step: key-values state, pose, poses, rms_px).
Subscribes
    ``/joint_states`` (sensor_msgs/JointState, mapped by joint *name*), ``/stereo/features``
    (sensor_msgs/PointCloud2, the layout of :mod:`projective_servo.features`).

The model is written to ``model_path`` (atomically) and loaded from there at start-up (an
unreadable or invalid file, or a directory, is logged and the node runs without a model). A failed
acquisition keeps the previous model published and on disk and writes the views it measured to
``observations_path``. Joint readings with NaN or inf are skipped. Nothing metric is read: no camera
intrinsics, robot description, TF or simulator ground truth.
"""
from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from .. import topics
from ..calibration import MIN_MARKERS, calibrate, default_amplitudes, trial_poses
from ..calibration.acquisition import Acquisition, AcquisitionSettings
from ..calibration.sweep import SweepAcquisition
from ..calibration.trials import TrialPlan
from ..errors import InputError, ProjectiveServoError
from ..model import ProjectiveModel
from ..robot import (
    RobotProfile,
    acceleration_limits_setting,
    joint_types_setting,
    joints_setting,
    position_limit_setting,
    robot_name_setting,
    trial_move_duration,
    velocity_limits_setting,
)
from ..settings import default_of, setting
from .conversions import features_from_msg, sec_to_stamp, stamp_to_sec, status_msg
from .graph import listened_to
from .parameters import NodeParameters
from .running import run_node

# the imports above are alike in shape to sim_bridge/sim_node.py's (`duplicates` pairs them): nothing repeated
__all__ = ['CONFIG_OVERRIDES', 'NODE_NAME', 'SETTINGS', 'CalibratorNode',
           'CalibratorSettings', 'main']

NODE_NAME = topics.CALIBRATOR_NODE


def _acquisition(name):
    return default_of(AcquisitionSettings, name)


@dataclass(frozen=True)
class CalibratorSettings:
    """The calibrator's settings (each one ROS parameter; see projective_servo.settings); the pose
    settling defaults are :class:`~projective_servo.calibration.acquisition.AcquisitionSettings`'."""

    # what the calibrator knows of the arm: the robot profile's (projective_servo.robot, config/robots/)
    robot_name: str = robot_name_setting()
    joints: tuple = joints_setting()
    joint_types: tuple = joint_types_setting()
    velocity_limits: tuple | None = velocity_limits_setting()
    acceleration_limits: tuple | None = acceleration_limits_setting()
    position_lower: tuple | None = position_limit_setting('lower')
    position_upper: tuple | None = position_limit_setting('upper')
    zero_reference: tuple = setting((), 'the zero reference q0 (rad or m, one per joint); [] = where the arm is at '
                                    '~/acquire', kind='float[]')
    amplitudes: tuple = setting((), "largest trial motion per joint (rad or m; the robot profile's); [] = the "
                                "paper's 30, 20, 30, 40, 60, 60 deg (30 deg beyond, 0.1 m for prismatic joints)",
                                kind='float[]')
    adaptive_amplitudes: bool = setting(True, 'grow each trial motion up to its amplitude while every marker stays '
                                        'in both images (projective_servo.calibration.trials); false = visit the '
                                        'amplitudes as given')
    image_size: tuple = setting((), 'width and height of the images (px), for border_margin_px; [] = unknown: a '
                                'trial motion stops growing only when a marker is lost', kind='int[]',
                                range=(1, 100000))
    border_margin_px: float = setting(10.0, 'a marker closer than this to the image border stops a trial motion '
                                      'from growing (with image_size)', range=(0.0, 10000.0))
    fractions: tuple = setting((1.0,), "multiples of the amplitude visited per joint: [1.0] = the paper's protocol, "
                               'e.g. [-1.0, -0.5, 0.5, 1.0] = the multi-angle protocol')
    return_to_zero: bool = setting(True, 'go back to the zero reference (and measure it) after each joint; stop and '
                                   'go leaves a return out when the frames averaged at the zero reference so far '
                                   'give it within mean_error_px (calibration.acquisition)')
    overlap: bool = setting(True, 'ask for the next pose as soon as the arm has settled, to start (the header '
                            'stamp) just after the exposure of the last frame the pose needs, instead of when that '
                            "frame arrives (needs a trajectory controller that honours the header's start time; a "
                            'frame exposed while the arm was not still is never used)')
    continuous: bool = setting(False, 'sweep each joint smoothly and take its views from the frames on the way '
                               '(projective_servo.calibration.sweep; needs the profile\'s acceleration_limits and '
                               'cameras that expose both images together); false = stop and go at each trial pose')
    sweep_views_per_side: int = setting(8, 'continuous: views kept per joint and side, evenly spaced up to the '
                                        'largest motion in view', range=(1, 1000))
    sweep_speed: float = setting(1.0, 'continuous: fraction of the velocity_limits the sweep runs at',
                                 range=(0.01, 1.0))
    frames_per_pose: int = setting(_acquisition('frames_per_pose'), 'feature frames averaged per pose once the arm '
                                   'has settled', range=(1, 1000))
    mean_error_px: float = setting(_acquisition('mean_error_px'), 'fewer frames are averaged at a pose when the '
                                   'frame-to-frame noise measured at the poses before gives a mean within this '
                                   '(px, one standard error); 0 = always frames_per_pose', range=(0.0, 100.0))
    position_tol: float = setting(_acquisition('position_tol'), 'settled: every joint within this of its target '
                                  '(rad or m) ...', range=(1e-9, 1.0))
    velocity_tol: float = setting(_acquisition('velocity_tol'), '... and slower than this (rad/s or m/s, where '
                                  '/joint_states has velocities) ...', range=(1e-9, 10.0))
    settle_samples: int = setting(_acquisition('settle_samples'), '... in this many consecutive joint states',
                                  range=(1, 10000))
    move_duration: float | None = setting(None, 'time_from_start of each trial motion (s); 0 = timed from its '
                                          'distance and the velocity_limits and acceleration_limits',
                                          kind='float', range=(0.01, 600.0))
    pose_timeout: float = setting(_acquisition('pose_timeout'), 'a pose not measured within this (s, wall clock) '
                                  'fails the acquisition', range=(0.1, 3600.0))
    model_path: str = setting('', 'MODEL.yaml written after each successful acquisition and loaded at start-up; '
                              'empty = none', read_only=True)
    observations_path: str = setting('', 'OBS.json of the last acquisition (written even if the estimation fails); '
                                     'empty = none')

    def __post_init__(self):
        n = len(self.joints)
        if n == 0:
            raise InputError('joints: at least one joint is needed')
        self.profile()      # joints, types, limits and amplitudes checked together, naming the profile
        for key in ('zero_reference', 'fractions'):
            v = getattr(self, key)
            if not np.isfinite(v).all():
                raise InputError(f'{key}: expected a list of finite numbers, got {list(v)}')
        if self.zero_reference and len(self.zero_reference) != n:
            raise InputError(f'zero_reference: expected {n} values (one per joint) or an empty list, '
                             f'got {list(self.zero_reference)}')
        if self.amplitudes and len(self.amplitudes) != n:
            raise InputError(f'amplitudes: expected {n} values (one per joint) or an empty list, '
                             f'got {list(self.amplitudes)}')
        if not self.fractions or any(f == 0 for f in self.fractions):
            raise InputError(f'fractions: expected non-zero values, got {list(self.fractions)}')
        if self.image_size and len(self.image_size) != 2:
            raise InputError(f'image_size: expected [width, height] or [], got {list(self.image_size)}')

    def profile(self) -> RobotProfile:
        """The robot profile these settings hold (RobotProfileError naming it and the field)."""
        return RobotProfile(name=self.robot_name or 'unnamed', joints=self.joints, joint_types=self.joint_types,
                            velocity_limits=self.velocity_limits, acceleration_limits=self.acceleration_limits,
                            position_limits_lower=self.position_lower, position_limits_upper=self.position_upper,
                            amplitudes=self.amplitudes)

    @property
    def kinds(self) -> list:
        """The joint types, all revolute unless given."""
        return list(self.joint_types) or ['revolute'] * len(self.joints)


#: the settings classes the node's parameters are declared from
SETTINGS = (CalibratorSettings,)
#: values of config/calibrator_node.yaml that differ from the declared defaults on purpose, and why
CONFIG_OVERRIDES = {
    'fractions': 'the multi-angle protocol',
}


class CalibratorNode(Node):
    """The calibrator node; see the module docstring for its interface."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.parameters = NodeParameters(self, SETTINGS, apply=self._apply_settings)
        self.settings = self.parameters.get(CalibratorSettings)     # bad start-up parameters: no node
        self._positions: dict = {}
        self._velocities: dict = {}
        self._acq: Acquisition | None = None
        self._future: Future | None = None
        self._worker: threading.Thread | None = None
        self._worker_result = None
        self._sent_serial = 0
        self.model: ProjectiveModel | None = None
        self.acquisitions = 0

        model_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.model_pub = self.create_publisher(String, topics.MODEL, model_qos)
        self.trajectory_pub = self.create_publisher(JointTrajectory, topics.TRAJECTORY, 10)
        self.status_pub = self.create_publisher(DiagnosticStatus, topics.STATUS, 10)
        self.create_subscription(JointState, topics.JOINT_STATES, self._on_joint_states, 50)
        self.create_subscription(PointCloud2, topics.FEATURES, self._on_features,
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        # reentrant: a second request is answered (refused) while the first awaits its acquisition,
        # instead of being queued behind it and starting another one when it ends
        self._busy = False
        self.create_service(Trigger, topics.CALIBRATOR_ACQUIRE, self._on_acquire,
                            callback_group=ReentrantCallbackGroup())
        self.create_timer(0.05, self._on_timer)
        self._load_model(self.settings.model_path)
        self.get_logger().info(f'calibrator ready: joints {self._joint_names()}')

    def _load_model(self, path: str) -> None:
        """Load and publish ``model_path`` at start-up; anything wrong with it is logged, not fatal."""
        if not path:
            return
        where = Path(path)
        if where.is_dir():
            self.get_logger().error(f'model_path {path!r} is a directory: no model loaded, and a calibrated '
                                    'model cannot be written there (set model_path to a file name)')
        elif not where.exists():
            self.get_logger().info(f'model_path {path!r} does not exist yet: the first acquisition writes it')
        else:
            try:
                self.model = ProjectiveModel.load(path)
                self.model_pub.publish(String(data=self.model.to_yaml()))
                self.get_logger().info(f'model loaded from {path} and published on {topics.MODEL}')
            except ProjectiveServoError as exc:
                self.get_logger().error(f'model_path {path!r} not loaded, running without a model: {exc}')

    # -- parameters -------------------------------------------------------------------------
    def _joint_names(self):
        return list(self.settings.joints)

    def _apply_settings(self, values: dict, changed: dict) -> None:
        self.settings = values[CalibratorSettings]      # read by the next acquisition

    def _kinds(self):
        return self.settings.kinds

    # -- inputs -----------------------------------------------------------------------------
    def _on_joint_states(self, msg: JointState):
        if len(msg.position) != len(msg.name):
            self.get_logger().error(f'{topics.JOINT_STATES} ignored: {len(msg.name)} names, {len(msg.position)} '
                                    'positions', throttle_duration_sec=5.0)
            return
        bad = [n for n, p in zip(msg.name, msg.position) if not np.isfinite(p)]
        if bad:   # one invalid reading must not enter a pose's average: skip the message
            self.get_logger().warning(f'{topics.JOINT_STATES} skipped: non-finite position of {bad}',
                                      throttle_duration_sec=5.0)
            return
        for i, name in enumerate(msg.name):
            self._positions[name] = float(msg.position[i])
            if len(msg.velocity) == len(msg.name):
                self._velocities[name] = float(msg.velocity[i])
            else:
                self._velocities.pop(name, None)
        acq = self._acq
        if acq is not None and not acq.done:
            q, v = self._measured()
            if q is not None:
                before = (acq.index, acq.phase)
                acq.on_joint_state(q, v, stamp_to_sec(msg.header.stamp), time.monotonic())
                if (acq.index, acq.phase) != before:
                    self._status(acq.progress())
                self._send_next(acq)        # a sweep's next step starts on a joint reading

    def _measured(self):
        names = self._joint_names()
        try:
            q = np.array([self._positions[n] for n in names])
        except KeyError:
            return None, None
        v = np.array([self._velocities[n] for n in names]) if all(n in self._velocities for n in names) else None
        return q, v

    def _on_features(self, msg: PointCloud2):
        acq = self._acq
        if acq is None or acq.done:
            return
        try:
            features = features_from_msg(msg)
        except ProjectiveServoError as exc:
            self.get_logger().error(f'{topics.FEATURES} frame ignored: {exc}', throttle_duration_sec=5.0)
            return
        before = acq.index
        acq.on_features(features, stamp_to_sec(msg.header.stamp), time.monotonic())
        if acq.index != before:
            self.get_logger().info(f'step {before + 1}/{acq.step_count} measured '
                                   f'({acq.frames_used[-1] if acq.frames_used else 0} frame(s) at the last rest)')
            self._status(acq.progress())
        self._send_next(acq)            # at once, not at the next timer tick (a sweep reverses on a frame)

    def _send_next(self, acq) -> None:
        """Command the acquisition's pose (or the sweep's trajectory) if it asks for a new one."""
        if acq.command_serial != self._sent_serial and not acq.done:
            points = acq.trajectory()
            if points is None:
                start = getattr(acq, 'start_stamp', None)
                self._send(acq.command, start, acq.start_from if start is not None else None)
                target = acq.command
            else:
                self._send_points(points)
                target = points[-1][1]
            self._sent_serial = acq.command_serial
            self.get_logger().info(f'{acq.progress()}: target {np.round(target, 4).tolist()}')

    # -- the acquisition --------------------------------------------------------------------
    async def _wait_for(self, value, timeout: float):
        """``value()`` once it is true (polled every 0.05 s on the node's executor), else its last value
        after ``timeout`` s: the joint readings of every joint, a subscriber of the trajectory topic."""
        future = Future()
        deadline = time.monotonic() + timeout

        def poll():
            result = value()
            if (result is not None and result is not False or time.monotonic() > deadline) and not future.done():
                future.set_result(result)
        poll()
        if future.done():
            return future.result()
        timer = self.create_timer(0.05, poll)
        try:
            return await future
        finally:
            self.destroy_timer(timer)

    async def _on_acquire(self, request, response):
        if self._busy:
            response.success = False
            response.message = 'acquire: an acquisition is already running; try again when it ends'
            self.get_logger().warning(response.message)
            return response
        self._busy = True
        try:
            return await self._acquire(response)
        finally:
            self._busy = False

    async def _acquire(self, response):
        names = self._joint_names()
        q_now, _ = self._measured()
        st = self.settings
        q0 = list(st.zero_reference)
        if not q0:
            if q_now is None:   # just started (discovery): wait for a reading rather than fail at once
                q_now = await self._wait_for(lambda: self._measured()[0], st.pose_timeout)
            if q_now is None:
                response.success = False
                response.message = f'acquire: no {topics.JOINT_STATES} for {names} yet (needed for the zero reference)'
                self.get_logger().error(response.message)
                return response
            q0 = q_now.tolist()
        kinds = self._kinds()
        amp = list(st.amplitudes) or default_amplitudes(kinds).tolist()
        # the profile's position limits: a trial motion beyond one is clamped to it rather than waited for
        profile = st.profile()
        lower = profile.position_limits_lower or [-np.inf] * len(names)
        upper = profile.position_limits_upper or [np.inf] * len(names)
        plan = None
        if st.adaptive_amplitudes:
            plan = TrialPlan(q0, kinds, amp, list(st.fractions), st.return_to_zero,
                             image_size=st.image_size or None, margin_px=st.border_margin_px,
                             min_markers=MIN_MARKERS, lower=lower, upper=upper)
            poses = plan.poses
        else:
            poses = np.clip(trial_poses(q0, kinds, amp, list(st.fractions), st.return_to_zero), lower, upper)
        sweep = None
        if st.continuous:
            try:
                sweep = SweepAcquisition(
                    list(zip(names, kinds)), q0, amp, lower, upper, profile.velocity_limits or [np.inf],
                    profile.acceleration_limits or [np.inf], self._rest_settings(st, 2.0), time.monotonic(),
                    image_size=st.image_size or None, margin_px=st.border_margin_px, min_markers=MIN_MARKERS,
                    views_per_side=st.sweep_views_per_side, return_to_zero=st.return_to_zero,
                    sweep_speed=st.sweep_speed)
            except InputError as exc:
                response.success = False
                response.message = f'acquire: {exc}; the arm was not moved'
                self.get_logger().error(response.message)
                return response
        # a command published before the controller matched would be lost (a recorder alone does not count)
        if not await self._wait_for(lambda: listened_to(self, self.trajectory_pub), st.pose_timeout):
            response.success = False
            response.message = (f'acquire: no subscriber of {topics.TRAJECTORY} other than a bag recorder has '
                                f'matched (is the joint trajectory controller running?); the arm was not moved')
            self.get_logger().error(response.message)
            return response
        longest = max(self._move_duration(np.asarray(q0), p) for p in poses)
        self._future = Future()
        if sweep is not None:
            self._acq = sweep
        else:
            self._acq = Acquisition(list(zip(names, kinds)), q0, poses, self._rest_settings(st, longest),
                                    time.monotonic(), plan=plan)
        self._sent_serial = 0
        self._warned = 0
        what = (f'{self._acq.step_count} steps (continuous: each joint swept)' if sweep is not None
                else f'{len(poses)} poses')
        self.get_logger().info(f'acquisition started: {what}, zero reference {np.round(q0, 4).tolist()}')
        self._status('acquisition started')
        try:
            success, message = await self._future
        finally:
            self._future = None
        response.success, response.message = bool(success), message
        if success:
            self.get_logger().info(message)
        else:
            self.get_logger().error(message)
        return response

    @staticmethod
    def _rest_settings(st, longest: float) -> AcquisitionSettings:
        """How a view at rest is measured; ``longest`` s: the longest motion to one."""
        return AcquisitionSettings(
            frames_per_pose=st.frames_per_pose, mean_error_px=st.mean_error_px, position_tol=st.position_tol,
            velocity_tol=st.velocity_tol, settle_samples=st.settle_samples, pose_timeout=st.pose_timeout,
            overlap=st.overlap,
            # an arm still for settle_samples readings this long after the command is measured where it
            # stopped (held at a joint limit, say): the encoders, not the targets, are the measurement
            blocked_after=longest + 1.0)

    def _send_points(self, points) -> None:
        """Publish a whole trajectory: ``[(time_from_start, positions, velocities)]`` (the sweep's)."""
        traj = JointTrajectory()
        traj.joint_names = self._joint_names()
        for t, q, v in points:
            point = JointTrajectoryPoint()
            point.positions = [float(x) for x in q]
            point.velocities = [float(x) for x in v]
            point.time_from_start = Duration(sec=int(t), nanosec=round((t - int(t)) * 1e9))
            traj.points.append(point)
        self.trajectory_pub.publish(traj)

    def _send(self, target, start: float | None = None, q_from=None):
        """One point to ``target``, timed from ``q_from`` (default: where the arm is); from the stamp ``start``
        on (the stamps' clock: the joint states' and the images'), default now."""
        traj = JointTrajectory()
        traj.joint_names = self._joint_names()
        if start is not None:
            traj.header.stamp = sec_to_stamp(start)
        point = JointTrajectoryPoint()
        point.positions = [float(x) for x in target]
        point.velocities = [0.0] * len(target)
        q_now = q_from if q_from is not None else self._measured()[0]
        d = self._move_duration(q_now, np.asarray(target, dtype=float))
        point.time_from_start = Duration(sec=int(d), nanosec=round((d - int(d)) * 1e9))
        traj.points = [point]
        self.trajectory_pub.publish(traj)

    def _move_duration(self, q_from, q_to) -> float:
        """time_from_start of a trial motion: the setting, or from the distance and the profile's limits."""
        st = self.settings
        if st.move_duration is not None:
            return st.move_duration
        if q_from is None:
            return 2.0
        return trial_move_duration(np.asarray(q_to) - np.asarray(q_from), st.velocity_limits,
                                   st.acceleration_limits)

    def _on_timer(self):
        acq = self._acq
        if acq is None or self._future is None:
            return
        if not acq.done:
            acq.tick(time.monotonic())
            while len(acq.warnings) > self._warned:
                self.get_logger().warning(acq.warnings[self._warned])
                self._warned += 1
            self._send_next(acq)
            return
        if self._worker is None:
            try:
                obs = acq.observations()
            except ProjectiveServoError as exc:
                self._send(acq.zero_reference)          # leave the arm at the zero reference
                try:
                    partial = acq.measured()
                except ProjectiveServoError:
                    partial = None
                kept = self._save_observations(partial)
                self._finish(False, f'acquisition failed (arm sent back to the zero reference, previous model '
                                    f'kept{kept}): {exc}')
                return
            self._save_observations(obs)
            self._status('estimating the model')

            def work():
                try:
                    result = calibrate(obs, rng=np.random.default_rng(0), log=self.get_logger().info)
                    self._worker_result = (True, result)
                except ProjectiveServoError as exc:
                    self._worker_result = (False, str(exc))
                except Exception as exc:  # noqa: BLE001 - the node must answer, not die
                    self._worker_result = (False, f'{type(exc).__name__}: {exc}')

            self._worker_result = None
            self._worker = threading.Thread(target=work, name='calibrate', daemon=True)
            self._worker.start()
            return
        if self._worker.is_alive():
            return
        self._worker = None
        ok, result = self._worker_result
        if not ok:
            self._finish(False, f'calibration failed, previous model kept: {result}')
            return
        model = result.model            # marker_ids: the tracker's, through the observations
        # which frames made each view (an analysis of the bag rebuilds the same views: bag.extract)
        model.quality['view_stamps'] = [list(s) for s in acq.view_stamps]
        used = ''
        amplitudes = acq.amplitudes_used()
        if amplitudes is not None:
            neg, pos = amplitudes
            model.quality['trial_amplitudes_negative'] = neg.tolist()
            model.quality['trial_amplitudes_positive'] = pos.tolist()
            used = (f' Trial motions used (per joint, -/+): '
                    f'{[f"{a:.3g}/{b:.3g}" for a, b in zip(neg, pos)]}.')
        path = self.settings.model_path
        if path:
            try:
                model.save(path)
            except OSError as exc:
                self._finish(False, f'model not written to {path} ({exc}); previous model kept')
                return
        self.model = model
        self.model_pub.publish(String(data=model.to_yaml()))
        self.acquisitions += 1
        if acq.returns_left_out:     # stop and go only (calibration.acquisition, step 4)
            used += (f' {acq.returns_left_out} return(s) to the zero reference left out (its frames so far gave '
                     f'it within mean_error_px).')
        short = f' {len(acq.warnings)} warning(s) (see the log).' if acq.warnings else ''
        self._finish(True, model.summary() + used + short)

    def _save_observations(self, obs) -> str:
        """Write ``obs`` to ``observations_path`` (if set and there are views); says where, for messages."""
        path = self.settings.observations_path
        if not path or obs is None:
            return ''
        try:
            obs.save(path)
        except OSError as exc:
            self.get_logger().error(f'observations not written to {path}: {exc}')
            return ''
        return f'; the {obs.n_views} view(s) measured are in {path}'

    def _finish(self, ok: bool, message: str):
        self._status(message, level=0 if ok else 2, state='done' if ok else 'failed')
        acq, self._acq = self._acq, None
        if self._future is not None and not self._future.done():
            self._future.set_result((ok, message))
        del acq

    def _status(self, message: str, level: int = 0, state: str | None = None):
        acq = self._acq
        values = [('state', state or (acq.phase if acq is not None else 'idle'))]
        if acq is not None:
            values += [('pose', str(min(acq.index + 1, acq.step_count))), ('poses', str(acq.step_count))]
        if self.model is not None:
            values.append(('rms_px', f'{self.model.quality.get("rms_px", float("nan")):.4g}'))
        self.status_pub.publish(status_msg(self.get_fully_qualified_name(), level, message, values))


def main(args=None) -> int:
    return run_node(CalibratorNode, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
