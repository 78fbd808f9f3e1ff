"""The simulator node ``stereo_arm_sim`` (executable ``sim_node``): the world of :mod:`sim_bridge.world` on ROS.

It emulates real encoders and cameras (:mod:`sim_bridge.sensors` says exactly how):

* ``/clock`` (rosgraph_msgs/Clock) — the simulated time, at every instant anything is published
  (other nodes run with ``use_sim_time``);
* ``/joint_states`` (sensor_msgs/JointState) — positions and velocities by joint name, every
  ``1 / joint_state_rate`` simulated seconds (default 100 Hz, like a joint_state_broadcaster),
  independent of the camera rate;
* ``/stereo/left/image_raw``, ``/stereo/right/image_raw`` (sensor_msgs/Image, rgb8; frames
  ``stereo_left``/``stereo_right``) when ``publish_images`` and someone subscribes to either
  (no subscriber: nothing is rendered). Frame k is exposed at ``k / camera_rate`` (the right camera
  ``right_stamp_offset`` +- ``stamp_jitter`` later, each image showing the world at its own
  exposure), stamped with its exposure instant, published ``image_latency`` later; each camera
  loses a frame with probability ``drop_rate``. With the defaults both images of a frame share one
  stamp and are published at it;
* ``/stereo/features`` (the tracker's PointCloud2 layout) in ``mode: ideal_features``: analytic
  projections plus N(0, ``pixel_noise_sigma``^2) noise (seeded by ``seed``), NaN outside the images,
  at the left exposure, published ``image_latency`` later (no skew, no drops);
* evaluation only (``publish_ground_truth``), at each left exposure: ``/ground_truth/left/camera_info``,
  ``/ground_truth/right/camera_info``, ``/ground_truth/markers``, ``/ground_truth/features``
  (see :mod:`sim_bridge.messages`).

Subscribes ``/joint_velocity_controller/commands`` (std_msgs/Float64MultiArray, one value per joint
of the ``joints`` parameter, held until the next command) and
``/joint_trajectory_controller/joint_trajectory`` (trajectory_msgs/JointTrajectory, joints by name; a
zero header stamp means "now", an empty point list stops the robot). A command of the wrong length,
with NaN/inf, or naming unknown joints is rejected with a logged error and changes nothing; values
past the limits are clamped (logged at most once per second). Commands take effect at the next
tick (joint state, exposure or publication instant); of velocity commands that arrived meanwhile,
the newest (a queue of depth 1, like a ros2_control controller's command buffer).

Time. The world advances in fixed physics steps (``physics_rate``) from one tick to the next. With
``real_time_factor`` r > 0 ticks are paced at ``r`` simulated seconds per wall second (slower if
rendering cannot keep up); with 0 frames run as fast as possible. Both
``real_time_factor`` and ``sync_timeout`` may be changed while running (``ros2 param set``).

Synchronous mode (``synchronous: true``) — the handshake: the first frame is published once every
sync topic has a publisher and the frame topic (``/stereo/features`` in ideal-features mode, else
the left image) has a subscriber, plus 0.5 s of discovery. After publishing frame k (stamp t_k; with
``image_latency`` at t_k + latency, the joint states up to then published before it) the
simulator waits until it has received, on EVERY topic of ``sync_topics``, at least one message
published after frame k (a message with a header and a non-zero stamp earlier than t_k is stale and
ignored), or until ``sync_timeout`` wall seconds passed (counted in ``sync_timeouts`` and logged);
only then does it advance to frame k + 1 (with ``real_time_factor`` 0 at once, from the callback of
the last answer; the timer then only watches the timeout, at a tenth of it). Since the world stands
still while it waits, a run whose consumers answer every frame in time is identical on a loaded and
an idle machine (``drop_rate`` must then be 0: a lost frame gets no answer). Topic types: the two
command topics and ``/stereo/features`` are known; any other entry is written ``topic:package/msg/Type``.
"""
from __future__ import annotations

