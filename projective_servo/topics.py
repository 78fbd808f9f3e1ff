"""The names of the topics the nodes share: the graph's contract in one place (README.md, "The nodes").

Plain strings (no ROS import), so that the core's bag extraction and the nodes name the same topics.
"""

__all__ = ['JOINT_STATES', 'FEATURES', 'MODEL', 'VELOCITY_COMMANDS', 'TRAJECTORY', 'COMMAND_TOPICS',
           'LEFT_IMAGE', 'RIGHT_IMAGE']

JOINT_STATES = '/joint_states'
FEATURES = '/stereo/features'
LEFT_IMAGE = '/stereo/left/image_raw'
RIGHT_IMAGE = '/stereo/right/image_raw'
MODEL = '/projective_model'
VELOCITY_COMMANDS = '/joint_velocity_controller/commands'
TRAJECTORY = '/joint_trajectory_controller/joint_trajectory'
#: commands a bag player must not replay unless asked: they move a live robot
COMMAND_TOPICS = (VELOCITY_COMMANDS, TRAJECTORY)
