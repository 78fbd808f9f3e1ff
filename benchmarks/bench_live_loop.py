"""The servo on the live node graph: overshoot, path deviation, growths, convergence (issue 11 targets).

Each run is a whole ``projective-servo demo --no-analyze`` (sim_node with rendered images, tracker,
calibrator, servo, recorder as separate processes, driven through their services) in a fresh run
folder on a ROS domain of its own (:class:`projective_servo.testing.DomainLease`). The demo reads its
bag back and writes the figures of :mod:`projective_servo.loop_quality` (``doc/live_loop.md``) into
``demo.json``: overshoot against the taught goal configuration, the error stack's deviation from
the straight line and past zero, growths of |e|, settling time, and the latency by stage.

Rows (``--rows``, comma separated), each with the latency compensation on and off
(``--servo-param latency_compensation=false``) beside each other:

* ``default``: the default demo task at real time;
* ``latency``: the same with ``--image-latency 0.1`` (images of time t published at t + 0.1 s);
* ``loaded``: two CPU-bound background processes while the demo runs with ``--shipped-params``
  (the nodes get only the shipped config/<node>.yaml, the robot profile and what the README's
  real-ROS commands set: no demo override of the servo's input timeout).

The runs go round by round (one run of every row per round) until ``--runs`` rounds are done or
the next round would end after ``--until`` (UTC, HH:MM); the section is rewritten after each round.
The synchronous reference is the study's loop (:func:`sim_bridge.study.synchronous.synchronous_reference`:
one process, no latency, noise-free) on the same task and gain.

Usage: python benchmarks/bench_live_loop.py [--runs 5] [--rows default,latency,loaded] [--until 06:22]
Writes the 'live_loop' section of BENCHMARKS.md (``--no-write``: print only).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from benchmarks.report import write_section

REPO = Path(__file__).resolve().parent.parent
ROWS = {
    'default': [],
    'latency': ['--image-latency', '0.1'],
    'loaded': ['--shipped-params'],
}
COMPENSATION_OFF = ['--servo-param', 'latency_compensation=false']
BUSY = 2
#: (overshoot limit, row) of the issue's targets; deviation within DEVIATION_FACTOR x the synchronous one
OVERSHOOT_LIMIT = {'default': 0.05, 'latency': 0.10, 'loaded': None}
DEVIATION_FACTOR = 1.5


def run_demo(out: Path, extra: list, timeout: float = 900.0) -> dict:
    """One demo run into ``out``: its demo.json plus ``returncode`` and ``wall_s``."""
    from projective_servo.testing import DomainLease, ros_environment
    with DomainLease() as domain:
        env = dict(os.environ, **ros_environment(domain, out / 'ros_log'))
        cmd = [sys.executable, '-m', 'projective_servo.cli', 'demo', '--out', str(out), '--no-analyze', *extra]
        t0 = time.monotonic()
        # its own session: on a timeout the demo and the nodes it started are stopped as one group
        proc = subprocess.Popen(cmd, env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                start_new_session=True)
        try:
            log, _ = proc.communicate(timeout=timeout)
            code = proc.returncode
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                log, _ = proc.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                log, _ = proc.communicate()
            log, code = f'{log}\ntimed out after {timeout:.0f} s', -1
        wall = time.monotonic() - t0
    out.mkdir(parents=True, exist_ok=True)
    (out / 'bench.log').write_text(log)
    summary = json.loads((out / 'demo.json').read_text()) if (out / 'demo.json').exists() else {}
    summary.update(returncode=code, wall_s=wall)
    return summary


def figures(summary: dict) -> dict:
    """The row entries of one run from its demo.json."""
    loop = summary.get('loop') or {}
    stages = summary.get('latency_by_stage_ms') or {}
    return {'converged': str(summary.get('servo_state', '')).lower() == 'converged',
            'max_overshoot': loop.get('max_overshoot'), 'deviation_px': loop.get('deviation_px'),
            'past_zero_px': loop.get('past_zero_px'), 'growths': loop.get('growths'),
            'settling_s': loop.get('settling_s'), 'servo_s': summary.get('servo_seconds'),
            'iterations': summary.get('iterations'), 'wall_s': summary.get('wall_s'),
            **{f'{k}_ms': (stages.get(k) or {}).get('median') for k in ('image_left', 'features', 'command')},
            'state': summary.get('servo_state') or f'no result (exit {summary.get("returncode")})'}


def busy_processes(n: int = BUSY) -> list:
    return [subprocess.Popen([sys.executable, '-c', 'while True: pass']) for _ in range(n)]


def _med(values):
    v = [x for x in values if x is not None and np.isfinite(x)]
    return float(np.median(v)) if v else float('nan')


def _fmt(x, spec):
    return '-' if not np.isfinite(x) else format(x, spec)


def _verdict(row: str, runs: list, sync_dev: float) -> str:
    """Which of the issue's targets the row misses (worst run, not the median), or 'met'."""
    missed = []
    if not all(r['converged'] for r in runs):
        missed.append(f'{sum(not r["converged"] for r in runs)} of {len(runs)} did not converge')
    limit = OVERSHOOT_LIMIT[row]
    over = [r['max_overshoot'] for r in runs if r['max_overshoot'] is not None]
    if limit is not None and over and max(over) > limit:
        missed.append(f'overshoot {100 * max(over):.0f} % > {100 * limit:.0f} %')
    devs = [r['deviation_px'] for r in runs if r['deviation_px'] is not None]
    if row != 'loaded' and devs and np.isfinite(sync_dev) and max(devs) > DEVIATION_FACTOR * sync_dev:
        missed.append(f'deviation {max(devs):.0f} px > {DEVIATION_FACTOR:g} x {sync_dev:.0f} px')
    grown = [r['growths'] for r in runs if r['growths'] is not None]
    if row != 'loaded' and grown and max(grown) > 0:
        missed.append(f'{max(grown)} growths of |e|')
    return 'met' if not missed else 'missed: ' + '; '.join(missed)


