"""
Feedforward pressure commands along a reference: ``nonlinear`` (default), ``thesis``, ``none``.

Each mode is computed once, on a 1 ms grid over one period of the reference
(or the profile's duration), clipped to the valve's range, and looked up by
linear interpolation at each sample, so the per-sample cost is constant.

- ``nonlinear``: flatness-style inversion of the physical model (pam_model):
  desired contraction -> elbow angle -> required torque -> muscle force ->
  muscle pressure (``inverse.pressure_for_motion``, with the inflation or
  deflation branch of the hysteresis chosen by the sign of xdot), then the valve
  command that yields that pressure through the regulator's lag and slew
  (``inverse.command_for_pressure_trajectory``), clipped to 0..max_pressure.
- ``thesis``: the thesis's linear inversion-based control, as published:
  ``1/G`` of the pole-placed linearised closed loop (pam_model.thesis.ibc),
  applied harmonic by harmonic to the reference's Fourier series (the
  thesis's 5 terms), its output read in the thesis's unit (bar), saturated to
  the valve. Periodic references only.
- ``none``: zero.

A ``Hold`` (constant contraction) gets the constant command that holds the
arm there at rest (``hold_feedforward``), whatever the mode but ``none``.
"""
from __future__ import annotations

import math

import numpy as np

from pam_model import inverse
from pam_model.muscle import inflation_weight
from pam_model.thesis.ibc import harmonic_inverse, thesis_closed_loop
from pam_model.valve import BAR

from .references import Hold

FEEDFORWARD_MODES = ("nonlinear", "thesis", "none")
GRID_STEP = 1e-3   # s


class FeedforwardTable:
    """
    A precomputed command, periodic or held after its end.

    Parameters
    ----------
    times : array
        Uniform grid starting at 0, s.
    command : array
        Valve pressure command at each time, Pa, already inside the valve's range.
    period : float or None
        If set, ``times`` covers exactly one period and the table repeats.
    saturated : array of bool, optional
        Where the unclipped command left the valve's range.

    """

    def __init__(self, times, command, period: float | None, saturated=None, muscle_pressure=None):
        self.times = np.asarray(times, float)
        self.command = np.asarray(command, float)
        if self.times.shape != self.command.shape or self.times.size < 2:
            raise ValueError("feedforward table needs matching times and commands (>= 2 points)")
        if not np.all(np.isfinite(self.command)):
            raise ValueError("feedforward command is not finite everywhere")
        self.period = period
        self.step = float(self.times[1] - self.times[0])
        self.saturated = (np.zeros(self.times.shape, bool) if saturated is None
                          else np.asarray(saturated, bool))
        self.muscle_pressure = muscle_pressure
        self._values = self.command.tolist()     # plain floats: faster per-sample lookup

    @property
    def saturated_fraction(self) -> float:
        """Share of the table where the unclipped command was outside the valve's range."""
        return float(np.mean(self.saturated))

    @classmethod
    def constant(cls, command: float) -> "FeedforwardTable":
        """Return a table of one command (Pa) at every time."""
        return cls(np.array([0.0, 1.0]), np.array([command, command]), None)

    def many(self, t) -> np.ndarray:
        """Commands at the times ``t`` (array, s since the reference started), Pa."""
        t = np.asarray(t, dtype=float)
        if self.period is not None:
            t = np.mod(t, self.period)
        return np.interp(t, self.times, self.command)

    def __call__(self, t: float) -> float:
        """Command at time t (s since the reference started), Pa."""
        if self.period is not None:
            t = t % self.period
            position = t / self.step
            i = int(position)
            frac = position - i
            n = len(self._values) - 1          # last point == first point of the next period
            i = min(i, n - 1)
            return self._values[i] * (1.0 - frac) + self._values[i + 1] * frac
        if t <= 0.0:
            return self._values[0]
        position = t / self.step
        i = int(position)
        if i >= len(self._values) - 1:
            return self._values[-1]
        frac = position - i
        return self._values[i] * (1.0 - frac) + self._values[i + 1] * frac


MAX_GRID_POINTS = 1_000_000


def _grid(reference) -> np.ndarray:
    """1 ms grid over a period (coarser for spans beyond MAX_GRID_POINTS ms)."""
    span = reference.period if reference.period is not None else reference.duration()
    count = min(MAX_GRID_POINTS, max(2, int(math.ceil(span / GRID_STEP))))
    return np.linspace(0.0, span, count + 1)


