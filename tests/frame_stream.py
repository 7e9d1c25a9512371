"""A pure simulation of the PIC's frame stream as the driver's gate sees it (no ptys, no rclpy).

The PIC reads its ADC, sends a 17-byte frame and waits its loop delay (thesis
Appendix E), so frame k is sampled at ``k * period`` with ``period = 170 / baud +
loop_delay`` and its last byte arrives a transmission time later. The host
reads whatever has arrived: a little late (scheduling latency), sometimes only
every few ms (a loaded host batches), and not at all during a stall, after which
one read returns the whole backlog (the kernel buffer holds 4095 bytes: frames
beyond it are lost). Frames read together are stamped as the driver stamps them
(``pam_core.driver.sensing.read_stamps_ns``, in ``run_gate``): the read time less
one line frame time for the freshest, the measured period for each earlier one. Faults: frames lost on the line, one digit of a
frame replaced by another digit (what the parser cannot see), a PIC that hangs for a
while (time passes, its counter does not), a real jump in the sensor value that stays,
a reconnect (the driver resets the gate).
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

from pam_core.driver import codec
from pam_core.driver.sensing import read_stamps_ns
from pam_model.sensor import HallCalibration, adc_for_volts, millivolts_for_adc

HALL = HallCalibration()
KERNEL_BUFFER_FRAMES = 4095 // codec.FRAME_LENGTH
MIN_READ_LATENCY = 20e-6   # s: a read never starts the instant the data arrives


def frame_period(baud: float, loop_delay: float) -> float:
    """The firmware's frame period, s: one frame on the line plus the loop delay."""
    return codec.BITS_PER_FRAME / baud + loop_delay


def millivolts_for(contraction: float, adc_noise: int = 0) -> int:
    """What the PIC sends for a contraction (m): the ADC count (+ noise) in millivolts."""
    adc = adc_for_volts(HALL.volts_for_contraction(contraction)) + adc_noise
    return millivolts_for_adc(min(max(adc, 0), 1023))


@dataclass(frozen=True)
class Motion:
    """A contraction never faster than ``speed`` (m/s), plus an optional jump that stays.

    ``shape``: 'triangle' (between ``low`` and ``high``, reversing at the ends), 'sine'
    (peak speed ``speed``), or 'hold'.
    """

    shape: str
    speed: float
    low: float = 0.005
    high: float = 0.035
    jump_time: float | None = None   # s
    jump: float = 0.0                # m

    def jumped(self, t: float) -> bool:
        return self.jump_time is not None and t >= self.jump_time

    def at(self, t: float) -> float:
        span = self.high - self.low
        if self.shape == "hold" or self.speed == 0.0:
            x = self.low + 0.5 * span
        elif self.shape == "triangle":
            phase = (t * self.speed) % (2.0 * span)
            x = self.low + (phase if phase <= span else 2.0 * span - phase)
        else:
            amplitude = 0.5 * span
            x = self.low + amplitude * (1.0 + math.sin(self.speed / amplitude * t))
        if self.jumped(t):
            x += self.jump
        return x


@dataclass
class Received:
    """One frame as the gate gets it, and what the test knows about it."""

    number: int           # frame number at the PIC (the true index)
    sample_time: float    # s, when the PIC read its ADC
    stamp: float          # s, the driver's stamp
    contraction: float    # m, decoded from the (possibly corrupted) frame
    counter: int | None   # decoded (possibly corrupted) counter, None in v1
    true_contraction: float
    true_millivolts: int
    value_corrupted: bool = False
    counter_corrupted: bool = False
    read: int = 0               # which read brought it
    read_delay: float = 0.0     # s from its arrival to that read
    jumped: bool = False        # the sensor value has jumped (it stays jumped)
    after_reset: bool = False   # the driver reset the gate just before this frame
    accepted: bool | None = None

    @property
    def corrupted(self) -> bool:
        return self.value_corrupted or self.counter_corrupted


