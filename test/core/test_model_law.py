"""The model law (projective_servo.model_law): the joint step whose predicted images close the error."""
import numpy as np
import pytest

from projective_servo.control import servo_law
from projective_servo.errors import InputError
from projective_servo.model import ProjectiveModel
from projective_servo.model_law import model_law, model_step
from projective_servo.projection import stack_views
from projective_servo.servo import ModelMismatchError, ServoConfig, ServoConfigError, ServoController, ServoState
from sim_bridge.testing.servo_plant import JOINTS, Q_GOAL, Q_START, frame, plant_model
from sim_bridge.testing.synthetic import projective_scene


@pytest.fixture(scope='module')
def model():
    return plant_model()


def images(model, q, markers=None):
    return stack_views(*model.predict(q, markers))


def test_the_step_is_the_joint_difference_on_an_exact_model(model):
    """m(q + Delta) - m(q) = m(q_goal) - m(q) is solved by Delta = q_goal - q, from rest or warm-started."""
    d = images(model, Q_GOAL) - images(model, Q_START)
    step = model_step(model, Q_START, d, model.marker_ids)
    assert step.converged and step.detail == '' and step.residual_px < 0.02
    np.testing.assert_allclose(step.delta, Q_GOAL - Q_START, atol=np.radians(0.01))
    warm = model_step(model, Q_START, d, model.marker_ids, delta0=0.9 * (Q_GOAL - Q_START))
    assert warm.converged and warm.iterations < step.iterations
    np.testing.assert_allclose(warm.delta, Q_GOAL - Q_START, atol=np.radians(0.01))
    rest = model_step(model, Q_START, np.zeros_like(d), model.marker_ids)
    assert rest.converged and not rest.delta.any()          # at the goal: no step, whatever the model


def test_noisy_images_give_the_least_squares_step(model):
    """Measured images fit no configuration exactly: the solve converges to the least-squares step."""
    d = images(model, Q_GOAL) - images(model, Q_START)
    noisy = d + np.random.default_rng(1).normal(scale=0.5, size=d.shape)
    step = model_step(model, Q_START, noisy, model.marker_ids)
    assert step.converged and 0.2 < step.residual_px < 1.0
    true_step = images(model, Q_GOAL) - images(model, Q_START) - noisy
    assert step.residual_px <= np.sqrt(np.mean(true_step ** 2))       # no worse than the true joint step
    r = images(model, Q_START + step.delta) - images(model, Q_START) - noisy
    J = model.image_jacobian(Q_START + step.delta)
    assert np.linalg.norm(J.T @ r) < 1e-3 * np.linalg.norm(J.T @ noisy)    # stationary: least squares


def test_an_error_no_configuration_fits_falls_back_to_the_image_law(model):
    ids = list(model.marker_ids)
    q, error = Q_START, 10 * (images(model, Q_START) - images(model, Q_GOAL))     # far beyond reach
    step = model_step(model, q, -error, ids)
    assert not step.converged and step.detail
    J = model.image_jacobian(q, ids)
    law, solved = model_law(model, q, error, ids, J, 4.0, velocity_limits=1.0)
    assert not solved.converged
    np.testing.assert_allclose(law.qdot, servo_law(J, error, 4.0, velocity_limits=1.0).qdot)
    # one marker's goal moved by 50 px: a least-squares step exists but fits no configuration
    bad = images(model, Q_START) - images(model, Q_GOAL)
    bad[:2] += 50.0
    step = model_step(model, q, -bad, ids)
    assert not step.converged and 'fit no configuration' in step.detail


def test_the_law_commands_gain_times_the_step_within_the_limits(model):
    ids = list(model.marker_ids)
    error = images(model, Q_START) - images(model, Q_GOAL)
    J = model.image_jacobian(Q_START, ids)
    law, step = model_law(model, Q_START, error, ids, J, 2.0)
    assert step.converged and law.scale == 1.0
    np.testing.assert_allclose(law.qdot, 2.0 * step.delta)
    limited, _ = model_law(model, Q_START, error, ids, J, 2.0, velocity_limits=0.01)
    assert limited.scale < 1.0 and np.abs(limited.qdot).max() == pytest.approx(0.01)
    np.testing.assert_allclose(limited.qdot / limited.scale, law.qdot)       # the direction kept
    np.testing.assert_allclose(law.sigma, np.linalg.svd(J, compute_uv=False))


