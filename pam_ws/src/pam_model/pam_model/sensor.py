"""
The Hall-effect contraction sensor as the PIC16F877A reads it.

The firmware (thesis Appendix E) converts a 10-bit ADC reading to millivolts as
``ADC * 5000 >> 10`` and sends four digits, so the wire carries 0..4995 mV in
steps of 5000/1024 mV. Contraction follows from a calibration polynomial in
volts, ``x = c0 + c1*V + c2*V^2 + ...`` (default: 2.5 V relaxed, 4.5 V at 5 cm).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

ADC_BITS = 10
ADC_FULL_SCALE_MV = 5000
MAX_MILLIVOLTS = (((1 << ADC_BITS) - 1) * ADC_FULL_SCALE_MV) >> ADC_BITS  # 4995

DEFAULT_CALIBRATION = (-0.0625, 0.025)  # m, m/V


def millivolts_for_adc(adc: int) -> int:
    """Millivolts as the PIC computes them from a 10-bit ADC count."""
    return (int(adc) * ADC_FULL_SCALE_MV) >> ADC_BITS


def adc_for_volts(volts: float) -> int:
    """10-bit ADC count for an input voltage (Vref = 5 V), clamped to 0..1023."""
    # float math: called per sample
    count = math.floor(volts * (1 << ADC_BITS) / (ADC_FULL_SCALE_MV / 1000.0))
    return min(max(count, 0), (1 << ADC_BITS) - 1)


@dataclass(frozen=True)
class HallCalibration:
    """Polynomial volts -> contraction, coefficients lowest power first (m, m/V, ...)."""

    coefficients: tuple = DEFAULT_CALIBRATION

    def contraction_for_volts(self, volts):
        """Contraction in m for sensor volts (scalar or array)."""
        # the nodes' per-sample path: Horner, no numpy overhead
        if isinstance(volts, (int, float)):
            result = 0.0
            for c in reversed(self.coefficients):
                result = result * volts + c
            return result
        return np.polynomial.polynomial.polyval(volts, self.coefficients)

    def contraction_for_millivolts(self, millivolts):
        if isinstance(millivolts, (int, float)):
            return self.contraction_for_volts(millivolts / 1000.0)
        return self.contraction_for_volts(np.asarray(millivolts, dtype=float) / 1000.0)

    def volts_for_contraction(self, contraction: float) -> float:
        """
        Inverse of the calibration: the sensor voltage that reads ``contraction``.

        Solved on the monotonic branch inside 0..5 V; raises ValueError if the
        polynomial does not reach the contraction there.
        """
        # the sim's per-sample path: float math, no numpy overhead
        if len(self.coefficients) == 2:
            offset, slope = self.coefficients
            return float((contraction - float(offset)) / float(slope))
        c = np.array(self.coefficients, dtype=float)
        shifted = c.copy()
        shifted[0] -= contraction
        roots = np.polynomial.polynomial.polyroots(shifted)
        real = [r.real for r in roots if abs(r.imag) < 1e-9 and -1e-9 <= r.real <= 5.0 + 1e-9]
        if not real:
            raise ValueError(f"calibration does not reach {contraction} m within 0..5 V")
        return float(min(real, key=lambda r: abs(r - 2.5)))


DEFAULT_HALL = HallCalibration()


@dataclass
class HallSensor:
    """
    Sensor model: true contraction -> volts (+ optional seeded noise) -> ADC -> mV.

    ``noise_std`` is the standard deviation of the sensor voltage noise in V.
    """

    calibration: HallCalibration = field(default_factory=HallCalibration)
    noise_std: float = 0.0
    seed: int | None = None

    def __post_init__(self):
        self._rng = np.random.default_rng(self.seed)

    def millivolts(self, contraction: float) -> int:
        """Return the 4-digit millivolt value the PIC would send for a true contraction."""
        volts = self.calibration.volts_for_contraction(contraction)
        if self.noise_std > 0.0:
            volts += float(self._rng.normal(0.0, self.noise_std))
        return millivolts_for_adc(adc_for_volts(volts))

    def measure(self, contraction: float) -> float:
        """Measured contraction in m, quantised as the rig quantises it."""
        return float(self.calibration.contraction_for_millivolts(self.millivolts(contraction)))

    def measure_many(self, contractions) -> np.ndarray:
        """``measure`` over an array in one go (same quantisation, same noise sequence)."""
        x = np.asarray(contractions, dtype=float)
        coefficients = self.calibration.coefficients
        if len(coefficients) == 2:
            volts = (x - coefficients[0]) / coefficients[1]
        else:
            volts = np.array([self.calibration.volts_for_contraction(float(v))
                              for v in x.ravel()]).reshape(x.shape)
        if self.noise_std > 0.0:
            volts = volts + self._rng.normal(0.0, self.noise_std, x.shape)
        counts = np.clip(np.floor(volts * (1 << ADC_BITS) / (ADC_FULL_SCALE_MV / 1000.0)),
                         0, (1 << ADC_BITS) - 1)
        millivolts = (counts.astype(np.int64) * ADC_FULL_SCALE_MV) >> ADC_BITS
        return np.asarray(self.calibration.contraction_for_millivolts(millivolts), dtype=float)


def fit_calibration(millivolts: Sequence[float], contraction_m: Sequence[float], degree: int = 1):
    """
    Least-squares calibration polynomial from (mV, m) pairs.

    Returns
    -------
    coefficients : tuple
        Lowest power first, for ``HallCalibration``.
    residuals_m : numpy.ndarray
        Measured minus fitted contraction at each pair, m.

    """
    volts = np.asarray(millivolts, dtype=float) / 1000.0
    x = np.asarray(contraction_m, dtype=float)
    if len(volts) < degree + 1:
        raise ValueError(f"need at least {degree + 1} (mV, mm) pairs for degree {degree}, "
                         f"got {len(volts)}")
    coef = np.polynomial.polynomial.polyfit(volts, x, degree)
    residuals = x - np.polynomial.polynomial.polyval(volts, coef)
    return tuple(float(c) for c in coef), residuals
