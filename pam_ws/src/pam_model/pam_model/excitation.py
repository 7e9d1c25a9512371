"""
The identification experiment's pressure schedule (what ``pam identify run`` publishes).

One plan, as a zero-order-held setpoint sequence on a uniform grid, with named
segments (times in s from the start of the plan):

- ``hold_zero``: 0 Pa at rest (the sensor's zero: at 0 bar the braid holds the arm
  at its rest length);
- ``ramp_slow``, ``ramp_fast``, ``ramp_mid``: quasi-static triangles 0 -> max -> 0
  at two rates and a minor loop around the middle (the thesis's static
  measurement, with the hysteresis of inflating vs deflating);
- ``steps``: a staircase of up and down steps of 0.3-3.5 bar (regulator lag and
  slew, the arm's transient: inertia and damping);
- ``multisine_low``, ``multisine_high``: Schroeder-phased multisines, 0.2-5 Hz,
  around two operating points (inside the regulator's bandwidth, which ends near
  3 Hz with its 50 ms lag);
- ``validation``: a hold, steps at other levels and another multisine, kept out of
  the fit (the held-out part on which the fitted model is simulated);
- ``hold_end``: back to 0 Pa.

Every value is clamped to ``[0, max_pressure]``. Holds and steps keep their
length when the duration shrinks (the arm needs ~0.5 s to settle after a step);
the ramps and multisines take the rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

DEFAULT_DURATION = 150.0  # s
MIN_DURATION = (
    30.0  # s: below this the fixed holds and steps leave nothing for ramps and multisines
)
DEFAULT_RATE = 100.0  # Hz setpoint rate
MULTISINE_BAND = (0.2, 5.0)  # Hz
MULTISINE_LINES = 24

# Step levels as fractions of max_pressure: steps up and down of 0.05-0.6 of the range.
STEP_LEVELS = (0.25, 0.30, 0.50, 0.40, 0.75, 0.65, 0.92, 0.58, 0.17, 0.25, 0.67, 0.08, 0.50)
VALIDATION_LEVELS = (0.35, 0.55, 0.20, 0.45)
STEP_HOLD = (0.8, 1.5)  # s: (shortest, nominal) hold after each step
MIN_HOLD = 1.5  # s: shortest hold_zero / hold_end

# (name, kind, nominal seconds, flexible): flexible segments shrink with the duration
_LAYOUT = (
    ("hold_zero", "hold", 3.0, False),
    ("ramp_slow", "ramp", 24.0, True),
    ("ramp_fast", "ramp", 10.0, True),
    ("ramp_mid", "ramp", 8.0, True),
    ("steps", "steps", None, False),
    ("multisine_low", "multisine", 20.0, True),
    ("multisine_high", "multisine", 20.0, True),
    ("validation", "validation", None, False),
    ("hold_end", "hold", 2.0, False),
)
_VALIDATION_MULTISINE = 14.0  # s nominal (flexible)


@dataclass(frozen=True)
class Segment:
    """A named part of the plan, [start, end) s."""

    name: str
    kind: str
    start: float
    end: float


@dataclass(frozen=True)
class ExcitationPlan:
    """Setpoints ``pressure`` (Pa) held from each ``t`` (s) to the next, and the segments."""

    t: np.ndarray
    pressure: np.ndarray
    segments: tuple
    max_pressure: float
    rate: float

    @property
    def duration(self) -> float:
        return float(self.t[-1] + 1.0 / self.rate)

    @property
    def held_out(self) -> tuple[float, float]:
        """(start, end) s of the validation segment."""
        seg = self.segment("validation")
        return seg.start, seg.end

    def segment(self, name: str) -> Segment:
        for seg in self.segments:
            if seg.name == name:
                return seg
        raise KeyError(f"no segment {name!r}")


def multisine(
    t: np.ndarray, band=MULTISINE_BAND, lines: int = MULTISINE_LINES, seed: int = 0
) -> np.ndarray:
    """
    Schroeder-phased multisine with unit peak over ``t``, log-spaced lines in ``band`` Hz.

    ``seed`` rotates the line frequencies slightly so two segments differ.
    """
    rng = np.random.default_rng(seed)
    freqs = np.geomspace(band[0], band[1], lines) * (1.0 + 0.03 * rng.uniform(-1.0, 1.0, lines))
    k = np.arange(1, lines + 1)
    phases = -math.pi * k * (k - 1) / lines  # Schroeder: low crest factor
    signal = np.sin(2.0 * math.pi * freqs[:, None] * (t - t[0])[None, :] + phases[:, None]).sum(
        axis=0
    )
    # fade in/out over 0.3 s so the segment starts and ends at its offset
    fade = np.clip(np.minimum(t - t[0], t[-1] - t) / 0.3, 0.0, 1.0)
    signal = signal * fade
    peak = float(np.max(np.abs(signal))) or 1.0
    return signal / peak


def excitation_plan(
    duration: float = DEFAULT_DURATION, max_pressure: float = 6.0e5, rate: float = DEFAULT_RATE
) -> ExcitationPlan:
    """
    Return the schedule for ``duration`` s at ``rate`` Hz, never above ``max_pressure`` Pa.

    Raises
    ------
    ValueError
        For a duration below ``MIN_DURATION``, a non-positive pressure limit or rate.

    """
    if not (math.isfinite(duration) and duration >= MIN_DURATION):
        raise ValueError(f"duration must be at least {MIN_DURATION:g} s, got {duration!r}")
    if not (math.isfinite(max_pressure) and max_pressure > 0.0):
        raise ValueError(f"max_pressure must be a pressure > 0 Pa, got {max_pressure!r}")
    if not (math.isfinite(rate) and 5.0 <= rate <= 1000.0):
        raise ValueError(f"rate must be within 5..1000 Hz, got {rate!r}")
    nominal = (
        sum(s for _, _, s, _ in _LAYOUT if s is not None)
        + _VALIDATION_MULTISINE
        + STEP_HOLD[1] * (len(STEP_LEVELS) + len(VALIDATION_LEVELS) + 1)
    )
    scale = duration / nominal
    hold = min(max(STEP_HOLD[1] * scale, STEP_HOLD[0]), 3.0)
    holds = {
        name: min(max(seconds * scale, MIN_HOLD), seconds)
        for name, kind, seconds, flexible in _LAYOUT
        if kind == "hold"
    }
    fixed = sum(holds.values()) + hold * (len(STEP_LEVELS) + len(VALIDATION_LEVELS) + 1)
    flexible_nominal = sum(s for _, _, s, flex in _LAYOUT if flex) + _VALIDATION_MULTISINE
    stretch = (duration - fixed) / flexible_nominal
    if stretch <= 0.05:
        raise ValueError(f"duration {duration:g} s leaves no time for ramps and multisines")

    dt = 1.0 / rate
    pieces: list[np.ndarray] = []
    segments: list[Segment] = []
    clock = 0.0
    p_max = max_pressure

    def grid(length: float) -> np.ndarray:
        n = max(int(round(length * rate)), 1)
        return clock + dt * np.arange(n)

    def add(name: str, kind: str, values: np.ndarray) -> None:
        nonlocal clock
        start = clock
        pieces.append(np.clip(values, 0.0, p_max))
        clock += len(values) * dt
        segments.append(Segment(name, kind, start, clock))

    def triangle(t: np.ndarray, low: float, high: float) -> np.ndarray:
        phase = (t - t[0]) / (t[-1] - t[0] + dt)
        return low + (high - low) * (1.0 - np.abs(2.0 * phase - 1.0))

    def staircase(levels, length_each: float) -> np.ndarray:
        return np.concatenate(
            [np.full(max(int(round(length_each * rate)), 1), level * p_max) for level in levels]
        )

    for name, kind, seconds, flexible in _LAYOUT:
        length = seconds * stretch if flexible else holds.get(name, 0.0)
        if kind == "hold":
            add(name, kind, np.zeros(len(grid(length))))
        elif name == "ramp_mid":
            add(name, kind, triangle(grid(length), 0.2 * p_max, 0.75 * p_max))
        elif kind == "ramp":
            add(name, kind, triangle(grid(length), 0.0, p_max))
        elif kind == "steps":
            add(name, kind, staircase(STEP_LEVELS, hold))
        elif name == "multisine_low":
            t = grid(length)
            add(name, kind, 0.33 * p_max + 0.22 * p_max * multisine(t, seed=1))
        elif name == "multisine_high":
            t = grid(length)
            add(name, kind, 0.62 * p_max + 0.25 * p_max * multisine(t, seed=2))
        elif kind == "validation":
            start = clock
            levels = staircase((0.40,) + VALIDATION_LEVELS, hold)
            t = clock + dt * np.arange(
                len(levels), len(levels) + int(round(_VALIDATION_MULTISINE * stretch * rate))
            )
            values = np.concatenate([levels, 0.45 * p_max + 0.25 * p_max * multisine(t, seed=3)])
            pieces.append(np.clip(values, 0.0, p_max))
            clock += len(values) * dt
            segments.append(Segment(name, kind, start, clock))
    pressure = np.concatenate(pieces)
    return ExcitationPlan(
        t=dt * np.arange(len(pressure)),
        pressure=pressure,
        segments=tuple(segments),
        max_pressure=float(max_pressure),
        rate=float(rate),
    )
