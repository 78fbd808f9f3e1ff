# Parameters of the calibrator (executable calibrator_node, node calibrator); see
# projective_servo/nodes/calibrator_node.py.
#   ros2 run projective_servo calibrator_node --ros-args --params-file config/calibrator_node.yaml \
#       --params-file config/robots/puma560.yaml
#   ros2 service call /calibrator/acquire std_srvs/srv/Trigger
# What it knows of the arm (robot_name, joints, joint_types, velocity_limits, acceleration_limits,
# position_limits_lower, position_limits_upper, amplitudes: the largest trial motions) comes from the
# robot profile, the second parameter file (config/robots/): never intrinsics, a URDF or TF.
# Every value is the declared default (calibrator_node.CalibratorSettings) except those marked
# "override" (calibrator_node.CONFIG_OVERRIDES); [] = none.
calibrator:
  ros__parameters:
    zero_reference: []              # rad / m, one per joint; empty = where the arm is at ~/acquire
    adaptive_amplitudes: true       # grow each trial motion up to its amplitude while the markers stay in view
    image_size: []                  # [width, height] px, for border_margin_px; [] = stop only when a marker is lost
    border_margin_px: 10.0          # px from the image border
    fractions: [-1.0, -0.5, 0.5, 1.0]   # override: the multi-angle protocol; [1.0] (default) = the paper's
    return_to_zero: true            # back to the zero reference (and measured) after each joint, unless its frames already agree
    overlap: true                   # the next pose asked for once settled, to start after the frames it needs
    continuous: false               # true: sweep each joint, views from the frames on the way (doc/acquisition_time.md)
    sweep_views_per_side: 8         # continuous: views kept per joint and side
    sweep_speed: 1.0                # continuous: fraction of the profile's velocity_limits
    frames_per_pose: 5              # feature frames averaged per pose (at most) ...
    mean_error_px: 0.02             # ... fewer when the frame-to-frame noise measured so far gives a mean within this
    position_tol: 0.002             # settled: within this of the target (rad / m) ...
    velocity_tol: 0.01              # ... slower than this (rad/s, m/s) ...
    settle_samples: 3               # ... in this many consecutive /joint_states
    move_duration: 0.0              # s per trial motion; 0 = from its distance and the profile's limits
    pose_timeout: 30.0              # s (wall clock) per pose
    model_path: ''                  # MODEL.yaml written after a successful acquisition, loaded at start-up
    observations_path: ''           # OBS.json of the last acquisition
