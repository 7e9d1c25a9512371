"""
`pam topic list | echo | hz | pub`: the `ros2 topic` verbs, for machines without ros2cli.

- ``pam topic list [-t] [-c] [--include-hidden-topics] [--spin-time S]``: topic names
  (and ``[types]``), sorted; ``-c`` prints only how many there are. Hidden topics
  (a name part starting with ``_``) are left out unless asked for, as in ros2.
- ``pam topic echo TOPIC [TYPE] [--once] [--timeout S] [--field F] [--csv]``: YAML
  documents ending in ``---`` (``--csv``: one line of comma-separated values per
  message); the type comes from the graph (waits for the topic to appear) unless
  given. Arrays, bytes and strings are cut after 128 elements (``-l N``;
  ``--full-length`` prints all), as ros2 does. ``--field pose.position`` prints
  one field. The QoS matches what the publishers offer unless
  ``--qos-profile`` (a preset), ``--qos-reliability``, ``--qos-durability``,
  ``--qos-depth`` or ``--qos-history`` say otherwise. ``--timeout``: give up
  when no message has come within S seconds.
- ``pam topic hz TOPIC [--window N] [--duration S]``: receive rate once a second,
  ``average rate / min / max / std dev / window`` as `ros2 topic hz` prints them;
  ``--duration`` ends the measurement (also while the topic has not appeared).
- ``pam topic pub TOPIC TYPE [VALUES] [--once | --times N] [--rate HZ]
  [--max-wait-time-secs S]``: publish a message filled from VALUES (YAML, or a
  Python-dict-like ``{field: value}``), as `ros2 topic pub`; ``--once`` and
  ``--times`` first wait for a subscriber (at most ``--max-wait-time-secs``).

Exit codes: 0 done (or stopped by SIGINT/SIGTERM), 1 topic or type problem, no
messages in the given time, no subscriber (one line on stderr), 2 usage error.
"""
from __future__ import annotations

import argparse
import array
import copy
import math
import signal
import sys
import time
from collections import deque
from dataclasses import dataclass

import numpy
import yaml
from rclpy.duration import Duration
from rclpy.qos import (QoSDurabilityPolicy, QoSHistoryPolicy, QoSPresetProfiles,
                       QoSReliabilityPolicy)
from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden

from pam_bringup.graph import GraphNode
from pam_bringup.message_fields import FieldError, fill_message, parse_values
from pam_ros.introspection import message_class
from pam_ros.yaml_format import is_message, message_to_dict, message_to_yaml

DEFAULT_HZ_WINDOW = 10000  # as ros2 topic hz
DEFAULT_PUB_WAIT = 10.0    # s a --once/--times publisher waits for a subscriber
DELIVERY_WAIT = 5.0        # s for a reliable message to be acknowledged before exit
DISCOVERY_NOTICE = 2.0     # s of looking for a topic before saying that it is not there yet
DEFAULT_TRUNCATE_LENGTH = 128  # as ros2 topic echo


class TopicError(RuntimeError):
    """The topic cannot be echoed, measured or published; the message says why."""


# ---------------------------------------------------------------- pure parts

@dataclass(frozen=True)
class RateStats:
    """Receive-rate statistics over a window of arrival times (what `ros2 topic hz` prints)."""

    rate: float       # 1 / mean period, Hz
    min_period: float  # s
    max_period: float  # s
    std_dev: float     # population std dev of the periods, s
    window: int        # arrival times in the window (periods + 1)

    def format(self) -> str:
        """Return the two lines `ros2 topic hz` prints."""
        return (f"average rate: {self.rate:.3f}\n"
                f"\tmin: {self.min_period:.3f}s max: {self.max_period:.3f}s "
                f"std dev: {self.std_dev:.5f}s window: {self.window}")


