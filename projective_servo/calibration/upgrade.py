"""Closed-form upgrade of projective generators to one shared rig geometry (sections 4.1, 4.3).

Every generator of one rig is ``G_k = H^-1 T̂_k H`` with the same H. Two facts give H up to a
similarity without any metric knowledge:

1. The plane at infinity is a common left null vector of all generators (the orbit hyperplanes
   of section 4.3; ERRATA "useful facts"): ``pi^T G_k = 0``. Sending it to infinity makes the
   frame affine: ``H_a G_k H_a^-1 = [[A_k, b_k], [0, 0]]``.
2. In the affine frame each rotation block is ``A_k = K [w_k]x K^-1``, so ``A_k W + W A_k^T = 0``
   for the single symmetric ``W = K K^T`` (linear in W; two non-parallel axes fix it up to
   scale). ``H = diag(K^-1, 1) H_a`` then makes every rotation block skew.

When all axes are parallel (a planar arm) both steps are ambiguous: the common left null space of
the generators is two-dimensional (the planes perpendicular to the axes share it) and W has a
two-dimensional solution space. The upgrade then picks, within each, the member that makes the
rotation blocks most nearly similar to skew matrices and W best conditioned; any such frame
represents the arm exactly, which is all the later bundle adjustment needs.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import minimize_scalar

from ..errors import CalibrationError
from ..joints import REVOLUTE

__all__ = [
    'UpgradeResult',
    'affine_frame',
    'metric_upgrade',
    'plane_at_infinity',
    'symmetric_w',
    'twist_from_generator',
]


@dataclass
class UpgradeResult:
    """Outcome of :func:`metric_upgrade`.

    Attributes
    ----------
    H : ndarray, shape (4, 4)
        Projective frame -> metric-like frame: ``T̂_k ~ H G_k H^-1``, points ``H M``.
    plane : ndarray, shape (4,)
        The plane at infinity in the projective frame (unit norm).
    skewness : ndarray, shape (n_used,)
        ``|sym(A'_k)| / |A'_k|`` of each used revolute generator after the upgrade (0 = exact).
    planar : bool
        The axes were found (nearly) parallel and the ambiguous branch was taken.
    """

    H: np.ndarray
    plane: np.ndarray
    skewness: np.ndarray
    planar: bool


def plane_at_infinity(generators) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Common left null vector of generators (k, 4, 4): ``pi^T G_k ~ 0`` (section 4.3).

    Returns the unit plane (4,) and the right singular vectors/values of the stacked system, so
    that a caller can see whether the null space is one- or two-dimensional: ``(pi, s, Vt)``.
    """
    G = np.asarray(generators, dtype=float)
    G = G / np.linalg.norm(G, axis=(1, 2), keepdims=True)
    A = np.concatenate([g.T for g in G], axis=0)      # rows: G_k^T pi = 0
    _, s, Vt = np.linalg.svd(A, full_matrices=False)
    return Vt[-1], s, Vt


def affine_frame(plane) -> np.ndarray:
    """A 4x4 H_a whose last row is the plane and whose first rows complete it to a basis."""
    plane = np.asarray(plane, dtype=float)
    plane = plane / np.linalg.norm(plane)
    _, _, Vt = np.linalg.svd(plane[None, :])
    return np.vstack([Vt[1:], plane])


def _rotation_blocks(generators, H_a):
    out = []
    Hinv = np.linalg.inv(H_a)
    for G in generators:
        A = (H_a @ G @ Hinv)[:3, :3]
        t = -np.trace(A @ A) / 2.0
        out.append(A / np.sqrt(t) if t > 1e-12 else A / max(np.linalg.norm(A), 1e-300))
    return out


_SYM_INDEX = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)]


def _w_basis():
    B = np.zeros((6, 3, 3))
    for k, (i, j) in enumerate(_SYM_INDEX):
        B[k, i, j] = B[k, j, i] = 1.0
    return B


