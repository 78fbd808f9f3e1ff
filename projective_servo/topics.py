"""The names the nodes share: the graph's contract in one place (doc: README, "The nodes").

Plain strings (no ROS import), so that the core's bag extraction and the nodes name the same topics.
Shared topics are absolute; a node's own topics and services are private (``~/``, under the node's
name): :func:`private` gives their full name, e.g. ``private(SERVO_NODE, STATUS) == '/servo/status'``.
"""

__all__ = ['CALIBRATOR_ACQUIRE', 'CALIBRATOR_NODE', 'CLOCK', 'COMMAND_TOPICS', 'FEATURES', 'JOINT_STATES',
           'LEFT_IMAGE', 'MODEL', 'PLAYER_NODE', 'RECORDER_NODE', 'RIGHT_IMAGE', 'SERVO_CAPTURE_GOAL',
           'SERVO_ERROR', 'SERVO_GOAL_FEATURES', 'SERVO_MEASURED_ERROR', 'SERVO_NODE', 'SERVO_PAUSE', 'SERVO_START',
           'SERVO_STOP', 'SIM_NODE', 'STATUS', 'TRACKER_DEBUG_IMAGE', 'TRACKER_NODE', 'TRAJECTORY', 'VELOCITY_COMMANDS',
           'private']

# -- shared topics ------------------------------------------------------------------------------
CLOCK = '/clock'
JOINT_STATES = '/joint_states'
FEATURES = '/stereo/features'
LEFT_IMAGE = '/stereo/left/image_raw'
RIGHT_IMAGE = '/stereo/right/image_raw'
MODEL = '/projective_model'
VELOCITY_COMMANDS = '/joint_velocity_controller/commands'
TRAJECTORY = '/joint_trajectory_controller/joint_trajectory'
#: commands a bag player must not replay unless asked: they move a live robot
COMMAND_TOPICS = (VELOCITY_COMMANDS, TRAJECTORY)

# -- node names ---------------------------------------------------------------------------------
SERVO_NODE = 'servo'
CALIBRATOR_NODE = 'calibrator'
TRACKER_NODE = 'feature_tracker'
RECORDER_NODE = 'bag_recorder'
PLAYER_NODE = 'bag_player'
SIM_NODE = 'stereo_arm_sim'

# -- private topics and services (relative to their node) ---------------------------------------
#: every node's diagnostic_msgs/DiagnosticStatus
STATUS = '~/status'
#: the servo's error stack s - s* as its law used it (latency-compensated: predicted for when the command acts)
SERVO_ERROR = '~/error'
#: the same stack as the frame's features measured it (at their exposure): what the cameras saw
SERVO_MEASURED_ERROR = '~/measured_error'
SERVO_GOAL_FEATURES = '~/goal_features'
SERVO_CAPTURE_GOAL = '~/capture_goal'
SERVO_START = '~/start'
SERVO_STOP = '~/stop'
SERVO_PAUSE = '~/pause'
CALIBRATOR_ACQUIRE = '~/acquire'
TRACKER_DEBUG_IMAGE = '~/debug_image'


def private(node: str, name: str) -> str:
    """The full name of ``node``'s private topic or service ``name`` (``~/...``), without a namespace.

    >>> private(SERVO_NODE, SERVO_START)
    '/servo/start'
    """
    if not name.startswith('~/'):
        raise ValueError(f'{name!r} is not a private name (~/...)')
    return f'/{node}/{name[2:]}'
