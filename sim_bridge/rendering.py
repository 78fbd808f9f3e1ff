"""Rendering the stereo pair with PyBullet's CPU TinyRenderer (no ROS).

:class:`StereoRenderer` renders each camera of :mod:`sim_bridge.rig` with its OpenGL matrices and
the scene's lighting. Given a :class:`~sim_bridge._render_worker.RenderWorker`, it renders the right
camera in that helper process (its own PyBullet client; the GIL is not released while rendering)
while the left one renders here; if the helper fails it warns once and renders both here.
"""
from __future__ import annotations

import warnings

import numpy as np
import pybullet as pb

from .rig import PinholeCamera

__all__ = ['StereoRenderer']


class StereoRenderer:
    """Renders ``cameras`` (left, right) of client ``client`` under ``lighting``; optional helper ``worker``."""

    def __init__(self, client: int, cameras, lighting, worker=None):
        self._client = client
        self.cameras = cameras
        self._lighting = lighting
        self._view = [c.opengl_view_matrix() for c in cameras]
        self._proj = [c.opengl_projection_matrix() for c in cameras]
        self._worker = worker

    def camera(self, k: int, segmentation: bool = False):
        """RGBA image (H, W, 4) uint8 of camera k; with ``segmentation`` also the (H, W) uid mask."""
        cam: PinholeCamera = self.cameras[k]
        light = self._lighting
        flags = 0 if segmentation else pb.ER_NO_SEGMENTATION_MASK
        out = pb.getCameraImage(cam.width, cam.height, self._view[k], self._proj[k], shadow=0,
                                lightDirection=list(light.direction), lightAmbientCoeff=light.ambient,
                                lightDiffuseCoeff=light.diffuse, lightSpecularCoeff=light.specular,
                                renderer=pb.ER_TINY_RENDERER, flags=flags, physicsClientId=self._client)
        rgba = np.asarray(out[2], dtype=np.uint8).reshape(cam.height, cam.width, 4)
        if segmentation:
            return rgba, np.asarray(out[4]).reshape(cam.height, cam.width)
        return rgba

    def rgb(self, k: int) -> np.ndarray:
        """RGB image (H, W, 3) uint8, C-contiguous, of camera k."""
        return np.ascontiguousarray(self.camera(k)[..., :3])

    def pair(self, q, obstacles) -> tuple[np.ndarray, np.ndarray]:
        """(left, right) RGB images; the helper (if any) renders the right one at ``q`` with ``obstacles``."""
        if self._worker is not None:
            try:
                self._worker.request(q, obstacles.specs, obstacles.version)
                left = self.rgb(0)
                return left, self._worker.result()
            except RuntimeError as exc:  # the helper died: go on rendering serially
                warnings.warn(f'render helper failed ({exc}); rendering both cameras in this process',
                              stacklevel=3)
                self._worker.close()
                self._worker = None
        return self.rgb(0), self.rgb(1)

    def masks(self, uids) -> tuple[np.ndarray, np.ndarray]:
        """(left, right), each (H, W) int: the index into ``uids`` of the body each pixel shows, or -1."""
        masks = []
        for k in range(2):
            _, seg = self.camera(k, segmentation=True)
            seg = seg & ((1 << 24) - 1)  # object uid without link bits
            mask = np.full(seg.shape, -1, dtype=int)
            for idx, uid in enumerate(uids):
                mask[seg == uid] = idx
            masks.append(mask)
        return masks[0], masks[1]

    def close(self) -> None:
        """Stop the helper process, if any (idempotent)."""
        if self._worker is not None:
            self._worker.close()
            self._worker = None
