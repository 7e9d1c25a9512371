"""
Trajectories for the tracker, as joint_trajectory_controller takes them, and safer.

A request (``TrajectoryRequest``: one joint, ``muscle`` in m of contraction or
``elbow`` in rad, points with times from the start and positions, optionally
velocities and accelerations) is checked (``validate``: every rejection of the
contract's list raises ``TrajectoryRejected`` with the reason), interpolated
from the tracker's desired state where it takes over (``interpolate``):

- positions only: a quintic spline through the points (C4 inside), from the
  desired position, rate and acceleration at the start, at rest at the end;
- with velocities: cubic Hermite between the points (as JTC), the first segment
  a quintic that leaves the start state and meets the next segment's
  acceleration;
- with accelerations: a quintic per segment (C2), from the start state.

An ``elbow`` trajectory is interpolated in the angle and mapped to contraction
through the arm's geometry (``pam_model.kinematics``). The result is tabulated
on the feedforward's 1 ms grid (``references.Tabulated``) and held at the last
point after its end. ``check_motion`` says whether the muscle can make it (the
inverse model's pressure within [0, max_pressure], its rate within the
regulator's slew, the lag-compensating command within the valve's range);
``stretched`` slows a request uniformly (``infeasible: slow_down``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.interpolate import make_interp_spline

from .feedforward import GRID_STEP, nonlinear_feedforward
from .references import Tabulated

JOINTS = ("muscle", "elbow")
STROKE_MARGIN = 0.2e-3          # m a position may lie beyond the reachable stroke (ADC steps)
COMMAND_MARGIN = 0.02           # of max_pressure the lag-compensating command may leave its range
SLEW_MARGIN = 0.05              # of the slew rate the pressure's rate may exceed it
SLOW_DOWN_FACTORS = tuple(1.15 ** k for k in range(1, 21))   # up to ~16x slower
MAX_DURATION = 600.0            # s: the 1 ms tables of longer trajectories would be too large
# A trajectory's work grows with its points and its bytes: bounded before any is decoded
# (a 524,274-point, 16.8 MB one held the tracker at 100 % CPU for 25 s, issue 20).
MAX_POINTS = 10_000             # 16.7 ms apart over a minute; a spline needs far fewer
MAX_MESSAGE_BYTES = 1 << 20     # serialised JointTrajectory: 10,000 points with rates fit


class TrajectoryRejected(ValueError):
    """A trajectory cannot be followed; the message says why (one line)."""


@dataclass(frozen=True)
class TrajectoryPoint:
    """One point: time from the start (s) and the joint's position, rate, acceleration (SI)."""

    time: float
    position: float
    velocity: float | None = None
    acceleration: float | None = None


@dataclass(frozen=True)
class TrajectoryRequest:
    """
    A trajectory as received (``trajectory_msgs/JointTrajectory``, checked by ``validate``).

    Attributes
    ----------
    joint_names : tuple of str
        Should be exactly one of ``JOINTS``.
    points : tuple
        ``(time s, positions, velocities, accelerations)`` per point, the last three
        sequences of float as in the message (empty when not given).
    stamp_ns : int
        ``header.stamp``, ns since the epoch; 0: start when the tracker can.
    received_ns : int
        When the tracker received it, ns since the epoch (the goal's stamp for stamp 0).

    """

    joint_names: tuple
    points: tuple
    stamp_ns: int = 0
    received_ns: int = 0

    @property
    def goal_stamp_ns(self) -> int:
        """Return its goal status's stamp: ``header.stamp`` when set, else the receipt time."""
        return self.stamp_ns if self.stamp_ns else self.received_ns


