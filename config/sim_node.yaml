# Parameters of the simulator node (executable sim_node); see sim_bridge/sim_node.py (SimSettings).
# Every value is the declared default. Left out here (empty lists = none): start_configuration
# (initial joint positions; [] = the start of start_task) and joints (command order; [] = the scene's).
stereo_arm_sim:
  ros__parameters:
    scene: ''                      # scene YAML; empty = config/scene_puma.yaml
    mode: images                   # images | ideal_features (also publishes /stereo/features)
    pixel_noise_sigma: 0.0         # ideal_features: Gaussian pixel noise (px)
    seed: 0                        # seed of the random draws: that noise, frame drops, stamp jitter
    camera_rate: 20.0              # frames per simulated second
    physics_rate: 400.0            # physics steps per simulated second (multiple of camera_rate)
    # Real encoders and cameras (sim_bridge/sensors.py). All on simulated time, rounded to the
    # physics step (2.5 ms). Frame k of the left camera is exposed at k / camera_rate; its stamp
    # is that instant. The right camera's frame k is exposed (and stamped, and rendered: each
    # image shows the arm at its own stamp) right_stamp_offset + U(-1, 1) * stamp_jitter after
    # the left one; |right_stamp_offset| + stamp_jitter < half the frame period, so a right
    # frame's nearest left stamp is always its own frame's. Each camera loses each frame with
    # probability drop_rate (independently). Every image is published image_latency after its
    # exposure. Defaults: one stamp per pair, published at once, nothing lost.
    joint_state_rate: 100.0        # /joint_states per simulated second (divides physics_rate)
    image_latency: 0.0             # s from an image's exposure (its stamp) to its publication
    right_stamp_offset: 0.0        # s from the left to the right exposure of a frame
    stamp_jitter: 0.0              # s, half-width of the uniform jitter of the right exposure
    drop_rate: 0.0                 # probability that a camera frame is lost, per camera
    real_time_factor: 1.0          # simulated s per wall s; 0 = as fast as possible
    synchronous: false             # wait for the sync topics' answers before each next frame
    sync_topics: ['/joint_velocity_controller/commands']
    sync_timeout: 1.0              # wall seconds to wait for those answers
    publish_images: true
    publish_ground_truth: true
    parallel_render: true          # right camera rendered in a helper process (2 cores)
    start_task: ''                 # scene task whose start is the initial configuration
