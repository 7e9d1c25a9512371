"""
`pam bag record -o BAG (-a | TOPIC...)` and the `recorder` executable.

BAG is ``FILE.mcap`` (one MCAP file) or any other name, a rosbag2 bag directory
(``metadata.yaml`` + ``NAME_0.mcap``, ...) that ``--max-bag-duration`` /
``--max-bag-size`` (``-d`` / ``-b``, as ``ros2 bag record``) split as it goes.

How it keeps up (6 topics at 1 kHz on a shared 2-core machine): subscriptions
are raw (``raw=True``), so CDR bytes go to the file without deserialising, and
instead of an executor calling one Python callback per message, one loop waits
on all subscriptions at once and drains each ready one with ``take_message``
and sleeps ``--batch-period`` between wake-ups so each takes a batch (less CPU
the longer the batch; bench/bench_recorder.py measures it). The recorder's
subscriptions keep a deep queue (``--queue-depth``) so bursts wait in the
middleware rather than being dropped. A writer thread owns the file: it gets
batches from the take loop through a queue, unpacks them, compresses and writes
chunks, and closes a chunk at least every ``--flush-period`` seconds. What is
left of the recorder's CPU is mostly the middleware's own receive threads.

The writer thread hands messages to the file in log-time order (``LogTimeOrder``),
so a split bag's files do not overlap in time.

Times: log_time is the middleware's receive timestamp, publish_time the
publisher's source timestamp (both from the message info that ``take_message``
returns, ns since the epoch); ``sequence`` is the publication sequence number.
Topics are discovered every ``--discovery-period`` seconds, so topics that
appear later are recorded from when they are seen.
"""
from __future__ import annotations

import argparse
import heapq
import math
import queue
import signal
import sys
import threading
import time
from pathlib import Path

import rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from pam_bag.metadata import human_size
from pam_bag.writer import (MIN_SPLIT_SIZE, BagDirectoryWriter, BagWriteError, BagWriter,
                            ChannelSpec, SplitPolicy)
from pam_ros.closed_pipe import console_main
from pam_ros.introspection import message_class
from pam_ros.qos import offered_qos_yaml, subscription_profile
from pam_ros.schema import DefinitionNotFound, message_definition
from pam_ros.topics import hidden_topic

# rclpy's wait set: the public executors only call back one message at a time.
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

WAIT_TIMEOUT_NS = 50_000_000  # the take loop checks for stop and discovery this often
# 50 ms of messages at 1 kHz is 50 of the default queue depth of 1000.
DEFAULT_BATCH_PERIOD = 0.05
# A named topic with no publisher after this long is reported: Fast DDS re-announces
# participants every 3 s, so a publisher that exists is seen by then.
MISSING_TOPIC_WAIT = 3.5
# Messages are written in log-time order once newer ones by this many batch periods came
# (LogTimeOrder): a batch is ordered whole; between batches, log times cross by the time one
# batch's takes last.
REORDER_BATCHES = 2


def warn_stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


class TopicSelection:
    """Which topics to record: all visible ones (``-a``) or the named ones."""

    def __init__(self, topics: list[str], record_all: bool):
        if not record_all and not topics:
            raise ValueError("name topics to record, or -a for all")
        self.record_all = record_all
        self.topics = {t if t.startswith("/") else "/" + t for t in topics}

    def wants(self, topic: str) -> bool:
        if self.record_all:
            return not hidden_topic(topic)
        return topic in self.topics


