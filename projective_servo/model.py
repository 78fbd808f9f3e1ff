"""The projective model of a rig and an arm, and its file ``projective_servo/model/v1``.

A model holds what the acquisition phase learns (section 6): the camera pair ``P_left``,
``P_right`` (3x4), one generator per joint (4x4, per rad or per m) at the zero reference
``q0``, and the projective points of the markers at ``q0``. Predictions follow eqs. (26), (34), (3):

    M(q) = prod_k exp((q_k - q0_k) G_k) M0,    m = P M.

MODEL.yaml layout::

    format: projective_servo/model/v1
    joints: [{name: joint_1, type: revolute}, ...]
    zero_reference: [q0_1, ...]              # rad or m
    P_left: [[...4], [...4], [...4]]
    P_right: [[...4], [...4], [...4]]
    generators: [[[...4] x 4], ...]          # one 4x4 per joint
    quality: {...}                           # free-form figures
    marker_count: N                          # optional: how many points follow
    points: [[x, y, z, w] or null, ...]      # one per marker, null if never reconstructed
    marker_ids: [0, 1, ...]                  # optional, default 0..N-1 (required with marker_count)
    checksum: sha256:...                     # optional, last line: SHA-256 of the text before it

The model writes ``marker_count`` before the points and ``marker_ids`` after them, so a file cut
anywhere (even at a line break inside ``points``) is an error, never a smaller model; the
``checksum`` line makes damage or an edit in place an error too (delete the line to accept a
hand edit). Files without these keys (older files) are read as before.

Examples
--------
>>> model = ProjectiveModel.load('MODEL.yaml')          # doctest: +SKIP
>>> left, right = model.predict(model.zero_reference)   # doctest: +SKIP
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .chain import element_displacements, images_and_jacobian, tip_displacement
from .errors import InputError, ModelFileError
from .files import check_document, load_text, parse_yaml, write_atomic
from .joints import JOINT_TYPES, check_generator, revolute_mask
from .projection import MarkerIndex, pixels, project

__all__ = ['FORMAT', 'JointSpec', 'ProjectiveModel']

FORMAT = 'projective_servo/model/v1'
#: relative tolerance on G^3 = -G (revolute) and G^2 = 0 (prismatic) when a model is built or loaded
GENERATOR_RTOL = 1e-6
#: the largest |zero_reference| accepted (rad or m): beyond it q - q0 loses every digit of a joint reading
JOINT_VALUE_LIMIT = 1e6
#: a camera matrix whose smallest singular value is below this fraction of its largest has rank < 3
CAMERA_RANK_RTOL = 1e-9
_CHECKSUM_KEY = 'checksum: sha256:'


@dataclass(frozen=True)
class JointSpec:
    """A joint of the chain: its name (as on /joint_states) and type ('revolute' | 'prismatic')."""

    name: str
    type: str

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ModelFileError(f'joint name must be a non-empty string, got {self.name!r}')
        if self.type not in JOINT_TYPES:
            raise ModelFileError(f'joint {self.name!r}: type must be one of {JOINT_TYPES}, got {self.type!r}')


def _numbers_only(value, name) -> None:
    """Nested lists of numbers (None allowed where ``value`` says so): YAML ``true`` is no number."""
    if isinstance(value, bool):
        raise ModelFileError(f'{name}: {value!r} is not a number')
    if isinstance(value, (list, tuple)):
        for k, v in enumerate(value):
            _numbers_only(v, f'{name}[{k}]')
    elif value is not None and not isinstance(value, (int, float, np.number, np.ndarray)):
        raise ModelFileError(f'{name}: {value!r} is not a number')


def _camera(value, name) -> np.ndarray:
    P = _matrix(value, (3, 4), name)
    s = np.linalg.svd(P, compute_uv=False)
    if s[0] == 0 or s[2] < CAMERA_RANK_RTOL * s[0]:
        raise ModelFileError(f'{name}: a camera matrix must have rank 3, its singular values are {s.tolist()}')
    return P


def _centre(P: np.ndarray) -> np.ndarray:
    """The camera centre: the unit null vector of P (3x4)."""
    return np.linalg.svd(P)[2][-1]


def _matrix(value, shape, name) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ModelFileError(f'{name}: not a numeric array ({exc})') from None
    if arr.shape != shape:
        raise ModelFileError(f'{name}: expected shape {shape}, got {arr.shape}')
    if not np.isfinite(arr).all():
        raise ModelFileError(f'{name}: contains NaN or inf')
    return arr


@dataclass
class ProjectiveModel:
    """Projective kinematic model of a stereo rig and an articulated chain.

    Array fields accept anything array-like and are stored as float ndarrays after validation.

    Attributes
    ----------
    joints : list of JointSpec, length n
    zero_reference : ndarray, shape (n,)
    P_left, P_right : ndarray, shape (3, 4)
    generators : ndarray, shape (n, 4, 4)
    points : ndarray, shape (N, 4)
        Zero-reference marker points; a row of NaN for a marker never reconstructed.
    marker_ids : ndarray, shape (N,), int
    quality : dict
    """

    joints: list
    zero_reference: Any
    P_left: Any
    P_right: Any
    generators: Any
    points: Any
    marker_ids: Any = None
    quality: dict = field(default_factory=dict)

    def __post_init__(self):
        self.joints = [j if isinstance(j, JointSpec) else JointSpec(**j) for j in self.joints]
        n = len(self.joints)
        if n == 0:
            raise ModelFileError('joints: the model has no joints')
        names = [j.name for j in self.joints]
        if len(set(names)) != n:
            raise ModelFileError(f'joints: duplicate joint names in {names}')
        self.zero_reference = _matrix(self.zero_reference, (n,), 'zero_reference')
        if np.abs(self.zero_reference).max() > JOINT_VALUE_LIMIT:
            raise ModelFileError(f'zero_reference: {self.zero_reference.tolist()} has a value beyond '
                                 f'{JOINT_VALUE_LIMIT:g} (rad or m): not a joint reading')
        self.P_left = _camera(self.P_left, 'P_left')
        self.P_right = _camera(self.P_right, 'P_right')
        centres = np.stack([_centre(self.P_left), _centre(self.P_right)])
        if np.linalg.svd(centres, compute_uv=False)[1] < CAMERA_RANK_RTOL:
            raise ModelFileError('P_left, P_right: the two cameras have the same centre (no stereo baseline)')
        self.generators = _matrix(self.generators, (n, 4, 4), 'generators')
        for k, (G, joint) in enumerate(zip(self.generators, self.joints)):
            with np.errstate(over='ignore', invalid='ignore'):
                finite = np.isfinite(G @ G @ G).all()
            try:
                if not finite:
                    raise InputError(f'entries up to {np.abs(G).max():.3g} overflow G^3: not a generator')
                check_generator(G, joint.type, rtol=GENERATOR_RTOL)
            except InputError as exc:
                raise ModelFileError(f'generators[{k}] (joint {joint.name!r}, {joint.type}): {exc}') from None
        pts = np.array(self.points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 4 or len(pts) == 0:
            raise ModelFileError(f'points: expected shape (N, 4) with N >= 1, got {pts.shape}')
        if np.isinf(pts).any():
            raise ModelFileError('points: contains inf')
        partial = np.isnan(pts).any(axis=1) & ~np.isnan(pts).all(axis=1)
        if partial.any():
            raise ModelFileError(f'points: rows {np.flatnonzero(partial).tolist()} are partly NaN')
        self.points = pts
        ids = np.arange(len(pts)) if self.marker_ids is None else np.asarray(self.marker_ids)
        if ids.shape != (len(pts),) or not np.issubdtype(ids.dtype, np.integer) or len(set(ids.tolist())) != len(ids):
            raise ModelFileError(f'marker_ids: expected {len(pts)} distinct integers, got {self.marker_ids!r}')
        self.marker_ids = ids.astype(int)
        self.quality = dict(self.quality or {})
        self._generators_sq = self.generators @ self.generators
        self._revolute = revolute_mask(self.kinds)
        self._known = np.isfinite(self.points).all(axis=1)
        self._cameras = np.concatenate([self.P_left, self.P_right])          # (6, 4)
        self._last: tuple = (None, None, None)  # (q and rows, images, J) of the last Jacobian evaluated
        self._index = MarkerIndex(self.marker_ids, 'the model')

    # -- properties -------------------------------------------------------------------------
    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def kinds(self) -> list[str]:
        return [j.type for j in self.joints]

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def known(self) -> np.ndarray:
        """Boolean mask (N,) of markers with a reconstructed point."""
        return self._known.copy()

    # -- evaluation -------------------------------------------------------------------------
    # check=False (the fast path of the model law, which checks its inputs once per frame): ``q`` must be
    # a finite float array of the model's joints, ``markers`` known ids; nothing is checked.
    def _dq(self, q, check: bool = True, batch: bool = False) -> np.ndarray:
        if not check:
            return q - self.zero_reference
        q = np.asarray(q, dtype=float)
        if not (batch and q.ndim == 2):
            q = q.reshape(-1)
        if q.shape[-1:] != (self.n_joints,):
            raise InputError(f'q must have {self.n_joints} values ({self.joint_names}), got {q.shape[-1]}')
        if not np.isfinite(q).all():
            raise InputError(f'q contains NaN or inf: {q}')
        return q - self.zero_reference

    def indices(self, markers=None) -> np.ndarray:
        """Row indices of the marker ids ``markers`` (None: all markers); InputError for unknown ids."""
        return self._index(markers)

    def element_displacements(self, q) -> np.ndarray:
        """``HH_1 ... HH_n`` at joint values ``q`` (eq. 34), shape (n, 4, 4)."""
        return element_displacements(self.generators, self.kinds, self._dq(q))

    def points_at(self, q, markers=None) -> np.ndarray:
        """Projective marker points ``M(q)``, shape (len(markers), 4); NaN rows for unknown points."""
        H = tip_displacement(self.generators, self._revolute, self._dq(q), self._generators_sq, check=False)
        return self.points[self.indices(markers)] @ H.T

    def predict(self, q, markers=None):
        """Predicted pixels ``(left, right)``, each (N, 2), NaN for unknown points (eqs. 34, 3)."""
        M = self.points_at(q, markers)
        return project(self.P_left, M), project(self.P_right, M)

    def predict_stack(self, q, markers=None, *, check: bool = True) -> np.ndarray:
        """Predicted pixels stacked per marker as (u_l, v_l, u_r, v_r) (the order of
        :func:`~.projection.stack_views`), shape (4 * len(markers),); for ``q`` of shape (T, n), T
        configurations at once (one batched product of exponentials), shape (T, 4 * len(markers)). NaN for
        unknown points (eqs. 34, 3). The images of the last point whose Jacobian was evaluated are kept (a
        servo asks for J(q), then for m(q)): asked again, they are a copy of those."""
        dq = self._dq(q, check, batch=True)
        idx = self.indices(markers)
        if dq.ndim == 1:
            key, last = (dq.tobytes(), idx.tobytes()), self._last
            if key == last[0]:
                return last[1].copy()
        H = tip_displacement(self.generators, self._revolute, dq, self._generators_sq, check=False)
        M = self.points[idx] @ np.swapaxes(H, -1, -2)                       # (..., k, 4)
        m = (M @ self._cameras.T).reshape(M.shape[:-1] + (2, 3))            # per marker, per camera: P M
        return pixels(m).reshape(M.shape[:-2] + (-1,))                      # per marker (u_l, v_l, u_r, v_r)

    def image_jacobian(self, q, markers=None, *, check: bool = True) -> np.ndarray:
        """Stereo image Jacobian (eq. 46) at ``q``, shape (4 * len(markers), n).

        Rows per marker (u_left, v_left, u_right, v_right). ``markers`` are marker ids; an id
        whose point was never reconstructed raises InputError when named explicitly, and gives
        NaN rows when ``markers`` is None.
        """
        return self.predict_and_jacobian(q, markers, check=check)[1]

    def predict_and_jacobian(self, q, markers=None, *, check: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predict_stack` and :meth:`image_jacobian` at ``q`` (n,) from one product of exponentials."""
        idx = self._rows(markers, check)
        dq = self._dq(q, check)
        key, last = (dq.tobytes(), idx.tobytes()), self._last
        if key == last[0]:
            return last[1].copy(), last[2].copy()
        s, J = images_and_jacobian(self.P_left, self.P_right, self.generators, self._revolute, dq,
                                   self.points[idx], self._generators_sq, check=False)
        self._last = (key, s, J)
        return s.copy(), J.copy()

    def _rows(self, markers, check: bool) -> np.ndarray:
        """Rows of ``markers``; with ``check``, InputError for a named marker without a reconstructed point."""
        idx = self.indices(markers)
        if check and markers is not None and not self._known[idx].all():
            bad = self.marker_ids[idx][~self._known[idx]].tolist()
            raise InputError(f'marker ids {bad} have no reconstructed point in the model')
        return idx

    # -- files ------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            'format': FORMAT,
            'joints': [{'name': j.name, 'type': j.type} for j in self.joints],
            'zero_reference': self.zero_reference.tolist(),
            'P_left': self.P_left.tolist(),
            'P_right': self.P_right.tolist(),
            'generators': self.generators.tolist(),
            'quality': _plain(self.quality),
            'marker_count': int(len(self.points)),
            'points': [None if not np.isfinite(p).all() else p.tolist() for p in self.points],
            'marker_ids': self.marker_ids.tolist(),
        }

    def to_yaml(self) -> str:
        """The MODEL.yaml text, ending with its ``checksum`` line."""
        text = yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None, width=120)
        return text + _CHECKSUM_KEY + hashlib.sha256(text.encode()).hexdigest() + '\n'

    @classmethod
    def from_dict(cls, data) -> ProjectiveModel:
        check_document(data, 'model', FORMAT, ('joints', 'zero_reference', 'P_left', 'P_right', 'generators', 'points'))
        for key in ('zero_reference', 'P_left', 'P_right', 'generators', 'points'):
            _numbers_only(data[key], key)
        joints = data['joints']
        if not isinstance(joints, list) or not all(isinstance(j, dict) for j in joints):
            raise ModelFileError('joints: expected a list of {name, type} mappings')
        for k, j in enumerate(joints):
            if set(j) - {'name', 'type'} or 'name' not in j or 'type' not in j:
                raise ModelFileError(f'joints[{k}]: expected keys name and type, got {sorted(j)}')
        points = data['points']
        if not isinstance(points, list):
            raise ModelFileError('points: expected a list')
        rows = []
        for k, p in enumerate(points):
            if p is None:
                rows.append([np.nan] * 4)
            elif isinstance(p, list) and len(p) == 4 and all(isinstance(x, (int, float)) for x in p):
                rows.append(p)
            else:
                raise ModelFileError(f'points[{k}]: expected 4 numbers or null, got {p!r}')
        quality = data.get('quality') or {}
        if not isinstance(quality, dict):
            raise ModelFileError('quality: expected a mapping')
        count = data.get('marker_count')
        if count is not None and (not isinstance(count, int) or isinstance(count, bool) or count != len(rows)):
            raise ModelFileError(f'points: {len(rows)} points but marker_count says {count!r} (file cut or edited?)')
        if count is not None and data.get('marker_ids') is None:
            raise ModelFileError('marker_ids: missing (the file has a marker_count, so it was cut or edited)')
        return cls(joints=[JointSpec(**j) for j in joints], zero_reference=data['zero_reference'],
                   P_left=data['P_left'], P_right=data['P_right'], generators=data['generators'],
                   points=rows, marker_ids=data.get('marker_ids'), quality=quality)

    @classmethod
    def from_yaml(cls, text: str) -> ProjectiveModel:
        """Parse MODEL.yaml text; its ``checksum`` line, when there, must match (see the module doc)."""
        data = parse_yaml(text, 'model')
        model = cls.from_dict(data)  # the most specific error first, then the checksum
        _check_integrity(text, data)
        return model

    @classmethod
    def load(cls, path) -> ProjectiveModel:
        return load_text(path, 'model', cls.from_yaml)

    def save(self, path) -> Path:
        """Write the model atomically (temporary file, fsync, rename): a failure leaves the old file."""
        return write_atomic(path, self.to_yaml())

    def summary(self) -> str:
        """One paragraph: views, reprojection RMS, per joint the estimated trial angle(s) vs the encoder's.

        Each joint reads e.g. ``joint1 15.02 deg (encoder 15.00)`` (several trial angles: ``/``-separated,
        in view order; prismatic joints in m), then the largest |estimated - encoder| and its joint.
        """
        q = self.quality
        parts: list[str] = []
        worst_by_unit: dict[str, tuple[float, str]] = {}
        for name, fig in q.get('joint_angles', {}).items():
            unit = fig.get('unit', 'deg')
            parts.append(f'{name} {_values_text(fig.get("estimated", []), unit)} {unit} '
                         f'(encoder {_values_text(fig.get("encoder", []), unit)})')
            diff = float(fig.get('max_abs_difference', np.nan))
            if unit not in worst_by_unit or diff > worst_by_unit[unit][0]:
                worst_by_unit[unit] = (diff, name)
        largest = ''.join(f'largest |estimated - encoder| {d:.3g} {u} ({nm}); '
                          for u, (d, nm) in worst_by_unit.items())
        worst = max((v for v in q.get('per_view_rms_px', []) if v is not None), default=0.0)
        warnings = ''.join(f' WARNING: {w}.' for w in q.get('warnings', []))
        noise = q.get('noise_estimate_px', float('nan'))
        return (f'calibrated from {q.get("views")} views of {q.get("markers_reconstructed")} markers: '
                f'reprojection RMS {q.get("rms_px", float("nan")):.3f} px (noise estimate {noise:.3f} px), '
                f'worst per-view RMS {worst:.3f} px; '
                f'estimated trial angle vs encoder angle per joint: {", ".join(parts)}; {largest}'
                f'{q.get("seconds", 0):.1f} s of estimation.{warnings}')


def _values_text(values, unit) -> str:
    fmt = '.2f' if unit == 'deg' else '.4f'
    return '/'.join(f'{float(x):{fmt}}' for x in values) or '-'


def _check_integrity(text: str, data: dict) -> None:
    """A ``checksum`` key must be the last line and hold the SHA-256 of the text before it."""
    if 'checksum' not in data:
        return
    body, sep, last = text.rstrip('\n').rpartition('\n')
    if not last.startswith(_CHECKSUM_KEY):
        raise ModelFileError('checksum: must be the last line, as "checksum: sha256:<hex>"')
    expected = last[len(_CHECKSUM_KEY):].strip()
    if hashlib.sha256((body + sep).encode()).hexdigest() != expected:
        raise ModelFileError('checksum mismatch: the file was damaged or edited in place '
                             '(delete the checksum line to accept a hand edit)')


def _plain(value):
    """Quality figures -> YAML-safe builtins (numpy scalars and arrays to lists and floats)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value
