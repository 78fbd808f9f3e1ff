"""The parameter scheme: settings declared once (projective_servo.settings), declared on the nodes
(projective_servo.nodes.parameters), and every config/<executable>.yaml checked against them."""
from __future__ import annotations

import array
import importlib
import re
from dataclasses import dataclass

import pytest
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_dict_from_yaml_file

from projective_servo.launching import NODE_MODULES
from projective_servo.nodes.parameters import NodeParameters
from projective_servo.resources import config_file
from projective_servo.servo import ServoConfig
from projective_servo.settings import SettingError, build, setting, settings_of

JOINTS = ('a', 'b', 'c')


@dataclass(frozen=True)
class Example:
    count: int = setting(3, 'how many', range=(1, 10))
    scale: float = setting(1.5, 'how much', range=(0.0, 2.0))
    limits: tuple | None = setting(None, 'limits', kind='float[]')
    ids: tuple = setting((1, 2), 'ids', range=(0, 9))
    label: str | None = setting(None, 'a name', kind='str')
    automatic: int | None = setting(None, '0 = automatic', kind='int', range=(1, 5))
    flag: bool = setting(False, 'on or off')
    renamed: float = setting(2.0, 'renamed', name='ros_renamed')

    def __post_init__(self):
        if self.renamed > 10:
            raise ValueError(f'renamed: too large ({self.renamed})')


# -- the settings module (no ROS) ------------------------------------------------------------
def test_values_are_taken_as_users_type_them():
    s = {x.name: x for x in settings_of(Example)}
    assert s['scale'].parse(1) == 1.0 and isinstance(s['scale'].parse(1), float)     # an integer for a float
    assert s['limits'].parse(array.array('q', [1, 2])) == (1.0, 2.0)                  # rclpy's integer arrays
    assert s['ids'].parse(array.array('q', [3])) == (3,)
    assert s['limits'].parse([]) is None and s['limits'].parse(None) is None           # [] (rcl: not set) = none
    assert s['label'].parse('') is None and s['automatic'].parse(0) is None           # '' and 0 = none
    assert s['automatic'].parse(2) == 2


def test_ros_defaults_spell_none_one_way_per_kind():
    ros = {x.name: x.ros_default for x in settings_of(Example)}
    assert ros == {'count': 3, 'scale': 1.5, 'limits': [], 'ids': [1, 2], 'label': '', 'automatic': 0,
                   'flag': False, 'ros_renamed': 2.0}


@pytest.mark.parametrize(('name', 'value', 'match'), [
    ('count', 2.5, 'count: expected an integer'),
    ('count', True, 'count: expected an integer'),
    ('count', 11, r'count: 11 is out of its range \[1, 10\]'),
    ('scale', 'x', 'scale: expected a number'),
    ('scale', float('nan'), 'scale: expected a number'),
    ('ids', [1, 10], r'ids: 10 is out of its range'),
    ('ids', 'abc', 'ids: expected a list'),
    ('flag', 1, 'flag: expected true or false'),
    ('label', 5, 'label: expected a string'),
    ('ros_renamed', 11.0, r'^ros_renamed: too large'),       # the class's own check, renamed to the ROS name
])
def test_a_bad_value_is_refused_naming_the_parameter(name, value, match):
    with pytest.raises(SettingError, match=match):
        build(Example, {name: value})


def test_servo_errors_name_the_parameter_as_the_user_typed_it():
    """Issue 11: a wrong-length position_limits_lower was refused as 'position_lower: ...'."""
    with pytest.raises(SettingError, match=r'^position_limits_lower: expected one value or one per joint \(3\)'):
        build(ServoConfig, {'position_limits_lower': [0.0, 1.0], 'position_limits_upper': [2.0]}, joints=JOINTS)
    with pytest.raises(SettingError, match=r'^position_limits_lower and position_limits_upper: give both'):
        build(ServoConfig, {'position_limits_upper': [2.0]}, joints=JOINTS)