class Recorder:
    """
    Subscribes to topics as they appear and streams their raw messages to a BagWriter.

    The take loop runs in the calling thread (``run``), the writer in its own.
    """

    def __init__(self, node: Node, writer: BagWriter, selection: TopicSelection,
                 queue_depth: int = 1000, discovery_period: float = 0.5,
                 batch_period: float = DEFAULT_BATCH_PERIOD,
                 log=print, warn=warn_stderr, missing_topic_wait: float = MISSING_TOPIC_WAIT):
        self.node = node
        self.writer = writer
        self.selection = selection
        self.queue_depth = queue_depth
        self.discovery_period = discovery_period
        self.batch_period = batch_period
        self.log = log
        self.warn = warn
        self.missing_topic_wait = missing_topic_wait
        self._subs = []            # (subscription, topic)
        self._skipped: set[str] = set()
        self._reported_missing: set[str] = set()
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = threading.Event()
        self.error: BagWriteError | None = None
        self.received = 0
        self._writer_thread = threading.Thread(target=self._write_loop, name="bag-writer",
                                               daemon=True)

    # -- discovery ---------------------------------------------------------------------
    def discover(self) -> list[str]:
        """Subscribe to selected topics not yet recorded; return the new ones."""
        recorded = {topic for _, topic in self._subs}
        new = []
        for topic, types in self.node.get_topic_names_and_types():
            if topic in recorded or topic in self._skipped or not self.selection.wants(topic):
                continue
            if self._subscribe(topic, types):
                new.append(topic)
        return new

    def _subscribe(self, topic: str, types: list[str]) -> bool:
        type_name = types[0]
        if len(types) > 1:
            self.warn(f"[recorder] warning: {topic} has several types {types}; "
                      f"recording {type_name}")
        try:
            msg_type = message_class(type_name)
            definition = message_definition(type_name)
        except (LookupError, DefinitionNotFound) as exc:
            self.warn(f"[recorder] warning: skipping {topic}: {exc}")
            self._skipped.add(topic)
            return False
        publishers = self.node.get_publishers_info_by_topic(topic)
        if not publishers:
            return False  # gone again; retry at the next discovery
        offered = [info.qos_profile for info in publishers]
        type_hash = str(publishers[0].topic_type_hash) if publishers[0].topic_type_hash else ""
        self._queue.put(ChannelSpec(topic, type_name, definition, offered_qos_yaml(offered),
                                    type_hash))
        qos = subscription_profile(offered, self.queue_depth)
        sub = self.node.create_subscription(msg_type, topic, lambda _msg: None, qos, raw=True)
        self._subs.append((sub, topic))
        self.log(f"[recorder] subscribed to {topic} [{type_name}]")
        return True

    @property
    def topics(self) -> list[str]:
        return [topic for _, topic in self._subs]

    def missing(self) -> list[str]:
        """Named topics not (yet) recorded: no publisher seen, or gone before it could be."""
        recorded = set(self.topics)
        return sorted(t for t in self.selection.topics
                      if t not in recorded and t not in self._skipped)

    def report_missing(self, waited: float, final: bool = False) -> None:
        """Warn once about each named topic that has not appeared."""
        for topic in self.missing():
            if topic in self._reported_missing:
                continue
            self._reported_missing.add(topic)
            if final:
                self.warn(f"[recorder] warning: {topic}: no publisher seen in the {waited:.1f} s "
                          "recorded; nothing recorded for it")
            else:
                self.warn(f"[recorder] warning: {topic}: no publisher seen after {waited:.1f} s; "
                          "still recording, it is recorded if it appears")

    # -- take loop -----------------------------------------------------------------------
    def run(self, stop_after: float = 0.0) -> None:
        """Record until ``stop()``, a write error, or ``stop_after`` seconds (0: no limit)."""
        self._writer_thread.start()
        context = self.node.context
        started = time.monotonic()
        deadline = started + stop_after if stop_after > 0 else None
        next_discovery = 0.0
        missing_checked = self.selection.record_all
        wait_set, wait_subs = None, []
        try:
            while not self._stop.is_set() and context.ok():
                now = time.monotonic()
                if deadline is not None and now >= deadline:
                    break
                if now >= next_discovery:
                    self.discover()
                    next_discovery = now + self.discovery_period
                    if not missing_checked and now - started >= self.missing_topic_wait:
                        missing_checked = True
                        self.report_missing(now - started)
                if len(wait_subs) != len(self._subs):
                    wait_subs = [sub for sub, _ in self._subs]
                    wait_set = (_rclpy.WaitSet(len(wait_subs), 0, 0, 0, 0, 0, context.handle)
                                if wait_subs else None)
                if wait_set is None:
                    time.sleep(WAIT_TIMEOUT_NS / 1e9)
                    continue
                wait_set.clear_entities()
                for sub in wait_subs:
                    wait_set.add_subscription(sub.handle)
                woke = time.monotonic()
                wait_set.wait(WAIT_TIMEOUT_NS)
                self._drain(self._subs)
                # Let messages gather in the (deep) middleware queues: one wake-up per batch,
                # not per message, is what keeps the CPU low at kHz rates.
                rest = self.batch_period - (time.monotonic() - woke)
                if rest > 0:
                    time.sleep(rest)
        finally:
            self._drain(self._subs)  # what arrived before the stop is kept
            self._stop.set()
            self._queue.put(None)
            self._writer_thread.join()
            if not self.selection.record_all:
                self.report_missing(time.monotonic() - started, final=True)

    def _drain(self, subs) -> None:
        """
        Take what every subscription holds; queue it as ``[(topic, [(data, info), ...]), ...]``.

        Only the takes happen here: unpacking is the writer thread's.
        """
        batch = []
        for sub, topic in subs:
            take = sub.handle.take_message
            msg_type = sub.msg_type
            taken = []
            while (message := take(msg_type, True)) is not None:
                taken.append(message)
            if taken:
                batch.append((topic, taken))
                self.received += len(taken)
        if batch:
            self._queue.put(batch)

    def stop(self) -> None:
        self._stop.set()

    # -- writer thread -------------------------------------------------------------------
    def _write_loop(self) -> None:
        writer = self.writer
        period = min(0.1, writer.flush_period / 2)
        order = LogTimeOrder(int(REORDER_BATCHES * self.batch_period * 1e9))
        try:
            while True:
                try:
                    item = self._queue.get(timeout=period)
                except queue.Empty:
                    writer.tick()
                    continue
                if item is None:
                    self._write(order.drain())
                    return
                if isinstance(item, ChannelSpec):
                    writer.add_channel(item)
                    continue
                for topic, taken in item:
                    for data, info in taken:
                        order.add(topic, data, info)
                self._write(order.ready())
                writer.tick()
        except BagWriteError as exc:
            self.error = exc
            self._stop.set()

    def _write(self, messages) -> None:
        write = self.writer.write
        for log_time, _, topic, data, info in messages:
            write(topic, log_time, info["source_timestamp"], data,
                  info.get("publication_sequence_number") or 0)


