"""The acquisition's estimation: observations -> projective model (section 6 of the paper).

Stages (each reports its reprojection residual, so a failure shows where it happens), one module
and one function each, every one returning a small dataclass the next one reads:

1. ``epipolar`` (:func:`.reconstruction.reconstruct`): F, outliers dropped, the noise level,
   the canonical cameras of eq. (3) in a well-conditioned frame, every view triangulated;
2. ``generators`` (:func:`.generators.fit_generators`): one p-rotation or p-translation
   generator per joint, accepted when its per-joint fit reaches the noise level;
3. ``upgrade`` (:func:`.frames.score_frames`): candidate metric-like rig frames (:mod:`.upgrade`),
   scored;
4. ``twists`` (:func:`.frames.prepare_start`): the joints' twists searched in a frame, the metre
   fixed by the prismatic joints, unseen markers carried to the zero reference;
5. ``bundle`` (:func:`.refinement.best_adjustment`): the shared-rig bundle adjustment
   (:mod:`.bundle`) from the best frame, the next frames and jittered restarts until it ends near
   the noise level.

No camera intrinsics, link lengths or other metric knowledge enter anywhere. The settings of every
stage are the fields of :class:`~.problem.CalibrationSettings`.

Examples
--------
>>> from projective_servo.observations import Observations
>>> result = calibrate(Observations.load('OBS.json'))      # doctest: +SKIP
>>> result.model.save('MODEL.yaml')                       # doctest: +SKIP
"""
from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from ..errors import CalibrationError, ModelFileError
from ..joints import REVOLUTE
from ..model import JointSpec, ProjectiveModel
from ..observations import Observations
from .bundle import RigState, predict, residuals, twist_generators
from .frames import score_frames
from .generators import fit_generators
from .problem import MIN_MARKERS, CalibrationSettings, Views, check_observations
from .reconstruction import Reconstruction, reconstruct
from .refinement import Attempt, best_adjustment

try:  # small dense solves: BLAS threads only contend (10x slower on a loaded 2-core machine)
    from threadpoolctl import threadpool_limits
except ImportError:  # pragma: no cover
    threadpool_limits = None

__all__ = ['MIN_MARKERS', 'CalibrationResult', 'CalibrationSettings', 'calibrate', 'check_observations',
           'poor_result_warnings']


@dataclass
class CalibrationResult:
    """The model and how each stage went.

    Attributes
    ----------
    model : ProjectiveModel
        With ``quality`` filled (per-view RMS, per-joint angle consistency, stages).
    stages : list of dict
        One entry per stage: ``name``, ``rms_px`` (reprojection RMS after the stage, where
        defined), ``seconds`` and stage-specific figures.
    state : RigState
        The shared-rig parameters the model was built from (metric-like frame).
    """

    model: ProjectiveModel
    stages: list = field(default_factory=list)
    state: RigState | None = None

    @property
    def rms(self) -> float:
        return float(self.model.quality['rms_px'])


def calibrate(observations: Observations, settings: CalibrationSettings | None = None, *,
              rng: np.random.Generator | None = None, log: Callable[[str], None] | None = None) -> CalibrationResult:
    """Estimate the projective model of rig and arm from an acquisition (section 6).

    Parameters
    ----------
    observations : Observations
        Views (q, left, right); must include the zero reference and a trial motion of each
        joint alone (any number of further views, e.g. several angles per joint).
    settings : CalibrationSettings, optional
        The stages' knobs (default: ``CalibrationSettings()``).
    rng : numpy.random.Generator, optional
        Source of the RANSAC samples of the fundamental matrix (default: seeded, deterministic).
    log : callable(str), optional
        Progress messages.

    Returns
    -------
    CalibrationResult

    Raises
    ------
    CalibrationError
        For degenerate acquisitions (see :func:`check_observations`) or when a stage fails.
    """
    settings = settings or CalibrationSettings()
    rng = rng or np.random.default_rng(0)
    with (threadpool_limits(limits=1) if threadpool_limits else contextlib.nullcontext()):
        t_start = time.perf_counter()
        views = Views.of(observations, log)
        rec = reconstruct(views, settings, rng)
        gens = fit_generators(rec, settings)
        frames = score_frames(rec, gens, settings)
        best = best_adjustment(rec, gens, frames, settings)
        return _result(rec, [rec.report, gens.report, *best.stages], best, t_start, settings)