def table(results: dict, sync: dict) -> str:
    lines = ['| row | compensation | runs | converged | max overshoot (% of travel) | deviation (px) '
             '| past zero (px) | growths | settling (s) | servo (s) | image / features / command latency (ms) '
             '| targets |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|']
    for (row, comp), runs in results.items():
        if not runs:
            continue
        ok = sum(r['converged'] for r in runs)
        med = {k: _med([r[k] for r in runs]) for k in runs[0] if k not in ('converged', 'state')}
        over = [r['max_overshoot'] for r in runs if r['max_overshoot'] is not None]
        lines.append(
            f'| {row} | {comp} | {len(runs)} | {ok}/{len(runs)} '
            f'| {_fmt(100 * med["max_overshoot"], ".1f")} (max {_fmt(100 * max(over) if over else np.nan, ".1f")}) '
            f'| {_fmt(med["deviation_px"], ".0f")} | {_fmt(med["past_zero_px"], ".0f")} '
            f'| {_fmt(med["growths"], ".0f")} | {_fmt(med["settling_s"], ".2f")} | {_fmt(med["servo_s"], ".1f")} '
            f'| {_fmt(med["image_left_ms"], ".0f")} / {_fmt(med["features_ms"], ".0f")} / '
            f'{_fmt(med["command_ms"], ".0f")} | {_verdict(row, runs, sync["deviation_px"])} |')
    return '\n'.join(lines)


def body(results: dict, sync: dict, task: str, loads: list, failures: list, parallel: bool = False) -> str:
    rounds = max((len(r) for r in results.values()), default=0)
    text = (f'Task `{task}` of the PUMA scene, rendered images at real time (`projective-servo demo`, every node '
            f'its own process), {rounds} run(s) per row as the time allowed (the issue asks for 5), medians over '
            f'the runs (the overshoot also its largest). Figures as defined in `doc/live_loop.md`, from each run\'s '
            f'bag (`demo.json`); overshoot against the taught goal configuration. Row `loaded`: {BUSY} CPU-bound '
            f'background processes, the nodes with the shipped parameter files only (`demo --shipped-params`). '
            f'Latencies: medians from the image stamp to the recorder\'s receipt of the left image, the features '
            f'and the command.\n\n'
            f'Synchronous reference (the study\'s loop, {sync["method"]}, one process, no latency, noise-free, '
            f'gain {sync["gain"]:g}/s, {sync["markers"]} markers): {sync["iterations"]} frames, error stack up to '
            f'{sync["deviation_px"]:.1f} px from the straight line, {sync["past_zero_px"]:.1f} px past zero.\n\n'
            + table(results, sync)
            + '\n\nTargets (issue 11): largest joint overshoot <= 5 % of its travel (10 % with 0.1 s image latency); '
            f'deviation within {DEVIATION_FACTOR:g}x the synchronous one; no growth of |e| by more than 5 % after '
            'the first 5 frames; every run converges (the loaded row: convergence only). The `targets` column '
            'judges the worst run of the row; a target missed is a finding, not tuned away.\n\n'
            f'Machine load (1, 5, 15-min load averages as uptime gives them): {"; ".join(loads)}.')
    if parallel:
        text += ('\n\nRun concurrently (`--parallel`): in each round the runs of rows `default` and `latency` '
                 '(compensation on and off) at the same time, then the two `loaded` runs at the same time with '
                 'the background processes: every run of a round shared the machine with the others of its wave.')
    if failures:
        text += '\n\nRuns that did not converge: ' + '; '.join(failures) + '.'
    return text


