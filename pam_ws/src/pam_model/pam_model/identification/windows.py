"""The training parts of the recordings cut into windows, each simulated from a measured state."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from pam_model.identification.recording import Prepared, RecordingError

WINDOW = 2.0  # s of residuals per window
BURN_IN = 0.5  # s simulated before each window, residuals not used (~3 arm time constants)
# s, RK4 step of the fit's last pass (fastest mode ~95 rad/s: h omega = 0.24); the passes that
# find what the data tell use SEARCH_STEP (h omega = 0.5), whose error biased the force group's
# ratios by ~2 % on second_build, 3x their intervals
STEP = 2.5e-3
SEARCH_STEP = 5.0e-3


@dataclass
class Windows:
    """Every training window of every recording, and where its residuals come from."""

    start: np.ndarray  # s, simulation start (burn-in start) per window
    recording: np.ndarray  # index into the prepared recordings per window
    payload: np.ndarray  # kg per window
    x0: np.ndarray  # m, measured contraction at the start (before sensor zero and ADC bias)
    v0: np.ndarray  # m/s, its slope
    steps: int
    step: float
    res_window: np.ndarray  # per residual: its window
    res_k: np.ndarray  # per residual: grid interval index
    res_frac: np.ndarray  # per residual: position inside the interval
    res_measured: np.ndarray  # per residual: measured contraction, m

    def subset(self, keep: np.ndarray) -> "Windows":
        """Return the windows where ``keep`` (bool per window) holds, residuals renumbered."""
        rows = keep[self.res_window]
        renumber = np.cumsum(keep) - 1
        return dataclasses.replace(
            self, start=self.start[keep], recording=self.recording[keep],
            payload=self.payload[keep], x0=self.x0[keep], v0=self.v0[keep],
            res_window=renumber[self.res_window[rows]], res_k=self.res_k[rows],
            res_frac=self.res_frac[rows], res_measured=self.res_measured[rows])


def cut_windows(
    prepared: list[Prepared], window: float, burn_in: float, step: float, leave_out: bool = True
) -> Windows:
    """
    Cut the training parts into windows.

    With ``leave_out`` the samples in and ``LATE_RECOVERY`` after an unsure stretch of the
    command are no residuals, and a window left with less than a quarter of its samples
    is dropped.
    """
    starts, recs, payloads, x0s, v0s = [], [], [], [], []
    res_w, res_k, res_f, res_y = [], [], [], []
    steps = int(round((window + burn_in) / step))
    for r, prep in enumerate(prepared):
        rec = prep.rec
        t, x = rec.t, rec.contraction
        first = max(t[0], rec.command_t[0])
        parts = [(first, rec.held_out[0]), (rec.held_out[1], t[-1] + 1e-9)]
        for part_start, part_end in parts:
            s = part_start + burn_in
            while s + 0.25 * window <= part_end:
                end = min(s + window, part_end)
                rows = np.nonzero((t >= s) & (t < end))[0]
                every = len(rows)
                if leave_out and prep.timeline.overlaps(s - burn_in, end):
                    rows = rows[~prep.timeline.disturbed(t[rows])]
                if len(rows) >= max(3, 0.25 * every):
                    w = len(starts)
                    begin = s - burn_in
                    x0, v0 = _local_state(t, x, begin)
                    starts.append(begin)
                    recs.append(r)
                    payloads.append(rec.payload)
                    x0s.append(x0)
                    v0s.append(v0)
                    position = (t[rows] - begin) / step
                    k = np.minimum(np.floor(position).astype(int), steps - 1)
                    res_w.append(np.full(len(rows), w))
                    res_k.append(k)
                    res_f.append(position - k)
                    res_y.append(x[rows])
                s += window
    if not starts:
        raise RecordingError("no training data outside the held-out part")
    return Windows(
        np.array(starts),
        np.array(recs),
        np.array(payloads, float),
        np.array(x0s),
        np.array(v0s),
        steps,
        step,
        np.concatenate(res_w),
        np.concatenate(res_k),
        np.concatenate(res_f),
        np.concatenate(res_y),
    )


def _local_state(
    t: np.ndarray, x: np.ndarray, at: float, half: float = 0.03
) -> tuple[float, float]:
    """
    (contraction, slope) at ``at`` from a parabola through the samples within +-half s.

    A line is biased by the curvature where the arm swings (up to ~0.2 mm at a window's
    start with a 0.5 kg payload, whose slower arm the burn-in does not forget): an error
    the windows share, which biased the force group's members by ~1 % with two payloads.
    """
    rows = np.nonzero(np.abs(t - at) <= half)[0]
    if len(rows) < 3:
        i = int(np.clip(np.searchsorted(t, at), 0, len(t) - 1))
        return float(x[i]), 0.0
    _, slope, intercept = np.polyfit(t[rows] - at, x[rows], 2)
    return float(intercept), float(slope)
