"""The paper's reproduction study (section 6) and its comparison with alternatives, offline (no ROS).

One *case* = (task, pixel noise sigma, number of servo markers, seed). For each case:

1. **Acquisition** (projective methods only): the arm visits a trial-motion protocol around the zero
   reference (the scene's ``bent_home`` task) -- the paper's 7 views (one trial motion per joint,
   30, 20, 30, 40, 60, 60 deg) or the multi-angle protocol (+-1/2, +-1 of those, 25 views); one
   noisy frame of all 7 markers per view (:meth:`StereoArmWorld.ideal_features`); a pose leaving
   fewer than 5 markers in both images is replaced by the motion reversed or shortened
   (:func:`acquire`), as an operator would. Then
   :func:`projective_servo.calibration.calibrate` -> a :class:`~projective_servo.model.ProjectiveModel`.
2. **Teaching by showing**: at the goal configuration ``goal_frames`` noisy frames are averaged
   (:func:`projective_servo.servo.average_frames`); the same goal images serve every method.
3. **Servoing** from the start configuration with :class:`projective_servo.servo.ServoController`
   (eq. 47, damped pseudo-inverse, the same gain, safety layer and convergence test for every
   method), one control update per camera frame (``StereoArmWorld.step``), the same noise stream
   for every method. The methods differ only in the image Jacobian (:mod:`sim_bridge.baselines`):
   ``calibrated`` (ground truth), ``broyden`` (online estimate), ``projective-paper`` and
   ``projective-multi`` (the learned model, eq. 46).
4. **Evaluation** against the truth: final joint error per joint, compared with the per-frame
   Cramer-Rao bound ``sigma sqrt(((J^T J)^-1)_kk)`` of the true image Jacobian at the goal
   (doc/servo_accuracy.md, :func:`sim_bridge.evaluation.joint_error_bound`) and with the
   paper's figures; iterations to convergence; the image error decay (the paper's Fig. 5).

Why the ``bent_*`` tasks: the scene's ``paper`` task puts start and goal on opposite branches of the
stretched elbow (joint 3 at -90 deg is singular for this zero-offset PUMA): the servo then reaches
the goal *images* with the elbow mirrored, 14 deg away in joint space, and no joint-space accuracy
can be measured. The ``bent_*`` tasks keep the elbow bent by 50-70 deg (cond(J) < 130 along the
path) while covering a paper-like motion (``bent_paper``: 0.36 m, 40 deg, 220 px in the image).

What a correct servo can reach (doc/servo_accuracy.md): the goal images carry noise
``sigma / sqrt(goal_frames)``, and a discrete proportional law with gain ``g = lambda dt`` per frame
keeps ``sqrt(g / (2 - g))`` of the current frames' noise, so the final joint error of a servo that
stops at a random frame has a std of about ``sqrt(1 / goal_frames + g / (2 - g))`` times the
per-frame bound (:func:`noise_floor_ratio`); its median absolute value is 0.67 of that.

Everything is deterministic: every random stream is a ``numpy.random.default_rng`` seeded from
(seed, sigma, purpose) (:func:`stream`).
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from projective_servo.calibration import (
    MIN_MARKERS,
    calibrate,
    multi_angle_protocol,
    paper_protocol,
)
from projective_servo.errors import ProjectiveServoError
from projective_servo.observations import Observations
from projective_servo.servo import (
    ServoConfig,
    ServoController,
    ServoState,
    average_frames,
)

from .baselines import BroydenJacobian, TrueJacobian, explore_jacobian
from .evaluation import joint_error_bound
from .world import StereoArmWorld

__all__ = [
    'FACE_MARKERS',
    'FALLBACK_SCALES',
    'METHODS',
    'PAPER_ERRORS_DEG',
    'PAPER_ITERATIONS',
    'PROTOCOLS',
    'RunResult',
    'StudySettings',
    'acquire',
    'findings',
    'image_path_deviation',
    'learn_model',
    'markdown_table',
    'method_names',
    'model_error_px',
    'noise_floor_ratio',
    'plot_decay',
    'plot_joints',
    'run_case',
    'run_study',
    'servo_loop',
    'servo_markers',
    'stream',
    'summarize',
    'teach_goal',
    'write_report',
]

#: The paper's final joint errors (deg, joints 1-6) at 0.5 and 0.1 px (section 6), 3 markers.
PAPER_ERRORS_DEG = {0.5: (0.04, 0.15, 0.23, 0.31, 0.10, 1.5), 0.1: (0.01, 0.04, 0.09, 0.19, 0.21, 0.35)}
#: "The goal was attained after 20 iterations."
PAPER_ITERATIONS = 20
#: The paper's three markers on the visible face of the gripper (ids of config/scene_puma.yaml).
FACE_MARKERS = (0, 1, 2)
#: Trial-motion protocols by name.
PROTOCOLS = {'paper': paper_protocol, 'multi': multi_angle_protocol}
#: The methods compared (projective ones per protocol: ``projective-<protocol>``).
METHODS = ('calibrated', 'broyden', 'projective-paper', 'projective-multi')

#: Camera frame period of the default scene (s): one control update per frame.
FRAME_PERIOD = 0.05

_STREAMS = {'acquisition': 1, 'goal': 2, 'servo': 3, 'exploration': 4}


def stream(seed: int, sigma: float, purpose: str, *extra: int) -> np.random.Generator:
    """The random stream for one purpose ('acquisition', 'goal', 'servo', 'exploration') of a case."""
    return np.random.default_rng([int(seed), round(sigma * 1e6), _STREAMS[purpose], *map(int, extra)])


def method_names(protocols=('paper', 'multi')) -> tuple:
    """``('calibrated', 'broyden', 'projective-<p>' for p in protocols)``."""
    return ('calibrated', 'broyden') + tuple(f'projective-{p}' for p in protocols)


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
class StudySettings:
    """Everything a case depends on besides (task, sigma, markers, seed).

    Attributes
    ----------
    zero_task : str
        Scene task whose start is the zero reference of the acquisition.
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
    path_samples : int
        Configurations on the straight start-goal path where the learned model's error is measured.
    """

    zero_task: str = 'bent_home'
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
    path_samples: int = 11

    def tolerance_px(self, sigma: float) -> float:
        return max(self.tolerance_min_px, self.tolerance_sigma * sigma * math.sqrt(1.0 + 1.0 / self.goal_frames))


@dataclass
class RunResult:
    """One servo run of one method on one case (angles in degrees, pixels in px).

    ``error_rms_px`` / ``error_max_px``: the measured (noisy) image error per control update, over the
    servo markers; ``true_error_rms_px``: the noise-free error of the true projections at the
    current configuration against those at the goal (the decay the noise hides); ``q_path_deg``: the
    joint values per update (Fig. 4); ``image_path_deviation_px``: how far the noise-free image
    trajectory strays from the straight line to the goal (:func:`image_path_deviation`, Fig. 2).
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

    @property
    def ratio(self) -> np.ndarray:
        """|joint error| / per-frame CR bound, per joint."""
        return np.asarray(self.joint_error_deg) / np.asarray(self.bound_deg)

    def to_dict(self) -> dict:
        return asdict(self)


