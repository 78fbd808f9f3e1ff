"""The simulated world: rendering agrees with the geometry, ideal features, joint control, other URDFs."""
from __future__ import annotations

import numpy as np
import pytest

from projective_servo.errors import InputError
from projective_servo.resources import config_file
from sim_bridge.rendering import rgb_of
from sim_bridge.rig import RigSpec, intrinsics_from_physical, stereo_cameras
from sim_bridge.scene import SceneError, load_scene, scene_from_dict
from sim_bridge.world import PRISMATIC, REVOLUTE, StereoArmWorld


@pytest.fixture(scope='module')
def world():
    w = StereoArmWorld(render=True)
    yield w
    w.close()


@pytest.fixture(scope='module')
def geometry_world():
    w = StereoArmWorld(render=False)
    yield w
    w.close()


def test_rig_from_physical_parameters():
    rig = RigSpec()
    K = intrinsics_from_physical(rig.focal_length_mm, rig.sensor_width_mm, rig.sensor_height_mm, rig.width, rig.height)
    assert K[0, 0] == pytest.approx(1000.0) and K[1, 1] == pytest.approx(1000.0)
    left, right = stereo_cameras(rig)
    assert np.linalg.norm(left.center - right.center) == pytest.approx(0.20)
    vergence = np.degrees(np.arccos(left.R[2] @ right.R[2]))
    assert vergence == pytest.approx(20.0)
    for cam in (left, right):
        assert np.allclose(cam.R @ cam.R.T, np.eye(3)) and np.linalg.det(cam.R) == pytest.approx(1.0)
        P = cam.P
        X = np.array([[0.5, 0.1, 0.4]])
        h = P @ np.append(X[0], 1.0)
        assert np.allclose(cam.project(X, clip=False)[0], h[:2] / h[2])


def test_scene_defaults_and_robot(world):
    assert world.joint_names == [f'joint{k}' for k in range(1, 7)]
    assert world.joint_kinds == [REVOLUTE] * 6
    assert world.n_markers >= 7 and len(set(world.scene.marker_ids.tolist())) == world.n_markers
    # PUMA 560 joint limits
    assert np.degrees(world.lower_limits) == pytest.approx([-160, -45, -225, -110, -100, -266])
    assert np.degrees(world.upper_limits) == pytest.approx([160, 225, 45, 170, 100, 266])
    assert (world.velocity_limits > 0).all()
    offsets = world.scene.marker_offsets
    spread = np.linalg.norm(offsets[:, None] - offsets[None], axis=2).max()
    assert 0.05 <= spread <= 0.15
    # the markers are not coplanar (well-conditioned 3D geometry)
    s = np.linalg.svd(offsets - offsets.mean(0), compute_uv=False)
    assert s[-1] / s[0] > 0.2
    # P matrices: rank 3, and the camera centres about 1 m from the markers
    P_left, P_right = world.camera_matrices()
    assert np.linalg.matrix_rank(P_left) == 3 and np.linalg.matrix_rank(P_right) == 3
    d = np.linalg.norm(world.marker_positions() - world.cameras[0].center, axis=1)
    assert 0.6 < d.mean() < 1.5


def test_render_geometry_agrees_with_projection(world):
    """Median centroid error of the rendered markers vs the analytic projection <= 0.3 px."""
    errors = []
    for name in world.scene.task_names[:3]:
        for q in world.task(name):
            world.set_joint_positions(q)
            masks = world.render_marker_masks()
            for mask, proj in zip(masks, world.true_projections()):
                for k in range(world.n_markers):
                    v, u = np.nonzero(mask == k)
                    if len(u) > 50 and np.isfinite(proj[k]).all():
                        errors.append([u.mean() - proj[k, 0], v.mean() - proj[k, 1]])
    errors = np.array(errors)
    assert len(errors) >= 6 * 2 * 7 * 0.9
    assert np.median(np.linalg.norm(errors, axis=1)) <= 0.3
    assert np.abs(np.median(errors, axis=0)).max() <= 0.15  # no row/column offset


def test_rendered_colours_match_markers(world):
    world.set_joint_positions(world.task('paper')[1])
    left, _ = world.render()
    assert left.shape == (576, 768, 3) and left.dtype == np.uint8 and left.flags.c_contiguous
    mask_left, _ = world.render_marker_masks()
    for k, m in enumerate(world.scene.markers):
        pixels = left[mask_left == k].astype(float)
        assert len(pixels) > 50
        mean = pixels.mean(0) / 255.0
        # the dominant channels of the marker colour are the bright ones
        assert np.argmax(mean) == np.argmax(m.colour)
    # the robot is grey: no saturated robot pixel
    robot = left[(mask_left < 0) & (left.min(axis=2) < 250)].astype(int)
    assert (robot.max(axis=1) - robot.min(axis=1)).max() < 40


