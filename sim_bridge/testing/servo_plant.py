"""The servo tests' synthetic plant: the PUMA-like arm of :mod:`.synthetic` seen through its own exact
projective model (pixels = ``model.predict(q)`` + noise), with a start and a goal configuration."""
from __future__ import annotations

import numpy as np

from projective_servo.features import StereoFeatures
from projective_servo.model import ProjectiveModel

from .synthetic import projective_scene

__all__ = ['JOINTS', 'Q_START', 'Q_GOAL', 'plant_model', 'frame']

JOINTS = tuple(f'joint{k}' for k in range(1, 7))
Q_START = np.radians([1.0, 43.0, -81.0, 54.0, 36.0, -23.0])
Q_GOAL = Q_START + np.radians([10.0, -8.0, 6.0, 15.0, -10.0, 20.0])


def plant_model(seed: int = 3) -> ProjectiveModel:
    """The exact model of the synthetic scene drawn with ``seed`` (zero reference at q = 0)."""
    P_l, P_r, G, M0, _ = projective_scene(np.random.default_rng(seed))
    return ProjectiveModel(joints=[{'name': n, 'type': 'revolute'} for n in JOINTS], zero_reference=np.zeros(6),
                           P_left=P_l, P_right=P_r, generators=G, points=M0)


def frame(model: ProjectiveModel, q, rng, sigma: float = 0.0, hide=(), stamp: float = 0.0) -> StereoFeatures:
    """The features ``model`` predicts at ``q``, with Gaussian pixel noise ``sigma`` and markers ``hide`` unseen."""
    left, right = model.predict(q)
    if sigma:
        left = left + rng.normal(scale=sigma, size=left.shape)
        right = right + rng.normal(scale=sigma, size=right.shape)
    for k in hide:
        left[k] = np.nan
    return StereoFeatures(stamp, model.marker_ids, left, right)