# -- acquisition and teaching ---------------------------------------------------------------------

#: Multiples of a trial offset tried, in order, when the protocol's pose loses the markers.
FALLBACK_SCALES = (-1.0, 0.75, -0.75, 0.5, -0.5)


def _seen(world: StereoArmWorld, q) -> int:
    world.set_joint_positions(q)
    left, right = world.true_projections()
    return int((np.isfinite(left).all(axis=1) & np.isfinite(right).all(axis=1)).sum())


def acquire(world: StereoArmWorld, zero_reference, protocol: str, sigma: float, rng) -> tuple[Observations, dict]:
    """Visit a protocol's poses and take one noisy frame of every marker at each.

    A pose leaving fewer than :data:`~projective_servo.calibration.MIN_MARKERS` markers in both
    images is replaced, as an operator would, by the first of the same trial motion reversed or
    shortened (:data:`FALLBACK_SCALES` of its offset from the zero reference) that keeps them in view
    and is not one of the protocol's poses; failing that it is dropped. (At ``bent_home`` the gripper leaves
    the images at -20 deg of joint 2; at the stretched ``home`` at +20 deg.)

    Returns
    -------
    Observations
    changes : dict
        ``replaced``: [(protocol pose, visited pose)] and ``dropped``: [protocol pose], in degrees.
    """
    kinds = list(world.joint_kinds)
    q0 = np.asarray(zero_reference, dtype=float)
    lo, hi = world.lower_limits, world.upper_limits
    poses = np.clip(PROTOCOLS[protocol](q0, kinds), lo, hi)
    visited: list = []
    changes: dict = {'replaced': [], 'dropped': []}
    for q in poses:
        chosen = q if _seen(world, q) >= MIN_MARKERS else None
        if chosen is None:
            for scale in FALLBACK_SCALES:
                alt = np.clip(q0 + scale * (q - q0), lo, hi)
                duplicate = any(np.allclose(alt, v, atol=1e-9) for v in (*visited, *poses))
                if not duplicate and _seen(world, alt) >= MIN_MARKERS:
                    chosen = alt
                    changes['replaced'].append((np.degrees(q).round(3).tolist(), np.degrees(alt).round(3).tolist()))
                    break
            else:
                changes['dropped'].append(np.degrees(q).round(3).tolist())
                continue
        visited.append(chosen)
    lefts, rights = [], []
    for q in visited:
        world.set_joint_positions(q)
        f = world.ideal_features(sigma, rng)
        lefts.append(f.left)
        rights.append(f.right)
    obs = Observations(list(zip(world.joint_names, kinds)), q0.copy(), np.array(visited), np.array(lefts),
                       np.array(rights))
    return obs, changes


