"""The tracker core on synthetic images of shaded, anti-aliased spheres with known centres."""

import numpy as np
import pytest

from projective_servo.errors import InputError
from projective_servo.features import StereoFeatures
from projective_servo.tracking import (
    ImageTracker,
    MarkerSpec,
    StereoTracker,
    TrackerConfig,
    add_pixel_noise,
    draw_detections,
    fit_circle,
    hue_of_rgb,
    markers_from_arrays,
    predict_markers,
)
from sim_bridge.testing.images import COLOURS, draw_spheres, fill_rect

SHAPE = (576, 768)
FLAT = [c for rgb in COLOURS for c in rgb]


def markers(**gates):
    gates.setdefault('hue_tolerance', 7.0)
    return markers_from_arrays(range(len(COLOURS)), FLAT, **gates)


def separated_centres(rng, n, margin=40, min_dist=40):
    while True:
        c = rng.uniform([margin, margin], [SHAPE[1] - margin, SHAPE[0] - margin], (n, 2))
        d = np.linalg.norm(c[:, None] - c[None], axis=2) + np.eye(n) * 1e9
        if d.min() > min_dist:
            return c


# -- configuration ---------------------------------------------------------------------------
def test_hue_of_rgb():
    assert hue_of_rgb((255, 0, 0)) == 0 and hue_of_rgb((0, 255, 0)) == pytest.approx(60)
    assert hue_of_rgb((0, 0, 255)) == pytest.approx(120)


def test_red_hue_interval_wraps():
    ranges = MarkerSpec(0, (255, 0, 40), hue_tolerance=8).hsv_ranges()  # hue ~ 175.3
    assert len(ranges) == 2
    assert ranges[0][0][0] == 168 and ranges[0][1][0] == 179 and ranges[1][0][0] == 0 and ranges[1][1][0] == 3


@pytest.mark.parametrize('kwargs, needle', [
    ({'rgb': (300, 0, 0)}, 'rgb'),
    ({'rgb': (120, 120, 120)}, 'saturated'),
    ({'rgb': (255, 0, 0), 'hue_tolerance': 0}, 'hue_tolerance'),
    ({'rgb': (255, 0, 0), 'min_area': 10, 'max_area': 5}, 'min_area'),
    ({'rgb': (255, 0, 0), 'min_axis_ratio': 1.5}, 'min_axis_ratio'),
])
def test_marker_spec_rejects(kwargs, needle):
    with pytest.raises(InputError, match=needle):
        MarkerSpec(id=3, **kwargs)


@pytest.mark.parametrize('ids, colors, needle', [
    ([], [], 'empty'),
    ([0, 1], [255, 0, 0], 'expected 3 x 2'),
    ([0, 0], [255, 0, 0, 0, 255, 0], 'duplicate'),
    ([0, 1], [255, 0, 0, 255, 30, 0], 'confused'),
])
def test_markers_from_arrays_rejects(ids, colors, needle):
    with pytest.raises(InputError, match=needle):
        markers_from_arrays(ids, colors)


def test_markers_from_arrays_order_and_gates():
    ms = markers_from_arrays([7, 3], [0, 0, 255, 0, 255, 0], min_area=5.0, hue_tolerance=10.0)
    assert [m.id for m in ms] == [7, 3] and ms[0].rgb == (0, 0, 255) and ms[1].min_area == 5.0


@pytest.mark.parametrize('kwargs', [{'centroid': 'mean'}, {'roi_half_size': 1}, {'area_ratio': 0},
                                    {'reacquire_interval': 0}, {'max_jump': -1}])
def test_tracker_config_rejects(kwargs):
    with pytest.raises(InputError):
        TrackerConfig(**kwargs)


def test_bad_images_rejected():
    trk = ImageTracker(markers())
    for bad in (np.zeros((10, 10), np.uint8), np.zeros((10, 10, 3), np.float32), np.zeros((0, 10, 3), np.uint8)):
        with pytest.raises(InputError, match='uint8 RGB'):
            trk.update(bad)
    with pytest.raises(InputError, match='predicted'):
        trk.update(np.zeros((10, 10, 3), np.uint8), predicted=np.zeros((2, 2)))


# -- accuracy --------------------------------------------------------------------------------
@pytest.mark.parametrize('centroid', ['binary', 'soft'])
def test_static_accuracy(centroid):
    rng = np.random.default_rng(1)
    errors = []
    for _ in range(6):
        c = separated_centres(rng, 7)
        img = draw_spheres(SHAPE, c, rng.uniform(5, 10, 7), COLOURS)
        got = ImageTracker(markers(), TrackerConfig(centroid=centroid)).update(img)
        errors.append(np.linalg.norm(got - c, axis=1))
    e = np.concatenate(errors)
    assert np.isfinite(e).all()
    assert np.median(e) < 0.12 and e.max() < 0.35