def _angle_consistency(state, views: Views, left, right):
    """Per joint: the joint value that best explains each of its single-joint views vs the encoder."""
    dq, kinds = views.dq, views.kinds
    out = {}
    for k, name in enumerate(views.names):
        sel = np.flatnonzero(views.single[:, k])
        est = []
        for v in sel:
            def fun(x, v=v, k=k):
                d = dq[v].copy()
                d[k] = x[0]
                return residuals(state, d[None], left[v:v + 1], right[v:v + 1])
            est.append(float(least_squares(fun, [dq[v, k]], method='lm', x_scale=[0.1]).x[0]))
        enc = dq[sel, k]
        diff = np.array(est) - enc
        scale = 180 / np.pi if kinds[k] == REVOLUTE else 1.0
        out[name] = {'unit': 'deg' if kinds[k] == REVOLUTE else 'm',
                     'encoder': (enc * scale).round(6).tolist(),
                     'estimated': (np.array(est) * scale).round(6).tolist(),
                     'max_abs_difference': float(np.abs(diff).max() * scale) if len(diff) else 0.0}
    return out


def poor_result_warnings(quality: dict, q: np.ndarray, factor: float) -> list[str]:
    """Why a calibration result is poor: its RMS ``factor`` times above the noise level the epipolar
    residuals give; a view ``2 factor`` times above both that and the median view (named, worst
    first); [] for a good result."""
    sigma = max(float(quality['noise_estimate_px']), 1e-6)
    rms = float(quality['rms_px'])
    out = []
    if rms > factor * sigma:
        out.append(f'poor model: reprojection RMS {rms:.3g} px is {rms / sigma:.1f} times the noise level '
                   f'{sigma:.3g} px of the features')
    per = np.array([np.nan if v is None else v for v in quality['per_view_rms_px']], float)
    median = float(np.nanmedian(per)) if np.isfinite(per).any() else np.nan
    worst_first = sorted(np.flatnonzero(per > 2 * factor * max(sigma, median)), key=lambda v: -per[v])
    for v in worst_first:
        out.append(f'view {v} (q = {np.round(q[v], 4).tolist()}) reprojects at {per[v]:.3g} px, the median view at '
                   f'{median:.3g} px: its joint readings or its features disagree with the other views')
    return out


def _result(rec: Reconstruction, stages: list, best: Attempt, t_start: float,
            settings: CalibrationSettings) -> CalibrationResult:
    """The model of the best attempt and its quality figures (and warnings if it is poor)."""
    views, sub, recon = rec.views, best.state, best.recon
    obs = views.obs
    left, right = (x[:, recon] for x in views.only(recon))
    pl, pr = predict(sub, views.dq)
    err = np.concatenate([pl - left, pr - right], axis=1)     # (V, 2N', 2)
    quality = {
        'rms_px': best.info['rms'],
        'per_view_rms_px': [float(np.sqrt(np.nanmean(e ** 2))) if np.isfinite(e).any() else None for e in err],
        'joint_angles': _angle_consistency(sub, views, left, right),
        'views': int(obs.n_views),
        'markers_reconstructed': int(recon.sum()),
        'noise_estimate_px': rec.sigma,
        'stages': [{k: v for k, v in s.items() if k != 'joints'} | (
            {'joints': s['joints']} if 'joints' in s else {}) for s in stages],
        'seconds': time.perf_counter() - t_start,
    }
    quality['warnings'] = poor_result_warnings(quality, obs.q, settings.poor_factor)
    for warning in quality['warnings']:
        views.say(f'warning: {warning}')
    points = np.full((obs.n_markers, 4), np.nan)
    points[recon] = np.c_[sub.X, np.ones(len(sub.X))]
    try:
        model = ProjectiveModel(joints=[JointSpec(nm, kd) for nm, kd in obs.joints],
                                zero_reference=obs.zero_reference, P_left=sub.Q_left, P_right=sub.Q_right,
                                generators=twist_generators(sub), points=points, marker_ids=obs.marker_ids,
                                quality=quality)
    except ModelFileError as error:     # the optimum is no model (e.g. the cameras collapsed into one centre)
        raise CalibrationError(f'the bundle adjustment ended in a degenerate model ({error}; RMS '
                               f'{best.info["rms"]:.3f} px): more views per joint or larger trial motions') from None
    X = np.zeros((obs.n_markers, 3))
    X[recon] = sub.X
    final = RigState(sub.Q_left, sub.Q_right, sub.kinds, sub.axes, sub.axis_points, X)
    return CalibrationResult(model=model, stages=stages, state=final)
