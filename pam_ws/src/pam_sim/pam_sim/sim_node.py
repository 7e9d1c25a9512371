"""``sim``: the PAM arm integrated in real time, a drop-in stand-in for driver + rig.

A dedicated physics thread (``pam_core.sim.realtime.DeadlineLoop``) steps pam_model's
``Plant`` at ``physics_rate`` on absolute deadlines and publishes from the same
thread, so every sample is taken and stamped at its own physics tick:

- at ``sensor_rate``: ``/muscle/contraction``, ``/joint_states`` (measured) and
  ``/sim/joint_states`` (truth), both stamped with the time the sample was taken
  in the simulated world: wall time at start + simulated seconds. Locked to the
  wall clock, that is the wall time of the tick; when a starved thread runs a
  tick late, the stamp still says when the plant was in that state, so a
  tracker evaluates its reference at the right instant;
- at ``state_rate``: ``/muscle/pressure`` (true, stamped with simulated time) and
  ``/valve/current_command``;
- at ``clock_rate`` when ``publish_clock``: ``/clock``.

A setpoint thread (``SubscriptionThread``) takes ``/muscle/pressure_setpoint``; the
executor thread publishes ``/diagnostics`` at 1 Hz (and at once when a setpoint is
rejected). See README.md for parameters and rates.

The physics thread publishes pre-serialised messages (``pam_ros.serialized``):
the CDR bytes of each topic's message with only its numbers patched per sample.
A woken thread runs cold, and rclpy's per-message Python -> C conversion and the
rmw's serialisation were half the CPU of a sensor tick.
"""
from __future__ import annotations

import math
import threading
import time

from rclpy.node import Node

from diagnostic_msgs.msg import DiagnosticArray
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64

from pam_model.plant import Plant
from pam_model.sensor import HallSensor
from pam_ros import messages, serialized
from pam_ros.node_main import ParameterError, main_for
from pam_ros.subscription_thread import SubscriptionThread

from pam_ros.parameters import read_parameters
from pam_core.sim.realtime import DeadlineLoop, RateDivider, validate_rate
from pam_core.sim.sim_core import DEFAULT_RATE_CUTOFF, SetpointRejected, SimCore, initial_command, valve_with_limit
from pam_core.sim.virtual_pic import load_model

QOS_DEPTH = 10  # the contract's default QoS: reliable, volatile, keep-last 10