def redundant(model) -> ProjectiveModel:
    """The plant with a 7th joint turning about joint 6's axis after it: joints 6 and 7 act alike."""
    G = np.concatenate([model.generators, model.generators[-1:]])
    return ProjectiveModel(joints=[{'name': f'joint{k}', 'type': 'revolute'} for k in range(1, 8)],
                           zero_reference=np.zeros(7), P_left=model.P_left, P_right=model.P_right, generators=G,
                           points=model.points)


def test_a_redundant_arm_takes_the_minimum_norm_step(model):
    """Joint 6's motion is shared equally by joints 6 and 7 (the minimum norm), even from a warm start
    along the null space, which the images do not see."""
    arm = redundant(model)
    q0, q1 = np.append(Q_START, 0.0), np.append(Q_GOAL, 0.0)
    d = images(arm, q1) - images(arm, q0)
    for start in (None, np.append(Q_GOAL - Q_START, 0.0) + 0.2 * np.array([0, 0, 0, 0, 0, 1.0, -1.0])):
        step = model_step(arm, q0, d, arm.marker_ids, delta0=start, rank=6)
        assert step.converged
        want = np.append(Q_GOAL - Q_START, 0.0)
        want[5:] = (Q_GOAL - Q_START)[5] / 2
        np.testing.assert_allclose(step.delta, want, atol=np.radians(0.02))


def test_a_redundant_arm_takes_the_step_nearest_the_rest(model):
    """With a rest configuration, of the steps that give the goal images the one whose null-space part is the
    rest's: here the rest splits joint 6's motion 30/70 between joints 6 and 7 (which act alike), and the step
    lands there exactly, not at the minimum norm's 50/50; from a warm start anywhere along the null space too.
    A rest that does not fit (NaN, wrong size) is no rest: the minimum-norm step."""
    arm = redundant(model)
    q0, q1 = np.append(Q_START, 0.0), np.append(Q_GOAL, 0.0)
    d = images(arm, q1) - images(arm, q0)
    turn = (Q_GOAL - Q_START)[5]
    rest = np.append(Q_GOAL, 0.0)
    rest[5:] = Q_START[5] + 0.3 * turn, 0.7 * turn
    for start in (None, np.zeros(7), np.append(Q_GOAL - Q_START, 0.0) + 0.2 * np.array([0, 0, 0, 0, 0, 1.0, -1.0])):
        step = model_step(arm, q0, d, arm.marker_ids, delta0=start, rank=6, rest=rest)
        assert step.converged, step.detail
        np.testing.assert_allclose(q0 + step.delta, rest, atol=np.radians(0.02))
    minimum_norm = np.append(Q_GOAL - Q_START, 0.0)
    minimum_norm[5:] = turn / 2
    for bad in (np.full(7, np.nan), rest[:6]):
        step = model_step(arm, q0, d, arm.marker_ids, rank=6, rest=bad)
        assert step.converged
        np.testing.assert_allclose(step.delta, minimum_norm, atol=np.radians(0.02))
    # the law commands lambda Delta, its null-space motion included: no second null-space term on top
    ids = list(arm.marker_ids)
    J = arm.image_jacobian(q0, ids)
    law, step = model_law(arm, q0, -d, ids, J, 2.0, rank=6, null_motion=np.ones(7), rest=rest)
    np.testing.assert_allclose(law.qdot, 2.0 * step.delta)


class PredictOnly:
    """A model seen only through ``predict`` and ``image_jacobian``: the law takes its general path (one
    evaluation per call), not the fast path of :class:`ProjectiveModel`."""

    def __init__(self, model):
        self.model = model

    def predict(self, q, markers=None):
        return self.model.predict(q, markers)

    def image_jacobian(self, q, markers=None):
        return self.model.image_jacobian(q, markers)


