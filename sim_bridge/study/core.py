"""One case of the study: acquisition, calibration, teaching, servoing and evaluation (see :mod:`sim_bridge.study`).

Every random stream is a ``numpy.random.default_rng`` seeded from (seed, sigma, purpose) (:func:`stream`), and
a case reads nothing of the world's history (each use sets the joints first), so a case's records depend only on
its arguments: the runner (:mod:`sim_bridge.study.runner`) can hand cases to any worker in any order.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import yaml

from projective_servo.calibration import calibrate
from projective_servo.errors import ProjectiveServoError
from projective_servo.loop_quality import path_deviation
from projective_servo.servo import (
    ServoConfig,
    ServoController,
    ServoState,
)

from ..baselines import BroydenJacobian, RLSBroydenJacobian, TrueJacobian, explore_jacobian
from ..evaluation import RANK_TOLERANCE, goal_manifold_error, joint_error_bound, true_image_jacobian
from ..world import StereoArmWorld
from .acquisition import FALLBACK_SCALES, PROTOCOLS, acquire, model_error_px, teach_goal
from .diagnosis import limit_margins, local_minimum
from .methods import (
    BROYDEN_METHODS,
    MODEL_LAW_METHOD,
    MODEL_LAW_PROTOCOL,
    MODEL_LAW_UNTAUGHT,
    method_law,
    method_names,
    method_protocol,
)

__all__ = [
    'FACE_MARKERS',
    'FALLBACK_SCALES',
    'MODEL_LAW_METHOD',
    'MODEL_LAW_PROTOCOL',
    'MODEL_LAW_UNTAUGHT',
    'NOISE_MODES',
    'PAPER_ERRORS_DEG',
    'PAPER_ITERATIONS',
    'PROTOCOLS',
    'RunResult',
    'StudySettings',
    'StudyTask',
    'acquire',
    'image_path_deviation',
    'learn_model',
    'method_law',
    'method_names',
    'method_protocol',
    'model_error_px',
    'noise_floor_ratio',
    'profile_servo_settings',
    'run_case',
    'servo_config',
    'servo_loop',
    'servo_markers',
    'stream',
    'teach_goal',
    'zero_reference',
]

#: The paper's final joint errors (deg, joints 1-6) at 0.5 and 0.1 px (section 6), 3 markers.
PAPER_ERRORS_DEG = {0.5: (0.04, 0.15, 0.23, 0.31, 0.10, 1.5), 0.1: (0.01, 0.04, 0.09, 0.19, 0.21, 0.35)}
#: "The goal was attained after 20 iterations."
PAPER_ITERATIONS = 20
#: The paper's three markers on the visible face of the gripper (ids of config/scene_puma.yaml).
FACE_MARKERS = (0, 1, 2)
#: Where the pixel noise is: ``loop`` = in the acquisition, the taught goal and every servo frame (the
#: project's reading); ``acquisition`` = in the acquisition only, the servo sees exact projections and an
#: exact goal image (the paper's, as we read section 6: what remains is the model's error).
NOISE_MODES = ('loop', 'acquisition')

#: Keys of :attr:`RunResult.info` that are wall-clock times (left out of :meth:`RunResult.record`).
WALL_CLOCK_INFO = ('seconds',)

#: Camera frame period of the default scene (s): one control update per frame.
FRAME_PERIOD = 0.05

_STREAMS = {'acquisition': 1, 'goal': 2, 'servo': 3, 'exploration': 4}

def stream(seed: int, sigma: float, purpose: str, *extra: int) -> np.random.Generator:
    """The random stream for one purpose ('acquisition', 'goal', 'servo', 'exploration') of a case."""
    return np.random.default_rng([int(seed), round(sigma * 1e6), _STREAMS[purpose], *map(int, extra)])


def servo_markers(count: int, world: StereoArmWorld) -> tuple:
    """Marker ids the servo uses: 3 = the paper's face markers, otherwise the first ``count`` ids."""
    ids = [int(i) for i in world.marker_ids]
    if count == len(FACE_MARKERS) and all(m in ids for m in FACE_MARKERS):
        return FACE_MARKERS
    if not 1 <= count <= len(ids):
        raise ValueError(f'markers: {count} requested, the scene has {len(ids)}')
    return tuple(ids[:count])


