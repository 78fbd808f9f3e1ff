# Robot profile of the PUMA 560 (6R), as simulated by config/scene_puma.yaml: what the non-metric nodes
# may know of the arm, from its data sheet, and nothing of its links or of the cameras.
# Both the calibrator and the servo read it, as a second parameter file after their own:
#   ros2 run projective_servo servo_node --ros-args --params-file $CFG/servo_node.yaml \
#       --params-file $CFG/robots/puma560.yaml
# Schema and checks: projective_servo/robot.py. Units: rad, rad/s, rad/s^2 (m, m/s, m/s^2 for prismatic joints).
/**:
  ros__parameters:
    robot_name: puma560
    joints: [joint1, joint2, joint3, joint4, joint5, joint6]
    joint_types: [revolute, revolute, revolute, revolute, revolute, revolute]
    # the PUMA 560's axis speeds: 100, 95, 100, 150, 130, 110 deg/s
    velocity_limits: [1.7453, 1.6581, 1.7453, 2.618, 2.2689, 1.9199]
    # conservative: 5 rad/s^2 on every axis reaches full speed of any axis within 0.35 s
    acceleration_limits: [5.0]
    # the data sheet's joint ranges: +-160, -45..225, -225..45, -110..170, -100..100, -266..266 deg
    position_limits_lower: [-2.792527, -0.785398, -3.926991, -1.919862, -1.745329, -4.642576]
    position_limits_upper: [2.792527, 3.926991, 0.785398, 2.967060, 1.745329, 4.642576]
    # largest trial motion per joint: the paper's 30, 20, 30, 40, 60, 60 deg
    amplitudes: [0.5236, 0.3491, 0.5236, 0.6981, 1.0472, 1.0472]