import importlib
import time
from dataclasses import dataclass

import numpy as np
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2
from std_msgs.msg import Float64MultiArray, Header
from trajectory_msgs.msg import JointTrajectory

from projective_servo import topics
from projective_servo.errors import InputError
from projective_servo.features import StereoFeatures
from projective_servo.nodes.conversions import (
    features_to_msg,
    image_to_msg,
    sec_to_stamp,
    stamp_to_sec,
)
from projective_servo.nodes.graph import listened_to
from projective_servo.nodes.parameters import NodeParameters
from projective_servo.nodes.running import run_node
from projective_servo.settings import setting

from .messages import camera_info_msg, markers_to_msg
from .scene import load_scene
from .sensors import LEFT, RIGHT, SensorSchedule, SensorTiming
from .world import StereoArmWorld

# the imports above are alike in shape to projective_servo/nodes/calibrator_node.py's (`duplicates` pairs them):
# nothing repeated
__all__ = ['CONFIG_OVERRIDES', 'NODE_NAME', 'SETTINGS', 'SimSettings',
           'StereoArmSimNode', 'main']

NODE_NAME = topics.SIM_NODE
MODES = ('images', 'ideal_features')
_FRAME_IDS = {LEFT: 'stereo_left', RIGHT: 'stereo_right'}
_KNOWN_TYPES = {topics.VELOCITY_COMMANDS: Float64MultiArray, topics.TRAJECTORY: JointTrajectory,
                topics.FEATURES: PointCloud2}


def _message_type(spec: str):
    """(topic, message class) of a ``sync_topics`` entry: ``topic`` or ``topic:pkg/msg/Type``."""
    topic, _, type_name = spec.partition(':')
    if not type_name:
        if topic not in _KNOWN_TYPES:
            raise InputError(f'sync_topics: give the type of {topic!r} as "{topic}:package/msg/Type"')
        return topic, _KNOWN_TYPES[topic]
    parts = type_name.split('/')
    if len(parts) != 3 or parts[1] != 'msg':
        raise InputError(f'sync_topics: bad message type {type_name!r} (expected package/msg/Type)')
    try:
        return topic, getattr(importlib.import_module(f'{parts[0]}.msg'), parts[2])
    except (ImportError, AttributeError):
        raise InputError(f'sync_topics: unknown message type {type_name!r}') from None


@dataclass(frozen=True)
class SimSettings:
    """The simulator node's settings (each one ROS parameter; see projective_servo.settings)."""

    scene: str = setting('', 'scene YAML path; empty = config/scene_puma.yaml', read_only=True)
    mode: str = setting('images', "'images' (rendered stereo pairs) or 'ideal_features' (also publish analytic "
                        'features on /stereo/features)')
    pixel_noise_sigma: float = setting(0.0, 'ideal_features: Gaussian pixel noise sigma (px)', range=(0.0, 50.0))
    seed: int = setting(0, 'seed of the random draws: ideal-features noise, frame drops, stamp jitter',
                        range=(0, 2 ** 31 - 1), read_only=True)
    camera_rate: float = setting(20.0, 'frames per simulated second', range=(0.1, 1000.0), read_only=True)
    physics_rate: float = setting(400.0, 'physics steps per simulated second (a multiple of camera_rate)',
                                  range=(1.0, 100000.0), read_only=True)
    real_time_factor: float = setting(1.0, 'simulated seconds per wall second; 0 = as fast as possible',
                                      range=(0.0, 100.0))
    synchronous: bool = setting(False, 'advance a frame only after every sync topic answered (or sync_timeout)',
                                read_only=True)
    sync_topics: tuple = setting((topics.VELOCITY_COMMANDS,), 'topics whose messages release the next frame in '
                                 'synchronous mode ("topic" or "topic:package/msg/Type")', read_only=True)
    sync_timeout: float = setting(1.0, 'synchronous mode: wall seconds to wait for the answers',
                                  range=(0.001, 3600.0))
    publish_images: bool = setting(True, 'render and publish the stereo images')
    publish_ground_truth: bool = setting(True, 'publish /ground_truth/* (evaluation only)')
    parallel_render: bool = setting(True, 'render the right camera in a helper process', read_only=True)
    start_task: str = setting('', "scene task whose start is the initial configuration; empty = the scene's first "
                              'task', read_only=True)
    start_configuration: tuple | None = setting(None, 'initial joint positions (rad, m) in scene joint order; '
                                                'overrides start_task; [] = none', kind='float[]', read_only=True)
    joints: tuple | None = setting(None, 'joint order of the velocity commands; [] = the scene joints',
                                   kind='str[]', read_only=True)

    def __post_init__(self):
        if self.mode not in MODES:
            raise InputError(f'mode must be one of {MODES}, got {self.mode!r}')


