"""The servo stack alone, for a real arm and real cameras: tracker, calibrator, servo, optional recorder.

    ros2 launch projective_servo servo_stack.launch.py robot_profile:=my_arm.yaml \\
        left_image:=/cam_left/image_raw right_image:=/cam_right/image_raw

The arm's ros2_control driver (a ``JointGroupVelocityController`` on
``/joint_velocity_controller/commands``, a ``JointTrajectoryController`` on
``/joint_trajectory_controller/joint_trajectory``, ``/joint_states``) and the two camera drivers
run on their own; doc/real_arm.md says how to set them up and the order of the service calls.
``left_image``/``right_image`` remap the tracker's image topics to the drivers'.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from projective_servo import topics
from projective_servo.launching import NODE_MODULES, node_parameters


def _node(executable: str, parameters: list, **kwargs) -> Node:
    return Node(package='projective_servo', executable=executable, name=NODE_MODULES[executable][1],
                parameters=parameters, output='screen', emulate_tty=True, **kwargs)


def _nodes(context):
    profile = LaunchConfiguration('robot_profile').perform(context)
    clock = {'use_sim_time': LaunchConfiguration('use_sim_time').perform(context) == 'true'}
    remappings = [(ours, theirs) for ours, theirs in (
        (topics.LEFT_IMAGE, LaunchConfiguration('left_image').perform(context)),
        (topics.RIGHT_IMAGE, LaunchConfiguration('right_image').perform(context))) if ours != theirs]
    nodes = [
        _node('tracker_node', node_parameters('tracker_node', clock,
                                              [LaunchConfiguration('tracker_params').perform(context)]),
              remappings=remappings),
        _node('calibrator_node', node_parameters('calibrator_node', {
            **clock, 'model_path': LaunchConfiguration('model_path').perform(context)}, [profile])),
        _node('servo_node', node_parameters('servo_node', clock, [profile])),
    ]
    if LaunchConfiguration('record').perform(context) == 'true':
        nodes.append(_node('recorder_node', node_parameters('recorder_node', {
            **clock, 'output': LaunchConfiguration('bag').perform(context)})))
    return nodes


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument('robot_profile', default_value='',
                              description='parameter file for the calibrator and the servo: joint names and '
                                          'types, trial amplitudes, velocity and position limits'),
        DeclareLaunchArgument('tracker_params', default_value='',
                              description="extra parameter file for the tracker (your markers' colours)"),
        DeclareLaunchArgument('left_image', default_value=topics.LEFT_IMAGE,
                              description="the left camera driver's sensor_msgs/Image topic"),
        DeclareLaunchArgument('right_image', default_value=topics.RIGHT_IMAGE,
                              description="the right camera driver's sensor_msgs/Image topic"),
        DeclareLaunchArgument('model_path', default_value='MODEL.yaml',
                              description='MODEL.yaml the calibrator writes after ~/acquire and, when it '
                                          'exists, loads and publishes at start-up (the servo takes it from there)'),
        DeclareLaunchArgument('use_sim_time', default_value='false', choices=['true', 'false'],
                              description='true only when a simulator or a bag player publishes /clock'),
        DeclareLaunchArgument('record', default_value='false', choices=['true', 'false'],
                              description='record every topic into an MCAP bag'),
        DeclareLaunchArgument('bag', default_value='', description='bag directory; empty = rosbag2_<date-time>'),
        OpaqueFunction(function=_nodes),
    ])
