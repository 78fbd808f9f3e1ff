"""Closed-form upgrade: plane at infinity and W (sections 4.1, 4.3)."""
import numpy as np

from projective_servo.calibration.bundle import twist_generators
from projective_servo.calibration.upgrade import (
    metric_upgrade,
    plane_at_infinity,
    twist_from_generator,
)
from sim_bridge.testing.scenes import planar_scene, puma_scene, rail_puma_scene, truth_state


def _projective(G, rng):
    H = rng.normal(size=(4, 4)) + 3 * np.eye(4)
    return np.array([np.linalg.solve(H, g @ H) for g in G]), H


def _skew_error(T):
    A = T[:3, :3]
    return np.linalg.norm(A + A.T) / np.linalg.norm(A)


def test_exact_generators_upgrade_to_exact_twists():
    rng = np.random.default_rng(0)
    for scene in (puma_scene(), rail_puma_scene()):
        T = twist_generators(truth_state(scene))
        G, H_true = _projective(T, rng)
        pi, s, _ = plane_at_infinity(G)
        assert s[-1] < 1e-9 * s[0]
        np.testing.assert_allclose(np.abs(pi), np.abs(H_true[3] / np.linalg.norm(H_true[3])), atol=1e-8)
        up = metric_upgrade(G, scene.kinds)
        assert not up.planar
        Hinv = np.linalg.inv(up.H)
        for g, kind in zip(G, scene.kinds):
            Tk = up.H @ g @ Hinv
            assert np.abs(Tk[3]).max() < 1e-8
            if kind == 'revolute':
                assert _skew_error(Tk) < 1e-8
                w, _ = twist_from_generator(Tk, kind)
                assert abs(np.linalg.norm(w) - 1) < 1e-12


def test_parallel_axes_give_a_frame_in_which_every_generator_is_a_rotation():
    rng = np.random.default_rng(1)
    scene = planar_scene()
    G, _ = _projective(twist_generators(truth_state(scene)), rng)
    up = metric_upgrade(G, scene.kinds)
    assert up.planar
    Hinv = np.linalg.inv(up.H)
    for g in G:
        Tk = up.H @ g @ Hinv
        assert np.abs(Tk[3]).max() < 1e-6
        assert _skew_error(Tk) < 1e-6
