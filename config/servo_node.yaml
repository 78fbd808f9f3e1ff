# Parameters of the visual servo (executable servo_node, node servo); see projective_servo/nodes/servo_node.py.
#   ros2 run projective_servo servo_node --ros-args --params-file config/servo_node.yaml
# Every value is the declared default (projective_servo.servo.ServoConfig, ServoNodeSettings) except
# those marked "override", listed in servo_node.CONFIG_OVERRIDES: the joint limits below are the
# PUMA-like arm's of config/scene_puma.yaml (rad), given as parameters: the servo never reads a
# robot description. "None" is [] for a list, '' for a string, 0 for a number.
servo:
  ros__parameters:
    joints: [joint1, joint2, joint3, joint4, joint5, joint6]   # command order (= the velocity controller's)
    markers: []                    # ids to servo on (the paper: [0, 1, 2], one face); [] = all
    model_path: ''                 # MODEL.yaml; empty = wait for /projective_model
    # the law (eq. 47): qdot = -lambda J^+ (s - s*), damped least squares
    jacobian: current              # current | desired | mean (ViSP's vpServo CURRENT, DESIRED, MEAN)
    gain: 4.0                      # lambda, 1/s (0.2 of the error per frame at 20 Hz)
    adaptive_gain: false           # ViSP's vpAdaptiveGain instead:
    gain_zero: 6.0                 #   lambda_0, at zero error (1/s)
    gain_inf: 2.0                  #   lambda_inf, for a very large error (1/s)
    gain_slope: 0.1                #   lambda_0', slope at zero error (1/(s px)), x = max |s - s*| (px)
    singular_threshold: 0.002      # damping starts when sigma_min < this x sigma_max
    max_damping: 0.005             # damping at an exact singularity, x sigma_max
    # safety
    # override: the PUMA 560's joint speeds (rad/s) instead of 1.0 for every joint
    velocity_limits: [1.7453, 1.6581, 1.7453, 2.618, 2.2689, 1.9199]
    # override: the PUMA-like arm's joint limits (rad) instead of none ([])
    position_limits_lower: [-2.792527, -0.785398, -3.926991, -1.919862, -1.745329, -4.642576]
    position_limits_upper: [2.792527, 3.926991, 0.785398, 2.967060, 1.745329, 4.642576]   # override: likewise
    limit_slow_margin: [0.1]       # rad: slow down toward a limit from this distance ...
    limit_halt_margin: [0.02]      # ... and halt at this one
    singularity_slow_threshold: 300.0    # cond(J) (px/rad): slow down toward higher cond above this ...
    singularity_halt_threshold: 3000.0   # ... and halt at this one
    # override: the fraction of velocity_limits the servo uses, 0.25 instead of 1: no overshoot on the default task
    velocity_scale: 0.25
    # override: the PUMA-like arm's joint accelerations (rad/s^2) instead of none ([]): a smooth start and stop
    acceleration_limits: [5.0]
    latency_compensation: true     # servo on s + m(q_now) - m(q at the image stamp) (doc/latency_compensation.md)
    # override: s on this node's clock (simulated time with use_sim_time); holds on a loaded 2-core machine
    input_timeout: 0.5
    min_markers: 0                 # 0 = automatic (3 markers for 6 joints)
    # convergence and divergence
    tolerance_px: 2.0              # max |s - s*| below this (px) ...
    settle_frames: 5               # ... for this many frames = converged
    divergence_frames: 5           # RMS error grew in each of this many frames ...
    divergence_growth_px: 2.0      # ... by more than this in total (px) = diverged
    stall_frames: 100              # no 1 % improvement of the RMS error for this many frames = stalled (0 = off)
    goal_fit_tolerance_px: 5.0     # 'desired'/'mean' with a published goal: fit of its joint values (px RMS)
    # node
    goal_frames: 10                # frames averaged by ~/capture_goal
    capture_timeout: 5.0           # s
    publish_when_idle: false       # zeros on every frame while not servoing (synchronous simulator)
    watchdog_period: 0.02          # s
