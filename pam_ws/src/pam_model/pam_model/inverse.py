"""
Model inversion along a trajectory: the chain the tracker's feedforward composes.

desired contraction (x, xdot, xddot) -> elbow angle, rate, acceleration (cosine law)
-> muscle tension the forearm needs (torque balance of ``dynamics``) -> muscle
pressure (inverting the fitted static map of ``muscle`` plus Lilly's passive terms)
-> valve command that makes the regulator (lag + slew) produce that pressure.
"""
from __future__ import annotations

import numpy as np

from pam_model import muscle as muscle_law
from pam_model.dynamics import ArmModel
from pam_model.muscle import ARRAY_MATH, FLOAT_MATH

# m/s: the contraction speed over which "inflating" is inferred from xdot's sign
QUASI_STATIC_SPEED = 1.0e-3
_BISECTIONS = 42  # halvings of [0, max_pressure]: 6e5 Pa / 2^42 ~ 1e-7 Pa


def _as_float_or_array(value, like):
    return float(value) if np.ndim(like) == 0 else value


def angle_trajectory(p, x, xdot, xddot):
    """
    (theta, omega, alpha) of the elbow for a contraction trajectory (rad, rad/s, rad/s^2).

    From x = rest - l(theta), xdot = -r omega, xddot = -r' omega^2 - r alpha,
    with r = a b sin(theta) / l and r' = dr/dtheta = (a b cos(theta) - r^2) / l.
    """
    g = p.geometry
    theta = np.asarray(g.angle_for_contraction(x), dtype=float)
    length = g.length_for_angle(theta)
    r = g.moment_arm(theta)
    omega = -np.asarray(xdot, dtype=float) / r
    dr = (g.a * g.b * np.cos(theta) - r ** 2) / length
    alpha = -(np.asarray(xddot, dtype=float) + dr * omega ** 2) / r
    return theta, omega, alpha


def tension_for_motion(p, x, xdot, xddot, payload: float = 0.0):
    """Muscle tension (N) the forearm needs to follow (x, xdot, xddot) (vectorised)."""
    model = ArmModel(p, payload)
    theta, omega, alpha = angle_trajectory(p, x, xdot, xddot)
    r = p.geometry.moment_arm(theta)
    torque_needed = (model.gravity_moment * np.sin(theta) - p.arm.joint_damping * omega
                     - model.inertia * alpha)
    return torque_needed / r


def pressure_for_static_force(m, contraction, force, max_pressure):
    """
    Find the pressure (Pa) at which the static map gives ``force`` at ``contraction``.

    Clipped to [0, max_pressure]. Solves the unslackened map
    (``muscle.unslackened_force``): it differs from ``static_force`` by at most
    ``slack_force * ln 2`` (0.35 N) near zero tension and keeps the answer
    continuous where the muscle would have to push (a negative target gives the
    pressure at which it is already slack by that much, not a jump to 0 bar).
    Bisection on the monotone branch, vectorised over arrays.
    """
    if np.ndim(contraction) == 0 and np.ndim(force) == 0:
        return _scalar_pressure_for_static_force(m, float(contraction), float(force), max_pressure)
    x = np.asarray(contraction, dtype=float)
    target = np.asarray(force, dtype=float)
    lo = np.zeros(np.broadcast(x, target).shape)
    hi = np.full_like(lo, max_pressure)

    def short(pressure):  # > 0 where the muscle at this pressure cannot yet hold the target
        return target - muscle_law.unslackened_force(m, pressure, x, ARRAY_MATH)

    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        below = short(mid) > 0.0
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    pressure = 0.5 * (lo + hi)
    pressure = np.where(short(np.zeros_like(lo)) <= 0.0, 0.0, pressure)
    return np.where(short(np.full_like(lo, max_pressure)) > 0.0, max_pressure, pressure)


def _scalar_pressure_for_static_force(m, x: float, force: float, max_pressure: float) -> float:
    """Solve as ``pressure_for_static_force`` with floats only, for per-sample callers."""
    target = force

    def short(pressure):
        return target - muscle_law.unslackened_force(m, pressure, x, FLOAT_MATH)

    if short(0.0) <= 0.0:
        return 0.0
    if short(max_pressure) > 0.0:
        return max_pressure
    lo, hi = 0.0, max_pressure
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        if short(mid) > 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def pressure_for_motion(p, x, xdot, xddot, inflating: bool | None = None, payload: float = 0.0):
    """
    Compute the muscle pressure (Pa) that makes the plant follow the contraction trajectory.

    Parameters
    ----------
    p : RigParams
        The rig's parameters.
    x, xdot, xddot : float or array
        Desired contraction (m), its rate (m/s) and acceleration (m/s^2).
    inflating : bool or None
        Lilly branch of the passive terms: True = inflation (eq. 1.2), False =
        deflation (eq. 1.3), None = by the sign of xdot (quasi-statically the
        pressure rises while the muscle contracts), blended over ``QUASI_STATIC_SPEED``.
    payload : float
        Tip payload, kg.

    Returns
    -------
    float or numpy.ndarray
        Pressure in Pa, clipped to [0, max_pressure] (compare with the limits to
        count saturation).

    """
    x_arr = np.asarray(x, dtype=float)
    v = np.asarray(xdot, dtype=float)
    if not (np.all(np.isfinite(x_arr)) and np.all(np.isfinite(v)) and np.all(np.isfinite(xddot))):
        raise ValueError("trajectory contains NaN or infinite values")
    m = p.muscle
    tension = tension_for_motion(p, x_arr, v, xddot, payload)
    if np.ndim(tension) == 0:  # scalar call: float math all the way
        x_arr, v, tension = float(x_arr), float(v), float(tension)
        xm = FLOAT_MATH
    else:
        xm = ARRAY_MATH
    weight = 0.5 * (1.0 + xm.tanh(v / QUASI_STATIC_SPEED)) if inflating is None else inflating
    passive = muscle_law.passive_force(m, x_arr, v, weight, xm)
    stop = muscle_law.stop_force(m, x_arr, v, xm)
    active = (tension + passive + stop) / m.force_gain
    static = active - muscle_law.stiffness_mean(m, x_arr) * x_arr
    pressure = pressure_for_static_force(m, x_arr, static, p.valve.max_pressure)
    return _as_float_or_array(pressure, np.broadcast(x, xdot, xddot))


def command_for_pressure_trajectory(p, t, pressure):
    """
    Valve command (Pa) whose regulator output follows ``pressure`` sampled at times ``t``.

    Inverts the lag, ``u = P + tau dP/dt`` (dP/dt by second-order differences),
    limits ``|u - P|`` to ``tau * slew_rate`` (beyond it the regulator is slewing
    anyway) and clips to [0, max_pressure].
    """
    t = np.asarray(t, dtype=float)
    pressure = np.asarray(pressure, dtype=float)
    if t.ndim != 1 or t.shape != pressure.shape or len(t) < 2:
        raise ValueError("t and pressure must be 1-D arrays of the same length >= 2")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(pressure))):
        raise ValueError("t or pressure contains NaN or infinite values")
    if np.any(np.diff(t) <= 0.0):
        raise ValueError("t must be strictly increasing")
    tau = p.regulator.time_constant
    lead = np.clip(tau * np.gradient(pressure, t), -tau * p.regulator.slew_rate,
                   tau * p.regulator.slew_rate)
    return np.clip(pressure + lead, 0.0, p.valve.max_pressure)
