"""
PID on the contraction error: the baseline the state-feedback tracker is measured against.

``u = kp e + ki int(e) + kd de/dt`` in Pa, with e = reference - measured
contraction (m). The derivative uses the reference's analytic rate minus a
first-order-filtered rate of the measurement (the rig's contraction is
quantised to ~0.12 mm, so a raw difference quotient is mostly noise).
Anti-windup: conditional integration (``pam_core.control.saturation``).

Tuning procedure (``pam_core.control.tuning.tune_pid``, the default gains of
``TrackerSettings`` came from it): a search over (kp, ki, kd) on the in-process closed loop
(``pam_core.control.closed_loop``, the same Plant, sensor quantisation and noise as
the sim) for the 1 Hz, 1-3 cm default sine, minimising the steady-state RMS
tracking error on ground truth, with the PID alone (no feedforward), as a PID
baseline on a rig would be tuned. See the package README for the command and
bench/results.md for the figures.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .saturation import Limits, winds_up


@dataclass(frozen=True)
class PidGains:
    """
    PID gains on contraction error.

    Attributes
    ----------
    kp : float
        Pa/m.
    ki : float
        Pa/(m s).
    kd : float
        Pa s/m.
    rate_filter : float
        Time constant of the measured-rate filter, s.

    """

    kp: float
    ki: float
    kd: float
    rate_filter: float = 0.01

    def __post_init__(self):
        for name in ("kp", "ki", "kd", "rate_filter"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"PID {name} must be a finite number >= 0, got {value!r}")


class Pid:
    """Discrete PID with a filtered derivative and conditional-integration anti-windup."""

    def __init__(self, gains: PidGains):
        self.gains = gains
        self.reset()

    def reset(self) -> None:
        self.integral = 0.0          # m s
        self._last_measured = None
        self._rate = 0.0             # filtered measured rate, m/s
        self.output = 0.0            # Pa, the last update's (held between samples)

    def update(self, error: float, reference_rate: float, measured: float, dt: float,
               limits: Limits | None = None, integrate: bool = True) -> tuple[float, bool]:
        """
        One step; returns (output Pa, saturated).

        Parameters
        ----------
        error : float
            reference - measured contraction, m.
        reference_rate : float
            Reference's xdot, m/s.
        measured : float
            Measured contraction, m (for the rate estimate).
        dt : float
            Time since the previous sample, s (> 0).
        limits : Limits, optional
            Range this output may take; outside it the output is clamped and
            the integral is not grown in the saturated direction.
        integrate : bool
            False freezes the integral (e.g. while the watchdog holds the safe state).

        """
        g = self.gains
        if self._last_measured is not None and dt > 0.0:
            raw_rate = (measured - self._last_measured) / dt
            alpha = dt / (g.rate_filter + dt)
            self._rate += alpha * (raw_rate - self._rate)
        self._last_measured = measured
        previous = self.integral
        if integrate and dt > 0.0:
            self.integral += error * dt
        derivative = reference_rate - self._rate
        output = g.kp * error + g.ki * self.integral + g.kd * derivative
        if limits is None:
            self.output = output
            return output, False
        side = limits.side(output)
        if winds_up(side, error):
            self.integral = previous
            output = g.kp * error + g.ki * self.integral + g.kd * derivative
        clamped = limits.clamp(output)
        self.output = clamped
        return clamped, clamped != output or side != 0
