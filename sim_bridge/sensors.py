"""When the simulator's sensors publish: encoders at their own rate, cameras with latency, skew and drops.

Real hardware does not hand a servo one stamp for everything. The joint encoders are read by
ros2_control's joint_state_broadcaster at a rate of their own (typically 100 Hz or more); each
camera exposes its frames when its own clock says so, its driver stamps them with the exposure
time and publishes them some tens of milliseconds later; now and then a frame is lost. The
simulator emulates this (:class:`SensorTiming`, seeded, no ROS, no PyBullet) on the physics-step
grid of the world (``1 / physics_rate`` s, 2.5 ms by default):

* joint states every ``1 / joint_state_rate`` s (``physics_rate`` must be a multiple of it);
* frame k (k = 1, 2, ...) of the left camera is exposed at ``t_k = k / camera_rate``; the right
  camera's frame k at ``t_k + right_stamp_offset + u_k * stamp_jitter``, ``u_k`` uniform in [-1, 1],
  rounded to the physics step. Each image shows the world at its own exposure instant and carries
  that instant as its stamp (the stamps are true; it is the two cameras that are not synchronised),
  so with an offset or jitter the left and right stamps of a pair differ by at most
  ``|right_stamp_offset| + stamp_jitter`` (< half a frame period, so the nearest-stamp partner of
  every right frame is its own left frame);
* each camera's frame is dropped (neither rendered nor published) with probability ``drop_rate``,
  independently per camera and frame;
* an image exposed at t is published at ``t + image_latency`` (rounded to the physics step), its
  stamp still t.

The random draws (three uniforms per frame: left drop, right drop, right jitter, whatever the
settings) come from their own stream of ``seed``, so the same seed gives the same drops and jitter
for every drop rate and jitter amplitude.
"""
from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np

from projective_servo.errors import InputError
from projective_servo.settings import setting

__all__ = ['LEFT', 'RIGHT', 'Capture', 'SensorSchedule', 'SensorTiming', 'Tick']

LEFT, RIGHT = 0, 1
_STREAM = 14  # the sensor draws' stream of the seed (the ideal-features noise uses the seed itself)


@dataclass(frozen=True)
class SensorTiming:
    """How the emulated encoders and cameras publish (see the module docstring); the simulator
    node's parameters of the same names (each declared here once, :mod:`projective_servo.settings`)."""

    joint_state_rate: float = setting(100.0, 'joint states per simulated second (like a joint_state_broadcaster); '
                                      'physics_rate must be a multiple of it', range=(0.1, 100000.0), read_only=True)
    image_latency: float = setting(0.0, "s from an image's exposure (its stamp) to its publication",
                                   range=(0.0, 10.0), read_only=True)
    right_stamp_offset: float = setting(0.0, "s from the left camera's exposure of a frame to the right one's "
                                        '(negative: before)', range=(-1.0, 1.0), read_only=True)
    stamp_jitter: float = setting(0.0, "s, half-width of the uniform jitter of the right camera's exposure (and "
                                  'stamp)', range=(0.0, 1.0), read_only=True)
    drop_rate: float = setting(0.0, 'probability that a camera frame is lost, per camera and frame (< 1)',
                               range=(0.0, 1.0), read_only=True)

    def check(self, physics_rate: float, camera_rate: float) -> None:
        """InputError naming the setting unless these timings fit a world of these rates."""
        for name in ('joint_state_rate', 'image_latency', 'right_stamp_offset', 'stamp_jitter', 'drop_rate'):
            if not math.isfinite(getattr(self, name)):
                raise InputError(f'{name} must be finite, got {getattr(self, name)}')
        ratio = physics_rate / self.joint_state_rate if self.joint_state_rate > 0 else 0.0
        if self.joint_state_rate <= 0 or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise InputError(f'joint_state_rate ({self.joint_state_rate:g} Hz) must divide physics_rate '
                             f'({physics_rate:g} Hz) into whole steps')
        if self.image_latency < 0:
            raise InputError(f'image_latency must be >= 0 s, got {self.image_latency}')
        if self.stamp_jitter < 0:
            raise InputError(f'stamp_jitter must be >= 0 s, got {self.stamp_jitter}')
        half = 0.5 / camera_rate
        if abs(self.right_stamp_offset) + self.stamp_jitter >= half:
            raise InputError(f'|right_stamp_offset| + stamp_jitter ({abs(self.right_stamp_offset):g} + '
                             f'{self.stamp_jitter:g} s) must stay under half the frame period ({half:g} s)')
        if not 0.0 <= self.drop_rate < 1.0:
            raise InputError(f'drop_rate must be in [0, 1), got {self.drop_rate}')

    @property
    def unsynchronised(self) -> bool:
        """The right camera's exposures can differ from the left's."""
        return self.right_stamp_offset != 0.0 or self.stamp_jitter > 0.0


