"""
Section 3.3.2: the biceps arm model and its linearisation, literally.

State X = [X1, X2, X3] = [contraction x (m), elbow angle theta (rad), theta rate
(rad/s)], input P (bar). The thesis's state equations (its sign: the muscle
torque *adds* to gravity) are

    X1' = (ab sin X2 / l) X3
    X2' = X3
    X3' = [M g L sin X2 + ab F(P) sin X2 / (l - X1)] / I,   I = M L^2 / 2.

``arm_linear`` returns their Jacobian at x = 1 cm, theta = 4 pi / 9, P = 2 bar.
Three quirks are needed to land on the printed matrix; each is reproduced and
recorded here:

1. ``a12`` is printed as ``ab X2 cos X2 / l`` but the value 0.4038 is
   ``ab X3 cos X2 / l`` (the true partial derivative), with
2. ``X3 = l xdot / (ab sin theta) = 58.13 rad/s`` from eq. 3.12 with
   xdot = 2.29 (cm/s) put in as if it were m/s next to lengths in metres;
   in consistent units it is 0.5813 rad/s.
3. ``a32`` is printed as ``MgL cos X2 + ab F cos X2 / ((l - X1) 0.9)`` but the
   value 5.72 is ``(MgL cos X2 + ab F cos X2 / (l - X1)) / I`` (the true partial
   derivative) with g = 9.8 m/s^2; g = 9.81 gives 5.727, which prints as 5.73.

And one of printing: a31 = 0.70652 is printed (and typed into Appendix F) as
0.706, cut rather than rounded; every other entry is rounded.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.polynomial import Polynomial

from pam_model.thesis.muscle import FORCE_LAW_PRINTED

CM = 1e-2


@dataclass(frozen=True)
class ThesisArm:
    """Section 3.3.2's parameters and operating point (thesis units noted)."""

    a: float = 0.04                  # m, PQ
    b: float = 0.40                  # m, QR
    l: float = 0.40                  # m, muscle length between P and Q
    L: float = 0.60                  # m, forearm length
    mass: float = 5.0                # kg
    gravity: float = 9.8             # m/s^2; the value that prints a32 as 5.72
    theta: float = 4.0 * np.pi / 9.0  # rad, X2 at the operating point
    contraction: float = 0.01        # m, X1 at the operating point
    pressure_bar: float = 2.0        # P at the operating point
    # The muscle speed the thesis plugs into eq. 3.12: the number 2.29 (cm/s),
    # with lengths in metres. ``consistent_units()`` converts it properly.
    contraction_rate: float = 2.29

    @property
    def inertia(self) -> float:
        """I = M L^2 / 2, kg m^2 (0.9 for the thesis's values)."""
        return self.mass * self.L ** 2 / 2.0

    def consistent_units(self) -> "ThesisArm":
        """Return the same point with xdot = 2.29 cm/s converted to m/s."""
        return replace(self, contraction_rate=self.contraction_rate * CM)

    def angle_rate(self) -> float:
        """
        Compute X3 from eq. 3.12, ``l xdot / (ab sin theta)``, rad/s.

        58.13 as the thesis computes it.
        """
        return self.l * self.contraction_rate / (self.a * self.b * np.sin(self.theta))


def arm_state_derivative(state, pressure_bar: float, arm: ThesisArm = ThesisArm(),
                         force_law: Polynomial = FORCE_LAW_PRINTED) -> np.ndarray:
    """Evaluate the thesis's nonlinear state equations of section 3.3.2 (its signs and units)."""
    x1, x2, x3 = (float(v) for v in state)
    ab = arm.a * arm.b
    return np.array([
        ab * np.sin(x2) / arm.l * x3,
        x3,
        (arm.mass * arm.gravity * arm.L * np.sin(x2)
         + ab * force_law(pressure_bar) * np.sin(x2) / (arm.l - x1)) / arm.inertia,
    ])


@dataclass(frozen=True)
class ArmLinearisation:
    A: np.ndarray
    B: np.ndarray
    angle_rate: float       # X3 used, rad/s
    operating_state: np.ndarray