def model_error_px(world: StereoArmWorld, model, q_start, q_goal, samples: int = 11) -> float:
    """RMS pixel error of ``model``'s predictions of all markers on the straight joint path start -> goal."""
    errs = []
    for a in np.linspace(0.0, 1.0, samples):
        q = q_start + a * (q_goal - q_start)
        world.set_joint_positions(q)
        tl, tr = world.true_projections()
        ids = world.marker_ids
        pl, pr = model.predict(q, ids)
        errs.append(np.concatenate([(pl - tl).ravel(), (pr - tr).ravel()]))
    e = np.concatenate(errs)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e ** 2))) if len(e) else float('nan')


def learn_model(world: StereoArmWorld, protocol: str, sigma: float, seed: int, settings: StudySettings):
    """Acquisition + calibration; returns (model or None, info dict). Independent of the task."""
    q0 = world.task(settings.zero_task)[0]
    rng = stream(seed, sigma, 'acquisition', list(PROTOCOLS).index(protocol))
    obs, changes = acquire(world, q0, protocol, sigma, rng)
    info = {'protocol': protocol, 'views': int(obs.n_views), 'dropped_views_deg': changes['dropped'],
            'replaced_views_deg': changes['replaced'],
            'zero_reference_deg': np.degrees(q0).round(3).tolist()}
    t0 = time.perf_counter()
    try:
        result = calibrate(obs, rng=np.random.default_rng(seed))
    except ProjectiveServoError as exc:
        info.update(calibration_error=str(exc), seconds=time.perf_counter() - t0)
        return None, info
    info.update(seconds=time.perf_counter() - t0, calibration_rms_px=result.rms)
    return result.model, info


def teach_goal(world: StereoArmWorld, q_goal, sigma: float, rng, frames: int):
    """The goal taught by showing: the mean of ``frames`` noisy frames at ``q_goal``."""
    world.set_joint_positions(q_goal)
    return average_frames([world.ideal_features(sigma, rng) for _ in range(frames)])


# -- the loop -------------------------------------------------------------------------------------

