"""Rendering the stereo pair with PyBullet's CPU TinyRenderer (no ROS).

:class:`StereoRenderer` renders each camera of :mod:`sim_bridge.rig` with its OpenGL matrices and
the scene's lighting. Given a :class:`~sim_bridge._render_worker.RenderWorker`, it renders the right
camera in that helper process (its own PyBullet client; the GIL is not released while rendering)
while the left one renders here; if the helper fails it warns once and renders both here.

A render is a pure function of the joint configuration and the obstacles (the cameras and the lighting
are fixed), and TinyRenderer is deterministic, so an image asked for again at the same configuration
(the same float64 bytes) and obstacle version is the one kept from the last render, copied: the arm
standing still at an acquisition pose, or while the calibrator estimates, costs no rendering (a
render takes 9 ms plus about 130 ms times the fraction of the image the arm covers).
"""
from __future__ import annotations

import warnings

import cv2
import numpy as np
import pybullet as pb

from .rig import PinholeCamera

__all__ = ['StereoRenderer', 'rgb_of']


def rgb_of(rgba: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """The RGB channels (H, W, 3) uint8, C-contiguous, of an (H, W, 4) RGBA image (into ``out`` if given).

    The same bytes as ``rgba[..., :3]``; OpenCV's channel conversion takes 0.03 ms at 768 x 576 where
    NumPy's strided copy takes 2 ms.
    """
    return cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB, dst=out)


def _key(q, obstacles) -> tuple:
    """What a render depends on: the configuration's float64 bytes and the obstacles' version."""
    return np.asarray(q, dtype=np.float64).tobytes(), obstacles.version


class StereoRenderer:
    """Renders ``cameras`` (left, right) of client ``client`` under ``lighting``; optional helper ``worker``."""

    def __init__(self, client: int, cameras, lighting, worker=None):
        self._client = client
        self.cameras = cameras
        self._lighting = lighting
        self._view = [c.opengl_view_matrix() for c in cameras]
        self._proj = [c.opengl_projection_matrix() for c in cameras]
        self._worker = worker
        self._kept: list = [(None, None), (None, None)]   # per camera: (render key, RGB image)
        self.renders = 0    # images rendered (each camera counts one) ...
        self.reused = 0     # ... and images given again from an earlier render of the same state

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
        """RGB image (H, W, 3) uint8, C-contiguous, of camera k (rendered now, nothing kept)."""
        return rgb_of(self.camera(k))

    def image(self, k: int, q, obstacles) -> np.ndarray:
        """RGB image of camera k with the arm at ``q`` (already shown) and ``obstacles``; kept for reuse."""
        key = _key(q, obstacles)
        kept = self._reuse(key, (k,))
        if kept is not None:
            return kept[0]
        image = self.rgb(k)
        self._keep(k, key, image)
        return image

    def pair(self, q, obstacles) -> tuple[np.ndarray, np.ndarray]:
        """(left, right) RGB images; the helper (if any) renders the right one at ``q`` with ``obstacles``."""
        key = _key(q, obstacles)
        kept = self._reuse(key, (0, 1))
        if kept is not None:
            return kept
        pair = None
        if self._worker is not None:
            try:
                self._worker.request(q, obstacles.specs, obstacles.version)
                try:
                    left = self.rgb(0)
                finally:    # the helper's answer is taken even if the left render failed: a later
                    right = self._worker.result()   # result() must not read this one (a stale image)
                pair = left, right
            except RuntimeError as exc:  # the helper died: go on rendering serially
                warnings.warn(f'render helper failed ({exc}); rendering both cameras in this process',
                              stacklevel=3)
                self._worker.close()
                self._worker = None
        if pair is None:
            pair = self.rgb(0), self.rgb(1)
        for k in range(2):
            self._keep(k, key, pair[k])
        return pair

    def _reuse(self, key, cameras) -> tuple | None:
        """Copies of the images of ``cameras`` kept from a render at ``key`` (counted as reused), or None
        (nothing counted) unless each of them was kept at ``key``."""
        if any(self._kept[k][0] != key for k in cameras):
            return None
        self.reused += len(cameras)
        return tuple(self._kept[k][1].copy() for k in cameras)

    def _keep(self, k: int, key, image: np.ndarray) -> None:
        self.renders += 1
        self._kept[k] = (key, image.copy())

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
