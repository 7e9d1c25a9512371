"""
Iterative learning control: learn the periodic residual from period to period.

Harmonic (frequency-domain) ILC. During each period the measured tracking error
is averaged into ``bins`` phase bins. At the end of the period its Fourier
coefficients E_k (k = 1..harmonics) update the learned input

    U_k <- U_k + gain * E_k / P(j k w0)

where P is the model's response from an added pressure command to the
contraction with the feedback loop closed (``plant_response``). Dividing by
P is the phase lead (it anticipates the valve and arm lags); keeping only the
harmonics up to ``harmonics`` is the Q filter (an ideal zero-phase low-pass,
which keeps the update robust where the model is poor and drops the sensor's
quantisation noise); ``gain`` < 1 makes the update monotonic while the model's
phase error at each kept harmonic stays well below 90 degrees. The mean (k = 0)
is left to the feedback's integral action so the two never fight. The first
``warmup_periods`` after a start or a sensor gap are not learned from: their
error is the loop's transient, not a periodic residual.

Guard: the RMS error of each finished period is kept, and its floor is the
lowest median of three consecutive periods (a single period's minimum is
biased low by the noise). A period more than ``outlier_factor`` times the
floor is not learned from (a glitch: late samples, a knock); ``guard_periods``
such periods in a row, or ``guard_periods`` periods in a row each more than
``divergence_factor`` times the floor, means learning would diverge: the
learned input is reset to the best one seen (``on_divergence='freeze'``)
or to zero (``'reset'``), learning stops, and ``status`` says why. (Requiring
only a rising error froze learning on sensor noise alone: three rises in a row
happen by chance every couple of dozen periods.)

Resume: a run of bad periods is also what a burst of host stalls makes (on the
real nodes here, a few seconds of 10-100 ms pauses of the tracker), and a
freeze for good would end learning for the rest of the run. So once
``guard_periods`` periods in a row are back within ``divergence_factor`` of the
floor on the kept input, learning resumes at half the gain (if the update was
the cause, the next try is more cautious), at most ``max_resumes`` times;
then it stays stopped.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np


@dataclass(frozen=True)
class IlcConfig:
    """ILC settings; see the module docstring."""

    bins: int
    harmonics: int
    gain: float
    guard_periods: int = 3
    divergence_factor: float = 1.5  # guard_periods in a row this many times the floor: diverging
    on_divergence: str = "freeze"
    max_correction: float = 2.0e5   # Pa, bound on the learned input's amplitude
    warmup_periods: int = 2         # periods after a (re)start watched but not learned from
    outlier_factor: float = 3.0     # a period this many times the floor is not learned from
    max_resumes: int = 3            # times learning resumes (at half the gain each) after a stop

    def __post_init__(self):
        if self.bins < 8:
            raise ValueError(f"ILC bins must be >= 8, got {self.bins}")
        if not 1 <= self.harmonics < self.bins // 2:
            raise ValueError(f"ILC harmonics must be in 1..{self.bins // 2 - 1}, "
                             f"got {self.harmonics}")
        if not 0.0 < self.gain < 1.0:
            raise ValueError(f"ILC gain must be in (0, 1) for a monotonic update, got {self.gain}")
        if not self.outlier_factor > 1.0:
            raise ValueError(f"ILC outlier_factor must be > 1, got {self.outlier_factor}")
        if not self.divergence_factor > 1.0:
            raise ValueError(f"ILC divergence_factor must be > 1, got {self.divergence_factor}")
        if self.warmup_periods < 0:
            raise ValueError(f"ILC warmup_periods must be >= 0, got {self.warmup_periods}")
        if self.max_resumes < 0:
            raise ValueError(f"ILC max_resumes must be >= 0, got {self.max_resumes}")
        if self.guard_periods < 1:
            raise ValueError(f"ILC guard_periods must be >= 1, got {self.guard_periods}")
        if self.on_divergence not in ("freeze", "reset"):
            raise ValueError("ILC on_divergence must be 'freeze' or 'reset', "
                             f"got {self.on_divergence!r}")


class HarmonicIlc:
    """
    Periodic learned feedforward, updated once per period.

    Parameters
    ----------
    period : float
        Reference period, s.
    plant_response : callable
        ``omega (rad/s) -> complex``: contraction (m) per added pressure (Pa)
        at that angular frequency, with the feedback loop closed.
    config : IlcConfig

    """

    def __init__(self, period: float, plant_response: Callable[[float], complex],
                 config: IlcConfig):
        if not (math.isfinite(period) and period > 0.0):
            raise ValueError(f"ILC needs a periodic reference, got period {period!r}")
        self.period = period
        self.config = config
        w0 = 2.0 * math.pi / period
        response = np.array([complex(plant_response(k * w0))
                             for k in range(1, config.harmonics + 1)])
        if not np.all(np.isfinite(response)) or np.any(np.abs(response) == 0.0):
            raise ValueError("ILC plant_response must be finite and non-zero at every learned "
                             "harmonic")
        self._full_learning = config.gain / response     # Pa per m, per harmonic
        self._learning = self._full_learning
        self.coefficients = np.zeros(config.harmonics, dtype=complex)   # U_k, Pa
        self._table = np.zeros(config.bins)
        self._best = (math.inf, self.coefficients.copy())
        self.period_rms: list[float] = []
        self.frozen = False
        self.status = "learning"
        self._start_period()
        self._period_index = None
        self._warmup_left = config.warmup_periods
        self._outliers = 0
        self._floor = math.inf
        self.resumes = 0
        self._good_since_stop = 0

    # --- applying ------------------------------------------------------
    def correction(self, t: float) -> float:
        """Learned input at time t (s from the reference start), Pa (linear interpolation)."""
        position = (t % self.period) / self.period * self.config.bins
        i = int(position) % self.config.bins
        frac = position - int(position)
        table = self._table
        return float(table[i] * (1.0 - frac) + table[(i + 1) % self.config.bins] * frac)

    # --- learning ------------------------------------------------------
    def record(self, t: float, error: float) -> None:
        """Add one measured error sample (m) at time t; updates at each period boundary."""
        if not math.isfinite(error):
            return
        index = int(t // self.period)
        if self._period_index is None:
            self._period_index = index
        elif index != self._period_index:
            if index == self._period_index + 1:
                self._end_period()
            self._start_period()      # a jump of more than one period: discard the partial one
            self._period_index = index
        b = int((t % self.period) / self.period * self.config.bins) % self.config.bins
        self._sums[b] += error
        self._counts[b] += 1

    @property
    def floor(self) -> float:
        """
        Return the lowest median of three consecutive period RMS errors, m.

        The lowest single one before there are three; inf before the first period.
        """
        return self._floor

    def _add_period_rms(self, rms: float) -> None:
        history = self.period_rms
        history.append(rms)
        if len(history) < 3:
            self._floor = min(history)
        else:
            recent = self._floor if len(history) > 3 else math.inf
            self._floor = min(recent, float(np.median(history[-3:])))

    def interrupt(self) -> None:
        """
        Discard the current period's samples (e.g. a sensor gap), keep what was learned.

        The next ``warmup_periods`` (the loop's restart transient) are not learned from.
        """
        self._start_period()
        self._period_index = None
        self._warmup_left = self.config.warmup_periods

    def adopt(self, other: "HarmonicIlc") -> None:
        """Continue from what ``other`` (same period, other settings) learned and measured."""
        n = min(len(other.coefficients), len(self.coefficients))
        self.coefficients[:n] = other.coefficients[:n]
        self._best = (other._best[0], self.coefficients.copy())
        self.period_rms = list(other.period_rms)
        self._floor = other._floor
        self._warmup_left = other._warmup_left
        self._rebuild_table()

    def close_period(self) -> None:
        """End the current period now (a trajectory's iteration ends when it has been run)."""
        if self._period_index is not None:
            self._end_period()
        self._start_period()
        self._period_index = None

    def reset(self) -> None:
        self.coefficients[:] = 0.0
        self._table[:] = 0.0
        self._best = (math.inf, self.coefficients.copy())
        self.period_rms.clear()
        self._floor = math.inf
        self.frozen = False
        self.status = "learning"
        self.resumes = 0
        self._learning = self._full_learning
        self.interrupt()

    def _start_period(self) -> None:
        self._sums = np.zeros(self.config.bins)
        self._counts = np.zeros(self.config.bins, dtype=int)

    def _end_period(self) -> None:
        filled = self._counts > 0
        if filled.sum() < self.config.bins // 2:
            return   # too sparse a period to learn from
        centres = (np.arange(self.config.bins) + 0.5) / self.config.bins
        errors = np.interp(centres, centres[filled], self._sums[filled] / self._counts[filled],
                           period=1.0)
        rms = float(np.sqrt(np.mean(errors ** 2)))
        self._add_period_rms(rms)
        if self.frozen:
            self._watch_for_resume(rms)
            return
        if self._warmup_left > 0:     # a start-up transient is not a periodic residual
            self._warmup_left -= 1
            return
        floor = self.floor
        if len(self.period_rms) > 1 and rms > self.config.outlier_factor * floor:
            # a glitch (late samples, a bump) is not a periodic residual: do not learn from it,
            # but a run of such periods is divergence
            self._outliers += 1
            if self._outliers >= self.config.guard_periods:
                self._stop_learning()
            return
        self._outliers = 0
        if rms < self._best[0]:
            self._best = (rms, self.coefficients.copy())
        if self._diverging():
            self._stop_learning()
            return
        spectrum = np.fft.rfft(errors) / self.config.bins * 2.0
        # the bins sample the error at their centres: undo the half-bin delay
        k = np.arange(1, self.config.harmonics + 1)
        error_k = (spectrum[1:self.config.harmonics + 1]
                   * np.exp(-1j * np.pi * k / self.config.bins))
        self.coefficients += self._learning * error_k
        peak = np.sum(np.abs(self.coefficients))
        if peak > self.config.max_correction:
            self.coefficients *= self.config.max_correction / peak
        self._rebuild_table()

    def _diverging(self) -> bool:
        n = self.config.guard_periods
        history = self.period_rms
        if len(history) < n + 1:
            return False
        limit = self.config.divergence_factor * self.floor
        return all(rms > limit for rms in history[-n:])

    def _watch_for_resume(self, rms: float) -> None:
        if self.resumes >= self.config.max_resumes:
            return
        good = rms <= self.config.divergence_factor * self.floor
        self._good_since_stop = self._good_since_stop + 1 if good else 0
        if self._good_since_stop >= self.config.guard_periods:
            self.resumes += 1
            self._learning = 0.5 * self._learning
            self.frozen = False
            self._outliers = 0
            self._good_since_stop = 0
            gain = self.config.gain * 0.5 ** self.resumes
            self.status = f"learning (resumed {self.resumes}x, gain {gain:g})"

    def _stop_learning(self) -> None:
        if self.config.on_divergence == "freeze":
            self.coefficients = self._best[1].copy()
            self.status = (f"frozen: error grew to {self.period_rms[-1] * 1e3:.3f} mm RMS; "
                           f"kept the best period's input ({self._best[0] * 1e3:.3f} mm)")
        else:
            self.coefficients[:] = 0.0
            self.status = (f"reset: error grew to {self.period_rms[-1] * 1e3:.3f} mm RMS; "
                           "learned input cleared")
        if self.resumes < self.config.max_resumes:
            self.status += "; resumes after good periods"
        else:
            self.status += f"; stopped for good after {self.resumes} resumes"
        self.frozen = True
        self._good_since_stop = 0
        self._rebuild_table()

    def _rebuild_table(self) -> None:
        phase = np.arange(self.config.bins) / self.config.bins
        k = np.arange(1, self.config.harmonics + 1)
        # u(t) = Re sum_k U_k exp(j k w0 t)
        self._table = np.real(np.exp(2j * np.pi * np.outer(phase, k)) @ self.coefficients)