@dataclass(frozen=True)
class Trajectory:
    """A validated trajectory of one joint: its points (times from the start, s)."""

    joint: str
    points: tuple
    stamp_ns: int = 0

    @property
    def duration(self) -> float:
        return self.points[-1].time

    @property
    def has_velocities(self) -> bool:
        return self.points[0].velocity is not None

    @property
    def has_accelerations(self) -> bool:
        return self.points[0].acceleration is not None

    def key(self) -> tuple:
        """Return what makes two trajectories the same motion (for repetition learning)."""
        return (self.joint,) + tuple((round(p.time, 6), round(p.position, 7),
                                      None if p.velocity is None else round(p.velocity, 6),
                                      None if p.acceleration is None else round(p.acceleration, 6))
                                     for p in self.points)

    def after(self, start: float) -> "Trajectory":
        """Return it without the points at or before ``start`` s from its start (the past)."""
        return replace(self, points=tuple(p for p in self.points if p.time > start))

    def stretched(self, factor: float) -> "Trajectory":
        """Return it ``factor`` times slower (times x f, rates / f, accelerations / f^2)."""
        return replace(self, points=tuple(TrajectoryPoint(
            p.time * factor, p.position,
            None if p.velocity is None else p.velocity / factor,
            None if p.acceleration is None else p.acceleration / factor ** 2)
            for p in self.points))


def check_size(points: int, message_bytes: int | None = None) -> None:
    """
    Refuse a trajectory of more than ``MAX_POINTS`` points or ``MAX_MESSAGE_BYTES`` bytes.

    Parameters
    ----------
    points : int
        Its point count (the node reads it from the serialised message's header).
    message_bytes : int, optional
        Its serialised size, bytes.

    Raises
    ------
    TrajectoryRejected
        With the limit it exceeds.

    """
    if message_bytes is not None and message_bytes > MAX_MESSAGE_BYTES:
        raise TrajectoryRejected(f"message of {message_bytes:,} bytes is larger than the "
                                 f"{MAX_MESSAGE_BYTES:,} bytes a trajectory may take")
    if points > MAX_POINTS:
        raise TrajectoryRejected(f"{points:,} points are more than the {MAX_POINTS:,} a "
                                 "trajectory may have")


def validate(request: TrajectoryRequest, reach, geometry, now_ns: int) -> Trajectory:
    """
    Check a request against the contract's rejection list; return the trajectory.

    Parameters
    ----------
    request : TrajectoryRequest
        What was received.
    reach : pam_model.statics.Reach
        The contraction (and angle) range the muscle reaches over 0..max_pressure.
    geometry : pam_model.kinematics.ArmGeometry
        For ``elbow`` positions.
    now_ns : int
        Wall time now, ns since the epoch (a start entirely in the past is refused).

    Raises
    ------
    TrajectoryRejected
        With the reason: no points, too many points (``check_size``), wrong or several
        joint names, NaN/inf, times not strictly increasing, mismatched sizes, a start
        entirely in the past, positions outside the reachable stroke, a last point not at
        rest, too long.

    """
    check_size(len(request.points))
    names = tuple(request.joint_names)
    if len(names) != 1 or names[0] not in JOINTS:
        raise TrajectoryRejected(f"joint_names must be exactly one of {', '.join(JOINTS)}, "
                                 f"got {list(names)}")
    joint = names[0]
    if not request.points:
        raise TrajectoryRejected("no points")
    points, previous = [], -math.inf
    sizes = None
    for i, (time_s, positions, velocities, accelerations) in enumerate(request.points):
        shape = (len(positions), len(velocities), len(accelerations))
        if shape[0] != 1 or shape[1] not in (0, 1) or shape[2] not in (0, 1):
            raise TrajectoryRejected(f"point {i}: one joint needs 1 position and 0 or 1 velocity "
                                     f"and acceleration, got sizes {shape}")
        if sizes is not None and shape != sizes:
            raise TrajectoryRejected(f"point {i}: sizes {shape} differ from the first point's "
                                     f"{sizes} (give velocities and accelerations for every "
                                     "point or none)")
        if shape[2] and not shape[1]:
            raise TrajectoryRejected(f"point {i}: accelerations need velocities")
        sizes = shape
        values = (time_s, *positions, *velocities, *accelerations)
        if not all(math.isfinite(v) for v in values):
            raise TrajectoryRejected(f"point {i}: not finite: {list(values)}")
        if time_s < 0.0 or time_s <= previous:
            raise TrajectoryRejected(f"point {i}: time_from_start {time_s:g} s does not strictly "
                                     f"increase (previous {previous:g} s)")
        previous = time_s
        points.append(TrajectoryPoint(time_s, positions[0], velocities[0] if velocities else None,
                                      accelerations[0] if accelerations else None))
    last = points[-1]
    if last.time > MAX_DURATION:
        raise TrajectoryRejected(f"lasts {last.time:g} s, longer than {MAX_DURATION:g} s")
    if (last.velocity or 0.0) != 0.0 or (last.acceleration or 0.0) != 0.0:
        raise TrajectoryRejected("the last point is held: its velocity and acceleration must be 0")
    if request.stamp_ns and request.stamp_ns + round(last.time * 1e9) <= now_ns:
        raise TrajectoryRejected(f"starts entirely in the past (it ended "
                                 f"{(now_ns - request.stamp_ns) * 1e-9 - last.time:.3f} s ago)")
    for i, point in enumerate(points):
        x = _contraction(joint, point.position, geometry)
        low, high = reach.contraction_min, reach.contraction_max
        if not low - STROKE_MARGIN <= x <= high + STROKE_MARGIN:
            if joint == "elbow":  # in the unit the user gave: contracting flexes (less angle)
                most, least = (geometry.angle_for_contraction(c) for c in (high, low))
                raise TrajectoryRejected(
                    f"point {i}: elbow angle {point.position:.4g} rad "
                    f"({math.degrees(point.position):.1f} deg) is outside the reachable range "
                    f"{most:.4f}..{least:.4f} rad ({math.degrees(most):.1f}.."
                    f"{math.degrees(least):.1f} deg)")
            raise TrajectoryRejected(
                f"point {i}: contraction {x * 1e3:.2f} mm is outside the reachable stroke "
                f"{low * 1e3:.2f}..{high * 1e3:.2f} mm")
    return Trajectory(joint, tuple(points), request.stamp_ns)


