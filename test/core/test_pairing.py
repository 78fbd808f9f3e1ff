"""StereoPairer: nearest-stamp pairing of two free-running cameras (projective_servo.pairing)."""
import numpy as np
import pytest

from projective_servo.errors import InputError
from projective_servo.pairing import StereoPairer

MS = 1_000_000
PERIOD = 50 * MS


def _feed(pairer, frames):
    """Push (side, stamp, item) in the given order; every pair produced."""
    out = []
    for side, stamp, item in frames:
        out.extend(pairer.push(side, stamp, item))
    return out


def test_identical_stamps_pair_in_either_arrival_order():
    pairer = StereoPairer()
    frames = []
    for k in range(20):
        first, second = (0, 1) if k % 2 else (1, 0)
        frames += [(first, k * PERIOD, (first, k)), (second, k * PERIOD, (second, k))]
    pairs = _feed(pairer, frames)
    assert [(p.left, p.right) for p in pairs] == [((0, k), (1, k)) for k in range(20)]
    assert all(p.skew == 0 and p.stamp == k * PERIOD for k, p in enumerate(pairs))
    assert pairer.stats.dropped == 0 and pairer.pending == (0, 0)
    assert pairer.period == PERIOD and pairer.max_skew == PERIOD // 2


def test_jittered_offset_stamps_and_drops_pair_true_partners():
    """10 ms jitter on the right stamps, a 7 ms offset, 5 % drops per camera, random delivery order."""
    rng = np.random.default_rng(3)
    n = 400
    left_t = np.arange(n) * PERIOD + rng.integers(-1 * MS, 1 * MS, n)
    right_t = np.arange(n) * PERIOD + 7 * MS + rng.integers(-10 * MS, 10 * MS, n)
    kept = rng.random((2, n)) >= 0.05
    events = []
    for side, stamps in ((0, left_t), (1, right_t)):
        for k in np.flatnonzero(kept[side]):
            events.append((int(stamps[k]) + int(rng.integers(0, 30 * MS)), side, int(stamps[k]), k))
    # delivery: by arrival time, but each side stays in its own order
    events.sort()
    per_side = {0: sorted(e for e in events if e[1] == 0), 1: sorted(e for e in events if e[1] == 1)}
    ordered = sorted(per_side[0] + per_side[1], key=lambda e: (e[0], e[1]))
    pairer = StereoPairer()
    pairs = _feed(pairer, [(side, stamp, k) for _, side, stamp, k in ordered])
    both = int((kept[0] & kept[1]).sum())
    assert all(p.left == p.right for p in pairs), 'a frame paired with another exposure'
    assert len(pairs) >= both - 2                   # the first frames pair only once a period is known
    assert pairer.stats.pairs == len(pairs)
    assert sum(pairer.stats.unmatched) + sum(pairer.pending) == int(kept.sum()) - 2 * len(pairs)
    assert all(abs(p.skew) < PERIOD // 2 for p in pairs)
    assert all(p.stamp == (left_t[p.left] + right_t[p.right]) // 2 for p in pairs)
    assert abs(pairer.period - PERIOD) < 3 * MS


def test_frames_without_a_partner_within_max_skew_are_dropped_and_counted():
    pairer = StereoPairer(max_skew=5 * MS)
    assert _feed(pairer, [(0, 0, 'a'), (1, 20 * MS, 'b')]) == []     # 'a' can never pair: dropped
    assert pairer.stats.unmatched == [1, 0] and pairer.pending == (0, 1)
    pairs = _feed(pairer, [(0, 24 * MS, 'c')])
    assert [(p.left, p.right, p.skew) for p in pairs] == [('c', 'b', -4 * MS)]
    assert pairer.stats.last_skew == -4 * MS and pairer.stats.max_abs_skew == 4 * MS


def test_a_nearer_later_frame_wins():
    pairer = StereoPairer(max_skew=20 * MS)
    pairs = _feed(pairer, [(0, 0, 'l0'), (0, 30 * MS, 'l1'), (1, 28 * MS, 'r0')])
    assert [(p.left, p.right) for p in pairs] == [('l1', 'r0')]
    assert pairer.stats.unmatched == [1, 0]


def test_until_the_period_is_known_only_identical_stamps_pair():
    pairer = StereoPairer()
    assert pairer.max_skew == 0
    pairs = _feed(pairer, [(0, 0, 'l0'), (1, 3 * MS, 'r0'), (0, PERIOD, 'l1'), (1, PERIOD + 3 * MS, 'r1')])
    assert [(p.left, p.right) for p in pairs] == [('l1', 'r1')]
    assert pairer.stats.unmatched == [1, 1]


def test_queue_overflow_out_of_order_and_a_clock_jump():
    pairer = StereoPairer(max_skew=5 * MS, queue_size=3)
    t0 = 10_000 * MS
    _feed(pairer, [(0, t0 + k * PERIOD, k) for k in range(5)])
    assert pairer.pending == (3, 0) and pairer.stats.overflow == [2, 0]
    _feed(pairer, [(0, t0 + 3 * PERIOD, 'old'), (0, t0 + 4 * PERIOD, 'repeat')])
    assert pairer.stats.out_of_order == [2, 0] and pairer.pending == (3, 0)
    # the clock jumps back 10 s (a looped bag): pairing starts afresh instead of refusing every frame
    pairs = _feed(pairer, [(0, 0, 'new-l'), (1, 1 * MS, 'new-r')])
    assert pairer.stats.time_jumps == 1 and [(p.left, p.right) for p in pairs] == [('new-l', 'new-r')]
    pairer.reset()
    assert pairer.stats.pairs == 0 and pairer.pending == (0, 0) and pairer.period is None


@pytest.mark.parametrize('kwargs', [{'max_skew': -1}, {'max_skew': 0.5}, {'queue_size': 0}, {'period_window': 0}])
def test_bad_settings_are_refused(kwargs):
    with pytest.raises(InputError, match=next(iter(kwargs))):
        StereoPairer(**kwargs)


def test_bad_side_is_refused():
    with pytest.raises(InputError, match='side'):
        StereoPairer().push(2, 0, None)
