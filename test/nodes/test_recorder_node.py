"""bag_recorder: records known streams exactly (checked with rosbags and mcap_ros2), reports on
~/status, finishes the bag on SIGTERM, and leaves a repairable bag after SIGKILL."""
from __future__ import annotations

import signal
import time
from contextlib import contextmanager

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticStatus
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import String

from projective_servo.bag import BagReader, repair_bag
from projective_servo.errors import BagError
from projective_servo.launching import NodeProcess
from projective_servo.nodes.recorder_node import RecorderNode
from projective_servo.testing import spin_until

RELIABLE = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)


def _status_values(msg: DiagnosticStatus) -> dict:
    return {kv.key: kv.value for kv in msg.values}


def _messages(rng, n):
    """n of each: String, JointState (stamped), small rgb8 Image (stamped)."""
    out = []
    for k in range(n):
        js = JointState(name=['j1', 'j2'], position=[0.01 * k, -0.02 * k], velocity=[0.0, 1.0])
        js.header.stamp.sec, js.header.stamp.nanosec = 40 + k, 5 * k
        img = Image(height=12, width=16, encoding='rgb8', step=48)
        img.header.stamp.sec, img.header.stamp.nanosec = 40 + k, 7
        img.header.frame_id = 'left'
        img.data = rng.integers(0, 255, 12 * 16 * 3, dtype=np.uint8).tobytes()
        out += [('/chatter', String(data=f'hello {k}')), ('/joint_states', js),
                ('/stereo/left/image_raw', img)]
    return out


class _Harness:
    """Publishers for the test topics and a ~/status listener, in the test's context."""

    def __init__(self, context, topics):
        self.node = Node('bag_test_driver', context=context)
        types = {'/chatter': String, '/joint_states': JointState, '/stereo/left/image_raw': Image}
        self.pubs = {t: self.node.create_publisher(types[t], t, RELIABLE) for t in topics}
        self.status = []
        self.node.create_subscription(DiagnosticStatus, '/bag_recorder/status', self.status.append, 10)
        # what went over the wire, seen by an independent raw subscriber (rclpy's
        # serialize_message pads differently from the DDS wire, so it is no reference)
        self.wire = {t: [] for t in topics}
        for t in topics:
            self.node.create_subscription(types[t], t, self.wire[t].append, RELIABLE, raw=True)

    def matched(self):
        """Both the recorder and the wire listener are matched on every topic."""
        return all(p.get_subscription_count() >= 2 for p in self.pubs.values())

    def last_values(self):
        return _status_values(self.status[-1]) if self.status else {}


