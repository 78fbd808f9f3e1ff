# Parameters of the simulator node (executable sim_node); see sim_bridge/sim_node.py (SimSettings).
# Every value is the declared default. Left out here (empty lists = none): start_configuration
# (initial joint positions; [] = the start of start_task) and joints (command order; [] = the scene's).
stereo_arm_sim:
  ros__parameters:
    scene: ''                      # scene YAML; empty = config/scene_puma.yaml
    mode: images                   # images | ideal_features (also publishes /stereo/features)
    pixel_noise_sigma: 0.0         # ideal_features: Gaussian pixel noise (px)
    seed: 0                        # seed of that noise
    camera_rate: 20.0              # frames per simulated second
    physics_rate: 400.0            # physics steps per simulated second (multiple of camera_rate)
    real_time_factor: 1.0          # simulated s per wall s; 0 = as fast as possible
    synchronous: false             # wait for the sync topics' answers before each next frame
    sync_topics: ['/joint_velocity_controller/commands']
    sync_timeout: 1.0              # wall seconds to wait for those answers
    publish_images: true
    publish_ground_truth: true
    parallel_render: true          # right camera rendered in a helper process (2 cores)
    start_task: ''                 # scene task whose start is the initial configuration
