"""
``driver``: the serial bridge between the rig's PIC16F877A and ROS 2 topics.

Wiring only: every decision is ``pam_core.driver.core.DriverCore``'s. A reader
thread owns the port's input: it reads whatever arrived, hands it to the core
and publishes ``muscle/contraction`` and ``joint_states`` straight from that
thread. Setpoints are taken on a thread of their own (``SubscriptionThread``)
and written at once when the line is free. A command thread writes what had to
wait for the line and the keepalive, and guards the watchdog: if the
executor's watchdog timer has not run for ``watchdog_timeout`` it vents through
the port itself. The executor runs the watchdog timer (on the steady clock, which
no parameter switches: ``use_sim_time`` does not reach it), the setpoint timeout,
the diagnostics and parameter sets. Every command is written under one lock. When
the port fails the reader closes it and reopens it with backoff. ``shutdown()``
(called by pam_ros.node_main after spinning stops) ramps the tap down and sends
``V`` before the port closes.
"""
from __future__ import annotations

import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64

from pam_core.driver.config import DriverSettings, configure, rig_defaults, set_defaults
from pam_core.driver.core import Command, DriverCore, link_values
from pam_core.driver.serial_link import LinkLost, SerialLink
from pam_core.settings import SettingError
from pam_ros import messages
from pam_ros.node_main import ParameterError, main_for
from pam_ros.parameters import LiveSettings, declare_setting, declare_settings
from pam_ros.subscription_thread import SubscriptionThread

READ_TIMEOUT = 0.05       # s: how long the reader waits before checking for shutdown
RAMP_STEP_PERIOD = 0.02   # s between taps of the shutdown ramp
WATCHDOG_TICK_MAX = 0.02  # s: the watchdog timer's longest period
# What the link is, for late joiners too (the tracker designs for it): latched.
LINK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