def test_ideal_features_noise_and_seed(geometry_world):
    w = geometry_world
    w.set_joint_positions(w.task('paper')[0])
    truth = np.hstack(w.true_projections())
    assert np.isfinite(truth).all()
    a = w.ideal_features(0.5, np.random.default_rng(7))
    b = w.ideal_features(0.5, np.random.default_rng(7))
    c = w.ideal_features(0.5, np.random.default_rng(8))
    assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
    assert not np.array_equal(a.left, c.left)
    assert a.stamp == w.time and np.array_equal(a.ids, w.marker_ids)
    rng = np.random.default_rng(1)
    residuals = np.array([np.hstack([f.left, f.right]) - truth
                          for f in (w.ideal_features(0.5, rng) for _ in range(400))]).reshape(-1)
    assert abs(residuals.mean()) < 0.02
    assert residuals.std() == pytest.approx(0.5, rel=0.03)
    exact = w.ideal_features(0.0, rng)
    assert np.array_equal(np.hstack([exact.left, exact.right]), truth)
    with pytest.raises(InputError):
        w.ideal_features(-1.0, rng)
    with pytest.raises(InputError):
        w.ideal_features(0.5, None)


def test_features_nan_outside_image_and_behind(geometry_world):
    w = geometry_world
    w.set_joint_positions(np.radians([150, 30, -90, 0, -45, 90]))  # arm turned away from the rig
    f = w.ideal_features(0.3, np.random.default_rng(0))
    assert np.isnan(f.left).all() and np.isnan(f.right).all()
    cam = w.cameras[0]
    behind = cam.center - 0.5 * cam.R[2]
    assert np.isnan(cam.project(behind[None])).all()


def test_position_limits_clamp_velocity_commands(geometry_world):
    w = geometry_world
    w.set_joint_positions(w.task('paper')[0])
    applied = w.command_velocity([100.0, -100.0, 0.5, 0, 0, 0])
    assert applied[0] == w.velocity_limits[0] and applied[1] == -w.velocity_limits[1]
    for _ in range(60):
        w.step()
    q = w.joint_positions()
    assert q[0] == pytest.approx(w.upper_limits[0]) and q[1] == pytest.approx(w.lower_limits[1])
    assert (q >= w.lower_limits).all() and (q <= w.upper_limits).all()
    assert w.joint_velocities()[0] == 0.0  # stopped at the limit
    with pytest.raises(InputError):
        w.command_velocity([np.nan] * 6)
    with pytest.raises(InputError):
        w.command_velocity([0.1] * 5)
    with pytest.raises(InputError):
        w.set_joint_positions(w.upper_limits + 0.1)


def test_velocity_command_is_held(geometry_world):
    w = geometry_world
    q0 = w.task('paper')[0]
    w.set_joint_positions(q0)
    qdot = np.array([0.1, -0.05, 0.02, 0.2, -0.1, 0.3])
    w.command_velocity(qdot)
    t0 = w.time
    for _ in range(10):  # 10 frames at 20 Hz = 0.5 s
        w.step()
    assert w.time - t0 == pytest.approx(0.5)
    assert np.allclose(w.joint_positions(), q0 + qdot * 0.5)
    assert np.allclose(w.joint_velocities(), qdot)
    w.step(0.25)
    assert np.allclose(w.joint_positions(), q0 + qdot * 0.75)


def test_trajectory_following(geometry_world):
    w = geometry_world
    start, goal = w.task('translate')
    w.set_joint_positions(start)
    mid = 0.5 * (start + goal)
    w.command_trajectory([(1.0, mid), (2.0, goal)])
    assert w.trajectory_active
    t0 = w.time
    w.step(0.5)
    assert np.allclose(w.joint_positions(), start + 0.5 * (mid - start), atol=1e-9)
    w.step(1.0)
    assert np.allclose(w.joint_positions(), mid + 0.5 * (goal - mid), atol=1e-9)
    w.step(1.0)
    assert np.allclose(w.joint_positions(), goal) and not w.trajectory_active
    assert w.time - t0 == pytest.approx(2.5)
    # a subset of joints by name; the others hold; a too-fast trajectory is velocity-limited
    w.command_trajectory([(0.1, [goal[0] - 1.0])], joint_names=['joint1'])
    w.step(0.1)
    q = w.joint_positions()
    assert q[0] == pytest.approx(goal[0] - w.velocity_limits[0] * 0.1)
    assert np.allclose(q[1:], goal[1:])
    w.step(1.0)
    assert w.joint_positions()[0] == pytest.approx(goal[0] - 1.0)
    # positions past the limits are clamped
    w.command_trajectory([(0.5, [w.upper_limits[4] + 1.0])], joint_names=['joint5'])
    w.step(2.0)
    assert w.joint_positions()[4] == pytest.approx(w.upper_limits[4])
    for bad in ([(1.0, [0.0])], [(1.0, [np.inf] * 6)], [(1.0, goal), (0.5, goal)], [(-1.0, goal)]):
        with pytest.raises(InputError):
            w.command_trajectory(bad)
    with pytest.raises(InputError):
        w.command_trajectory([(1.0, [0.0])], joint_names=['no_such_joint'])


