"""Offline analysis time of a demo-sized bag (issue 7 target: <= 30 s).

A run is simulated without ROS (sim_bridge/testing/run_bag.py: the simulator's world with ideal features,
the paper's acquisition protocol, a closed-loop servoing) and recorded with two 768 x 576 rgb8
image streams at the camera rate (synthetic frames from bench_recorder), so that the bag has the
size and the chunk layout of an image-mode demo. Then ``projective-servo analyze`` runs on it:
reading, extraction, the calibration re-run, figures. Writes the 'analyze' section of BENCHMARKS.md.

    python benchmarks/bench_analyze.py [--hold 30] [--move 45] [--servo 300]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.bench_recorder import synthetic_frames
from benchmarks.report import write_section
from projective_servo.bag import bag_info
from projective_servo.commands.analyze import analyze
from sim_bridge.testing.run_bag import write_run_bag


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--hold', type=int, default=30, help='frames standing at each acquisition pose')
    ap.add_argument('--move', type=int, default=45, help='frames per trial motion')
    ap.add_argument('--servo', type=int, default=300, help='servo frames at most')
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    images = (synthetic_frames(30, rng), synthetic_frames(30, rng, shift=-40))
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / 'bag'
        t0 = time.monotonic()
        rec = write_run_bag(bag, np.random.default_rng(1), hold_frames=args.hold, move_frames=args.move,
                            servo_frames=args.servo, images=images)
        t_write = time.monotonic() - t0
        info = bag_info(bag)
        size = sum(f.stat().st_size for f in info.files)
        t0 = time.monotonic()
        summary = analyze(bag, Path(tmp) / 'report', log=lambda *_: None)
        t_analyze = time.monotonic() - t0
    cal = summary.get('calibration', {})
    body = f"""A simulated run (paper protocol, {rec.observations.n_views} views, {args.hold} frames per pose, servoing
{rec.commands} frames) recorded with two 768 x 576 rgb8 image streams: {info.message_count} messages,
{info.duration_s:.0f} s of bag time, {size / 1e9:.2f} GB on disk ({info.chunk_count} zstd chunks); written in {t_write:.0f} s.

| step | seconds |
|---|---|
| `projective-servo analyze` total | **{t_analyze:.1f}** |
| of which the calibration re-run | {cal.get('seconds', float('nan')):.1f} |

Re-run calibration RMS {cal.get('rms_px', float('nan')):.3f} px; agreement with the recorded model
{cal.get('prediction_gap_px', float('nan')):.4f} px. Target: <= 30 s. {'Met' if t_analyze <= 30 else 'NOT met'}.
"""
    print(body)
    write_section('analyze', 'Offline analysis of a demo-sized bag (issue 7)', body)
    return 0


if __name__ == '__main__':
    sys.exit(main())
