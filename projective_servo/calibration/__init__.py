"""Acquisition-phase estimation: trial motions -> projective model (section 6 of the paper).

:func:`calibrate` runs the staged pipeline of :mod:`.pipeline` on :class:`~projective_servo.observations.Observations`
(one module per stage: :mod:`.reconstruction`, :mod:`.generators`, :mod:`.frames`, :mod:`.refinement`;
their inputs and :class:`CalibrationSettings` in :mod:`.problem`);
:mod:`.protocol` gives the poses to visit; :mod:`.bundle` is the shared-rig bundle adjustment and
:mod:`.upgrade` its closed-form start.
"""
from .pipeline import MIN_MARKERS, CalibrationResult, CalibrationSettings, calibrate, check_observations
from .protocol import (
                       MULTI_ANGLE_FRACTIONS,
                       PAPER_FRACTIONS,
                       PAPER_TRIALS_DEG,
                       default_amplitudes,
                       multi_angle_protocol,
                       paper_protocol,
                       trial_poses,
)

__all__ = [
                       'MIN_MARKERS',
                       'MULTI_ANGLE_FRACTIONS',
                       'PAPER_FRACTIONS',
                       'PAPER_TRIALS_DEG',
                       'CalibrationResult',
                       'CalibrationSettings',
                       'calibrate',
                       'check_observations',
                       'default_amplitudes',
                       'multi_angle_protocol',
                       'paper_protocol',
                       'trial_poses',
]