def test_tracking_uses_roi_after_acquisition():
    rng = np.random.default_rng(2)
    c0 = separated_centres(rng, 7, margin=120)
    trk = StereoTracker(markers())
    errors = []
    for f in range(25):
        c = c0 + np.array([3.0 * np.sin(f / 4), 2.0 * f])  # smooth motion, up to 3 px per frame
        img = draw_spheres(SHAPE, c, [8] * 7, COLOURS)
        feats = trk.update(img, img, stamp=f * 0.05)
        assert isinstance(feats, StereoFeatures) and feats.visible.all()
        errors.append(np.linalg.norm(feats.left - c, axis=1))
    assert np.median(errors) < 0.12 and np.max(errors) < 0.35
    # full-frame searches only to acquire (once per marker), then windows
    assert trk.left.stats.full_searches == 7 and trk.left.stats.roi_searches == 24 * 7


# -- robustness ------------------------------------------------------------------------------
def test_spurious_blob_nearest_to_last_position_wins():
    ms = markers()
    red = np.array([[200.0, 200.0]])
    trk = ImageTracker(ms[:1])
    assert np.allclose(trk.update(draw_spheres(SHAPE, red, [8], COLOURS[:1])), red, atol=0.3)
    # a second red blob appears 30 px away: still inside the window; the nearer one is kept
    for f in range(5):
        c = red + [f, 0]
        img = draw_spheres(SHAPE, np.vstack([c, c + [30, 5]]), [8, 8], [COLOURS[0]] * 2)
        assert np.allclose(trk.update(img), c, atol=0.3)


def test_ambiguous_first_acquisition_is_not_guessed():
    img = draw_spheres(SHAPE, [[200, 200], [500, 300]], [8, 8], [COLOURS[0]] * 2)
    trk = ImageTracker(markers()[:1])
    assert np.isnan(trk.update(img)).all()
    assert trk.stats.rejected['ambiguous'] == 1
    # a prediction (e.g. from the projective model) resolves it
    assert np.allclose(trk.update(img, predicted=np.array([[490.0, 310.0]])), [[500, 300]], atol=0.3)


def test_merged_blob_rejected_then_recovered():
    trk = ImageTracker(markers()[:1])
    c = np.array([300.0, 250.0])
    assert np.allclose(trk.update(draw_spheres(SHAPE, [c], [8], COLOURS[:1])), [c], atol=0.3)
    # another red object touching the marker: one elongated blob, not a marker
    merged = draw_spheres(SHAPE, [c, c + [14, 0]], [8, 8], [COLOURS[0]] * 2)
    for _ in range(3):
        assert np.isnan(trk.update(merged)).all()
    assert trk.stats.rejected.get('shape', 0) + trk.stats.rejected.get('area_change', 0) >= 3
    # the object moves away: re-acquired near the last position
    apart = draw_spheres(SHAPE, [c + [1, 0], c + [150, 0]], [8, 8], [COLOURS[0]] * 2)
    assert np.allclose(trk.update(apart), [c + [1, 0]], atol=0.3)


def test_occluder_sliding_over_marker_gives_nan_never_a_biased_point():
    trk = ImageTracker(markers())
    c = np.array([[200.0 + 60 * k, 300.0] for k in range(7)])
    base = draw_spheres(SHAPE, c, [8] * 7, COLOURS)
    trk.update(base)
    seen = []
    # a grey box slides in from the left over marker 2 (x 320), then away again
    for x in list(range(300, 345, 2)) + list(range(345, 295, -3)):
        img = fill_rect(base, 0, 280, x, 320, (60, 60, 60))
        img[:, :300] = base[:, :300]  # the box spans x in [300, x): only marker 2 (x 312..328)
        got = trk.update(img)
        err = np.linalg.norm(got - c, axis=1)
        assert np.all(np.isnan(err) | (err < 0.5)), err  # never a wrong or biased measurement
        assert np.isfinite(got[[0, 1, 3, 4, 5, 6]]).all()
        seen.append(np.isfinite(got[2]).all())
    assert not all(seen) and seen[-1]  # hidden for a while, re-acquired when clear


def test_marker_leaving_the_image_is_nan_and_reacquired():
    trk = ImageTracker(markers()[:2])
    seen = []
    path = [700.0 + 5 * f for f in range(20)] + [800.0 - 5 * f for f in range(25)]
    for u in path:
        c = np.array([[u, 200.0], [300.0, 300.0]])
        got = trk.update(draw_spheres(SHAPE, c, [8, 8], COLOURS[:2]))
        err = np.linalg.norm(got - c, axis=1)
        assert np.all(np.isnan(err) | (err < 0.5)), (u, err)
        assert np.isfinite(got[1]).all()
        seen.append(np.isfinite(got[0]).all())
        if u > 768 + 8:
            assert not seen[-1]
    assert seen[0] and not all(seen) and seen[-1]


