"""``tracker``: answers each /joint_states sample with a pressure setpoint.

Event-driven: the /joint_states callback runs ``pam_core.control.tracker.Tracker``
on the sample (contraction of joint ``muscle``, time from the sample's stamp)
and publishes, stamped with the sample's stamp, ``/muscle/pressure_setpoint``
first, then ``/tracker/reference``, ``/tracker/error``, ``/tracker/feedforward``
and ``/tracker/feedback``. A 20 Hz timer is the watchdog: when no valid sample
arrived for ``watchdog_timeout`` s the tracker stops integrating and holds
0 Pa (the valve's minimum) until samples return, reporting ERROR on
``/diagnostics``. ``/diagnostics`` (1 Hz and on every state change) carries the
loop rate, saturation count, running RMS error and the reference's start stamp.
Parameters: see the package README.
"""
from __future__ import annotations

import math
import threading
import time
from collections import deque

from rclpy.node import Node
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64
from diagnostic_msgs.msg import DiagnosticArray

from pam_ros import messages, serialized
from pam_ros.node_main import ParameterError, main_for
from pam_ros.parameters import read_parameters
from pam_ros.subscription_thread import SubscriptionThread

QOS_DEPTH = 10
SAMPLE_QOS_DEPTH = 1
WATCHDOG_PERIOD = 0.05   # s
DIAGNOSTICS_PERIOD = 1.0  # s

# name -> default; the default's type is the parameter's type
PARAMETERS = {
    "reference": "sine", "period": 1.0, "amplitude": 0.01, "offset": 0.02, "csv_file": "",
    "feedforward": "nonlinear", "feedback": "state", "ilc": False,
    "params_file": "", "model_scale": 1.0,
    "max_pressure": 6.0e5, "watchdog_timeout": 0.2, "sensor_rate": 500.0, "latency": 1.0e-3,
    "feasibility": "clip", "dither": True, "unbias_sensor": True, "lead_in": 1.0,
    "feedback_method": "place", "poles": "", "measurement_std": 0.3e-3, "disturbance_rate": 2.0e5,
    "pid_kp": -1.0, "pid_ki": -1.0, "pid_kd": -1.0,
    "ilc_gain": 0.5, "ilc_harmonics": 8,
}


def parse_poles(text: str) -> tuple:
    """'-35+35j, -35-35j, -25' -> complex poles (rad/s); ParameterError if malformed."""
    try:
        return tuple(complex(part.replace(" ", "")) for part in text.split(",") if part.strip())
    except ValueError:
        raise ParameterError(f"poles must be comma-separated numbers such as '-35+35j,-35-35j,-25', got {text!r}") \
            from None


def settings_from_parameters(cfg: dict):
    """TrackerSettings from the node's parameter values (ParameterError on bad input)."""
    from dataclasses import replace

    from pam_core.control.feedback import StateFeedbackDesign
    from pam_core.control.ilc import IlcConfig
    from pam_core.control.pid import PidGains
    from pam_core.control.tracker import TrackerSettings

    if not (cfg["watchdog_timeout"] > 0.0):
        raise ParameterError(f"watchdog_timeout must be > 0 s, got {cfg['watchdog_timeout']!r}")
    if not (cfg["model_scale"] > 0.0):
        raise ParameterError(f"model_scale must be > 0, got {cfg['model_scale']!r}")
    try:
        design = StateFeedbackDesign(method=cfg["feedback_method"], measurement_std=cfg["measurement_std"],
                                     disturbance_rate=cfg["disturbance_rate"])
        if cfg["poles"]:
            design = replace(design, poles=parse_poles(cfg["poles"]))
        pid = PidGains()
        for key in ("kp", "ki", "kd"):
            if cfg[f"pid_{key}"] >= 0.0:           # negative: the tuned default
                pid = replace(pid, **{key: cfg[f"pid_{key}"]})
        ilc = IlcConfig(gain=cfg["ilc_gain"], harmonics=cfg["ilc_harmonics"])
        return TrackerSettings(
            reference=cfg["reference"], period=cfg["period"], amplitude=cfg["amplitude"], offset=cfg["offset"],
            csv_file=cfg["csv_file"], feedforward=cfg["feedforward"], feedback=cfg["feedback"], ilc=cfg["ilc"],
            max_pressure=cfg["max_pressure"], sensor_rate=cfg["sensor_rate"], latency=cfg["latency"],
            feasibility=cfg["feasibility"], dither=cfg["dither"], unbias_sensor=cfg["unbias_sensor"],
            lead_in=cfg["lead_in"], state=design, pid=pid, ilc_config=ilc)
    except ValueError as exc:
        raise ParameterError(str(exc)) from None


