"""
Fixed-rate loops locked to the wall clock by absolute deadlines.

A loop that sleeps ``dt`` after each step drifts by the step's own run time and
by every late wake-up. These loops instead keep ``next_deadline += period`` and
sleep until that instant, so tick ``k`` is due at ``start + k * period`` for
ever: a late tick is run as soon as possible (back to back with the following
ones if needed) and the loop never drifts, it only catches up.

Two counters tell how well the machine keeps up:

- a *deadline miss* is a tick that started more than ``miss_tolerance`` after
  its deadline (default one period: the tick was so late that the next one was
  already due);
- an *overrun* is a tick whose own work took longer than one period (the step
  itself is too slow for the rate, whatever the scheduler does).

The clock and the sleep are injectable so the arithmetic is unit-tested with a
fake clock.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Callable


@dataclass
class LoopStats:
    """Counters of a DeadlineLoop (all since the start of the loop)."""

    ticks: int = 0
    deadline_misses: int = 0
    overruns: int = 0
    max_lateness: float = 0.0      # s, worst start time after the deadline
    max_work_time: float = 0.0     # s, worst duration of one tick's work

    def miss_fraction(self) -> float:
        """Deadline misses per tick (0 before the first tick)."""
        return self.deadline_misses / self.ticks if self.ticks else 0.0


def validate_rate(name: str, rate: float) -> float:
    """Return ``rate`` as a positive, finite rate in Hz, else raise ValueError naming it."""
    try:
        value = float(rate)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number in Hz, got {rate!r}") from None
    if not (value > 0.0 and value < float("inf")):
        raise ValueError(f"{name} must be a positive finite rate in Hz, got {rate!r}")
    return value


class DeadlineLoop:
    """
    Call ``tick(k)`` at ``start + k * period`` on the monotonic clock.

    Parameters
    ----------
    period : float
        Tick period in s (> 0).
    tick : callable
        ``tick(k)`` with the tick index ``k`` (0, 1, 2, ...). Its return value
        is ignored; an exception stops the loop and is re-raised by ``run``.
    miss_tolerance : float, optional
        Lateness in s beyond which a tick counts as a deadline miss (default:
        one period).
    clock, sleep : callable, optional
        Monotonic clock in s and a sleep function (for tests).

    """

    def __init__(self, period: float, tick: Callable[[int], object],
                 miss_tolerance: float | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        if not (period > 0.0 and period < float("inf")):
            raise ValueError(f"period must be positive and finite, got {period!r}")
        self.period = float(period)
        self.tick = tick
        self.miss_tolerance = self.period if miss_tolerance is None else float(miss_tolerance)
        self.clock = clock
        self.sleep = sleep
        self.stats = LoopStats()
        self.start_time: float | None = None
        self._stop = threading.Event()

    def stop(self) -> None:
        """Ask the loop to end after the current tick (thread-safe)."""
        self._stop.set()

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def deadline(self, k: int) -> float:
        """Monotonic time at which tick ``k`` is due."""
        return self.start_time + k * self.period

    def run(self, max_ticks: int | None = None, start_time: float | None = None) -> LoopStats:
        """
        Run ticks until ``stop()`` (or ``max_ticks`` ticks); return the stats.

        ``start_time`` (monotonic s) is the deadline of tick 0, default now.
        """
        self.start_time = self.clock() if start_time is None else start_time
        k = 0
        stats = self.stats
        while not self._stop.is_set() and (max_ticks is None or k < max_ticks):
            due = self.start_time + k * self.period  # absolute: never accumulates error
            now = self.clock()
            if now < due:
                self.sleep(due - now)
                now = self.clock()
            lateness = now - due
            if lateness > self.miss_tolerance:
                stats.deadline_misses += 1
            if lateness > stats.max_lateness:
                stats.max_lateness = lateness
            self.tick(k)
            work = self.clock() - now
            if work > self.period:
                stats.overruns += 1
            if work > stats.max_work_time:
                stats.max_work_time = work
            k += 1
            stats.ticks = k
        return stats


class Pacer:
    """
    Absolute-deadline pacing for a producer that sleeps in its own loop.

    ``wait()`` blocks until the next due time and returns its index; unlike
    DeadlineLoop it lets the caller do other things (read a port) between
    ticks via ``time_to_next()``.
    """

    def __init__(self, period: float, clock: Callable[[], float] = time.monotonic):
        if not (period > 0.0 and period < float("inf")):
            raise ValueError(f"period must be positive and finite, got {period!r}")
        self.period = float(period)
        self.clock = clock
        self.restart()

    def restart(self, start_time: float | None = None) -> None:
        """Make the next tick due at ``start_time`` (default now)."""
        self.start_time = self.clock() if start_time is None else start_time
        self.index = 0

    def next_due(self) -> float:
        return self.start_time + self.index * self.period

    def time_to_next(self) -> float:
        """Seconds until the next tick is due (negative when it is late)."""
        return self.next_due() - self.clock()

    def advance(self) -> int:
        """Mark the current tick done; return its index."""
        done = self.index
        self.index += 1
        return done

    def skip_to_now(self) -> int:
        """
        Drop the ticks that are already past (after a stall).

        Return how many were dropped.
        """
        behind = int((self.clock() - self.start_time) // self.period) - self.index
        if behind > 0:
            self.index += behind
            return behind
        return 0


class RateDivider:
    """
    Which ticks of a fast loop carry a slower stream.

    Tick k fires when floor(k * slow / fast) advances.
    """

    def __init__(self, fast_rate: float, slow_rate: float):
        if slow_rate > fast_rate:
            raise ValueError(f"rate {slow_rate:g} Hz is above the physics rate {fast_rate:g} Hz")
        self.ratio = slow_rate / fast_rate

    def fires(self, k: int) -> bool:
        # Exact for the usual integer ratios; k = 0 always fires.
        return k == 0 or (math.floor(k * self.ratio + 1e-9)
                          != math.floor((k - 1) * self.ratio + 1e-9))
