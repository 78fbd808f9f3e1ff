"""The latency compensation proven on an in-process loop: the servo against the simulated arm, the
camera's frames delivered 0.1 s after their exposure, the joints read at 100 Hz (sim_bridge.testing.delayed_loop).

The criterion is the issue's "moves like the synchronous loop" (the same loop without delay, the
same noise): it converges, the image error stack never runs past zero (<= 1 px along its start
direction), |e| grows between frames no more often than in the synchronous loop, and no joint
overshoots its goal by more than 1 % of its travel beyond the synchronous loop's overshoot (an
image-based servo's joints do not move on straight lines, and the goal images carry noise). With
the model's prediction s + m(q_now) - m(q_image) the delayed loop meets it; without the
compensation the same loop runs about 7 px past zero and fails it.

When the command also acts late (its transport and the controller's cycle; on a loaded machine the
simulated graph's command acted 60-320 ms after the servo's newest joint state), moving the features
to the newest joint reading is not enough: the servo predicts the joints for when its command acts
from the commands in flight, the actuation delay estimated from the joint velocities
(projective_servo.latency.JointPredictor), and moves like the synchronous loop again.
"""
import numpy as np
import pytest
import yaml

from projective_servo.resources import config_file
from projective_servo.servo import ServoState
from sim_bridge.testing.delayed_loop import run_delayed
from sim_bridge.testing.truth import true_model

DELAY = 0.1
TASK = 'bent_paper'        # the demo's default task


@pytest.fixture(scope='module')
def model(world):
    return true_model(world, np.random.default_rng(0))


def moves_like(run, synchronous) -> list:
    """What fails the criterion against the synchronous run (empty: met)."""
    problems = []
    if run.final.state != ServoState.CONVERGED:
        problems.append(f'ended {run.final.state.value}: {run.final.message}')
    if run.past_zero() > 1.0:
        problems.append(f'the error ran {run.past_zero():.1f} px past zero')
    if run.growths() > synchronous.growths():
        problems.append(f'|e| grew in {run.growths()} frames ({synchronous.growths()} synchronously)')
    if run.overshoot() > synchronous.overshoot() + 0.01:
        problems.append(f'a joint overshot by {100 * run.overshoot():.1f} % of its travel '
                        f'({100 * synchronous.overshoot():.1f} % synchronously)')
    return problems


def synchronous_run(world, model, seed):
    run = run_delayed(world, model, TASK, 0.0, np.random.default_rng(seed))
    assert run.final.state == ServoState.CONVERGED and run.past_zero() <= 1.0
    return run


@pytest.mark.parametrize('seed', [1, 2])
def test_compensated_delayed_loop_moves_like_the_synchronous_one(world, model, seed):
    synchronous = synchronous_run(world, model, seed)
    delayed = run_delayed(world, model, TASK, DELAY, np.random.default_rng(seed))
    assert moves_like(delayed, synchronous) == []
    assert all(o.compensated for o in delayed.outputs[:-1])
    # the same motion as without any delay: as many frames, the same end
    assert abs(delayed.settling_frames() - synchronous.settling_frames()) <= 3
    np.testing.assert_allclose(delayed.q[-1], synchronous.q[-1], atol=np.radians(0.5))


@pytest.mark.parametrize('seed', [1, 2])
def test_the_same_delayed_loop_without_compensation_fails(world, model, seed):
    synchronous = synchronous_run(world, model, seed)
    plain = run_delayed(world, model, TASK, DELAY, np.random.default_rng(seed), compensate=False)
    assert not any(o.compensated for o in plain.outputs)
    problems = moves_like(plain, synchronous)
    assert any('past zero' in p for p in problems), problems


def test_the_parameter_turns_it_off(world, model):
    """latency_compensation=False ignores the joint values at the image, as if none were given."""
    off = run_delayed(world, model, TASK, DELAY, np.random.default_rng(3), latency_compensation=False)
    plain = run_delayed(world, model, TASK, DELAY, np.random.default_rng(3), compensate=False)
    assert not any(o.compensated for o in off.outputs)
    np.testing.assert_array_equal(off.q, plain.q)


ACTUATION = 0.25        # s from the command's sending to its acting on the arm


def live_motion_limits() -> dict:
    """The shipped servo's velocity scale and the PUMA profile's acceleration limits (what the demo runs)."""
    servo = yaml.safe_load(config_file('servo_node.yaml').read_text())['servo']['ros__parameters']
    robot = yaml.safe_load(config_file('robots/puma560.yaml').read_text())
    robot = next(iter(robot.values()))['ros__parameters']
    return {'velocity_scale': servo['velocity_scale'], 'acceleration_limits': robot['acceleration_limits'] * 6}


@pytest.mark.parametrize('seed', [1, 2])
def test_a_command_acting_late_is_predicted_from_the_commands_in_flight(world, model, seed):
    limits = live_motion_limits()
    synchronous = run_delayed(world, model, TASK, 0.0, np.random.default_rng(seed), **limits)
    assert synchronous.final.state == ServoState.CONVERGED
    late = run_delayed(world, model, TASK, DELAY, np.random.default_rng(seed), actuation_delay=ACTUATION, **limits)
    assert moves_like(late, synchronous) == []
    assert abs(late.settling_frames() - synchronous.settling_frames()) <= 3
    # the features moved only to the newest joint reading (the compensation before): it swings past the
    # goal and halts as diverging
    old = run_delayed(world, model, TASK, DELAY, np.random.default_rng(seed), actuation_delay=ACTUATION,
                      predict_effect=False, **limits)
    assert old.final.state == ServoState.HALTED_DIVERGED and old.past_zero() > 50


@pytest.mark.parametrize('seed', [1, 2, 3])
def test_commands_superseded_before_they_act_do_not_spoil_the_prediction(world, model, seed):
    """The predictor lets every command act in turn; an arm that takes only the newest command every 0.1 s
    (sim_node's depth-1 command buffer behind its renderings) never applies every other one. The loop still
    converges without running past zero, with a few growths of the measured |e| at most (0-2 seen), and
    overshoots at most 3 % of a joint's travel more than the synchronous loop (doc/latency_compensation.md)."""
    limits = live_motion_limits()
    synchronous = run_delayed(world, model, TASK, 0.0, np.random.default_rng(seed), **limits)
    taken = run_delayed(world, model, TASK, DELAY, np.random.default_rng(seed), actuation_delay=0.06,
                        command_period=0.1, **limits)
    assert taken.final.state == ServoState.CONVERGED
    assert taken.past_zero() <= 1.0 and taken.growths() <= 3
    assert taken.overshoot() <= synchronous.overshoot() + 0.03