class LogTimeOrder:
    """
    Hand messages to the writer in log-time order, held back ``window_ns`` behind the newest.

    A batch holds each topic's messages in turn, so a topic taken later in one batch has
    messages received before the next batch's first ones of another topic: written as taken,
    log times go back and forth by up to a batch, and a split file began before the one
    before it ended (~40 ms of overlap, issue 22). In order, a split by log time
    (``SplitPolicy.max_duration``) leaves no overlap. A message later than the window
    behind (a stall of the writer thread) is still written, at once.
    """

    def __init__(self, window_ns: int):
        self.window_ns = window_ns
        self._heap: list = []
        self._count = 0             # ties keep their order of arrival
        self._newest = 0

    def add(self, topic: str, data: bytes, info: dict) -> None:
        log_time = info["received_timestamp"]
        heapq.heappush(self._heap, (log_time, self._count, topic, data, info))
        self._count += 1
        if log_time > self._newest:
            self._newest = log_time

    def ready(self):
        """Yield the held messages older than the window, oldest first."""
        heap, horizon = self._heap, self._newest - self.window_ns
        while heap and heap[0][0] <= horizon:
            yield heapq.heappop(heap)

    def drain(self):
        """Yield every held message, oldest first (at the end of the recording)."""
        while self._heap:
            yield heapq.heappop(self._heap)