class SimNode(Node):
    """ROS wrapper of ``SimCore`` (parameters, topics, the physics thread)."""

    def __init__(self):
        super().__init__("sim")
        cfg = self._read_parameters()
        self._physics_rate = cfg["physics_rate"]
        dt = 1.0 / self._physics_rate
        try:
            params = load_model(cfg["params_file"])
            valve = valve_with_limit(params.valve, cfg["max_pressure"])
            first = initial_command(valve, cfg["initial_pressure"])
            plant = Plant(params, initial_pressure=first.pressure, payload=cfg["payload"])
            sensor = HallSensor(params.hall, noise_std=cfg["sensor_noise"],
                                seed=None if cfg["seed"] < 0 else cfg["seed"])
            self.core = SimCore(plant, valve, sensor, params.geometry, dt, cfg["initial_pressure"],
                                cfg["rate_filter_cutoff"])
            self._sensor_div = RateDivider(self._physics_rate, cfg["sensor_rate"])
            self._state_div = RateDivider(self._physics_rate, cfg["state_rate"])
            self._clock_div = RateDivider(self._physics_rate, cfg["clock_rate"]) if cfg["publish_clock"] else None
        except ValueError as exc:
            raise ParameterError(str(exc)) from None
        self.config = cfg

        self.pub_contraction = self.create_publisher(Float64, "muscle/contraction", QOS_DEPTH)
        self.pub_joint_states = self.create_publisher(JointState, "joint_states", QOS_DEPTH)
        self.pub_truth = self.create_publisher(JointState, "sim/joint_states", QOS_DEPTH)
        self.pub_pressure = self.create_publisher(FluidPressure, "muscle/pressure", QOS_DEPTH)
        self.pub_current = self.create_publisher(Float64, "valve/current_command", QOS_DEPTH)
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", QOS_DEPTH)
        self.pub_clock = self.create_publisher(Clock, "/clock", QOS_DEPTH) if cfg["publish_clock"] else None
        self._float64_cdr = serialized.float64_template()
        self._joint_state_cdr = serialized.joint_state_template()
        self._pressure_cdr = serialized.fluid_pressure_template()
        self._clock_cdr = serialized.clock_template()
        # setpoints are taken on a thread of their own, not through the executor (whose
        # per-callback overhead costs more than the physics at 500 setpoints/s)
        self._setpoints = SubscriptionThread(self, FluidPressure, "muscle/pressure_setpoint", QOS_DEPTH,
                                             self._on_setpoint, suffix="setpoints").start()
        self.create_timer(1.0, self._publish_diagnostics)

        # simulated t = 0 on both clocks, read together: the loop's deadlines count from the
        # monotonic one, the stamps from the wall one (the thread may start a little later)
        self._start_monotonic = time.monotonic()
        self._epoch_ns = time.time_ns()
        self._loop = DeadlineLoop(dt, self._tick)
        self._last_diag = (time.monotonic(), 0.0)
        self._thread = threading.Thread(target=self._run_physics, name="sim_physics", daemon=True)
        self._physics_error: BaseException | None = None
        self._thread.start()
        clock = f"/clock {cfg['clock_rate']:g} Hz" if cfg["publish_clock"] else "no /clock"
        self.get_logger().info(f"sim: physics {self._physics_rate:g} Hz, sensors {cfg['sensor_rate']:g} Hz, "
                               f"state {cfg['state_rate']:g} Hz, {clock}")

    # --- parameters ------------------------------------------------------------
    def _read_parameters(self) -> dict:
        defaults = {
            "physics_rate": 1000.0, "sensor_rate": 500.0, "state_rate": 100.0, "clock_rate": 500.0,
            "params_file": "", "payload": 0.0, "sensor_noise": 0.0, "seed": -1,
            "initial_pressure": 0.0, "max_pressure": 6.0e5, "publish_clock": False,
            "rate_filter_cutoff": DEFAULT_RATE_CUTOFF,
        }
        cfg = read_parameters(self, defaults)
        try:
            for name in ("physics_rate", "sensor_rate", "state_rate", "clock_rate", "rate_filter_cutoff"):
                cfg[name] = validate_rate(name, cfg[name])
        except ValueError as exc:
            raise ParameterError(str(exc)) from None
        for name in ("payload", "sensor_noise"):
            if not (math.isfinite(cfg[name]) and cfg[name] >= 0.0):
                raise ParameterError(f"{name} must be finite and >= 0, got {cfg[name]!r}")
        return cfg

    # --- executor thread -------------------------------------------------------
    def _on_setpoint(self, msg: FluidPressure) -> None:
        result = self.core.submit_setpoint(msg.fluid_pressure)
        if isinstance(result, SetpointRejected):
            self.get_logger().warning(f"setpoint rejected, keeping {self.core.command.pressure:.6g} Pa: "
                                      f"{result}")
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        sim_time = self.core.sim_time
        last_wall, last_sim = self._last_diag
        window = now - last_wall
        rtf = (sim_time - last_sim) / window if window > 0.05 else float("nan")
        if window > 0.5:
            self._last_diag = (now, sim_time)
        stats = self._loop.stats
        counters = self.core.counters
        command = self.core.command
        level, message = messages.OK, "running"
        if self._physics_error is not None:
            level, message = messages.ERROR, f"physics thread stopped: {self._physics_error!r}"
        elif counters.setpoints_rejected:
            level = messages.WARN
            message = f"{counters.setpoints_rejected} setpoints rejected; last: {self.core.last_rejection}"
        elif stats.deadline_misses:
            level, message = messages.WARN, f"{stats.deadline_misses} deadline misses"
        status = messages.diagnostic_status(
            "sim: realtime", level, message,
            {"real_time_factor": rtf,
             "real_time_factor_total": self._total_rtf(),
             "sim_time": sim_time,
             "sim_epoch_ns": self._epoch_ns,
             "physics_rate": self._physics_rate,
             "ticks": stats.ticks,
             "overruns": stats.overruns,
             "deadline_misses": stats.deadline_misses,
             "max_lateness": stats.max_lateness,
             "max_step_time": stats.max_work_time,
             "setpoints_accepted": counters.setpoints_accepted,
             "setpoints_rejected": counters.setpoints_rejected,
             "setpoints_clamped": counters.setpoints_clamped,
             "tap": command.tap,
             "pressure_command": command.pressure,
             "setpoint_applied_at": self.core.command_applied_at})
        self.pub_diagnostics.publish(messages.diagnostic_array(messages.stamp_from_ns(time.time_ns()), status))

    def _total_rtf(self) -> float:
        start = self._loop.start_time
        if start is None:
            return float("nan")
        elapsed = time.monotonic() - start
        return self.core.sim_time / elapsed if elapsed > 0 else float("nan")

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
            self.pub_truth.publish(joint_state(sec, nanosec, s.true_contraction, s.true_elbow_angle,
                                               s.true_contraction_rate, s.true_elbow_rate))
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
