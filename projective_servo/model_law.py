"""The model law: the joint step whose predicted images close the error, from the whole learned model.

The image law of eq. (47), ``qdot = -lambda J^+ (s - s*)``, drives the error stack along a straight
line in the image. The joint path that maps to it is curved: on the default PUMA task it passes
joint 5's goal by 8 % of its travel with the true Jacobian, in one process, without latency
(doc/live_loop.md). The projective model predicts the images of *every* configuration,

    m(q) = P M(q),   M(q) = prod_k exp((q_k - q0_k) G_k) M0                 (26, 34, 3)

so the servo can ask it for the whole joint step to the goal instead of its first-order part: the
``Delta`` with

    m(q + Delta) - m(q) = s* - s                                           (model law)

on the markers in use (``s`` the measured, latency-compensated features), and command
``qdot = lambda Delta``. Each frame's image feedback keeps the fixed point exactly at ``s = s*``
(``Delta = 0`` there, whatever the model's errors: they only shape the path), while the commanded
joint path is the straight one to the configuration the model places at the goal. To first order
``Delta = -J^+ (s - s*)``, so the two laws agree near the goal and differ by the curvature of ``m``.

Only a model of the images over the whole joint space allows this: a Broyden estimate, or any servo
that knows only the image Jacobian where the arm is, has nothing to predict ``m(q + Delta)`` with.

:func:`model_step` solves the equation by damped Gauss-Newton with the model's analytic image
Jacobian (eq. 46) at each iterate, in the least-squares sense (measured images carry noise),
warm-started from the previous frame's joint target, each iteration's change bounded and never
accepted when it increases the residual. For a redundant arm (task rank ``r < n``) the equation has a
whole (n - r)-dimensional family of solutions. Given a rest configuration ``q_rest`` (the joint values
the goal was taught at), :func:`model_step` takes the solution nearest it: each Gauss-Newton increment
is the damped pseudo-inverse's row-space step plus the null-space projection of the remaining distance
to the rest, ``dx = -J^+ r + (I - J^+ J)(q_rest - q - x)`` (the gradient projection of Liegeois 1977,
at the position level; Siciliano 1990), so ``q + Delta`` is where the model places the goal images
nearest ``q_rest``: the taught goal itself, up to the model's errors. Without one, the minimum-norm
``Delta`` (the warm start kept to J's row space). The minimum norm weighs metres and radians alike,
and a prismatic joint moves the images more per metre than most revolute joints per radian: on the
prismatic test arm the minimum-norm target lies up to 0.6 m beyond a 0.15 m stroke, and the servo,
commanding ``lambda Delta``, walks into the joint's limit (BENCHMARKS.md, the study at scale). When it
does not converge (an error no configuration within
reach of the model fits, a point behind a camera), :attr:`ModelStep.converged` is False and
:attr:`ModelStep.detail` says why: the controller then takes the image law's step for that frame and
says so in its status.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .control import LawOutput, damped_solve, scale_to_limits, servo_law
from .errors import InputError
from .projection import stack_views

__all__ = ['LAWS', 'ModelStep', 'model_law', 'model_step']

#: a larger image error (px) is no image's: solved by no joint step (a broken tracker)
MAX_SHIFT_PX = 1e6
#: the shortest horizon of :func:`model_law`: a fraction of the image error below this is the image law's step
MIN_HORIZON = 1.0 / 16
#: the servo's laws: 'model' = :func:`model_step`, 'image' = eq. (47)
LAWS = ('model', 'image')


class ModelStep(NamedTuple):
    """What :func:`model_step` returns."""

    delta: np.ndarray     #: (n,) the joint step (model order); the last iterate when not converged
    converged: bool       #: the residual reached the tolerance
    residual_px: float    #: RMS of ``m(q + delta) - m(q) - (s* - s)`` (px)
    iterations: int       #: Gauss-Newton iterations used
    detail: str           #: why it did not converge ('' when it did)
    horizon: float = 1.0  #: the fraction of the image error the commanded step aims at (:func:`model_law`)


def _check_inputs(q, target_shift, delta0):
    q = np.asarray(q, dtype=float).reshape(-1)
    d = np.asarray(target_shift, dtype=float).reshape(-1)
    if q.size == 0 or not np.isfinite(q).all():
        raise InputError(f'model law: joint values must be finite, got {q.tolist()}')
    if d.size == 0 or not np.isfinite(d).all():
        raise InputError('model law: the image error s* - s is empty or contains NaN or inf')
    x = np.zeros_like(q) if delta0 is None else np.asarray(delta0, dtype=float).reshape(-1)
    if x.shape != q.shape or not np.isfinite(x).all():
        x = np.zeros_like(q)          # a warm start that does not fit is no warm start
    return q, d, x


def _row_space(J, rank: int) -> np.ndarray:
    """Projector onto the ``rank`` leading right singular directions of J (its row space for a redundant arm)."""
    Vt = np.linalg.svd(J, full_matrices=True)[2][:rank]
    return Vt.T @ Vt


def _null_space(J, rank: int) -> np.ndarray:
    """Projector ``I - J^+ J`` onto the ``n - rank`` smallest right singular directions of J (a redundant arm's
    null space: the joint motion the images do not see)."""
    N = np.linalg.svd(J, full_matrices=True)[2][rank:]
    return N.T @ N


class _Options(NamedTuple):
    """The settings of :func:`model_step` (its defaults are these)."""

    singular_threshold: float = 0.002
    max_damping: float = 0.005
    rank: int | None = None
    iterations: int = 30
    max_step: float = 0.5
    max_delta: float = math.pi
    rtol: float = 1e-3
    atol_px: float = 0.01
    max_residual_px: float = 5.0
    stages: int = 5


_DEFAULTS = _Options()


def _unseen(r_new, r, tolerance: float) -> bool:
    """A null-space move (which changes the images only to second order) may raise the residual's RMS by at most
    ``tolerance`` (px): the least-squares solution is reached already, only the choice among its family moves."""
    return float(np.sqrt(np.mean(r_new ** 2))) <= float(np.sqrt(np.mean(r ** 2))) + tolerance


#: a null-space correction toward the rest smaller than this (rad or m, per joint) is no reason to iterate on
NULL_TOLERANCE = 1e-4


class _Images:
    """The model's stacked images ``m(q + x)`` on the markers in use and its image Jacobian there (eqs. 34, 3, 46),
    for the many evaluations of one frame near one ``q``. Through the model's fast path when it has one
    (:class:`~projective_servo.model.ProjectiveModel`: inputs checked once, by :func:`_prepare`; one product
    of exponentials gives an iterate's images and Jacobian, one batched product the images along a path),
    else its ``predict`` and ``image_jacobian``."""

    def __init__(self, model, q, markers):
        self.model, self.q, self.markers = model, q, markers
        self.fast = callable(getattr(model, 'predict_and_jacobian', None))
        self._x = self._J = None

    def base(self) -> np.ndarray:
        """``m(q)``, the inputs checked."""
        if self.fast:
            return self.model.predict_stack(self.q, self.markers)
        return stack_views(*self.model.predict(self.q, self.markers))

    def at(self, x) -> np.ndarray:
        """``m(q + x)`` (4k,); the fast path keeps the Jacobian there for :meth:`jacobian`."""
        if not self.fast:
            return stack_views(*self.model.predict(self.q + x, self.markers))
        s, self._J = self.model.predict_and_jacobian(self.q + x, self.markers, check=False)
        self._x = x
        return s

    def jacobian(self, x) -> np.ndarray:
        """The image Jacobian (4k, n) at ``q + x``."""
        if x is self._x:
            return self._J
        if self.fast:
            return self.model.image_jacobian(self.q + x, self.markers, check=False)
        return self.model.image_jacobian(self.q + x, self.markers)

    def along(self, X) -> np.ndarray:
        """``m(q + x)`` for each row of ``X`` (T, n): (T, 4k)."""
        if self.fast:
            return self.model.predict_stack(self.q + X, self.markers, check=False)
        return np.array([stack_views(*self.model.predict(self.q + x, self.markers)) for x in X])


def _gauss_newton(images: _Images, base, d, x, tolerance: float, o: _Options, rest=None) -> ModelStep:
    """Damped Gauss-Newton on ``m(q + x) - base = d`` from ``x``; ``converged`` = stationary (any residual).
    ``rest`` (n,): a redundant arm's null-space part of each increment draws ``x`` toward it (else minimum norm)."""
    def residual(step):
        return images.at(step) - base - d

    r = residual(x)
    if not np.isfinite(r).all() or r @ r > d @ d:          # a warm start worse than none is none
        x, r = np.zeros_like(x), -d
    for k in range(o.iterations):
        rms = float(np.sqrt(np.mean(r ** 2)))
        J = images.jacobian(x)              # the last residual's, on the fast path
        if not np.isfinite(J).all():
            return ModelStep(x, False, rms, k, 'the image Jacobian is not finite on the way')
        step = -damped_solve(J, r, o.singular_threshold, o.max_damping, o.rank)[0]    # row-space increment
        null = np.zeros_like(x) if rest is None or o.rank is None else _null_space(J, o.rank) @ (rest - x)
        if float(np.sqrt(np.mean((J @ step) ** 2))) <= tolerance and np.abs(null).max() <= NULL_TOLERANCE:
            return ModelStep(x, True, rms, k, '')                                  # the least-squares solution
        step = step + null
        peak = float(np.abs(step).max())
        if peak > o.max_step:
            step = step * (o.max_step / peak)
        for _ in range(8):              # backtracking: never a step that increases the residual
            trial = x + step
            r_new = residual(trial)
            better = r_new @ r_new < r @ r or rest is not None and _unseen(r_new, r, tolerance)
            if np.isfinite(r_new).all() and better:
                break
            step = step / 2
        else:
            return ModelStep(x, False, rms, k, f'no step decreases the residual ({rms:.3g} px RMS)')
        x, r = trial, r_new
        if np.abs(x).max() > o.max_delta:
            return ModelStep(x, False, float(np.sqrt(np.mean(r ** 2))), k + 1,
                             f'the step leaves the box of {o.max_delta:g} rad or m per joint')
    return ModelStep(x, False, float(np.sqrt(np.mean(r ** 2))), o.iterations,
                     f'not converged in {o.iterations} Gauss-Newton iterations')


class _Problem(NamedTuple):
    """One frame's checked inputs: ``m(q + x) - m(q) = d`` from the warm start ``x``."""

    images: _Images
    base: np.ndarray     #: m(q) (4k,)
    d: np.ndarray        #: the image shift to reach (4k,)
    x: np.ndarray        #: the warm start (n,)


def _prepare(model, q, target_shift, markers, delta0) -> _Problem | ModelStep:
    """The inputs checked (InputError) and ``m(q)``; a :class:`ModelStep` that did not converge where no solve
    can start."""
    q, d, x = _check_inputs(q, target_shift, delta0)
    if np.abs(d).max() > MAX_SHIFT_PX:
        return ModelStep(np.zeros_like(q), False, math.nan, 0, f'the image error is beyond any image (max '
                                                              f'|s* - s| {np.abs(d).max():.3g} px)')
    images = _Images(model, q, list(markers))
    base = images.base()
    if base.shape != d.shape:
        raise InputError(f'model law: s* - s has {d.size} rows, {len(images.markers)} markers give {base.size}')
    if not np.isfinite(base).all():
        return ModelStep(np.zeros_like(q), False, math.nan, 0, 'the model predicts no finite images at q')
    return _Problem(images, base, d, x)


def model_step(model, q, target_shift, markers, delta0=None, iterations: int = _DEFAULTS.iterations,
               max_step: float = _DEFAULTS.max_step, max_delta: float = _DEFAULTS.max_delta,
               rtol: float = _DEFAULTS.rtol, atol_px: float = _DEFAULTS.atol_px,
               max_residual_px: float = _DEFAULTS.max_residual_px, stages: int = _DEFAULTS.stages,
               singular_threshold: float = _DEFAULTS.singular_threshold, max_damping: float = _DEFAULTS.max_damping,
               rank: int | None = None, rest=None) -> ModelStep:
    """The joint step ``Delta`` with ``m(q + Delta) - m(q) = target_shift`` (the model law), by damped
    Gauss-Newton: in the least-squares sense, since measured images carry noise.

    Parameters
    ----------
    model : ProjectiveModel
        Its ``predict`` (eqs. 34, 3) and ``image_jacobian`` (eq. 46), in the model's joint order.
    q : ndarray, shape (n,)
        The joint values now (rad or m).
    target_shift : ndarray, shape (4 k,)
        ``s* - s`` over ``markers``, stacked per marker as (u_l, v_l, u_r, v_r).
    markers : sequence of int
        Marker ids, reconstructed in the model.
    delta0 : ndarray, shape (n,), optional
        Warm start (e.g. the previous frame's joint target minus ``q``); None, unusable or worse than
        none: 0.
    iterations : int
        Largest number of Gauss-Newton iterations (per stage).
    max_step, max_delta : float
        Largest change of any joint per iteration, and of ``Delta`` itself (rad or m): a step that
        would leave that box is not a step to a nearby configuration (another inverse-kinematic branch).
    rtol, atol_px : float
        Converged when the next Gauss-Newton step would change the predicted images by less than
        ``atol_px + rtol * RMS(target_shift)`` (RMS, px): the least-squares solution is reached.
    max_residual_px : float
        ... and its RMS residual is at most this (px): the images fit a configuration of the model
        (noise and the model's errors leave a fraction of a pixel).
    stages : int
        When the direct solve ends elsewhere (a local minimum of a long step), it is solved again by
        continuation along the straight image line, ``target_shift`` reached in this many stages,
        each warm-started from the last: the path the image law itself would take, predicted by the model.
    singular_threshold, max_damping, rank :
        The damped pseudo-inverse of :func:`~projective_servo.control.damped_pseudo_inverse`; ``rank``
        the task rank (a redundant arm: the minimum-norm ``Delta``, or with ``rest`` the one nearest it).
    rest : ndarray, shape (n,), optional
        A redundant arm's rest configuration (rad or m; e.g. the joint values the goal was taught at): of the
        solutions, the ``Delta`` whose null-space part is that of ``rest - q`` (``q + Delta`` the configuration
        nearest ``rest`` with the goal images); ignored without ``rank < n``, or when not finite.

    Returns
    -------
    ModelStep
        ``(delta, converged, residual_px, iterations, detail)``; ``iterations`` over all stages.
        InputError for NaN/inf or empty input.
    """
    problem = _prepare(model, q, target_shift, markers, delta0)
    if isinstance(problem, ModelStep):
        return problem
    return _solve(problem, _Options(singular_threshold, max_damping, rank, int(iterations), max_step, max_delta,
                                    rtol, atol_px, max_residual_px, stages), rest)


def _solve(problem: _Problem, o: _Options, rest) -> ModelStep:
    """:func:`model_step` on checked inputs."""
    images, base, d, x = problem
    q, rank = images.q, o.rank
    redundant = rank is not None and rank < q.size
    x_rest = None
    if redundant and rest is not None:
        x_rest = np.asarray(rest, dtype=float).reshape(-1)
        x_rest = x_rest - q if x_rest.shape == q.shape and np.isfinite(x_rest).all() else None   # else no rest
    if x.any() and rank is not None and redundant and x_rest is None:   # minimum norm: no warm start along the
        x = _row_space(images.model.image_jacobian(q, images.markers), rank) @ x       # null space

    def tolerance(shift):
        return o.atol_px + o.rtol * float(np.sqrt(np.mean(shift ** 2)))

    best = _gauss_newton(images, base, d, x, tolerance(d), o, x_rest)
    used = best.iterations
    if not (best.converged and best.residual_px <= o.max_residual_px) and o.stages > 1:
        y = np.zeros_like(q)
        for a in np.arange(1, o.stages + 1) / o.stages:          # continuation along the straight image line
            stage = _gauss_newton(images, base, a * d, y, tolerance(a * d), o, x_rest)
            used += stage.iterations
            if not np.isfinite(stage.delta).all() or np.abs(stage.delta).max() > o.max_delta:
                break
            y = stage.delta
        else:
            if stage.converged and (not best.converged or stage.residual_px < best.residual_px):
                best = stage
    if best.converged and best.residual_px > o.max_residual_px:
        return best._replace(converged=False, iterations=used,
                             detail=f'the goal images fit no configuration of the model near q '
                                    f'({best.residual_px:.3g} px RMS > {o.max_residual_px:g} px)')
    return best._replace(iterations=used)


#: where along a straight joint path (fractions of it) :func:`model_law` predicts the image error
RISE_SAMPLES = (0.125, 0.25, 0.375, 0.5, 0.75)


def _rise_px(images: _Images, base, error, delta) -> float:
    """How far the RMS image error would rise above its value now along the straight joint path ``q + t delta``,
    as the model predicts it (px; ``e + m(q + t delta) - m(q)`` at :data:`RISE_SAMPLES`; <= 0: it never does)."""
    now = float(np.sqrt(np.mean(error ** 2)))
    path = np.sqrt(np.mean((error + images.along(np.multiply.outer(RISE_SAMPLES, delta)) - base) ** 2, axis=1))
    return float(path.max()) - now if np.isfinite(path).all() else math.inf


def model_law(model, q, error, markers, J, gain: float, velocity_limits=None, rank: int | None = None,
              null_motion=None, delta0=None, singular_threshold: float = 0.002,
              max_damping: float = 0.005, rest=None,
              max_rise_px: float | None = None) -> tuple[LawOutput, ModelStep]:
    """The model law's joint velocities ``gain Delta`` (:func:`model_step` on ``s* - s = -error``), limited
    as :func:`~projective_servo.control.servo_law` limits its own; the image law's when it does not converge.

    When the straight joint path to ``q + Delta`` would raise the RMS image error by more than ``max_rise_px``
    on its way (as the model predicts the images of that path: a path whose images start away from the
    goal's, which the servo's progress monitor would take for divergence), the law aims at the images of a
    shorter way
    along the straight image line, ``m(q + D_h) - m(q) = h (s* - s)`` with the horizon ``h`` halved from 1/2
    (least squares: on an arm of task rank r < 6 those images need not be reachable; with ``rest`` nearest
    ``q + h (q_rest - q)``), until the straight joint path to ``q + D_h`` lowers the error, and commands
    ``gain D_h / h`` (``h`` in :attr:`ModelStep.horizon`; ``Delta`` stays the full step, the next frame's warm
    start). As ``h`` shrinks this tends to eq. (47)'s step; below :data:`MIN_HORIZON` it is eq. (47)'s.

    Parameters
    ----------
    model, q, markers, delta0, rank, singular_threshold, max_damping, rest :
        As for :func:`model_step` (model order). With ``rest`` (a redundant arm), ``Delta`` carries the
        null-space motion toward it (at the law's gain): ``null_motion`` is then the fallback's only.
    error : ndarray, shape (4 k,)
        ``s - s*``.
    J : ndarray, shape (4 k, n)
        The image Jacobian the image law would use (the fallback), and whose singular values are returned.
    gain, velocity_limits, null_motion :
        As for :func:`~projective_servo.control.servo_law`.
    max_rise_px : float, optional
        The largest rise of the RMS image error (px) a commanded straight joint path may have on its way (the
        servo passes its ``divergence_growth_px``); None = any (the whole step, always).

    Returns
    -------
    (LawOutput, ModelStep)
        The law's output, and the solve behind it: when ``step.converged`` is False the output is the
        image law's step ``-gain J^+ error`` and ``step.detail`` says why.
    """
    if not np.isfinite(gain) or gain <= 0:
        raise InputError(f'gain must be positive, got {gain}')
    error = np.asarray(error, dtype=float).reshape(-1)
    problem = _prepare(model, q, -error, markers, delta0)
    if isinstance(problem, ModelStep):
        return servo_law(J, error, gain, singular_threshold, max_damping, velocity_limits, rank, null_motion), problem
    o, q = _Options(singular_threshold, max_damping, rank), problem.images.q
    step = _solve(problem, o, rest)
    aim, horizon = step.delta, 1.0
    while step.converged and max_rise_px is not None and \
            _rise_px(problem.images, problem.base, error, aim * horizon) > max_rise_px:
        horizon /= 2
        if horizon < MIN_HORIZON:
            step = step._replace(converged=False, detail=f'every straight joint path to the images of the way to the '
                                                         f'goal down to {MIN_HORIZON:g} of it first raises the error')
            break
        near = _solve(problem._replace(d=-horizon * error, x=horizon * step.delta),     # model_step's checks done
                      o._replace(max_residual_px=math.inf, stages=1),
                      None if rest is None else q + horizon * (rest - q))
        if not near.converged:
            step = step._replace(converged=False, detail=f'at {horizon:g} of the way: {near.detail}')
            break
        aim = near.delta / horizon
        step = step._replace(horizon=horizon, iterations=step.iterations + near.iterations)
    if not step.converged:
        return servo_law(J, error, gain, singular_threshold, max_damping, velocity_limits, rank, null_motion), step
    qdot = gain * aim
    if null_motion is not None and rest is None:
        qdot = qdot + np.asarray(null_motion, dtype=float)
    qdot, scale = scale_to_limits(qdot, velocity_limits)
    return LawOutput(qdot, scale, np.linalg.svd(np.asarray(J, dtype=float), compute_uv=False)), step
