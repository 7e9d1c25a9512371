"""
Reading a recorded run back for ``pam identify fit``: ``load_recording``.

A directory of ``pam identify run`` (its experiment.yaml names the topics, the payload,
the held-out part and the bag), a bag directory or one .mcap file becomes a
``pam_model.identification.Recording`` on the samples' clock. JointState, FluidPressure
and Float64 are decoded from their CDR bytes directly (``_Cdr``), rclpy's deserialiser
taking any layout that reader refuses.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from sensor_msgs.msg import FluidPressure, JointState

from pam_bag.metadata import resolve_bag
from pam_bag.reading import BagError, BagStream
from pam_bringup.identify_layout import (
    BAG_NAME,
    CURRENT_TOPIC,
    EXPERIMENT_FILE,
    JOINT_STATES_TOPIC,
    MUSCLE_JOINT,
    SETPOINT_TOPIC,
    IdentifyError,
)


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
    from rclpy.serialization import deserialize_message  # rclpy: as in _slow_joint_state

    return deserialize_message(data, FluidPressure).fluid_pressure


def _slow_joint_state(data: bytes) -> tuple:
    """(stamp ns, muscle position or None) through rclpy (a layout ``_joint_state`` refuses)."""
    # rclpy: 0.03-0.1 s to import, which `pam identify --help` (this module loads for it)
    # and a recording of the usual layout skip
    from rclpy.serialization import deserialize_message

    msg = deserialize_message(data, JointState)
    names = list(msg.name)
    stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    return stamp, (
        float(msg.position[names.index(MUSCLE_JOINT)]) if MUSCLE_JOINT in names else None
    )


def _as_recording(messages: _Messages, experiment: dict, path: Path, payload):
    """Return (Recording, extra topics) on the samples' clock (``load_recording``)."""
    # pam_model.identification: 0.55 s CPU to import (scipy), which `pam identify --help`
    # (this module loads for it) skips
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
