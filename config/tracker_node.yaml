# Parameters of the feature tracker (executable tracker_node). Run with
#   ros2 run projective_servo tracker_node --ros-args --params-file config/tracker_node.yaml
# Marker colours are appearance only (they must match the markers' colours in the scene,
# config/scene_puma.yaml); no metric information is used by the tracker.
feature_tracker:
  ros__parameters:
    # one entry per marker, in the order of the /stereo/features points
    marker_ids: [0, 1, 2, 3, 4, 5, 6]
    # flat r, g, b (0..255) per marker, same order as marker_ids
    #              red         green        blue         yellow         magenta        cyan           orange
    marker_colors: [255, 0, 0,   0, 255, 0,   0, 0, 255,   255, 255, 0,   255, 0, 255,   0, 255, 255,   255, 128, 0]
    # segmentation (HSV, OpenCV scales: hue 0..180, saturation and value 0..255)
    hue_tolerance: 7.0
    min_saturation: 80
    min_value: 40
    # blob gates
    min_area: 8.0
    max_area: 5000.0
    min_axis_ratio: 0.7
    min_fill: 0.8
    border_margin: 1
    min_roundness: 0.93
    max_asymmetry: 0.1
    # tracking
    roi_half_size: 20
    max_jump: 40.0
    area_ratio: 0.75
    area_smoothing: 0.5
    reacquire_interval: 1
    centroid: binary
    # fiducial tags instead of coloured markers (detector: tags): features 4 tag + corner, corners 0..3
    detector: blobs                # blobs | tags
    tag_family: apriltag_36h11     # apriltag_36h11, apriltag_25h9, apriltag_16h5, aruco_original, aruco_4x4_50, ...
    tag_ids: [0]                   # the tags to track, in the order of their features
    tag_min_contrast: 20.0         # grey levels between a tag's black border and its white margin
    # inputs
    image_transport: raw           # raw: sensor_msgs/Image; compressed: CompressedImage on <topic>/compressed
    max_pair_skew: 0.0             # s, largest |right - left stamp| of a pair; 0 = half the measured frame period
    # measurements
    pixel_noise_sigma: 0.0
    noise_seed: 0
    pair_buffer_size: 10
    use_model: true
    joint_wait: 0.03               # s a pair may wait for the joint reading with its stamp (0 = never)
    frame_id: stereo
    image_best_effort: false
