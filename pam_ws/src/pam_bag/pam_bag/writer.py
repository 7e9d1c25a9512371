"""Writing MCAP files in the rosbag2 "ros2" profile, with timed chunk flushes and splitting.

No rclpy here: the recorder hands in channels (topic, type, schema text, QoS
YAML) and raw CDR messages. Guarantees:

- chunks are zstd-compressed (``McapFile``) and closed at least every ``flush_period`` seconds
  (and at ``chunk_size`` bytes), then handed to the kernel, so a SIGKILL loses at
  most about ``flush_period`` seconds of messages;
- ``close()`` writes the summary (statistics, chunk indexes, schemas, channels);
- with ``max_duration``/``max_size`` set, files are split at a chunk boundary
  into ``NAME_0.mcap``, ``NAME_1.mcap``, ... (each one complete, with its own
  schemas and channels), otherwise the one file is ``NAME.mcap`` itself;
- a write error (disk full, I/O error) raises ``BagWriteError`` naming the file;
  everything flushed before it stays readable (see ``reading.BagStream``).
"""
from __future__ import annotations

import errno
import os
import struct
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Callable

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Schema, Statistics,
                          SummaryOffset)

from pam_bag.schema import MESSAGE_ENCODING, SCHEMA_ENCODING, full_type_name

PROFILE = "ros2"
LIBRARY = "pam_bag"
MAGIC = b"\x89MCAP0\r\n"
# A Message record up to its data: opcode, record length, channel id, sequence, log time, publish time.
MESSAGE_HEAD = struct.Struct("<BQHIQQ")
MESSAGE_FIELDS_SIZE = 22  # the record's content before the data
# A MessageIndex record up to its entries: opcode, record length, channel id, entries' byte length.
MESSAGE_INDEX_HEAD = struct.Struct("<BQHI")


class BagWriteError(OSError):
    """Writing the bag failed; ``str()`` says which file and why (``errno`` says the cause)."""

    def __str__(self) -> str:
        return self.strerror or super().__str__()


@dataclass(frozen=True)
class ChannelSpec:
    """What a channel needs: topic, ``pkg/msg/Type``, ros2msg definition, QoS YAML."""

    topic: str
    type_name: str
    definition: str
    offered_qos_profiles: str
    type_hash: str = ""


@dataclass(frozen=True)
class SplitPolicy:
    """When to start a new file: after ``max_duration`` s of messages or ``max_size`` bytes (0 = never)."""

    max_duration: float = 0.0
    max_size: int = 0

    @property
    def splits(self) -> bool:
        return self.max_duration > 0 or self.max_size > 0


def split_file_name(path: Path, index: int) -> Path:
    """``run.mcap`` -> ``run_<index>.mcap`` (rosbag2's ``<name>_<n>.mcap`` scheme)."""
    return path.with_name(f"{path.stem}_{index}{path.suffix or '.mcap'}")


def describe_os_error(exc: OSError, path: Path) -> str:
    if exc.errno == errno.ENOSPC:
        return f"{path}: disk full (no space left on device)"
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return f"{path}: not writable ({exc.strerror})"
    return f"{path}: {exc.strerror or exc}"


MESSAGE_OPCODE = int(Opcode.MESSAGE)
MESSAGE_INDEX_OPCODE = int(Opcode.MESSAGE_INDEX)


def encoded(record) -> bytes:
    """One ``mcap.records`` record as bytes."""
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


def message_index_record(channel_id: int, entries: list[int]) -> bytes:
    """A MessageIndex record from flat ``[log_time, offset, log_time, offset, ...]``."""
    size = 8 * len(entries)
    return (MESSAGE_INDEX_HEAD.pack(MESSAGE_INDEX_OPCODE, 6 + size, channel_id, size)
            + struct.pack(f"<{len(entries)}Q", *entries))


