"""
Appendix F: pole placement, the closed loop and harmonic inverse-based control.

Transcribed from the MATLAB scripts of Appendix F:

    K = place(A, B, [-100+1i, -100-1i, -5]);
    [num, den] = ss2tf(A - B*K, B, C, D);  G = tf(num, den);  Ginv = 1/G;
    y      = sum_n A_y(n) cos(w_y(n) t)                         (desired output, m)
    inv_ff = sum_n A_y(n) |Ginv(j w_y(n))| cos(w_y(n) t + angle Ginv(j w_y(n)))
    yachieved = lsim(G, inv_ff, t)

``Ginv(jw)`` is evaluated as ``1 / G(jw)``, which is what ``freqresp(1/G, w)``
returns, without building the improper transfer function.

The reference bug: in ``for jj=2:Nterms, n=jj-1; A_y(n)=...; w_y(n)=...`` the
index is ``n``, not ``jj``, so the first harmonic overwrites the DC term
``A_y(1)`` and the last slot stays zero. The triangle loses its h/2 offset; the
"sinusoidal" scripts build (and equally mangle) a parabola's Fourier series, with
an amplitude 4L/pi^2 that does not depend on h. ``appendix_f_reference`` gives
both the literal signals (``literal=True``) and the intended ones.

The controller's ``thesis`` feedforward mode reuses ``closed_loop_tf`` and
``harmonic_inverse``.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import control
import numpy as np

from pam_model.thesis.arm import appendix_f_matrices

POLES = (-100.0 + 1.0j, -100.0 - 1.0j, -5.0)
OUTPUT_MATRIX = np.array([[1.0, 0.0, 0.0]])    # C = [1 0 0]: the contraction
# ss2tf leaves ~1e-13 on s^2 of the numerator (exactly zero in exact arithmetic:
# C B = 0). Coefficients below this fraction of the largest are round-off.
ROUND_OFF_TOLERANCE = 1e-9
HEIGHT = 0.05            # m, h of the scripts (the whole 5 cm stroke)
N_TERMS = 5              # Nterms of the scripts
N_PERIODS = 10           # Nperiods
SAMPLES_PER_PERIOD = 100  # delt = T/100
WAVEFORMS = ("triangle", "sinusoidal")


def place_gain(A=None, B=None, poles=POLES) -> np.ndarray:
    """State-feedback gain K (``place``), flat array; defaults to Appendix F's arm model."""
    if A is None or B is None:
        A, B = appendix_f_matrices()
    return np.asarray(control.place(np.asarray(A, float), np.asarray(B, float).reshape(-1, 1),
                                    list(poles)), dtype=float).ravel()


def strip_round_off(coefficients, tolerance: float = ROUND_OFF_TOLERANCE) -> np.ndarray:
    """Drop leading coefficients smaller than ``tolerance`` times the largest one."""
    coefficients = np.asarray(coefficients, dtype=float).ravel()
    scale = np.max(np.abs(coefficients)) if coefficients.size else 0.0
    if scale == 0.0:
        raise ValueError("all coefficients are zero")
    first = int(np.argmax(np.abs(coefficients) > tolerance * scale))
    return coefficients[first:]


def closed_loop_ss(A=None, B=None, poles=POLES) -> control.StateSpace:
    """``ss(A - B K, B, C, 0)`` with K from ``place_gain``; defaults to Appendix F's arm model."""
    if A is None or B is None:
        A, B = appendix_f_matrices()
    A = np.asarray(A, float)
    B = np.asarray(B, float).reshape(-1, 1)
    gain = place_gain(A, B, poles).reshape(1, -1)
    return control.ss(A - B @ gain, B, OUTPUT_MATRIX, np.zeros((1, 1)))


def closed_loop_tf(A=None, B=None, poles=POLES) -> control.TransferFunction:
    """
    G = ss2tf(A - B K, B, C, 0) with the round-off numerator term stripped.

    With the defaults (Appendix F's arm model) num = [0.01326, 0.137292],
    den = [1, 205, 11001, 50005].
    """
    num, den = control.tfdata(control.ss2tf(closed_loop_ss(A, B, poles)))
    return control.tf(strip_round_off(num[0][0]), np.asarray(den[0][0], float))


