"""Writing rosbag2 bags in MCAP storage, the way ``ros2 bag record -s mcap`` lays them out (Jazzy).

A bag is a directory ``NAME/`` holding ``NAME_0.mcap`` and, once the bag is closed,
``metadata.yaml`` (rosbag2 metadata version 9). The MCAP file uses the ``ros2`` profile: one
``ros2msg`` schema per message type (the full definition with its dependencies, see
:mod:`.msgdefs`), one channel per topic with message encoding ``cdr`` and the metadata
``offered_qos_profiles`` (a YAML list of complete QoS profiles) and ``topic_type_hash`` (RIHS01),
zstd-compressed chunks with message indexes and CRCs (each chunk's and the whole data section's),
and at the end a ``rosbag2`` metadata record holding
the serialized bag metadata, then the summary section (schemas, channels, statistics, chunk and
metadata indexes). The records are written by the ``mcap`` package's writer.

Every completed chunk goes to the operating system at once (no user-space buffering), so after a
crash (SIGKILL) all messages of completed chunks are on disk; :func:`.repair.repair_bag` rebuilds
the summary and ``metadata.yaml`` from them.

:class:`BagWriter` is synchronous. :class:`QueuedBagWriter` puts a bounded queue and a writer
thread in front of it for recording from callbacks: ``put`` never blocks; when the queue is full
the message is dropped and counted per topic; the counts go into the bag's ``custom_data``
(``recorder_dropped_messages``, see :meth:`QueuedBagWriter.drop_metadata`) when it is closed.
"""
from __future__ import annotations

import collections
import fcntl
import os
import struct
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import yaml
from mcap.well_known import MessageEncoding, Profile, SchemaEncoding
from mcap.writer import CompressionType, Writer

from ..errors import BagError
from .msgdefs import (
    has_header,
    message_definition,
    normalize_type,
    type_description_hash,
)

__all__ = [
    'DEFAULT_CHUNK_SIZE',
    'INFINITE_NS',
    'LOCK_NAME',
    'METADATA_VERSION',
    'BagWriter',
    'QueuedBagWriter',
    'TopicStats',
    'dump_qos_profiles',
    'header_stamp_ns',
    'metadata_dict',
    'qos_profile',
    'write_metadata_yaml',
]

METADATA_VERSION = 9
#: rmw's infinite duration (RMW_DURATION_INFINITE = 2**63 - 1 ns), as Fast DDS reports it
INFINITE_NS = 2**63 - 1
DEFAULT_CHUNK_SIZE = 768 * 1024  # the mcap C++ writer's default, used by rosbag2
#: held (flock) by the process recording into a bag directory, removed when the bag is closed
LOCK_NAME = '.recording.lock'
QOS_KEYS = ('history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan', 'liveliness',
            'liveliness_lease_duration', 'avoid_ros_namespace_conventions')
_POLICIES = {
    'history': ('system_default', 'keep_last', 'keep_all', 'unknown'),
    'reliability': ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available'),
    'durability': ('system_default', 'transient_local', 'volatile', 'unknown', 'best_available'),
    'liveliness': ('system_default', 'automatic', 'manual_by_node', 'manual_by_topic', 'unknown',
                   'best_available'),
}


def _policy(kind: str, value) -> str:
    """An rmw policy (name or enum integer) -> the lower-case name rosbag2 v9 writes."""
    names = _POLICIES[kind]
    if isinstance(value, str):
        name = value.lower()
        if name not in names:
            raise BagError(f'QoS {kind} {value!r} is not one of {names}')
        return name
    index = int(value)
    if not 0 <= index < len(names):
        raise BagError(f'QoS {kind} {value!r} is not an rmw {kind} policy')
    return names[index]


