"""Projective displacements: DLT, reprojection refinement, normalization (eqs. 10-12)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from projective_servo.displacement import (
    displacement_from_points,
    normalize_displacement,
    refine_displacement,
)
from projective_servo.epipolar import (
    canonical_cameras,
    fundamental_matrix,
    triangulate,
)
from projective_servo.errors import DegenerateError, InputError
from projective_servo.projection import project
from projective_servo.testing import random_projective_frame

# ------------------------------------------------------------------------------------- test scenes

def stereo_rig(f=1000.0, baseline=0.2, vergence_deg=20.0):
    """768 x 576 cameras on the x axis, each turned by half the vergence towards the other."""
    K = np.array([[f, 0, 384.0], [0, f, 288.0], [0, 0, 1.0]])
    cams = []
    for x, yaw in ((-baseline / 2, vergence_deg / 2), (baseline / 2, -vergence_deg / 2)):
        R = Rotation.from_euler('y', yaw, degrees=True).as_matrix()
        cams.append(K @ np.hstack([R.T, -R.T @ np.array([[x], [0.0], [0.0]])]))
    return cams


def homogeneous(X):
    return np.hstack([X, np.ones((X.shape[0], 1))])


def ball_points(rng, n, centre=(0.0, 0.0, 1.0), radius=0.15):
    """Points uniform in a ball (0.3 m across): any rotation about its centre keeps it in view."""
    d = rng.normal(size=(n, 3))
    d *= (radius * rng.uniform(0, 1, (n, 1)) ** (1 / 3)) / np.linalg.norm(d, axis=1, keepdims=True)
    return homogeneous(np.asarray(centre) + d)


def random_rigid(rng, max_angle_deg=60.0, max_translation=0.05, about=(0.0, 0.0, 1.0)):
    """A rigid motion about a point of the workspace (rotation angle, 4x4, angle in rad)."""
    angle = np.radians(rng.uniform(10.0, max_angle_deg))
    axis = rng.normal(size=3)
    R = Rotation.from_rotvec(angle * axis / np.linalg.norm(axis)).as_matrix()
    c = np.asarray(about)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = c - R @ c + rng.uniform(-max_translation, max_translation, 3)
    return T, angle


def rig_scene(rng, n):
    """Realistic rig, points in a ball 0.3 m across, 1 m away, a rigid motion T, a random projective frame.

    Returns cameras of the projective frame (P H_PE), M0 = H_PE^-1 N0, the true homography
    H = H_PE^-1 T H_PE (eq. 11), the exact images after the motion, and the rotation angle.
    """
    P_left, P_right = stereo_rig()
    H_PE = random_projective_frame(rng)
    N0 = ball_points(rng, n)
    T, angle = random_rigid(rng)
    M0 = N0 @ np.linalg.inv(H_PE).T
    H = np.linalg.inv(H_PE) @ T @ H_PE
    Pl, Pr = P_left @ H_PE, P_right @ H_PE
    x_left, x_right = project(Pl, M0 @ H.T), project(Pr, M0 @ H.T)
    for x in (x_left, x_right, project(Pl, M0), project(Pr, M0)):
        assert (x > 0).all() and (x[:, 0] < 768).all() and (x[:, 1] < 576).all()
    return Pl, Pr, M0, H, x_left, x_right, angle


def rel_error(A, B):
    return np.linalg.norm(A - B) / np.linalg.norm(B)


# ------------------------------------------------------------------------------------ normalization

@settings(max_examples=40)
@given(seed=st.integers(0, 2 ** 32 - 1), scale=st.floats(1e-3, 1e3), negative=st.booleans())
def test_normalization_is_scale_invariant_with_unit_determinant(seed, scale, negative):
    rng = np.random.default_rng(seed)
    H = random_projective_frame(rng)
    Hn = normalize_displacement(H)
    assert abs(np.linalg.det(Hn)) == pytest.approx(1.0, rel=1e-12)
    assert np.sign(np.linalg.det(Hn)) == np.sign(np.linalg.det(H))
    assert np.trace(Hn) >= 0
    np.testing.assert_allclose(normalize_displacement((-scale if negative else scale) * H), Hn, rtol=1e-10,
                               atol=1e-12)


@settings(max_examples=40)
@given(seed=st.integers(0, 2 ** 32 - 1))
def test_normalized_p_displacement_equals_the_similar_euclidean_one(seed):
    """Eqs. 11-12: gamma H_PE^-1 T H_PE normalizes back to H_PE^-1 T H_PE, trace 2 + 2 cos theta."""
    rng = np.random.default_rng(seed)
    H_PE = random_projective_frame(rng)
    T, angle = random_rigid(rng)
    H = np.linalg.inv(H_PE) @ T @ H_PE
    gamma = rng.uniform(0.1, 10) * rng.choice([-1, 1])
    Hn = normalize_displacement(gamma * H)
    assert rel_error(Hn, H) < 1e-10
    assert np.trace(Hn) == pytest.approx(2 + 2 * np.cos(angle), abs=1e-9)


def test_normalization_errors():
    with pytest.raises(InputError, match='finite 4x4'):
        normalize_displacement(np.eye(3))
    with pytest.raises(InputError, match='finite 4x4'):
        normalize_displacement(np.full((4, 4), np.nan))
    with pytest.raises(DegenerateError, match='singular'):
        normalize_displacement(np.diag([1.0, 1.0, 1.0, 0.0]))


# ------------------------------------------------------------------------------- DLT, exact data

@settings(max_examples=40)
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.integers(5, 40))
def test_dlt_recovers_a_random_homography_from_exact_points(seed, n):
    rng = np.random.default_rng(seed)
    H = random_projective_frame(rng)
    M0 = rng.normal(size=(n, 4))                                  # general projective points
    M1 = (M0 @ H.T) * rng.uniform(0.2, 5, (n, 1)) * rng.choice([-1, 1], (n, 1))
    assert rel_error(displacement_from_points(M0, M1), normalize_displacement(H)) < 1e-9


@settings(max_examples=40)
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.integers(5, 30))
def test_dlt_recovers_a_rigid_motion_in_a_projective_frame(seed, n):
    rng = np.random.default_rng(seed)
    _, _, M0, H, _, _, angle = rig_scene(rng, n)
    M1 = M0 @ H.T
    Hn = displacement_from_points(M0, M1)
    assert rel_error(Hn, H) < 1e-9
    assert np.linalg.det(Hn) == pytest.approx(1.0) and np.trace(Hn) == pytest.approx(2 + 2 * np.cos(angle))


def test_dlt_with_points_at_infinity_and_missing_rows():
    rng = np.random.default_rng(11)
    H = random_projective_frame(rng)
    M0 = rng.normal(size=(9, 4))
    M0[:3, 3] = 0.0                                               # three points exactly at infinity
    M0[3, 3] = 1e-9                                               # one nearly so
    M1 = M0 @ H.T
    assert rel_error(displacement_from_points(M0, M1), normalize_displacement(H)) < 1e-9
    M1[7] = np.nan
    M0[8, 2] = np.nan
    assert rel_error(displacement_from_points(M0, M1), normalize_displacement(H)) < 1e-9
    # A cloud with one point far outside also takes the whitening path.
    M0 = homogeneous(rng.normal(size=(8, 3)))
    M0[0, :3] *= 1e5
    assert rel_error(displacement_from_points(M0, M0 @ H.T), normalize_displacement(H)) < 1e-9


def test_dlt_errors():
    rng = np.random.default_rng(12)
    H = random_projective_frame(rng)
    M0 = rng.normal(size=(6, 4))
    with pytest.raises(InputError, match='at least 5 points finite in both M0 and M1, got 4'):
        displacement_from_points(M0[:4], M0[:4] @ H.T)
    M1 = M0 @ H.T
    M1[[1, 4]] = np.nan
    with pytest.raises(InputError, match='got 4'):
        displacement_from_points(M0, M1)
    bad = M0.copy()
    bad[2, 1] = np.inf
    with pytest.raises(InputError, match=r'M0 contains infinite values \(rows \[2\]\)'):
        displacement_from_points(bad, M0 @ H.T)
    bad = M0.copy()
    bad[3] = 0.0
    with pytest.raises(InputError, match=r'M1 has all-zero rows \[3\]'):
        displacement_from_points(M0, bad)
    with pytest.raises(InputError, match='same shape'):
        displacement_from_points(M0, M0[:5])
    with pytest.raises(InputError, match=r'shape \(N, 4\)'):
        displacement_from_points(M0[:, :3], M0[:, :3])


def test_dlt_degenerate_configurations():
    rng = np.random.default_rng(13)
    H = random_projective_frame(rng)
    # Five points, four of them coplanar (z = 0).
    M0 = homogeneous(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0.3, 0.2, 1.0]]))
    with pytest.raises(DegenerateError, match=r'not in general position \(design matrix rank 14 < 15\)'):
        displacement_from_points(M0, M0 @ H.T)
    # All points on one plane.
    M0 = homogeneous(np.c_[rng.normal(size=(12, 2)), np.zeros(12)])
    with pytest.raises(DegenerateError, match='not in general position'):
        displacement_from_points(M0, M0 @ H.T)
    # Six rows but only four distinct points (two repeated at another scale).
    M0 = rng.normal(size=(4, 4))
    M0 = np.vstack([M0, M0[:2] * 3.0])
    with pytest.raises(DegenerateError, match='not in general position'):
        displacement_from_points(M0, M0 @ H.T)


# -------------------------------------------------------------------------------------- refinement

@settings(max_examples=25)
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.integers(5, 20))
def test_refinement_of_exact_data_converges_to_the_truth(seed, n):
    rng = np.random.default_rng(seed)
    Pl, Pr, M0, H, x_left, x_right, _ = rig_scene(rng, n)
    start = H @ (np.eye(4) + 1e-3 * rng.normal(size=(4, 4)))
    res = refine_displacement(start, M0, x_left, x_right, Pl, Pr)
    assert rel_error(res.H, H) < 1e-9
    assert res.rms < 1e-7 and res.n_points == n and res.n_residuals == 4 * n
    assert res.residuals.shape == (n, 4)


def test_refined_residual_matches_the_maximum_likelihood_expectation():
    """H&Z Result 5.2 with M0 exact: 4N measurements, 15 parameters.

    E[rms^2] = sigma^2 (1 - 15/(4N)). With N = 10 one fit's rms^2 / expectation has relative std
    sqrt(2/25) = 0.28; over 60 seeds the mean has std 0.037, so [0.85, 1.15] is a 4-std band,
    while the true H (expectation 40/25 = 1.6) falls outside. Start: DLT of points triangulated
    from the noisy images (the realistic start), which the refinement must bring to the optimum.
    """
    sigma, n, seeds = 0.5, 10, 60
    ratios, ratios_truth, ratios_dlt, pred_error = [], [], [], []
    for seed in range(seeds):
        rng = np.random.default_rng(2000 + seed)
        Pl, Pr, M0, H, x_left, x_right, _ = rig_scene(rng, n)
        yl = x_left + rng.normal(scale=sigma, size=x_left.shape)
        yr = x_right + rng.normal(scale=sigma, size=x_right.shape)
        start = displacement_from_points(M0, triangulate(Pl, Pr, yl, yr))
        res = refine_displacement(start, M0, yl, yr, Pl, Pr)
        expected = sigma ** 2 * (1 - 15 / (4 * n))
        ratios.append(res.rms ** 2 / expected)
        resid_truth = np.concatenate([project(Pl, M0 @ H.T) - yl, project(Pr, M0 @ H.T) - yr])
        ratios_truth.append(np.mean(resid_truth ** 2) / expected)
        resid_dlt = np.concatenate([project(Pl, M0 @ start.T) - yl, project(Pr, M0 @ start.T) - yr])
        ratios_dlt.append(np.mean(resid_dlt ** 2) / expected)
        assert res.rms <= np.sqrt(np.mean(resid_truth ** 2)) + 1e-9
        pred = np.concatenate([project(Pl, M0 @ res.H.T) - x_left, project(Pr, M0 @ res.H.T) - x_right])
        pred_error.append(np.mean(pred ** 2))
    assert 0.85 < np.mean(ratios) < 1.15, np.mean(ratios)
    assert np.mean(ratios_truth) > 1.4
    assert np.mean(ratios_dlt) > np.mean(ratios)
    # Error of the predicted pixels against the noise-free ones: first order sigma^2 * 15 / (4N).
    assert np.sqrt(np.mean(pred_error)) < 1.3 * sigma * np.sqrt(15 / (4 * n))


def test_refinement_with_missing_observations_and_a_robust_loss():
    rng = np.random.default_rng(14)
    Pl, Pr, M0, H, x_left, x_right, _ = rig_scene(rng, 12)
    yl = x_left + rng.normal(scale=0.3, size=x_left.shape)
    yr = x_right + rng.normal(scale=0.3, size=x_right.shape)
    yl[0] = np.nan                                  # seen on the right only
    yr[1, 1] = np.nan                               # seen on the left only
    M0 = M0.copy()
    M0[2] = np.nan                                  # never reconstructed
    yr[3] += [40.0, -25.0]                          # a gross outlier
    start = displacement_from_points(M0, triangulate(Pl, Pr, x_left, x_right))
    plain = refine_displacement(start, M0, yl, yr, Pl, Pr)
    robust = refine_displacement(start, M0, yl, yr, Pl, Pr, loss='soft_l1', f_scale=1.0)
    assert plain.n_points == 11 and plain.n_residuals == 2 * (11 * 2 - 2)
    r = robust.residuals
    assert np.isnan(r[0, :2]).all() and np.isfinite(r[0, 2:]).all()
    assert np.isnan(r[1, 2:]).all() and np.isnan(r[2]).all()
    assert np.linalg.norm(r[3, 2:]) > 30                      # the outlier is left out of the fit
    assert rel_error(robust.H, H) < 0.5 * rel_error(plain.H, H)
    with pytest.raises(dataclasses.FrozenInstanceError):
        robust.rms = 0.0


def test_refinement_errors():
    rng = np.random.default_rng(15)
    Pl, Pr, M0, H, x_left, x_right, _ = rig_scene(rng, 8)
    with pytest.raises(InputError, match="loss must be one of"):
        refine_displacement(H, M0, x_left, x_right, Pl, Pr, loss='l1')
    with pytest.raises(InputError, match='f_scale'):
        refine_displacement(H, M0, x_left, x_right, Pl, Pr, f_scale=0.0)
    few_l, few_r = x_left.copy(), x_right.copy()
    few_l[4:] = np.nan
    few_r[5:] = np.nan                              # 4 points in both views, 1 in one: 14 < 15
    with pytest.raises(InputError, match='too few observations'):
        refine_displacement(H, M0, few_l, few_r, Pl, Pr)
    with pytest.raises(DegenerateError, match='singular'):
        refine_displacement(np.zeros((4, 4)), M0, x_left, x_right, Pl, Pr)
    with pytest.raises(InputError, match='M0 has 8 rows but the images have 7'):
        refine_displacement(H, M0, x_left[:7], x_right[:7], Pl, Pr)
    with pytest.raises(InputError, match='finite 3x4'):
        refine_displacement(H, M0, x_left, x_right, Pl[:, :3], Pr)
    bad = x_left.copy()
    bad[0, 0] = -np.inf
    with pytest.raises(InputError, match='x_left contains infinite'):
        refine_displacement(H, M0, bad, x_right, Pl, Pr)


# -------------------------------------------------------------------------------------- end to end

def test_images_to_p_displacement_end_to_end():
    """Pixels only: F from two frames, canonical cameras, triangulation, DLT, refinement.

    The normalized result is similar to the Euclidean motion (eq. 11), so its trace is
    2 + 2 cos(theta) whatever projective frame F fixed.
    """
    rng = np.random.default_rng(16)
    P_left, P_right = stereo_rig()
    N0 = ball_points(rng, 12)
    T, angle = random_rigid(rng, max_angle_deg=40.0)
    N1 = N0 @ T.T
    frames = [(project(P_left, N), project(P_right, N)) for N in (N0, N1)]
    for sigma, tol in ((0.0, 1e-6), (0.5, 0.1)):
        obs = [(xl + rng.normal(scale=sigma, size=xl.shape), xr + rng.normal(scale=sigma, size=xr.shape))
               for xl, xr in frames]
        F = fundamental_matrix(np.vstack([o[0] for o in obs]), np.vstack([o[1] for o in obs]),
                               ransac_threshold=3.0).F
        Pl, Pr = canonical_cameras(F)
        M0, M1 = (triangulate(Pl, Pr, *o) for o in obs)
        res = refine_displacement(displacement_from_points(M0, M1), M0, *obs[1], Pl, Pr)
        assert abs(np.trace(res.H) - (2 + 2 * np.cos(angle))) < tol
        assert res.rms < (1e-6 if sigma == 0 else 2.5 * sigma)      # M0 itself is noisy here
