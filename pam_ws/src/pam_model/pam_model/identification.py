"""
Fit the rig model to a recorded run: a parameter set, its uncertainty, what data cannot tell.

Input: one or more ``Recording`` objects (the commanded pressure setpoints and the
measured contraction, as ``pam identify fit`` reads them from ``/muscle/pressure_setpoint``
and ``/joint_states``; any run works, the excitation of ``pam_model.excitation`` is
designed for it). Output: ``IdentificationResult`` with a validated ``RigParams``
in the layout ``params.load_params`` reads, and per fitted quantity its value, a
95 % confidence interval and whether the data identify it.

What is fitted (every one, whatever the rig; none is assumed to be the one that differs):

==========================  =========================================================
``free_contraction_*``      x_free(P) at 1/3, 2/3 and 3/3 of max_pressure (the static map's
                            unloaded contraction; ``muscle.free_contraction_cm``: the default map
                            times a correction polynomial through the knots' factors)
``compliance_*``            s(P) at 1/2 and 2/2 of max_pressure (``muscle.compliance_cm_per_N``,
                            the same way)
``hysteresis_gain``         scale of Lilly's inflation/deflation stiffness difference about its
                            mean (``muscle.stiffness_inflation``/``_deflation``; 1 = Lilly,
                            negative = the other orientation)
``force_gain``              ``muscle.force_gain``
``damping_gain``            ``muscle.damping_gain`` (Lilly's B)
``joint_damping``           ``arm.joint_damping``
``gravity_moment``          g m_f d_c, N m (``arm.forearm_mass`` and ``com_distance``)
``forearm_inertia``         ``arm.forearm_inertia``
``time_constant``           ``regulator.time_constant``
``slew_rate``               ``regulator.slew_rate``
``dead_time``               setpoint receipt -> valve, s (not a field of the set: the tracker's
                            ``latency`` is where it goes)
``sensor_zero``             measured minus true contraction, m (written into
                            ``hall.coefficients[0]``, so a driver with the fitted set reads true)
==========================  =========================================================

Not fitted (measured with a ruler or a calibration, and confounded with the above):
geometry, the valve chain, the Hall gain, the braid's stretch compliance, Lilly's mean
stiffness and the blend width.

Method: output error. The training part of each recording is cut into windows of
``window`` s; each window is simulated from the state measured ``burn_in`` s before it
(contraction and its slope; the regulator's pressure from the command), so an error
made early does not run through the whole record, and the measured contraction is
predicted as ``x_sim + sensor_zero + adc_bias`` (the ADC floors, see ``adc_bias``).
All windows, and the finite-difference perturbations of every parameter, are
integrated at once, vectorised over lanes (``_LaneModel``: ``ArmModel``'s own
equations with array parameters, RK4 at ``step`` s). ``scipy.optimize.least_squares``
(trust-region reflective, bounds) minimises the residuals in normalised
coordinates ``q = (theta - default) / reference``.

Identifiability: a knot whose pressure neighbourhood the run never holds is not
fitted; the map there keeps the default's shape, scaled through the knots that are
(pinning it to the default's value would bend the map inside the data and push the
error into other parameters). Then, at the optimum the covariance is ``s^2 (J^T J)^-1``
in q (s^2 the residual variance, inflated by the residuals' integrated autocorrelation time). While
the least determined direction (smallest singular value of J) has a 95 % half-width
above ``threshold`` (0.25: a quarter of the parameter's reference magnitude), the
lowest-priority parameter taking part in it is fixed at its default and reported
not identifiable; then the rest is re-fitted. Priorities keep what a user most needs
(the static map's free contraction, the sensor zero, the regulator) over what one
load cannot separate from it (compliance vs free contraction, force gain vs the
forearm's weight: with one payload, scaling the muscle force and the forearm's mass,
inertia and damping together changes nothing measurable).

Errors: ``training_rms``, the windows' residual RMS; ``held_out_rms``, the fitted set
simulated with ``pam_model.simulate`` over the held-out part (from rest ``settle`` s
before it) against the measured contraction; both also for the default set, and a
noise floor estimated from the quasi-static samples (second differences).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
import weakref
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from pam_model import muscle as muscle_law
from pam_model.dynamics import ArmModel
from pam_model.muscle import ARRAY_MATH, BAR, CM
from pam_model.params import ParamsError, RigParams
from pam_model.sensor import HallSensor
from pam_model.simulate import simulate

WINDOW = 2.0  # s of residuals per window
BURN_IN = 0.5  # s simulated before each window, residuals not used (~3 arm time constants)
STEP = 5.0e-3  # s, RK4 step of the windowed fit (fastest mode ~95 rad/s: h omega = 0.5)
# 95 % half-width, in units of the reference magnitude, above which a quantity is not identifiable
THRESHOLD = 0.25
HELD_OUT_SETTLE = 2.0  # s simulated from rest before the held-out part
DEFAULT_HELD_OUT = (
    0.2  # fraction of a recording held out at its end when it names no held-out part
)
MIN_SAMPLES = 200
# s later than usual: a sample whose source was starved (without the applied command, the
# setpoints' timing around it is unsure)
LATE = 0.05
LATE_RECOVERY = 0.5  # s after an unsure stretch left out of the fit and of the held-out error
# s: the valve may take a setpoint this much before or after its receipt (on the samples' clock)
# and still count as applied on time
TIMING_TOLERANCE = 3.0e-3
# Pa s: the applied command's unknown timing inside an observation interval may move this much
# pressure-time (a 3 bar step known to +-5 ms moves 1500) before the stretch is left out; 40 Pa s
# through a 50-65 ms regulator is ~0.6 kPa, ~3 um of contraction
UNSURE_IMPULSE = 150.0
SOFTPLUS_REACH = 40.0  # widths above which softplus(z) - z is exp(-40) of the width: nothing
SEARCH_BACK = 256  # setpoints searched back for the one an observation shows
FREE_KNOTS = 3  # x_free fitted at 1/3, 2/3, 3/3 of max_pressure
COMPLIANCE_KNOTS = 2  # s fitted at 1/2, 2/2 of max_pressure
QUASI_STATIC_WINDOW = 0.6  # s: a sample is quasi-static if the command moved <= ...
QUASI_STATIC_RANGE = 0.6 * BAR  # ... this much over the window before it


class RecordingError(ValueError):
    """A recording the fit cannot use (the message says why)."""


@dataclass(frozen=True)
class Recording:
    """
    One recorded run as arrays, times in s on the samples' clock from a common origin.

    Parameters
    ----------
    command_t, command : array (n_c,)
        Times (s) from which each pressure setpoint (Pa) was in force (their receipt).
    t, contraction : array (n,)
        Sample times (s) and measured contraction (m, ``/joint_states`` joint ``muscle``).
    payload : float
        Tip payload during the run, kg (a known mass: with several, the force scale is
        identifiable).
    held_out : (float, float) or None
        [start, end) s kept out of the fit; None: the last ``DEFAULT_HELD_OUT`` of the run.
    segments : tuple of (name, kind, start, end)
        Named parts (from the excitation plan), for plots.
    name : str
        What the recording is called in messages.
    late : array (n,) of bool or None
        Per sample: its source published it ``LATE`` s later than usual (a starved source).
    applied_t, applied_current : array (n_a,) or None
        The valve current actually commanded (A, ``valve/current_command``) and when (s):
        the fit takes the command from it where the setpoints' timing disagrees
        (``applied_timeline``); None: the setpoints alone.

    """

    command_t: np.ndarray
    command: np.ndarray
    t: np.ndarray
    contraction: np.ndarray
    payload: float = 0.0
    held_out: tuple | None = None
    segments: tuple = ()
    name: str = "run"
    late: np.ndarray | None = None
    applied_t: np.ndarray | None = None
    applied_current: np.ndarray | None = None

    def checked(self) -> "Recording":
        """Return this recording sorted and validated; RecordingError with the reason otherwise."""
        ct, cu = np.asarray(self.command_t, float), np.asarray(self.command, float)
        t, x = np.asarray(self.t, float), np.asarray(self.contraction, float)
        if ct.ndim != 1 or ct.shape != cu.shape or len(ct) == 0:
            raise RecordingError(f"{self.name}: no pressure setpoints")
        if t.ndim != 1 or t.shape != x.shape or len(t) < MIN_SAMPLES:
            raise RecordingError(
                f"{self.name}: {len(t)} contraction samples, need at least {MIN_SAMPLES}"
            )
        good = np.isfinite(ct) & np.isfinite(cu) & (cu >= 0.0)
        ct, cu = ct[good], cu[good]
        late = np.zeros(len(t), bool) if self.late is None else np.asarray(self.late, bool)
        if late.shape != t.shape:
            raise RecordingError(f"{self.name}: one late flag per contraction sample needed")
        keep = np.isfinite(t) & np.isfinite(x)
        t, x, late = t[keep], x[keep], late[keep]
        order = np.argsort(t, kind="stable")
        t, x, late = t[order], x[order], late[order]
        unique = np.concatenate([[True], np.diff(t) > 0.0])
        t, x, late = t[unique], x[unique], late[unique]
        order = np.argsort(ct, kind="stable")
        ct, cu = ct[order], cu[order]
        if len(ct) == 0 or len(t) < MIN_SAMPLES:
            raise RecordingError(
                f"{self.name}: too few valid samples ({len(t)} contraction, {len(ct)} setpoints)"
            )
        if t[-1] - t[0] < 10.0:
            raise RecordingError(
                f"{self.name}: the contraction spans {t[-1] - t[0]:.1f} s, need at least 10 s"
            )
        if not (math.isfinite(self.payload) and self.payload >= 0.0):
            raise RecordingError(
                f"{self.name}: payload must be a mass >= 0 kg, got {self.payload!r}"
            )
        at, ai = self.applied_t, self.applied_current
        if at is not None or ai is not None:
            at, ai = np.asarray(at, float), np.asarray(ai, float)
            if at.ndim != 1 or at.shape != ai.shape:
                raise RecordingError(f"{self.name}: one applied current per applied time needed")
            keep = np.isfinite(at) & np.isfinite(ai)
            at, ai = at[keep], ai[keep]
            order = np.argsort(at, kind="stable")
            at, ai = at[order], ai[order]
            if len(at) == 0:
                at = ai = None
        held = self.held_out
        if held is None:
            held = (t[-1] - DEFAULT_HELD_OUT * (t[-1] - t[0]), t[-1] + 1e-9)
        held = (float(held[0]), float(held[1]))
        if not held[0] < held[1]:
            raise RecordingError(f"{self.name}: held-out part {held} is empty")
        return dataclasses.replace(
            self, command_t=ct, command=cu, t=t, contraction=x, held_out=held, late=late,
            applied_t=at, applied_current=ai,
        )


def late_samples(sample_sent, sample_stamp, tolerance=LATE) -> np.ndarray:
    """Return True for samples sent ``tolerance`` (s) later after their stamp than usual."""
    lag = np.asarray(sample_sent) - np.asarray(sample_stamp)
    return lag - np.median(lag) > tolerance if len(lag) else np.zeros(0, bool)


def on_sample_clock(times, sample_sent, sample_stamp) -> np.ndarray:
    """
    Return wall-clock ``times`` moved onto the samples' clock (float arrays, one unit).

    ``sample_sent`` is when each sample left its source (the publish time, on the
    source's wall clock) and ``sample_stamp`` the state it carries (for the sim,
    simulated time). A setpoint taken at wall time w acts on the state the source
    was in at w: between two samples sent around w, interpolated. When the source
    keeps up, sent minus stamp is a steady fraction of a ms and nothing moves; when it
    stalls and catches up (a starved sim running its ticks late), everything it took
    during the stall lands on the states it then computed. Outside the samples' span
    the nearest lag holds.
    """
    times = np.asarray(times, float)
    sent, stamp = np.asarray(sample_sent, float), np.asarray(sample_stamp, float)
    if len(sent) == 0:
        return times
    order = np.argsort(sent, kind="stable")
    sent, stamp = sent[order], stamp[order]
    out = np.interp(times, sent, stamp)
    before, after = times < sent[0], times > sent[-1]
    out[before] = times[before] - sent[0] + stamp[0]
    out[after] = times[after] - sent[-1] + stamp[-1]
    return out


@dataclass
class Timeline:
    """
    The command the valve applied, as a zero-order hold, and where its timing is unsure.

    Parameters
    ----------
    t, pressure : array (n,)
        s, Pa: each value is in force from its time to the next.
    unsure : array (k, 2)
        [start, end] s of stretches whose timing the data do not pin down (each moves more
        than ``UNSURE_IMPULSE`` of pressure-time), to leave out with ``LATE_RECOVERY`` after.
    off_timing : int
        Observations of the applied command that contradict the setpoints' timing.
    observations : int
        Observations of the applied command (0: the setpoints alone).

    """

    t: np.ndarray
    pressure: np.ndarray
    unsure: np.ndarray
    off_timing: int = 0
    observations: int = 0

    def disturbed(self, times: np.ndarray, after: float = LATE_RECOVERY) -> np.ndarray:
        """Return True for ``times`` (s) inside an unsure stretch or ``after`` s after one."""
        return _in_spans(np.asarray(times, float), self.unsure, after)

    def overlaps(self, start: float, end: float, after: float = LATE_RECOVERY) -> bool:
        """Return True when [start, end) s meets an unsure stretch or the ``after`` s past it."""
        u = self.unsure
        return bool(np.any((u[:, 0] < end) & (u[:, 1] + after >= start))) if len(u) else False


def _in_spans(times: np.ndarray, spans: np.ndarray, after: float) -> np.ndarray:
    if len(spans) == 0:
        return np.zeros(len(times), bool)
    starts = spans[:, 0]
    reach = np.maximum.accumulate(spans[:, 1] + after)  # spans sorted by start
    i = np.searchsorted(starts, times, side="right") - 1
    return (i >= 0) & (times <= reach[np.maximum(i, 0)])


def applied_timeline(
    setpoint_t, setpoint_u, applied_t, applied_u, tolerance=TIMING_TOLERANCE,
    unsure_impulse=UNSURE_IMPULSE, initial=0.0,
) -> Timeline:
    """
    Return the command the valve applied, from the setpoints and what it reported applying.

    Parameters
    ----------
    setpoint_t, setpoint_u : array (n,)
        s (sorted), Pa: the setpoints as the valve quantises them, from their receipt.
    applied_t, applied_u : array (m,)
        s (sorted), Pa: observations of the command in force (``valve/current_command``
        through the valve chain): the sim's at its state rate, the driver's at each write.
    tolerance : float
        s a setpoint may act before or after its receipt and still be on time.
    unsure_impulse : float
        Pa s: an off-timing change whose pressure-time is unknown by more is unsure.
    initial : float
        Pa in force before the first setpoint.

    Returns
    -------
    Timeline
        The setpoints at their own times wherever the observations agree with them (the
        fine timing); in an interval between two observations that contradicts them (a
        setpoint applied late by a starved consumer, or early against a late receipt),
        the observations: the change in the middle of a periodic observation interval
        (uncertain by half of it), at the observation of an event stream's (the driver
        reports at each write).

    """
    st, su = np.asarray(setpoint_t, float), np.asarray(setpoint_u, float)
    at, au = np.asarray(applied_t, float), np.asarray(applied_u, float)
    n = len(st)
    if len(at) == 0:
        return Timeline(st, su, np.empty((0, 2)))
    late_due = np.searchsorted(st, at - tolerance, side="right") - 1  # due by then
    reachable = np.searchsorted(st, at + tolerance, side="right") - 1  # could be in force
    # changes[i]: the next index after i whose value differs from su[i] (n if none)
    differs = np.concatenate([np.nonzero(su[1:] != su[:-1])[0] + 1, [n]])
    changes = differs[np.searchsorted(differs, np.arange(n), side="right")]
    events_t: list = []
    events_u: list = []
    unsure = []
    off = 0
    matched = -1  # last setpoint index known in force
    prev_t, prev_u, prev_ok = -math.inf, float(initial), True
    for j in range(len(at)):
        tj, uj = float(at[j]), float(au[j])
        found = -1
        lowest = max(matched, int(reachable[j]) - SEARCH_BACK, 0)
        for i in range(int(reachable[j]), lowest - 1, -1):
            if su[i] == uj:
                found = i
                break
        if found < 0:
            ok = matched < 0 and uj == initial  # before the first setpoint: the initial command
        else:
            # a later setpoint with another value was due by now and is not in force: late
            ok = not (late_due[j] > found and changes[found] <= late_due[j])
        off += not ok
        if ok and prev_ok:  # both ends of the interval agree with the setpoints: their timing
            for i in range(matched + 1, found + 1):
                events_t.append(min(max(st[i], prev_t), tj))
                events_u.append(su[i])
        elif uj != prev_u:  # the change happened somewhere in (prev_t, tj]: the middle
            width = tj - prev_t if math.isfinite(prev_t) else 0.0
            if abs(uj - prev_u) * 0.5 * width > unsure_impulse:
                unsure.append((prev_t, tj))
            events_t.append(tj - 0.5 * width)
            events_u.append(uj)
        matched = max(matched, found)
        prev_t, prev_u, prev_ok = tj, uj, ok
    for i in range(matched + 1, n):
        events_t.append(max(st[i], prev_t))
        events_u.append(su[i])
    if not events_t:
        events_t, events_u = [st[0]], [su[0]]
    return Timeline(
        np.asarray(events_t, float), np.asarray(events_u, float),
        np.asarray(unsure, float).reshape(-1, 2), off, len(at),
    )


@dataclass(frozen=True)
class _Quantity:
    """One fitted quantity: SI value, how it is shown, its priority and bounds."""

    name: str
    unit: str
    display: float  # SI * display = shown value
    priority: int  # lowest is fixed first when the data cannot separate it
    floor: float  # smallest reference magnitude, SI
    lower: float
    upper: float
    simulated: bool = True  # False: enters the prediction after the simulation (sensor zero)
    description: str = ""
    absolute: bool = False  # reference magnitude = floor, not the default's size


@dataclass(frozen=True)
class Estimate:
    """The fit's answer for one quantity (SI; ``unit``/``display`` say how to show it)."""

    name: str
    unit: str
    display: float
    default: float
    value: float
    ci: float  # 95 % half-width, SI (inf when undetermined)
    identifiable: bool
    reason: str = ""
    at_bound: bool = False
    description: str = ""


