"""Analyse a recorded run offline (no ROS): re-run the calibration, plot the servoing.

``projective-servo analyze RUN_DIR_OR_BAG --out DIR`` reads the bag (a run folder's ``bag/``, a bag
directory, or an ``.mcap`` file) with a real reader, rebuilds the acquisition's observations from
the joint readings and feature frames (:mod:`projective_servo.bag.extract`), re-runs the
calibration on them and compares it with the model recorded during the run, extracts the servo
phase, and writes ``DIR/report.md`` with PNG figures beside it and ``DIR/summary.json``:

* ``fig2_features.png``: feature trajectories in both images, initial and goal positions (Fig. 2);
* ``fig4_joints.png``: the joint-space trajectory (Fig. 4);
* ``fig5_error.png``: image error components and norm, log axis (Fig. 5), of the stacks the loop figures use;
* ``calibration_residuals.png``: reprojection RMS per view of the re-run calibration;
* ``latency.png``: command latency histograms: header stamp -> command received, and feature
  frame received -> command received.

Command latencies (``summary.json``: ``servo.latency_stamp_to_command_ms`` and
``servo.latency_frame_to_command_ms``). A velocity command has no header; it answers the last
feature frame received before it. Both latencies end at the command's receive time (log time):

* *stamp -> command*: from the instant the frame was captured (its header stamp) -- the age of
  the image data when the robot gets the command (camera/rendering, tracking, transports, the
  servo's update). The stamp may be simulated time while log times are wall clock; it is then
  placed on the log-time axis as the receive time of the ``/clock`` message that showed it (see
  :func:`projective_servo.bag.extract.capture_log_times`, which also says the fallbacks); the
  summary's ``clock`` says which way was taken.
* *frame -> command*: from the frame's receipt -- the pipeline after the features exist (their
  transport, the servo's update, the command's transport).

"The frame it answers" is a guess from receive order (see
:class:`projective_servo.bag.extract.ServoPhase`): a frame that overtakes the servo's update makes
one short latency of each kind.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ..errors import BagError, InputError, ProjectiveServoError
from .checks import nonnegative_int, output_folder, positive_float

HELP = 'analyse a recorded run (bag) offline: calibration check and servo figures'

__all__ = ['HELP', 'add_arguments', 'analyze', 'build_args', 'joint_values', 'loop_figures', 'resolve_run', 'run']


def add_arguments(parser) -> None:
    parser.add_argument('path', type=Path, help='run folder (with bag/), bag directory or .mcap file')
    parser.add_argument('--out', type=Path, default=None, help='output folder (default: RUN/report)')
    parser.add_argument('--model', type=Path, default=None,
                        help='recorded model to compare with (default: RUN/MODEL.yaml, else the last '
                             'model published in the bag)')
    parser.add_argument('--no-calibrate', action='store_true', help='skip re-running the calibration')
    parser.add_argument('--seed', type=nonnegative_int, default=0, help='seed of the calibration\'s random generator')
    parser.add_argument('--q-goal', type=joint_values, default=None, metavar='Q1,Q2,...',
                        help='the goal configuration (rad or m, in the joint states\' order) the overshoot is '
                             'measured against (default: the joint reading when the goal was captured, else the '
                             'final one; the demo passes demo.json\'s q_goal)')
    parser.add_argument('--tolerance-px', type=positive_float, default=None,
                        help="the servo's tolerance_px for the settling time (default: the servo's default)")
    parser.add_argument('--reference', type=Path, default=None,
                        help='JSON of the synchronous study on the same task (the demo writes synchronous.json): '
                             'its error-norm decay is plotted beside the run\'s')


def build_args(path, out, **kw) -> argparse.Namespace:
    """The arguments ``run`` takes, for callers that analyse programmatically (e.g. the demo)."""
    ns = argparse.Namespace(path=Path(path), out=Path(out) if out else None, model=None,
                            no_calibrate=False, seed=0, q_goal=None, tolerance_px=None, reference=None)
    for k, v in kw.items():
        setattr(ns, k, v)
    return ns


def joint_values(text: str) -> list:
    """``--q-goal``: comma-separated finite numbers."""
    try:
        values = [float(x) for x in str(text).replace(' ', '').split(',') if x]
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r}: expected comma-separated joint values, e.g. 0.1,-0.2') from None
    if not values or not np.isfinite(values).all():
        raise argparse.ArgumentTypeError(f'{text!r}: expected finite comma-separated joint values')
    return values


def resolve_run(path: Path) -> tuple[Path, Path | None]:
    """(bag path, run folder or None) for a run folder, a bag directory or an ``.mcap`` file."""
    path = Path(path)
    if path.is_dir() and not (path / 'metadata.yaml').exists() and not list(path.glob('*.mcap')):
        if (path / 'bag').is_dir():
            return path / 'bag', path
        raise BagError(f'{path} is neither a run folder (with bag/) nor a bag directory')
    return path, (path.parent if path.is_dir() and (path.parent / 'MODEL.yaml').exists() else None)


def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _label(ax, xlabel: str, ylabel: str, title: str | None = None, **grid) -> None:
    """Axis labels, the title and a light grid: every figure of the report."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title is not None:
        ax.set_title(title)
    ax.grid(alpha=0.3, **grid)


