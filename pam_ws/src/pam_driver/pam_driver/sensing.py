"""From frame millivolts to the joint state the driver publishes (pure, no rclpy).

Contraction comes from the Hall calibration, the elbow angle from the cosine
law of the arm geometry (pam_model owns both conversions). Rates are filtered
finite differences over frame arrival times: the rig measures position only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


from pam_model.kinematics import ArmGeometry
from pam_model.sensor import HallCalibration


class RateFilter:
    """Finite-difference rate through a first-order low-pass filter.

    Samples closer than ``min_interval`` to the last one used (frames read in
    one burst) update nothing: their time difference says nothing about motion.
    A gap longer than ``max_interval`` restarts the filter (link outage).

    Parameters
    ----------
    cutoff_hz : float
        Low-pass cut-off frequency, Hz.
    min_interval, max_interval : float
        Time differences, s, outside which a finite difference is not used.
    """

    def __init__(self, cutoff_hz: float, min_interval: float = 1.0e-3, max_interval: float = 0.5):
        if not (math.isfinite(cutoff_hz) and cutoff_hz > 0.0):
            raise ValueError(f"rate filter cut-off must be a positive frequency, got {cutoff_hz!r}")
        self.time_constant = 1.0 / (2.0 * math.pi * cutoff_hz)
        self.min_interval = min_interval
        self.max_interval = max_interval
        self.rate = 0.0
        self._last_time: float | None = None
        self._last_value = 0.0

    def reset(self) -> None:
        self.rate = 0.0
        self._last_time = None

    def update(self, time_s: float, value: float) -> float:
        """Feed a sample at ``time_s`` (s); return the filtered rate (units of value per s)."""
        if self._last_time is None or time_s - self._last_time > self.max_interval:
            self.rate = 0.0
            self._last_time, self._last_value = time_s, value
            return self.rate
        dt = time_s - self._last_time
        if dt < self.min_interval:
            return self.rate
        raw = (value - self._last_value) / dt
        self.rate += (1.0 - math.exp(-dt / self.time_constant)) * (raw - self.rate)
        self._last_time, self._last_value = time_s, value
        return self.rate


@dataclass(frozen=True)
class JointSample:
    """One measured state in SI units; ``in_reach`` is False when the angle was clipped."""

    contraction: float       # m
    contraction_rate: float  # m/s
    elbow_angle: float       # rad
    elbow_rate: float        # rad/s
    in_reach: bool = True


class SensorConverter:
    """Millivolts at arrival times -> JointSample.

    A contraction the geometry cannot realise (a calibration that reads past
    the arm's reach) still publishes the measured contraction; the elbow angle
    is clipped to the nearest reachable one and ``in_reach`` says so.
    """

    def __init__(self, calibration: HallCalibration, geometry: ArmGeometry, rate_cutoff_hz: float):
        self.calibration = calibration
        self.geometry = geometry
        self.rate_filter = RateFilter(rate_cutoff_hz)
        g = geometry
        # contraction at full extension (theta = pi) and full flexion (theta = 0)
        self._reach = (g.rest_length - (g.a + g.b), g.rest_length - abs(g.a - g.b))

    def reset(self) -> None:
        self.rate_filter.reset()

    def convert(self, time_s: float, millivolts: int) -> JointSample:
        contraction = float(self.calibration.contraction_for_millivolts(millivolts))
        rate = self.rate_filter.update(time_s, contraction)
        low, high = self._reach
        reachable = min(max(contraction, low), high)
        angle = self.geometry.angle_for_contraction(reachable)
        moment_arm = self.geometry.moment_arm(angle)
        # at full extension or flexion the moment arm vanishes and the angle rate is undefined
        elbow_rate = float(self.geometry.angle_rate(angle, rate)) if moment_arm > 1e-9 else 0.0
        return JointSample(contraction, rate, float(angle), elbow_rate, in_reach=(reachable == contraction))