@dataclass
class IdentificationResult:
    """What ``fit`` found; ``params`` is the set to write (validated)."""

    params: RigParams
    base: RigParams
    estimates: list
    training_rms: float  # m, windows' residual RMS, fitted set
    training_rms_default: float  # m, the same for the default set
    held_out_rms: float  # m, free-run simulation vs measured over the held-out parts
    held_out_rms_default: float
    noise_floor: float  # m, measurement noise estimated from quasi-static samples
    samples: int
    held_out_samples: int
    windows: int
    evaluations: int
    seconds: float
    residual_correlation_time: float  # samples; the CI inflation factor
    correlations: dict = field(default_factory=dict)  # (name, name) -> correlation, |r| >= 0.9
    notes: list = field(default_factory=list)

    def estimate(self, name: str) -> Estimate:
        for e in self.estimates:
            if e.name == name:
                return e
        raise KeyError(name)

    @property
    def dead_time(self) -> float:
        return self.estimate("dead_time").value

    @property
    def sensor_zero(self) -> float:
        return self.estimate("sensor_zero").value


# --- the parameter space ------------------------------------------------------


def _knots(max_pressure: float, count: int) -> np.ndarray:
    """Knot pressures in bar: count evenly spaced up to max_pressure (e.g. 2, 4, 6 bar)."""
    return max_pressure / BAR * np.arange(1, count + 1) / count


