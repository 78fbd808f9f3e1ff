# The paper's set-up (config/scene_puma.yaml: arm, rig, lighting, tasks) with fiducial tags instead of
# the coloured spheres: two AprilTag 36h11 plates (tags 0 and 1, 6 cm black squares) in front of the
# palm, tilted 15 deg up and down about the tool's y axis, meeting in a ridge towards the cameras.
# Two planes, so the 8 corners are not coplanar (a projective displacement needs 5 points in
# general position). The corners are the features 4 * tag id + corner (sim_bridge/tags.py).
# With the tracker's tag detector both tags are found in both images at the start and goal of
# every task and at every trial pose (the calibrator's multi-angle protocol) around the starts of
# bent_paper and bent_small; around bent_translate, bent_depth and bent_rotate a few trial poses
# turn one tag too far away from a camera.
# Schema: sim_bridge/scene.py.
format: sim_bridge/scene/v1
name: puma560_tags
robot:
  urdf: puma560.urdf
  base_position: [0.0, 0.0, 0.0]
  base_rpy: [0.0, 0.0, 0.0]
  joints: [joint1, joint2, joint3, joint4, joint5, joint6]
  tool_link: tool
tags:
  family: apriltag_36h11
  border_cells: 1
  list:
    # tag frames in the tool frame: z out of the tag, x = the tool's +y, y up the tag
    - {id: 0, size: 0.06, position: [0.0553, 0.0, 0.0212], rpy: [1.308997, 0.0, 1.570796]}   # upper, faces 15 deg up
    - {id: 1, size: 0.06, position: [0.0553, 0.0, -0.0512], rpy: [1.832596, 0.0, 1.570796]}  # lower, faces 15 deg down
rig:
  baseline: 0.20
  vergence_deg: 20.0
  sensor_width_mm: 9.6
  sensor_height_mm: 7.2
  focal_length_mm: 12.5
  width: 768
  height: 576
  position: [0.80, 1.05, 0.95]
  look_at: [0.80, 0.0, 0.75]
  up: [0.0, 0.0, 1.0]
  near: 0.05
  far: 5.0
lighting: {direction: [1.0, 0.3, 1.5], ambient: 0.85, diffuse: 0.4, specular: 0.0}   # bright: white plates on the white background
tasks:
  # Start/goal pairs with all 7 markers inside both images and unoccluded along the straight
  # joint-space path; the first task's start is the default initial configuration.
  # Beware: q3 = -90 deg is this zero-offset PUMA's stretched (singular) elbow. The first six tasks
  # lie near it ('paper', 'rotate', 'small' even straddle it; cond(J) of the true image Jacobian
  # reaches 1e2-1e7); the bent_* tasks keep the elbow bent by about 50-70 deg (cond(J) < 130 along
  # every path, per-frame Cramer-Rao bound 0.04-0.9 deg at 0.5 px with 7 markers). Along the bent_*
  # paths no marker hides another either (bent_depth's goal q4 was -4 and bent_rotate's start
  # q4, q6 were -15, 68: marker 3 then covered up to 37 % of face marker 0 or 2 in the right image).
  angle_unit: deg
  list:
    - {name: paper,     start: [-18, 34, -102, 11, -71, 75], goal: [18, 33, -83, 9, -35, 65]}     # 0.53 m, 63 deg
    - {name: translate, start: [15, 36, -103, 21, -15, 122], goal: [3, 23, -101, 26, -39, 64]}    # 0.28 m, 58 deg
    - {name: depth,     start: [15, 35, -90, -7, -47, 69],   goal: [-18, 41, -93, 3, -53, 110]}   # 0.45 m, 61 deg
    - {name: rotate,    start: [0, 41, -96, 6, -68, 81],     goal: [-7, 24, -83, -7, -13, 97]}    # 0.17 m, 54 deg
    - {name: small,     start: [-8, 43, -93, 8, -34, 65],    goal: [-18, 30, -84, 19, -28, 59]}   # 0.19 m, 6 deg
    - {name: home,      start: [0, 32, -92, 0, -42, 90],     goal: [0, 32, -92, 0, -42, 90]}
    - {name: bent_paper,     start: [-18, 55, -156, 3, -40, 103], goal: [-3, 64, -137, 30, -48, 111]}  # 0.36 m, 40 deg, 220 px
    - {name: bent_translate, start: [-11, 43, -144, 15, -28, 70], goal: [-14, 58, -138, 32, -62, 88]}  # 0.25 m, 33 deg, 216 px
    - {name: bent_depth,     start: [19, 61, -154, -1, -46, 123], goal: [-18, 53, -149, 2, -40, 90]}   # 0.47 m, 23 deg, 159 px
    - {name: bent_rotate,    start: [18, 61, -146, -9, -31, 74],  goal: [-21, 66, -148, 19, -44, 100]} # 0.44 m, 70 deg, 131 px
    - {name: bent_small,     start: [0, 55, -150, 0, -45, 90],    goal: [5, 58, -155, 10, -50, 100]}
    - {name: bent_home,      start: [0, 55, -150, 0, -45, 90],    goal: [0, 55, -150, 0, -45, 90]}