def _decoded_mcap_ros2(path):
    with open(path, 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        return [(c.topic, bytes(m.data), m.publish_time, d)
                for _s, c, m, d in reader.iter_decoded_messages(log_time_order=True)]


def test_records_known_stream_exactly(ros_context, tmp_path):
    rng = np.random.default_rng(7)
    out = tmp_path / 'run_bag'
    topics = ['/chatter', '/joint_states', '/stereo/left/image_raw']
    recorder = RecorderNode(context=ros_context, parameter_overrides=[
        Parameter('output', value=str(out)), Parameter('topics', value=topics),
        Parameter('status_period', value=0.1), Parameter('discovery_period', value=0.1)])
    h = _Harness(ros_context, topics)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(recorder)
    ex.add_node(h.node)
    try:
        assert spin_until(ex, h.matched, 15), 'recorder never subscribed'
        sent = _messages(rng, 25)
        for topic, msg in sent:
            h.pubs[topic].publish(msg)
        assert spin_until(ex, lambda: h.last_values().get('messages') == str(len(sent))
                          and sum(map(len, h.wire.values())) == len(sent), 15), h.last_values()
        values = h.last_values()
        for topic in topics:
            assert values[f'{topic}/messages'] == '25'
            assert values[f'{topic}/bytes'] == str(sum(map(len, h.wire[topic])))
            assert values[f'{topic}/drops'] == '0'
        assert h.status[-1].level == DiagnosticStatus.OK
    finally:
        recorder.finish()
        ex.shutdown()
        recorder.destroy_node()
        h.node.destroy_node()

    expected = h.wire
    with AnyReader([out]) as reader:
        got = {t: [] for t in topics}
        for c, _ts, raw in reader.messages():
            got[c.topic].append(raw)
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    assert got == expected
    assert qos['/chatter'][0].reliability.name == 'RELIABLE'

    rows = _decoded_mcap_ros2(out / 'run_bag_0.mcap')
    assert {t: [r[1] for r in rows if r[0] == t] for t in topics} == expected
    for topic, _raw, publish_time, d in rows:
        if topic != '/chatter':  # stamped: publish_time is the header stamp
            assert publish_time == d.header.stamp.sec * 10**9 + d.header.stamp.nanosec
    decoded = {t: [r[3] for r in rows if r[0] == t] for t in topics}
    assert [d.data for d in decoded['/chatter']] == [m.data for t, m in sent if t == '/chatter']
    assert [list(d.position) for d in decoded['/joint_states']] == [
        list(m.position) for t, m in sent if t == '/joint_states']
    assert [bytes(d.data) for d in decoded['/stereo/left/image_raw']] == [
        bytes(m.data) for t, m in sent if t == '/stereo/left/image_raw']
    meta = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == 75 and meta['version'] == 9


def test_a_message_is_logged_when_it_was_received_not_when_its_callback_ran(ros_context, tmp_path):
    """Messages that wait 2 s for the recorder's executor (a loaded machine runs callbacks late) are logged at their
    receipt by the middleware, as rosbag2 logs them: the demo's bag had /clock logged up to 0.6 s after the
    commands that answered its frames (stamp -> command latency median -621 ms)."""
    out = tmp_path / 'late'
    recorder = RecorderNode(context=ros_context, parameter_overrides=[
        Parameter('output', value=str(out)), Parameter('topics', value=['/chatter']),
        Parameter('discovery_period', value=0.1)])
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(recorder)
    talker = Node('late_talker', context=ros_context)
    pub = talker.create_publisher(String, '/chatter', RELIABLE)
    try:
        assert spin_until(ex, lambda: pub.get_subscription_count() > 0, 15)
        published = time.time_ns()
        for k in range(5):
            pub.publish(String(data=f'waiting {k}'))
        time.sleep(2.0)                                      # the executor is busy elsewhere
        spun = time.time_ns()
        assert spin_until(ex, lambda: recorder.bag.stats().get('/chatter') is not None
                          and recorder.bag.stats()['/chatter'].messages == 5, 10)
    finally:
        recorder.finish()
        ex.shutdown()
        recorder.destroy_node()
        talker.destroy_node()
    logged = np.array([m.log_time for m in BagReader(out).messages(['/chatter'])])
    assert len(logged) == 5
    assert (logged >= published - 10**8).all() and (logged < published + 10**9).all(), (logged - published) / 1e9
    assert (logged < spun).all()


def test_all_topics_picks_up_new_ones(ros_context, tmp_path):
    out = tmp_path / 'all'
    recorder = RecorderNode(context=ros_context, parameter_overrides=[
        Parameter('output', value=str(out)), Parameter('discovery_period', value=0.1),
        Parameter('exclude_topics', value=['/rosout'])])
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(recorder)
    late = Node('late_publisher', context=ros_context)
    ex.add_node(late)
    try:
        ex.spin_once(timeout_sec=0.3)
        pub = late.create_publisher(String, '/appeared_later', RELIABLE)
        assert spin_until(ex, lambda: pub.get_subscription_count() > 0, 15)
        for k in range(5):
            pub.publish(String(data=f'late {k}'))
        assert spin_until(ex, lambda: recorder.bag.stats().get('/appeared_later') is not None
                          and recorder.bag.stats()['/appeared_later'].messages == 5, 10)
    finally:
        recorder.finish()
        ex.shutdown()
        recorder.destroy_node()
        late.destroy_node()
    reader = BagReader(out)
    assert [m.msg.data for m in reader.messages(['/appeared_later'])] == [f'late {k}' for k in range(5)]
    assert '/rosout' not in reader.info.topics


def test_drops_are_counted_reported_and_kept_in_the_bag(ros_context, tmp_path):
    """A writer slower than the stream and a queue of one message: what does not fit is dropped,
    and every message sent is accounted for (written or counted), on ~/status (WARN) and in the
    finished bag's metadata."""
    out = tmp_path / 'lossy'
    n = 50  # < qos_depth: the recorder's subscription itself loses nothing
    recorder = RecorderNode(context=ros_context, parameter_overrides=[
        Parameter('output', value=str(out)), Parameter('topics', value=['/chatter']),
        Parameter('status_period', value=0.1), Parameter('discovery_period', value=0.1),
        Parameter('max_queue_messages', value=1)])
    write = recorder.bag.writer.write

    def slow_write(*args, **kw):  # a disk that cannot keep up
        time.sleep(0.05)
        return write(*args, **kw)

    recorder.bag.writer.write = slow_write
    h = _Harness(ros_context, ['/chatter'])
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(recorder)
    ex.add_node(h.node)

    def accounted():
        v = h.last_values()
        return (len(h.wire['/chatter']) == n and v.get('queue_messages') == '0'
                and int(v.get('messages', -1)) + int(v.get('drops', 0)) == n)

    try:
        assert spin_until(ex, h.matched, 15), 'recorder never subscribed'
        for k in range(n):
            h.pubs['/chatter'].publish(String(data=f'burst {k}'))
        assert spin_until(ex, accounted, 20), h.last_values()
        values, status = h.last_values(), h.status[-1]
    finally:
        recorder.finish()
        ex.shutdown()
        recorder.destroy_node()
        h.node.destroy_node()
    drops, written = int(values['/chatter/drops']), int(values['/chatter/messages'])
    assert drops > 0 and written > 0 and drops + written == n
    assert values['drops'] == str(drops)
    assert status.level == DiagnosticStatus.WARN and f'{drops} messages dropped' in status.message
    meta = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == written
    assert meta['custom_data']['recorder_dropped_messages'] == str(drops)
    assert meta['custom_data']['recorder_dropped_messages:/chatter'] == str(drops)
    with AnyReader([out]) as reader:  # custom data is str -> str, as rosbag2's readers expect
        got = [reader.deserialize(raw, c.msgtype).data for c, _t, raw in reader.messages()]
    sent = [f'burst {k}' for k in range(n)]
    assert len(got) == written and got == [s for s in sent if s in set(got)]  # a subsequence, in order


def _recorder_process(tmp_path, out, *extra):
    return NodeProcess('projective_servo.nodes.recorder_node', '--ros-args', '-p', f'output:={out}',
                       '-p', 'topics:=[/chatter]', '-p', 'status_period:=0.1', '-p', 'discovery_period:=0.1',
                       *extra, log_path=tmp_path / 'recorder.log')


@contextmanager
def _chatter_recorded(ros_context, proc, count: int, prefix: str):
    """``count`` /chatter messages ``f'{prefix}{k}'`` published to the recorder process ``proc`` and counted
    by it; yields the executor. On exit the process is killed if it still runs and the harness closed."""
    h = _Harness(ros_context, ['/chatter'])
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(h.node)
    try:
        assert spin_until(ex, h.matched, 30), proc.output()
        for k in range(count):
            h.pubs['/chatter'].publish(String(data=f'{prefix}{k}'))
        assert spin_until(ex, lambda: h.last_values().get('/chatter/messages') == str(count), 15), proc.output()
        yield ex
    finally:
        proc.stop(signal.SIGKILL)
        ex.shutdown()
        h.node.destroy_node()


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT])
def test_signal_finishes_the_bag(ros_context, tmp_path, sig):
    out = tmp_path / 'signalled'
    proc = _recorder_process(tmp_path, out)
    with _chatter_recorded(ros_context, proc, 40, 'n'):
        rc = proc.stop(sig, timeout=20)
    assert rc == 0, proc.output()
    assert (out / 'metadata.yaml').is_file(), proc.output()
    with AnyReader([out]) as reader:
        got = [reader.deserialize(raw, c.msgtype).data for c, _t, raw in reader.messages()]
    assert got == [f'n{k}' for k in range(40)]


