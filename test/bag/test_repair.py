"""Interrupted recordings, truncated files, repair, and bad input (no ROS)."""
from __future__ import annotations

import os
import shutil
import signal
import struct

import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from projective_servo.bag import BagReader, BagWriter, bag_info, qos_profile, repair_bag
from projective_servo.cli import main as cli
from projective_servo.errors import BagError

TS = get_typestore(Stores.ROS2_JAZZY)
T0 = 1_700_000_000_000_000_000


def _string(text):
    return TS.serialize_cdr(TS.types['std_msgs/msg/String'](data=text), 'std_msgs/msg/String')


def _killed_bag(path, n=300):
    """A recording whose process was killed (SIGKILL): chunks on disk, no summary, no metadata.yaml,
    a lock file nobody holds any more. Returns the payloads written, in order."""
    payloads = [_string(f'payload {k:04d}') for k in range(n)]
    pid = os.fork()
    if pid == 0:  # the recorder: writes, then dies without closing anything
        try:
            w = BagWriter(path, chunk_size=1500)
            w.add_topic('/chatter', 'std_msgs/msg/String', [qos_profile(depth=7)])
            w.add_topic('/other', 'std_msgs/msg/String', [qos_profile()])
            for k, data in enumerate(payloads):
                w.write('/chatter' if k % 3 else '/other', data, T0 + k * 1000)
        finally:
            os.kill(os.getpid(), signal.SIGKILL)
    _pid, status = os.waitpid(pid, 0)
    assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL
    return payloads


def test_killed_recording_is_readable_and_repairable(tmp_path):
    bag = tmp_path / 'killed'
    payloads = _killed_bag(bag)
    assert not (bag / 'metadata.yaml').exists()
    reader = BagReader(bag)
    assert not reader.info.complete and any('repair' in p for p in reader.info.problems)
    got = [m.data for m in reader.raw_messages()]
    assert len(got) > 200 and got == payloads[:len(got)]  # every message of every completed chunk
    with pytest.raises((FileNotFoundError, ValueError, OSError)):
        AnyReader([bag]).open()  # rosbags needs the metadata.yaml and the summary: repair first

    report = repair_bag(bag)
    assert report.messages_recovered == len(got) and report.metadata_written
    assert (bag / 'killed_0.mcap.truncated').exists()
    with AnyReader([bag]) as r:
        again = [raw for _c, _t, raw in r.messages()]
        qos = {c.topic: c.ext.offered_qos_profiles for c in r.connections}
    assert again == got
    assert qos['/chatter'][0].depth == 7
    info = bag_info(bag)
    assert info.complete and info.problems == [] and info.message_count == len(got)
    assert repair_bag(bag).changed is False  # finished now: nothing to do


