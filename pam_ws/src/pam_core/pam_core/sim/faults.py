"""
Fault injection for the virtual PIC's serial link, seeded so tests can repeat it.

Per frame: dropped with ``drop_probability`` (the counter still advances, so
the receiver sees a gap in ``mmm``), otherwise each byte is replaced with
``corrupt_probability`` by a different byte (the receiver sees a malformed
frame). Stalls (no frames for a while, the PIC busy or hung) and unplug/re-plug
are timed events armed at run time; their bookkeeping is here, the I/O is in
``pam_core.sim.virtual_pic``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def validate_probability(name: str, value) -> float:
    """Return ``value`` as a probability in [0, 1], else raise ValueError naming the parameter."""
    try:
        p = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}") from None
    if not (0.0 <= p <= 1.0):
        raise ValueError(f"{name} must be in [0, 1], got {value!r}")
    return p


def validate_duration(name: str, value) -> float:
    """Return ``value`` as a finite duration >= 0 s, else raise ValueError naming the parameter."""
    try:
        d = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a duration in s, got {value!r}") from None
    if not (math.isfinite(d) and d >= 0.0):
        raise ValueError(f"{name} must be a finite duration >= 0 s, got {value!r}")
    return d


@dataclass
class FaultCounters:
    frames_dropped: int = 0
    frames_corrupted: int = 0
    bytes_corrupted: int = 0
    stalls: int = 0
    unplugs: int = 0


@dataclass
class FrameFaults:
    """Random per-frame faults: drops and byte corruption."""

    corrupt_probability: float = 0.0
    drop_probability: float = 0.0
    seed: int | None = None
    counters: FaultCounters = field(default_factory=FaultCounters)

    def __post_init__(self):
        self.corrupt_probability = validate_probability("corrupt_probability",
                                                        self.corrupt_probability)
        self.drop_probability = validate_probability("drop_probability", self.drop_probability)
        self._rng = np.random.default_rng(self.seed)

    def apply(self, frame: bytes) -> bytes | None:
        """Return the frame as it goes on the wire: ``None`` when dropped, else maybe corrupted."""
        if self.drop_probability > 0.0 and self._rng.random() < self.drop_probability:
            self.counters.frames_dropped += 1
            return None
        if self.corrupt_probability <= 0.0:
            return frame
        hits = self._rng.random(len(frame)) < self.corrupt_probability
        if not hits.any():
            return frame
        out = bytearray(frame)
        for i in np.flatnonzero(hits):
            # A different byte, never the same one: a hit must be a real corruption.
            out[i] = (out[i] + int(self._rng.integers(1, 256))) % 256
        self.counters.frames_corrupted += 1
        self.counters.bytes_corrupted += int(hits.sum())
        return bytes(out)


class TimedFaults:
    """
    Stall and unplug windows on a monotonic clock.

    ``stall(now, duration)``: no frames until ``now + duration``.
    ``unplug(now, duration)``: the link is gone until ``now + duration``, then
    re-plugged (a new pty at the same path).
    """

    def __init__(self, counters: FaultCounters | None = None):
        self.counters = counters if counters is not None else FaultCounters()
        self.stall_until = -math.inf
        self.unplugged_until = -math.inf
        self._pending_stall: float | None = None
        self._pending_unplug: float | None = None

    # Requests may come from a signal handler or a service thread: they only
    # set a pending value, the I/O loop arms them at its next iteration.
    def request_stall(self, duration: float) -> None:
        self._pending_stall = validate_duration("stall duration", duration)

    def request_unplug(self, duration: float) -> None:
        self._pending_unplug = validate_duration("unplug duration", duration)

    def take_pending(self, now: float) -> tuple[bool, bool]:
        """Arm pending requests at ``now``; return (stall_started, unplug_started)."""
        stall = unplug = False
        if self._pending_stall is not None:
            self.stall_until = max(self.stall_until, now + self._pending_stall)
            self._pending_stall = None
            self.counters.stalls += 1
            stall = True
        if self._pending_unplug is not None:
            self.unplugged_until = max(self.unplugged_until, now + self._pending_unplug)
            self._pending_unplug = None
            self.counters.unplugs += 1
            unplug = True
        return stall, unplug

    def stalled(self, now: float) -> bool:
        return now < self.stall_until

    def unplugged(self, now: float) -> bool:
        return now < self.unplugged_until