def _contraction(joint: str, position: float, geometry) -> float:
    if joint == "muscle":
        return position
    try:
        return float(geometry.contraction_for_angle(float(position)))
    except ValueError as exc:
        raise TrajectoryRejected(f"elbow angle {position:g} rad: {exc}") from None


# --- interpolation --------------------------------------------------------------------

def quintic(h: float, start, end) -> np.ndarray:
    """
    Return the coefficients (lowest power first) of the quintic over [0, h] meeting the ends.

    Parameters
    ----------
    h : float
        Segment duration, s (> 0).
    start, end : tuple
        (position, rate, acceleration) at 0 and at h.

    """
    p0, v0, a0 = start
    p1, v1, a1 = end
    c0, c1, c2 = p0, v0, 0.5 * a0
    rhs = np.array([p1 - (c0 + c1 * h + c2 * h * h), v1 - (c1 + 2 * c2 * h), a1 - 2 * c2])
    m = np.array([[h ** 3, h ** 4, h ** 5], [3 * h ** 2, 4 * h ** 3, 5 * h ** 4],
                  [6 * h, 12 * h ** 2, 20 * h ** 3]])
    return np.concatenate([[c0, c1, c2], np.linalg.solve(m, rhs)])


def _poly(coefficients, tau):
    """(p, p', p'') of a polynomial (lowest power first) at tau."""
    c = np.asarray(coefficients, float)
    powers = np.arange(len(c))
    p = np.polynomial.polynomial.polyval(tau, c)
    d1 = np.polynomial.polynomial.polyval(tau, (c * powers)[1:])
    d2 = np.polynomial.polynomial.polyval(tau, (c * powers * (powers - 1))[2:])
    return p, d1, d2


def _hermite_acceleration(h: float, p0, v0, p1, v1) -> float:
    """Return the acceleration at the start of the cubic Hermite segment (p0, v0) -> (p1, v1)."""
    return (6.0 * (p1 - p0) / h - 4.0 * v0 - 2.0 * v1) / h


