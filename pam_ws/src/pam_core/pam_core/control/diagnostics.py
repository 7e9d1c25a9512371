"""
The tracker's diagnostic: level, message and values, and the log lines the learning implies.

``Diagnostics`` is the supervisor's part that reads them (``diagnostic``); ``plan_text``
names what a motion aims at, in the diagnostic's and the log's words.
"""
from __future__ import annotations

from collections import deque

from .motion import Motion

OK, WARN, ERROR = 0, 1, 2            # diagnostic_msgs/DiagnosticStatus levels
COMPUTE_KEPT = 1000                  # answered samples the compute-time percentiles cover


def _percentile(values, q: float) -> float:
    if not values:
        return 0.0
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q / 100.0 * (len(ordered) - 1))))]


def plan_text(motion: Motion) -> str:
    """Return what ``motion`` aims at, in words: ``hold 12.00 mm``, ``sine``, ..."""
    if motion.kind == "trajectory":
        return f"trajectory {motion.goal.name}"
    if motion.kind in ("hold", "hold_here"):
        if motion.kind == "hold_here":
            return "hold (of the contraction found at the start)"
        return f"hold {motion.reference.position * 1e3:.2f} mm"
    return type(motion.reference).__name__.lower()


class Diagnostics:
    """
    The diagnostic of the tracker now (a mixin of ``TrackerSupervisor``).

    Uses the coordinator's ``tracker``, ``settings``, ``state``, ``refusal``, ``clock``,
    ``lock``, ``log``, the counts and times of the sample path, the rate, latency and
    command-rate values and their sources, ``problems``, ``holding_safe`` and
    ``_trajectory_values``.
    """

    def _init_diagnostics(self) -> None:
        self.max_compute = 0.0
        self.compute_times: deque = deque(maxlen=COMPUTE_KEPT)
        self._rate_window = (self.clock(), 0)
        self.loop_rate = 0.0
        self._ilc_status = "learning"
        self._ilc_periods = 0

    def diagnostic(self) -> tuple[int, str, dict]:
        """
        Return (level, message, values) of the tracker's status now.

        Also logs what changed in the learning since the last call.
        """
        with self.lock:
            return self._diagnostic()

    def _log_learning(self, ilc) -> None:
        """Log the learning's new status and each period it measured since the last call."""
        if ilc is not None and ilc.status != self._ilc_status:
            self._ilc_status = ilc.status
            rms = ", ".join(f"{r * 1e3:.3f}" for r in ilc.period_rms[-6:])
            self.log("warning", f"ilc {ilc.status} (last periods' RMS error, mm: {rms})")
        if ilc is not None and len(ilc.period_rms) != self._ilc_periods:
            self._ilc_periods = len(ilc.period_rms)
            if ilc.period_rms:
                self.log("info", f"ilc period {self._ilc_periods}: "
                         f"{ilc.period_rms[-1] * 1e3:.3f} mm RMS measured")

    def _diagnostic(self) -> tuple[int, str, dict]:
        tracker = self.tracker
        now = self.clock()
        start, count = self._rate_window
        if now - start >= 0.5:
            self.loop_rate = (tracker.samples - count) / (now - start)
            self._rate_window = (now, tracker.samples)
        ilc = tracker.ilc
        self._log_learning(ilc)
        problems = self.problems()
        if self.state == "refused":
            level, message = ERROR, f"refused: {self.refusal}"
        elif self.state == "measuring":
            level = OK if self.last_sample_wall is not None else ERROR
            message = ("measuring the sample rate (0 Pa)" if self.last_sample_wall is not None
                       else "waiting for samples (0 Pa)")
        elif self.holding_safe:
            level, message = ERROR, "no samples: holding 0 Pa"
        elif ilc is not None and ilc.frozen:
            level, message = WARN, f"ilc {ilc.status}"
        elif problems and tracker.target.kind == "reference":
            level, message = WARN, f"tracking; reference: {problems[0]}"
        else:
            level, message = OK, "tracking"
        values = {
            "loop_rate": self.loop_rate,
            "samples": tracker.samples,
            "saturation_count": tracker.saturation_count,
            "rms_error": tracker.rms.value,
            "samples_rejected": self.rejected,
            "sample_gaps": tracker.gaps,
            "max_compute_time": self.max_compute,
            "compute_time_p50": _percentile(self.compute_times, 50),
            "compute_time_p99": _percentile(self.compute_times, 99),
            "design_rate": self.rate,
            "measured_rate": self.measured_rate if self.measured_rate is not None else -1.0,
            "latency": self.latency,
            "latency_source": self.latency_source,
            "command_rate": self.command_rate,
            "commands_per_sample": self.commands,
            "command_rate_source": self.command_rate_source,
            "disturbance_adaptation": getattr(tracker.feedback, "adaptation", -1.0),
            "aim": plan_text(tracker.target),
            "feedforward": self.settings.feedforward,
            "feedback": self.settings.feedback,
            "ilc": ilc.status if ilc is not None else "off",
            "reference_start_ns": self.start_stamp_ns if self.start_stamp_ns is not None else -1,
        }
        values.update(self._trajectory_values())
        return level, message, values
