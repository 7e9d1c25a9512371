"""PlausibilityGate on simulated frame streams (tests/frame_stream.py): baud x firmware loop
delay x motion speed x host stalls x lost frames x corrupted digits.

What must hold (issue 11): every uncorrupted frame of a motion up to 0.9x ``max_rate`` is
accepted, except the frames the gate withholds by design (the first read after a start or a
reconnect, the first after lost frames, the first two of a jump, the two after a corrupted
frame); no corrupted value is accepted that lies outside what ``max_rate`` allows over the
time the frames really took; acceptance resumes within 3 frames; a single hundreds- or
thousands-digit error is never published where the allowance is smaller than it.
"""
from __future__ import annotations

import dataclasses

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from frame_stream import Motion, Stream, frame_period, reads, run_gate
from pam_core.driver.sensing import (CONFIRM_AFTER_LOST, JUMP_CONFIRMATIONS, PERIOD_READS,
                                     PlausibilityGate)
from pam_model.sensor import MAX_MILLIVOLTS

MAX_RATE = 0.5      # m/s, the driver's default max_contraction_rate
TOLERANCE = 1.0e-3  # m, its default jump_tolerance
BAUDS = (9600, 115200)
LOOP_DELAYS = (0.0, 0.010, 0.050)   # s: the PIC firmware's Delay_ms (Appendix E: 50 ms)
START_READS = PERIOD_READS // 4   # reads after a (re)start before the period is sure
MIN_JITTER = 20e-6   # s: a host's read latency always varies (constant, prompt reads at loop
#                     delay 0 would all look like one read: stamps exactly a line frame apart)


def new_gate(baud):
    return PlausibilityGate(MAX_RATE, TOLERANCE, 170 / baud)