def _sample_joint(knots, values, rates, accelerations, start_state, t):
    """Joint (q, q', q'') at times ``t`` (s from the start) through the knots (see the module)."""
    q0, w0, a0 = start_state
    times = np.concatenate([[0.0], knots])
    q = np.empty_like(t)
    w = np.empty_like(t)
    a = np.empty_like(t)
    if rates is None:
        spline = make_interp_spline(times, np.concatenate([[q0], values]), k=5,
                                    bc_type=([(1, w0), (2, a0)], [(1, 0.0), (2, 0.0)]))
        inside = np.clip(t, 0.0, times[-1])
        return spline(inside), spline(inside, 1), spline(inside, 2)
    ends = [(q0, w0, a0)]
    n = len(knots)
    for i in range(n):
        if accelerations is not None:
            acc = accelerations[i]
        elif i + 1 < n:      # meet the next Hermite segment's start acceleration
            acc = _hermite_acceleration(times[i + 2] - times[i + 1], values[i], rates[i],
                                        values[i + 1], rates[i + 1])
        else:
            acc = 0.0
        ends.append((values[i], rates[i], acc))
    segment = np.clip(np.searchsorted(times, t, side="right") - 1, 0, n - 1)
    for i in range(n):
        mask = segment == i
        if not np.any(mask):
            continue
        h = times[i + 1] - times[i]
        tau = np.clip(t[mask] - times[i], 0.0, h)
        if accelerations is None and i > 0:      # cubic Hermite, as JTC
            (p0, v0, _), (p1, v1, _) = ends[i], ends[i + 1]
            c = np.array([p0, v0, (3 * (p1 - p0) / h - 2 * v0 - v1) / h,
                          (2 * (p0 - p1) / h + v0 + v1) / h ** 2])
        else:
            c = quintic(h, ends[i], ends[i + 1])
        q[mask], w[mask], a[mask] = _poly(c, tau)
    return q, w, a


def joint_state_of(joint: str, state, geometry) -> tuple[float, float, float]:
    """Return the joint's (q, q', q'') for a contraction state (x, xdot, xddot)."""
    if joint == "muscle":
        return tuple(float(v) for v in state)
    x, v, acc = state
    theta = float(geometry.angle_for_contraction(float(x)))
    r = geometry.moment_arm(theta)
    dr = (geometry.a * geometry.b * math.cos(theta) - r * r) / geometry.length_for_angle(theta)
    omega = -v / r
    return theta, omega, -(acc + dr * omega * omega) / r


def contraction_of(joint: str, q, w, a, geometry):
    """Return (x, xdot, xddot) arrays of a joint motion (q, q', q'')."""
    if joint == "muscle":
        return q, w, a
    q = np.asarray(q, float)
    r = geometry.moment_arm(q)
    dr = (geometry.a * geometry.b * np.cos(q) - r * r) / geometry.length_for_angle(q)
    return geometry.contraction_for_angle(q), -r * w, -dr * w * w - r * a


def interpolate(trajectory: Trajectory, start_state, geometry, step: float = GRID_STEP):
    """
    Return the motion (``Tabulated``, on the motion's own time from its start) of a trajectory.

    Parameters
    ----------
    trajectory : Trajectory
        Its point times are from the motion's start (the points after it).
    start_state : tuple
        The tracker's desired contraction (x, xdot, xddot) at the start, SI units.
    geometry : pam_model.kinematics.ArmGeometry
        For ``elbow`` trajectories.
    step : float
        Grid, s.

    """
    points = trajectory.points
    knots = np.array([p.time for p in points])
    values = np.array([p.position for p in points])
    rates = np.array([p.velocity for p in points]) if trajectory.has_velocities else None
    accelerations = (np.array([p.acceleration for p in points])
                     if trajectory.has_accelerations else None)
    joint_start = joint_state_of(trajectory.joint, start_state, geometry)
    t = np.arange(int(math.ceil(knots[-1] / step)) + 1) * step
    q, w, a = _sample_joint(knots, values, rates, accelerations, joint_start, t)
    x, v, acc = contraction_of(trajectory.joint, q, w, a, geometry)
    return Tabulated.of(step, x, v, acc)