def _save(fig, out: Path, name: str) -> str:
    """Write ``fig`` to ``out/name`` (110 dpi), close it, and return ``name`` (the report's figure list)."""
    fig.tight_layout()
    fig.savefig(out / name, dpi=110)
    _plt().close(fig)
    return name


def _fig_features(phase, out: Path) -> str:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    f = phase.features
    for side, (ax, arr) in enumerate(zip(axes, (f.left, f.right))):
        for j, marker in enumerate(f.ids):
            line, = ax.plot(arr[:, j, 0], arr[:, j, 1], lw=1.2, label=f'marker {marker}')
            ax.plot(*phase.initial.left[j] if side == 0 else phase.initial.right[j], 'o', color=line.get_color())
        if phase.goal is not None:
            g = phase.goal.left if side == 0 else phase.goal.right
            ax.plot(g[:, 0], g[:, 1], 'kx', ms=9, mew=2, label='goal')
        _label(ax, 'u (px)', 'v (px)', ('left', 'right')[side] + ' image')
        ax.invert_yaxis()
        ax.set_aspect('equal', adjustable='datalim')
    axes[1].legend(fontsize=7, loc='best')
    fig.suptitle('Feature trajectories during servoing (o = initial, x = goal)')
    return _save(fig, out, 'fig2_features.png')


def _fig_joints(phase, out: Path) -> str | None:
    if phase.joints is None or len(phase.joints) == 0:
        return None
    plt = _plt()
    js = phase.joints
    t = js.stamps - js.stamps[0]
    fig, ax = plt.subplots(figsize=(8, 4.2))
    for j, name in enumerate(js.names):
        ax.plot(t, np.degrees(js.position[:, j]), label=name)
    _label(ax, 'time since servo start (s, stamps)', 'joint value (deg)', 'Joint-space trajectory during servoing')
    ax.legend(fontsize=8)
    return _save(fig, out, 'fig4_joints.png')


def error_series(phase):
    """(times s from the first, components (E, width) NaN-padded, norms px, which stack) of Fig. 5: the stacks
    the loop figures are taken on (:attr:`~projective_servo.bag.servoing.ServoPhase.loop_errors`: as measured
    when recorded; with the latency compensation the stack the law used is its prediction), by receive time."""
    from ..bag.servoing import stack_norms
    track, which = phase.loop_errors
    width = max((len(e) for e in track.values), default=0)
    comps = np.full((len(track), width), np.nan)
    for k, e in enumerate(track.values):
        comps[k, :len(e)] = e
    t = (track.log_times - track.log_times[0]) * 1e-9 if len(track) else np.zeros(0)
    return t, comps, stack_norms(track), which