def noise_floor_ratio(goal_frames: int, gain_per_frame: float) -> float:
    """Std of the final joint error of a correct servo, in units of the per-frame Cramer-Rao bound.

    ``sqrt(1 / goal_frames + g / (2 - g))``: the averaged goal's noise plus the current frames' noise
    passed by the first-order filter ``x <- (1 - g) x + g n`` of a proportional law with gain ``g``.
    """
    g = float(gain_per_frame)
    return math.sqrt(1.0 / goal_frames + g / (2.0 - g))


@dataclass(frozen=True)
class StudyTask:
    """A start/goal pair (SI units: rad, m) and where it comes from.

    ``family``: ``named`` (a task of the scene file), ``random`` (:func:`sim_bridge.study.tasks.random_tasks`)
    or ``hard-<kind>`` (:func:`sim_bridge.study.tasks.hard_tasks`).
    """

    name: str
    family: str
    start: tuple
    goal: tuple

    @classmethod
    def named(cls, world: StereoArmWorld, name: str) -> StudyTask:
        q0, q1 = world.task(name)
        return cls(name, 'named', tuple(map(float, q0)), tuple(map(float, q1)))


@dataclass(frozen=True)
class StudySettings:
    """Everything a case depends on besides (scene, task, sigma, markers, seed, noise).

    Attributes
    ----------
    zero_task : str or None
        Scene task whose start is the zero reference of the acquisition; None = :func:`zero_reference`'s
        choice (``bent_home``, else ``home``, else the first task).
    goal_frames : int
        Frames averaged to teach the goal.
    gain : float
        lambda of eq. (47), 1/s (``gain * frame_period`` per frame).
    max_frames : int
        Control updates allowed before a run counts as not converged.
    tolerance_sigma, tolerance_min_px : float
        Convergence when max |e| < max(tolerance_min_px, tolerance_sigma * sigma * sqrt(1 + 1/goal_frames))
        for ``settle_frames`` frames: the largest of 12-28 noisy coordinates is 2.5-3.5 sigma.
    settle_frames : int
    success_ratio : float
        A run succeeds when it converged and every joint ends within this many per-frame CR bounds.
    explore_step_deg, explore_frames : float, int
        Broyden's exploratory motion per joint and frames averaged at each end.
    broyden_alpha, broyden_min_motion_sigma : float
        :class:`~sim_bridge.baselines.BroydenJacobian` settings.
    rls_forgetting, trust_radius_deg : float
        :class:`~sim_bridge.baselines.RLSBroydenJacobian` settings (forgetting factor; largest joint step
        per frame before the trust region shrinks).
    path_samples : int
        Configurations on the straight start-goal path where the learned model's error is measured.
    law : str
        The projective methods' servo law (``ServoConfig.law``): 'image' = eq. (47), as the paper and the
        other methods run it (one loop, only the Jacobian differs); 'model' = the model law (the servo
        node's default; ``benchmarks/bench_laws.py`` compares them). The Jacobian-only methods always
        run eq. (47).
    goal_joints : bool
        Every method's servo (but ``projective-model-untaught``) is given the joint values the goal was
        taught at, as the servo node's ``capture_goal`` records them (teaching by showing): the model law
        starts its first solve there, and a redundant arm's null-space motion draws the self-motion
        toward them (``null_space_gain``); eq. (47) itself does not use them.
    """

    # a plain record of settings, alike in shape to projective_servo.tracking's TrackerConfig (`duplicates`
    # pairs their field lists), nothing repeated
    zero_task: str | None = None
    goal_frames: int = 10
    gain: float = 4.0
    max_frames: int = 200
    tolerance_sigma: float = 3.0
    tolerance_min_px: float = 0.05
    settle_frames: int = 5
    success_ratio: float = 5.0
    explore_step_deg: float = 3.0
    explore_frames: int = 2
    broyden_alpha: float = 1.0
    broyden_min_motion_sigma: float = 3.0
    rls_forgetting: float = 0.95
    trust_radius_deg: float = 2.0
    path_samples: int = 11
    law: str = 'image'
    goal_joints: bool = True

    def tolerance_px(self, sigma: float) -> float:
        return max(self.tolerance_min_px, self.tolerance_sigma * sigma * math.sqrt(1.0 + 1.0 / self.goal_frames))