def _messages_on_disk(bag) -> int:
    """Messages readable from the completed chunks of a bag being written (-1: nothing readable yet)."""
    try:
        return sum(1 for _ in BagReader(bag).raw_messages())
    except (BagError, OSError):
        return -1


def test_sigkill_leaves_completed_chunks_and_repair_rebuilds(ros_context, tmp_path):
    out = tmp_path / 'killed'
    proc = _recorder_process(tmp_path, out, '-p', 'flush_period:=0.1')
    with _chatter_recorded(ros_context, proc, 60, 'k') as ex:
        # the writer finishes a partial chunk flush_period after writing: wait until all 60 are on disk
        assert spin_until(ex, lambda: _messages_on_disk(out) == 60, 15), (_messages_on_disk(out), proc.output())
        proc.stop(signal.SIGKILL)
    assert not (out / 'metadata.yaml').exists()
    reader = BagReader(out)
    assert not reader.info.complete
    assert [m.msg.data for m in reader.messages(['/chatter'])] == [f'k{k}' for k in range(60)]
    report = repair_bag(out)
    assert report.messages_recovered == 60
    with AnyReader([out]) as r:
        assert [r.deserialize(raw, c.msgtype).data for c, _t, raw in r.messages()] == [f'k{k}' for k in range(60)]


