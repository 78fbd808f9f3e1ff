"""The acquisition's estimation: observations -> projective model (section 6 of the paper).

Stages (each reports its reprojection residual, so a failure shows where it happens):

1. ``epipolar``: F from the correspondences of all views (the core's RANSAC over the
   Hartley-normalized 8-point algorithm, then Sampson refinement); correspondences off the
   epipolar geometry are dropped; the canonical cameras of eq. (3) moved to a well-conditioned
   frame; linear triangulation of every view. The Sampson residual gives the noise level.
2. ``generators``: per joint the matrix logarithm of the normalized 3D homography (eqs. 10, 12)
   of each of its trial views divided by the encoder displacement (eq. 27 generalized; ERRATA),
   their mean as the first generator; then a per-joint fit keeping the generator exactly a
   p-rotation or p-translation, ``G = H_J^-1 Ĵ H_J`` (eqs. 20-24, 29-30), of the reprojection
   error of the zero-reference and that joint's views (zero-reference points free), retried from
   each single-view logarithm and from two Jordan-frame seeds of each. A joint is *accepted*
   when its residual is below ``accept_sigma`` times the noise level.
3. ``upgrade``: candidate rig frames in closed form (:mod:`.upgrade`: plane at infinity, then W)
   from all accepted generators and from every pair of them; each candidate is scored by the
   reprojection error after a few iterations of each joint's twist alone in it (generator-derived
   twists are too noisy to judge a frame by).
4. ``twists``: the joints not accepted, or badly represented in the frame, get their unit twist
   fitted alone (cameras and points held) from 80 axis directions spread over the sphere, each
   with its axis point by linear least squares on the triangulated points, then local fits.
   Prismatic joints then fix the frame's scale (their generators are per metre).
5. ``bundle``: the shared-rig bundle adjustment (:mod:`.bundle`), soft-L1 then least squares.
   If it stops above the noise level, the next candidate frames are prepared (stages 3-4) and
   tried in the order of their start RMS.

No camera intrinsics, link lengths or other metric knowledge enter anywhere.

Examples
--------
>>> from projective_servo.observations import Observations
>>> result = calibrate(Observations.load('OBS.json'))      # doctest: +SKIP
>>> result.model.save('MODEL.yaml')                       # doctest: +SKIP
"""
from __future__ import annotations

import contextlib
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import logm
from scipy.optimize import least_squares

from ..displacement import displacement_from_points
from ..epipolar import canonical_cameras, fundamental_matrix, sampson_distance, triangulate
from ..errors import CalibrationError, DegenerateError, InputError
from ..joints import J_ROTATION, J_TRANSLATION, REVOLUTE, prot_exp
from ..model import JointSpec, ProjectiveModel
from ..observations import Observations
from ..projection import project, skew
from . import linear
from .bundle import RigState, bundle_adjust, predict, residuals, twist_generators
from .upgrade import UpgradeResult, candidate_upgrades, twist_from_generator

try:  # small dense solves: BLAS threads only contend (10x slower on a loaded 2-core machine)
    from threadpoolctl import threadpool_limits
except ImportError:  # pragma: no cover
    threadpool_limits = None

__all__ = ['MIN_MARKERS', 'CalibrationResult', 'calibrate', 'check_observations']

#: Fewest markers seen in both images that a view must have (a 4x4 homography needs 5).
MIN_MARKERS = 5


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


# -- validation ----------------------------------------------------------------------------------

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


# -- stage 2: per-joint generators --------------------------------------------------------------

