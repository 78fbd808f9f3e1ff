"""The study's summary tables, findings, figures, ``report.md`` and ``results.json`` (see :mod:`sim_bridge.study`)."""
from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .core import FRAME_PERIOD, PAPER_ERRORS_DEG, PAPER_ITERATIONS, StudySettings, noise_floor_ratio
from .diagnosis import LOCAL_MINIMUM_RATIO
from .tasks import LIMIT_MARGIN, task_criteria

__all__ = ['BULKY_TRACES', 'dq20_rows', 'dq20_table', 'failure_rows', 'failure_table', 'findings', 'markdown_table',
           'plot_decay', 'plot_error_bound', 'plot_joints', 'plot_success', 'ratio_max', 'success_rows',
           'success_table', 'summarize', 'write_report']


def summarize(results) -> list[dict]:
    """Per (scene, noise, method, sigma, markers): medians over seeds and tasks, in the order first seen."""
    groups: dict = {}
    for r in results:
        groups.setdefault((r.scene, r.noise, r.method, r.sigma, r.markers), []).append(r)
    rows = []
    for (scene, noise, method, sigma, markers), rs in groups.items():
        err = np.array([r.joint_error_deg for r in rs], dtype=float)
        bound = np.array([r.bound_deg for r in rs], dtype=float)
        conv = [r.iterations for r in rs if r.converged]
        model_err = [r.info['model_error_px'] for r in rs if 'model_error_px' in r.info]
        with np.errstate(divide='ignore', invalid='ignore'):
            ratio = err / bound
        rows.append({'method': method, 'sigma': sigma, 'markers': markers, 'runs': len(rs),
                     'success_rate': float(np.mean([r.success for r in rs])),
                     'converged_rate': float(np.mean([r.converged for r in rs])),
                     'iterations': float(np.median(conv)) if conv else float('nan'),
                     'exploration_frames': int(np.median([r.exploration_frames for r in rs])),
                     'joint_error_deg': np.median(err, axis=0).tolist(),
                     'bound_deg': np.median(bound, axis=0).tolist(),
                     'ratio_max': float(np.median([ratio_max(r) for r in rs])),
                     'ratio_median': float(np.nanmedian(ratio)) if np.isfinite(ratio).any() else float('nan'),
                     'model_error_px': float(np.median(model_err)) if model_err else float('nan'),
                     'image_path_deviation_px': float(np.nanmedian([r.image_path_deviation_px for r in rs]))
                     if any(np.isfinite(r.image_path_deviation_px) for r in rs) else float('nan'),
                     'states': {st: sum(r.state == st for r in rs) for st in sorted({r.state for r in rs})},
                     'task': rs[0].task, 'scene': scene, 'noise': noise})
    return rows


def _fmt(values, digits=2):
    return ', '.join(f'{v:.{digits}f}' for v in values)


def _beside_the_paper(rows, line, paper_line) -> list[str]:
    """Table lines per sigma, largest first: ``paper_line(sigma, figures)`` where the paper gives its final
    errors, then ``line(row)`` for each row of that sigma."""
    lines = []
    for sigma in sorted({r['sigma'] for r in rows}, reverse=True):
        if sigma in PAPER_ERRORS_DEG:
            lines.append(paper_line(sigma, _fmt(PAPER_ERRORS_DEG[sigma])))
        lines.extend(line(r) for r in rows if r['sigma'] == sigma)
    return lines


def markdown_table(rows, settings: StudySettings | None = None) -> str:
    """The comparison table (markdown), with the paper's figures per noise level."""
    settings = settings or StudySettings()
    g = settings.gain * FRAME_PERIOD
    floor = noise_floor_ratio(settings.goal_frames, g)
    head = ('| method | sigma (px) | markers | success | iterations (median) | final joint error, median (deg) '
            '| per-frame CR bound (deg) | error/bound (median per joint; median of max) | model error on path (px) '
            '| image path deviation (px) |\n'
            '|---|---|---|---|---|---|---|---|---|---|\n')
    def line(r):
        it = f'{r["iterations"]:.0f}' if np.isfinite(r['iterations']) else '-'
        if r['exploration_frames']:
            it += f' (+{r["exploration_frames"]} exploring)'
        model = f'{r["model_error_px"]:.2f}' if np.isfinite(r['model_error_px']) else '-'
        dev = r['image_path_deviation_px']
        dev = f'{dev:.1f}' if np.isfinite(dev) else '-'
        return (f'| {r["method"]} | {r["sigma"]:g} | {r["markers"]} | {100 * r["success_rate"]:.0f}% ({r["runs"]}) | '
                f'{it} | {_fmt(r["joint_error_deg"], 3)} | {_fmt(r["bound_deg"])} | '
                f'{r["ratio_median"]:.2f}; {r["ratio_max"]:.2f} | {model} | {dev} |')
    lines = _beside_the_paper(rows, line, lambda sigma, paper: f'| paper (Ruf & Horaud 1999) | {sigma:g} | 3 | - | '
                                                               f'{PAPER_ITERATIONS} | {paper} | - | - | - | - |')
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


