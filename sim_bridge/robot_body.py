"""The scene's robot, markers and tag plates as PyBullet bodies in one client (no ROS, no control).

:class:`RobotBody` loads the URDF, resolves the scene's joints and their limits, adds one visual
sphere per marker and one textured plate per tag (:mod:`sim_bridge.tags`), and
:meth:`RobotBody.show` writes a configuration into PyBullet (joint states, marker and plate poses)
before anything is rendered. The feature points are the markers' centres, then the tag corners.
Their metric positions come from the double-precision :class:`~sim_bridge.kinematics.UrdfChain`,
not from PyBullet's single-precision link states (:meth:`RobotBody.pybullet_tool_pose` gives those,
for checks).
"""
from __future__ import annotations

import tempfile
from dataclasses import dataclass

import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation

from .kinematics import UrdfChain, rpy_matrix
from .scene import Scene, SceneError

__all__ = ['PRISMATIC', 'REVOLUTE', 'JointTable', 'RobotBody']

REVOLUTE = 'revolute'
PRISMATIC = 'prismatic'
_KIND_OF_PB = {pb.JOINT_REVOLUTE: REVOLUTE, pb.JOINT_PRISMATIC: PRISMATIC}


@dataclass(frozen=True)
class JointTable:
    """The controlled joints: names, kinds (:data:`REVOLUTE` / :data:`PRISMATIC`), limits (n,) each."""

    names: list
    kinds: list
    lower: np.ndarray
    upper: np.ndarray
    velocity_limits: np.ndarray


def _rotation_from_quaternion(q) -> np.ndarray:
    return np.asarray(pb.getMatrixFromQuaternion(q), dtype=float).reshape(3, 3)


def _check_names(robot, names, by_name, links, movable) -> None:
    unknown = [n for n in names if n not in by_name]
    if unknown:
        raise SceneError(f'robot.joints: {unknown} not in {robot.urdf}; movable joints: {movable}')
    fixed = [n for n in names if by_name[n][2] not in _KIND_OF_PB]
    if fixed:
        raise SceneError(f'robot.joints: {fixed} are not revolute or prismatic joints')
    for key in ('velocity_limits', 'position_limits'):
        extra = sorted(set(getattr(robot, key)) - set(names))
        if extra:
            raise SceneError(f'robot.{key}: unknown joint(s) {extra}; joints: {names}')
    if robot.tool_link not in links:
        raise SceneError(f'robot.tool_link: {robot.tool_link!r} is not a link of {robot.urdf}; '
                         f'links: {sorted(links)}')


def _joint_table(robot, names, by_name) -> JointTable:
    """Limits from the URDF, overridden by the scene's ``position_limits`` / ``velocity_limits``."""
    lower, upper, vmax = [], [], []
    for n in names:
        i = by_name[n]
        lo, hi = float(i[8]), float(i[9])
        if hi < lo:  # continuous joint (PyBullet reports lower 0, upper -1)
            lo, hi = -np.inf, np.inf
        lo, hi = robot.position_limits.get(n, (lo, hi))
        v = robot.velocity_limits.get(n, float(i[11]) if float(i[11]) > 0 else robot.default_velocity_limit)
        lower.append(lo)
        upper.append(hi)
        vmax.append(v)
    return JointTable(list(names), [_KIND_OF_PB[by_name[n][2]] for n in names],
                      np.array(lower), np.array(upper), np.array(vmax))