def _jordan_frames(G, kind):
    """Well-conditioned starts H_J with ``H_J G H_J^-1 ~ Ĵ`` (eqs. 20, 22, 29); may be empty.

    Revolute: rows 1-2 from the complex left eigenvector of G (the rotation plane, the robust
    part of a noisy generator), rows 3-4 either its left null space or, as a second start, the
    orthogonal complement of rows 1-2 (a noisy null space misleads the fit). Prismatic: rows 3-4
    from the rank-one part ``u w^T`` of G. Row pairs are scaled only as the commutant (22) allows.
    """
    if not np.isfinite(G).all():
        return []
    out = []
    if kind == REVOLUTE:
        w, vl = np.linalg.eig(G.T)                 # left eigenvectors of G
        i = int(np.argmax(w.imag))
        null = np.linalg.svd(G)[0][:, -2:].T       # left null space of G: n^T G = 0
        if w[i].imag > 1e-9:
            y = vl[:, i]
            # y^T G = i mu y^T with y = a + i b  =>  a^T G = -mu b^T, b^T G = mu a^T
            ab = np.vstack([y.real, y.imag])
            ab /= np.linalg.norm(ab) / np.sqrt(2)
            comp = np.linalg.svd(ab)[2][2:]        # orthogonal complement of the rotation plane
            out = [np.vstack([ab, null]), np.vstack([ab, comp])]
        else:
            # no rotation-like eigenvalues (a very noisy log): the dominant left singular
            # directions as the rotation plane, both senses of rotation
            U, _, _ = np.linalg.svd(G)
            for ab in (U[:, :2].T, U[:, 1::-1].T):
                out.append(np.vstack([ab, U[:, 2:].T]))
    else:
        U, s, Vt = np.linalg.svd(G)
        u, wv = U[:, 0], Vt[0] * s[0]
        h34 = np.vstack([u / (u @ u), wv])
        h34 /= np.linalg.norm(h34) / np.sqrt(2)
        comp = np.linalg.svd(np.vstack([u, wv]))[2][2:]   # orthogonal to u and w
        out = [np.vstack([comp, h34])]
    return [H for H in out if np.isfinite(H).all() and np.linalg.cond(H) < 1e8]


def _fit_joint(H0, kind, dq, M0, P_left, P_right, left, right, max_nfev):
    """Per-joint fit: ``G = H_J^-1 Ĵ H_J`` (H_J free, 16 numbers) and the zero-reference points
    (N, 3) free, cameras held, over the zero views (dq = 0) and the joint's views (analytic
    Jacobian). Returns (G, rms over the moved views, M0 refined (N, 4))."""
    V, N = len(dq), len(M0)
    obs = np.stack([left, right], axis=2)                 # (V, N, 2, 2)
    mask = np.isfinite(obs).all(axis=3)
    obs = np.nan_to_num(obs)
    Ps = (P_left, P_right)
    Jh = J_ROTATION if kind == REVOLUTE else J_TRANSLATION
    s = np.sin(dq) if kind == REVOLUTE else dq
    c = (1 - np.cos(dq)) if kind == REVOLUTE else np.zeros_like(dq)
    Jv = np.eye(4) + s[:, None, None] * Jh + c[:, None, None] * (Jh @ Jh)        # (V, 4, 4)
    X0 = M0[:, :3] / M0[:, 3:]

    def parts(x):
        H = x[:16].reshape(4, 4)
        M0h = np.c_[x[16:].reshape(N, 3), np.ones(N)]
        Hinv = np.linalg.inv(H)
        E = Hinv @ Jv @ H                                  # exp(dq G), (V, 4, 4)
        M = np.einsum('vab,nb->vna', E, M0h)
        return H, Hinv, M0h, E, M

    def fun(x):
        try:
            _, _, _, _, M = parts(x)
        except np.linalg.LinAlgError:
            return np.full(2 * mask.sum(), 1e6)
        pred = np.stack([project(P, M, check=False) for P in Ps], axis=2)
        r = (pred - obs)[mask].ravel()
        return np.where(np.isfinite(r), r, 1e6)

    def jac(x):
        try:
            _, Hinv, M0h, E, M = parts(x)
        except np.linalg.LinAlgError:
            return np.zeros((2 * mask.sum(), len(x)))
        HJ = Hinv @ Jv                                     # (V, 4, 4)
        # dM/dH_ab = Hinv (Jv[:, a] M0_b - e_a M_b)
        dH = (HJ[:, None, :, :, None] * M0h[None, :, None, None, :]
              - Hinv[None, None, :, :, None] * M[:, :, None, None, :]).reshape(V, N, 4, 16)
        dX = np.broadcast_to(E[:, None, :, :3], (V, N, 4, 3))
        Jfull = np.zeros((V, N, 2, 2, 16 + 3 * N))
        for ci, P in enumerate(Ps):
            m = M @ P.T
            inv = 1.0 / m[..., 2]
            uv = m[..., :2] * inv[..., None]
            Jm = np.zeros((V, N, 2, 3))
            Jm[..., 0, 0] = inv
            Jm[..., 1, 1] = inv
            Jm[..., :, 2] = -uv * inv[..., None]
            JM = Jm @ P                                    # (V, N, 2, 4)
            Jfull[:, :, ci, :, :16] = JM @ dH
            JX = JM @ dX
            for j in range(N):
                Jfull[:, j, ci, :, 16 + 3 * j:19 + 3 * j] = JX[:, j]
        return Jfull[mask].reshape(-1, 16 + 3 * N)

    x0 = np.concatenate([H0.ravel(), X0.ravel()])
    res = least_squares(fun, x0, jac=jac, method='lm', max_nfev=max_nfev, x_scale='jac')
    r = fun(res.x).reshape(-1, 2)
    movedv = np.repeat(np.abs(dq) > 0, N * 2).reshape(V, N, 2) & mask
    rmov = (np.stack([project(P, parts(res.x)[4], check=False) for P in Ps], axis=2) - obs)[movedv]
    rms = float(np.sqrt(np.mean(rmov ** 2))) if len(rmov) else float(np.sqrt(np.mean(r ** 2)))
    H = res.x[:16].reshape(4, 4)
    try:
        G = np.linalg.solve(H, Jh @ H)
    except np.linalg.LinAlgError:
        return None, np.inf, None
    if not np.isfinite(G).all():
        return None, np.inf, None
    return G, rms, np.c_[res.x[16:].reshape(N, 3), np.ones(N)]


