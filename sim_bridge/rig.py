"""The stereo rig from physical parameters: pinhole cameras, their 3x4 matrices, and OpenGL matrices.

Conventions
-----------
* World points are rows ``(N, 3)`` in metres; pixels are rows ``(N, 2)`` as ``(u, v)``: ``u`` to the
  right, ``v`` down, the centre of pixel (0, 0) at coordinates (0, 0) (so a W-pixel-wide image spans
  ``u`` in [-0.5, W - 0.5]).
* A camera is ``K [R | t]`` with ``R, t`` mapping world to camera coordinates (x right, y down,
  z forward along the optical axis).
* The rig is symmetric toe-in: the two optical centres lie ``baseline`` apart on the rig's x axis,
  around ``position``; each optical axis is turned inward by ``vergence / 2`` from the rig's
  forward axis, which points from ``position`` to ``look_at``.

The OpenGL projection handed to PyBullet's TinyRenderer is derived from ``K`` exactly, including the
renderer's pixel-centre convention: TinyRenderer puts pixel centres on integer window coordinates and
flips rows as ``row = H - 1 - y_window``, so the principal-point term of the v row uses ``cy + 1``
(``test_render_geometry`` checks it against the analytic projections).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from projective_servo.errors import InputError

__all__ = ['PinholeCamera', 'RigSpec', 'intrinsics_from_physical', 'look_at_rotation', 'stereo_cameras']


@dataclass(frozen=True)
class RigSpec:
    """Physical description of a symmetric stereo rig (defaults: the paper's rig).

    Attributes
    ----------
    baseline : float
        Distance between the optical centres, metres.
    vergence_deg : float
        Angle between the two optical axes, degrees (each camera is toed in by half of it).
    sensor_width_mm, sensor_height_mm : float
        CCD size (3/4": 9.6 x 7.2 mm).
    focal_length_mm : float
        Lens focal length.
    width, height : int
        Image size in pixels.
    position : (3,) float
        Midpoint of the two optical centres, world frame.
    look_at : (3,) float
        A point on the rig's forward (cyclopean) axis.
    up : (3,) float
        World direction that appears "up" in the images (need not be orthogonal to the axis).
    near, far : float
        Clipping planes of the renderer, metres.
    principal_point : (2,) float or None
        (cx, cy) in pixels; None = image centre ((W - 1) / 2, (H - 1) / 2).
    """

    baseline: float = 0.20
    vergence_deg: float = 20.0
    sensor_width_mm: float = 9.6
    sensor_height_mm: float = 7.2
    focal_length_mm: float = 12.5
    width: int = 768
    height: int = 576
    position: tuple = (1.35, 0.0, 0.55)
    look_at: tuple = (0.35, 0.0, 0.45)
    up: tuple = (0.0, 0.0, 1.0)
    near: float = 0.05
    far: float = 5.0
    principal_point: tuple | None = None

    def __post_init__(self):
        for name in ('baseline', 'sensor_width_mm', 'sensor_height_mm', 'focal_length_mm', 'near', 'far'):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InputError(f'rig: {name} must be a positive number, got {value!r}')
        if not (0.0 <= self.vergence_deg < 180.0):
            raise InputError(f'rig: vergence_deg must be in [0, 180), got {self.vergence_deg!r}')
        if int(self.width) < 8 or int(self.height) < 8:
            raise InputError(f'rig: image size {self.width}x{self.height} is too small')
        if self.far <= self.near:
            raise InputError(f'rig: far ({self.far}) must exceed near ({self.near})')
        for name in ('position', 'look_at', 'up'):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != (3,) or not np.isfinite(value).all():
                raise InputError(f'rig: {name} must be 3 finite numbers, got {getattr(self, name)!r}')
            object.__setattr__(self, name, tuple(float(x) for x in value))
        if np.linalg.norm(np.subtract(self.look_at, self.position)) < 1e-6:
            raise InputError('rig: look_at coincides with position')
        if self.principal_point is not None:
            pp = np.asarray(self.principal_point, dtype=float)
            if pp.shape != (2,) or not np.isfinite(pp).all():
                raise InputError(f'rig: principal_point must be 2 numbers, got {self.principal_point!r}')
            object.__setattr__(self, 'principal_point', (float(pp[0]), float(pp[1])))
        object.__setattr__(self, 'width', int(self.width))
        object.__setattr__(self, 'height', int(self.height))


def intrinsics_from_physical(focal_length_mm: float, sensor_width_mm: float, sensor_height_mm: float,
                             width: int, height: int, principal_point=None) -> np.ndarray:
    """Pinhole calibration matrix K (3, 3) from lens and sensor size.

    ``fx = f * W / sensor_width``, ``fy = f * H / sensor_height`` (12.5 mm on 9.6 x 7.2 mm at
    768 x 576 gives fx = fy = 1000 px); the principal point defaults to the image centre.
    """
    fx = focal_length_mm * width / sensor_width_mm
    fy = focal_length_mm * height / sensor_height_mm
    if principal_point is None:
        cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    else:
        cx, cy = principal_point
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def look_at_rotation(forward, up) -> np.ndarray:
    """Rotation (3, 3) whose rows are the camera axes (x right, y down, z = forward) in world terms.

    That is the world-to-camera rotation ``R`` of ``K [R | t]``.
    """
    z = np.asarray(forward, dtype=float)
    z = z / np.linalg.norm(z)
    up = np.asarray(up, dtype=float)
    x = np.cross(z, up)  # right = forward x up (for y down)
    if np.linalg.norm(x) < 1e-9:
        raise InputError('rig: the up direction is parallel to the optical axis')
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.vstack([x, y, z])


@dataclass(frozen=True)
class PinholeCamera:
    """One ideal pinhole camera: ``m ~ K (R X + t)``.

    Attributes
    ----------
    K : ndarray (3, 3)
    R : ndarray (3, 3)
        World-to-camera rotation.
    t : ndarray (3,)
        World-to-camera translation (camera centre C = -R^T t).
    width, height : int
    near, far : float
    name : str
    """

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int
    near: float = 0.05
    far: float = 5.0
    name: str = 'camera'
    _P: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, '_P', self.K @ np.hstack([self.R, self.t.reshape(3, 1)]))

    @property
    def P(self) -> np.ndarray:
        """The 3x4 projection matrix ``K [R | t]`` (world metres -> homogeneous pixels)."""
        return self._P.copy()

    @property
    def center(self) -> np.ndarray:
        """Optical centre (3,) in the world frame."""
        return -self.R.T @ self.t

    def depth(self, points) -> np.ndarray:
        """Depth (N,) of world points (N, 3) along the optical axis."""
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        return points @ self.R[2] + self.t[2]

    def project(self, points, clip: bool = True) -> np.ndarray:
        """Pixels (N, 2) of world points (N, 3).

        With ``clip``, points with depth <= ``near`` or projecting outside the image
        (u outside [-0.5, W - 0.5] or v outside [-0.5, H - 0.5]) give a NaN row.
        """
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        m = points @ self._P[:, :3].T + self._P[:, 3]
        with np.errstate(divide='ignore', invalid='ignore'):
            uv = m[:, :2] / m[:, 2:3]
        if clip:
            z = self.depth(points)
            bad = (z <= self.near) | ~np.isfinite(uv).all(axis=1)
            bad |= (uv[:, 0] < -0.5) | (uv[:, 0] > self.width - 0.5)
            bad |= (uv[:, 1] < -0.5) | (uv[:, 1] > self.height - 0.5)
            uv[bad] = np.nan
        return uv

    def opengl_view_matrix(self) -> list:
        """PyBullet view matrix (16 floats, column-major): world -> OpenGL eye (y up, z backward)."""
        view = np.eye(4)
        view[:3, :3] = self.R
        view[:3, 3] = self.t
        view = np.diag([1.0, -1.0, -1.0, 1.0]) @ view
        return view.T.reshape(-1).tolist()

    def opengl_projection_matrix(self) -> list:
        """PyBullet projection matrix (16 floats, column-major) equal to K for TinyRenderer.

        Row-major it is::

            [2 fx / W,  -2 s / W,  1 - 2 cx / W,        0]
            [0,         2 fy / H,  2 (cy + 1) / H - 1,  0]
            [0,         0,         -(f + n) / (f - n),  -2 f n / (f - n)]
            [0,         0,         -1,                  0]

        The ``cy + 1`` is TinyRenderer's row flip (``row = H - 1 - y_window``), not a typo.
        """
        K, w, h, n, f = self.K, self.width, self.height, self.near, self.far
        proj = np.array([
            [2 * K[0, 0] / w, -2 * K[0, 1] / w, 1 - 2 * K[0, 2] / w, 0.0],
            [0.0, 2 * K[1, 1] / h, 2 * (K[1, 2] + 1) / h - 1, 0.0],
            [0.0, 0.0, -(f + n) / (f - n), -2 * f * n / (f - n)],
            [0.0, 0.0, -1.0, 0.0],
        ])
        return proj.T.reshape(-1).tolist()


def stereo_cameras(rig: RigSpec) -> tuple[PinholeCamera, PinholeCamera]:
    """The left and right cameras of a symmetric toe-in rig (see the module docstring)."""
    K = intrinsics_from_physical(rig.focal_length_mm, rig.sensor_width_mm, rig.sensor_height_mm,
                                 rig.width, rig.height, rig.principal_point)
    position = np.asarray(rig.position, dtype=float)
    forward = np.asarray(rig.look_at, dtype=float) - position
    R_rig = look_at_rotation(forward, rig.up)  # rows: rig x (right), y (down), z (forward)
    right_axis, down_axis, forward_axis = R_rig
    half = np.radians(rig.vergence_deg) / 2.0
    cameras = []
    for name, sign in (('left', -1.0), ('right', 1.0)):
        center = position + sign * rig.baseline / 2.0 * right_axis
        # toe in: the left camera turns right (towards +x), the right camera turns left
        axis = np.cos(half) * forward_axis - sign * np.sin(half) * right_axis
        x = np.cross(down_axis, axis)
        x /= np.linalg.norm(x)
        y = np.cross(axis, x)
        R = np.vstack([x, y, axis])
        cameras.append(PinholeCamera(K=K.copy(), R=R, t=-R @ center, width=rig.width, height=rig.height,
                                     near=rig.near, far=rig.far, name=name))
    return cameras[0], cameras[1]
