"""
``tracker``: answers each joint_states sample with a pressure setpoint.

Wiring only: ``pam_core.control.supervisor.TrackerSupervisor`` does the work
(the tracker, the rate measurement, the watchdog, live changes, diagnostics).
Samples (``joint_states``, joint ``muscle``) are taken on a thread of their
own and answered, stamped with the sample's stamp, on
``muscle/pressure_setpoint`` first, then ``tracker/reference``,
``tracker/error``, ``tracker/feedforward`` and ``tracker/feedback``. A
watchdog thread commands 0 Pa while no sample arrives; ``driver/link`` gives
the link's latency; trajectories on ``tracker/joint_trajectory`` are built on a
worker thread and their outcomes published on ``tracker/trajectory_status``;
``/diagnostics`` carries the status at 1 Hz and on every change. Parameters:
``TrackerSettings`` (``pam run pam_controller tracker --help``, the README).
"""
from __future__ import annotations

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

from pam_core.control.supervisor import TrackerSupervisor
from pam_core.control.tracker_settings import TrackerSettings
from pam_core.control.trajectory import TrajectoryRequest
from pam_core.settings import SettingError, load_params_file, rating_defaults
from pam_model.params import scaled
from pam_ros import messages, serialized
from pam_ros.node_main import ParameterError, main_for
from pam_ros.parameters import LiveSettings, declare_setting, declare_settings
from pam_ros.subscription_thread import SubscriptionThread

QOS_DEPTH = 10
SAMPLE_QOS_DEPTH = 1    # a tracker that fell behind answers the newest sample, not a backlog
WATCHDOG_PERIOD = 0.05  # s
DIAGNOSTICS_PERIOD = 1.0  # s
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)   # driver/link, statuses
# Builds of live changes run beside the sample thread: a short GIL switch interval keeps
# them from holding a waiting sample for the default 5 ms.
SWITCH_INTERVAL = 0.0005  # s


class TrackerNode(Node):
    """Thin wrapper: parameters, topics and threads around ``TrackerSupervisor``."""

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
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", QOS_DEPTH)
        self.pub_status = self.create_publisher(GoalStatusArray, "tracker/trajectory_status",
                                                LATCHED)
        # the answer's messages go out pre-serialised (pam_ros.serialized): five rclpy message
        # conversions per sample were most of the answer's own time at 500 Hz
        self._pressure_cdr = serialized.fluid_pressure_template()
        self._float64_cdr = serialized.float64_template()
        self._diagnostics_lock = threading.Lock()
        self._published_state = None
        self._goal_reports = 0
        self.supervisor.on_goals = self._publish_goals
        self.create_subscription(DiagnosticStatus, "driver/link", self._on_link, LATCHED)
        self.create_subscription(JointTrajectory, "tracker/joint_trajectory", self._on_trajectory,
                                 QOS_DEPTH)
        self.create_timer(DIAGNOSTICS_PERIOD, self.publish_diagnostics)
        self._stop = threading.Event()
        self._watchdog = threading.Thread(target=self._watch, name="tracker watchdog",
                                          daemon=True)
        self._watchdog.start()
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
            measured = float(msg.position[list(msg.name).index("muscle")])
        except (ValueError, IndexError):
            self.supervisor.reject("no position for joint 'muscle'")
            return
        stamp = msg.header.stamp
        out = self.supervisor.on_sample(messages.ns_from_stamp(stamp), measured)
        if out is not None:
            sec, nanosec = stamp.sec, stamp.nanosec
            pressure, number = self._pressure_cdr.fill, self._float64_cdr.fill
            self.pub_setpoint.publish(pressure(sec, nanosec, out.setpoint))
            self.pub_reference.publish(number(out.reference))
            self.pub_error.publish(number(out.error))
            self.pub_feedforward.publish(pressure(sec, nanosec, out.feedforward))
            self.pub_feedback.publish(pressure(sec, nanosec, out.feedback))
        self._publish_on_change()

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        received = time.time_ns()
        points = tuple((p.time_from_start.sec + p.time_from_start.nanosec * 1e-9,
                        tuple(p.positions), tuple(p.velocities), tuple(p.accelerations))
                       for p in msg.points)
        request = TrajectoryRequest(tuple(msg.joint_names), points,
                                    messages.ns_from_stamp(msg.header.stamp), received)
        self._worker.submit(self.supervisor.trajectory, request)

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
        self._watchdog.join(timeout=1.0)
        self._worker.shutdown(wait=True, cancel_futures=True)


# SingleThreadedExecutor: with this node's timer beside the subscriptions, rclpy 7.1.6's
# EventsExecutor published nothing after the first sample (pam_ros.node_main.make_executor).
main = main_for(TrackerNode, executor="single")
