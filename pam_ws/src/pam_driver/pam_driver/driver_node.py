"""`driver`: the serial bridge between the rig's PIC16F877A and ROS 2 topics.

A reader thread owns the port: it reads whatever arrived (never blocking the
executor), parses frames, and publishes ``/muscle/contraction`` and
``/joint_states`` stamped with the time the frame's sample was taken (its
arrival less its transmission time), straight from that thread. The
executor runs the setpoint subscription (setpoint -> nearest tap -> ``T###``),
the watchdog timer and the 1 Hz diagnostics. When the port fails the reader
thread closes it and reopens it with backoff; the watchdog vents the valve when
frames stop. ``shutdown()`` (called by pam_ros.node_main after spinning stops)
ramps the tap down and sends ``V`` before the port closes.

All protocol knowledge is in pam_core.driver.codec, the conversions in pam_model,
the safety rules in pam_core.driver.safety: this module only wires them.
"""
from __future__ import annotations

import collections
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64

from pam_core.driver import codec
from pam_core.driver.config import RATED_PRESSURE, ConfigError, DriverConfig, default_values, rig_defaults
from pam_model.params import DEFAULT_SET
from pam_core.driver.safety import SetpointRejected, Watchdog, safe_command, shutdown_ramp, valve_command_for_setpoint
from pam_core.driver.sensing import PlausibilityGate, SensorConverter
from pam_core.driver.serial_link import LinkLost, ReconnectBackoff, SerialLink
from pam_ros import messages
from pam_ros.subscription_thread import SubscriptionThread
from pam_ros.node_main import ParameterError, main_for

READ_TIMEOUT = 0.05       # s: how long the reader waits before checking for shutdown
RAMP_STEP_PERIOD = 0.02   # s between taps of the shutdown ramp
LATENCY_WINDOW = 2048     # frames kept for the publish-latency percentile


