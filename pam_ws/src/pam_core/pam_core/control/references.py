"""
Contraction references for the tracker: sine, triangle, steps, smoothed steps, CSV.

Every reference gives the desired contraction ``x`` (m), its rate ``xdot`` (m/s)
and acceleration ``xddot`` (m/s^2) analytically, for scalar or array time, so the
inverse feedforward never differentiates a sampled signal. ``amplitude`` is half
the peak-to-peak excursion and ``offset`` the mid value, both in m; ``period`` is
in s. The references are periodic (``period``) except a CSV profile that does not
end where it starts.

The triangle has rounded corners (a half-cosine velocity blend, so the
acceleration is continuous) because a sharp corner needs an infinite force; the
plain ``step`` reference is the square wave as written (rate 0, infinite at the
edges), ``smooth_steps`` replaces each edge by a minimum-jerk transition.

Feasibility (``check_feasibility``) lives in ``pam_core.control.feasibility``.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

PROFILE_KINDS = ("sine", "triangle", "step", "smooth_steps", "csv")


class ReferenceError(ValueError):
    """A reference cannot be built from the given parameters; the message says why."""


@dataclass(frozen=True)
class Reference:
    """
    Base class: a desired contraction trajectory.

    Attributes
    ----------
    period : float or None
        Repetition period in s, None for a profile that does not repeat.

    """

    period: float | None

    def sample(self, t):
        """Desired (x, xdot, xddot) at time ``t`` (s, scalar or array), SI units."""
        raise NotImplementedError

    def position(self, t):
        return self.sample(t)[0]

    def extent(self, samples: int = 2000) -> tuple[float, float]:
        """(min, max) of x over one period (or the profile's duration), m."""
        span = self.period if self.period is not None else self.duration()
        x = np.asarray(self.position(np.linspace(0.0, span, samples)))
        return float(x.min()), float(x.max())

    def duration(self) -> float:
        return float(self.period)

    def harmonics(self, count: int, samples: int = 4096):
        """
        Fourier series of one period: ``x(t) = sum_k a_k cos(w_k t + phi_k)``.

        Returns (amplitudes m, angular frequencies rad/s, phases rad) for
        k = 0..count-1 (k = 0 is the mean, phase 0). Computed from the
        sampled period by FFT, so it serves every periodic reference alike.
        """
        if self.period is None:
            raise ReferenceError("a non-periodic reference has no harmonic series")
        t = np.arange(samples) * self.period / samples
        spectrum = np.fft.rfft(np.asarray(self.position(t), dtype=float)) / samples
        k = np.arange(count)
        amplitudes = np.abs(spectrum[:count]) * np.where(k == 0, 1.0, 2.0)
        phases = np.where(k == 0, 0.0, np.angle(spectrum[:count]))
        return amplitudes, 2.0 * np.pi * k / self.period, phases


def minimum_jerk(u, duration: float):
    """
    Return the blend ``10 u^3 - 15 u^4 + 6 u^5`` and its first two time derivatives.

    0 -> 1 for u in [0, 1] (clipped outside), for a blend lasting ``duration`` s:
    rate and acceleration are zero at both ends.
    """
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    shape = u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u)
    dshape = 30.0 * u * u * (1.0 - u) ** 2 / duration
    ddshape = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / duration ** 2
    return shape, dshape, ddshape


def _check_shape(period: float, amplitude: float, offset: float) -> None:
    for name, value in (("period", period), ("amplitude", amplitude), ("offset", offset)):
        if not math.isfinite(value):
            raise ReferenceError(f"{name} must be a finite number, got {value!r}")
    if period <= 0.0:
        raise ReferenceError(f"period must be > 0 s, got {period}")
    if amplitude < 0.0:
        raise ReferenceError(f"amplitude must be >= 0 m (half peak-to-peak), got {amplitude}")


@dataclass(frozen=True)
class Sine(Reference):
    """x = offset + amplitude * sin(2 pi t / period): starts at the offset, rising."""

    amplitude: float = 0.01
    offset: float = 0.02

    def __post_init__(self):
        _check_shape(self.period, self.amplitude, self.offset)

    def sample(self, t):
        w = 2.0 * np.pi / self.period
        s, c = np.sin(w * np.asarray(t, dtype=float)), np.cos(w * np.asarray(t, dtype=float))
        a = self.amplitude
        return self.offset + a * s, a * w * c, -a * w * w * s


