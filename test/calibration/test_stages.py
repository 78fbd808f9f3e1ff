"""The calibration's stages one at a time (projective_servo.calibration.{problem, reconstruction, generators})."""
import numpy as np
import pytest

from projective_servo.calibration import CalibrationSettings, calibrate, paper_protocol
from projective_servo.calibration.generators import fit_generators, jordan_frames
from projective_servo.calibration.problem import Views
from projective_servo.calibration.reconstruction import conditioning_frame, reconstruct
from projective_servo.errors import CalibrationError
from projective_servo.joints import check_generator
from projective_servo.projection import dehomogenize
from projective_servo.testing import random_projective_frame
from sim_bridge.testing.scenes import puma_scene


def _exact_views():
    scene = puma_scene('paper')
    obs = scene.observations(paper_protocol(scene.zero_reference, scene.kinds, scene.amplitudes), 0.0,
                             np.random.default_rng(0))
    return Views.of(obs)


def test_conditioning_frame_centres_points_of_any_projective_frame():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (20, 3)) + [0, 0, 5]
    M = np.c_[X, np.ones(20)] @ random_projective_frame(rng).T
    Y = dehomogenize(M @ conditioning_frame(M).T)
    assert np.isfinite(Y).all()
    np.testing.assert_allclose(Y.mean(axis=0), 0, atol=1e-9)
    assert np.linalg.norm(Y, axis=1).mean() == pytest.approx(np.sqrt(3))
    with pytest.raises(CalibrationError, match='one side of a plane'):
        conditioning_frame(np.vstack([M, -M[:5]]))            # five points with the other sign


def test_reconstruction_and_generators_of_exact_views():
    views = _exact_views()
    rec = reconstruct(views, CalibrationSettings(), np.random.default_rng(0))
    assert rec.sigma < 1e-6 and rec.report['outliers'] == 0 and rec.known0.all()
    assert rec.report['rms_px'] < 1e-6                       # linear triangulation of exact pixels
    gens = fit_generators(rec, CalibrationSettings())
    assert gens.accepted.all() and np.max(gens.rms) < 1e-4
    for G, kind in zip(gens.G, views.kinds):
        check_generator(G, kind, rtol=1e-8)                  # exactly a p-rotation by construction (eq. 24)


def test_views_name_what_is_missing():
    views = _exact_views()
    obs = views.obs
    still = type(obs)(obs.joints, obs.zero_reference, np.repeat(obs.zero_reference[None], obs.n_views, 0),
                      obs.left, obs.right)
    with pytest.raises(CalibrationError, match="joint 'joint_1' did not move"):
        Views.of(still)
    k = 2
    sel, sub_dq = views.single_joint(k)
    assert len(sel) and (sub_dq[:, k] != 0).all() and not np.delete(sub_dq, k, axis=1).any()


def test_settings_reach_the_stages():
    plain = calibrate(_exact_views().obs, CalibrationSettings(robust=False, accept_sigma=1.0, outlier_px=2.0))
    assert plain.stages[-1]['robust_rms_px'] is None          # the default (robust) run: test_pipeline
    assert plain.stages[1]['threshold_px'] == 0.05
    assert plain.rms < 1e-6


def _paper_views_at_1px(seed):
    """The analytic PUMA-like scene, the paper's one motion per joint, 1 px noise (bench_calibration's analytic row)."""
    scene = puma_scene('paper')
    obs = scene.observations(paper_protocol(scene.zero_reference, scene.kinds, scene.amplitudes), 1.0,
                             np.random.default_rng(seed))
    views = Views.of(obs)
    return views, reconstruct(views, CalibrationSettings(), np.random.default_rng(seed))


