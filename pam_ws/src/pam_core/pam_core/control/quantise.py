"""
Noise-shaped quantisation of the pressure command to the valve's digipot taps.

The driver and the sim both send the *nearest* tap (256 taps over 0..7 bar,
~2.7 kPa a tap, ~0.2 mm of contraction at mid-stroke). A setpoint held between
two taps would therefore sit up to half a tap off for as long as it is held.
``TapSigmaDelta`` chooses, at each sample, a tap-exact setpoint whose running
sum follows the continuous command (first-order error feedback, i.e. a
sigma-delta modulator): the regulator's lag low-passes the alternation, so the
muscle sees the continuous command with a ripple of about
``tap_step * sample_period / regulator_time_constant`` instead of a bias of up to
half a tap. The conversion itself is ``pam_model.valve.ValveChain``'s.
"""
from __future__ import annotations

import math

from pam_model.valve import ValveChain


class TapSigmaDelta:
    """
    First-order sigma-delta from a continuous pressure command to tap pressures.

    Parameters
    ----------
    valve : ValveChain
        The chain the receiver quantises with (its ``max_pressure`` bounds the taps).
    max_carry : float
        Bound on the carried quantisation error, Pa (a tap by default), so a
        command pinned at a limit does not build up a debt.

    """

    def __init__(self, valve: ValveChain, max_carry: float | None = None):
        self.valve = valve
        tap_step = valve.pressure_for_tap(1) - valve.pressure_for_tap(0)
        self.max_carry = max_carry if max_carry is not None else tap_step
        self.carry = 0.0

    def reset(self) -> None:
        self.carry = 0.0

    def quantise(self, pressure: float) -> float:
        """Tap-exact pressure (Pa) to publish for a continuous command (Pa, finite)."""
        if not math.isfinite(pressure):
            raise ValueError(f"pressure command is not finite: {pressure!r}")
        wanted = pressure + self.carry
        sent = self.valve.pressure_for_tap(self.valve.tap_for_pressure(wanted))
        self.carry = min(max(wanted - sent, -self.max_carry), self.max_carry)
        return sent