def _view_generator(M0, Mv, dqv, kind):
    Hn = displacement_from_points(M0, Mv)
    if kind == REVOLUTE:
        with warnings.catch_warnings():        # a noisy H: its log is only a start anyway
            warnings.simplefilter('ignore', RuntimeWarning)
            G = np.real(logm(Hn)) / dqv
    else:
        G = (Hn - np.eye(4)) / dqv
    return G


# -- stage 4: a twist alone ----------------------------------------------------------------------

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


# -- quality -------------------------------------------------------------------------------------

def _angle_consistency(state, dq, moved, left, right, kinds, names):
    """Per joint: the joint value that best explains each of its single-joint views vs the encoder."""
    single = moved & (moved.sum(axis=1) == 1)[:, None]
    out = {}
    for k, name in enumerate(names):
        views = np.flatnonzero(single[:, k])
        est = []
        for v in views:
            def fun(x, v=v, k=k):
                d = dq[v].copy()
                d[k] = x[0]
                return residuals(state, d[None], left[v:v + 1], right[v:v + 1])
            est.append(float(least_squares(fun, [dq[v, k]], method='lm', x_scale=[0.1]).x[0]))
        enc = dq[views, k]
        diff = np.array(est) - enc
        scale = 180 / np.pi if kinds[k] == REVOLUTE else 1.0
        out[name] = {'unit': 'deg' if kinds[k] == REVOLUTE else 'm',
                     'encoder': (enc * scale).round(6).tolist(),
                     'estimated': (np.array(est) * scale).round(6).tolist(),
                     'max_abs_difference': float(np.abs(diff).max() * scale) if len(diff) else 0.0}
    return out


# -- the pipeline --------------------------------------------------------------------------------

#: restarts of the bundle adjustment from jittered starts when every candidate frame stopped above
#: the noise, and their seed
RESTARTS = 6
RESTART_SEED = 20260


