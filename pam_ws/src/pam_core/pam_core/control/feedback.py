"""
State feedback around the reference trajectory, with a disturbance observer for integral action.

The feedforward drives the plant along the reference; what remains is a small
deviation ``d = state - nominal state``, governed near the operating point by
pam_model's linearisation ``d' = A d + B (du + w)``, ``dy = C d``, with ``du``
the pressure command beyond the feedforward (Pa) and ``w`` an input disturbance
(Pa) that stands for everything the model gets wrong (mismatch, hysteresis,
payload). The controller

- estimates ``[d, w]`` from the contraction error alone with a Kalman filter
  (``pam_core.control.observer``) fed the command *actually applied* after the
  valve limits, so nothing winds up while the valve saturates;
- commands ``du = -K d_hat - w_hat``: subtracting ``w_hat`` is the integral
  action (a constant mismatch is estimated and cancelled, so the static error
  goes to zero), ``K`` comes from pole placement (default) or discrete LQR on
  ``(A, B)`` with python-control.

The design needs no knowledge of the model's state coordinates: the LQR weights
the output and its rate (``C`` and ``C A``), so any state ordering
``pam_model.linearise`` returns works.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from collections import deque

import control
import numpy as np

from .observer import KalmanObserver, discretise, kalman_gain
from .saturation import Limits

MIN_STEP = 1e-5            # s: shorter propagation steps are skipped (observer grid: 0.1 ms)
ADAPTATION_LEVELS = 9      # observer gains from the slow disturbance rate to the full one
# Where the innovations' slow content (``WhitenessTest.ratio``) starts and ends the adaptation.
# 1 is white noise of the variance the observer assumes (``measurement_std``, 0.3 mm, about 3.4x
# the sensor's own noise at 3 mV); the observer's own integral (disturbance) state removes most
# of the innovations' slow part where the model describes the plant (0.0013-0.0021 in process,
# 3 mV noise, 500 Hz and the 9600 link, three noise seeds), an error it does not explain brings
# it back (0.009 at the equilibrium with a 20 % force error, up to 0.017). Against the assumed
# variance, not the innovations' own: a burst of late samples on a loaded host raises their
# variance but must not hide a slow error. Tuned on the in-process rows (bench_tracking:
# sine_1hz, smooth_steps_4s, the model_0p8 / model_1p2 / second_build cases).
WHITE_RATIO = 0.007
CORRELATED_RATIO = 0.009
# The adaptation's top: the disturbance estimate's 45-degree frequency (``disturbance_bandwidth``)
# times the loop's dead time (``StateFeedback.delay`` plus half a sample period) at most this,
# rad. At 56.5 Hz on the 9600 link (33.7 ms) the full rate (25 rad/s) made the loop ring on the
# nodes at 10-20 Hz (virtual_pic + driver + tracker, 2026-12-24: 0.12-0.25 mm against 0.075-0.08
# with the top at 0.1x / 0.2x); this keeps 0.23x there (in process: model_0p8 at 56 Hz 1.59 %
# of p-p against 1.50 % at 1x, model_1p2 1.12 against 1.13 %) and every level at 500 Hz.
DEAD_TIME_PHASE = 0.7
# Innovations enter the test clipped to this many times their own RMS (``WhitenessTest``).
WHITENESS_CLIP = 2.0


def disturbance_bandwidth(ad: np.ndarray, c: np.ndarray, gain: np.ndarray, dt: float) -> float:
    """
    Return where the observer's disturbance estimate lags a true input disturbance by 45 deg.

    Parameters
    ----------
    ad : array (n + 1, n + 1)
        The augmented model over one sample (``KalmanObserver.matrices``), the disturbance last.
    c : array (1, n + 1)
        Its output row.
    gain : array (n + 1,)
        The observer's (filter) gain.
    dt : float
        Sample period, s.

    Returns
    -------
    float
        rad/s (inf: the estimate lags less than 45 deg up to the Nyquist frequency).

    """
    n = ad.shape[0] - 1
    gain = np.asarray(gain, float).reshape(-1, 1)
    closed = ad @ (np.eye(n + 1) - gain @ c)
    for omega in np.geomspace(0.1, math.pi / dt, 160):
        z = np.exp(1j * omega * dt)
        # the contraction a disturbance at omega makes, then the filter's estimate of it
        y = (c[:, :n] @ np.linalg.solve(z * np.eye(n) - ad[:n, :n], ad[:n, n:]))[0, 0]
        predicted = np.linalg.solve(z * np.eye(n + 1) - closed, ad @ gain)[:, 0] * y
        estimate = predicted[-1] + gain[-1, 0] * (y - (c @ predicted)[0])
        if abs(np.angle(estimate)) > math.pi / 4:
            return float(omega)
    return math.inf


class WhitenessTest:
    """
    How much slow content the innovations carry: 0 (the model explains what is seen) .. 1.

    ``ratio``: the innovations' exponential mean over ``time_constant`` s, squared and
    averaged over 5 time constants, against ``noise_variance * dt / (2 tau - dt)`` (that
    mean's variance for white noise of ``noise_variance``, m^2): 1 for such noise, below 1
    for weaker or high-passed innovations, large for a slow error. ``level``: the ratio
    mapped linearly from ``WHITE_RATIO`` (0) to ``CORRELATED_RATIO`` (1).

    Each innovation enters the mean clipped to ``clip`` (default ``WHITENESS_CLIP``) times
    the innovations' own RMS over 5 time constants: a few wild ones (a sample or a command
    landing off its time on a jittery link) move the test by a bounded step, while a slow
    error, which raises that RMS as much as it shifts the mean, passes whole.
    """

    def __init__(self, time_constant: float, noise_variance: float,
                 clip: float = WHITENESS_CLIP):
        self.time_constant = time_constant
        self.noise_variance = noise_variance
        self.clip = clip
        self.reset()

    def reset(self) -> None:
        self.mean = 0.0
        self.mean_square_of_mean = 0.0
        self.mean_square = self.noise_variance   # the innovations' own, m^2 (the clip's scale)
        self.ratio = 0.0
        self.level = 0.0

    def add(self, innovation: float, dt: float) -> float:
        """Take one innovation (m) after dt s; return the level."""
        if dt <= 0.0:
            return self.level
        a = min(1.0, dt / self.time_constant)
        slow = min(1.0, dt / (5.0 * self.time_constant))
        limit = self.clip * math.sqrt(self.mean_square)
        self.mean_square += slow * (innovation ** 2 - self.mean_square)
        self.mean += a * (min(max(innovation, -limit), limit) - self.mean)
        self.mean_square_of_mean += slow * (self.mean ** 2 - self.mean_square_of_mean)
        self.ratio = self.mean_square_of_mean / (self.noise_variance * a / (2.0 - a))
        self.level = min(max((self.ratio - WHITE_RATIO) / (CORRELATED_RATIO - WHITE_RATIO),
                             0.0), 1.0)
        return self.level


@dataclass(frozen=True)
class StateFeedbackDesign:
    """
    Tuning of the state feedback and its observer.

    The tracker's parameters (method, poles, measurement_std, disturbance_rate)
    have no default here: ``pam_core.control.design.state_design`` reads them
    from ``TrackerSettings``, the one place their defaults are written.

    Attributes
    ----------
    method : {'place', 'lqr'}
        'place': the arm's lightly damped mode moved to the given poles and the
        regulator's lag pole only a little; a fast pressure pole (what LQR with
        these output weights picks) asks the regulator for pressure rates far
        beyond its slew limit and feeds back an unmeasured pressure.
    position_weight : float
        LQR weight on the contraction error, 1/m^2 (relative to ``pressure_weight``).
    rate_weight : float
        LQR weight on the contraction-rate error, s^2/m^2.
    pressure_weight : float
        LQR weight on the feedback command, 1/Pa^2.
    poles : tuple
        Continuous closed-loop poles (rad/s, complex allowed) for 'place'; one per state
        of the model (pam_model: theta, omega, pressure).
    measurement_std : float
        Contraction measurement noise the observer assumes, m. Above the sensor's own
        (ADC step / sqrt(12) plus noise), the filter is slower and robust to late
        sample stamps.
    disturbance_rate : float
        Expected drift of the input disturbance, Pa/sqrt(s): larger = faster integral action.
    deadband : float
        Innovation dead band of the observer, m (see ``KalmanObserver.correct``);
        negative: half the ADC step of the contraction sensor. Off by default
        (bench/results.md compares).
    innovation_gate : float
        Innovations beyond +- this (m) are clipped, so a late stamp or a glitch moves
        the estimate by a bounded step. Off by default: a tight gate keeps the filter
        from following the start-up transient.
    process_std : float
        White acceleration noise on the model's rate state (its second state,
        omega for pam_model), per sqrt(s): fast force errors the observer should
        follow through the state rather than through the disturbance.
    slow_factor : float
        In (0, 1]: the observer's disturbance rate while its innovations carry no slow
        content (the model describes the plant: only the sensor's noise is left to
        see) is this part of ``disturbance_rate``, so the feedback adds little noise;
        as slow content appears (an error the model does not explain) it rises to
        ``disturbance_rate`` (``WhitenessTest``). 1: fixed.
    whiteness_time : float
        Time constant of that test, s.

    """

    method: str
    poles: tuple
    measurement_std: float
    disturbance_rate: float
    position_weight: float = 1.0 / (0.2e-3) ** 2
    rate_weight: float = 0.0
    pressure_weight: float = 1.0 / (0.5e5) ** 2
    process_std: float = 1.0
    deadband: float = 0.0      # m; < 0: half the sensor's ADC step (set by build_tracker)
    innovation_gate: float = math.inf   # m, innovations are clipped to +- this
    slow_factor: float = 0.02   # disturbance rate where the model is right, of disturbance_rate
    whiteness_time: float = 0.5   # s, time constant of the innovations' whiteness test

    def __post_init__(self):
        if self.method not in ("lqr", "place"):
            raise ValueError(f"feedback method must be 'lqr' or 'place', got {self.method!r}")
        if not self.innovation_gate > 0.0:
            raise ValueError("feedback innovation_gate must be > 0 m, "
                             f"got {self.innovation_gate!r}")
        if not 0.0 < self.slow_factor <= 1.0 or not self.whiteness_time > 0.0:
            raise ValueError("feedback slow_factor must be in (0, 1] and whiteness_time > 0 s")
        for name in ("position_weight", "rate_weight", "pressure_weight", "measurement_std",
                     "disturbance_rate", "process_std"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"feedback {name} must be a finite number >= 0, got {value!r}")
        if self.pressure_weight <= 0.0 or self.measurement_std <= 0.0:
            raise ValueError("feedback pressure_weight and measurement_std must be > 0")


def _matrices(a, b, c):
    """Return (A, B, C) as float arrays of shapes (n, n), (n, 1), (1, n)."""
    return (np.asarray(a, float), np.asarray(b, float).reshape(-1, 1),
            np.asarray(c, float).reshape(1, -1))


def state_gain(a, b, c, dt: float, design: StateFeedbackDesign) -> np.ndarray:
    """Discrete state-feedback gain K (1, n) for du = -K d on the sampled model."""
    a, b, c = _matrices(a, b, c)
    ad, bd = discretise(a, b, dt)
    if design.method == "place":
        poles = np.asarray(design.poles, dtype=complex)
        if poles.size != a.shape[0]:
            raise ValueError(f"pole placement needs {a.shape[0]} poles for this model, "
                             f"got {poles.size}")
        if np.any(poles.real >= 0.0):
            raise ValueError(f"poles must be in the left half plane, got {design.poles}")
        return np.asarray(control.place(ad, bd, np.exp(poles * dt)), float).reshape(1, -1)
    rate_row = c @ a
    q = design.position_weight * c.T @ c + design.rate_weight * rate_row.T @ rate_row
    q = q + 1e-9 * np.trace(q) * np.eye(a.shape[0])   # keeps Q > 0 for the Riccati solver
    k, _, _ = control.dlqr(ad, bd, q, np.array([[design.pressure_weight]]))
    return np.asarray(k, float).reshape(1, -1)


class StateFeedback:
    """
    Observer-based state feedback with disturbance cancellation (integral action).

    Parameters
    ----------
    a, b, c : arrays
        Linearised model (deviation coordinates): (n, n), (n, 1), (1, n).
        Input: pressure command, Pa. Output: contraction, m.
    nominal_dt : float
        Sample period the observer is designed for, s.
    design : StateFeedbackDesign
    command_dt : float, optional
        Command period the state gain is designed for, s (default ``nominal_dt``):
        with several commands per sample (``between``) the gain acts on the
        observer's prediction at each command.

    """

    def __init__(self, a, b, c, nominal_dt: float, design: StateFeedbackDesign,
                 command_dt: float | None = None):
        a, b, c = _matrices(a, b, c)
        n = a.shape[0]
        self.design = design
        self.command_dt = nominal_dt if command_dt is None else command_dt
        self.gain = state_gain(a, b, c, self.command_dt, design)
        # augmented model: the disturbance w enters like the input and is constant
        a_aug = np.zeros((n + 1, n + 1))
        a_aug[:n, :n] = a
        a_aug[:n, n:] = b
        b_aug = np.vstack([b, [[0.0]]])
        c_aug = np.hstack([c, [[0.0]]])
        process = np.zeros((n + 1, n + 1))
        # unmodelled forces enter as acceleration: the model's second state is the rate
        # (pam_model.linearise: [theta, omega, pressure])
        process[1, 1] = design.process_std ** 2
        process[n, n] = design.disturbance_rate ** 2
        self.observer = KalmanObserver(a_aug, b_aug, c_aug, nominal_dt, process,
                                       design.measurement_std ** 2)
        # the observer's gains from the slow disturbance rate (index 0) to the full one
        self._gains = [self.observer.gain]
        if design.slow_factor < 1.0:
            self._gains = []
            for factor in np.geomspace(design.slow_factor, 1.0, ADAPTATION_LEVELS):
                process[n, n] = (factor * design.disturbance_rate) ** 2
                self._gains.append(kalman_gain(
                    discretise(a_aug, b_aug, nominal_dt)[0], c_aug, process * nominal_dt,
                    design.measurement_std ** 2))
        ad_aug = discretise(a_aug, b_aug, nominal_dt)[0]
        self._bandwidths = [disturbance_bandwidth(ad_aug, c_aug, gain, nominal_dt)
                            for gain in self._gains]
        self._nominal_dt = nominal_dt
        self._white = WhitenessTest(design.whiteness_time, design.measurement_std ** 2)
        self._full_gain = np.append(self.gain[0], 1.0)    # du = -[K 1] [d; w]
        self.delay = 0.0       # s from a command to its effect (``Tracker``: the latency)
        self.reset()

    @property
    def delay(self) -> float:
        """Return the time from a command to its effect, s (``Tracker``: the latency)."""
        return self._delay

    @delay.setter
    def delay(self, value: float) -> None:
        self._delay = value
        dead_time = value + 0.5 * self._nominal_dt
        # the highest observer gain whose disturbance estimate the dead time leaves in phase
        self.top_level = max([0] + [i for i, bandwidth in enumerate(self._bandwidths)
                                    if bandwidth * dead_time <= DEAD_TIME_PHASE])

    def reset(self) -> None:
        self.observer.reset()
        self._white.reset()
        self._now = 0.0            # s: the time the estimate is for (since the reset)
        self._input = 0.0          # Pa: the command deviation in effect at the plant then
        self._inputs: deque = deque()   # (effect time s, Pa) issued, not yet in effect
        self._issued = None        # Pa: the last command, issued at _now (applied() corrects it)
        self._level = 0.0          # index into the observer gains (fractional: interpolated)

    def carry_over(self, old: "StateFeedback") -> None:
        """Take ``old``'s estimate and the commands it has in flight (a bumpless change)."""
        self.observer.reset(old.observer.state)
        self._now, self._input, self._issued = old._now, old._input, old._issued
        self._inputs = deque(old._inputs)

    def _advance(self, dt: float) -> None:
        """Propagate the estimate dt s, each command taking effect ``delay`` after its issue."""
        if self._issued is not None:
            self._inputs.append((self._now + self.delay, self._issued))
            self._issued = None
        end = self._now + max(dt, 0.0)
        while self._inputs and self._inputs[0][0] <= end:
            at, command = self._inputs.popleft()
            if at - self._now > MIN_STEP:
                self.observer.predict(self._input, at - self._now)
                self._now = at
            self._input = command
        if end - self._now > MIN_STEP:
            self.observer.predict(self._input, end - self._now)
        self._now = end

    def _ahead(self) -> np.ndarray:
        """
        Return the estimate ``delay`` s ahead, through the commands in flight.

        What a command issued now acts on: a predictor for the dead time.
        """
        state, t, command = self.observer.state, self._now, self._input
        if self.delay <= 0.0:
            return state
        for at, following in self._inputs:
            if at - t > MIN_STEP:
                ad, bd = self.observer.matrices(at - t)
                state, t = ad @ state + bd[:, 0] * command, at
            command = following
        end = self._now + self.delay
        if end - t > MIN_STEP:
            ad, bd = self.observer.matrices(end - t)
            state = ad @ state + bd[:, 0] * command
        return state

    @property
    def adaptation(self) -> float:
        """Return where the disturbance rate is, 0 (slow) .. 1 (``disturbance_rate``)."""
        return self._level / (len(self._gains) - 1) if len(self._gains) > 1 else 1.0

    def _adapt(self, innovation: float, dt: float) -> None:
        """Set the observer's gain for the innovations' whiteness, at most ``top_level``."""
        if len(self._gains) == 1:
            return
        level = min(self._white.add(innovation, dt) * (len(self._gains) - 1), self.top_level)
        self._level = level
        low = min(int(level), len(self._gains) - 2)
        w = level - low
        self.observer.gain = (1.0 - w) * self._gains[low] + w * self._gains[low + 1]

    @property
    def disturbance(self) -> float:
        """Estimated input disturbance, Pa."""
        return float(self.observer.state[-1])

    def update(self, error: float, dt: float, limits: Limits | None = None) -> tuple[float, bool]:
        """
        One sample: returns (feedback command Pa, saturated).

        Parameters
        ----------
        error : float
            reference - measured contraction, m.
        dt : float
            Time since the previous command (a sample's or one ``between``), s.
        limits : Limits, optional
            Range this command may take (the valve range minus feedforward and ILC).

        """
        self._advance(dt)
        # the model's output is measured - reference
        self._adapt(-error - float(self.observer.c[0] @ self.observer.state), dt)
        self.observer.correct(-error, max(self.design.deadband, 0.0), self.design.innovation_gate)
        return self._law(limits)

    def _law(self, limits: Limits | None) -> tuple[float, bool]:
        """Return (command Pa, saturated) on the estimate ``delay`` ahead; issue it."""
        command = -float(self._full_gain @ self._ahead())
        saturated = False
        if limits is not None:
            clamped = limits.clamp(command)
            saturated = clamped != command
            command = clamped
        self._issued = command
        return command, saturated

    def between(self, dt: float, limits: Limits | None = None) -> tuple[float, bool]:
        """
        One command between samples: returns (feedback command Pa, saturated).

        The estimate is propagated ``dt`` s (since the last command) with the commands
        in effect, and the gain acts on the prediction; no measurement is fused.
        """
        self._advance(dt)
        return self._law(limits)

    def applied(self, command: float) -> None:
        """Tell the observer the command really issued, after the final clamp and the taps."""
        self._issued = command

    def closed_loop_response(self, a, b, c, omega: float, dt: float) -> complex:
        """
        Contraction per added pressure at omega (rad/s) with this loop closed (sampled model).

        With an observer fed the applied input, an input added to the command
        sees ``C (zI - Ad + Bd K)^-1 Bd`` (the estimation error is not excited
        by it) with the disturbance estimate, which only rejects slow inputs,
        neglected above its bandwidth.
        """
        a, b, c = _matrices(a, b, c)
        ad, bd = discretise(a, b, dt)
        z = np.exp(1j * omega * dt)
        closed = ad - bd @ self.gain
        return complex((c @ np.linalg.solve(z * np.eye(ad.shape[0]) - closed, bd))[0, 0])
