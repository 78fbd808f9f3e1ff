"""Making an interrupted or damaged recording a whole bag again (``projective-servo bag repair DIR``).

A recorder killed with SIGKILL leaves an ``.mcap`` file without summary and footer (and the bag
directory without ``metadata.yaml``). Its completed chunks are intact on disk. A finished file
can be damaged in the middle (overwritten bytes): its other chunks are intact. Repair reads every
complete, CRC-valid chunk (:func:`.reader.scan_mcap` or the file's chunk index), writes their
schemas, channels and messages (same topics, types, QoS metadata, log and publish times) into a
new, indexed MCAP file, keeps the original as ``<file>.mcap.truncated`` or ``<file>.mcap.damaged``
(nothing stored is ever deleted unless asked), and writes ``metadata.yaml`` from what the files
hold, as ``ros2 bag reindex`` would, with the messages it could not recover in ``custom_data``
(``repair_unreadable_messages``).

A bag that is still being recorded (its recorder holds the lock, or any process has the file
open, see :func:`.reader.recording_holder`) is refused: nothing is renamed under a live writer.
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.records import Channel, Message, Schema

from ..errors import BagError
from .reader import BagReader, ScanState, _File, recording_holder, resolve_bag
from .writer import LOCK_NAME, BagWriter, metadata_dict, qos_profile, write_metadata_yaml

__all__ = ['RepairReport', 'repair_bag']


@dataclass
class RepairReport:
    """What :func:`repair_bag` did."""

    path: Path
    repaired_files: list = field(default_factory=list)
    backups: list = field(default_factory=list)
    messages_recovered: int = 0
    bytes_dropped: int = 0
    messages_lost: int = 0
    damage: list = field(default_factory=list)
    metadata_written: bool = False
    notes: list = field(default_factory=list)

    @property
    def changed(self) -> bool:
        return bool(self.repaired_files or self.metadata_written)


def _profiles(channel: Channel) -> list:
    try:
        raw = yaml.safe_load(channel.metadata.get('offered_qos_profiles', '') or '[]') or []
        return [qos_profile(**p) for p in raw]
    except (yaml.YAMLError, TypeError, KeyError, BagError):  # foreign/partial QoS: offer none, not a wrong one
        return []


def _refuse_if_recording(bag_dir: Path, files) -> None:
    holder = recording_holder(bag_dir, files)
    if holder:
        raise BagError(f'{holder}: not repairing a bag that is still being written; stop the recording '
                       'first (a finished recording needs no repair)')


def _rewrite(source: _File, keep_backup: bool, report: RepairReport) -> None:
    src = source.path
    state = ScanState(src)
    damaged = source.complete
    tmp_dir = src.parent / f'.repair-{src.stem}'
    if tmp_dir.exists():
        shutil.rmtree(tmp_dir)
    writer = BagWriter(tmp_dir)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    count = 0
    try:
        for rec in source.records(state):
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
                schema = schemas.get(rec.schema_id)
                if schema is None:
                    report.notes.append(f'channel {rec.topic} has no schema; its messages are dropped')
                    continue
                writer.add_topic(rec.topic, schema.name, _profiles(rec),
                                 definition=schema.data.decode(errors='replace'),
                                 type_hash=rec.metadata.get('topic_type_hash', ''))
            elif isinstance(rec, Message):
                channel = channels.get(rec.channel_id)
                if channel is None or not writer.has_topic(channel.topic):
                    continue
                writer.write(channel.topic, rec.data, rec.log_time, rec.publish_time, rec.sequence)
                count += 1
        writer.close()
    except BaseException:
        shutil.rmtree(tmp_dir, ignore_errors=True)
        raise
    size = src.stat().st_size
    if damaged:
        report.bytes_dropped += sum(d.length for d in source.damage)
    else:
        report.bytes_dropped += max(0, size - state.good_end)
    report.damage.extend(source.damage + state.damage)
    report.notes.extend(d.describe() for d in source.damage + state.damage)
    if state.problem:
        report.notes.append(f'{src.name}: {state.problem}')
    _refuse_if_recording(src.parent, [src])  # again, just before renaming
    backup = src.with_name(src.name + ('.damaged' if damaged else '.truncated'))
    if keep_backup:
        os.replace(src, backup)
        report.backups.append(backup)
    os.replace(tmp_dir / writer.file_name, src)
    shutil.rmtree(tmp_dir, ignore_errors=True)
    report.repaired_files.append(src)
    report.messages_recovered += count


def repair_bag(path, keep_backup: bool = True, force_metadata: bool = False) -> RepairReport:
    """Rebuild the summary/index of every unfinished ``.mcap`` file and ``metadata.yaml``.

    Parameters
    ----------
    path : path-like
        The bag directory (or one of its ``.mcap`` files).
    keep_backup : bool
        Keep each rewritten original as ``<file>.mcap.truncated``.
    force_metadata : bool
        Rewrite ``metadata.yaml`` even if it exists and every file is finished.

    Returns
    -------
    RepairReport

    Raises
    ------
    BagError
        If the path is not a bag, or a file is empty or not MCAP (nothing can be recovered).
    """
    bag_dir, files, metadata = resolve_bag(path)
    _refuse_if_recording(bag_dir, files)
    for f in files:
        if f.stat().st_size == 0:
            raise BagError(f'{f} is empty (0 bytes): there is nothing to recover')
    reader = BagReader(path)
    report = RepairReport(bag_dir, messages_lost=sum(reader.verify().missing.values()))
    for f in reader._files:
        if not f.complete or f.damage or f.crc_problem:
            _rewrite(f, keep_backup, report)
    (bag_dir / LOCK_NAME).unlink(missing_ok=True)  # a dead recorder's (checked above: not held)
    if metadata is None or report.repaired_files or force_metadata:
        merged: dict[str, dict] = {}
        start, end, total = None, None, 0
        per_file = []
        for f in files:
            info = BagReader(f).info
            per_file.append((f, info))
            total += info.message_count
            if info.message_count:
                start = info.start_ns if start is None else min(start, info.start_ns)
                end = info.end_ns if end is None else max(end, info.end_ns)
            for t in info.topics.values():
                entry = merged.setdefault(t.name, {
                    'name': t.name, 'type': t.msgtype, 'offered_qos_profiles': t.offered_qos_profiles,
                    'type_description_hash': t.type_hash, 'message_count': 0})
                entry['message_count'] += t.message_count
        topics, start, end = list(merged.values()), start or 0, end or 0
        custom = dict((metadata or {}).get('custom_data') or {})
        if report.messages_lost:
            custom['repair_unreadable_messages'] = str(report.messages_lost)
        meta = metadata_dict(files[0].name, topics, start, end, total,
                             (metadata or {}).get('ros_distro'), custom)
        if len(files) > 1:
            meta['relative_file_paths'] = [f.name for f in files]
            meta['files'] = []
            for f, info in per_file:
                meta['files'].append({'path': f.name,
                                      'starting_time': {'nanoseconds_since_epoch': info.start_ns},
                                      'duration': {'nanoseconds': max(0, info.end_ns - info.start_ns)},
                                      'message_count': info.message_count})
        write_metadata_yaml(bag_dir, meta)
        report.metadata_written = True
    return report
