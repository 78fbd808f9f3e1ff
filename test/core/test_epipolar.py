"""Epipolar geometry, canonical cameras and triangulation (projective_servo.epipolar; eq. 3)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from projective_servo import epipolar
from projective_servo.epipolar import (
    canonical_cameras,
    fundamental_from_cameras,
    fundamental_matrix,
    sampson_distance,
    triangulate,
)
from projective_servo.errors import DegenerateError, InputError
from projective_servo.projection import project, reprojection_residuals
from projective_servo.testing import random_projective_frame

WIDTH, HEIGHT = 768, 576


# ------------------------------------------------------------------------------------- test scenes

def camera(K, centre, rotation):
    """P = K R^T [I | -C] for a camera at ``centre`` whose axes (camera-to-world) are ``rotation``."""
    R = np.asarray(rotation)
    return K @ np.hstack([R.T, -R.T @ np.asarray(centre, float)[:, None]])


def stereo_rig(f=1000.0, baseline=0.2, vergence_deg=20.0, tilt_deg=(0.0, 0.0), principal=(384.0, 288.0)):
    """Two cameras on the x axis, each turned by half the vergence towards the other."""
    K = np.array([[f, 0, principal[0]], [0, f, principal[1]], [0, 0, 1.0]])
    half = np.radians(vergence_deg) / 2
    Rl = Rotation.from_euler('yx', [half, np.radians(tilt_deg[0])]).as_matrix()
    Rr = Rotation.from_euler('yx', [-half, np.radians(tilt_deg[1])]).as_matrix()
    return camera(K, [-baseline / 2, 0, 0], Rl), camera(K, [baseline / 2, 0, 0], Rr)


def cube_points(rng, n, centre=(0.0, 0.0, 1.0), side=0.3):
    return np.asarray(centre) + rng.uniform(-side / 2, side / 2, (n, 3))


def homogeneous(X):
    return np.hstack([X, np.ones((X.shape[0], 1))])


def images(P_left, P_right, X):
    N = homogeneous(X)
    return project(P_left, N), project(P_right, N)


def realistic_scene(rng, n):
    """f = 1000 px, 768 x 576, baseline 0.2 m, 20 deg vergence, points in a 0.3 m cube 1 m away."""
    P_left, P_right = stereo_rig()
    X = cube_points(rng, n)
    x_left, x_right = images(P_left, P_right, X)
    for x in (x_left, x_right):
        assert (x > 0).all() and (x[:, 0] < WIDTH).all() and (x[:, 1] < HEIGHT).all()
    return P_left, P_right, X, x_left, x_right


def random_scene(seed, n):
    """A random rig (focal length, baseline, vergence, tilts, distance) and a random point cloud."""
    rng = np.random.default_rng(seed)
    P_left, P_right = stereo_rig(f=rng.uniform(500, 2000), baseline=rng.uniform(0.05, 0.5),
                                 vergence_deg=rng.uniform(0, 35), tilt_deg=rng.uniform(-10, 10, 2),
                                 principal=rng.uniform([300, 200], [450, 350]))
    X = cube_points(rng, n, centre=(rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.8, 2.5)),
                    side=rng.uniform(0.15, 0.6))
    x_left, x_right = images(P_left, P_right, X)
    return rng, P_left, P_right, X, x_left, x_right


def algebraic_residual(F, x_left, x_right):
    """|x_r^T F x_l| / (|x_r| |F| |x_l|) per correspondence."""
    hl, hr = homogeneous(x_left), homogeneous(x_right)
    num = np.abs(np.einsum('ni,ij,nj->n', hr, F, hl))
    return num / (np.linalg.norm(hl, axis=1) * np.linalg.norm(hr, axis=1) * np.linalg.norm(F))


def same_up_to_sign(A, B):
    return min(np.linalg.norm(A - B), np.linalg.norm(A + B))


# --------------------------------------------------------------------------- noise-free properties

@settings(max_examples=30)
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.integers(8, 60))
def test_exact_correspondences_give_the_exact_fundamental_matrix(seed, n):
    _, P_left, P_right, _, x_left, x_right = random_scene(seed, n)
    res = fundamental_matrix(x_left, x_right)
    assert res.F.shape == (3, 3) and res.inliers.shape == (n,)
    assert res.n_inliers == n and res.inliers.all()
    assert algebraic_residual(res.F, x_left, x_right).max() < 1e-9
    assert sampson_distance(res.F, x_left, x_right).max() < 1e-6
    assert res.rms_sampson < 1e-6
    s = np.linalg.svd(res.F, compute_uv=False)
    assert s[2] < 1e-12 * s[0]
    assert np.linalg.norm(res.F) == pytest.approx(1.0, abs=1e-12)
    flat = res.F.ravel()
    assert flat[np.argmax(np.abs(flat))] > 0
    assert same_up_to_sign(res.F, fundamental_from_cameras(P_left, P_right)) < 1e-6


@settings(max_examples=30)
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.integers(8, 40), optimal=st.booleans())
def test_canonical_cameras_reproduce_both_images(seed, n, optimal):
    _, _, _, _, x_left, x_right = random_scene(seed, n)
    F = fundamental_matrix(x_left, x_right).F
    P_left, P_right = canonical_cameras(F)
    np.testing.assert_array_equal(P_left, np.hstack([np.eye(3), np.zeros((3, 1))]))
    e = P_right[:, 3]
    assert np.linalg.norm(e) == pytest.approx(1.0) and np.abs(F.T @ e).max() < 1e-12
    assert same_up_to_sign(fundamental_from_cameras(P_left, P_right), F) < 1e-9
    M = triangulate(P_left, P_right, x_left, x_right, optimal=optimal)
    assert M.shape == (n, 4)
    np.testing.assert_allclose(np.linalg.norm(M, axis=1), 1.0, rtol=1e-12)
    assert ((M @ P_left.T)[:, 2] > 0).all()
    r = reprojection_residuals(P_left, P_right, M, x_left, x_right)
    assert np.abs(r).max() < 1e-6


@settings(max_examples=30)
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.integers(1, 30))
def test_triangulation_in_a_random_projective_frame_recovers_the_points(seed, n):
    rng, P_left, P_right, X, x_left, x_right = random_scene(seed, n)
    H = random_projective_frame(rng)                     # frame change: P -> P H^-1, N -> H N
    Hinv = np.linalg.inv(H)
    M_true = homogeneous(X) @ H.T
    M_true /= np.linalg.norm(M_true, axis=1, keepdims=True)
    for optimal in (False, True):
        M = triangulate(P_left @ Hinv, P_right @ Hinv, x_left, x_right, optimal=optimal)
        sign = np.sign(np.sum(M * M_true, axis=1))
        assert np.abs(M - sign[:, None] * M_true).max() < 1e-9


def test_canonical_cameras_do_not_depend_on_the_scale_of_F():
    rng = np.random.default_rng(3)
    _, _, _, x_left, x_right = realistic_scene(rng, 20)
    F = fundamental_matrix(x_left, x_right).F
    Pl, Pr = canonical_cameras(F)
    for scale in (-2.0, 1e-6, 3e4):
        Pl2, Pr2 = canonical_cameras(scale * F)
        np.testing.assert_allclose(Pl2, Pl)
        np.testing.assert_allclose(Pr2, Pr, atol=1e-12)
    flat = Pr[:, 3]
    assert flat[np.argmax(np.abs(flat))] > 0


def test_missing_points_are_dropped_and_stay_missing():
    rng = np.random.default_rng(4)
    P_left, P_right, X, x_left, x_right = realistic_scene(rng, 25)
    x_left[[2, 7], 0] = np.nan
    x_right[[7, 11], :] = np.nan
    res = fundamental_matrix(x_left, x_right)
    missing = np.zeros(25, bool)
    missing[[2, 7, 11]] = True
    np.testing.assert_array_equal(res.inliers, ~missing)
    assert res.n_inliers == 22
    M = triangulate(*canonical_cameras(res.F), x_left, x_right)
    assert np.isnan(M[missing]).all() and np.isfinite(M[~missing]).all()
    np.testing.assert_allclose(M[~missing], triangulate(*canonical_cameras(res.F), x_left[~missing],
                                                        x_right[~missing]), atol=1e-12)
    assert np.isnan(sampson_distance(res.F, x_left, x_right)[missing]).all()
    r = reprojection_residuals(P_left, P_right, homogeneous(X), x_left, x_right)
    assert np.isnan(r[2, :2]).all() and np.isfinite(r[2, 2:]).all() and np.isnan(r[11, 2:]).all()


def test_ransac_is_deterministic_and_rejects_outliers():
    rng = np.random.default_rng(5)
    P_left, P_right, X, x_left, x_right = realistic_scene(rng, 80)
    x_left = x_left + rng.normal(scale=0.3, size=x_left.shape)
    x_right = x_right + rng.normal(scale=0.3, size=x_right.shape)
    outliers = rng.choice(80, 20, replace=False)
    x_right[outliers] = rng.uniform([0, 0], [WIDTH, HEIGHT], (20, 2))
    F_true = fundamental_from_cameras(P_left, P_right)
    consistent = sampson_distance(F_true, x_left, x_right) < 1.5      # outliers that fell on their line
    a = fundamental_matrix(x_left, x_right, ransac_threshold=1.5, rng=np.random.default_rng(9))
    b = fundamental_matrix(x_left, x_right, ransac_threshold=1.5, rng=np.random.default_rng(9))
    c = fundamental_matrix(x_left, x_right, ransac_threshold=1.5)
    d = fundamental_matrix(x_left, x_right, ransac_threshold=1.5)
    np.testing.assert_array_equal(a.F, b.F)
    np.testing.assert_array_equal(c.F, d.F)
    for res in (a, c):
        assert not res.inliers[outliers[~consistent[outliers]]].any()
        inlier_truth = np.ones(80, bool)
        inlier_truth[outliers] = False
        assert res.inliers[inlier_truth].mean() > 0.95
        # The noise-free pixels are close to consistent with the estimate.
        assert np.sqrt(np.mean(sampson_distance(res.F, *images(P_left, P_right, X)) ** 2)) < 0.3
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.n_inliers = 0
    with pytest.raises(ValueError, match='read-only'):
        a.F[0, 0] = 1.0


# ------------------------------------------------------------------------------------------ noise

def test_sampson_fit_residual_matches_the_maximum_likelihood_expectation():
    """H&Z Result 5.2: 4N measurements, 3N + 7 parameters -> E[sum d_i^2] = sigma^2 (N - 7).

    So E[rms_sampson^2] = sigma^2 (1 - 7/N). With N = 20 one fit's rms^2 / sigma^2 has mean 0.65
    and relative std about sqrt(2/13) = 0.39 (measured: 0.42); the mean over 150 seeds has std
    0.035, so the band [0.85, 1.15] around the expectation is > 4 std wide either way, while the
    true F (expectation 1/0.65 = 1.54) falls far outside it.
    """
    sigma, n, seeds = 0.5, 20, 150
    ratios, ratios_linear, ratios_truth, truth_error = [], [], [], []
    for seed in range(seeds):
        rng = np.random.default_rng(1000 + seed)
        P_left, P_right, _, x_left, x_right = realistic_scene(rng, n)
        yl = x_left + rng.normal(scale=sigma, size=x_left.shape)
        yr = x_right + rng.normal(scale=sigma, size=x_right.shape)
        res = fundamental_matrix(yl, yr, ransac_threshold=3.0, rng=rng)
        assert res.n_inliers == n
        expected = sigma ** 2 * (1 - 7 / n)
        ratios.append(res.rms_sampson ** 2 / expected)
        F_true = fundamental_from_cameras(P_left, P_right)
        ratios_truth.append(np.mean(sampson_distance(F_true, yl, yr) ** 2) / expected)
        truth_error.append(np.mean(sampson_distance(res.F, x_left, x_right) ** 2))
        if seed < 40:
            lin = fundamental_matrix(yl, yr, ransac_threshold=3.0, rng=rng, refine=False)
            ratios_linear.append(lin.rms_sampson ** 2 / expected)
            assert res.rms_sampson <= lin.rms_sampson + 1e-12
    assert 0.85 < np.mean(ratios) < 1.15, np.mean(ratios)
    assert np.mean(ratios_truth) > 1.35                # the test can tell the optimum from the truth
    assert np.mean(ratios_linear) > np.mean(ratios[:40])
    # Estimation error seen on the noise-free pixels: first order sigma^2 * 7 / N per point.
    assert np.sqrt(np.mean(truth_error)) < 1.3 * sigma * np.sqrt(7 / n)


def test_optimal_correction_moves_points_by_the_sampson_distance():
    rng = np.random.default_rng(6)
    P_left, P_right, _, x_left, x_right = realistic_scene(rng, 50)
    yl = x_left + rng.normal(scale=1.0, size=x_left.shape)
    yr = x_right + rng.normal(scale=1.0, size=x_right.shape)
    F = fundamental_from_cameras(P_left, P_right)
    cl, cr = epipolar._optimal_correction(F, yl, yr)
    assert algebraic_residual(F, cl, cr).max() < 1e-13
    moved = np.linalg.norm(np.hstack([cl - yl, cr - yr]), axis=1)
    np.testing.assert_allclose(moved, sampson_distance(F, yl, yr), rtol=1e-2, atol=1e-6)
    # Triangulated from the corrected pairs, the points reproject exactly onto them, so their
    # reprojection error is the correction, never worse than the linear method's.
    M_opt = triangulate(P_left, P_right, yl, yr, optimal=True)
    M_lin = triangulate(P_left, P_right, yl, yr, optimal=False)
    e_opt = np.linalg.norm(reprojection_residuals(P_left, P_right, M_opt, yl, yr), axis=1)
    e_lin = np.linalg.norm(reprojection_residuals(P_left, P_right, M_lin, yl, yr), axis=1)
    np.testing.assert_allclose(e_opt, moved, rtol=1e-6, atol=1e-9)
    assert (e_opt <= e_lin + 1e-9).all() and e_opt.sum() < e_lin.sum()


def test_sampson_distance_of_a_rectified_pair_is_the_vertical_offset_over_sqrt2():
    F = np.array([[0.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    d = sampson_distance(F, [[10.0, 20.0], [5.0, 7.0]], [[30.0, 23.0], [-4.0, 7.0]])
    np.testing.assert_allclose(d, [3 / np.sqrt(2), 0.0])


def test_projection_and_residuals_have_the_documented_layout():
    P_left = np.hstack([np.eye(3), np.zeros((3, 1))])
    P_right = np.hstack([np.eye(3), [[-1.0], [0], [0]]])
    M = np.array([[1.0, 0.5, 2.0, 1.0], [2.0, 1.0, 4.0, 2.0]])          # same point, two scales
    np.testing.assert_allclose(project(P_left, M), [[0.5, 0.25]] * 2)
    r = reprojection_residuals(P_left, P_right, M, [[0.5, 0.25]] * 2, [[0.0, 0.25], [0.1, 0.2]])
    np.testing.assert_allclose(r, [[0, 0, 0, 0], [0, 0, -0.1, 0.05]], atol=1e-15)


# ------------------------------------------------------------------------------------------ errors

def _good(n=20, seed=7):
    return realistic_scene(np.random.default_rng(seed), n)


def test_too_few_correspondences():
    _, _, _, x_left, x_right = _good(7)
    with pytest.raises(InputError, match='at least 8 finite correspondences, got 7'):
        fundamental_matrix(x_left, x_right)
    _, _, _, x_left, x_right = _good(10)
    x_left[:3] = np.nan
    with pytest.raises(InputError, match='got 7'):
        fundamental_matrix(x_left, x_right)


def test_infinite_values_and_bad_shapes():
    _, _, _, x_left, x_right = _good()
    bad = x_left.copy()
    bad[4, 1] = np.inf
    with pytest.raises(InputError, match=r'x_left contains infinite values \(rows \[4\]\)'):
        fundamental_matrix(bad, x_right)
    with pytest.raises(InputError, match='same shape'):
        fundamental_matrix(x_left, x_right[:-1])
    with pytest.raises(InputError, match=r'shape \(N, 2\)'):
        fundamental_matrix(homogeneous(x_left), homogeneous(x_right))
    with pytest.raises(InputError, match='ransac_threshold'):
        fundamental_matrix(x_left, x_right, ransac_threshold=0.0)
    with pytest.raises(InputError, match='max_iterations'):
        fundamental_matrix(x_left, x_right, max_iterations=0)
    with pytest.raises(InputError, match='infinite'):
        triangulate(*stereo_rig(), bad, x_right)
    with pytest.raises(InputError, match='finite 3x4'):
        triangulate(np.eye(3), stereo_rig()[1], x_left, x_right)
    with pytest.raises(InputError, match='M contains infinite'):
        reprojection_residuals(*stereo_rig(), np.full((20, 4), np.inf), x_left, x_right)
    with pytest.raises(InputError, match='M has 3 rows'):
        reprojection_residuals(*stereo_rig(), np.ones((3, 4)), x_left, x_right)
    with pytest.raises(InputError, match='finite 3x3'):
        sampson_distance(np.full((3, 3), np.nan), x_left, x_right)


def test_degenerate_configurations():
    rng = np.random.default_rng(8)
    P_left, P_right = stereo_rig()
    # A planar scene: x_right = G x_left for a homography G, F is not unique.
    X = np.c_[rng.uniform(-0.15, 0.15, (30, 2)), np.full(30, 1.0)]
    with pytest.raises(DegenerateError, match='rank 6 < 8'):
        fundamental_matrix(*images(P_left, P_right, X))
    # No baseline: the same camera twice (images related by a homography).
    X = cube_points(rng, 30)
    with pytest.raises(DegenerateError, match='rank'):
        fundamental_matrix(*images(P_left, P_left, X))
    # All points coincide in one image.
    x_left, x_right = images(P_left, P_right, X)
    with pytest.raises(DegenerateError, match='coincide'):
        fundamental_matrix(np.tile(x_left[:1], (30, 1)), x_right)
    # Collinear image points.
    t = rng.uniform(0, 1, (30, 1))
    with pytest.raises(DegenerateError, match='rank'):
        fundamental_matrix(100 + t * [300.0, 200.0], x_right)
    # Repeated correspondences: 10 rows but only 5 distinct.
    with pytest.raises(DegenerateError, match='rank'):
        fundamental_matrix(np.tile(x_left[:5], (2, 1)), np.tile(x_right[:5], (2, 1)))


def test_bad_fundamental_matrices_and_cameras():
    with pytest.raises(InputError, match='not of rank 2'):
        canonical_cameras(np.eye(3))
    with pytest.raises(DegenerateError, match='rank < 2'):
        canonical_cameras(np.outer([1.0, 2, 3], [0.5, 1, 0]))
    with pytest.raises(DegenerateError, match='zero matrix'):
        canonical_cameras(np.zeros((3, 3)))
    with pytest.raises(InputError, match='finite 3x3'):
        canonical_cameras(np.full((3, 3), np.nan))
    with pytest.raises(InputError, match='finite 3x3'):
        canonical_cameras(np.eye(4))
    P_left, P_right = stereo_rig()
    x = np.array([[100.0, 100.0]])
    with pytest.raises(DegenerateError, match='P_right has rank < 3'):
        triangulate(P_left, np.vstack([P_right[:2], P_right[:1]]), x, x)
    with pytest.raises(DegenerateError, match='same centre'):
        triangulate(P_left, 2 * P_left, x, x)
    with pytest.raises(DegenerateError, match='same centre'):
        fundamental_from_cameras(P_left, P_left)
