"""
`pam identify run -o DIR`, `pam identify fit DIR -o FILE.yaml`: a parameter set for your rig.

``run`` excites the rig through the ordinary topics: it publishes the schedule of
``pam_model.excitation`` on ``muscle/pressure_setpoint`` (sensor_msgs/FluidPressure,
stamped) and watches ``joint_states``, so it runs the same against ``pam_sim sim``,
``virtual_pic`` + ``driver`` and the rig. The project's recorder (``pam run pam_bag
recorder``) writes the bag directory DIR/run (``metadata.yaml`` + ``run_0.mcap``, its
log DIR/recorder.log); DIR/experiment.yaml says what was run (schedule, payload, the
held-out part, how it ended). Safety: every setpoint is clamped to
``--max-pressure``; another publisher of the setpoint topic (a tracker) is refused
before anything is sent and ends the run if it appears later; no ``joint_states`` for
``--watchdog`` s, Ctrl-C or SIGTERM: 0 Pa is published, then the recording is finished
cleanly (exit 1 for the watchdog, 130 for a signal).

``fit`` reads one or more such directories (or any bag directory or MCAP file with the
two topics),
fits with ``pam_model.identification`` starting from ``--base`` (the set the driver
converted the recording with), writes FILE.yaml in the layout every node's
``params_file`` loads (the report as comments at its top), FILE.report.yaml (the report
as data) and prints the table; ``--plot DIR`` writes measured-vs-fitted figures.
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import signal
import struct
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import yaml
from tqdm import tqdm

SETPOINT_TOPIC = "muscle/pressure_setpoint"
JOINT_STATES_TOPIC = "joint_states"
CURRENT_TOPIC = "valve/current_command"  # what the valve applied (sim, driver)
MUSCLE_JOINT = "muscle"
BAG_NAME = "run"  # the bag directory in DIR (metadata.yaml + run_0.mcap)
RECORDER_LOG = "recorder.log"
EXPERIMENT_FILE = "experiment.yaml"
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


class IdentifyError(RuntimeError):
    """Anything that stops a verb with a one-line message (exit 1)."""


class Interrupted(Exception):
    """A stop signal (SIGINT, SIGTERM) arrived during the run."""


# --- run ---------------------------------------------------------------------------


@dataclass
class _Watch:
    """What the joint_states taker saw (written on its thread, read by the main loop)."""

    last_receipt: float = -math.inf  # monotonic s
    samples: int = 0
    contraction: float = float("nan")


class Progress:
    """
    The run's progress: a tqdm bar on a terminal, else plain lines.

    Plain lines come every ``every`` s and at each new segment (a log or a pipe gets no
    carriage returns or escape codes).
    """

    def __init__(self, stream=None, every: float = 10.0):
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty()
        self.every = every
        self._last_line = -math.inf
        self._last_segment = None
        self._bar = None

    def update(
        self, elapsed: float, total: float, segment: str, pressure: float, watch: _Watch
    ) -> None:
        """Show ``elapsed`` of ``total`` s, the segment, the setpoint (Pa) and what is seen."""
        state = (
            f"{segment:<14}  setpoint {pressure / 1e5:4.2f} bar  "
            f"contraction {watch.contraction * 1e3:6.2f} mm  samples {watch.samples}"
        )
        if self.tty:
            if self._bar is None:
                self._bar = tqdm(
                    total=round(total, 1), desc="[identify]", unit="s", file=self.stream,
                    mininterval=0.2, dynamic_ncols=True,
                    bar_format="{desc} {bar:20} {n:5.1f}/{total:.0f} s {postfix}",
                )
            self._bar.set_postfix_str(state, refresh=False)
            self._bar.update(round(elapsed, 1) - self._bar.n)
        else:
            now = time.monotonic()
            if segment != self._last_segment or now - self._last_line >= self.every:
                self.stream.write(f"[identify] {elapsed:5.1f}/{total:.0f} s  {state}\n")
                self.stream.flush()
                self._last_line = now
        self._last_segment = segment

    def done(self) -> None:
        """End the bar (a terminal's line is left as it stood)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None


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
    from pam_model.excitation import excitation_plan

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
        import rclpy
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import FluidPressure, JointState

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
        self.progress = Progress()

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
        from pam_ros.messages import fluid_pressure, stamp_from_ns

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
            self.progress.done()
            print(f"[identify] {exc}: stopping (0 Pa, then the recording is finished)",
                  file=sys.stderr, flush=True)
            self.record["ended"] = f"interrupted by {exc}"
            code = 130
        except IdentifyError as exc:
            self.progress.done()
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
        from pam_bringup.demo import Child, ChildSpec, pam_command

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
        for tk, pressure in zip(plan.t, plan.pressure):
            self.wait_until(t0 + float(tk), t0)
            self.publish(pressure)
            while segments and segments[0].end <= tk:
                segments.pop(0)
            self.progress.update(float(tk), plan.duration,
                                 segments[0].name if segments else "", float(pressure),
                                 self.watch)
        self.progress.done()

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


# --- reading a recording ----------------------------------------------------------------


class _Cdr:
    """
    Little-endian CDR reader for the message types the fit reads (header, then fields).

    rclpy's deserialiser builds a Python message per sample (about 5x slower); anything
    unexpected raises ValueError and the caller falls back to it.
    """

    def __init__(self, data: bytes):
        if len(data) < 12 or data[0:2] != b"\x00\x01":  # CDR_LE encapsulation
            raise ValueError("not little-endian CDR")
        self.data = data
        self.offset = 4

    def align(self, size: int) -> None:
        self.offset = 4 + (self.offset - 4 + size - 1) // size * size

    def take(self, fmt: str, size: int):
        self.align(size)
        values = struct.unpack_from(fmt, self.data, self.offset)
        self.offset += struct.calcsize(fmt)
        return values

    def string(self) -> bytes:
        (length,) = self.take("<I", 4)
        text = self.data[self.offset:self.offset + length - 1]
        self.offset += length
        return text

    def stamp_ns(self) -> int:
        sec, nanosec = self.take("<iI", 4)
        self.string()  # frame_id
        return sec * 1_000_000_000 + nanosec


def _joint_state(data: bytes) -> tuple[int, float | None]:
    """(stamp ns, muscle position) of a serialised JointState (position None without the joint)."""
    cdr = _Cdr(data)
    stamp = cdr.stamp_ns()
    (count,) = cdr.take("<I", 4)
    names = [cdr.string() for _ in range(count)]
    (positions,) = cdr.take("<I", 4)
    values = cdr.take(f"<{positions}d", 8) if positions else ()
    key = MUSCLE_JOINT.encode()
    if key not in names:
        return stamp, None
    index = names.index(key)
    if index >= len(values):
        raise ValueError("fewer positions than names")
    return stamp, float(values[index])


def _float64(data: bytes) -> float:
    """Return the value of a serialised std_msgs/Float64."""
    cdr = _Cdr(data)
    return float(cdr.take("<d", 8)[0])


def _beside(topic: str, name: str) -> str:
    """Return ``name`` in the namespace of ``topic`` (e.g. /left/muscle/... -> /left/NAME)."""
    suffix = "/" + SETPOINT_TOPIC
    namespace = topic[: -len(suffix)] if topic.endswith(suffix) else ""
    return f"{namespace}/{name}"


def _fluid_pressure(data: bytes) -> float:
    cdr = _Cdr(data)
    cdr.stamp_ns()
    return float(cdr.take("<d", 8)[0])


def _bag_files(path: Path, experiment: dict) -> list[Path]:
    """
    Return the data files of a run directory, a bag directory or an .mcap file.

    A run directory (with experiment.yaml) names its bag (``bag``: a bag directory, or
    the .mcap file of a run recorded before bags were directories).
    """
    from pam_bag.metadata import resolve_bag
    from pam_bag.reading import BagError

    if path.is_dir() and (path / EXPERIMENT_FILE).is_file():
        path = path / str(experiment.get("bag", BAG_NAME))
    try:
        return resolve_bag(path).files
    except BagError as exc:
        raise IdentifyError(str(exc)) from None


def load_recording(
    path, payload: float | None = None, allow_truncated: bool = False, extra_topics: tuple = ()
):
    """
    Read a ``pam_model.identification.Recording`` from a run, a bag directory or an .mcap file.

    Parameters
    ----------
    path : str or Path
        A directory of ``pam identify run`` (its experiment.yaml gives the topics, payload
        and held-out part), a bag directory, its metadata.yaml, or one .mcap file.
    payload : float, optional
        kg at the tip; None: as experiment.yaml says, else 0.
    allow_truncated : bool
        Read what a file the recorder did not finish holds instead of refusing it.
    extra_topics : tuple of str
        JointState topics (e.g. ``/sim/joint_states``) to read beside the fit's.

    Returns
    -------
    (Recording, dict)
        The recording, and each of ``extra_topics`` as ``(t, contraction)`` (s, m) on the
        recording's time axis.

    Raises
    ------
    IdentifyError
        For a missing path, an unreadable or truncated file, or missing topics.

    """
    path = Path(path)
    experiment = _read_experiment(path)
    topics = _Topics(
        setpoint=experiment.get("setpoint_topic", "/" + SETPOINT_TOPIC),
        joint=experiment.get("joint_states_topic", "/" + JOINT_STATES_TOPIC),
        extra=tuple(extra_topics),
    )
    topics.current = experiment.get("current_topic", _beside(topics.setpoint, CURRENT_TOPIC))
    messages = _Messages(topics)
    for bag in _bag_files(path, experiment):
        messages.read(bag, allow_truncated)
    missing = [t for t, values in ((topics.setpoint, messages.command),
                                   (topics.joint, messages.contraction)) if not values]
    if missing:
        have = ", ".join(sorted(messages.topics_seen)) or "none"
        raise IdentifyError(
            f"{path}: no messages on {' and '.join(missing)} (topics in the recording: {have})"
        )
    return _as_recording(messages, experiment, path, payload)


def _read_experiment(path: Path) -> dict:
    """Return a run directory's experiment.yaml (empty for another bag or file)."""
    if not (path.is_dir() and (path / EXPERIMENT_FILE).is_file()):
        return {}
    try:
        experiment = yaml.safe_load((path / EXPERIMENT_FILE).read_text()) or {}
    except yaml.YAMLError as exc:
        raise IdentifyError(f"{path / EXPERIMENT_FILE}: not valid YAML ({exc})") from None
    if not isinstance(experiment, dict):
        raise IdentifyError(f"{path / EXPERIMENT_FILE}: expected a mapping")
    return experiment


@dataclass
class _Topics:
    """The topics a recording is read from (fully qualified)."""

    setpoint: str
    joint: str
    extra: tuple = ()
    current: str = ""


class _Messages:
    """What the recording's topics carried, as lists (times in ns)."""

    def __init__(self, topics: _Topics):
        self.topics = topics
        self.command_t, self.command, self.command_sent = [], [], []
        self.sample_t, self.sample_receipt, self.sample_sent, self.contraction = [], [], [], []
        self.current_sent, self.current = [], []
        self.extra = {topic: ([], []) for topic in topics.extra}
        self.topics_seen: set[str] = set()

    def read(self, bag: Path, allow_truncated: bool) -> None:
        """Take every wanted message of one file; IdentifyError for one that cannot be read."""
        from pam_bag.reading import BagError, BagStream

        t = self.topics
        stream = BagStream(bag, topics={t.setpoint, t.joint, t.current, *t.extra})
        try:
            for message in stream:
                self.take(message)
        except BagError as exc:
            raise IdentifyError(str(exc)) from None
        except Exception as exc:  # noqa: BLE001 - a record that does not decode
            raise IdentifyError(
                f"{bag}: cannot decode a message ({type(exc).__name__}: {exc})"
            ) from None
        self.topics_seen |= {c.topic for c in stream.channels.values()}
        if stream.truncated and not allow_truncated:
            raise IdentifyError(
                f"{bag} is truncated ({stream.error}: the recorder did not finish it); "
                "--allow-truncated fits what it holds"
            )

    def take(self, message) -> None:
        """File one message under its topic."""
        t = self.topics
        sent = message.publish_time or message.log_time
        if message.topic == t.setpoint:
            try:
                value = _fluid_pressure(message.data)
            except (ValueError, struct.error):
                value = _slow_fluid_pressure(message.data)
            self.command_t.append(message.log_time)
            self.command_sent.append(sent)
            self.command.append(value)
        elif message.topic == t.current:
            self.current_sent.append(sent)
            self.current.append(_float64(message.data))
        else:
            try:
                stamp, value = _joint_state(message.data)
            except (ValueError, struct.error, IndexError):
                stamp, value = _slow_joint_state(message.data)
            if value is None:
                return
            if message.topic == t.joint:
                self.sample_t.append(stamp)
                self.sample_receipt.append(message.log_time)
                self.sample_sent.append(sent)
                self.contraction.append(value)
            else:
                self.extra[message.topic][0].append(stamp)
                self.extra[message.topic][1].append(value)


def _slow_fluid_pressure(data: bytes) -> float:
    """``FluidPressure.fluid_pressure`` through rclpy (a layout ``_fluid_pressure`` refuses)."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import FluidPressure

    return deserialize_message(data, FluidPressure).fluid_pressure


def _slow_joint_state(data: bytes) -> tuple:
    """(stamp ns, muscle position or None) through rclpy (a layout ``_joint_state`` refuses)."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    msg = deserialize_message(data, JointState)
    names = list(msg.name)
    stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    return stamp, (
        float(msg.position[names.index(MUSCLE_JOINT)]) if MUSCLE_JOINT in names else None
    )


def _as_recording(messages: _Messages, experiment: dict, path: Path, payload):
    """Return (Recording, extra topics) on the samples' clock (``load_recording``)."""
    import numpy as np

    from pam_model.identification import Recording, late_samples, on_sample_clock

    m = messages
    origin = int(experiment.get("started_ns") or min(m.command_t))
    seconds = lambda ns: (np.asarray(ns, dtype=np.int64) - origin) * 1e-9  # noqa: E731
    receipt, sent, stamps = seconds(m.sample_receipt), seconds(m.sample_sent), seconds(m.sample_t)
    # a setpoint acts when the source took it: sent, plus the usual delivery delay (the
    # recorder's receipt of one is late when the recorder itself is starved), then on the
    # source's clock (less the samples' usual receipt-minus-sent: delivery and any offset
    # between the clocks), then on the samples' clock through their own (sent, stamp) pairs
    command_receipt, command_sent = seconds(m.command_t), seconds(m.command_sent)
    delivery = float(np.median(command_receipt - command_sent))
    offset = float(np.median(receipt - sent)) - delivery
    command_t = on_sample_clock(command_sent + delivery - offset, sent, stamps)
    applied_t = on_sample_clock(seconds(m.current_sent), sent, stamps) if m.current else None
    held = experiment.get("held_out")
    segments = tuple(
        (s["name"], s["kind"], float(s["start"]), float(s["end"]))
        for s in experiment.get("segments", [])
        if isinstance(s, dict)
    )
    rec = Recording(
        command_t=command_t,
        command=np.asarray(m.command, float),
        t=stamps,
        contraction=np.asarray(m.contraction, float),
        payload=float(experiment.get("payload", 0.0) if payload is None else payload),
        held_out=tuple(held) if held else None,
        segments=segments,
        name=str(path),
        late=late_samples(sent, stamps),
        applied_t=applied_t,
        applied_current=np.asarray(m.current, float) if m.current else None,
    )
    return rec, {topic: (seconds(t), np.asarray(v, float)) for topic, (t, v) in m.extra.items()}


# --- fit ------------------------------------------------------------------------------


def fit_command(args) -> int:
    from pam_model.identification import (
        RecordingError,
        fit,
        params_yaml,
        report_dict,
        report_table,
    )
    from pam_model.params import ParamsError, load_params

    out = Path(args.output)
    if out.suffix not in (".yaml", ".yml"):
        raise IdentifyError(f"{out}: the output must be a .yaml file (params_file loads it)")
    report_path = out.with_name(out.stem + ".report.yaml")
    for target in (out, report_path):
        if target.exists() and not args.force:
            raise IdentifyError(f"{target} exists: nothing is overwritten (--force replaces it)")
    if not out.parent.is_dir():
        raise IdentifyError(f"{out.parent}: no such directory")
    try:
        base = load_params(args.base)
    except ParamsError as exc:
        raise IdentifyError(str(exc)) from None
    started = time.perf_counter()
    recordings = [
        load_recording(p, args.payload, args.allow_truncated)[0] for p in args.recordings
    ]
    read_s = time.perf_counter() - started
    print(
        f"[identify] read {sum(len(r.t) for r in recordings)} samples and "
        f"{sum(len(r.command) for r in recordings)} setpoints from {len(recordings)} recording(s) "
        f"in {read_s:.1f} s",
        flush=True,
    )
    stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    sources = ", ".join(str(p) for p in args.recordings)
    name = args.name or out.stem
    try:
        result = fit(
            recordings,
            base,
            name=name,
            description=f"Identified by pam identify fit from {sources} ({stamp}), "
            f"base {base.name}",
            log=lambda text: print(f"[identify] {text}", flush=True),
        )
    except RecordingError as exc:
        raise IdentifyError(str(exc)) from None
    table = report_table(result)
    header = (
        f"Parameter set identified by `pam identify fit` on {stamp}\nfrom {sources}; "
        f"base set {base.name}; fit took {result.seconds:.1f} s.\n"
        "Load it with params_file (sim, driver, tracker). Report (95 % intervals; 'no:\n"
        "default' quantities keep the base set's values, 'only combined' ones are known\n"
        "only through the ratios of their combination):\n\n" + table
    )
    report = report_dict(result)
    report.update(
        {
            "recordings": [str(p) for p in args.recordings],
            "base": base.name,
            "read_seconds": read_s,
            "params_file": str(out),
        }
    )
    params_text, report_text = params_yaml(result.params, header), yaml.safe_dump(
        report, sort_keys=False
    )
    out.write_text(params_text)
    report_path.write_text(report_text)
    print(table)
    print(f"[identify] wrote {out} and {report_path} (fit {result.seconds:.1f} s)")
    if args.plot:
        from pam_bringup.identify_plots import write_plots

        for path in write_plots(result, recordings, Path(args.plot)):
            print(f"[identify] plot: {path}")
    return 0


# --- command line -----------------------------------------------------------------------


def _positive(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def _non_negative(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value >= 0.0):
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """
    Return the parser of ``pam identify`` and its ``run`` and ``fit`` verbs.

    Over 80 lines: one declaration per option with its help text, which reads best in one
    place.
    """
    from pam_model.excitation import DEFAULT_DURATION, DEFAULT_RATE

    parser = argparse.ArgumentParser(prog="pam identify", description=__doc__.splitlines()[0])
    verbs = parser.add_subparsers(dest="verb", required=True)
    run = verbs.add_parser(
        "run",
        help="excite the rig (or sim) and record it",
        description="Excitation experiment through muscle/pressure_setpoint and joint_states, "
        "recorded to the bag directory DIR/run. Stop the tracker first.",
    )
    run.add_argument(
        "-o", "--output", required=True, metavar="DIR", help="new (or empty) directory for the run"
    )
    run.add_argument(
        "--duration",
        type=_positive,
        default=DEFAULT_DURATION,
        metavar="S",
        help=f"length of the schedule, s (default {DEFAULT_DURATION:g}, at least 30)",
    )
    run.add_argument(
        "--max-pressure",
        type=_positive,
        default=6.0e5,
        metavar="PA",
        help="highest setpoint, Pa (default 6e5 = 6 bar, the muscle's rating)",
    )
    run.add_argument(
        "--rate",
        type=_positive,
        default=DEFAULT_RATE,
        metavar="HZ",
        help=f"setpoint rate, Hz (default {DEFAULT_RATE:g})",
    )
    run.add_argument(
        "--payload",
        type=_non_negative,
        default=0.0,
        metavar="KG",
        help="the known mass at the forearm tip during the run, kg (noted for the fit; default 0)",
    )
    run.add_argument(
        "--watchdog",
        type=_positive,
        default=DEFAULT_WATCHDOG,
        metavar="S",
        help="abort (0 Pa) after this long without joint_states, s "
        f"(default {DEFAULT_WATCHDOG:g})",
    )
    run.add_argument(
        "--start-timeout",
        type=_positive,
        default=START_TIMEOUT,
        metavar="S",
        help=f"wait this long for joint_states and the recorder, s (default {START_TIMEOUT:g})",
    )
    run.set_defaults(handler=run_experiment)
    fit_p = verbs.add_parser(
        "fit",
        help="fit a parameter set to recorded runs",
        description="Fit the model to one or more runs (directories from `pam identify run`, "
        "or bag directories or .mcap files with muscle/pressure_setpoint and joint_states).",
    )
    fit_p.add_argument(
        "recordings", nargs="+", metavar="DIR",
        help="run directories, bag directories or .mcap files"
    )
    fit_p.add_argument(
        "-o", "--output", required=True, metavar="FILE.yaml", help="the parameter set to write"
    )
    fit_p.add_argument("--plot", metavar="DIR", help="write measured-vs-fitted figures into DIR")
    fit_p.add_argument(
        "--base",
        default="rig_default",
        metavar="SET",
        help="starting set, and the one the driver converted the recording with "
        "(default rig_default)",
    )
    fit_p.add_argument(
        "--payload",
        type=_non_negative,
        default=None,
        metavar="KG",
        help="tip payload of every run, kg (default: as each run's experiment.yaml says, else 0)",
    )
    fit_p.add_argument("--name", default="", help="name of the set (default: the file's stem)")
    fit_p.add_argument(
        "--allow-truncated",
        action="store_true",
        help="fit what a recording cut short (no footer) holds",
    )
    fit_p.add_argument(
        "--force", action="store_true", help="replace FILE.yaml and FILE.report.yaml"
    )
    fit_p.set_defaults(handler=fit_command)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    ros_args = []
    if "--ros-args" in argv:  # e.g. -r __ns:=/left for a second rig
        cut = argv.index("--ros-args")
        argv, ros_args = argv[:cut], argv[cut:]
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: 0 for --help, 2 for usage errors
        return int(exc.code or 0)
    args.ros_args = ros_args
    args.argv = argv[1:]
    try:
        return int(args.handler(args) or 0)
    except IdentifyError as exc:
        print(f"pam identify {args.verb}: error: {exc}", file=sys.stderr, flush=True)
        return 1
    except (KeyboardInterrupt, Interrupted):
        return 130


if __name__ == "__main__":
    sys.exit(main())
