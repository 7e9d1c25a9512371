"""The plant integrated over lanes (windows x perturbations) at once; the regulator's solution."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from pam_model import muscle as muscle_law
from pam_model.dynamics import ArmModel
from pam_model.identification.space import ParameterSpace, padded, polynomial
from pam_model.muscle import ARRAY_MATH, BAR, CM
from pam_model.params import RigParams
from pam_model.sensor import ADC_BITS, ADC_FULL_SCALE_MV, HallSensor, millivolts_for_adc

SOFTPLUS_REACH = 40.0  # widths above which softplus(z) - z is exp(-40) of the width: nothing


class LaneModel(ArmModel):
    """
    ``ArmModel`` whose fitted parameters are arrays over lanes (windows x perturbations).

    ``arm_derivatives`` is ``muscle.tension_at`` and ``ArmModel.derivatives`` written out
    with what does not change along a lane's integration taken out of the loop: the
    pressure terms (``pressure_terms``), and Lilly's stiffness as K_mean -+ h K_half.
    """

    def __init__(self, space: ParameterSpace, theta: np.ndarray, payloads: np.ndarray):
        base = space.base
        super().__init__(base, 0.0)
        arm, m = base.arm, base.muscle
        payloads = np.asarray(payloads, float)
        value = lambda key: space.value(theta, key)  # noqa: E731
        self.free_cm = space.free_coefficients(theta)
        self.compliance_cm = space.compliance_coefficients(theta)
        self.hysteresis = value("hysteresis_gain")
        self.force_gain = value("force_gain")
        self.damping_gain = value("damping_gain")
        self.k_mean, self.k_half = space.stiffness_mean, space.stiffness_half
        self.inertia = value("forearm_inertia") + payloads * arm.forearm_length**2
        self.gravity_moment = value("gravity_moment") + arm.gravity * payloads * arm.forearm_length
        self.joint_damping = value("joint_damping")
        self.time_constant = value("time_constant")
        self.slew_rate = value("slew_rate")
        self.float_rk4_step = None  # arrays only
        self._m = m

    def pressure_terms(self, pressure, pressure_rate) -> tuple:
        """
        Return what the force law needs of the pressure, for pressures known ahead.

        Parameters
        ----------
        pressure, pressure_rate : array (k, lanes)
            Pa, Pa/s.

        Returns
        -------
        tuple of arrays (k, lanes)
            x_free(P) (m), 1/C(P) (N/m), 1/c_stretch - 1/C(P) (N/m), then the coefficients
            (lowest power first, x in cm) of K(x) = (gain - 1) K_mean - h (1 - 2 w) K_half
            (N/m), then those of damping_gain B_w(|v|) (v in cm/s), w the inflation weight:
            the tension is gain F_static + K(x) x - B v - F_stop.

        """
        m = self._m
        p_bar = pressure / BAR
        x_free = polynomial(self.free_cm, p_bar) * CM
        inv_c = 1.0 / (m.stretch_compliance + polynomial(self.compliance_cm, p_bar) * CM)
        w = muscle_law.inflation_weight(m, pressure_rate, ARRAY_MATH)
        h_blend = self.hysteresis * (1.0 - 2.0 * w)
        k_mean, k_half = padded(self.k_mean, self.k_half)
        stiffness = [(self.force_gain - 1.0) * km - h_blend * kh for km, kh in zip(k_mean, k_half)]
        b_i, b_d = padded(m.damping_inflation, m.damping_deflation)
        damping = [self.damping_gain * (d + w * (i - d)) for i, d in zip(b_i, b_d)]
        self._split = (3, 3 + len(stiffness))
        return (x_free, inv_c, 1.0 / m.stretch_compliance - inv_c, *stiffness, *damping)

    def arm_derivatives(self, theta, omega, terms):
        """Return (dtheta/dt, domega/dt) given ``pressure_terms`` now (the regulator is apart)."""
        x_free, inv_c, braid = terms[:3]
        stiffness, damping = terms[3:self._split[1]], terms[self._split[1]:]
        m = self._m
        cos_t = np.cos(theta)
        # the elbow works inside (0, pi), where sin = sqrt(1 - cos^2) (a fifth of np.sin's cost)
        sin_t = np.sqrt(np.maximum(1.0 - cos_t * cos_t, 0.0))
        length = np.sqrt(self.a2_b2 - (2.0 * self.a_b) * cos_t)
        x = self.rest_length - length
        r = self.a_b * sin_t / length
        v = -r * omega
        raw = (x_free - x) * inv_c
        # softplus(z, s) is z itself to 1e-17 for z > 40 s: computed only where it is not
        smoothing = muscle_law.STRETCH_SMOOTHING
        near = np.flatnonzero(x < SOFTPLUS_REACH * smoothing)  # near or below rest length
        if len(near):
            raw[near] += braid[near] * _softplus(-x[near], smoothing)
        static = raw
        slack = np.flatnonzero(raw < SOFTPLUS_REACH * m.slack_force)  # slack or nearly
        if len(slack):
            static = raw.copy()
            static[slack] = _softplus(raw[slack], m.slack_force)
        x_cm = x * (1.0 / CM)
        v_cm = np.abs(v) * (1.0 / CM)
        force = (self.force_gain * static + polynomial(stiffness, x_cm) * x
                 - polynomial(damping, v_cm) * v)
        stop = np.flatnonzero((x > m.stroke) | (x < 0.0))  # the end stops (muscle.stop_force)
        if len(stop):
            xs, vs = x[stop], v[stop]
            over = np.maximum(xs - m.stroke, 0.0)
            ramp = np.minimum((over + np.maximum(-xs, 0.0)) * (1.0 / muscle_law.STOP_RAMP), 1.0)
            force[stop] -= m.stop_stiffness * over + m.stop_damping * ramp * vs
        torque = self.gravity_moment * sin_t - force * r - self.joint_damping * omega
        return omega, torque / self.inertia


def _softplus(z, scale):
    """Return ``muscle.softplus`` for arrays (its very formula, in one ufunc)."""
    return scale * np.logaddexp(0.0, z * (1.0 / scale))


def regulator_step(pressure, command, duration, time_constant, slew_rate):
    """Exact solution of dP/dt = clip((u - P)/tau, -slew, slew) over ``duration`` s, constant u."""
    error = command - pressure
    sign = np.sign(error)
    slewing = np.maximum(
        (np.abs(error) - slew_rate * time_constant) / slew_rate, 0.0
    )  # s at the slew limit
    ramp = np.minimum(slewing, duration)
    after_ramp = pressure + sign * slew_rate * ramp
    decay = np.exp(-(duration - ramp) / time_constant)
    return command - (command - after_ramp) * decay


def adc_bias(p: RigParams, low: float = -0.002, high: float = 0.045) -> float:
    """
    Mean (reading - true contraction) of the noise-free Hall chain over [low, high] m.

    The PIC floors twice (10-bit ADC, then ``ADC * 5000 >> 10``): readings are low
    by about half a step on average (the tracker's ``sensor_bias`` adds it back).
    """
    truth = np.linspace(low, high, 4001)
    return float(np.mean(HallSensor(p.hall).measure_many(truth) - truth))


ADC_STEP = ADC_FULL_SCALE_MV / 1000.0 / (1 << ADC_BITS)  # V per count


@dataclass(frozen=True)
class ReadingBias:
    """
    Mean (reading - true contraction), m, as a function of the reading's true value, m.

    A table over contraction (``grid``, ``values``) interpolated linearly; a constant
    where both hold one point.
    """

    grid: np.ndarray
    values: np.ndarray

    @classmethod
    def constant(cls, bias: float) -> "ReadingBias":
        """Return the bias ``bias`` m everywhere."""
        return cls(np.zeros(1), np.full(1, float(bias)))

    def __call__(self, contraction):
        """Return the bias at ``contraction`` (m, array or scalar)."""
        if len(self.grid) == 1:
            return self.values[0] + 0.0 * np.asarray(contraction, float)
        return np.interp(contraction, self.grid, self.values)

    def slope(self, contraction):
        """Return d bias / d contraction at ``contraction`` (the sensor zero's Jacobian)."""
        if len(self.grid) == 1:
            return 0.0 * np.asarray(contraction, float)
        return np.interp(contraction, self.grid[1:-1],
                         (self.values[2:] - self.values[:-2]) / (self.grid[2:] - self.grid[:-2]))


def reading_bias(p: RigParams, noise_floor: float, low: float = -0.01,
                 high: float = 0.06, points: int = 7001) -> ReadingBias:
    """
    Return the Hall chain's mean reading error with sensor noise, over contraction.

    The PIC floors twice (10-bit ADC, then ``ADC * 5000 >> 10``). With noise the first
    floor averages to half a count, but the second one's fraction of a millivolt
    repeats every ~8.5 counts (~1 mm): a constant bias (``adc_bias``) is up to ~13 um
    off where a run dwells (at rest), which the sensor zero then absorbed. The noise's
    std follows from ``noise_floor`` (m, the std of one reading: noise and the ADC step,
    ``simulation.noise_floor``), at least half a count (where the first floor's ripple
    has averaged out).

    Parameters
    ----------
    p : RigParams
        Its Hall calibration converts the readings.
    noise_floor : float
        m, std of one reading (nan: half a count of noise).
    low, high : float
        m, the contraction range of the table.
    points : int
        Its points (10 um apart by default).

    Returns
    -------
    ReadingBias

    """
    hall = p.hall
    c = np.asarray(hall.coefficients, float)
    gain = abs(float(np.polynomial.polynomial.polyval(2.5, np.polynomial.polynomial.polyder(c))))
    noise_v = math.sqrt(max(noise_floor**2 / gain**2 - ADC_STEP**2 / 12.0, 0.0)) if (
        math.isfinite(noise_floor) and gain > 0.0) else 0.0
    noise_v = max(noise_v, 0.5 * ADC_STEP)
    truth = np.linspace(low, high, points)
    if len(c) == 2:
        volts = (truth - c[0]) / c[1]
    else:
        volts = np.array([hall.volts_for_contraction(float(x)) for x in truth])
    counts = np.arange(1 << ADC_BITS)
    readings = hall.contraction_for_millivolts(
        np.array([millivolts_for_adc(k) for k in counts], float))
    # P(count <= k) for each truth: the noise is Gaussian, the counts clipped at both ends
    edges = ndtr(((counts[None, 1:]) * ADC_STEP - volts[:, None]) / noise_v)
    below = np.concatenate([np.zeros((points, 1)), edges, np.ones((points, 1))], axis=1)
    mean = np.sum(np.diff(below, axis=1) * readings[None, :], axis=1)
    return ReadingBias(truth, mean - truth)