def no_feedforward(reference) -> FeedforwardTable:
    """Return the zero command for ``reference`` (periodic if it is)."""
    span = reference.period if reference.period is not None else max(reference.duration(), 1.0)
    return FeedforwardTable(np.array([0.0, span]), np.zeros(2), reference.period)


def hold_feedforward(params, position: float, max_pressure: float) -> FeedforwardTable:
    """
    Return the constant command that holds the arm at rest at ``position``.

    Parameters
    ----------
    params : RigParams
        The controller's model.
    position : float
        Contraction, m.
    max_pressure : float
        Upper clip of the command, Pa.

    """
    weight = float(inflation_weight(params.muscle, 0.0))
    pressure = float(inverse.pressure_for_motion(params, float(position), 0.0, 0.0, weight))
    return FeedforwardTable.constant(min(max(pressure, 0.0), max_pressure))


def thesis_feedforward(reference, max_pressure: float, terms: int = 5) -> FeedforwardTable:
    """Return the thesis's IBC input along ``reference``, bar -> Pa, clipped to the valve."""
    if reference.period is None:
        raise ValueError("the thesis feedforward inverts harmonics: it needs a periodic reference")
    t = _grid(reference)
    amplitudes, frequencies, phases = reference.harmonics(terms)
    raw = harmonic_inverse(thesis_closed_loop(), amplitudes, frequencies, t, phases) * BAR
    clipped = np.clip(raw, 0.0, max_pressure)
    return FeedforwardTable(t, clipped, reference.period,
                            saturated=(raw < 0.0) | (raw > max_pressure))


def muscle_pressure_along(params, t, x, xdot, xddot, iterations: int = 2):
    """
    Muscle pressure (Pa) that makes the model follow (x, xdot, xddot) sampled at t.

    The plant's hysteresis branch (Lilly's inflation or deflation terms) follows
    the sign of dP/dt (``pam_model.muscle.inflation_weight``), which depends on the
    answer: start from the branch given by the sign of xdot and re-solve with the
    blend weight of the resulting pressure's rate.
    """
    pressure = np.asarray(inverse.pressure_for_motion(params, x, xdot, xddot, None), float)
    for _ in range(iterations):
        weight = inflation_weight(params.muscle, np.gradient(pressure, t))
        pressure = np.asarray(inverse.pressure_for_motion(params, x, xdot, xddot, weight), float)
    return pressure


def nonlinear_feedforward(params, reference, max_pressure: float) -> FeedforwardTable:
    """
    Model inversion along ``reference`` (see the module docstring), clipped to [0, max_pressure].

    A periodic reference is inverted over three periods and the middle one
    kept, so the lag compensation sees the wrap-around; a one-shot profile is
    inverted over its duration plus a second at its final value.
    """
    base = _grid(reference)
    step = base[1] - base[0]
    if reference.period is not None:
        n = base.size - 1
        t = np.arange(-n, 2 * n + 1) * step
        keep = slice(n, 2 * n + 1)
    else:
        tail = int(round(1.0 / step))
        t = np.arange(0, base.size + tail) * step
        keep = slice(0, base.size)
    x, xdot, xddot = reference.sample(t)
    pressure = muscle_pressure_along(params, t, x, xdot, xddot)
    command = np.asarray(inverse.command_for_pressure_trajectory(params, t, pressure), float)
    command, pressure = command[keep], pressure[keep]
    clipped = np.clip(command, 0.0, max_pressure)
    return FeedforwardTable(base, clipped, reference.period,
                            saturated=(command < 0.0) | (command > max_pressure),
                            muscle_pressure=pressure)


def make_feedforward(mode: str, params, reference, max_pressure: float) -> FeedforwardTable:
    """Return the feedforward table of a mode name (``FEEDFORWARD_MODES``) along ``reference``."""
    if isinstance(reference, Hold) and mode != "none":
        if mode == "thesis":
            raise ValueError("the thesis feedforward inverts harmonics: it needs a periodic "
                             "reference, not a hold")
        return hold_feedforward(params, reference.position, max_pressure)
    if mode == "nonlinear":
        return nonlinear_feedforward(params, reference, max_pressure)
    if mode == "thesis":
        return thesis_feedforward(reference, max_pressure)
    if mode == "none":
        return no_feedforward(reference)
    raise ValueError(f"unknown feedforward {mode!r}; use one of {', '.join(FEEDFORWARD_MODES)}")
