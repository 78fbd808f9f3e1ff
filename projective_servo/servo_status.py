"""What the servo controller reports: its states (:class:`ServoState`) and each update's output.

The states carry readable descriptions and diagnostic levels, as moveit_servo's ``StatusCode``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

__all__ = ['ERROR', 'OK', 'WARN', 'ServoOutput', 'ServoState']

#: diagnostic levels (as diagnostic_msgs/DiagnosticStatus)
OK, WARN, ERROR = 0, 1, 2


class ServoState(Enum):
    """Controller states, each with a readable message (as moveit_servo's ``StatusCode``)."""

    IDLE = 'idle'
    RUNNING = 'running'
    PAUSED = 'paused'
    CONVERGED = 'converged'
    HALTED_STALE_INPUT = 'halted_stale_input'
    HALTED_INVALID_INPUT = 'halted_invalid_input'
    HALTED_LOST_MARKERS = 'halted_lost_markers'
    HALTED_SINGULARITY = 'halted_singularity'
    HALTED_JOINT_LIMIT = 'halted_joint_limit'
    HALTED_DIVERGED = 'halted_diverged'
    HALTED_STALLED = 'halted_stalled'

    @property
    def description(self) -> str:
        return _DESCRIPTIONS[self]

    @property
    def halted(self) -> bool:
        return self.name.startswith('HALTED_')

    @property
    def level(self) -> int:
        return ERROR if self.halted else OK


_DESCRIPTIONS = {
    ServoState.IDLE: 'Idle: not servoing',
    ServoState.RUNNING: 'Servoing toward the goal',
    ServoState.PAUSED: 'Paused: holding still; resume continues from the measured state',
    ServoState.CONVERGED: 'Converged: the image error stayed below the tolerance',
    ServoState.HALTED_STALE_INPUT: 'Halted: feature frames or joint states stopped arriving',
    ServoState.HALTED_INVALID_INPUT: 'Halted: invalid input (NaN joint values or a failed computation)',
    ServoState.HALTED_LOST_MARKERS: 'Halted: too few markers visible in both images for the joints',
    ServoState.HALTED_SINGULARITY: 'Halted: very close to a singularity',
    ServoState.HALTED_JOINT_LIMIT: 'Halted: a joint reached its limit margin',
    ServoState.HALTED_DIVERGED: 'Halted: the image error kept growing (divergence)',
    ServoState.HALTED_STALLED: ('Halted: the image error stopped decreasing above the tolerance (a local '
                                'minimum, or a tolerance below the noise)'),
}


@dataclass(frozen=True)
class ServoOutput:
    """The result of one controller update.

    Attributes
    ----------
    command : ndarray, shape (n,)
        Joint velocities in the order of ``ServoConfig.joints``; finite, zero unless RUNNING or
        ``braking``.
    state : ServoState
    message : str
        Readable reason (the state's description plus details).
    iteration : int
        Control updates since the last start.
    error : ndarray, shape (4 k,)
        ``s - s*`` over ``markers_used``, per marker (u_l, v_l, u_r, v_r), the stack the law acted on
        (with ``compensated``, moved forward to when the command acts); empty if unavailable.
    measured_error : ndarray, shape (4 k,)
        The same stack as the frame's features measured it (at their exposure, before the latency
        compensation): what the cameras saw. Equal to ``error`` when not ``compensated``.
    error_rms_px, error_max_px, condition_number : float
        NaN when unavailable (no goal, no model, too few markers).
    markers_used : tuple of int
    gain : float
        lambda used (0 when no command was computed).
    scale : float
        Product of the safety scalings applied (velocity limits, singularity, joint limits), 1 = none.
    warnings : tuple of str
    braking : bool
        Not running, and the command is a step of the ramp down to rest (acceleration limits).
    compensated : bool
        The error was moved forward by the latency compensation.
    """

    command: np.ndarray
    state: ServoState
    message: str
    iteration: int = 0
    error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    measured_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    error_rms_px: float = float('nan')
    error_max_px: float = float('nan')
    condition_number: float = float('nan')
    markers_used: tuple = ()
    gain: float = 0.0
    scale: float = 1.0
    warnings: tuple = ()
    braking: bool = False
    compensated: bool = False

    @property
    def level(self) -> int:
        """OK, WARN (running but slowed) or ERROR (halted)."""
        if self.state.halted:
            return ERROR
        return WARN if self.warnings else OK