def zero_reference(world: StereoArmWorld, settings: StudySettings) -> tuple[str, np.ndarray]:
    """(task name, configuration) of the acquisition's zero reference for ``world``'s scene."""
    names = world.scene.task_names
    name = settings.zero_task
    if name is None:
        name = next((n for n in ('bent_home', 'home') if n in names), names[0] if names else None)
    if name is None:
        raise ProjectiveServoError(f'scene {world.scene.name!r} has no task to take the zero reference from')
    return name, world.task(name)[0]


@dataclass
class RunResult:
    """One servo run of one method on one case (angles in degrees, pixels in px).

    ``error_rms_px`` / ``error_max_px``: the measured image error per control update, over the
    servo markers; ``true_error_rms_px``: the noise-free error of the true projections at the
    current configuration against those at the goal (the decay the noise hides); ``q_path_deg``: the
    joint values per update (Fig. 4); ``image_path_deviation_px``: how far the noise-free image
    trajectory strays from the straight line to the goal (:func:`image_path_deviation`, Fig. 2);
    ``dq20_deg``: |q - q_goal| per joint after exactly :data:`PAPER_ITERATIONS` control updates (the
    final one if the run stopped earlier). For a redundant arm (more joints than the image constrains),
    ``joint_error_deg`` and ``bound_deg`` are those of the part of the joint error that moves the image: for a
    converged run ``q_final - q*``, ``q*`` the configuration nearest ``q_final`` with the goal's exact images
    (:func:`sim_bridge.evaluation.goal_manifold_error`: the goal up to a self-motion no image can see; its
    distance to ``q_goal`` is ``info['null_space_drift_deg']``), with the bound at ``q*``; otherwise the
    projection of ``q_final - q_goal`` on the row space of the true image Jacobian at the goal.
    """

    method: str
    task: str
    sigma: float
    markers: int
    seed: int
    state: str
    converged: bool
    success: bool
    iterations: int
    exploration_frames: int
    q_start_deg: list
    q_goal_deg: list
    q_final_deg: list
    joint_error_deg: list
    bound_deg: list
    error_rms_px: list = field(default_factory=list)
    error_max_px: list = field(default_factory=list)
    true_error_rms_px: list = field(default_factory=list)
    components_px: list = field(default_factory=list)
    q_path_deg: list = field(default_factory=list)
    image_path_deviation_px: float = float('nan')
    info: dict = field(default_factory=dict)
    scene: str = ''
    noise: str = 'loop'
    task_family: str = 'named'
    dq20_deg: list = field(default_factory=list)

    @property
    def ratio(self) -> np.ndarray:
        """|joint error| / per-frame CR bound, per joint."""
        return np.asarray(self.joint_error_deg) / np.asarray(self.bound_deg)

    def to_dict(self) -> dict:
        return asdict(self)

    def record(self) -> dict:
        """:meth:`to_dict` without the wall-clock figures (``info['seconds']``): what must not depend on the
        machine, the load or the number of workers."""
        d = self.to_dict()
        d['info'] = {k: v for k, v in d['info'].items() if k not in WALL_CLOCK_INFO}
        return d


def learn_model(world: StereoArmWorld, protocol: str, sigma: float, seed: int, settings: StudySettings):
    """Acquisition + calibration; returns (model or None, info dict). Independent of the task."""
    zero_task, q0 = zero_reference(world, settings)
    rng = stream(seed, sigma, 'acquisition', list(PROTOCOLS).index(protocol))
    obs, changes = acquire(world, q0, protocol, sigma, rng)
    info = {'protocol': protocol, 'views': int(obs.n_views), 'dropped_views_deg': changes['dropped'],
            'replaced_views_deg': changes['replaced'],
            'zero_task': zero_task, 'zero_reference_deg': np.degrees(q0).round(3).tolist()}
    t0 = time.perf_counter()
    try:
        result = calibrate(obs, rng=np.random.default_rng(seed))
    except ProjectiveServoError as exc:
        info.update(calibration_error=str(exc), seconds=time.perf_counter() - t0)
        return None, info
    info.update(seconds=time.perf_counter() - t0, calibration_rms_px=result.rms)
    return result.model, info