def rate_stats(arrival_times) -> RateStats | None:
    """Return the statistics of the periods between arrival times (s); None below two."""
    times = list(arrival_times)
    if len(times) < 2:
        return None
    periods = [b - a for a, b in zip(times, times[1:])]
    mean = sum(periods) / len(periods)
    if mean <= 0.0:
        return None
    std_dev = math.sqrt(sum((p - mean) ** 2 for p in periods) / len(periods))
    return RateStats(1.0 / mean, min(periods), max(periods), std_dev, len(times))


class RateWindow:
    """The last ``size`` arrival times of a topic."""

    def __init__(self, size: int = DEFAULT_HZ_WINDOW):
        if size < 2:
            raise ValueError(f"window must hold at least 2 messages, got {size}")
        self._times: deque[float] = deque(maxlen=size)
        self.received = 0

    def add(self, arrival_time: float) -> None:
        self._times.append(arrival_time)
        self.received += 1

    def __len__(self) -> int:
        return len(self._times)

    def stats(self) -> RateStats | None:
        return rate_stats(self._times)


def single_type(topic: str, names_and_types) -> str | None:
    """
    Return the one type of ``topic`` in a ``get_topic_names_and_types()`` listing.

    None if the topic is absent; TopicError when publishers disagree on the type
    (echo could decode only one).
    """
    for name, types in names_and_types:
        if name == topic:
            if len(types) > 1:
                raise TopicError(f"topic {topic} has several types ({', '.join(types)}); "
                                 "name the one to use after the topic")
            return types[0] if types else None
    return None


def format_topic_list(names_and_types, show_types: bool, include_hidden: bool = False,
                      count: bool = False) -> list[str]:
    """
    Return the lines of `ros2 topic list`, sorted.

    Parameters
    ----------
    names_and_types
        ``get_topic_names_and_types()``'s listing.
    show_types : bool
        ``-t``: ``/name [pkg/msg/Type]``.
    include_hidden : bool
        Keep topics with a name part starting with ``_`` (left out by default, as in ros2).
    count : bool
        ``-c``: one line, the number of topics.

    """
    shown = [(name, types) for name, types in sorted(names_and_types)
             if include_hidden or not topic_or_service_is_hidden(name)]
    if count:
        return [str(len(shown))]
    return [f"{name} [{', '.join(types)}]" if show_types else name for name, types in shown]


def field_path(text: str | None) -> list[str] | None:
    """Return ``--field``'s parts (``pose.position`` -> ``['pose', 'position']``)."""
    if text is None:
        return None
    parts = [part for part in text.split(".") if part]
    if not parts:
        raise TopicError(f"invalid --field {text!r}: name a field, e.g. header.stamp")
    return parts


def select_field(msg, path: list[str] | None):
    """Return the field of ``msg`` that ``path`` names (``msg`` itself for None)."""
    value = msg
    for depth, part in enumerate(path or []):
        if not hasattr(value, "get_fields_and_field_types") or \
                part not in value.get_fields_and_field_types():
            where = ".".join(path[:depth]) or type(msg).__name__
            fields = (", ".join(value.get_fields_and_field_types())
                      if hasattr(value, "get_fields_and_field_types") else "none")
            raise TopicError(f"invalid --field {'.'.join(path)}: {where} has no field "
                             f"{part!r} (fields: {fields})")
        value = getattr(value, part)
    return value


def _csv_values(value, truncate_length, no_arr: bool, no_str: bool) -> list[str]:
    if is_message(value):
        out = []
        for name in value.get_fields_and_field_types():
            out += _csv_values(getattr(value, name), truncate_length, no_arr, no_str)
        return out
    if isinstance(value, (list, tuple, array.array, numpy.ndarray)):
        if no_arr:
            return []
        items = list(value)[:truncate_length] if truncate_length is not None else list(value)
        out = []
        for item in items:
            out += _csv_values(item, truncate_length, no_arr, no_str)
        return out
    if isinstance(value, (bytes, bytearray)):
        value = "".join(chr(c) for c in value)
    if isinstance(value, str):
        if no_str:
            return [f"<string length: <{len(value)}>>"]
        return [value[:truncate_length] if truncate_length is not None else value]
    if isinstance(value, numpy.generic):
        value = value.item()
    return [str(value)]


