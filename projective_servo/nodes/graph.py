"""Who listens on the ROS graph: a command is published only once the node that acts on it listens.

``publisher.get_subscription_count() > 0`` counts every matched subscriber, the bag recorder
(node :data:`~projective_servo.topics.RECORDER_NODE`, or rosbag2's ``ros2 bag record``, node
``rosbag2_recorder``) too: with a recorder running, a trajectory sent
then could reach only the recorder, before the arm's controller had matched (issue 11). The
calibrator's wait before its first trial motion, ``DemoDriver.move_to`` (``projective-servo
move-to``, the demo's teaching by showing) and the simulator's synchronous start all ask
:func:`listened_to` instead.
"""
from __future__ import annotations

from .. import topics

__all__ = ['RECORDERS', 'listened_to', 'recorder_subscribes']

#: the nodes that record a topic without acting on it: this project's recorder and rosbag2's
RECORDERS = (topics.RECORDER_NODE, 'rosbag2_recorder')


def listened_to(node, publisher) -> bool:
    """A node other than a bag recorder (:data:`RECORDERS`) subscribes to ``publisher``'s topic, and every
    subscription the graph shows has matched the publisher (so a message published now reaches it)."""
    infos = node.get_subscriptions_info_by_topic(publisher.topic_name)
    others = [i for i in infos if i.node_name not in RECORDERS]
    return bool(others) and publisher.get_subscription_count() >= len(infos)


def recorder_subscribes(node, topic: str) -> bool:
    """The bag recorder subscribes to ``topic`` (the graph's view from ``node``)."""
    return any(i.node_name == topics.RECORDER_NODE for i in node.get_subscriptions_info_by_topic(topic))
