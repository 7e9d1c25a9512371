"""DeadlineLoop and Pacer: absolute deadlines, no drift, miss/overrun counting (fake clock, no DDS)."""
import threading
import time

import pytest

from pam_core.sim.realtime import DeadlineLoop, Pacer, validate_rate


class FakeClock:
    """A clock that only moves when slept on or when a tick 'works'."""

    def __init__(self):
        self.now = 100.0
        self.sleeps = []

    def __call__(self):
        return self.now

    def sleep(self, seconds):
        assert seconds > 0
        self.sleeps.append(seconds)
        self.now += seconds


def test_ticks_are_due_at_absolute_deadlines_without_drift():
    clock = FakeClock()
    starts = []

    def tick(k):
        starts.append(clock.now)
        clock.now += 0.0004  # work shorter than the period

    loop = DeadlineLoop(0.001, tick, clock=clock, sleep=clock.sleep)
    stats = loop.run(max_ticks=1000)
    assert stats.ticks == 1000
    assert stats.deadline_misses == 0 and stats.overruns == 0
    # tick k starts exactly at start + k*period: the work time never accumulates
    for k in (0, 1, 500, 999):
        assert starts[k] == pytest.approx(100.0 + k * 0.001, abs=1e-9)


def test_late_ticks_catch_up_back_to_back_and_count_misses():
    clock = FakeClock()
    starts = []

    def tick(k):
        starts.append(clock.now)
        clock.now += 0.0001
        if k == 10:
            clock.now += 0.0053  # one stall of 5.3 periods

    loop = DeadlineLoop(0.001, tick, clock=clock, sleep=clock.sleep)
    stats = loop.run(max_ticks=100)
    assert stats.overruns == 1                 # tick 10's own work exceeded the period
    # ticks 11..14 start 4.4, 3.5, 2.6, 1.7 ms late (misses); 15 is 0.8 ms late (within tolerance)
    assert stats.deadline_misses == 4
    assert stats.max_lateness == pytest.approx(0.0044, abs=1e-6)
    # after catching up the loop is back on its original grid: no drift
    assert starts[99] == pytest.approx(100.0 + 99 * 0.001, abs=1e-9)


def test_miss_tolerance_is_configurable():
    clock = FakeClock()

    def tick(k):
        clock.now += 0.0013  # every tick overruns by 0.3 ms: lateness grows 0.3 ms per tick

    loop = DeadlineLoop(0.001, tick, miss_tolerance=0.002, clock=clock, sleep=clock.sleep)
    stats = loop.run(max_ticks=20)
    assert stats.overruns == 20
    # lateness of tick k is 0.3 ms * k: above 2 ms from k = 7
    assert stats.deadline_misses == 13
    assert stats.miss_fraction() == pytest.approx(13 / 20)


def test_stop_from_another_thread_ends_a_real_loop():
    count = []
    loop = DeadlineLoop(0.001, lambda k: count.append(k))
    thread = threading.Thread(target=loop.run)
    thread.start()
    time.sleep(0.2)
    loop.stop()
    thread.join(2.0)
    assert not thread.is_alive()
    assert loop.stopped and len(count) > 10
    assert count == list(range(len(count)))


def test_tick_exception_propagates():
    def tick(k):
        if k == 3:
            raise RuntimeError("boom")

    clock = FakeClock()
    with pytest.raises(RuntimeError, match="boom"):
        DeadlineLoop(0.001, tick, clock=clock, sleep=clock.sleep).run(max_ticks=10)


@pytest.mark.parametrize("period", [0.0, -1.0, float("inf"), float("nan")])
def test_bad_period_is_rejected(period):
    with pytest.raises(ValueError, match="period"):
        DeadlineLoop(period, lambda k: None)
    with pytest.raises(ValueError, match="period"):
        Pacer(period)


@pytest.mark.parametrize("rate", [0, -5, "fast", None, float("nan"), float("inf")])
def test_validate_rate_names_the_parameter(rate):
    with pytest.raises(ValueError, match="sensor_rate"):
        validate_rate("sensor_rate", rate)


def test_pacer_advances_on_a_fixed_grid_and_skips_after_a_stall():
    clock = FakeClock()
    pacer = Pacer(0.01, clock=clock)
    assert pacer.time_to_next() == pytest.approx(0.0)
    assert pacer.advance() == 0
    assert pacer.time_to_next() == pytest.approx(0.01)
    clock.now += 0.0555  # stalled for 5.5 periods
    assert pacer.skip_to_now() == 4   # ticks 1..4 are past; tick 5 is due (late by 5.5 ms)
    assert pacer.index == 5
    assert pacer.time_to_next() == pytest.approx(-0.0055)
    pacer.advance()
    assert pacer.next_due() == pytest.approx(100.06)
    assert pacer.skip_to_now() == 0


@pytest.mark.parametrize("fast,slow,expected", [(1000, 500, 500), (1000, 100, 100), (1000, 1000, 1000),
                                                (1000, 300, 300), (1000, 0.5, 1)])
def test_rate_divider_fires_at_the_slow_rate(fast, slow, expected):
    from pam_core.sim.realtime import RateDivider
    divider = RateDivider(fast, slow)
    fired = [k for k in range(1000) if divider.fires(k)]
    assert len(fired) == expected
    assert fired[0] == 0


def test_rate_divider_refuses_a_rate_above_the_fast_one():
    from pam_core.sim.realtime import RateDivider
    with pytest.raises(ValueError, match="above the physics rate"):
        RateDivider(1000, 2000)