def message_to_csv(msg, truncate_length: int | None = DEFAULT_TRUNCATE_LENGTH,
                   no_arr: bool = False, no_str: bool = False) -> str:
    """
    Return a message (or one field's value) as `ros2 topic echo --csv` prints it.

    Every leaf value in field order, nested messages and arrays flattened,
    separated by commas; arrays are cut after ``truncate_length`` elements,
    ``no_arr`` leaves them out.
    """
    return ",".join(_csv_values(msg, truncate_length, no_arr, no_str))


def format_echo(value, args) -> str:
    """Return what `pam topic echo` prints for one message (or ``--field``) ``value``."""
    truncate = None if args.full_length else args.truncate_length
    if args.csv:
        return message_to_csv(value, truncate, args.no_arr, args.no_str) + "\n"
    if is_message(value):
        return message_to_yaml(value, truncate, args.no_arr, args.no_str) + "---\n"
    if isinstance(value, (bytes, bytearray, str)) or not hasattr(value, "__len__"):
        if hasattr(value, "item"):  # a numpy scalar of a fixed-size array
            value = value.item()
        return f"{value}\n---\n"  # a number or a string: its value, as ros2 prints it
    items = list(value)
    cut = truncate is not None and len(items) > truncate
    items = [message_to_dict(item, truncate, args.no_arr, args.no_str) if is_message(item)
             else item.item() if hasattr(item, "item") else item
             for item in (items[:truncate] if cut else items)]
    return yaml.safe_dump(items + (["..."] if cut else []), default_flow_style=False,
                          sort_keys=False) + "---\n"


# ---------------------------------------------------------------- ROS parts

def _message_class_or_error(type_name: str):
    try:
        return message_class(type_name)
    except LookupError as exc:
        raise TopicError(f"unknown message type {type_name}: {exc}") from None


def _topic_type(graph: GraphNode, topic: str, type_name: str | None,
                timeout: float | None) -> str | None:
    """Return the type to use: the given one, or the graph's (None if it did not appear)."""
    if type_name:
        return type_name
    first = DISCOVERY_NOTICE if timeout is None else min(DISCOVERY_NOTICE, timeout)
    types = graph.wait_for_topic(topic, first)
    if not types and (timeout is None or timeout > first):
        # not there after discovery: say so, rather than look hung
        until = "" if timeout is None else f" (at most {timeout:g} s)"
        print(f"waiting for {topic} to appear{until}; Ctrl-C stops", file=sys.stderr, flush=True)
        types = graph.wait_for_topic(topic, None if timeout is None else timeout - first)
    return single_type(topic, [(topic, types)]) if types else None


def list_topics(args) -> int:
    with GraphNode("topic_list") as graph:
        graph.spin_for(args.spin_time)  # discovery needs a moment, as for ros2 --no-daemon
        for line in format_topic_list(graph.node.get_topic_names_and_types(), args.show_types,
                                      args.include_hidden_topics, args.count_topics):
            print(line, flush=True)
    return 0


def echo_qos(graph: GraphNode, topic: str, args):
    """Return the QoS echo subscribes with: the publishers', then what the --qos-* flags say."""
    if args.qos_profile is not None:  # a preset instead of what the publishers offer
        qos = copy.copy(QoSPresetProfiles.get_from_short_key(args.qos_profile))
    else:
        qos = graph.qos_for(topic)
    if args.qos_reliability is not None:
        qos.reliability = QoSReliabilityPolicy.get_from_short_key(args.qos_reliability)
    if args.qos_durability is not None:
        qos.durability = QoSDurabilityPolicy.get_from_short_key(args.qos_durability)
    if args.qos_history is not None:
        qos.history = QoSHistoryPolicy.get_from_short_key(args.qos_history)
    if args.qos_depth is not None:
        qos.depth = args.qos_depth
    return qos


