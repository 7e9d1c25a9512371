"""
The driver's logic without rclpy or a port: frames in, samples and commands out.

``DriverCore`` is everything the ``driver`` node decides: each frame's stamp
(the sample was taken a frame's transmission before the frame's end arrived),
the plausibility gate, the setpoint -> tap rule, which command goes on the line
and when (``CommandLine``: at most one unsent, the older dropped), the keepalive
re-send of the held tap, the setpoint timeout, the watchdog and the guard over
the watchdog's own timer, the link state, every counter, and the diagnostic
level and message. The node only moves bytes and messages: it feeds
``on_bytes`` from its reader thread and ``on_setpoint`` from its setpoint
thread, runs ``tick`` from its executor's steady-clock timer and
``check_guard`` / ``due_command`` from its command thread, and writes each
``Command`` the core hands out, reporting it with ``command_written``.

Thread safety: state shared between those threads is behind one lock; the
parser, converter and gate belong to the reader thread (``link_opened`` is
called from it too). Time is passed in through the injectable clocks (steady:
``time.monotonic`` in the node, which no parameter switches), so the rules are
unit-tested without waiting.
"""
from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from pam_core.driver import codec
from pam_core.driver.config import DriverConfig, DriverSettings
from pam_core.driver.safety import (SetpointRejected, ValveCommand, Watchdog, safe_command,
                                    shutdown_ramp, valve_command_for_setpoint)
from pam_core.driver.sensing import (JointSample, PlausibilityGate, SensorConverter,
                                     read_stamps_ns)
from pam_core.driver.serial_link import ReconnectBackoff
from pam_core.settings import SettingError

OK, WARN, ERROR = 0, 1, 2          # diagnostic_msgs/DiagnosticStatus levels
LATENCY_WINDOW = 2048              # frames (setpoints) kept for the latency percentiles
GUARD_PERIOD_MAX = 0.05            # s: the command thread checks the guard at least this often
MIN_WAKE = 2.0e-4                  # s: the shortest sleep of the command thread


def link_values(baud: int, protocol: str) -> dict:
    """
    Return what the driver knows of its link, for ``driver/link`` (strings, SI).

    Parameters
    ----------
    baud : int
        Line rate, bit/s.
    protocol : str
        ``v1`` or ``v2``.

    Returns
    -------
    dict
        ``baud``, ``protocol``, ``frame_time`` (s, one frame on the line),
        ``command_time`` (s, one ``T###`` on the line), ``link_latency`` (s,
        ``codec.link_latency``), ``frame_rate_limit`` (Hz) and
        ``command_rate_limit`` (commands/s the line carries to the PIC,
        ``baud / 50``); floats in full precision (``repr``).

    """
    return {"baud": str(baud), "protocol": protocol,
            "frame_time": repr(codec.frame_time(baud)),
            "command_time": repr(codec.command_time(baud)),
            "link_latency": repr(codec.link_latency(baud)),
            "frame_rate_limit": repr(codec.line_frame_rate(baud)),
            "command_rate_limit": repr(1.0 / codec.command_time(baud))}


@dataclass(frozen=True)
class ReadOutcome:
    """What one read comes to, for the node to log and report."""

    recovered: bool = False   # a credible frame cleared a watchdog trip
    jump: str = ""            # the gate took a sensor jump as the truth: the WARN to log


@dataclass(frozen=True)
class Command:
    """A command for the PIC: the bytes to write and what they command."""

    data: bytes                          # ``T###\n`` or ``V\n``
    tap: int                             # 0 for ``V``
    current: float                       # A, the loop current of that tap
    why: str                             # setpoint, keepalive, watchdog, ...
    received_perf_ns: int | None = None  # ``perf_ns`` at its setpoint (command latency)

    @property
    def publish(self) -> bool:
        """Whether ``valve/current_command`` gets its current once written (not a re-send)."""
        return self.why != "keepalive"


@dataclass(frozen=True)
class SetpointAction:
    """What one setpoint comes to: rejected, held, written now, queued, or already in force."""

    command: ValveCommand | None   # None when rejected
    write: Command | None = None   # write this now (the line is free)
    queued: bool = False           # waits for the line; the command thread writes it
    in_force: bool = False         # the PIC has that tap already: nothing to write
    held: bool = False             # no recent valid frame (or the guard tripped): nothing goes out
    rejection: str = ""            # why it was rejected