def _duration(value) -> dict:
    """Nanoseconds (int) or ``{'sec', 'nsec'}`` -> ``{'sec': s, 'nsec': ns}`` (rmw_time_t)."""
    if isinstance(value, dict):
        return {'sec': int(value['sec']), 'nsec': int(value['nsec'])}
    ns = int(value)
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_profile(history='keep_last', depth=10, reliability='reliable', durability='volatile',
                deadline=INFINITE_NS, lifespan=INFINITE_NS, liveliness='automatic',
                liveliness_lease_duration=INFINITE_NS, avoid_ros_namespace_conventions=False) -> dict:
    """A complete QoS profile as rosbag2 (metadata v9) records an offered profile.

    Policies are names (``'reliable'``) or rmw enum integers; durations are nanoseconds or
    ``{'sec', 'nsec'}`` dicts. All nine keys are always present (rosbags rejects partial profiles).
    """
    return {'history': _policy('history', history), 'depth': int(depth),
            'reliability': _policy('reliability', reliability),
            'durability': _policy('durability', durability),
            'deadline': _duration(deadline), 'lifespan': _duration(lifespan),
            'liveliness': _policy('liveliness', liveliness),
            'liveliness_lease_duration': _duration(liveliness_lease_duration),
            'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions)}


def dump_qos_profiles(profiles: list[dict]) -> str:
    """The channel metadata value ``offered_qos_profiles``: a YAML block sequence (as yaml-cpp)."""
    if not profiles:
        return '[]'
    return yaml.safe_dump(list(profiles), sort_keys=False, default_flow_style=False).rstrip('\n')


def _schema_encoding(definition: str) -> str:
    """``ros2msg``, ``ros2idl`` (rosbag2's IDL fallback) or ``''`` for an unknown definition."""
    if not definition:
        return ''
    return SchemaEncoding.ROS2IDL if definition.startswith('=' * 80 + '\nIDL: ') else SchemaEncoding.ROS2


def header_stamp_ns(data) -> int | None:
    """``header.stamp`` in ns of a CDR message whose first field is a std_msgs/Header.

    The stamp (int32 sec, uint32 nanosec) are the first 8 bytes after the 4-byte encapsulation
    header; byte 1 of that header says the endianness. None if the bytes are too short or the
    stamp is negative.
    """
    if len(data) < 12:
        return None
    order = '<' if data[1] & 1 else '>'
    sec, nsec = struct.unpack_from(order + 'iI', data, 4)
    if sec < 0 or nsec >= 1_000_000_000:
        return None
    return sec * 1_000_000_000 + nsec


class _RecordingLock:
    """An exclusive ``flock`` on ``DIR/.recording.lock`` (holding the recorder's pid) while a bag is written.

    The kernel drops the lock when the process dies, however it dies, so a held lock always means
    a live writer; :func:`.reader.recording_holder` tests it. The file is removed on a clean close.
    """

    def __init__(self, bag_dir: Path):
        self.path = bag_dir / LOCK_NAME
        self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self._fd)
            raise BagError(f'{bag_dir} is being recorded by another process (its {LOCK_NAME} is held)') from None
        os.ftruncate(self._fd, 0)
        os.write(self._fd, f'{os.getpid()}\n'.encode())

    def release(self) -> None:
        if self._fd >= 0:
            self.path.unlink(missing_ok=True)
            os.close(self._fd)
            self._fd = -1


class _DirectFile:  # deliberately not an io.RawIOBase: mcap would wrap that in a BufferedWriter
    """A write-only file with no user-space buffer: each ``write`` reaches the OS at once."""

    def __init__(self, path: Path):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._pos = 0

    def write(self, data) -> int:
        view = memoryview(data).cast('B')
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def seekable(self) -> bool:
        return False

    def writable(self) -> bool:
        return True

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


@dataclass
class TopicStats:
    """Per-topic recording figures."""

    msgtype: str
    messages: int = 0
    bytes: int = 0
    drops: int = 0