# SETTINGS, CONFIG_OVERRIDES and the NodeParameters of __init__: the node-module contract, alike in every
# node on purpose (ARCHITECTURE.md, "A new node"; `duplicates` pairs them)
#: the settings classes the node's parameters are declared from (SensorTiming: when the emulated
#: encoders and cameras publish, sim_bridge/sensors.py)
SETTINGS = (SimSettings, SensorTiming)
#: values of config/sim_node.yaml that differ from the declared defaults on purpose (none)
CONFIG_OVERRIDES: dict = {}


class StereoArmSimNode(Node):
    """Wraps one :class:`~sim_bridge.world.StereoArmWorld`; see the module docstring for the interface."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.parameters = NodeParameters(self, SETTINGS, apply=self._apply_settings)
        self.settings = settings = self.parameters.get(SimSettings)
        scene_path = settings.scene or None
        scene = load_scene(scene_path)
        start = settings.start_configuration or settings.start_task or None
        self.world = StereoArmWorld(scene, render=True, physics_rate=settings.physics_rate,
                                    camera_rate=settings.camera_rate,
                                    parallel=settings.parallel_render and settings.publish_images,
                                    start=np.asarray(start, dtype=float) if isinstance(start, tuple) else start)
        joints = list(settings.joints or self.world.joint_names)
        unknown = [j for j in joints if j not in self.world.joint_names]
        if unknown or len(set(joints)) != len(joints):
            self.world.close()
            raise InputError(f'joints: {joints} must be distinct scene joints {self.world.joint_names}')
        self.command_joints = joints
        self._command_index = np.array([self.world.joint_names.index(j) for j in joints], dtype=int)
        self._rng = np.random.default_rng(settings.seed)
        timing = self.parameters.get(SensorTiming)
        try:
            if settings.synchronous and timing.drop_rate > 0:
                raise InputError('drop_rate must be 0 in synchronous mode (a lost frame gets no answer)')
            self._schedule = SensorSchedule(timing, self.world.physics_rate, self.world.steps_per_frame,
                                            settings.seed, self.world.control.steps)
        except InputError:
            self.world.close()
            raise
        self._tick_period = min(self.world.frame_period, 1.0 / timing.joint_state_rate)
        self._outbox: dict = {}     # (camera or 'features', frame) -> message waiting for its release
        self._published: dict = {}  # frame -> number of its images published
        self.frames_published = 0
        self.pairs_published = 0
        self.sync_timeouts = 0
        self.rejected_commands = 0

        frame_qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._pub_clock = self.create_publisher(Clock, topics.CLOCK, 10)
        self._pub_joints = self.create_publisher(JointState, topics.JOINT_STATES, 10)
        self._pub_left = self.create_publisher(Image, topics.LEFT_IMAGE, frame_qos)
        self._pub_right = self.create_publisher(Image, topics.RIGHT_IMAGE, frame_qos)
        self._pub_features = self.create_publisher(PointCloud2, topics.FEATURES, frame_qos)
        self._pub_info = [self.create_publisher(CameraInfo, f'/ground_truth/{s}/camera_info', latched)
                          for s in ('left', 'right')]
        self._pub_markers = self.create_publisher(PointCloud2, '/ground_truth/markers', 10)
        self._pub_true = self.create_publisher(PointCloud2, '/ground_truth/features', 10)

        self.synchronous = settings.synchronous
        self._sync_topics = []
        self._awaiting: set = set()
        self._await_deadline = 0.0
        self._frame_stamp = 0.0
        self._started = not self.synchronous
        self._ready_since = None
        if self.synchronous:
            specs = list(settings.sync_topics)
            if not specs:
                self.world.close()
                raise InputError('sync_topics: synchronous mode needs at least one topic')
            for spec in specs:
                topic, msg_type = _message_type(spec)
                self._sync_topics.append(topic)
                if topic not in (topics.VELOCITY_COMMANDS, topics.TRAJECTORY):
                    self.create_subscription(msg_type, topic, lambda msg, t=topic: self._sync_received(t, msg), 10)
        # the newest velocity command only (queue depth 1), as a ros2_control command interface holds it: an
        # executor takes one message per subscription and wait, and the frame timer is always ready while the
        # simulator runs behind real time, so a deeper queue kept each burst of commands (frames answered
        # together) as a lag that never drained (in one run the commands acted 60 ms, then 310 ms late)
        self.create_subscription(Float64MultiArray, topics.VELOCITY_COMMANDS, self._on_velocity, 1)
        self.create_subscription(JointTrajectory, topics.TRAJECTORY, self._on_trajectory, 10)
        self._next_due = time.monotonic()
        self._timer = None
        self._make_timer(settings.real_time_factor)
        self.get_logger().info(
            f'scene {scene.name!r} ({scene.source}), joints {self.world.joint_names}, '
            f'{self.world.camera_rate:g} Hz frames, {self.world.physics_rate:g} Hz physics, mode '
            f'{settings.mode}, '
            f'{"synchronous on " + str(self._sync_topics) if self.synchronous else "free-running"}')

    # ------------------------------------------------------------------ parameters
    def _apply_settings(self, values: dict, changed: dict) -> None:
        self.settings = values[SimSettings]
        if changed[SimSettings] & {'real_time_factor', 'sync_timeout'}:
            self._make_timer(self.settings.real_time_factor, self.settings.sync_timeout)

    def _make_timer(self, rtf: float, sync_timeout: float | None = None):
        """(Re)create the frame timer for real-time factor ``rtf``.

        Its period: with rtf > 0, half the paced interval between ticks (joint states or frames),
        2-10 ms, each callback running the ticks that are due up to one exposure (commands are taken
        in between); with rtf = 0 and free-running, 2 ms (one frame per callback: as fast as
        possible); with rtf = 0 in synchronous mode the answers
        themselves release the frames (:meth:`_sync_received`), so the timer only starts the run and
        enforces ``sync_timeout``: a tenth of it, 2-50 ms (no idle 2 ms polling).
        """
        if self._timer is not None:
            self.destroy_timer(self._timer)
        self._rtf = float(rtf)
        if self._rtf > 0:
            check = max(0.002, min(0.01, self._tick_period / self._rtf / 2))
        elif self.synchronous:
            if sync_timeout is None:
                sync_timeout = self.settings.sync_timeout
            check = max(0.002, min(0.05, sync_timeout / 10))
        else:
            check = 0.002
        self._timer_period = check
        self._timer = self.create_timer(check, self._on_timer)

    # ------------------------------------------------------------------ commands
    def _reject(self, text: str):
        self.rejected_commands += 1
        self.get_logger().error(text)

    def _on_velocity(self, msg: Float64MultiArray):
        values = np.asarray(msg.data, dtype=float)
        if values.shape != (len(self.command_joints),):
            self._reject(f'velocity command rejected: {values.size} values for {len(self.command_joints)} '
                         f'joints {self.command_joints}')
        elif not np.isfinite(values).all():
            self._reject(f'velocity command rejected: non-finite values {values.tolist()}')
        else:
            qdot = np.zeros(self.world.n_joints)
            qdot[self._command_index] = values
            applied = self.world.command_velocity(qdot)
            if not np.array_equal(applied, qdot):
                self.get_logger().warning(f'velocity command clamped to the velocity limits: {applied.tolist()}',
                                          throttle_duration_sec=1.0)
        if self.synchronous and topics.VELOCITY_COMMANDS in self._sync_topics:
            self._sync_received(topics.VELOCITY_COMMANDS, msg)

    def _on_trajectory(self, msg: JointTrajectory):
        names = list(msg.joint_names)
        try:
            points = []
            for k, p in enumerate(msg.points):
                t = p.time_from_start.sec + p.time_from_start.nanosec * 1e-9
                if len(p.velocities) and len(p.velocities) != len(names):
                    raise InputError(f'point {k} has {len(p.velocities)} velocities for {len(names)} joints')
                points.append((t, list(p.positions), list(p.velocities) or None))
            stamp = stamp_to_sec(msg.header.stamp)
            self.world.command_trajectory(points, joint_names=names, start_time=stamp if stamp > 0 else None)
        except InputError as exc:
            self._reject(f'trajectory rejected: {exc}')
        if self.synchronous and topics.TRAJECTORY in self._sync_topics:
            self._sync_received(topics.TRAJECTORY, msg)

    # ------------------------------------------------------------------ time
    def _sync_received(self, topic: str, msg):
        header = getattr(msg, 'header', None)
        if isinstance(header, Header):
            stamp = stamp_to_sec(header.stamp)
            if 0 < stamp < self._frame_stamp - 1e-9:
                return  # an answer to an older frame
        self._awaiting.discard(topic)
        if self._started and not self._awaiting and self._rtf <= 0:
            self.advance()

    def _consumers_present(self) -> bool:
        """Synchronous start: every sync topic has a publisher and the frame topic a subscriber."""
        frames = self._pub_features if self.settings.mode == 'ideal_features' else self._pub_left
        return all(self.count_publishers(t) > 0 for t in self._sync_topics) and listened_to(self, frames)

    def _on_timer(self):
        now = time.monotonic()
        if not self._started:
            # synchronous mode: start only once the consumers are connected (plus 0.5 s for the
            # remaining discovery), so that no early frame is lost to discovery
            if not self._consumers_present():
                self._ready_since = None
                return
            if self._ready_since is None:
                self._ready_since = now
                return
            if now - self._ready_since < 0.5:
                return
            self._started = True
            self.get_logger().info('synchronous mode: consumers connected, starting')
        if self._awaiting:
            if now < self._await_deadline:
                return
            self.sync_timeouts += 1
            self.get_logger().warning(f'synchronous mode: no answer on {sorted(self._awaiting)} within '
                                      f'{self.settings.sync_timeout} s; advancing '
                                      f'({self.sync_timeouts} timeouts)', throttle_duration_sec=5.0)
            self._awaiting = set()
        if self._rtf <= 0:
            self.advance()
            return
        for _ in range(100):  # the ticks that are due, but at most one exposure (rendering) per callback,
            if self._awaiting or now < self._next_due:  # so that commands are taken in between
                return
            if self._tick().captures:
                return
            now = time.monotonic()

    def advance(self):
        """Run the world to the next frame's publication, publishing all that falls due on the way.

        Also usable directly by tests: one call, one frame (with the joint states before it).
        """
        while not self._tick().frames_done:
            pass

    def _tick(self):
        """Step the world to the schedule's next tick and publish what is due then; that Tick."""
        world, tick = self.world, self._schedule.next_tick()
        world.step((tick.step - world.control.steps) / world.physics_rate)
        stamp = sec_to_stamp(world.time)
        self._pub_clock.publish(Clock(clock=stamp))
        if tick.joint_state:
            js = JointState()
            js.header = Header(stamp=stamp, frame_id='')
            js.name = list(world.joint_names)
            js.position = world.joint_positions().tolist()
            js.velocity = world.joint_velocities().tolist()
            self._pub_joints.publish(js)
        if tick.captures:
            self._expose(tick.captures, stamp)
        for capture in tick.releases:
            self._release(capture)
        for frame in tick.frames_done:
            self.frames_published += 1
            self.pairs_published += self._published.pop(frame, 0) == 2
            self._frame_stamp = frame * world.frame_period
        if self._rtf > 0:
            self._next_due = max(self._next_due + (self._schedule.upcoming() - tick.step)
                                 / world.physics_rate / self._rtf, time.monotonic() - 0.5)
        if tick.frames_done and self.synchronous:
            self._awaiting = set(self._sync_topics)
            self._await_deadline = time.monotonic() + self.settings.sync_timeout
        return tick

    def _expose(self, captures, stamp):
        """The cameras of ``captures`` expose now: ground truth, ideal features, images into the outbox."""
        world, t = self.world, self.world.time
        left = next((c for c in captures if c.camera == LEFT), None)
        if left is not None:  # the frame instant: ground truth and ideal features are at the left's time
            if self.settings.publish_ground_truth:
                for pub, cam in zip(self._pub_info, world.cameras):
                    pub.publish(camera_info_msg(cam, stamp))
                self._pub_markers.publish(markers_to_msg(world.marker_ids, world.marker_positions(), stamp))
                true_left, true_right = world.true_projections()
                self._pub_true.publish(features_to_msg(StereoFeatures(t, world.marker_ids, true_left, true_right),
                                                       stamp=stamp))
            if self.settings.mode == 'ideal_features':
                features = world.ideal_features(self.settings.pixel_noise_sigma, self._rng)
                self._outbox[('features', left.frame)] = features_to_msg(features, stamp=stamp)
        wanted = self._pub_left.get_subscription_count() + self._pub_right.get_subscription_count()
        shown = [c for c in captures if not c.dropped]
        if not (self.settings.publish_images and wanted and shown):
            return  # nobody listening (or the frames are lost): no rendering
        try:
            if len(shown) == 2:
                images = dict(zip((LEFT, RIGHT), world.render()))
            else:
                images = {shown[0].camera: world.render_camera(shown[0].camera)}
        except Exception as exc:  # noqa: BLE001 - a failed render must not stop the clock
            self.get_logger().error(f'rendering failed at t = {t:.3f} s: {exc!r}', throttle_duration_sec=5.0)
            return
        for c in shown:
            self._outbox[(c.camera, c.frame)] = image_to_msg(images[c.camera], stamp, _FRAME_IDS[c.camera])

    def _release(self, capture):
        """Publish what ``capture`` left in the outbox: its image, and for the left camera ideal features."""
        image = self._outbox.pop((capture.camera, capture.frame), None)
        if image is not None:
            (self._pub_left if capture.camera == LEFT else self._pub_right).publish(image)
            self._published[capture.frame] = self._published.get(capture.frame, 0) + 1
        if capture.camera == LEFT:
            features = self._outbox.pop(('features', capture.frame), None)
            if features is not None:
                self._pub_features.publish(features)

    def destroy_node(self):
        rendered, reused = self.world.render_counts
        self.get_logger().info(f'{self.frames_published} frames published; {rendered} images rendered, '
                               f'{reused} given again unchanged (the arm standing still)')
        self.world.close()
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(StereoArmSimNode, NODE_NAME, args)


if __name__ == '__main__':
    raise SystemExit(main())
