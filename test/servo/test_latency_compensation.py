"""The latency compensation proven on an in-process loop: the servo against the simulated arm, the
camera's frames delivered 0.1 s after their exposure, the joints read at 100 Hz (sim_bridge.testing.delayed_loop).

The criterion is the issue's "moves like the synchronous loop" (the same loop without delay, the
same noise): it converges, the image error stack never runs past zero (<= 1 px along its start
direction), |e| grows between frames no more often than in the synchronous loop, and no joint
overshoots its goal by more than 1 % of its travel beyond the synchronous loop's overshoot (an
image-based servo's joints do not move on straight lines, and the goal images carry noise). With
the model's prediction s + m(q_now) - m(q_image) the delayed loop meets it; without the
compensation the same loop runs about 7 px past zero and fails it.
"""
import numpy as np
import pytest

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