def calibrate(observations: Observations, *, rng=None, accept_sigma=2.0, directions=80,
              robust=True, max_nfev=200, score_nfev=8, max_frames=8, min_revolute=3, outlier_px=3.0,
              log=None) -> CalibrationResult:
    """Estimate the projective model of rig and arm from an acquisition (section 6).

    Parameters
    ----------
    observations : Observations
        Views (q, left, right); must include the zero reference and a trial motion of each
        joint alone (any number of further views, e.g. several angles per joint).
    rng : numpy.random.Generator, optional
        Source of the RANSAC samples of the fundamental matrix (default: seeded, deterministic).
    accept_sigma : float
        A joint's per-joint fit is accepted when its RMS is below ``accept_sigma`` times the
        noise level estimated from the epipolar residuals.
    directions : int
        Axis directions tried for a joint whose per-joint fit was not accepted.
    robust : bool
        Run the bundle adjustment with a soft-L1 loss first.
    max_nfev, score_nfev : int
        Evaluation limits of the bundle adjustment and of the scoring of candidate frames.
    outlier_px : float
        Correspondences farther than this and than 5 robust sigmas (Sampson distance, px) from the
        RANSAC epipolar geometry are dropped before anything else.
    min_revolute : int
        Revolute joints the upgrade uses at least: the accepted ones, completed by the
        best-fitting others.
    max_frames : int
        Candidate rig frames tried (best score first) until the bundle adjustment ends near the
        noise level.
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
    with (threadpool_limits(limits=1) if threadpool_limits else contextlib.nullcontext()):
        return _calibrate(observations, accept_sigma=accept_sigma, directions=directions, robust=robust,
                          max_nfev=max_nfev, score_nfev=score_nfev, max_frames=max_frames,
                          min_revolute=min_revolute, outlier_px=outlier_px, rng=rng, log=log)


def _calibrate(observations, *, accept_sigma, directions, robust, max_nfev, score_nfev, max_frames, min_revolute,
               outlier_px, rng, log):
    say = log or (lambda _msg: None)
    obs = observations
    t_start = time.perf_counter()
    stages = []
    dq, moved = check_observations(obs)
    kinds, names = obs.kinds, obs.joint_names
    n, N, V = obs.n_joints, obs.n_markers, obs.n_views
    vis = obs.visible
    zero_views = np.flatnonzero(~moved.any(axis=1))
    single = moved & (moved.sum(axis=1) == 1)[:, None]

    # 1. epipolar geometry and projective reconstruction
    t0 = time.perf_counter()
    # check_observations leaves >= 2 views of >= MIN_MARKERS markers: fundamental_matrix's own
    # minimum (8 finite correspondences) always holds; what can fail is a degenerate configuration
    xl, xr = obs.left[vis], obs.right[vis]
    try:
        fit = fundamental_matrix(xl, xr, ransac_threshold=outlier_px, rng=rng or np.random.default_rng(0))
    except (InputError, DegenerateError) as exc:
        raise CalibrationError(f'the fundamental matrix cannot be estimated from the {len(xl)} correspondences: '
                               f'{exc}') from None
    F = fit.F
    # outliers: beyond outlier_px and beyond 5 robust sigmas (never the noise's own tails)
    dist = sampson_distance(F, xl, xr)
    cut = max(outlier_px, 5.0 * 1.4826 * float(np.median(dist)))
    outliers = dist > cut
    if outliers.any():
        # correspondences off the epipolar geometry (mismatched or misdetected markers) are dropped
        where = np.argwhere(vis)[outliers]
        left, right = obs.left.copy(), obs.right.copy()
        left[where[:, 0], where[:, 1]] = np.nan
        right[where[:, 0], where[:, 1]] = np.nan
        obs = Observations(obs.joints, obs.zero_reference, obs.q, left, right, obs.marker_ids)
        check_observations(obs)
        say(f'epipolar: {int(outliers.sum())} correspondence(s) farther than {cut:.3g} px from the epipolar '
            f'geometry dropped')
        vis = obs.visible
        xl, xr = obs.left[vis], obs.right[vis]
    d = sampson_distance(F, xl, xr)
    sigma = float(np.sqrt(np.mean(d ** 2) * len(d) / max(len(d) - 7, 1)))
    P_l, P_r = canonical_cameras(F)
    M_all = np.full((V, N, 4), np.nan)
    M_all[vis] = triangulate(P_l, P_r, xl, xr, optimal=False)
    T = linear.conditioning_frame(M_all[vis])
    Tinv = np.linalg.inv(T)
    P_l, P_r = P_l @ Tinv, P_r @ Tinv
    M_all = M_all @ T.T
    # zero reference: average each image over the zero views, then triangulate
    zl = np.nanmean(obs.left[zero_views], axis=0) if len(zero_views) > 1 else obs.left[zero_views[0]]
    zr = np.nanmean(obs.right[zero_views], axis=0) if len(zero_views) > 1 else obs.right[zero_views[0]]
    known0 = np.isfinite(zl).all(axis=1) & np.isfinite(zr).all(axis=1)
    M0 = np.full((N, 4), np.nan)
    M0[known0] = triangulate(P_l, P_r, zl[known0], zr[known0], optimal=False)
    M0[known0] /= M0[known0, 3:]
    M_all[vis] /= M_all[vis][:, 3:]
    rep = np.concatenate([(project(P_l, M_all[vis]) - xl).ravel(), (project(P_r, M_all[vis]) - xr).ravel()])
    stages.append({'name': 'epipolar', 'rms_px': float(np.sqrt(np.mean(rep ** 2))), 'outliers': int(outliers.sum()),
                   'sampson_rms_px': float(np.sqrt(np.mean(d ** 2))), 'noise_estimate_px': sigma,
                   'correspondences': len(xl), 'seconds': time.perf_counter() - t0})
    say(f'epipolar: {len(xl)} correspondences, Sampson RMS {np.sqrt(np.mean(d ** 2)):.3f} px')
    if known0.sum() < MIN_MARKERS:
        raise CalibrationError(f'only {int(known0.sum())} markers are seen in both images at the zero reference; '
                               f'at least {MIN_MARKERS} are needed')

    # 2. per-joint generators
    t0 = time.perf_counter()
    threshold = max(accept_sigma * sigma, 0.05)
    gens = np.full((n, 4, 4), np.nan)
    joint_rms = np.full(n, np.inf)
    joint_report = []
    for k in range(n):
        views = np.flatnonzero(single[:, k])
        starts = []
        for v in views:
            common = known0 & vis[v]
            if common.sum() < MIN_MARKERS:
                continue
            try:
                starts.append(_view_generator(M0[common], M_all[v, common], dq[v, k], kinds[k]))
            except (DegenerateError, InputError, CalibrationError, np.linalg.LinAlgError, ValueError) as exc:
                say(f"{names[k]}: view {v} gives no generator ({exc})")
                continue
        if not starts:
            joint_report.append({'joint': names[k], 'accepted': False, 'rms_px': None, 'starts': 0})
            continue
        candidates = ([np.mean(starts, axis=0)] if len(starts) > 1 else []) + starts
        fit_views = np.concatenate([zero_views, views])
        fit_left = obs.left[fit_views][:, known0]
        fit_right = obs.right[fit_views][:, known0]
        fit_dq = dq[fit_views, k]
        best = (None, np.inf)
        tried = 0
        for H0 in (H for G0 in candidates for H in _jordan_frames(G0, kinds[k])):
            tried += 1
            G, rms, _ = _fit_joint(H0, kinds[k], fit_dq, M0[known0], P_l, P_r, fit_left, fit_right,
                                   max_nfev=400)
            if G is not None and rms < best[1]:
                best = (G, rms)
            if best[1] < threshold:
                break
        gens[k], joint_rms[k] = (best[0], best[1]) if best[0] is not None else (np.nan, np.inf)
        joint_report.append({'joint': names[k], 'accepted': bool(best[1] < threshold),
                             'rms_px': float(best[1]) if np.isfinite(best[1]) else None, 'starts': tried})
    accepted = np.array([r['accepted'] for r in joint_report])
    finite = np.array([np.isfinite(joint_rms[k]) for k in range(n)])
    stages.append({'name': 'generators', 'rms_px': float(np.max(joint_rms[finite])) if finite.any() else None,
                   'threshold_px': threshold, 'joints': joint_report, 'seconds': time.perf_counter() - t0})
    say('generators: ' + ', '.join(f'{r["joint"]} {r["rms_px"] if r["rms_px"] is None else round(r["rms_px"], 3)} px'
                                    f'{"" if r["accepted"] else " (not accepted)"}' for r in joint_report))

    # 3. upgrade to one metric-like rig frame
    t0 = time.perf_counter()
    use = [k for k in range(n) if accepted[k]]
    # fewer than three accepted revolute joints cannot be told from a planar chain: add the
    # best-fitting others; the scoring of the candidate frames sorts out which ones help
    for k in np.argsort(joint_rms):
        if sum(kinds[j] == REVOLUTE for j in use) >= min_revolute or not np.isfinite(joint_rms[k]):
            break
        if k not in use:
            use.append(int(k))
    use.sort()
    if not use:
        raise CalibrationError('no joint generator could be estimated: the per-view 3D homographies of every joint '
                               'failed (markers too close together in the images, or too few views per joint; '
                               'try the multi-angle protocol)')
    zl_known = np.where(known0[None, :, None], obs.left, np.nan)
    zr_known = np.where(known0[None, :, None], obs.right, np.nan)
    fit_views = np.flatnonzero(single[:, use].any(axis=1))

    def frame_state(up):
        H = up.H
        Hinv = np.linalg.inv(H)
        Xh = M0 @ H.T
        X0 = np.where(known0[:, None], Xh[:, :3] / Xh[:, 3:], 0.0)
        axes = np.tile([0.0, 0.0, 1.0], (n, 1))
        points = np.zeros((n, 3))
        for k in use:
            axes[k], points[k] = twist_from_generator(H @ gens[k] @ Hinv, kinds[k])
        c = X0[known0].mean(axis=0)
        sc = 1.0 / np.sqrt(((X0[known0] - c) ** 2).sum(axis=1)).mean()
        st = RigState(P_l @ Hinv, P_r @ Hinv, list(kinds), axes, points, X0).similarity(sc, c)
        st.extra['frame'] = (sc, c)
        # a few iterations of the twists alone (cameras and points held) show whether the
        # frame can carry rigid motions: generator-derived twists are too noisy to tell
        sq, count = 0.0, 0
        for k in use:
            views = np.flatnonzero(single[:, k])
            sub_dq = np.zeros((len(views), n))
            sub_dq[:, k] = dq[views, k]
            st, info = bundle_adjust(st, sub_dq, zl_known[views], zr_known[views], free_cameras=False,
                                     free_joints=[k], free_points=False, max_nfev=score_nfev, method='lm')
            m = int(np.isfinite(zl_known[views]).sum() + np.isfinite(zr_known[views]).sum())
            sq += info['rms'] ** 2 * m
            count += m
        return st, float(np.sqrt(sq / max(count, 1)))

    scored = []
    candidates = list(candidate_upgrades(gens[use], [kinds[k] for k in use]))
    if sum(kinds[k] == REVOLUTE for k in use) == 1:
        # one p-rotation cannot fix the affine and metric frame (its left null space is a pencil of
        # planes): its own Jordan frames (eq. 20), where it is exactly a rotation about z, are starts too
        k = next(k for k in use if kinds[k] == REVOLUTE)
        candidates += [UpgradeResult(H=H_J, plane=H_J[3] / np.linalg.norm(H_J[3]), skewness=np.zeros(1),
                                     planar=False) for H_J in _jordan_frames(gens[k], REVOLUTE)]
    for up in candidates:
        try:
            st, rms = frame_state(up)
        except (CalibrationError, np.linalg.LinAlgError):
            continue
        if np.isfinite(rms):
            scored.append((rms, up, st))
    if not scored:
        raise CalibrationError('metric upgrade failed: no candidate frame makes the generators twists')
    scored.sort(key=lambda t: t[0])
    pris = [k for k in range(n) if kinds[k] != REVOLUTE]
    scoring_seconds = time.perf_counter() - t0

    def prepare(upgrade_rms, up, state):
        """Stages 3-4 for one candidate frame: (state, recon, start RMS, stage reports)."""
        tried_stages = []
        t0 = time.perf_counter()
        H = up.H
        Xa = M_all @ H.T
        X_all = Xa[..., :3] / Xa[..., 3:]
        X0 = np.where(known0[:, None], state.X, np.nan)
        s0, c0 = state.extra['frame']          # the scored states are centred: same frame
        X_all = s0 * (X_all - c0)
        tried_stages.append({'name': 'upgrade', 'rms_px': upgrade_rms, 'joints_used': [names[k] for k in use],
                             'planar': up.planar, 'skewness': up.skewness.round(4).tolist(),
                             'candidates': len(scored), 'seconds': scoring_seconds})
        say(f'upgrade from {[names[k] for k in use]} ({len(scored)} candidates): {upgrade_rms:.3f} px, skewness '
            f'{np.round(up.skewness, 3).tolist()}{" (parallel axes)" if up.planar else ""}')

        # 4. twists of the joints not used, or badly represented in that frame, alone in that frame
        t0 = time.perf_counter()
        searched = {}
        for k in range(n):
            views = np.flatnonzero(single[:, k])
            sub_l, sub_r = zl_known[views], zr_known[views]
            sub_dq = np.zeros((len(views), n))
            sub_dq[:, k] = dq[views, k]
            if k in use:
                r = residuals(state, sub_dq, sub_l, sub_r)
                current = float(np.sqrt(np.mean(r ** 2)))
                if current < max(3 * threshold, 5 * sigma):
                    continue
            else:
                current = np.inf
            w, p, rms = _search_twist(state, k, dq[views, k], X0, X_all[views], known0, vis[views],
                                      sub_l, sub_r, directions=directions)
            if rms < current:
                state.axes[k], state.axis_points[k] = w, p
            searched[names[k]] = round(float(min(rms, current)), 4)
            say(f'twist of {names[k]}: {current:.3f} px in the upgraded frame, {rms:.3f} px searched')
        # prismatic joints carry the metre: scale the frame so that their directions are unit
        if pris and len(pris) < n:
            state = state.similarity(1.0 / np.median([np.linalg.norm(state.axes[k]) for k in pris]))
        # markers not seen at the zero reference: from a view that saw them, through the chain
        recon = known0.copy()
        for j in np.flatnonzero(~known0):
            seen = np.flatnonzero(vis[:, j])
            if len(seen):
                v = seen[np.argmin(np.abs(dq[seen]).sum(axis=1))]
                state.X[j] = _invert_chain(state, dq[v], X_all[v, j][None])[0]
                recon[j] = True
        r = residuals(state, dq[:, :], np.where(recon[None, :, None], obs.left, np.nan),
                      np.where(recon[None, :, None], obs.right, np.nan))
        start_rms = float(np.sqrt(np.mean(r ** 2)))
        tried_stages.append({'name': 'twists', 'rms_px': start_rms, 'searched': searched,
                             'seconds': time.perf_counter() - t0})
        say(f'start of the bundle adjustment: {start_rms:.3f} px'
            + (f' (searched {list(searched)})' if searched else ''))

        return {'state': state, 'recon': recon, 'start_rms': start_rms, 'stages': tried_stages}

    def adjust(prepared):
        """Stage 5 from a prepared start."""
        state, recon, tried_stages = prepared['state'], prepared['recon'], list(prepared['stages'])
        # 5. global shared-rig bundle adjustment
        t0 = time.perf_counter()
        left = np.where(recon[None, :, None], obs.left, np.nan)
        right = np.where(recon[None, :, None], obs.right, np.nan)
        sub = RigState(state.Q_left, state.Q_right, state.kinds, state.axes, state.axis_points, state.X[recon])
        frame = sub.X.mean(axis=0), np.sqrt(((sub.X - sub.X.mean(axis=0)) ** 2).sum(axis=1)).mean()
        sub = sub.similarity(1.0 / frame[1], frame[0])       # well-conditioned gauge for the solver
        info_r = None
        if robust:
            sub, info_r = bundle_adjust(sub, dq, left[:, recon], right[:, recon], loss='soft_l1',
                                        f_scale=max(3 * sigma, 0.1), max_nfev=max_nfev)
        sub, info = bundle_adjust(sub, dq, left[:, recon], right[:, recon], max_nfev=max_nfev)
        sub = sub.similarity(frame[1], -frame[0] / frame[1])  # back to the start's scale and origin
        if pris and len(pris) < n:
            sub = sub.similarity(1.0 / np.median([np.linalg.norm(sub.axes[k]) for k in pris]))
        tried_stages.append({'name': 'bundle', 'rms_px': info['rms'],
                             'robust_rms_px': info_r['rms'] if info_r else None,
                             'nfev': info['nfev'] + (info_r['nfev'] if info_r else 0),
                             'seconds': time.perf_counter() - t0})
        say(f'bundle adjustment: {info["rms"]:.3f} px')
        return sub, info, info_r, recon, tried_stages

    # the residual RMS the optimum should have: sigma sqrt(1 - d / m) (H&Z Result 5.2), d the model's
    # degrees of freedom (cameras 2 x 11, a line per revolute axis, a vector per prismatic joint,
    # the points, less the similarity gauge), m the observed coordinates
    d_model = 22 + sum(4 if kd == REVOLUTE else 3 for kd in kinds) + 3 * int(vis.any(axis=0).sum()) - 7
    m_obs = int(np.isfinite(obs.left).all(axis=2).sum() + np.isfinite(obs.right).all(axis=2).sum()) * 2
    expected_rms = sigma * np.sqrt(max(1.0 - d_model / max(m_obs, 1), 0.05))

    def good(info):
        return info['rms'] <= 1.2 * expected_rms + 0.01

    # the best-scored frame first; if its bundle adjustment stops above the noise, the next
    # candidates, in the order of their start RMS after the twist stage
    best_attempt = (*adjust(prepare(*scored[0])), 1)
    if not good(best_attempt[1]) and len(scored) > 1:
        say(f'the bundle adjustment stopped at {best_attempt[1]["rms"]:.3f} px (expected {expected_rms:.3f} px): '
            f'preparing {min(len(scored), max_frames) - 1} more candidate frames')
        prepared = sorted((prepare(*c) for c in scored[1:max_frames]), key=lambda p: p['start_rms'])
        for i, prep in enumerate(prepared):
            attempt = (*adjust(prep), i + 2)
            if attempt[1]['rms'] < best_attempt[1]['rms']:
                best_attempt = attempt
            if good(attempt[1]):
                break
    if not good(best_attempt[1]):
        # every frame stopped above the noise: restart the bundle adjustment from jittered copies of
        # the best-scored start (seeded, so deterministic). Short chains (one revolute joint) leave
        # the start so loosely determined that last-bit rounding decides the basin.
        base = prepare(*scored[0])
        jitter = np.random.default_rng(RESTART_SEED)
        for i in range(RESTARTS):
            st = base['state']
            size = 0.05 * (i + 1)
            spread = float(np.nanstd(st.X)) or 1.0
            moved_state = RigState(st.Q_left * (1 + 1e-3 * (i + 1) * jitter.normal(size=st.Q_left.shape)),
                                   st.Q_right * (1 + 1e-3 * (i + 1) * jitter.normal(size=st.Q_right.shape)),
                                   st.kinds, st.axes + size * jitter.normal(size=st.axes.shape),
                                   st.axis_points + size * spread * jitter.normal(size=st.axis_points.shape),
                                   st.X.copy())
            attempt = (*adjust({**base, 'state': moved_state}), len(scored) + i + 1)
            say(f'restart {i + 1} from a jittered start: {attempt[1]["rms"]:.3f} px')
            if attempt[1]['rms'] < best_attempt[1]['rms']:
                best_attempt = attempt
            if good(attempt[1]):
                break
    sub, info, _, recon, tried_stages, attempt = best_attempt
    tried_stages[-1]['frame_used'] = attempt
    tried_stages[-1]['expected_rms_px'] = float(expected_rms)
    left = np.where(recon[None, :, None], obs.left, np.nan)
    right = np.where(recon[None, :, None], obs.right, np.nan)
    rev_axes = np.array([sub.axes[k] for k in range(n) if kinds[k] == REVOLUTE])
    parallel = bool(len(rev_axes) > 1 and np.abs(np.cross(rev_axes[0], rev_axes)).max() < 0.02)
    tried_stages[-1]['axes_parallel'] = parallel
    if parallel:
        say('all revolute axes are parallel (a planar chain): the model holds for the plane of motion')
    stages.extend(tried_stages)

    # the model and its quality figures
    X = np.full((N, 3), np.nan)
    X[recon] = sub.X
    final = RigState(sub.Q_left, sub.Q_right, sub.kinds, sub.axes, sub.axis_points, np.nan_to_num(X))
    pl, pr = predict(sub, dq)
    err = np.concatenate([pl - left[:, recon], pr - right[:, recon]], axis=1)     # (V, 2N', 2)
    per_view = [float(np.sqrt(np.nanmean(e ** 2))) if np.isfinite(e).any() else None for e in err]
    consistency = _angle_consistency(sub, dq, moved, left[:, recon], right[:, recon], kinds, names)
    quality = {
        'rms_px': info['rms'],
        'per_view_rms_px': per_view,
        'joint_angles': consistency,
        'views': int(V),
        'markers_reconstructed': int(recon.sum()),
        'noise_estimate_px': sigma,
        'stages': [{k: v for k, v in s.items() if k != 'joints'} | (
            {'joints': s['joints']} if 'joints' in s else {}) for s in stages],
        'seconds': time.perf_counter() - t_start,
    }
    points = np.full((N, 4), np.nan)
    points[recon] = np.c_[sub.X, np.ones(len(sub.X))]
    model = ProjectiveModel(joints=[JointSpec(nm, kd) for nm, kd in obs.joints], zero_reference=obs.zero_reference,
                            P_left=sub.Q_left, P_right=sub.Q_right, generators=twist_generators(sub),
                            points=points, marker_ids=obs.marker_ids, quality=quality)
    final.X = np.nan_to_num(X)
    return CalibrationResult(model=model, stages=stages, state=final)