def metadata_dict(file_name: str, topics: list[dict], start_ns: int, end_ns: int,
                  message_count: int, ros_distro: str | None = None,
                  custom_data: dict | None = None) -> dict:
    """The ``rosbag2_bagfile_information`` mapping (metadata version 9) of a one-file MCAP bag.

    ``topics``: dicts with ``name``, ``type``, ``offered_qos_profiles`` (list of complete
    profiles), ``type_description_hash`` and ``message_count``.
    """
    duration = max(0, end_ns - start_ns) if message_count else 0
    start = start_ns if message_count else 0
    return {
        'version': METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': int(duration)},
        'starting_time': {'nanoseconds_since_epoch': int(start)},
        'message_count': int(message_count),
        'topics_with_message_count': [
            {'topic_metadata': {'name': t['name'], 'type': t['type'], 'serialization_format': 'cdr',
                                'offered_qos_profiles': list(t.get('offered_qos_profiles', [])),
                                'type_description_hash': t.get('type_description_hash', '')},
             'message_count': int(t.get('message_count', 0))}
            for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [file_name],
        'files': [{'path': file_name, 'starting_time': {'nanoseconds_since_epoch': int(start)},
                   'duration': {'nanoseconds': int(duration)}, 'message_count': int(message_count)}],
        'custom_data': dict(custom_data) if custom_data else None,
        'ros_distro': ros_distro or os.environ.get('ROS_DISTRO') or 'jazzy',
    }


def write_metadata_yaml(bag_dir: Path, info: dict) -> Path:
    """Write ``metadata.yaml`` atomically (temporary file, then rename)."""
    path = Path(bag_dir) / 'metadata.yaml'
    tmp = path.with_suffix('.yaml.tmp')
    tmp.write_text(yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False,
                                  default_flow_style=False))
    os.replace(tmp, path)
    return path