def test_the_fast_path_gives_the_law_of_predict_and_image_jacobian_bit_for_bit(model):
    """Along servo runs from random starts (warm-started, with noise, the horizon search on: some frames take a
    shorter horizon, some fall back to eq. 47), the law on the model's fast path commands exactly what it commands
    from predict and image_jacobian alone; on a 6-joint PUMA-like arm and a redundant arm, with and without rest."""
    P_l, P_r, G, M0, _ = projective_scene(np.random.default_rng(0))
    puma = ProjectiveModel(joints=[{'name': f'j{k}', 'type': 'revolute'} for k in range(6)],
                           zero_reference=np.zeros(6), P_left=P_l, P_right=P_r, generators=G, points=M0)
    horizons = fallbacks = 0
    for arm, rank, rest in ((puma, None, False), (redundant(model), 6, True), (redundant(model), 6, False)):
        rng = np.random.default_rng(5)
        n, ids = arm.n_joints, list(arm.marker_ids)
        for _run in range(6):
            q_goal = rng.uniform(-0.3, 0.3, n)
            goal, q, target = images(arm, q_goal, ids), q_goal + rng.uniform(-1.5, 1.5, n), None
            q_rest = q_goal + rng.normal(scale=0.1, size=n) if rest else None
            for _frame in range(25):
                error = images(arm, q, ids) - goal + rng.normal(scale=0.5, size=4 * len(ids))
                J = arm.image_jacobian(q, ids)
                args = (q, error, ids, J, 4.0, np.ones(n), rank, None, None if target is None else target - q,
                        0.002, 0.005, q_rest, 2.0)
                fast, step = model_law(arm, *args)
                general, reference = model_law(PredictOnly(arm), *args)
                np.testing.assert_array_equal(fast.qdot, general.qdot)
                np.testing.assert_array_equal(fast.sigma, general.sigma)
                np.testing.assert_array_equal(step.delta, reference.delta)
                assert step[1:] == reference[1:]
                horizons += step.horizon < 1
                fallbacks += not step.converged
                target, q = q + step.delta, q + fast.qdot / 20
    assert horizons > 0 and fallbacks > 0             # both branches were compared


class Bent:
    """One joint, one marker: ``u = q - b q^2`` in both images (a model whose straight joint paths curve)."""

    marker_ids = (0,)

    def __init__(self, b):
        self.b = b

    def predict(self, q, markers=None):
        x = float(np.asarray(q).reshape(-1)[0])
        p = np.array([[x - self.b * x * x, 0.0]])
        return p, p.copy()

    def image_jacobian(self, q, markers=None):
        d = 1.0 - 2.0 * self.b * float(np.asarray(q).reshape(-1)[0])
        return np.array([[d], [0.0], [d], [0.0]])


@pytest.mark.parametrize('b', [0.25, 2.0])
def test_a_straight_joint_path_that_first_raises_the_image_error_is_not_taken(b):
    """From q = 0 to the configuration taught at q = 1: with b = 2 the image first moves away from the goal's
    (u rises to 0.125 at q = 0.25, then falls to -1), so following the straight joint path the servo would see
    its image error grow for several frames (a divergence halt, though the path leads to the goal). The law
    aims at the images of a shorter way along the straight image line instead (a quarter of it here), whose
    straight joint path lowers the error from the start. With b = 0.25 the error falls all the way: the model
    law's whole step."""
    bent = Bent(b)
    q0 = np.zeros(1)
    error = images(bent, q0) - images(bent, np.ones(1))
    J = bent.image_jacobian(q0)
    whole, _ = model_law(bent, q0, error, [0], J, 2.0, delta0=np.ones(1))            # no limit on the rise
    np.testing.assert_allclose(whole.qdot, [2.0], atol=1e-6)
    law, step = model_law(bent, q0, error, [0], J, 2.0, delta0=np.ones(1), max_rise_px=0.01)
    assert step.converged
    np.testing.assert_allclose(step.delta, [1.0], atol=1e-6)           # the solve itself reaches q = 1
    if b < 1:
        assert step.horizon == 1.0
        np.testing.assert_allclose(law.qdot, [2.0], atol=1e-6)
    else:
        assert step.horizon == 0.25
        assert error @ (J @ law.qdot) < 0                               # the error falls from the first frame
        x = law.qdot[0] / 2.0 * step.horizon                             # q at a quarter of the way: u = -0.25
        np.testing.assert_allclose(images(bent, [x]) - images(bent, q0), -0.25 * error, atol=0.01)


@pytest.mark.parametrize('bad', ['q', 'shift', 'rows'])
def test_bad_input_is_refused_clearly(model, bad):
    ids = list(model.marker_ids)
    d = images(model, Q_GOAL) - images(model, Q_START)
    q = Q_START.copy()
    if bad == 'q':
        q[2] = np.nan
        match = 'joint values must be finite'
    elif bad == 'shift':
        d[3] = np.inf
        match = 'NaN or inf'
    else:
        d = d[:-4]
        match = 'rows'
    with pytest.raises(InputError, match=match):
        model_step(model, q, d, ids)
    with pytest.raises(InputError, match='gain'):
        model_law(model, Q_START, -d, ids, model.image_jacobian(Q_START, ids), float('nan'))


