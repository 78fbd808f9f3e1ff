"""Stereo feature frames and their wire layout (the ``/stereo/features`` contract).

A frame holds, for each configured marker, its pixel position in the left and the right image,
NaN where the marker is not seen. On the ROS graph a frame is a ``sensor_msgs/PointCloud2``
with ``header.stamp`` = the images' stamp, ``height = 1``, ``width = N`` and the fields

====================  =========  ======
field                 datatype   offset
====================  =========  ======
``id``                UINT32     0
``u_left``            FLOAT64    4
``v_left``            FLOAT64    12
``u_right``           FLOAT64    20
``v_right``           FLOAT64    28
====================  =========  ======

(``point_step = 36``, little endian). This module packs and unpacks that layout without ROS;
:mod:`projective_servo.nodes.conversions` wraps it into messages. Readers look fields up by
name, so a producer may add fields or pad points.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .projection import stack_views

__all__ = ['StereoFeatures', 'FIELDS', 'POINT_DTYPE', 'POINT_STEP', 'pack_points', 'unpack_points']

#: (name, PointField datatype code, offset): UINT32 = 6, FLOAT64 = 8.
FIELDS = (('id', 6, 0), ('u_left', 8, 4), ('v_left', 8, 12), ('u_right', 8, 20), ('v_right', 8, 28))
POINT_STEP = 36
POINT_DTYPE = np.dtype({'names': [f[0] for f in FIELDS],
                        'formats': ['<u4', '<f8', '<f8', '<f8', '<f8'],
                        'offsets': [f[2] for f in FIELDS], 'itemsize': POINT_STEP})
_NUMPY_OF_DATATYPE = {1: 'i1', 2: 'u1', 3: 'i2', 4: 'u2', 5: 'i4', 6: 'u4', 7: 'f4', 8: 'f8'}


@dataclass(frozen=True)
class StereoFeatures:
    """One stereo feature frame.

    Attributes
    ----------
    stamp : float
        Stamp of the image pair, seconds (``sec + nanosec * 1e-9``).
    ids : ndarray, shape (N,), uint32
        Marker ids, in the configured marker order; distinct (a frame naming an id twice is refused).
    left, right : ndarray, shape (N, 2)
        Pixel coordinates (u, v) in each image; a row of NaN where the marker is not seen.
    """

    stamp: float
    ids: np.ndarray
    left: np.ndarray
    right: np.ndarray

    def __post_init__(self):
        ids = np.asarray(self.ids, dtype=np.uint32).reshape(-1)
        left = np.asarray(self.left, dtype=float).reshape(-1, 2)
        right = np.asarray(self.right, dtype=float).reshape(-1, 2)
        if not (len(ids) == len(left) == len(right)):
            raise InputError(f'features: {len(ids)} ids but {len(left)} left and {len(right)} right points')
        if np.isinf(left).any() or np.isinf(right).any():
            raise InputError('features: infinite pixel coordinates (use NaN for unseen markers)')
        unique, counts = np.unique(ids, return_counts=True)
        if (counts > 1).any():
            raise InputError(f'features: marker id(s) {unique[counts > 1].tolist()} appear more than once in '
                             'one frame (which copy is the marker?)')
        object.__setattr__(self, 'ids', ids)
        object.__setattr__(self, 'left', left)
        object.__setattr__(self, 'right', right)

    @property
    def visible(self) -> np.ndarray:
        """Boolean mask (N,): the marker is seen in both images."""
        return np.isfinite(self.left).all(axis=1) & np.isfinite(self.right).all(axis=1)

    def select(self, ids) -> 'StereoFeatures':
        """The frame restricted to ``ids`` (in that order); ids absent from the frame become NaN."""
        ids = np.asarray(ids, dtype=np.uint32).reshape(-1)
        index = {int(i): k for k, i in enumerate(self.ids)}
        left = np.full((len(ids), 2), np.nan)
        right = np.full((len(ids), 2), np.nan)
        for row, i in enumerate(ids):
            k = index.get(int(i))
            if k is not None:
                left[row], right[row] = self.left[k], self.right[k]
        return StereoFeatures(self.stamp, ids, left, right)

    def stack(self) -> np.ndarray:
        """The measurement vector (4N,), ordered per marker as (u_left, v_left, u_right, v_right)."""
        return stack_views(self.left, self.right)


def pack_points(features: StereoFeatures) -> bytes:
    """The PointCloud2 ``data`` bytes of a frame (``width = N``, ``point_step = 36``)."""
    points = np.zeros(len(features.ids), dtype=POINT_DTYPE)
    points['id'] = features.ids
    points['u_left'], points['v_left'] = features.left[:, 0], features.left[:, 1]
    points['u_right'], points['v_right'] = features.right[:, 0], features.right[:, 1]
    return points.tobytes()


def unpack_points(fields, point_step: int, width: int, height: int, data, stamp: float = 0.0,
                  is_bigendian: bool = False) -> StereoFeatures:
    """Decode PointCloud2 parts into a frame; fields are looked up by name.

    Parameters
    ----------
    fields : iterable of objects with ``name``, ``offset``, ``datatype``, ``count``
        The cloud's PointFields (sensor_msgs or rosbags message objects both work).
    point_step, width, height : int
    data : bytes-like (bytes, array.array, memoryview, uint8 ndarray)

    Raises
    ------
    InputError
        If a required field is missing, has a non-numeric type, or data has the wrong size.
    """
    by_name = {f.name: f for f in fields}
    missing = [name for name, _, _ in FIELDS if name not in by_name]
    if missing:
        raise InputError(f'features cloud lacks field(s) {missing}; has {sorted(by_name)}')
    count = int(width) * int(height)
    buffer = np.frombuffer(memoryview(data).cast('B') if not isinstance(data, np.ndarray) else data,
                           dtype=np.uint8)
    if point_step <= 0 or len(buffer) != count * point_step:
        raise InputError(f'features cloud data has {len(buffer)} bytes, expected '
                         f'{count} points x point_step {point_step}')
    names, formats, offsets = [], [], []
    order = '>' if is_bigendian else '<'
    for name, _, _ in FIELDS:
        f = by_name[name]
        code = _NUMPY_OF_DATATYPE.get(int(f.datatype))
        if code is None:
            raise InputError(f'features field {name!r} has unsupported datatype {f.datatype}')
        if int(f.offset) + np.dtype(code).itemsize > point_step:
            raise InputError(f'features field {name!r} at offset {f.offset} exceeds point_step {point_step}')
        names.append(name)
        formats.append(order + code)
        offsets.append(int(f.offset))
    dtype = np.dtype({'names': names, 'formats': formats, 'offsets': offsets, 'itemsize': int(point_step)})
    points = buffer.view(dtype) if count else np.zeros(0, dtype=dtype)
    left = np.column_stack([points['u_left'], points['v_left']]).astype(float)
    right = np.column_stack([points['u_right'], points['v_right']]).astype(float)
    return StereoFeatures(float(stamp), points['id'].astype(np.uint32), left, right)