INITIAL_STATE = (0.01, 1.4, 0.0)   # x0 of the scripts' free response


def initial_condition_response(A=None, B=None, poles=POLES, initial_state=INITIAL_STATE):
    """
    Run the scripts' first ``lsim(A-B*K, B, C, 0, u=0, t=0:0.01:10, x0)``: the free closed loop.

    Returns
    -------
    control.TimeResponseData
        ``.time`` and ``.outputs`` (contraction, m, in the linear model).

    """
    t = np.linspace(0.0, 10.0, 1001)    # t = 0:0.01:10
    return control.initial_response(closed_loop_ss(A, B, poles), t,
                                    np.asarray(initial_state, float))


@lru_cache(maxsize=1)
def thesis_closed_loop() -> control.TransferFunction:
    """``closed_loop_tf()`` computed once (it does not change)."""
    return closed_loop_tf()


def frequency_response(G: control.TransferFunction, frequencies) -> np.ndarray:
    """G(j w) for each w (rad/s) as complex numbers."""
    num, den = (np.asarray(c[0][0], float) for c in control.tfdata(G))
    s = 1j * np.asarray(frequencies, dtype=float)
    return np.polyval(num, s) / np.polyval(den, s)


@dataclass(frozen=True)
class Harmonics:
    """``y(t) = sum_n amplitudes[n] cos(frequencies[n] t + phases[n])``."""

    amplitudes: np.ndarray   # m
    frequencies: np.ndarray  # rad/s
    phases: np.ndarray       # rad

    def evaluate(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        return sum((a * np.cos(w * t + p)
                    for a, w, p in zip(self.amplitudes, self.frequencies, self.phases)),
                   np.zeros_like(t))


def harmonic_inverse(G: control.TransferFunction, amplitudes, frequencies, t,
                     phases=None) -> np.ndarray:
    """
    Compute the inverse input of Appendix F, harmonic by harmonic.

    Parameters
    ----------
    G : control.TransferFunction
        The (closed-loop) model to invert; ``1/G`` must be finite at each frequency.
    amplitudes, frequencies : array_like
        Desired output ``sum a_n cos(w_n t + phase_n)``, frequencies in rad/s.
    t : array_like
        Times, s.
    phases : array_like, optional
        Phases of the desired harmonics, rad (zero in the thesis).

    Returns
    -------
    numpy.ndarray
        ``sum a_n |Ginv(j w_n)| cos(w_n t + phase_n + angle Ginv(j w_n))``, in the
        units of G's input.

    """
    amplitudes = np.asarray(amplitudes, dtype=float).ravel()
    frequencies = np.asarray(frequencies, dtype=float).ravel()
    phases = (np.zeros_like(amplitudes) if phases is None
              else np.asarray(phases, dtype=float).ravel())
    if not (amplitudes.shape == frequencies.shape == phases.shape):
        raise ValueError("amplitudes, frequencies and phases must have the same length")
    if not (np.all(np.isfinite(amplitudes)) and np.all(np.isfinite(frequencies))
            and np.all(np.isfinite(phases))):
        raise ValueError("harmonics must be finite")
    response = frequency_response(G, frequencies)
    if np.any(response == 0.0):
        raise ValueError("G has a zero at one of the frequencies: it cannot be inverted there")
    inverse = 1.0 / response
    return Harmonics(amplitudes * np.abs(inverse), frequencies,
                     phases + np.angle(inverse)).evaluate(t)


def appendix_f_time(period: float) -> np.ndarray:
    """``t = 0:T/100:T*10`` of the scripts, s."""
    if not (np.isfinite(period) and period > 0.0):
        raise ValueError(f"period must be a positive number of seconds, got {period}")
    return np.linspace(0.0, N_PERIODS * period, N_PERIODS * SAMPLES_PER_PERIOD + 1)


def appendix_f_reference(waveform: str, period: float, literal: bool = True,
                         height: float = HEIGHT) -> Harmonics:
    """
    Return the desired output's harmonics of an Appendix F script.

    Parameters
    ----------
    waveform : {"triangle", "sinusoidal"}
        The script's reference shape.
    period : float
        T, s (the thesis runs 0.1 and 1).
    literal : bool
        True: the scripts as written, index bug included. False: what they meant,
        the triangle from 0 to h with its h/2 offset (DC + 4 odd harmonics), and a
        real sine ``h/2 + (h/2) sin(2 pi t / T)``.
    height : float
        h, m.

    """
    if waveform not in WAVEFORMS:
        raise ValueError(f"waveform must be one of {WAVEFORMS}, got {waveform!r}")
    if not (np.isfinite(period) and period > 0.0):
        raise ValueError(f"period must be a positive number of seconds, got {period}")
    half_period = period / 2.0                    # L = T/2 of the scripts
    if waveform == "sinusoidal" and not literal:
        omega = 2.0 * np.pi / period
        return Harmonics(np.array([height / 2, height / 2]), np.array([0.0, omega]),
                         np.array([0.0, -np.pi / 2]))
    amplitudes = np.zeros(N_TERMS)                # A_y = zeros(Nterms, 1)
    frequencies = np.zeros(N_TERMS)               # w_y = zeros(Nterms, 1)
    # MATLAB's 1-based A_y(k) is amplitudes[k - 1] below.
    amplitudes[0] = height / 2 if waveform == "triangle" else np.pi ** 2 / 3
    frequencies[0] = 0.0
    for jj in range(2, N_TERMS + 1):
        n = jj - 1
        slot = (n if literal else jj) - 1         # the bug: A_y(n) instead of A_y(jj)
        if waveform == "triangle":
            amplitudes[slot] = (4 * height / np.pi ** 2) * (1 / (2 * n - 1) ** 2)
            frequencies[slot] = (2 * n - 1) * np.pi / half_period
        else:
            amplitudes[slot] = 4 * (-1) ** n * half_period / (n ** 2 * np.pi ** 2)
            frequencies[slot] = n * np.pi / half_period
    return Harmonics(amplitudes, frequencies, np.zeros(N_TERMS))


@dataclass(frozen=True)
class TrackingRun:
    """One Appendix F script run: desired, inverse input, achieved."""

    waveform: str
    period: float
    literal: bool
    t: np.ndarray
    desired: np.ndarray          # m
    inverse_input: np.ndarray    # G's input units (bar in the thesis's model)
    achieved: np.ndarray         # m

    @property
    def peak_inverse_input(self) -> float:
        return float(np.max(np.abs(self.inverse_input)))

    @property
    def error(self) -> np.ndarray:
        return self.desired - self.achieved

    @property
    def max_error(self) -> float:
        return float(np.max(np.abs(self.error)))

    @property
    def rms_error(self) -> float:
        return float(np.sqrt(np.mean(self.error ** 2)))

    @property
    def last_period_max_error(self) -> float:
        """Largest |error| over the last period (without lsim's start-up transient from rest)."""
        return float(np.max(np.abs(self.error[self.t >= self.t[-1] - self.period])))

    @property
    def desired_mean(self) -> float:
        return float(np.mean(self.desired))

    def summary(self) -> dict:
        return {
            "waveform": self.waveform, "period_s": self.period, "literal": self.literal,
            "desired_min_m": float(np.min(self.desired)),
            "desired_max_m": float(np.max(self.desired)),
            "desired_mean_m": self.desired_mean,
            "peak_inverse_input": self.peak_inverse_input,
            "max_error_m": self.max_error, "rms_error_m": self.rms_error,
            "last_period_max_error_m": self.last_period_max_error,
        }


def tracking_run(waveform: str, period: float, literal: bool = True,
                 G: control.TransferFunction | None = None) -> TrackingRun:
    """Run one Appendix F script: reference, inverse input, ``lsim(G, inv_ff, t)``."""
    G = thesis_closed_loop() if G is None else G
    reference = appendix_f_reference(waveform, period, literal)
    t = appendix_f_time(period)
    desired = reference.evaluate(t)
    inverse_input = harmonic_inverse(G, reference.amplitudes, reference.frequencies, t,
                                     reference.phases)
    achieved = np.asarray(control.forced_response(G, t, inverse_input).outputs,
                          dtype=float).ravel()
    return TrackingRun(waveform, float(period), literal, t, desired, inverse_input, achieved)