class _Space:
    """Maps normalised coordinates q <-> quantities theta (SI) <-> a RigParams."""

    def __init__(self, base: RigParams):
        self.base = base
        m, arm, reg = base.muscle, base.arm, base.regulator
        p_max = base.valve.max_pressure
        self.free_knots = _knots(p_max, FREE_KNOTS)
        self.comp_knots = _knots(p_max, COMPLIANCE_KNOTS)
        k_i, k_d = _padded(m.stiffness_inflation, m.stiffness_deflation)
        self._k_mean, self._k_half = 0.5 * (k_i + k_d), 0.5 * (k_d - k_i)
        free = [_poly(m.free_contraction_cm, p) * CM for p in self.free_knots]
        comp = [_poly(m.compliance_cm_per_N, p) * CM for p in self.comp_knots]
        g = arm.gravity
        q: list[tuple[_Quantity, float]] = []
        for p_bar, value in zip(self.free_knots, free):
            # reference 1 mm, not the value: known to +-0.25 mm is known, +-2 mm is not
            q.append(
                (
                    _Quantity(
                        f"free_contraction_{p_bar:g}bar",
                        "mm",
                        1e3,
                        10,
                        1e-3,
                        0.0,
                        0.1,
                        description=f"unloaded contraction at {p_bar:g} bar",
                        absolute=True,
                    ),
                    value,
                )
            )
        for p_bar, value in zip(self.comp_knots, comp):
            q.append(
                (
                    _Quantity(
                        f"compliance_{p_bar:g}bar",
                        "mm/N",
                        1e3,
                        1,
                        1e-5,
                        0.0,
                        2e-3,
                        description=f"pressure-dependent compliance s(P) at {p_bar:g} bar",
                    ),
                    value,
                )
            )
        # the pressure neighbourhood (Pa) a run must hold to tell each knot
        self.coverage = {}
        for prefix, knots in (
            ("free_contraction", self.free_knots),
            ("compliance", self.comp_knots),
        ):
            spacing = knots[0]
            for p_bar in knots:
                self.coverage[f"{prefix}_{p_bar:g}bar"] = (
                    (p_bar - 0.5 * spacing) * BAR,
                    min(p_bar + 0.5 * spacing, p_max / BAR) * BAR,
                )
        q += [
            (
                _Quantity(
                    "hysteresis_gain",
                    "",
                    1.0,
                    4,
                    1.0,
                    -30.0,
                    30.0,
                    description="scale of the inflation/deflation stiffness difference",
                ),
                1.0,
            ),
            (
                _Quantity(
                    "force_gain", "", 1.0, 3, 0.1, 0.2, 5.0, description="muscle force gain"
                ),
                m.force_gain,
            ),
            (
                _Quantity(
                    "damping_gain",
                    "",
                    1.0,
                    2,
                    0.5,
                    0.0,
                    30.0,
                    description="scale of Lilly's muscle damping",
                ),
                m.damping_gain,
            ),
            (
                _Quantity(
                    "joint_damping",
                    "N m s/rad",
                    1.0,
                    6,
                    0.02,
                    0.0,
                    3.0,
                    description="elbow damping",
                ),
                arm.joint_damping,
            ),
            (
                _Quantity(
                    "gravity_moment",
                    "N m",
                    1.0,
                    5,
                    0.01,
                    1e-3,
                    50.0,
                    description="forearm's gravity moment g m d_c (without payload)",
                ),
                g * arm.forearm_mass * arm.com_distance,
            ),
            (
                _Quantity(
                    "forearm_inertia",
                    "kg m^2",
                    1.0,
                    6,
                    1e-3,
                    1e-5,
                    5.0,
                    description="forearm's inertia about the elbow (without payload)",
                ),
                arm.forearm_inertia,
            ),
            (
                _Quantity(
                    "time_constant", "ms", 1e3, 8, 5e-3, 2e-3, 1.0, description="regulator lag"
                ),
                reg.time_constant,
            ),
            (
                _Quantity(
                    "slew_rate",
                    "bar/s",
                    1.0 / BAR,
                    7,
                    1e5,
                    1e5,
                    5e7,
                    description="regulator slew limit",
                ),
                reg.slew_rate,
            ),
            # negative: the samples' stamps run late against the setpoints' receipt times
            (
                _Quantity(
                    "dead_time",
                    "ms",
                    1e3,
                    7,
                    0.01,
                    -0.02,
                    0.2,
                    description="setpoint receipt to valve (tracker: latency)",
                ),
                0.0,
            ),
            (
                _Quantity(
                    "sensor_zero",
                    "mm",
                    1e3,
                    9,
                    1e-3,
                    -0.02,
                    0.02,
                    simulated=False,
                    description="measured minus true contraction",
                ),
                0.0,
            ),
        ]
        self.quantities = [item[0] for item in q]
        self.names = [item.name for item in self.quantities]
        self.default = np.array([item[1] for item in q], dtype=float)
        self.reference = np.array(
            [
                item.floor if item.absolute else max(abs(v), item.floor)
                for item, v in zip(self.quantities, self.default)
            ]
        )
        lower = np.array([item.lower for item in self.quantities])
        upper = np.array([item.upper for item in self.quantities])
        # bounds never exclude the default (a base set may sit outside the usual ranges)
        self.q_lower = (np.minimum(lower, self.default) - self.default) / self.reference
        self.q_upper = (np.maximum(upper, self.default) - self.default) / self.reference
        self.index = {name: i for i, name in enumerate(self.names)}
        self.simulated = np.array([item.simulated for item in self.quantities])
        self.set_covered(self.coverage)

    def theta(self, q: np.ndarray) -> np.ndarray:
        """Quantities (SI) for normalised coordinates; q (..., n)."""
        return self.default + q * self.reference

    def set_covered(self, names) -> None:
        """Knots the data tell; the others keep the default map's shape (``map_coefficients``)."""
        self.covered = set(names)

    def map_coefficients(self, theta, prefix: str) -> tuple:
        """
        Polynomial coefficients (cm or cm/N, bar powers) of x_free or s for theta (..., n).

        The fitted map is the default one times a correction g(P), a polynomial through
        the correction factors value/default at the covered knots (one knot: a constant
        factor; none: the default map). Knots the run does not reach thus keep the
        default map's shape instead of pinning it to the default's value there.
        """
        m = self.base.muscle
        default = m.free_contraction_cm if prefix == "free_contraction" else m.compliance_cm_per_N
        knots = self.free_knots if prefix == "free_contraction" else self.comp_knots
        names = [f"{prefix}_{p:g}bar" for p in knots]
        used = [(p, self.index[n]) for p, n in zip(knots, names) if n in self.covered]
        if not used:
            return tuple(float(c) for c in default)
        pressures = np.array([p for p, _ in used])
        factors = np.stack(
            [theta[..., j] / max(_poly(default, p) * CM, 1e-12) for p, j in used], axis=-1
        )
        vandermonde = np.array([[p**k for k in range(len(used))] for p in pressures])
        g = factors @ np.linalg.inv(vandermonde).T  # (..., degree + 1), lowest power first
        out = [0.0] * (len(default) + len(used) - 1)
        for i, d in enumerate(default):
            for k in range(len(used)):
                out[i + k] = out[i + k] + float(d) * g[..., k]
        return tuple(out)

    def free_coefficients(self, theta) -> tuple:
        return self.map_coefficients(theta, "free_contraction")

    def compliance_coefficients(self, theta) -> tuple:
        return self.map_coefficients(theta, "compliance")

    def knot_value(self, theta, name: str) -> float:
        """x_free or s (SI) of the fitted map at a knot (also one with the default's shape)."""
        prefix, p_bar = name.rsplit("_", 1)
        coefficients = self.map_coefficients(theta, prefix)
        return float(_poly(coefficients, float(p_bar[:-3])) * CM)

    def stiffness(self, h) -> tuple[tuple, tuple]:
        """(stiffness_inflation, stiffness_deflation) for hysteresis gain h."""
        h = np.asarray(h)
        inflation = tuple(k - h * d for k, d in zip(self._k_mean, self._k_half))
        deflation = tuple(k + h * d for k, d in zip(self._k_mean, self._k_half))
        return inflation, deflation

    def value(self, theta, name):
        return theta[..., self.index[name]]

    def params(self, theta: np.ndarray, name: str, description: str) -> RigParams:
        """Return the validated RigParams for one theta (n,); ParamsError for an invalid set."""
        base = self.base
        v = lambda key: float(self.value(theta, key))  # noqa: E731
        inflation, deflation = self.stiffness(v("hysteresis_gain"))
        arm = base.arm
        g = arm.gravity
        moment, inertia = v("gravity_moment"), v("forearm_inertia")
        # the centre of mass stays unless the inertia's parallel-axis bound needs it nearer
        com = min(
            arm.com_distance if arm.com_distance > 0.0 else arm.forearm_length,
            arm.forearm_length,
            inertia * g / moment * (1.0 - 1e-9),
        )
        hall = list(base.hall.coefficients)
        hall[0] = hall[0] - v("sensor_zero")
        return base.with_changes(
            name=name,
            description=description,
            muscle={
                "free_contraction_cm": _floats(self.free_coefficients(theta)),
                "compliance_cm_per_N": _floats(self.compliance_coefficients(theta)),
                "stiffness_inflation": _floats(inflation),
                "stiffness_deflation": _floats(deflation),
                "force_gain": v("force_gain"),
                "damping_gain": v("damping_gain"),
            },
            arm={
                "joint_damping": v("joint_damping"),
                "forearm_inertia": inertia,
                "com_distance": com,
                "forearm_mass": moment / (g * com),
            },
            regulator={"time_constant": v("time_constant"), "slew_rate": v("slew_rate")},
            hall={"coefficients": tuple(float(c) for c in hall)},
        )


def _poly(coefficients, value):
    """Return the polynomial (lowest power first; floats or arrays) at ``value`` (Horner)."""
    coefficients = list(coefficients)
    out = coefficients[-1]
    for c in reversed(coefficients[:-1]):
        out = out * value + c
    return out


def _padded(a, b):
    n = max(len(a), len(b))
    return (
        np.array(list(a) + [0.0] * (n - len(a)), float),
        np.array(list(b) + [0.0] * (n - len(b)), float),
    )


def _floats(values) -> tuple:
    return tuple(float(v) for v in values)


# --- the lane-vectorised plant ------------------------------------------------------