def is_single_file(output: str) -> bool:
    """``-o FILE.mcap`` records one file; any other name is a bag directory."""
    return Path(output).suffix == ".mcap"


def describe_split(split: SplitPolicy) -> str:
    parts = []
    if split.max_duration > 0:
        parts.append(f"every {split.max_duration:g} s")
    if split.max_size > 0:
        parts.append(f"at {human_size(split.max_size)}")
    return "split " + " or ".join(parts) if parts else "one data file"


def build_parser(prog: str = "pam bag record") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description="Record topics to an MCAP file or a "
                                     "rosbag2 bag directory ('ros2' profile); SIGINT/SIGTERM "
                                     "finish it cleanly.")
    parser.add_argument("topics", nargs="*", help="topics to record")
    parser.add_argument("-a", "--all", action="store_true",
                        help="record every visible topic, also new ones")
    parser.add_argument("-o", "--output", required=True, metavar="BAG",
                        help="FILE.mcap: one MCAP file; any other name: a rosbag2 bag directory "
                             "(metadata.yaml + NAME_0.mcap, NAME_1.mcap, ...)")
    parser.add_argument("-d", "--max-bag-duration", type=float, default=0.0, metavar="S",
                        help="bag directory: start the next file after S s of messages "
                             "(default 0: never)")
    parser.add_argument("-b", "--max-bag-size", type=int, default=0, metavar="BYTES",
                        help="bag directory: start the next file once one reaches BYTES, "
                             f"checked at chunk boundaries (at least {MIN_SPLIT_SIZE}; "
                             "default 0: never)")
    parser.add_argument("--flush-period", type=float, default=0.5, metavar="S",
                        help="close a chunk at least every S s: what a SIGKILL can lose "
                             "(default 0.5)")
    parser.add_argument("--chunk-size", type=int, default=1 << 20,
                        help="chunk size, bytes (default 1 MiB)")
    parser.add_argument("--queue-depth", type=int, default=1000,
                        help="subscription queue depth (default 1000)")
    parser.add_argument("--batch-period", type=float, default=DEFAULT_BATCH_PERIOD, metavar="S",
                        help="take messages in batches at most this often "
                             f"(default {DEFAULT_BATCH_PERIOD}; "
                             "must stay well below queue-depth / message rate)")
    parser.add_argument("--discovery-period", type=float, default=0.5, metavar="S",
                        help="look for new topics every S s (default 0.5)")
    parser.add_argument("--duration", type=float, default=0.0, metavar="S",
                        help="stop by itself after S s (default: until SIGINT/SIGTERM)")
    parser.add_argument("-s", "--storage", default="mcap", metavar="ID",
                        help="storage plugin, as ros2 bag record: mcap (the only one here)")
    return parser


def parse_args(argv: list[str], prog: str = "pam bag record") -> argparse.Namespace:
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    if args.storage != "mcap":
        parser.error(f"storage {args.storage!r} is not available: this recorder writes "
                     "MCAP only (-s mcap, the default)")
    if not args.all and not args.topics:
        parser.error("name topics to record, or -a for all")
    if args.all and args.topics:
        parser.error("-a records every topic: name no topics with it")
    for name in ("max_bag_duration", "max_bag_size", "duration", "batch_period"):
        value = getattr(args, name)
        if not (value >= 0 and math.isfinite(value)):
            parser.error(f"--{name.replace('_', '-')} must be a finite number >= 0")
    for name in ("flush_period", "chunk_size", "queue_depth", "discovery_period"):
        if not getattr(args, name) > 0:
            parser.error(f"--{name.replace('_', '-')} must be positive")
    if 0 < args.max_bag_size < MIN_SPLIT_SIZE:
        parser.error(f"--max-bag-size must be 0 (no split) or at least {MIN_SPLIT_SIZE} bytes")
    if (args.max_bag_duration > 0 or args.max_bag_size > 0) and is_single_file(args.output):
        parser.error("--max-bag-duration / --max-bag-size split a bag directory: give -o a "
                     f"directory name (e.g. -o {Path(args.output).with_suffix('')}), "
                     "not a .mcap file")
    return args