def image_path_deviation(errors) -> float:
    """Largest distance (px) of the image error stacks from the straight line through the first one and 0.

    Parameters
    ----------
    errors : ndarray, shape (K, 4k)
        Noise-free error stacks ``s(q_i) - s(q_goal)`` per update (NaN = marker out of view).

    The paper's Fig. 2 calls its feature trajectories "approximately linear". Even the exact image
    Jacobian cannot keep the whole stack on the straight line: the reachable images form a curved
    n-dimensional manifold in the 4k-dimensional stack space, and the steps are finite. So the
    ``calibrated`` method's figure is the reference, and a model error shows as an excess over it.
    Euclidean norm over the whole stack (of ~700 px initial length for bent_paper with 3 markers).
    """
    E = np.asarray(errors, dtype=float)
    if E.ndim != 2 or len(E) == 0:
        return float('nan')
    ok = np.isfinite(E).all(axis=0)
    E = E[:, ok]
    norm0 = np.linalg.norm(E[0])
    if norm0 == 0:
        return 0.0
    u = E[0] / norm0
    perp = E - np.outer(E @ u, u)
    return float(np.linalg.norm(perp, axis=1).max())


def servo_config(world: StereoArmWorld, markers, sigma: float, settings: StudySettings) -> ServoConfig:
    """The servo settings every method shares."""
    return ServoConfig(joints=tuple(world.joint_names), markers=tuple(markers), gain=settings.gain,
                       velocity_limits=tuple(world.velocity_limits), position_lower=tuple(world.lower_limits),
                       position_upper=tuple(world.upper_limits), tolerance_px=settings.tolerance_px(sigma),
                       settle_frames=settings.settle_frames)


def servo_loop(world: StereoArmWorld, model, goal, config: ServoConfig, sigma: float, rng, max_frames: int,
               q_goal=None, observer=None) -> dict:
    """Servo from the world's current configuration toward ``goal`` (StereoFeatures).

    Parameters
    ----------
    model
        A ProjectiveModel or a :class:`sim_bridge.baselines.JacobianProvider`.
    q_goal : ndarray (n,), optional
        The goal's true configuration, for the noise-free error trace (default: the start's).
    observer : callable(prev_features, prev_q, features, q), optional
        Called with every new frame before the control update (Broyden's update).

    Returns
    -------
    dict
        ``state``, ``iterations``, ``q_final``, ``image_path_deviation_px``, per-update ``error_rms_px``,
        ``error_max_px``, ``true_error_rms_px``, ``components_px`` (the error stack) and ``q_path_deg``.
    """
    ctl = ServoController(config, model)
    ctl.set_goal(goal)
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
        world.command_velocity(out.command)
        world.step()
    state = out.state if out is not None else ctl.state
    return {'state': state.value, 'converged': state == ServoState.CONVERGED, 'iterations': int(ctl.iteration),
            'q_final': world.joint_positions(), 'message': ctl.message,
            'image_path_deviation_px': image_path_deviation(np.array(true_errors)), **trace}


# -- one case -------------------------------------------------------------------------------------

def _broyden(world, sigma, seed, settings, observers):
    rng = stream(seed, sigma, 'exploration')
    J0, used = explore_jacobian(world, sigma, rng, step=np.radians(settings.explore_step_deg),
                                frames=settings.explore_frames)
    est = BroydenJacobian(world.joint_names, world.joint_kinds, world.marker_ids, J0, noise_px=sigma,
                          alpha=settings.broyden_alpha, min_motion_sigma=settings.broyden_min_motion_sigma)
    ids = world.marker_ids

    def observe(f0, q0, f1, q1):
        est.update(f1.select(ids).stack() - f0.select(ids).stack(), q1 - q0)
    observers.append(observe)
    return est, used