def symmetric_w(blocks) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``A_k W + W A_k^T = 0`` for symmetric W (least squares over the blocks (k, 3, 3)).

    Returns the singular values (6,) of the linear system and its right singular vectors as
    symmetric matrices (6, 3, 3), smallest last.
    """
    B = _w_basis()
    rows = []
    for A in blocks:
        E = A[None] @ B + B @ A.T[None]           # (6, 3, 3): image of each basis matrix
        rows.append(E.reshape(6, 9).T)
    M = np.concatenate(rows, axis=0)
    _, s, Vt = np.linalg.svd(M, full_matrices=False)
    return s, np.einsum('kb,bij->kij', Vt, B)


def _condition(W):
    e = np.linalg.eigvalsh(W)
    if e[-1] <= 0:
        e = -e[::-1]
    return e[0] / e[-1] if e[-1] > 0 else -np.inf


def _best_pd(W1, W2):
    """The best-conditioned positive definite combination of two symmetric matrices."""
    phis = np.linspace(0, 2 * np.pi, 73)
    scores = [_condition(np.cos(p) * W1 + np.sin(p) * W2) for p in phis]
    p0 = phis[int(np.argmax(scores))]
    fine = np.linspace(p0 - 0.09, p0 + 0.09, 19)
    p = fine[int(np.argmax([_condition(np.cos(f) * W1 + np.sin(f) * W2) for f in fine]))]
    W = np.cos(p) * W1 + np.sin(p) * W2
    return W if np.trace(W) > 0 else -W


def _w_residual(generators, plane):
    blocks = _rotation_blocks(generators, affine_frame(plane))
    s, _ = symmetric_w(blocks)
    return s[-1] / s[0]


def metric_upgrade(generators, kinds, planar_tol=0.08) -> UpgradeResult:
    """The frame ``H`` in which the given (refined) generators are nearly exact twists.

    Parameters
    ----------
    generators : ndarray, shape (k, 4, 4)
        Refined generators of the joints to use (per rad or per m), in one projective frame.
    kinds : sequence of str, length k
    planar_tol : float
        Relative singular-value level below which a second null direction counts as present.

    Raises
    ------
    CalibrationError
        Without any revolute generator, or when no positive definite W exists.
    """
    G = np.asarray(generators, dtype=float)
    kinds = list(kinds)
    rev = [g for g, kind in zip(G, kinds) if kind == REVOLUTE]
    plane, s, Vt = plane_at_infinity(G)
    if not rev:
        # only prismatic joints: an affine frame is all there is. Their generators k h4^T carry the
        # plane at infinity as their row (eq. 30), better determined than a common null vector
        rows: list[np.ndarray] = []
        for g in G:
            v = np.linalg.svd(g)[2][0]
            rows.append(v if not rows or v @ rows[0] >= 0 else -v)
        plane = np.mean(rows, axis=0)
        plane /= np.linalg.norm(plane)
        return UpgradeResult(affine_frame(plane), plane, np.zeros(0), False)
    candidates = [(plane, False)]
    flat = False
    if len(G) > 1 and s[-2] < planar_tol * s[0]:
        # a second small singular value: the axes may all be parallel. Search the pencil of the
        # two smallest directions for the plane that leaves the rotation blocks similar to skew
        # matrices; keep it only if the upgrade it gives is better.
        n1, n2 = Vt[-1], Vt[-2]
        ts = np.linspace(0, np.pi, 73)
        vals = [_w_residual(rev, np.cos(t) * n1 + np.sin(t) * n2) for t in ts]
        t0 = ts[int(np.argmin(vals))]
        # every plane of the pencil as good as the best (exactly parallel axes): the plane at infinity is not
        # determined, whichever of them the skewness below keeps by its last digits
        flat = max(vals) <= 10 * max(min(vals), 1e-15)
        res = minimize_scalar(lambda t: _w_residual(rev, np.cos(t) * n1 + np.sin(t) * n2),
                              bounds=(t0 - 0.05, t0 + 0.05), method='bounded', options={'xatol': 1e-8})
        t = res.x if res.fun <= min(vals) else t0
        candidates.append((np.cos(t) * n1 + np.sin(t) * n2, True))
    best = None
    for pl, pencil in candidates:
        try:
            H, skew, ambiguous_w = _upgrade_from_plane(rev, pl)
        except CalibrationError:
            continue
        score = float(np.mean(skew))
        if best is None or score < best[0] - 1e-9:
            best = (score, UpgradeResult(H, pl / np.linalg.norm(pl), skew, bool(pencil or ambiguous_w)))
    if best is None:
        raise CalibrationError('metric upgrade failed: no positive definite W solves A W + W A^T = 0')
    return replace(best[1], planar=True) if flat else best[1]


def _skewness(rev, H):
    Hinv = np.linalg.inv(H)
    out = []
    for g in rev:
        A = (H @ g @ Hinv)[:3, :3]
        out.append(np.linalg.norm(A + A.T) / 2 / max(np.linalg.norm(A), 1e-300))
    return np.array(out)


def _metric_from_w(W, H_a):
    e, U = np.linalg.eigh(W)
    if e[0] <= 1e-6 * e[-1]:
        e = np.maximum(e, 1e-6 * e[-1])     # noise made W indefinite: nearest positive definite
        W = U @ np.diag(e) @ U.T
    W = W / np.trace(W) * 3.0
    K = np.linalg.cholesky(W)
    H = np.eye(4)
    H[:3, :3] = np.linalg.inv(K)
    return H @ H_a


def _refine_w(rev, H, iterations=3):
    """Re-solve W in the current metric-like frame (the linear system is then well balanced)."""
    for _ in range(iterations):
        Hinv = np.linalg.inv(H)
        blocks = []
        for g in rev:
            A = (H @ g @ Hinv)[:3, :3]
            t = -np.trace(A @ A) / 2.0
            blocks.append(A / np.sqrt(t) if t > 1e-12 else A)
        _, Ws = symmetric_w(blocks)
        W = Ws[-1] if np.trace(Ws[-1]) > 0 else -Ws[-1]
        if np.linalg.eigvalsh(W)[0] <= 0:
            W = _best_pd(Ws[-1], Ws[-2])
            if np.linalg.eigvalsh(W)[0] <= 0:
                break
        H_new = _metric_from_w(W, H)
        if np.mean(_skewness(rev, H_new)) > np.mean(_skewness(rev, H)):
            break
        H = H_new
    return H


def _upgrade_from_plane(rev, plane):
    """(H, skewness, W was ambiguous) for one candidate plane at infinity."""
    H_a = affine_frame(plane)
    blocks = _rotation_blocks(rev, H_a)
    _, Ws = symmetric_w(blocks)
    Ws_cands = []
    W = Ws[-1] if np.trace(Ws[-1]) > 0 else -Ws[-1]
    if np.linalg.eigvalsh(W)[0] > 0:
        Ws_cands.append((W, False))
    # with parallel axes (or noise) the best W may be a combination of the two smallest
    Wb = _best_pd(Ws[-1], Ws[-2])
    if np.linalg.eigvalsh(Wb)[0] > 0:
        Ws_cands.append((Wb, True))
    if not Ws_cands:
        Ws_cands.append((W, False))
    best = None
    for W, amb in Ws_cands:
        if np.linalg.eigvalsh(W)[-1] <= 0:
            continue
        H = _refine_w(rev, _metric_from_w(W, H_a))
        skew = _skewness(rev, H)
        if best is None or np.mean(skew) < np.mean(best[1]) - 1e-9:
            best = (H, skew, amb)
    if best is None:
        raise CalibrationError('metric upgrade failed: no positive definite W solves A W + W A^T = 0')
    return best


def candidate_upgrades(generators, kinds) -> list:
    """Upgrades from all generators and from every pair of revolute generators.

    With noisy generators the closed form from all of them is not always the best start: joints
    whose markers are close to their axis give poor generators. The caller scores each candidate
    (e.g. by the reprojection error of the twists it implies) and keeps the best.
    """
    G = np.asarray(generators, dtype=float)
    kinds = list(kinds)
    out = []
    try:
        out.append(metric_upgrade(G, kinds))
    except CalibrationError:
        pass
    rev = [k for k, kind in enumerate(kinds) if kind == REVOLUTE]
    if len(rev) > 2:
        plane_all = plane_at_infinity(G)[0]
        for a in range(len(rev)):
            for b in range(a + 1, len(rev)):
                pair = [G[rev[a]], G[rev[b]]]
                for plane in (plane_all, None):
                    try:
                        if plane is None:
                            out.append(metric_upgrade(np.array(pair), [REVOLUTE, REVOLUTE]))
                        else:
                            H, skew, amb = _upgrade_from_plane(pair, plane)
                            out.append(UpgradeResult(H, plane, skew, amb))
                    except (CalibrationError, np.linalg.LinAlgError):
                        continue
    return out


def twist_from_generator(T, kind):
    """The nearest twist of a 4x4 generator in a metric-like frame.

    Returns ``(axis (3,), point (3,))``: for a revolute joint the unit axis w (the skew part of
    the rotation block) and the point on the axis nearest the origin; for a prismatic joint the
    translation per unit of joint value and zeros.
    """
    T = np.asarray(T, dtype=float)
    if kind != REVOLUTE:
        return T[:3, 3].copy(), np.zeros(3)
    S = (T[:3, :3] - T[:3, :3].T) / 2.0
    w = np.array([S[2, 1], S[0, 2], S[1, 0]])
    nw = np.linalg.norm(w)
    if nw < 1e-12:
        raise CalibrationError('a revolute generator has no rotation part after the upgrade')
    t = T[:3, 3] / nw
    w = w / nw
    p = np.cross(w, t)
    return w, p