class RobotBody:
    """The robot (fixed base) and its marker spheres in PyBullet client ``client``.

    Raises SceneError when the URDF does not load or the scene names joints or links it lacks.
    """

    def __init__(self, client: int, scene: Scene):
        self._client = client
        robot = scene.robot
        orientation = pb.getQuaternionFromEuler(robot.base_rpy)
        try:
            self.uid = pb.loadURDF(robot.urdf, robot.base_position, orientation, useFixedBase=True,
                                   flags=pb.URDF_USE_MATERIAL_COLORS_FROM_MTL, physicsClientId=client)
        except pb.error as exc:
            raise SceneError(f'robot.urdf: PyBullet could not load {robot.urdf}: {exc}') from None
        body = self.uid
        info = [pb.getJointInfo(body, j, physicsClientId=client)
                for j in range(pb.getNumJoints(body, physicsClientId=client))]
        by_name = {i[1].decode(): i for i in info}
        links = {i[12].decode(): i[0] for i in info}
        links[pb.getBodyInfo(body, physicsClientId=client)[0].decode()] = -1
        movable = [i[1].decode() for i in info if i[2] in _KIND_OF_PB]
        names = list(robot.joints) if robot.joints is not None else movable
        _check_names(robot, names, by_name, links, movable)
        self.joints = _joint_table(robot, names, by_name)
        self._index = np.array([by_name[n][0] for n in names], dtype=int)
        self._tool = links[robot.tool_link]
        self.chain = UrdfChain(robot.urdf, robot.tool_link, names, robot.base_position, rpy_matrix(robot.base_rpy))
        for i in info:  # every other movable joint is parked at 0 once (they are not controlled)
            if i[2] in _KIND_OF_PB:
                pb.resetJointState(body, i[0], 0.0, physicsClientId=client)
        if robot.link_colour is not None:
            for link in range(-1, len(info)):
                pb.changeVisualShape(body, link, rgbaColor=list(robot.link_colour), physicsClientId=client)
        self._point_offsets = scene.point_offsets
        self.marker_uids = [self._sphere(m) for m in scene.markers]
        self._plates = []  # (uid, position (3,), rotation (3, 3)) of each tag frame in the tool frame
        if scene.tags:
            with tempfile.TemporaryDirectory(prefix='sim_bridge_tags_') as folder:  # read at creation
                self._plates = [self._plate(tag, folder) for tag in scene.tags]
        self._shown = None

    def _sphere(self, marker) -> int:
        shape = pb.createVisualShape(pb.GEOM_SPHERE, radius=marker.radius, rgbaColor=[*marker.colour, 1.0],
                                     specularColor=[0, 0, 0], physicsClientId=self._client)
        return pb.createMultiBody(baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=shape,
                                  physicsClientId=self._client)

    def _plate(self, tag, folder):
        from .tags import write_plate
        c = self._client
        obj, png = write_plate(folder, f'tag{tag.id}', tag.family, tag.id, tag.size, tag.border_cells)
        shape = pb.createVisualShape(pb.GEOM_MESH, fileName=str(obj), meshScale=[1, 1, 1],
                                     specularColor=[0, 0, 0], physicsClientId=c)
        uid = pb.createMultiBody(baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=shape,
                                 physicsClientId=c)
        texture = pb.loadTexture(str(png), physicsClientId=c)
        pb.changeVisualShape(uid, -1, textureUniqueId=texture, rgbaColor=[1, 1, 1, 1], physicsClientId=c)
        return uid, np.asarray(tag.position, dtype=float), rpy_matrix(tag.rpy)

    def tool_pose(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Tool link frame at ``q``: (position (3,), rotation (3, 3)), double precision."""
        return self.chain.tool_pose(q)

    def marker_positions(self, q) -> np.ndarray:
        """Feature points (N, 3) in the world at ``q``, metres: marker centres, then tag corners."""
        pos, R = self.tool_pose(q)
        return pos + self._point_offsets @ R.T

    def show(self, q) -> None:
        """Write configuration ``q`` (n,) into PyBullet: joint states and marker bodies (once per q)."""
        q = np.asarray(q, dtype=float)
        if self._shown is not None and np.array_equal(self._shown, q):
            return
        c = self._client
        for idx, value in zip(self._index, q):
            pb.resetJointState(self.uid, int(idx), float(value), physicsClientId=c)
        for uid, p in zip(self.marker_uids, self.marker_positions(q)):
            pb.resetBasePositionAndOrientation(uid, p.tolist(), [0, 0, 0, 1], physicsClientId=c)
        if self._plates:
            pos, R = self.tool_pose(q)
            for uid, offset, R_tag in self._plates:
                quaternion = Rotation.from_matrix(R @ R_tag).as_quat()  # (x, y, z, w), PyBullet's order
                pb.resetBasePositionAndOrientation(uid, (pos + R @ offset).tolist(), quaternion.tolist(),
                                                   physicsClientId=c)
        self._shown = q.copy()

    def pybullet_tool_pose(self, q) -> tuple[np.ndarray, np.ndarray]:
        """The tool link frame at ``q`` as PyBullet computes it (single-precision rounding; for checks)."""
        self.show(q)
        c = self._client
        if self._tool == -1:
            pos, orn = pb.getBasePositionAndOrientation(self.uid, physicsClientId=c)
        else:
            state = pb.getLinkState(self.uid, self._tool, computeForwardKinematics=True, physicsClientId=c)
            pos, orn = state[4], state[5]
        return np.asarray(pos, dtype=float), _rotation_from_quaternion(orn)