def open_writer(args) -> BagWriter:
    """Open the writer ``-o`` asks for. Raises BagWriteError when it cannot start."""
    options = {"chunk_size": args.chunk_size, "flush_period": args.flush_period}
    if is_single_file(args.output):
        return BagWriter(args.output, **options)
    split = SplitPolicy(max_duration=args.max_bag_duration, max_size=args.max_bag_size)

    def on_new_file(path):
        print(f"[recorder] split: now writing {path}", flush=True)
    return BagDirectoryWriter(args.output, split=split, on_new_file=on_new_file, **options)


def main(argv: list[str] | None = None, prog: str = "pam bag record") -> int:
    """Record until SIGINT/SIGTERM (or ``--duration``); 0 on success, 1 on a write error."""
    if argv is None:
        argv = sys.argv[1:]
    ros_args = []
    if "--ros-args" in argv:  # ros2 run style: pass ROS arguments to rclpy, the rest to us
        cut = argv.index("--ros-args")
        argv, ros_args = argv[:cut], argv[cut:]
    args = parse_args(argv, prog)
    try:
        writer = open_writer(args)
    except BagWriteError as exc:
        print(f"{prog}: cannot record: {exc}", file=sys.stderr)
        return 1

    try:
        rclpy.init(args=["pam_bag_recorder", *ros_args],
                   signal_handler_options=SignalHandlerOptions.NO)
        node = Node("pam_bag_recorder")
    except Exception as exc:  # noqa: BLE001 - bad --ros-args, no RMW: say so, leave no clutter
        writer.discard()
        rclpy.try_shutdown()
        print(f"{prog}: cannot start ROS: {exc}", file=sys.stderr)
        return 1
    recorder = Recorder(node, writer, TopicSelection(args.topics, args.all),
                        queue_depth=args.queue_depth, discovery_period=args.discovery_period,
                        batch_period=args.batch_period,
                        log=lambda s: print(s, flush=True))

    def on_signal(_signum, _frame):
        recorder.stop()
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    if isinstance(writer, BagDirectoryWriter):
        print(f"[recorder] recording to {writer.location} (rosbag2 bag directory, "
              f"{describe_split(writer.split)}), now {writer.current_path.name}", flush=True)
    else:
        print(f"[recorder] recording to {writer.location}", flush=True)
    started = time.monotonic()
    code = 0
    try:
        recorder.run(stop_after=args.duration)
    finally:
        try:
            writer.close()
        except BagWriteError as exc:
            recorder.error = recorder.error or exc
        node.destroy_node()
        rclpy.try_shutdown()
    elapsed = time.monotonic() - started
    files = f"{len(writer.paths)} file{'s' if len(writer.paths) != 1 else ''}"
    where = str(writer.location)
    if isinstance(writer, BagDirectoryWriter):
        where += f" ({files})"
    if recorder.error is not None:
        print(f"{prog}: error: {recorder.error}; recording stopped after "
              f"{writer.message_count} messages; everything flushed before the error is still "
              f"in {where}, readable with `pam bag info {writer.location}`",
              file=sys.stderr, flush=True)
        code = 1
    print(f"[recorder] recorded {writer.message_count} messages on {len(writer.counts)} topics "
          f"in {elapsed:.1f} s to {where} ({human_size(writer.size)})", flush=True)
    for topic, count in sorted(writer.counts.items()):
        print(f"[recorder]   {topic}: {count}", flush=True)
    for topic in recorder.missing():
        print(f"[recorder]   {topic}: 0 (never seen)", flush=True)
    return code


# the console script (`pam run pam_bag ...`): a closed pipe (`--help | head`) ends it quietly
entry = console_main(main)

if __name__ == "__main__":
    entry()
