"""Stage 5 of the calibration: the shared-rig bundle adjustment from the best start (section 6).

The bundle adjustment (:mod:`.bundle`, soft-L1 then least squares) runs from the first scored
frame's start (stage 3 scores the frame of all the generators first); if it stops above the noise
level, the other candidate frames are scored (:func:`.frames.score_remaining`), the best-scored one
is tried, then the others are prepared (stages 3-4) and tried in the order of their start RMS; if
every frame stops above the noise, it restarts from seeded jittered copies of the best-scored start
(a one-revolute-joint chain's start is so loosely determined that last-bit rounding could decide
the basin).

With one trial view per joint (the paper's protocol) the other frames are scored before the first
adjustment when the first frame's score is above ``first_frame_score`` (15) times the optimum's
expected RMS. Over bench_calibration's 120 calibrations of that protocol (2026-12-25), each of the
24 first frames whose adjustment ended above the noise (at 1 px: 19 of 20 analytic seeds; 3-12 s
of soft-L1 and least-squares runs each, on a loaded machine) scored above 16x, and 30 of the 96 that
reached the noise did; scoring the other 30 frames of 7 views costs about 0.7 s. With more views
per joint the first frame failed 3 times in 120 (multi-angle, 0.5 and 1 px) and scoring the others
costs more (bench_calibration_scenes' continuous sweeps: 1-1.5 s more of 2-4 s), so there they are
scored only after it failed.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from ..joints import REVOLUTE
from .bundle import RigState, bundle_adjust
from .frames import FrameCandidates, Start, prepare_start, score_remaining
from .generators import Generators
from .problem import CalibrationSettings
from .reconstruction import Reconstruction

__all__ = ['Attempt', 'adjust', 'best_adjustment', 'continued', 'expected_rms']


@dataclass(frozen=True, eq=False)
class Attempt:
    """One bundle adjustment: its optimum and the stage entries that led to it.

    Attributes
    ----------
    state : RigState
        The optimum over the reconstructed markers ``recon`` (its ``X`` has one row per such marker).
    info : dict
        :func:`.bundle.bundle_adjust`'s ``rms``, ``nfev``, ``status`` of the final (least-squares) run.
    recon : ndarray of bool, shape (N,)
    stages : list of dict
        ``upgrade``, ``twists`` and ``bundle`` entries of the result's ``stages``.
    frame_used : int
        1 for the best-scored frame, then the other frames and the restarts in the order tried.
    """

    state: RigState
    info: dict
    recon: np.ndarray
    stages: list
    frame_used: int = 1


def _conditioned(state: RigState):
    """The state in a well-conditioned gauge for the solver (its points' centroid at the origin, their
    mean distance from it 1), and the map back to the given gauge."""
    centre = state.X.mean(axis=0)
    scale = np.sqrt(((state.X - centre) ** 2).sum(axis=1)).mean()
    return state.similarity(1.0 / scale, centre), lambda s: s.similarity(scale, -centre / scale)


def adjust(rec: Reconstruction, start: Start, settings: CalibrationSettings) -> Attempt:
    """Stage 5 from a prepared start: the global shared-rig bundle adjustment over every view."""
    t0 = time.perf_counter()
    state, recon, dq = start.state, start.recon, rec.views.dq
    left, right = (x[:, recon] for x in rec.views.only(recon))
    sub = RigState(state.Q_left, state.Q_right, state.kinds, state.axes, state.axis_points, state.X[recon])
    sub, back = _conditioned(sub)
    info_r = None
    if settings.robust:
        sub, info_r = bundle_adjust(sub, dq, left, right, loss='soft_l1', f_scale=max(3 * rec.sigma, 0.1),
                                    max_nfev=settings.max_nfev)
    sub, info = _least_squares(rec, sub, back, recon, settings.max_nfev)
    stage = {'name': 'bundle', 'rms_px': info['rms'], 'robust_rms_px': info_r['rms'] if info_r else None,
             'nfev': info['nfev'] + (info_r['nfev'] if info_r else 0), 'seconds': time.perf_counter() - t0}
    rec.views.say(f'bundle adjustment: {info["rms"]:.3f} px')
    return Attempt(sub, info, recon, list(start.stages) + [stage])


def _least_squares(rec: Reconstruction, sub: RigState, back, recon: np.ndarray, max_nfev: int):
    """The least-squares run from ``sub`` (in the solver's gauge, ``back`` the map to the start's) over the
    markers ``recon``: (its optimum in the start's scale and origin, :func:`.bundle.bundle_adjust`'s info)."""
    left, right = (x[:, recon] for x in rec.views.only(recon))
    sub, info = bundle_adjust(sub, rec.views.dq, left, right, max_nfev=max_nfev)
    return back(sub).with_unit_prismatic(), info


def continued(rec: Reconstruction, attempt: Attempt, settings: CalibrationSettings) -> Attempt:
    """The least-squares adjustment of ``attempt`` carried on from where it stopped on its evaluation
    limit (``status`` 0), up to ``settings.continue_nfev`` more evaluations; ``attempt`` itself when it
    had converged or when carrying on does not lower its RMS. :func:`best_adjustment` carries on an
    attempt that stopped above the noise but within twice the expected RMS before it tries the next start.

    At 1 px noise a poorly determined start (the paper's one motion per joint) can need several times
    ``max_nfev`` to reach its optimum: stopped at the limit, an attempt looks like a local minimum above
    the noise and every other frame and restart is tried, each stopped at the limit too."""
    if attempt.info['status'] != 0 or settings.continue_nfev <= 0:
        return attempt
    t0 = time.perf_counter()
    sub, back = _conditioned(attempt.state)
    state, info = _least_squares(rec, sub, back, attempt.recon, settings.continue_nfev)
    if not info['rms'] < attempt.info['rms']:
        return attempt
    rec.views.say(f'bundle adjustment carried on from its evaluation limit: {attempt.info["rms"]:.3f} -> '
                  f'{info["rms"]:.3f} px')
    stage = dict(attempt.stages[-1], rms_px=info['rms'], nfev=attempt.stages[-1]['nfev'] + info['nfev'],
                 continued_nfev=info['nfev'], seconds=attempt.stages[-1]['seconds'] + time.perf_counter() - t0)
    return replace(attempt, state=state, info=info, stages=list(attempt.stages[:-1]) + [stage])


def expected_rms(rec: Reconstruction) -> float:
    """The residual RMS the optimum should have: ``sigma sqrt(1 - d / m)`` (H&Z Result 5.2), d the
    model's degrees of freedom (cameras 2 x 11, a line per revolute axis, a vector per prismatic
    joint, the points, less the similarity gauge), m the observed coordinates."""
    obs = rec.views.obs
    d_model = 22 + sum(4 if kd == REVOLUTE else 3 for kd in obs.kinds) + 3 * int(obs.visible.any(axis=0).sum()) - 7
    m_obs = int(np.isfinite(obs.left).all(axis=2).sum() + np.isfinite(obs.right).all(axis=2).sum()) * 2
    return float(rec.sigma * np.sqrt(max(1.0 - d_model / max(m_obs, 1), 0.05)))


def _jittered(state: RigState, i: int, jitter: np.random.Generator) -> RigState:
    """The i-th (0-based) jittered copy of a start: cameras by 1e-3 (i + 1), twists by 0.05 (i + 1)."""
    size = 0.05 * (i + 1)
    spread = float(np.nanstd(state.X)) or 1.0
    return RigState(state.Q_left * (1 + 1e-3 * (i + 1) * jitter.normal(size=state.Q_left.shape)),
                    state.Q_right * (1 + 1e-3 * (i + 1) * jitter.normal(size=state.Q_right.shape)),
                    state.kinds, state.axes + size * jitter.normal(size=state.axes.shape),
                    state.axis_points + size * spread * jitter.normal(size=state.axis_points.shape),
                    state.X.copy())


def best_adjustment(rec: Reconstruction, gens: Generators, frames: FrameCandidates,
                    settings: CalibrationSettings) -> Attempt:
    """Stage 5: the best-scored frame first, then the other frames, then jittered restarts, until an
    adjustment ends near the noise level; the best attempt, its entries completed."""
    say, scored = rec.views.say, frames.scored
    expected = expected_rms(rec)

    def good(attempt):
        return attempt.info['rms'] <= 1.2 * expected + 0.01

    def prepare(frame):
        return prepare_start(rec, gens, frames, frame, settings)

    def attempt_from(start, **changes):
        # an attempt stopped on its evaluation limit near the noise (within twice the expected RMS) is carried on:
        # it is on its way to the optimum; one farther off is a local minimum, and the next start is cheaper
        attempt = replace(adjust(rec, start, settings), **changes)
        near = not good(attempt) and attempt.info['rms'] <= 2.0 * expected
        return continued(rec, attempt, settings) if near else attempt

    one_view_each = rec.views.single.sum(axis=0).max() <= 1
    if one_view_each and frames.pending and scored[0].rms > settings.first_frame_score * expected:
        say(f'the frame of all the generators scores {scored[0].rms:.3f} px (expected {expected:.3f} px): '
            'scoring the other frames first')
        frames = score_remaining(rec, gens, frames, settings)
        scored = frames.scored
    first = scored[0]
    best = attempt_from(prepare(first))
    tried = [first]
    if not good(best) and frames.pending:           # the other candidate frames, scored only now
        frames = score_remaining(rec, gens, frames, settings)
        scored = frames.scored
        if scored[0] is not first:
            # the best-scored frame next, alone: the one tried first when every frame was scored at once (at
            # 1 px noise the frame of all the generators is often not it, and preparing every other frame
            # before trying it cost ten times the calibration)
            say(f'the bundle adjustment stopped at {best.info["rms"]:.3f} px (expected {expected:.3f} px): '
                'the best-scored frame next')
            attempt = attempt_from(prepare(scored[0]), frame_used=2)
            tried.append(scored[0])
            if attempt.info['rms'] < best.info['rms']:
                best = attempt
    others = [f for f in scored[:settings.max_frames] if not any(f is t for t in tried)]
    if not good(best) and others:
        say(f'the bundle adjustment stopped at {best.info["rms"]:.3f} px (expected {expected:.3f} px): '
            f'preparing {len(others)} more candidate frames')
        starts = sorted((prepare(f) for f in others), key=lambda s: s.start_rms)
        for i, start in enumerate(starts):
            attempt = attempt_from(start, frame_used=i + len(tried) + 1)
            if attempt.info['rms'] < best.info['rms']:
                best = attempt
            if good(attempt):
                break
    if not good(best):
        # every frame stopped above the noise: restart from jittered copies of the best-scored start
        # (seeded, so deterministic); the twist search refines the frame's state again first
        base = prepare(scored[0])
        jitter = np.random.default_rng(settings.restart_seed)
        for i in range(settings.restarts):
            attempt = attempt_from(replace(base, state=_jittered(base.state, i, jitter)),
                                   frame_used=len(scored) + i + 1)
            say(f'restart {i + 1} from a jittered start: {attempt.info["rms"]:.3f} px')
            if attempt.info['rms'] < best.info['rms']:
                best = attempt
            if good(attempt):
                break
    stage = best.stages[-1]
    stage['frame_used'] = best.frame_used
    stage['expected_rms_px'] = expected
    rev_axes = np.array([a for a, kind in zip(best.state.axes, best.state.kinds) if kind == REVOLUTE])
    stage['axes_parallel'] = bool(len(rev_axes) > 1 and np.abs(np.cross(rev_axes[0], rev_axes)).max() < 0.02)
    if stage['axes_parallel']:
        say('all revolute axes are parallel (a planar chain): the model holds for the plane of motion')
    return best

