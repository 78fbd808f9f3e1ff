"""The acquisition sequencer (no ROS): settling, averaging, time-outs, an arm that stops short."""
import numpy as np
import pytest

from projective_servo.calibration.acquisition import Acquisition, AcquisitionSettings
from projective_servo.errors import CalibrationError
from projective_servo.features import StereoFeatures

JOINTS = [('a', 'revolute'), ('b', 'revolute')]


def _frame(t, offset=0.0):
    pts = np.arange(10, dtype=float).reshape(5, 2) + offset
    return StereoFeatures(t, np.arange(5), pts, pts + 100)


def _drive(acq, trajectory, t0=0.0, dt=0.05, frames=True):
    """Feed joint readings q(t) (callable) and a frame per reading until done or 60 s."""
    t = t0
    while not acq.done and t < 60.0:
        q = trajectory(t, acq.command)
        acq.on_joint_state(q, np.zeros(2), t, t)
        if frames:
            acq.on_features(_frame(t, offset=t), t, t)
        acq.tick(t)
        t += dt
    return t


def test_views_are_measured_at_the_encoder_readings():
    poses = np.array([[0.0, 0.0], [0.3, 0.0], [0.0, 0.0]])
    acq = Acquisition(JOINTS, [0.0, 0.0], poses, AcquisitionSettings(frames_per_pose=4), now=0.0)
    _drive(acq, lambda t, target: target + 1e-4)
    obs = acq.observations()
    assert acq.phase == 'done' and len(obs.q) == 3 and not acq.warnings
    np.testing.assert_allclose(obs.q[1], [0.3001, 0.0001])
    assert obs.left.shape == (3, 5, 2) and np.isfinite(obs.left).all()


def test_pose_that_never_settles_times_out_naming_it():
    poses = np.array([[0.0, 0.0], [0.3, 0.0]])
    acq = Acquisition(JOINTS, [0.0, 0.0], poses, AcquisitionSettings(pose_timeout=2.0), now=0.0)
    # the arm keeps oscillating around the second pose
    _drive(acq, lambda t, target: target + 0.01 * np.sin(20 * t))
    assert acq.phase == 'failed' and 'pose 1/2' in acq.error
    with pytest.raises(CalibrationError, match='pose 1/2'):
        acq.observations()


def test_arm_stopped_at_a_limit_is_measured_where_it_stopped():
    poses = np.array([[0.0, 0.0], [0.0, 1.9], [0.0, 0.0]])
    limit = 1.745
    acq = Acquisition(JOINTS, [0.0, 0.0], poses, AcquisitionSettings(frames_per_pose=3, blocked_after=1.0), now=0.0)
    _drive(acq, lambda t, target: np.minimum(target, limit))
    assert acq.phase == 'done', acq.error
    assert len(acq.warnings) == 1 and "joint 'b' at 1.7450, target 1.9000" in acq.warnings[0]
    np.testing.assert_allclose(acq.observations().q[1], [0.0, limit])


def test_without_blocked_after_a_stopped_arm_times_out():
    poses = np.array([[0.0, 0.0], [0.0, 1.9]])
    acq = Acquisition(JOINTS, [0.0, 0.0], poses, AcquisitionSettings(pose_timeout=3.0), now=0.0)
    _drive(acq, lambda t, target: np.minimum(target, 1.745))
    assert acq.phase == 'failed' and "joint 'b'" in acq.error


def test_arm_not_yet_moving_is_not_taken_as_blocked():
    """Still readings right after the command (before blocked_after) must not end the pose."""
    poses = np.array([[0.5, 0.0]])
    acq = Acquisition(JOINTS, [0.0, 0.0], poses, AcquisitionSettings(frames_per_pose=2, blocked_after=1.0), now=0.0)
    start = np.zeros(2)
    # the controller starts moving only at t = 0.6 and arrives at t = 1.5
    _drive(acq, lambda t, target: start + np.clip((t - 0.6) / 0.9, 0, 1) * (target - start))
    assert acq.phase == 'done' and not acq.warnings
    np.testing.assert_allclose(acq.observations().q[0], [0.5, 0.0])


