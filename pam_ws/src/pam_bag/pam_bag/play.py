"""
`pam bag play BAG` and the `player` executable: publish a recording with its timing.

BAG is an .mcap file or a rosbag2 bag directory, whose data files play one after
the other in the order metadata.yaml lists them (the order they were written), on
one time line: ``--start-offset``, ``--topics`` and ``--loop`` apply to the whole bag.
Messages are published as the raw CDR bytes stored in the file (rclpy's
``Publisher.publish`` accepts ``bytes``), in file order, each at
``(log_time - start) / rate`` after playback starts. A message whose log_time
is earlier than the previous one's (files from other writers need not be
sorted) goes out at once. A reader thread (``ReadAhead``) decodes the files ahead
of the schedule; behind it, the late messages follow at ``CATCH_UP`` times their
recorded pace rather than in one burst. How late each message went out against
the recorded schedule is measured (``Lateness``): a warning each second while
messages are more than 10 ms late, and p50/p99/max and that count at the end.
Before the first message the player waits, at most
``--match-timeout`` s (default 3.5), until every publisher has matched the subscribers the
graph shows for its topic, so nodes already listening get the first messages.

Files from other writers play too: a channel without ``offered_qos_profiles``
gets the default QoS, a type that is not installed is skipped with a warning,
and a file cut short (no summary) plays up to its last readable message.
"""
from __future__ import annotations

import argparse
import math
import os
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np
import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock

from pam_bag.metadata import resolve_bag
from pam_ros.qos import profiles_from_yaml, publisher_profile
from pam_bag.reading import BagError, BagStream, file_channels
from pam_ros.closed_pipe import console_main
from pam_ros.introspection import message_class
from pam_ros.messages import stamp_from_ns

READ_AHEAD = 20_000        # messages read ahead of the schedule, at most (~5 s of a demo bag)
# Read before the first message goes out: the first chunks' parsing (0.1 s per 1 MiB chunk,
# with the garbage collections it triggers) would otherwise delay the first seconds' messages.
PREFILL = 10_000
PREFILL_TIMEOUT = 2.0      # s
LATE = 0.010               # s after its recorded time: a message counted late
LATENESS_BIN = 1e-4        # s
LATENESS_RANGE = 10.0      # s the lateness histogram covers
WARNING_PERIOD = 1.0       # s between warnings of falling behind, at least
SWITCH_INTERVAL = 0.0005   # s: the reader thread's parsing must not hold a due message 5 ms
# Behind the schedule (a stall of this host), the late messages go out at this many times
# their recorded pace: all at once, a 500 Hz topic's stall of 30 ms is a burst of 15 that a
# keep-last-10 subscriber partly drops.
CATCH_UP = 2.0
PACE_SLACK = 0.002         # s a sleep may overshoot without counting as a stall
PUBLISHER_DEPTH = 100      # keep-last depth of volatile topics: a late burst stays in the history


@dataclass(frozen=True)
class PlayOptions:
    rate: float = 1.0
    loop: bool = False
    start_offset: float = 0.0   # s from the first message
    topics: tuple[str, ...] = ()
    clock_hz: float = 0.0       # 0: no /clock
    delay: float = 0.0          # s before playing
    # s, bound of the wait for subscribers to match: Fast DDS re-announces participants every
    # 3 s, so a listener whose first announcements crossed ours unseen is found within ~3 s.
    match_timeout: float = 3.5


def schedule_offset(log_time: int, start_time: int, rate: float) -> float:
    """Seconds after playback start at which a message of ``log_time`` is due."""
    return max(0.0, (log_time - start_time) / 1e9 / rate)


