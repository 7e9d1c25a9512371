"""
The valve command chain: digipot tap <-> wiper volts <-> loop current <-> pressure.

Defaults are the thesis's hardware (interfaces.md, "Default conversion chain"):
an MCP41xxx digipot (256 taps, wiper 0..5 V), the V-to-I circuit of section 2.4
(4 mA + V * 14 mA / 5 V, so 4..18 mA) and a current-type regulator rated
0..8 bar over 4..20 mA. Every place that converts between these quantities calls
this module, so the driver, the simulator and the virtual PIC cannot disagree.
All pressures are gauge pascals.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

BAR = 1.0e5  # Pa


@dataclass(frozen=True)
class ValveChain:
    """Parameters of the tap -> pressure chain (SI units)."""

    taps: int = 256                      # MCP41xxx positions 0..255
    wiper_full_scale: float = 5.0        # V at the top tap
    current_at_zero_volts: float = 4.0e-3    # A
    current_per_volt: float = 14.0e-3 / 5.0  # A/V (section 2.4: 4..18 mA)
    regulator_current_min: float = 4.0e-3    # A, regulator's 0 bar
    regulator_current_max: float = 20.0e-3   # A, regulator's full scale
    regulator_pressure_max: float = 8.0 * BAR  # Pa at regulator_current_max
    max_pressure: float = 6.0 * BAR      # Pa, the muscle's rating (safety limit)

    @property
    def top_tap(self) -> int:
        return self.taps - 1

    # --- forward chain -------------------------------------------------
    def volts_for_tap(self, tap: int) -> float:
        """Wiper voltage of a digipot tap, V = full_scale * tap / (taps - 1)."""
        return self.wiper_full_scale * tap / self.top_tap

    def current_for_volts(self, volts: float) -> float:
        """Loop current of the V-to-I circuit, A."""
        return self.current_at_zero_volts + volts * self.current_per_volt

    def pressure_for_current(self, current: float) -> float:
        """Regulator output pressure for a loop current, Pa (0 below 4 mA)."""
        span = self.regulator_current_max - self.regulator_current_min
        p = (current - self.regulator_current_min) * self.regulator_pressure_max / span
        return max(0.0, p)

    def current_for_tap(self, tap: int) -> float:
        return self.current_for_volts(self.volts_for_tap(tap))

    def pressure_for_tap(self, tap: int) -> float:
        return self.pressure_for_current(self.current_for_tap(tap))

    # --- inverse chain -------------------------------------------------
    def current_for_pressure(self, pressure: float) -> float:
        span = self.regulator_current_max - self.regulator_current_min
        return self.regulator_current_min + pressure * span / self.regulator_pressure_max

    def max_tap(self) -> int:
        """Highest tap whose pressure does not exceed max_pressure."""
        return _max_tap(self)

    def tap_for_pressure(self, pressure: float) -> int:
        """
        Nearest tap to a pressure setpoint, clamped to [0, max_tap()].

        Raises ValueError for NaN or infinite input: a setpoint that is not a
        number must be rejected by the caller, never silently mapped to a tap.
        """
        if not math.isfinite(pressure):
            raise ValueError(f"pressure setpoint is not finite: {pressure!r}")
        current = self.current_for_pressure(pressure)
        volts = (current - self.current_at_zero_volts) / self.current_per_volt
        tap = round(volts * self.top_tap / self.wiper_full_scale)
        return int(min(max(tap, 0), self.max_tap()))


@functools.lru_cache(maxsize=64)
def _max_tap(chain: ValveChain) -> int:
    # cached per (frozen, hashable) chain: tap_for_pressure runs on every setpoint
    tap = chain.top_tap
    while tap > 0 and chain.pressure_for_tap(tap) > chain.max_pressure + 1e-9:
        tap -= 1
    return tap


DEFAULT_VALVE = ValveChain()


def check_max_pressure(max_pressure: float, chain: ValveChain) -> float:
    """
    Return ``max_pressure`` if it is a usable limit for ``chain``, else raise ValueError.

    The one rating check of every node (driver, sim, tracker); the error says why.
    ``chain.max_pressure`` is the muscle's rating from the rig parameter set: a
    node parameter may lower the limit, never raise it above the rating.
    """
    if not (isinstance(max_pressure, (int, float)) and math.isfinite(max_pressure)
            and max_pressure >= 0.0):
        raise ValueError(f"max_pressure must be a finite pressure >= 0 Pa, got {max_pressure!r}")
    if max_pressure > chain.max_pressure:
        raise ValueError(f"max_pressure {max_pressure:g} Pa is above the muscle's rating "
                         f"{chain.max_pressure:g} Pa in the rig parameter set")
    return float(max_pressure)


def tap_for_pressure(pressure: float, chain: ValveChain = DEFAULT_VALVE) -> int:
    """Nearest digipot tap for a gauge pressure in Pa (see ValveChain.tap_for_pressure)."""
    return chain.tap_for_pressure(pressure)


def pressure_for_tap(tap: int, chain: ValveChain = DEFAULT_VALVE) -> float:
    """Regulator pressure in Pa that a digipot tap commands."""
    return chain.pressure_for_tap(tap)


def current_for_tap(tap: int, chain: ValveChain = DEFAULT_VALVE) -> float:
    """Valve loop current in A that a digipot tap commands."""
    return chain.current_for_tap(tap)