def _fig_error(phase, out: Path) -> str | None:
    t, comps, norms, which = error_series(phase)
    if len(t) == 0:
        return None
    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6.4), sharex=True)
    a1.plot(t, comps, lw=0.9)
    a1.set_ylabel('error components (px)')
    a1.set_title(f'Image error s - s* (per marker u_l, v_l, u_r, v_r), {which.split(" (")[0]}')
    a1.grid(alpha=0.3)
    a2.semilogy(t, np.where(norms > 0, norms, np.nan), 'k')
    _label(a2, 'time since servo start (s, receipt)', '|s - s*| (px)', which='both')
    return _save(fig, out, 'fig5_error.png')


def _fig_residuals(per_view, out: Path) -> str | None:
    vals = np.array([np.nan if v is None else v for v in per_view], float)
    if not len(vals):
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.6))
    ax.bar(np.arange(len(vals)), vals, color='tab:blue')
    _label(ax, 'view', 'reprojection RMS (px)', 'Calibration residuals per view (re-run from the bag)', axis='y')
    return _save(fig, out, 'calibration_residuals.png')


def _latency_stats(lat_ms) -> dict | None:
    lat = np.asarray(lat_ms, float)
    lat = lat[np.isfinite(lat)]
    if not len(lat):
        return None
    return {'median': float(np.median(lat)), 'p99': float(np.percentile(lat, 99)),
            'min': float(lat.min()), 'max': float(lat.max()), 'count': int(len(lat))}


STAMP_LATENCY_LABEL = 'frame header stamp -> command received'
FRAME_LATENCY_LABEL = 'feature frame received -> command received'


