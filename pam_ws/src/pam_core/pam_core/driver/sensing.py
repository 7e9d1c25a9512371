"""From frame millivolts to the joint state the driver publishes (pure, no rclpy).

Contraction comes from the Hall calibration, the elbow angle from the cosine
law of the arm geometry (pam_model owns both conversions). Rates are filtered
finite differences over frame arrival times: the rig measures position only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


from pam_core.driver.codec import COUNTER_MODULUS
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
        self.set_cutoff(cutoff_hz)
        self.min_interval = min_interval
        self.max_interval = max_interval
        self.rate = 0.0
        self._last_time: float | None = None
        self._last_value = 0.0

    def set_cutoff(self, cutoff_hz: float) -> None:
        """Change the cut-off (Hz) from the next sample on; the filtered rate is kept."""
        if not (math.isfinite(cutoff_hz) and cutoff_hz > 0.0):
            raise ValueError("rate filter cut-off must be a positive frequency, "
                             f"got {cutoff_hz!r}")
        self.time_constant = 1.0 / (2.0 * math.pi * cutoff_hz)   # one store: never half-changed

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


CONFIRM_AFTER_LOST = 3   # lost frames after which a value must be confirmed again


class PlausibilityGate:
    """Rejects a contraction that moved faster than the muscle can since the last accepted one.

    The frame has no checksum: a corrupted digit can leave a well-formed frame
    (``A2495`` read as ``A2195``: 7.5 mm off). Such a value is not what the PIC
    measured, so it must not be published. A value is accepted when

        |x - x_last| <= max_rate * elapsed + tolerance

    with ``x_last`` the last accepted value. ``elapsed`` is the time between
    their arrivals, at least one frame time (frames read in one burst share an
    arrival time); with the v2 frame counter it is at most the frames counted
    since, times the frame time, so a reader that was held up for a while
    does not widen the allowance for the frames it then reads at once.
    Allowances grow with every frame since the last accepted value, so after
    a gap or a run of rejections any value is accepted again: the gate cannot
    lock the driver out of a real motion. With nothing accepted yet (start, a
    new connection) a value is withheld until the next frame confirms it:
    otherwise one corrupted first frame would be published as a measurement.
    After a gap of more than ``CONFIRM_AFTER_LOST`` frames in the v2 counter
    (frames lost, e.g. a receive buffer flushed while the host stalled) the
    allowance has grown with the gap: the first value after it, if credible,
    is held back, and published only when the next frame is credible against
    both it (one frame's allowance) and the last accepted value.

    Parameters
    ----------
    max_rate : float
        Fastest credible contraction rate, m/s (well above the muscle's).
    tolerance : float
        Allowance for noise and ADC steps between two frames, m.
    frame_time : float
        Shortest time between two frames (one frame on the line), s.
    """

    def __init__(self, max_rate: float, tolerance: float, frame_time: float):
        for name, value in (("max_rate", max_rate), ("tolerance", tolerance), ("frame_time", frame_time)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"plausibility gate {name} must be > 0, got {value!r}")
        self.max_rate = max_rate
        self.tolerance = tolerance
        self.frame_time = frame_time
        self.rejected = 0
        self._last: tuple[float, float, int | None] | None = None
        self._unconfirmed: tuple[float, float, int | None] | None = None   # nothing accepted yet
        self._held: tuple[float, float, int | None] | None = None          # first after lost frames

    def reset(self) -> None:
        """Forget the last value (a new connection: the next two frames must agree)."""
        self._last = None
        self._unconfirmed = None
        self._held = None

    def _credible(self, last: tuple, time_s: float, contraction: float, counter: int | None) -> bool:
        last_time, last_value, last_counter = last
        elapsed = max(time_s - last_time, self.frame_time)
        if counter is not None and last_counter is not None:
            frames = (counter - last_counter) % COUNTER_MODULUS or 1   # a repeat: firmware restart
            elapsed = min(elapsed, frames * self.frame_time)
        return abs(contraction - last_value) <= self.max_rate * elapsed + self.tolerance

    def accept(self, time_s: float, contraction: float, counter: int | None = None) -> bool:
        """True if ``contraction`` (m) arriving at ``time_s`` (s) is credible; remembers it if so.

        ``counter`` is the v2 frame counter (modulo ``COUNTER_MODULUS``), None in v1.
        """
        sample = (time_s, contraction, counter)
        if self._last is not None and self._held is not None:
            held, self._held = self._held, None
            if self._credible(self._last, *sample) and self._credible(held, *sample):
                self._last = sample
                return True
            self.rejected += 1         # the held value found no confirmation: never published
        if self._last is not None and counter is not None and self._last[2] is not None \
                and (counter - self._last[2]) % COUNTER_MODULUS > CONFIRM_AFTER_LOST + 1:
            # frames were lost: a credible value waits for the next frame to confirm it
            if self._credible(self._last, *sample):
                self._held = sample
            else:
                self.rejected += 1
            return False
        if self._last is None:
            confirmed = self._unconfirmed is not None and self._credible(self._unconfirmed, *sample)
            if self._unconfirmed is not None and not confirmed:
                self.rejected += 1     # the withheld value found no confirmation: never published
            self._unconfirmed = None if confirmed else sample
            if confirmed:
                self._last = sample
            return confirmed
        if not self._credible(self._last, *sample):
            self.rejected += 1
            return False
        self._last = sample
        return True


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
