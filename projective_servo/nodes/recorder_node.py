"""The bag recorder (executable ``recorder_node``, node ``bag_recorder``).

Subscribes to the configured topics with ``raw=True`` (the serialized CDR bytes, no decoding),
and writes them into a rosbag2 bag in MCAP storage (:mod:`projective_servo.bag.writer`) through a
bounded queue and a writer thread. ``topics`` empty = every topic on the graph; the graph is
re-examined every ``discovery_period`` seconds so that topics appearing later are recorded too.
A topic is subscribed once it has a publisher, with a QoS that matches all of its publishers (as
``ros2 bag record`` does); their offered profiles go into the bag's metadata.

A message's log time is when the middleware received it (rmw's ``received_timestamp``, as ``ros2 bag
record`` takes it), not when its callback ran; with ``use_sim_time`` it is this node's (simulated)
clock at the callback.

SIGINT / SIGTERM finish the bag (summary, index, ``metadata.yaml``). The queue never blocks the
callbacks: a message that does not fit is dropped and counted. ``~/status``
(diagnostic_msgs/DiagnosticStatus) reports messages, bytes and drops per topic and in total
(level WARN once anything was dropped); the drops are also logged when the bag is finished and
written into its ``metadata.yaml`` (``custom_data``: ``recorder_dropped_messages`` and
``recorder_dropped_messages:TOPIC``).
"""
from __future__ import annotations

import importlib
import os
import time
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from .. import topics
from ..bag.msgdefs import UnknownTypeError
from ..bag.writer import BagWriter, QueuedBagWriter, qos_profile
from ..errors import BagError
from ..settings import setting
from .conversions import status_msg
from .parameters import NodeParameters
from .running import run_node

__all__ = ['CONFIG_OVERRIDES', 'NODE_NAME', 'SETTINGS', 'RecorderNode', 'RecorderSettings', 'default_bag_name',
           'main', 'offered_profile']

NODE_NAME = topics.RECORDER_NODE


def default_bag_name() -> str:
    """``rosbag2_YYYY_MM_DD-HH_MM_SS`` (local time), the name ``ros2 bag record`` picks."""
    return time.strftime('rosbag2_%Y_%m_%d-%H_%M_%S')


def offered_profile(qos) -> dict:
    """An rclpy QoSProfile (as reported for a publisher) -> the complete dict rosbag2 records."""
    return qos_profile(history=int(qos.history), depth=qos.depth, reliability=int(qos.reliability),
                       durability=int(qos.durability), deadline=qos.deadline.nanoseconds,
                       lifespan=qos.lifespan.nanoseconds, liveliness=int(qos.liveliness),
                       liveliness_lease_duration=qos.liveliness_lease_duration.nanoseconds,
                       avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions)


def _message_class(msgtype: str):
    pkg, ns, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.{ns}'), name)


COMPRESSIONS = ('zstd', 'lz4', 'none')


@dataclass(frozen=True)
class RecorderSettings:
    """The recorder's settings (each one ROS parameter; see projective_servo.settings)."""

    output: str = setting('', 'bag directory to create (must not exist); empty = rosbag2_<date-time> in the '
                          'working directory', read_only=True)
    topics: tuple = setting((), 'topics to record; [] = every topic on the graph (new ones picked up)',
                            kind='str[]', read_only=True)
    exclude_topics: tuple = setting((), 'topics never recorded', kind='str[]', read_only=True)
    discovery_period: float = setting(0.5, 'seconds between looks at the graph for new topics/publishers',
                                      range=(0.05, 60.0))
    status_period: float = setting(1.0, 'seconds between ~/status messages', range=(0.05, 60.0))
    chunk_size: int = setting(786432, 'uncompressed MCAP chunk size in bytes', range=(4096, 2 ** 30),
                              read_only=True)
    compression: str = setting('zstd', 'chunk compression: zstd, lz4 or none', read_only=True)
    max_queue_bytes: int = setting(512 * 2 ** 20, 'bytes waiting for the writer thread at most; beyond, messages '
                                   'are dropped (and counted)', range=(2 ** 16, 2 ** 40), read_only=True)
    max_queue_messages: int = setting(20000, 'messages waiting for the writer thread at most', range=(1, 10 ** 7),
                                      read_only=True)
    flush_period: float = setting(1.0, 'seconds after which a partly filled chunk is written out anyway (bounds '
                                  'what a crash can lose); 0 = only full chunks', range=(0.0, 3600.0),
                                  read_only=True)
    qos_depth: int = setting(100, 'history depth of the recording subscriptions', range=(1, 10000),
                             read_only=True)

    def __post_init__(self):
        if self.compression not in COMPRESSIONS:
            raise BagError(f'compression: expected zstd, lz4 or none, got {self.compression!r}')


