"""Record-by-record scanning of an MCAP file: what a killed or damaged recording still holds.

:func:`scan_mcap` walks the top-level records in file order without needing a summary or footer
(a recording killed by SIGKILL), checks each chunk (CRC, decompression, records) and reports the
damaged ones as :class:`ChunkDamage` in its :class:`ScanState`; :class:`~.reader.BagReader` and
``bag repair`` build on it.
"""
from __future__ import annotations

import io
import struct
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Message, MessageIndex, Metadata, Schema
from mcap.stream_reader import breakup_chunk

from ..errors import BagError

__all__ = ['MAGIC', 'ChunkDamage', 'ScanState', 'resolve_bag', 'scan_mcap']

MAGIC = b'\x89MCAP0\r\n'
_OP_CHUNK, _OP_MESSAGE, _OP_SCHEMA, _OP_CHANNEL, _OP_METADATA = 0x06, 0x05, 0x03, 0x04, 0x0C
_OP_FOOTER, _OP_DATA_END, _OP_MESSAGE_INDEX = 0x02, 0x0F, 0x07


@dataclass
class ChunkDamage:
    """A chunk that cannot be read: CRC mismatch, decompression failure, garbled record.

    ``index`` counts the file's chunks from 0 in file order; ``topics`` says how many messages of
    each topic it held, from its message index records; :attr:`messages` is their sum, or None when
    those records are missing or damaged too.
    """

    file: str
    index: int
    offset: int
    length: int
    error: str
    topics: dict = field(default_factory=dict)
    start_ns: int = 0
    end_ns: int = 0
    counted: bool = False

    @property
    def messages(self) -> int | None:
        return sum(self.topics.values()) if self.counted else None

    def describe(self) -> str:
        lost = 'an unknown number of messages' if self.messages is None else f'{self.messages} message(s)'
        per_topic = ', '.join(f'{t}: {n}' for t, n in sorted(self.topics.items()))
        span = f', log times {self.start_ns}..{self.end_ns} ns' if self.end_ns else ''
        return (f'{self.file}: chunk {self.index} (bytes {self.offset}..{self.offset + self.length}{span}) is '
                f'damaged ({self.error}): {lost} unreadable' + (f' ({per_topic})' if self.counted else ''))


class ScanState:
    """What a record-by-record scan of an MCAP file found (filled in while scanning)."""

    def __init__(self, path: Path):
        self.path = path
        self.good_end = 8           # offset just past the last complete, valid record
        self.truncated = False      # the file ends inside a record
        self.problem = ''           # why the scan stopped early, if it did
        self.chunk_count = 0
        self.reached_data_end = False
        self.profile = ''
        self.damage: list[ChunkDamage] = []
        self.channels: dict[int, Channel] = {}
        self._counting = False      # message index records after a damaged chunk: count them


def scan_mcap(path, state: ScanState | None = None, messages: bool = True):
    """Yield the schemas, channels, metadata and messages of an MCAP file in file order.

    Works on files without a summary or footer (a recording killed by SIGKILL): each top-level
    record is read only if it is complete; chunks are decompressed and their CRC checked. A chunk
    that fails is skipped and listed in ``state.damage`` (its messages counted from the message
    index records after it); the scan stops at the first incomplete record or any other corrupt
    record and says so in ``state``.

    Yields
    ------
    mcap.records.Schema | Channel | Metadata | Message
    """
    path = Path(path)
    state = state or ScanState(path)
    size = path.stat().st_size
    if size == 0:
        raise BagError(f'{path} is empty (0 bytes): nothing was ever written to it')
    with open(path, 'rb') as fh:
        if fh.read(8) != MAGIC:
            raise BagError(f'{path} is not an MCAP file (bad magic bytes)')
        pos = 8
        while True:
            head = fh.read(9)
            if len(head) < 9:
                state.truncated = bool(head) or not state.reached_data_end
                if state.truncated and not state.problem:
                    state.problem = f'file ends at byte {pos + len(head)} without a footer'
                return
            opcode, length = struct.unpack('<BQ', head)
            if pos + 9 + length > size:
                state.truncated = True
                state.problem = (f'record at byte {pos} (opcode 0x{opcode:02x}) needs {length} bytes '
                                 f'but the file ends {size - pos - 9} bytes later')
                return
            if opcode == _OP_FOOTER or opcode == _OP_DATA_END:
                state.reached_data_end = True
                state.good_end = pos + 9 + length
                return
            if opcode == _OP_MESSAGE_INDEX and state._counting:
                _count_into(state.damage[-1], fh.read(length), state.channels)
                pos += 9 + length
                state.good_end = pos
                continue
            state._counting = False
            wanted = opcode in (_OP_SCHEMA, _OP_CHANNEL, _OP_METADATA, _OP_CHUNK, _OP_MESSAGE)
            if not wanted or (opcode in (_OP_CHUNK, _OP_MESSAGE) and not messages):
                fh.seek(length, io.SEEK_CUR)
                if opcode == _OP_CHUNK:
                    state.chunk_count += 1
                pos += 9 + length
                state.good_end = pos
                continue
            body = fh.read(length)
            try:
                records = _parse(opcode, body, length, state)
            except Exception as exc:  # noqa: BLE001 - a corrupt chunk is skipped, any other record ends the scan
                if opcode != _OP_CHUNK:
                    state.problem = f'corrupt record at byte {pos} (opcode 0x{opcode:02x}): {exc}'
                    return
                state.damage.append(ChunkDamage(path.name, state.chunk_count, pos, 9 + length, _why(exc)))
                state.chunk_count += 1
                state._counting = True
                records = []
            pos += 9 + length
            state.good_end = pos
            state.channels.update((r.id, r) for r in records if isinstance(r, Channel))
            yield from records


