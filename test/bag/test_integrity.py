"""Bags being recorded, damaged in the middle, or cut: detected, reported, repaired (no ROS)."""
from __future__ import annotations

import os
import signal

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from projective_servo.bag import BagReader, BagWriter, bag_info, qos_profile, repair_bag
from projective_servo.bag.writer import LOCK_NAME
from projective_servo.cli import main as cli
from projective_servo.errors import BagError

TS = get_typestore(Stores.ROS2_JAZZY)
T0 = 1_700_000_000_000_000_000
TOPICS = ('/a', '/b')


def _string(text):
    return TS.serialize_cdr(TS.types['std_msgs/msg/String'](data=text), 'std_msgs/msg/String')


def _payloads(n):
    return [(TOPICS[k % 2], _string(f'message {k:05d} ' + 'x' * (k % 17))) for k in range(n)]


def _write(path, n=3000, chunk_size=4000):
    payloads = _payloads(n)
    with BagWriter(path, chunk_size=chunk_size) as w:
        for topic in TOPICS:
            w.add_topic(topic, 'std_msgs/msg/String', [qos_profile()])
        for k, (topic, data) in enumerate(payloads):
            w.write(topic, data, T0 + k * 1000)
    return payloads


def _chunk_spans(path):
    """[(start, end, [message log times])] of every chunk of a finished file, in file order."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk
    with open(path, 'rb') as fh:
        indexes = sorted(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
        out = []
        for ci in indexes:
            fh.seek(ci.chunk_start_offset + 9)
            records = breakup_chunk(Chunk.read(ReadDataStream(fh)))
            out.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length,
                        [r.log_time for r in records if isinstance(r, Message)]))
    return out


def _overwrite_middle(path, nbytes=4096, seed=3):
    size = path.stat().st_size
    at = size // 2
    with open(path, 'r+b') as fh:
        fh.seek(at)
        fh.write(np.random.default_rng(seed).integers(0, 256, nbytes, dtype=np.uint8).tobytes())
    return at, at + nbytes


def test_corruption_in_the_middle_is_found_reported_and_repaired(tmp_path, capsys):
    bag = tmp_path / 'hurt'
    payloads = _write(bag)
    mcap = bag / 'hurt_0.mcap'
    spans = _chunk_spans(mcap)
    lo, hi = _overwrite_middle(mcap)
    hit = [k for k, (a, b, _t) in enumerate(spans) if a < hi and b > lo]
    lost_times = {t for k in hit for t in spans[k][2]}
    intact = [p for k, p in enumerate(payloads) if T0 + k * 1000 not in lost_times]
    assert hit and 0 < len(lost_times) < len(payloads)

    info = bag_info(bag)
    assert info.state == 'damaged' and not info.problems == []
    assert [d.index for d in info.damage] == hit  # which chunks
    assert sum(info.missing.values()) == len(lost_times)  # how many messages
    assert any(f'chunk {hit[0]}' in p for p in info.problems)
    got = [m.data for m in BagReader(bag).raw_messages()]
    assert got == [p for _t, p in intact]  # every intact chunk, in order

    assert cli(['bag', 'info', str(bag)]) == 1
    out = capsys.readouterr().out
    assert 'DAMAGED' in out and f'chunk {hit[0]}' in out
    assert cli(['bag', 'repair', str(bag)]) == 0
    out = capsys.readouterr().out
    assert f'{len(intact)} messages recovered' in out and f'{len(lost_times)} message' in out
    assert (bag / 'hurt_0.mcap.damaged').exists()  # the original is kept
    with AnyReader([bag]) as r:
        assert [raw for _c, _t, raw in r.messages()] == [p for _t, p in intact]
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['custom_data']['repair_unreadable_messages'] == str(len(lost_times))
    assert bag_info(bag).state == 'finished'


def test_bag_cut_at_half_is_partial_and_says_what_is_missing(tmp_path):
    bag = tmp_path / 'cut'
    payloads = _write(bag)
    mcap = bag / 'cut_0.mcap'
    spans = _chunk_spans(mcap)
    os.truncate(mcap, mcap.stat().st_size // 2)
    kept = sum(len(t) for a, b, t in spans if b <= mcap.stat().st_size)
    info = bag_info(bag)
    assert info.state == 'partial'
    assert sum(info.missing.values()) == len(payloads) - kept
    assert set(info.missing) == set(TOPICS)
    assert any(p.startswith('messages missing') and f'{len(payloads) - kept} of the {len(payloads)}' in p
               for p in info.problems)


def _recorder(path, go_on, done):
    """A child process recording into ``path``: writes, tells ``done``, waits for ``go_on``, closes."""
    pid = os.fork()
    if pid:
        return pid
    try:
        w = BagWriter(path, chunk_size=1500)
        w.add_topic('/a', 'std_msgs/msg/String', [qos_profile()])
        for k in range(300):
            w.write('/a', _string(f'live {k}'), T0 + k)
        os.write(done, b'x')
        os.read(go_on, 1)
        w.close()
    finally:
        os._exit(0)


def test_repair_refuses_a_bag_still_being_recorded(tmp_path, capsys):
    bag = tmp_path / 'live'
    go_r, go_w = os.pipe()
    done_r, done_w = os.pipe()
    pid = _recorder(bag, go_r, done_w)
    try:
        os.read(done_r, 1)
        before = sorted(p.name for p in bag.iterdir())
        with pytest.raises(BagError, match=f'being recorded.*held by process {pid}'):
            repair_bag(bag)
        assert cli(['bag', 'repair', str(bag)]) == 2
        assert 'still being written' in capsys.readouterr().err
        assert sorted(p.name for p in bag.iterdir()) == before  # nothing renamed under the writer
        assert bag_info(bag).state == 'recording'
        assert cli(['bag', 'info', str(bag)]) == 1
        assert 'RECORDING' in capsys.readouterr().out
    finally:
        os.write(go_w, b'x')
        os.waitpid(pid, 0)
    assert not (bag / LOCK_NAME).exists()
    assert bag_info(bag).state == 'finished' and repair_bag(bag).changed is False


def test_repair_refuses_a_file_another_process_holds_open(tmp_path):
    bag = tmp_path / 'held'
    pid = os.fork()
    if pid == 0:  # a recorder killed: its lock is stale, its file unfinished
        w = BagWriter(bag, chunk_size=1500)
        w.add_topic('/a', 'std_msgs/msg/String', [qos_profile()])
        for k in range(300):
            w.write('/a', _string(f'k {k}'), T0 + k)
        os.kill(os.getpid(), signal.SIGKILL)
    os.waitpid(pid, 0)
    assert (bag / LOCK_NAME).exists()  # left behind by the killed recorder, but nobody holds it
    with open(bag / 'held_0.mcap', 'rb'):  # someone still has the file open
        with pytest.raises(BagError, match=f'open in process {os.getpid()}'):
            repair_bag(bag)
        assert not (bag / 'held_0.mcap.truncated').exists()
    report = repair_bag(bag)  # closed now: repaired, the stale lock removed
    assert report.messages_recovered > 200 and not (bag / LOCK_NAME).exists()


@pytest.fixture(scope='module')
def small_chunk_run(tmp_path_factory):
    from sim_bridge.testing.run_bag import write_run_bag
    return write_run_bag(tmp_path_factory.mktemp('run') / 'bag', np.random.default_rng(11), chunk_size=8000)


def test_analyze_says_a_cut_bag_is_partial_and_what_it_could_do(small_chunk_run, tmp_path, capsys):
    import json
    import shutil
    bag = tmp_path / 'cut'
    shutil.copytree(small_chunk_run.path, bag)
    mcap = bag / 'bag_0.mcap'
    os.truncate(mcap, mcap.stat().st_size // 2)
    assert cli(['analyze', str(bag), '--out', str(tmp_path / 'out')]) == 1  # partial: not a clean analysis
    summary = json.loads((tmp_path / 'out' / 'summary.json').read_text())
    state = summary['bag_state']
    assert state['state'] == 'partial'
    assert state['missing_messages']['/joint_velocity_controller/commands'] == small_chunk_run.commands
    assert summary['coverage']['acquisition'] == 'done' and summary['coverage']['calibration'] == 'done'
    assert 'no servo phase' in summary['coverage']['servo'] and 'the bag is partial' in summary['coverage']['servo']
    report = (tmp_path / 'out' / 'report.md').read_text()
    assert '## Bag state: partial' in report and 'messages missing' in report
    assert '## What this analysis covers' in report


def test_analyze_reports_damage_and_analyses_what_is_intact(small_chunk_run, tmp_path):
    import shutil

    from projective_servo.commands.analyze import analyze
    bag = tmp_path / 'hurt'
    shutil.copytree(small_chunk_run.path, bag)
    _overwrite_middle(bag / 'bag_0.mcap')
    truth = bag_info(small_chunk_run.path)
    summary = analyze(bag, tmp_path / 'out', log=lambda *_: None)
    state = summary['bag_state']
    assert state['state'] == 'damaged' and state['damaged_chunks']
    readable = sum(1 for _m in BagReader(bag).raw_messages())
    assert sum(state['missing_messages'].values()) == truth.message_count - readable  # exact, every topic
    assert summary['acquisition']['views'] == small_chunk_run.observations.n_views
    assert summary['calibration']['rms_px'] < 1.0
    assert summary['servo']['commands'] == small_chunk_run.commands


def test_calibrate_from_a_cut_bag_says_so(small_chunk_run, tmp_path, capsys):
    import shutil
    bag = tmp_path / 'cut'
    shutil.copytree(small_chunk_run.path, bag)
    os.truncate(bag / 'bag_0.mcap', (bag / 'bag_0.mcap').stat().st_size // 2)
    assert cli(['calibrate', '--bag', str(bag), '--out', str(tmp_path / 'MODEL.yaml'), '--quiet']) == 0
    assert 'warning: the bag is partial: messages missing' in capsys.readouterr().err