def test_topic_of_unknown_type_is_skipped_and_reported(ros_context, tmp_path, monkeypatch):
    import projective_servo.bag.writer as writer_module
    from projective_servo.bag.msgdefs import UnknownTypeError

    real = writer_module.message_definition

    def no_string_definition(msgtype):
        if msgtype == 'std_msgs/msg/String':
            raise UnknownTypeError('no .msg definition for std_msgs/msg/String (test)')
        return real(msgtype)

    monkeypatch.setattr(writer_module, 'message_definition', no_string_definition)
    out = tmp_path / 'unknown'
    recorder = RecorderNode(context=ros_context, parameter_overrides=[
        Parameter('output', value=str(out)), Parameter('topics', value=['/chatter', '/joint_states']),
        Parameter('status_period', value=0.1), Parameter('discovery_period', value=0.1)])
    h = _Harness(ros_context, ['/chatter', '/joint_states'])
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(recorder)
    ex.add_node(h.node)
    try:
        assert spin_until(ex, lambda: h.pubs['/joint_states'].get_subscription_count() >= 2
                          and '/chatter/skipped' in h.last_values(), 15), h.last_values()
        for k in range(5):
            h.pubs['/chatter'].publish(String(data=f'x{k}'))
            h.pubs['/joint_states'].publish(JointState(name=['a'], position=[float(k)]))
        assert spin_until(ex, lambda: h.last_values().get('/joint_states/messages') == '5', 15), h.last_values()
        assert 'std_msgs/msg/String' in h.last_values()['/chatter/skipped']
        assert h.pubs['/chatter'].get_subscription_count() == 1  # only the wire listener: not subscribed
    finally:
        recorder.finish()
        ex.shutdown()
        recorder.destroy_node()
        h.node.destroy_node()
    info = BagReader(out).info
    assert '/chatter' not in info.topics and info.topics['/joint_states'].message_count == 5
