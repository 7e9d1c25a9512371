"""Fault injection: seeded drops and corruption, timed stalls and unplugs (no I/O)."""
import pytest

from pam_core.driver.codec import FrameParser, encode_frame
from pam_core.sim.faults import FrameFaults, TimedFaults, validate_duration, validate_probability


def frames(n):
    return [encode_frame(2500, 100, k) for k in range(n)]


def test_no_faults_passes_frames_unchanged():
    faults = FrameFaults()
    assert [faults.apply(f) for f in frames(50)] == frames(50)


def test_drops_show_as_counter_gaps_to_the_drivers_parser():
    faults = FrameFaults(drop_probability=0.2, seed=3)
    wire = b"".join(f for f in (faults.apply(f) for f in frames(500)) if f is not None)
    parser = FrameParser("v2")
    got = parser.feed(wire)
    dropped = faults.counters.frames_dropped
    assert 50 < dropped < 150
    assert len(got) == 500 - dropped
    # a drop of the very first frames is invisible to a counter: at most those few go uncounted
    assert dropped - 5 <= parser.counters.lost <= dropped
    assert parser.counters.bad == 0


def test_corruption_shows_as_bad_frames_and_is_reproducible():
    a = [FrameFaults(corrupt_probability=0.02, seed=7).apply(f) for f in frames(1)]
    run1 = FrameFaults(corrupt_probability=0.02, seed=7)
    run2 = FrameFaults(corrupt_probability=0.02, seed=7)
    out1 = [run1.apply(f) for f in frames(400)]
    out2 = [run2.apply(f) for f in frames(400)]
    assert out1 == out2 and a[0] == out1[0]
    changed = sum(o != f for o, f in zip(out1, frames(400)))
    assert changed == run1.counters.frames_corrupted
    # P(frame hit) = 1 - 0.98^17 ~ 0.29
    assert 70 < changed < 170
    parser = FrameParser("v2")
    good = parser.feed(b"".join(out1))
    assert parser.counters.bad > 0
    assert len(good) < 400


@pytest.mark.parametrize("p", [-0.1, 1.5, "high", float("nan")])
def test_bad_probabilities_are_rejected(p):
    with pytest.raises(ValueError, match="drop_probability"):
        FrameFaults(drop_probability=p)
    with pytest.raises(ValueError, match="corrupt_probability"):
        validate_probability("corrupt_probability", p)


@pytest.mark.parametrize("d", [-1.0, float("inf"), "long"])
def test_bad_durations_are_rejected(d):
    with pytest.raises(ValueError, match="stall"):
        TimedFaults().request_stall(d)
    with pytest.raises(ValueError, match="x"):
        validate_duration("x", d)


def test_stall_and_unplug_windows():
    faults = TimedFaults()
    assert faults.take_pending(10.0) == (False, False)
    faults.request_stall(0.5)
    faults.request_unplug(2.0)
    assert faults.take_pending(10.0) == (True, True)
    assert faults.stalled(10.4) and not faults.stalled(10.5)
    assert faults.unplugged(11.9) and not faults.unplugged(12.0)
    assert faults.counters.stalls == 1 and faults.counters.unplugs == 1
    assert faults.take_pending(10.1) == (False, False)  # a request is armed once