# -- the loop -------------------------------------------------------------------------------------

def image_path_deviation(errors) -> float:
    """Largest distance (px) of the image error stacks from the straight line through the first one and 0.

    Parameters
    ----------
    errors : ndarray, shape (K, 4k)
        Noise-free error stacks ``s(q_i) - s(q_goal)`` per update (NaN = marker out of view: the
        coordinates that are NaN in any update are left out).

    :func:`projective_servo.loop_quality.path_deviation` on those stacks, the figure the live loop is
    measured by too (doc/live_loop.md). The paper's Fig. 2 calls its feature trajectories
    "approximately linear". Even the exact image Jacobian cannot keep the whole stack on the
    straight line: the reachable images form a curved n-dimensional manifold in the 4k-dimensional
    stack space, and the steps are finite. So the ``calibrated`` method's figure is the reference,
    and a model error shows as an excess over it. Euclidean norm over the whole stack (of ~700 px
    initial length for bent_paper with 3 markers).
    """
    E = np.asarray(errors, dtype=float)
    if E.ndim != 2 or len(E) == 0:
        return float('nan')
    return path_deviation(E[:, np.isfinite(E).all(axis=0)])[0]


def profile_servo_settings(world: StereoArmWorld) -> dict:
    """The servo settings (:data:`projective_servo.robot.PROFILE_SERVO_KEYS`: limit margins, task rank) of the
    scene's shipped robot profile (``config/robots/*.yaml``), as the servo node is given them; {} without one."""
    from projective_servo.robot import PROFILE_SERVO_KEYS

    from ..profiles import shipped_profile
    path = shipped_profile(world.joint_names)
    if path is None:
        return {}
    values = yaml.safe_load(path.read_text())['/**']['ros__parameters']
    return {k: values[k] for k in PROFILE_SERVO_KEYS if values.get(k) is not None}


def servo_config(world: StereoArmWorld, markers, sigma: float, settings: StudySettings) -> ServoConfig:
    """The servo settings every method shares.

    The scene's robot profile's servo settings (:func:`profile_servo_settings`: e.g. the prismatic arm's task
    rank 5 and millimetre margins), else joint-limit margins of the servo's defaults (0.1 and 0.02, rad or m)
    but at most 10 % and 2 % of each joint's range (a prismatic joint of 16 cm would otherwise be slowed over
    most of its stroke) and the automatic task rank.
    """
    span = world.upper_limits - world.lower_limits
    slow = np.where(np.isfinite(span), np.minimum(0.1, 0.1 * span), 0.1)
    halt = np.where(np.isfinite(span), np.minimum(0.02, 0.02 * span), 0.02)
    profile = {'limit_slow_margin': tuple(map(float, slow)), 'limit_halt_margin': tuple(map(float, halt)),
               **profile_servo_settings(world)}
    return ServoConfig(joints=tuple(world.joint_names), markers=tuple(markers), gain=settings.gain,
                       velocity_limits=tuple(world.velocity_limits), position_lower=tuple(world.lower_limits),
                       position_upper=tuple(world.upper_limits), tolerance_px=settings.tolerance_px(sigma),
                       settle_frames=settings.settle_frames, **profile)


