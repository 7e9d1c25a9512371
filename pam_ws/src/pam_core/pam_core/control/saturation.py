"""
Actuator limits shared by every control law: the valve's 0..max_pressure range.

Anti-windup convention used by every integrating controller here
(conditional integration, a.k.a. clamping): each controller is told the range
its own output may take, ``(low, high)`` = the valve range minus what the other
terms of the command already use. If the output it would produce leaves that
range and the error pushes further out, the integration step is undone, so an
integrator never grows while the actuator cannot act on it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Limits:
    """A closed interval [low, high]."""

    low: float
    high: float

    def __post_init__(self):
        if not (math.isfinite(self.low) and math.isfinite(self.high)) or self.low > self.high:
            raise ValueError(f"invalid limits [{self.low}, {self.high}]")

    def clamp(self, value: float) -> float:
        return min(max(value, self.low), self.high)

    def shifted(self, offset: float) -> "Limits":
        """Return the range left for a term when ``offset`` of the command is already used."""
        return Limits(self.low - offset, self.high - offset) if math.isfinite(offset) else self

    def side(self, value: float) -> int:
        """+1 above high, -1 below low, 0 inside."""
        return 1 if value > self.high else (-1 if value < self.low else 0)


def safe_setpoint(value: float, max_pressure: float) -> tuple[float, bool]:
    """
    Clamp a pressure command into [0, max_pressure]; NaN/inf become 0 Pa (the safe state).

    Returns
    -------
    setpoint : float
        Pa, always finite and inside the valve range.
    saturated : bool
        True if the command had to be changed.

    """
    if not math.isfinite(value):
        return 0.0, True
    clamped = min(max(value, 0.0), max_pressure)
    return clamped, clamped != value


def winds_up(side: int, error_sign: float) -> bool:
    """
    Return True if integrating an error of this sign drives further into saturation.

    The controllers here have a positive gain (more contraction error -> more
    pressure), so a positive error pushes the output up.
    """
    return side != 0 and side * error_sign > 0