@dataclass(frozen=True)
class Triangle(Reference):
    """
    A triangle wave with half-cosine velocity blends of ``corner`` s at each corner.

    Starts at the offset, rising, like ``Sine``. The straight segments run at
    ``v = 2A / (T/2 - corner + 2 corner / pi)`` so the peaks stay at offset +- A.
    """

    amplitude: float = 0.01
    offset: float = 0.02
    corner_fraction: float = 0.1   # blend duration as a fraction of the period

    def __post_init__(self):
        _check_shape(self.period, self.amplitude, self.offset)
        if not 0.0 < self.corner_fraction <= 0.5:
            raise ReferenceError("corner_fraction must be in (0, 0.5], "
                                 f"got {self.corner_fraction}")

    def sample(self, t):
        period, amp = self.period, self.amplitude
        half = period / 2.0
        b = self.corner_fraction * period / 2.0          # half-width of a corner blend
        v = 2.0 * amp / (half - 2.0 * b + 4.0 * b / np.pi)
        rise = 2.0 * b * v / np.pi                       # displacement inside half a blend
        # phase measured from the minimum corner; the wave starts a quarter period later
        s = np.mod(np.asarray(t, dtype=float) + period / 4.0, period)
        descending = s > half
        s = np.where(descending, period - s, s)          # descent mirrors the ascent
        x_min = self.offset - amp
        k = np.pi / (2.0 * b)
        in_first = s < b
        in_last = s > half - b
        x = np.where(in_first, x_min + rise * (1.0 - np.cos(k * s)),
                     np.where(in_last, x_min + 2.0 * amp - rise * (1.0 - np.cos(k * (half - s))),
                              x_min + rise + v * (s - b)))
        xdot = np.where(in_first, v * np.sin(k * s),
                        np.where(in_last, v * np.sin(k * (half - s)), v))
        xddot = np.where(in_first, v * k * np.cos(k * s),
                         np.where(in_last, -v * k * np.cos(k * (half - s)), 0.0))
        xdot = np.where(descending, -xdot, xdot)
        return x, xdot, xddot


@dataclass(frozen=True)
class Steps(Reference):
    """
    Square wave between offset - A and offset + A, high for the first half period.

    With ``transition`` > 0 (s) each edge is a minimum-jerk blend
    ``10 s^3 - 15 s^4 + 6 s^5`` centred on the edge, so x, xdot and xddot are
    continuous; with 0 the edges are ideal steps (xdot = xddot = 0 everywhere
    else, and no actuator can follow the edge itself).
    """

    amplitude: float = 0.01
    offset: float = 0.02
    transition: float = 0.0

    def __post_init__(self):
        _check_shape(self.period, self.amplitude, self.offset)
        if not 0.0 <= self.transition < self.period / 2.0:
            raise ReferenceError(f"transition must be in [0, period/2) s, got {self.transition}")

    def sample(self, t):
        period, amp, tr = self.period, self.amplitude, self.transition
        t = np.asarray(t, dtype=float)
        if tr == 0.0:
            s = np.mod(t, period)
            x = self.offset + np.where(s < period / 2.0, amp, -amp)
            zero = np.zeros_like(x)
            return x, zero, zero
        # distance to the nearest edge: edges at 0 (rising) and T/2 (falling)
        s = np.mod(t + tr / 2.0, period)      # s in [0, tr) is the rising blend
        rising = s < tr
        falling = (s >= period / 2.0) & (s < period / 2.0 + tr)
        u = np.where(rising, s / tr, np.where(falling, (s - period / 2.0) / tr, 0.0))
        shape, dshape, ddshape = minimum_jerk(u, tr)
        high = (s >= tr) & (s < period / 2.0)
        level = np.where(rising, -1.0 + 2.0 * shape,
                         np.where(falling, 1.0 - 2.0 * shape, np.where(high, 1.0, -1.0)))
        sign = np.where(rising, 2.0, np.where(falling, -2.0, 0.0))
        return self.offset + amp * level, amp * sign * dshape, amp * sign * ddshape


