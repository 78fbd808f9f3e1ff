"""What every stage of the calibration reads: the validated acquisition and the settings.

:func:`check_observations` refuses an acquisition no model can come from; :class:`Views` is the
acquisition with each view's joint displacement and which joints moved in it;
:class:`CalibrationSettings` holds the pipeline's knobs, declared once here.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..errors import CalibrationError
from ..joints import REVOLUTE
from ..observations import Observations

__all__ = ['MIN_MARKERS', 'CalibrationSettings', 'Views', 'check_observations']

#: Fewest markers seen in both images that a view must have (a 4x4 homography needs 5).
MIN_MARKERS = 5


@dataclass(frozen=True)
class CalibrationSettings:
    """The knobs of :func:`~projective_servo.calibration.calibrate` (defaults: the measured ones).

    Attributes
    ----------
    accept_sigma : float
        A joint's per-joint fit is accepted when its RMS is below ``accept_sigma`` times the
        noise level estimated from the epipolar residuals; its starts are tried until a fit ends
        below half that.
    directions : int
        Axis directions tried for a joint whose per-joint fit was not accepted.
    robust : bool
        Run the bundle adjustment with a soft-L1 loss first.
    max_nfev, score_nfev : int
        Evaluation limits of the bundle adjustment and of the scoring of candidate frames.
    continue_nfev : int
        An attempt of the bundle adjustment that stopped on ``max_nfev`` above the noise, but within
        twice the expected RMS, is carried on for up to this many more evaluations before the next
        start is tried (0: never).
    max_frames : int
        Candidate rig frames tried (best score first) until the bundle adjustment ends near the
        noise level.
    first_frame_score : float
        With one trial view per joint, the frame of all the generators is adjusted first when its
        score is at most this many times the optimum's expected RMS; above it, every candidate
        frame is scored first and the best-scored one is adjusted first (:mod:`.refinement`).
    min_revolute : int
        Revolute joints the upgrade uses at least: the accepted ones, completed by the
        best-fitting others.
    outlier_px : float
        Correspondences farther than this and than 5 robust sigmas (Sampson distance, px) from the
        RANSAC epipolar geometry are dropped before anything else.
    restarts, restart_seed : int
        Restarts of the bundle adjustment from jittered starts when every candidate frame stopped
        above the noise, and their seed.
    max_noise_px : float
        The calibration stops after stage 1 when the pixel noise estimated from the epipolar
        residuals is above this: no start makes a usable model of such views (doc/measurements.md,
        "Calibration").
    poor_factor : float
        The result is reported poor (``quality['warnings']``) when its RMS, or a view's, is above
        this many times the noise level.
    """

    accept_sigma: float = 2.0
    directions: int = 80
    robust: bool = True
    max_nfev: int = 200
    continue_nfev: int = 1000
    score_nfev: int = 8
    max_frames: int = 8
    first_frame_score: float = 15.0
    min_revolute: int = 3
    outlier_px: float = 3.0
    restarts: int = 6
    restart_seed: int = 20260
    max_noise_px: float = 5.0
    poor_factor: float = 3.0


def _say(_message: str) -> None:
    """The default progress log: silent."""


@dataclass(frozen=True)
class Views:
    """The acquisition as the stages see it.

    Attributes
    ----------
    obs : Observations
    dq : ndarray, shape (V, n)
        Joint displacements from the zero reference.
    moved : ndarray of bool, shape (V, n)
        The joint moved in the view (beyond the tolerances of :func:`check_observations`).
    say : callable(str)
        Progress messages.
    """

    obs: Observations
    dq: np.ndarray
    moved: np.ndarray
    say: Callable[[str], None] = field(default=_say)

    @classmethod
    def of(cls, obs: Observations, say: Callable[[str], None] | None = None) -> Views:
        """The checked views of an acquisition (CalibrationError as :func:`check_observations`)."""
        dq, moved = check_observations(obs)
        return cls(obs, dq, moved, say or _say)

    @property
    def single(self) -> np.ndarray:
        """(V, n) bool: the joint moved alone in the view."""
        return self.moved & (self.moved.sum(axis=1) == 1)[:, None]

    @property
    def zero_views(self) -> np.ndarray:
        """Indices of the views at the zero reference."""
        return np.flatnonzero(~self.moved.any(axis=1))

    @property
    def kinds(self) -> list:
        return self.obs.kinds

    @property
    def names(self) -> list:
        return self.obs.joint_names

    @property
    def n(self) -> int:
        return self.obs.n_joints

    def only(self, markers: np.ndarray):
        """``(left, right)`` (V, N, 2) with NaN for the markers not in the mask ``markers`` (N,)."""
        keep = markers[None, :, None]
        return np.where(keep, self.obs.left, np.nan), np.where(keep, self.obs.right, np.nan)

    def single_joint(self, k: int):
        """The views where joint k moved alone: (indices, dq (len, n) with only joint k nonzero)."""
        views = np.flatnonzero(self.single[:, k])
        sub_dq = np.zeros((len(views), self.n))
        sub_dq[:, k] = self.dq[views, k]
        return views, sub_dq


def _moved(dq, kinds, tol_rad, tol_m):
    tol = np.array([tol_rad if k == REVOLUTE else tol_m for k in kinds])
    return np.abs(dq) > tol


def check_observations(obs: Observations, tol_rad=1e-3, tol_m=1e-4):
    """Raise CalibrationError for an acquisition no model can come from.

    Checks: some features are finite; every view sees at least MIN_MARKERS markers in both
    images; a zero-reference view exists; every joint moved, alone, in at least one view.
    Returns (dq (V, n), moved (V, n) bool).
    """
    if not np.isfinite(obs.left).any() and not np.isfinite(obs.right).any():
        raise CalibrationError('all features are NaN: no marker was seen in any view')
    vis = obs.visible
    for v in range(obs.n_views):
        if vis[v].sum() < MIN_MARKERS:
            raise CalibrationError(f'view {v} (q = {np.round(obs.q[v], 4).tolist()}) has only {int(vis[v].sum())} '
                                   f'marker(s) seen in both images; at least {MIN_MARKERS} are needed')
    dq = obs.q - obs.zero_reference
    moved = _moved(dq, obs.kinds, tol_rad, tol_m)
    if not (~moved.any(axis=1)).any():
        raise CalibrationError('no view at the zero reference: the acquisition must include q = zero_reference')
    single = moved & (moved.sum(axis=1) == 1)[:, None]
    for k, name in enumerate(obs.joint_names):
        if not moved[:, k].any():
            raise CalibrationError(f'joint {name!r} did not move: every view has it at the zero reference '
                                   f'{obs.zero_reference[k]:.6g}')
        if not single[:, k].any():
            raise CalibrationError(f'joint {name!r} never moved alone: the protocol needs a trial motion of each '
                                   f'joint with the others at the zero reference')
    return dq, moved