class CommandLine:
    """
    The host-to-PIC direction of the line: when it is free, and the one command waiting.

    Rule: a write of ``n`` bytes occupies ``n * 10 / baud`` s of line time (8N1),
    from when the line is free (the end of the previous write's line time, or
    the write itself if later). A command is unsent while the line is busy: it
    waits in the single slot until the line is free; a newer command replaces it
    and the older one is dropped (counted). So the line never holds more than
    the command being sent, and the command that goes out is always the newest.
    The line time is computed, not read back: a pty carries bytes at once
    whatever the baud (as ``virtual_pic`` paces its frames, this paces the
    commands), and a UART's kernel buffer would queue, late, whatever is
    written faster than the line. ``V`` is never queued: it is written at once
    and empties the slot.

    Parameters
    ----------
    baud : int
        Line rate, bit/s.

    """

    def __init__(self, baud: int):
        self.byte_time = codec.BITS_PER_BYTE / baud
        self.rate_limit = 1.0 / codec.command_time(baud)   # T### commands/s
        self.free_at = -float("inf")
        self.pending: Command | None = None
        self.sent = self.dropped = 0

    def busy(self, now: float) -> bool:
        """Whether the previous write is still on the line at ``now`` (s)."""
        return now < self.free_at

    def hold(self, command: Command | None) -> None:
        """Put ``command`` in the slot (None empties it); a command it replaces is dropped."""
        if self.pending is not None:
            self.dropped += 1
        self.pending = command

    def written(self, data: bytes, now: float) -> None:
        """Note a write at ``now`` (s): the line is busy for its line time from when it is free."""
        self.free_at = max(now, self.free_at) + len(data) * self.byte_time
        self.sent += 1