def test_the_per_joint_fit_does_not_depend_on_the_last_digits_of_its_start():
    """H_J is defined up to the commutant of Ĵ (eq. 22); with that gauge free the fit drifted to a nearly singular
    H_J and stalled where the start's last digits sent it (seed 14: a change of 4e-14 in H0, from the matrix
    logarithm of a renormalized H, took joint 1 from 0.56 to 4.9 px): the fit moves in the 10 directions that
    change G only. (A start that diverges, G growing to 1e8, still ends somewhere else each time, far above the
    noise.)"""
    from projective_servo.calibration.generators import _fit_joint, _view_starts
    views, rec = _paper_views_at_1px(14)
    for k in range(views.n):
        moved = np.flatnonzero(views.single[:, k])
        fit_views = np.concatenate([views.zero_views, moved])
        args = (views.kinds[k], views.dq[fit_views, k], rec.M0[rec.known0], rec.P_left, rec.P_right,
                views.obs.left[fit_views][:, rec.known0], views.obs.right[fit_views][:, rec.known0])
        for H0 in jordan_frames(_view_starts(rec, k, moved)[0][0], views.kinds[k]):
            rms = np.array([_fit_joint(H0 * (1 + rel), *args, max_nfev=400)[1] for rel in (0.0, 1e-13, -3e-14)])
            accepted = rms < 2 * rec.sigma
            assert accepted.all() or not accepted.any(), (k + 1, rms)
            if accepted.any():      # a fit that ends at the noise ends there within 0.2 % (a flat valley)
                np.testing.assert_allclose(rms, rms[0], rtol=2e-3, err_msg=f"joint {k + 1}")


@pytest.mark.parametrize('seed', [14, 2])
def test_every_generator_of_a_noisy_one_motion_acquisition_reaches_the_noise(seed):
    """Seeds 14 and 2 of bench_calibration's analytic row at 1 px: the truth-started per-joint fits all end below
    the noise level. Seed 14: the fit from the trial views' starts did for joints 1, 2, 4, 6 only, and the frames of
    stage 3 built from those ended the calibration 795 px off the truth-started model's held-out error (2.4 px).
    Seed 2: from the generators of the homographies fitted to the triangulated points, joints 2 and 3 ended at 1.64
    and 2.65 px (0.51, 0.63 from the truth), and the calibration 433x off its truth-started held-out error; from
    the homographies refined on the images they end where the truth-started fits do."""
    views, rec = _paper_views_at_1px(seed)
    gens = fit_generators(rec, CalibrationSettings())
    assert gens.accepted.all(), gens.report['joints']
    assert (gens.rms < rec.sigma).all(), gens.report['joints']
    for G, kind in zip(gens.G, views.kinds):
        check_generator(G, kind, rtol=1e-8)


def test_starts_after_the_first_accepted_fit_are_limited_when_none_reaches_the_noise():
    """Eight trial views per joint (36 starts: two homographies each and their means, in both Jordan frames) at
    0.5 px, the noise level taken as half its estimate: every joint is still accepted (below 2 x that) but no fit
    ends below it, so without the limit every start of every joint was tried (68 per joint on the prismatic arm's
    continuous sweep: 25 s of a 26 s calibration)."""
    from dataclasses import replace

    from projective_servo.calibration import trial_poses
    from projective_servo.calibration.generators import EXTRA_STARTS
    scene = puma_scene('paper')
    fractions = (-1.0, -0.75, -0.5, -0.25, 0.25, 0.5, 0.75, 1.0)
    obs = scene.observations(trial_poses(scene.zero_reference, scene.kinds, scene.amplitudes, fractions), 0.5,
                             np.random.default_rng(0))
    rec = reconstruct(Views.of(obs), CalibrationSettings(), np.random.default_rng(0))
    joints = fit_generators(replace(rec, sigma=rec.sigma / 2), CalibrationSettings()).report['joints']
    assert all(j['accepted'] and j['rms_px'] >= rec.sigma / 2 for j in joints), joints
    for j in joints:            # the limit is what stopped them: 36 starts were there
        assert j['starts'] == j['accepted_at'] + EXTRA_STARTS < 36, j