def echo_topic(args) -> int:
    path = field_path(args.field)
    with GraphNode("topic_echo") as graph:
        topic = graph.resolve(args.topic)
        start = time.monotonic()
        type_name = _topic_type(graph, topic, args.message_type, args.timeout)
        if type_name is None:
            raise TopicError(f"no messages on {topic} within {args.timeout:g} s "
                             "(the topic did not appear)")
        msg_class = _message_class_or_error(type_name)
        received = []

        def on_message(msg):
            if args.once and received:
                return
            received.append(True)
            sys.stdout.write(format_echo(select_field(msg, path), args))
            sys.stdout.flush()

        graph.node.create_subscription(msg_class, topic, on_message, echo_qos(graph, topic, args))
        deadline = None if args.timeout is None else start + args.timeout
        while not (args.once and received):
            graph.stop_requested()
            if not received and deadline is not None and time.monotonic() >= deadline:
                raise TopicError(f"no messages on {topic} within {args.timeout:g} s")
            graph.spin_for(0.1)
    return 0


def hz_topic(args) -> int:
    with GraphNode("topic_hz") as graph:
        topic = graph.resolve(args.topic)
        start = time.monotonic()
        end = None if args.duration is None else start + args.duration
        waits = [t for t in (args.timeout, args.duration) if t is not None]
        type_name = _topic_type(graph, topic, args.message_type, min(waits) if waits else None)
        if type_name is None:
            waited = min(waits)
            raise TopicError(f"no messages on {topic} in {waited:g} s (the topic did not appear)")
        # raw=True: only arrival times matter, so skip deserialising (as ros2 topic hz does).
        msg_class = _message_class_or_error(type_name)
        window = RateWindow(args.window)
        graph.node.create_subscription(msg_class, topic,
                                       lambda _raw: window.add(time.monotonic()),
                                       graph.qos_for(topic), raw=True)
        next_report = time.monotonic() + 1.0  # ros2 topic hz reports once a second
        last = None
        while True:
            graph.stop_requested()
            now = time.monotonic()
            if end is not None and now >= end:
                break
            graph.spin_for((next_report if end is None else min(next_report, end)) - now)
            if time.monotonic() >= next_report:
                next_report += 1.0
                last = window.stats()
                print(last.format() if last else "no new messages", flush=True)
        if args.duration is not None:
            final = window.stats()
            if final is None:
                what = "no messages" if window.received == 0 else "only one message"
                raise TopicError(f"{what} on {topic} in {args.duration:g} s")
            if final != last:
                print(final.format(), flush=True)
    return 0


def pub_topic(args) -> int:
    msg_class = _message_class_or_error(args.message_type)
    msg = msg_class()
    try:
        restamp = fill_message(msg, parse_values(args.values))
    except FieldError as exc:
        raise TopicError(f"cannot fill {args.message_type}: {exc}") from None
    count = 1 if args.once else args.times   # None: until stopped
    with GraphNode("topic_pub") as graph:
        topic = graph.resolve(args.topic)
        publisher = graph.node.create_publisher(msg_class, topic, 10)
        wait = args.wait_matching_subscriptions
        if wait is None:
            wait = 1 if count is not None else 0
        _wait_for_subscribers(graph, publisher, topic, _full_type(args.message_type), wait,
                              args.max_wait_time_secs)
        print("publisher: beginning loop", flush=True)
        period = 1.0 / args.rate
        sent = 0
        next_time = time.monotonic()
        while count is None or sent < count:
            graph.stop_requested()
            restamp(graph.node.get_clock().now().to_msg())
            publisher.publish(msg)
            sent += 1
            if args.print and sent % args.print == 0:
                print(f"publishing #{sent}: {msg!r}\n", flush=True)
            if count is not None and sent >= count:
                break
            next_time += period
            graph.spin_for(max(0.0, next_time - time.monotonic()))
        # Reliable QoS: wait for the subscribers to have it before the publisher goes away.
        if not publisher.wait_for_all_acked(
                _duration(min(DELIVERY_WAIT, args.max_wait_time_secs))):
            raise TopicError(f"{sent} message(s) published on {topic}, not acknowledged by "
                             f"every subscriber within {DELIVERY_WAIT:g} s")
    return 0


