"""Stage 2 of the calibration: one generator per joint (sections 4-5, eqs. 10, 12, 20-30).

Per joint, the matrix logarithm of the normalized 3D homography (eqs. 10, 12) of each of its trial
views divided by the encoder displacement (eq. 27 generalized; ERRATA), and their mean, are the
first generators (from the homographies refined on the images first, then from those fitted to the
triangulated points); then a per-joint fit keeping the generator exactly a p-rotation or
p-translation, ``G = H_J^-1 Ĵ H_J`` (eqs. 20-24, 29-30), of the reprojection error of the
zero-reference and that joint's views (zero-reference points free), retried from each of them and
from the Jordan-frame seeds of each (:func:`jordan_frames`) until a fit ends at the noise level. A
joint is *accepted* when its residual is below ``accept_sigma`` times the noise level.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from ..displacement import displacement_from_points, refine_displacement
from ..errors import CalibrationError, DegenerateError, InputError
from ..joints import (
    J_ROTATION,
    J_TRANSLATION,
    REVOLUTE,
    joint_log,
    prot_exp,
    prot_generator,
    ptrans_exp,
    ptrans_generator,
)
from ..projection import dehomogenize, perspective_jacobian, project
from .levenberg import levenberg_marquardt
from .problem import MIN_MARKERS, CalibrationSettings
from .reconstruction import Reconstruction

__all__ = ['Generators', 'fit_generators', 'jordan_frames']

#: starts of a joint's per-joint fit tried after its first accepted fit when none ends at the noise level: as many as
#: the multi-angle protocol's four trial views per joint give in all (two homographies each and their means, in
#: both Jordan frames: 20), so that its fits and the paper protocol's try every start as before
EXTRA_STARTS = 19


@dataclass(frozen=True, eq=False)
class Generators:
    """The generators of stage 2.

    Attributes
    ----------
    G : ndarray, shape (n, 4, 4)
        Per joint, NaN where none could be estimated.
    rms : ndarray, shape (n,)
        The per-joint fit's RMS over the joint's moved views (inf where none).
    accepted : ndarray of bool, shape (n,)
    threshold : float
        The acceptance threshold, pixels.
    report : dict
        The stage's entry in the result's ``stages``.
    """

    G: np.ndarray
    rms: np.ndarray
    accepted: np.ndarray
    threshold: float
    report: dict


def jordan_frames(G, kind):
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


def _orbit_directions(Jh: np.ndarray) -> np.ndarray:
    """An orthonormal basis (d, 4, 4) of the complement of the matrices commuting with Ĵ (eq. 22):
    the directions D in which ``H_J -> (I + D) H_J`` changes ``G = H_J^-1 Ĵ H_J``; d = 10 for Ĵ_R,
    6 for Ĵ_T (the commutant, 6 or 10 numbers, leaves G as it is)."""
    E = np.eye(16).reshape(16, 4, 4)
    ad = (E @ Jh - Jh @ E).reshape(16, 16).T             # column i: vec([E_i, Ĵ]); its null space is the commutant
    _, s, Vt = np.linalg.svd(ad)
    return Vt[:int((s > 1e-9).sum())].reshape(-1, 4, 4)  # the orthogonal complement of that null space


def _fit_joint(H0, kind, dq, M0, P_left, P_right, left, right, max_nfev):
    """Per-joint fit: ``G = H_J^-1 Ĵ H_J`` and the zero-reference points (N, 3) free, cameras
    held, over the zero views (dq = 0) and the joint's views (analytic Jacobian). Returns
    (G, rms over the moved views, M0 refined (N, 4)).

    H_J is defined only up to the commutant of Ĵ (eq. 22: 6 of its 16 numbers for a p-rotation,
    10 for a p-translation). Left free (H_J's 16 numbers), that gauge made the problem rank-deficient:
    the iterate drifted along it to a nearly singular H_J (condition numbers 1e6 to 1e11) and
    stalled there, at a point that depended on the last digits of the start (a change of 4e-14 in
    H0 took a joint's fit from 0.56 to 4.9 px). So ``H_J = (I + D) H0`` with D only in the
    directions that change G (:func:`_orbit_directions`, 10 numbers, the tangent of the joint's
    conjugacy class at H0): the same minima, a full-rank problem, solved by Levenberg-Marquardt (:mod:`.levenberg`). A
    p-translation keeps the 16-number form and 'trf': restricted to its 6 directions, the fit did
    not reach the noise from the Jordan-frame starts of a two-prismatic chain (21.6 px, not 0.48).
    """
    V, N = len(dq), len(M0)
    obs = np.stack([left, right], axis=2)                 # (V, N, 2, 2)
    mask = np.isfinite(obs).all(axis=3)
    obs = np.nan_to_num(obs)
    Ps = (P_left, P_right)
    Jh = J_ROTATION if kind == REVOLUTE else J_TRANSLATION
    Jv = (prot_exp if kind == REVOLUTE else ptrans_exp)(Jh, dq, check=False)     # exp(dq Ĵ), (V, 4, 4)
    X0 = dehomogenize(M0)
    if kind == REVOLUTE:
        origin, basis = H0, (_orbit_directions(Jh) @ H0).reshape(-1, 16).T    # (16, 10): H = (I + D) H0
    else:
        origin, basis = np.zeros((4, 4)), np.eye(16)      # H itself, all 16 numbers (see above)
    d = basis.shape[1]

    def parts(x):
        H = origin + (basis @ x[:d]).reshape(4, 4)
        M0h = np.c_[x[d:].reshape(N, 3), np.ones(N)]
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
        dH = dH @ basis                                    # (V, N, 4, d)
        Jfull = np.zeros((V, N, 2, 2, d + 3 * N))
        for ci, P in enumerate(Ps):
            _, Jm = perspective_jacobian(M @ P.T)          # eq. 45
            JM = Jm @ P                                    # (V, N, 2, 4)
            Jfull[:, :, ci, :, :d] = JM @ dH
            JX = JM @ dX
            for j in range(N):
                Jfull[:, j, ci, :, d + 3 * j:d + 3 * j + 3] = JX[:, j]
        return Jfull[mask].reshape(-1, d + 3 * N)

    x0 = np.concatenate([np.zeros(d) if kind == REVOLUTE else H0.ravel(), X0.ravel()])
    # a p-rotation: Moré's Levenberg-Marquardt (.levenberg; scipy's MINPACK 'lm' reached the noise level for more
    # joints than 'trf' here, but its result depended on what the process's heap held before); a p-translation's
    # rank-deficient 16-number form: 'trf'
    if kind == REVOLUTE:
        x = levenberg_marquardt(fun, x0, jac, max_nfev=max_nfev)
    else:
        x = least_squares(fun, x0, jac=jac, method='trf', max_nfev=max_nfev, x_scale='jac').x
    r = fun(x).reshape(-1, 2)
    movedv = np.repeat(np.abs(dq) > 0, N * 2).reshape(V, N, 2) & mask
    rmov = (np.stack([project(P, parts(x)[4], check=False) for P in Ps], axis=2) - obs)[movedv]
    rms = float(np.sqrt(np.mean(rmov ** 2))) if len(rmov) else float(np.sqrt(np.mean(r ** 2)))
    try:
        G = (prot_generator if kind == REVOLUTE else ptrans_generator)(parts(x)[0])   # eqs. 24, 30
    except (DegenerateError, InputError):
        return None, np.inf, None
    if not np.isfinite(G).all():
        return None, np.inf, None
    return G, rms, np.c_[x[d:].reshape(N, 3), np.ones(N)]


def _view_generator(H, dqv, kind):
    """The generator of one trial view: the log of its normalized 3D homography H over the encoder's dq."""
    with warnings.catch_warnings():        # a noisy H: its log is only a start anyway
        warnings.simplefilter('ignore', RuntimeWarning)
        return joint_log(H, dqv, kind)


def _view_starts(rec: Reconstruction, k: int, views) -> tuple[list, list]:
    """The single-view generators of joint k (each from the markers that view shares with the zero reference):
    those of the views' homographies refined on the reprojection error (eq. 10 in the images), and those of the
    homographies fitted to the triangulated points (eq. 12, algebraic), tried in that order.

    At 1 px noise the point fit's homography can be far enough off that the per-joint fit from its generator
    ends in a local minimum above the noise; the refined one lies nearer the fit's optimum (bench_calibration's
    analytic scene, paper protocol, 1 px, seed 2: joints 2, 3 at 1.64, 2.65 px from the point fits, at 0.51,
    0.63 px from the refined homographies, as from the truth). The point fit's generators stay as further starts
    (joint 6 of that seed reaches the noise from its own only)."""
    obs, say = rec.views.obs, rec.views.say
    refined, algebraic = [], []
    for v in views:
        common = rec.known0 & obs.visible[v]
        if common.sum() < MIN_MARKERS:
            continue
        dq = rec.views.dq[v, k]
        try:
            H = displacement_from_points(rec.M0[common], rec.M_all[v, common])
            algebraic.append(_view_generator(H, dq, obs.kinds[k]))
            H = refine_displacement(H, rec.M0[common], obs.left[v][common], obs.right[v][common], rec.P_left,
                                    rec.P_right).H
            refined.append(_view_generator(H, dq, obs.kinds[k]))
        except (DegenerateError, InputError, CalibrationError, np.linalg.LinAlgError, ValueError) as exc:
            say(f"{obs.joint_names[k]}: view {v} gives no generator ({exc})")
    return refined, algebraic


def _fit_one_joint(rec: Reconstruction, k: int, threshold: float):
    """Joint k's best per-joint fit from its starts: (G or None, rms, report entry).

    The starts are tried until a fit ends at the noise level (half the acceptance ``threshold``): one accepted
    but above the noise may be a local minimum the next start avoids (bench_calibration's analytic scene, paper
    protocol, 1 px, seed 14: joint 5 at 1.46 px from its first start, 0.59 px from its second). Views whose fit
    cannot quite reach the noise estimate (the continuous sweep's joint readings interpolated at the image
    stamps, 1.05 times it on the prismatic arm; a real arm's unmodelled errors) would try every start (68 for a
    sweep's 16 views: 25 s of a 26 s calibration): at most ``EXTRA_STARTS`` more are tried after the first
    accepted fit (``accepted_at`` in the report: its number)."""
    views_ = rec.views
    name, kind = views_.names[k], views_.kinds[k]
    views = np.flatnonzero(views_.single[:, k])
    candidates = [G0 for starts in _view_starts(rec, k, views)
                  for G0 in ([np.mean(starts, axis=0)] if len(starts) > 1 else []) + starts]
    if not candidates:
        return None, np.inf, {'joint': name, 'accepted': False, 'rms_px': None, 'starts': 0}
    fit_views = np.concatenate([views_.zero_views, views])
    fit_left = views_.obs.left[fit_views][:, rec.known0]
    fit_right = views_.obs.right[fit_views][:, rec.known0]
    fit_dq = views_.dq[fit_views, k]
    best = (None, np.inf)
    tried, accepted_at = 0, None
    for H0 in (H for G0 in candidates for H in jordan_frames(G0, kind)):
        tried += 1
        G, rms, _ = _fit_joint(H0, kind, fit_dq, rec.M0[rec.known0], rec.P_left, rec.P_right, fit_left, fit_right,
                               max_nfev=400)
        if G is not None and rms < best[1]:
            best = (G, rms)
        if best[1] < threshold and accepted_at is None:
            accepted_at = tried
        if best[1] < threshold / 2 or (accepted_at is not None and tried - accepted_at >= EXTRA_STARTS):
            break
    report = {'joint': name, 'accepted': bool(best[1] < threshold),
              'rms_px': float(best[1]) if np.isfinite(best[1]) else None, 'starts': tried, 'accepted_at': accepted_at}
    return best[0], best[1], report


def fit_generators(rec: Reconstruction, settings: CalibrationSettings) -> Generators:
    """Stage 2: every joint's generator, and whether its per-joint fit reaches the noise level."""
    t0 = time.perf_counter()
    n = rec.views.n
    threshold = max(settings.accept_sigma * rec.sigma, 0.05)
    gens = np.full((n, 4, 4), np.nan)
    joint_rms = np.full(n, np.inf)
    joint_report = []
    for k in range(n):
        G, rms, entry = _fit_one_joint(rec, k, threshold)
        if G is not None:
            gens[k], joint_rms[k] = G, rms
        joint_report.append(entry)
    accepted = np.array([r['accepted'] for r in joint_report])
    finite = np.isfinite(joint_rms)
    report = {'name': 'generators', 'rms_px': float(np.max(joint_rms[finite])) if finite.any() else None,
              'threshold_px': threshold, 'joints': joint_report, 'seconds': time.perf_counter() - t0}
    rec.views.say('generators: ' + ', '.join(
        f'{r["joint"]} {r["rms_px"] if r["rms_px"] is None else round(r["rms_px"], 3)} px'
        f'{"" if r["accepted"] else " (not accepted)"}' for r in joint_report))
    return Generators(gens, joint_rms, accepted, threshold, report)