@dataclass(frozen=True)
class CsvProfile(Reference):
    """
    A contraction profile from a CSV file of (time s, contraction m) rows.

    Interpolated by a cubic spline, so xdot and xddot are the spline's
    derivatives. If the last contraction equals the first (within 1 um) the
    profile repeats with period = its duration (periodic spline); otherwise it
    plays once and then holds its last value (``period`` is None).
    """

    times: tuple = ()
    values: tuple = ()

    def __post_init__(self):
        t, x = np.asarray(self.times, float), np.asarray(self.values, float)
        periodic = self.period is not None
        spline = CubicSpline(t - t[0], x, bc_type="periodic" if periodic else "not-a-knot")
        object.__setattr__(self, "_spline", spline)

    def duration(self) -> float:
        return float(self.times[-1] - self.times[0])

    def sample(self, t):
        t = np.asarray(t, dtype=float)
        span = self.duration()
        local = np.mod(t, span) if self.period is not None else np.clip(t, 0.0, span)
        x = self._spline(local)
        hold = (t > span) if self.period is None else np.zeros_like(t, dtype=bool)
        xdot = np.where(hold, 0.0, self._spline(local, 1))
        xddot = np.where(hold, 0.0, self._spline(local, 2))
        return x, xdot, xddot


LEAD_IN_TAIL = 1.0   # s that a blend runs on its target alone before handing over to it


def crossfade(source, target, ramp: float):
    """
    Blend ``source`` into ``target`` with the minimum-jerk weight over ``ramp`` s.

    ``x = xs + b(tau) (xt - xs)`` with ``b`` from :func:`minimum_jerk`, and its exact
    rate and acceleration: at ``tau = 0`` it is ``source`` in position, rate and
    acceleration, from ``tau = ramp`` on it is ``target``.

    Parameters
    ----------
    source, target : tuple of arrays
        (x, xdot, xddot) of the two motions at the same instants, SI units.
    ramp : float
        Blend duration, s.

    Returns
    -------
    callable
        ``tau -> (x, xdot, xddot)`` for the same instants, ``tau`` in s since the blend began.

    """
    xs, vs, as_ = source
    xt, vt, at = target
    gap, dgap, ddgap = xt - xs, vt - vs, at - as_

    def at_tau(tau):
        b, db, ddb = minimum_jerk(np.asarray(tau, dtype=float) / ramp, ramp)
        return (xs + b * gap, vs + db * gap + b * dgap,
                as_ + ddb * gap + 2.0 * db * dgap + b * ddgap)
    return at_tau


@dataclass(frozen=True)
class LeadIn(Reference):
    """
    A reference blended in from where the muscle is, for a soft (re)start.

    On its own time axis (``tau = 0`` at the restart, which is time ``start``
    of ``base``): ``x = x0 + b(tau) (r(start + tau) - x0)`` with the
    minimum-jerk blend ``b`` over ``ramp`` s (:func:`crossfade` from rest at
    ``start_x``), then ``base`` itself. Without it the first sample meets a
    reference already mid-way and the feedforward's full pressure at a muscle
    at rest: the arm overshoots. Not periodic; it lasts ``ramp`` plus
    ``LEAD_IN_TAIL`` s.
    """

    base: Reference = None
    start: float = 0.0
    start_x: float = 0.0
    ramp: float = 1.0

    def __post_init__(self):
        if self.base is None:
            raise ReferenceError("a lead-in needs the reference it leads into")
        for name in ("start", "start_x", "ramp"):
            if not math.isfinite(getattr(self, name)):
                raise ReferenceError(f"lead-in {name} must be finite, got {getattr(self, name)!r}")
        if self.ramp <= 0.0:
            raise ReferenceError(f"lead-in ramp must be > 0 s, got {self.ramp}")

    def duration(self) -> float:
        return self.ramp + LEAD_IN_TAIL

    def sample(self, t):
        tau = np.asarray(t, dtype=float)
        rest = np.full_like(tau, self.start_x), np.zeros_like(tau), np.zeros_like(tau)
        return crossfade(rest, self.base.sample(self.start + tau), self.ramp)(tau)