class Lateness:
    """
    How late messages went out against the recorded schedule: a histogram, exact max and count.

    Bounded memory for a ``--loop`` of any length: 0.1 ms bins up to ``LATENESS_RANGE``
    (beyond it, the last bin; the max stays exact).
    """

    def __init__(self):
        self.bins = np.zeros(int(LATENESS_RANGE / LATENESS_BIN) + 1, dtype=np.int64)
        self.count = 0
        self.late = 0           # more than LATE
        self.max = 0.0
        self.worst_log_time = 0
        self._marked_late = 0     # the late count at the last call of late_since_mark
        self._window_worst = 0.0  # the worst lateness since then, s

    def add(self, lateness: float, log_time: int) -> None:
        """Count one message published ``lateness`` s after it was due (negative: early)."""
        lateness = max(0.0, lateness)
        self.bins[min(len(self.bins) - 1, int(lateness / LATENESS_BIN))] += 1
        self.count += 1
        if lateness > LATE:
            self.late += 1
        if lateness > self._window_worst:
            self._window_worst = lateness
        if lateness > self.max:
            self.max, self.worst_log_time = lateness, log_time

    def percentile(self, q: float) -> float:
        """Return the ``q`` th percentile of the lateness, s (to the bin's upper edge)."""
        if self.count == 0:
            return 0.0
        index = int(np.searchsorted(np.cumsum(self.bins), math.ceil(q / 100.0 * self.count)))
        return min(self.max, (index + 1) * LATENESS_BIN)

    def late_since_mark(self) -> tuple[int, float]:
        """Return (messages more than LATE late, worst lateness s) since the last call."""
        late, worst = self.late - self._marked_late, self._window_worst
        self._marked_late, self._window_worst = self.late, 0.0
        return late, worst

    def summary(self) -> str:
        """Return the end-of-play line's lateness part."""
        if self.count == 0:
            return "no messages"
        return (f"lateness against the recorded schedule p50 {self.percentile(50) * 1e3:.2f} ms, "
                f"p99 {self.percentile(99) * 1e3:.2f} ms, max {self.max * 1e3:.2f} ms; "
                f"{self.late} message{'' if self.late == 1 else 's'} more than "
                f"{LATE * 1e3:g} ms late")


