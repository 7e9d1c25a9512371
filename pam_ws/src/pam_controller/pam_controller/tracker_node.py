"""
``tracker``: answers each joint_states sample with a pressure setpoint.

Wiring only: ``pam_core.control.supervisor.TrackerSupervisor`` does the work
(the tracker, the rate measurement, the watchdog, live changes, diagnostics).
Samples (``joint_states``, joint ``muscle``) are taken on a thread of their
own and answered, stamped with the sample's stamp, on
``muscle/pressure_setpoint`` first, then ``tracker/reference``,
``tracker/error``, ``tracker/feedforward``, ``tracker/feedback`` and
``tracker/controller_state`` (the sample's whole state, ``controller_state``). A
watchdog thread commands 0 Pa while no sample arrives; ``driver/link`` gives
the link's latency and the commands it carries; a command thread sends the
setpoints between samples (``pam_core.control.commanding``: ``commands_per_sample
- 1`` after each answer, one command period apart on the steady clock, each
stamped with the instant it stands for: the sample's stamp plus whole command
periods); trajectories on ``tracker/joint_trajectory`` are built on a
worker thread and their outcomes published on ``tracker/trajectory_status``;
``/diagnostics`` carries the status at 1 Hz and on every change. Parameters:
``TrackerSettings`` (``pam run pam_controller tracker --help``, the README).
"""
from __future__ import annotations

import math
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

from action_msgs.msg import GoalInfo, GoalStatus, GoalStatusArray
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64
from trajectory_msgs.msg import JointTrajectory
from unique_identifier_msgs.msg import UUID

from pam_core.control.commanding import CommandSchedule
from pam_core.control.controller_state import controller_state
from pam_core.control.supervisor import TrackerSupervisor
from pam_core.control.tracker_settings import TrackerSettings
from pam_core.control.trajectory import TrajectoryRejected, check_size
from pam_core.settings import SettingError, load_params_file, rating_defaults
from pam_model.params import scaled
from pam_ros import messages, serialized
from pam_ros.node_main import ParameterError, main_for
from pam_ros.parameters import LiveSettings, declare_setting, declare_settings
from pam_ros.subscription_thread import SubscriptionThread

from . import trajectory_intake
from .controller_state import ControllerStateTemplate

QOS_DEPTH = 10
SAMPLE_QOS_DEPTH = 1    # a tracker that fell behind answers the newest sample, not a backlog
WATCHDOG_PERIOD = 0.05  # s
DIAGNOSTICS_PERIOD = 1.0  # s
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)   # driver/link, statuses
# Builds of live changes run beside the sample thread: a short GIL switch interval keeps
# them from holding a waiting sample for the default 5 ms.
SWITCH_INTERVAL = 0.0005  # s
TRAJECTORIES_QUEUED = 4   # trajectories waiting for the worker, at most (each up to 1 MiB)


