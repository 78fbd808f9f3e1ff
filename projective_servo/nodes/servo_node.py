"""Node ``servo`` (executable ``servo_node``): non-metric visual servoing (section 6 of the paper).

A thin shell around :class:`projective_servo.servo.ServoController`: messages become arrays, one
control update runs per feature frame, and its output becomes messages.

Subscribes
    ``/projective_model`` (std_msgs/String, the model YAML; reliable, transient local), or the
    ``model_path`` parameter; ``/stereo/features`` (sensor_msgs/PointCloud2, the layout of
    :mod:`projective_servo.features`); ``/joint_states`` (sensor_msgs/JointState, mapped by joint
    *name*); ``~/goal_features`` (a goal in the ``/stereo/features`` format).
Publishes
    ``/joint_velocity_controller/commands`` (std_msgs/Float64MultiArray, in the order of the
    ``joints`` parameter); ``~/status`` (diagnostic_msgs/DiagnosticStatus with key-values state,
    iteration, error_rms_px, error_max_px, condition_number, markers_used, gain, scale,
    latency_ms, stamp_latency_ms, latency_compensated, actuation_delay_ms, commands) after every update;
    ``commands`` counts the commands the node has published (a bag's analysis finds an update's
    command by it: :func:`projective_servo.bag.servoing.servo_phase`); ``~/error``
    (std_msgs/Float64MultiArray, the error stack ``s - s*`` per marker (u_l, v_l, u_r, v_r) the law
    acted on: with the latency compensation, predicted for when the command acts) and
    ``~/measured_error`` (the same stack as the frame's features measured it, before the
    compensation: what the cameras saw; the live-loop figures are taken on it), after each status.
Services
    ``~/capture_goal`` (std_srvs/Trigger): averages the next ``goal_frames`` frames (and the joint
    values at them) into the goal — teaching by showing; ``~/start``, ``~/stop`` (Trigger);
    ``~/pause`` (std_srvs/SetBool: true pauses, false resumes from the measured state).

A ros2_control forward controller holds the last command forever, so the node publishes explicit
zeros whenever it stops, pauses, converges, halts or loses its inputs; a watchdog timer (on the
steady clock, so that it runs on when a simulated clock stops) halts it (and publishes zeros once)
when frames or joint states stop arriving. Input ages are measured on
this node's clock at reception (simulated time with ``use_sim_time``, so that a simulator slowed
down by a loaded machine does not look like a stopped camera), never from header stamps (which may
come from another machine's clock); on simulated time a clock that stops advancing for
``CLOCK_STALL`` s of wall time halts the servo too. With ``acceleration_limits``, a stop, pause,
convergence, stall or singularity halt ramps the command down to zero (the watchdog timer sends
the ramp's steps between frames); a halt on stale or invalid input, lost markers, divergence or a
joint limit, and the node's shutdown, send zero at once. A report between updates (a model or
goal received or refused, a start) publishes no command while the servo moves. While not servoing
it publishes no command (so it does not cancel another controller's motion) unless
``publish_when_idle`` asks for zeros on every frame (for a synchronous simulator that waits for an
answer on the command topic).

Latency compensation (``latency_compensation``): the node keeps the last ``HISTORY_HORIZON`` s of
joint states, indexed by their header stamps, and of its own commands, in a
:class:`~projective_servo.latency.JointPredictor`, and gives the controller the joint values at each
feature frame's stamp (interpolated) and those predicted for when the update's command takes effect
(the actuation delay estimated from the joint states' velocities against the commands sent), which
moves the measured features to that time with the model (:mod:`projective_servo.latency`); a frame
whose stamp the history does not reach is used as measured.

Shutdown (SIGINT, SIGTERM; :func:`~projective_servo.nodes.running.run_node`, whose handlers keep the
context valid until the node is done, unlike rclpy's): the node stops servoing and publishes one zero
command if its last command was not zero (or it was servoing), waits for the subscribers to
acknowledge it, then shuts down. An idle node that published nothing, or zeros last, publishes
nothing more. A second signal ends the process at once.

Latency figures in the status: ``latency_ms`` is the time from the frame's reception (entry of
this node's callback) to the command's publication, on the monotonic clock; ``nan`` for an update
that published no command. ``stamp_latency_ms`` is this node's ROS clock at the publication minus
the frame's header stamp, which includes the transport; it is reported only when the two clocks
evidently agree (the difference is within ``STAMP_AGREEMENT`` s: the same machine's system clock,
or sim time on both sides), else ``nan`` (a simulated-time stamp read on a wall clock, or clocks of
different machines).

The node never subscribes camera intrinsics, a robot description, TF or anything under the simulator's
evaluation-only namespace: the servo is non-metric.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger

from .. import topics
from ..errors import ProjectiveServoError
from ..goal import GoalCapture
from ..latency import HISTORY_HORIZON, JointPredictor
from ..model import ProjectiveModel
from ..robot import robot_name_setting
from ..servo import ServoConfig, ServoController, ServoState
from ..settings import setting
from .conversions import features_from_msg, stamp_to_sec, status_msg
from .parameters import NodeParameters
from .running import run_node

__all__ = ['CONFIG_OVERRIDES', 'NODE_NAME', 'SETTINGS', 'SUBSCRIBED_TOPICS', 'ServoNode',
           'ServoNodeSettings', 'main']

NODE_NAME = topics.SERVO_NODE
#: every topic the node subscribes (the goal topic is private: /servo/goal_features by default)
SUBSCRIBED_TOPICS = (topics.MODEL, topics.FEATURES, topics.JOINT_STATES, topics.SERVO_GOAL_FEATURES)

#: stamp_latency_ms is reported only when |node clock - header stamp| is below this (s): the clocks agree
STAMP_AGREEMENT = 1.0
#: how long the exit waits for the subscribers to acknowledge the final zero command (s)
EXIT_ACK_TIMEOUT = 1.0
#: on simulated time, a running servo halts when the clock has not advanced for this many wall-clock
#: seconds, or input_timeout if longer (the simulator, the source of /clock, stopped: the ages of the
#: inputs, measured on that clock, would never grow)
CLOCK_STALL = 1.0

INF = float('inf')


@dataclass(frozen=True)
class ServoNodeSettings:
    """The node's own settings; the controller's are :class:`~projective_servo.servo.ServoConfig`'s."""

    robot_name: str = robot_name_setting()
    model_path: str = setting('', 'MODEL.yaml to load at start-up; empty = wait for /projective_model',
                              read_only=True)
    goal_frames: int = setting(10, 'frames averaged by ~/capture_goal', range=(1, 10000))
    capture_timeout: float = setting(5.0, '~/capture_goal fails if the frames do not arrive within this (s)',
                                     range=(0.01, 3600.0))
    publish_when_idle: bool = setting(False, 'publish a zero command on every frame while not servoing (for a '
                                      'synchronous simulator); otherwise zeros are published once, when '
                                      'servoing ends')
    watchdog_period: float = setting(0.02, 'period (s) of the timer that halts the servo when inputs go stale',
                                     range=(0.001, 10.0), read_only=True)


