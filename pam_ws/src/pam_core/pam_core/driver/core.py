"""
The driver's logic without rclpy or a port: frames in, samples and taps out.

``DriverCore`` is everything the ``driver`` node decides: each frame's stamp
(the sample was taken a frame's transmission before the frame's end arrived),
the plausibility gate, the setpoint -> tap rule and when an unchanged tap is
sent again, the watchdog's decisions, the link state, every counter, and the
diagnostic level and message. The node only moves bytes and messages: it feeds
``on_bytes`` from its reader thread, ``on_setpoint`` from its setpoint thread,
and calls ``check_watchdog`` and ``diagnostic`` from its executor.

Thread safety: state shared between those threads is behind one lock; the
parser, converter and gate belong to the reader thread (``link_opened`` is
called from it too). Time is passed in through the injectable clocks, so the
rules are unit-tested without waiting.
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

OK, WARN, ERROR = 0, 1, 2          # diagnostic_msgs/DiagnosticStatus levels
LATENCY_WINDOW = 2048              # frames (setpoints) kept for the latency percentiles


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
        ``codec.link_latency``) and ``frame_rate_limit`` (Hz); floats in full
        precision (``repr``).

    """
    return {"baud": str(baud), "protocol": protocol,
            "frame_time": repr(codec.frame_time(baud)),
            "command_time": repr(codec.command_time(baud)),
            "link_latency": repr(codec.link_latency(baud)),
            "frame_rate_limit": repr(codec.line_frame_rate(baud))}


@dataclass(frozen=True)
class ReadOutcome:
    """What one read comes to, for the node to log and report."""

    recovered: bool = False   # a credible frame cleared a watchdog trip
    jump: str = ""            # the gate took a sensor jump as the truth: the WARN to log


@dataclass(frozen=True)
class SetpointAction:
    """What one setpoint comes to: rejected, held, or a command (sent or already in force)."""

    command: ValveCommand | None   # None when rejected
    send: bool = False             # write ``T###`` now
    held: bool = False             # no recent valid frame: nothing goes out
    rejection: str = ""            # why it was rejected