def run_case(world: StereoArmWorld, task: str, sigma: float, markers: int, seed: int, methods=METHODS,
             settings: StudySettings | None = None, models: dict | None = None, log=None) -> list[RunResult]:
    """All ``methods`` on one case; ``models`` caches learned models by (protocol, sigma, seed, zero task)."""
    settings = settings or StudySettings()
    models = {} if models is None else models
    q_start, q_goal = world.task(task)
    ids = servo_markers(markers, world)
    index = [list(map(int, world.marker_ids)).index(m) for m in ids]
    bound = np.degrees(joint_error_bound(world, q_goal, sigma, index))
    goal = teach_goal(world, q_goal, sigma, stream(seed, sigma, 'goal'), settings.goal_frames)
    config = servo_config(world, ids, sigma, settings)
    results = []
    for method in methods:
        info: dict = {'tolerance_px': config.tolerance_px}
        exploration = 0
        observers: list = []
        model = None
        if method == 'calibrated':
            model = TrueJacobian(world)
        elif method.startswith('projective-'):
            protocol = method.split('-', 1)[1]
            key = (protocol, sigma, seed, settings.zero_task)
            if key not in models:
                models[key] = learn_model(world, protocol, sigma, seed, settings)
            model, minfo = models[key]
            info.update(minfo)
            if model is not None:
                info['model_error_px'] = model_error_px(world, model, q_start, q_goal, settings.path_samples)
        world.set_joint_positions(q_start)
        if method == 'broyden':
            model, exploration = _broyden(world, sigma, seed, settings, observers)
        elif model is None and not method.startswith('projective-'):
            raise ValueError(f'unknown method {method!r}; expected one of {METHODS}')
        if model is None:
            run = {'state': 'calibration_failed', 'converged': False, 'iterations': 0, 'q_final': q_start,
                   'error_rms_px': [], 'error_max_px': [], 'true_error_rms_px': [], 'components_px': [],
                   'q_path_deg': [], 'image_path_deviation_px': float('nan')}
        else:
            run = servo_loop(world, model, goal, config, sigma, stream(seed, sigma, 'servo'), settings.max_frames,
                             q_goal=q_goal, observer=observers[0] if observers else None)
            if method == 'broyden':
                info.update(broyden_updates=model.updates, broyden_skipped=model.skipped)
        err = np.degrees(np.abs(run['q_final'] - q_goal))
        success = bool(run['converged'] and (err / bound).max() <= settings.success_ratio)
        r = RunResult(method=method, task=task, sigma=float(sigma), markers=int(markers), seed=int(seed),
                      state=run['state'], converged=bool(run['converged']), success=success,
                      iterations=run['iterations'], exploration_frames=exploration,
                      q_start_deg=np.degrees(q_start).tolist(), q_goal_deg=np.degrees(q_goal).tolist(),
                      q_final_deg=np.degrees(run['q_final']).tolist(), joint_error_deg=err.tolist(),
                      bound_deg=bound.tolist(), error_rms_px=run['error_rms_px'], error_max_px=run['error_max_px'],
                      true_error_rms_px=run['true_error_rms_px'], components_px=run['components_px'],
                      q_path_deg=run['q_path_deg'], image_path_deviation_px=float(run['image_path_deviation_px']),
                      info=info)
        results.append(r)
        if log is not None:
            log(f'{task} sigma={sigma:g} markers={markers} seed={seed} {method:17s} {r.state:12s} '
                f'it={r.iterations:3d} err/bound max={r.ratio.max():6.2f} '
                f'err(deg)={np.round(err, 3).tolist()}')
    return results


def run_study(seeds=(0, 1, 2), sigmas=(0.5, 0.1), protocols=('paper', 'multi'), markers=(3, 7),
              task: str = 'bent_paper', methods=None, settings: StudySettings | None = None,
              world: StereoArmWorld | None = None, log=None, models: dict | None = None) -> list[RunResult]:
    """Every method on every (sigma, markers, seed) case of ``task``; deterministic.

    ``world``: a StereoArmWorld to use (default: a new one, closed afterwards); ``models``: a cache of
    learned models by (protocol, sigma, seed, zero task), shared between calls (the models do not depend on the task).
    """
    settings = settings or StudySettings()
    methods = method_names(protocols) if methods is None else tuple(methods)
    own = world is None
    world = StereoArmWorld(render=False) if own else world
    try:
        models = {} if models is None else models
        results = []
        for sigma in sigmas:
            for seed in seeds:
                for m in markers:
                    results.extend(run_case(world, task, sigma, m, seed, methods, settings, models, log))
        return results
    finally:
        if own:
            world.close()