def test_frames_averaged_follow_the_measured_noise():
    """The first pose averages frames_per_pose frames; then as many as the pooled frame-to-frame noise
    needs for a mean within mean_error_px: one for frames that agree, all for noisy ones."""
    poses = np.array([[0.0, 0.0], [0.3, 0.0], [0.0, 0.3], [0.0, 0.0]])
    rng = np.random.default_rng(0)
    for sigma, expected in ((0.0, [5, 1, 1, 1]), (0.03, [5, 3, 3, 3]), (0.5, [5, 5, 5, 5])):
        acq = Acquisition(JOINTS, [0.0, 0.0], poses, AcquisitionSettings(frames_per_pose=5, mean_error_px=0.02),
                          now=0.0)
        t = 0.0
        while not acq.done and t < 60.0:
            acq.on_joint_state(acq.command, np.zeros(2), t, t)
            frame = _frame(t)
            noisy = StereoFeatures(t, frame.ids, frame.left + rng.normal(0, sigma, frame.left.shape),
                                   frame.right + rng.normal(0, sigma, frame.right.shape))
            acq.on_features(noisy, t, t)
            t += 0.05
        assert acq.phase == 'done' and len(acq.observations().q) == 4
        if sigma == 0.03:          # (0.03 / 0.02)^2 = 2.25 -> 3 frames, up to the noise estimate's spread
            assert acq.frames_used[0] == 5 and all(2 <= k <= 4 for k in acq.frames_used[1:]), acq.frames_used
            assert 0.02 < acq.noise_px() < 0.04
        else:
            assert acq.frames_used == expected, (sigma, acq.frames_used)
        # the frames of each view, by stamp (MODEL.yaml quality.view_stamps: the bag analysis takes the same)
        spans = [round((b - a) / 0.05) + 1 for a, b in acq.view_stamps]
        assert spans == acq.frames_used
    # mean_error_px 0: always frames_per_pose
    acq = Acquisition(JOINTS, [0.0, 0.0], poses, AcquisitionSettings(frames_per_pose=4, mean_error_px=0.0), now=0.0)
    _drive(acq, lambda t, target: target, dt=0.05)
    assert acq.frames_used == [4, 4, 4, 4]


def _overlapped(honours_start: bool, overlap: bool = True):
    """Three poses of joint a on the simulator's joint controller; frames say where the arm is at their stamp."""
    from sim_bridge.joint_control import JointController
    from sim_bridge.testing.acquisition_driver import drive
    control = JointController(['a', 'b'], [-5.0, -5.0], [5.0, 5.0], [2.0, 2.0], 400.0)
    poses = np.array([[0.0, 0.0], [0.4, 0.0], [-0.4, 0.0], [0.0, 0.0]])
    acq = Acquisition(JOINTS, [0.0, 0.0], poses, AcquisitionSettings(frames_per_pose=3, settle_samples=2,
                                                                     mean_error_px=0.0, overlap=overlap), 0.0)
    starts = []

    def command(points, start):
        starts.append(start)
        if honours_start:
            control.command_trajectory([(t, list(q), list(v)) for t, q, v in points], start_time=start)
        else:       # at once and at full speed from the start (linear interpolation): the arm leaves at once
            control.command_trajectory([(t, list(q)) for t, q, _ in points])

    def frame():
        q = control.q
        pts = np.tile(q[:1] * 100.0, (5, 2)) + np.arange(10).reshape(5, 2)   # the image shows the arm's angle
        return StereoFeatures(control.time, np.arange(5), pts, pts + 100)

    seconds = drive(acq, command, lambda dt: control.advance(round(dt * 400)),
                    lambda: (round(control.time, 6), control.q.copy(), control.velocity.copy()), frame,
                    [2.0], [5.0], latency=0.15)
    return acq, seconds, starts


