"""Stereo pairs from two cameras that stamp their own frames: nearest stamps within a skew.

Two drivers without a hardware trigger stamp the frames of one exposure a few milliseconds
apart, with jitter, and each drops a frame now and then. :class:`StereoPairer` pairs them as
message_filters' ApproximateTime policy does for two topics, in its simplest form:

* the earlier of the two oldest pending frames, ``a``, can only pair with the other side's oldest
  pending frame ``b`` (every other pending frame of that side is later still);
* if ``b`` is more than ``max_skew`` away, ``a`` is dropped, unmatched;
* if the frame after ``a`` on ``a``'s side has arrived and is nearer to ``b``, ``a`` is dropped
  (``b`` pairs with that one); else ``a`` and ``b`` are a pair, at once, without waiting for the
  frame after ``a`` (no added latency: with ``max_skew`` at half the frame period, a later frame
  can only be nearer when the stamps jitter by more than a quarter of a period).

``max_skew`` defaults to half the frame period, measured from the stream: the median interval
between consecutive stamps of either side over the last frames. Until an interval is known (the
first frames) only identical stamps pair. A pair carries the mean of its two stamps.

Stamps are integer nanoseconds; a frame older than the last one of its side is dropped
(out of order), unless it is so much older that the clock jumped back (a looped bag, a restarted
simulator): then the pending frames are dropped and pairing starts afresh. Nothing here knows
ROS: the tracker node feeds it messages as ``item``.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import InputError

__all__ = ['StereoPair', 'StereoPairer', 'PairingStats']

LEFT, RIGHT = 0, 1
#: a stamp this much (ns) older than its side's previous one, or 10 frame periods if more, is a clock jump
JUMP_BACK = 1_000_000_000


@dataclass(frozen=True)
class StereoPair:
    """A left and a right frame taken as one stereo pair."""

    left: Any
    right: Any
    left_stamp: int            # ns
    right_stamp: int           # ns

    @property
    def stamp(self) -> int:
        """The mean of the two stamps (ns), the stamp of the pair's features."""
        return (self.left_stamp + self.right_stamp) // 2

    @property
    def skew(self) -> int:
        """Right stamp minus left stamp (ns)."""
        return self.right_stamp - self.left_stamp


@dataclass
class PairingStats:
    """Counters since the start (or the last reset)."""

    pairs: int = 0
    unmatched: list = field(default_factory=lambda: [0, 0])       # per side: no partner within max_skew
    overflow: list = field(default_factory=lambda: [0, 0])        # per side: pushed out of a full queue
    out_of_order: list = field(default_factory=lambda: [0, 0])    # per side: older than the previous frame
    time_jumps: int = 0                                           # stamps jumped back: queues restarted
    last_skew: int | None = None                                  # ns
    max_abs_skew: int = 0                                         # ns

    @property
    def dropped(self) -> int:
        return sum(self.unmatched) + sum(self.overflow) + sum(self.out_of_order)


class StereoPairer:
    """Pairs left and right frames by nearest stamp within ``max_skew`` (see the module docstring).

    Parameters
    ----------
    max_skew : int or None
        Largest accepted |right stamp - left stamp|, ns; None = half the measured frame period.
    queue_size : int
        Frames kept per side while waiting for the other side; the oldest is dropped beyond.
    period_window : int
        Consecutive-stamp intervals per side kept for the period estimate.

    Examples
    --------
    >>> p = StereoPairer(max_skew=5_000_000)
    >>> p.push(0, 100_000_000, 'L0')
    []
    >>> [(q.left, q.right, q.skew) for q in p.push(1, 103_000_000, 'R0')]
    [('L0', 'R0', 3000000)]
    """

    def __init__(self, max_skew: int | None = None, queue_size: int = 10, period_window: int = 20):
        if max_skew is not None and not (isinstance(max_skew, (int, np.integer)) and max_skew >= 0):
            raise InputError(f'max_skew {max_skew!r} must be a non-negative integer of ns, or None (automatic)')
        if not (isinstance(queue_size, int) and queue_size >= 1):
            raise InputError(f'queue_size {queue_size!r} must be an integer >= 1')
        if not (isinstance(period_window, int) and period_window >= 1):
            raise InputError(f'period_window {period_window!r} must be an integer >= 1')
        self._fixed_skew = None if max_skew is None else int(max_skew)
        self.queue_size = queue_size
        self._queues: tuple = (deque(), deque())             # (stamp, item), oldest first
        self._last: list = [None, None]                      # last stamp pushed per side
        self._intervals: tuple = (deque(maxlen=period_window), deque(maxlen=period_window))
        self.stats = PairingStats()

    # -- the skew in force --------------------------------------------------------------------
    @property
    def period(self) -> int | None:
        """The measured frame period (ns): median interval of consecutive stamps of both sides."""
        intervals = [*self._intervals[0], *self._intervals[1]]
        return int(np.median(intervals)) if intervals else None

    @property
    def max_skew(self) -> int:
        """The skew in force (ns): the given one, else half the measured period (0 before one is known)."""
        if self._fixed_skew is not None:
            return self._fixed_skew
        period = self.period
        return period // 2 if period is not None else 0

    @property
    def pending(self) -> tuple:
        """Frames waiting per side (left, right)."""
        return len(self._queues[0]), len(self._queues[1])

    # -- input ----------------------------------------------------------------------------------
    def push(self, side: int, stamp: int, item) -> list:
        """Add a frame of ``side`` (0 = left, 1 = right) stamped ``stamp`` ns; the pairs it completes."""
        if side not in (LEFT, RIGHT):
            raise InputError(f'side {side!r} must be 0 (left) or 1 (right)')
        stamp = int(stamp)
        last = self._last[side]
        if last is not None and stamp < last - max(10 * (self.period or 0), JUMP_BACK):
            self._restart()                          # the clock jumped back (a looped bag, a restarted sim)
            self.stats.time_jumps += 1
            last = None
        if last is not None:
            if stamp <= last:
                self.stats.out_of_order[side] += 1   # older than, or a repeat of, the side's previous frame
                return []
            self._intervals[side].append(stamp - last)
        self._last[side] = stamp
        queue = self._queues[side]
        queue.append((stamp, item))
        while len(queue) > self.queue_size:
            queue.popleft()
            self.stats.overflow[side] += 1
        return self._match()

    def _match(self) -> list:
        pairs = []
        queues, skew = self._queues, self.max_skew
        while queues[LEFT] and queues[RIGHT]:
            side = LEFT if queues[LEFT][0][0] <= queues[RIGHT][0][0] else RIGHT
            mine, other = queues[side], queues[1 - side]
            (t_a, a), (t_b, b) = mine[0], other[0]
            gap = t_b - t_a
            if gap > skew or (len(mine) > 1 and abs(mine[1][0] - t_b) < gap):
                mine.popleft()
                self.stats.unmatched[side] += 1
                continue
            mine.popleft()
            other.popleft()
            pair = StereoPair(a, b, t_a, t_b) if side == LEFT else StereoPair(b, a, t_b, t_a)
            self.stats.pairs += 1
            self.stats.last_skew = pair.skew
            self.stats.max_abs_skew = max(self.stats.max_abs_skew, abs(pair.skew))
            pairs.append(pair)
        return pairs

    def _restart(self) -> None:
        for side in (LEFT, RIGHT):
            self.stats.overflow[side] += len(self._queues[side])
            self._queues[side].clear()
            self._intervals[side].clear()
        self._last = [None, None]

    def reset(self) -> None:
        """Forget pending frames, stamps and counters."""
        self._restart()
        self.stats = PairingStats()
