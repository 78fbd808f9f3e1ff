"""Calibrations that cannot succeed stop early, poor ones say so, failures name the right cause."""
from __future__ import annotations

import numpy as np
import pytest

from projective_servo.calibration import calibrate, multi_angle_protocol, paper_protocol
from projective_servo.calibration.pipeline import poor_result_warnings
from projective_servo.errors import CalibrationError, ModelFileError
from projective_servo.observations import Observations
from sim_bridge.testing.scenes import puma_scene


def _observations(protocol=paper_protocol, sigma=0.3, seed=1):
    scene = puma_scene('paper')
    poses = protocol(scene.zero_reference, scene.kinds, scene.amplitudes)
    return scene.observations(poses, sigma, np.random.default_rng(seed))


def _with(obs, q=None, left=None):
    return Observations(obs.joints, obs.zero_reference, obs.q if q is None else q, obs.left if left is None else left,
                        obs.right, obs.marker_ids)


def test_a_view_shifted_in_one_image_is_named_as_off_the_epipolar_geometry():
    obs = _observations()
    left = obs.left.copy()
    left[5] += 60.0                                  # one image of view 5 moved by 60 px
    with pytest.raises(CalibrationError, match=r'view 5 .*markers are off the epipolar geometry') as err:
        calibrate(_with(obs, left=left))
    assert 'only 0 marker' not in str(err.value)


def test_an_absurd_pixel_is_named():
    obs = _observations()
    left = obs.left.copy()
    left[2, 4, 0] = 1e300
    with pytest.raises(ModelFileError, match=r'views\[2\]\.left: marker 4 at pixel \[1e\+300, .*not a pixel'):
        _with(obs, left=left)


def test_noise_no_model_can_come_from_stops_after_the_epipolar_stage():
    obs = _observations(sigma=30.0)
    log = []
    with pytest.raises(CalibrationError, match=r'pixel noise .* is \d+(\.\d+)? px, above the 5 px'):
        calibrate(obs, log=log.append)
    assert not any('bundle' in line for line in log)   # no bundle adjustment was started


def test_a_view_with_wrong_joint_readings_is_named_in_the_warnings():
    obs = _observations(multi_angle_protocol)
    q = obs.q.copy()
    q[5] = q[5][::-1]                                # one view's joint readings in reverse order
    result = calibrate(_with(obs, q=q))
    warnings = result.model.quality['warnings']
    assert warnings and warnings[0].startswith('poor model')
    assert any(w.startswith('view 5 ') for w in warnings)
    assert not any(w.startswith('view ') and not w.startswith('view 5 ') for w in warnings)


def test_a_good_result_has_no_warnings():
    quality = {'rms_px': 0.28, 'noise_estimate_px': 0.28, 'per_view_rms_px': [0.25, 0.31, None, 0.27]}
    assert poor_result_warnings(quality, np.zeros((4, 2)), 3.0) == []
    quality['per_view_rms_px'][1] = 9.0
    assert [w.split(' (')[0] for w in poor_result_warnings(quality, np.zeros((4, 2)), 3.0)] == ['view 1']