class ReadAhead:
    """
    Run a generator on a thread of its own, ``READ_AHEAD`` items ahead of the consumer.

    Reading MCAP is bursty (a chunk is decompressed and split into records at once, ~0.1 s
    for a 1 MiB chunk): read inline, it held the publishing for that long, then the late
    messages went out in a burst that default-QoS keep-last-10 subscribers could not take
    (issue 22: half of a 500 Hz topic lost). An error of the generator is raised to the
    consumer where it occurred.
    """

    _END = object()

    def __init__(self, generate, stop: threading.Event):
        self._queue: queue.Queue = queue.Queue(maxsize=READ_AHEAD)
        self._stop = stop
        self._closed = threading.Event()
        self._generate = generate
        self._thread = threading.Thread(target=self._run, name="bag reader", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            for item in self._generate():
                if not self._put(item):
                    return
            self._put(self._END)
        except BaseException as exc:  # handed to the consumer, raised there
            self._put(exc)

    def _put(self, item) -> bool:
        while not (self._closed.is_set() or self._stop.is_set()):
            try:
                self._queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def __iter__(self):
        while True:
            try:
                item = self._queue.get(timeout=0.1)
            except queue.Empty:
                if self._stop.is_set() or not self._thread.is_alive():
                    return
                continue
            if item is self._END:
                return
            if isinstance(item, BaseException):
                raise item
            yield item

    def wait_filled(self, count: int, timeout: float) -> None:
        """Wait until ``count`` items are read ahead, the reading ended, or ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while (self._queue.qsize() < count and self._thread.is_alive()
               and not self._stop.is_set() and time.monotonic() < deadline):
            time.sleep(0.005)

    def close(self) -> None:
        self._closed.set()
        self._thread.join(timeout=2.0)


def first_log_time(files) -> int | None:
    """Log time of the first message in file order over ``files`` (None if there is none)."""
    for path in files:
        for message in BagStream(path):
            return message.log_time
    return None


class Player:
    """
    Publish the messages of a bag on the node's publishers, with the recorded timing.

    The bag is one file, or a bag directory's files in order.
    """

    def __init__(self, node: Node, path, options: PlayOptions, log=print):
        self.node = node
        self.path = path
        self.files = resolve_bag(path).files
        self.options = options
        self.log = log
        # (topic, type) -> publisher (None: skipped); channel ids differ from file to file
        self._publishers: dict[tuple[str, str], object] = {}
        self._stop = threading.Event()
        self._clock_pub = None
        self.published = 0
        self.truncated = False
        self.lateness = Lateness()
        self._last_warning = time.monotonic()

    def stop(self) -> None:
        self._stop.set()

    def _publisher_for(self, channel, type_name: str):
        key = (channel.topic, type_name)
        if key in self._publishers:
            return self._publishers[key]
        publisher = None
        if channel.message_encoding != "cdr":
            self.log(f"[player] warning: skipping {channel.topic}: message encoding "
                     f"{channel.message_encoding!r} is not cdr")
        else:
            try:
                msg_type = message_class(type_name)
            except LookupError as exc:
                self.log(f"[player] warning: skipping {channel.topic}: {exc}")
            else:
                try:
                    recorded = profiles_from_yaml(channel.metadata.get("offered_qos_profiles"))
                except ValueError as exc:
                    self.log(f"[player] warning: {channel.topic}: {exc}; using the default QoS")
                    recorded = []
                profile = publisher_profile(recorded)
                if profile.durability == DurabilityPolicy.VOLATILE:   # latched keep their depth
                    profile.depth = max(profile.depth, PUBLISHER_DEPTH)
                publisher = self.node.create_publisher(msg_type, channel.topic, profile)
        self._publishers[key] = publisher
        return publisher

    def prepare(self) -> None:
        """Create every publisher the bag needs (from each file's summary, or one pass over it)."""
        selected = set(self.options.topics) or None
        for path in self.files:
            try:
                channels = file_channels(path)
            except BagError:
                if len(self.files) == 1:
                    raise
                continue  # an unreadable file of a bag: play_once says so and skips it
            for channel, schema in channels:
                if selected is None or channel.topic in selected:
                    self._publisher_for(channel, schema.name if schema else "")
        if self.options.clock_hz > 0 and self._clock_pub is None:
            self._clock_type = Clock
            self._clock_pub = self.node.create_publisher(Clock, "/clock", 10)

    def wait_for_matching(self) -> None:
        """
        Wait until each publisher has matched the subscribers the graph shows, or the bound passes.

        A freshly started process learns the graph over a moment, so "all matched"
        counts only once it has held for ``settle`` s with at least one subscriber
        known; with no subscriber in sight the player waits the whole bound
        (``match_timeout``), since a listener may still be being discovered.
        """
        publishers = [p for p in self._publishers.values() if p is not None]
        if self._clock_pub is not None:
            publishers.append(self._clock_pub)
        if not publishers:
            return
        deadline = time.monotonic() + self.options.match_timeout
        settle = min(0.5, self.options.match_timeout / 4)
        last_counts, stable_since = None, time.monotonic()
        while time.monotonic() < deadline and not self._stop.is_set():
            counts = [(p.get_subscription_count(), self.node.count_subscribers(p.topic_name))
                      for p in publishers]
            if counts != last_counts:
                last_counts, stable_since = counts, time.monotonic()
                if os.environ.get("PAM_BAG_DEBUG"):
                    waited = time.monotonic() - deadline + self.options.match_timeout
                    self.log(f"[player] matching {waited:.3f} s: "
                             f"{[(p.topic_name, c) for p, c in zip(publishers, counts)]}")
            all_matched = all(matched >= in_graph for matched, in_graph in counts)
            anyone = any(in_graph > 0 for _, in_graph in counts)
            if all_matched and anyone and time.monotonic() - stable_since >= settle:
                return
            time.sleep(0.02)

    def play_once(self) -> int:
        """One pass over the bag; returns how many messages were published."""
        options = self.options
        reader = ReadAhead(self._scheduled, self._stop)
        reader.wait_filled(PREFILL, PREFILL_TIMEOUT)
        wall_start = None
        next_clock = 0.0
        published = 0
        previous_log, previous_send = None, 0.0   # the previous message's log and send times
        try:
            for start_time, log_time, publisher, data in reader:
                if wall_start is None:
                    wall_start = time.monotonic()
                due = wall_start + schedule_offset(log_time, start_time, options.rate)
                send = due
                if previous_log is not None:   # behind: catch up at CATCH_UP x, not at once
                    spacing = max(0, log_time - previous_log) / 1e9 / options.rate / CATCH_UP
                    send = max(due, previous_send + spacing)
                next_clock = self._sleep_until(send, wall_start, start_time, next_clock)
                if self._stop.is_set():
                    break
                now = time.monotonic()
                # paced from when it went after a stall, else from when it was to go
                previous_log, previous_send = log_time, (now if now - send > PACE_SLACK
                                                         else send)
                self.lateness.add(now - due, log_time)
                publisher.publish(data)
                published += 1
                self._warn_if_behind()
        finally:
            reader.close()
        self.published += published
        return published

    def _scheduled(self):
        """Yield (start log time, log time, publisher, CDR bytes) of the bag in file order."""
        options = self.options
        selected = set(options.topics) or None
        first = first_log_time(self.files) if options.start_offset > 0 else None
        start_time = None if first is None else first + int(options.start_offset * 1e9)
        for path in self.files:
            if self._stop.is_set():
                return
            stream = BagStream(path, topics=selected)
            try:
                for message in stream:
                    if self._stop.is_set():
                        return
                    if start_time is None:
                        start_time = message.log_time
                    if message.log_time < start_time:
                        continue
                    publisher = self._publisher_for(message.channel, message.type_name)
                    if publisher is not None:
                        yield start_time, message.log_time, publisher, message.data
            except BagError as exc:
                if len(self.files) == 1:
                    raise
                # One unreadable file of a bag (created just before a kill): play the others.
                self.truncated = True
                self.log(f"[player] warning: {exc}; skipped")
                continue
            self.truncated = self.truncated or stream.truncated
            if stream.truncated:
                self.log(f"[player] {path}: file ends early ({stream.error}); "
                         "played what was readable")

    def _warn_if_behind(self) -> None:
        """Say so, at most once a second, while messages go out late."""
        now = time.monotonic()
        if now - self._last_warning < WARNING_PERIOD:
            return
        late, worst = self.lateness.late_since_mark()
        if late:
            self.log(f"[player] warning: falling behind the recorded schedule: {late} "
                     f"message{'s' if late > 1 else ''} more than {LATE * 1e3:g} ms late in "
                     f"the last {now - self._last_warning:.1f} s (worst {worst * 1e3:.0f} ms)")
        self._last_warning = now

    def _sleep_until(self, due: float, wall_start: float, start_time: int,
                     next_clock: float) -> float:
        """Sleep until ``due`` (monotonic s), publishing /clock ticks on the way."""
        while not self._stop.is_set():
            now = time.monotonic()
            if self._clock_pub is not None and now >= wall_start + next_clock:
                sim_ns = start_time + int((now - wall_start) * self.options.rate * 1e9)
                self._clock_pub.publish(self._clock_type(clock=stamp_from_ns(sim_ns)))
                next_clock += 1.0 / self.options.clock_hz
            remaining = due - now
            if remaining <= 0:
                return next_clock
            wake = remaining
            if self._clock_pub is not None:
                wake = min(wake, max(0.0, wall_start + next_clock - now))
            self._stop.wait(min(wake, 0.1))
        return next_clock

    def play(self) -> int:
        """Delay, match, then play the bag (again with ``loop``) until done or stopped."""
        self.prepare()
        if self.options.delay > 0:
            self._stop.wait(self.options.delay)
        self.wait_for_matching()
        while not self._stop.is_set():
            if self.play_once() == 0 or not self.options.loop:
                break
        self.wait_for_delivery()
        return self.published

    def wait_for_delivery(self, timeout: float = 2.0) -> bool:
        """
        Wait (bounded) until reliable subscribers acknowledged what was published.

        Without it the last messages can still sit in the DDS writer's history
        when the process exits, and a subscriber never gets them.
        """
        deadline = time.monotonic() + timeout
        done = True
        for publisher in (p for p in self._publishers.values() if p is not None):
            left = max(0.0, deadline - time.monotonic())
            done = publisher.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and done
        return done


def build_parser(prog: str = "pam bag play") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description="Publish a recording (an .mcap file "
                                     "or a rosbag2 bag directory) with its timing.")
    parser.add_argument("bag", metavar="BAG", help="an .mcap file or a rosbag2 bag directory")
    parser.add_argument("-r", "--rate", type=float, default=1.0,
                        help="playback speed factor (default 1)")
    parser.add_argument("-l", "--loop", action="store_true", help="play again and again")
    parser.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                        help="skip the first S seconds of the recording")
    parser.add_argument("--topics", nargs="+", default=[], metavar="TOPIC",
                        help="play only these topics")
    parser.add_argument("--clock", type=float, nargs="?", const=40.0, default=0.0, metavar="HZ",
                        help="publish /clock from the log times at HZ (default 40 when given)")
    parser.add_argument("-d", "--delay", type=float, default=0.0, metavar="S",
                        help="wait S s before playing")
    parser.add_argument("--match-timeout", type=float, default=PlayOptions.match_timeout,
                        metavar="S",
                        help="longest wait for subscribers to match before the first message "
                             f"(default {PlayOptions.match_timeout:g})")
    return parser


