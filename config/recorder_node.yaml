# Parameters of the bag recorder (executable recorder_node, node bag_recorder).
# ros2 run projective_servo recorder_node --ros-args --params-file config/recorder_node.yaml -p output:=run_bag
# `topics` / `exclude_topics` (string arrays) are left out here: not set = record every topic.
# Set them on the command line, e.g. -p "topics:=[/joint_states,/stereo/features]".
# Every value is the declared default (recorder_node.RecorderSettings).
bag_recorder:
  ros__parameters:
    output: ""                 # bag directory to create; "" = rosbag2_<date-time>
    discovery_period: 0.5      # s between looks for new topics
    status_period: 1.0         # s between ~/status messages
    chunk_size: 786432         # uncompressed MCAP chunk size, bytes
    compression: zstd          # zstd | lz4 | none
    max_queue_bytes: 536870912 # writer queue bound (bytes); beyond, messages are dropped and counted
    max_queue_messages: 20000  # writer queue bound (messages)
    flush_period: 1.0          # s after which a partial chunk is written out (crash safety)
    qos_depth: 100             # history depth of the recording subscriptions
