"""sim_bridge: the PyBullet stereo-and-arm world (metric ground truth lives only here) and its node.

Nothing under :mod:`projective_servo` may import this package, except the command-line tool's
simulator-driving subcommands (``demo``, ``reproduce``), lazily.

Modules
-------
``scene``       the scene YAML (robot, markers, rig, lighting, tasks): :func:`~sim_bridge.scene.load_scene`.
``rig``         the stereo rig from physical parameters; pinhole cameras, 3x4 matrices, OpenGL matrices.
``kinematics``  double-precision URDF forward kinematics (the markers' ground truth).
``world``       :class:`~sim_bridge.world.StereoArmWorld`: the thin world composing the parts below;
                fixed-step time, analytic projections and ideal features. No ROS.
``joint_control``  kinematic joint control at a fixed physics step (velocity hold, trajectories).
``trajectory``  joint trajectory references (linear / cubic Hermite), their points checked.
``robot_body``  the robot's URDF, marker spheres and tag plates in PyBullet; joint limits from URDF and scene.
``tags``        fiducial tag plates: meshes textured with the tracker's tag images, corners in the tag frame.
``obstacles``   visual-only boxes (occluders), mirrored into the render helper.
``sensors``     when encoders and cameras publish: joint-state rate, image latency, right-camera
                exposure offset and jitter, frame drops (seeded); no ROS.
``rendering``   the stereo pair by TinyRenderer, segmentation masks, the helper for the right camera.
``profiles``    the robot profile (``config/robots/*.yaml``) of a simulated scene, shipped or derived from its URDF.
``evaluation``  exact image Jacobian, Cramér–Rao bound of the joints, tool pose error, feature errors.
``messages``    ground-truth messages (camera_info with the world P, marker positions).
``sim_node``    the ROS node ``stereo_arm_sim`` (executable ``sim_node``) wrapping one world.
``baselines``   the alternatives to the projective servo, as image-Jacobian providers for the
                same control loop: the true (calibrated) image Jacobian, Broyden's online estimate.
``study``       the paper's reproduction study (section 6), offline: acquisition, calibration,
                teaching by showing, servoing with every method, evaluation against the truth and
                the Cramér–Rao bound; report and figures.
``_render_worker``  the helper process that renders the right camera (``parallel=True``): both sides.
``testing``     (a package) the helpers of the tests and benchmarks that know the metric truth: synthetic
                metric chains, analytic calibration scenes, exact models, a recorded run, sphere images.

Shipped scenes: ``config/scene_puma.yaml`` (the paper's set-up, default), ``config/scene_kuka.yaml``
(pybullet_data's KUKA iiwa, 7R, meshes), ``config/scene_prismatic.yaml`` (7 joints, 2 prismatic),
``config/scene_puma_tags.yaml`` (the paper's set-up with two AprilTag 36h11 plates instead of spheres).
"""