def test_trajectory_with_velocities_is_cubic(geometry_world):
    w = geometry_world
    start, goal = w.task('small')
    w.set_joint_positions(start)
    w.command_trajectory([(2.0, goal, np.zeros(6))])
    w.step(1.0)
    assert np.allclose(w.joint_positions(), 0.5 * (start + goal), atol=1e-9)  # symmetric Hermite
    w.step(0.5)
    s = 0.75
    expected = start + (3 * s ** 2 - 2 * s ** 3) * (goal - start)
    assert np.allclose(w.joint_positions(), expected, atol=1e-9)


def test_time_is_exact_and_rates_validated():
    w = StereoArmWorld(render=False, physics_rate=1000.0, camera_rate=25.0)
    try:
        assert w.steps_per_frame == 40
        for _ in range(1000):
            w.step()
        assert w.time == 40.0
    finally:
        w.close()
    with pytest.raises(InputError):
        StereoArmWorld(render=False, physics_rate=400.0, camera_rate=30.0)


def test_kuka_iiwa_from_pybullet_data():
    scene = load_scene(config_file('scene_kuka.yaml'))
    assert scene.robot.urdf.endswith('kuka_iiwa/model.urdf')
    with StereoArmWorld(scene, render=True) as w:
        assert w.n_joints == 7 and w.joint_kinds == [REVOLUTE] * 7
        for name in scene.task_names:
            start, _ = w.task(name)
            w.set_joint_positions(start)
            assert np.isfinite(np.hstack(w.true_projections())).all()
        left, _ = w.render_marker_masks()
        assert all((left == k).sum() > 50 for k in range(w.n_markers))


def test_prismatic_robot():
    scene = load_scene(config_file('scene_prismatic.yaml'))
    with StereoArmWorld(scene, render=False) as w:
        assert w.joint_kinds.count(PRISMATIC) == 2
        k = w.joint_names.index('lift')
        start, _ = w.task('lift')
        assert start[k] == pytest.approx(0.06)  # metres, not converted from degrees
        w.set_joint_positions(start)
        m0 = w.marker_positions()
        qdot = np.zeros(w.n_joints)
        qdot[k] = 0.1
        w.command_velocity(qdot)
        w.step(0.5)
        assert w.joint_positions()[k] == pytest.approx(0.11)
        # a vertical lift translates every marker by 5 cm straight up
        assert np.allclose(w.marker_positions() - m0, [0.0, 0.0, 0.05], atol=1e-6)
        w.command_velocity(-10 * qdot)  # clamped to 0.25 m/s, stops at 0 m
        w.step(2.0)
        assert w.joint_positions()[k] == pytest.approx(0.0)


def test_scene_errors_name_the_field(tmp_path):
    base = {'robot': {'urdf': 'puma560.urdf'}, 'markers': {'list': [{'offset': [0, 0, 0]}]}}
    assert scene_from_dict(base).robot.urdf.endswith('puma560.urdf')
    cases = [
        ({'robot': {'urdf': 'nope.urdf'}}, 'robot.urdf'),
        ({'markers': {'list': [{'offset': [0, 0]}]}}, 'markers.list[0].offset'),
        ({'markers': {'list': [{'offset': [0, 0, 0], 'colour': [2, 0, 0]}]}}, 'colour'),
        ({'rig': {'baseline': -1}}, 'baseline'),
        ({'tasks': {'list': [{'name': 'a', 'start': [0, 0], 'goal': [0]}]}}, 'tasks.list[0]'),
        ({'robot': {'urdf': 'puma560.urdf', 'colour': 1}}, 'robot'),
    ]
    for patch, needle in cases:
        with pytest.raises(SceneError, match=needle.replace('[', r'\[').replace(']', r'\]')):
            scene_from_dict({**base, **patch})
    bad = tmp_path / 'bad.yaml'
    bad.write_text('robot: [unclosed')
    with pytest.raises(SceneError, match='YAML'):
        load_scene(bad)
    scene = scene_from_dict({**base, 'robot': {'urdf': 'puma560.urdf', 'joints': ['joint1', 'nope']}})
    with pytest.raises(SceneError, match='nope'):
        StereoArmWorld(scene, render=False)
    scene = scene_from_dict({**base, 'tasks': {'list': [{'name': 't', 'start': [0] * 5, 'goal': [0] * 5}]}})
    with pytest.raises(SceneError, match='task'):
        StereoArmWorld(scene, render=False)