#: the settings classes the node's parameters are declared from
SETTINGS = (ServoConfig, ServoNodeSettings)
#: values of config/servo_node.yaml that differ from the declared defaults on purpose, and why
CONFIG_OVERRIDES = {
    'velocity_scale': 'the least overshoot of the default task on the live graph, measured '
                      '(doc/latency_compensation.md); 1 in the Python API, the law as the paper runs it',
    'input_timeout': 'what a loaded 2-core machine does not trip while a stopped camera still halts within it '
                     '(doc/latency_compensation.md)',
}


def _fmt(value: float) -> str:
    return 'nan' if value is None or not math.isfinite(value) else f'{value:.4g}'


class ServoNode(Node):
    """The servo node; see the module docstring for its interface."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.controller = None
        self.parameters = NodeParameters(self, SETTINGS, check=self._check_settings, apply=self._apply_settings)
        config = self.parameters.get(ServoConfig)     # bad start-up parameters: SettingError, no node
        self.settings = self.parameters.get(ServoNodeSettings)
        self.controller = ServoController(config)
        self._joint_positions: dict = {}
        self._joint_velocities: dict = {}
        self._joint_received: dict = {}
        self._features_received = -INF
        self._joints = JointPredictor(HISTORY_HORIZON)      # joint states and commands sent, by time
        self._clock_seen = (-INF, time.monotonic())     # (node clock, monotonic time it was last seen to change)
        self._was_active = False
        self._last_command_nonzero = False
        self._capture: tuple[GoalCapture, Future] | None = None
        self.last_latency = math.nan            # s, frame received -> command published (monotonic)
        self.last_stamp_latency = math.nan      # s, header stamp -> command published (ROS clock)
        self.updates = 0                # control updates (feature frames processed)
        self.published_commands = 0
        self.published_statuses = 0
        self.joint_states_received = 0

        model_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)
        frame_qos = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
        self.create_subscription(String, topics.MODEL, self._on_model, model_qos)
        # /joint_states before the frames: an executor serves ready subscriptions in creation order, so
        # a joint state waiting beside a frame is taken first (the frame's update uses the newest joints)
        self.create_subscription(JointState, topics.JOINT_STATES, self._on_joint_states, 10)
        self.create_subscription(PointCloud2, topics.FEATURES, self._on_features, frame_qos)
        self.create_subscription(PointCloud2, topics.SERVO_GOAL_FEATURES, self._on_goal_features, 1)
        self.command_pub = self.create_publisher(Float64MultiArray, topics.VELOCITY_COMMANDS, 10)
        self.status_pub = self.create_publisher(DiagnosticStatus, topics.STATUS, 10)
        self.error_pub = self.create_publisher(Float64MultiArray, topics.SERVO_ERROR, 10)
        self.measured_error_pub = self.create_publisher(Float64MultiArray, topics.SERVO_MEASURED_ERROR, 10)
        # the capture awaits frames: its own callback group, so that the frames' callbacks can run meanwhile
        self.create_service(Trigger, topics.SERVO_CAPTURE_GOAL, self._on_capture_goal,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self.create_service(Trigger, topics.SERVO_START, self._on_start)
        self.create_service(Trigger, topics.SERVO_STOP, self._on_stop)
        self.create_service(SetBool, topics.SERVO_PAUSE, self._on_pause)
        # on the steady clock: a timer on simulated time would stop with /clock, and the stopped clock go unnoticed
        self.create_timer(self.settings.watchdog_period, self._on_watchdog,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))

        path = self.settings.model_path
        if path:
            try:
                self.controller.set_model(ProjectiveModel.load(path))
                self.get_logger().info(f'model loaded from {path}')
            except ProjectiveServoError as exc:
                self.get_logger().error(f'model_path {path!r} refused, waiting for {topics.MODEL}: {exc}')
        self.get_logger().info(f'servo ready: joints {list(config.joints)}, markers '
                               f'{list(config.markers) if config.markers else "all"}, law {config.law}, '
                               f'jacobian {config.jacobian}, '
                               f'{"adaptive" if config.adaptive_gain else "constant"} gain')

    # -- parameters -------------------------------------------------------------------------
    def _check_settings(self, values: dict) -> None:
        if self.controller is not None:     # the model and goal must fit the new settings
            self.controller.check_config(values[ServoConfig])

    def _apply_settings(self, values: dict, changed: dict) -> None:
        self.settings = values[ServoNodeSettings]
        if ServoConfig in changed:
            self.controller.reconfigure(values[ServoConfig])
        self.get_logger().info(f'settings changed: {sorted(n for names in changed.values() for n in names)}')

    # -- inputs -----------------------------------------------------------------------------
    def _on_model(self, msg: String):
        try:
            model = ProjectiveModel.from_yaml(msg.data)
            self.controller.set_model(model)
        except ProjectiveServoError as exc:
            text = f'{topics.MODEL} refused, keeping the previous model: {exc}'
            self.get_logger().error(text)
            self._emit(self.controller.status(text), level=2, status_only=True)
            return
        self.get_logger().info(f'projective model received: joints {model.joint_names}, markers '
                               f'{model.marker_ids[model.known].tolist()}')
        self._emit(self.controller.status('model received'), status_only=True)    # zeros if it stopped the servo

    def _now(self) -> float:
        """This node's clock (s): simulated time with use_sim_time, else the system clock."""
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_joint_states(self, msg: JointState):
        if len(msg.position) != len(msg.name):
            self.get_logger().error(f'{topics.JOINT_STATES} ignored: {len(msg.name)} names but {len(msg.position)} '
                                    'positions', throttle_duration_sec=5.0)
            return
        now = self._now()
        self.joint_states_received += 1
        for name, value in zip(msg.name, msg.position):
            self._joint_positions[name] = float(value)
            self._joint_received[name] = now
        measured = len(msg.velocity) == len(msg.name)
        for k, name in enumerate(msg.name):
            self._joint_velocities[name] = float(msg.velocity[k]) if measured else math.nan
        q, _ = self._measured()
        if q is not None:       # the history, on the stamps' clock (the images' stamps are on it too)
            stamp = stamp_to_sec(msg.header.stamp)
            velocity = [self._joint_velocities.get(j, math.nan) for j in self.controller.config.joints]
            self._joints.add_joint_state(stamp if stamp > 0 else now, q, velocity)

    def _measured(self):
        """(q in the order of ``joints`` or None, receive time of its oldest entry or -inf)."""
        joints = self.controller.config.joints
        try:
            q = np.array([self._joint_positions[j] for j in joints], dtype=float)
        except KeyError:
            return None, -INF
        return q, min(self._joint_received[j] for j in joints)

    def _on_features(self, msg: PointCloud2):
        received_wall = time.monotonic()
        received = self._now()
        try:
            features = features_from_msg(msg)
        except ProjectiveServoError as exc:
            self.get_logger().error(f'{topics.FEATURES} frame ignored: {exc}', throttle_duration_sec=5.0)
            return
        self._features_received = received
        q, joints_received = self._measured()
        if self._capture is not None:
            self._capture_frame(features, q)
        stamp = stamp_to_sec(msg.header.stamp)
        q_image = self._joints.at_image(stamp) if stamp > 0 else None     # None: no compensation for this frame
        try:
            out = self.controller.step(features, q, received, received, joints_received, q_at_image=q_image,
                                       q_at_effect=self._joints.at_effect(received))
        except Exception as exc:  # noqa: BLE001 - a failed update must halt with zeros, never kill the node
            self.get_logger().error(f'control update failed: {type(exc).__name__}: {exc}', throttle_duration_sec=5.0)
            out = self.controller.fail(f'the control update failed ({type(exc).__name__}: {exc})')
        self.updates += 1
        self._emit(out, received=received_wall, stamp=stamp)

    def _on_goal_features(self, msg: PointCloud2):
        try:
            goal = features_from_msg(msg)
            self.controller.set_goal(goal)
        except ProjectiveServoError as exc:
            self.get_logger().error(f'goal refused: {exc}')
            self._emit(self.controller.status(f'goal refused: {exc}'), level=2, status_only=True)
            return
        self.get_logger().info(f'goal received on ~/goal_features ({int(goal.visible.sum())} markers)')
        self._emit(self.controller.status('goal received'), status_only=True)

    # -- outputs ----------------------------------------------------------------------------
    def _emit(self, out, received: float | None = None, stamp: float | None = None, force: bool = False,
              level: int | None = None, status_only: bool = False):
        """Publish the command (while running or braking, once on leaving that, when forced) and the status.

        ``received`` (monotonic s) and ``stamp`` (header stamp, s) belong to the frame of this update.
        A ``status_only`` output (a report between updates) publishes no command while the servo
        moves: a zero in the middle of the motion would jerk the arm.
        """
        active = out.state == ServoState.RUNNING or out.braking
        published = False
        if ((active and not status_only) or (self._was_active and not active) or force
                or self.settings.publish_when_idle):
            command = out.command if active else np.zeros(len(out.command))
            self._publish_command(command)
            published = True
        if received is not None:        # a frame's update: its latencies (nan if it published nothing)
            self.last_latency = time.monotonic() - received if published else math.nan
            self.last_stamp_latency = math.nan
            if published and stamp is not None and stamp > 0:
                age = self.get_clock().now().nanoseconds * 1e-9 - stamp
                if abs(age) < STAMP_AGREEMENT:
                    self.last_stamp_latency = age
        self._was_active = active
        status = status_msg(self.get_fully_qualified_name(), out.level if level is None else level, out.message, (
            ('state', out.state.value), ('iteration', str(out.iteration)),
            ('error_rms_px', _fmt(out.error_rms_px)), ('error_max_px', _fmt(out.error_max_px)),
            ('condition_number', _fmt(out.condition_number)),
            ('markers_used', ','.join(str(m) for m in out.markers_used)), ('gain', _fmt(out.gain)),
            ('scale', _fmt(out.scale)), ('latency_ms', _fmt(self.last_latency * 1e3)),
            ('stamp_latency_ms', _fmt(self.last_stamp_latency * 1e3)),
            ('latency_compensated', 'true' if out.compensated else 'false'),
            ('actuation_delay_ms', _fmt(self._joints.delay * 1e3)), ('commands', str(self.published_commands))))
        self.status_pub.publish(status)
        self.published_statuses += 1
        if len(out.error):
            self.error_pub.publish(Float64MultiArray(data=out.error.tolist()))
        if len(out.measured_error):
            self.measured_error_pub.publish(Float64MultiArray(data=out.measured_error.tolist()))

    def _publish_command(self, command: np.ndarray):
        self.command_pub.publish(Float64MultiArray(data=[float(v) for v in command]))
        self._joints.add_command(self._now(), command)
        self.published_commands += 1
        self._last_command_nonzero = bool(np.any(command != 0))

    def stop_for_exit(self, ack_timeout: float = EXIT_ACK_TIMEOUT) -> bool:
        """Before shutting down: stop servoing and publish one zero command, unless zeros were the last.

        A forward velocity controller holds the last command forever, so a servo that was running
        (or whose last command was not zero) must leave a zero behind. An idle node that published
        nothing or zeros last publishes nothing (it must not cancel another controller's motion).
        Waits up to ``ack_timeout`` s for the reliable subscribers to acknowledge the zero. Returns
        whether a zero was published.
        """
        if self.controller.state == ServoState.RUNNING:     # zeros at once + status
            self._emit(self.controller.stop('stopped: the node is shutting down', brake=False), force=True)
        elif self._last_command_nonzero:
            self._publish_command(np.zeros(self.controller.config.n_joints))
        else:
            return False
        self.get_logger().info('shutting down: zero command published')
        if not self.command_pub.wait_for_all_acked(Duration(seconds=ack_timeout)):
            self.get_logger().warning(f'shutting down: the zero command was not acknowledged within {ack_timeout} s')
        self.status_pub.wait_for_all_acked(Duration(seconds=0.2 * ack_timeout))     # its status, if any
        return True

    def before_shutdown(self) -> None:
        """run_node's hook, the context still valid: :meth:`stop_for_exit`."""
        self.stop_for_exit()

    def _on_watchdog(self):
        now = self._now()
        _, joints_received = self._measured()
        out = self.controller.check_inputs(now, self._features_received, joints_received)
        if out is None:
            out = self._check_clock(now)
        if out is not None:
            self.get_logger().error(out.message)
            self._emit(out, force=True)
        braking = self.controller.brake(now)        # the ramp to rest after a gentle stop, between frames
        if braking is not None:
            self._emit(braking)
        if self._capture is not None:
            capture, future = self._capture
            reason = capture.expired(time.monotonic())
            if reason is not None and not future.done():
                self._capture = None
                future.set_result((False, f'capture_goal: {reason} (capture_timeout '
                                          f'{self.settings.capture_timeout} s)'))

    def _check_clock(self, now: float):
        """On simulated time: a halt output if the clock stopped advancing while servoing, else None."""
        wall = time.monotonic()
        if now != self._clock_seen[0]:
            self._clock_seen = (now, wall)
            return None
        stalled = wall - self._clock_seen[1]
        limit = max(CLOCK_STALL, self.controller.config.input_timeout)
        if self.controller.state != ServoState.RUNNING or not self.get_clock().ros_time_is_active \
                or stalled <= limit:
            return None
        return self.controller.halt_stale(f'the clock (/clock, simulated time) has not advanced for {stalled:.2f} s '
                                          f'of wall time')

    # -- services ---------------------------------------------------------------------------
    def _capture_frame(self, features, q):
        capture, future = self._capture
        if capture.add(features, q):
            self._capture = None
            future.set_result(capture.apply(self.controller))

    async def _on_capture_goal(self, request, response):
        if self.controller.state == ServoState.RUNNING:
            response.success, response.message = False, 'capture_goal: servoing; stop or pause first'
            return response
        if self._capture is not None:
            response.success, response.message = False, 'capture_goal: a capture is already in progress'
            return response
        future = Future()
        self._capture = (GoalCapture(self.settings.goal_frames,
                                     time.monotonic() + self.settings.capture_timeout), future)
        success, message = await future
        response.success, response.message = bool(success), message
        self._log(success, message)
        self._emit(self.controller.status(message), status_only=True)
        return response

    def _log(self, ok: bool, message: str):
        # one call site per severity: rclpy refuses a severity change at a call site
        if ok:
            self.get_logger().info(message)
        else:
            self.get_logger().error(message)

    def _on_start(self, request, response):
        q, _ = self._measured()
        ok, message = self.controller.start(q, self._now())
        response.success, response.message = ok, message
        self._log(ok, message)
        self._emit(self.controller.status(message), status_only=True)
        return response

    def _on_stop(self, request, response):
        out = self.controller.stop(now=self._now())       # with acceleration limits: the ramp to rest
        response.success, response.message = True, out.message
        self.get_logger().info(out.message)
        self._emit(out, force=True)
        return response

    def _on_pause(self, request, response):
        applied, out = self.controller.pause(bool(request.data), now=self._now())
        response.success, response.message = applied, out.message
        self._emit(out, force=True)
        return response


def main(args=None) -> int:
    return run_node(ServoNode, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
