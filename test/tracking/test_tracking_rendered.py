"""The tracker on frames rendered by the simulator (sim_bridge), against the ground truth.

* accuracy along servo-like trajectories (smooth joint-space paths between the scene's start and
  goal configurations): median error to the analytic projection of the marker centres
  (``world.true_projections()``) <= 0.25 px, 99th percentile <= 1 px, no identity swaps;
* occlusion: a box slid between the left camera and the gripper hides markers; hidden markers
  are NaN, never a wrong point, and are re-acquired when uncovered;
* leaving the image: the base joint turns the gripper out of one image and back.

Ground truth (true projections, segmentation masks) is used only here, to judge the tracker.
"""
import numpy as np
import pytest
import yaml

from projective_servo.resources import config_file
from projective_servo.tracking import tracker_from_parameters
from sim_bridge.scene import load_scene
from sim_bridge.world import StereoArmWorld

FRAMES = 30


def node_parameters():
    """The tracker's deployed parameters, config/tracker_node.yaml."""
    return yaml.safe_load(config_file('tracker_node.yaml').read_text())['feature_tracker']['ros__parameters']


def make_tracker():
    return tracker_from_parameters(node_parameters())


def test_node_config_matches_scene_colours():
    scene = load_scene()
    params = node_parameters()
    assert params['marker_ids'] == [int(m.id) for m in scene.markers]
    assert params['marker_colors'] == [round(255 * c) for m in scene.markers for c in m.colour]


@pytest.fixture(scope='module')
def world():
    w = StereoArmWorld(load_scene())
    try:
        yield w
    finally:
        w.close()


def smooth_path(q0, q1, n):
    s = np.linspace(0.0, 1.0, n)
    s = 3 * s ** 2 - 2 * s ** 3  # zero velocity at both ends, like a servo converging
    return q0 + (q1 - q0) * s[:, None]


@pytest.fixture(scope='module')
def trajectory_frames(world):
    """(task, left, right, true_left, true_right) along two tasks' paths."""
    frames = []
    for task in ('paper', 'depth'):
        q0, q1 = world.task(task)
        for q in smooth_path(q0, q1, FRAMES):
            world.set_joint_positions(q)
            left, right = world.render()
            tl, tr = world.true_projections()
            frames.append((task, left, right, tl, tr))
    return frames


def errors_and_swaps(got, true):
    """Per-marker error (N,) (NaN where not reported) and whether a report is nearer another marker."""
    err = np.linalg.norm(got - true, axis=1)
    d = np.linalg.norm(got[:, None] - true[None], axis=2)
    d[np.isnan(d)] = np.inf
    swapped = np.isfinite(err) & (np.argmin(d, axis=1) != np.arange(len(got)))
    return err, swapped


def test_trajectory_accuracy_no_swaps(world, trajectory_frames):
    errors, swaps, trackers = [], 0, {}
    for task, left, right, tl, tr in trajectory_frames:
        if task not in trackers:
            trackers[task] = make_tracker()
        feats = trackers[task].update(left, right)
        assert np.array_equal(feats.ids, world.marker_ids)
        for got, true in ((feats.left, tl), (feats.right, tr)):
            e, s = errors_and_swaps(got, true)
            errors.append(e)
            swaps += int(s.sum())
    e = np.concatenate(errors)
    reported = e[np.isfinite(e)]
    assert swaps == 0
    assert np.median(reported) <= 0.25, np.median(reported)
    assert np.percentile(reported, 99) <= 1.0, np.percentile(reported, 99)
    # markers are only dropped when partly hidden (e.g. behind another marker): rarely
    assert len(reported) >= 0.95 * len(e), f'{len(e) - len(reported)} of {len(e)} marker images not reported'
    for trk in trackers.values():  # full-frame searches only to acquire and re-acquire
        assert trk.left.stats.roi_searches > 5 * trk.left.stats.full_searches


@pytest.fixture
def occluder(world):
    """A grey box in the world (removed afterwards, through the world's obstacles: what a render depends
    on, sim_bridge.rendering); returns a function moving it."""
    box = world.add_box([0.012, 0.012, 0.012], [5, 5, 5], rgba=(0.3, 0.3, 0.3, 1))

    def move(position):
        world.move_body(box, list(map(float, position)))

    try:
        yield move
    finally:
        world.remove_body(box)