# SETTINGS, CONFIG_OVERRIDES and the NodeParameters of __init__: the node-module contract, alike in every
# node on purpose (ARCHITECTURE.md, "A new node"; `duplicates` pairs them)
#: the settings classes the node's parameters are declared from
SETTINGS = (RecorderSettings,)
#: values of config/recorder_node.yaml that differ from the declared defaults on purpose (none)
CONFIG_OVERRIDES: dict = {}


class RecorderNode(Node):
    """Records topics into a rosbag2 MCAP bag; see the module docstring."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self.parameters = NodeParameters(self, SETTINGS, apply=self._apply_settings)
        self.settings = settings = self.parameters.get(RecorderSettings)
        output = settings.output or default_bag_name()
        self.topics = [self._resolve(t) for t in settings.topics if t]
        self.exclude = {self._resolve(t) for t in settings.exclude_topics if t}
        writer = BagWriter(output, chunk_size=settings.chunk_size, compression=settings.compression)
        self.bag = QueuedBagWriter(writer, max_queue_bytes=settings.max_queue_bytes,
                                   max_queue_messages=settings.max_queue_messages,
                                   flush_period=settings.flush_period)
        self.bag_path = writer.path
        self._recording: dict[str, object] = {}
        self._skipped: dict[str, str] = {}
        self._status_pub = self.create_publisher(DiagnosticStatus, topics.STATUS, 10)
        self._discovery = self.create_timer(settings.discovery_period, self.discover)
        self._status_timer = self.create_timer(settings.status_period, self.publish_status)
        self._finished = False
        self.get_logger().info(f'recording {"all topics" if not self.topics else self.topics} '
                               f'into {os.path.abspath(self.bag_path)}')
        self.discover()

    # -- parameters --------------------------------------------------------------------------
    def _apply_settings(self, values: dict, changed: dict) -> None:
        self.settings = values[RecorderSettings]
        if 'discovery_period' in changed[RecorderSettings]:
            self.destroy_timer(self._discovery)
            self._discovery = self.create_timer(self.settings.discovery_period, self.discover)
        if 'status_period' in changed[RecorderSettings]:
            self.destroy_timer(self._status_timer)
            self._status_timer = self.create_timer(self.settings.status_period, self.publish_status)

    def _resolve(self, topic: str) -> str:
        try:
            return self.resolve_topic_name(topic)
        except Exception:  # noqa: BLE001 - an unresolvable name: keep it absolute as given
            return topic if topic.startswith('/') else '/' + topic

    # -- discovery and recording -------------------------------------------------------------
    def _wanted(self, topic: str) -> bool:
        if topic in self.exclude or topic in self._recording or topic in self._skipped:
            return False
        if self.topics:
            return topic in self.topics
        return not any(part.startswith('_') for part in topic.split('/'))  # hidden topics

    def discover(self) -> None:
        """Subscribe to every wanted topic that has publishers and is not recorded yet."""
        if self._finished:
            return
        for topic, types in self.get_topic_names_and_types():
            if not self._wanted(topic):
                continue
            if len(types) != 1:
                self._skip(topic, f'it has several types {types}')
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue  # subscribe when someone publishes (and offers a QoS)
            self._subscribe(topic, types[0], publishers)

    def _skip(self, topic: str, why: str) -> None:
        self._skipped[topic] = why
        self.get_logger().warning(f'not recording {topic}: {why}')

    def _subscribe(self, topic: str, msgtype: str, publishers) -> None:
        try:
            msg_class = _message_class(msgtype)
        except (ImportError, AttributeError, ValueError) as exc:
            self._skip(topic, f'its type {msgtype} is not installed ({exc})')
            return
        offered = [offered_profile(p.qos_profile) for p in publishers]
        hashes = {str(p.topic_type_hash) for p in publishers} - {''}
        type_hash = hashes.pop() if len(hashes) == 1 and next(iter(hashes)).startswith('RIHS01_') else None
        try:
            self.bag.add_topic(topic, msgtype, offered, type_hash=type_hash)
        except UnknownTypeError as exc:
            self._skip(topic, str(exc))
            return
        except BagError as exc:
            self._skip(topic, str(exc))
            return
        reliable = all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in publishers)
        latched = all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publishers)
        qos = QoSProfile(depth=self.settings.qos_depth,
                         reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
        put, clock = self.bag.put, self.get_clock()

        def callback(data: bytes, info: dict, topic=topic):
            # the log time is when the middleware received the message, as rosbag2 records it, not when the
            # executor got round to this callback: under load the callbacks run late, /clock's by a backlog of
            # its messages, and the bag's latencies came out negative. On this node's clock instead with
            # simulated time (the middleware's stamps are on the system clock) or when the middleware gives none
            received = 0 if clock.ros_time_is_active else info.get('received_timestamp', 0)
            put(topic, data, received if received > 0 else clock.now().nanoseconds)

        self._recording[topic] = self.create_subscription(msg_class, topic, callback, qos, raw=True)
        self.get_logger().info(f'recording {topic} [{msgtype}]')

    # -- status ------------------------------------------------------------------------------
    def status(self) -> DiagnosticStatus:
        """Current figures as a DiagnosticStatus (OK; WARN once anything was dropped; ERROR on a
        writer failure)."""
        stats = self.bag.stats()
        queued_msgs, queued_bytes = self.bag.queued
        drops = sum(s.drops for s in stats.values())
        values = [('bag', self.bag_path), ('topics', len(self._recording)),
                  ('messages', sum(s.messages for s in stats.values())),
                  ('bytes', sum(s.bytes for s in stats.values())),
                  ('drops', drops), ('queue_messages', queued_msgs), ('queue_bytes', queued_bytes)]
        for topic in sorted(stats):
            s = stats[topic]
            values += [(f'{topic}/messages', s.messages), (f'{topic}/bytes', s.bytes), (f'{topic}/drops', s.drops)]
        values += [(f'{topic}/skipped', why) for topic, why in sorted(self._skipped.items())]
        if self.bag.error is not None:
            level, message = DiagnosticStatus.ERROR, f'writer failed: {self.bag.error}'
        elif drops:
            level, message = DiagnosticStatus.WARN, f'recording; {drops} messages dropped (queue full)'
        else:
            level, message = DiagnosticStatus.OK, f'recording {len(self._recording)} topics'
        return status_msg(self.get_fully_qualified_name(), level, message, values, hardware_id='')

    def publish_status(self) -> None:
        if not self._finished:
            self._status_pub.publish(self.status())

    def destroy_node(self):
        self.finish()           # the bag is closed whatever ended the node
        return super().destroy_node()

    def finish(self) -> None:
        """Stop recording and close the bag (summary, index, metadata.yaml). Idempotent."""
        if self._finished:
            return
        self._finished = True
        for sub in self._recording.values():
            try:
                self.destroy_subscription(sub)
            except Exception:  # noqa: BLE001, S110 - context already shut down: subscriptions are gone
                pass
        try:
            self.bag.close()
        except BagError as exc:
            self.get_logger().error(str(exc))
        stats = self.bag.stats()  # after the queue was drained: the final figures
        drops = sum(s.drops for s in stats.values())
        total = sum(s.messages for s in stats.values())
        per_topic = ', '.join(f'{t} {s.drops}' for t, s in sorted(stats.items()) if s.drops)
        if drops:
            try:
                self.get_logger().warning(f'{drops} messages were dropped (writer queue full): {per_topic}; '
                                          'see custom_data recorder_dropped_messages in metadata.yaml')
            except Exception:  # noqa: BLE001, S110 - logging already finalized: the print below says it
                pass
        print(f'[bag_recorder] closed {self.bag_path}: {total} messages, {drops} dropped'
              + (f' ({per_topic})' if drops else ''), flush=True)


def main(args=None) -> int:
    return run_node(RecorderNode, NODE_NAME, args)


if __name__ == '__main__':
    raise SystemExit(main())
