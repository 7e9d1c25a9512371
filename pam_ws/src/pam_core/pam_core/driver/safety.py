"""
The driver's safety rules as pure functions and state machines (no rclpy, no serial).

- a setpoint becomes the nearest tap within [0, tap of max_pressure]
  (``ValveChain.tap_for_pressure``); NaN, infinite or negative setpoints are
  rejected, never mapped;
- the watchdog trips when no valid frame arrived for ``timeout`` seconds and
  clears on the next valid frame;
- the shutdown ramp walks the tap down to 0.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from pam_model.valve import ValveChain


class SetpointRejected(ValueError):
    """A pressure setpoint that must not reach the valve (NaN, infinite, negative)."""


@dataclass(frozen=True)
class ValveCommand:
    """What a setpoint becomes on the valve side."""

    tap: int
    current: float     # A, the loop current that tap commands
    pressure: float    # Pa, the regulator pressure that tap commands
    saturated: bool    # the setpoint was above max_pressure and was clamped


def valve_command_for_setpoint(pressure: float, chain: ValveChain) -> ValveCommand:
    """
    Return the tap, current and pressure a setpoint (Pa gauge) commands, within the limits.

    The limits are the chain's: tap 0 to the tap of ``chain.max_pressure``.

    Raises
    ------
    SetpointRejected
        For NaN, infinite or negative setpoints.

    """
    if not math.isfinite(pressure):
        raise SetpointRejected(f"setpoint {pressure!r} Pa is not finite")
    if pressure < 0.0:
        raise SetpointRejected(f"setpoint {pressure!r} Pa is negative (gauge pressure)")
    tap = chain.tap_for_pressure(pressure)
    return ValveCommand(tap=tap, current=chain.current_for_tap(tap),
                        pressure=chain.pressure_for_tap(tap),
                        saturated=pressure > chain.max_pressure)


def safe_command(chain: ValveChain) -> ValveCommand:
    """Tap 0, the valve's minimum: the state the driver falls back to."""
    return ValveCommand(tap=0, current=chain.current_for_tap(0),
                        pressure=chain.pressure_for_tap(0), saturated=False)


class Watchdog:
    """
    Trips when no valid frame arrived for ``timeout`` s; clears on the next valid frame.

    Time is passed in (monotonic seconds), so the rules are testable without waiting.
    ``arm(t)`` starts the count (port opened); before that, and after a trip, setpoints
    are not forwarded.
    """

    def __init__(self, timeout: float):
        if not (math.isfinite(timeout) and timeout > 0.0):
            raise ValueError(f"watchdog_timeout must be a positive time in s, got {timeout!r}")
        self.timeout = timeout
        self.tripped = False
        self.trips = 0
        self._last_frame: float | None = None
        self._armed_at: float | None = None

    def arm(self, now: float) -> None:
        """Start waiting for frames (the link came up); frames from before no longer count."""
        self._armed_at = now
        self._last_frame = None

    def frame(self, now: float) -> bool:
        """Note that a valid frame arrived; return True if this cleared a trip."""
        self._last_frame = now
        if self._armed_at is None:
            self._armed_at = now
        if self.tripped:
            self.tripped = False
            return True
        return False

    def check(self, now: float) -> bool:
        """Return True if the watchdog trips now (once per silence)."""
        if self.tripped or self._armed_at is None:
            return False
        since = self._last_frame if self._last_frame is not None else self._armed_at
        if now - since > self.timeout:
            self.tripped = True
            self.trips += 1
            return True
        return False

    def samples_fresh(self, now: float) -> bool:
        """Whether a valid frame arrived within ``timeout``: only then may a setpoint go out."""
        return (not self.tripped and self._last_frame is not None
                and now - self._last_frame <= self.timeout)

    def silence(self, now: float) -> float | None:
        """Seconds since the last valid frame (None before the first)."""
        return None if self._last_frame is None else now - self._last_frame


def shutdown_ramp(from_tap: int, duration: float, step_period: float) -> list[int]:
    """
    Return the taps to send, one per ``step_period``, from ``from_tap`` down to 0.

    The walk takes ``duration`` s.

    Ends with 0; an empty ramp (``duration`` 0 or tap already 0) is ``[0]``.
    """
    if from_tap <= 0 or duration <= 0.0 or step_period <= 0.0:
        return [0]
    steps = max(1, int(round(duration / step_period)))
    return [int(round(from_tap * (steps - i) / steps)) for i in range(1, steps + 1)]