@st.composite
def streams(draw, corruption=True, protocols=("v2", "v2", "v2", "v1")):
    baud = draw(st.sampled_from(BAUDS))
    loop_delay = draw(st.sampled_from(LOOP_DELAYS))
    period = frame_period(baud, loop_delay)
    n = draw(st.integers(30, 260))
    duration = n * period
    jump_time = draw(st.none() | st.floats(0.1, 0.9).map(lambda f: f * duration))
    motion = Motion(draw(st.sampled_from(["triangle", "sine", "hold"])),
                    draw(st.floats(0.0, 0.9 * MAX_RATE)),
                    jump_time=jump_time,
                    jump=draw(st.floats(0.005, 0.025)) * draw(st.sampled_from([-1, 1])))
    stalls = draw(st.lists(st.tuples(st.floats(0.0, 1.0).map(lambda f: 1.0 + f * duration),
                                     st.floats(0.005, 0.25)), max_size=3))
    lost = set(draw(st.lists(st.integers(0, n - 1), max_size=n // 20)))
    if draw(st.booleans()):   # a run of lost frames (a flushed buffer, a noisy cable)
        first = draw(st.integers(1, n - 2))
        lost |= set(range(first, min(n - 1, first + draw(st.integers(2, 40)))))
    corrupt = {}
    if corruption:
        positions = st.sampled_from([1, 2, 3, 4, 10, 11, 12])   # a millivolts or a counter digit
        corrupt = draw(st.dictionaries(st.integers(0, n - 1),
                                       st.tuples(positions, st.integers(0, 9)),
                                       max_size=max(1, n // 15)))
    reset = set(draw(st.lists(st.integers(1, n - 1), max_size=1)))
    # a PIC that hangs (a brown-out, its 2 s start delay after a reset; the virtual PIC skips
    # ticks it cannot catch up, 0.36 s and more at 115200 baud): time passes, its counter stops
    pic_stalls = draw(st.lists(st.tuples(st.integers(1, n - 1), st.floats(0.25, 2.0)), max_size=1))
    return Stream(baud, loop_delay, motion, n, protocol=draw(st.sampled_from(protocols)),
                  seed=draw(st.integers(0, 2**31)), read_latency=draw(st.floats(MIN_JITTER, 2e-3)),
                  batch_interval=draw(st.sampled_from([0.0, 0.0, 0.005, 0.02])),
                  stalls=stalls, pic_stalls=pic_stalls, lost=lost, corrupt=corrupt,
                  reset_before=reset)


def withheld_by_design(frames, stream) -> set[int]:
    """Positions (in received order) where the gate may withhold an uncorrupted frame."""
    exempt = set()
    clean = None          # the last uncorrupted frame received since the last (re)start
    first_read = None
    for j, frame in enumerate(frames):
        if j == 0 or frame.after_reset:
            # the start: withheld until the next frame confirms it; the period is measured over
            # a quarter of the window, until then it may be short (a delayed first read)
            clean, first_read = None, frame.read
        if first_read is not None and frame.read < first_read + START_READS:
            exempt.add(j)
        if frame.corrupted:
            exempt.update((j + 1, j + 2))
            if frame.counter_corrupted:
                exempt.add(j + 3)   # a corrupted count the gap rule believes counts short
        elif clean is not None and stream.protocol == "v2":
            if frame.number - clean.number > CONFIRM_AFTER_LOST + 1:
                exempt.add(j)       # held until the next frame confirms it
        elif clean is not None and frame.number - clean.number > 1:
            # v1 cannot count: lost frames are seen only as time between the stamps, and not at
            # all within one read, so the frames after them may need the jump rule
            exempt.update((j, j + 1))
        if frame.jumped and j > 0 and not frames[j - 1].jumped:
            exempt.update(range(j, j + JUMP_CONFIRMATIONS - 1))
        hung = any(j > 0 and frames[j - 1].number < first <= frame.number
                   for first, _ in stream.pic_stalls)
        if hung:
            # the PIC hung: time passed that its counter does not show, the muscle moved on
            exempt.update(range(j, j + JUMP_CONFIRMATIONS - 1))
        if not frame.corrupted:
            clean = frame
    return exempt


def describe(frames, j, stream):
    lo, hi = max(0, j - 6), min(len(frames), j + 4)
    rows = [f"period {stream.period * 1e3:.2f} ms"]
    for f in frames[lo:hi]:
        rows.append(f"{'>' if f is frames[j] else ' '} #{f.number} stamp {f.stamp:.6f} "
                    f"x {f.contraction * 1e3:+.2f} mm (true {f.true_contraction * 1e3:+.2f}) "
                    f"counter {f.counter} {'CORRUPT ' if f.corrupted else ''}"
                    f"{'reset ' if f.after_reset else ''}accepted {f.accepted}")
    return "\n".join(rows)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(streams())
def test_every_uncorrupted_frame_of_a_credible_motion_is_accepted(stream):
    frames = run_gate(new_gate(stream.baud), stream.frames())
    exempt = withheld_by_design(frames, stream)
    for j, frame in enumerate(frames):
        if not frame.corrupted and j not in exempt:
            assert frame.accepted, describe(frames, j, stream)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(streams(protocols=("v2",)))
# corrupted counters (+100 frames) must not move the points the period is measured from
@example(Stream(9600, 0.0, Motion("triangle", 0.0), 75, read_latency=0.001953125,
                corrupt={0: (1, 0), 2: (10, 1), 9: (10, 1), 16: (10, 1), 27: (1, 0)}))
# a counter read one low (159 as 158) must not give the next frame two frames' allowance:
# 68 mm at a 50 ms loop let a 50 mm thousands-digit error through
@example(Stream(9600, 0.050, Motion("triangle", 0.0, jump=-0.015625,
                                    jump_time=0.5 * 162 * frame_period(9600, 0.05)),
                162, read_latency=0.001953125,
                corrupt={0: (1, 0), 1: (1, 0), 2: (1, 0), 3: (1, 0), 4: (1, 0), 159: (12, 8),
                         160: (1, 0)}))
def test_no_corrupted_value_passes_beyond_what_max_rate_allows_over_the_real_time(stream):
    """A corrupted value the gate accepts is one ``max_rate`` allows over the frames that really
    passed (5 % for measuring the period) from the last accepted value or from the frame before
    it (start and jump confirmation): the allowance is never widened by a late burst, a PIC that
    hung or a corrupted counter. Limits: while the period rests on the few reads after a
    (re)start, a PIC that hangs then leaves too few to outvote it; the stream's last read is
    late because the simulated PIC stops (a real one keeps sending). (v2: in v1 frames can be
    lost unseen, so the allowance also grows with the time between the stamps.)"""
    gate = new_gate(stream.baud)
    frames = stream.frames()
    grouped = reads(frames)
    hangs = [first for first, _ in stream.pic_stalls]
    last = previous = None
    for position, read in enumerate(grouped):
        if position == 0 or read[0].after_reset:
            gate.reset()
            last = previous = None
            start, hung = read[0].read, False
        in_start = read[0].read < start + START_READS
        hung = in_start and (hung or any(previous is not None and previous.number < first
                                         <= f.number for f in read for first in hangs))
        unchecked = hung or position == len(grouped) - 1
        verdicts = gate.accept_read([f.stamp for f in read], [f.contraction for f in read],
                                    [f.counter for f in read])
        for frame, verdict in zip(read, verdicts):
            frame.accepted = verdict
            if (verdict and frame.value_corrupted and not frame.counter_corrupted
                    and not unchecked):
                refs = [r for r in (last, previous) if r is not None]
                allowed = [MAX_RATE * (frame.sample_time - r.sample_time) * 1.05 + TOLERANCE
                           for r in refs]
                j = frames.index(frame)
                assert any(abs(frame.contraction - r.contraction) <= a
                           for r, a in zip(refs, allowed)), describe(frames, j, stream)
            if verdict:
                last = frame
            previous = frame


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(streams(corruption=False))
def test_acceptance_resumes_within_three_frames_on_a_coherent_stream(stream):
    """Never more than 2 frames in a row withheld (so never silent for more than 3 frame periods
    beyond frames that did not arrive): the watchdog only sees silence when frames stop. After a
    (re)start, a frame is accepted by the third after the start's reads (see
    withheld_by_design)."""
    frames = run_gate(new_gate(stream.baud), stream.frames())
    run, started, first_read, after_it = 0, False, None, 0
    for j, frame in enumerate(frames):
        if j == 0 or frame.after_reset:   # silence across a reconnect is the link's
            run, started, first_read, after_it = 0, False, frame.read, 0
        if frame.read < first_read + START_READS:
            continue   # the start (see withheld_by_design)
        if not started:
            after_it += 1
            started = frame.accepted
            assert started or after_it < JUMP_CONFIRMATIONS, describe(frames, j, stream)
            continue
        run = 0 if frame.accepted else run + 1
        assert run <= JUMP_CONFIRMATIONS - 1, describe(frames, j, stream)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(streams(corruption=False, protocols=("v2",)), st.sampled_from([0.0, 0.010]), st.data())
def test_a_hundreds_digit_error_is_never_published_at_115200_baud(stream, loop_delay, data):
    """At 115200 baud with no or a 10 ms loop delay, 0.5 m/s over a frame is 0.74 or 5.75 mm:
    an error of 300 mV (7.5 mm, ``A2495`` read as ``A2195``) or more in the hundreds digit, or
    any in the thousands digit, is more than the allowance and the motion explain (after up to
    3 lost frames too, at no loop delay), so a single corrupted frame is never accepted,
    whatever came before it (a start, a reconnect, lost frames, a host stall)."""
    # (not after the PIC hung or a jump: the value moved on, and an error back to the last
    # accepted one is a credible motion)
    motion = dataclasses.replace(stream.motion, jump_time=None)
    if loop_delay:
        # one frame's allowance, 6.75 mm, leaves 0.75 mm (13 % of the period) for motion, lost
        # frames and the period's error: a host that reads promptly (reads in 20 ms batches
        # make it coarser than that)
        motion = dataclasses.replace(motion, speed=min(motion.speed, 0.02))
        stream = dataclasses.replace(stream, lost=set(), batch_interval=0.0)
    stream = dataclasses.replace(stream, baud=115200, loop_delay=loop_delay, pic_stalls=[],
                                 motion=motion)
    sent = {f.number: f for f in dataclasses.replace(stream, lost=set()).frames()}
    targets = data.draw(st.lists(st.sampled_from(sorted(sent)), min_size=1,
                                 max_size=max(1, len(sent) // 15)))
    corrupt = {}
    for k in sorted(set(targets)):
        if k - 1 in corrupt:
            continue   # single frames: the same error twice in a row looks like a real jump
        millivolts = sent[k].true_millivolts
        position = data.draw(st.sampled_from([1, 2]))   # the thousands or the hundreds digit
        place = 1000 if position == 1 else 100
        digit = millivolts // place % 10
        least = 1 if position == 1 else 3
        # well-formed: the parser rejects more than 4995 mV, only a valid value is a danger
        choices = [d for d in range(10) if abs(d - digit) >= least
                   and millivolts + (d - digit) * place <= MAX_MILLIVOLTS]
        if choices:
            corrupt[k] = (position, data.draw(st.sampled_from(choices)))
    stream = dataclasses.replace(stream, corrupt=corrupt)
    frames = run_gate(new_gate(stream.baud), stream.frames())
    assert all(f.value_corrupted for f in frames if f.number in corrupt)
    for j, frame in enumerate(frames):
        if frame.value_corrupted:
            assert not frame.accepted, describe(frames, j, stream)


@pytest.mark.parametrize("baud", BAUDS)
@pytest.mark.parametrize("loop_delay", LOOP_DELAYS)
def test_a_steady_stream_measures_the_firmware_period(baud, loop_delay):
    stream = Stream(baud, loop_delay, Motion("triangle", 0.9 * MAX_RATE), 200, read_latency=1e-3,
                    stalls=[(1.0 + 50 * frame_period(baud, loop_delay), 0.15)])
    gate = new_gate(baud)
    frames = run_gate(gate, stream.frames())
    assert gate.period == pytest.approx(stream.period, rel=0.02)
    # a fast motion may wait out the start's reads (the line's frame time judges them), no more
    assert all(f.accepted for f in frames if f.read > START_READS)
    assert gate.rejected <= START_READS and gate.jumps == 0


# Streams on which the properties above found designs of this gate wrong while it was written
# (kept: hypothesis's database is local).
FOUND = [
    # a host reading every 20 ms after a stall at the start: the young period too short
    Stream(9600, 0.010, Motion("triangle", 0.4375), 30, read_latency=0.001953125,
           batch_interval=0.02, stalls=[(1.0, 0.125)]),
    # a stall before the first read (a late first point) and frames lost right after
    Stream(9600, 0.010, Motion("triangle", 0.375), 30, read_latency=0.001953125,
           stalls=[(1.0, 0.0625)], lost={1, 2}),
    # the PIC hung, then a corrupted counter the time allowed
    Stream(9600, 0.0, Motion("hold", 0.0), 59, read_latency=0.001953125, pic_stalls=[(50, 1.0)],
           lost={55, 56}, corrupt={0: (1, 0), 52: (11, 6)}),
    # a corrupted counter in the young window
    Stream(115200, 0.010, Motion("triangle", 0.375), 30, read_latency=0.001953125,
           corrupt={10: (12, 2)}),
    # a stall in the young window at 9600 baud, 50 ms loop (a late burst end)
    Stream(9600, 0.050, Motion("triangle", 0.375), 137, read_latency=0.001953125,
           stalls=[(1.2174072265625, 0.25)]),
    Stream(9600, 0.050, Motion("triangle", 0.25), 137, read_latency=0.001953125,
           stalls=[(1.2174072265625, 0.125)], reset_before={1}),
    # the PIC hung right after its first frame
    Stream(9600, 0.0, Motion("hold", 0.0), 30, read_latency=0.001953125, pic_stalls=[(1, 1.0)],
           lost={3, 4}),
    Stream(115200, 0.0, Motion("hold", 0.0), 35, read_latency=0.001953125, batch_interval=0.005,
           pic_stalls=[(1, 1.0)], lost={3, 4}),
    # two late reads in the young window (the first read after a 31 ms host stall, the first
    # after a 250 ms one): their short slopes were a quarter of the pairs, the period 37 ms of
    # 51.5 and a 22 mm move over one frame (0.43 m/s) refused after the start's reads
    Stream(115200, 0.050, Motion("triangle", 0.4375), 30, read_latency=0.001953125,
           stalls=[(1.0, 0.03125), (1.1930338541666667, 0.25)]),
    # two corrupted counters in a row (5 read as 2, 6 as 0) claiming frames the line could carry
    # at a 50 ms loop: two short slopes in a young window, the period 27 ms of 68
    Stream(9600, 0.050, Motion("triangle", 0.25), 30, read_latency=0.001953125,
           batch_interval=0.005, corrupt={6: (12, 0), 5: (12, 2)}),
    # a counter read one high (10 as 11), so the next repeats it: one frame later, no more
    Stream(9600, 0.0, Motion("triangle", 0.375), 30, read_latency=0.001953125, lost={15, 16},
           corrupt={10: (12, 1)}),
]


@pytest.mark.parametrize("stream", FOUND)
def test_streams_found_before(stream):
    frames = run_gate(new_gate(stream.baud), stream.frames())
    exempt = withheld_by_design(frames, stream)
    for j, frame in enumerate(frames):
        if not frame.corrupted and j not in exempt:
            assert frame.accepted, describe(frames, j, stream)


@pytest.mark.parametrize("stream, corrupted", [
    # a thousands-digit error on the first frame after a host stall in the young window: the
    # stall's length must not widen the allowance
    (Stream(115200, 0.0, Motion("hold", 0.0), 196, read_latency=0.001953125, batch_interval=0.02,
            stalls=[(1.2711588541666665, 0.25)]), 177),
    (Stream(115200, 0.0, Motion("hold", 0.0), 30, read_latency=0.001953125, batch_interval=0.005,
            stalls=[(1.0276692708333333, 0.25)]), 15),
])
def test_corrupted_frames_found_before_are_rejected(stream, corrupted):
    stream = dataclasses.replace(stream, corrupt={corrupted: (1, 0)})
    frames = run_gate(new_gate(stream.baud), stream.frames())
    assert [f.number for f in frames if f.value_corrupted] == [corrupted]
    assert not any(f.accepted for f in frames if f.value_corrupted)
