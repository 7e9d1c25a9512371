"""
Section 3.3.1: the lifting-muscle model and its linearisation, literally.

Units are the thesis's: contraction x in cm, its rate in cm/s, pressure P in bar,
force in N, mass in kg. The model is eq. 1.1 with the inflation coefficients of
eq. 1.2 and the force law of section 3.3.1,

    M xddot = F(P) - K_i(x) x - B_i(xdot) xdot,

linearised at x = 1 cm, xdot = 2.29 cm/s, P = 2 bar. Every intermediate
polynomial the thesis prints (xddot, a21, a22, b21) is derived here by
arithmetic on polynomials, never typed in.

Quirk: the printed force law ``F = 0.151P^3 + 1.651P^2 - 0.837P`` does not follow
from its own derivation ``F = [P A(P) - P L dA/dx] * 10`` with eq. 3.8; that gives
``-75.3P`` for the linear term (see ``force_law_from_area_fits``). The literal
linearisation needs the printed law, so it is kept as the thesis's stated input.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.polynomial import Polynomial

from pam_model.thesis import lilly

MASS_KG = 5.0                 # the 5 kg load of eq. 3.8 and section 3.3.1
MUSCLE_LENGTH_CM = 20.0       # nominal muscle length L in F = PA - PL dA/dx
OPERATING_CONTRACTION_CM = 1.0
OPERATING_RATE_CM_PER_S = 2.29
OPERATING_PRESSURE_BAR = 2.0
# bar * cm^2 = 1e5 Pa * 1e-4 m^2 = 10 N: the "* 10" of the thesis's force law.
NEWTON_PER_BAR_CM2 = 10.0

# The force law as the thesis states it (section 3.3.1), N for P in bar. It is an
# input of the literal reproduction, not a result: it does not follow from eq. 3.8.
FORCE_LAW_PRINTED = Polynomial([0.0, -0.837, 1.651, 0.151])


def force_law_from_area_fits(area_vs_pressure, area_vs_contraction,
                             length_cm: float = MUSCLE_LENGTH_CM) -> Polynomial:
    """
    Derive the force law as section 3.3.1's derivation actually gives it.

    ``F = [P * A(P) - P * L * dA/dx] * 10`` with ``A(P)`` and ``A(x)`` the 5 kg trend
    lines (eq. 3.8, highest power first) and, as the thesis does, ``dA/dx`` taken
    as the linear coefficient of ``A(x)`` (its slope at x = 0).

    Returns
    -------
    numpy.polynomial.Polynomial
        F in N as a polynomial in P (bar).

    """
    area_of_pressure = Polynomial(np.asarray(area_vs_pressure, dtype=float)[::-1])
    slope_at_rest = float(np.asarray(area_vs_contraction, dtype=float)[1])
    pressure = Polynomial([0.0, 1.0])
    return ((pressure * area_of_pressure - pressure * length_cm * slope_at_rest)
            * NEWTON_PER_BAR_CM2)


@dataclass(frozen=True)
class AccelerationModel:
    """``xddot = pressure_term(P) - spring_term(x) - damping_term(xdot)``, cm/s^2."""

    pressure_term: Polynomial   # F(P) / M
    spring_term: Polynomial     # K_i(x) x / M
    damping_term: Polynomial    # B_i(xdot) xdot / M

    def acceleration(self, x_cm, xdot_cm_per_s, pressure_bar):
        return (self.pressure_term(pressure_bar) - self.spring_term(x_cm)
                - self.damping_term(xdot_cm_per_s))


def acceleration_model(force_law: Polynomial = FORCE_LAW_PRINTED,
                       mass_kg: float = MASS_KG) -> AccelerationModel:
    """Build the thesis's xddot polynomial: eq. 1.1 divided by M, inflation coefficients."""
    if not mass_kg > 0.0:
        raise ValueError(f"mass must be positive, got {mass_kg}")
    return AccelerationModel(
        pressure_term=force_law / mass_kg,
        spring_term=lilly.spring_force_polynomial(inflating=True) / mass_kg,
        damping_term=lilly.damping_force_polynomial(inflating=True) / mass_kg,
    )


@dataclass(frozen=True)
class MuscleLinearisation:
    """State x = [X1, X2] = [x (cm), xdot (cm/s)], input P (bar)."""

    A: np.ndarray
    B: np.ndarray
    a21: Polynomial   # d xddot / dX1, as the thesis prints it
    a22: Polynomial   # d xddot / dX2
    b21: Polynomial   # d xddot / dP
    model: AccelerationModel


def muscle_linear(x_cm: float = OPERATING_CONTRACTION_CM,
                  xdot_cm_per_s: float = OPERATING_RATE_CM_PER_S,
                  pressure_bar: float = OPERATING_PRESSURE_BAR,
                  model: AccelerationModel | None = None) -> MuscleLinearisation:
    """
    Linearise the muscle model at an operating point (section 3.3.1).

    Returns
    -------
    MuscleLinearisation
        ``A = [[0, 1], [a21(x), a22(xdot)]]``, ``B = [0, b21(P)]`` and the
        derivative polynomials; at the thesis's point A = [[0, 1], [-10.74, -3.84]],
        B = [0, 1.52].

    """
    model = acceleration_model() if model is None else model
    a21 = -model.spring_term.deriv()
    a22 = -model.damping_term.deriv()
    b21 = model.pressure_term.deriv()
    A = np.array([[0.0, 1.0], [a21(x_cm), a22(xdot_cm_per_s)]])
    B = np.array([0.0, b21(pressure_bar)])
    return MuscleLinearisation(A=A, B=B, a21=a21, a22=a22, b21=b21, model=model)


def highest_first(polynomial: Polynomial, degree: int) -> list[float]:
    """Coefficients of ``polynomial`` highest power first, padded to ``degree``."""
    coefficients = list(polynomial.coef) + [0.0] * (degree + 1 - len(polynomial.coef))
    return [float(c) for c in coefficients[::-1]]
