"""The servo on the live node graph: overshoot, path deviation, growths, convergence (issue 11 targets).

Rows (``--rows``, comma separated), each with the latency compensation on and off
(``latency_compensation=false``) beside each other:

* ``default``: the default demo task at real time: a whole ``projective-servo demo --no-analyze``
  (sim_node with rendered images, tracker, calibrator, servo, recorder as separate processes, driven
  through their services) in a fresh run folder on a ROS domain of its own
  (:class:`projective_servo.testing.DomainLease`);
* ``latency``: the same with ``--image-latency 0.1`` (images of time t published at t + 0.1 s);
* ``loaded``: two CPU-bound background processes while the INSTALLED package runs
  (:mod:`benchmarks.installed_graph`: built with colcon into a workspace of its own, each installed
  executable started one by one with ``--ros-args --params-file $CFG/<node>.yaml`` and the robot
  profile as the README's real-ROS section starts them, acquisition, teaching and servoing through
  the services).

The figures of :mod:`projective_servo.loop_quality` (``doc/live_loop.md``) come from each run's bag:
overshoot against the taught goal configuration, the error stack's deviation from the straight line
and past zero, growths of |e|, settling time (the image figures on the error as measured,
``/servo/measured_error``, with the compensation on or off), and the latency by stage.

Runs are kept in ``--store`` (JSON) and merged: each invocation adds ``--runs`` runs of each of its
rows, and the section is rewritten from every stored run, so a long benchmark runs in parts (e.g. one
row per invocation). ``--servo-param NAME=VALUE`` (repeatable) sets a servo parameter for the runs of
this invocation; such runs form rows of their own (e.g. ``velocity_scale=0.3``). The runs go one after
the other (``--parallel``: the rows without background load at the same time, for a busy machine).
The synchronous reference is the study's loop (:func:`sim_bridge.study.synchronous.synchronous_reference`:
one process, no latency, noise-free) on the same task, gain and servo law.

Usage: python benchmarks/bench_live_loop.py [--runs 5] [--rows default,latency,loaded] [--store FILE]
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
    'loaded': None,               # the installed executables (benchmarks/installed_graph.py)
}
COMPENSATION_OFF = {'latency_compensation': 'false'}
STORE = REPO / 'runs' / 'bench_live_loop.json'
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
            'error_stack': loop.get('error_stack'),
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


def _label(row: str, variant: str) -> str:
    return row if not variant else f'{row} ({variant})'


def table(results: dict, sync: dict) -> str:
    lines = ['| row | compensation | runs | converged | max overshoot (% of travel) | deviation (px) '
             '| past zero (px) | growths | settling (s) | servo (s) | image / features / command latency (ms) '
             '| targets |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|']
    for (row, comp, variant), runs in results.items():
        if not runs:
            continue
        ok = sum(r['converged'] for r in runs)
        med = {k: _med([r[k] for r in runs]) for k in runs[0] if k not in ('converged', 'state', 'error_stack')}
        over = [r['max_overshoot'] for r in runs if r['max_overshoot'] is not None]
        lines.append(
            f'| {_label(row, variant)} | {comp} | {len(runs)} | {ok}/{len(runs)} '
            f'| {_fmt(100 * med["max_overshoot"], ".1f")} (max {_fmt(100 * max(over) if over else np.nan, ".1f")}) '
            f'| {_fmt(med["deviation_px"], ".0f")} | {_fmt(med["past_zero_px"], ".0f")} '
            f'| {_fmt(med["growths"], ".0f")} | {_fmt(med["settling_s"], ".2f")} | {_fmt(med["servo_s"], ".1f")} '
            f'| {_fmt(med["image_left_ms"], ".0f")} / {_fmt(med["features_ms"], ".0f")} / '
            f'{_fmt(med["command_ms"], ".0f")} | {_verdict(row, runs, sync["deviation_px"])} |')
    return '\n'.join(lines)


def body(results: dict, sync: dict, task: str, loads: list, failures: list, parallel: bool = False) -> str:
    text = (f'Task `{task}` of the PUMA scene, rendered images at real time, every node its own process; the '
            f'`runs` column says how many runs a row has (the issue asks for 5), medians over them (the overshoot '
            f'also its largest). Rows `default` and `latency`: `projective-servo demo` (`--image-latency 0.1` for '
            f'`latency`). Row `loaded`: {BUSY} CPU-bound background processes while the installed package runs '
            f'(colcon build into a workspace of its own; each installed executable started one by one with '
            f'`--ros-args --params-file $CFG/<node>.yaml`, the robot profile and `use_sim_time` as the README\'s '
            f'real-ROS section starts them; acquisition, teaching and servoing through the services). A row with '
            f'a servo parameter in brackets ran with it (`--servo-param`). Figures as defined in '
            f'`doc/live_loop.md`, from each run\'s bag; overshoot against the taught goal configuration; settling '
            f'on the simulated clock, servo = wall time from start to the end of the servoing. Latencies: medians '
            f'from the image stamp to the recorder\'s receipt of the left image, the features and the command.\n\n'
            f'Synchronous reference (the study\'s loop, {sync["method"]} with the servo\'s law `{sync.get("law")}`, '
            f'one process, no latency, noise-free, gain {sync["gain"]:g}/s, {sync["markers"]} markers): '
            f'{sync["iterations"]} frames, error stack up to {sync["deviation_px"]:.1f} px from the straight line, '
            f'{sync["past_zero_px"]:.1f} px past zero.\n\n'
            + table(results, sync)
            + '\n\nTargets (issue 11): largest joint overshoot <= 5 % of its travel (10 % with 0.1 s image latency); '
            f'deviation within {DEVIATION_FACTOR:g}x the synchronous one; no growth of |e| by more than 5 % after '
            'the first 5 frames; every run converges (the loaded row: convergence only). The `targets` column '
            'judges the worst run of the row; a target missed is a finding, not tuned away.\n\n'
            f'Machine load (1, 5, 15-min load averages as uptime gives them, per invocation): {"; ".join(loads)}.')
    stacks = sorted({str(r.get('error_stack')) for runs in results.values() for r in runs})
    text += (f'\n\nThe image figures (deviation, past zero, growths, settling) are taken on these error stacks: '
             f'{" and ".join(stacks)} (doc/live_loop.md: with the compensation on, the stack the law acts on is its '
             f'prediction for when the command acts, not what the cameras saw).')
    if parallel:
        text += ('\n\nSome runs ran concurrently (`--parallel`): the runs of rows `default` and `latency` of a '
                 'round at the same time.')
    if failures:
        text += '\n\nRuns that did not converge: ' + '; '.join(failures) + '.'
    return text


def _load() -> str:
    return ', '.join(f'{x:.1f}' for x in os.getloadavg())


def _utc_epoch(hh: int, mm: int) -> float:
    import calendar
    now = time.gmtime()
    return float(calendar.timegm((now.tm_year, now.tm_mon, now.tm_mday, hh, mm, 0)))


def _params(items) -> dict:
    out = {}
    for item in items:
        name, sep, value = item.partition('=')
        if not sep or not name:
            raise SystemExit(f'--servo-param {item!r}: expected NAME=VALUE')
        out[name.strip()] = value.strip()
    return out


def run_one(key, k: int, base: Path, args, params: dict, timeout: float) -> dict:
    """One run of row ``key = (row, compensation, variant)``: its demo.json-like summary."""
    row, comp, _ = key
    servo = {**params, **({} if comp == 'on' else COMPENSATION_OFF)}
    out = base / f'{row}-{comp}-{"-".join(f"{n}{v}" for n, v in params.items())}-{time.strftime("%H%M%S")}-{k}'
    if ROWS[row] is None:
        from benchmarks.installed_graph import build_install, run_installed
        if not getattr(args, 'prefix', None):              # built once per invocation, from this tree
            args.prefix = build_install(args.install)
        busy = busy_processes()
        try:
            return run_installed(args.prefix, out, args.task, servo, timeout)
        finally:
            for p in busy:
                p.kill()
                p.wait()
    extra = [item for n, v in servo.items() for item in ('--servo-param', f'{n}={v}')]
    return run_demo(out, ['--task', args.task, *ROWS[row], *extra], timeout)


def _stored(path: Path) -> dict:
    return json.loads(path.read_text()) if path.exists() else {'runs': [], 'loads': []}


def _results(store: dict) -> dict:
    """Stored runs grouped by (row, compensation, variant), rows in ROWS order, 'on' before 'off'."""
    order = list(ROWS)
    keys = sorted({(r['row'], r['comp'], r['variant']) for r in store['runs']},
                  key=lambda k: (order.index(k[0]), k[2], k[1] != 'on'))
    return {key: [r['fig'] for r in store['runs'] if (r['row'], r['comp'], r['variant']) == key] for key in keys}


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--runs', type=int, default=5, help='runs per row in this invocation')
    parser.add_argument('--rows', default='default,latency,loaded')
    parser.add_argument('--compensation', default='on,off', help='on, off or on,off')
    parser.add_argument('--servo-param', action='append', default=[], metavar='NAME=VALUE')
    parser.add_argument('--until', default=None, help='UTC HH:MM: no run is started that would end after it')
    parser.add_argument('--task', default='bent_paper')
    parser.add_argument('--store', type=Path, default=STORE, help='the runs so far (JSON), merged with these')
    parser.add_argument('--fresh', action='store_true', help='forget the stored runs first')
    parser.add_argument('--install', type=Path, default=REPO / 'runs' / 'bench_live_loop_ws',
                        help='colcon workspace of the loaded row (built from this tree once per invocation)')
    parser.add_argument('--keep', type=Path, default=None, help='keep the run folders here')
    parser.add_argument('--parallel', action='store_true', help='the rows without background load at once')
    parser.add_argument('--no-write', action='store_true')
    args = parser.parse_args()
    rows = [r for r in args.rows.split(',') if r]
    if set(rows) - set(ROWS):
        parser.error(f'unknown rows {sorted(set(rows) - set(ROWS))}; known: {sorted(ROWS)}')
    comps = [c for c in args.compensation.split(',') if c]
    if not comps or set(comps) - {'on', 'off'}:
        parser.error('--compensation: on, off or on,off')
    params = _params(args.servo_param)
    variant = ' '.join(f'{n}={v}' for n, v in params.items())
    deadline = _utc_epoch(*map(int, args.until.split(':'))) if args.until else float('inf')
    base = args.keep or Path(tempfile.mkdtemp(prefix='bench_live_loop-'))
    store = {'runs': [], 'loads': []} if args.fresh else _stored(args.store)
    from projective_servo.commands.demo import servo_law
    from sim_bridge.study.synchronous import synchronous_reference
    sync = synchronous_reference(None, args.task, law=servo_law(args.servo_param))
    if args.runs:                # --runs 0: rewrite the section from the stored runs only
        store['loads'].append(f'{time.strftime("%H:%M")} UTC {_load()}')
    keys = [(row, comp, variant) for row in rows for comp in comps]
    waves = ([[key for key in keys if key[0] != 'loaded']] + [[key] for key in keys if key[0] == 'loaded']
             if args.parallel else [[key] for key in keys])
    longest = 0.0
    for k in range(args.runs):
        for wave in [w for w in waves if w]:
            if time.time() + max(longest, 60.0) > deadline:
                print(f'bench_live_loop: no time left for {wave} in round {k + 1}', flush=True)
                continue
            t0 = time.monotonic()
            with ThreadPoolExecutor(len(wave)) as pool:
                summaries = list(pool.map(lambda key, k=k: run_one(key, k, base, args, params, 900.0), wave))
            longest = max(longest, time.monotonic() - t0)
            for key, summary in zip(wave, summaries):
                fig = figures(summary)
                print(f'{key} run {k + 1}: {json.dumps(fig)}', flush=True)
                store['runs'].append({'row': key[0], 'comp': key[1], 'variant': key[2], 'fig': fig,
                                      'utc': time.strftime('%H:%M')})
            args.store.parent.mkdir(parents=True, exist_ok=True)
            args.store.write_text(json.dumps(store, indent=1, default=float))
    if args.runs:
        store['loads'][-1] += f' -> {_load()}'
        args.store.write_text(json.dumps(store, indent=1, default=float))
    failures = [f'{_label(r["row"], r["variant"])}/{r["comp"]} at {r["utc"]} UTC: {r["fig"]["state"]}'
                for r in store['runs'] if not r['fig']['converged']]
    text = body(_results(store), sync, args.task, store['loads'], failures, args.parallel)
    if not args.no_write:
        write_section('live_loop', 'The servo on the live graph (issue 11)', text,
                      command='python benchmarks/bench_live_loop.py --runs 5 --rows <row> [--servo-param ...] '
                              '(one invocation per row, merged through --store)')
    print(text)


if __name__ == '__main__':
    main()
