"""Stages 3 and 4 of the calibration: one metric-like rig frame and every joint's twist in it.

3. ``upgrade``: candidate rig frames in closed form (:mod:`.upgrade`: plane at infinity, then W)
   from all accepted generators and from every pair of them; each candidate is scored by the
   reprojection error after a few iterations of each joint's twist alone in it (generator-derived
   twists are too noisy to judge a frame by). The first candidate (from all the generators) is
   scored first and alone; the others (30 for six revolute joints, 2.4 of the 3.4 s of a 31-view
   calibration) only when the bundle adjustment from it does not end near the noise, or, with one
   trial view per joint, when its score is far above the noise (:func:`score_remaining`, called by
   stage 5).
4. ``twists``: the joints not used, or badly represented in the frame, get their unit twist
   fitted alone (cameras and points held) from axis directions spread over the sphere, each with
   its axis point by linear least squares on the triangulated points, then local fits. Prismatic
   joints then fix the frame's scale (their generators are per metre); markers not seen at the
   zero reference are carried there through the chain from a view that saw them.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import CalibrationError
from ..joints import REVOLUTE, prot_exp
from ..projection import dehomogenize, skew
from .bundle import RigState, bundle_adjust, residuals
from .generators import Generators, jordan_frames
from .problem import CalibrationSettings
from .reconstruction import Reconstruction
from .upgrade import UpgradeResult, candidate_upgrades, twist_from_generator

__all__ = ['FrameCandidates', 'ScoredFrame', 'Start', 'prepare_start', 'score_frames', 'score_remaining']


@dataclass(frozen=True, eq=False)
class ScoredFrame:
    """A candidate rig frame and its state after the twists alone were fitted in it.

    ``state`` is centred (``scale``, ``centre``: the similarity applied to the frame's points) and
    is refined in place by :func:`prepare_start`.
    """

    rms: float
    upgrade: UpgradeResult
    state: RigState
    scale: float
    centre: np.ndarray


@dataclass(frozen=True, eq=False)
class FrameCandidates:
    """Stage 3: the joints the frames come from, the frames scored so far (best first) and those not yet."""

    use: list
    scored: list
    seconds: float
    pending: list = field(default_factory=list)


@dataclass(frozen=True, eq=False)
class Start:
    """Stage 4 for one frame: the start of the bundle adjustment.

    Attributes
    ----------
    state : RigState
    recon : ndarray of bool, shape (N,)
        Markers with a zero-reference point.
    start_rms : float
        Reprojection RMS of the start over every view.
    stages : list of dict
        The ``upgrade`` and ``twists`` entries of the result's ``stages``.
    """

    state: RigState
    recon: np.ndarray
    start_rms: float
    stages: list


def _frame_joints(gens: Generators, kinds, settings: CalibrationSettings) -> list:
    """The accepted joints, completed by the best-fitting others up to ``min_revolute`` revolute ones:
    fewer than three revolute joints cannot be told from a planar chain, and the scoring of the
    candidate frames sorts out which ones help."""
    use = [k for k in range(len(kinds)) if gens.accepted[k]]
    for k in np.argsort(gens.rms):
        if sum(kinds[j] == REVOLUTE for j in use) >= settings.min_revolute or not np.isfinite(gens.rms[k]):
            break
        if k not in use:
            use.append(int(k))
    use.sort()
    if not use:
        raise CalibrationError('no joint generator could be estimated: the per-view 3D homographies of every joint '
                               'failed (markers too close together in the images, or too few views per joint; '
                               'try the multi-angle protocol)')
    return use


def _score_frame(rec: Reconstruction, gens: Generators, use: list, up: UpgradeResult,
                 settings: CalibrationSettings) -> ScoredFrame:
    """The state of one candidate frame, and its RMS after a few iterations of each used joint's twist
    alone (cameras and points held): generator-derived twists are too noisy to tell a frame by."""
    views, known0, n = rec.views, rec.known0, rec.views.n
    kinds = views.kinds
    H = up.H
    Hinv = np.linalg.inv(H)
    Xh = rec.M0 @ H.T
    X0 = np.where(known0[:, None], dehomogenize(Xh), 0.0)
    axes = np.tile([0.0, 0.0, 1.0], (n, 1))
    points = np.zeros((n, 3))
    for k in use:
        axes[k], points[k] = twist_from_generator(H @ gens.G[k] @ Hinv, kinds[k])
    c = X0[known0].mean(axis=0)
    sc = 1.0 / np.sqrt(((X0[known0] - c) ** 2).sum(axis=1)).mean()
    st = RigState(rec.P_left @ Hinv, rec.P_right @ Hinv, list(kinds), axes, points, X0).similarity(sc, c)
    zl_known, zr_known = views.only(known0)
    sq, count = 0.0, 0
    for k in use:
        sub, sub_dq = views.single_joint(k)
        st, info = bundle_adjust(st, sub_dq, zl_known[sub], zr_known[sub], free_cameras=False,
                                 free_joints=[k], free_points=False, max_nfev=settings.score_nfev, method='lm')
        m = int(np.isfinite(zl_known[sub]).sum() + np.isfinite(zr_known[sub]).sum())
        sq += info['rms'] ** 2 * m
        count += m
    return ScoredFrame(float(np.sqrt(sq / max(count, 1))), up, st, sc, c)


def score_frames(rec: Reconstruction, gens: Generators, settings: CalibrationSettings) -> FrameCandidates:
    """Stage 3: the candidate frames of the used joints' generators, scored, best first."""
    t0 = time.perf_counter()
    kinds = rec.views.kinds
    use = _frame_joints(gens, kinds, settings)
    candidates = list(candidate_upgrades(gens.G[use], [kinds[k] for k in use]))
    if sum(kinds[k] == REVOLUTE for k in use) == 1:
        # one p-rotation cannot fix the affine and metric frame (its left null space is a pencil of
        # planes): its own Jordan frames (eq. 20), where it is exactly a rotation about z, are starts too
        k = next(k for k in use if kinds[k] == REVOLUTE)
        candidates += [UpgradeResult(H=H_J, plane=H_J[3] / np.linalg.norm(H_J[3]), skewness=np.zeros(1),
                                     planar=False) for H_J in jordan_frames(gens.G[k], REVOLUTE)]
    scored, pending = _score(rec, gens, use, candidates, settings, first_only=True)
    if not scored:
        raise CalibrationError('metric upgrade failed: no candidate frame makes the generators twists')
    return FrameCandidates(use, scored, time.perf_counter() - t0, pending)


def _score(rec, gens, use, candidates, settings, first_only: bool) -> tuple[list, list]:
    """(scored frames, the candidates left): all of them, or up to the first that scores."""
    scored = []
    for i, up in enumerate(candidates):
        try:
            frame = _score_frame(rec, gens, use, up, settings)
        except (CalibrationError, np.linalg.LinAlgError):
            continue
        if np.isfinite(frame.rms):
            scored.append(frame)
            if first_only:
                return scored, list(candidates[i + 1:])
    return scored, []


def score_remaining(rec: Reconstruction, gens: Generators, frames: FrameCandidates,
                    settings: CalibrationSettings) -> FrameCandidates:
    """Stage 3 completed: every candidate scored (those scored already kept as they are), best first."""
    t0 = time.perf_counter()
    more, _ = _score(rec, gens, frames.use, frames.pending, settings, first_only=False)
    scored = sorted(frames.scored + more, key=lambda f: f.rms)
    return FrameCandidates(frames.use, scored, frames.seconds + time.perf_counter() - t0)


def _fibonacci_sphere(count):
    i = np.arange(count) + 0.5
    phi = np.arccos(1 - 2 * i / count)
    theta = np.pi * (1 + 5 ** 0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)


def _search_twist(state, k, dq_k, X0, Xv, known0, knownv, left, right, directions=80, keep=3):
    """Twist of joint k alone (others at zero): sphere of axis directions + linear axis point,
    then local fits of the best few. dq_k (V,), X0 (N, 3), Xv (V, N, 3) metric triangulations."""
    kind = state.kinds[k]
    V = len(dq_k)
    n = state.n_joints
    dq = np.zeros((V, n))
    dq[:, k] = dq_k
    both = knownv & known0[None]
    if kind != REVOLUTE:
        A = np.repeat(dq_k[:, None], len(X0), axis=1)[both]
        B = (Xv - X0[None])[both]
        d = (A[:, None] * B).sum(axis=0) / max((A ** 2).sum(), 1e-300)
        candidates = [(d, np.zeros(3))]
    else:
        candidates = []
        for w in _fibonacci_sphere(directions):
            rows, rhs = [], []
            for v in range(V):
                sel = both[v]
                if not sel.any():
                    continue
                R = prot_exp(skew(w), dq_k[v], check=False)
                rows.append(np.repeat((np.eye(3) - R)[None], sel.sum(), axis=0).reshape(-1, 3))
                rhs.append((Xv[v, sel] - X0[sel] @ R.T).ravel())
            A = np.vstack(rows + [10 * w[None]])
            b = np.concatenate(rhs + [[0.0]])
            p = np.linalg.lstsq(A, b, rcond=None)[0]
            candidates.append((w, p))
    scored = []
    for w, p in candidates:
        s = state.copy()
        s.axes[k], s.axis_points[k] = w, p
        r = residuals(s, dq, left, right)
        scored.append((float(np.mean(r ** 2)) if len(r) else np.inf, w, p))
    scored.sort(key=lambda t: t[0])
    best = None
    for _, w, p in scored[:keep]:
        s = state.copy()
        s.axes[k], s.axis_points[k] = w, p
        s, info = bundle_adjust(s, dq, left, right, free_cameras=False, free_joints=[k], free_points=False,
                                max_nfev=50)
        if best is None or info['rms'] < best[1]['rms']:
            best = (s, info)
    return best[0].axes[k], best[0].axis_points[k], best[1]['rms']


def _invert_chain(state, dq, Xm):
    """Zero-reference point of a metric point seen at displacement dq (n,): undo eq. (34)."""
    X = Xm.copy()
    for k in range(state.n_joints):
        if state.kinds[k] == REVOLUTE:
            w = state.axes[k] / np.linalg.norm(state.axes[k])
            R = prot_exp(skew(w), dq[k], check=False)
            p = state.axis_points[k]
            X = (X - p) @ R + p                    # R^T (X - p) + p, rows
        else:
            X = X - dq[k] * state.axes[k]
    return X


def _refit_twists(rec: Reconstruction, gens: Generators, use: list, state: RigState, X0, X_all,
                  settings: CalibrationSettings) -> dict:
    """Stage 4 proper, in place on ``state``: the twists of the joints not used, or badly represented
    in the frame, searched alone in it. Returns {joint name: RMS after the search}."""
    views, n = rec.views, rec.views.n
    zl_known, zr_known = views.only(rec.known0)
    vis = views.obs.visible
    searched = {}
    for k in range(n):
        sub, sub_dq = views.single_joint(k)
        sub_l, sub_r = zl_known[sub], zr_known[sub]
        if k in use:
            r = residuals(state, sub_dq, sub_l, sub_r)
            current = float(np.sqrt(np.mean(r ** 2)))
            if current < max(3 * gens.threshold, 5 * rec.sigma):
                continue
        else:
            current = np.inf
        w, p, rms = _search_twist(state, k, views.dq[sub, k], X0, X_all[sub], rec.known0, vis[sub],
                                  sub_l, sub_r, directions=settings.directions)
        if rms < current:
            state.axes[k], state.axis_points[k] = w, p
        searched[views.names[k]] = round(float(min(rms, current)), 4)
        views.say(f'twist of {views.names[k]}: {current:.3f} px in the upgraded frame, {rms:.3f} px searched')
    return searched


def _carry_unseen_markers(rec: Reconstruction, state: RigState, X_all) -> np.ndarray:
    """Markers not seen at the zero reference: their zero-reference points, in place on ``state``,
    from the view that saw them nearest to it, through the chain. Returns the mask of known points."""
    vis, dq = rec.views.obs.visible, rec.views.dq
    recon = rec.known0.copy()
    for j in np.flatnonzero(~rec.known0):
        seen = np.flatnonzero(vis[:, j])
        if len(seen):
            v = seen[np.argmin(np.abs(dq[seen]).sum(axis=1))]
            state.X[j] = _invert_chain(state, dq[v], X_all[v, j][None])[0]
            recon[j] = True
    return recon


def prepare_start(rec: Reconstruction, gens: Generators, frames: FrameCandidates, frame: ScoredFrame,
                  settings: CalibrationSettings) -> Start:
    """Stage 4 for one scored frame: twists searched, the metre fixed, the unseen markers carried.

    ``frame.state`` is refined in place (as a restart from the same frame expects).
    """
    views = rec.views
    names = views.names
    up, state = frame.upgrade, frame.state
    Xa = rec.M_all @ up.H.T
    X_all = frame.scale * (dehomogenize(Xa) - frame.centre)    # the scored states are centred
    X0 = np.where(rec.known0[:, None], state.X, np.nan)
    stages = [{'name': 'upgrade', 'rms_px': frame.rms, 'joints_used': [names[k] for k in frames.use],
               'planar': up.planar, 'skewness': up.skewness.round(4).tolist(),
               'candidates': len(frames.scored), 'seconds': frames.seconds}]
    views.say(f'upgrade from {[names[k] for k in frames.use]} ({len(frames.scored)} candidates): {frame.rms:.3f} px, '
              f'skewness {np.round(up.skewness, 3).tolist()}{" (parallel axes)" if up.planar else ""}')
    t0 = time.perf_counter()
    searched = _refit_twists(rec, gens, frames.use, state, X0, X_all, settings)
    state = state.with_unit_prismatic()
    recon = _carry_unseen_markers(rec, state, X_all)
    r = residuals(state, views.dq, *views.only(recon))
    start_rms = float(np.sqrt(np.mean(r ** 2)))
    stages.append({'name': 'twists', 'rms_px': start_rms, 'searched': searched, 'seconds': time.perf_counter() - t0})
    views.say(f'start of the bundle adjustment: {start_rms:.3f} px'
              + (f' (searched {list(searched)})' if searched else ''))
    return Start(state, recon, start_rms, stages)
