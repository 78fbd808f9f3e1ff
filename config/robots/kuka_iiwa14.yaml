# Robot profile of the KUKA LBR iiwa 14 R820 (7R, redundant), as simulated by config/scene_kuka.yaml.
# Read by the calibrator and the servo after their own parameter file (see puma560.yaml).
# Schema and checks: projective_servo/robot.py. Units: rad, rad/s, rad/s^2.
/**:
  ros__parameters:
    robot_name: kuka_iiwa14
    joints: [lbr_iiwa_joint_1, lbr_iiwa_joint_2, lbr_iiwa_joint_3, lbr_iiwa_joint_4, lbr_iiwa_joint_5,
             lbr_iiwa_joint_6, lbr_iiwa_joint_7]
    joint_types: [revolute, revolute, revolute, revolute, revolute, revolute, revolute]
    # the LBR iiwa 14 R820's axis speeds: 85, 85, 100, 75, 130, 135, 135 deg/s
    velocity_limits: [1.4835, 1.4835, 1.7453, 1.309, 2.2689, 2.3562, 2.3562]
    # conservative: 5 rad/s^2 on every axis
    acceleration_limits: [5.0]
    # the axis ranges: +-170, +-120, +-170, +-120, +-170, +-120, +-175 deg
    position_limits_lower: [-2.967060, -2.094395, -2.967060, -2.094395, -2.967060, -2.094395, -3.054326]
    position_limits_upper: [2.967060, 2.094395, 2.967060, 2.094395, 2.967060, 2.094395, 3.054326]
    # largest trial motion per joint (rad)
    amplitudes: [0.5236, 0.3491, 0.5236, 0.6981, 1.0472, 1.0472, 1.0472]
