"""
``sim``: the PAM arm integrated in real time, a drop-in stand-in for driver + rig.

Wiring around ``pam_core.sim.sim_core.SimCore``. A dedicated physics thread
(``pam_core.sim.realtime.DeadlineLoop``) steps the plant at ``physics_rate`` on
absolute deadlines and publishes from the same thread, so every sample is taken
and stamped at its own physics tick:

- at ``sensor_rate``: ``muscle/contraction``, ``joint_states`` (measured) and
  ``sim/joint_states`` (truth), stamped with the time the sample was taken in
  the simulated world: wall time at start + simulated seconds. Locked to the
  wall clock, that is the wall time of the tick; when a starved thread runs a
  tick late, the stamp still says when the plant was in that state;
- at ``state_rate``: ``muscle/pressure`` (true) and ``valve/current_command``;
- at ``clock_rate`` when ``publish_clock``: ``/clock``.

A setpoint thread (``SubscriptionThread``) takes ``muscle/pressure_setpoint``;
the executor publishes ``/diagnostics`` at 1 Hz (and at once when a setpoint is
rejected) and answers parameter sets (live ones act from the next tick).

The physics thread publishes pre-serialised messages (``pam_ros.serialized``):
the CDR bytes of each topic's message with only its numbers patched per sample.
A woken thread runs cold, and rclpy's per-message Python -> C conversion and the
rmw's serialisation were half the CPU of a sensor tick.
"""
from __future__ import annotations

import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64

from pam_core.settings import SettingError, load_params_file, rating_defaults
from pam_core.sim.realtime import DeadlineLoop, RateDivider
from pam_core.sim.settings import SimSettings
from pam_core.sim.sim_core import SetpointRejected, SimCore, SimDiagnostics
from pam_ros import messages, serialized
from pam_ros.node_main import ParameterError, main_for
from pam_ros.parameters import LiveSettings, declare_setting, declare_settings
from pam_ros.subscription_thread import SubscriptionThread

QOS_DEPTH = 10  # the contract's default QoS: reliable, volatile, keep-last 10


