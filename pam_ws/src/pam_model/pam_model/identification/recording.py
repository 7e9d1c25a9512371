"""
A recorded run as arrays, the command the valve applied, and the run prepared for the fit.

``Recording`` holds what ``pam identify fit`` reads from a bag; ``applied_timeline``
reconciles the setpoints with the valve's reported command; ``prepare`` turns a checked
recording into the zero-order-held command the windows integrate.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from pam_model.muscle import BAR
from pam_model.params import RigParams

DEFAULT_HELD_OUT = 0.2  # fraction of a run held out at its end when it names no held-out part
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
SEARCH_BACK = 256  # setpoints searched back for the one an observation shows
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


@dataclass
class Prepared:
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


def prepare(rec: Recording, base: RigParams) -> Prepared:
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
    return Prepared(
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
