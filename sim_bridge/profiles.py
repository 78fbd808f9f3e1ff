"""The robot profile of a simulated scene (issue 13): the shipped one, or one derived from the URDF.

The nodes may not read a URDF; the simulator may. :func:`profile_for_scene` gives the demo, the
study and ``sim_node`` users the ``config/robots/*.yaml`` file whose joints are the scene's, and
otherwise writes one derived from the scene and its URDF (names, types, position and velocity limits
from the URDF or the scene's overrides; acceleration limits and trial amplitudes from
:data:`DERIVED_ACCELERATION` and the paper's defaults), so that any scene runs end to end.
"""
from __future__ import annotations

from pathlib import Path

import yaml

from projective_servo.calibration.protocol import default_amplitudes
from projective_servo.resources import config_dir
from projective_servo.robot import RobotProfile

__all__ = ['DERIVED_ACCELERATION', 'derived_profile', 'profile_for_scene', 'shipped_profile']

#: acceleration limit of a derived profile (rad/s^2 or m/s^2): conservative, what the shipped ones use
DERIVED_ACCELERATION = {'revolute': 5.0, 'prismatic': 1.0}


def shipped_profile(joint_names) -> Path | None:
    """The ``config/robots/*.yaml`` whose joints are exactly ``joint_names``, or None."""
    for path in sorted((config_dir() / 'robots').glob('*.yaml')):
        if list(RobotProfile.load(path).joints) == list(joint_names):
            return path
    return None


def derived_profile(scene, out: Path) -> Path:
    """Write the profile of ``scene`` derived from its URDF into ``out`` (a .yaml path) and return it."""
    from .world import StereoArmWorld
    with StereoArmWorld(scene, render=False) as world:
        table = world.body.joints
    kinds = list(table.kinds)
    values = {
        'robot_name': f'{scene.name}_derived',
        'joints': list(table.names),
        'joint_types': kinds,
        'velocity_limits': [float(v) for v in table.velocity_limits],
        'acceleration_limits': [DERIVED_ACCELERATION[k] for k in kinds],
        'position_limits_lower': [float(v) for v in table.lower],
        'position_limits_upper': [float(v) for v in table.upper],
        'amplitudes': [float(a) for a in default_amplitudes(kinds)],
    }
    RobotProfile.from_parameters(values)        # refuse what the nodes would refuse
    out = Path(out)
    out.write_text(f'# derived from the scene {scene.name!r} and its URDF by sim_bridge.profiles\n'
                   + yaml.safe_dump({'/**': {'ros__parameters': values}}, sort_keys=False))
    return out


def profile_for_scene(scene, out_dir: Path) -> Path:
    """The shipped profile of ``scene``'s arm, else one derived into ``out_dir/robot_profile.yaml``."""
    return shipped_profile(scene.robot.joints) or derived_profile(scene, Path(out_dir) / 'robot_profile.yaml')