class _LaneModel(ArmModel):
    """
    ``ArmModel`` whose fitted parameters are arrays over lanes (windows x perturbations).

    ``arm_derivatives`` is ``muscle.tension_at`` and ``ArmModel.derivatives`` written out
    with what does not change along a lane's integration taken out of the loop: the
    pressure terms (``pressure_terms``), and Lilly's stiffness as K_mean -+ h K_half.
    """

    def __init__(self, space: _Space, theta: np.ndarray, payloads: np.ndarray):
        base = space.base
        super().__init__(base, 0.0)
        arm, m = base.arm, base.muscle
        payloads = np.asarray(payloads, float)
        value = lambda key: space.value(theta, key)  # noqa: E731
        self.free_cm = space.free_coefficients(theta)
        self.compliance_cm = space.compliance_coefficients(theta)
        self.hysteresis = value("hysteresis_gain")
        self.force_gain = value("force_gain")
        self.damping_gain = value("damping_gain")
        self.k_mean, self.k_half = space._k_mean, space._k_half
        self.inertia = value("forearm_inertia") + payloads * arm.forearm_length**2
        self.gravity_moment = value("gravity_moment") + arm.gravity * payloads * arm.forearm_length
        self.joint_damping = value("joint_damping")
        self.time_constant = value("time_constant")
        self.slew_rate = value("slew_rate")
        self.float_rk4_step = None  # arrays only
        self._m = m

    def pressure_terms(self, pressure, pressure_rate) -> tuple:
        """
        Return what the force law needs of the pressure, for pressures known ahead.

        Parameters
        ----------
        pressure, pressure_rate : array (k, lanes)
            Pa, Pa/s.

        Returns
        -------
        tuple of arrays (k, lanes)
            x_free(P) (m), 1/C(P) (N/m), 1/c_stretch - 1/C(P) (N/m), then the coefficients
            (lowest power first, x in cm) of K(x) = (gain - 1) K_mean - h (1 - 2 w) K_half
            (N/m), then those of damping_gain B_w(|v|) (v in cm/s), w the inflation weight:
            the tension is gain F_static + K(x) x - B v - F_stop.

        """
        m = self._m
        p_bar = pressure / BAR
        x_free = _poly(self.free_cm, p_bar) * CM
        inv_c = 1.0 / (m.stretch_compliance + _poly(self.compliance_cm, p_bar) * CM)
        w = muscle_law.inflation_weight(m, pressure_rate, ARRAY_MATH)
        h_blend = self.hysteresis * (1.0 - 2.0 * w)
        k_mean, k_half = _padded(self.k_mean, self.k_half)
        stiffness = [(self.force_gain - 1.0) * km - h_blend * kh for km, kh in zip(k_mean, k_half)]
        b_i, b_d = _padded(m.damping_inflation, m.damping_deflation)
        damping = [self.damping_gain * (d + w * (i - d)) for i, d in zip(b_i, b_d)]
        self._split = (3, 3 + len(stiffness))
        return (x_free, inv_c, 1.0 / m.stretch_compliance - inv_c, *stiffness, *damping)

    def arm_derivatives(self, theta, omega, terms):
        """Return (dtheta/dt, domega/dt) given ``pressure_terms`` now (the regulator is apart)."""
        x_free, inv_c, braid = terms[:3]
        stiffness, damping = terms[3:self._split[1]], terms[self._split[1]:]
        m = self._m
        cos_t = np.cos(theta)
        # the elbow works inside (0, pi), where sin = sqrt(1 - cos^2) (a fifth of np.sin's cost)
        sin_t = np.sqrt(np.maximum(1.0 - cos_t * cos_t, 0.0))
        length = np.sqrt(self.a2_b2 - (2.0 * self.a_b) * cos_t)
        x = self.rest_length - length
        r = self.a_b * sin_t / length
        v = -r * omega
        raw = (x_free - x) * inv_c
        # softplus(z, s) is z itself to 1e-17 for z > 40 s: computed only where it is not
        smoothing = muscle_law.STRETCH_SMOOTHING
        near = np.flatnonzero(x < SOFTPLUS_REACH * smoothing)  # near or below rest length
        if len(near):
            raw[near] += braid[near] * _softplus(-x[near], smoothing)
        static = raw
        slack = np.flatnonzero(raw < SOFTPLUS_REACH * m.slack_force)  # slack or nearly
        if len(slack):
            static = raw.copy()
            static[slack] = _softplus(raw[slack], m.slack_force)
        x_cm = x * (1.0 / CM)
        v_cm = np.abs(v) * (1.0 / CM)
        force = self.force_gain * static + _poly(stiffness, x_cm) * x - _poly(damping, v_cm) * v
        stop = np.flatnonzero((x > m.stroke) | (x < 0.0))  # the end stops (muscle.stop_force)
        if len(stop):
            xs, vs = x[stop], v[stop]
            over = np.maximum(xs - m.stroke, 0.0)
            ramp = np.minimum((over + np.maximum(-xs, 0.0)) * (1.0 / muscle_law.STOP_RAMP), 1.0)
            force[stop] -= m.stop_stiffness * over + m.stop_damping * ramp * vs
        torque = self.gravity_moment * sin_t - force * r - self.joint_damping * omega
        return omega, torque / self.inertia


def _softplus(z, scale):
    """Return ``muscle.softplus`` for arrays (its very formula, in one ufunc)."""
    return scale * np.logaddexp(0.0, z * (1.0 / scale))


def regulator_step(pressure, command, duration, time_constant, slew_rate):
    """Exact solution of dP/dt = clip((u - P)/tau, -slew, slew) over ``duration`` s, constant u."""
    error = command - pressure
    sign = np.sign(error)
    slewing = np.maximum(
        (np.abs(error) - slew_rate * time_constant) / slew_rate, 0.0
    )  # s at the slew limit
    ramp = np.minimum(slewing, duration)
    after_ramp = pressure + sign * slew_rate * ramp
    decay = np.exp(-(duration - ramp) / time_constant)
    return command - (command - after_ramp) * decay


def adc_bias(p: RigParams, low: float = -0.002, high: float = 0.045) -> float:
    """
    Mean (reading - true contraction) of the noise-free Hall chain over [low, high] m.

    The PIC floors twice (10-bit ADC, then ``ADC * 5000 >> 10``): readings are low
    by about half a step on average (the tracker's ``sensor_bias`` adds it back).
    """
    truth = np.linspace(low, high, 4001)
    return float(np.mean(HallSensor(p.hall).measure_many(truth) - truth))


# --- recordings prepared for the windowed fit ----------------------------------------------------


@dataclass
class _Prepared:
    """A checked recording with the applied command as a cumulative integral."""

    rec: Recording
    timeline: Timeline
    event_t: np.ndarray  # s, command events (plus a far point)
    event_u: np.ndarray  # Pa, tap-quantised command from each event
    cumulative: np.ndarray  # Pa s, integral of the command up to each event
    quasi_static: np.ndarray  # bool per contraction sample

    def command_at(self, times: np.ndarray) -> np.ndarray:
        """Return the quantised command in force at ``times`` (0 before the first)."""
        i = np.searchsorted(self.event_t, times, side="right") - 1
        return np.where(i >= 0, self.event_u[np.clip(i, 0, len(self.event_u) - 1)], 0.0)

    def command_integral(self, times: np.ndarray) -> np.ndarray:
        return np.interp(times, self.event_t, self.cumulative, left=0.0)


def _tap_table(p: RigParams) -> tuple[np.ndarray, np.ndarray]:
    valve = p.valve
    taps = np.arange(valve.max_tap() + 1)
    return (
        np.array([valve.current_for_tap(int(k)) for k in taps]),
        np.array([valve.pressure_for_tap(int(k)) for k in taps]),
    )


def quantise_command(p: RigParams, pressure: np.ndarray) -> np.ndarray:
    """Return setpoints as the valve applies them: the nearest tap within [0, max_pressure]."""
    valve = p.valve
    table = np.array([valve.pressure_for_tap(k) for k in range(valve.taps)])
    return np.array([table[valve.tap_for_pressure(float(u))] for u in pressure])


def applied_pressure(p: RigParams, current: np.ndarray) -> np.ndarray:
    """Return the tap pressures (Pa) of reported valve currents (A), through ``p``'s chain."""
    currents, pressures = _tap_table(p)
    tap = np.rint(np.interp(current, currents, np.arange(len(currents)))).astype(int)
    return pressures[tap]


def _prepare(rec: Recording, base: RigParams) -> _Prepared:
    u = quantise_command(base, rec.command)
    if rec.applied_t is not None:
        timeline = applied_timeline(
            rec.command_t, u, rec.applied_t, applied_pressure(base, rec.applied_current)
        )
    else:  # the setpoints alone: unsure where the source ran late
        late_t = rec.t[rec.late]
        timeline = Timeline(rec.command_t, u, np.stack([late_t, late_t], axis=-1))
    t, u = timeline.t, timeline.pressure
    far = max(t[-1], rec.t[-1]) + 1e3
    event_t = np.concatenate([t, [far]])
    durations = np.diff(event_t)
    cumulative = np.concatenate([[0.0], np.cumsum(u * durations)])
    # quasi-static: the command moved little over the window before the sample
    lo = np.searchsorted(t, rec.t - QUASI_STATIC_WINDOW)
    hi = np.searchsorted(t, rec.t, side="right")
    run_max = _sliding(u, lo, hi, np.maximum)
    run_min = _sliding(u, lo, hi, np.minimum)
    quasi = (
        (hi > lo)
        & (rec.t - QUASI_STATIC_WINDOW >= t[0])
        & (run_max - run_min <= QUASI_STATIC_RANGE)
    )
    return _Prepared(
        rec, timeline, event_t, np.concatenate([u, [u[-1]]]), cumulative, quasi
    )