def test_with_overlap_the_next_pose_starts_after_the_frames_and_no_frame_of_a_moving_arm_is_used():
    plain, plain_seconds, plain_starts = _overlapped(True, overlap=False)
    acq, seconds, starts = _overlapped(True)
    assert acq.phase == 'done' and plain.phase == 'done'
    # poses 3 and 4 asked for early (at the zero reference the arm settled before three frames gave their period)
    assert all(s is None for s in plain_starts) and [s is not None for s in starts] == [False, False, True, True]
    assert seconds < plain_seconds - 0.15      # simulated: the frames' delivery (0.15 s) no longer waited for
    for a in (plain, acq):
        obs = a.observations()
        np.testing.assert_allclose(obs.q[:, 0], [0.0, 0.4, -0.4, 0.0], atol=2e-3)
        np.testing.assert_allclose(obs.left[:, 0, 0], 100.0 * obs.q[:, 0], atol=0.2)   # each view shows its pose
    # a controller that starts at once, ignoring the start stamp: its frames in motion are refused, the
    # pose asked for again without overlap; the views are still the poses'
    eager, _, eager_starts = _overlapped(False)
    obs = eager.observations()
    assert eager.phase == 'done' and len(eager_starts) > 4
    np.testing.assert_allclose(obs.q[:, 0], [0.0, 0.4, -0.4, 0.0], atol=2e-3)
    np.testing.assert_allclose(obs.left[:, 0, 0], 100.0 * obs.q[:, 0], atol=0.2)


def test_returns_to_the_zero_reference_are_left_out_only_when_its_frames_already_give_it():
    """Frames that agree: the return between two joints would repeat the zero reference's view, so the
    arm goes from joint a's last pose straight to joint b's (the final return stays); noisy frames: every
    return is measured, since their frames average the zero reference down."""
    from projective_servo.calibration.trials import TrialPlan
    rng = np.random.default_rng(1)
    for sigma, returns in ((0.0, 1), (0.5, 2)):
        plan = TrialPlan(np.zeros(2), ['revolute', 'revolute'], [0.4, 0.2], (-1.0, 1.0), return_to_zero=True)
        assert [t is None for t in plan.tags] == [True, False, False, True, False, False, True]
        acq = Acquisition(JOINTS, [0.0, 0.0], None, AcquisitionSettings(frames_per_pose=5, mean_error_px=0.02),
                          now=0.0, plan=plan)
        t, visited = 0.0, []
        while not acq.done and t < 60.0:
            if not visited or not np.array_equal(visited[-1], acq.command):
                visited.append(acq.command.copy())
            acq.on_joint_state(acq.command, np.zeros(2), t, t)
            frame = _frame(t)
            acq.on_features(StereoFeatures(t, frame.ids, frame.left + rng.normal(0, sigma, frame.left.shape),
                                           frame.right + rng.normal(0, sigma, frame.right.shape)), t, t)
            t += 0.05
        assert acq.phase == 'done'
        obs = acq.observations()
        at_zero = ~obs.q.any(axis=1)
        assert at_zero.sum() == returns + 1 and at_zero[0] and at_zero[-1], obs.q
        assert acq.returns_left_out == 2 - returns
        expected = [[0, 0], [0.4, 0], [-0.4, 0], [0, 0.2], [0, -0.2], [0, 0]] if sigma == 0 else \
            [[0, 0], [0.4, 0], [-0.4, 0], [0, 0], [0, 0.2], [0, -0.2], [0, 0]]
        np.testing.assert_allclose(np.array(visited), expected)
        np.testing.assert_allclose(obs.q, expected)