def arm_linear(arm: ThesisArm = ThesisArm(),
               force_law: Polynomial = FORCE_LAW_PRINTED) -> ArmLinearisation:
    """
    Jacobian of ``arm_state_derivative`` at the operating point, entry by entry.

    Returns
    -------
    ArmLinearisation
        A = [[0, a12, a13], [0, 0, 1], [a31, a32, 0]], B = [0, 0, b31]; for the
        thesis's values A = [[0, 0.4038, 0.039], [0, 0, 1], [0.706, 5.72, 0]],
        B = [0, 0, 0.34].

    """
    ab = arm.a * arm.b
    x1, x2, x3 = arm.contraction, arm.theta, arm.angle_rate()
    force = force_law(arm.pressure_bar)
    force_slope = force_law.deriv()(arm.pressure_bar)
    lever = arm.l - x1
    a12 = ab * x3 * np.cos(x2) / arm.l                      # printed with X2 in place of X3
    a13 = ab * np.sin(x2) / arm.l
    a31 = ab * force * np.sin(x2) / (lever ** 2 * arm.inertia)
    # printed with /I on the second term only
    a32 = (arm.mass * arm.gravity * arm.L * np.cos(x2)
           + ab * force * np.cos(x2) / lever) / arm.inertia
    b31 = ab * force_slope * np.sin(x2) / (lever * arm.inertia)
    A = np.array([[0.0, a12, a13], [0.0, 0.0, 1.0], [a31, a32, 0.0]])
    B = np.array([0.0, 0.0, b31])
    return ArmLinearisation(A=A, B=B, angle_rate=x3, operating_state=np.array([x1, x2, x3]))


def a12_as_printed(arm: ThesisArm = ThesisArm()) -> float:
    """``ab X2 cos X2 / l`` exactly as typeset (X2 where X3 is meant)."""
    return arm.a * arm.b * arm.theta * np.cos(arm.theta) / arm.l


def a32_as_printed(arm: ThesisArm = ThesisArm(),
                   force_law: Polynomial = FORCE_LAW_PRINTED) -> float:
    """``MgL cos X2 + ab F cos X2 / ((l - X1) 0.9)`` exactly as typeset."""
    return (arm.mass * arm.gravity * arm.L * np.cos(arm.theta)
            + arm.a * arm.b * force_law(arm.pressure_bar) * np.cos(arm.theta)
            / ((arm.l - arm.contraction) * arm.inertia))


# Decimals to which the thesis printed (and Appendix F typed) each entry. All are
# rounded except a31, which is cut: 0.70652 is printed 0.706.
PRINTED_DECIMALS_A = np.array([[0, 4, 3], [0, 0, 0], [3, 2, 0]])
PRINTED_DECIMALS_B = np.array([0, 0, 2])
TRUNCATED_ENTRIES_A = ((2, 0),)


def as_printed(value: float, decimals: int, truncate: bool = False) -> float:
    """``value`` rounded (or cut toward zero) to ``decimals`` places, as the thesis prints it."""
    if truncate:
        scale = 10.0 ** decimals
        return float(np.trunc(value * scale + np.copysign(1e-9, value)) / scale)
    return round(float(value), int(decimals))


def appendix_f_matrices(
        linearisation: ArmLinearisation | None = None) -> tuple[np.ndarray, np.ndarray]:
    """
    Return A and B as Appendix F's MATLAB scripts type them: our entries rounded as printed.

    The pole-placement gain and closed loop of the thesis follow from these
    rounded values (K to 7 significant figures depends on the rounding).
    """
    linearisation = arm_linear() if linearisation is None else linearisation
    A = np.array([[as_printed(linearisation.A[i, j], PRINTED_DECIMALS_A[i, j],
                              (i, j) in TRUNCATED_ENTRIES_A)
                   for j in range(3)] for i in range(3)])
    B = np.array([as_printed(v, d) for v, d in zip(linearisation.B, PRINTED_DECIMALS_B)])
    return A, B.reshape(3, 1)