def _load() -> str:
    return ', '.join(f'{x:.1f}' for x in os.getloadavg())


def _utc_epoch(hh: int, mm: int) -> float:
    import calendar
    now = time.gmtime()
    return float(calendar.timegm((now.tm_year, now.tm_mon, now.tm_mday, hh, mm, 0)))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--runs', type=int, default=5, help='rounds (runs per row) at most')
    parser.add_argument('--rows', default='default,latency,loaded')
    parser.add_argument('--compensation', default='on,off', help='on, off or on,off')
    parser.add_argument('--until', default=None, help='UTC HH:MM: no round is started that would end after it')
    parser.add_argument('--task', default='bent_paper')
    parser.add_argument('--keep', type=Path, default=None, help='keep the run folders here')
    parser.add_argument('--parallel', action='store_true',
                        help='run the rows without background load at the same time, then the loaded row\'s '
                             'runs at the same time (on a busy machine: so that a round ends in time)')
    parser.add_argument('--no-write', action='store_true')
    args = parser.parse_args()
    rows = [r for r in args.rows.split(',') if r]
    unknown = set(rows) - set(ROWS)
    if unknown:
        parser.error(f'unknown rows {sorted(unknown)}; known: {sorted(ROWS)}')
    comps = [c for c in args.compensation.split(',') if c]
    if not comps or set(comps) - {'on', 'off'}:
        parser.error('--compensation: on, off or on,off')
    deadline = _utc_epoch(*map(int, args.until.split(':'))) if args.until else float('inf')
    base = args.keep or Path(tempfile.mkdtemp(prefix='bench_live_loop-'))
    from sim_bridge.study.synchronous import synchronous_reference
    sync = synchronous_reference(None, args.task)
    loads = [f'before {_load()}']
    results = {(row, comp): [] for row in rows for comp in comps}
    failures, longest = [], 0.0
    # waves: the rows without background load together (--parallel), then the loaded row's runs
    plain = [key for key in results if key[0] != 'loaded']
    loaded = [key for key in results if key[0] == 'loaded']
    waves = ([plain] if plain else []) + ([loaded] if loaded else []) if args.parallel else [[key] for key in results]
    text = ''
    for k in range(args.runs):
        if k and time.time() + longest * len(waves) > deadline:
            print(f'bench_live_loop: round {k + 1} would end after {args.until} UTC: stopping', flush=True)
            break
        for wave in waves:
            timeout = min(900.0, deadline - time.time())
            if timeout < 60:
                print(f'bench_live_loop: no time left for {wave} in round {k + 1}', flush=True)
                continue
            busy = busy_processes() if wave[0][0] == 'loaded' else []
            t0 = time.monotonic()
            try:
                with ThreadPoolExecutor(len(wave)) as pool:
                    summaries = list(pool.map(
                        lambda key, k=k, timeout=timeout: run_demo(base / f'{key[0]}-{key[1]}-{k}',
                                             ['--task', args.task, *ROWS[key[0]],
                                              *([] if key[1] == 'on' else COMPENSATION_OFF)], timeout), wave))
            finally:
                for p in busy:
                    p.kill()
                    p.wait()
            longest = max(longest, time.monotonic() - t0)
            for (row, comp), summary in zip(wave, summaries):
                fig = figures(summary)
                if not fig['converged']:
                    failures.append(f'{row}/{comp} run {k + 1}: {fig["state"]}')
                print(f'{row} compensation={comp} run {k + 1}: {json.dumps(fig)}', flush=True)
                results[(row, comp)].append(fig)
        text = body(results, sync, args.task, loads + [f'after round {k + 1} {_load()}'], failures,
                    args.parallel)
        if not args.no_write:
            write_section('live_loop', 'The servo on the live graph (issue 11)', text)
    print(text)


if __name__ == '__main__':
    main()