class DriverNode(Node):
    """The ``driver`` node; see the package README for parameters and fault behaviour."""

    DESCRIPTION = ("driver: the serial driver of the PIC16F877A rig. Reads the Hall sensor\n"
                   "frames on `port`, publishes muscle/contraction and joint_states, sends\n"
                   "muscle/pressure_setpoint to the valve, and vents it (safe state) when\n"
                   "samples stop or on shutdown.")
    SETTINGS = DriverSettings
    NODE_NAME = "driver"

    def __init__(self):
        super().__init__(self.NODE_NAME)
        try:
            rig = rig_defaults(declare_setting(self, DriverSettings, "params_file"))
            settings = declare_settings(self, DriverSettings, defaults=set_defaults(rig))
            self.core = DriverCore(configure(settings, rig))
        except SettingError as exc:
            raise ParameterError(str(exc)) from None
        self.live = LiveSettings(self, settings, self._apply)
        s, core = settings, self.core
        self.link = SerialLink(s.port, s.baud)
        self._write_lock = threading.Lock()   # one writer on the port at a time
        self._diag_lock = threading.Lock()    # one publisher of /diagnostics at a time
        self._stop = threading.Event()
        self._wake = threading.Event()        # a command waits for the line
        self.contraction_pub = self.create_publisher(Float64, "muscle/contraction", 10)
        self.joint_pub = self.create_publisher(JointState, "joint_states", 10)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.link_pub = self.create_publisher(DiagnosticStatus, "driver/link", LINK_QOS)
        self.link_pub.publish(messages.diagnostic_status(  # baud and protocol are read-only
            "link", messages.OK, f"{s.baud} baud, protocol {s.protocol}",
            link_values(s.baud, s.protocol)))
        self.current_pub = self._setpoints = None
        if core.commands_enabled:
            self.current_pub = self.create_publisher(Float64, "valve/current_command", 10)
            # setpoint to T### is on the latency budget: taken outside the executor
            self._setpoints = SubscriptionThread(self, FluidPressure, "muscle/pressure_setpoint",
                                                 10, self._on_setpoint, suffix="setpoints").start()
        else:
            self.get_logger().warning("protocol v1 (seed firmware): publishing sensor data only; "
                                      "setpoints are not subscribed and the valve cannot be "
                                      "commanded")
        # the steady clock: use_sim_time (ROS time) cannot stop or slow the watchdog
        self.create_timer(min(WATCHDOG_TICK_MAX, s.watchdog_timeout / 4.0), self._tick,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        valve = core.config.valve
        self.get_logger().info(f"driver on {s.port} at {s.baud} baud, protocol {s.protocol}, "
                               f"max_pressure {valve.max_pressure:g} Pa (tap {valve.max_tap()}), "
                               f"watchdog {s.watchdog_timeout:g} s, setpoint timeout "
                               f"{s.setpoint_timeout:g} s")
        self._reader = threading.Thread(target=self._reader_loop, name="pam_driver_reader",
                                        daemon=True)
        self._commands = threading.Thread(target=self._command_loop,
                                          name="pam_driver_commands", daemon=True)
        self._reader.start()
        self._commands.start()

    def _apply(self, old: DriverSettings, new: DriverSettings) -> None:
        self.core.apply(new)

    # --- reader thread: the only place that reads or (re)opens the port ---------------
    def _reader_loop(self) -> None:
        while not self._stop.is_set():
            if not self.link.is_open and not self._open_link():
                self._stop.wait(self.core.backoff.next_delay())
                continue
            try:
                data = self.link.read_available(READ_TIMEOUT)
            except LinkLost as exc:
                with self._write_lock:
                    self.link.close()
                self._link_state("lost", str(exc))
                self.get_logger().error(f"serial link lost: {exc}; reopening")
                continue
            if not data:
                continue
            try:
                outcome = self.core.on_bytes(data, self.get_clock().now().nanoseconds,
                                             time.perf_counter_ns(), self._publish_sample)
                if outcome.jump:
                    self.get_logger().warning(outcome.jump, throttle_duration_sec=1.0)
                if outcome.recovered:
                    self.get_logger().info("valid frames are back: watchdog cleared, "
                                           "setpoints forwarded again")
                if outcome.jump or outcome.recovered:
                    self._publish_diagnostics()
            except Exception as exc:  # the reader must survive; only a shut-down context ends it
                if not self.context.ok():
                    return
                self.get_logger().error(f"frame handling failed: {exc!r}",
                                        throttle_duration_sec=1.0)

    def _publish_sample(self, taken_ns: int, sample) -> None:
        self.contraction_pub.publish(messages.float64(sample.contraction))
        self.joint_pub.publish(messages.joint_state(
            messages.stamp_from_ns(taken_ns), sample.contraction, sample.contraction_rate,
            sample.elbow_angle, sample.elbow_rate))

    def _open_link(self) -> bool:
        try:
            with self._write_lock:
                self.link.open()
        except LinkLost as exc:
            if self._link_state("down", str(exc)):
                self.get_logger().error(f"serial port unavailable, retrying with backoff: {exc}")
            return False
        if self.core.link_opened():
            self._publish_diagnostics()
        self.get_logger().info(f"serial port {self.link.port} open")
        self._command_safe_state("link opened")
        return True

    def _link_state(self, state: str, reason: str) -> bool:
        changed = self.core.set_link_state(state, reason)
        if changed:
            self._publish_diagnostics()
        return changed

    # --- valve commands: the setpoint thread, the command thread, the executor -------
    def _on_setpoint(self, msg: FluidPressure) -> None:
        received_ns = time.perf_counter_ns()
        with self._write_lock:
            action = self.core.on_setpoint(msg.fluid_pressure, received_ns)
            written = action.write is not None and self._write_locked(action.write)
        if action.rejection:
            self.get_logger().warning(f"setpoint rejected, not forwarded: {action.rejection}",
                                      throttle_duration_sec=1.0)
            self._publish_diagnostics()
        elif action.queued:
            self._wake.set()
        elif written or action.in_force:
            self._publish_current(action.command.current)

    def _command_loop(self) -> None:
        """Write what waited for the line and the keepalive; vent if the watchdog timer stops."""
        core = self.core
        # a shut-down context stops the executor's timer: the shutdown ramp takes over from here
        while not self._stop.is_set() and self.context.ok():
            try:
                error = core.check_guard()
                if error is not None:
                    self.get_logger().error(error)
                    self._command_safe_state("watchdog guard")
                    self._publish_diagnostics()
                with self._write_lock:
                    command = core.due_command()
                    written = command is not None and self._write_locked(command)
                if written and command.publish:
                    self._publish_current(command.current)
            except Exception as exc:  # the guard must survive; only a shut-down context ends it
                if not self.context.ok():
                    return
                self.get_logger().error(f"command thread: {exc!r}", throttle_duration_sec=1.0)
            self._wake.wait(core.next_wake())
            self._wake.clear()

    def _command_safe_state(self, why: str) -> None:
        if not self.core.commands_enabled:
            return
        with self._write_lock:
            command = self.core.vent_command(why)
            written = self._write_locked(command)
        if written:   # only what reached the port is published as commanded
            self.get_logger().info(f"safe state (V, tap 0) sent: {why}")
            self._publish_current(command.current)

    def _write_locked(self, command: Command) -> bool:
        """Write ``command`` (the caller holds the write lock); True if it reached the port."""
        try:
            self.link.write(command.data)
            written = True
        except LinkLost as exc:
            written = False
            self.get_logger().error(f"command {command.data!r} ({command.why}) not sent: {exc}",
                                    throttle_duration_sec=1.0)
        self.core.command_written(command, written)
        return written

    def _publish_current(self, current: float) -> None:
        if self.current_pub is not None and self.context.ok():
            self.current_pub.publish(messages.float64(current))

    # --- watchdog timer and diagnostics (executor thread, steady clock) ---------------
    def _tick(self) -> None:
        resumed, error, timeout, due = self.core.tick()
        if resumed:
            self.get_logger().info("watchdog timer running again: setpoints forwarded again")
        if error is not None:
            self.get_logger().error(error)
            self._command_safe_state("watchdog")
        if timeout is not None:
            self.get_logger().warning(timeout)
            self._command_safe_state("setpoint timeout")
        if resumed or error is not None or timeout is not None or due:
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        if not self.context.ok():
            return
        level, message, values = self.core.diagnostic()
        status = messages.diagnostic_status(f"{self.get_name()}: serial link", level, message,
                                            {**values, **self.live.diagnostic_values()})
        with self._diag_lock:
            self.diag_pub.publish(messages.diagnostic_array(self.get_clock().now().to_msg(),
                                                            status))

    # --- shutdown -----------------------------------------------------------------
    def shutdown(self) -> None:
        """Stop reading and commanding, ramp the valve to tap 0, send ``V``, close the port."""
        if self._setpoints is not None:
            self._setpoints.stop()  # no setpoint may overtake the ramp below
        self._stop.set()
        self._wake.set()
        self._commands.join(timeout=2.0)   # nor a keepalive
        self._reader.join(timeout=2.0)
        port = self.link.port
        if self.core.commands_enabled:
            if not self.link.is_open:
                try:
                    self.link.open()  # one try: the PIC may be back though the reader backed off
                except LinkLost:
                    pass
            if self.link.is_open:
                for tap in self.core.shutdown_taps(RAMP_STEP_PERIOD):
                    with self._write_lock:
                        if not self._write_locked(self.core.tap_command(tap, "shutdown ramp")):
                            break
                    time.sleep(RAMP_STEP_PERIOD)
                with self._write_lock:
                    vented = self._write_locked(self.core.vent_command("shutdown"))
                outcome = "safe state V sent" if vented else "V could not be sent"
                print(f"[driver] shutdown: {outcome}, closing {port}", flush=True)
            else:
                print(f"[driver] shutdown: {port} unavailable, V not sent", flush=True)
        with self._write_lock:
            self.link.close()


# SingleThreadedExecutor: rclpy 7.1.6's EventsExecutor ignores SIGINT/SIGTERM here, which would
# skip the safe-state shutdown. Frames do not go through the executor: the reader publishes them.
main = main_for(DriverNode, executor="single")


if __name__ == "__main__":
    main()