@dataclass(frozen=True)
class Hold(Reference):
    """A constant contraction ``position`` (m), at rest: what ``reference: hold`` holds."""

    position: float = 0.0

    def __post_init__(self):
        if not math.isfinite(self.position):
            raise ReferenceError(f"hold position must be finite, got {self.position!r}")

    def duration(self) -> float:
        return 0.0

    def extent(self, samples: int = 2) -> tuple[float, float]:
        return self.position, self.position

    def sample(self, t):
        t = np.asarray(t, dtype=float)
        return np.full_like(t, self.position), np.zeros_like(t), np.zeros_like(t)


@dataclass(frozen=True, eq=False)
class Tabulated(Reference):
    """
    A motion given by (x, xdot, xddot) on a uniform grid from t = 0, held at rest after it.

    Between grid points x and xdot are cubic Hermite (from the tabulated rate and
    acceleration), xddot linear, so a 1 ms grid reproduces a smooth motion to well
    below a micrometre. After the last point it holds the last position (the motion
    is expected to end at rest).

    Attributes
    ----------
    step : float
        Grid spacing, s.
    x, xdot, xddot : tuple of float
        Values at ``k * step``, SI units.

    """

    step: float = 1e-3
    x: tuple = ()
    xdot: tuple = ()
    xddot: tuple = ()

    def __post_init__(self):
        if not (len(self.x) == len(self.xdot) == len(self.xddot) >= 2):
            raise ReferenceError("a tabulated motion needs >= 2 points of x, xdot and xddot")
        if not (math.isfinite(self.step) and self.step > 0.0):
            raise ReferenceError(f"tabulated step must be > 0 s, got {self.step!r}")
        arrays = tuple(np.asarray(v, dtype=float) for v in (self.x, self.xdot, self.xddot))
        if not all(np.all(np.isfinite(a)) for a in arrays):
            raise ReferenceError("a tabulated motion must be finite everywhere")
        object.__setattr__(self, "_arrays", arrays)

    @classmethod
    def of(cls, step: float, x, xdot, xddot) -> "Tabulated":
        """Tabulate arrays (any sequence) on a grid of ``step`` s."""
        return cls(period=None, step=float(step), x=tuple(np.asarray(x, float).tolist()),
                   xdot=tuple(np.asarray(xdot, float).tolist()),
                   xddot=tuple(np.asarray(xddot, float).tolist()))

    def duration(self) -> float:
        return self.step * (len(self.x) - 1)

    def sample(self, t):
        if isinstance(t, float):
            return self._scalar(t)
        t = np.asarray(t, dtype=float)
        x, v, a = self._arrays
        n = len(x) - 1
        position = np.clip(t / self.step, 0.0, float(n))
        i = np.minimum(position.astype(int), n - 1)
        u = position - i
        h = self.step
        x_out = _hermite(u, x[i], x[i + 1], h * v[i], h * v[i + 1])
        v_out = _hermite(u, v[i], v[i + 1], h * a[i], h * a[i + 1])
        a_out = a[i] + u * (a[i + 1] - a[i])
        after = t > self.duration()
        return (np.where(after, x[-1], x_out), np.where(after, 0.0, v_out),
                np.where(after, 0.0, a_out))

    def _scalar(self, t: float):
        x, v, a = self.x, self.xdot, self.xddot
        n = len(x) - 1
        if t >= n * self.step:
            return x[-1], 0.0, 0.0
        position = max(t / self.step, 0.0)
        i = int(position)
        u, h = position - i, self.step
        return (_hermite(u, x[i], x[i + 1], h * v[i], h * v[i + 1]),
                _hermite(u, v[i], v[i + 1], h * a[i], h * a[i + 1]), a[i] + u * (a[i + 1] - a[i]))


def _hermite(u, p0, p1, m0, m1):
    """Cubic Hermite between p0 and p1 with end slopes m0, m1 (per unit u), at u in [0, 1]."""
    u2 = u * u
    u3 = u2 * u
    return ((2.0 * u3 - 3.0 * u2 + 1.0) * p0 + (u3 - 2.0 * u2 + u) * m0
            + (-2.0 * u3 + 3.0 * u2) * p1 + (u3 - u2) * m1)


MAX_CSV_BYTES = 16 * 1024 * 1024   # a profile is a few thousand rows; more is not one
# s: the longest period or profile; a reference is tabulated when it is set (2 s of work at
# 60 s, 8 s at 300 s, on the tracker's executor), and slower motions are a series of holds
MAX_DURATION = 60.0