def _sliding(values: np.ndarray, lo: np.ndarray, hi: np.ndarray, op) -> np.ndarray:
    """op-reduction of values[lo:hi] per row (sparse table, O(n log n))."""
    n = len(values)
    table = [values.copy()]
    span = 1
    while 2 * span <= n:
        prev = table[-1]
        table.append(op(prev[:-span], prev[span:]))
        span *= 2
    length = np.maximum(hi - lo, 1)
    level = np.floor(np.log2(length)).astype(int)
    out = np.empty(len(lo))
    for k in np.unique(level):
        rows = level == k
        a = np.clip(lo[rows], 0, n - 1)
        b = np.clip(hi[rows] - (1 << k), 0, n - 1)
        out[rows] = op(
            table[k][np.minimum(a, len(table[k]) - 1)], table[k][np.minimum(b, len(table[k]) - 1)]
        )
    return out


@dataclass
class _Windows:
    """Every training window of every recording, and where its residuals come from."""

    start: np.ndarray  # s, simulation start (burn-in start) per window
    recording: np.ndarray  # index into the prepared recordings per window
    payload: np.ndarray  # kg per window
    x0: np.ndarray  # m, measured contraction at the start (before sensor zero and ADC bias)
    v0: np.ndarray  # m/s, its slope
    steps: int
    step: float
    res_window: np.ndarray  # per residual: its window
    res_k: np.ndarray  # per residual: grid interval index
    res_frac: np.ndarray  # per residual: position inside the interval
    res_measured: np.ndarray  # per residual: measured contraction, m

    def subset(self, keep: np.ndarray) -> "_Windows":
        """Return the windows where ``keep`` (bool per window) holds, residuals renumbered."""
        rows = keep[self.res_window]
        renumber = np.cumsum(keep) - 1
        return dataclasses.replace(
            self, start=self.start[keep], recording=self.recording[keep],
            payload=self.payload[keep], x0=self.x0[keep], v0=self.v0[keep],
            res_window=renumber[self.res_window[rows]], res_k=self.res_k[rows],
            res_frac=self.res_frac[rows], res_measured=self.res_measured[rows])


def _windows(
    prepared: list[_Prepared], window: float, burn_in: float, step: float, leave_out: bool = True
) -> _Windows:
    """
    Cut the training parts into windows.

    With ``leave_out`` the samples in and ``LATE_RECOVERY`` after an unsure stretch of the
    command are no residuals, and a window left with less than a quarter of its samples
    is dropped.
    """
    starts, recs, payloads, x0s, v0s = [], [], [], [], []
    res_w, res_k, res_f, res_y = [], [], [], []
    steps = int(round((window + burn_in) / step))
    for r, prep in enumerate(prepared):
        rec = prep.rec
        t, x = rec.t, rec.contraction
        first = max(t[0], rec.command_t[0])
        parts = [(first, rec.held_out[0]), (rec.held_out[1], t[-1] + 1e-9)]
        for part_start, part_end in parts:
            s = part_start + burn_in
            while s + 0.25 * window <= part_end:
                end = min(s + window, part_end)
                rows = np.nonzero((t >= s) & (t < end))[0]
                every = len(rows)
                if leave_out and prep.timeline.overlaps(s - burn_in, end):
                    rows = rows[~prep.timeline.disturbed(t[rows])]
                if len(rows) >= max(3, 0.25 * every):
                    w = len(starts)
                    begin = s - burn_in
                    x0, v0 = _local_state(t, x, begin)
                    starts.append(begin)
                    recs.append(r)
                    payloads.append(rec.payload)
                    x0s.append(x0)
                    v0s.append(v0)
                    position = (t[rows] - begin) / step
                    k = np.minimum(np.floor(position).astype(int), steps - 1)
                    res_w.append(np.full(len(rows), w))
                    res_k.append(k)
                    res_f.append(position - k)
                    res_y.append(x[rows])
                s += window
    if not starts:
        raise RecordingError("no training data outside the held-out part")
    return _Windows(
        np.array(starts),
        np.array(recs),
        np.array(payloads, float),
        np.array(x0s),
        np.array(v0s),
        steps,
        step,
        np.concatenate(res_w),
        np.concatenate(res_k),
        np.concatenate(res_f),
        np.concatenate(res_y),
    )


def _local_state(
    t: np.ndarray, x: np.ndarray, at: float, half: float = 0.03
) -> tuple[float, float]:
    """(contraction, slope) at ``at`` from a line through the samples within +-half s."""
    rows = np.nonzero(np.abs(t - at) <= half)[0]
    if len(rows) < 3:
        i = int(np.clip(np.searchsorted(t, at), 0, len(t) - 1))
        return float(x[i]), 0.0
    slope, intercept = np.polyfit(t[rows] - at, x[rows], 1)
    return float(intercept), float(slope)


# --- the objective -------------------------------------------------------------------


MIN_SPLIT_WINDOWS = 4  # windows per process below which one process integrates them all


class _Helper:
    """A forked process that integrates one half of the windows (``_Objective._predict``)."""

    def __init__(self, objective):
        import multiprocessing

        context = multiprocessing.get_context("fork")
        self._conn, child = context.Pipe()
        # forked: the objective is inherited, not pickled
        self._process = context.Process(
            target=_serve, args=(child, objective), daemon=True, name="identification"
        )
        self._process.start()
        child.close()
        weakref.finalize(self, _Helper._end, self._conn, self._process)

    @staticmethod
    def available() -> bool:
        """Return True where a second process can help: fork exists and 2 cores are ours."""
        import multiprocessing

        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:
            cores = os.cpu_count() or 1
        return cores >= 2 and "fork" in multiprocessing.get_all_start_methods()

    def send(self, work) -> None:
        """Send q columns (an array) to integrate, or (function, arguments) to call."""
        try:
            self._conn.send(work)
        except (OSError, EOFError):
            pass  # receive() answers None

    def receive(self):
        """Return the helper's answer, or None when it is gone (the caller does its part)."""
        try:
            answer = self._conn.recv()
        except (OSError, EOFError):
            return None
        if isinstance(answer, BaseException):
            raise answer
        return answer

    def close(self) -> None:
        self._end(self._conn, self._process)

    @staticmethod
    def _end(conn, process) -> None:
        if conn.closed:
            return
        try:
            conn.send(None)
        except (OSError, EOFError):
            pass
        process.join(timeout=5.0)
        if process.is_alive():
            process.kill()
            process.join()
        conn.close()