class SimNode(Node):
    """ROS wrapper of ``SimCore`` (parameters, topics, the physics thread)."""

    DESCRIPTION = ("sim: the simulated rig. Integrates the muscle, valve and arm model and\n"
                   "publishes what the real rig's sensors would (muscle/contraction,\n"
                   "joint_states, muscle/pressure, ...); takes muscle/pressure_setpoint.")
    SETTINGS = SimSettings
    NODE_NAME = "sim"

    def __init__(self):
        super().__init__(self.NODE_NAME)
        try:
            params = load_params_file(declare_setting(self, SimSettings, "params_file"))
            s = declare_settings(self, SimSettings, defaults=rating_defaults(params))
            self.core = SimCore.from_settings(s, params)
        except SettingError as exc:
            raise ParameterError(str(exc)) from None
        self.live = LiveSettings(self, s, self._apply)
        self._sensor_div = RateDivider(s.physics_rate, s.sensor_rate)
        self._state_div = RateDivider(s.physics_rate, s.state_rate)
        self._clock_div = RateDivider(s.physics_rate, s.clock_rate) if s.publish_clock else None

        self.pub_contraction = self.create_publisher(Float64, "muscle/contraction", QOS_DEPTH)
        self.pub_joint_states = self.create_publisher(JointState, "joint_states", QOS_DEPTH)
        self.pub_truth = self.create_publisher(JointState, "sim/joint_states", QOS_DEPTH)
        self.pub_pressure = self.create_publisher(FluidPressure, "muscle/pressure", QOS_DEPTH)
        self.pub_current = self.create_publisher(Float64, "valve/current_command", QOS_DEPTH)
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", QOS_DEPTH)
        self.pub_clock = (self.create_publisher(Clock, "/clock", QOS_DEPTH) if s.publish_clock
                          else None)
        self._float64_cdr = serialized.float64_template()
        self._joint_state_cdr = serialized.joint_state_template()
        self._pressure_cdr = serialized.fluid_pressure_template()
        self._clock_cdr = serialized.clock_template()
        # setpoints are taken on a thread of their own, not through the executor (whose
        # per-callback overhead costs more than the physics at 500 setpoints/s)
        self._setpoints = SubscriptionThread(self, FluidPressure, "muscle/pressure_setpoint",
                                             QOS_DEPTH, self._on_setpoint,
                                             suffix="setpoints").start()
        self.create_timer(1.0, self._publish_diagnostics)

        # simulated t = 0 on both clocks, read together: the loop's deadlines count from the
        # monotonic one, the stamps from the wall one (the thread may start a little later)
        self._start_monotonic = time.monotonic()
        self._epoch_ns = time.time_ns()
        self._loop = DeadlineLoop(self.core.physics_dt, self._tick)
        self._diagnostics = SimDiagnostics(self.core, s.physics_rate, self._epoch_ns)
        self._thread = threading.Thread(target=self._run_physics, name="sim_physics", daemon=True)
        self._physics_error: BaseException | None = None
        self._thread.start()
        clock = f"/clock {s.clock_rate:g} Hz" if s.publish_clock else "no /clock"
        self.get_logger().info(f"sim: physics {s.physics_rate:g} Hz, sensors {s.sensor_rate:g} "
                               f"Hz, state {s.state_rate:g} Hz, {clock}")

    def _apply(self, old: SimSettings, new: SimSettings) -> None:
        self.core.update(**{name: getattr(new, name) for name in SimCore.LIVE
                            if getattr(new, name) != getattr(old, name)})

    # --- setpoint thread and executor ---------------------------------------------
    def _on_setpoint(self, msg: FluidPressure) -> None:
        result = self.core.submit_setpoint(msg.fluid_pressure)
        if isinstance(result, SetpointRejected):
            self.get_logger().warning(f"setpoint rejected, keeping "
                                      f"{self.core.command.pressure:.6g} Pa: {result}")
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        level, message, values = self._diagnostics.status(
            self._loop.stats, self._loop.start_time, self._physics_error)
        status = messages.diagnostic_status("sim: realtime", level, message,
                                            {**values, **self.live.diagnostic_values()})
        self.pub_diagnostics.publish(messages.diagnostic_array(
            messages.stamp_from_ns(time.time_ns()), status))

    # --- physics thread --------------------------------------------------------
    def _run_physics(self) -> None:
        try:
            # tick k steps the plant to simulated (k + 1) dt and publishes that state: it is due
            # then, not a step early (stamps ahead of the wall clock made latencies look shorter)
            self._loop.run(start_time=self._start_monotonic + self._loop.period)
        except BaseException as exc:  # reported on /diagnostics and in the log
            if not self.context.ok():
                return  # SIGINT/SIGTERM shut the context down under us: a normal end
            self._physics_error = exc
            self.get_logger().error(f"physics thread stopped: {exc!r}")

    def _tick(self, k: int) -> None:
        core = self.core
        core.step()
        sim_ns = self._epoch_ns + round(core.sim_time * 1e9)
        sec, nanosec = messages.sec_nanosec(sim_ns)
        if self._sensor_div.fires(k):
            s = core.sample()
            joint_state = self._joint_state_cdr.fill
            self.pub_contraction.publish(self._float64_cdr.fill(s.contraction))
            self.pub_joint_states.publish(joint_state(sec, nanosec, s.contraction, s.elbow_angle,
                                                      s.contraction_rate, s.elbow_rate))
            self.pub_truth.publish(joint_state(sec, nanosec, s.true_contraction,
                                               s.true_elbow_angle, s.true_contraction_rate,
                                               s.true_elbow_rate))
        if self._state_div.fires(k):
            self.pub_pressure.publish(self._pressure_cdr.fill(sec, nanosec, core.plant.pressure))
            self.pub_current.publish(self._float64_cdr.fill(core.command.current))
        if self._clock_div is not None and self._clock_div.fires(k):
            self.pub_clock.publish(self._clock_cdr.fill(sec, nanosec))

    def shutdown(self) -> None:
        """Stop the physics thread before the node's publishers go away."""
        self._setpoints.stop()
        self._loop.stop()
        self._thread.join(timeout=2.0)


main = main_for(SimNode, executor="single")