def _csv_rows(path: Path, handle) -> tuple[list, list]:
    """Return the (times s, contractions m) of an open CSV; errors name the line, not its text."""
    times, values = [], []
    for line_no, row in enumerate(csv.reader(handle), start=1):
        if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
            continue
        if len(row) < 2:
            raise ReferenceError(f"{path}:{line_no}: need two columns (time s, contraction m), "
                                 f"got {len(row)}")
        try:
            t, x = float(row[0]), float(row[1])
        except ValueError:
            if not times and line_no == 1:
                continue  # header
            raise ReferenceError(f"{path}:{line_no}: the first two columns are not "
                                 "numbers") from None
        if not (math.isfinite(t) and math.isfinite(x)):
            raise ReferenceError(f"{path}:{line_no}: a value is not finite")
        if times and t <= times[-1]:
            raise ReferenceError(f"{path}:{line_no}: the time does not increase from the "
                                 "previous row's")
        times.append(t)
        values.append(x)
    return times, values


def load_csv_profile(path) -> CsvProfile:
    """
    Read a (time s, contraction m) CSV into a ``CsvProfile``.

    A first row that does not parse as numbers is taken as a header. Raises
    ReferenceError naming the file and line for a missing or unreadable file, one
    over ``MAX_CSV_BYTES``, a bad number, fewer than 4 rows, times that do not
    strictly increase, or a profile longer than ``MAX_DURATION``. The messages never
    quote the file's content: a client that sets ``csv_file`` reads them, and the file
    may be any the node can read.
    """
    path = Path(path)
    if not path.is_file():
        raise ReferenceError(f"csv_file {str(path)!r} does not exist")
    try:
        if path.stat().st_size > MAX_CSV_BYTES:
            raise ReferenceError(f"csv_file {str(path)!r} is over {MAX_CSV_BYTES} bytes")
        with path.open(newline="", encoding="utf-8") as handle:
            times, values = _csv_rows(path, handle)
    except OSError as exc:
        raise ReferenceError(f"csv_file {str(path)!r} cannot be read: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise ReferenceError(f"csv_file {str(path)!r} is not UTF-8 text") from None
    except csv.Error:
        raise ReferenceError(f"csv_file {str(path)!r} is not CSV") from None
    if times and times[-1] - times[0] > MAX_DURATION:
        raise ReferenceError(f"{path}: the profile lasts over {MAX_DURATION:g} s")
    if len(times) < 4:
        raise ReferenceError(f"{path}: need at least 4 (time, contraction) rows, got {len(times)}")
    periodic = abs(values[-1] - values[0]) <= 1e-6
    return CsvProfile(period=(times[-1] - times[0]) if periodic else None,
                      times=tuple(times), values=tuple(values))


def make_reference(kind: str = "sine", period: float = 1.0, amplitude: float = 0.01,
                   offset: float = 0.02, csv_file: str = "",
                   transition: float | None = None) -> Reference:
    """
    Build a reference from the tracker's parameters.

    Parameters
    ----------
    kind : {'sine', 'triangle', 'step', 'smooth_steps', 'csv'}
        The shape.
    period, amplitude, offset : float
        s, m (half peak-to-peak), m. Ignored for 'csv' (the file gives the values).
    csv_file : str
        Path of the profile for 'csv'.
    transition : float, optional
        Edge duration of 'smooth_steps' in s (default: a tenth of the period).

    """
    if kind == "sine":
        return Sine(period=period, amplitude=amplitude, offset=offset)
    if kind == "triangle":
        return Triangle(period=period, amplitude=amplitude, offset=offset)
    if kind == "step":
        return Steps(period=period, amplitude=amplitude, offset=offset, transition=0.0)
    if kind == "smooth_steps":
        return Steps(period=period, amplitude=amplitude, offset=offset,
                     transition=period / 10.0 if transition is None else transition)
    if kind == "csv":
        if not csv_file:
            raise ReferenceError("reference 'csv' needs the csv_file parameter")
        return load_csv_profile(csv_file)
    raise ReferenceError(f"unknown reference {kind!r}; use one of {', '.join(PROFILE_KINDS)}")