def _serve(conn, objective) -> None:
    """Answer work (``_Helper.send``) until None: the helper's loop."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the fitting process's to handle
    while True:
        try:
            q_columns = conn.recv()
        except (OSError, EOFError):
            return
        if q_columns is None:
            return
        try:
            if isinstance(q_columns, tuple):  # (function, arguments): any other work
                answer = q_columns[0](*q_columns[1])
            else:
                answer = objective._predict(q_columns)
        except Exception as exc:  # noqa: BLE001 - raised again in the fitting process
            answer = exc
        conn.send(answer)


class _Objective:
    """
    Residuals and their finite-difference Jacobian from one lane-vectorised integration.

    With ``processes`` 2 the windows are split in halves, one integrated by a forked
    helper process (``_Helper``) while this one integrates the other; ``close`` ends it.
    """

    def __init__(
        self,
        space: _Space,
        prepared: list[_Prepared],
        windows: _Windows,
        bias: float,
        fd_step: float = 1e-3,
        processes: int = 1,
    ):
        self.space = space
        self.prepared = prepared
        self.w = windows
        self.bias = bias
        self.fd_step = fd_step
        self.evaluations = 0
        self.free = np.ones(len(space.names), bool)
        self.q_fixed = np.zeros(len(space.names))
        self._cache = None  # (q_free, residual, jacobian)
        self._regulator = [space.index[k] for k in ("time_constant", "slew_rate", "dead_time")]
        self._helper = None
        self._local = self
        count = len(windows.start)
        if processes > 1 and count >= 2 * MIN_SPLIT_WINDOWS and _Helper.available():
            first = np.arange(count) < count // 2
            self._helper = _Helper(_Objective(space, prepared, windows.subset(first), bias))
            self._local = _Objective(space, prepared, windows.subset(~first), bias)

    @property
    def helper(self):
        """Return the helper process (``_Helper``) or None."""
        return self._helper

    def close(self) -> None:
        """End the helper process, if any."""
        if self._helper is not None:
            self._helper.close()
            self._helper = None
            self._local = self

    def set_free(self, free: np.ndarray, q_fixed: np.ndarray) -> None:
        free, q_fixed = np.asarray(free, bool), np.asarray(q_fixed, float)
        if not (np.array_equal(free, self.free) and np.array_equal(q_fixed, self.q_fixed)):
            self._cache = None
        self.free = free.copy()
        self.q_fixed = q_fixed.copy()

    def full_q(self, q_free: np.ndarray) -> np.ndarray:
        q = self.q_fixed.copy()
        q[self.free] = q_free
        return q

    def residuals(self, q_free: np.ndarray) -> np.ndarray:
        """Return the residual of every sample, m, at the free coordinates ``q_free``."""
        return self._evaluate(np.asarray(q_free, float))[0]

    def jacobian(self, q_free: np.ndarray) -> np.ndarray:
        """Return d residuals / d q_free (forward differences)."""
        return self._evaluate(np.asarray(q_free, float))[1]

    def _evaluate(self, q_free: np.ndarray):
        # the Jacobian's columns with the residuals: trf asks for it at nearly every point it
        # evaluates, and one integration of all columns costs less than two of fewer
        if self._cache is not None and np.array_equal(self._cache[0], q_free):
            return self._cache[1], self._cache[2]
        q = self.full_q(q_free)
        space = self.space
        free_idx = np.nonzero(self.free)[0]
        sim_cols = [j for j in free_idx if space.simulated[j]]
        # columns: the nominal point, then a forward (at the upper bound: backward) step each
        deltas = []
        columns = [q]
        for j in sim_cols:
            d = self.fd_step if q[j] + self.fd_step <= space.q_upper[j] else -self.fd_step
            qj = q.copy()
            qj[j] += d
            columns.append(qj)
            deltas.append(d)
        y = self._predict_split(np.array(columns))  # (n_columns, n_res)
        zero = space.value(space.theta(q), "sensor_zero")
        residual = y[0] + zero + self.bias - self.w.res_measured
        jac = np.empty((len(residual), len(free_idx)))
        col = 1
        for i, j in enumerate(free_idx):
            if space.simulated[j]:
                jac[:, i] = (y[col] - y[0]) / deltas[col - 1]
                col += 1
            else:  # sensor zero: adds to the prediction
                jac[:, i] = space.reference[j]
        self.evaluations += 1
        self._cache = (q_free.copy(), residual, jac)
        return residual, jac

    def _predict_split(self, q_columns: np.ndarray) -> np.ndarray:
        """Return ``_predict`` over every window, the first half by the helper if there is one."""
        if self._helper is None:
            return self._predict(q_columns)
        self._helper.send(q_columns)
        mine = self._local._predict(q_columns)
        theirs = self._helper.receive()
        if theirs is None:  # the helper is gone: its half here
            self._helper = None
            theirs = _Objective(
                self.space, self.prepared, self.w.subset(np.arange(len(self.w.start))
                                                         < len(self.w.start) // 2), self.bias
            )._predict(q_columns)
        return np.concatenate([theirs, mine], axis=1)

    def _predict(self, q_columns: np.ndarray) -> np.ndarray:
        """
        Return the simulated contraction at every residual's time per column of q.

        Parameters
        ----------
        q_columns : array (n_columns, n_q)
            Normalised coordinates, one set per column (the point and its perturbations).

        Returns
        -------
        array (n_columns, n_res)

        """
        space, w = self.space, self.w
        n_cols, n_win = len(q_columns), len(w.start)
        theta_cols = space.theta(q_columns)  # (n_cols, n_q)
        lanes = n_win * n_cols
        theta = np.repeat(theta_cols[None, :, :], n_win, axis=0).reshape(lanes, -1)  # window-major
        payloads = np.repeat(w.payload, n_cols)
        model = _LaneModel(space, theta, payloads)
        geometry = space.base.geometry
        zero = space.value(theta_cols[0], "sensor_zero")
        # initial state: measured contraction (less the sensor zero and the ADC bias) and slope
        x0 = np.clip(np.repeat(w.x0, n_cols) - zero - self.bias, *_contraction_range(space.base))
        theta0 = np.asarray(geometry.angle_for_contraction(x0), float)
        omega0 = np.asarray(geometry.angle_rate(theta0, np.repeat(w.v0, n_cols)), float)
        # the pressure depends on the regulator's quantities only: once per distinct set of them
        regulator = theta_cols[:, self._regulator]
        distinct, which = np.unique(regulator, axis=0, return_inverse=True)
        n_reg = len(distinct)
        pressure, pressure_rate = self._pressures(
            np.repeat(w.start, n_reg),
            np.repeat(w.recording, n_reg),
            np.tile(distinct[:, 0], n_win),
            np.tile(distinct[:, 1], n_win),
            np.tile(distinct[:, 2], n_win),
        )
        spread = (np.arange(n_win)[:, None] * n_reg + np.ravel(which)[None, :]).ravel()
        h, n = w.step, w.steps
        f = model.arm_derivatives
        th, om = theta0, omega0
        thetas = np.empty((n + 1, lanes))
        thetas[0] = th
        # (2n + 1, lanes) each, at once
        terms = model.pressure_terms(pressure[:, spread], pressure_rate[:, spread])
        with np.errstate(all="ignore"):
            for k in range(n):  # RK4 on the arm, the pressure terms given at the stage times
                t0 = tuple(a[2 * k] for a in terms)
                t1 = tuple(a[2 * k + 1] for a in terms)
                t2 = tuple(a[2 * k + 2] for a in terms)
                k1t, k1w = f(th, om, t0)
                k2t, k2w = f(th + 0.5 * h * k1t, om + 0.5 * h * k1w, t1)
                k3t, k3w = f(th + 0.5 * h * k2t, om + 0.5 * h * k2w, t1)
                k4t, k4w = f(th + h * k3t, om + h * k3w, t2)
                th = th + h / 6.0 * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
                om = om + h / 6.0 * (k1w + 2.0 * k2w + 2.0 * k3w + k4w)
                thetas[k + 1] = th
            x = model.kinematics(thetas, ARRAY_MATH)[0]
        x = np.where(np.isfinite(x), x, 1.0)  # a diverged lane: a huge residual, never NaN
        lane = w.res_window[None, :] * n_cols + np.arange(n_cols)[:, None]
        k, frac = w.res_k[None, :], w.res_frac[None, :]
        return x[k, lane] * (1.0 - frac) + x[k + 1, lane] * frac

    def _pressures(self, starts, recording_of, tau, slew, dead):
        """
        Muscle pressure and its rate at every half step of every lane: (2 n + 1, lanes) each.

        The regulator is integrated exactly (``regulator_step``) through the zero-order-held,
        delayed command: in each half step the command in force at its start, then from the
        first setpoint change inside it the mean of the rest (exact for one change per half step).
        """
        w = self.w
        half = 0.5 * w.step
        times = starts[None, :] + half * np.arange(2 * w.steps + 1)[:, None] - dead[None, :]
        at_start = np.empty_like(times)
        first_change = np.empty_like(times)
        integral = np.empty_like(times)
        for r, prep in enumerate(self.prepared):
            cols = recording_of == r
            if not np.any(cols):
                continue
            tr = times[:, cols]
            at_start[:, cols] = prep.command_at(tr)
            j = np.searchsorted(prep.event_t, tr, side="right")
            first_change[:, cols] = prep.event_t[np.minimum(j, len(prep.event_t) - 1)]
            integral[:, cols] = prep.command_integral(tr)
        p_max = self.space.base.valve.max_pressure
        change = np.minimum(first_change[:-1], times[1:])  # (2n, lanes)
        before = change - times[:-1]
        rest = times[1:] - change
        with np.errstate(invalid="ignore", divide="ignore"):
            rest_mean = np.where(
                rest > 1e-12,
                (integral[1:] - (integral[:-1] + at_start[:-1] * before))
                / np.maximum(rest, 1e-12),
                at_start[:-1],
            )
        rest_mean = np.clip(rest_mean, 0.0, p_max)
        start_pressure = self._initial_pressure(starts, recording_of, tau, dead)
        pressure = np.empty_like(times)
        pressure[0] = start_pressure
        p = start_pressure
        for i in range(2 * w.steps):
            p = regulator_step(p, at_start[i], before[i], tau, slew)
            p = regulator_step(p, rest_mean[i], rest[i], tau, slew)
            pressure[i + 1] = p
        rate = np.clip((at_start - pressure) / tau, -slew, slew)
        return pressure, rate

    def _initial_pressure(self, starts, recording_of, tau, dead) -> np.ndarray:
        """
        Return the regulator pressure (Pa) at each lane's start.

        The command through the linear lag; the burn-in absorbs the rest.
        """
        ages = np.arange(0.0, 0.6, 2e-3)
        out = np.empty(len(starts))
        for r, prep in enumerate(self.prepared):
            cols = np.nonzero(recording_of == r)[0]
            if len(cols) == 0:
                continue
            u = prep.command_at(
                starts[cols, None] - dead[cols, None] - ages[None, :]
            )  # (lanes, ages)
            weights = np.exp(-ages[None, :] / tau[cols, None])
            out[cols] = np.sum(weights * u, axis=1) / np.sum(weights, axis=1)
        return out


def _contraction_range(p: RigParams) -> tuple[float, float]:
    g = p.geometry
    return g.rest_length - (g.a + g.b) + 1e-6, g.rest_length - abs(g.a - g.b) - 1e-6


# --- the fit -------------------------------------------------------------------------


def fit(
    recordings,
    base: RigParams,
    name: str = "identified",
    description: str = "",
    window: float = WINDOW,
    burn_in: float = BURN_IN,
    step: float = STEP,
    threshold: float = THRESHOLD,
    max_evaluations: int = 40,
    log=None,
    processes: int = 2,
) -> IdentificationResult:
    """
    Fit a full parameter set to ``recordings`` starting from ``base`` (module docstring).

    Parameters
    ----------
    recordings : Recording or list of Recording
        The runs (one per payload, say), each checked (``Recording.checked``).
    base : RigParams
        The default set: the start, what an unidentifiable quantity keeps, and the
        valve chain and Hall calibration the recordings were made with.
    window, burn_in, step : float
        s: residual window, simulated lead-in before it, RK4 step.
    threshold : float
        95 % half-width, in units of each quantity's reference magnitude, above which
        the data do not identify it.
    max_evaluations : int
        Bound on least_squares' function evaluations per pass.
    log : callable, optional
        Called with progress lines.
    processes : int
        1, or 2: the windows are integrated in two processes (where there are 2 cores).
    name, description : str
        The fitted set's name and description (in its params file).

    Returns
    -------
    IdentificationResult
        The fitted set, the estimates with their intervals, the errors and notes.

    Raises
    ------
    RecordingError
        For recordings the fit cannot use.

    """
    started = time.perf_counter()
    log = log or (lambda _text: None)
    if isinstance(recordings, Recording):
        recordings = [recordings]
    recordings = [r.checked() for r in recordings]
    if not recordings:
        raise RecordingError("no recordings")
    space = _Space(base)
    prepared = [_prepare(r, base) for r in recordings]
    windows = _windows(prepared, window, burn_in, step)
    # every window the run has, before late samples and outliers are left out
    all_windows = _windows(prepared, window, burn_in, step, leave_out=False)
    bias = adc_bias(base)
    n_q = len(space.names)
    free = np.ones(n_q, bool)
    q = np.zeros(n_q)
    dropped: dict[int, str] = {}
    uncovered = _uncovered(space, prepared)
    space.set_covered(set(space.coverage) - set(uncovered))
    for name, reason in uncovered.items():
        j = space.index[name]
        free[j] = False
        dropped[j] = reason + "; the map there follows the default's shape"
        log(f"fit: {name} not identifiable ({dropped[j]})")
    # after set_covered: a helper process forks with the space as it is now
    objective = _Objective(space, prepared, windows, bias, processes=processes)
    try:
        objective.set_free(free, q)
        default_residual = objective.residuals(q[free])
        training_rms_default = _rms(default_residual)
        log(
            f"fit: {len(recordings)} recording(s), {len(windows.start)} windows, "
            f"{len(default_residual)} samples; "
            f"default set: training RMS {training_rms_default * 1e3:.3f} mm"
        )
        # stop when a step gains less than half a noise variance of the sum of squares: a move well
        # inside the confidence interval of even the least determined direction
        ftol = max(1e-7, 0.5 / len(default_residual))
        notes_extra: list[str] = []
        marginal_ci: dict[int, float] = {}
        correlation_time = 1.0
        jac = None
        residual = default_residual
        for attempt in range(6):
            objective.set_free(free, q)
            idx = np.nonzero(free)[0]
            # optimised as q + 1: trf's first trust radius is |x0|, ~0 at the default itself
            result = least_squares(
                lambda x: objective.residuals(x - 1.0),
                q[free] + 1.0,
                jac=lambda x: objective.jacobian(x - 1.0),
                bounds=(space.q_lower[free] + 1.0, space.q_upper[free] + 1.0),
                method="trf",
                x_scale="jac",
                ftol=ftol,
                xtol=1e-5,
                gtol=1e-8,
                max_nfev=max_evaluations,
            )
            q[free] = result.x - 1.0
            residual, jac = objective.residuals(q[free]), objective.jacobian(q[free])
            if attempt == 0:
                outliers = _outlier_windows(residual, windows.res_window, len(windows.start))
                if np.any(outliers) and not np.all(outliers):
                    windows = windows.subset(~outliers)
                    objective.close()
                    objective = _Objective(space, prepared, windows, bias, processes=processes)
                    objective.set_free(free, q)
                    residual, jac = objective.residuals(q[free]), objective.jacobian(q[free])
                    left_out = int(np.count_nonzero(outliers))
                    notes_extra.append(f"{left_out} of {len(outliers)} windows left out: their "
                                       f"residual was over {OUTLIER:g}x the median window's "
                                       "(a disturbed source?)")
                    log(f"fit: {notes_extra[-1]}")
            log(
                f"fit: pass {attempt + 1}, {len(idx)} free, "
                f"training RMS {_rms(residual) * 1e3:.4f} mm "
                f"({result.nfev} evaluations, {result.message})"
            )
            correlation_time = _correlation_time(residual, windows.res_window)
            dof = max(len(residual) - len(idx), 1)
            sigma2 = float(residual @ residual) / dof * correlation_time
            newly = _unidentifiable(jac, idx, space, sigma2, threshold, marginal_ci)
            if not newly:
                break
            for j, reason in newly.items():
                dropped[j] = reason
                free[j] = False
                q[j] = 0.0  # not identifiable: the default
                log(f"fit: {space.names[j]} not identifiable ({reason}); kept at its default")
        # final covariance over the free quantities
        idx = np.nonzero(free)[0]
        if jac.shape[1] != len(idx):  # the last pass fixed more: the reduced set once more
            objective.set_free(free, q)
            residual, jac = objective.residuals(q[free]), objective.jacobian(q[free])
        sigma2 = float(residual @ residual) / max(len(residual) - len(idx), 1) * correlation_time
        cov = sigma2 * np.linalg.pinv(jac.T @ jac)
        theta = space.theta(q)
        estimates = []
        for j, quantity in enumerate(space.quantities):
            if free[j]:
                i = int(np.nonzero(idx == j)[0][0])
                ci = 1.96 * math.sqrt(max(cov[i, i], 0.0)) * space.reference[j]
                at_bound = bool(min(q[j] - space.q_lower[j], space.q_upper[j] - q[j]) < 1e-6)
                estimates.append(
                    Estimate(
                        quantity.name,
                        quantity.unit,
                        quantity.display,
                        float(space.default[j]),
                        float(theta[j]),
                        ci,
                        True,
                        "at a bound" if at_bound else "",
                        at_bound,
                        quantity.description,
                    )
                )
            else:
                ci = marginal_ci.get(j, math.inf) * space.reference[j]
                value = (
                    space.knot_value(theta, quantity.name)
                    if quantity.name in space.coverage
                    else float(space.default[j])
                )
                estimates.append(
                    Estimate(
                        quantity.name,
                        quantity.unit,
                        quantity.display,
                        float(space.default[j]),
                        value,
                        ci,
                        False,
                        dropped.get(j, ""),
                        False,
                        quantity.description,
                    )
                )
        correlations = {}
        std = np.sqrt(np.maximum(np.diag(cov), 1e-300))
        corr = cov / np.outer(std, std)
        for a in range(len(idx)):
            for b in range(a + 1, len(idx)):
                if abs(corr[a, b]) >= 0.9:
                    correlations[(space.names[idx[a]], space.names[idx[b]])] = float(corr[a, b])
        try:
            params = space.params(theta, name, description)
        except ParamsError as exc:
            raise RecordingError(f"the fitted set is not a valid parameter set: {exc}") from None
        dead = float(space.value(theta, "dead_time"))
        zero = float(space.value(theta, "sensor_zero"))
        held, held_default, held_samples = _held_out_error(
            prepared, params, base, dead, zero, bias, objective.helper
        )
    finally:
        objective.close()
    noise = noise_floor(recordings, [p.quasi_static for p in prepared])
    notes_extra += [] if len(windows.start) >= 0.5 * len(all_windows.start) else [
        f"only {len(windows.start)} of {len(all_windows.start)} windows were usable: "
        "repeat the run "
        "on a quieter host (or rig) for a better fit"]
    notes = _timing_notes(prepared)
    notes += notes_extra + [
        f"dead time {dead * 1e3:.1f} ms is not a field of the parameter set: the tracker's "
        "`latency` "
        f"parameter should be about it plus the tracker's own answer time",
        "give the fitted file to the driver too (params_file): its Hall zero includes the "
        "sensor zero",
    ]
    if len(recordings) == 1 or len({r.payload for r in recordings}) == 1:
        notes.append(
            "one payload only: the muscle's force scale cannot be told from the forearm's weight; "
            "a second run with a known payload (pam identify run --payload) separates them"
        )
    return IdentificationResult(
        params=params,
        base=base,
        estimates=estimates,
        training_rms=_rms(residual),
        training_rms_default=training_rms_default,
        held_out_rms=held,
        held_out_rms_default=held_default,
        noise_floor=noise,
        samples=len(residual),
        held_out_samples=held_samples,
        windows=len(windows.start),
        evaluations=objective.evaluations,
        seconds=time.perf_counter() - started,
        residual_correlation_time=correlation_time,
        correlations=correlations,
        notes=notes,
    )


def _timing_notes(prepared: list) -> list:
    """Say how the command's timing was taken, and how much of it was left out."""
    notes = []
    for prep in prepared:
        tl, rec = prep.timeline, prep.rec
        unsure_s = float(np.sum(np.diff(tl.unsure, axis=1))) if len(tl.unsure) else 0.0
        left_out = float(np.mean(tl.disturbed(rec.t))) if len(tl.unsure) else 0.0
        name = f"{rec.name}: " if len(prepared) > 1 else ""
        if tl.observations:
            text = (f"{name}the command is the valve's applied one ({tl.observations} reports of "
                    f"valve/current_command) with the setpoints' timing where they agree")
            if tl.off_timing:
                text += (f"; {tl.off_timing} reports disagreed with the setpoints' timing by over "
                         f"{TIMING_TOLERANCE * 1e3:g} ms (a starved consumer)")
        else:
            late = int(np.count_nonzero(rec.late))
            text = f"{name}the command is the setpoints (no valve/current_command recorded)"
            if late:
                text += (f"; {late} samples arrived more than {LATE * 1e3:g} ms later than usual "
                         "(a starved source), so the setpoints' timing around them is unsure")
        if left_out:
            text += (f"; {len(tl.unsure)} unsure stretches ({unsure_s:.2f} s) and the "
                     f"{LATE_RECOVERY:g} s after each, {100 * left_out:.0f} % of the samples, are "
                     "left out of the fit and of the held-out error")
        notes.append(text)
    return notes


