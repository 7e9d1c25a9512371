"""`pam topic list | echo | hz`: the `ros2 topic` verbs, for machines without ros2cli.

- ``pam topic list [-t] [--spin-time S]``: topic names (and ``[types]``), sorted.
- ``pam topic echo TOPIC [TYPE] [--once] [--timeout S]``: YAML documents ending in
  ``---``; the type comes from the graph (waits for the topic to appear) unless given.
- ``pam topic hz TOPIC [--window N] [--duration S]``: receive rate once a second,
  ``average rate / min / max / std dev / window`` as `ros2 topic hz` prints them.

Exit codes: 0 done (or stopped by SIGINT/SIGTERM), 1 topic or type problem
(clear one-line message on stderr), 2 usage error.
"""
from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import time
from collections import deque
from dataclasses import dataclass

DEFAULT_HZ_WINDOW = 10000  # as ros2 topic hz


class TopicError(RuntimeError):
    """The topic cannot be echoed or measured; the message says why."""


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
        return (f"average rate: {self.rate:.3f}\n"
                f"\tmin: {self.min_period:.3f}s max: {self.max_period:.3f}s "
                f"std dev: {self.std_dev:.5f}s window: {self.window}")


def rate_stats(arrival_times) -> RateStats | None:
    """Statistics of the periods between consecutive arrival times (s); None below two arrivals."""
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

    def add(self, arrival_time: float) -> None:
        self._times.append(arrival_time)

    def __len__(self) -> int:
        return len(self._times)

    def stats(self) -> RateStats | None:
        return rate_stats(self._times)


def single_type(topic: str, names_and_types) -> str | None:
    """The one type of ``topic`` in a ``get_topic_names_and_types()`` listing; None if absent.

    Raises TopicError when publishers disagree on the type (echo could decode only one).
    """
    for name, types in names_and_types:
        if name == topic:
            if len(types) > 1:
                raise TopicError(f"topic {topic} has several types ({', '.join(types)}); "
                                 "name the one to use after the topic")
            return types[0] if types else None
    return None


def format_topic_list(names_and_types, show_types: bool) -> list[str]:
    """Lines of `ros2 topic list` (``-t``: ``/name [pkg/msg/Type]``), sorted by name."""
    return [f"{name} [{', '.join(types)}]" if show_types else name
            for name, types in sorted(names_and_types)]


# ---------------------------------------------------------------- ROS parts

