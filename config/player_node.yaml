# Parameters of the bag player (executable player_node, node bag_player).
# ros2 run projective_servo player_node --ros-args --params-file config/player_node.yaml -p bag:=run_bag
# String arrays `topics`, `exclude_topics`, `replay_command_topics` are not set here (= empty):
# play every topic except the command topics /joint_velocity_controller/commands and
# /joint_trajectory_controller/joint_trajectory, which are replayed only when named in
# replay_command_topics (replaying old commands into a live robot moves it).
# Every value is the declared default (player_node.PlayerSettings).
bag_player:
  ros__parameters:
    bag: ""                    # bag directory or .mcap file (required)
    rate: 1.0                  # playback speed factor
    loop: false
    publish_clock: false       # publish /clock from the bag's receive times
    clock_frequency: 100.0     # /clock messages per second between messages
    wait_for_subscribers: false
    wait_timeout: 10.0         # s; 0 = wait forever
    start_delay: 0.0           # s before the first message
    exit_when_done: true
