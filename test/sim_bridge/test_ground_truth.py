"""Ground truth of the simulator checked independently: the PUMA's DH geometry and limits, the
double-precision kinematics against PyBullet's link states (every scene), and the face markers'
visibility along the bent_* task paths."""
from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pybullet as pb
import pytest

from projective_servo.resources import config_file
from sim_bridge.scene import load_scene, scene_from_dict
from sim_bridge.world import StereoArmWorld

# Ruf & Horaud (1999), section 6: links of 36, 48 and 40 cm and a 10 cm gripper, laid out as the
# PUMA 560 in standard DH (Corke's layout without the shoulder offsets a3, d3). (d, a, alpha) per link.
PUMA_DH = [(0.36, 0.0, np.pi / 2), (0.0, 0.48, 0.0), (0.0, 0.0, -np.pi / 2),
           (0.40, 0.0, np.pi / 2), (0.0, 0.0, -np.pi / 2), (0.10, 0.0, 0.0)]
# PUMA 560 joint limits, deg (Corke's model, after Wang & Chen 1991).
PUMA_LIMITS_DEG = [(-160, 160), (-45, 225), (-225, 45), (-110, 170), (-100, 100), (-266, 266)]
# PUMA 560 joint velocity limits, deg/s, as used throughout the trajectory-planning literature
# (Lin, Chang & Luh, IEEE T-SMC 13(5), 1983; Liu, Lai & Wu, RCIM 29(2), 2013). Tolerance 5 %.
PUMA_VELOCITY_DEG_S = [100, 95, 100, 150, 130, 110]
VELOCITY_RTOL = 0.05
FACE = (0, 1, 2)  # the three markers on the palm's front face


def dh_tool_pose(q):
    """Tool pose (p (3,), R (3, 3)) of PUMA_DH: prod_i Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)."""
    T = np.eye(4)
    for qi, (d, a, alpha) in zip(q, PUMA_DH):
        c, s, ca, sa = np.cos(qi), np.sin(qi), np.cos(alpha), np.sin(alpha)
        T = T @ np.array([[c, -s * ca, s * sa, a * c],
                          [s, c * ca, -c * sa, a * s],
                          [0.0, sa, ca, d],
                          [0.0, 0.0, 0.0, 1.0]])
    return T[:3, 3], T[:3, :3]


def _random_configurations(world, rng, n):
    lo = np.where(np.isfinite(world.lower_limits), world.lower_limits, -np.pi)
    hi = np.where(np.isfinite(world.upper_limits), world.upper_limits, np.pi)
    return rng.uniform(lo, hi, size=(n, world.n_joints))


@pytest.fixture(scope='module')
def puma():
    w = StereoArmWorld(render=True)
    yield w
    w.close()


def _link_origins(world):
    """World positions of every link frame of the robot, by link name, from PyBullet's link states."""
    world.body.show(world.joint_positions())
    c, body = world._client, world.body.uid
    out = {}
    for j in range(pb.getNumJoints(body, physicsClientId=c)):
        name = pb.getJointInfo(body, j, physicsClientId=c)[12].decode()
        state = pb.getLinkState(body, j, computeForwardKinematics=True, physicsClientId=c)
        out[name] = (np.array(state[4]), np.asarray(pb.getMatrixFromQuaternion(state[5])).reshape(3, 3))
    return out