@dataclass
class Stream:
    """Parameters of one simulated run; ``frames()`` gives what the gate receives, in order."""

    baud: float
    loop_delay: float
    motion: Motion
    n_frames: int
    protocol: str = "v2"
    seed: int = 0
    read_latency: float = 0.5e-3   # s a read may wait after data arrived (beyond the least)
    batch_interval: float = 0.0    # s, a loaded host reads at most this often
    # host stalls (start, duration) s; PIC stalls (frame number, duration s): it hangs before
    # that frame, its counter stops; frame numbers lost on the line; number -> (byte position,
    # digit); reconnect before these frame numbers
    stalls: list[tuple[float, float]] = field(default_factory=list)
    pic_stalls: list[tuple[int, float]] = field(default_factory=list)
    lost: set[int] = field(default_factory=set)
    corrupt: dict[int, tuple[int, int]] = field(default_factory=dict)
    reset_before: set[int] = field(default_factory=set)
    adc_noise: bool = True

    @property
    def period(self) -> float:
        return frame_period(self.baud, self.loop_delay)

    def frames(self) -> list[Received]:
        rng = random.Random(self.seed)
        line = codec.BITS_PER_FRAME / self.baud
        frame_ns = round(1e9 * line)          # as the driver rounds it
        t0 = 1.0
        sent = []
        for k in range(self.n_frames):
            hung = sum(d for first, d in self.pic_stalls if first <= k)
            sample_time = t0 + k * self.period + hung
            x = self.motion.at(sample_time - t0)
            millivolts = millivolts_for(x, rng.choice((-1, 0, 0, 1)) if self.adc_noise else 0)
            data = codec.encode_frame(millivolts, 0, k, self.protocol)
            truth = HALL.contraction_for_millivolts(millivolts)
            value_hit = counter_hit = False
            if k in self.corrupt:
                position, digit = self.corrupt[k]
                if data[position] != ord("0") + digit:
                    data = data[:position] + bytes([ord("0") + digit]) + data[position + 1:]
                    value_hit, counter_hit = 1 <= position <= 4, 10 <= position <= 12
            if k not in self.lost:
                sent.append((k, sample_time, sample_time + line, data, truth, millivolts,
                             value_hit, counter_hit))
        received: list[Received] = []
        last_read = -math.inf
        reads = 0
        i = 0
        while i < len(sent):
            arrived = sent[i][2]
            latency = rng.uniform(MIN_READ_LATENCY, MIN_READ_LATENCY + self.read_latency)
            read = max(arrived + latency, last_read + self.batch_interval)
            for start, duration in self.stalls:
                if start <= read < start + duration:
                    read = start + duration
            end = i
            while end < len(sent) and sent[end][2] <= read:
                end += 1
            batch, i = sent[i:end], end
            last_read = read
            reads += 1
            good = []
            for s in batch[:KERNEL_BUFFER_FRAMES]:   # the kernel keeps the oldest of a backlog
                try:
                    good.append((s, codec.decode_frame(s[3], self.protocol)))
                except codec.ProtocolError:           # a corrupted digit made millivolts > 4995
                    pass
            read_ns = round(read * 1e9)
            for index, (s, frame) in enumerate(good):
                k, sample_time, arrival, _, truth, millivolts, value_hit, counter_hit = s
                stamp = (read_ns - (len(good) - index) * frame_ns) * 1e-9
                value = HALL.contraction_for_millivolts(frame.millivolts)
                received.append(Received(k, sample_time, stamp, value, frame.counter, truth,
                                         millivolts, value_hit, counter_hit,
                                         read=reads, read_delay=read - arrival,
                                         jumped=self.motion.jumped(sample_time - t0)))
        for first in sorted(self.reset_before):   # the driver resets on reopening, before a read
            later = [r for r in received if r.number >= first]
            if later:
                next(r for r in received if r.read == later[0].read).after_reset = True
        return received


def reads(frames: list[Received]) -> list[list[Received]]:
    """The frames grouped by the read that brought them, in order."""
    grouped: list[list[Received]] = []
    for frame in frames:
        if grouped and grouped[-1][0].read == frame.read:
            grouped[-1].append(frame)
        else:
            grouped.append([frame])
    return grouped


def run_gate(gate, frames: list[Received]) -> list[Received]:
    """Feed the frames to ``gate`` read by read as ``DriverCore.on_bytes`` does (reset on each
    reconnect); keep the verdicts."""
    frame_ns = round(gate.timing.frame_time * 1e9)
    last_ns = None
    for read in reads(frames):
        if read[0].after_reset:
            gate.reset()
        # the driver's own stamps: they depend on the period the gate has measured so far
        arrival_ns = round(read[-1].stamp * 1e9) + frame_ns
        stamps = read_stamps_ns(arrival_ns, len(read), frame_ns, round(gate.period * 1e9), last_ns)
        last_ns = stamps[-1]
        for frame, stamp_ns in zip(read, stamps):
            frame.stamp = stamp_ns * 1e-9
        verdicts = gate.accept_read([f.stamp for f in read], [f.contraction for f in read],
                                    [f.counter for f in read])
        for frame, verdict in zip(read, verdicts):
            frame.accepted = verdict
    return frames