@pytest.mark.parametrize('cut', ['mid_chunk', 'header_only', 'one_byte_short', 'in_record_header'])
def test_truncated_on_disk(tmp_path, cut):
    bag = tmp_path / 'cut'
    with BagWriter(bag, chunk_size=2000) as w:
        w.add_topic('/chatter', 'std_msgs/msg/String', [qos_profile()])
        payloads = [_string(f'm{k}') for k in range(400)]
        for k, p in enumerate(payloads):
            w.write('/chatter', p, T0 + k)
    path = bag / 'cut_0.mcap'
    size = path.stat().st_size
    with open(path, 'rb') as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    per_chunk = [_count_messages(path, c) for c in chunks]
    mid = chunks[len(chunks) // 2]
    new_size = {'mid_chunk': mid.chunk_start_offset + mid.chunk_length // 2,
                'header_only': chunks[0].chunk_start_offset,
                'one_byte_short': size - 1,
                'in_record_header': mid.chunk_start_offset + 4}[cut]
    os.truncate(path, new_size)
    expected = sum(n for c, n in zip(chunks, per_chunk) if c.chunk_start_offset + c.chunk_length <= new_size)

    got = [m.data for m in BagReader(bag).raw_messages()]
    assert got == payloads[:expected]  # exactly the messages of the complete chunks
    if cut == 'one_byte_short':
        assert expected == 400  # only the footer's magic is gone
    repair_bag(bag)
    with AnyReader([bag]) as r:
        assert [raw for _c, _t, raw in r.messages()] == got


def _count_messages(path, chunk_index) -> int:
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk
    with open(path, 'rb') as fh:
        fh.seek(chunk_index.chunk_start_offset + 9)
        chunk = Chunk.read(ReadDataStream(fh))
    return sum(isinstance(r, Message) for r in breakup_chunk(chunk))


def test_a_corrupt_chunk_of_a_killed_recording_is_skipped_not_the_rest(tmp_path):
    bag = tmp_path / 'corrupt'
    payloads = _killed_bag(bag, n=200)
    path = bag / 'corrupt_0.mcap'
    data = bytearray(path.read_bytes())
    chunks, pos = [], 8
    while pos + 9 <= len(data):  # the top-level records: (opcode, length) headers
        opcode, length = struct.unpack_from('<BQ', data, pos)
        if opcode == 0x06:
            chunks.append((pos, length))
        pos += 9 + length
    start, length = chunks[2]
    data[start + 9 + length - 20] ^= 0xFF  # flip a byte in the third chunk's compressed records
    path.write_bytes(bytes(data))
    reader = BagReader(bag)
    got = [bytes(m.data) for m in reader.raw_messages()]
    kept = set(got)
    payloads = [bytes(p) for p in payloads]
    assert len(got) < 200 and got == [p for p in payloads if p in kept]   # in order, only intact ones
    assert [d.index for d in reader.info.damage] == [2]   # that chunk is skipped, the ones after it read
    lost = reader.info.damage[0]
    assert lost.counted and lost.messages == (lost.end_ns - lost.start_ns) // 1000 + 1   # one message per us
    assert payloads.index(got[-1]) > (lost.end_ns - T0) // 1000   # chunks after the damaged one were read
    assert any('is damaged' in p for p in reader.info.problems)


def test_bad_input_gives_clear_errors(tmp_path):
    with pytest.raises(BagError, match='no such bag'):
        BagReader(tmp_path / 'missing')
    (tmp_path / 'empty_dir').mkdir()
    with pytest.raises(BagError, match='neither metadata.yaml nor an .mcap'):
        BagReader(tmp_path / 'empty_dir')
    (tmp_path / 'notes.txt').write_text('hello')
    with pytest.raises(BagError, match='not a bag'):
        BagReader(tmp_path / 'notes.txt')
    zero = tmp_path / 'zero'
    zero.mkdir()
    (zero / 'zero_0.mcap').write_bytes(b'')
    with pytest.raises(BagError, match='empty'):
        BagReader(zero)
    with pytest.raises(BagError, match='nothing to recover'):
        repair_bag(zero)
    junk = tmp_path / 'junk'
    junk.mkdir()
    (junk / 'junk_0.mcap').write_bytes(b'this is not mcap at all')
    with pytest.raises(BagError, match='not an MCAP file'):
        BagReader(junk)
    badmeta = tmp_path / 'badmeta'
    badmeta.mkdir()
    (badmeta / 'metadata.yaml').write_text('just: [unclosed')
    with pytest.raises(BagError, match='metadata.yaml'):
        BagReader(badmeta)
    lost = tmp_path / 'lost'
    lost.mkdir()
    (lost / 'metadata.yaml').write_text(yaml.safe_dump({'rosbag2_bagfile_information': {
        'version': 9, 'storage_identifier': 'mcap', 'relative_file_paths': ['gone_0.mcap']}}))
    with pytest.raises(BagError, match='do not exist'):
        BagReader(lost)


def test_empty_bag_reads_as_empty(tmp_path):
    BagWriter(tmp_path / 'nothing').close()
    info = bag_info(tmp_path / 'nothing')
    assert info.complete and info.message_count == 0 and info.topics == {}
    assert list(BagReader(tmp_path / 'nothing').messages()) == []


def test_cli_info_and_repair(tmp_path, capsys):
    bag = tmp_path / 'cli'
    _killed_bag(bag, n=120)
    assert cli(['bag', 'info', str(bag)]) == 1  # unfinished
    out = capsys.readouterr().out
    assert 'UNFINISHED' in out and '/chatter' in out
    assert cli(['bag', 'repair', str(bag), '--no-backup']) == 0
    out = capsys.readouterr().out
    assert 'messages recovered' in out and not (bag / 'cli_0.mcap.truncated').exists()
    assert cli(['bag', 'info', str(bag)]) == 0
    assert 'finished' in capsys.readouterr().out
    assert cli(['bag', 'info', str(tmp_path / 'nope')]) == 2
    assert 'no such bag' in capsys.readouterr().err
    shutil.rmtree(bag)