# -- summary and report ---------------------------------------------------------------------------

def summarize(results) -> list[dict]:
    """Per (method, sigma, markers): medians over seeds, in the order first seen."""
    groups: dict = {}
    for r in results:
        groups.setdefault((r.method, r.sigma, r.markers), []).append(r)
    rows = []
    for (method, sigma, markers), rs in groups.items():
        err = np.array([r.joint_error_deg for r in rs])
        bound = np.array([r.bound_deg for r in rs])
        conv = [r.iterations for r in rs if r.converged]
        model_err = [r.info['model_error_px'] for r in rs if 'model_error_px' in r.info]
        rows.append({'method': method, 'sigma': sigma, 'markers': markers, 'runs': len(rs),
                     'success_rate': float(np.mean([r.success for r in rs])),
                     'converged_rate': float(np.mean([r.converged for r in rs])),
                     'iterations': float(np.median(conv)) if conv else float('nan'),
                     'exploration_frames': int(np.median([r.exploration_frames for r in rs])),
                     'joint_error_deg': np.median(err, axis=0).tolist(),
                     'bound_deg': np.median(bound, axis=0).tolist(),
                     'ratio_max': float(np.median((err / bound).max(axis=1))),
                     'ratio_median': float(np.median(err / bound)),
                     'model_error_px': float(np.median(model_err)) if model_err else float('nan'),
                     'image_path_deviation_px': float(np.nanmedian([r.image_path_deviation_px for r in rs]))
                     if any(np.isfinite(r.image_path_deviation_px) for r in rs) else float('nan'),
                     'states': {st: sum(r.state == st for r in rs) for st in sorted({r.state for r in rs})},
                     'task': rs[0].task})
    return rows


def _fmt(values, digits=2):
    return ', '.join(f'{v:.{digits}f}' for v in values)


def markdown_table(rows, settings: StudySettings | None = None) -> str:
    """The comparison table (markdown), with the paper's figures per noise level."""
    settings = settings or StudySettings()
    g = settings.gain * FRAME_PERIOD
    floor = noise_floor_ratio(settings.goal_frames, g)
    head = ('| method | sigma (px) | markers | success | iterations (median) | final joint error, median (deg) '
            '| per-frame CR bound (deg) | error/bound (median per joint; median of max) | model error on path (px) '
            '| image path deviation (px) |\n'
            '|---|---|---|---|---|---|---|---|---|---|\n')
    lines = []
    for sigma in sorted({r['sigma'] for r in rows}, reverse=True):
        if sigma in PAPER_ERRORS_DEG:
            lines.append(f'| paper (Ruf & Horaud 1999) | {sigma:g} | 3 | - | {PAPER_ITERATIONS} | '
                         f'{_fmt(PAPER_ERRORS_DEG[sigma])} | - | - | - | - |')
        for r in rows:
            if r['sigma'] != sigma:
                continue
            it = f'{r["iterations"]:.0f}' if np.isfinite(r['iterations']) else '-'
            if r['exploration_frames']:
                it += f' (+{r["exploration_frames"]} exploring)'
            model = f'{r["model_error_px"]:.2f}' if np.isfinite(r['model_error_px']) else '-'
            dev = r['image_path_deviation_px']
            dev = f'{dev:.1f}' if np.isfinite(dev) else '-'
            lines.append(f'| {r["method"]} | {sigma:g} | {r["markers"]} | '
                         f'{100 * r["success_rate"]:.0f}% ({r["runs"]}) | {it} | {_fmt(r["joint_error_deg"], 3)} | '
                         f'{_fmt(r["bound_deg"])} | {r["ratio_median"]:.2f}; {r["ratio_max"]:.2f} | {model} | {dev} |')
    notes = (f'\nSuccess = converged (max image error below {settings.tolerance_sigma:g} sigma sqrt(1 + 1/'
             f'{settings.goal_frames}) for {settings.settle_frames} frames) with every joint within '
             f'{settings.success_ratio:g} per-frame CR bounds of the goal. A correct servo ends with a joint '
             f'error of std ~ {floor:.2f} x the bound (goal averaged over {settings.goal_frames} frames, gain '
             f'{g:.2f} per frame), i.e. a median |error|/bound of ~ {0.674 * floor:.2f}. Model error on path = '
             f'RMS prediction error of all markers on the straight joint path start-goal; image path deviation = '
             f'largest distance of the noise-free image error stack from the straight line to the goal '
             f'(Fig. 2; the calibrated method\'s value is what the curvature of the reachable images forces, an '
             f'excess over it is due to the Jacobian).\n')
    return head + '\n'.join(lines) + '\n' + notes