def test_a_first_frame_scored_far_above_the_noise_waits_for_the_others_to_be_scored(monkeypatch):
    """Seed 0 of bench_calibration's analytic row at 1 px: the frame of all the generators scores 26.2 px (35x the
    expected RMS), the best candidate 3.5 px. Adjusted first, the frame of all the generators ran to its evaluation
    limit (8.3 px after 400 evaluations, 6 of the 9 s of the calibration) before the best-scored frame reached the
    noise; now every frame is scored first, and the best-scored is the first adjusted and the one used."""
    from projective_servo.calibration import refinement
    views, _ = _paper_views_at_1px(0)
    starts = []
    adjust = refinement.adjust

    def counted(rec, start, settings):
        starts.append(start.stages[0]['rms_px'])
        return adjust(rec, start, settings)
    monkeypatch.setattr(refinement, 'adjust', counted)
    result = calibrate(views.obs, rng=np.random.default_rng(0))
    upgrade = next(s for s in result.stages if s['name'] == 'upgrade')
    assert upgrade['candidates'] == 31                  # every pair of six joints' generators, and all of them
    assert starts == [upgrade['rms_px']] and upgrade['rms_px'] < 4.0, starts
    bundle = result.stages[-1]
    assert bundle['frame_used'] == 1 and result.rms <= 1.2 * bundle['expected_rms_px'] + 0.01


def test_with_several_views_per_joint_the_first_frame_is_adjusted_before_the_others_are_scored():
    """The multi-angle protocol at 0.5 px, seed 7 of bench_calibration's analytic row: the frame of all the generators
    scores 238x the expected RMS and still leads to the noise. With four views per joint the first frame is adjusted
    whatever its score (scoring the 30 others first cost the continuous sweeps of 102-120 views 1-1.5 s each)."""
    from projective_servo.calibration import trial_poses
    scene = puma_scene('paper')
    obs = scene.observations(trial_poses(scene.zero_reference, scene.kinds, scene.amplitudes, (-1.0, -0.5, 0.5, 1.0)),
                             0.5, np.random.default_rng(7))
    result = calibrate(obs, rng=np.random.default_rng(7))
    upgrade, bundle = next(s for s in result.stages if s['name'] == 'upgrade'), result.stages[-1]
    assert upgrade['rms_px'] > CalibrationSettings().first_frame_score * bundle['expected_rms_px']
    assert upgrade['candidates'] == 1 and bundle['frame_used'] == 1
    assert result.rms <= 1.2 * bundle['expected_rms_px'] + 0.01


def test_an_adjustment_stopped_on_its_evaluation_limit_near_the_noise_is_carried_on():
    """At 1 px a one-motion start could need more than max_nfev evaluations: stopped there, it looked like a
    local minimum (bench_calibration's sim row, seed 19: 0.912 px against 0.844 px from the truth, every other
    frame and restart tried for 115 s). Carried on, it reaches the noise level."""
    scene = puma_scene('paper')
    obs = scene.observations(paper_protocol(scene.zero_reference, scene.kinds, scene.amplitudes), 0.5,
                             np.random.default_rng(1))
    few = dict(max_nfev=6, restarts=0, max_frames=1, robust=False)
    stopped = calibrate(obs, CalibrationSettings(**few, continue_nfev=0), rng=np.random.default_rng(1))
    carried = calibrate(obs, CalibrationSettings(**few), rng=np.random.default_rng(1))
    expected = carried.stages[-1]['expected_rms_px']
    assert 1.2 * expected + 0.01 < stopped.rms <= 2.0 * expected and 'continued_nfev' not in stopped.stages[-1]
    assert carried.rms <= 1.05 * expected and carried.stages[-1]['continued_nfev'] > 0
    assert carried.stages[-1]['nfev'] == 6 + carried.stages[-1]['continued_nfev']


def test_an_optimum_that_is_no_model_is_a_calibration_error(monkeypatch):
    """The sim rig's one-motion views at 1 px without the robust stage (seed 19) ended with both cameras in one
    centre: the model's own check refused it as a ModelFileError, as if a file were wrong. The calibration says
    that it failed, and why."""
    from projective_servo.calibration import pipeline
    from projective_servo.errors import ModelFileError

    def collapsed(**_fields):
        raise ModelFileError('P_left, P_right: the two cameras have the same centre (no stereo baseline)')
    monkeypatch.setattr(pipeline, 'ProjectiveModel', collapsed)
    with pytest.raises(CalibrationError, match='degenerate model .*same centre') as raised:
        calibrate(_exact_views().obs)
    assert not isinstance(raised.value, ModelFileError)
