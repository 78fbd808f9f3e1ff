"""Visual-only boxes (occluders) in one PyBullet client, kept as plain specs so a second client can mirror them.

:class:`Obstacles` hands out integer handles; every change bumps :attr:`Obstacles.version`, so the
render helper process (:mod:`sim_bridge._render_worker`) is sent the specs only when they changed
and applies them with :meth:`Obstacles.mirror`.
"""
from __future__ import annotations

import numpy as np
import pybullet as pb

from projective_servo.errors import InputError

__all__ = ['Obstacles']


class Obstacles:
    """The boxes of client ``client``: ``specs[handle] = {'half', 'rgba', 'pose'}`` (plain lists)."""

    def __init__(self, client: int):
        self._client = client
        self.specs: dict = {}
        self._uids: dict = {}
        self._next = 1
        self.version = 0

    def add_box(self, half_extents, position, rpy=(0.0, 0.0, 0.0), rgba=(0.3, 0.3, 0.3, 1.0)) -> int:
        """Add a box; returns its handle. InputError for bad extents or colour."""
        half = np.asarray(half_extents, dtype=float).reshape(-1)
        if half.shape != (3,) or not np.isfinite(half).all() or (half <= 0).any():
            raise InputError(f'add_box: half_extents must be 3 positive numbers, got {half_extents!r}')
        rgba = [float(v) for v in rgba]
        if len(rgba) != 4:
            raise InputError(f'add_box: rgba must be 4 numbers, got {rgba!r}')
        handle = self._next
        self._next += 1
        self.specs[handle] = {'half': half.tolist(), 'rgba': rgba, 'pose': None}
        self._apply(handle)
        self.move(handle, position, rpy)
        return handle

    def move(self, handle: int, position, rpy=(0.0, 0.0, 0.0)) -> None:
        """Move box ``handle`` to ``position`` (3,) with orientation ``rpy`` (3,, rad)."""
        if handle not in self.specs:
            raise InputError(f'move_body: no obstacle {handle!r}')
        pos = np.asarray(position, dtype=float).reshape(-1)
        ang = np.asarray(rpy, dtype=float).reshape(-1)
        if pos.shape != (3,) or ang.shape != (3,) or not (np.isfinite(pos).all() and np.isfinite(ang).all()):
            raise InputError('move_body: position and rpy must be 3 finite numbers each')
        self.specs[handle]['pose'] = (pos.tolist(), list(pb.getQuaternionFromEuler(ang.tolist())))
        self._apply(handle)

    def remove(self, handle: int) -> None:
        """Remove box ``handle``."""
        if self.specs.pop(handle, None) is None:
            raise InputError(f'remove_body: no obstacle {handle!r}')
        uid = self._uids.pop(handle, None)
        if uid is not None:
            pb.removeBody(uid, physicsClientId=self._client)
        self.version += 1

    def _apply(self, handle):
        spec, c = self.specs[handle], self._client
        if handle not in self._uids:
            shape = pb.createVisualShape(pb.GEOM_BOX, halfExtents=spec['half'], rgbaColor=spec['rgba'],
                                         specularColor=[0, 0, 0], physicsClientId=c)
            self._uids[handle] = pb.createMultiBody(baseMass=0, baseCollisionShapeIndex=-1,
                                                    baseVisualShapeIndex=shape, physicsClientId=c)
        if spec['pose'] is not None:
            pb.resetBasePositionAndOrientation(self._uids[handle], *spec['pose'], physicsClientId=c)
        self.version += 1

    def mirror(self, specs: dict) -> None:
        """Make these boxes equal to ``specs`` (another :class:`Obstacles`' :attr:`specs`)."""
        for handle in list(self.specs):
            if handle not in specs:
                self.remove(handle)
        for handle, spec in specs.items():
            old = self.specs.get(handle)
            if old is not None and (old['half'] != spec['half'] or old['rgba'] != spec['rgba']):
                self.remove(handle)
            self.specs[handle] = {'half': spec['half'], 'rgba': spec['rgba'], 'pose': spec['pose']}
            self._apply(handle)