class DriverNode(Node):
    """The ``driver`` node; see the package README for parameters and fault behaviour."""

    def __init__(self):
        super().__init__("driver")
        self.config = self._read_config()
        cfg = self.config
        self.commands_enabled = cfg.protocol == "v2"
        self.line_limit = codec.line_frame_rate(cfg.baud)

        self.link = SerialLink(cfg.port, cfg.baud)
        self.parser = codec.FrameParser(cfg.protocol)
        self.converter = SensorConverter(cfg.hall, cfg.geometry, cfg.rate_filter_cutoff)
        # no checksum on the wire: a corrupted digit can leave a well-formed frame with a false value
        self.plausibility = PlausibilityGate(cfg.max_contraction_rate, cfg.jump_tolerance, 1.0 / self.line_limit)
        self.watchdog = Watchdog(cfg.watchdog_timeout)
        self.backoff = ReconnectBackoff(maximum=cfg.reconnect_backoff_max)

        self._state_lock = threading.Lock()   # link/watchdog/command state shared by both threads
        self._write_lock = threading.Lock()   # one writer on the port at a time
        self._diag_lock = threading.Lock()
        self._stop = threading.Event()
        self._link_state = "connecting"
        self._link_reason = ""
        self._connects = 0
        self._sent_tap: int | None = None     # last tap written to the PIC
        self._applied_tap: int | None = None  # last tap the PIC echoed (v2)
        self._current = None                  # A, last commanded loop current
        self._rejected = 0
        self._last_rejected = ""
        self._saturated = 0
        self._held = 0
        self._write_errors = 0
        self._out_of_reach = 0
        self._latencies_ns: collections.deque = collections.deque(maxlen=LATENCY_WINDOW)  # read -> published
        self._command_latencies_ns: collections.deque = collections.deque(maxlen=LATENCY_WINDOW)  # callback -> written
        self._rate_window = (time.monotonic(), 0)
        self._frame_rate = 0.0
        self._warn_until = 0.0  # report WARN until then (a setpoint was just rejected)

        self.contraction_pub = self.create_publisher(Float64, "muscle/contraction", 10)
        self.joint_pub = self.create_publisher(JointState, "joint_states", 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        if self.commands_enabled:
            self.current_pub = self.create_publisher(Float64, "valve/current_command", 10)
            # taken on a thread of its own, not through the executor: setpoint to T### is
            # on the latency budget (the callback already locks what it shares)
            self._setpoints = SubscriptionThread(self, FluidPressure, "muscle/pressure_setpoint", 10,
                                                 self._on_setpoint, suffix="setpoints").start()
        else:
            self._setpoints = None
            self.current_pub = None
            self.get_logger().warning("protocol v1 (seed firmware): publishing sensor data only; "
                                      "setpoints are not subscribed and the valve cannot be commanded")
        self.create_timer(min(0.02, cfg.watchdog_timeout / 4.0), self._check_watchdog)
        self.create_timer(cfg.diagnostics_period, self._periodic_diagnostics)

        if cfg.valve.max_pressure > RATED_PRESSURE:
            self.get_logger().warning(f"max_pressure {cfg.valve.max_pressure:g} Pa is above the muscle's "
                                      f"{RATED_PRESSURE:g} Pa rating")
        self.get_logger().info(f"driver on {cfg.port} at {cfg.baud} baud, protocol {cfg.protocol}, "
                               f"max_pressure {cfg.valve.max_pressure:g} Pa (tap {cfg.valve.max_tap()}), "
                               f"watchdog {cfg.watchdog_timeout:g} s")
        self._reader = threading.Thread(target=self._reader_loop, name="pam_driver_reader", daemon=True)
        self._reader.start()

    # --- parameters ----------------------------------------------------------------
    def _read_config(self) -> DriverConfig:
        any_type = ParameterDescriptor(dynamic_typing=True)
        params_file = self.declare_parameter("params_file", DEFAULT_SET, any_type).value
        if not isinstance(params_file, str) or not params_file:
            raise ParameterError(f"params_file must be a set name or a path, got {params_file!r}")
        try:
            rig = rig_defaults(params_file)
            defaults = default_values(rig)
            values = {name: self.declare_parameter(name, default, any_type).value
                      for name, default in defaults.items()}
            return DriverConfig.from_values(values, rig)
        except ConfigError as exc:
            raise ParameterError(str(exc)) from None

    # --- reader thread: the only place that reads or (re)opens the port ---------------
    def _reader_loop(self) -> None:
        while not self._stop.is_set():
            if not self.link.is_open and not self._open_link():
                self._stop.wait(self.backoff.next_delay())
                continue
            try:
                data = self.link.read_available(READ_TIMEOUT)
            except LinkLost as exc:
                self._lose_link(str(exc))
                continue
            if not data:
                continue
            try:
                self._on_bytes(data, self.get_clock().now(), time.perf_counter_ns())
            except Exception as exc:  # the reader must survive; only a shut-down context ends it
                if not self.context.ok():
                    return
                self.get_logger().error(f"frame handling failed: {exc!r}", throttle_duration_sec=1.0)

    def _open_link(self) -> bool:
        try:
            with self._write_lock:
                self.link.open()
        except LinkLost as exc:
            if self._set_link_state("down", str(exc)):
                self.get_logger().error(f"serial port unavailable, retrying with backoff: {exc}")
            return False
        self.backoff.reset()
        self.parser.reset()
        self.converter.reset()
        self.plausibility.reset()
        with self._state_lock:
            self.watchdog.arm(time.monotonic())
            self._connects += 1
        self._set_link_state("connected", "")
        self.get_logger().info(f"serial port {self.config.port} open")
        self._command_safe_state("link opened")
        return True

    def _lose_link(self, reason: str) -> None:
        with self._write_lock:
            self.link.close()
        self._set_link_state("lost", reason)
        self.get_logger().error(f"serial link lost: {reason}; reopening")

    def _set_link_state(self, state: str, reason: str) -> bool:
        """Record the link state; publish diagnostics on a change. Returns True if it changed."""
        with self._state_lock:
            changed = state != self._link_state
            self._link_state, self._link_reason = state, reason
        if changed:
            self._publish_diagnostics()
        return changed

    def _on_bytes(self, data: bytes, arrival, arrival_perf_ns: int) -> None:
        frames = self.parser.feed(data)
        if not frames:
            return
        # One read can hold several frames. The last one ended at `arrival`; each earlier
        # one at least a line frame time before the next, so each gets its own stamp
        # (a tracker rejects samples whose stamp does not advance). The PIC reads its ADC
        # and then sends the frame (Appendix E), so a sample was taken a frame's
        # transmission time (170 bits / baud: 17.7 ms at 9600) before the frame's end arrived.
        frame_ns = round(1e9 / self.line_limit)
        last = len(frames) - 1
        credible = 0
        for index, frame in enumerate(frames):
            taken_ns = arrival.nanoseconds - (last - index + 1) * frame_ns
            taken_s = taken_ns * 1e-9
            contraction = self.config.hall.contraction_for_millivolts(frame.millivolts)
            if not self.plausibility.accept(taken_s, contraction, frame.counter):
                continue  # well-formed but a jump no muscle makes: a corrupted digit, not a measurement
            credible += 1
            sample = self.converter.convert(taken_s, frame.millivolts)
            self.contraction_pub.publish(messages.float64(sample.contraction))
            self.joint_pub.publish(messages.joint_state(messages.stamp_from_ns(taken_ns), sample.contraction,
                                                        sample.contraction_rate, sample.elbow_angle,
                                                        sample.elbow_rate))
            self._latencies_ns.append(time.perf_counter_ns() - arrival_perf_ns)
            if not sample.in_reach:
                self._out_of_reach += 1
        if not credible:
            return
        with self._state_lock:
            recovered = self.watchdog.frame(time.monotonic())
            self._applied_tap = frames[-1].tap
        if recovered:
            self.get_logger().info("valid frames are back: watchdog cleared, setpoints forwarded again")
            self._publish_diagnostics()

    # --- valve commands (executor thread, and the reader thread on connect) ---------
    def _on_setpoint(self, msg: FluidPressure) -> None:
        received_ns = time.perf_counter_ns()
        try:
            command = valve_command_for_setpoint(msg.fluid_pressure, self.config.valve)
        except SetpointRejected as exc:
            with self._state_lock:
                self._rejected += 1
                self._last_rejected = str(exc)
                self._warn_until = time.monotonic() + self.config.diagnostics_period
            self.get_logger().warning(f"setpoint rejected, not forwarded: {exc}", throttle_duration_sec=1.0)
            self._publish_diagnostics()
            return
        with self._state_lock:
            if command.saturated:
                self._saturated += 1
            fresh = self.watchdog.samples_fresh(time.monotonic())
            if not fresh:
                self._held += 1
            # resend an unchanged tap only while the PIC reports a different one (a lost command)
            needed = command.tap != self._sent_tap or (self._applied_tap is not None
                                                      and self._applied_tap != command.tap)
        if not fresh:
            return  # no recent sensor sample: hold the safe state
        if needed and self._write_command(codec.encode_tap_command(command.tap), command.tap):
            self._command_latencies_ns.append(time.perf_counter_ns() - received_ns)
        self._publish_current(command.current)

    def _command_safe_state(self, why: str) -> None:
        if not self.commands_enabled:
            return
        if self._write_command(codec.encode_vent(), 0):
            self.get_logger().info(f"safe state (V, tap 0) sent: {why}")
        self._publish_current(safe_command(self.config.valve).current)

    def _write_command(self, data: bytes, tap: int) -> bool:
        with self._write_lock:
            try:
                self.link.write(data)
            except LinkLost as exc:
                with self._state_lock:
                    self._write_errors += 1
                self.get_logger().error(f"command {data!r} not sent: {exc}", throttle_duration_sec=1.0)
                return False
        with self._state_lock:
            self._sent_tap = tap
        return True

    def _publish_current(self, current: float) -> None:
        self._current = current
        if self.current_pub is not None and self.context.ok():
            self.current_pub.publish(messages.float64(current))

    # --- watchdog and diagnostics (executor thread) ----------------------------------
    def _check_watchdog(self) -> None:
        now = time.monotonic()
        with self._state_lock:
            tripped = self.watchdog.check(now)
            silence = self.watchdog.silence(now)
        if not tripped:
            return
        silence_text = "no frame since the link opened" if silence is None else f"no valid frame for {silence:.3f} s"
        vent = "venting (V)" if self.commands_enabled else "cannot vent in protocol v1"
        self.get_logger().error(f"watchdog: {silence_text}, {vent}")
        self._command_safe_state("watchdog")
        self._publish_diagnostics()

    def _periodic_diagnostics(self) -> None:
        now = time.monotonic()
        then, good_then = self._rate_window
        good = self.parser.counters.good
        if now > then:
            self._frame_rate = (good - good_then) / (now - then)
        self._rate_window = (now, good)
        self._publish_diagnostics()

    def diagnostic_status(self):
        """The node's one DiagnosticStatus, built from the current state."""
        now = time.monotonic()
        c = self.parser.counters
        with self._state_lock:
            link, reason = self._link_state, self._link_reason
            tripped = self.watchdog.tripped
            fresh = self.watchdog.samples_fresh(now)
            silence = self.watchdog.silence(now)
            values = {
                "port": self.config.port, "baud": self.config.baud, "protocol": self.config.protocol,
                "mode": "sensor and valve" if self.commands_enabled else "sensor only (protocol v1: no valve commands)",
                "link": link, "link_error": reason,
                "frame_rate": self._frame_rate, "line_limit_frame_rate": self.line_limit,
                "frame_rate_fraction_of_line": self._frame_rate / self.line_limit,
                "good_frames": c.good, "bad_frames": c.bad, "lost_frames": c.lost,
                "skipped_bytes": c.skipped_bytes, "last_bad_frame": c.last_reason,
                "last_tap": "none" if self._sent_tap is None else self._sent_tap,
                "applied_tap": "unknown" if self._applied_tap is None else self._applied_tap,
                "valve_current": "none" if self._current is None else self._current,
                "watchdog": "tripped" if tripped else ("ok" if fresh else "waiting for frames"),
                "watchdog_timeout": self.config.watchdog_timeout,
                "watchdog_trips": self.watchdog.trips,
                "silence_s": "never received" if silence is None else silence,
                "rejected_setpoints": self._rejected, "last_rejected_setpoint": self._last_rejected,
                "saturated_setpoints": self._saturated, "held_setpoints": self._held,
                "write_errors": self._write_errors, "connects": self._connects,
                "out_of_reach_frames": self._out_of_reach,
                "implausible_frames": self.plausibility.rejected,
                "max_pressure": self.config.valve.max_pressure, "max_tap": self.config.valve.max_tap(),
            }
            warn = now < self._warn_until
        for key, window in (("publish_latency_p99_ms", self._latencies_ns),
                            ("command_latency_p99_ms", self._command_latencies_ns)):
            latencies = list(window)
            if latencies:
                values[key] = float(np.percentile(latencies, 99)) * 1e-6
        if link != "connected":
            level, message = messages.ERROR, f"serial link {link}: {reason}"
        elif tripped:
            level, message = messages.ERROR, (f"watchdog tripped: no valid frame for {values['silence_s']} s, "
                                              + ("valve vented" if self.commands_enabled else "cannot vent (v1)"))
        elif warn:
            level, message = messages.WARN, f"setpoint rejected: {self._last_rejected}"
        else:
            level, message = messages.OK, f"connected, {self._frame_rate:.1f} frames/s of {self.line_limit:.1f} max"
        if not self.commands_enabled:
            message += "; sensor only (protocol v1)"
        return messages.diagnostic_status(f"{self.get_name()}: serial link", level, message, values)

    def _publish_diagnostics(self) -> None:
        if not self.context.ok():
            return
        status = self.diagnostic_status()
        with self._diag_lock:
            self.diag_pub.publish(messages.diagnostic_array(self.get_clock().now().to_msg(), status))

    # --- shutdown -----------------------------------------------------------------
    def shutdown(self) -> None:
        """Stop reading, ramp the valve to tap 0, send ``V``, close the port."""
        if self._setpoints is not None:
            self._setpoints.stop()  # no setpoint may overtake the ramp below
        self._stop.set()
        self._reader.join(timeout=2.0)
        if self.commands_enabled:
            if not self.link.is_open:
                try:
                    self.link.open()  # one try: the PIC may be back even if the reader was backing off
                except LinkLost:
                    pass
            if self.link.is_open:
                for tap in shutdown_ramp(self._sent_tap or 0, self.config.shutdown_ramp_time,
                                         RAMP_STEP_PERIOD)[:-1]:
                    if not self._write_command(codec.encode_tap_command(tap), tap):
                        break
                    time.sleep(RAMP_STEP_PERIOD)
                sent = self._write_command(codec.encode_vent(), 0)
                print(f"[driver] shutdown: {'safe state V sent' if sent else 'V could not be sent'}, "
                      f"closing {self.config.port}", flush=True)
            else:
                print(f"[driver] shutdown: {self.config.port} unavailable, V not sent", flush=True)
        with self._write_lock:
            self.link.close()


# SingleThreadedExecutor: rclpy 7.1.6's EventsExecutor ignores SIGINT/SIGTERM here (measured: the
# process keeps spinning), which would skip the safe-state shutdown. Frames do not go through the
# executor anyway: the reader thread publishes them.
main = main_for(DriverNode, executor="single")


if __name__ == "__main__":
    main()