class McapFile:
    """An MCAP file written in zstd chunks: the records mcap's ``Writer`` writes, faster per message.

    mcap's Writer spends ~4.5 us of Python on each message (a Message object, six packs
    and seeks into a BytesIO, statistics); here a message is one ``struct`` pack and
    three list appends, and a chunk's message indexes, time range and counts are built
    when it closes. All other records are encoded by ``mcap.records``. The layout is
    mcap's: schemas and channels go into the chunk in progress (so a file cut short has
    them before their messages), each chunk is followed by its message indexes, and
    ``finish`` writes the summary (schemas, channels, statistics, chunk indexes, summary
    offsets) and the footer. A chunk with no messages is not written: its schema and
    channel records wait for the next chunk.

    Parameters
    ----------
    stream : binary file to write to, at its start.
    chunk_size : close a chunk once its uncompressed records pass this many bytes.
    profile, library : the Header record's fields.
    """

    def __init__(self, stream: BinaryIO, chunk_size: int, profile: str, library: str):
        self._stream = stream
        self._chunk_size = chunk_size
        self._compressor = zstandard.ZstdCompressor()
        self._offset = 0  # bytes handed to the stream (the next record's file offset)
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._channel_counts: dict[int, int] = {}
        self._time_range: tuple[int, int] | None = None  # log times of the chunks written
        # The chunk in progress: its records, their length, channel id -> [log_time, offset, ...].
        self._records: list[bytes] = []
        self._records_size = 0
        self._indexes: dict[int, list[int]] = {}
        self._write(MAGIC + encoded(Header(profile, library)))

    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._offset += len(data)

    def _add_record(self, record: bytes) -> None:
        self._records.append(record)
        self._records_size += len(record)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._add_record(encoded(schema))
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int, metadata: dict) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
                          schema_id=schema_id, metadata=metadata)
        self._channels.append(channel)
        self._add_record(encoded(channel))
        return channel.id

    def add_message(self, channel_id: int, log_time: int, publish_time: int, data: bytes, sequence: int) -> None:
        """Add one message (``sequence`` < 2**32) to the chunk; close the chunk once it is full."""
        index = self._indexes.get(channel_id)
        if index is None:
            index = self._indexes[channel_id] = []
        index.append(log_time)
        index.append(self._records_size)
        records = self._records
        records.append(MESSAGE_HEAD.pack(MESSAGE_OPCODE, MESSAGE_FIELDS_SIZE + len(data), channel_id, sequence,
                                         log_time, publish_time))
        records.append(data)
        self._records_size += MESSAGE_HEAD.size + len(data)
        if self._records_size > self._chunk_size:
            self.close_chunk()

    def close_chunk(self) -> None:
        """Compress and write the chunk in progress and its message indexes (if it has messages)."""
        if not self._indexes:
            return
        data = b"".join(self._records)
        start = min(min(entries[0::2]) for entries in self._indexes.values())
        end = max(max(entries[0::2]) for entries in self._indexes.values())
        compressed = self._compressor.compress(data)
        chunk = encoded(Chunk(compression="zstd", data=compressed, message_start_time=start,
                              message_end_time=end, uncompressed_crc=zlib.crc32(data),
                              uncompressed_size=len(data)))
        index_offsets, index_records = {}, []
        offset = self._offset + len(chunk)
        for channel_id, entries in self._indexes.items():
            record = message_index_record(channel_id, entries)
            index_offsets[channel_id] = offset
            offset += len(record)
            index_records.append(record)
        index_bytes = b"".join(index_records)
        chunk_index = ChunkIndex(message_start_time=start, message_end_time=end,
                                 chunk_start_offset=self._offset, chunk_length=len(chunk),
                                 message_index_offsets=index_offsets, message_index_length=len(index_bytes),
                                 compression="zstd", compressed_size=len(compressed),
                                 uncompressed_size=len(data))
        self._write(chunk + index_bytes)
        self._chunk_indexes.append(chunk_index)
        for channel_id, entries in self._indexes.items():
            self._channel_counts[channel_id] = self._channel_counts.get(channel_id, 0) + len(entries) // 2
        first, last = self._time_range or (start, end)
        self._time_range = (min(first, start), max(last, end))
        self._records, self._records_size, self._indexes = [], 0, {}

    def flush(self) -> None:
        """Close the chunk in progress and flush the stream (no fsync)."""
        self.close_chunk()
        self._stream.flush()

    def finish(self) -> None:
        """Close the last chunk, write the summary and the footer (the stream stays open)."""
        self.close_chunk()
        self._write(encoded(DataEnd(data_section_crc=0)))
        start, end = self._time_range or (0, 0)
        statistics = Statistics(message_count=sum(self._channel_counts.values()),
                                schema_count=len(self._schemas), channel_count=len(self._channels),
                                attachment_count=0, metadata_count=0, chunk_count=len(self._chunk_indexes),
                                message_start_time=start, message_end_time=end,
                                channel_message_counts=dict(self._channel_counts))
        groups = [(Opcode.SCHEMA, self._schemas), (Opcode.CHANNEL, self._channels),
                  (Opcode.STATISTICS, [statistics]), (Opcode.CHUNK_INDEX, self._chunk_indexes)]
        summary_start = self._offset
        summary, offsets = b"", []
        for opcode, records in groups:
            group = b"".join(encoded(record) for record in records)
            if group:
                offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + len(summary),
                                             group_length=len(group)))
                summary += group
        summary_offset_start = summary_start + len(summary)
        summary += b"".join(encoded(offset) for offset in offsets)
        # The footer's CRC covers the summary and the footer's fields before the CRC.
        footer_fields = struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start)
        summary_crc = zlib.crc32(footer_fields, zlib.crc32(summary))
        self._write(summary + encoded(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                                             summary_crc=summary_crc)) + MAGIC)
        self._stream.flush()