def _save_figure(plt, fig, path, title: str = '') -> Path:
    """Title, lay out, write (PNG, 90 dpi) and close a report figure; its path."""
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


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
    return _save_figure(plt, fig, path, title)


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
    return _save_figure(plt, fig, path, title)


# -- tables over scenes and task families -------------------------------------------------------

#: Per-frame traces results.json keeps for the ``named`` tasks only (the figures' cases): the error stacks
#: and joint paths of hundreds of random runs would make it hundreds of megabytes.
BULKY_TRACES = ('components_px', 'q_path_deg')


def ratio_max(r) -> float:
    """The largest |joint error| / bound of a run (inf when it has none: a failed run)."""
    with np.errstate(divide='ignore', invalid='ignore'):
        ratio = r.ratio
    ratio = ratio[np.isfinite(ratio)]
    return float(ratio.max()) if len(ratio) else float('inf')


def success_rows(results, by=('scene', 'task_family')) -> list[dict]:
    """Per (``by`` attributes..., noise, method, sigma): runs, success and converged rates, median iterations,
    the median and 90th percentile of max error/bound, and the final states."""
    groups: dict = {}
    for r in results:
        groups.setdefault(tuple(getattr(r, k) for k in by) + (r.noise, r.method, r.sigma), []).append(r)
    rows = []
    for key, rs in groups.items():
        ratios = np.array([ratio_max(r) for r in rs])
        conv = [r.iterations for r in rs if r.converged]
        rows.append({**dict(zip(by, key)), 'noise': key[-3], 'method': key[-2], 'sigma': key[-1], 'runs': len(rs),
                     'success_rate': float(np.mean([r.success for r in rs])),
                     'converged_rate': float(np.mean([r.converged for r in rs])),
                     'iterations': float(np.median(conv)) if conv else float('nan'),
                     'ratio_max_median': float(np.median(ratios)), 'ratio_max_p90': float(np.quantile(ratios, 0.9)),
                     'states': {st: sum(r.state == st for r in rs) for st in sorted({r.state for r in rs})}})
    return rows


def success_table(rows, by=('scene', 'task_family')) -> str:
    """:func:`success_rows` as markdown."""
    head = ('| ' + ' | '.join(b.replace('_', ' ') for b in by) + ' | noise | method | sigma (px) | runs | success '
            '| converged | iterations (median) | max error/bound (median; 90 %) | final states |\n'
            '|' + '---|' * (len(by) + 9) + '\n')
    lines = []
    for r in rows:
        it = f'{r["iterations"]:.0f}' if np.isfinite(r['iterations']) else '-'
        states = ', '.join(f'{k} {v}' for k, v in r['states'].items())
        lines.append('| ' + ' | '.join(str(r[b]) for b in by) + f' | {r["noise"]} | {r["method"]} | {r["sigma"]:g} | '
                     f'{r["runs"]} | {100 * r["success_rate"]:.1f}% | {100 * r["converged_rate"]:.1f}% | {it} | '
                     f'{r["ratio_max_median"]:.2f}; {r["ratio_max_p90"]:.2f} | {states} |')
    return head + '\n'.join(lines) + '\n'


def _failure_kind(r) -> str:
    """'limit' (halted at a joint limit), 'minimum' (ended at a local minimum of the image error), or the state."""
    if r.state == 'halted_joint_limit':
        return 'limit'
    lm = r.info.get('local_minimum') or {}
    if lm.get('gradient_ratio', float('inf')) < LOCAL_MINIMUM_RATIO:
        return 'minimum'
    return r.state


