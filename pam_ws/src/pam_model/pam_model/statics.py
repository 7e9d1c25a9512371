"""
Static equilibria of the arm and the feasibility check of a parameter set.

At rest (omega = 0, P = command) the elbow torque balance of ``dynamics`` reads

    F(P, x, 0) * r(theta) = g M sin(theta)

with F the muscle tension at rest (the fitted static map, see ``muscle``). These
functions solve it for x given P, for P given x, and scan 0..max_pressure for
the reachable range.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from pam_model.dynamics import ArmModel
from pam_model.muscle import FLOAT_MATH, static_force, tension
from pam_model.params import contraction_limits

MIN_USEFUL_STROKE = 1.0e-3  # m: a set whose arm cannot rise 1 mm off its rest pose holds no pose
_PRESSURE_SCAN = 121        # grid points over 0..max_pressure for the bracketing scans


class InfeasibleParams(ValueError):
    """The parameter set cannot hold the arm in any pose within the valve's range."""


@dataclass(frozen=True)
class Reach:
    """Statically reachable range over 0..max_pressure (m, rad, Pa)."""

    contraction_min: float
    contraction_max: float
    angle_min: float
    angle_max: float
    pressure_for_min: float
    pressure_for_max: float


def _angle(p, contraction: float) -> float:
    return float(p.geometry.angle_for_contraction(contraction))


def rest_torque(model: ArmModel, contraction: float, pressure: float) -> float:
    """Net elbow torque at rest, N m (positive opens the elbow): g M sin(theta) - F r."""
    theta = _angle(model.params, contraction)
    x, r = model.kinematics(theta)
    force = tension(model.muscle, pressure, x, 0.0, None, FLOAT_MATH)
    return model.gravity_moment * np.sin(theta) - force * r


def required_tension(p, contraction, payload: float = 0.0):
    """Muscle tension that holds the arm at rest at ``contraction``, N (vectorised)."""
    model = ArmModel(p, payload)
    theta = p.geometry.angle_for_contraction(contraction)
    return model.gravity_moment * np.sin(theta) / p.geometry.moment_arm(theta)


def _search_interval(p) -> tuple[float, float]:
    lo, hi = contraction_limits(p)
    margin = 1e-6
    return max(lo + margin, -0.05), min(hi - margin, p.muscle.stroke + 0.05)


def equilibrium_contraction(p, pressure: float, payload: float = 0.0) -> float:
    """Contraction (m) at which the arm rests under a constant muscle pressure (Pa)."""
    if not np.isfinite(pressure) or pressure < 0.0:
        raise ValueError(f"pressure must be a finite gauge pressure >= 0 Pa, got {pressure!r}")
    model = ArmModel(p, payload)
    lo, hi = _search_interval(p)
    f_lo, f_hi = rest_torque(model, lo, pressure), rest_torque(model, hi, pressure)
    if f_lo * f_hi > 0.0:
        raise InfeasibleParams(f"{p.name}: no rest pose at {pressure / 1e5:.3f} bar with payload "
                               f"{payload} kg inside contraction {lo:.4f}..{hi:.4f} m")
    return float(brentq(lambda x: rest_torque(model, x, pressure), lo, hi, xtol=1e-10))