def findings(rows) -> list[str]:
    """Plain-language comparisons computed from the summary rows (one bullet each)."""
    out = []
    by = {(r['method'], r['sigma'], r['markers']): r for r in rows}
    for (method, sigma, markers), r in by.items():
        ref = by.get(('calibrated', sigma, markers))
        if method == 'calibrated' or ref is None:
            continue
        out.append(f'- {method} at {sigma:g} px, {markers} markers: success {100 * r["success_rate"]:.0f}% '
                   f'(calibrated {100 * ref["success_rate"]:.0f}%), median iterations {r["iterations"]:.0f} '
                   f'(calibrated {ref["iterations"]:.0f}), median of max error/bound {r["ratio_max"]:.2f} '
                   f'(calibrated {ref["ratio_max"]:.2f}); final states '
                   + ', '.join(f'{k} {v}' for k, v in r['states'].items()) + '.')
    for sigma, paper in PAPER_ERRORS_DEG.items():
        ref = by.get(('calibrated', sigma, 3))
        if ref is None:
            continue
        below = [f'joint {k + 1} ({b / p:.1f}x)' for k, (p, b) in enumerate(zip(paper, ref['bound_deg']))
                 if b >= 2 * p]
        if below:
            out.append(f'- The paper\'s final errors at {sigma:g} px lie at least 2x below this scene\'s per-frame '
                       f'CR bound (3 markers, at this goal) for {", ".join(below)}. Several joints that far inside '
                       f'their bounds in one noisy run is unlikely (doc/servo_accuracy.md); the paper\'s scene '
                       f'and task differ from this one, so compare orders of magnitude, not joint by joint.')
    return out


