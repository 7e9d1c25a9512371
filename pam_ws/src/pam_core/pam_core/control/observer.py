"""
State estimation from the contraction alone: a steady-state discrete Kalman filter.

The rig measures only the contraction (10-bit ADC, ~0.12 mm steps, noisy). The
tracker needs the contraction rate, the muscle pressure and an input
disturbance (the model mismatch the feedforward leaves) as well; this filter
estimates them on a linear model in deviation coordinates around the reference
trajectory (``pam_core.control.feedback`` builds that model).

Samples arrive event-driven, so the step between them varies a little; the
filter discretises the continuous model for each distinct step (zero-order
hold, cached on a 0.1 ms grid) and uses the steady-state gain of the nominal
step, which is what a fixed-rate filter would use.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.linalg


def discretise(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation of x' = A x + B u over dt (s): (Ad, Bd)."""
    n, m = a.shape[0], b.shape[1]
    block = np.zeros((n + m, n + m))
    block[:n, :n] = a * dt
    block[:n, n:] = b * dt
    exp = scipy.linalg.expm(block)
    return exp[:n, :n], exp[:n, n:]


class Discretiser:
    """
    ZOH (Ad, Bd) of one continuous model for any step, cheap per call.

    Uses the eigendecomposition ``A = V diag(l) V^-1``: ``Ad = V diag(e^(l dt)) V^-1``,
    ``Bd = V diag((e^(l dt) - 1) / l) V^-1 B`` (dt where l = 0). scipy's expm on
    this model's badly scaled matrices (rad next to Pa) took up to 40 ms a call on
    the shared machine, far too slow per sample. Falls back to ``discretise``
    when A is (nearly) defective.
    """

    def __init__(self, a: np.ndarray, b: np.ndarray):
        self.a, self.b = np.asarray(a, float), np.asarray(b, float).reshape(-1, 1)
        values, vectors = np.linalg.eig(self.a)
        self.usable = np.linalg.cond(vectors) < 1e8
        if self.usable:
            self.values = values
            self.vectors = vectors
            self.inverse = np.linalg.inv(vectors)
            self.b_modal = self.inverse @ self.b.astype(complex)

    def __call__(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        if not self.usable:
            return discretise(self.a, self.b, dt)
        growth = np.exp(self.values * dt)
        small = np.abs(self.values) < 1e-12
        integral = np.where(small, dt, (growth - 1.0) / np.where(small, 1.0, self.values))
        ad = (self.vectors * growth) @ self.inverse
        bd = (self.vectors * integral) @ self.b_modal
        return ad.real, bd.real


def kalman_gain(ad: np.ndarray, cd: np.ndarray, process_cov: np.ndarray,
                measurement_var: float) -> np.ndarray:
    """
    Steady-state (current-estimator) Kalman gain M for x+ = x- + M (y - C x-).

    Parameters
    ----------
    ad : (n, n) array
        Discrete state matrix.
    cd : (1, n) array
        Measurement row.
    process_cov : (n, n) array
        Process noise covariance per step.
    measurement_var : float
        Measurement noise variance (m^2).

    """
    p = scipy.linalg.solve_discrete_are(ad.T, cd.T, process_cov, np.array([[measurement_var]]))
    s = cd @ p @ cd.T + measurement_var
    return (p @ cd.T / s).ravel()


class KalmanObserver:
    """
    Predict/correct estimator on ``x' = A x + B u``, ``y = C x``.

    Parameters
    ----------
    a, b, c : arrays
        Continuous model, (n, n), (n, 1), (1, n).
    nominal_dt : float
        Sample period the gain is designed for, s.
    process_cov : (n, n) array
        Continuous-time process noise intensity; scaled by dt for the design.
    measurement_var : float
        m^2.

    """

    def __init__(self, a, b, c, nominal_dt: float, process_cov, measurement_var: float):
        self.a, self.b = np.asarray(a, float), np.asarray(b, float).reshape(-1, 1)
        self.c = np.asarray(c, float).reshape(1, -1)
        if not (math.isfinite(nominal_dt) and nominal_dt > 0.0):
            raise ValueError(f"nominal_dt must be > 0 s, got {nominal_dt!r}")
        self.nominal_dt = nominal_dt
        ad, _ = discretise(self.a, self.b, nominal_dt)
        self.gain = kalman_gain(ad, self.c, np.asarray(process_cov, float) * nominal_dt,
                                measurement_var)
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._discretiser = Discretiser(self.a, self.b)
        self.state = np.zeros(self.a.shape[0])

    def reset(self, state=None) -> None:
        n = self.a.shape[0]
        self.state = np.zeros(n) if state is None else np.asarray(state, float).copy()

    def matrices(self, dt: float):
        """Return the ZOH (Ad, Bd) for a step of dt s (on the 0.1 ms grid, cached)."""
        key = max(1, int(round(dt * 1e4)))      # 0.1 ms grid
        found = self._cache.get(key)
        if found is None:
            if len(self._cache) > 256:
                self._cache.clear()
            found = self._discretiser(key * 1e-4)
            self._cache[key] = found
        return found

    def predict(self, u: float, dt: float) -> np.ndarray:
        """Propagate the estimate over dt (s) with the input u held."""
        ad, bd = self.matrices(dt)
        self.state = ad @ self.state + bd[:, 0] * u
        return self.state

    def correct(self, y: float, deadband: float = 0.0, gate: float = math.inf) -> np.ndarray:
        """
        Fuse one measurement of the output.

        ``deadband`` (output units): a quantised measurement only says the output
        lies within half a step of the reading, so only the part of the innovation
        beyond ``deadband`` corrects the estimate. Without it a high-gain loop
        makes the plant follow the ADC's staircase instead of the reference.
        ``gate``: innovations are clipped to +-gate, so one wild sample (a late
        stamp, a glitch) moves the estimate by a bounded step.
        """
        innovation = y - float(self.c[0] @ self.state)
        innovation = min(max(innovation, -gate), gate)
        if deadband > 0.0:
            innovation = math.copysign(max(abs(innovation) - deadband, 0.0), innovation)
        self.state = self.state + self.gain * innovation
        return self.state