def test_the_python_api_and_the_node_share_the_defaults():
    built = build(ServoConfig, {s.name: s.ros_default for s in settings_of(ServoConfig)})
    assert built == ServoConfig(joints=built.joints)


# -- the config files --------------------------------------------------------------------------
def _comment_of(text: str, name: str) -> str:
    """The comment on the line of ``name`` and the comment lines right above it."""
    lines = text.splitlines()
    k = next(i for i, line in enumerate(lines) if re.match(rf'\s+{re.escape(name)}:', line))
    out = [lines[k].partition('#')[2]]
    while k > 0 and lines[k - 1].strip().startswith('#'):
        k -= 1
        out.append(lines[k])
    return ' '.join(out)


@pytest.mark.parametrize('executable', sorted(NODE_MODULES))
def test_config_file_values_are_the_declared_defaults_or_documented_overrides(executable):
    module_name, node_name = NODE_MODULES[executable]
    module = importlib.import_module(module_name)
    path = config_file(f'{executable}.yaml')
    # rclpy's own loader: values typed as a node receives them (integer arrays as array.array)
    values = {n: Parameter.from_parameter_msg(p).value
              for n, p in parameter_dict_from_yaml_file(str(path), target_nodes=[node_name]).items()}
    assert module.NODE_NAME == node_name and values, f'{executable}.yaml: no parameters for node {node_name}'
    declared = {s.name: s for schema in module.SETTINGS for s in settings_of(schema)}
    assert set(values) <= set(declared), f'{executable}.yaml sets undeclared parameters'
    text = path.read_text()
    for name in set(declared) - set(values):      # left out on purpose: the file's comments say so
        assert re.search(rf'#.*\b{name}\b', text), f'{name} is neither in {executable}.yaml nor named in its comments'
    for name, value in values.items():
        s = declared[name]
        if name in module.CONFIG_OVERRIDES:
            assert s.parse(value) != s.parse(s.ros_default), f'{name} is listed as an override but is the default'
            assert 'override' in _comment_of(text, name), f'{name}: the YAML must say why it overrides'
        else:
            assert s.parse(value) == s.parse(s.ros_default), f'{executable}.yaml {name}: {value!r} is not the ' \
                f'declared default {s.ros_default!r} (make it the default, or a documented override)'
    assert set(module.CONFIG_OVERRIDES) <= set(values)


# -- on a node --------------------------------------------------------------------------------
class ExampleNode(Node):
    def __init__(self, **kwargs):
        super().__init__('example', **kwargs)
        self.applied = []
        self.parameters = NodeParameters(self, (Example,), check=self._check,
                                         apply=lambda values, changed: self.applied.append(changed))

    @staticmethod
    def _check(values):
        if values[Example].count == 7:
            raise ValueError('count: 7 is refused by the node')


def test_node_declares_described_ranged_parameters(ros_context):
    node = ExampleNode(context=ros_context)
    try:
        d = node.describe_parameter('count')
        assert d.description == 'how many' and d.integer_range[0].to_value == 10
        assert node.describe_parameter('scale').floating_point_range[0].to_value == 2.0
        assert 'float[]' in node.describe_parameter('limits').additional_constraints
        assert '[] = none' in node.describe_parameter('limits').additional_constraints
        assert node.has_parameter('ros_renamed') and not node.has_parameter('renamed')
        assert node.parameters.get(Example) == Example()
    finally:
        node.destroy_node()


