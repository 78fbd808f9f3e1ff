"""A Levenberg-Marquardt least-squares solver that reads only memory it wrote (the per-joint generator fit's).

Moré's trust-region form of the method ("The Levenberg-Marquardt algorithm: implementation and theory", 1978),
the one MINPACK's ``lmder`` implements: variables scaled by the largest column norms of the Jacobian seen so far,
an initial step bound ``factor`` times the scaled norm of the start, the bound's updates from the ratio of the
actual to the predicted reduction, and MINPACK's stopping tests (``ftol``, ``xtol``, ``max_nfev``). The
Levenberg-Marquardt parameter for a step bound is found on the SVD of the scaled Jacobian (Moré's safeguarded
Newton iteration on ``|D p(par)| - delta``) instead of MINPACK's pivoted QR.

Why not ``scipy.optimize.least_squares(method='lm')``: scipy's MINPACK (1.17) gave results that depended on
what the process's heap held before the call (the same inputs gave other last digits after other memory was
freed; doc/study_determinism.md), so a study's records depended on the worker that ran them and on what it had
run before. Here every array is numpy's and every operation deterministic: the same inputs give the same bits.
"""
from __future__ import annotations

import numpy as np

__all__ = ['levenberg_marquardt']

_EPS = np.finfo(float).eps


def _lm_parameter(s, Vt, g, delta, par):
    """(scaled step z, par): ``z = -V diag(s / (s^2 + par)) g`` with ``| |z| - delta | <= 0.1 delta``, or the
    Gauss-Newton step (par 0) when it is within 1.1 delta (Moré's lmpar on the SVD ``J D^-1 = U s Vt``, g = U^T f)."""
    keep = s > _EPS * (s[0] if len(s) else 0.0) * max(len(s), 1)
    full = bool(keep.all())

    def step(p):
        w = s / (s ** 2 + p) if p > 0 else 1.0 / np.where(keep, s, 1.0)
        return -(Vt.T @ (np.where(keep, w, 0.0) * g))

    z = step(0.0)
    phi = float(np.linalg.norm(z)) - delta
    if phi <= 0.1 * delta:
        return z, 0.0
    # bounds of the parameter: the Newton iterate from 0 (a lower bound; full rank only) and |A^T f| / delta
    zn = float(np.linalg.norm(z))
    lower = 0.0
    if full:
        dphi = -float(np.sum(g ** 2 / s ** 4)) / zn          # d|z|/dpar at 0
        lower = -(phi / dphi) * (zn / delta)
    gnorm = float(np.linalg.norm(s * g))
    upper = gnorm / delta if gnorm > 0.0 else np.finfo(float).tiny / min(delta, 0.1)
    par = min(max(par, lower), upper)
    if par == 0.0:
        par = gnorm / zn
    for _ in range(10):
        if par == 0.0:
            par = max(np.finfo(float).tiny, 0.001 * upper)
        z = step(par)
        zn = float(np.linalg.norm(z))
        phi = zn - delta
        if abs(phi) <= 0.1 * delta:
            break
        # d|z|/dpar = -sum(s^2 g^2 / (s^2 + par)^3) / |z|
        dphi = -float(np.sum(np.where(keep, s ** 2 * g ** 2 / (s ** 2 + par) ** 3, 0.0))) / zn
        if phi > 0:
            lower = max(lower, par)
        else:
            upper = min(upper, par)
        par = max(lower, par - (phi / dphi) * (zn / delta))
    return z, par


def levenberg_marquardt(fun, x0, jac, ftol: float = 1e-8, xtol: float = 1e-8, gtol: float = 1e-8,
                        max_nfev: int = 400, factor: float = 100.0) -> np.ndarray:
    """The x minimizing ``|fun(x)|^2`` from ``x0``; ``jac(x)`` the (m, n) Jacobian of ``fun``; at most ``max_nfev``
    evaluations of ``fun``; the tolerances those of ``scipy.optimize.least_squares`` (see the module's docstring)."""
    x = np.array(x0, dtype=float)
    f = np.asarray(fun(x), dtype=float)
    nfev, fnorm = 1, float(np.linalg.norm(f))
    par, delta, first = 0.0, 0.0, True
    diag = np.ones(len(x))
    while True:
        J = np.asarray(jac(x), dtype=float)
        if not np.isfinite(J).all():                # nowhere to go from here: the caller judges the residual
            return x
        norms = np.linalg.norm(J, axis=0)
        if first:
            diag = np.where(norms == 0.0, 1.0, norms)
            delta = factor * float(np.linalg.norm(diag * x)) or factor
        if fnorm == 0.0:
            return x
        with np.errstate(divide='ignore', invalid='ignore'):
            cosines = np.where(norms > 0.0, np.abs(J.T @ f) / (fnorm * norms), 0.0)
        if float(cosines.max(initial=0.0)) <= gtol:
            return x
        diag = np.maximum(diag, norms)
        U, s, Vt = np.linalg.svd(J / diag, full_matrices=False)
        g = U.T @ f
        while True:
            z, par = _lm_parameter(s, Vt, g, delta, par)
            p = z / diag
            pnorm = float(np.linalg.norm(z))
            if first:
                delta = min(delta, pnorm)
            x_new = x + p
            f_new = np.asarray(fun(x_new), dtype=float)
            nfev += 1
            fnorm1 = float(np.linalg.norm(f_new))
            actred = 1.0 - (fnorm1 / fnorm) ** 2 if 0.1 * fnorm1 < fnorm else -1.0
            temp1 = float(np.linalg.norm(J @ p)) / fnorm
            temp2 = np.sqrt(par) * pnorm / fnorm
            prered = temp1 ** 2 + temp2 ** 2 / 0.5
            dirder = -(temp1 ** 2 + temp2 ** 2)
            ratio = actred / prered if prered != 0.0 else 0.0
            if ratio <= 0.25:
                temp = 0.5 if actred >= 0.0 else 0.5 * dirder / (dirder + 0.5 * actred)
                if 0.1 * fnorm1 >= fnorm or temp < 0.1:
                    temp = 0.1
                delta = temp * min(delta, pnorm / 0.1)
                par /= temp
            elif par == 0.0 or ratio >= 0.75:
                delta = pnorm / 0.5
                par *= 0.5
            if ratio >= 1e-4:
                x, f, fnorm, first = x_new, f_new, fnorm1, False
            xnorm = float(np.linalg.norm(diag * x))
            converged = (abs(actred) <= ftol and prered <= ftol and 0.5 * ratio <= 1.0) or delta <= xtol * xnorm
            stuck = (abs(actred) <= _EPS and prered <= _EPS and 0.5 * ratio <= 1.0) or delta <= _EPS * xnorm
            if converged or stuck or nfev >= max_nfev:
                return x
            if ratio >= 1e-4:
                break