# --- feasibility ------------------------------------------------------------------------

@dataclass
class MotionCheck:
    """What ``check_motion`` found; ``problems`` is empty when the muscle can make it."""

    table: object                    # FeedforwardTable of the motion (clipped to the valve)
    problems: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def check_motion(params, motion: Tabulated, reach, max_pressure: float) -> MotionCheck:
    """
    Check that the muscle can make ``motion``; return the check with its feedforward table.

    The path stays in the reachable stroke; the inverse model's muscle pressure stays
    in [0, max_pressure] (0 bar away from the rest pose means the arm would have to be
    pulled down), its rate over the regulator's time constant within its slew rate, and
    the command that makes the regulator's lag deliver it within the valve's range (with
    small margins).
    """
    x = np.asarray(motion.x)
    check = MotionCheck(table=None)
    low, high = float(x.min()), float(x.max())
    if low < reach.contraction_min - STROKE_MARGIN or high > reach.contraction_max + STROKE_MARGIN:
        check.problems.append(
            f"the interpolated path spans {low * 1e3:.2f}..{high * 1e3:.2f} mm, outside the "
            f"reachable stroke {reach.contraction_min * 1e3:.2f}.."
            f"{reach.contraction_max * 1e3:.2f} mm")
        return check
    limited = params.with_changes(valve=replace(params.valve, max_pressure=max_pressure))
    table = nonlinear_feedforward(limited, motion, max_pressure)
    check.table = table
    pressure = np.asarray(table.muscle_pressure)
    away = x > reach.contraction_min + STROKE_MARGIN
    if np.any(pressure >= max_pressure * (1.0 - 1e-9)):
        check.problems.append(f"the muscle would need more than {max_pressure / 1e5:.2f} bar")
    elif np.any((pressure <= 1.0) & away[:pressure.size]):
        check.problems.append("the arm would have to be pulled down faster than it falls at 0 bar")
    rate = _sustained_rate(pressure, table.step, params.regulator.time_constant)
    slew = float(params.regulator.slew_rate)
    if rate > slew * (1.0 + SLEW_MARGIN):
        check.problems.append(f"the muscle pressure would change at {rate / 1e5:.1f} bar/s, "
                              f"faster than the valve's {slew / 1e5:.1f} bar/s")
    raw = _unclipped_command(params, table)
    margin = COMMAND_MARGIN * max_pressure
    if raw.min() < -margin or raw.max() > max_pressure + margin:
        check.problems.append(
            f"the valve's lag would need commands of {raw.min() / 1e5:.2f}..{raw.max() / 1e5:.2f} "
            f"bar, outside 0..{max_pressure / 1e5:.2f} bar")
    return check


def _sustained_rate(pressure: np.ndarray, step: float, window: float) -> float:
    """
    Return the largest rate of ``pressure`` (Pa, sampled every ``step`` s) over ``window`` s.

    The regulator slews at its limit only while the gap to its command persists: a step of
    the required pressure shorter than its time constant (the steep rise off the 0-bar rest
    pose, a switch of the hysteresis branch) is caught up within it, so the rate that counts
    is the change over the regulator's time constant.
    """
    n = max(1, int(round(window / step)))
    if pressure.size <= n:
        return float(abs(pressure[-1] - pressure[0])) / (step * max(1, pressure.size - 1))
    return float(np.max(np.abs(pressure[n:] - pressure[:-n]))) / (n * step)


def _unclipped_command(params, table) -> np.ndarray:
    """Return the lag-compensating command along a table's muscle pressure, unclipped, Pa."""
    tau = params.regulator.time_constant
    pressure = np.asarray(table.muscle_pressure, float)
    lead = np.clip(tau * np.gradient(pressure, table.step), -tau * params.regulator.slew_rate,
                   tau * params.regulator.slew_rate)
    return pressure + lead