def test_parallel_rendering_matches_serial(world):
    configurations = world.task('depth')
    serial = []
    for q in configurations:
        world.set_joint_positions(q)
        serial.append(world.render())
    with StereoArmWorld(render=True, parallel=True, start=configurations[0]) as par:
        for i in (0, 1, 0):     # the helper renders each anew (a configuration changed in between)
            par.set_joint_positions(configurations[i])
            pair = par.render()
            assert np.array_equal(pair[0], serial[i][0]) and np.array_equal(pair[1], serial[i][1])
        assert par.render_counts == (6, 0)


def test_a_failed_left_render_leaves_no_stale_right_image_behind(world):
    import pybullet as pb
    a, b = world.task('depth')
    serial = []
    for q in (a, b):
        world.set_joint_positions(q)
        serial.append(world.render())
    with StereoArmWorld(render=True, parallel=True, start=a) as par:
        renderer = par._renderer
        real = renderer.camera

        def left_fails(k, segmentation=False):
            if k == 0:
                raise pb.error('the left render failed')
            return real(k, segmentation)

        renderer.camera = left_fails
        with pytest.raises(pb.error):
            par.render()
        renderer.camera = real
        for i in (1, 0):    # the helper's answer to the failed frame was taken: each image is of its state
            par.set_joint_positions((a, b)[i])
            left, right = par.render()
            assert np.array_equal(left, serial[i][0]) and np.array_equal(right, serial[i][1])
            # and no answer is left unread (a result() reading an older answer copies whatever the helper's
            # shared image holds then: the previous frame's when the helper runs late, under load)
            assert not renderer._worker._conn.poll(0.3)


def test_a_state_rendered_again_gives_the_same_pixels_without_rendering(world):
    renderer = world._renderer
    q = world.task('depth')[1]
    world.set_joint_positions(q)
    first = world.render()
    renders, reused = world.render_counts
    world.command_velocity(np.zeros(world.n_joints))
    world.step()                                    # standing still: the same configuration
    again = world.render()
    single = world.render_camera(1)
    assert world.render_counts == (renders, reused + 3)
    fresh = renderer.rgb(0), renderer.rgb(1)       # rendered now, serially, nothing kept
    for k in range(2):
        assert np.array_equal(again[k], first[k]) and np.array_equal(again[k], fresh[k])
    assert np.array_equal(single, fresh[1])
    again[0][:] = 0                                 # a caller's change does not reach the kept image
    assert np.array_equal(world.render()[0], fresh[0])
    handle = world.add_box([0.05, 0.05, 0.05], world.marker_positions()[0])
    boxed = world.render()                          # an obstacle changed: rendered anew
    assert world.render_counts[0] == renders + 2 and not np.array_equal(boxed[0], fresh[0])
    world.remove_body(handle)
    world.command_velocity(np.full(world.n_joints, 0.1))
    world.step()                                    # moved: rendered anew
    moved = world.render()
    assert world.render_counts[0] == renders + 4 and not np.array_equal(moved[0], fresh[0])
    world.command_velocity(np.zeros(world.n_joints))


def test_rgb_of_is_the_first_three_channels():
    rgba = np.random.default_rng(3).integers(0, 256, size=(5, 7, 4), dtype=np.uint8)
    rgb = rgb_of(rgba)
    assert rgb.shape == (5, 7, 3) and rgb.flags['C_CONTIGUOUS'] and np.array_equal(rgb, rgba[..., :3])


def test_occluding_box_hides_a_marker_in_both_renderers(world):
    q = world.task('bent_home')[0]
    with StereoArmWorld(render=True, parallel=True, start=q) as par:
        target = par.marker_positions()[2]
        handle = par.add_box([0.015, 0.015, 0.015], [5, 5, 5])
        before = par.render()
        for k, cam in enumerate(par.cameras):
            # the box a third of the way from camera k to marker 2: hides it in image k only
            par.move_body(handle, cam.center + 0.33 * (target - cam.center))
            left, right = par.render()
            masks = par.render_marker_masks()
            assert (masks[k] == 2).sum() == 0 and (masks[1 - k] == 2).sum() > 50
            changed = [not np.array_equal(a, b) for a, b in zip((left, right), before)]
            assert changed[k]  # the helper process renders the box too (k = 1: right image)
        par.remove_body(handle)
        after = par.render()
        assert np.array_equal(after[0], before[0]) and np.array_equal(after[1], before[1])
        with pytest.raises(InputError):
            par.move_body(handle, [0, 0, 0])
        with pytest.raises(InputError):
            par.add_box([0.0, 0.01, 0.01], [0, 0, 0])