OUTLIER = 3.0   # a window whose residual RMS is this many times the median window's is left out


def _outlier_windows(residual: np.ndarray, window_of: np.ndarray, count: int) -> np.ndarray:
    """
    Return True for the windows whose residual RMS is over ``OUTLIER`` x the median window's.

    Data the model cannot follow (a source that applied setpoints late, a glitch), not
    information about parameters.
    """
    sums = np.bincount(window_of, weights=residual ** 2, minlength=count)
    counts = np.maximum(np.bincount(window_of, minlength=count), 1)
    rms = np.sqrt(sums / counts)
    return rms > OUTLIER * np.median(rms)


def _uncovered(space: _Space, prepared: list) -> dict:
    """Static-map knots whose pressure neighbourhood the training data never hold."""
    pressures = []
    for prep in prepared:
        rec = prep.rec
        train = (rec.t < rec.held_out[0]) | (rec.t >= rec.held_out[1])
        pressures.append(prep.command_at(rec.t[train]))
    pressures = np.concatenate(pressures)
    needed = max(50, int(0.01 * len(pressures)))
    out = {}
    for name, (low, high) in space.coverage.items():
        count = int(np.count_nonzero((pressures >= low - 1.0) & (pressures <= high + 1.0)))
        if count < needed:
            out[name] = (
                f"the run spends {count} samples at {low / BAR:.2g}-{high / BAR:.2g} bar, "
                f"fewer than {needed}"
            )
    return out


def _rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(values**2))) if len(values) else float("nan")


def _correlation_time(residual: np.ndarray, window_of: np.ndarray, max_lag: int = 200) -> float:
    """Integrated autocorrelation time of the residuals (samples, >= 1), within windows."""
    r = residual - residual.mean()
    var = float(r @ r)
    if var <= 0.0:
        return 1.0
    total = 1.0
    for lag in range(1, max_lag):
        same = window_of[lag:] == window_of[:-lag]
        rho = float(r[lag:][same] @ r[:-lag][same]) / var
        if rho < 0.05:
            break
        total += 2.0 * rho
    return total


