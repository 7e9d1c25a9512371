"""
The tracker's watchdog: no sample for ``watchdog_timeout`` -> the safe setpoint.

``Watchdog`` is the supervisor's part that interrupts the tracker (no integration; a soft
restart when samples return), aborts the trajectories it was following and tells the
node to publish the safe setpoint (0 Pa) until samples return.
"""
from __future__ import annotations


class Watchdog:
    """
    The watchdog over the samples' arrival (a mixin of ``TrackerSupervisor``).

    Uses the coordinator's ``lock``, ``clock``, ``settings``, ``state``, ``tracker``,
    ``last_sample_wall``, ``started_wall``, ``rate_meter``, ``log`` and
    ``_abort_trajectories``.
    """

    def check(self) -> bool:
        """
        Run the watchdog; return True if the node should publish the safe setpoint now.

        No sample for ``watchdog_timeout``: the tracker stops integrating (it restarts
        softly when samples return) and the safe setpoint is commanded.
        """
        with self.lock:
            now = self.clock()
            timeout = self.settings.watchdog_timeout
            stale = self.last_sample_wall is None or now - self.last_sample_wall > timeout
            if self.state == "refused":
                return True
            if not stale:
                return False
            if self.state == "running":
                # running but not answering (every sample raises) is a hold too, said once
                self.state = "holding_safe"
                if self.tracker.running:         # samples stopped
                    self.tracker.interrupt()
                    said = f"no sample for {timeout:g} s: holding 0 Pa until samples return"
                else:                            # samples arrive, none can be answered
                    said = (f"no sample answered for {timeout:g} s (last: "
                            f"{self.last_rejection}): holding 0 Pa until one is")
                self.log("error", said)
                self._abort_trajectories(f"no sample for {timeout:g} s (the watchdog's safe "
                                         "hold): holding where the arm is when samples return")
            elif self.state == "measuring":
                self.rate_meter.restart_window()     # a gap is not an interval of the rate
            return self.last_sample_wall is not None or now - self.started_wall > timeout

    @property
    def holding_safe(self) -> bool:
        """Return True while nothing but the safe setpoint is commanded."""
        return self.state in ("holding_safe", "refused") or not self.tracker.running