def servo_loop(world: StereoArmWorld, model, goal, config: ServoConfig, sigma: float, rng, max_frames: int,
               q_goal=None, observer=None, goal_joints=None) -> dict:
    """Servo from the world's current configuration toward ``goal`` (StereoFeatures).

    Parameters
    ----------
    model
        A ProjectiveModel or a :class:`sim_bridge.baselines.JacobianProvider`; one with a
        ``limit(command, frame_period)`` method has every command passed through it (a trust region).
    q_goal : ndarray (n,), optional
        The goal's true configuration, for the noise-free error trace (default: the start's).
    observer : callable(prev_features, prev_q, features, q), optional
        Called with every new frame before the control update (Broyden's update).
    goal_joints : ndarray (n,), optional
        The joint values the goal was taught at, handed to the servo with the goal.

    Returns
    -------
    dict
        ``state``, ``iterations``, ``q_final``, ``image_path_deviation_px``, per-update ``error_rms_px``,
        ``error_max_px``, ``true_error_rms_px``, ``components_px`` (the error stack), ``q_path_deg`` and
        ``q_after_20`` (the joints after :data:`PAPER_ITERATIONS` commands, or the final ones).
    """
    ctl = ServoController(config, model)
    ctl.set_goal(goal, goal_joints)
    ok, message = ctl.start(world.joint_positions(), world.time)
    if not ok:
        raise ProjectiveServoError(message)
    ids = list(config.markers)
    index = [list(map(int, world.marker_ids)).index(m) for m in ids]
    q_now = world.joint_positions()
    world.set_joint_positions(q_now if q_goal is None else q_goal)
    tl, tr = world.true_projections()
    goal_true = np.hstack([tl[index], tr[index]]).reshape(-1)
    world.set_joint_positions(q_now)
    trace = {'error_rms_px': [], 'error_max_px': [], 'true_error_rms_px': [], 'components_px': [], 'q_path_deg': []}
    true_errors = []
    prev = None
    out = None
    commands, q_after = 0, None
    for _ in range(max_frames):
        f = world.ideal_features(sigma, rng)
        q = world.joint_positions()
        if observer is not None and prev is not None:
            observer(prev[0], prev[1], f, q)
        prev = (f, q)
        out = ctl.step(f, q, world.time)
        tl, tr = world.true_projections()
        true = np.hstack([tl[index], tr[index]]).reshape(-1) - goal_true
        trace['true_error_rms_px'].append(float(np.sqrt(np.nanmean(true ** 2))))
        trace['error_rms_px'].append(out.error_rms_px)
        trace['error_max_px'].append(out.error_max_px)
        trace['components_px'].append(np.asarray(out.error, dtype=float).round(4).tolist())
        trace['q_path_deg'].append(np.degrees(q).round(5).tolist())
        true_errors.append(true)
        if out.state != ServoState.RUNNING:
            break
        limit = getattr(model, 'limit', None)        # a trust region (sim_bridge.baselines.RLSBroydenJacobian)
        world.command_velocity(out.command if limit is None else limit(out.command, world.frame_period))
        world.step()
        commands += 1
        if commands == PAPER_ITERATIONS:
            q_after = world.joint_positions()
    state = out.state if out is not None else ctl.state
    q_final = world.joint_positions()
    return {'state': state.value, 'converged': state == ServoState.CONVERGED, 'iterations': int(ctl.iteration),
            'q_final': q_final, 'q_after_20': q_final if q_after is None else q_after, 'message': ctl.message,
            'image_path_deviation_px': image_path_deviation(np.array(true_errors)), **trace}


# -- one case -------------------------------------------------------------------------------------

@dataclass
class _Case:
    """What every method of a case shares: the task, the bound, the taught goal, the servo settings."""

    task: StudyTask
    q_start: np.ndarray
    q_goal: np.ndarray
    sigma: float
    markers: int
    seed: int
    noise: str
    servo_sigma: float
    bound: np.ndarray
    row_space: np.ndarray
    index: list
    goal: object
    config: ServoConfig
    model_errors: dict = field(default_factory=dict)


