"""The servo in one process against the simulated arm, with the latencies of a live graph.

The camera exposes every ``world.frame_period`` and its frame reaches the servo ``image_delay`` s
later (a camera pipeline: transport, tracking); the joint encoders (positions and velocities) are
sampled at ``joint_rate`` Hz into a :class:`~projective_servo.latency.JointPredictor` with the
commands sent, and the servo reads the joints at once. Each delivered frame is one
:meth:`~projective_servo.servo.ServoController.step` with the joint values at the frame's exposure
and those predicted for when its command acts, as the servo node does; the command acts
``actuation_delay`` s after it is sent (transport, the controller's cycle) and is held (a forward
velocity controller) until the next one acts; with ``command_period`` the arm takes commands only
every so often, the newest that has arrived (a command buffer of depth 1, as ``sim_node``'s: a
command superseded before it is taken never acts). Features are the world's ideal ones (its true
projections plus Gaussian noise), so the loop is deterministic for a seeded rng.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from projective_servo.latency import HISTORY_HORIZON, JointPredictor
from projective_servo.loop_quality import error_growths, joint_overshoot, path_deviation
from projective_servo.servo import ServoConfig, ServoController, ServoOutput, ServoState, average_frames

__all__ = ['DelayedRun', 'run_delayed']


@dataclass
class DelayedRun:
    """One servo run of :func:`run_delayed`."""

    outputs: list            #: the ServoOutput of every delivered frame
    times: np.ndarray        #: (T,) simulated time of each joint reading (s)
    q: np.ndarray            #: (T, n) joint readings, one per integration tick
    q_goal: np.ndarray       #: (n,) the task's goal configuration

    @property
    def final(self) -> ServoOutput:
        return self.outputs[-1]

    @property
    def errors(self) -> np.ndarray:
        """(F, 4 k) the error stacks of the frames as measured (what the cameras saw, not the compensated
        prediction: doc/live_loop.md) over the first frame's marker set."""
        size = len(self.outputs[0].measured_error)
        return np.array([o.measured_error for o in self.outputs if len(o.measured_error) == size])

    def overshoot(self) -> float:
        """The largest joint overshoot, a fraction of the joint's travel (doc/live_loop.md)."""
        return float(np.nanmax(joint_overshoot(self.q, self.q_goal)))

    def past_zero(self) -> float:
        """How far the error stack ran past zero along its start direction (px)."""
        return path_deviation(self.errors)[1]

    def growths(self) -> int:
        """Frames after the fifth whose |e| grew by more than 5 % (+ 0.5 px)."""
        return error_growths(np.linalg.norm(self.errors, axis=1))

    def settling_frames(self) -> int:
        return len(self.outputs)


def run_delayed(world, model, task: str, image_delay: float, rng, sigma: float = 0.5, goal_frames: int = 10,
                joint_rate: float = 100.0, tick: float = 0.005, max_time: float = 10.0,
                compensate: bool = True, actuation_delay: float = 0.0, predict_effect: bool = True,
                command_period: float = 0.0, **settings) -> DelayedRun:
    """Servo ``world`` (StereoArmWorld) from the start of ``task`` to its goal with delayed frames.

    Parameters
    ----------
    model : ProjectiveModel
        The servo's model of the world.
    image_delay : float
        From a frame's exposure to its delivery to the servo (s, >= 0).
    compensate : bool
        Give the servo the joint values at each frame's exposure (its latency compensation); with
        False it gets none, as a servo without a joint-state history.
    actuation_delay : float
        From a command's sending to its taking effect on the arm (s, >= 0).
    predict_effect : bool
        Give the servo the joint values predicted for when its command acts (the node does); with
        False the compensation moves the features only to the newest joint reading.
    command_period : float
        The arm takes the newest command that has arrived every ``command_period`` s (0: every
        integration tick, so every command acts in turn).
    settings
        More :class:`~projective_servo.servo.ServoConfig` settings; the world's velocity and position
        limits are used unless given.
    """
    q_start, q_goal = world.task(task)
    world.set_joint_positions(q_goal)
    goal = average_frames([world.ideal_features(sigma, rng) for _ in range(goal_frames)])
    world.set_joint_positions(q_start)
    world.command_velocity(np.zeros(world.n_joints))
    limits = {'velocity_limits': world.velocity_limits, 'position_lower': world.lower_limits,
              'position_upper': world.upper_limits}
    ctl = ServoController(ServoConfig(joints=tuple(world.joint_names), **{**limits, **settings}), model)
    ctl.set_goal(goal)
    joints = JointPredictor(max(HISTORY_HORIZON, 4 * image_delay))
    t0 = world.time
    if not ctl.start(world.joint_positions(), t0)[0]:
        raise RuntimeError(f'the servo did not start: {ctl.message}')
    in_flight: list = []          # (delivery time, exposure time, features)
    commands: list = []           # (time it acts, command)
    outputs: list = []
    times, qs = [], []
    next_frame, next_joints, next_take = t0, t0, t0
    while world.time - t0 < max_time:
        t, q = world.time, world.joint_positions()
        if t >= next_take - 1e-9:
            arrived = [c for c in commands if c[0] <= t + 1e-9]
            if arrived:                 # the newest: those before it are superseded
                world.command_velocity(arrived[-1][1])
                del commands[:len(arrived)]
            next_take += command_period
        if t >= next_joints - 1e-9:
            joints.add_joint_state(t, q, world.joint_velocities())
            next_joints += 1.0 / joint_rate
        if t >= next_frame - 1e-9:
            in_flight.append((t + image_delay, t, world.ideal_features(sigma, rng)))
            next_frame += world.frame_period
        while in_flight and in_flight[0][0] <= t + 1e-9:
            _, exposed, features = in_flight.pop(0)
            q_image = joints.at_image(exposed) if compensate else None
            out = ctl.step(features, q, t, t, t, q_at_image=q_image,
                           q_at_effect=joints.at_effect(t) if predict_effect else None)
            outputs.append(out)
            joints.add_command(t, out.command)
            if actuation_delay > 0:
                commands.append((t + actuation_delay, out.command))
            else:
                world.command_velocity(out.command)
        times.append(t)
        qs.append(q)
        if outputs and outputs[-1].state != ServoState.RUNNING and not outputs[-1].braking:
            break
        world.step(tick)
    world.command_velocity(np.zeros(world.n_joints))
    return DelayedRun(outputs, np.array(times), np.array(qs), q_goal)
