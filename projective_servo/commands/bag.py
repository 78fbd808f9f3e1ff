"""Inspect or repair a recorded bag (rosbag2 directory in MCAP storage), without ROS.

``projective-servo bag info DIR`` checks every chunk and lists topics, types, counts, duration,
the bag's state (finished, recording, unfinished, partial, damaged) and any problem found (exit 1
unless finished); ``projective-servo bag repair DIR`` rebuilds the index, summary and metadata.yaml
of a recording that was killed or a file damaged in the middle, keeping every intact chunk (the
original file is kept as ``*.mcap.truncated`` / ``*.mcap.damaged`` unless ``--no-backup``). It
refuses a bag that is still being recorded.
"""
from __future__ import annotations

import json

HELP = 'inspect (info) or repair a recorded bag'
STATES = {'finished': 'finished', 'recording': 'RECORDING (still being written: do not repair it)',
          'unfinished': 'UNFINISHED (run: projective-servo bag repair)',
          'partial': 'PARTIAL (messages missing, see below; run: projective-servo bag repair)',
          'damaged': 'DAMAGED (unreadable chunks, see below; run: projective-servo bag repair)'}


def add_arguments(parser) -> None:
    sub = parser.add_subparsers(dest='bag_command', metavar='ACTION', required=True)
    info = sub.add_parser('info', help='topics, counts, duration and problems of a bag')
    info.add_argument('path', help='bag directory or .mcap file')
    info.add_argument('--json', action='store_true', help='print the figures as JSON')
    repair = sub.add_parser('repair', help='rebuild index, summary and metadata.yaml of a killed or damaged recording')
    repair.add_argument('path', help='bag directory or .mcap file')
    repair.add_argument('--no-backup', action='store_true',
                        help='delete the unfinished original instead of keeping it as *.mcap.truncated')
    repair.add_argument('--force-metadata', action='store_true',
                        help='rewrite metadata.yaml even if the bag looks finished')


def _info(args) -> int:
    from ..bag.reader import bag_info
    info = bag_info(args.path)
    if args.json:
        print(json.dumps({
            'path': str(info.path), 'files': [str(f) for f in info.files], 'complete': info.complete,
            'state': info.state, 'missing': info.missing,
            'messages': info.message_count, 'start_ns': info.start_ns, 'end_ns': info.end_ns,
            'duration_s': info.duration_s, 'chunks': info.chunk_count, 'compression': info.compression,
            'topics': {t.name: {'type': t.msgtype, 'messages': t.message_count} for t in info.topics.values()},
            'problems': info.problems}, indent=2))
        return 0 if info.state == 'finished' else 1
    print(f'Bag:          {info.path}')
    print(f'Files:        {", ".join(f.name for f in info.files)}')
    print(f'State:        {STATES[info.state]}')
    print(f'Messages:     {info.message_count}')
    print(f'Duration:     {info.duration_s:.3f} s')
    print(f'Chunks:       {info.chunk_count} ({info.compression or "uncompressed"})')
    width = max((len(t) for t in info.topics), default=10)
    print('Topics:')
    for t in sorted(info.topics.values(), key=lambda t: t.name):
        lost = f'  ({info.missing[t.name]} unreadable)' if t.name in info.missing else ''
        print(f'  {t.name:<{width}}  {t.message_count:>8}  {t.msgtype}{lost}')
    for p in info.problems:
        print(f'Problem:      {p}')
    return 0 if info.state == 'finished' else 1


def _repair(args) -> int:
    from ..bag.repair import repair_bag
    report = repair_bag(args.path, keep_backup=not args.no_backup, force_metadata=args.force_metadata)
    if not report.changed:
        print(f'{report.path}: already finished, nothing to repair')
        return 0
    for f in report.repaired_files:
        print(f'rebuilt {f}')
    for b in report.backups:
        print(f'kept the original as {b}')
    if report.metadata_written:
        print(f'wrote {report.path / "metadata.yaml"}')
    print(f'{report.messages_recovered} messages recovered, {report.bytes_dropped} bytes of an '
          'unfinished tail or damaged chunks dropped')
    if report.messages_lost:
        print(f'{report.messages_lost} message(s) listed by the bag could not be recovered')
    for note in report.notes:
        print(f'note: {note}')
    return 0


def run(args) -> int:
    return _repair(args) if args.bag_command == 'repair' else _info(args)
