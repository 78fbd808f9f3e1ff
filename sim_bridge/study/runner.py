"""Running many cases: in this process, in ``jobs`` local worker processes, or on a Dask cluster.

A study is a list of :class:`Case` (scene file, task, sigma, markers, seed, noise mode, methods, settings).
Every model the cases need is learned once (one job per (scene, protocol, sigma, seed)), and each case runs,
with those models handed to it, as soon as its own are learned: one pool of workers (:class:`Workers`) for
everything, no worker waiting for a calibration other cases need. Each job is seeded by its own
arguments (:func:`sim_bridge.study.core.stream`) and reads nothing of its worker's history, and the
results are put back in the order of the cases, so the records do not depend on how many workers ran
them, nor on which finished first. Workers keep one :class:`StereoArmWorld` per scene and limit BLAS to
one thread (the same arithmetic everywhere).

Dask (``dask[distributed]``, an optional extra) is imported only when a scheduler is asked for:
``scheduler='local'`` starts a ``LocalCluster`` of ``jobs`` single-threaded worker processes for the
run; any other value is the address of a running ``dask.distributed`` scheduler whose workers have
this package installed with the same scene files at the same paths.
"""
from __future__ import annotations

import contextlib
import multiprocessing
import os
import sys
import time
from concurrent.futures import Future
from dataclasses import dataclass

from projective_servo.errors import InputError

from ..world import StereoArmWorld
from .core import RunResult, StudySettings, StudyTask, learn_model, method_names, method_protocol, run_case

__all__ = ['Case', 'DaskMissingError', 'Progress', 'Workers', 'default_jobs', 'map_jobs', 'model_keys', 'require_dask',
           'run_cases', 'run_study', 'tasks_job']


class DaskMissingError(InputError):
    """``--scheduler`` was asked for but dask.distributed is not installed."""


@dataclass(frozen=True)
class Case:
    """One case of the study: every method of ``methods`` on one task, seed, noise level and mode."""

    scene: str
    task: StudyTask
    sigma: float
    markers: int
    seed: int
    noise: str
    methods: tuple
    settings: StudySettings

    def protocols(self) -> list:
        return list(dict.fromkeys(p for p in map(method_protocol, self.methods) if p is not None))