class BagWriter:
    """A rosbag2 MCAP bag being written (synchronous; one thread at a time).

    Parameters
    ----------
    path : path-like
        The bag directory; it must not exist yet (or be an empty directory).
    chunk_size : int
        Uncompressed chunk size in bytes; a chunk is finished (compressed, indexed and handed to
        the OS) as soon as it exceeds this.
    compression : {'zstd', 'lz4', 'none'}
    ros_distro : str, optional
        Written into the metadata (default ``$ROS_DISTRO`` or ``'jazzy'``).

    Examples
    --------
    >>> w = BagWriter(tmp / 'run')                                          # doctest: +SKIP
    >>> w.add_topic('/chatter', 'std_msgs/msg/String', [qos_profile()])     # doctest: +SKIP
    >>> w.write('/chatter', cdr_bytes, log_time_ns)                         # doctest: +SKIP
    >>> w.close()                                                           # doctest: +SKIP
    """

    def __init__(self, path, *, chunk_size: int = DEFAULT_CHUNK_SIZE, compression: str = 'zstd',
                 ros_distro: str | None = None, custom_data: dict | None = None):
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise BagError(f'{self.path} exists already and is not an empty directory; not overwriting')
        kinds = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4, 'none': CompressionType.NONE}
        if compression not in kinds:
            raise BagError(f'compression {compression!r} is not one of {sorted(kinds)}')
        self.path.mkdir(parents=True, exist_ok=True)
        self.file_name = f'{self.path.name}_0.mcap'
        self.ros_distro = ros_distro
        self.custom_data = dict(custom_data or {})
        self._lock = _RecordingLock(self.path)
        try:
            self._file = _DirectFile(self.path / self.file_name)
        except OSError:
            self._lock.release()
            raise
        self._mcap = Writer(self._file, chunk_size=int(chunk_size),  # type: ignore[arg-type]  # file-like
                            compression=kinds[compression], enable_crcs=True, enable_data_crcs=True)
        self._mcap.start(profile=Profile.ROS2, library=f'projective_servo bag writer ({self._library()})')
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._topics: dict[str, dict] = {}
        self._header: dict[str, bool] = {}
        self.stats: dict[str, TopicStats] = {}
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.message_count = 0
        self.closed = False

    @staticmethod
    def _library() -> str:
        from mcap.writer import LIBRARY_IDENTIFIER
        return LIBRARY_IDENTIFIER

    @property
    def mcap_path(self) -> Path:
        return self.path / self.file_name

    def has_topic(self, topic: str) -> bool:
        return topic in self._channels

    def add_topic(self, topic: str, msgtype: str, qos_profiles=(), *, definition: str | None = None,
                  type_hash: str | None = None) -> int:
        """Register a topic (and its type's schema on first use); returns the channel id.

        Parameters
        ----------
        topic : str
        msgtype : str
            ``pkg/msg/Type``.
        qos_profiles : sequence of dict
            The publishers' offered profiles (each completed by :func:`qos_profile`).
        definition : str, optional
            The full ``ros2msg`` definition; by default built from the installed ``.msg`` files.
        type_hash : str, optional
            RIHS01 hash; by default read from the installed type description.

        Raises
        ------
        UnknownTypeError
            If no definition is given and none is installed.
        BagError
            If the topic is already registered with another type, or the bag is closed.
        """
        self._check_open()
        msgtype = normalize_type(msgtype)
        if topic in self._channels:
            if self._topics[topic]['type'] != msgtype:
                raise BagError(f'topic {topic} already recorded as {self._topics[topic]["type"]}, '
                               f'not {msgtype}')
            return self._channels[topic]
        if definition is None:
            definition = message_definition(msgtype)
        if type_hash is None:
            type_hash = type_description_hash(msgtype)
        profiles = [qos_profile(**p) for p in qos_profiles]
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self._mcap.register_schema(
                name=msgtype, encoding=_schema_encoding(definition), data=definition.encode())
        channel = self._mcap.register_channel(
            topic=topic, message_encoding=MessageEncoding.CDR, schema_id=self._schemas[msgtype],
            metadata={'offered_qos_profiles': dump_qos_profiles(profiles), 'topic_type_hash': type_hash})
        self._channels[topic] = channel
        self._topics[topic] = {'name': topic, 'type': msgtype, 'offered_qos_profiles': profiles,
                               'type_description_hash': type_hash}
        self._header[topic] = has_header(msgtype, definition)
        self.stats[topic] = TopicStats(msgtype)
        return channel

    def write(self, topic: str, data, log_time_ns: int, publish_time_ns: int | None = None,
              sequence: int = 0) -> None:
        """Append one serialized (CDR) message.

        ``log_time_ns`` is the receive time; ``publish_time_ns`` defaults to the header stamp for
        types that start with a std_msgs/Header, else to the receive time.
        """
        self._check_open()
        channel = self._channels.get(topic)
        if channel is None:
            raise BagError(f'topic {topic} was not added to bag {self.path}')
        log_time_ns = int(log_time_ns)
        if publish_time_ns is None:
            publish_time_ns = header_stamp_ns(data) if self._header[topic] else None
            if publish_time_ns is None:
                publish_time_ns = log_time_ns
        self._mcap.add_message(channel_id=channel, log_time=log_time_ns, data=bytes(data),
                               publish_time=int(publish_time_ns), sequence=int(sequence))
        stats = self.stats[topic]
        stats.messages += 1
        stats.bytes += len(data)
        self.message_count += 1
        self.start_ns = log_time_ns if self.start_ns is None else min(self.start_ns, log_time_ns)
        self.end_ns = log_time_ns if self.end_ns is None else max(self.end_ns, log_time_ns)

    def flush(self) -> None:
        """Finish the chunk in progress, so that everything written so far survives a crash."""
        self._check_open()
        self._mcap.flush()

    def metadata(self) -> dict:
        topics = [dict(t, message_count=self.stats[name].messages) for name, t in self._topics.items()]
        return metadata_dict(self.file_name, topics, self.start_ns or 0, self.end_ns or 0,
                             self.message_count, self.ros_distro, self.custom_data)

    def close(self) -> None:
        """Write the rosbag2 metadata record, the summary and footer, then ``metadata.yaml``."""
        if self.closed:
            return
        info = self.metadata()
        self._mcap.add_metadata('rosbag2', {'serialized_metadata': yaml.safe_dump(
            info, sort_keys=False, default_flow_style=False)})
        self._mcap.finish()
        self._file.fsync()
        self._file.close()
        self.closed = True
        write_metadata_yaml(self.path, info)
        self._lock.release()

    def _check_open(self):
        if self.closed:
            raise BagError(f'bag {self.path} is closed')

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class QueuedBagWriter:
    """A :class:`BagWriter` behind a bounded queue drained by a writer thread.

    Parameters
    ----------
    writer : BagWriter
    max_queue_bytes : int
        Bytes of messages waiting at most; a message that does not fit is dropped (counted).
    max_queue_messages : int
        Messages waiting at most.
    flush_period : float
        Seconds after which a partly filled chunk is finished anyway (bounds what a crash loses
        on slow topics); 0 disables.
    """

    def __init__(self, writer: BagWriter, *, max_queue_bytes: int = 512 * 2**20,
                 max_queue_messages: int = 20000, flush_period: float = 1.0):
        if max_queue_bytes <= 0 or max_queue_messages <= 0:
            raise BagError('queue limits must be positive')
        self.writer = writer
        self.max_queue_bytes = int(max_queue_bytes)
        self.max_queue_messages = int(max_queue_messages)
        self.flush_period = float(flush_period)
        self._queue: collections.deque = collections.deque()
        self._queued_bytes = 0
        self._cond = threading.Condition()
        self._lock = threading.Lock()  # serializes use of the BagWriter
        self._closing = False
        self._error: BaseException | None = None
        self.drops: dict[str, int] = collections.defaultdict(int)
        self.max_queued_bytes = 0
        self._thread = threading.Thread(target=self._run, name='bag-writer', daemon=True)
        self._thread.start()

    def add_topic(self, topic: str, msgtype: str, qos_profiles=(), **kw) -> int:
        with self._lock:
            return self.writer.add_topic(topic, msgtype, qos_profiles, **kw)

    def has_topic(self, topic: str) -> bool:
        return self.writer.has_topic(topic)

    def put(self, topic: str, data, log_time_ns: int) -> bool:
        """Queue one message; False (and counted as a drop) when the queue is full or closed."""
        size = len(data)
        with self._cond:
            if (self._closing or self._error is not None
                    or self._queued_bytes + size > self.max_queue_bytes
                    or len(self._queue) >= self.max_queue_messages):
                self.drops[topic] += 1
                return False
            self._queue.append((topic, data, log_time_ns))
            self._queued_bytes += size
            self.max_queued_bytes = max(self.max_queued_bytes, self._queued_bytes)
            self._cond.notify()
        return True

    @property
    def queued(self) -> tuple[int, int]:
        """(messages, bytes) waiting."""
        with self._cond:
            return len(self._queue), self._queued_bytes

    @property
    def error(self) -> BaseException | None:
        return self._error

    def stats(self) -> dict[str, TopicStats]:
        """Per-topic messages and bytes written, and drops."""
        with self._lock:
            out = {t: TopicStats(s.msgtype, s.messages, s.bytes, 0) for t, s in self.writer.stats.items()}
        with self._cond:
            for topic, n in self.drops.items():
                out.setdefault(topic, TopicStats('')).drops = n
        return out

    def drop_metadata(self) -> dict[str, str]:
        """The drops as the bag's ``custom_data`` entries (rosbag2 custom data is str -> str):
        ``recorder_dropped_messages`` (total) and ``recorder_dropped_messages:TOPIC`` per topic that
        lost any. Written into ``metadata.yaml`` on close, so that a bag never hides its losses."""
        with self._cond:
            drops = {t: n for t, n in self.drops.items() if n}
        out = {'recorder_dropped_messages': str(sum(drops.values()))}
        out.update({f'recorder_dropped_messages:{t}': str(n) for t, n in sorted(drops.items())})
        return out

    def _run(self):
        last_flush = time.monotonic()
        while True:
            with self._cond:
                while not self._queue and not self._closing:
                    if not self._cond.wait(timeout=0.2):
                        break
                if not self._queue and self._closing:
                    return
                batch = list(self._queue)
                self._queue.clear()
            done = 0
            try:
                for topic, data, log_time in batch:
                    with self._lock:
                        self.writer.write(topic, data, log_time)
                    done += 1
                    with self._cond:
                        self._queued_bytes -= len(data)
                now = time.monotonic()
                if self.flush_period > 0 and now - last_flush > self.flush_period:
                    with self._lock:
                        self.writer.flush()
                    last_flush = now
            except BaseException as exc:  # noqa: BLE001 - disk full, ...: stop writing, report, never hang
                self._error = exc
                with self._cond:
                    for topic, _data, _t in self._queue:
                        self.drops[topic] += 1
                    for topic, _data, _t in batch[done:]:
                        self.drops[topic] += 1
                    self._queue.clear()
                    self._queued_bytes = 0
                return

    def close(self, timeout: float = 60.0) -> None:
        """Write everything queued, then close the bag (summary, index, metadata.yaml)."""
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        self._thread.join(timeout)
        with self._lock:
            self.writer.custom_data.update(self.drop_metadata())
            self.writer.close()
        if self._error is not None:
            raise BagError(f'writing bag {self.writer.path} failed: {self._error}') from self._error