def _prepare(world, task, sigma, markers, seed, noise, settings) -> _Case:
    if noise not in NOISE_MODES:
        raise ValueError(f'noise: {noise!r} is not one of {NOISE_MODES}')
    task = StudyTask.named(world, task) if isinstance(task, str) else task
    q_start, q_goal = np.array(task.start, dtype=float), np.array(task.goal, dtype=float)
    ids = servo_markers(markers, world)
    index = [list(map(int, world.marker_ids)).index(m) for m in ids]
    J = true_image_jacobian(world, q_goal, index)
    n = world.n_joints
    # the joint error that moves the image: all of it unless the arm is redundant for these markers
    _, sv, Vt = np.linalg.svd(J, full_matrices=False)
    seen = Vt[sv > RANK_TOLERANCE * sv[0]]
    row_space = np.eye(n) if len(seen) == n else seen.T @ seen
    bound = np.degrees(joint_error_bound(world, q_goal, sigma, index))
    servo_sigma = sigma if noise == 'loop' else 0.0
    frames = settings.goal_frames if noise == 'loop' else 1
    goal = teach_goal(world, q_goal, servo_sigma, stream(seed, sigma, 'goal'), frames)
    return _Case(task, q_start, q_goal, float(sigma), int(markers), int(seed), noise, servo_sigma, bound,
                 row_space, index, goal, servo_config(world, ids, servo_sigma, settings))


def _provider(world, method: str, case: _Case, settings: StudySettings, models: dict):
    """(model, exploration frames, observer, info) for one method; model None if its calibration failed."""
    info: dict = {'tolerance_px': case.config.tolerance_px}
    if method == 'calibrated':
        return TrueJacobian(world), 0, None, info
    protocol = method_protocol(method)
    if protocol is not None:
        if protocol not in PROTOCOLS:
            raise ValueError(f'unknown method {method!r}; expected one of {method_names()}')
        key = (protocol, case.sigma, case.seed, settings.zero_task)
        if key not in models:
            models[key] = learn_model(world, protocol, case.sigma, case.seed, settings)
        model, minfo = models[key]
        info.update(minfo)
        if model is not None:       # a property of (model, task): once per case for the methods sharing the model
            if protocol not in case.model_errors:
                case.model_errors[protocol] = model_error_px(world, model, case.q_start, case.q_goal,
                                                             settings.path_samples)
            info['model_error_px'] = case.model_errors[protocol]
        return model, 0, None, info
    if method in BROYDEN_METHODS:
        world.set_joint_positions(case.q_start)
        # the exploration is Broyden's acquisition: noisy in both noise modes
        J0, used = explore_jacobian(world, case.sigma, stream(case.seed, case.sigma, 'exploration'),
                                    step=np.radians(settings.explore_step_deg), frames=settings.explore_frames)
        if method == 'broyden':
            est = BroydenJacobian(world.joint_names, world.joint_kinds, world.marker_ids, J0,
                                  noise_px=case.servo_sigma, alpha=settings.broyden_alpha,
                                  min_motion_sigma=settings.broyden_min_motion_sigma)
        else:
            est = RLSBroydenJacobian(world.joint_names, world.joint_kinds, world.marker_ids, J0,
                                     noise_px=case.servo_sigma, forgetting=settings.rls_forgetting,
                                     P0=1.0 / np.radians(settings.explore_step_deg) ** 2,
                                     min_motion_sigma=settings.broyden_min_motion_sigma,
                                     radius=np.radians(settings.trust_radius_deg))
        ids = world.marker_ids

        def stacked(f):             # the world's frames carry its marker ids in order: no selection needed
            return f.stack() if np.array_equal(f.ids, ids) else f.select(ids).stack()

        def observe(f0, q0, f1, q1):
            est.update(stacked(f1) - stacked(f0), q1 - q0)
        return est, used, observe, info
    raise ValueError(f'unknown method {method!r}; expected one of {method_names()}')


_NO_RUN = {'state': 'calibration_failed', 'converged': False, 'iterations': 0, 'error_rms_px': [],
           'error_max_px': [], 'true_error_rms_px': [], 'components_px': [], 'q_path_deg': [],
           'image_path_deviation_px': float('nan')}