def _fig_latency(phase, out: Path) -> str | None:
    panels = [(STAMP_LATENCY_LABEL, f'stamps placed by {phase.stamp_clock}', phase.stamp_latencies_ms, 'tab:purple'),
              (FRAME_LATENCY_LABEL, 'both on the recorder\'s clock', phase.latencies_ms, 'tab:green')]
    panels = [(label, note, lat[np.isfinite(lat)], color) for label, note, lat, color in
              ((lb, nt, np.asarray(v, float), c) for lb, nt, v, c in panels)]
    panels = [p for p in panels if len(p[2])]
    if not panels:
        return None
    plt = _plt()
    fig, axes = plt.subplots(len(panels), 1, figsize=(7, 3.2 * len(panels)), squeeze=False)
    for ax, (label, note, lat, color) in zip(axes[:, 0], panels):
        ax.hist(lat, bins=min(50, max(5, len(lat) // 5)), color=color)
        _label(ax, f'{label} (ms)', 'commands')
        ax.set_title(f'Command latency: {label}\nmedian {np.median(lat):.1f} ms ({note})', fontsize=10)
    return _save(fig, out, 'latency.png')


def _default_tolerance_px() -> float:
    import dataclasses

    from ..servo_config import ServoConfig
    return float(next(f.default for f in dataclasses.fields(ServoConfig) if f.name == 'tolerance_px'))


def loop_figures(run, phase, q_goal=None, tolerance_px=None) -> dict:
    """How the servo moved (doc/live_loop.md) and its latency by stage, as ``summary.json`` holds them.

    ``loop``: :class:`projective_servo.loop_quality.LoopQuality` as a dict plus ``goal_configuration``
    (where q* came from), ``tolerance_px`` and ``error_stack`` (which stacks the image figures are taken
    on: :attr:`projective_servo.bag.servoing.ServoPhase.loop_errors`), or None when the phase has no joint
    states or error stacks; ``latency_by_stage_ms``: per stage of :data:`projective_servo.bag.servoing.STAGES`
    present in the bag, its median, p99, min, max and count.
    """
    from ..bag.servoing import STAGES, phase_quality, stage_latencies
    tol = float(tolerance_px) if tolerance_px is not None else _default_tolerance_px()
    quality, source = phase_quality(run, phase, tol, q_goal)
    loop = None if quality is None else {**quality.as_dict(), 'goal_configuration': source, 'tolerance_px': tol,
                                         'error_stack': phase.loop_errors[1]}
    loop_note = '' if loop is not None else \
        f'not measurable (goal configuration: {source}; {len(phase.errors)} error stacks)'
    labels = dict(STAGES)
    stages = {}
    for key, lat in stage_latencies(run, phase).items():
        stats = _latency_stats(lat)
        if stats is not None:
            stages[key] = {**stats, 'definition': labels[key]}
    return {'loop': loop, 'loop_note': loop_note, 'latency_by_stage_ms': stages, 'stamp_clock': phase.stamp_clock}


def _loop_lines(fig: dict) -> list:
    loop = fig['loop']
    if loop is None:
        return [f'\nLoop quality: {fig["loop_note"]}.']
    over = ', '.join(f'joint {k + 1}: {100 * x:.1f} %' for k, x in enumerate(loop['overshoot']) if x is not None)
    settle = 'never' if loop['settling_s'] is None else f'{loop["settling_s"]:.2f} s'
    out = ['\n### How the servo moved (definitions: doc/live_loop.md)\n',
           f'- largest overshoot per joint (fraction of its travel, joints moving more than 2 deg): '
           f'{over or "no joint moved more than 2 deg"}; goal configuration: {loop["goal_configuration"]}',
           f'- error stack ({loop["error_stack"]}): up to **{loop["deviation_px"]:.1f} px** from the straight '
           f'line to the goal, **{loop["past_zero_px"]:.1f} px** past zero',
           f'- |e| grew by more than 5 % (+0.5 px) between frames **{loop["growths"]}** times after the first 5 frames',
           f'- settling time (max |s - s*| stays below {loop["tolerance_px"]:g} px): {settle}; '
           f'joint path {loop["joint_path_ratio"]:.2f} x the straight one']
    if fig['latency_by_stage_ms']:
        out.append(f'\nLatency by stage (ms; stamps placed by {fig["stamp_clock"]}; each ends at the recorder\'s '
                   'receipt):\n\n| stage | median | p99 | count |\n|---|---|---|---|')
        out.extend(f'| {v["definition"]} | {v["median"]:.1f} | {v["p99"]:.1f} | {v["count"]} |'
                   for v in fig['latency_by_stage_ms'].values())
    return out


def _fig_decay(phase, reference, out: Path) -> str | None:
    """|e| per frame of the run beside the synchronous study's (``reference``) on the same task."""
    from ..bag.servoing import phase_errors
    _times, errors = phase_errors(phase)
    if not len(errors):
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.2))
    norm = np.linalg.norm(errors, axis=1)
    ax.semilogy(np.arange(len(norm)), np.where(norm > 0, norm, np.nan), 'k', label='this run (live graph)')
    if reference and reference.get('error_norm_px'):
        ref = np.asarray(reference['error_norm_px'], float)
        ax.semilogy(np.arange(len(ref)), np.where(ref > 0, ref, np.nan), 'tab:orange', ls='--',
                    label=f'synchronous study ({reference.get("method", "")}, one process, no latency)')
    _label(ax, 'frame (control update) since servo start', '|s - s*| (px)',
           'Error-norm decay: the live loop beside the synchronous one', which='both')
    ax.legend(fontsize=8)
    return _save(fig, out, 'decay.png')


def _prediction_gap(model_a, model_b, obs) -> float:
    """RMS pixel difference of two models' predictions at the observed configurations."""
    diffs = []
    for q in obs.q:
        la, ra = model_a.predict(q)
        lb, rb = model_b.predict(q)
        n = min(len(la), len(lb))
        d = np.concatenate([(la[:n] - lb[:n]).ravel(), (ra[:n] - rb[:n]).ravel()])
        diffs.append(d[np.isfinite(d)])
    d = np.concatenate(diffs) if diffs else np.zeros(0)
    return float(np.sqrt(np.mean(d ** 2))) if len(d) else float('nan')


def _recorded_model(run, run_dir, model_path, summary):
    """The model recorded with the run: ``--model``, RUN/MODEL.yaml, else the last one in the bag."""
    from ..model import ProjectiveModel
    if model_path is None and run_dir is not None and (run_dir / 'MODEL.yaml').exists():
        model_path = run_dir / 'MODEL.yaml'
    if model_path is not None:
        summary['recorded_model'] = str(model_path)
        return ProjectiveModel.load(model_path)
    for _t, text in reversed(run.models):
        try:
            model = ProjectiveModel.from_yaml(text)
        except ProjectiveServoError:
            continue
        summary['recorded_model'] = '/projective_model (last published in the bag)'
        return model
    return None


def _bag_section(run, summary, lines, log) -> str:
    """Say what state the bag is in and what it lacks; returns a suffix for the failures below."""
    info = run.bag
    state = info.state if info is not None else 'finished'
    summary['bag_state'] = {'state': state, 'problems': list(info.problems) if info else [],
                            'missing_messages': dict(info.missing) if info else {},
                            'damaged_chunks': [d.describe() for d in info.damage] if info else []}
    if state == 'finished':
        return ''
    lost = sum(info.missing.values())
    lines.append(f'\n## Bag state: {state}\n')
    lines.append(f'Only what could be read was analysed ({info.message_count - lost} messages'
                 + (f'; {lost} listed by the bag are missing' if lost else '') + '):')
    lines.extend(f'- {p}' for p in info.problems)
    for p in info.problems:
        log(f'analyze: bag {state}: {p}')
    return f' (the bag is {state}' + (f': {lost} messages are missing' if lost else '') + ', which may be why)'


def _acquisition_section(run, recorded, out, summary, lines, log, caveat):
    from ..bag.extract import acquisition_observations, acquisition_window
    lines.append('\n## Acquisition\n')
    try:
        obs = acquisition_observations(run, model=recorded)
    except BagError as exc:
        summary['acquisition'] = {'error': str(exc) + caveat}
        lines.append(f'The acquisition cannot be rebuilt: {exc}{caveat}')
        log(f'analyze: acquisition: {exc}{caveat}')
        return None
    obs_path = out / 'observations.json'
    obs_path.write_text(obs.to_json())
    summary['acquisition'] = {'views': obs.n_views, 'markers': obs.n_markers, 'joints': obs.joint_names}
    lines.append(f'{obs.n_views} views of {obs.n_markers} markers rebuilt from the bag '
                 f'(`{obs_path.name}`), joints {", ".join(obs.joint_names)}.')
    start, _end = acquisition_window(run)
    if caveat and not any(t >= start for t, _text in run.models):
        note = 'no model was published after the trial motions in what is left of the bag: the acquisition is cut off'
        summary['acquisition']['incomplete'] = note
        lines.append(f'**Incomplete:** {note}.')
        log(f'analyze: {note}')
    return obs


def _calibration_section(obs, recorded, seed, out, summary, lines, log, caveat):
    from ..calibration import calibrate
    from ..errors import CalibrationError
    t0 = time.monotonic()
    try:
        result = calibrate(obs, rng=np.random.default_rng(seed))
    except CalibrationError as exc:  # the views cannot give a model: say why, analyse the rest
        summary['calibration'] = {'error': str(exc) + caveat}
        lines.append(f'\nThe calibration cannot be re-run on these views: {exc}{caveat}')
        log(f'analyze: calibration failed: {exc}{caveat}')
        return
    secs = time.monotonic() - t0
    per_view = list(result.model.quality.get('per_view_rms_px', []))
    cal = {'rms_px': result.rms, 'per_view_rms_px': per_view, 'seconds': secs}
    if recorded is not None:
        cal['prediction_gap_px'] = _prediction_gap(result.model, recorded, obs)
    summary['calibration'] = cal
    fig = _fig_residuals(per_view, out)
    lines.append(f'\nRe-run calibration: reprojection RMS **{result.rms:.3f} px** ({secs:.1f} s).')
    cal['warnings'] = list(result.model.quality.get('warnings', []))
    lines.extend(f'- **warning:** {w}' for w in cal['warnings'])
    if 'prediction_gap_px' in cal:
        lines.append(f'Agreement with the recorded model: RMS difference of the predictions at the '
                     f'observed configurations **{cal["prediction_gap_px"]:.3f} px**.')
    if fig:
        lines.append(f'\n![calibration residuals]({fig})')


def _servo_section(run, out, summary, lines, log, caveat, q_goal=None, tolerance_px=None, reference=None):
    from ..bag.servoing import servo_phase, stack_norms
    lines.append('\n## Servoing\n')
    try:
        phase = servo_phase(run)
    except BagError as exc:
        summary['servo'] = None
        summary['servo_error'] = str(exc) + caveat
        lines.append(f'No servo phase: {exc}{caveat}')
        log(f'analyze: {exc}{caveat}')
        return
    duration = (phase.end_ns - phase.start_ns) * 1e-9
    track, which = phase.loop_errors                    # the stacks of Fig. 5 and the loop figures
    norms = stack_norms(track)
    servo = {'commands': len(phase.commands), 'frames': len(phase.features), 'duration_s': duration,
             'final_state': phase.final_state, 'goal_source': phase.goal_source,
             'error_initial_px': float(norms[0]) if len(norms) else None,
             'error_final_px': float(norms[-1]) if len(norms) else None, 'error_stack': which}
    stamp_lat, frame_lat = _latency_stats(phase.stamp_latencies_ms), _latency_stats(phase.latencies_ms)
    if stamp_lat is not None:
        stamp_lat.update(clock=phase.stamp_clock, definition=STAMP_LATENCY_LABEL)
    if frame_lat is not None:
        frame_lat['definition'] = FRAME_LATENCY_LABEL
    servo['latency_stamp_to_command_ms'] = stamp_lat
    servo['latency_frame_to_command_ms'] = frame_lat
    if phase.joints is not None and len(phase.joints):
        servo['q_initial'] = phase.joints.position[0].tolist()
        servo['q_final'] = phase.joints.position[-1].tolist()
    try:
        figures = loop_figures(run, phase, q_goal, tolerance_px)
    except BagError as exc:     # e.g. a --q-goal of the wrong length
        figures = {'loop': None, 'loop_note': str(exc), 'latency_by_stage_ms': {}, 'stamp_clock': phase.stamp_clock}
        log(f'analyze: loop quality: {exc}')
    servo['loop'], servo['latency_by_stage_ms'] = figures['loop'], figures['latency_by_stage_ms']
    if reference:
        servo['synchronous'] = {k: v for k, v in reference.items() if k != 'error_norm_px'}
    summary['servo'] = servo
    figs = [_fig_features(phase, out), _fig_joints(phase, out), _fig_error(phase, out),
            _fig_latency(phase, out), _fig_decay(phase, reference, out)]
    lines.append(f'{servo["commands"]} velocity commands over {duration:.2f} s, {servo["frames"]} feature '
                 f'frames; final state: {phase.final_state or "not recorded"}.')
    if servo['error_initial_px'] is not None:
        lines.append(f'Image error norm, {which}: {servo["error_initial_px"]:.2f} px -> '
                     f'{servo["error_final_px"]:.3f} px.')
    if stamp_lat is not None:
        lines.append(f'Command latency, {STAMP_LATENCY_LABEL} (stamps placed on the recorder\'s clock: '
                     f'{phase.stamp_clock}): median {stamp_lat["median"]:.1f} ms, p99 {stamp_lat["p99"]:.1f} ms.')
    if frame_lat is not None:
        lines.append(f'Command latency, {FRAME_LATENCY_LABEL}: median {frame_lat["median"]:.1f} ms, '
                     f'p99 {frame_lat["p99"]:.1f} ms.')
    lines.append(f'Goal positions: {phase.goal_source}.')
    lines.extend(_loop_lines(figures))
    if reference:
        lines.append(f'\nSynchronous study on task `{reference.get("task")}` ({reference.get("method")}, one process, '
                     f'no latency, noise-free): {reference.get("iterations")} frames, error stack up to '
                     f'{reference.get("deviation_px", float("nan")):.1f} px from the straight line.')
    titles = {'fig2_features.png': 'Fig. 2: feature trajectories', 'fig4_joints.png': 'Fig. 4: joints',
              'fig5_error.png': 'Fig. 5: image error', 'latency.png': 'command latency histograms',
              'decay.png': 'error-norm decay beside the synchronous study'}
    lines.extend(f'\n![{titles[f]}]({f})' for f in figs if f)


def _coverage(summary, calibrate: bool) -> dict:
    """Per part of the analysis: 'done', 'skipped' or why it could not be done."""
    acq, cal = summary.get('acquisition') or {}, summary.get('calibration') or {}
    return {'acquisition': acq.get('error') or acq.get('incomplete') or 'done',
            'calibration': ('skipped' if not calibrate else cal.get('error') or
                            ('done' if cal else 'not possible without the acquisition')),
            'servo': summary.get('servo_error') or 'done'}


def analyze(path, out=None, model_path=None, calibrate=True, seed=0, log=print, q_goal=None, tolerance_px=None,
            reference=None) -> dict:
    """Do the analysis; returns the summary (also written to ``out/summary.json``).

    ``q_goal``: the goal configuration for the overshoot (see
    :func:`projective_servo.bag.servoing.goal_configuration`); ``tolerance_px``: the servo's, for the
    settling time; ``reference``: the synchronous study's run on the same task (a dict as
    ``sim_bridge.study.synchronous_reference`` returns, or the path of its JSON), plotted beside the run.

    A damaged or partial bag is analysed as far as it is readable: the report and ``summary.json``
    (``bag_state``, ``coverage``) say what is missing and what could and could not be done.

    Raises
    ------
    BagError
        Not a bag, an empty bag, a bag with neither an acquisition nor a servo phase.
    InputError
        ``out`` cannot be a folder (an existing file, no permission).
    """
    from ..bag.extract import load_run

    t_start = time.monotonic()
    bag, run_dir = resolve_run(Path(path))
    out = output_folder(Path(out) if out else (run_dir or Path(bag).parent) / 'report', '--out')
    run = load_run(bag)
    summary: dict = {'bag': str(run.path), 'skipped_topics': run.skipped}
    lines = ['# Run analysis\n', f'Bag: `{run.path}`  ']
    for topic, why in run.skipped.items():
        lines.append(f'- skipped topic `{topic}`: {why}')
        log(f'analyze: skipped topic {topic}: {why}')
    caveat = _bag_section(run, summary, lines, log)
    recorded = _recorded_model(run, run_dir, model_path, summary)
    obs = _acquisition_section(run, recorded, out, summary, lines, log, caveat)
    if calibrate and obs is not None:
        _calibration_section(obs, recorded, seed, out, summary, lines, log, caveat)
    if reference is not None and not isinstance(reference, dict):
        reference = _read_reference(Path(reference))
    _servo_section(run, out, summary, lines, log, caveat, q_goal, tolerance_px, reference)
    if obs is None and summary['servo'] is None:
        raise BagError(f'{run.path}: nothing to analyse: acquisition: {summary["acquisition"]["error"]}; '
                       f'servoing: {summary["servo_error"]}')
    summary['coverage'] = _coverage(summary, calibrate)
    if caveat:
        lines.append('\n## What this analysis covers\n')
        lines.extend(f'- {part}: {what}' for part, what in summary['coverage'].items())
    summary['figures'] = sorted(p.name for p in out.glob('*.png'))
    summary['report'] = str(out / 'report.md')
    summary['analysis_seconds'] = time.monotonic() - t_start
    (out / 'report.md').write_text('\n'.join(lines) + '\n')
    (out / 'summary.json').write_text(json.dumps(summary, indent=2, default=float))
    return summary


def _read_reference(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f'--reference {path}: cannot read it as JSON: {exc}') from None
    if not isinstance(data, dict) or not isinstance(data.get('error_norm_px'), list):
        raise InputError(f'--reference {path}: expected an object with error_norm_px (a list of |e| per frame)')
    return data


def run(args) -> int:
    if args.out is not None:
        output_folder(args.out, '--out')  # before reading the bag
    reference = _read_reference(args.reference) if getattr(args, 'reference', None) else None
    summary = analyze(args.path, args.out, args.model, calibrate=not args.no_calibrate, seed=args.seed,
                      q_goal=getattr(args, 'q_goal', None), tolerance_px=getattr(args, 'tolerance_px', None),
                      reference=reference)
    print(f'analyze: {summary["report"]} ({summary["analysis_seconds"]:.1f} s)')
    partial = summary['bag_state']['state'] != 'finished'
    return 1 if partial or 'error' in (summary.get('calibration') or {}) else 0
