"""The simulated world: a URDF arm carrying coloured markers or tags, seen by a stereo rig (no ROS here).

:class:`StereoArmWorld` composes the simulator's parts, each in its own module:

* :mod:`sim_bridge.joint_control` — kinematic joint control at a fixed physics step (velocity hold
  and trajectories, as ros2_control's JointGroupVelocityController and JointTrajectoryController);
  there is no dynamics, so a run is exactly reproducible; :mod:`sim_bridge.trajectory` — the
  trajectory references;
* :mod:`sim_bridge.robot_body` — the robot, its marker spheres and tag plates (:mod:`sim_bridge.tags`)
  in PyBullet; the joint states are written into PyBullet (``resetJointState``) before anything is
  rendered;
* :mod:`sim_bridge.obstacles` — visual-only boxes (occluders);
* :mod:`sim_bridge.rendering` — the stereo pair by PyBullet's CPU TinyRenderer with the OpenGL
  matrices of :mod:`sim_bridge.rig`; with ``parallel=True`` the right camera is rendered by the
  helper process of :mod:`sim_bridge._render_worker`.

Frames are taken at ``camera_rate`` in simulated time: :meth:`StereoArmWorld.step` advances by one
frame period. Geometry (analytic projections, ideal features, ground truth) is double precision.
The feature points ("markers" below, :attr:`StereoArmWorld.marker_ids`) are the scene's sphere
centres, then its tags' corners (ids ``4 * tag id + corner``, cv2.aruco's corner order).
"""
from __future__ import annotations

import contextlib

import numpy as np
import pybullet as pb

from projective_servo.errors import InputError
from projective_servo.features import StereoFeatures

from ._render_worker import RenderWorker
from .joint_control import JointController
from .obstacles import Obstacles
from .rendering import StereoRenderer
from .rig import stereo_cameras
from .robot_body import PRISMATIC, REVOLUTE, RobotBody
from .scene import Scene, SceneError, load_scene

__all__ = ['PRISMATIC', 'REVOLUTE', 'StereoArmWorld']


def _frame_steps(physics_rate: float, camera_rate: float) -> int:
    """Physics steps per camera frame; InputError unless a positive whole number."""
    if not (np.isfinite(physics_rate) and physics_rate > 0 and np.isfinite(camera_rate) and camera_rate > 0):
        raise InputError(f'physics_rate ({physics_rate}) and camera_rate ({camera_rate}) must be positive')
    ratio = physics_rate / camera_rate
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise InputError(f'physics_rate ({physics_rate} Hz) must be an integer multiple of camera_rate '
                         f'({camera_rate} Hz)')
    return round(ratio)