class DriverCore:
    """
    The ``driver`` node's decisions and counters.

    Parameters
    ----------
    config : DriverConfig
        Checked settings with the valve chain, calibration and geometry.
    clock : callable
        Steady monotonic time, s (watchdog, guard, timeouts, line time, rates).
    perf_ns : callable
        High-resolution time, ns, for the latency figures.

    Raises
    ------
    SettingError
        If ``keepalive_period`` is not below ``setpoint_timeout``.

    """

    def __init__(self, config: DriverConfig, clock: Callable[[], float] = time.monotonic,
                 perf_ns: Callable[[], int] = time.perf_counter_ns):
        s = config.settings
        if not s.keepalive_period < s.setpoint_timeout:
            raise SettingError(f"keepalive_period {s.keepalive_period:g} s must be below "
                               f"setpoint_timeout {s.setpoint_timeout:g} s (the held tap is "
                               "re-sent only while setpoints are fresh)")
        self.config = config
        self.settings = s
        self.commands_enabled = s.commands_enabled
        self.line_limit = codec.line_frame_rate(s.baud)
        self.frame_ns = round(1e9 / self.line_limit)   # one frame on the line
        self.parser = codec.FrameParser(s.protocol)
        self.converter = SensorConverter(config.hall, config.geometry, s.rate_filter_cutoff)
        # no checksum on the wire: a corrupted digit can leave a well-formed frame with a
        # false value; the gate measures the firmware's frame period, the line's is its floor
        self.gate = PlausibilityGate(s.max_contraction_rate, s.jump_tolerance,
                                     1.0 / self.line_limit)
        self.watchdog = Watchdog(s.watchdog_timeout)
        self.backoff = ReconnectBackoff(maximum=s.reconnect_backoff_max)
        self.line = CommandLine(s.baud)
        self._clock = clock
        self._perf_ns = perf_ns
        self._lock = threading.Lock()
        self.link_state, self.link_reason = "connecting", ""
        self.connects = 0
        self.sent_tap: int | None = None      # last tap written to the PIC
        self.applied_tap: int | None = None   # last tap the PIC echoed (v2)
        self.valve_current: float | None = None   # A, current of the last command written
        self.rejected = self.saturated = self.held = self.write_errors = self.out_of_reach = 0
        self.keepalives = self.setpoint_timeouts = self.guard_trips = 0
        self.last_rejected = ""
        self.frame_rate = self.commands_sent_rate = self.commands_dropped_rate = 0.0
        self._rate_window = (clock(), 0, 0, 0)
        self._last_taken_ns: int | None = None   # the freshest stamp of the last read
        self._last_write = -float("inf")      # when the last command was written
        self._last_setpoint: float | None = None   # when the last valid setpoint came
        self._setpoint_timed_out = False      # vented for want of setpoints, until the next
        self._tick_at: float | None = None    # when the watchdog timer last ran
        self._guard_tripped = False           # it had not run for watchdog_timeout
        # the first periodic report one period after start, as every later one: the port is
        # opened by then, so a start does not report its "connecting" as an ERROR
        self._next_diagnostics = clock() + self.settings.diagnostics_period
        self._warn_until = -float("inf")   # WARN until then: a setpoint was just rejected
        self._jump_warn_until = -float("inf")   # likewise: the gate just accepted a jump
        self._latencies_ns: collections.deque = collections.deque(maxlen=LATENCY_WINDOW)
        self._command_latencies_ns: collections.deque = collections.deque(maxlen=LATENCY_WINDOW)

    # --- live settings (executor thread) ------------------------------------------
    def apply(self, new: DriverSettings) -> None:
        """Put a checked live change into effect; the reader takes it at its next frame."""
        if new.rate_filter_cutoff != self.settings.rate_filter_cutoff:
            self.converter.rate_filter.set_cutoff(new.rate_filter_cutoff)
        if new.diagnostics_period != self.settings.diagnostics_period:
            self._next_diagnostics = self._clock() + new.diagnostics_period
        self.settings = new

    # --- link (reader thread) --------------------------------------------------------
    def set_link_state(self, state: str, reason: str) -> bool:
        """Record the link state; return True if it changed."""
        with self._lock:
            changed = state != self.link_state
            self.link_state, self.link_reason = state, reason
            if state != "connected":
                self.line.hold(None)   # the port is closed: what waited is not sent
        return changed

    def link_opened(self) -> bool:
        """Start afresh on a newly opened port; return True if the link state changed."""
        self.backoff.reset()
        self.parser.reset()
        self.converter.reset()
        self.gate.reset()
        with self._lock:
            self.watchdog.arm(self._clock())
            self.connects += 1
        return self.set_link_state("connected", "")

    def on_bytes(self, data: bytes, arrival_ns: int, arrival_perf_ns: int,
                 publish: Callable[[int, JointSample], None]) -> ReadOutcome:
        """
        Parse what arrived and publish each credible frame's sample.

        Parameters
        ----------
        data : bytes
            What one read returned.
        arrival_ns : int
            Node-clock time of the read, ns.
        arrival_perf_ns : int
            ``perf_ns`` at the read (for the read-to-publish latency).
        publish : callable
            ``publish(taken_ns, sample)`` for each credible frame, in order.

        Returns
        -------
        ReadOutcome
            Whether a credible frame cleared a watchdog trip, and the WARN of a
            sensor jump the gate accepted (WARN on ``/diagnostics`` for one
            diagnostics period).

        """
        frames = self.parser.feed(data)
        if not frames:
            return ReadOutcome()
        # One read can hold several frames: each gets its own stamp, a measured firmware
        # period apart and after the previous read's (a tracker measures its sample rate
        # from the stamps and rejects samples whose stamp does not advance)
        gate = self.gate
        taken_ns = read_stamps_ns(arrival_ns, len(frames), self.frame_ns,
                                  round(gate.period * 1e9), self._last_taken_ns)
        self._last_taken_ns = taken_ns[-1]
        hall, convert = self.config.hall, self.converter.convert
        jumps = gate.jumps
        verdicts = gate.accept_read([t * 1e-9 for t in taken_ns],
                                    [hall.contraction_for_millivolts(f.millivolts)
                                     for f in frames],
                                    [f.counter for f in frames])
        credible = 0
        for frame, taken, credible_frame in zip(frames, taken_ns, verdicts):
            if not credible_frame:
                continue  # well-formed but a jump no muscle makes: a corrupted digit
            credible += 1
            sample = convert(taken * 1e-9, frame.millivolts)
            publish(taken, sample)
            self._latencies_ns.append(self._perf_ns() - arrival_perf_ns)
            if not sample.in_reach:
                self.out_of_reach += 1
        jump = ""
        if gate.jumps != jumps:
            jump = gate.jump_report()
            with self._lock:
                self._jump_warn_until = self._clock() + self.settings.diagnostics_period
        if not credible:
            return ReadOutcome(jump=jump)
        with self._lock:
            recovered = self.watchdog.frame(self._clock())
            self.applied_tap = frames[-1].tap
        return ReadOutcome(recovered, jump)

    # --- commands (setpoint thread, command thread; the node writes under one lock) ----
    def _may_command(self, now: float) -> bool:
        """Whether a setpoint's tap may go out now: fresh frames, a running watchdog timer."""
        return (self.watchdog.samples_fresh(now) and self._tick_at is not None
                and not self._guard_tripped and self.link_state == "connected")

    def on_setpoint(self, pressure: float, received_perf_ns: int | None = None) -> SetpointAction:
        """
        Decide what a pressure setpoint (Pa) comes to; counts it.

        A valid setpoint, held or not, keeps the setpoints fresh (it resumes after a
        setpoint timeout). Its tap goes out at once if the line is free, else it
        waits in ``CommandLine``'s slot (replacing, dropping, an older one). A tap
        equal to the latest one commanded is not written again, unless the PIC's
        echo still shows another tap after the echo had time to come back (a lost
        command; the keepalive repeats it too).
        """
        try:
            valve = valve_command_for_setpoint(pressure, self.config.valve)
        except SetpointRejected as exc:
            with self._lock:
                self.rejected += 1
                self.last_rejected = str(exc)
                self._warn_until = self._clock() + self.settings.diagnostics_period
            return SetpointAction(None, rejection=str(exc))
        now = self._clock()
        with self._lock:
            self._last_setpoint = now
            self._setpoint_timed_out = False
            if valve.saturated:
                self.saturated += 1
            if not self._may_command(now):
                self.held += 1
                return SetpointAction(valve, held=True)   # no recent sample: hold safe
            line = self.line
            echo_due = now - self._last_write > codec.command_time(self.settings.baud) \
                + 2.0 * self.gate.period
            lost = echo_due and self.applied_tap is not None and self.applied_tap != valve.tap
            if valve.tap == self.sent_tap and not lost:
                line.hold(None)   # what waited is superseded by the tap already in force
                return SetpointAction(valve, in_force=True)
            if line.pending is not None and line.pending.tap == valve.tap:
                return SetpointAction(valve, queued=True)
            command = Command(codec.encode_tap_command(valve.tap), valve.tap, valve.current,
                              "setpoint", received_perf_ns)
            if line.busy(now):
                line.hold(command)
                return SetpointAction(valve, queued=True)
            line.hold(None)   # the line is free: the newest goes out now, not what waited
        return SetpointAction(valve, write=command)

    def vent_command(self, why: str) -> Command:
        """``V`` (tap 0), to write at once; nothing that waited goes out after it."""
        valve = safe_command(self.config.valve)
        with self._lock:
            self.line.hold(None)
        return Command(codec.encode_vent(), 0, valve.current, why)

    def due_command(self) -> Command | None:
        """
        Return the command the command thread writes now, or None.

        The waiting setpoint once the line is free (if it still may go out), else
        the keepalive: the held tap again when no command was written for
        ``keepalive_period`` while setpoints are fresh.
        """
        now = self._clock()
        s = self.settings
        with self._lock:
            line = self.line
            if not self.commands_enabled or line.busy(now):
                return None
            if line.pending is not None:
                command, line.pending = line.pending, None
                if self._may_command(now):
                    return command
                line.dropped += 1
            if not self._keepalive_on(now) or now - self._last_write < s.keepalive_period:
                return None
            tap = self.sent_tap
        return Command(codec.encode_tap_command(tap), tap,
                       self.config.valve.current_for_tap(tap), "keepalive")

    def next_wake(self) -> float:
        """Seconds the command thread may sleep before ``check_guard`` / ``due_command``."""
        now = self._clock()
        s = self.settings
        wake = min(GUARD_PERIOD_MAX, s.watchdog_timeout / 4.0)
        with self._lock:
            if self.line.pending is not None:
                wake = min(wake, self.line.free_at - now)
            elif self._keepalive_on(now):
                wake = min(wake, max(self._last_write + s.keepalive_period,
                                     self.line.free_at) - now)
        return max(wake, MIN_WAKE)

    def _keepalive_on(self, now: float) -> bool:
        """Whether the held tap is kept alive: setpoints fresh and it may go out (lock held)."""
        return (self.commands_enabled and self.sent_tap is not None
                and self._last_setpoint is not None and not self._setpoint_timed_out
                and now - self._last_setpoint <= self.settings.setpoint_timeout
                and self._may_command(now))

    def command_written(self, command: Command, written: bool) -> None:
        """Note the outcome of writing ``command``: in force on success, an error count if not."""
        now = self._clock()
        with self._lock:
            if not written:
                self.write_errors += 1
                return
            self.line.written(command.data, now)
            self._last_write = now
            self.sent_tap = command.tap
            self.valve_current = command.current
            if command.why == "keepalive":
                self.keepalives += 1
        if command.received_perf_ns is not None:
            self._command_latencies_ns.append(self._perf_ns() - command.received_perf_ns)

    # --- watchdog, guard, setpoint timeout and diagnostics ----------------------------
    def tick(self) -> tuple[bool, str | None, str | None, bool]:
        """
        Run the watchdog timer's checks (executor thread).

        Returns
        -------
        tuple
            ``(resumed, watchdog_error, setpoint_timeout, diagnostics_due)``:
            whether this tick cleared a guard trip; the error to log if the
            watchdog trips now (then vent); the warning to log if the setpoint
            timeout expires now (then vent); whether the periodic diagnostics are due.

        """
        now = self._clock()
        with self._lock:
            self._tick_at = now
            resumed, self._guard_tripped = self._guard_tripped, False
            timeout = self._check_setpoint_timeout(now)
            due = now >= self._next_diagnostics
            if due:   # at most once a tick, with no catch-up burst after a stall
                period = self.settings.diagnostics_period
                self._next_diagnostics = max(self._next_diagnostics + period, now)
        if due:
            self.update_frame_rate()
        return resumed, self.check_watchdog(), timeout, due

    def _check_setpoint_timeout(self, now: float) -> str | None:
        if (not self.commands_enabled or self._last_setpoint is None
                or self._setpoint_timed_out):
            return None
        silence = now - self._last_setpoint
        if silence <= self.settings.setpoint_timeout:
            return None
        self._setpoint_timed_out = True
        self.setpoint_timeouts += 1
        return (f"no setpoint for {silence:.3f} s (setpoint_timeout "
                f"{self.settings.setpoint_timeout:g} s): venting (V) until the next setpoint")

    def check_guard(self) -> str | None:
        """
        Return the error to log if the watchdog timer stopped running (then vent), else None.

        Called from the command thread, on the same steady clock: once the timer
        has run, a gap of more than ``watchdog_timeout`` since it last ran trips
        the guard (once per stall); setpoints are held until the timer runs again.
        """
        now = self._clock()
        with self._lock:
            if self._tick_at is None or self._guard_tripped:
                return None
            late = now - self._tick_at
            if late <= self.settings.watchdog_timeout:
                return None
            self._guard_tripped = True
            self.guard_trips += 1
        vent = "venting (V)" if self.commands_enabled else "cannot vent in protocol v1"
        return (f"watchdog guard: the watchdog timer did not run for {late:.3f} s, {vent}; "
                "setpoints held until it runs again")

    def check_watchdog(self) -> str | None:
        """Return the error to log if the watchdog trips now (then vent), else None."""
        now = self._clock()
        with self._lock:
            tripped = self.watchdog.check(now)
            silence = self.watchdog.silence(now)
        if not tripped:
            return None
        silence_text = ("no frame since the link opened" if silence is None
                        else f"no valid frame for {silence:.3f} s")
        vent = "venting (V)" if self.commands_enabled else "cannot vent in protocol v1"
        return f"watchdog: {silence_text}, {vent}"

    def update_frame_rate(self) -> None:
        """Good frames and commands sent / dropped per second since the previous call."""
        now = self._clock()
        then, good_then, sent_then, dropped_then = self._rate_window
        good = self.parser.counters.good
        with self._lock:
            sent, dropped = self.line.sent, self.line.dropped
        if now > then:
            self.frame_rate = (good - good_then) / (now - then)
            self.commands_sent_rate = (sent - sent_then) / (now - then)
            self.commands_dropped_rate = (dropped - dropped_then) / (now - then)
        self._rate_window = (now, good, sent, dropped)

    def _setpoint_state(self) -> str:
        if not self.commands_enabled:
            return "not subscribed (protocol v1)"
        if self._last_setpoint is None:
            return "none yet"
        return "timed out: vented" if self._setpoint_timed_out else "fresh"

    def _values(self, now: float) -> dict:
        """Return the diagnostic values of the current state (the lock held)."""
        s, c, dog, line = self.settings, self.parser.counters, self.watchdog, self.line
        silence = dog.silence(now)
        return {
            "port": s.port, "baud": s.baud, "protocol": s.protocol,
            "mode": ("sensor and valve" if self.commands_enabled
                     else "sensor only (protocol v1: no valve commands)"),
            "link": self.link_state, "link_error": self.link_reason,
            "frame_rate": self.frame_rate, "line_limit_frame_rate": self.line_limit,
            "frame_rate_fraction_of_line": self.frame_rate / self.line_limit,
            "good_frames": c.good, "bad_frames": c.bad, "lost_frames": c.lost,
            "skipped_bytes": c.skipped_bytes, "last_bad_frame": c.last_reason,
            "last_tap": "none" if self.sent_tap is None else self.sent_tap,
            "applied_tap": "unknown" if self.applied_tap is None else self.applied_tap,
            "valve_current": "none" if self.valve_current is None else self.valve_current,
            "watchdog": ("tripped" if dog.tripped else
                         "ok" if dog.samples_fresh(now) else "waiting for frames"),
            "watchdog_timeout": s.watchdog_timeout, "watchdog_trips": dog.trips,
            "watchdog_timer": ("stalled" if self._guard_tripped else
                               "not started" if self._tick_at is None else "ok"),
            "watchdog_timer_stalls": self.guard_trips,
            "silence_s": "never received" if silence is None else silence,
            "setpoints": self._setpoint_state(), "setpoint_timeout": s.setpoint_timeout,
            "setpoint_timeouts": self.setpoint_timeouts,
            "setpoint_age_s": ("never received" if self._last_setpoint is None
                               else now - self._last_setpoint),
            "rejected_setpoints": self.rejected,
            "last_rejected_setpoint": self.last_rejected,
            "saturated_setpoints": self.saturated, "held_setpoints": self.held,
            "commands_sent": line.sent, "commands_dropped": line.dropped,
            "commands_sent_per_s": self.commands_sent_rate,
            "commands_dropped_per_s": self.commands_dropped_rate,
            "command_rate_limit": line.rate_limit,
            "keepalive_period": s.keepalive_period, "keepalives_sent": self.keepalives,
            "write_errors": self.write_errors, "connects": self.connects,
            "out_of_reach_frames": self.out_of_reach,
            "implausible_frames": self.gate.rejected,
            "sensor_jumps": self.gate.jumps, "last_sensor_jump": self.gate.last_jump,
            "frame_period": self.gate.period,
            "max_pressure": self.config.valve.max_pressure,
            "max_tap": self.config.valve.max_tap(),
        }

    def diagnostic(self) -> tuple[int, str, dict]:
        """Return the node's diagnostic: (level, message, values) of the current state."""
        now = self._clock()
        with self._lock:
            values = self._values(now)
            tick_at = self._tick_at
            warnings = []
            if now < self._warn_until:
                warnings.append(f"setpoint rejected: {self.last_rejected}")
            if now < self._jump_warn_until:
                warnings.append(self.gate.jump_report())
        for key, window in (("publish_latency_p99_ms", self._latencies_ns),
                            ("command_latency_p99_ms", self._command_latencies_ns)):
            latencies = list(window)
            if latencies:
                values[key] = float(np.percentile(latencies, 99)) * 1e-6
        vented = "valve vented" if self.commands_enabled else "cannot vent (v1)"
        if values["link"] != "connected":
            level, message = ERROR, f"serial link {values['link']}: {values['link_error']}"
        elif values["watchdog_timer"] == "stalled":
            level, message = ERROR, (f"watchdog timer stalled for {now - tick_at:.3f} s, "
                                     f"{vented}; setpoints held")
        elif values["watchdog"] == "tripped":
            level, message = ERROR, (f"watchdog tripped: no valid frame for "
                                     f"{values['silence_s']} s, {vented}")
        elif values["setpoints"] == "timed out: vented":
            warnings.insert(0, f"no setpoint for {values['setpoint_age_s']:.3f} s: valve "
                               "vented until the next setpoint")
            level, message = WARN, "; ".join(warnings)
        elif warnings:
            level, message = WARN, "; ".join(warnings)
        else:
            level, message = OK, (f"connected, {self.frame_rate:.1f} frames/s of "
                                  f"{self.line_limit:.1f} max")
        if not self.commands_enabled:
            message += "; sensor only (protocol v1)"
        return level, message, values

    # --- shutdown --------------------------------------------------------------------
    def tap_command(self, tap: int, why: str) -> Command:
        """``T###`` for ``tap`` (the shutdown ramp's steps)."""
        return Command(codec.encode_tap_command(tap), tap,
                       self.config.valve.current_for_tap(tap), why)

    def shutdown_taps(self, step_period: float) -> list[int]:
        """Taps to send, one per ``step_period`` s, before the final ``V``."""
        return shutdown_ramp(self.sent_tap or 0, self.settings.shutdown_ramp_time,
                             step_period)[:-1]
