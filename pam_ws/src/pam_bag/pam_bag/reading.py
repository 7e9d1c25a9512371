"""
Reading MCAP files record by record, including files cut short by a crash.

A recorder killed with SIGKILL leaves a file without its summary and footer,
and possibly with a half-written last chunk. The seeking reader needs the
summary, so everything here streams the file front to back with
``mcap.stream_reader.StreamReader`` and stops at the first unreadable record:
what was written before it is returned, and ``BagStream.truncated`` says the
end was missing (``BagStream.error`` says how, in words). Files that are not MCAP
at all (empty, text, cut inside the header) raise ``BagError`` with one line
saying so. ``file_channels`` reads only the summary when a file has one.
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, ChunkIndex, Footer, Header, Message, Schema, Statistics
from mcap.stream_reader import StreamReader, breakup_chunk

MAGIC = b"\x89MCAP0\r\n"


class BagError(RuntimeError):
    """A file that is not a readable MCAP file (the message says why)."""


@dataclass
class RawMessage:
    """One message as stored: CDR bytes plus its channel and schema."""

    topic: str
    type_name: str
    channel: Channel
    schema: Schema | None
    log_time: int
    publish_time: int
    data: bytes


@dataclass
class BagStream:
    """
    Streams the messages of one MCAP file in file order.

    After iteration, ``channels``/``schemas`` hold every channel and schema
    seen, ``statistics``/``chunk_indexes`` the summary's records if the file
    has one, and ``truncated``/``error`` whether and why reading stopped early.
    """

    path: Path
    topics: set[str] | None = None
    channels: dict[int, Channel] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)
    statistics: Statistics | None = None
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    compressions: set[str] = field(default_factory=set)
    truncated: bool = False
    error: str = ""
    _saw_footer: bool = field(default=False, repr=False)

    def __post_init__(self):
        self.path = Path(self.path)
        if self.path.is_dir():
            raise BagError(f"{self.path}: a directory, not an MCAP file")
        if not self.path.is_file():
            raise BagError(f"{self.path}: no such file")

    def __iter__(self) -> Iterator[RawMessage]:
        self._saw_footer = False
        self.truncated, self.error = False, ""
        with open(self.path, "rb") as stream:
            size = os.fstat(stream.fileno()).st_size
            self._check_start(stream.read(16), size)
            stream.seek(0)
            records = StreamReader(stream, emit_chunks=True, validate_crcs=False).records
            try:
                header = next(records)
            except Exception:  # noqa: BLE001 - whatever the library raises on a cut header
                raise BagError(f"{self.path}: truncated inside its MCAP header ({size} bytes): "
                               "nothing readable") from None
            if not isinstance(header, Header):
                raise BagError(f"{self.path}: not a valid MCAP file "
                               "(no header record after the magic)")
            good = stream.tell()  # end of the last record read whole
            while True:
                try:
                    record = next(records)
                except StopIteration:
                    break
                except Exception as exc:  # noqa: BLE001 - any failure here is the cut-off end
                    self._cut(exc, good, size)
                    break
                if isinstance(record, Chunk):
                    self.compressions.add(record.compression or "none")
                    try:
                        inner_records = breakup_chunk(record)
                    except Exception as exc:  # noqa: BLE001 - a corrupt chunk ends the file
                        self._cut(exc, good, size)
                        break
                    for inner in inner_records:
                        message = self._take(inner)
                        if message is not None:
                            yield message
                else:
                    message = self._take(record)
                    if message is not None:
                        yield message
                good = stream.tell()
        # A stream without a footer ended before its summary was written.
        if not self._saw_footer and not self.truncated:
            self.truncated = True
            self.error = (f"it ends at byte {size} without its summary and footer: the file "
                          "was never finished (recorder killed, or disk full)")

    def _check_start(self, head: bytes, size: int) -> None:
        """One-line errors for files that are not MCAP at all (``head``: their first 16 bytes)."""
        if size == 0:
            raise BagError(f"{self.path}: empty file (0 bytes), not an MCAP file")
        if head[:len(MAGIC)] == MAGIC:
            return
        if MAGIC.startswith(head):
            raise BagError(f"{self.path}: truncated to {size} bytes, inside the MCAP magic: "
                           "nothing readable")
        raise BagError(f"{self.path}: not an MCAP file (it starts with {_preview(head)}, "
                       "not the MCAP magic bytes)")

    def _cut(self, exc: Exception, good: int, size: int) -> None:
        self.truncated = True
        if isinstance(exc, (EndOfFile, struct.error)) or good >= size:
            self.error = (f"cut short at byte {size}: the record starting at byte {good} is "
                          "incomplete (recorder killed, or disk full)")
        else:
            self.error = (f"unreadable record at byte {good} of {size} "
                          f"({type(exc).__name__}: {exc})")

    def _take(self, record) -> RawMessage | None:
        if isinstance(record, Message):
            channel = self.channels.get(record.channel_id)
            if channel is None or (self.topics is not None and channel.topic not in self.topics):
                return None
            schema = self.schemas.get(channel.schema_id)
            return RawMessage(channel.topic, schema.name if schema else "", channel, schema,
                              record.log_time, record.publish_time, record.data)
        if isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            self.channels[record.id] = record
        elif isinstance(record, Statistics):
            self.statistics = record
        elif isinstance(record, ChunkIndex):
            self.chunk_indexes.append(record)
        elif isinstance(record, Footer):
            self._saw_footer = True
        return None


def _preview(head: bytes) -> str:
    """Show the first bytes of a file, as text when they are text."""
    text = head.decode("latin-1")
    if all(c.isprintable() or c in "\r\n\t" for c in text):
        return repr(text)
    return f"bytes {head.hex(' ')}"


def file_channels(path) -> list[tuple[Channel, Schema | None]]:
    """
    Read the channels of one MCAP file, with their schemas.

    From its summary when it has one (a few reads at the end of the file), else
    from one streaming pass.

    Raises
    ------
    BagError
        When the file is not MCAP.

    """
    stream = BagStream(path)
    try:
        with open(stream.path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # noqa: BLE001 - no footer, cut summary: stream it instead
        summary = None
    if summary is not None and summary.channels:
        return [(c, summary.schemas.get(c.schema_id))
                for _, c in sorted(summary.channels.items())]
    for _ in stream:
        pass
    return [(c, stream.schemas.get(c.schema_id)) for _, c in sorted(stream.channels.items())]


def decoder_for(message: RawMessage, factory):
    """Return a callable decoding ``message.data`` with mcap_ros2's ``factory``, or None."""
    return factory.decoder_for(message.channel.message_encoding, message.schema)
