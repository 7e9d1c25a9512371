"""
When the tracker commands between samples: the schedule of the node's command thread.

After each answered sample (received at steady-clock time ``now``) the tracker
sends ``commands - 1`` more setpoints, one command period apart
(``TrackerSupervisor.command_between``), so that the valve follows the plan at
the command rate rather than in a staircase of the sample period. The schedule
is phase-locked to the samples' arrival: every command then takes effect a
link latency after the instant it stands for, as the sample's answer does. A
newer sample replaces the schedule; nothing is sent past a period's commands
(a late sample leaves the last command held, and the watchdog acts on a gap).
"""
from __future__ import annotations

import threading


class CommandSchedule:
    """The commands still due after the latest answered sample (thread-safe)."""

    def __init__(self):
        self._lock = threading.Lock()
        self._stamp_ns = 0
        self._arrival = 0.0
        self._period = 0.0
        self._next = 0           # index of the next command; 0: nothing due
        self._count = 0
        self.wake = threading.Event()   # set when the schedule changes

    def after_sample(self, stamp_ns: int, now: float, commands: int, command_period: float):
        """
        Schedule the commands after the sample ``stamp_ns`` answered at ``now``.

        Parameters
        ----------
        stamp_ns : int
            The answered sample's stamp, ns.
        now : float
            Steady-clock time of the answer, s.
        commands : int
            Setpoints per sample period, the answer included.
        command_period : float
            s between two commands.

        """
        with self._lock:
            self._stamp_ns, self._arrival, self._period = stamp_ns, now, command_period
            self._count = commands
            self._next = 1 if commands > 1 else 0
        self.wake.set()

    def cancel(self) -> None:
        """Drop what is due (the tracker stopped)."""
        with self._lock:
            self._next = 0
        self.wake.set()

    def next_due(self) -> float | None:
        """Return the steady-clock time of the next command, s (None: none due)."""
        with self._lock:
            return self._arrival + self._next * self._period if self._next else None

    def take(self, now: float) -> tuple[int, int] | None:
        """
        Return (sample stamp ns, index) of the command due at ``now``, or None; advance.

        A late call returns the latest command due and skips the missed ones.
        """
        with self._lock:
            if not self._next or now < self._arrival + self._next * self._period:
                return None
            # a thread that woke late sends the latest command due, not a burst of the missed
            index = min(self._count - 1, int((now - self._arrival) / self._period + 1e-9))
            index = max(index, self._next)
            self._next = index + 1 if index + 1 < self._count else 0
            return self._stamp_ns, index
