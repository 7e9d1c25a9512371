"""Reading MCAP files record by record, including files cut short by a crash.

A recorder killed with SIGKILL leaves a file without its summary and footer,
and possibly with a half-written last chunk. The seeking reader needs the
summary, so everything here streams the file front to back with
``mcap.stream_reader.StreamReader`` and stops at the first unreadable record:
what was written before it is returned, and ``BagStream.truncated`` says the
end was missing.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from mcap.records import Channel, Chunk, ChunkIndex, Footer, Message, Schema, Statistics
from mcap.stream_reader import StreamReader, breakup_chunk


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
    """Streams the messages of one MCAP file in file order.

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
        if not self.path.is_file():
            raise BagError(f"{self.path}: no such file")

    def __iter__(self) -> Iterator[RawMessage]:
        self._saw_footer = False
        with open(self.path, "rb") as stream:
            records = StreamReader(stream, emit_chunks=True, validate_crcs=False).records
            try:
                record = next(records)
            except StopIteration:
                raise BagError(f"{self.path}: empty file") from None
            except Exception as exc:  # noqa: BLE001 - bad magic, short file, garbage
                raise BagError(f"{self.path}: not an MCAP file ({exc})") from None
            while True:
                if isinstance(record, Chunk):
                    self.compressions.add(record.compression or "none")
                    for inner in breakup_chunk(record):
                        message = self._take(inner)
                        if message is not None:
                            yield message
                else:
                    message = self._take(record)
                    if message is not None:
                        yield message
                try:
                    record = next(records)
                except StopIteration:
                    break
                except Exception as exc:  # noqa: BLE001 - any failure here is the cut-off end
                    self.truncated = True
                    self.error = f"{type(exc).__name__}: {exc}"
                    break
        # A stream without a footer ended before its summary was written.
        if not self._saw_footer and not self.truncated:
            self.truncated = True
            self.error = "no footer"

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


def decoder_for(message: RawMessage, factory):
    """A callable decoding ``message.data`` with ``factory`` (mcap_ros2's DecoderFactory), or None."""
    return factory.decoder_for(message.channel.message_encoding, message.schema)
