"""
The parameter space of the fit: which quantities, their bounds, and the set they make.

``ParameterSpace`` maps normalised coordinates ``q = (theta - default) / reference`` to
the quantities theta (SI) and theta to a validated ``RigParams``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pam_model.muscle import BAR, CM
from pam_model.params import RigParams

FREE_KNOTS = 3  # x_free fitted at 1/3, 2/3, 3/3 of max_pressure
COMPLIANCE_KNOTS = 2  # s fitted at 1/2, 2/2 of max_pressure
# quantities a force scale moves together: with one payload, scaling the muscle's force and
# the forearm's weight, inertia and damping by one factor changes nothing measurable
FORCE_GROUP = ("force_gain", "damping_gain", "joint_damping", "gravity_moment", "forearm_inertia")


@dataclass(frozen=True)
class Quantity:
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


def _knots(max_pressure: float, count: int) -> np.ndarray:
    """Knot pressures in bar: count evenly spaced up to max_pressure (e.g. 2, 4, 6 bar)."""
    return max_pressure / BAR * np.arange(1, count + 1) / count


def _map_quantities(base: RigParams, free_knots, comp_knots) -> list:
    """(Quantity, default) of the static map's knots: x_free and s(P)."""
    m = base.muscle
    out = []
    for p_bar in free_knots:
        # reference 1 mm, not the value: known to +-0.25 mm is known, +-2 mm is not
        out.append((Quantity(
            f"free_contraction_{p_bar:g}bar", "mm", 1e3, 10, 1e-3, 0.0, 0.1,
            description=f"unloaded contraction at {p_bar:g} bar", absolute=True,
        ), polynomial(m.free_contraction_cm, p_bar) * CM))
    for p_bar in comp_knots:
        out.append((Quantity(
            f"compliance_{p_bar:g}bar", "mm/N", 1e3, 1, 1e-5, 0.0, 2e-3,
            description=f"pressure-dependent compliance s(P) at {p_bar:g} bar",
        ), polynomial(m.compliance_cm_per_N, p_bar) * CM))
    return out


def _dynamic_quantities(base: RigParams) -> list:
    """(Quantity, default) of the force law, the arm, the regulator, the timing and the zero."""
    m, arm, reg = base.muscle, base.arm, base.regulator
    gravity_moment = arm.gravity * arm.forearm_mass * arm.com_distance
    # name, unit, display, priority, floor, lower, upper, description; default
    rows = [
        ("hysteresis_gain", "", 1.0, 4, 1.0, -30.0, 30.0,
         "scale of the inflation/deflation stiffness difference", 1.0),
        ("force_gain", "", 1.0, 3, 0.1, 0.2, 5.0, "muscle force gain", m.force_gain),
        ("damping_gain", "", 1.0, 2, 0.5, 0.0, 30.0, "scale of Lilly's muscle damping",
         m.damping_gain),
        ("joint_damping", "N m s/rad", 1.0, 6, 0.02, 0.0, 3.0, "elbow damping",
         arm.joint_damping),
        ("gravity_moment", "N m", 1.0, 5, 0.01, 1e-3, 50.0,
         "forearm's gravity moment g m d_c (without payload)", gravity_moment),
        ("forearm_inertia", "kg m^2", 1.0, 6, 1e-3, 1e-5, 5.0,
         "forearm's inertia about the elbow (without payload)", arm.forearm_inertia),
        ("time_constant", "ms", 1e3, 8, 5e-3, 2e-3, 1.0, "regulator lag", reg.time_constant),
        ("slew_rate", "bar/s", 1.0 / BAR, 7, 1e5, 1e5, 5e7, "regulator slew limit",
         reg.slew_rate),
        # negative: the samples' stamps run late against the setpoints' receipt times
        ("dead_time", "ms", 1e3, 7, 0.01, -0.02, 0.2,
         "setpoint receipt to valve (tracker: latency)", 0.0),
    ]
    out = [(Quantity(*row[:7], description=row[7]), row[8]) for row in rows]
    out.append((Quantity("sensor_zero", "mm", 1e3, 9, 1e-3, -0.02, 0.02, simulated=False,
                         description="measured minus true contraction"), 0.0))
    return out


class ParameterSpace:
    """Maps normalised coordinates q <-> quantities theta (SI) <-> a RigParams."""

    def __init__(self, base: RigParams):
        self.base = base
        m = base.muscle
        p_max = base.valve.max_pressure
        self.free_knots = _knots(p_max, FREE_KNOTS)
        self.comp_knots = _knots(p_max, COMPLIANCE_KNOTS)
        k_i, k_d = padded(m.stiffness_inflation, m.stiffness_deflation)
        self.stiffness_mean, self.stiffness_half = 0.5 * (k_i + k_d), 0.5 * (k_d - k_i)
        q = _map_quantities(base, self.free_knots, self.comp_knots) + _dynamic_quantities(base)
        # the pressure neighbourhood (Pa) a run must hold to tell each knot
        self.coverage = {}
        for prefix, knots in (("free_contraction", self.free_knots),
                              ("compliance", self.comp_knots)):
            spacing = knots[0]
            for p_bar in knots:
                self.coverage[f"{prefix}_{p_bar:g}bar"] = (
                    (p_bar - 0.5 * spacing) * BAR,
                    min(p_bar + 0.5 * spacing, p_max / BAR) * BAR,
                )
        self.quantities = [item[0] for item in q]
        self.names = [item.name for item in self.quantities]
        self.default = np.array([item[1] for item in q], dtype=float)
        self.reference = np.array([
            item.floor if item.absolute else max(abs(v), item.floor)
            for item, v in zip(self.quantities, self.default)
        ])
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
            [theta[..., j] / max(polynomial(default, p) * CM, 1e-12) for p, j in used], axis=-1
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
        return float(polynomial(coefficients, float(p_bar[:-3])) * CM)

    def stiffness(self, h) -> tuple[tuple, tuple]:
        """(stiffness_inflation, stiffness_deflation) for hysteresis gain h."""
        h = np.asarray(h)
        inflation = tuple(k - h * d for k, d in zip(self.stiffness_mean, self.stiffness_half))
        deflation = tuple(k + h * d for k, d in zip(self.stiffness_mean, self.stiffness_half))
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


def polynomial(coefficients, value):
    """Evaluate ``coefficients`` (lowest power first; floats or arrays) at ``value`` (Horner)."""
    coefficients = list(coefficients)
    out = coefficients[-1]
    for c in reversed(coefficients[:-1]):
        out = out * value + c
    return out


def padded(a, b):
    n = max(len(a), len(b))
    return (
        np.array(list(a) + [0.0] * (n - len(a)), float),
        np.array(list(b) + [0.0] * (n - len(b)), float),
    )


def _floats(values) -> tuple:
    return tuple(float(v) for v in values)