def test_a_nan_warm_start_is_no_warm_start(model):
    d = images(model, Q_GOAL) - images(model, Q_START)
    step = model_step(model, Q_START, d, model.marker_ids, delta0=np.full(6, np.nan))
    assert step.converged
    np.testing.assert_allclose(step.delta, Q_GOAL - Q_START, atol=np.radians(0.01))


def run(model, law, rng_seed=0, sigma=0.0):
    """The controller against a kinematic plant (q += qdot dt): the joint path and the last output."""
    rng = np.random.default_rng(rng_seed)
    ctl = ServoController(ServoConfig(joints=JOINTS, law=law, tolerance_px=0.05 + 4 * sigma), model)
    ctl.set_goal(frame(model, Q_GOAL, rng, sigma))
    assert ctl.start(Q_START, 0.0)[0]
    q, path = Q_START.copy(), [Q_START.copy()]
    for k in range(300):
        out = ctl.step(frame(model, q, rng, sigma, stamp=0.05 * k), q, 0.05 * k)
        if out.state != ServoState.RUNNING:
            break
        q = q + 0.05 * out.command
        path.append(q.copy())
    return np.array(path), out


def line_distance(path, end=Q_GOAL):
    """Largest distance (rad) of the joint path from the straight line from Q_START to ``end``."""
    u = (end - Q_START) / np.linalg.norm(end - Q_START)
    rel = path - Q_START
    return float(np.linalg.norm(rel - np.outer(rel @ u, u), axis=1).max())


def test_the_controller_with_the_model_law_moves_on_the_straight_joint_path(model):
    path, out = run(model, 'model')
    assert out.state == ServoState.CONVERGED and not out.warnings
    assert line_distance(path) < np.radians(0.05)
    image_path, image_out = run(model, 'image')
    assert image_out.state == ServoState.CONVERGED and line_distance(image_path) > np.radians(1.0)
    # with 0.5 px of noise in every frame (and the goal): each frame's step carries its noise, the
    # path still keeps far closer to the straight line to where it ends than the image law's
    noisy, noisy_out = run(model, 'model', sigma=0.5)
    noisy_image, _ = run(model, 'image', sigma=0.5)
    assert noisy_out.state == ServoState.CONVERGED and not noisy_out.warnings
    assert line_distance(noisy, noisy[-1]) < 0.5 * line_distance(noisy_image, noisy_image[-1])


def test_the_controller_notes_a_fallback_and_moves_like_the_image_law(model):
    rng = np.random.default_rng(0)
    goal = frame(model, Q_GOAL, rng)
    goal.left[0] += 60.0                        # no configuration has these images
    outs = {}
    for law in ('model', 'image'):
        ctl = ServoController(ServoConfig(joints=JOINTS, law=law), model)
        ctl.set_goal(goal)
        ctl.start(Q_START, 0.0)
        outs[law] = ctl.step(frame(model, Q_START, rng), Q_START, 0.0)
    assert outs['model'].state == ServoState.RUNNING
    assert any(w.startswith('model law: the goal images fit no configuration') and w.endswith('image law step')
               for w in outs['model'].warnings), outs['model'].warnings
    np.testing.assert_allclose(outs['model'].command, outs['image'].command)


def test_the_law_setting_is_checked():
    assert ServoConfig(joints=JOINTS).law in ('model', 'image')
    with pytest.raises(ServoConfigError, match="law: expected one of"):
        ServoConfig(joints=JOINTS, law='straight')


def test_a_jacobian_only_model_is_refused_for_the_model_law(model):
    """A servo that knows only the image Jacobian (a Broyden estimate) cannot predict m(q + Delta)."""
    class JacobianOnly:
        joint_names, marker_ids, known = model.joint_names, model.marker_ids, model.known

        def image_jacobian(self, q, markers=None):
            return model.image_jacobian(q, markers)

    with pytest.raises(ModelMismatchError, match="law 'model' needs a model that predicts images.*law 'image'"):
        ServoController(ServoConfig(joints=JOINTS, law='model'), JacobianOnly())
    ServoController(ServoConfig(joints=JOINTS, law='image'), JacobianOnly())      # eq. (47) needs only J
