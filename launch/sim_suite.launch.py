"""The simulated suite: simulator, tracker, calibrator, servo and (optionally) the bag recorder.

    ros2 launch projective_servo sim_suite.launch.py task:=bent_paper record:=true bag:=run1
    ros2 launch projective_servo sim_suite.launch.py scene:=/path/scene_kuka.yaml task:=sweep record:=false

The same graph ``projective-servo demo`` starts (README), without the driver: call the services
yourself (``/calibrator/acquire``, ``/servo/capture_goal``, ``/servo/start``). Every node but the
simulator runs on its ``/clock`` (``use_sim_time``). The calibrator and the servo take the scene's
joint names; ``robot_profile`` adds a parameter file for both (joint types, limits, amplitudes).
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from projective_servo.launching import NODE_MODULES, node_parameters


def _node(executable: str, parameters: list, **kwargs) -> Node:
    return Node(package='projective_servo', executable=executable, name=NODE_MODULES[executable][1],
                parameters=parameters, output='screen', emulate_tty=True, **kwargs)


def _nodes(context):
    from projective_servo.resources import config_file
    from sim_bridge.scene import load_scene
    from sim_bridge.world import StereoArmWorld

    scene = LaunchConfiguration('scene').perform(context) or str(config_file('scene_puma.yaml'))
    task = LaunchConfiguration('task').perform(context)
    with StereoArmWorld(load_scene(scene), render=False) as world:
        world.task(task)                         # an unknown task fails here, naming the scene's tasks
        joints = list(world.joint_names)
    mode = LaunchConfiguration('mode').perform(context)
    noise = float(LaunchConfiguration('noise').perform(context))
    profile = LaunchConfiguration('robot_profile').perform(context)
    sim_time = {'use_sim_time': True}
    nodes = [
        _node('sim_node', node_parameters('sim_node', {
            'scene': scene, 'start_task': task, 'mode': mode,
            'pixel_noise_sigma': noise if mode == 'ideal_features' else 0.0})),
        _node('calibrator_node', node_parameters('calibrator_node', {
            **sim_time, 'joints': joints, 'model_path': LaunchConfiguration('model_path').perform(context)},
            [profile])),
        _node('servo_node', node_parameters('servo_node', {
            **sim_time, 'joints': joints,
            'input_timeout': float(LaunchConfiguration('input_timeout').perform(context))}, [profile])),
    ]
    if mode == 'images':
        nodes.append(_node('tracker_node', node_parameters('tracker_node', {**sim_time, 'pixel_noise_sigma': noise})))
    if LaunchConfiguration('record').perform(context) == 'true':
        nodes.append(_node('recorder_node', node_parameters('recorder_node', {
            **sim_time, 'output': LaunchConfiguration('bag').perform(context)})))
    return nodes


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument('scene', default_value='',
                              description='scene YAML (sim_bridge/scene.py); empty = config/scene_puma.yaml'),
        DeclareLaunchArgument('task', default_value='bent_paper',
                              description="the scene's task whose start is the initial configuration"),
        DeclareLaunchArgument('mode', default_value='images', choices=['images', 'ideal_features'],
                              description='rendered images and the tracker, or analytic features (no tracker)'),
        DeclareLaunchArgument('noise', default_value='0.0', description='pixel noise sigma on the features'),
        DeclareLaunchArgument('robot_profile', default_value='',
                              description='extra parameter file for the calibrator and the servo (empty = none)'),
        DeclareLaunchArgument('model_path', default_value='MODEL.yaml',
                              description='where the calibrator writes (and reloads) the projective model'),
        DeclareLaunchArgument('input_timeout', default_value='0.3',
                              description="the servo's staleness timeout on features and joint states (s)"),
        DeclareLaunchArgument('record', default_value='true', choices=['true', 'false'],
                              description='record every topic into an MCAP bag'),
        DeclareLaunchArgument('bag', default_value='', description='bag directory; empty = rosbag2_<date-time>'),
        OpaqueFunction(function=_nodes),
    ])