def plot_decay(results, path, title: str = '') -> Path:
    """The image error decay (Fig. 5 style) of one case per method: one panel per method, log scale.

    Thin lines: |components| of the measured error stack; thick: the noise-free RMS error; dashed:
    sigma.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    results = list(results)
    fig, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 3.4), sharey=True, squeeze=False)
    for ax, r in zip(axes[0], results):
        comp = [c for c in r.components_px if c]
        if comp:
            C = np.abs(np.array(comp))
            ax.semilogy(np.arange(1, len(C) + 1), np.maximum(C, 1e-3), lw=0.6, alpha=0.6)
        if r.true_error_rms_px:
            ax.semilogy(np.arange(1, len(r.true_error_rms_px) + 1), np.maximum(r.true_error_rms_px, 1e-3),
                        'k', lw=2, label='noise-free RMS')
        ax.axhline(r.sigma, color='gray', ls='--', lw=1, label=f'sigma = {r.sigma:g} px')
        ax.set_title(f'{r.method}: {r.state}, {r.iterations} it.', fontsize=9)
        ax.set_xlabel('iteration')
        ax.grid(True, which='both', alpha=0.3)
    axes[0][0].set_ylabel('|image error| (px)')
    axes[0][0].legend(fontsize=7, loc='upper right')
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_joints(results, path, title: str = '') -> Path:
    """Joint-space trajectories (Fig. 4 style) of one case: one panel per joint, one line per method.

    Dotted: the goal configuration.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    results = [r for r in results if r.q_path_deg]
    n = len(results[0].q_goal_deg) if results else 0
    cols = min(n, 3) or 1
    rows = max(1, math.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 2.6 * rows), squeeze=False)
    for k in range(rows * cols):
        ax = axes[k // cols][k % cols]
        if k >= n:
            ax.axis('off')
            continue
        for r in results:
            Q = np.array(r.q_path_deg)
            ax.plot(np.arange(1, len(Q) + 1), Q[:, k], lw=1.2, label=r.method)
        ax.axhline(results[0].q_goal_deg[k], color='k', ls=':', lw=1)
        ax.set_title(f'joint {k + 1}', fontsize=9)
        ax.set_xlabel('iteration', fontsize=8)
        ax.set_ylabel('deg', fontsize=8)
        ax.grid(True, alpha=0.3)
    if results:
        axes[0][0].legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def write_report(results, out_dir, settings: StudySettings | None = None, command: str = '') -> Path:
    """report.md (the table, per-case details, decay plots) and results.json into ``out_dir``."""
    settings = settings or StudySettings()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = list(results)
    rows = summarize(results)
    (out / 'results.json').write_text(json.dumps({'settings': asdict(settings), 'summary': rows,
                                                  'runs': [r.to_dict() for r in results]}, indent=1))
    task = results[0].task if results else '?'
    parts = [f'# Reproduction of Ruf & Horaud 1999, section 6 (task {task!r})\n']
    if command:
        parts.append(f'Command: `{command}`\n')
    parts.append(__doc__.split('\n\n', 1)[1].split('Everything is deterministic')[0].strip() + '\n')
    parts.append('## Results (medians over seeds)\n')
    parts.append(markdown_table(rows, settings))
    lines = findings(rows)
    if lines:
        parts.append('## Findings\n')
        parts.append('\n'.join(lines) + '\n')
    parts.append('## Image error decay (Fig. 5) and joint trajectories (Fig. 4), first seed of each case\n')
    cases: dict = {}
    for r in results:
        cases.setdefault((r.sigma, r.markers), []).append(r)
    for (sigma, markers), rs in cases.items():
        first = min(r.seed for r in rs)
        sel = [r for r in rs if r.seed == first]
        name = f'decay_sigma{sigma:g}_markers{markers}.png'
        plot_decay(sel, out / name, f'{task}, sigma = {sigma:g} px, {markers} markers, seed {first}')
        parts.append(f'![decay sigma {sigma:g} markers {markers}]({name})\n')
        joints = f'joints_sigma{sigma:g}_markers{markers}.png'
        plot_joints(sel, out / joints, f'{task}, sigma = {sigma:g} px, {markers} markers, seed {first}: joint '
                    f'trajectories')
        parts.append(f'![joints sigma {sigma:g} markers {markers}]({joints})\n')
    parts.append('## Calibrations\n')
    seen = set()
    for r in results:
        if r.method.startswith('projective-') and (r.method, r.sigma, r.seed) not in seen:
            seen.add((r.method, r.sigma, r.seed))
            i = r.info
            figures = (f'{i["views"]} views, RMS {i.get("calibration_rms_px", float("nan")):.3f} px, model error '
                       f'on the path {i.get("model_error_px", float("nan")):.2f} px, {i.get("seconds", 0):.1f} s')
            if i.get('replaced_views_deg'):
                figures += '; views replaced (markers out of view): ' + ', '.join(
                    f'{a} -> {b}' for a, b in i['replaced_views_deg'])
            if i.get('dropped_views_deg'):
                figures += f'; dropped views (too few markers seen) {i["dropped_views_deg"]}'
            if i.get('calibration_error'):
                figures += f'; FAILED: {i["calibration_error"]}'
            parts.append(f'- {r.method}, sigma {r.sigma:g}, seed {r.seed}: {figures}')
    parts.append('')
    path = out / 'report.md'
    path.write_text('\n'.join(parts) + '\n')
    return path
