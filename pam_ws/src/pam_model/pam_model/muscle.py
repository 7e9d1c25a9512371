"""
The muscle's force law: fitted static map, Lilly's passive terms, soft end stops.

Tension F (N, positive pulls = contracts) of the muscle at gauge pressure P (Pa),
contraction x (m, 0 = rest length, positive = shorter) and contraction rate v (m/s):

    F = g_F * F_active(P, x) - K_w(x) * x - B_w(|v|) * v - F_stop(x, v)

* ``F_active(P, x) = F_static(P, x) + K_mean(x) * x`` where the static map fitted to
  Tables 5.1-5.5 (``pam_model.muscle_fit``) is

      F_static(P, x) = softplus((x_free(P) - x) / C(P))

  ``x_free(P)`` is the unloaded contraction at P (the 0 kg row) and
  ``C(P) = c_stretch + s(P)`` the muscle's compliance (m/N); below x = 0 (stretched
  beyond rest length) the stiffness becomes the braid's 1/c_stretch whatever P;
  ``softplus`` (scale ``slack_force``) makes the muscle go slack instead of pushing.
  At rest the passive terms are the inflation/deflation mean, so ``F = F_static``:
  the fit holds with the passive terms present.
* ``K_w, B_w`` blend Lilly's inflation (eq. 1.2) and deflation (eq. 1.3) polynomials
  with weight ``w = (1 + tanh(dP/dt / blend_pressure_rate)) / 2``: w = 1 while the
  muscle is being inflated, 0 while deflated, 1/2 at constant pressure. (Blending on
  the pressure rate, as Lilly's terms are defined, keeps the passive system
  dissipative: blending on the contraction rate with K_d > K_i would be negative
  damping.)
  Arguments in cm and cm/s, K in N/m, B in N s/m (see README: N/cm would exceed the
  measured net force and make the active force rise with contraction).
* ``F_stop``: a soft stop beyond ``stroke`` (spring + damping ramped in over 1 mm),
  and end-stop damping while stretched below x = 0 (the stretch spring is C(0)).

Every function here takes plain floats or numpy arrays: one formula serves the
real-time plant (floats, no numpy per step) and the batch simulator (arrays).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pam_model.thesis import lilly

BAR = 1.0e5
CM = 1.0e-2
# m of penetration over which stop damping ramps in (keeps the force continuous)
STOP_RAMP = 1.0e-3
# m: the width over which the stiffness turns to the braid's 1/C(0) below x = 0
STRETCH_SMOOTHING = 1.0e-4


@dataclass(frozen=True)
class MuscleParams:
    """Muscle parameters; polynomial coefficients lowest power first, units in the names."""

    nominal_length: float = 0.20                  # m
    stroke: float = 0.05                          # m, 25 % of nominal length
    free_contraction_cm: tuple = (0.0, 0.0, 0.200503, 0.004602, -0.003337)   # x_free(P_bar), cm
    compliance_cm_per_N: tuple = (0.0, 0.0, 0.00153, -0.000216)              # s(P_bar), cm/N
    stretch_compliance: float = 5.0e-6            # m/N, C(0): braid at rest, nearly inextensible
    slack_force: float = 0.5                      # N, softplus scale of the slack transition
    force_gain: float = 1.0                       # multiplies F_active (model-mismatch studies)
    # Lilly's polynomials (eqs. 1.2/1.3, typed once in pam_model.thesis.lilly), read here as
    # N/m and N s/m
    stiffness_inflation: tuple = tuple(map(float, lilly.K_INFLATION.coef))   # K_i(x_cm), N/m
    stiffness_deflation: tuple = tuple(map(float, lilly.K_DEFLATION.coef))   # K_d(x_cm), N/m
    damping_inflation: tuple = tuple(map(float, lilly.B_INFLATION.coef))     # B_i(|v|_cm/s), N s/m
    damping_deflation: tuple = tuple(map(float, lilly.B_DEFLATION.coef))     # B_d(|v|_cm/s), N s/m
    damping_gain: float = 1.0                     # multiplies B (model-mismatch studies)
    blend_pressure_rate: float = 1.0e5            # Pa/s, inflation/deflation blend width (1 bar/s)
    stop_stiffness: float = 2.0e5                 # N/m beyond the stroke
    stop_damping: float = 1.0e3                   # N s/m in either end stop

    def validate(self, max_pressure: float = 6.0 * BAR) -> None:
        """Raise ValueError naming the first meaningless field (C(P) checked to max_pressure)."""
        positive = ("nominal_length", "stroke", "stretch_compliance", "slack_force", "force_gain",
                    "blend_pressure_rate", "stop_stiffness")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"muscle.{name} must be a finite number > 0, got {value!r}")
        for name in ("damping_gain", "stop_damping"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"muscle.{name} must be a finite number >= 0, got {value!r}")
        if self.stroke > self.nominal_length:
            raise ValueError("muscle.stroke cannot exceed muscle.nominal_length")
        for name in ("free_contraction_cm", "compliance_cm_per_N", "stiffness_inflation",
                     "stiffness_deflation", "damping_inflation", "damping_deflation"):
            coef = getattr(self, name)
            if len(coef) == 0 or not all(math.isfinite(c) for c in coef):
                raise ValueError(f"muscle.{name} must be a non-empty list of finite coefficients")
        pressures = np.linspace(0.0, max_pressure / BAR, 121)
        if np.any(_poly(self.compliance_cm_per_N, pressures) * CM
                  + self.stretch_compliance <= 0.0):
            raise ValueError("muscle compliance C(P) must stay > 0 "
                             f"for 0 <= P <= {max_pressure / BAR:g} bar")


def _poly(coefficients, value):
    """Horner evaluation, lowest power first; floats or arrays."""
    out = 0.0
    for c in reversed(coefficients):
        out = out * value + c
    return out


class _FloatMath:
    """The float backend (math module) of the force law."""

    sqrt = staticmethod(math.sqrt)
    sin = staticmethod(math.sin)
    cos = staticmethod(math.cos)
    tanh = staticmethod(math.tanh)
    exp = staticmethod(math.exp)
    log1p = staticmethod(math.log1p)
    abs = staticmethod(abs)
    maximum = staticmethod(max)
    minimum = staticmethod(min)


class _ArrayMath:
    """The numpy backend: same names, elementwise."""

    sqrt = staticmethod(np.sqrt)
    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    tanh = staticmethod(np.tanh)
    exp = staticmethod(np.exp)
    log1p = staticmethod(np.log1p)
    abs = staticmethod(np.abs)
    maximum = staticmethod(np.maximum)
    minimum = staticmethod(np.minimum)


FLOAT_MATH = _FloatMath()
ARRAY_MATH = _ArrayMath()


def backend_for(*values):
    """Pick the math backend that fits the arguments (arrays -> numpy)."""
    return ARRAY_MATH if any(isinstance(v, np.ndarray) for v in values) else FLOAT_MATH


def free_contraction(m: MuscleParams, pressure):
    """Unloaded equilibrium contraction x_free(P), m."""
    return _poly(m.free_contraction_cm, pressure / BAR) * CM


def compliance(m: MuscleParams, pressure):
    """Muscle compliance C(P) = c_stretch + s(P), m/N."""
    return m.stretch_compliance + _poly(m.compliance_cm_per_N, pressure / BAR) * CM


def softplus(z, scale, xm=FLOAT_MATH):
    """Smooth max(z, 0) with transition width ``scale`` (overflow-free)."""
    return xm.maximum(z, 0.0) + scale * xm.log1p(xm.exp(-xm.abs(z) / scale))


def unslackened_force(m: MuscleParams, pressure, contraction, xm=None):
    """Evaluate the static map before slack smoothing, N (negative where the muscle would push)."""
    xm = xm or backend_for(pressure, contraction)
    return unslackened_force_at(m, free_contraction(m, pressure), compliance(m, pressure),
                                contraction, xm)


def unslackened_force_at(m: MuscleParams, x_free, c, contraction, xm=FLOAT_MATH):
    """Evaluate ``unslackened_force`` from x_free(P) (m) and C(P) (m/N) already evaluated."""
    raw = (x_free - contraction) / c
    # stretched beyond rest length the braid, not the pressure, sets the stiffness
    return raw + ((1.0 / m.stretch_compliance - 1.0 / c)
                  * softplus(-contraction, STRETCH_SMOOTHING, xm))


def static_force(m: MuscleParams, pressure, contraction, xm=None):
    """Fitted static tension F_static(P, x), N (the force that holds a load at rest)."""
    xm = xm or backend_for(pressure, contraction)
    return softplus(unslackened_force(m, pressure, contraction, xm), m.slack_force, xm)


def stiffness_mean(m: MuscleParams, contraction):
    """K_mean(x) = (K_i + K_d) / 2, N/m (x in m; the polynomials take cm)."""
    x_cm = contraction / CM
    return 0.5 * (_poly(m.stiffness_inflation, x_cm) + _poly(m.stiffness_deflation, x_cm))


def inflation_weight(m: MuscleParams, pressure_rate, xm=None):
    """Return the blend weight w in [0, 1]: 1 inflating (dP/dt > 0), 0 deflating, 1/2 steady."""
    xm = xm or backend_for(pressure_rate)
    return 0.5 * (1.0 + xm.tanh(pressure_rate / m.blend_pressure_rate))


def _weight(inflating):
    """Blend weight for ``inflating``: True -> 1, False -> 0, None -> 1/2, a number -> itself."""
    if inflating is None:
        return 0.5
    if isinstance(inflating, (bool, np.bool_)):
        return 1.0 if inflating else 0.0
    return inflating


def passive_force(m: MuscleParams, contraction, contraction_rate, inflating=None, xm=None):
    """
    Lilly's passive K_w(x) x + B_w(|v|) v, N (opposes contraction and motion).

    ``inflating``: True/False selects eq. 1.2 / 1.3, None the mean (constant
    pressure), a number or array in [0, 1] is the blend weight w.
    """
    xm = xm or backend_for(contraction, contraction_rate)
    w = _weight(inflating)
    x_cm = contraction / CM
    v_cm = xm.abs(contraction_rate) / CM
    k = w * _poly(m.stiffness_inflation, x_cm) + (1.0 - w) * _poly(m.stiffness_deflation, x_cm)
    b = w * _poly(m.damping_inflation, v_cm) + (1.0 - w) * _poly(m.damping_deflation, v_cm)
    return k * contraction + m.damping_gain * b * contraction_rate


def stop_force(m: MuscleParams, contraction, contraction_rate, xm=None):
    """
    End-stop force, N, subtracted from the tension (positive resists contraction).

    Beyond the stroke: spring + damping. Below 0 (stretched) the stretch spring is
    already in C(0); only the damping is added here.
    """
    xm = xm or backend_for(contraction, contraction_rate)
    over = xm.maximum(contraction - m.stroke, 0.0)
    under = xm.maximum(-contraction, 0.0)
    ramp = xm.minimum((over + under) / STOP_RAMP, 1.0)
    return m.stop_stiffness * over + m.stop_damping * ramp * contraction_rate


def tension(m: MuscleParams, pressure, contraction, contraction_rate, inflating=None, xm=None):
    """Total muscle tension F(P, x, v), N (the formula in the module docstring)."""
    xm = xm or backend_for(pressure, contraction, contraction_rate)
    return tension_at(m, free_contraction(m, pressure), compliance(m, pressure), contraction,
                      contraction_rate, inflating, xm)


def tension_at(m: MuscleParams, x_free, c, contraction, contraction_rate, inflating=None,
               xm=FLOAT_MATH):
    """
    Evaluate ``tension`` from x_free(P) (m) and C(P) (m/N) already evaluated.

    For integrators that know the pressure in advance (``pam_model.identification``
    evaluates both for a whole run at once).
    """
    static = softplus(unslackened_force_at(m, x_free, c, contraction, xm), m.slack_force, xm)
    return (m.force_gain * (static + stiffness_mean(m, contraction) * contraction)
            - passive_force(m, contraction, contraction_rate, inflating, xm)
            - stop_force(m, contraction, contraction_rate, xm))
