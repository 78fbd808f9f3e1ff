"""rosbag2 bags in MCAP storage, without ROS: writing, reading, repairing, extracting run data.

* :mod:`.writer` -- :class:`BagWriter` (synchronous) and :class:`QueuedBagWriter` (bounded queue
  + writer thread, drops counted), laid out as ``ros2 bag record -s mcap`` does (Jazzy, metadata v9).
* :mod:`.reader` -- :class:`BagReader` / :func:`bag_info`: topics, raw CDR messages, decoded messages
  (rosbags' deserializer); unfinished (killed) recordings are readable chunk by chunk; damaged
  chunks (:class:`ChunkDamage`), messages missing against metadata.yaml and a live recorder
  (:func:`recording_holder`) are reported in :class:`BagInfo` (``state``).
* :mod:`.repair` -- :func:`repair_bag`: index, summary and metadata.yaml of a killed, cut or damaged
  recording, keeping every intact chunk; a bag still being recorded is refused.
* :mod:`.extract` -- the run's data as arrays: feature frames, joint states, commands, models;
  :mod:`.servoing` -- the servo phase and its latencies.
"""
from .msgdefs import UnknownTypeError, message_definition, type_description_hash
from .reader import BagInfo, BagReader, ChunkDamage, DecodedMessage, RawMessage, TopicInfo, bag_info, recording_holder
from .repair import RepairReport, repair_bag
from .writer import BagWriter, QueuedBagWriter, TopicStats, qos_profile

__all__ = [
           'BagInfo',
           'BagReader',
           'BagWriter',
           'ChunkDamage',
           'DecodedMessage',
           'QueuedBagWriter',
           'RawMessage',
           'RepairReport',
           'TopicInfo',
           'TopicStats',
           'UnknownTypeError',
           'bag_info',
           'message_definition',
           'qos_profile',
           'recording_holder',
           'repair_bag',
           'type_description_hash',
]