def parse_options(argv: list[str], prog: str = "pam bag play") -> tuple[str, PlayOptions]:
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    if not args.rate > 0:
        parser.error("--rate must be positive")
    for name in ("start_offset", "delay", "match_timeout", "clock"):
        if getattr(args, name) < 0:
            parser.error(f"--{name.replace('_', '-')} must not be negative")
    topics = tuple(t if t.startswith("/") else "/" + t for t in args.topics)
    return args.bag, PlayOptions(rate=args.rate, loop=args.loop, start_offset=args.start_offset,
                                 topics=topics, clock_hz=args.clock, delay=args.delay,
                                 match_timeout=args.match_timeout)


def main(argv: list[str] | None = None, prog: str = "pam bag play") -> int:
    """Play a bag; 0 when played, 1 when the bag cannot be read, 130 when interrupted."""
    if argv is None:
        argv = sys.argv[1:]
    ros_args = []
    if "--ros-args" in argv:
        cut = argv.index("--ros-args")
        argv, ros_args = argv[:cut], argv[cut:]
    path, options = parse_options(argv, prog)
    sys.setswitchinterval(SWITCH_INTERVAL)
    try:
        files = resolve_bag(path).files  # a missing or non-MCAP bag fails here, before DDS starts
        if len(files) == 1:
            next(iter(BagStream(files[0])), None)
    except BagError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 1
    rclpy.init(args=["pam_bag_player", *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    node = Node("pam_bag_player")
    try:
        player = Player(node, path, options, log=lambda s: print(s, flush=True))
    except BagError as exc:  # the bag changed since the check above
        print(f"{prog}: {exc}", file=sys.stderr)
        node.destroy_node()
        rclpy.try_shutdown()
        return 1
    interrupted = threading.Event()

    def on_signal(_signum, _frame):
        interrupted.set()
        player.stop()
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    code = 0
    try:
        published = player.play()
        print(f"[player] published {published} messages from {path}; "
              f"{player.lateness.summary()}", flush=True)
    except BagError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        code = 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 130 if interrupted.is_set() and code == 0 else code


# the console script (`pam run pam_bag ...`): a closed pipe (`--help | head`) ends it quietly
entry = console_main(main)

if __name__ == "__main__":
    entry()