def test_a_refused_change_leaves_the_node_unchanged(ros_context):
    node = ExampleNode(context=ros_context)
    try:
        # atomically: a good and a bad value together are both refused
        result = node.set_parameters_atomically([Parameter('scale', value=0.5), Parameter('count', value=7)])
        assert not result.successful and 'count: 7 is refused' in result.reason
        assert node.get_parameter('scale').value == 1.5 and node.parameters.get(Example).scale == 1.5
        assert node.applied == []
        result = node.set_parameters([Parameter('limits')])[0]         # NOT_SET would undeclare it
        assert not result.successful and 'cannot be unset' in result.reason and node.has_parameter('limits')
        result = node.set_parameters([Parameter('limits', value=['x'])])[0]
        assert not result.successful and result.reason.startswith('limits: expected a number')
        # accepted: applied in the post-set callback, typed as users type them
        changes = [Parameter('scale', value=1), Parameter('limits', value=[1, 2])]
        assert node.set_parameters_atomically(changes).successful
        assert node.parameters.get(Example).scale == 1.0 and node.parameters.get(Example).limits == (1.0, 2.0)
        assert node.applied[-1] == {Example: {'scale', 'limits'}}
    finally:
        node.destroy_node()


def test_a_bad_start_up_value_raises_naming_the_parameter(ros_context):
    # an integer where a float is expected: rclpy does not check the range, the settings do
    with pytest.raises(SettingError, match=r'^scale: 3.0 is out of its range \[0, 2\]'):
        ExampleNode(context=ros_context, parameter_overrides=[Parameter('scale', value=3)])
    with pytest.raises(InvalidParameterValueException, match='count out of range'):   # rclpy's descriptor check
        ExampleNode(context=ros_context, parameter_overrides=[Parameter('count', value=11)])


def test_servo_node_refuses_a_wrong_length_limit_naming_it(ros_context):
    from projective_servo.nodes.servo_node import ServoNode
    node = ServoNode(context=ros_context)
    try:
        before = node.controller.config
        result = node.set_parameters([Parameter('position_limits_lower', value=[0.0, 1.0])])[0]
        assert not result.successful and result.reason.startswith('position_limits_lower: expected one value')
        assert node.controller.config == before and node.get_parameter('position_limits_lower').value == []
    finally:
        node.destroy_node()


def test_servo_node_from_its_config_file(ros_context):
    """The real path: --params-file, as ros2 run passes it (integer arrays, an empty list)."""
    from projective_servo.nodes.servo_node import ServoNode
    node = ServoNode(context=ros_context, cli_args=['--ros-args', '--params-file', str(config_file('servo_node.yaml')),
                                                     '--params-file', str(config_file('robots/puma560.yaml'))])
    try:
        cfg = node.controller.config
        assert cfg.markers is None and cfg.velocity_limits[1] == pytest.approx(1.6581)
        assert cfg.position_lower[0] == pytest.approx(-2.792527) and cfg.gain == 4.0
    finally:
        node.destroy_node()


@pytest.mark.parametrize('profile', ['puma560', 'kuka_iiwa14', 'prismatic_arm'])
def test_one_robot_profile_configures_the_calibrator_and_the_servo(ros_context, profile):
    """Issue 13: the node's file, then the robot's (`--params-file` twice); both nodes take the profile."""
    from projective_servo.nodes.calibrator_node import CalibratorNode, CalibratorSettings
    from projective_servo.nodes.servo_node import ServoNode
    from projective_servo.robot import RobotProfile
    expected = RobotProfile.load(config_file(f'robots/{profile}.yaml'))
    args = ['--ros-args', '--params-file', None, '--params-file', str(config_file(f'robots/{profile}.yaml'))]
    servo = ServoNode(context=ros_context, cli_args=[str(config_file('servo_node.yaml')) if a is None else a
                                                      for a in args])
    calibrator = CalibratorNode(context=ros_context, cli_args=[str(config_file('calibrator_node.yaml'))
                                                                if a is None else a for a in args])
    try:
        cfg = servo.controller.config
        assert cfg.joints == expected.joints
        assert cfg.velocity_limits == pytest.approx(expected.velocity_limits)
        assert cfg.acceleration_limits == pytest.approx(expected.acceleration_limits)
        assert cfg.position_lower == pytest.approx(expected.position_limits_lower)
        st = calibrator.parameters.get(CalibratorSettings)
        assert st.profile() == expected
        assert st.kinds == list(expected.joint_types)
    finally:
        servo.destroy_node()
        calibrator.destroy_node()
