"""Is a bag still being recorded? The recorder's lock file and the processes holding its files.

A recorder (:class:`.writer.BagWriter`) holds an exclusive ``flock`` on ``DIR/.recording.lock`` until
it closes the bag; ``bag repair`` refuses a bag for which :func:`recording_holder` says why.
"""
from __future__ import annotations

import fcntl
import os
from pathlib import Path

from .writer import LOCK_NAME

__all__ = ['recording_holder']


def _pids_holding(files) -> list[int]:
    """Processes (this one included) with one of ``files`` open, from ``/proc/*/fd`` (Linux)."""
    wanted = {os.path.realpath(f) for f in files}
    pids = []
    try:
        entries = os.listdir('/proc')
    except OSError:
        return []
    for pid in filter(str.isdigit, entries):
        try:
            fds = os.listdir(f'/proc/{pid}/fd')
        except OSError:  # gone, or not ours to look at
            continue
        for fd in fds:
            try:
                if os.readlink(f'/proc/{pid}/fd/{fd}') in wanted:
                    pids.append(int(pid))
                    break
            except OSError:
                continue
    return pids


def recording_holder(bag_dir, files=()) -> str:
    """Why the bag is still being written ('' if it is not): a held recording lock or an open file.

    A recorder (:class:`.writer.BagWriter`) holds an exclusive ``flock`` on ``DIR/.recording.lock``
    until it closes the bag; the kernel drops it when the recorder dies, so a lock that can be
    taken is stale. Any process that has one of ``files`` open counts as well.
    """
    bag_dir = Path(bag_dir)
    lock = bag_dir / LOCK_NAME
    if lock.is_file():
        try:
            fd = os.open(lock, os.O_RDONLY)
        except OSError:
            fd = -1
        if fd >= 0:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                pid = lock.read_text(errors='replace').strip() or '?'
                return f'{bag_dir} is being recorded: its {LOCK_NAME} is held by process {pid}'
            finally:
                os.close(fd)
    pids = _pids_holding(files)
    if pids:
        return f'{", ".join(Path(f).name for f in files)} is open in process {", ".join(map(str, pids))}'
    return ''


