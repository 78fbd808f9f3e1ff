"""Robot profiles (projective_servo.robot): the shipped files, bad profiles refused naming file and field,
the trial-motion time law."""
import numpy as np
import pytest
import yaml

from projective_servo.resources import config_dir
from projective_servo.robot import RobotProfile, RobotProfileError, trial_move_duration
from projective_servo.servo_config import ServoConfig

PROFILES = sorted((config_dir() / 'robots').glob('*.yaml'))
GOOD = """/**:
  ros__parameters:
    robot_name: two
    joints: [a, b]
    joint_types: [revolute, prismatic]
    velocity_limits: [1.0, 0.2]
    acceleration_limits: [4.0, 1.0]
    position_limits_lower: [-3.0, 0.0]
    position_limits_upper: [3.0, 0.3]
    amplitudes: [0.5, 0.1]
"""


def test_every_shipped_profile_loads_and_names_itself():
    assert {p.stem for p in PROFILES} >= {'puma560', 'kuka_iiwa14', 'prismatic_arm'}
    for path in PROFILES:
        profile = RobotProfile.load(path)
        assert profile.name == path.stem
        assert profile.velocity_limits is not None and profile.acceleration_limits is not None
        assert profile.position_limits_lower is not None and len(profile.amplitudes) == len(profile.joints)


def test_the_shipped_profiles_match_their_scenes():
    from sim_bridge.scene import load_scene
    for scene_file, profile in (('scene_puma.yaml', 'puma560'), ('scene_kuka.yaml', 'kuka_iiwa14'),
                                ('scene_prismatic.yaml', 'prismatic_arm')):
        scene = load_scene(config_dir() / scene_file)
        assert list(RobotProfile.load(config_dir() / 'robots' / f'{profile}.yaml').joints) == list(scene.robot.joints)


@pytest.mark.parametrize('edit, match', [
    (('    joints: [a, b]\n', ''), 'joints: missing'),
    (('joints: [a, b]', 'joints: [a, a]'), 'joints: duplicate'),
    (('joint_types: [revolute, prismatic]', 'joint_types: [revolute]'), 'joint_types: expected 2'),
    (('joint_types: [revolute, prismatic]', 'joint_types: [revolute, spherical]'),
     r"unknown type\(s\) \['spherical'\]"),
    (('velocity_limits: [1.0, 0.2]', 'velocity_limits: [1.0, 0.2, 3.0]'), 'velocity_limits: expected 1 or 2'),
    (('velocity_limits: [1.0, 0.2]', 'velocity_limits: [1.0, -0.2]'), 'velocity_limits: expected positive'),
    (('position_limits_upper: [3.0, 0.3]', 'position_limits_upper: [3.0, -0.3]'),
     r"lower must be below upper for joints \['b'\]"),
    (('    position_limits_upper: [3.0, 0.3]\n', ''), 'give both or neither'),
    (('amplitudes: [0.5, 0.1]', 'amplitudes: [0.5, 0.0]'), 'amplitudes: a trial amplitude of 0'),
    (('amplitudes: [0.5, 0.1]', 'amplitudes: [7.0, 0.1]'), r"larger than the joint range for joints \['a'\]"),
    (('    amplitudes: [0.5, 0.1]\n', '    amplitudes: [0.5, 0.1]\n    gain: 3.0\n'), r"unknown field\(s\) \['gain'\]"),
    (('/**:', 'servo:'), "expected '/\\*\\*: ros__parameters:'"),
    (('    amplitudes: [0.5, 0.1]\n', '    amplitudes: [0.5, 0.1]\n    limit_slow_margin: [0.1, 0.0]\n'),
     'limit_slow_margin: expected positive numbers'),
    (('    amplitudes: [0.5, 0.1]\n', '    amplitudes: [0.5, 0.1]\n    limit_halt_margin: [0.1, 0.0, 0.0]\n'),
     'limit_halt_margin: expected 1 or 2 values'),
    (('    amplitudes: [0.5, 0.1]\n', '    amplitudes: [0.5, 0.1]\n    task_rank: 3\n'),
     r'task_rank: expected an integer in \[0, 2\]'),
])
def test_a_bad_profile_is_refused_naming_the_file_and_the_field(tmp_path, edit, match):
    path = tmp_path / 'two.yaml'
    path.write_text(GOOD.replace(*edit))
    with pytest.raises(RobotProfileError, match=match) as info:
        RobotProfile.load(path)
    assert str(path) in str(info.value)


def test_a_profile_may_set_the_servo_settings_that_depend_on_the_arm(tmp_path):
    """Limit margins in the joints' units and the task rank (PROFILE_SERVO_KEYS): the prismatic arm's
    margins are millimetres on its prismatic joints, its task rank 5; the servo takes them."""
    path = tmp_path / 'two.yaml'
    path.write_text(GOOD + '    limit_slow_margin: [0.1, 0.01]\n    limit_halt_margin: [0.02, 0.002]\n'
                    '    task_rank: 1\n')
    assert RobotProfile.load(path).joints == ('a', 'b')
    values = yaml.safe_load((config_dir() / 'robots' / 'prismatic_arm.yaml').read_text())['/**']['ros__parameters']
    profile = RobotProfile.load(config_dir() / 'robots' / 'prismatic_arm.yaml')
    cfg = ServoConfig(joints=profile.joints, position_lower=profile.position_limits_lower,
                      position_upper=profile.position_limits_upper, limit_slow_margin=values['limit_slow_margin'],
                      limit_halt_margin=values['limit_halt_margin'], task_rank=values['task_rank'])
    prismatic = [k for k, t in enumerate(profile.joint_types) if t == 'prismatic']
    ranges = np.subtract(profile.position_limits_upper, profile.position_limits_lower)
    assert cfg.rank == 5 and all(cfg.limit_slow_margin[k] <= 0.1 * ranges[k] for k in prismatic)


def test_a_binary_profile_is_refused_not_a_traceback(tmp_path):
    path = tmp_path / 'bin.yaml'
    path.write_bytes(b'\x00\x01\x02' * 10)
    with pytest.raises(RobotProfileError, match='robot profile'):
        RobotProfile.load(path)


def test_profile_checks_the_joints_of_a_model_or_of_joint_states(tmp_path):
    path = tmp_path / 'two.yaml'
    path.write_text(GOOD)
    profile = RobotProfile.load(path)
    profile.check_joints(['a', 'b'], 'the model')
    with pytest.raises(RobotProfileError, match=r"joints \['a', 'b'\] do not match the model \['a', 'c'\]"):
        profile.check_joints(['a', 'c'], 'the model')


def test_trial_move_duration_is_the_trapezoid_of_the_slowest_joint():
    # full speed reached: d/v + v/a; not reached: 2 sqrt(d/a); no acceleration limit: d/v
    assert trial_move_duration([1.0], [1.0], [4.0]) == pytest.approx(1.0 + 0.25)
    assert trial_move_duration([0.1], [1.0], [4.0]) == pytest.approx(2 * np.sqrt(0.1 / 4))
    assert trial_move_duration([0.5, 0.05], [1.0, 0.02], None) == pytest.approx(2.5)
    assert trial_move_duration([0.0, 0.0], [1.0], [1.0]) == pytest.approx(0.1)     # the minimum
    # a slower, farther joint decides
    assert trial_move_duration([0.2, 0.6], [1.0, 1.0], [5.0]) == pytest.approx(0.6 + 0.2)