#: What :func:`failure_table` counts, in words.
FAILURE_NOTE = (
    f'Joint-limit halts: the servo stopped at a joint limit; their straight path column is how close the task\'s '
    f'straight joint path start -> goal comes to a limit (the task generator keeps it >= {100 * LIMIT_MARGIN:g} % of '
    f'the range), their servo path column how close the servo\'s own joint path came (a limit halt is within the '
    f'servo\'s halt margin of a limit): a halt on a task whose straight path stays far inside is the law\'s curved '
    f'joint path, not the task. Local minima: runs ending away from the goal where |J^T e| / (|J| |e|) < '
    f'{LOCAL_MINIMUM_RATIO:g} (true image Jacobian of the servo\'s markers, noise-free error against the goal\'s '
    f'images): a stationary point of the image error that is not the goal, where any Jacobian-based law stops; the '
    f'marker farthest from its goal image there is counted per marker id.')


def failure_rows(results, by=('scene',)) -> list[dict]:
    """Per (``by`` attributes..., noise, method, sigma) with failures: the failed runs by kind
    (:mod:`sim_bridge.study.diagnosis`): joint-limit halts with the median limit distance of the task's
    straight path and of the servo's path (fractions of the joint's range) and the joints; local minima
    with their median RMS image error and the marker farthest from its goal image; the other states."""
    groups: dict = {}
    for r in results:
        groups.setdefault(tuple(getattr(r, k) for k in by) + (r.noise, r.method, r.sigma), []).append(r)
    rows = []
    for key, rs in groups.items():
        failed = [r for r in rs if not r.success]
        if not failed:
            continue
        kinds: dict = {}
        for r in failed:
            kinds.setdefault(_failure_kind(r), []).append(r)
        limits, minima = kinds.pop('limit', []), kinds.pop('minimum', [])
        margins = [r.info.get('limit_margin', {}) for r in limits]
        worst = [lm['markers'][int(np.argmax(np.nan_to_num(np.array(lm['marker_errors_px'], float), nan=-1.0)))]
                 for lm in (r.info['local_minimum'] for r in minima)]
        rows.append({**dict(zip(by, key)), 'noise': key[-3], 'method': key[-2], 'sigma': key[-1], 'runs': len(rs),
                     'failures': len(failed), 'limit_halts': len(limits),
                     'straight_margin': float(np.median([m['straight'] for m in margins])) if margins else None,
                     'path_margin': float(np.median([m['path'] for m in margins])) if margins else None,
                     'limit_joints': {j: sum(m['path_joint'] == j for m in margins)
                                      for j in sorted({m['path_joint'] for m in margins})},
                     'local_minima': len(minima),
                     'minimum_error_px': float(np.nanmedian([r.info['local_minimum']['error_px'] for r in minima]))
                     if minima else None,
                     'worst_markers': {m: worst.count(m) for m in sorted(set(worst))},
                     'other': {k: len(v) for k, v in sorted(kinds.items())}})
    return rows


def failure_table(rows, by=('scene',)) -> str:
    """:func:`failure_rows` as markdown."""
    def counts(d, what):
        return ', '.join(f'{what} {k}: {v}' for k, v in d.items()) or '-'
    head = ('| ' + ' | '.join(b.replace('_', ' ') for b in by) + ' | noise | method | runs | failed | joint-limit '
            'halts | their straight path, closest to a limit (median, % of range) | their servo path, closest '
            '(median, % of range) | joints | local minima | their RMS image error (median, px) | marker farthest '
            'from its goal | other |\n|' + '---|' * (len(by) + 12) + '\n')
    lines = []
    for r in rows:
        pct = [('-' if r[k] is None else f'{100 * r[k]:.1f}') for k in ('straight_margin', 'path_margin')]
        err = '-' if r['minimum_error_px'] is None else f'{r["minimum_error_px"]:.1f}'
        other = ', '.join(f'{k} {v}' for k, v in r['other'].items()) or '-'
        lines.append('| ' + ' | '.join(str(r[b]) for b in by) + f' | {r["noise"]} | {r["method"]} | {r["runs"]} | '
                     f'{r["failures"]} | {r["limit_halts"]} | {pct[0]} | {pct[1]} | '
                     f'{counts(r["limit_joints"], "joint")} | {r["local_minima"]} | {err} | '
                     f'{counts(r["worst_markers"], "marker")} | {other} |')
    return head + '\n'.join(lines) + '\n'


def dq20_rows(results) -> list[dict]:
    """Per (scene, task, method, sigma, markers) of the ``acquisition``-noise runs: median |dq| per joint after
    exactly :data:`PAPER_ITERATIONS` iterations (deg), and the runs."""
    groups: dict = {}
    for r in results:
        if r.noise == 'acquisition' and r.dq20_deg:
            groups.setdefault((r.scene, r.task, r.method, r.sigma, r.markers), []).append(r)
    return [{'scene': k[0], 'task': k[1], 'method': k[2], 'sigma': k[3], 'markers': k[4], 'runs': len(rs),
             'dq20_deg': np.median(np.array([r.dq20_deg for r in rs], dtype=float), axis=0).tolist(),
             'success_rate': float(np.mean([r.success for r in rs]))} for k, rs in groups.items()]


