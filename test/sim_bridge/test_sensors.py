"""The emulated encoders and cameras (no ROS): joint-state rate, image latency, right-camera skew, drops."""
from __future__ import annotations

import numpy as np
import pytest

from projective_servo.errors import InputError
from sim_bridge.sensors import LEFT, RIGHT, SensorSchedule, SensorTiming

RATE, SPF = 400.0, 20  # the world's defaults: 400 Hz physics, 20 Hz frames


def _run(timing, frames, seed=0):
    """Ticks until ``frames`` frames are done: (joint-state steps, captures, releases {(cam, frame): step}, done)."""
    schedule = SensorSchedule(timing, RATE, SPF, seed)
    joints, captures, releases, done = [], [], {}, []
    while len(done) < frames:
        tick = schedule.next_tick()
        assert tick.step > (joints[-1] if joints else 0) or not tick.joint_state
        if tick.joint_state:
            joints.append(tick.step)
        captures += tick.captures
        releases.update({(c.camera, c.frame): tick.step for c in tick.releases})
        done += tick.frames_done
    return joints, captures, releases, done


def test_defaults_joint_states_at_100_hz_and_both_cameras_on_the_frame():
    joints, captures, releases, done = _run(SensorTiming(), 10)
    assert np.all(np.diff(joints) == 4) and joints[0] == 4  # 100 Hz on a 400 Hz grid
    assert done == list(range(1, 11))
    for c in captures:
        assert c.step == SPF * c.frame and c.release == c.step and not c.dropped
        assert releases[(c.camera, c.frame)] == c.step
    assert set(SPF * np.arange(1, 11)) <= set(joints)  # a joint state at every frame instant


def test_image_latency_delays_publication_not_the_stamp():
    _, captures, releases, done = _run(SensorTiming(image_latency=0.1), 10)
    assert len(captures) > 20  # exposures run ahead of the publications
    for c in (c for c in captures if c.frame in done):
        assert c.step == SPF * c.frame  # exposed (stamped) on the frame
        assert releases[(c.camera, c.frame)] == c.step + 40  # published 0.1 s later
    assert done == list(range(1, 11))


def test_right_camera_offset_and_jitter_are_bounded_seeded_and_independent_of_drops():
    timing = SensorTiming(right_stamp_offset=0.005, stamp_jitter=0.01)
    _, captures, _, _ = _run(timing, 400, seed=3)
    left = {c.frame: c.step for c in captures if c.camera == LEFT}
    skew = np.array([(c.step - left[c.frame]) / RATE for c in captures if c.camera == RIGHT])
    assert np.all(skew >= 0.005 - 0.01 - 1.25e-3) and np.all(skew <= 0.005 + 0.01 + 1.25e-3)
    assert skew.std() > 0.004 and abs(skew.mean() - 0.005) < 0.002  # uniform: std 0.01 / sqrt(3)
    again = _run(SensorTiming(right_stamp_offset=0.005, stamp_jitter=0.01, drop_rate=0.3), 400, seed=3)[1]
    assert [c.step for c in again] == [c.step for c in captures]
    other = _run(timing, 400, seed=4)[1]
    assert [c.step for c in other] != [c.step for c in captures]


def test_drops_happen_at_the_rate_per_camera_independently():
    _, captures, releases, done = _run(SensorTiming(drop_rate=0.2), 2000, seed=5)
    dropped = np.array([[c.dropped for c in captures if c.camera == k][:2000] for k in (LEFT, RIGHT)])
    rate = dropped.mean(axis=1)
    assert np.all(np.abs(rate - 0.2) < 4 * np.sqrt(0.2 * 0.8 / 2000)), rate
    both = (dropped[0] & dropped[1]).mean()
    assert abs(both - 0.04) < 4 * np.sqrt(0.04 * 0.96 / 2000), both  # independent: 0.2 * 0.2
    assert done == list(range(1, 2001))  # a frame is done (e.g. for synchronous mode) even when dropped
    assert len(releases) >= 2 * 2000


@pytest.mark.parametrize('timing, needle', [
    (SensorTiming(joint_state_rate=300.0), 'joint_state_rate'),
    (SensorTiming(joint_state_rate=0.0), 'joint_state_rate'),
    (SensorTiming(image_latency=-0.01), 'image_latency'),
    (SensorTiming(stamp_jitter=-0.01), 'stamp_jitter'),
    (SensorTiming(right_stamp_offset=0.02, stamp_jitter=0.01), 'half the frame period'),
    (SensorTiming(drop_rate=1.0), 'drop_rate'),
    (SensorTiming(image_latency=float('nan')), 'image_latency'),
])
def test_bad_timings_are_refused_by_name(timing, needle):
    with pytest.raises(InputError, match=needle):
        SensorSchedule(timing, RATE, SPF, 0)
