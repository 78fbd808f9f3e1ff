"""The study's tasks per scene: the scene file's named tasks, random start/goal pairs and named hard cases.

Every task is a :class:`~sim_bridge.study.core.StudyTask` (start and goal in SI units) with a family:
``named``, ``random`` or ``hard-<kind>``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..world import StereoArmWorld
from .core import StudyTask

__all__ = ['DEFAULT_TASK', 'default_named_tasks', 'named_tasks', 'shipped_scenes']

#: The paper-like task of the PUMA scene (its stretched ``paper`` task straddles the elbow singularity).
DEFAULT_TASK = 'bent_paper'


def shipped_scenes() -> list[Path]:
    """Every scene file shipped in ``config/`` (``scene_*.yaml``), sorted by name."""
    from projective_servo.resources import config_dir
    return sorted(config_dir().glob('scene_*.yaml'))


def named_tasks(world: StereoArmWorld, names) -> list[StudyTask]:
    """The scene's tasks ``names`` (SceneError naming the task and the scene's tasks if one is missing)."""
    return [StudyTask.named(world, name) for name in names]


def default_named_tasks(world: StereoArmWorld) -> list[StudyTask]:
    """:data:`DEFAULT_TASK` if the scene has it, else every task of the scene whose start is not its goal."""
    names = world.scene.task_names
    if DEFAULT_TASK in names:
        return named_tasks(world, [DEFAULT_TASK])
    tasks = named_tasks(world, names)
    return [t for t in tasks if not np.allclose(t.start, t.goal)]