class BagWriter:
    """One recording, possibly split over several files.

    Parameters
    ----------
    path : output file (``.mcap``); its parent directory is created.
    split : when to split (default: never).
    chunk_size : close a chunk at this many uncompressed bytes.
    flush_period : close a chunk at least this often, s (bounds the loss on SIGKILL).
    opener : opens a file for writing (tests inject failing files); default exclusive create.
    clock : monotonic seconds (tests inject).
    """

    def __init__(self, path, split: SplitPolicy = SplitPolicy(), chunk_size: int = 1 << 20,
                 flush_period: float = 0.5, opener: Callable[[Path], BinaryIO] | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.base_path = Path(path)
        self.split = split
        self.chunk_size = chunk_size
        self.flush_period = flush_period
        self._splits = split.splits
        self._opener = opener or (lambda p: open(p, "xb"))
        self._clock = clock
        self._specs: list[ChannelSpec] = []
        self._channel_ids: dict[str, int] = {}  # topic -> id in the current file
        self.paths: list[Path] = []
        self.counts: dict[str, int] = {}
        self._file_first_log_time: int | None = None
        self._stream: BinaryIO | None = None
        self._writer: McapFile | None = None
        self._last_flush = self._clock()
        self._closed = False
        self._failed = False
        self._open_next()

    # -- files ---------------------------------------------------------------------------
    @property
    def current_path(self) -> Path:
        return self.paths[-1]

    def _open_next(self) -> None:
        path = split_file_name(self.base_path, len(self.paths)) if self.split.splits else self.base_path
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            if path.exists():
                raise BagWriteError(errno.EEXIST, f"{path}: already exists (refusing to overwrite)")
            stream = self._opener(path)
        except BagWriteError:
            raise
        except OSError as exc:
            raise BagWriteError(exc.errno, describe_os_error(exc, path)) from None
        self.paths.append(path)
        self._stream = stream
        self._guard(lambda: self._start_file(stream))

    def _start_file(self, stream: BinaryIO) -> None:
        self._writer = McapFile(stream, chunk_size=self.chunk_size, profile=PROFILE, library=LIBRARY)
        self._channel_ids = {}
        self._file_first_log_time = None
        for spec in self._specs:
            self._register(spec)
        self._writer.flush()

    def _guard(self, action):
        """Run a write; turn an OSError into BagWriteError and mark the writer failed."""
        self._check_not_failed()
        try:
            return action()
        except OSError as exc:
            raise self._failure(exc) from None

    def _check_not_failed(self) -> None:
        if self._failed:
            raise BagWriteError(errno.EIO, f"{self.current_path}: writer already failed")

    def _failure(self, exc: OSError) -> BagWriteError:
        """Mark the writer failed; the error to raise for ``exc``."""
        self._failed = True
        return BagWriteError(exc.errno, describe_os_error(exc, self.current_path))

    # -- channels and messages -----------------------------------------------------------
    def add_channel(self, spec: ChannelSpec) -> None:
        """Register a topic (schema + channel); later files of a split get it too."""
        if spec.topic in self._channel_ids:
            return
        self._specs.append(spec)
        self.counts.setdefault(spec.topic, 0)
        self._guard(lambda: self._register(spec))

    def _register(self, spec: ChannelSpec) -> None:
        schema_id = self._writer.register_schema(name=full_type_name(spec.type_name),
                                                 encoding=SCHEMA_ENCODING,
                                                 data=spec.definition.encode())
        metadata = {"offered_qos_profiles": spec.offered_qos_profiles}
        if spec.type_hash:
            metadata["topic_type_hash"] = spec.type_hash
        self._channel_ids[spec.topic] = self._writer.register_channel(
            topic=spec.topic, message_encoding=MESSAGE_ENCODING, schema_id=schema_id, metadata=metadata)

    def write(self, topic: str, log_time: int, publish_time: int, data: bytes, sequence: int = 0) -> None:
        """Add one CDR message (times in ns since the epoch) to the current chunk."""
        # The hot path of a recording (thousands of calls a second): no lambda, no _guard.
        if self._splits and self._should_split(log_time):
            self._roll_over()
        if self._failed:
            self._check_not_failed()
        try:
            self._writer.add_message(self._channel_ids[topic], log_time, publish_time, data, sequence & 0xFFFFFFFF)
        except OSError as exc:
            raise self._failure(exc) from None
        if self._file_first_log_time is None:
            self._file_first_log_time = log_time
        self.counts[topic] += 1

    def tick(self) -> None:
        """Close the open chunk if ``flush_period`` has passed since the last one (call often)."""
        now = self._clock()
        if now - self._last_flush >= self.flush_period:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and hand the bytes to the kernel."""
        self._last_flush = self._clock()
        self._guard(self._writer.flush)

    def _should_split(self, log_time: int) -> bool:
        if self._file_first_log_time is None:
            return False
        if self.split.max_duration > 0 and log_time - self._file_first_log_time >= self.split.max_duration * 1e9:
            return True
        return self.split.max_size > 0 and self._guard(self._stream.tell) >= self.split.max_size

    def _roll_over(self) -> None:
        self._finish_file()
        self._open_next()

    def _finish_file(self) -> None:
        def finish():
            self._writer.finish()
            self._stream.flush()
            os.fsync(self._stream.fileno()) if hasattr(self._stream, "fileno") else None
            self._stream.close()
        self._guard(finish)

    def close(self) -> None:
        """Write the summary and close the file. After a failure, just release the file."""
        if self._closed:
            return
        self._closed = True
        if self._failed:
            try:
                self._stream.close()
            except OSError:
                pass  # the bytes that did not fit are gone; what was flushed stays
            return
        self._finish_file()

    @property
    def message_count(self) -> int:
        """Messages written over all files so far."""
        return sum(self.counts.values())

    @property
    def size(self) -> int:
        """Bytes on disk over all files so far."""
        return sum(p.stat().st_size for p in self.paths if p.exists())
