# Robot profile of the simulated 7-joint arm with two prismatic joints (config/scene_prismatic.yaml,
# sim_bridge/urdf/prismatic_arm.urdf). Read by the calibrator and the servo after their own parameter
# file (see puma560.yaml). Schema and checks: projective_servo/robot.py.
# Units: rad, rad/s, rad/s^2 for the revolute joints; m, m/s, m/s^2 for lift and extend.
/**:
  ros__parameters:
    robot_name: prismatic_arm
    joints: [base_yaw, lift, shoulder, elbow, extend, wrist_pitch, wrist_roll]
    joint_types: [revolute, prismatic, revolute, revolute, prismatic, revolute, revolute]
    velocity_limits: [1.5, 0.25, 1.5, 2.0, 0.25, 3.0, 3.0]
    # conservative: 5 rad/s^2 for the revolute joints, 1 m/s^2 for the prismatic ones
    acceleration_limits: [5.0, 1.0, 5.0, 5.0, 1.0, 5.0, 5.0]
    position_limits_lower: [-2.967060, 0.0, -1.047198, -2.617994, 0.0, -2.094395, -2.967060]
    position_limits_upper: [2.967060, 0.3, 1.745329, 2.617994, 0.15, 2.094395, 2.967060]
    # largest trial motion per joint (rad, or m for lift and extend)
    amplitudes: [0.5236, 0.1, 0.3491, 0.5236, 0.05, 1.0472, 1.0472]
    # servo settings that depend on this arm (projective_servo.robot.PROFILE_SERVO_KEYS): limit margins in
    # the joints' units, 0.1 / 0.02 rad as config/servo_node.yaml for the revolute joints, 10 / 2 mm for
    # lift and extend (ranges 0.3 and 0.15 m; 0.1 m would slow extend over two thirds of its range)
    limit_slow_margin: [0.1, 0.01, 0.1, 0.1, 0.01, 0.1, 0.1]
    limit_halt_margin: [0.02, 0.002, 0.02, 0.02, 0.002, 0.02, 0.02]
    # the tool motions the joints give: 5 (yaw and roll, and the arm's vertical plane: two translations and
    # a pitch; no sideways translation without yaw); the other two directions are the null space
    task_rank: 5