@dataclass(frozen=True)
class Capture:
    """One camera frame: exposed at physics step ``step``, published at step ``release``."""

    camera: int    # LEFT or RIGHT
    frame: int     # k >= 1
    step: int
    release: int
    dropped: bool


@dataclass
class Tick:
    """What happens at physics step ``step`` (in this order: joint state, exposures, publications)."""

    step: int
    joint_state: bool = False
    captures: list = field(default_factory=list)   # Capture exposed now (render them now)
    releases: list = field(default_factory=list)   # Capture to publish now (exposed now or earlier)
    frames_done: list = field(default_factory=list)  # frames whose last capture was released now


class SensorSchedule:
    """The sequence of :class:`Tick` of a world: call :meth:`next_tick` to move on to the next one.

    Parameters
    ----------
    timing : SensorTiming
    physics_rate : float
    steps_per_frame : int
        Physics steps per camera frame.
    seed : int
    start_step : int
        The world's step now; ticks come strictly after it.
    """

    def __init__(self, timing: SensorTiming, physics_rate: float, steps_per_frame: int, seed: int,
                 start_step: int = 0):
        timing.check(physics_rate, physics_rate / steps_per_frame)
        self.timing = timing
        self._steps_per_frame = int(steps_per_frame)
        self._joint_steps = round(physics_rate / timing.joint_state_rate)
        self._latency = round(timing.image_latency * physics_rate)
        self._rate = float(physics_rate)
        self._rng = np.random.default_rng([int(seed), _STREAM])
        self._step = int(start_step)
        self._next_joint = (self._step // self._joint_steps + 1) * self._joint_steps
        self._next_frame = self._step // self._steps_per_frame + 1
        self._captures: list = []   # heap of (step, camera, Capture)
        self._releases: list = []   # heap of (release, camera, Capture)
        self._pending: dict = {}    # frame -> captures not yet released

    @property
    def step(self) -> int:
        """The physics step of the last tick (or the start step)."""
        return self._step

    def _plan(self, k: int) -> None:
        u_left, u_right, u_jitter = self._rng.uniform(size=3)
        t = self.timing
        nominal = k * self._steps_per_frame
        right = nominal + round((t.right_stamp_offset + (2 * u_jitter - 1) * t.stamp_jitter) * self._rate)
        for camera, step, u in ((LEFT, nominal, u_left), (RIGHT, right, u_right)):
            step = max(step, self._step + 1)  # never in the past (a schedule started mid-frame)
            c = Capture(camera, k, step, step + self._latency, bool(u < t.drop_rate))
            heapq.heappush(self._captures, (c.step, c.camera, c))
        self._pending[k] = 2

    def upcoming(self) -> int:
        """The physics step of the next tick (without moving on)."""
        while self._next_frame * self._steps_per_frame <= self._step + 2 * self._steps_per_frame:
            self._plan(self._next_frame)
            self._next_frame += 1
        return int(min(self._next_joint, self._captures[0][0],
                       self._releases[0][0] if self._releases else math.inf))

    def next_tick(self) -> Tick:
        """Move on to the next step at which anything happens, and say what."""
        step = self.upcoming()
        tick = Tick(step)
        if self._next_joint == step:
            tick.joint_state = True
            self._next_joint += self._joint_steps
        while self._captures and self._captures[0][0] == step:
            c = heapq.heappop(self._captures)[2]
            tick.captures.append(c)
            heapq.heappush(self._releases, (c.release, c.camera, c))
        while self._releases and self._releases[0][0] == step:
            c = heapq.heappop(self._releases)[2]
            tick.releases.append(c)
            self._pending[c.frame] -= 1
            if not self._pending[c.frame]:
                del self._pending[c.frame]
                tick.frames_done.append(c.frame)
        self._step = step
        return tick