def _unidentifiable(
    jac, idx, space: _Space, sigma2: float, threshold: float, marginal_ci: dict
) -> dict:
    """Quantities to fix at their defaults: the lowest priority in each undetermined direction."""
    out: dict[int, str] = {}
    active = list(range(len(idx)))
    norms = np.linalg.norm(jac, axis=0)
    # marginal half-widths with everything free, for the report
    cov_all = sigma2 * np.linalg.pinv(jac.T @ jac)
    for i, j in enumerate(idx):
        marginal_ci.setdefault(int(j), 1.96 * math.sqrt(max(cov_all[i, i], 0.0)))
    while active:
        sub = jac[:, active]
        _, s, vt = np.linalg.svd(sub, full_matrices=False)
        half_width = 1.96 * math.sqrt(sigma2) / s[-1] if s[-1] > 0 else math.inf
        if half_width <= threshold:
            break
        v = np.abs(vt[-1])
        members = [a for a, weight in zip(active, v) if weight >= 0.3 * v.max()]
        pick = min(members, key=lambda a: (space.quantities[idx[a]].priority, -v[active.index(a)]))
        j = int(idx[pick])
        others = [space.names[idx[a]] for a in members if a != pick]
        alone = 1.96 * math.sqrt(sigma2) / norms[pick] if norms[pick] > 0.0 else math.inf
        if alone > threshold or not others:
            reason = "the data do not excite it"
        else:
            reason = "cannot be told from " + ", ".join(others)
        out[j] = reason + f" (95 % half-width {half_width:.2g} of its reference in that direction)"
        marginal_ci[j] = max(marginal_ci.get(j, 0.0), half_width)
        active.remove(pick)
    return out


# --- simulation of a recording (held-out error, plots) ---------------------------------------


@dataclass
class SimulatedRun:
    """A free-run simulation of a recording's samples in [start, end) (s, m, Pa)."""

    t: np.ndarray
    predicted: np.ndarray  # the simulated measurement: x + sensor_zero + adc_bias
    measured: np.ndarray
    pressure: np.ndarray  # simulated muscle pressure at the sample times
    command: np.ndarray  # quantised, delayed command in force at the sample times
    usable: np.ndarray  # bool: not in or just after an unsure stretch of the command

    @property
    def rms(self) -> float:
        """Return the RMS error (m) over the usable samples."""
        return _rms((self.predicted - self.measured)[self.usable])


def simulate_recording(
    p: RigParams,
    rec: Recording,
    start: float,
    end: float,
    dead_time: float = 0.0,
    sensor_zero: float = 0.0,
    base: RigParams | None = None,
    settle: float = HELD_OUT_SETTLE,
) -> SimulatedRun:
    """
    Free-run simulation of ``rec`` with ``p`` over [start, end) s, from rest ``settle`` s ahead.

    The recorded setpoints are quantised to taps with ``base``'s valve chain (the one
    the recording was made with; default ``p``'s) and delayed by ``dead_time`` s; the
    prediction adds ``sensor_zero`` and the ADC's mean bias (``adc_bias`` of ``base``).
    """
    base = base or p
    prep = _prepare(rec.checked(), base)
    return _simulate_prepared(p, prep, dead_time, sensor_zero, adc_bias(base), start, end, settle)


def _simulate_prepared(
    p, prep: _Prepared, dead_time, sensor_zero, bias, start, end, settle=HELD_OUT_SETTLE
) -> SimulatedRun:
    rec = prep.rec
    rows = np.nonzero((rec.t >= start) & (rec.t < end))[0]
    if len(rows) == 0:
        empty = np.empty(0)
        return SimulatedRun(empty, empty, empty, empty, empty, np.empty(0, bool))
    t_begin = rec.t[rows[0]] - settle
    t_end = rec.t[rows[-1]] + 1e-3
    # grid: 2 ms plus every command change (after the dead time): the zero-order hold is exact
    events = prep.event_t[:-1] + dead_time
    events = events[(events > t_begin) & (events < t_end)]
    grid = np.unique(np.concatenate([np.arange(t_begin, t_end, 2e-3), events, [t_end]]))
    grid = grid[np.concatenate([[True], np.diff(grid) > 1e-7])]
    command = prep.command_at(grid - dead_time + 1e-9)
    result = simulate(
        p, grid - grid[0], command, initial_pressure=float(command[0]), max_substep=2e-3
    )
    times = rec.t[rows]
    predicted = np.interp(times, grid, result.contraction) + sensor_zero + bias
    return SimulatedRun(
        times,
        predicted,
        rec.contraction[rows],
        np.interp(times, grid, result.pressure),
        prep.command_at(times - dead_time),
        ~prep.timeline.disturbed(times),
    )


def _held_out_error(prepared, params, base, dead, zero, bias, helper=None):
    """Return (RMS fitted, RMS default, samples) over the held-out parts (default by helper)."""
    errors, errors_default = [], []
    for prep in prepared:
        start, end = prep.rec.held_out
        default_args = (base, prep, 0.0, 0.0, bias, start, end)
        if helper is not None:
            helper.send((_simulate_prepared, default_args))
        fitted = _simulate_prepared(params, prep, dead, zero, bias, start, end)
        default = helper.receive() if helper is not None else None
        if default is None:
            default = _simulate_prepared(*default_args)
        clean = fitted.usable
        errors.append((fitted.predicted - fitted.measured)[clean])
        errors_default.append((default.predicted - default.measured)[clean])
    e, e0 = np.concatenate(errors), np.concatenate(errors_default)
    return _rms(e), _rms(e0), len(e)


def noise_floor(recordings, quasi_static) -> float:
    """
    Measurement noise std, m, from second differences of the quasi-static samples.

    For white noise of std sigma, ``x[k+1] - 2 x[k] + x[k-1]`` has variance ``6 sigma^2``;
    on quasi-static samples the signal adds almost nothing to it.
    """
    parts = []
    for rec, quasi in zip(recordings, quasi_static):
        x = rec.contraction
        d2 = x[2:] - 2.0 * x[1:-1] + x[:-2]
        keep = quasi[1:-1] & quasi[2:] & quasi[:-2]
        parts.append(d2[keep])
    d2 = np.concatenate(parts) if parts else np.empty(0)
    return float(np.sqrt(np.mean(d2**2) / 6.0)) if len(d2) > 10 else float("nan")


# --- report ---------------------------------------------------------------------


def _shown(value: float, scale: float) -> str:
    if not math.isfinite(value):
        return "inf"
    return f"{value * scale:.4g}"


def report_table(result: IdentificationResult) -> str:
    """Return the per-quantity table and the errors, as plain text."""
    rows = [("parameter", "unit", "default", "fitted", "95% CI +-", "identifiable")]
    for e in result.estimates:
        rows.append(
            (
                e.name,
                e.unit,
                _shown(e.default, e.display),
                _shown(e.value, e.display),
                _shown(e.ci, e.display),
                "yes" if e.identifiable else "no",
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    lines += [
        "",
        f"training fit error (windows of {WINDOW:g} s): {result.training_rms * 1e3:.4f} mm RMS "
        f"(default set {result.training_rms_default * 1e3:.4f} mm), {result.samples} samples",
        f"held-out simulation error: {result.held_out_rms * 1e3:.4f} mm RMS "
        f"(default set {result.held_out_rms_default * 1e3:.4f} mm), "
        f"{result.held_out_samples} samples",
        f"noise floor (quasi-static samples): {result.noise_floor * 1e3:.4f} mm",
        f"confidence intervals: 95 %, from the Jacobian at the optimum, inflated "
        f"{result.residual_correlation_time:.1f}x for correlated residuals",
    ]
    for e in result.estimates:
        if not e.identifiable:
            lines.append(f"not identifiable: {e.name}: {e.reason}; kept at the default")
    for (a, b), r in sorted(result.correlations.items()):
        lines.append(f"correlated: {a} and {b} (r = {r:+.3f})")
    lines += [f"note: {n}" for n in result.notes]
    return "\n".join(lines)


def _plain(value):
    """Return numpy scalars and containers as plain Python (for YAML)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def report_dict(result: IdentificationResult) -> dict:
    """Return the report as plain data (side file), SI units; an undetermined interval is None."""
    return _plain(
        {
            "parameters": {
                e.name: {
                    "unit": "SI",
                    "default": e.default,
                    "value": e.value,
                    "ci95": e.ci if math.isfinite(e.ci) else None,
                    "identifiable": e.identifiable,
                    "reason": e.reason,
                    "at_bound": e.at_bound,
                    "description": e.description,
                }
                for e in result.estimates
            },
            "training_rms_m": result.training_rms,
            "training_rms_default_m": result.training_rms_default,
            "held_out_rms_m": result.held_out_rms,
            "held_out_rms_default_m": result.held_out_rms_default,
            "noise_floor_m": result.noise_floor,
            "samples": result.samples,
            "held_out_samples": result.held_out_samples,
            "windows": result.windows,
            "evaluations": result.evaluations,
            "seconds": result.seconds,
            "residual_correlation_time": result.residual_correlation_time,
            "correlations": [
                {"a": a, "b": b, "r": r} for (a, b), r in sorted(result.correlations.items())
            ],
            "dead_time_s": result.dead_time,
            "sensor_zero_m": result.sensor_zero,
            "notes": list(result.notes),
        }
    )


def params_yaml(p: RigParams, header: str = "") -> str:
    """``p`` in the layout ``params.load_params`` reads, with ``header`` as leading comments."""
    import yaml

    def plain(value):
        if isinstance(value, tuple):
            return [float(v) for v in value]
        return value

    data = {"name": p.name, "description": p.description}
    for section in ("valve", "regulator", "hall"):
        data[section] = {k: plain(v) for k, v in dataclasses.asdict(getattr(p, section)).items()}
    data["sensor_noise_std"] = p.sensor_noise_std
    for section in ("geometry", "muscle", "arm"):
        data[section] = {k: plain(v) for k, v in dataclasses.asdict(getattr(p, section)).items()}
    comment = (
        "".join(f"# {line}".rstrip() + "\n" for line in header.splitlines()) if header else ""
    )
    return comment + yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=99)