def test_puma_dh_geometry(puma):
    """d1 = 0.36, a2 = 0.48, d4 = 0.40, spherical wrist, 0.10 m gripper: tool pose and link frames."""
    puma.set_joint_positions(np.zeros(6))
    p, R = puma.tool_pose()
    assert np.allclose(p, [0.48, 0.0, 0.86], atol=1e-12) and np.allclose(R, np.eye(3), atol=1e-12)
    rng = np.random.default_rng(3)
    configurations = [np.radians([0, 90, 0, 0, 0, 0]), np.radians([0, 0, -90, 0, 0, 0]),
                      np.radians([90, 45, -135, 30, -60, 120]), *_random_configurations(puma, rng, 20)]
    for q in configurations:
        puma.set_joint_positions(q)
        p, R = puma.tool_pose()
        p_dh, R_dh = dh_tool_pose(q)
        assert np.allclose(p, p_dh, atol=1e-12) and np.allclose(R, R_dh, atol=1e-12)
        links = _link_origins(puma)  # PyBullet's own link frames: the link lengths, whatever q is
        shoulder, elbow, wrist = links['link2'][0], links['link3'][0], links['link5'][0]
        assert np.allclose(shoulder, [0.0, 0.0, 0.36], atol=1e-6)
        assert np.linalg.norm(elbow - shoulder) == pytest.approx(0.48, abs=1e-6)
        assert np.linalg.norm(wrist - elbow) == pytest.approx(0.40, abs=1e-6)
        assert np.linalg.norm(links['tool'][0] - wrist) == pytest.approx(0.10, abs=1e-6)
        # spherical wrist: axes 4, 5, 6 meet at the wrist centre (axis 4 runs along the forearm)
        assert np.allclose(links['link6'][0], wrist, atol=1e-6)
        assert np.allclose(np.cross(links['link4'][1][:, 2], wrist - elbow), 0.0, atol=1e-6)
        assert np.allclose(links['tool'][0], wrist + 0.10 * links['link6'][1][:, 2], atol=1e-6)


def test_puma_joint_and_velocity_limits(puma):
    lower, upper = np.array(PUMA_LIMITS_DEG, dtype=float).T
    assert np.degrees(puma.lower_limits) == pytest.approx(lower, abs=1e-4)
    assert np.degrees(puma.upper_limits) == pytest.approx(upper, abs=1e-4)
    assert np.degrees(puma.velocity_limits) == pytest.approx(PUMA_VELOCITY_DEG_S, rel=VELOCITY_RTOL)
    # the URDF itself carries them (any URDF consumer sees the same robot)
    root = ET.parse(puma.scene.robot.urdf).getroot()
    limits = {j.get('name'): j.find('limit') for j in root.findall('joint') if j.get('type') == 'revolute'}
    urdf_velocity = [float(limits[n].get('velocity')) for n in puma.joint_names]
    assert np.degrees(urdf_velocity) == pytest.approx(PUMA_VELOCITY_DEG_S, rel=VELOCITY_RTOL)
    # a held velocity command beyond the limits moves each joint at its limit, no faster
    puma.set_joint_positions(puma.task('bent_home')[0])
    q0 = puma.joint_positions()
    puma.command_velocity([10.0, -10.0, 10.0, -10.0, 10.0, -10.0])
    puma.step(0.05)
    assert np.abs(puma.joint_positions() - q0) == pytest.approx(puma.velocity_limits * 0.05, rel=1e-9)
    puma.set_joint_positions(q0)


def test_kuka_limits_are_the_lbr_iiwa_14s():
    """pybullet_data's kuka_iiwa/model.urdf is the LBR iiwa 14 R820 (0.36 + 0.42 + 0.40 m); its limits."""
    with StereoArmWorld(load_scene(config_file('scene_kuka.yaml')), render=False) as w:
        w.set_joint_positions(np.zeros(7))
        links = _link_origins(w)
        z = [links[f'lbr_iiwa_link_{k}'][0][2] for k in (2, 4, 6)]
        assert np.allclose(np.diff([0.0, *z]), [0.36, 0.42, 0.40], atol=1e-6)
        assert np.degrees(w.upper_limits) == pytest.approx([170, 120, 170, 120, 170, 120, 175], abs=0.01)
        assert np.allclose(w.lower_limits, -w.upper_limits)
        assert np.degrees(w.velocity_limits) == pytest.approx([85, 85, 100, 75, 130, 135, 135], rel=0.01)