class DriverCore:
    """
    The ``driver`` node's decisions and counters.

    Parameters
    ----------
    config : DriverConfig
        Checked settings with the valve chain, calibration and geometry.
    clock : callable
        Monotonic time, s (watchdog, rates, warnings).
    perf_ns : callable
        High-resolution time, ns, for the latency figures.

    """

    def __init__(self, config: DriverConfig, clock: Callable[[], float] = time.monotonic,
                 perf_ns: Callable[[], int] = time.perf_counter_ns):
        s = config.settings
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
        self._clock = clock
        self._perf_ns = perf_ns
        self._lock = threading.Lock()
        self.link_state, self.link_reason = "connecting", ""
        self.connects = 0
        self.sent_tap: int | None = None      # last tap written to the PIC
        self.applied_tap: int | None = None   # last tap the PIC echoed (v2)
        self.valve_current: float | None = None   # A, last commanded loop current
        self.rejected = self.saturated = self.held = self.write_errors = self.out_of_reach = 0
        self.last_rejected = ""
        self.frame_rate = 0.0
        self._rate_window = (clock(), 0)
        self._last_taken_ns: int | None = None   # the freshest stamp of the last read
        self._warn_until = -float("inf")   # WARN until then: a setpoint was just rejected
        self._jump_warn_until = -float("inf")   # likewise: the gate just accepted a jump
        self._latencies_ns: collections.deque = collections.deque(maxlen=LATENCY_WINDOW)
        self._command_latencies_ns: collections.deque = collections.deque(maxlen=LATENCY_WINDOW)

    # --- live settings (executor thread) ------------------------------------------
    def apply(self, new: DriverSettings) -> None:
        """Put a checked live change into effect; the reader takes it at its next frame."""
        if new.rate_filter_cutoff != self.settings.rate_filter_cutoff:
            self.converter.rate_filter.set_cutoff(new.rate_filter_cutoff)
        self.settings = new

    # --- link (reader thread) --------------------------------------------------------
    def set_link_state(self, state: str, reason: str) -> bool:
        """Record the link state; return True if it changed."""
        with self._lock:
            changed = state != self.link_state
            self.link_state, self.link_reason = state, reason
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

    # --- setpoints (setpoint thread) -------------------------------------------------
    def on_setpoint(self, pressure: float) -> SetpointAction:
        """Decide what a pressure setpoint (Pa) comes to; counts it."""
        try:
            command = valve_command_for_setpoint(pressure, self.config.valve)
        except SetpointRejected as exc:
            with self._lock:
                self.rejected += 1
                self.last_rejected = str(exc)
                self._warn_until = self._clock() + self.settings.diagnostics_period
            return SetpointAction(None, rejection=str(exc))
        with self._lock:
            if command.saturated:
                self.saturated += 1
            if not self.watchdog.samples_fresh(self._clock()):
                self.held += 1
                return SetpointAction(command, held=True)   # no recent sample: hold safe
            # an unchanged tap is sent again only while the PIC reports a different one
            # (a lost command)
            send = command.tap != self.sent_tap or (self.applied_tap is not None
                                                    and self.applied_tap != command.tap)
            self.valve_current = command.current
        return SetpointAction(command, send=send)

    def tap_written(self, tap: int, latency_ns: int | None = None) -> None:
        """Note a tap (0 for ``V``) that reached the port; ``latency_ns``: since its setpoint."""
        with self._lock:
            self.sent_tap = tap
        if latency_ns is not None:
            self._command_latencies_ns.append(latency_ns)

    def write_failed(self) -> None:
        """Count a command that could not be written."""
        with self._lock:
            self.write_errors += 1

    def safe_command(self) -> ValveCommand:
        """Tap 0, the state the driver falls back to; its current is what is commanded now."""
        command = safe_command(self.config.valve)
        self.valve_current = command.current
        return command

    # --- watchdog and diagnostics (executor thread) --------------------------------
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
        """Good frames per second since the previous call (the diagnostics period)."""
        now = self._clock()
        then, good_then = self._rate_window
        good = self.parser.counters.good
        if now > then:
            self.frame_rate = (good - good_then) / (now - then)
        self._rate_window = (now, good)

    def diagnostic(self) -> tuple[int, str, dict]:
        """Return the node's diagnostic: (level, message, values) of the current state."""
        now = self._clock()
        s, c, dog = self.settings, self.parser.counters, self.watchdog
        with self._lock:
            link, reason, tripped = self.link_state, self.link_reason, dog.tripped
            fresh, silence = dog.samples_fresh(now), dog.silence(now)
            values = {
                "port": s.port, "baud": s.baud, "protocol": s.protocol,
                "mode": ("sensor and valve" if self.commands_enabled
                         else "sensor only (protocol v1: no valve commands)"),
                "link": link, "link_error": reason,
                "frame_rate": self.frame_rate, "line_limit_frame_rate": self.line_limit,
                "frame_rate_fraction_of_line": self.frame_rate / self.line_limit,
                "good_frames": c.good, "bad_frames": c.bad, "lost_frames": c.lost,
                "skipped_bytes": c.skipped_bytes, "last_bad_frame": c.last_reason,
                "last_tap": "none" if self.sent_tap is None else self.sent_tap,
                "applied_tap": "unknown" if self.applied_tap is None else self.applied_tap,
                "valve_current": "none" if self.valve_current is None else self.valve_current,
                "watchdog": "tripped" if tripped else ("ok" if fresh else "waiting for frames"),
                "watchdog_timeout": s.watchdog_timeout, "watchdog_trips": dog.trips,
                "silence_s": "never received" if silence is None else silence,
                "rejected_setpoints": self.rejected,
                "last_rejected_setpoint": self.last_rejected,
                "saturated_setpoints": self.saturated, "held_setpoints": self.held,
                "write_errors": self.write_errors, "connects": self.connects,
                "out_of_reach_frames": self.out_of_reach,
                "implausible_frames": self.gate.rejected,
                "sensor_jumps": self.gate.jumps, "last_sensor_jump": self.gate.last_jump,
                "frame_period": self.gate.period,
                "max_pressure": self.config.valve.max_pressure,
                "max_tap": self.config.valve.max_tap(),
            }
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
        if link != "connected":
            level, message = ERROR, f"serial link {link}: {reason}"
        elif tripped:
            vented = "valve vented" if self.commands_enabled else "cannot vent (v1)"
            level, message = ERROR, (f"watchdog tripped: no valid frame for "
                                     f"{values['silence_s']} s, {vented}")
        elif warnings:
            level, message = WARN, "; ".join(warnings)
        else:
            level, message = OK, (f"connected, {self.frame_rate:.1f} frames/s of "
                                  f"{self.line_limit:.1f} max")
        if not self.commands_enabled:
            message += "; sensor only (protocol v1)"
        return level, message, values

    # --- shutdown --------------------------------------------------------------------
    def shutdown_taps(self, step_period: float) -> list[int]:
        """Taps to send, one per ``step_period`` s, before the final ``V``."""
        return shutdown_ramp(self.sent_tap or 0, self.settings.shutdown_ramp_time,
                             step_period)[:-1]
