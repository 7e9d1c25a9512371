"""
The sample rate the tracker is designed for, measured from the samples' stamps.

``estimate_rate`` reads one window of stamps; ``RateMeter`` measures windows until two
in a row agree (or takes the median of ``RATE_TRIES``); ``RateMeasurement`` is the
supervisor's part that redesigns the feedback once for a measured rate that differs
from ``sensor_rate`` by more than ``rate_tolerance``, or refuses to track if no design
fits (the safe setpoint, ERROR).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from pam_core.settings import SettingError

RATE_INTERVALS = 20                  # sample intervals the rate is measured over, at least
RATE_WINDOW = 0.25                   # s of stamps the rate is measured over, at least
RATE_SPREAD = 0.25                   # within +-25 % of a period's multiple: a regular interval
RATE_MULTIPLES = 8                   # samples a slow taker may skip in a row, at most
RATE_CANDIDATES = 256                # candidate periods tried, at most
RATE_SCORE_MARGIN = 0.05             # a longer period fitting nearly as many intervals wins
RATE_TRIES = 5                       # windows measured while two in a row disagree, at most


def estimate_rate(stamps_ns) -> tuple[float, float]:
    """
    Return (rate Hz, share of regular intervals) of a run of sample stamps.

    The tracker takes the newest sample (keep-last 1), so when it is slow the stamps it
    sees skip samples: their intervals are whole multiples of the sensor's period, give
    or take the stamps' jitter. After a stall of the host, samples arrive in a burst,
    some closer together than the period. The period is the longest candidate (each
    interval is one) of which nearly as many intervals as of any other are within
    ``RATE_SPREAD`` of a whole multiple (1 to ``RATE_MULTIPLES``), then the regular
    intervals' span over the periods in them; the share is the fraction of intervals
    within ``RATE_SPREAD`` of a whole multiple of that period.

    Parameters
    ----------
    stamps_ns : sequence of int
        Increasing sample stamps, ns.

    """
    intervals = np.diff(np.asarray(stamps_ns, dtype=np.int64)) * 1e-9
    if len(intervals) == 0 or intervals.min() <= 0.0:
        raise ValueError("need at least two increasing stamps to measure a rate")

    def regular(periods):
        """Which intervals fit a whole multiple of each period, and those multiples."""
        ratios = intervals / np.asarray(periods)[..., None]
        multiples = np.round(ratios)
        fits = ((multiples >= 1) & (multiples <= RATE_MULTIPLES)
                & (np.abs(ratios - multiples) <= RATE_SPREAD))
        return fits, multiples

    candidates = np.unique(intervals)
    if len(candidates) > RATE_CANDIDATES:   # a long burst: its quantiles are enough
        candidates = np.unique(np.quantile(intervals, np.linspace(0.0, 1.0, RATE_CANDIDATES)))
    scores = regular(candidates)[0].mean(axis=1)
    period = candidates[scores >= scores.max() - RATE_SCORE_MARGIN].max()
    for _refine in range(2):
        fits, multiples = regular(period)
        period = intervals[fits].sum() / multiples[fits].sum()
    return 1.0 / period, float(regular(period)[0].mean())


class RateMeter:
    """
    Windows of sample stamps measured until two in a row agree.

    Parameters
    ----------
    log : callable
        ``log(level, text)``, as the supervisor's.

    """

    def __init__(self, log: Callable[[str, str], None]):
        self.log = log
        self.stamps: list[int] = []
        self.estimates: list[float] = []

    def restart_window(self) -> None:
        """Drop the stamps of the window being filled (a gap is not an interval of the rate)."""
        self.stamps = []

    def add(self, stamp_ns: int, tolerance: float) -> tuple[float, float] | None:
        """
        Take one sample's stamp; return (rate Hz, share of regular intervals) once measured.

        Parameters
        ----------
        stamp_ns : int
            The sample's stamp, ns.
        tolerance : float
            Relative difference two windows' rates may have and agree (``rate_tolerance``).

        Returns
        -------
        tuple or None
            None while windows are still being measured; the median of ``RATE_TRIES``
            windows' rates (with a warning) when no two in a row agreed.

        """
        stamps = self.stamps
        stamps.append(stamp_ns)
        if len(stamps) <= RATE_INTERVALS or (stamps[-1] - stamps[0]) * 1e-9 < RATE_WINDOW:
            return None
        rate, regular = estimate_rate(stamps)
        self.stamps = []
        # a window a stall's backlog filled can mislead: two in a row must agree
        estimates = self.estimates
        estimates.append(rate)
        agreed = len(estimates) >= 2 and abs(rate / estimates[-2] - 1.0) <= tolerance
        if not agreed and len(estimates) < RATE_TRIES:
            if len(estimates) >= 2:
                self.log("info", f"sample rate {rate:.4g} Hz measured, {estimates[-2]:.4g} Hz "
                         "the window before: measuring again")
            return None
        if not agreed:
            rate = float(np.median(estimates))
            self.log("warning", "sample rate estimates disagree over "
                     f"{len(estimates)} windows ({', '.join(f'{r:.4g}' for r in estimates)} "
                     f"Hz): designing for their median, {rate:.4g} Hz")
        return rate, regular


class RateMeasurement:
    """
    The supervisor's part that designs for the measured sample rate (a mixin).

    Uses the coordinator's ``rate_meter``, ``settings``, ``rate``, ``measured_rate``,
    ``state``, ``refusal``, ``latency``, ``latency_source``, ``log`` and ``_redesign``.
    """

    def _measure(self, stamp_ns: int) -> None:
        measured = self.rate_meter.add(stamp_ns, self.settings.rate_tolerance)
        if measured is None:
            return
        rate, regular = measured
        self.measured_rate = rate
        if regular < 0.5:
            self.log("warning", f"sample intervals are irregular ({regular:.0%} within "
                     f"{RATE_SPREAD:.0%} of a whole number of periods): designing for "
                     f"{rate:.4g} Hz")
        if abs(rate / self.rate - 1.0) <= self.settings.rate_tolerance:
            self.log("info", f"sample rate {rate:.4g} Hz measured: as designed "
                     f"({self.rate:.4g} Hz)")
        else:
            try:
                self._redesign(rate)
            except SettingError as exc:
                self.state = "refused"
                self.refusal = (f"samples arrive at {rate:.4g} Hz, not the {self.rate:.4g} Hz "
                                f"designed for, and no design fits: {exc}")
                self.log("error", f"refusing to track: {self.refusal}; holding the safe "
                         "setpoint (0 Pa)")
                return
            self.log("warning", f"sample rate {rate:.4g} Hz measured, not the configured "
                     f"sensor_rate {self.settings.sensor_rate:.4g} Hz: redesigned for "
                     f"{rate:.4g} Hz (latency {self.latency * 1e3:.1f} ms, {self.latency_source})")
        self.state = "running"