def dq20_table(rows) -> str:
    """:func:`dq20_rows` beside the paper's final errors (its 20 iterations, 3 markers)."""
    head = ('| scene | task | method | sigma (px) | markers | runs | median |dq| after 20 iterations (deg) |\n'
            '|---|---|---|---|---|---|---|\n')
    lines = _beside_the_paper(
        rows, lambda r: (f'| {r["scene"]} | {r["task"]} | {r["method"]} | {r["sigma"]:g} | {r["markers"]} | '
                         f'{r["runs"]} | {_fmt(r["dq20_deg"], 4)} |'),
        lambda sigma, paper: f'| paper (Ruf & Horaud 1999) | its own | its own | {sigma:g} | 3 | 1 | {paper} |')
    return head + '\n'.join(lines) + '\n'


# -- figures over scenes --------------------------------------------------------------------------

def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def plot_success(results, path) -> Path:
    """Success rate per method (bars) and scene (groups), every task and noise level pooled."""
    plt = _pyplot()
    results = list(results)
    scenes = list(dict.fromkeys(r.scene for r in results))
    methods = list(dict.fromkeys(r.method for r in results))
    width = 0.8 / max(1, len(methods))
    fig, ax = plt.subplots(figsize=(1.6 + 1.8 * len(scenes), 3.4))
    for j, m in enumerate(methods):
        rates = [np.mean([r.success for r in results if r.scene == s and r.method == m] or [np.nan]) for s in scenes]
        ax.bar(np.arange(len(scenes)) + (j - (len(methods) - 1) / 2) * width, 100 * np.array(rates), width, label=m)
    ax.set_xticks(np.arange(len(scenes)), scenes, fontsize=8)
    ax.set_ylabel('success (%)')
    ax.set_ylim(0, 105)
    ax.legend(fontsize=7, loc='lower right')
    ax.grid(True, axis='y', alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot_error_bound(results, path, success_ratio: float) -> Path:
    """Distribution (box plots, log scale) of each run's max final error/bound, per scene and method."""
    plt = _pyplot()
    results = list(results)
    scenes = list(dict.fromkeys(r.scene for r in results))
    methods = list(dict.fromkeys(r.method for r in results))
    fig, axes = plt.subplots(1, len(scenes), figsize=(0.6 + 3.6 * len(scenes), 3.4), squeeze=False, sharey=True)
    for ax, s in zip(axes[0], scenes):
        data = [np.clip([ratio_max(r) for r in results if r.scene == s and r.method == m], 1e-3, 1e4)
                for m in methods]
        ax.boxplot(data, whis=(5, 95), showfliers=True, flierprops={'markersize': 2})
        ax.set_xticks(np.arange(1, len(methods) + 1), methods, rotation=35, ha='right', fontsize=7)
        ax.set_yscale('log')
        ax.axhline(success_ratio, color='r', ls='--', lw=1)
        ax.set_title(s, fontsize=9)
        ax.grid(True, axis='y', which='both', alpha=0.3)
    axes[0][0].set_ylabel('max |final error| / CR bound')
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


# -- the report -----------------------------------------------------------------------------------

def _calibration_lines(results) -> list[str]:
    seen, lines = set(), []
    for r in results:
        key = (r.scene, r.method, r.sigma, r.seed)
        if not r.method.startswith('projective-') or key in seen:
            continue
        seen.add(key)
        i = r.info
        figures = (f'{i.get("views", 0)} views, RMS {i.get("calibration_rms_px", float("nan")):.3f} px, '
                   f'{i.get("seconds", 0):.1f} s')
        if i.get('replaced_views_deg'):
            figures += '; views replaced (markers out of view): ' + ', '.join(
                f'{a} -> {b}' for a, b in i['replaced_views_deg'])
        if i.get('dropped_views_deg'):
            figures += f'; dropped views (too few markers seen) {i["dropped_views_deg"]}'
        if i.get('calibration_error'):
            figures += f'; FAILED: {i["calibration_error"]}'
        lines.append(f'- {r.scene}, {r.method}, sigma {r.sigma:g}, seed {r.seed}: {figures}')
    return lines


def _case_figures(results, out: Path, workers=None) -> tuple[list[str], list]:
    """Decay (Fig. 5) and joint (Fig. 4) plots of the first named task of each scene, first seed, per case: (the
    report's lines, the futures of the figures drawn on ``workers`` (a :class:`~sim_bridge.study.runner.Workers`;
    None = drawn here, before this returns))."""
    parts, futures = [], []
    first = {}
    for r in results:
        first.setdefault(r.scene, (r.task, r.noise))
    cases: dict = {}
    for r in results:
        if (r.task, r.noise) == first[r.scene]:
            cases.setdefault((r.scene, r.sigma, r.markers), []).append(r)
    for (scene, sigma, markers), rs in cases.items():
        seed = min(r.seed for r in rs)
        sel = [r for r in rs if r.seed == seed]
        tag = f'{scene}_sigma{sigma:g}_markers{markers}'
        title = f'{scene} {sel[0].task} ({sel[0].noise} noise), sigma = {sigma:g} px, {markers} markers, seed {seed}'
        for plot, path, what in ((plot_decay, out / f'decay_{tag}.png', title),
                                 (plot_joints, out / f'joints_{tag}.png', title + ': joint trajectories')):
            if workers is None:
                plot(sel, path, what)
            else:
                futures.append(workers.submit(plot, sel, path, what))
        parts.append(f'![decay {tag}](decay_{tag}.png)\n')
        parts.append(f'![joints {tag}](joints_{tag}.png)\n')
    return parts, futures


def write_report(results, out_dir, settings: StudySettings | None = None, command: str = '', workers=None) -> Path:
    """report.md (tables per scene and task family, figures) and results.json into ``out_dir``; ``workers`` (a
    :class:`~sim_bridge.study.runner.Workers`) draw the per-case figures meanwhile."""
    settings = settings or StudySettings()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = list(results)
    figure_lines, drawing = _case_figures(results, out, workers)
    rows = summarize(results)
    runs = [r.to_dict() if r.task_family == 'named' else
            {**r.to_dict(), **{k: [] for k in BULKY_TRACES}} for r in results]
    (out / 'results.json').write_text(json.dumps({'settings': asdict(settings), 'summary': rows, 'runs': runs},
                                                 indent=1))
    scenes = list(dict.fromkeys(r.scene for r in results))
    parts = [f'# Reproduction of Ruf & Horaud 1999, section 6: scenes {", ".join(scenes) or "-"}\n']
    if command:
        parts.append(f'Command: `{command}`\n')
    parts.append(_study_doc().split('\n\n', 1)[1].split('Everything is deterministic')[0].strip() + '\n')
    parts.append('## Success per scene and task family\n')
    parts.append(success_table(success_rows(results)))
    parts.append('## Success per task family, all scenes\n')
    parts.append(success_table(success_rows(results, by=('task_family',)), by=('task_family',)))
    failures = failure_rows(results, by=('scene', 'task_family'))
    if failures:
        parts.append('## Why runs failed\n')
        parts.append(failure_table(failures, by=('scene', 'task_family')))
        parts.append(FAILURE_NOTE + '\n')
    parts.append(f'Random tasks: {task_criteria()}.\n')
    if results:
        plot_success(results, out / 'success.png')
        plot_error_bound(results, out / 'error_bound.png', settings.success_ratio)
        parts.append(f'![success per method and scene](success.png)\n\n![max final error / bound per run; dashed: '
                     f'the success limit {settings.success_ratio:g}](error_bound.png)\n')
    dq = dq20_rows(results)
    if dq:
        parts.append('## Noise in the acquisition only: |dq| after 20 iterations\n')
        parts.append(dq20_table(dq))
    for scene in scenes:
        for noise in dict.fromkeys(r['noise'] for r in rows if r['scene'] == scene):
            mine = [r for r in rows if r['scene'] == scene and r['noise'] == noise]
            parts.append(f'## {scene}, {noise} noise: medians over seeds and tasks\n')
            parts.append(markdown_table(mine, settings))
            lines = findings(mine)
            if lines:
                parts.append('\n'.join(lines) + '\n')
    parts.append('## Image error decay (Fig. 5) and joint trajectories (Fig. 4)\n')
    parts.extend(figure_lines)
    for future in drawing:
        future.result()
    parts.append('## Calibrations\n')
    parts.extend(_calibration_lines(results))
    parts.append('')
    path = out / 'report.md'
    path.write_text('\n'.join(parts) + '\n')
    return path


def _study_doc() -> str:
    from . import __doc__ as doc
    return doc or ''