def _scenes():
    base = {'format': 'sim_bridge/scene/v1', 'markers': {'list': [{'offset': [0.01, 0.02, 0.03]}]}}
    tilted = scene_from_dict({**base, 'name': 'tilted_puma', 'robot': {
        'urdf': 'puma560.urdf', 'base_position': [0.1, -0.2, 0.05], 'base_rpy': [0.1, -0.25, 0.4]}})
    return [('puma', load_scene(config_file('scene_puma.yaml'))),
            ('kuka', load_scene(config_file('scene_kuka.yaml'))),
            ('prismatic', load_scene(config_file('scene_prismatic.yaml'))),
            ('tilted_puma', tilted)]


@pytest.mark.parametrize('name, scene', _scenes(), ids=[n for n, _ in _scenes()])
def test_double_precision_kinematics_matches_pybullet(name, scene):
    """UrdfChain (the markers' ground truth) vs PyBullet's link state of the tool, random configurations."""
    rng = np.random.default_rng(['puma', 'kuka', 'prismatic', 'tilted_puma'].index(name))
    with StereoArmWorld(scene, render=False) as w:
        for q in _random_configurations(w, rng, 40):
            w.set_joint_positions(q)
            p, R = w.tool_pose()
            p_pb, R_pb = w._pybullet_tool_pose()
            assert np.abs(p - p_pb).max() < 1e-6, (name, q)
            assert np.abs(R - R_pb).max() < 2e-6, (name, q)
            markers = w.marker_positions()
            assert np.abs(markers - (p_pb + w.scene.marker_offsets @ R_pb.T)).max() < 1e-6


def test_face_markers_visible_along_bent_paths(puma):
    """Markers 0-2 share the palm's front face; along every bent_* task path (straight in joint space)
    they -- and the other markers too -- are inside both images and unoccluded in both segmentation
    masks: the inner 80 % of each projected disc shows the marker itself (not the robot, another
    marker or the background)."""
    offsets = puma.scene.marker_offsets[list(FACE)]
    assert np.ptp(offsets[:, 0]) == 0.0  # one plane x = const of the tool frame
    assert np.linalg.matrix_rank(offsets[1:] - offsets[0]) == 2  # a triangle, not a line
    radius = np.array([m.radius for m in puma.scene.markers])
    f = puma.cameras[0].K[0, 0]
    tasks = [t for t in puma.scene.task_names if t.startswith('bent_')]
    assert len(tasks) >= 5
    v, u = np.mgrid[0:puma.image_size[1], 0:puma.image_size[0]] + 0.5  # pixel centres
    samples, worst = 11, {}
    for task in tasks:
        start, goal = puma.task(task)
        for s in np.linspace(0.0, 1.0, samples):
            puma.set_joint_positions(start + s * (goal - start))
            depth_of = puma.marker_positions()
            masks = puma.render_marker_masks()
            for k, (cam, mask, proj) in enumerate(zip(puma.cameras, masks, puma.true_projections())):
                assert np.isfinite(proj).all(), (task, s, k)
                depth = cam.depth(depth_of)
                for m in range(puma.n_markers):
                    r_px = f * radius[m] / depth[m]
                    (x0, y0), (x1, y1) = np.floor(proj[m] - r_px).astype(int), np.ceil(proj[m] + r_px).astype(int)
                    window = (slice(y0, y1 + 1), slice(x0, x1 + 1))  # the disc's box (inside the image)
                    inner = (u[window] - proj[m, 0]) ** 2 + (v[window] - proj[m, 1]) ** 2 < (0.8 * r_px) ** 2
                    own = float((mask[window][inner] == m).mean())
                    worst[m] = min(worst.get(m, 1.0), own)
                    if m in FACE:  # the paper's servo markers: strictly
                        assert own >= 0.95, (task, round(s, 2), k, m, own)
                        assert (mask[window] == m).sum() >= 0.8 * np.pi * r_px ** 2, (task, s, k, m)
    assert min(worst.values()) >= 0.95, worst