def equilibrium_pressure(p, contraction: float, payload: float = 0.0) -> float:
    """
    Muscle pressure (Pa) that holds the arm at rest at ``contraction`` (m).

    Raises ValueError when no pressure in 0..max_pressure does (the lowest such
    pressure is returned if several do).
    """
    if not np.isfinite(contraction):
        raise ValueError(f"contraction must be finite, got {contraction!r}")
    lo, hi = _search_interval(p)
    if not lo <= contraction <= hi:
        raise ValueError(f"contraction {contraction} m is outside the geometry's reach "
                         f"{lo:.4f}..{hi:.4f} m")
    model = ArmModel(p, payload)
    pressures = np.linspace(0.0, p.valve.max_pressure, _PRESSURE_SCAN)
    # torque < 0 means the muscle out-pulls gravity: the pose is held from that pressure up
    torque = np.array([rest_torque(model, contraction, q) for q in pressures])
    if torque[0] <= 0.0:
        if torque[0] == 0.0:
            return 0.0
        raise ValueError(f"contraction {contraction * 100:.3f} cm is below the 0-bar rest pose "
                         f"of {p.name} (payload {payload} kg): not reachable")
    crossings = np.nonzero(torque <= 0.0)[0]
    if len(crossings) == 0:
        raise ValueError(f"contraction {contraction * 100:.3f} cm needs more than max_pressure "
                         f"{p.valve.max_pressure / 1e5:.2f} bar ({p.name}, payload {payload} kg)")
    i = crossings[0]
    return float(brentq(lambda q: rest_torque(model, contraction, q), pressures[i - 1],
                        pressures[i], xtol=1e-6))


def reachable_range(p, payload: float = 0.0) -> Reach:
    """
    Contraction and angle range the arm can hold at rest over 0..max_pressure.

    Raises
    ------
    InfeasibleParams
        If no pressure lifts the arm at least ``MIN_USEFUL_STROKE`` off its 0-bar rest pose.

    """
    pressures = np.linspace(0.0, p.valve.max_pressure, _PRESSURE_SCAN)
    contractions = np.array([equilibrium_contraction(p, q, payload) for q in pressures])
    i_max = int(np.argmax(contractions))
    x_min, x_max = float(contractions[0]), float(contractions[i_max])
    if x_max < max(x_min, 0.0) + MIN_USEFUL_STROKE:
        need = float(required_tension(p, max(x_min, 0.0), payload))
        have = (float(static_force(p.muscle, p.valve.max_pressure, max(x_min, 0.0)))
                * p.muscle.force_gain)
        raise InfeasibleParams(
            f"{p.name}: the arm cannot hold any pose: at {p.valve.max_pressure / 1e5:.1f} bar "
            f"it rests at {x_max * 100:.2f} cm contraction; holding it off its rest pose needs "
            f"{need:.0f} N of muscle tension and the fitted muscle gives {have:.0f} N there "
            f"(payload {payload} kg)")
    x_min = min(contractions)  # a weak muscle under load may rest below its 0-bar pose
    return Reach(contraction_min=float(x_min), contraction_max=x_max,
                 angle_min=_angle(p, x_max), angle_max=_angle(p, float(x_min)),
                 pressure_for_min=float(pressures[int(np.argmin(contractions))]),
                 pressure_for_max=float(pressures[i_max]))


def feasibility_report(p, payload: float = 0.0) -> str:
    """Human-readable reach of a parameter set, or why it has none (for logs and the CLI)."""
    try:
        reach = reachable_range(p, payload)
    except InfeasibleParams as exc:
        return f"INFEASIBLE: {exc}"
    lines = [f"{p.name} (payload {payload} kg): contraction "
             f"{reach.contraction_min * 100:.2f}..{reach.contraction_max * 100:.2f} cm, "
             f"elbow {np.degrees(reach.angle_min):.1f}..{np.degrees(reach.angle_max):.1f} deg "
             f"over 0..{p.valve.max_pressure / 1e5:.1f} bar"]
    for x in np.arange(0.005, reach.contraction_max, 0.005):
        pressure = equilibrium_pressure(p, float(x), payload)
        lines.append(f"  {x * 100:4.1f} cm: {pressure / 1e5:.2f} bar, "
                     f"tension {float(required_tension(p, float(x), payload)):.1f} N")
    return "\n".join(lines)


if __name__ == "__main__":  # python -m pam_model.statics [SET_OR_PATH] [PAYLOAD_KG]
    import sys

    from pam_model.params import load_params
    args = sys.argv[1:]
    print(feasibility_report(load_params(args[0] if args else "rig_default"),
                             float(args[1]) if len(args) > 1 else 0.0))
