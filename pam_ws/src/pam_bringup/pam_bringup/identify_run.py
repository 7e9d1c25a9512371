"""
`pam identify run -o DIR`: the excitation experiment, recorded.

It publishes the schedule of ``pam_model.excitation`` on ``muscle/pressure_setpoint``
(every setpoint clamped to ``--max-pressure``), watches ``joint_states`` (the watchdog)
and the graph (another publisher of the setpoint topic is refused before anything is
sent and ends the run if it appears later), records through a ``pam_bag`` recorder
child into DIR/run and writes DIR/experiment.yaml (what was run, how it ended). Every
end sends 0 Pa, then finishes the recording; ``pam identify`` (the CLI) describes the
options.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import yaml
from sensor_msgs.msg import FluidPressure, JointState

from pam_bringup.children import Child, ChildSpec, pam_command
from pam_bringup.identify_layout import (
    BAG_NAME,
    CURRENT_TOPIC,
    EXPERIMENT_FILE,
    JOINT_STATES_TOPIC,
    MUSCLE_JOINT,
    SETPOINT_TOPIC,
    IdentifyError,
)
from pam_bringup.progress import Progress
from pam_model.excitation import excitation_plan
from pam_ros.messages import fluid_pressure, stamp_from_ns

RECORDER_LOG = "recorder.log"
DEFAULT_WATCHDOG = 0.2  # s, the contract's watchdog_timeout
START_TIMEOUT = 15.0  # s to wait for the first /joint_states and for the recorder
# s of looking at the graph after the first sample before it is trusted to show every other
# publisher: Fast DDS re-announces participants every 3 s, and a node already running was seen
# here to appear only ~2 s after the sim's samples did
DISCOVERY_SETTLE = 3.5
ZERO_REPEATS = 5  # 0 Pa is published this many times at the end (10 ms apart)
QOS_DEPTH = 10
# recorded beside the two the fit reads (when present): the rig's word, the sim's true pressure
EXTRA_TOPICS = ("/diagnostics", CURRENT_TOPIC, "muscle/pressure")
PROGRESS_LINE_PERIOD = 10.0  # s between plain progress lines off a terminal (and one a segment)
PROGRESS_REDRAW_PERIOD = 0.2  # s between redraws of the bar (setpoints come at 100 Hz)


class Interrupted(Exception):
    """A stop signal (SIGINT, SIGTERM) arrived during the run."""


@dataclass
class _Watch:
    """What the joint_states taker saw (written on its thread, read by the main loop)."""

    last_receipt: float = -math.inf  # monotonic s
    samples: int = 0
    contraction: float = float("nan")


def excitation_progress(duration: float, stream=None) -> Progress:
    """
    Return the progress of a schedule of ``duration`` s.

    A bar on a terminal (redrawn at most every ``PROGRESS_REDRAW_PERIOD`` s); off one a
    plain line at each new segment and every ``PROGRESS_LINE_PERIOD`` s.
    """
    return Progress(duration, "[identify] run", "s", stream=stream,
                    line_period=PROGRESS_LINE_PERIOD, redraw_period=PROGRESS_REDRAW_PERIOD)


def progress_note(segment: str, pressure: float, watch: _Watch) -> str:
    """Return what the progress says beside the time: the segment, the setpoint (Pa), the rig."""
    return (
        f"{segment:<14}  setpoint {pressure / 1e5:4.2f} bar  "
        f"contraction {watch.contraction * 1e3:6.2f} mm  samples {watch.samples}"
    )


def _other_publishers(node, topic: str) -> list[str]:
    """Fully qualified names of the nodes other than ``node`` that publish ``topic``."""
    own = (node.get_name(), node.get_namespace())
    names = []
    for info in node.get_publishers_info_by_topic(topic):
        if (info.node_name, info.node_namespace) != own:
            ns = info.node_namespace.rstrip("/")
            names.append(f"{ns}/{info.node_name}")
    return names


def _write_experiment(path: Path, data: dict) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(yaml.safe_dump(data, sort_keys=False))
    tmp.replace(path)


def run_experiment(args) -> int:
    """
    Run the excitation experiment of ``pam identify run`` (module docstring) and record it.

    rclpy and the recorder's helpers are imported here, not at module level: ``pam
    identify fit`` and option errors need no ROS (and ``pam`` starts ~0.5 s faster).

    Parameters
    ----------
    args : argparse.Namespace
        The ``run`` options (``build_parser``).

    Returns
    -------
    int
        0 completed, 1 aborted (watchdog, another publisher, the recorder), 130 a signal.

    Raises
    ------
    IdentifyError
        Before anything is sent: a bad plan or an output directory in use.

    """
    try:
        plan = excitation_plan(args.duration, args.max_pressure, args.rate)
    except ValueError as exc:
        raise IdentifyError(str(exc)) from None
    out = Path(args.output)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise IdentifyError(f"{out} exists and is not an empty directory: nothing is overwritten")
    out.mkdir(parents=True, exist_ok=True)
    experiment = _Experiment(args, plan, out)
    code = experiment.run()
    if experiment.record["started_ns"] is not None:
        print(f"[identify] recording: {experiment.bag_path} ({experiment.record['ended']})",
              flush=True)
        if code == 0:
            print(f"[identify] next: pam identify fit {out} -o {out}/fitted.yaml", flush=True)
    return code


class _Experiment:
    """One ``pam identify run``: the node, the recorder child, the schedule, the safe end."""

    STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, args, plan, out: Path):
        # rclpy (and the subscription thread on it): 0.05-0.1 s CPU to import, which
        # `pam identify --help` and `pam identify fit` (this module loads for both) skip
        import rclpy
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions

        from pam_ros.subscription_thread import SubscriptionThread

        self.args, self.plan, self.out = args, plan, out
        self.experiment_path = out / EXPERIMENT_FILE
        self.bag_path = out / BAG_NAME
        self.interrupted: list[str] = []
        self.context = rclpy.Context()
        rclpy.init(args=["pam_identify", *args.ros_args], context=self.context,
                   signal_handler_options=SignalHandlerOptions.NO)
        node = self.node = Node("identify", context=self.context, start_parameter_services=False)
        self.setpoint_topic = node.resolve_topic_name(SETPOINT_TOPIC)
        self.joint_topic = node.resolve_topic_name(JOINT_STATES_TOPIC)
        self.publisher = node.create_publisher(FluidPressure, SETPOINT_TOPIC, QOS_DEPTH)
        self.watch = _Watch()
        self.lock = threading.Lock()
        self.taker = SubscriptionThread(
            node, JointState, JOINT_STATES_TOPIC, QOS_DEPTH, self._on_joint_state,
            suffix="joint_states",
        ).start()
        self.recorder = None
        self.sent_any = False
        self.record = {
            "version": 1,
            "plan": {"duration": plan.duration, "max_pressure": plan.max_pressure,
                     "rate": plan.rate},
            "payload": args.payload,
            "setpoint_topic": self.setpoint_topic,
            "joint_states_topic": self.joint_topic,
            "current_topic": node.resolve_topic_name(CURRENT_TOPIC),
            "bag": BAG_NAME,
            "started_ns": None,
            "held_out": list(plan.held_out),
            "segments": [
                {"name": s.name, "kind": s.kind, "start": s.start, "end": s.end}
                for s in plan.segments
            ],
            "completed": False,
            "ended": "not started",
            "command": " ".join(["pam", "identify", "run", *args.argv]),
        }
        self.progress: Progress | None = None  # made when the schedule starts
        self.last_note = ""  # what the progress last said

    def _on_joint_state(self, msg) -> None:
        names = list(msg.name)
        value = msg.position[names.index(MUSCLE_JOINT)] if MUSCLE_JOINT in names else math.nan
        with self.lock:
            self.watch.last_receipt = time.monotonic()
            self.watch.samples += 1
            self.watch.contraction = float(value)

    def _on_signal(self, signum, _frame):
        self.interrupted.append(signal.Signals(signum).name)
        raise Interrupted(signal.Signals(signum).name)

    def publish(self, pressure: float) -> None:
        """Publish a setpoint (Pa), clamped to [0, max_pressure]."""
        value = min(max(float(pressure), 0.0), self.plan.max_pressure)
        self.publisher.publish(fluid_pressure(value, stamp_from_ns(time.time_ns())))
        self.sent_any = True

    def check_graph(self) -> None:
        """Raise IdentifyError when another node publishes the setpoint topic."""
        others = _other_publishers(self.node, self.setpoint_topic)
        named_by = time.monotonic() + 2.0  # an endpoint can be seen before its node's name
        while any("_UNKNOWN_" in o for o in others) and time.monotonic() < named_by:
            time.sleep(0.1)
            others = _other_publishers(self.node, self.setpoint_topic) or others
        others = ["a node not named yet" if "_UNKNOWN_" in o else o for o in others]
        if others:
            raise IdentifyError(
                f"another node publishes {self.setpoint_topic} ({', '.join(others)}): "
                "stop it (the tracker must not run during identification)"
            )

    def run(self) -> int:
        """Wait for the rig, start the recorder, play the schedule; always end safely."""
        previous = {s: signal.signal(s, self._on_signal) for s in self.STOP_SIGNALS}
        code = 0
        try:
            self.wait_for_rig()
            self.start_recorder()
            self.play()
            self.record["completed"] = True
            self.record["ended"] = "completed"
        except Interrupted as exc:
            self.end_progress()
            print(f"[identify] {exc}: stopping (0 Pa, then the recording is finished)",
                  file=sys.stderr, flush=True)
            self.record["ended"] = f"interrupted by {exc}"
            code = 130
        except IdentifyError as exc:
            self.end_progress()
            print(f"pam identify run: error: {exc}", file=sys.stderr, flush=True)
            self.record["ended"] = f"aborted: {str(exc).splitlines()[0]}"
            code = 1
        finally:
            for s in previous:  # stopping must finish: further Ctrl-C only noted
                signal.signal(s, lambda signum, _f: self.interrupted.append(
                    signal.Signals(signum).name))
            self.finish()
            for s, handler in previous.items():
                signal.signal(s, handler)
        return code

    def wait_for_rig(self) -> None:
        """Wait for joint_states, then make sure nothing else commands the rig."""
        args = self.args
        print(f"[identify] waiting for {self.joint_topic} ...", flush=True)
        deadline = time.monotonic() + args.start_timeout
        while self.watch.samples == 0:
            if time.monotonic() > deadline:
                raise IdentifyError(
                    f"no {self.joint_topic} within {args.start_timeout:g} s: start the sim "
                    "(pam run pam_sim sim) or the driver first"
                )
            time.sleep(0.02)
        settled = time.monotonic() + DISCOVERY_SETTLE
        while time.monotonic() < settled:
            self.check_graph()
            time.sleep(0.1)
        self.check_graph()

    def start_recorder(self) -> None:
        """Start the recorder child and wait until it has subscribed to both topics."""
        node = self.node
        topics = [self.setpoint_topic, self.joint_topic,
                  *(node.resolve_topic_name(t) for t in EXTRA_TOPICS)]
        spec = ChildSpec("recorder", pam_command("run", "pam_bag", "recorder", "-o",
                                                 str(self.bag_path), *topics))
        # a signal while the child starts is noted and acted on once it is held (never an orphan
        # recorder); not a blocked mask, which the child would inherit
        pending: list[str] = []
        for s in self.STOP_SIGNALS:
            signal.signal(s, lambda signum, _f: pending.append(signal.Signals(signum).name))
        try:
            self.recorder = Child(spec, self.out / RECORDER_LOG)
        finally:
            for s in self.STOP_SIGNALS:
                signal.signal(s, self._on_signal)
        if pending:
            raise Interrupted(pending[0])
        for topic in (self.setpoint_topic, self.joint_topic):
            if not self.recorder.wait_for_output(f"subscribed to {topic} ",
                                                 self.args.start_timeout):
                raise IdentifyError(
                    f"the recorder did not subscribe to {topic}:\n{self.recorder.tail()}"
                )

    def play(self) -> None:
        """Publish the schedule on absolute deadlines, watching the rig and the graph."""
        plan = self.plan
        self.record["started_ns"] = time.time_ns()
        self.record["ended"] = "running"
        t0 = time.monotonic()
        _write_experiment(self.experiment_path, self.record)
        print(f"[identify] {plan.duration:.0f} s of excitation up to "
              f"{plan.max_pressure / 1e5:g} bar; recording {self.bag_path}", flush=True)
        segments = list(plan.segments)
        self._next_check = t0 + 0.5
        self.progress = excitation_progress(plan.duration)
        shown = None  # the segment the progress last showed
        for tk, pressure in zip(plan.t, plan.pressure):
            self.wait_until(t0 + float(tk), t0)
            self.publish(pressure)
            while segments and segments[0].end <= tk:
                segments.pop(0)
            segment = segments[0].name if segments else ""
            self.last_note = progress_note(segment, float(pressure), self.watch)
            self.progress.update_to(float(tk), self.last_note, new_stage=segment != shown)
            shown = segment
        self.end_progress()

    def end_progress(self) -> None:
        """End the progress (before an error line, so that line starts on its own)."""
        if self.progress is not None:
            self.progress.close(self.last_note)

    def wait_until(self, due: float, t0: float) -> None:
        """Sleep until monotonic ``due``; IdentifyError on the watchdog or a broken setup."""
        while True:
            now = time.monotonic()
            with self.lock:
                silent = now - self.watch.last_receipt
            if silent > self.args.watchdog:
                raise IdentifyError(
                    f"watchdog: no {self.joint_topic} for {silent:.2f} s "
                    f"(limit {self.args.watchdog:g} s) at {now - t0:.1f} s of the run"
                )
            if now >= self._next_check:
                self.check_graph()
                if not self.recorder.alive():
                    raise IdentifyError(
                        f"the recorder exited (code {self.recorder.popen.returncode}):\n"
                        f"{self.recorder.tail()}"
                    )
                self._next_check = now + 0.5
            if now >= due:
                return
            time.sleep(min(due - now, 0.005))

    def finish(self) -> None:
        """Send 0 Pa, finish the recording, close ROS, write experiment.yaml."""
        if self.sent_any or self.recorder is not None:
            # the safe state, several times (reliable QoS; a lost one is not fatal)
            for _ in range(ZERO_REPEATS):
                self.publish(0.0)
                time.sleep(0.01)
        if self.recorder is not None:
            time.sleep(0.3)  # let the recorder take the last setpoints
            self.recorder.stop()
        self.taker.stop()
        self.node.destroy_node()
        self.context.try_shutdown()
        if self.record["started_ns"] is not None:
            _write_experiment(self.experiment_path, self.record)
