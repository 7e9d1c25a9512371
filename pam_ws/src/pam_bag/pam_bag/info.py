"""
`pam bag info BAG`: topics, types, counts, start, duration, size, compression of a bag.

BAG is an .mcap file or a rosbag2 bag directory (totals over its data files, then
each file). The figures come from one streaming pass over each file (so a file
without a summary, cut short by a crash, is described too, and says so); message
counts are the messages actually readable, whatever metadata.yaml says.
"""
from __future__ import annotations

import argparse
import datetime as dt
import sys
from dataclasses import dataclass, field
from pathlib import Path

from pam_bag.metadata import METADATA_FILE, human_size, resolve_bag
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
    """One .mcap file, or a bag directory (``files`` then holds its data files, in order)."""

    path: Path
    size: int
    message_count: int
    start_ns: int | None
    end_ns: int | None
    compression: list[str]
    topics: list[TopicInfo] = field(default_factory=list)
    has_summary: bool = True   # every file complete (summary and footer)
    notes: list[str] = field(default_factory=list)
    files: list["BagInfo"] = field(default_factory=list)

    @property
    def note(self) -> str:
        return "; ".join(self.notes)

    @property
    def is_directory(self) -> bool:
        return bool(self.files)

    @property
    def duration(self) -> float:
        """Seconds from the first to the last log time (0 without messages)."""
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    def topic(self, name: str) -> TopicInfo | None:
        return next((t for t in self.topics if t.topic == name), None)


def file_info(path) -> BagInfo:
    """
    Describe one MCAP file (one streaming pass).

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
        topics.append(TopicInfo(channel.topic, schema.name if schema else "",
                                counts.get(channel_id, 0), channel.message_encoding,
                                "offered_qos_profiles" in channel.metadata))
    compression = sorted(stream.compressions)
    if not compression:
        compression = ["none (unchunked)"]
    notes = []
    if stream.truncated:
        notes.append(f"file ends early: {stream.error}; counted what is readable")
    return BagInfo(Path(path), Path(path).stat().st_size, sum(counts.values()), start, end,
                   compression, topics, has_summary=not stream.truncated, notes=notes)


def _unreadable(path: Path, problem: str) -> BagInfo:
    return BagInfo(path, path.stat().st_size, 0, None, None, [], has_summary=False,
                   notes=[f"unreadable: {problem}"])


def bag_info(path) -> BagInfo:
    """
    Describe a BAG: one .mcap file, or a bag directory (totals over its files, and each file).

    Raises
    ------
    BagError
        When there is no bag there (missing, not MCAP, a directory without metadata.yaml).

    """
    bag = resolve_bag(path)
    if not bag.is_directory:
        return file_info(bag.files[0])
    parts = []
    for data_file in bag.files:
        try:
            parts.append(file_info(data_file))
        except BagError as exc:  # e.g. created a moment before a kill: nothing in it
            parts.append(_unreadable(data_file, str(exc).removeprefix(f"{data_file}: ")))
    topics: dict[str, TopicInfo] = {}
    for part in parts:
        for t in part.topics:
            if t.topic in topics:
                topics[t.topic].count += t.count
                topics[t.topic].has_qos = topics[t.topic].has_qos and t.has_qos
            else:
                topics[t.topic] = TopicInfo(t.topic, t.type_name, t.count, t.message_encoding,
                                            t.has_qos)
    starts = [p.start_ns for p in parts if p.start_ns is not None]
    ends = [p.end_ns for p in parts if p.end_ns is not None]
    count = sum(p.message_count for p in parts)
    notes = [f"{p.path.name}: {note}" for p in parts for note in p.notes]
    if bag.metadata.message_count != count:
        notes.append(f"{METADATA_FILE} counts {bag.metadata.message_count} messages, the files "
                     f"hold {count} readable ones (a recording that did not finish writes its "
                     "last file's figures only when it does)")
    size = sum(p.size for p in parts) + (bag.path / METADATA_FILE).stat().st_size
    return BagInfo(bag.path, size, count, min(starts, default=None), max(ends, default=None),
                   sorted({c for p in parts for c in p.compression}), list(topics.values()),
                   has_summary=all(p.has_summary for p in parts), notes=notes, files=parts)


def _fmt_time(ns: int | None) -> str:
    if ns is None:
        return "-"
    when = dt.datetime.fromtimestamp(ns / 1e9, tz=dt.timezone.utc)
    return f"{when.strftime('%b %d %Y %H:%M:%S.%f')[:-3]} UTC ({ns // 10**9}.{ns % 10**9:09d})"


def format_info(info: BagInfo) -> str:
    """Format ``info`` as `ros2 bag info` does."""
    lines = []
    if info.is_directory:
        lines.append(f"Bag directory:     {info.path}")
        names = [f.path.name for f in info.files]
        lines += [("Files:             " if i == 0 else " " * 19) + name
                  for i, name in enumerate(names)]
    else:
        lines.append(f"Files:             {info.path}")
    lines += [
        f"Bag size:          {human_size(info.size)}",
        "Storage id:        mcap",
        f"Duration:          {info.duration:.3f}s",
        f"Start:             {_fmt_time(info.start_ns)}",
        f"End:               {_fmt_time(info.end_ns)}",
        f"Messages:          {info.message_count}",
        f"Compression:       {', '.join(info.compression)}",
    ]
    lines += [("Note:              " if i == 0 else " " * 19) + note
              for i, note in enumerate(info.notes)]
    width = max((len(t.topic) for t in info.topics), default=0)
    type_width = max((len(t.type_name) for t in info.topics), default=0)
    for i, t in enumerate(info.topics):
        head = "Topic information: " if i == 0 else " " * 19
        lines.append(f"{head}Topic: {t.topic:<{width}} | Type: {t.type_name:<{type_width}} | "
                     f"Count: {t.count} | Serialization Format: {t.message_encoding}"
                     + ("" if t.has_qos else " | no QoS metadata"))
    if not info.topics:
        lines.append("Topic information: (none)")
    name_width = max((len(f.path.name) for f in info.files), default=0)
    for i, f in enumerate(info.files):
        head = "File information:  " if i == 0 else " " * 19
        lines.append(f"{head}{f.path.name:<{name_width}} | Start: {_fmt_time(f.start_ns)} | "
                     f"Duration: {f.duration:.3f}s | Messages: {f.message_count}"
                     + ("" if f.has_summary else " | incomplete"))
    return "\n".join(lines)


def main(argv: list[str] | None = None, prog: str = "pam bag info") -> int:
    """Describe each BAG; 0 when all are complete, 1 when one is missing, no bag, or incomplete."""
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.strip().splitlines()[0])
    parser.add_argument("bags", nargs="+", metavar="BAG",
                        help=".mcap files or rosbag2 bag directories")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    code = 0
    for i, path in enumerate(args.bags):
        try:
            described = bag_info(path)
        except BagError as exc:
            print(f"{prog}: {exc}", file=sys.stderr)
            code = 1
            continue
        print(("\n" if i else "") + format_info(described), flush=True)
        if not described.has_summary:
            print(f"{prog}: {path}: incomplete: {described.note}", file=sys.stderr)
            code = 1
    return code


if __name__ == "__main__":
    sys.exit(main())