def test_with_overlap_a_needless_return_is_never_asked_for():
    """Overlap asks for the next pose once settled: a needless return is left out before it is asked for."""
    from projective_servo.calibration.trials import TrialPlan
    from sim_bridge.joint_control import JointController
    from sim_bridge.testing.acquisition_driver import drive
    control = JointController(['a', 'b'], [-5.0, -5.0], [5.0, 5.0], [2.0, 2.0], 400.0)
    plan = TrialPlan(np.zeros(2), ['revolute', 'revolute'], [0.4, 0.2], (-1.0, 1.0), return_to_zero=True)
    acq = Acquisition(JOINTS, [0.0, 0.0], None, AcquisitionSettings(overlap=True), 0.0, plan=plan)
    targets = []

    def command(points, start):
        targets.append(np.asarray(points[-1][1]))
        control.command_trajectory([(t, list(q), list(v)) for t, q, v in points], start_time=start)

    def frame():
        pts = np.tile(control.q * 100.0, (5, 1)) + np.arange(10).reshape(5, 2)   # the image shows the arm
        return StereoFeatures(control.time, np.arange(5), pts, pts + 100)

    drive(acq, command, lambda dt: control.advance(round(dt * 400)),
          lambda: (round(control.time, 6), control.q.copy(), control.velocity.copy()), frame, [2.0], [5.0])
    assert acq.phase == 'done' and acq.returns_left_out == 1
    expected = [[0, 0], [0.4, 0], [-0.4, 0], [0, 0.2], [0, -0.2], [0, 0]]
    np.testing.assert_allclose(np.array(targets), expected)       # every command a pose, none repeated
    obs = acq.observations()
    np.testing.assert_allclose(obs.q, expected, atol=2e-3)
    np.testing.assert_allclose(obs.left[:, 0] - [0, 1], 100.0 * obs.q, atol=0.2)     # each view shows its pose


def _lagging_readings(joint_lag: float, lost: int):
    """Three poses on the simulator's joint controller, the joint readings handled ``joint_lag`` s after the
    frames of the same stamp (a calibrator whose executor takes one joint state per wait while five arrive
    per frame, under load), every ``lost``-th frame lost; each frame shows the arm's angle at its stamp."""
    from projective_servo.robot import trial_move_duration
    from sim_bridge.joint_control import JointController
    control = JointController(['a', 'b'], [-5.0, -5.0], [5.0, 5.0], [2.0, 2.0], 400.0)
    poses = np.array([[0.0, 0.0], [0.4, 0.0], [-0.4, 0.0], [0.0, 0.0]])
    acq = Acquisition(JOINTS, [0.0, 0.0], poses, AcquisitionSettings(frames_per_pose=1, settle_samples=2,
                                                                     mean_error_px=0.0, overlap=True), 0.0)
    events, sent, tick = [], 0, 0
    while not acq.done and control.time < 30.0:
        if acq.command_serial != sent:
            sent = acq.command_serial
            start = acq.start_stamp
            q_from = control.q if start is None else acq.start_from
            d = trial_move_duration(acq.command - q_from, np.array([2.0, 2.0]), np.array([5.0, 5.0]))
            control.command_trajectory([(d, list(acq.command), [0.0, 0.0])], start_time=start)
        control.advance(4)
        tick += 1
        t, q = round(control.time, 6), control.q.copy()
        events.append((t + joint_lag, 1, 'joints', t, q, control.velocity.copy()))
        if tick % 5 == 0 and (tick // 5) % lost:
            pts = np.tile(q[:1] * 100.0, (5, 2)) + np.arange(10).reshape(5, 2)
            events.append((t, 0, 'frame', t, StereoFeatures(t, np.arange(5), pts, pts + 100), None))
        events.sort(key=lambda e: (e[0], e[1]))
        while events and events[0][0] <= t + 1e-9:
            _, _, kind, stamp, value, velocity = events.pop(0)
            if kind == 'joints':
                acq.on_joint_state(value, velocity, stamp, t)
            else:
                acq.on_features(value, stamp, t)
    return acq


def test_a_pose_asked_for_again_settles_on_readings_after_the_frame_that_asked_not_on_older_ones():
    """With overlap the next pose starts just after the frames this one needs; when none of them counted in
    time, the pose is asked for again. The arm has meanwhile left for the next pose: joint readings older
    than the frame that saw it (still queued when the joint readings lag the frames) say it stands at the pose,
    and must not settle it, or the frames of the arm on its way are averaged into the view."""
    for lag, lost in ((0.0, 3), (0.06, 3), (0.06, 4), (0.03, 3)):
        acq = _lagging_readings(lag, lost)
        assert acq.phase == 'done', acq.error
        obs = acq.observations()
        np.testing.assert_allclose(obs.q[:, 0], [0.0, 0.4, -0.4, 0.0], atol=2e-3)
        np.testing.assert_allclose(obs.left[:, 0, 0], 100.0 * obs.q[:, 0], atol=0.2)   # each view shows its pose