class _GraphNode:
    """A hidden rclpy node on its own context, for the length of one verb."""

    def __init__(self, verb: str):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        # Leading underscore: hidden, as ros2cli's own nodes are.
        self.node = Node(f"_pam_topic_{verb}_{os.getpid()}", context=self.context,
                         start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def ok(self) -> bool:
        return self.context.ok()

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while self.ok() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, deadline - time.monotonic())))

    def close(self) -> None:
        try:
            self.executor.remove_node(self.node)
            self.node.destroy_node()
        finally:
            self.context.try_shutdown()

    def resolve(self, topic: str) -> str:
        return self.node.resolve_topic_name(topic)

    def wait_for_type(self, topic: str, timeout: float | None) -> str | None:
        """Spin until ``topic`` appears in the graph; its type, or None on timeout/shutdown."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.ok():
            found = single_type(topic, self.node.get_topic_names_and_types())
            if found:
                return found
            if deadline is not None and time.monotonic() >= deadline:
                return None
            self.spin_for(0.1)
        return None

    def qos_for(self, topic: str):
        """Default QoS, relaxed to what every publisher offers (as ros2 topic echo does)."""
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        qos = QoSProfile(depth=10)
        offered = [info.qos_profile for info in self.node.get_publishers_info_by_topic(topic)]
        if offered and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered):
            qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
        if any(q.reliability == ReliabilityPolicy.BEST_EFFORT for q in offered):
            qos.reliability = ReliabilityPolicy.BEST_EFFORT
        return qos


def _message_class_or_error(type_name: str):
    from pam_ros.introspection import message_class

    try:
        return message_class(type_name)
    except LookupError as exc:
        raise TopicError(f"unknown message type {type_name}: {exc}") from None


def _topic_type(graph: _GraphNode, topic: str, type_name: str | None, timeout: float | None) -> str:
    if type_name:
        return type_name
    found = graph.wait_for_type(topic, timeout)
    if found is None:
        if not graph.ok():
            raise KeyboardInterrupt
        raise TopicError(f"topic {topic} did not appear within {timeout:g} s")
    return found


def list_topics(args) -> int:
    graph = _GraphNode("list")
    try:
        graph.spin_for(args.spin_time)  # discovery needs a moment, as for ros2 --no-daemon
        for line in format_topic_list(graph.node.get_topic_names_and_types(), args.show_types):
            print(line, flush=True)
    finally:
        graph.close()
    return 0


def echo_topic(args) -> int:
    from pam_ros.yaml_format import message_to_yaml

    graph = _GraphNode("echo")
    try:
        topic = graph.resolve(args.topic)
        msg_class = _message_class_or_error(_topic_type(graph, topic, args.message_type, args.timeout))
        received = []

        def on_message(msg):
            if args.once and received:
                return
            received.append(True)
            sys.stdout.write(message_to_yaml(msg, args.truncate_length, args.no_arr, args.no_str) + "---\n")
            sys.stdout.flush()

        graph.node.create_subscription(msg_class, topic, on_message, graph.qos_for(topic))
        deadline = None if args.timeout is None else time.monotonic() + args.timeout
        while graph.ok() and not (args.once and received):
            if args.once and deadline is not None and time.monotonic() >= deadline:
                raise TopicError(f"no message on {topic} within {args.timeout:g} s")
            graph.spin_for(0.1)
    finally:
        graph.close()
    return 0


def hz_topic(args) -> int:
    graph = _GraphNode("hz")
    try:
        topic = graph.resolve(args.topic)
        # raw=True: only arrival times matter, so skip deserialising (as ros2 topic hz does).
        msg_class = _message_class_or_error(_topic_type(graph, topic, args.message_type, args.timeout))
        window = RateWindow(args.window)
        graph.node.create_subscription(msg_class, topic, lambda _raw: window.add(time.monotonic()),
                                       graph.qos_for(topic), raw=True)
        start = time.monotonic()
        end = None if args.duration is None else start + args.duration
        next_report = start + 1.0  # ros2 topic hz reports once a second
        last = None
        while graph.ok():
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
                raise TopicError(f"fewer than two messages on {topic} in {args.duration:g} s")
            if final != last:
                print(final.format(), flush=True)
    finally:
        graph.close()
    return 0


# ---------------------------------------------------------------- command line

def _non_negative(text: str) -> float:
    value = float(text)
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _window(text: str) -> int:
    value = int(text)
    if value < 2:
        raise argparse.ArgumentTypeError(f"must be >= 2, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pam topic", description=__doc__.splitlines()[0])
    verbs = parser.add_subparsers(dest="verb", metavar="{list,echo,hz}")
    verbs.required = True

    p_list = verbs.add_parser("list", help="names (and types) of the topics in the graph")
    p_list.add_argument("-t", "--show-types", action="store_true", help="show each topic's type")
    p_list.add_argument("--spin-time", type=_non_negative, default=2.0,
                        help="seconds to wait for DDS discovery (default 2; there is no daemon)")
    p_list.set_defaults(run=list_topics)

    p_echo = verbs.add_parser("echo", help="print messages as YAML documents")
    p_echo.add_argument("topic")
    p_echo.add_argument("message_type", nargs="?", help="pkg/msg/Type (default: from the graph)")
    p_echo.add_argument("--once", action="store_true", help="print one message and exit")
    p_echo.add_argument("--timeout", type=_positive, default=None,
                        help="give up (exit 1) if the topic, or with --once a message, "
                             "does not come within this many seconds")
    p_echo.add_argument("--truncate-length", "-l", type=int, default=None,
                        help="cut strings and arrays longer than this")
    p_echo.add_argument("--no-arr", action="store_true", help="print arrays as their type and length")
    p_echo.add_argument("--no-str", action="store_true", help="print strings as their length")
    p_echo.set_defaults(run=echo_topic)

    p_hz = verbs.add_parser("hz", help="receive rate of a topic")
    p_hz.add_argument("topic")
    p_hz.add_argument("message_type", nargs="?", help="pkg/msg/Type (default: from the graph)")
    p_hz.add_argument("--window", "-w", type=_window, default=DEFAULT_HZ_WINDOW,
                      help=f"messages in the rate window (default {DEFAULT_HZ_WINDOW})")
    p_hz.add_argument("--duration", type=_positive, default=None,
                      help="measure this many seconds, print the final statistics and exit")
    p_hz.add_argument("--timeout", type=_positive, default=None,
                      help="give up (exit 1) if the topic does not appear within this many seconds")
    p_hz.set_defaults(run=hz_topic)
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
    except BrokenPipeError:  # `pam topic echo ... | head`: the reader left, nothing to report
        sys.stdout = open(os.devnull, "w")
        return 0