class StereoArmWorld:
    """A PyBullet (DIRECT) world: the scene's robot with its markers, and the stereo rig.

    Parameters
    ----------
    scene : Scene or path or None
        The scene (default: :func:`sim_bridge.scene.load_scene`'s default file).
    render : bool
        False skips everything needed only for images (marker bodies stay, nothing is rendered);
        :meth:`render` then raises. Geometry (:meth:`true_projections`, :meth:`ideal_features`) works
        either way.
    physics_rate, camera_rate : float
        Physics steps and frames per simulated second; ``physics_rate`` must be an integer
        multiple of ``camera_rate``.
    parallel : bool
        Render the right camera in a helper process (two cores: about half the wall time per pair).
    start : str or array or None
        Initial configuration: a task name (its start), a vector, or None (the first task's start,
        else zeros clamped into the limits).
    """

    def __init__(self, scene: Scene | str | None = None, render: bool = True, physics_rate: float = 400.0,
                 camera_rate: float = 20.0, parallel: bool = False, start=None):
        if scene is None or not isinstance(scene, Scene):
            scene = load_scene(scene)
        self.scene = scene
        self._render_enabled = bool(render)
        physics_rate, camera_rate = float(physics_rate), float(camera_rate)
        self.steps_per_frame = _frame_steps(physics_rate, camera_rate)
        self.physics_rate = physics_rate
        self.camera_rate = camera_rate
        self._client = pb.connect(pb.DIRECT)
        self._renderer = None
        try:
            self.body = RobotBody(self._client, scene)
            joints = self.body.joints
            self.joint_names, self.joint_kinds, self.n_joints = joints.names, joints.kinds, len(joints.names)
            self.lower_limits, self.upper_limits = joints.lower, joints.upper
            self.velocity_limits = joints.velocity_limits
            self.marker_ids = scene.point_ids        # marker centres, then tag corners (4 * tag id + corner)
            self.marker_names = scene.point_names
            self.obstacles = Obstacles(self._client)
            self.cameras = stereo_cameras(scene.rig)
            self.control = JointController(joints.names, joints.lower, joints.upper, joints.velocity_limits,
                                           physics_rate)
            self.set_joint_positions(self._initial_configuration(start))
            worker = RenderWorker(scene) if parallel and self._render_enabled else None
            self._renderer = StereoRenderer(self._client, self.cameras, scene.lighting, worker)
        except BaseException:
            self.close()
            raise

    def _initial_configuration(self, start):
        if start is None:
            if self.scene.tasks:
                return self.task(self.scene.tasks[0].name)[0]
            return np.clip(np.zeros(self.n_joints), self.lower_limits, self.upper_limits)
        if isinstance(start, str):
            return self.task(start)[0]
        return start

    # ------------------------------------------------------------------ properties
    @property
    def time(self) -> float:
        """Simulated time in seconds (an exact multiple of the physics step)."""
        return self.control.time

    @property
    def frame_period(self) -> float:
        """Simulated seconds per camera frame."""
        return self.steps_per_frame / self.physics_rate

    @property
    def n_markers(self) -> int:
        return len(self.marker_ids)

    @property
    def image_size(self) -> tuple:
        """(width, height) in pixels."""
        return self.cameras[0].width, self.cameras[0].height

    @property
    def trajectory_active(self) -> bool:
        """A trajectory is being followed and its last point's time has not passed yet."""
        return self.control.trajectory_active

    def task(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(start, goal) of the scene's task ``name`` in SI units (rad, m), each (n,).

        Raises SceneError if the task does not exist, has the wrong length or lies outside the limits.
        """
        spec = self.scene.task(name)
        out = []
        for key in ('start', 'goal'):
            v = np.asarray(getattr(spec, key), dtype=float)
            if v.shape != (self.n_joints,):
                raise SceneError(f'task {name!r}: {key} has {v.size} values, the robot has {self.n_joints} '
                                 f'joints {self.joint_names}')
            if spec.angle_unit == 'deg':
                v = np.where(np.array(self.joint_kinds) == REVOLUTE, np.radians(v), v)
            bad = self.control.outside_limits(v)
            if bad:
                raise SceneError(f'task {name!r}: {key} is outside the limits of {bad}')
            out.append(v)
        return out[0], out[1]

    # ------------------------------------------------------------------ joint state and commands
    def set_joint_positions(self, q) -> None:
        """Teleport the joints to ``q`` (n,); cancels commands (the robot then holds still).

        Raises InputError if q has the wrong length, is not finite, or lies outside the limits.
        """
        self.control.set_positions(q)

    def joint_positions(self) -> np.ndarray:
        """Current joint positions (n,), rad or m."""
        return self.control.q.copy()

    def joint_velocities(self) -> np.ndarray:
        """Joint velocities (n,) over the last physics step (0 at a limit)."""
        return self.control.velocity.copy()

    def command_velocity(self, qdot) -> np.ndarray:
        """Hold joint velocities ``qdot`` (n,) until the next command; returns them clamped to the limits.

        Raises InputError for a wrong length or non-finite values (the previous command stays).
        """
        return self.control.command_velocity(qdot)

    def command_trajectory(self, points, joint_names=None, start_time: float | None = None) -> None:
        """Follow a joint trajectory (JointTrajectory semantics).

        Parameters
        ----------
        points : sequence of (time_from_start, positions) or (time_from_start, positions, velocities)
            Times in seconds, strictly increasing and >= 0; positions (m,) for ``joint_names``,
            clamped into the position limits. Velocities, when every point has them, give cubic
            Hermite interpolation; otherwise positions are interpolated linearly. An empty sequence
            stops the robot where it is.
        joint_names : sequence of str or None
            The joints the positions refer to (default: all, in :attr:`joint_names` order); the
            other joints hold their positions.
        start_time : float or None
            Absolute sim time of ``time_from_start = 0`` (default: now).

        Raises
        ------
        InputError
            Unknown or duplicate joints, wrong lengths, non-finite values, decreasing times.
        """
        self.control.command_trajectory(points, joint_names, start_time)

    def step(self, dt: float | None = None) -> float:
        """Advance by one camera frame (or by ``dt`` seconds, rounded to whole physics steps).

        Returns the new simulated time.
        """
        if dt is None:
            n = self.steps_per_frame
        else:
            if not np.isfinite(dt) or dt < 0:
                raise InputError(f'step: dt must be finite and >= 0, got {dt}')
            n = round(dt * self.physics_rate)
        self.control.advance(n)
        return self.time

    # ------------------------------------------------------------------ geometry (ground truth)
    def _configuration(self, q):
        return self.control.q if q is None else self.control.vector(q, 'configuration')

    def tool_pose(self, q=None) -> tuple[np.ndarray, np.ndarray]:
        """Tool link frame in the world at ``q`` (default: now): (position (3,), rotation (3, 3)).

        Ground truth, double precision.
        """
        return self.body.tool_pose(self._configuration(q))

    def _pybullet_tool_pose(self):
        """The tool link frame as PyBullet computes it (single-precision rounding; for checks)."""
        return self.body.pybullet_tool_pose(self.control.q)

    def marker_positions(self, q=None) -> np.ndarray:
        """Marker centres (N, 3) in the world frame at ``q`` (default: now), metres (ground truth)."""
        return self.body.marker_positions(self._configuration(q))

    def camera_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """Ground-truth 3x4 projection matrices (P_left, P_right): world metres -> pixels. Evaluation only."""
        return self.cameras[0].P, self.cameras[1].P

    def true_projections(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact pixel projections (left (N, 2), right (N, 2)) of the feature points (marker centres,
        tag corners).

        NaN rows for points behind a camera (depth <= near) or outside its image. Occlusion (and a tag
        seen from behind) is not modelled (the paper's analytic simulation); see
        :meth:`render_marker_masks` for the spheres.
        """
        m = self.marker_positions()
        return self.cameras[0].project(m), self.cameras[1].project(m)

    def true_features(self) -> StereoFeatures:
        """The ground truth as a feature frame: :meth:`true_projections` with :attr:`marker_ids`, stamp now.

        For a tag scene, ``true_features().select(projective_servo.tags.feature_ids([i]))`` gives the
        analytic corners of tag i (4 rows, cv2.aruco's order) to check a tag tracker against.
        """
        left, right = self.true_projections()
        return StereoFeatures(self.time, self.marker_ids, left, right)

    def ideal_features(self, sigma: float, rng: np.random.Generator) -> StereoFeatures:
        """Analytic projections plus independent Gaussian pixel noise N(0, sigma^2) per coordinate.

        The noise is drawn for every marker and coordinate (left then right, shape (2, N, 2)) even
        where the marker is not visible, so the random stream does not depend on visibility. The
        frame's stamp is :attr:`time`.
        """
        sigma = float(sigma)
        if not np.isfinite(sigma) or sigma < 0:
            raise InputError(f'ideal_features: sigma must be finite and >= 0, got {sigma}')
        if not isinstance(rng, np.random.Generator):
            raise InputError('ideal_features: rng must be a numpy.random.Generator (seed it explicitly)')
        left, right = self.true_projections()
        noise = rng.normal(0.0, sigma, size=(2, self.n_markers, 2)) if sigma > 0 else np.zeros((2, self.n_markers, 2))
        return StereoFeatures(self.time, self.marker_ids, left + noise[0], right + noise[1])

    # ------------------------------------------------------------------ obstacles
    def add_box(self, half_extents, position, rpy=(0.0, 0.0, 0.0), rgba=(0.3, 0.3, 0.3, 1.0)) -> int:
        """Add a visual-only box (e.g. an occluder); returns its handle for :meth:`move_body`.

        Rendered by both cameras (also with ``parallel=True``); it never touches the robot.
        """
        return self.obstacles.add_box(half_extents, position, rpy, rgba)

    def move_body(self, handle: int, position, rpy=(0.0, 0.0, 0.0)) -> None:
        """Move an obstacle added with :meth:`add_box`."""
        self.obstacles.move(handle, position, rpy)

    def remove_body(self, handle: int) -> None:
        """Remove an obstacle added with :meth:`add_box`."""
        self.obstacles.remove(handle)

    # ------------------------------------------------------------------ rendering
    def _show(self, what: str):
        if not self._render_enabled:
            raise InputError(f'{what}: this world was built with render=False')
        self.body.show(self.control.q)

    def render(self) -> tuple[np.ndarray, np.ndarray]:
        """The stereo pair (left, right) at the current state: each (H, W, 3) uint8 RGB, C-contiguous.

        A state rendered last time (the same configuration and obstacles) gives copies of those images
        (:mod:`sim_bridge.rendering`): bodies are added and moved through :meth:`add_box` and
        :meth:`move_body`, not in PyBullet behind the world's back.
        """
        self._show('render')
        return self._renderer.pair(self.control.q, self.obstacles)

    def render_camera(self, k: int) -> np.ndarray:
        """One camera's image (k = 0 left, 1 right) at the current state: (H, W, 3) uint8 RGB."""
        self._show('render_camera')
        return self._renderer.image(k, self.control.q, self.obstacles)

    @property
    def render_counts(self) -> tuple[int, int]:
        """(images rendered, images given again from the last render of the same state) so far."""
        return (self._renderer.renders, self._renderer.reused) if self._renderer is not None else (0, 0)

    def render_marker_masks(self) -> tuple[np.ndarray, np.ndarray]:
        """Which sphere marker each pixel shows: (left, right), each (H, W) int, marker index or -1.

        Uses the renderer's segmentation mask, so occlusion by the robot is accounted for.
        """
        self._show('render_marker_masks')
        return self._renderer.masks(self.body.marker_uids)

    # ------------------------------------------------------------------ life cycle
    def close(self) -> None:
        """Stop the render helper and disconnect PyBullet (idempotent)."""
        if getattr(self, '_renderer', None) is not None:
            self._renderer.close()
        if getattr(self, '_client', None) is not None:
            with contextlib.suppress(pb.error):
                pb.disconnect(physicsClientId=self._client)
            self._client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        with contextlib.suppress(Exception):  # at interpreter shutdown modules may be gone
            self.close()
