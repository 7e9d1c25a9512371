"""`pam bag info FILE.mcap`: topics, types, counts, start, duration, size, compression.

The figures come from one streaming pass over the file (so a file without a
summary, cut short by a crash, is described too, and says so); message counts
are the messages actually readable.
"""
from __future__ import annotations

import argparse
import datetime as dt
import sys
from dataclasses import dataclass, field
from pathlib import Path

from pam_bag.reading import BagError, BagStream


@dataclass
class TopicInfo:
    topic: str
    type_name: str
    count: int
    message_encoding: str
    has_qos: bool


@dataclass
class BagInfo:
    path: Path
    size: int
    message_count: int
    start_ns: int | None
    end_ns: int | None
    compression: list[str]
    topics: list[TopicInfo] = field(default_factory=list)
    has_summary: bool = True
    note: str = ""

    @property
    def duration(self) -> float:
        """Seconds from the first to the last log time (0 without messages)."""
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    def topic(self, name: str) -> TopicInfo | None:
        return next((t for t in self.topics if t.topic == name), None)


def bag_info(path) -> BagInfo:
    """Describe one MCAP file.

    Raises
    ------
    BagError
        When the file is missing or not MCAP.
    """
    stream = BagStream(path)
    counts: dict[int, int] = {}
    start = end = None
    for message in stream:
        counts[message.channel.id] = counts.get(message.channel.id, 0) + 1
        start = message.log_time if start is None else min(start, message.log_time)
        end = message.log_time if end is None else max(end, message.log_time)
    topics = []
    for channel_id, channel in sorted(stream.channels.items()):
        schema = stream.schemas.get(channel.schema_id)
        topics.append(TopicInfo(channel.topic, schema.name if schema else "", counts.get(channel_id, 0),
                                channel.message_encoding, "offered_qos_profiles" in channel.metadata))
    compression = sorted(stream.compressions)
    if not compression:
        compression = ["none (unchunked)"]
    note = f"no summary: file ends early ({stream.error}); counted what is readable" if stream.truncated else ""
    return BagInfo(Path(path), Path(path).stat().st_size, sum(counts.values()), start, end, compression,
                   topics, has_summary=not stream.truncated, note=note)


def _fmt_time(ns: int | None) -> str:
    if ns is None:
        return "-"
    when = dt.datetime.fromtimestamp(ns / 1e9, tz=dt.timezone.utc)
    return f"{when.strftime('%b %d %Y %H:%M:%S.%f')[:-3]} UTC ({ns / 1e9:.9f})"


def _fmt_size(size: int) -> str:
    from pam_bag.record import human_size
    return human_size(size)


def format_info(info: BagInfo) -> str:
    """The `ros2 bag info`-like text."""
    lines = [
        f"Files:             {info.path}",
        f"Bag size:          {_fmt_size(info.size)}",
        "Storage id:        mcap",
        f"Duration:          {info.duration:.3f}s",
        f"Start:             {_fmt_time(info.start_ns)}",
        f"End:               {_fmt_time(info.end_ns)}",
        f"Messages:          {info.message_count}",
        f"Compression:       {', '.join(info.compression)}",
    ]
    if info.note:
        lines.append(f"Note:              {info.note}")
    width = max((len(t.topic) for t in info.topics), default=0)
    type_width = max((len(t.type_name) for t in info.topics), default=0)
    for i, t in enumerate(info.topics):
        head = "Topic information: " if i == 0 else " " * 19
        lines.append(f"{head}Topic: {t.topic:<{width}} | Type: {t.type_name:<{type_width}} | "
                     f"Count: {t.count} | Serialization Format: {t.message_encoding}"
                     + ("" if t.has_qos else " | no QoS metadata"))
    if not info.topics:
        lines.append("Topic information: (none)")
    return "\n".join(lines)


def main(argv: list[str] | None = None, prog: str = "pam bag info") -> int:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="+", help=".mcap files")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    code = 0
    for i, path in enumerate(args.files):
        try:
            text = format_info(bag_info(path))
        except BagError as exc:
            print(f"{prog}: {exc}", file=sys.stderr)
            code = 1
            continue
        print(("\n" if i else "") + text)
    return code


if __name__ == "__main__":
    sys.exit(main())