def _record(world, method, case: _Case, run: dict, exploration: int, info: dict, settings) -> RunResult:
    def deg_error(q):
        return np.degrees(np.abs(case.row_space @ (q - case.q_goal)))
    err, bound = deg_error(run['q_final']), case.bound
    if run['converged'] and len(case.row_space) and not np.array_equal(case.row_space, np.eye(world.n_joints)):
        # a redundant arm: measured from the goal's self-motion manifold, not along the curved self-motion
        seen, q_star = goal_manifold_error(world, run['q_final'], case.q_goal)
        err = np.degrees(np.abs(seen))
        bound = np.degrees(joint_error_bound(world, q_star, case.sigma, case.index))
        info['null_space_drift_deg'] = float(np.degrees(np.abs(q_star - case.q_goal)).max())
    with np.errstate(divide='ignore', invalid='ignore'):        # a noise-free bound is 0
        success = bool(run['converged'] and (err / bound).max() <= settings.success_ratio)
    path = np.radians(run['q_path_deg']) if run['q_path_deg'] else np.empty((0, world.n_joints))
    info['limit_margin'] = limit_margins(world, case.q_start, case.q_goal, np.vstack([path, run['q_final']]))
    info['message'] = run.get('message', '')
    if not success and run['state'] != _NO_RUN['state']:
        ids = list(map(int, world.marker_ids))
        info['local_minimum'] = local_minimum(world, run['q_final'], case.q_goal,
                                              [ids.index(m) for m in case.config.markers])
    return RunResult(
        method=method, task=case.task.name, sigma=case.sigma, markers=case.markers, seed=case.seed,
        state=run['state'], converged=bool(run['converged']), success=success, iterations=run['iterations'],
        exploration_frames=exploration, q_start_deg=np.degrees(case.q_start).tolist(),
        q_goal_deg=np.degrees(case.q_goal).tolist(), q_final_deg=np.degrees(run['q_final']).tolist(),
        joint_error_deg=err.tolist(), bound_deg=bound.tolist(), error_rms_px=run['error_rms_px'],
        error_max_px=run['error_max_px'], true_error_rms_px=run['true_error_rms_px'],
        components_px=run['components_px'], q_path_deg=run['q_path_deg'],
        image_path_deviation_px=float(run['image_path_deviation_px']), info=info, scene=world.scene.name,
        noise=case.noise, task_family=case.task.family, dq20_deg=deg_error(run['q_after_20']).tolist())


def run_case(world: StereoArmWorld, task, sigma: float, markers: int, seed: int, methods=None,
             settings: StudySettings | None = None, models: dict | None = None, log=None,
             noise: str = 'loop') -> list[RunResult]:
    """All ``methods`` (default :func:`method_names`) on one case.

    ``task``: a scene task name or a :class:`StudyTask`; ``noise``: one of :data:`NOISE_MODES`; ``models``:
    a cache of learned models by (protocol, sigma, seed, zero task), shared between the cases of one scene.
    """
    settings = settings or StudySettings()
    methods = method_names() if methods is None else tuple(methods)
    models = {} if models is None else models
    case = _prepare(world, task, sigma, markers, seed, noise, settings)
    results = []
    for method in methods:
        model, exploration, observer, info = _provider(world, method, case, settings, models)
        if model is None:
            run = {**_NO_RUN, 'q_final': case.q_start, 'q_after_20': case.q_start}
        else:
            if observer is None:        # an exploration ends where it started
                world.set_joint_positions(case.q_start)
            law = method_law(method, settings)
            config = case.config.replace(law=law or 'image')          # a Jacobian-only method: eq. (47)
            # the goal's joint values, as teaching by showing records them, for every method alike (the model law's
            # first solve, a redundant arm's null-space motion) but the one that shows the model law without them
            taught = case.q_goal if settings.goal_joints and method != MODEL_LAW_UNTAUGHT else None
            run = servo_loop(world, model, case.goal, config, case.servo_sigma,
                             stream(seed, sigma, 'servo'), settings.max_frames, q_goal=case.q_goal,
                             observer=observer, goal_joints=taught)
            if observer is not None:
                info.update(broyden_updates=model.updates, broyden_skipped=model.skipped)
        r = _record(world, method, case, run, exploration, info, settings)
        results.append(r)
        if log is not None:
            log(f'{r.scene} {r.task} sigma={sigma:g} markers={markers} seed={seed} noise={noise} {method:17s} '
                f'{r.state:12s} it={r.iterations:3d} err/bound max={r.ratio.max():6.2f} '
                f'err(deg)={np.round(r.joint_error_deg, 3).tolist()}')
    return results