def _full_type(type_name: str) -> str:
    parts = type_name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else type_name


def _duration(seconds: float):
    return Duration(nanoseconds=int(seconds * 1e9))


def _check_type(graph: GraphNode, topic: str, type_name: str) -> None:
    others = [t for t in graph.topic_types(topic) if t != type_name]
    if others:
        raise TopicError(f"topic {topic} has type {', '.join(others)}, not {type_name}")


def _wait_for_subscribers(graph: GraphNode, publisher, topic: str, type_name: str, wanted: int,
                          timeout: float) -> None:
    """Wait for ``wanted`` matched subscribers; TopicError on a type clash or after ``timeout``."""
    deadline = time.monotonic() + timeout
    while publisher.get_subscription_count() < wanted:
        graph.stop_requested()
        _check_type(graph, topic, type_name)
        if time.monotonic() >= deadline:
            found = publisher.get_subscription_count()
            raise TopicError(f"no subscriber on {topic} within {timeout:g} s "
                             f"({found} of {wanted} matched); nothing published")
        graph.spin_for(0.05)
    _check_type(graph, topic, type_name)


# ---------------------------------------------------------------- command line

def _non_negative(text: str) -> float:
    value = float(text)
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def _positive(text: str) -> float:
    value = float(text)
    if not (value > 0.0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _at_least(low: int):
    def parse(text: str) -> int:
        value = int(text)
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {text}")
        return value
    return parse


def _add_qos_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ros2's --qos-* overrides of the QoS a subscription takes from the publishers."""
    parser.add_argument("--qos-profile", choices=QoSPresetProfiles.short_keys(), default=None,
                        help="a preset to subscribe with (default: depth 10, reliability and "
                             "durability as the publishers offer)")
    parser.add_argument("--qos-depth", type=_at_least(1), default=None, metavar="N",
                        help="queue depth to subscribe with (default 10)")
    parser.add_argument("--qos-history", choices=QoSHistoryPolicy.short_keys(), default=None,
                        help="history to subscribe with (default keep_last)")
    parser.add_argument("--qos-reliability", choices=QoSReliabilityPolicy.short_keys(),
                        default=None, help="reliability to subscribe with (default: "
                                           "best_effort if a publisher offers only that, "
                                           "else reliable)")
    parser.add_argument("--qos-durability", choices=QoSDurabilityPolicy.short_keys(),
                        default=None, help="durability to subscribe with (default: "
                                           "transient_local if every publisher offers it, "
                                           "else volatile)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pam topic",
                                     description=__doc__.strip().splitlines()[0])
    verbs = parser.add_subparsers(dest="verb", metavar="{list,echo,hz,pub}")
    verbs.required = True

    p_list = verbs.add_parser("list", help="names (and types) of the topics in the graph")
    p_list.add_argument("-t", "--show-types", action="store_true", help="show each topic's type")
    p_list.add_argument("--spin-time", type=_non_negative, default=2.0,
                        help="seconds to wait for DDS discovery (default 2; there is no daemon)")
    p_list.add_argument("-c", "--count-topics", action="store_true",
                        help="print only the number of topics")
    p_list.add_argument("--include-hidden-topics", action="store_true",
                        help="also list hidden topics (a name part starting with _)")
    p_list.set_defaults(run=list_topics)

    p_echo = verbs.add_parser("echo", help="print messages as YAML documents")
    p_echo.add_argument("topic")
    p_echo.add_argument("message_type", nargs="?", help="pkg/msg/Type (default: from the graph)")
    p_echo.add_argument("--once", action="store_true", help="print one message and exit")
    p_echo.add_argument("--timeout", type=_positive, default=None,
                        help="give up (exit 1) if no message comes within this many seconds")
    p_echo.add_argument("--csv", action="store_true",
                        help="print each message as one line of comma-separated values")
    p_echo.add_argument("--field", default=None, metavar="FIELD",
                        help="print one field; '.' selects sub-fields, e.g. header.stamp")
    p_echo.add_argument("--full-length", "-f", action="store_true",
                        help="print arrays, bytes and strings whole (default: cut at "
                             "--truncate-length)")
    p_echo.add_argument("--truncate-length", "-l", type=_at_least(0),
                        default=DEFAULT_TRUNCATE_LENGTH, metavar="N",
                        help="cut arrays, bytes and strings after N elements "
                             f"(default {DEFAULT_TRUNCATE_LENGTH})")
    p_echo.add_argument("--no-arr", action="store_true",
                        help="print arrays as their type and length")
    p_echo.add_argument("--no-str", action="store_true", help="print strings as their length")
    _add_qos_arguments(p_echo)
    p_echo.set_defaults(run=echo_topic)

    p_hz = verbs.add_parser("hz", help="receive rate of a topic")
    p_hz.add_argument("topic")
    p_hz.add_argument("message_type", nargs="?", help="pkg/msg/Type (default: from the graph)")
    p_hz.add_argument("--window", "-w", type=_at_least(2), default=DEFAULT_HZ_WINDOW,
                      help=f"messages in the rate window (default {DEFAULT_HZ_WINDOW})")
    p_hz.add_argument("--duration", type=_positive, default=None,
                      help="measure this many seconds, print the final statistics and exit "
                           "(exit 1 with fewer than two messages)")
    p_hz.add_argument("--timeout", type=_positive, default=None,
                      help="give up (exit 1) if the topic does not appear within this many s")
    p_hz.set_defaults(run=hz_topic)

    p_pub = verbs.add_parser("pub", help="publish a message (like ros2 topic pub)")
    p_pub.add_argument("topic")
    p_pub.add_argument("message_type", help="pkg/msg/Type, e.g. sensor_msgs/msg/FluidPressure")
    p_pub.add_argument("values", nargs="?", default="{}",
                       help="field values as YAML, e.g. \"{fluid_pressure: 2.0e5}\" "
                            "(default: the message's defaults)")
    how = p_pub.add_mutually_exclusive_group()
    how.add_argument("-1", "--once", action="store_true",
                     help="publish one message and exit")
    how.add_argument("-t", "--times", type=_at_least(1), default=None, metavar="N",
                     help="publish N messages at --rate and exit")
    p_pub.add_argument("-r", "--rate", type=_positive, default=1.0, metavar="HZ",
                       help="messages per second (default 1)")
    p_pub.add_argument("-w", "--wait-matching-subscriptions", type=_at_least(0), default=None,
                       metavar="N", help="wait for N subscribers before publishing (default 1 "
                                         "with --once/--times, else 0)")
    p_pub.add_argument("--max-wait-time-secs", type=_positive, default=DEFAULT_PUB_WAIT,
                       metavar="S",
                       help="give up (exit 1, nothing published) when the subscribers are not "
                            f"there within S s (default {DEFAULT_PUB_WAIT:g})")
    # the spelling before ros2's, kept for scripts that use it
    p_pub.add_argument("--max-wait-time", type=_positive, dest="max_wait_time_secs",
                       help=argparse.SUPPRESS)
    p_pub.add_argument("-p", "--print", type=_at_least(0), default=1, metavar="N",
                       help="print every Nth message published (0: none; default 1)")
    p_pub.set_defaults(run=pub_topic)
    return parser


def _stop_on_signal(_signum, _frame):
    raise KeyboardInterrupt


def main(argv: list[str]) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: 0 for --help, 2 for usage errors
        return int(exc.code or 0)
    # SIGINT and SIGTERM both end the verb cleanly (exit 0), even when the
    # shell started us with SIGINT ignored (a background job).
    signal.signal(signal.SIGINT, _stop_on_signal)
    signal.signal(signal.SIGTERM, _stop_on_signal)
    try:
        return args.run(args)
    except TopicError as exc:
        print(f"pam topic {args.verb}: {exc}", file=sys.stderr, flush=True)
        return 1
    except KeyboardInterrupt:
        return 0