def test_model_prediction_beats_constant_velocity():
    """A marker reverses direction while a same-coloured distractor sits where it was heading."""
    trk = ImageTracker(markers()[:1], TrackerConfig(roi_half_size=30))
    for u in (200.0, 210.0, 220.0):
        trk.update(draw_spheres(SHAPE, [[u, 200.0]], [8], COLOURS[:1]))
    img = draw_spheres(SHAPE, [[212.0, 200.0], [231.0, 200.0]], [8, 8], [COLOURS[0]] * 2)
    alone = ImageTracker(markers()[:1], TrackerConfig(roi_half_size=30))
    for u in (200.0, 210.0, 220.0):
        alone.update(draw_spheres(SHAPE, [[u, 200.0]], [8], COLOURS[:1]))
    assert np.allclose(alone.update(img), [[231.0, 200.0]], atol=0.3)  # fooled without a model
    assert np.allclose(trk.update(img, predicted=np.array([[213.0, 201.0]])), [[212.0, 200.0]], atol=0.3)


def test_model_prediction_follows_a_sudden_start():
    """At rest, then 60 px in one frame (a servo's first command): the model's prediction keeps the
    track where the constant-velocity prediction (and its jump gate) would lose it."""
    def run(with_model):
        trk = ImageTracker(markers()[:1], TrackerConfig())
        for _ in range(3):
            trk.update(draw_spheres(SHAPE, [[200.0, 200.0]], [8], COLOURS[:1]),
                       predicted=np.array([[200.0, 200.0]]) if with_model else None)
        moved = draw_spheres(SHAPE, [[260.0, 200.0]], [8], COLOURS[:1])
        return trk.update(moved, predicted=np.array([[259.5, 200.3]]) if with_model else None)
    assert np.isnan(run(False)).all()                       # rejected as a jump, re-acquired later
    assert np.allclose(run(True), [[260.0, 200.0]], atol=0.3)


def test_reacquire_interval_limits_full_frame_searches():
    trk = ImageTracker(markers()[:1], TrackerConfig(reacquire_interval=5))
    empty = np.full(SHAPE + (3,), 90, np.uint8)
    for _ in range(10):
        trk.update(empty)
    assert trk.stats.full_searches == 2


# -- helpers ---------------------------------------------------------------------------------
def test_pixel_noise_seeded_and_nan_preserving():
    f = StereoFeatures(1.0, [0, 1], np.zeros((2, 2)), np.array([[0.0, 0.0], [np.nan, np.nan]]))
    a = add_pixel_noise(f, 0.5, np.random.default_rng(3))
    b = add_pixel_noise(f, 0.5, np.random.default_rng(3))
    assert np.array_equal(a.left, b.left) and not np.allclose(a.left, 0)
    assert np.isnan(a.right[1]).all() and np.isfinite(a.right[0]).all()
    big = StereoFeatures(0.0, np.arange(5000), np.zeros((5000, 2)), np.zeros((5000, 2)))
    assert np.std(add_pixel_noise(big, 0.5, np.random.default_rng(4)).left) == pytest.approx(0.5, rel=0.03)
    assert add_pixel_noise(f, 0.0, np.random.default_rng(0)) is f
    with pytest.raises(InputError):
        add_pixel_noise(f, -1.0, np.random.default_rng(0))


def test_draw_detections_marks_only_finite_points():
    img = np.full((100, 100, 3), 90, np.uint8)
    out = draw_detections(img, np.array([[30.0, 30.0], [np.nan, np.nan]]), [4, 5])
    assert (out[30, 30] != 90).any() and (out[80, 80] == 90).all() and (img == 90).all()


class _StubModel:
    marker_ids = np.array([5, 1, 9])

    def predict(self, q):
        left = np.array([[10.0, 11.0], [20.0, 21.0], [np.inf, 0.0]]) + q[0]
        return left, left + 100


def test_predict_markers_maps_ids():
    left, right = predict_markers(_StubModel(), np.array([1.0]), [1, 5, 7, 9])
    assert np.allclose(left[:2], [[21, 22], [11, 12]]) and np.allclose(right[0], [121, 122])
    assert np.isnan(left[2:]).all() and np.isnan(right[2:]).all()


def test_fit_circle_robust_to_a_cut():
    t = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    arc = np.column_stack([10 + 7 * np.cos(t), 20 + 7 * np.sin(t)])
    centre, radius, frac = fit_circle(arc)
    assert np.allclose(centre, [10, 20]) and radius == pytest.approx(7) and frac == 1
    cut = arc.copy()
    cut[:, 0] = np.minimum(cut[:, 0], 14.0)  # a chord 3 px inside the circle
    centre, radius, frac = fit_circle(cut)
    assert np.allclose(centre, [10, 20], atol=0.2) and frac < 0.93
    assert np.isnan(fit_circle(arc[:4])[0]).all()