def default_jobs() -> int:
    """The machine's cores available to this process."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


# -- what a worker runs ---------------------------------------------------------------------------

_WORLDS: dict = {}


def _world(scene: str) -> StereoArmWorld:
    if scene not in _WORLDS:
        _WORLDS[scene] = StereoArmWorld(scene, render=False)
    return _WORLDS[scene]


def _one_thread():
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl is a requirement
        return contextlib.nullcontext()
    return threadpool_limits(limits=1)


def learn_job(scene: str, protocol: str, sigma: float, seed: int, settings: StudySettings):
    """(model or None, info) of one acquisition and calibration (a worker's job)."""
    with _one_thread():
        return learn_model(_world(scene), protocol, sigma, seed, settings)


def tasks_job(scene: str, *args):
    """:func:`sim_bridge.study.tasks.study_tasks` of one scene (a worker's job); an error is returned, not raised,
    so that it reaches the caller as it is."""
    from .tasks import study_tasks
    with _one_thread():
        try:
            return study_tasks(_world(scene), *args)
        except (InputError, RuntimeError) as exc:
            return exc


def case_job(case: Case, models: dict) -> list[RunResult]:
    """The runs of one case (a worker's job); a failure of the study's own code becomes a record."""
    with _one_thread():
        try:
            return run_case(_world(case.scene), case.task, case.sigma, case.markers, case.seed, case.methods,
                            case.settings, dict(models), noise=case.noise)
        except Exception as exc:  # noqa: BLE001 - one broken case must not lose the others
            return [_failed(case, method, f'{type(exc).__name__}: {exc}') for method in case.methods]


def _failed(case: Case, method: str, message: str) -> RunResult:
    nan = [float('nan')] * len(case.task.start)
    return RunResult(method=method, task=case.task.name, sigma=case.sigma, markers=case.markers, seed=case.seed,
                     state='study_error', converged=False, success=False, iterations=0, exploration_frames=0,
                     q_start_deg=[], q_goal_deg=[], q_final_deg=[], joint_error_deg=nan, bound_deg=nan,
                     info={'error': message}, scene=_scene_name(case.scene), noise=case.noise,
                     task_family=case.task.family)


def _scene_name(scene: str) -> str:
    try:
        return _world(scene).scene.name
    except Exception:  # noqa: BLE001 - the scene itself may be what failed
        return scene


# -- progress -------------------------------------------------------------------------------------

class Progress:
    """Runs done, failures so far and time left: a tqdm bar on a terminal, plain lines otherwise.

    ``stream``: where to write (default stderr); ``bar``: force (True) or refuse (False) the bar
    (default: a bar when ``stream`` is a terminal and tqdm is installed).
    """

    def __init__(self, total: int, what: str, stream=None, bar: bool | None = None, every: float = 10.0):
        self.total, self.what = int(total), what
        self.stream = sys.stderr if stream is None else stream
        self.done = self.failures = 0
        self._t0 = time.monotonic()
        self._last = -float('inf')
        self._every = every
        self._bar = None
        if bar is None:
            bar = bool(getattr(self.stream, 'isatty', lambda: False)())
        if bar:
            try:
                from tqdm import tqdm
            except ImportError:
                bar = False
            else:
                self._bar = tqdm(total=self.total, desc=what, unit='run', file=self.stream, dynamic_ncols=True)

    def update(self, runs: int = 1, failures: int = 0) -> None:
        self.done += runs
        self.failures += failures
        if self._bar is not None:
            self._bar.set_postfix_str(f'failures {self.failures}', refresh=False)
            self._bar.update(runs)
            return
        now = time.monotonic()
        if now - self._last >= self._every or self.done >= self.total:
            self._last = now
            self.stream.write(self.line() + '\n')
            self.stream.flush()

    def line(self) -> str:
        elapsed = time.monotonic() - self._t0
        left = elapsed / self.done * (self.total - self.done) if self.done else float('nan')
        eta = f'{left:.0f} s left' if self.done else 'time left unknown'
        return (f'{self.what}: {self.done}/{self.total} done, {self.failures} failures, {elapsed:.0f} s elapsed, '
                f'{eta}')

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


# -- executors ------------------------------------------------------------------------------------

def require_dask() -> None:
    """DaskMissingError, saying how to install it, unless dask.distributed can be imported."""
    try:
        import dask.distributed  # noqa: F401
    except ImportError:
        raise DaskMissingError('--scheduler needs dask.distributed, which is not installed: '
                               'pip install "dask[distributed]" (pinned in requirements-dev.txt)') from None


def _done(fn, *args) -> Future:
    """``fn(*args)`` run now, as a finished future (the serial way)."""
    future: Future = Future()
    try:
        future.set_result(fn(*args))
    except Exception as exc:  # noqa: BLE001 - raised where its result is asked for, as a worker's would be
        future.set_exception(exc)
    return future


class Workers:
    """The processes a study runs on, started once for all it runs (tasks, calibrations, cases, figures).

    ``jobs`` 1 without a scheduler: this process, each job run when it is submitted; ``jobs`` > 1: that many
    local worker processes (spawned: no PyBullet client inherited by a fork); ``scheduler``: a Dask cluster (see
    the module's docstring). :meth:`model` learns each model once per pool, whoever asks for it first.
    """

    def __init__(self, jobs: int, scheduler: str | None = None):
        if jobs < 1:
            raise InputError(f'jobs must be >= 1, got {jobs}')
        self.jobs, self.scheduler = int(jobs), scheduler
        self._stack = contextlib.ExitStack()
        self._submit = None
        self._wait = None
        self._models: dict = {}

    def __enter__(self) -> Workers:
        if self.scheduler is not None:
            require_dask()
            from dask.distributed import Client, LocalCluster, wait
            if self.scheduler == 'local':
                cluster = self._stack.enter_context(LocalCluster(n_workers=self.jobs, threads_per_worker=1,
                                                                 processes=True, dashboard_address=None))
                client = self._stack.enter_context(Client(cluster))
            else:
                try:
                    client = Client(self.scheduler, timeout=30)
                except (OSError, TimeoutError, ValueError) as exc:
                    raise InputError(f'--scheduler {self.scheduler}: cannot reach a dask scheduler there '
                                     f'({exc})') from None
                self._stack.enter_context(client)
            self._submit = lambda fn, *a: client.submit(fn, *a, pure=False)
            self._wait = lambda fs: wait(fs, return_when='FIRST_COMPLETED')
        elif self.jobs > 1:
            from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
            context = multiprocessing.get_context('spawn')
            pool = self._stack.enter_context(ProcessPoolExecutor(max_workers=self.jobs, mp_context=context))
            self._submit = pool.submit
            self._wait = lambda fs: wait(fs, return_when=FIRST_COMPLETED)
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is not None:                # an error: the models asked for ahead are not waited for
            for future in self._models.values():
                future.cancel()
        self._stack.close()

    @property
    def local(self) -> bool:
        """Whether the workers run on this machine (and so write files where this process reads them)."""
        return self.scheduler in (None, 'local')

    def submit(self, fn, *args):
        """A future of ``fn(*args)`` on a worker."""
        return _done(fn, *args) if self._submit is None else self._submit(fn, *args)

    def wait(self, futures) -> tuple[set, set]:
        """(done, not done) of ``futures`` once at least one is done."""
        if self._wait is None:
            return set(futures), set()
        done, rest = self._wait(list(futures))
        return set(done), set(rest)

    def map(self, fn, calls, progress: Progress | None = None, weigh=None) -> list:
        """``[fn(*args) for args in calls]`` on the workers, in the order of ``calls``; ``progress`` updated with
        ``weigh(result) -> (runs, failures)`` (default (1, 0)) as they finish."""
        futures = {self.submit(fn, *args): i for i, args in enumerate(calls)}
        out: list = [None] * len(futures)
        pending = set(futures)
        while pending:
            done, pending = self.wait(pending)
            for future in done:
                out[futures[future]] = future.result()
                if progress is not None:
                    progress.update(*(weigh or (lambda result: (1, 0)))(out[futures[future]]))
        return out

    def model(self, key):
        """The future of the model of ``key`` (scene, protocol, sigma, seed, zero task), submitted on first use."""
        if key not in self._models:
            scene, protocol, sigma, seed, zero = key
            self._models[key] = self.submit(learn_job, scene, protocol, sigma, seed, StudySettings(zero_task=zero))
        return self._models[key]


def map_jobs(fn, calls, jobs: int | None = None, scheduler: str | None = None, workers: Workers | None = None) -> list:
    """``[fn(*args) for args in calls]`` on ``workers`` (default: a pool of its own, see :func:`run_cases`), in the
    order of ``calls``."""
    calls = list(calls)
    if workers is not None:
        return workers.map(fn, calls)
    jobs = default_jobs() if jobs is None else int(jobs)
    with Workers(min(jobs, max(1, len(calls))), scheduler) as own:
        return own.map(fn, calls)


def model_keys(cases) -> list:
    """The (scene, protocol, sigma, seed, zero task) of every model the cases need, in first-use order (a
    model depends on nothing else: cases that differ in gain or noise mode share it)."""
    keys: dict = {}
    for c in cases:
        for p in c.protocols():
            keys.setdefault(_model_key(c, p), None)
    return list(keys)


def _model_key(case: Case, protocol: str) -> tuple:
    return case.scene, protocol, case.sigma, case.seed, case.settings.zero_task


def run_cases(cases, jobs: int | None = None, scheduler: str | None = None, progress: bool | None = True,
              stream=None, workers: Workers | None = None) -> list[RunResult]:
    """Every case's records, in the order of ``cases`` (see the module's docstring).

    ``jobs``: worker processes (default :func:`default_jobs`; 1 = this process); ``scheduler``: None,
    ``'local'`` or a Dask scheduler address; or ``workers``: a running :class:`Workers` (whose models already
    learned or under way are used). ``progress``: None/False = silent, True = a bar on a terminal and plain lines
    otherwise, on ``stream`` (default stderr). Each case is handed to a worker as soon as the models it needs
    are learned (no wait for the others').
    """
    cases = list(cases)
    if workers is None:
        jobs = default_jobs() if jobs is None else int(jobs)
        with Workers(jobs, scheduler) as own:
            return run_cases(cases, progress=progress, stream=stream, workers=own)
    keys = model_keys(cases)
    learning = {workers.model(k): k for k in keys}
    needs = [{_model_key(c, p) for p in c.protocols()} for c in cases]
    users: dict = {}
    for i, need in enumerate(needs):
        for k in need:
            users.setdefault(k, []).append(i)
    models: dict = {}
    runs: dict = {}
    out: list = [None] * len(cases)
    bars = [Progress(len(keys), 'calibrations', stream) if progress and keys else None,
            Progress(sum(len(c.methods) for c in cases), 'runs', stream) if progress and cases else None]

    def hand_out(i: int):
        c = cases[i]
        mine = {(p, c.sigma, c.seed, c.settings.zero_task): models[_model_key(c, p)] for p in c.protocols()}
        future = workers.submit(case_job, c, mine)
        runs[future] = i
        return future

    pending = set(learning) | {hand_out(i) for i, need in enumerate(needs) if not need}
    while pending:
        done, pending = workers.wait(pending)
        for future in done:
            if future in learning:
                key = learning[future]
                models[key] = future.result()
                if bars[0] is not None:
                    bars[0].update(1, int(models[key][0] is None))
                for i in users[key]:
                    needs[i].discard(key)
                    if not needs[i]:
                        pending.add(hand_out(i))
            else:
                i = runs.pop(future)
                out[i] = future.result()
                if bars[1] is not None:
                    bars[1].update(len(out[i]), sum(not r.success for r in out[i]))
    for bar in bars:
        if bar is not None:
            bar.close()
    return [r for rs in out for r in rs]


def run_study(seeds=(0, 1, 2), sigmas=(0.5, 0.1), protocols=('paper', 'multi'), markers=(3, 7),
              task: str = 'bent_paper', methods=None, settings: StudySettings | None = None,
              world: StereoArmWorld | None = None, log=None, models: dict | None = None,
              noise: str = 'loop') -> list[RunResult]:
    """Every method on every (sigma, markers, seed) case of one task of one world, in this process.

    ``world``: a StereoArmWorld to use (default: a new one of the default scene, closed afterwards);
    ``models``: a cache of learned models by (protocol, sigma, seed, zero task), shared between calls
    (the models do not depend on the task). :func:`run_cases` is the parallel way.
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
                    results.extend(run_case(world, task, sigma, m, seed, methods, settings, models, log, noise))
        return results
    finally:
        if own:
            world.close()
