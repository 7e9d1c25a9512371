"""
Spring and damping coefficients of the muscle, thesis eqs. 1.2 and 1.3 (after Lilly [13]).

The thesis writes them in centimetres: contraction ``x`` in cm, its rate in cm/s,
``K`` in N/cm and ``B`` in N s/cm, so ``K(x) * x`` and ``B(xdot) * xdot`` are
newtons (eq. 1.1, ``F + B(xdot) xdot + K(x) x = -M xddot``). They differ for
inflation and deflation: that asymmetry is the muscle's hysteresis.

These are data of the thesis, typed in once here; the physical model and the
reproduction both read them from this module.
"""
from __future__ import annotations

from numpy.polynomial import Polynomial

# Coefficients lowest power first (numpy.polynomial convention).
K_INFLATION = Polynomial([27.10, 10.9, 1.6])     # eq. 1.2, N/cm, x in cm
B_INFLATION = Polynomial([12.60, 1.30, 0.04])    # eq. 1.2, N s/cm, xdot in cm/s
K_DEFLATION = Polynomial([47.23, 20.7, 3.6])     # eq. 1.3, N/cm, x in cm
B_DEFLATION = Polynomial([14.48, 2.49, 0.12])    # eq. 1.3, N s/cm, xdot in cm/s


def K_inflation(x_cm):
    """Spring coefficient while inflating, N/cm, at contraction ``x_cm`` (eq. 1.2)."""
    return K_INFLATION(x_cm)


def K_deflation(x_cm):
    """Spring coefficient while deflating, N/cm, at contraction ``x_cm`` (eq. 1.3)."""
    return K_DEFLATION(x_cm)


def B_inflation(xdot_cm_per_s):
    """Damping coefficient while inflating, N s/cm, at ``xdot_cm_per_s`` cm/s (eq. 1.2)."""
    return B_INFLATION(xdot_cm_per_s)


def B_deflation(xdot_cm_per_s):
    """Damping coefficient while deflating, N s/cm, at ``xdot_cm_per_s`` cm/s (eq. 1.3)."""
    return B_DEFLATION(xdot_cm_per_s)


def spring_force_polynomial(inflating: bool = True) -> Polynomial:
    """``K(x) * x`` as a polynomial in x (cm), newtons."""
    return (K_INFLATION if inflating else K_DEFLATION) * Polynomial([0.0, 1.0])


def damping_force_polynomial(inflating: bool = True) -> Polynomial:
    """``B(xdot) * xdot`` as a polynomial in xdot (cm/s), newtons."""
    return (B_INFLATION if inflating else B_DEFLATION) * Polynomial([0.0, 1.0])