class TrackerNode(Node):
    """Thin wrapper: parameters -> Tracker; samples -> setpoints; watchdog; diagnostics."""

    def __init__(self):
        super().__init__("tracker")
        cfg = read_parameters(self, PARAMETERS)
        self.cfg = cfg
        self.tracker, self.feasibility = self._build(cfg)
        self.watchdog_timeout = cfg["watchdog_timeout"]
        self.pub_setpoint = self.create_publisher(FluidPressure, "muscle/pressure_setpoint", QOS_DEPTH)
        self.pub_reference = self.create_publisher(Float64, "tracker/reference", QOS_DEPTH)
        self.pub_error = self.create_publisher(Float64, "tracker/error", QOS_DEPTH)
        self.pub_feedforward = self.create_publisher(FluidPressure, "tracker/feedforward", QOS_DEPTH)
        self.pub_feedback = self.create_publisher(FluidPressure, "tracker/feedback", QOS_DEPTH)
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", QOS_DEPTH)
        # the answer's messages go out as pre-serialised bytes: at 500 Hz, five rclpy message
        # conversions were most of the answer's own time (pam_ros.serialized)
        self._pressure_cdr = serialized.fluid_pressure_template()
        self._float64_cdr = serialized.float64_template()
        # Samples and the timers below run on different threads: one lock keeps a
        # watchdog interrupt from landing in the middle of a control step.
        self._lock = threading.Lock()
        self.start_stamp_ns: int | None = None
        self.last_sample_wall = None        # monotonic s of the last valid sample
        self.last_t = -math.inf
        self.holding = True                 # no samples yet: nothing is commanded but 0 Pa
        self.rejected = 0
        self.last_rejection = ""
        self.max_compute = 0.0
        self.compute_times = deque(maxlen=1000)   # s per answered sample, for diagnostics
        self._ilc_status = "learning"
        self._ilc_periods = 0
        self._rate_window = (time.monotonic(), 0)
        self.loop_rate = 0.0
        self.create_timer(WATCHDOG_PERIOD, self._watchdog)
        self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics)
        # Each sample is answered on a thread of its own, not through the executor (whose
        # per-callback overhead was a third of the 2 ms budget at 500 Hz). Keep-last 1 on our
        # side (reliable, volatile: matches the contract's publishers): a tracker that fell
        # behind answers the newest sample instead of working off a backlog.
        self._samples = SubscriptionThread(self, JointState, "joint_states", SAMPLE_QOS_DEPTH,
                                           self._on_sample, suffix="samples").start()
        for problem in self.feasibility.problems:
            self.get_logger().warning(f"reference feasibility ({cfg['feasibility']}): {problem}")
        self.get_logger().info(
            f"tracker: {cfg['reference']} period {cfg['period']:g} s, amplitude {cfg['amplitude']:g} m, "
            f"offset {cfg['offset']:g} m; feedforward {cfg['feedforward']}, feedback {cfg['feedback']}, "
            f"ilc {'on' if cfg['ilc'] else 'off'}; max_pressure {self.tracker.max_pressure:g} Pa; ready")

    @staticmethod
    def _build(cfg):
        from pam_model.params import load_params, scaled

        from pam_core.control.feasibility import InfeasibleReference, apply_policy, check_feasibility
        from pam_core.control.references import make_reference
        from pam_core.control.tracker import build_tracker

        settings = settings_from_parameters(cfg)
        try:
            params = load_params(cfg["params_file"]) if cfg["params_file"] else load_params()
            if cfg["model_scale"] != 1.0:
                params = scaled(params, cfg["model_scale"])
        except (OSError, ValueError) as exc:
            raise ParameterError(f"params_file {cfg['params_file']!r}: {exc}") from None
        if settings.max_pressure > params.valve.max_pressure:
            raise ParameterError(f"max_pressure {settings.max_pressure:g} Pa is above the muscle's rating "
                                 f"{params.valve.max_pressure:g} Pa")
        try:
            reference = make_reference(settings.reference, settings.period, settings.amplitude,
                                       settings.offset, settings.csv_file)
            report = check_feasibility(params, reference, settings.max_pressure)
            reference = apply_policy(reference, report, settings.feasibility)
            return build_tracker(settings, params, reference), report
        except InfeasibleReference as exc:
            raise ParameterError(f"reference refused (feasibility=refuse): {exc}") from None
        except ValueError as exc:
            raise ParameterError(str(exc)) from None

    # --- samples ---------------------------------------------------------------
    def _reject(self, reason: str) -> None:
        self.rejected += 1
        if self.rejected == 1 or self.rejected % 100 == 0:
            self.get_logger().warning(f"sample ignored ({self.rejected} so far): {reason}")
        self.last_rejection = reason

    def _on_sample(self, msg: JointState) -> None:
        with self._lock:
            self._answer(msg)

    def _answer(self, msg: JointState) -> None:
        started = time.perf_counter()
        try:
            index = list(msg.name).index("muscle")
            measured = float(msg.position[index])
        except (ValueError, IndexError):
            self._reject("no position for joint 'muscle'")
            return
        if not math.isfinite(measured):
            self._reject(f"contraction is not finite: {measured!r}")
            return
        stamp_ns = messages.ns_from_stamp(msg.header.stamp)
        if self.start_stamp_ns is None:
            self.start_stamp_ns = stamp_ns
        t = (stamp_ns - self.start_stamp_ns) * 1e-9
        if t <= self.last_t:
            self._reject(f"stamp does not advance ({t:.6f} s after {self.last_t:.6f} s)")
            return
        self.last_t = t
        self.last_sample_wall = time.monotonic()
        if self.holding:
            self.holding = False
            self.get_logger().info("samples arriving: tracking")
            self._publish_diagnostics()
        out = self.tracker.step(t, measured)
        # a (re)start builds its lead-in feedforward inside this step: the watchdog counts from its end
        self.last_sample_wall = time.monotonic()
        sec, nanosec = msg.header.stamp.sec, msg.header.stamp.nanosec
        pressure, number = self._pressure_cdr.fill, self._float64_cdr.fill
        self.pub_setpoint.publish(pressure(sec, nanosec, out.setpoint))
        self.pub_reference.publish(number(out.reference))
        self.pub_error.publish(number(out.error))
        self.pub_feedforward.publish(pressure(sec, nanosec, out.feedforward))
        self.pub_feedback.publish(pressure(sec, nanosec, out.feedback))
        elapsed = time.perf_counter() - started
        self.compute_times.append(elapsed)
        self.max_compute = max(self.max_compute, elapsed)

    # --- watchdog ---------------------------------------------------------------
    def _watchdog(self) -> None:
        with self._lock:
            self._check_samples()

    def _check_samples(self) -> None:
        now = time.monotonic()
        stale = self.last_sample_wall is None or now - self.last_sample_wall > self.watchdog_timeout
        if not stale:
            return
        if not self.holding and self.last_sample_wall is not None:
            self.holding = True
            self.tracker.interrupt()
            self.get_logger().error(f"no sample for {self.watchdog_timeout:g} s: holding 0 Pa until samples return")
            self._publish_diagnostics()
        if self.last_sample_wall is not None or now - self._rate_window[0] > self.watchdog_timeout:
            self.pub_setpoint.publish(messages.fluid_pressure(0.0, messages.stamp_from_ns(time.time_ns())))

    # --- diagnostics ----------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        start, count = self._rate_window
        if now - start >= 0.5:
            self.loop_rate = (self.tracker.samples - count) / (now - start)
            self._rate_window = (now, self.tracker.samples)
        ilc = self.tracker.ilc
        if ilc is not None and ilc.status != self._ilc_status:
            self._ilc_status = ilc.status
            rms = ", ".join(f"{r * 1e3:.3f}" for r in ilc.period_rms[-6:])
            self.get_logger().warning(f"ilc {ilc.status} (last periods' RMS error, mm: {rms})")
        if ilc is not None and len(ilc.period_rms) != self._ilc_periods:
            self._ilc_periods = len(ilc.period_rms)
            self.get_logger().info(f"ilc period {self._ilc_periods}: {ilc.period_rms[-1] * 1e3:.3f} mm RMS measured")
        if self.holding:
            level = messages.ERROR
            message = "no samples: holding 0 Pa" if self.last_sample_wall is not None else "waiting for samples (0 Pa)"
        elif ilc is not None and ilc.frozen:
            level, message = messages.WARN, f"ilc {ilc.status}"
        elif self.feasibility.problems:
            level, message = messages.WARN, f"tracking; reference: {self.feasibility.problems[0]}"
        else:
            level, message = messages.OK, "tracking"
        values = {
            "loop_rate": self.loop_rate,
            "samples": self.tracker.samples,
            "saturation_count": self.tracker.saturation_count,
            "rms_error": self.tracker.rms.value,
            "samples_rejected": self.rejected,
            "sample_gaps": self.tracker.gaps,
            "max_compute_time": self.max_compute,
            "compute_time_p50": _percentile(self.compute_times, 50),
            "compute_time_p99": _percentile(self.compute_times, 99),
            "feedforward": self.cfg["feedforward"],
            "feedback": self.cfg["feedback"],
            "ilc": ilc.status if ilc is not None else "off",
            "reference_start_ns": self.start_stamp_ns if self.start_stamp_ns is not None else -1,
        }
        status = messages.diagnostic_status("tracker: control", level, message, values)
        self.pub_diagnostics.publish(messages.diagnostic_array(messages.stamp_from_ns(time.time_ns()), status))


    def shutdown(self) -> None:
        """Stop taking samples before the node's publishers go away."""
        self._samples.stop()


def _percentile(values, q: float) -> float:
    if not values:
        return 0.0
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q / 100.0 * (len(ordered) - 1))))]


# SingleThreadedExecutor, not the EventsExecutor the architecture recommends: with this
# node's two timers beside the subscription, rclpy 7.1.6's EventsExecutor published
# nothing after the first sample (measured on the shared machine, 2026-12-12); the
# single-threaded one keeps up at 500 Hz.
main = main_for(TrackerNode, executor="single")
