"""
Biceps geometry: the cosine law that ties muscle contraction to elbow angle.

The muscle spans from P (on the upper arm, distance ``a`` from the elbow R) to Q
(on the forearm, distance ``b`` from R), thesis Figure 3.9 and eqs. 3.9-3.12.
Its length is ``l(theta)^2 = a^2 + b^2 - 2ab cos(theta)``; contraction is
``x = rest_length - l``. Contracting shortens P-Q and so *reduces* theta: the
muscle flexes the elbow. The thesis's eq. 3.12 drops that sign.
"""
from __future__ import annotations

from dataclasses import dataclass

import math

import numpy as np


@dataclass(frozen=True)
class ArmGeometry:
    a: float = 0.04            # m, elbow to muscle origin P
    b: float = 0.40            # m, elbow to insertion Q
    rest_length: float = 0.40  # m, P-Q distance at zero contraction

    def length_for_angle(self, theta):
        if isinstance(theta, float):  # per-sample path of the nodes: math, no numpy overhead
            return math.sqrt(self.a ** 2 + self.b ** 2 - 2.0 * self.a * self.b * math.cos(theta))
        return np.sqrt(self.a ** 2 + self.b ** 2 - 2.0 * self.a * self.b * np.cos(theta))

    def contraction_for_angle(self, theta):
        """Contraction in m at elbow angle theta (rad)."""
        return self.rest_length - self.length_for_angle(theta)

    def angle_for_contraction(self, contraction):
        """
        Elbow angle in rad for a contraction in m (cosine law, eq. 3.9).

        Raises ValueError when the P-Q distance cannot be realised by any angle.
        """
        if isinstance(contraction, (int, float)):
            length = self.rest_length - contraction
            cos_theta = (self.a ** 2 + self.b ** 2 - length ** 2) / (2.0 * self.a * self.b)
            if abs(cos_theta) > 1.0 + 1e-12:
                raise ValueError(
                    f"contraction {contraction} m is outside the reach of the geometry")
            return math.acos(min(max(cos_theta, -1.0), 1.0))
        length = self.rest_length - np.asarray(contraction, dtype=float)
        cos_theta = (self.a ** 2 + self.b ** 2 - length ** 2) / (2.0 * self.a * self.b)
        if np.any(np.abs(cos_theta) > 1.0 + 1e-12):
            raise ValueError(f"contraction {contraction} m is outside the reach of the geometry")
        theta = np.arccos(np.clip(cos_theta, -1.0, 1.0))
        return float(theta) if np.ndim(theta) == 0 else theta

    def moment_arm(self, theta):
        """Perpendicular distance from the elbow to the muscle line, m (= -dx/dtheta)."""
        if isinstance(theta, float):
            return self.a * self.b * math.sin(theta) / self.length_for_angle(theta)
        return self.a * self.b * np.sin(theta) / self.length_for_angle(theta)

    def angle_rate(self, theta, contraction_rate):
        """Elbow angular rate in rad/s for a contraction rate in m/s (eq. 3.12, signed)."""
        if isinstance(theta, float) and isinstance(contraction_rate, float):
            return -contraction_rate / self.moment_arm(theta)
        return -np.asarray(contraction_rate) / self.moment_arm(theta)

    def contraction_rate(self, theta, angle_rate):
        """Contraction rate in m/s for an elbow rate in rad/s."""
        return -self.moment_arm(theta) * np.asarray(angle_rate)
