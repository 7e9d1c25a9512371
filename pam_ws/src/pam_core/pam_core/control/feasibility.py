"""
Can the rig follow a reference? Stroke, valve range, regulator slew and bandwidth.

``check_feasibility`` lists every problem it finds:

- **stroke**: the reference leaves the contraction range the muscle reaches
  over 0..max_pressure (``pam_model.statics.reachable_range``);
- **bandwidth**: a significant harmonic (amplitude >= 2 % of the largest
  non-constant one) lies above the regulator's bandwidth ``1 / (2 pi tau)``;
- **valve range**: the inverse feedforward command leaves 0..max_pressure;
- **slew**: the muscle pressure it needs changes faster than the regulator's slew rate;
- **steps**: ideal steps (no transition) cannot be followed at their edges.

``apply_policy`` then acts on the report, as the ``feasibility`` parameter says:

- ``clip`` (default): a reference that leaves the stroke is clamped into it
  (x held at the bound, xdot = xddot = 0 there); the other problems are
  warnings (the tracker saturates and counts it);
- ``refuse``: any problem raises ``InfeasibleReference``;
- ``warn``: nothing is changed, the problems are only reported.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from pam_model import statics

from .feedforward import nonlinear_feedforward
from .references import Reference, Steps


class InfeasibleReference(ValueError):
    """The reference cannot be followed and the policy is 'refuse'."""


@dataclass
class FeasibilityReport:
    """Outcome of ``check_feasibility``; ``problems`` is empty when the rig can follow."""

    contraction_range: tuple[float, float]    # m, what the muscle reaches
    reference_range: tuple[float, float]      # m, what the reference asks
    bandwidth_hz: float                       # regulator bandwidth
    peak_pressure_rate: float = 0.0           # Pa/s of muscle pressure the reference needs
    command_range: tuple[float, float] = (0.0, 0.0)   # Pa, unclipped feedforward
    problems: list[str] = field(default_factory=list)
    stroke_violation: bool = False

    @property
    def ok(self) -> bool:
        return not self.problems


@dataclass(frozen=True)
class ClippedReference(Reference):
    """A reference clamped into [low, high]; rate and acceleration are 0 where clamped."""

    inner: Reference = None
    low: float = 0.0
    high: float = 0.0

    def sample(self, t):
        x, xdot, xddot = self.inner.sample(t)
        inside = (x >= self.low) & (x <= self.high)
        return (np.clip(x, self.low, self.high), np.where(inside, xdot, 0.0),
                np.where(inside, xddot, 0.0))

    def duration(self) -> float:
        return self.inner.duration()


def check_feasibility(params, reference: Reference, max_pressure: float) -> FeasibilityReport:
    """Every reason the rig may not follow ``reference`` (see the module docstring)."""
    limited = params.with_changes(valve=replace(params.valve, max_pressure=max_pressure)) \
        if max_pressure < params.valve.max_pressure else params
    reach = statics.reachable_range(limited)
    low, high = reference.extent()
    tau = float(params.regulator.time_constant)
    bandwidth = 1.0 / (2.0 * math.pi * tau) if tau > 0.0 else math.inf
    report = FeasibilityReport((reach.contraction_min, reach.contraction_max), (low, high),
                               bandwidth)
    if low < reach.contraction_min - 1e-9 or high > reach.contraction_max + 1e-9:
        report.stroke_violation = True
        report.problems.append(
            f"reference spans {low * 1e3:.2f}..{high * 1e3:.2f} mm but the muscle reaches only "
            f"{reach.contraction_min * 1e3:.2f}..{reach.contraction_max * 1e3:.2f} mm over "
            f"0..{max_pressure / 1e5:.2f} bar")
    if reference.period is not None:
        amplitudes, frequencies, _ = reference.harmonics(64)
        moving = amplitudes[1:]
        if moving.size and moving.max() > 0.0:
            significant = frequencies[1:][moving >= 0.02 * moving.max()]
            top = float(significant.max()) / (2.0 * math.pi)
            if top > bandwidth:
                report.problems.append(
                    f"reference has a significant harmonic at {top:.2f} Hz, above the regulator's "
                    f"bandwidth {bandwidth:.2f} Hz (time constant {tau * 1e3:.0f} ms)")
    if isinstance(reference, Steps) and reference.transition == 0.0:
        report.problems.append("ideal steps: no valve or muscle follows the edges "
                               "(use smooth_steps)")
        return report
    if not report.stroke_violation:
        try:
            table = nonlinear_feedforward(params, reference, math.inf)
        except (ValueError, ArithmeticError) as exc:
            report.problems.append(f"the model cannot be inverted along the reference: {exc}")
            return report
        raw = table.command
        report.command_range = (float(raw.min()), float(raw.max()))
        # the slew limits the muscle pressure's rate (the lag-compensating command may jump)
        rate = np.abs(np.diff(table.muscle_pressure)) / table.step
        report.peak_pressure_rate = float(rate.max()) if rate.size else 0.0
        if raw.min() < 0.0 or raw.max() > max_pressure:
            report.problems.append(
                f"the feedforward needs {raw.min() / 1e5:.2f}..{raw.max() / 1e5:.2f} bar, "
                f"outside the valve's "
                f"0..{max_pressure / 1e5:.2f} bar: it will saturate")
        slew = float(params.regulator.slew_rate)
        if report.peak_pressure_rate > slew:
            report.problems.append(
                f"the reference needs the muscle pressure to change at "
                f"{report.peak_pressure_rate / 1e5:.1f} bar/s, "
                f"above the regulator's "
                f"slew rate {slew / 1e5:.1f} bar/s")
    return report


def apply_policy(reference: Reference, report: FeasibilityReport, policy: str) -> Reference:
    """Clip, refuse or pass the reference (see the module docstring)."""
    if policy not in ("clip", "refuse", "warn"):
        raise ValueError(f"feasibility policy must be 'clip', 'refuse' or 'warn', got {policy!r}")
    if report.ok or policy == "warn":
        return reference
    if policy == "refuse":
        raise InfeasibleReference("; ".join(report.problems))
    if report.stroke_violation:
        low, high = report.contraction_range
        return ClippedReference(period=reference.period, inner=reference, low=low, high=high)
    return reference