class TrackerNode(Node):
    """Thin wrapper: parameters, topics and threads around ``TrackerSupervisor``."""

    DESCRIPTION = ("tracker: the tracking controller. From each muscle/contraction sample it\n"
                   "commands muscle/pressure_setpoint so the muscle follows its reference\n"
                   "(hold, sine, ...) or a trajectory sent on tracker/joint_trajectory\n"
                   "(`pam move`).")
    SETTINGS = TrackerSettings
    NODE_NAME = "tracker"

    def __init__(self):
        super().__init__("tracker")
        sys.setswitchinterval(SWITCH_INTERVAL)
        try:   # the set first: its rating is max_pressure's default, as the driver's
            model = load_params_file(declare_setting(self, TrackerSettings, "params_file"))
        except SettingError as exc:
            raise ParameterError(str(exc)) from None
        settings = declare_settings(self, TrackerSettings, defaults=rating_defaults(model))
        if settings.model_scale != 1.0:
            model = scaled(model, settings.model_scale)
        # trajectories and aborts are built here, one at a time, off the sample thread
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="tracker build")
        try:
            self.supervisor = TrackerSupervisor(settings, model, self._log,
                                                submit=self._worker.submit)
        except SettingError as exc:
            raise ParameterError(str(exc)) from None
        self.live = LiveSettings(self, settings, self.supervisor.change_settings)
        self.pub_setpoint = self.create_publisher(FluidPressure, "muscle/pressure_setpoint",
                                                  QOS_DEPTH)
        self.pub_reference = self.create_publisher(Float64, "tracker/reference", QOS_DEPTH)
        self.pub_error = self.create_publisher(Float64, "tracker/error", QOS_DEPTH)
        self.pub_feedforward = self.create_publisher(FluidPressure, "tracker/feedforward",
                                                     QOS_DEPTH)
        self.pub_feedback = self.create_publisher(FluidPressure, "tracker/feedback", QOS_DEPTH)
        self.pub_controller_state = self.create_publisher(JointState, "tracker/controller_state",
                                                          QOS_DEPTH)
        self._controller_state_cdr = ControllerStateTemplate()
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", QOS_DEPTH)
        self.pub_status = self.create_publisher(GoalStatusArray, "tracker/trajectory_status",
                                                LATCHED)
        # the answer's messages go out pre-serialised (pam_ros.serialized): five rclpy message
        # conversions per sample were most of the answer's own time at 500 Hz
        self._pressure_cdr = serialized.fluid_pressure_template()
        self._float64_cdr = serialized.float64_template()
        self._command_cdr = serialized.fluid_pressure_template()   # the command thread's own
        self._diagnostics_lock = threading.Lock()
        self._published_state = None
        self._goal_reports = 0
        self.supervisor.on_goals = self._publish_goals
        self.create_subscription(DiagnosticStatus, "driver/link", self._on_link, LATCHED)
        # raw: sized from its bytes before anything is decoded (trajectory_intake)
        self._queued = threading.BoundedSemaphore(TRAJECTORIES_QUEUED)
        self.create_subscription(JointTrajectory, "tracker/joint_trajectory", self._on_trajectory,
                                 QOS_DEPTH, raw=True)
        self.create_timer(DIAGNOSTICS_PERIOD, self.publish_diagnostics)
        self._stop = threading.Event()
        self._watchdog = threading.Thread(target=self._watch, name="tracker watchdog",
                                          daemon=True)
        self._watchdog.start()
        self._schedule = CommandSchedule()
        self._commander = threading.Thread(target=self._command, name="tracker commands",
                                           daemon=True)
        self._commander.start()
        self._samples = SubscriptionThread(self, JointState, "joint_states", SAMPLE_QOS_DEPTH,
                                           self._on_sample, suffix="samples").start()
        for problem in self.supervisor.problems():
            self.get_logger().warning(f"reference feasibility ({settings.feasibility}): {problem}")
        self.get_logger().info(f"tracker: {self.supervisor.describe()}; ready")

    def _log(self, level: str, text: str) -> None:
        logger = self.get_logger()   # one call site per severity: rclpy insists
        if level == "error":
            logger.error(text)
        elif level == "warning":
            logger.warning(text)
        elif level == "info":
            logger.info(text)
        else:
            logger.debug(text)

    # --- samples (their own thread) ----------------------------------------------
    def _on_sample(self, msg: JointState) -> None:
        try:
            index = list(msg.name).index("muscle")
            measured = float(msg.position[index])
        except (ValueError, IndexError):
            self.supervisor.reject("no position for joint 'muscle'")
            return
        stamp = msg.header.stamp
        sec, nanosec = stamp.sec, stamp.nanosec
        pressure, number = self._pressure_cdr.fill, self._float64_cdr.fill
        with self.supervisor.lock:     # the state is read from the tracker that answered
            out = self.supervisor.on_sample(messages.ns_from_stamp(stamp), measured)
            if out is None:
                state = None
            else:
                # the setpoint first: the state and the other topics are for readers, not the valve
                self.pub_setpoint.publish(pressure(sec, nanosec, out.setpoint))
                state = controller_state(self.supervisor.tracker, out, _rate_of(msg, index))
        if out is not None:
            self.pub_reference.publish(number(out.reference))
            self.pub_error.publish(number(out.error))
            self.pub_feedforward.publish(pressure(sec, nanosec, out.feedforward))
            self.pub_feedback.publish(pressure(sec, nanosec, out.feedback))
            self.pub_controller_state.publish(self._controller_state_cdr.fill(sec, nanosec, state))
            commands = self.supervisor.commands
            if commands > 1:
                self._schedule.after_sample(messages.ns_from_stamp(stamp), time.monotonic(),
                                            commands, 1.0 / self.supervisor.command_rate)
        self._publish_on_change()

    def _on_trajectory(self, data: bytes) -> None:
        """Bound a trajectory by its bytes and points; decode and build it on the worker."""
        received = time.time_ns()
        stamp_ns = 0
        try:
            stamp_ns, points = trajectory_intake.peek(data)
            check_size(points, len(data))
            if not self._queued.acquire(blocking=False):
                raise TrajectoryRejected(f"{TRAJECTORIES_QUEUED} trajectories are already "
                                         "waiting to be built; send it again later")
        except TrajectoryRejected as exc:
            self.supervisor.refuse_trajectory(stamp_ns or received, str(exc))
            return
        try:
            self._worker.submit(self._build_trajectory, data, received)
        except RuntimeError:       # shutting down: the worker takes no more
            self._queued.release()

    def _build_trajectory(self, data: bytes, received_ns: int) -> None:
        """Decode and build one trajectory (the worker's thread)."""
        try:
            try:
                request = trajectory_intake.request_of(data, received_ns)
            except Exception as exc:   # noqa: BLE001 (any failure of rclpy's decoding)
                self.supervisor.refuse_trajectory(received_ns, f"cannot be decoded: {exc}")
                return
            self.supervisor.trajectory(request)
        finally:
            self._queued.release()

    def _publish_goals(self, goals) -> None:
        """Publish the recent trajectories' statuses (called by the supervisor at each change)."""
        self._goal_reports += 1
        if not self.context.ok():
            return
        self.pub_status.publish(GoalStatusArray(status_list=[GoalStatus(
            goal_info=GoalInfo(goal_id=UUID(uuid=list(goal.uuid)),
                               stamp=messages.stamp_from_ns(goal.stamp_ns)),
            status=goal.status) for goal in goals]))

    def _on_link(self, msg: DiagnosticStatus) -> None:
        self.supervisor.on_link({kv.key: kv.value for kv in msg.values})
        self.publish_diagnostics()

    # --- commands between samples (their own thread, on the steady clock) ------------
    def _command(self) -> None:
        schedule = self._schedule
        while not self._stop.is_set():
            due = schedule.next_due()
            timeout = None if due is None else max(0.0, due - time.monotonic())
            if timeout is None or timeout > 0.0:
                schedule.wake.wait(timeout)
                schedule.wake.clear()
                continue
            job = schedule.take(time.monotonic())
            found = self.supervisor.command_between(*job) if job is not None else None
            if found is not None and self.context.ok():
                stamp_ns, out = found
                self.pub_setpoint.publish(self._command_cdr.fill(
                    stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000, out.setpoint))

    # --- the watchdog (its own thread: live changes may keep the executor busy) -------
    def _watch(self) -> None:
        while not self._stop.wait(WATCHDOG_PERIOD):
            if self.supervisor.check() and self.context.ok():
                self.pub_setpoint.publish(messages.fluid_pressure(
                    0.0, messages.stamp_from_ns(time.time_ns())))
            self._publish_on_change()

    # --- diagnostics ---------------------------------------------------------------
    def _state(self) -> tuple:
        return self.supervisor.state, self.supervisor.tracker.running, self._goal_reports

    def _publish_on_change(self) -> None:
        if self._state() != self._published_state:
            self.publish_diagnostics()

    def publish_diagnostics(self) -> None:
        """Publish the ``tracker: control`` status (1 Hz, and at once on a change of state)."""
        if not self.context.ok():
            return
        with self._diagnostics_lock:
            self._published_state = self._state()
            level, message, values = self.supervisor.diagnostic()
            values.update(self.live.diagnostic_values())
            status = messages.diagnostic_status("tracker: control", level, message, values)
            self.pub_diagnostics.publish(messages.diagnostic_array(
                messages.stamp_from_ns(time.time_ns()), status))

    def shutdown(self) -> None:
        """Stop taking samples and the watchdog before the node's publishers go away."""
        self._samples.stop()
        self._stop.set()
        self._schedule.cancel()
        self._watchdog.join(timeout=1.0)
        self._commander.join(timeout=1.0)
        self._worker.shutdown(wait=True, cancel_futures=True)


def _rate_of(msg: JointState, index: int) -> float:
    """Return the sample's velocity at ``index`` (``muscle``'s), m/s; NaN when it has none."""
    return float(msg.velocity[index]) if index < len(msg.velocity) else math.nan


# SingleThreadedExecutor: with this node's timer beside the subscriptions, rclpy 7.1.6's
# EventsExecutor published nothing after the first sample (pam_ros.node_main.make_executor).
main = main_for(TrackerNode, executor="single")