def test_occluded_markers_are_nan_and_reacquired(world, occluder):
    q0, _ = world.task('paper')
    world.set_joint_positions(q0)
    trk = make_tracker()
    markers = trk.markers
    cam = world.cameras[0]
    target = world.marker_positions()[2]
    # a box a third of the way from the left camera to marker 2, swept across the line of sight
    base = cam.center + 0.33 * (target - cam.center)
    sideways = cam.R[0]
    occluder(base + 1.0 * sideways)
    full_l, full_r = (np.bincount(m[m >= 0], minlength=len(markers)) for m in world.render_marker_masks())
    hidden_seen = 0
    prev_full = np.ones(len(markers), bool)
    reported_when_hidden = 0
    for s in np.concatenate([np.linspace(-0.05, 0.05, 24), [1.0]]):
        occluder(base + s * sideways)
        left, right = world.render()
        feats = trk.update(left, right)
        mask_l, _ = world.render_marker_masks()
        visible = np.bincount(mask_l[mask_l >= 0], minlength=len(markers))
        tl, tr = world.true_projections()
        for got, true in ((feats.left, tl), (feats.right, tr)):
            e, swapped = errors_and_swaps(got, true)
            assert not swapped.any()
            assert np.all(np.isnan(e) | (e < 1.0)), e  # a reported marker is never a biased point
        hidden = visible == 0
        hidden_seen += int(hidden[2])
        reported_when_hidden += int(np.isfinite(feats.left[hidden]).any())
        fully = visible >= full_l
        # a marker unoccluded in this frame and the previous one is reported
        assert np.isfinite(feats.left[fully & prev_full]).all(), (s, visible, full_l)
        prev_full = fully
    assert hidden_seen >= 3  # the box did hide marker 2 for a while
    assert reported_when_hidden == 0
    assert np.isfinite(feats.left).all() and np.isfinite(feats.right).all()  # all back at the end
    assert full_r.min() > 0


def _exit_sweep(world, q0):
    """Base-joint offsets (radians) turning q0 until >= 4 markers have left one image, and back.

    Returns (offsets, image index 0/1). Found from the true projections, so it follows the scene.
    """
    for a in np.radians(np.arange(3, 121, 3)):
        for sign in (1.0, -1.0):
            q = q0.copy()
            q[0] += sign * a
            world.set_joint_positions(q)
            for k, true in enumerate(world.true_projections()):
                if np.isnan(true).any(axis=1).sum() >= 4:
                    end = a + np.radians(6)
                    steps = np.linspace(0.0, end, int(np.ceil(end / np.radians(3))) + 1)
                    return sign * np.concatenate([steps, steps[::-1][1:]]), k
    raise AssertionError('no base rotation takes the markers out of an image')


def test_marker_leaving_the_image_is_nan_and_reacquired(world):
    q0, _ = world.task('paper')
    world.set_joint_positions(q0)
    assert np.isfinite(np.hstack(world.true_projections())).all()
    sweep, k = _exit_sweep(world, q0)
    trk = make_tracker()
    n = len(trk.markers)
    was_out = np.zeros(n, bool)
    seen_after_return = np.zeros(n, bool)
    for a in sweep:
        q = q0.copy()
        q[0] += a
        world.set_joint_positions(q)
        feats = trk.update(*world.render())
        got = (feats.left, feats.right)[k]
        true = world.true_projections()[k]
        for g, t in zip((feats.left, feats.right), world.true_projections()):
            e, swapped = errors_and_swaps(g, t)
            assert not swapped.any()
            assert np.all(np.isnan(e) | (e < 1.0)), e  # a reported marker is never a wrong point
        out = np.isnan(true).any(axis=1)
        assert np.isnan(got[out]).all()  # outside the image: not seen
        seen_after_return |= was_out & np.isfinite(got).all(axis=1)
        was_out |= out
    assert was_out.sum() >= 4
    assert seen_after_return[was_out].all()  # every marker that left was re-acquired on the way back
    assert np.isfinite(feats.left).all() and np.isfinite(feats.right).all()  # all back at the start pose
