# Parameters of the calibrator (executable calibrator_node, node calibrator); see
# projective_servo/nodes/calibrator_node.py.
#   ros2 run projective_servo calibrator_node --ros-args --params-file config/calibrator_node.yaml
#   ros2 service call /calibrator/acquire std_srvs/srv/Trigger
# Only joint names, types and trial motions: the calibrator never reads intrinsics, URDF or TF.
# Every value is the declared default (calibrator_node.CalibratorSettings) except those marked
# "override" (calibrator_node.CONFIG_OVERRIDES); [] = none.
calibrator:
  ros__parameters:
    joints: [joint1, joint2, joint3, joint4, joint5, joint6]
    joint_types: []                 # revolute or prismatic per joint; [] = all revolute
    zero_reference: []              # rad / m, one per joint; empty = where the arm is at ~/acquire
    # override: the paper's trial motions are 30, 20, 30, 40, 60, 60 deg (the default, []); the
    # simulated rig (config/scene_puma.yaml, 1 m away) keeps the markers in view with half of them:
    amplitudes: [0.2618, 0.1745, 0.2618, 0.3491, 0.5236, 0.5236]
    fractions: [-1.0, -0.5, 0.5, 1.0]   # override: the multi-angle protocol; [1.0] (default) = the paper's
    return_to_zero: true            # back to the zero reference (and measured) after each joint
    frames_per_pose: 5              # feature frames averaged per pose
    position_tol: 0.002             # settled: within this of the target (rad / m) ...
    velocity_tol: 0.01              # ... slower than this (rad/s, m/s) ...
    settle_samples: 3               # ... in this many consecutive /joint_states
    move_duration: 1.5              # override: s per trial motion, enough for the simulated arm (default 2.0)
    pose_timeout: 30.0              # s (wall clock) per pose
    model_path: ''                  # MODEL.yaml written after a successful acquisition, loaded at start-up
    observations_path: ''           # OBS.json of the last acquisition
