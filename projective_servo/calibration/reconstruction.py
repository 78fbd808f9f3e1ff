"""Stage 1 of the calibration: epipolar geometry and projective reconstruction (section 2, eq. 3).

F from the correspondences of all views (:func:`projective_servo.epipolar.fundamental_matrix`);
correspondences off the epipolar geometry are dropped; the canonical cameras of eq. (3) moved to a
well-conditioned frame (:func:`conditioning_frame`); linear triangulation of every view and of the
zero reference. The Sampson residual gives the noise level every later stage is judged by.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..epipolar import canonical_cameras, fundamental_matrix, sampson_distance, triangulate
from ..errors import CalibrationError, DegenerateError, InputError
from ..observations import Observations
from ..projection import dehomogenize, project, similarity_conditioner
from .problem import MIN_MARKERS, CalibrationSettings, Views

__all__ = ['Reconstruction', 'conditioning_frame', 'reconstruct']


@dataclass(frozen=True, eq=False)
class Reconstruction:
    """The projective frame and the points of stage 1.

    Attributes
    ----------
    views : Views
        The acquisition with the outlying correspondences set to NaN.
    F : ndarray, shape (3, 3)
    sigma : float
        Pixel noise estimated from the Sampson residuals.
    P_left, P_right : ndarray, shape (3, 4)
        The canonical cameras in the conditioned frame.
    M_all : ndarray, shape (V, N, 4)
        Every view's triangulated points (last coordinate 1; NaN where not seen in both images).
    M0 : ndarray, shape (N, 4)
        The zero reference's points from the images averaged over the zero views.
    known0 : ndarray of bool, shape (N,)
        Markers seen in both images at the zero reference.
    report : dict
        The stage's entry in the result's ``stages``.
    """

    views: Views
    F: np.ndarray
    sigma: float
    P_left: np.ndarray
    P_right: np.ndarray
    M_all: np.ndarray
    M0: np.ndarray
    known0: np.ndarray
    report: dict


def conditioning_frame(M: np.ndarray) -> np.ndarray:
    """A 4x4 T putting homogeneous points (N, 4), all on one side of the plane at infinity, into a
    frame where they are finite, centred and of mean distance sqrt(3) (then ``M' = M @ T.T``).

    The plane sent to infinity is the mean direction of the (unit, sign-consistent) points, so it
    stays far from all of them.
    """
    U = M / np.linalg.norm(M, axis=1, keepdims=True)
    pi = U.mean(axis=0)
    pi /= np.linalg.norm(pi)
    if (U @ pi).min() <= 0.05:
        raise CalibrationError('the reconstructed points do not lie on one side of a plane '
                               '(inconsistent correspondences?)')
    # rows: an orthonormal basis of pi's complement, then pi
    _, _, Vt = np.linalg.svd(pi[None, :])
    T = np.vstack([Vt[1:], pi])
    return similarity_conditioner(dehomogenize(U @ T.T)) @ T


def _without_outliers(views: Views, F: np.ndarray, settings: CalibrationSettings):
    """Correspondences beyond ``outlier_px`` and beyond 5 robust sigmas (never the noise's own
    tails) from F set to NaN: (views, number dropped)."""
    obs, vis = views.obs, views.obs.visible
    dist = sampson_distance(F, obs.left[vis], obs.right[vis])
    cut = max(settings.outlier_px, 5.0 * 1.4826 * float(np.median(dist)))
    outliers = dist > cut
    if not outliers.any():
        return views, 0
    # correspondences off the epipolar geometry (mismatched or misdetected markers) are dropped
    where = np.argwhere(vis)[outliers]
    _check_views_keep_markers(views, where, cut, float(np.median(dist)))
    left, right = obs.left.copy(), obs.right.copy()
    left[where[:, 0], where[:, 1]] = np.nan
    right[where[:, 0], where[:, 1]] = np.nan
    views = Views.of(Observations(obs.joints, obs.zero_reference, obs.q, left, right, obs.marker_ids), views.say)
    views.say(f'epipolar: {int(outliers.sum())} correspondence(s) farther than {cut:.3g} px from the epipolar '
              f'geometry dropped')
    return views, int(outliers.sum())


def _check_views_keep_markers(views: Views, where: np.ndarray, cut: float, median: float) -> None:
    """CalibrationError naming the view(s) whose markers the epipolar outliers would leave too few of."""
    vis = views.obs.visible
    dropped = np.bincount(where[:, 0], minlength=views.obs.n_views)
    left = vis.sum(axis=1) - dropped
    short = [v for v in range(views.obs.n_views) if dropped[v] and left[v] < MIN_MARKERS]
    if short:
        v = short[0]
        raise CalibrationError(
            f'view {v} (q = {np.round(views.obs.q[v], 4).tolist()}): {int(dropped[v])} of its {int(vis[v].sum())} '
            f'markers are off the epipolar geometry of the other views (farther than {cut:.3g} px, the median '
            f'being {median:.3g} px), leaving {int(left[v])}: its two images disagree (a shifted image, '
            f'frames of different instants, mismatched markers?)'
            + (f'; so do views {short[1:]}' if len(short) > 1 else ''))


def _zero_reference(views: Views, P_left, P_right):
    """Each image averaged over the zero views, then triangulated: (M0 (N, 4), known0 (N,))."""
    obs, zero_views = views.obs, views.zero_views
    zl = np.nanmean(obs.left[zero_views], axis=0) if len(zero_views) > 1 else obs.left[zero_views[0]]
    zr = np.nanmean(obs.right[zero_views], axis=0) if len(zero_views) > 1 else obs.right[zero_views[0]]
    known0 = np.isfinite(zl).all(axis=1) & np.isfinite(zr).all(axis=1)
    M0 = np.full((obs.n_markers, 4), np.nan)
    M0[known0] = triangulate(P_left, P_right, zl[known0], zr[known0], optimal=False)
    M0[known0] /= M0[known0, 3:]
    return M0, known0


def reconstruct(views: Views, settings: CalibrationSettings, rng: np.random.Generator) -> Reconstruction:
    """Stage 1: F, outliers dropped, the noise level, cameras and points in a conditioned frame."""
    t0 = time.perf_counter()
    obs, vis = views.obs, views.obs.visible
    # check_observations leaves >= 2 views of >= MIN_MARKERS markers: fundamental_matrix's own
    # minimum (8 finite correspondences) always holds; what can fail is a degenerate configuration
    xl, xr = obs.left[vis], obs.right[vis]
    try:
        fit = fundamental_matrix(xl, xr, ransac_threshold=settings.outlier_px, rng=rng)
    except (InputError, DegenerateError) as exc:
        raise CalibrationError(f'the fundamental matrix cannot be estimated from the {len(xl)} correspondences: '
                               f'{exc}') from None
    F = fit.F
    views, n_outliers = _without_outliers(views, F, settings)
    obs, vis = views.obs, views.obs.visible
    xl, xr = obs.left[vis], obs.right[vis]
    d = sampson_distance(F, xl, xr)
    sigma = float(np.sqrt(np.mean(d ** 2) * len(d) / max(len(d) - 7, 1)))
    P_l, P_r = canonical_cameras(F)
    M_all = np.full((obs.n_views, obs.n_markers, 4), np.nan)
    M_all[vis] = triangulate(P_l, P_r, xl, xr, optimal=False)
    T = conditioning_frame(M_all[vis])
    Tinv = np.linalg.inv(T)
    P_l, P_r = P_l @ Tinv, P_r @ Tinv
    M_all = M_all @ T.T
    M0, known0 = _zero_reference(views, P_l, P_r)
    M_all[vis] /= M_all[vis][:, 3:]
    rep = np.concatenate([(project(P_l, M_all[vis]) - xl).ravel(), (project(P_r, M_all[vis]) - xr).ravel()])
    report = {'name': 'epipolar', 'rms_px': float(np.sqrt(np.mean(rep ** 2))), 'outliers': n_outliers,
              'sampson_rms_px': float(np.sqrt(np.mean(d ** 2))), 'noise_estimate_px': sigma,
              'correspondences': len(xl), 'seconds': time.perf_counter() - t0}
    views.say(f'epipolar: {len(xl)} correspondences, Sampson RMS {np.sqrt(np.mean(d ** 2)):.3f} px')
    if sigma > settings.max_noise_px:
        raise CalibrationError(f'the pixel noise estimated from the epipolar geometry is {sigma:.3g} px, above '
                               f'the {settings.max_noise_px:g} px a usable model needs: stopping (are the features '
                               'noisy, or the two images not taken at the same instant?)')
    if known0.sum() < MIN_MARKERS:
        raise CalibrationError(f'only {int(known0.sum())} markers are seen in both images at the zero reference; '
                               f'at least {MIN_MARKERS} are needed')
    return Reconstruction(views, F, sigma, P_l, P_r, M_all, M0, known0, report)
