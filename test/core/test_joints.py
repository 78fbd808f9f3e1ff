"""p-rotations and p-translations: exponentials, logarithms and generator identities (section 5)."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from projective_servo.errors import DegenerateError, InputError
from projective_servo.joints import (
    J_ROTATION,
    J_TRANSLATION,
    check_generator,
    joint_exp,
    joint_log,
    prot_exp,
    prot_generator,
    prot_log,
    ptrans_exp,
    ptrans_generator,
    ptrans_log,
)
from projective_servo.projection import skew
from projective_servo.testing import random_projective_frame
from sim_bridge.testing.synthetic import (
    conjugate,
    prismatic_twist,
    random_revolute_twist,
    random_rigid,
)

seeds = st.integers(0, 2**32 - 1)
angles = st.floats(0.05, np.pi - 0.05)


def _revolute(seed):
    rng = np.random.default_rng(seed)
    H_PE = random_projective_frame(rng)
    return H_PE, conjugate(H_PE, random_revolute_twist(rng)), rng


@settings(max_examples=40)
@given(seeds, angles)
def test_rodrigues_equals_expm(seed, theta):
    _, G, _ = _revolute(seed)
    np.testing.assert_allclose(prot_exp(G, theta), expm(theta * G), atol=1e-9 * np.abs(G).max() ** 2)


@pytest.mark.parametrize('seed', range(3))
def test_rodrigues_of_a_unit_axis_is_the_rotation_matrix(seed):
    rng = np.random.default_rng(seed)
    w = rng.normal(size=3)
    w /= np.linalg.norm(w)
    theta = rng.uniform(-np.pi, np.pi, 5)
    R = prot_exp(skew(w), theta, check=False)                     # batched over the angles
    np.testing.assert_allclose(R, Rotation.from_rotvec(theta[:, None] * w).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(ptrans_exp(J_TRANSLATION, theta, check=False)[:, 2, 3], theta)


@settings(max_examples=40)
@given(seeds, angles)
def test_log_of_exp_is_generator(seed, theta):
    _, G, _ = _revolute(seed)
    G_est, theta_est = prot_log(prot_exp(G, theta))
    assert theta_est == pytest.approx(theta, abs=1e-8)
    np.testing.assert_allclose(G_est, G, atol=1e-7 * max(1.0, np.abs(G).max()))
    # a scaled homography (any gamma of eq. 11) has the same logarithm
    np.testing.assert_allclose(prot_log(-3.7 * prot_exp(G, theta))[0], G, atol=1e-7 * max(1.0, np.abs(G).max()))


@settings(max_examples=30)
@given(seeds)
def test_conjugation_generator_identities(seed):
    rng = np.random.default_rng(seed)
    H_J = random_projective_frame(rng) @ random_rigid(rng)
    G = prot_generator(H_J)
    np.testing.assert_allclose(G, np.linalg.inv(H_J) @ J_ROTATION @ H_J, atol=1e-10)
    # eq. 25 (ERRATA): G = k2 h1^T - k1 h2^T
    K = np.linalg.inv(H_J)
    np.testing.assert_allclose(G, np.outer(K[:, 1], H_J[0]) - np.outer(K[:, 0], H_J[1]), atol=1e-10)
    # ERRATA facts: G^3 = -G, rank 2, trace 0
    np.testing.assert_allclose(G @ G @ G, -G, atol=1e-8 * np.abs(G).max() ** 3)
    assert np.linalg.matrix_rank(G, tol=1e-8 * np.abs(G).max()) == 2
    assert abs(np.trace(G)) < 1e-9 * np.abs(G).max()
    assert check_generator(G, 'revolute') is not None
    # the commutant of eq. 22 leaves the generator unchanged
    a, b, c, d, e, f = rng.normal(size=6) + [2, 0, 2, 0, 0, 2]
    C = np.array([[a, -b, 0, 0], [b, a, 0, 0], [0, 0, c, d], [0, 0, e, f]])
    np.testing.assert_allclose(prot_generator(C @ H_J), G, atol=1e-8 * np.abs(G).max())


@settings(max_examples=30)
@given(seeds, st.floats(-0.5, 0.5).filter(lambda t: abs(t) > 1e-3))
def test_prismatic_exp_log(seed, tau):
    rng = np.random.default_rng(seed)
    H_PE = random_projective_frame(rng)
    G = conjugate(H_PE, prismatic_twist(rng.normal(size=3)))
    np.testing.assert_allclose(G @ G, 0, atol=1e-10)
    np.testing.assert_allclose(ptrans_exp(G, tau), expm(tau * G), atol=1e-10)
    np.testing.assert_allclose(ptrans_log(5.0 * ptrans_exp(G, tau), tau), G, atol=1e-8)
    check_generator(G, 'prismatic')
    # eq. 30 (ERRATA): G = k3 h4^T
    H_J = random_projective_frame(rng)
    K = np.linalg.inv(H_J)
    np.testing.assert_allclose(ptrans_generator(H_J), np.outer(K[:, 2], H_J[3]), atol=1e-10)


def test_joint_exp_matches_expm_per_kind():
    rng = np.random.default_rng(3)
    H_PE = random_projective_frame(rng)
    G = np.stack([conjugate(H_PE, random_revolute_twist(rng)), conjugate(H_PE, prismatic_twist([1, 2, 3]))])
    q = np.array([0.7, -0.2])
    E = joint_exp(G, q, ['revolute', 'prismatic'])
    for k in range(2):
        np.testing.assert_allclose(E[k], expm(q[k] * G[k]), atol=1e-9)


def test_joint_log_orients_by_encoder():
    _, G, _ = _revolute(11)
    H = prot_exp(G, -0.4)
    np.testing.assert_allclose(joint_log(H, -0.4, 'revolute'), G, atol=1e-7 * np.abs(G).max())
    np.testing.assert_allclose(joint_log(-2.5 * H, -0.4, 'revolute'), G, atol=1e-7 * np.abs(G).max())  # any scale
    with pytest.raises(InputError, match='kind'):
        joint_log(H, 0.4, 'helical')
    with pytest.raises(DegenerateError, match='zero'):
        joint_log(H, 0.0, 'revolute')
    T = ptrans_generator(random_projective_frame(np.random.default_rng(2)))
    np.testing.assert_allclose(joint_log(3.0 * ptrans_exp(T, 0.07), 0.07, 'prismatic'), T, atol=1e-8 * np.abs(T).max())


@pytest.mark.parametrize('theta', [0.0, 1e-9, np.pi])
def test_log_refuses_degenerate_angles(theta):
    _, G, _ = _revolute(5)
    with pytest.raises(DegenerateError, match='sin'):
        prot_log(prot_exp(G, theta))


def test_bad_input_is_named():
    with pytest.raises(InputError, match='shape'):
        prot_log(np.eye(3))
    with pytest.raises(InputError, match='NaN'):
        prot_exp(np.full((4, 4), np.nan), 0.1)
    with pytest.raises(DegenerateError, match='zero'):
        ptrans_log(np.eye(4), 0.0)
    with pytest.raises(InputError, match='G\\^3'):
        check_generator(np.eye(4), 'revolute')
    with pytest.raises(DegenerateError, match='singular'):
        prot_generator(np.zeros((4, 4)))