def _why(exc: BaseException) -> str:
    text = str(exc).strip() or 'garbled record'
    return f'{type(exc).__name__}: {text}'[:160]


def _count_into(damage: ChunkDamage, body: bytes, channels: dict | None = None) -> None:
    """Add the entries of one message index record (``body``) to a damaged chunk's counts."""
    try:
        index = MessageIndex.read(ReadDataStream(io.BytesIO(body)))
    except Exception:  # noqa: BLE001 - a damaged index too: the count stays unknown
        damage.counted, damage.error = False, damage.error + '; its message index is damaged too'
        return
    channel = (channels or {}).get(index.channel_id)
    name = channel.topic if channel is not None else f'channel {index.channel_id}'
    damage.counted = not damage.error.endswith('damaged too')
    damage.topics[name] = damage.topics.get(name, 0) + len(index.records)
    times = [t for t, _off in index.records]
    if times:
        damage.start_ns = min(times) if not damage.start_ns else min(damage.start_ns, min(times))
        damage.end_ns = max([damage.end_ns, *times])


def _chunk_records(body: bytes) -> list:
    """The schemas, channels and messages of a chunk record's body; raises if it is damaged."""
    records = breakup_chunk(Chunk.read(ReadDataStream(io.BytesIO(body))), validate_crc=True)
    return [r for r in records if isinstance(r, (Schema, Channel, Message))]


def _parse(opcode: int, body: bytes, length: int, state: ScanState) -> list:
    stream = ReadDataStream(io.BytesIO(body))
    if opcode == _OP_CHUNK:
        records = _chunk_records(body)
        state.chunk_count += 1
        return records
    if opcode == _OP_MESSAGE:
        return [Message.read(stream, length)]
    if opcode == _OP_SCHEMA:
        return [Schema.read(stream)]
    if opcode == _OP_CHANNEL:
        return [Channel.read(stream)]
    return [Metadata.read(stream)]


def _read_summary(path: Path):
    """The mcap Summary of a finished file, or None when the file has no valid summary/footer."""
    size = path.stat().st_size
    if size < 8 + 9 + 20 + 8:
        return None
    with open(path, 'rb') as fh:
        fh.seek(-8, io.SEEK_END)
        if fh.read(8) != MAGIC:
            return None
        fh.seek(0)
        try:
            summary = SeekingReader(fh).get_summary()
        except (McapError, ValueError, struct.error, EOFError):
            return None
    return summary


def resolve_bag(path) -> tuple[Path, list[Path], dict | None]:
    """``(bag_dir, mcap_files, metadata or None)`` for a bag directory or an ``.mcap`` file.

    Raises
    ------
    BagError
        If the path does not exist, is not a bag, or its metadata.yaml is unreadable.
    """
    path = Path(path)
    if not path.exists():
        raise BagError(f'{path}: no such bag (neither a directory nor a file)')
    if path.is_file():
        if path.name == 'metadata.yaml':
            return resolve_bag(path.parent)
        if path.suffix != '.mcap':
            raise BagError(f'{path} is not a bag: expected a rosbag2 directory or an .mcap file')
        return path.parent, [path], None
    meta_path = path / 'metadata.yaml'
    metadata = None
    if meta_path.is_file():
        try:
            doc = yaml.safe_load(meta_path.read_text())
            metadata = doc['rosbag2_bagfile_information']
            names = list(metadata['relative_file_paths'])
        except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
            raise BagError(f'{meta_path} is not rosbag2 metadata ({type(exc).__name__}: {exc})') from None
        if metadata.get('storage_identifier', 'mcap') != 'mcap':
            raise BagError(f'{path} uses storage {metadata.get("storage_identifier")!r}; only mcap is supported')
        files = [path / n for n in names]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise BagError(f'{path}: metadata.yaml lists files that do not exist: {missing}')
        if not files:
            raise BagError(f'{path}: metadata.yaml lists no storage files')
        return path, files, metadata
    files = sorted(path.glob('*.mcap'))
    if not files:
        raise BagError(f'{path} is not a bag: it has neither metadata.yaml nor an .mcap file')
    return path, files, None
