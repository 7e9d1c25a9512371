"""
Writing MCAP files in the rosbag2 "ros2" profile, with timed chunk flushes and splitting.

No rclpy here: the recorder hands in channels (topic, type, schema text, QoS
YAML) and raw CDR messages. Guarantees:

- chunks are zstd-compressed (``McapFile``) and closed at least every ``flush_period`` seconds
  (and at ``chunk_size`` bytes), then handed to the kernel, so a SIGKILL loses at
  most about ``flush_period`` seconds of messages;
- ``close()`` writes the summary (statistics, chunk indexes, schemas, channels);
- ``BagWriter`` writes one file; ``BagDirectoryWriter`` a rosbag2 bag directory
  (``metadata.yaml`` + ``DIR_0.mcap``, ``DIR_1.mcap``, ...), split by duration or size
  as it goes, each file complete on its own (schemas, channels, summary);
- a write error (disk full, I/O error) raises ``BagWriteError`` naming the file;
  everything flushed before it stays readable (see ``reading.BagStream``).
"""
from __future__ import annotations

import errno
import io
import math
import os
import struct
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Callable

import yaml
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Schema, Statistics,
                          SummaryOffset)

from pam_bag.metadata import FileEntry, MetadataWriter, TopicEntry, data_file_name
from pam_bag.reading import BagError, BagStream
from pam_ros.schema import MESSAGE_ENCODING, SCHEMA_ENCODING, full_type_name

PROFILE = "ros2"
LIBRARY = "pam_bag"
MAGIC = b"\x89MCAP0\r\n"
# A Message record up to its data: opcode, record length, channel id, sequence, log time,
# publish time.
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


# rosbag2's mcap storage refuses smaller split sizes (get_minimum_split_file_size).
MIN_SPLIT_SIZE = 1024


@dataclass(frozen=True)
class SplitPolicy:
    """
    When a bag directory starts its next file (0 = never), as ``ros2 bag record -d / -b``.

    ``max_duration``: s from the file's first message (a message later than that starts
    the next file); ``max_size``: bytes of the file's written chunks (at least 1024).
    """

    max_duration: float = 0.0
    max_size: int = 0

    def __post_init__(self):
        if not (self.max_duration >= 0 and math.isfinite(self.max_duration)):
            raise ValueError(f"max_duration must be a finite number >= 0 s, "
                             f"not {self.max_duration}")
        if self.max_size < 0 or 0 < self.max_size < MIN_SPLIT_SIZE:
            raise ValueError(f"max_size must be 0 (no split) or at least {MIN_SPLIT_SIZE} bytes, "
                             f"not {self.max_size}")

    @property
    def splits(self) -> bool:
        return self.max_duration > 0 or self.max_size > 0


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
    """Encode a MessageIndex record from flat ``[log_time, offset, log_time, offset, ...]``."""
    size = 8 * len(entries)
    return (MESSAGE_INDEX_HEAD.pack(MESSAGE_INDEX_OPCODE, 6 + size, channel_id, size)
            + struct.pack(f"<{len(entries)}Q", *entries))


class McapFile:
    """
    An MCAP file written in zstd chunks: the records mcap's ``Writer`` writes, faster per message.

    mcap's Writer does much Python work per message (a Message object, six packs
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

    @property
    def size(self) -> int:
        """Bytes handed to the stream so far (grows at chunk boundaries)."""
        return self._offset

    @property
    def time_range(self) -> tuple[int, int] | None:
        """(first, last) log time of the messages in written chunks, ns; None before the first."""
        return self._time_range

    def topic_counts(self) -> dict[str, int]:
        """Messages per topic in written chunks (what a reader finds)."""
        topics = {channel.id: channel.topic for channel in self._channels}
        return {topics[cid]: count for cid, count in self._channel_counts.items()}

    def _add_record(self, record: bytes) -> None:
        self._records.append(record)
        self._records_size += len(record)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._add_record(encoded(schema))
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic,
                          message_encoding=message_encoding, schema_id=schema_id,
                          metadata=metadata)
        self._channels.append(channel)
        self._add_record(encoded(channel))
        return channel.id

    def add_message(self, channel_id: int, log_time: int, publish_time: int, data: bytes,
                    sequence: int) -> None:
        """Add one message (``sequence`` < 2**32) to the chunk; close the chunk once it is full."""
        index = self._indexes.get(channel_id)
        if index is None:
            index = self._indexes[channel_id] = []
        index.append(log_time)
        index.append(self._records_size)
        records = self._records
        records.append(MESSAGE_HEAD.pack(MESSAGE_OPCODE, MESSAGE_FIELDS_SIZE + len(data),
                                         channel_id, sequence, log_time, publish_time))
        records.append(data)
        self._records_size += MESSAGE_HEAD.size + len(data)
        if self._records_size > self._chunk_size:
            self.close_chunk()

    def close_chunk(self) -> None:
        """Compress and write the chunk in progress and its message indexes (if any messages)."""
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
                                 message_index_offsets=index_offsets,
                                 message_index_length=len(index_bytes),
                                 compression="zstd", compressed_size=len(compressed),
                                 uncompressed_size=len(data))
        self._write(chunk + index_bytes)
        self._chunk_indexes.append(chunk_index)
        for channel_id, entries in self._indexes.items():
            counted = self._channel_counts.get(channel_id, 0)
            self._channel_counts[channel_id] = counted + len(entries) // 2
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
                                attachment_count=0, metadata_count=0,
                                chunk_count=len(self._chunk_indexes),
                                message_start_time=start, message_end_time=end,
                                channel_message_counts=dict(self._channel_counts))
        groups = [(Opcode.SCHEMA, self._schemas), (Opcode.CHANNEL, self._channels),
                  (Opcode.STATISTICS, [statistics]), (Opcode.CHUNK_INDEX, self._chunk_indexes)]
        summary_start = self._offset
        summary, offsets = b"", []
        for opcode, records in groups:
            group = b"".join(encoded(record) for record in records)
            if group:
                offsets.append(SummaryOffset(group_opcode=opcode,
                                             group_start=summary_start + len(summary),
                                             group_length=len(group)))
                summary += group
        summary_offset_start = summary_start + len(summary)
        summary += b"".join(encoded(offset) for offset in offsets)
        # The footer's CRC covers the summary and the footer's fields before the CRC.
        footer_fields = struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start,
                                    summary_offset_start)
        summary_crc = zlib.crc32(footer_fields, zlib.crc32(summary))
        footer = Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                        summary_crc=summary_crc)
        self._write(summary + encoded(footer) + MAGIC)
        self._stream.flush()


NEVER = 1 << 63  # a split trigger that never fires (beyond any log time or file size)


class BagWriter:
    """
    One recording in one MCAP file (``BagDirectoryWriter``: a bag directory, split as it goes).

    Parameters
    ----------
    path : output file (``.mcap``); its parent directory is created; never overwritten.
    chunk_size : close a chunk at this many uncompressed bytes.
    flush_period : close a chunk at least this often, s (bounds the loss on SIGKILL).
    opener : opens a file for writing (tests inject failing files); default exclusive create.
    clock : monotonic seconds (tests inject).

    """

    def __init__(self, path, chunk_size: int = 1 << 20, flush_period: float = 0.5,
                 opener: Callable[[Path], BinaryIO] | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.chunk_size = chunk_size
        self.flush_period = flush_period
        self._opener = opener or (lambda p: open(p, "xb"))
        self._clock = clock
        self._specs: list[ChannelSpec] = []
        self._channel_ids: dict[str, int] = {}  # topic -> id in the current file
        self.paths: list[Path] = []
        self.counts: dict[str, int] = {}
        self._stream: BinaryIO | None = None
        self._writer: McapFile | None = None   # None once the current file is finished
        self._last_flush = self._clock()
        self._closed = False
        self._failed = False
        # What makes write() start the next file; checked on every message, so plain ints.
        self._split_after_ns = NEVER
        self._split_size = NEVER
        self._file_empty = True
        self._open(Path(path))

    # -- files ---------------------------------------------------------------------------
    @property
    def current_path(self) -> Path:
        return self.paths[-1]

    def _open(self, path: Path) -> None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            if path.exists():
                raise BagWriteError(errno.EEXIST,
                                    f"{path}: already exists (refusing to overwrite)")
            stream = self._opener(path)
        except BagWriteError:
            raise
        except OSError as exc:
            raise BagWriteError(exc.errno, describe_os_error(exc, path)) from None
        self.paths.append(path)
        self._stream = stream
        self._file_empty = True
        self._split_after_ns = NEVER
        try:
            self._guard(lambda: self._start_file(stream))
        except BagWriteError:
            self._discard_unstarted(path)
            raise

    def _discard_unstarted(self, path: Path) -> None:
        """Keep a file whose header could not be written: a plain file keeps what it has."""

    def _start_file(self, stream: BinaryIO) -> None:
        self._writer = McapFile(stream, chunk_size=self.chunk_size, profile=PROFILE,
                                library=LIBRARY)
        self._channel_ids = {}
        for spec in self._specs:
            self._register(spec)
        self._writer.flush()

    def _guard(self, action, path: Path | None = None):
        """Run a write; turn an OSError into BagWriteError and mark the writer failed."""
        self._check_not_failed()
        try:
            return action()
        except OSError as exc:
            raise self._failure(exc, path) from None

    def _check_not_failed(self) -> None:
        if self._failed:
            raise BagWriteError(errno.EIO, f"{self.current_path}: writer already failed")

    def _failure(self, exc: OSError, path: Path | None = None) -> BagWriteError:
        """Mark the writer failed; return the error for ``exc`` (on ``path``, else the file)."""
        self._failed = True
        return BagWriteError(exc.errno, describe_os_error(exc, path or self.current_path))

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
            topic=spec.topic, message_encoding=MESSAGE_ENCODING, schema_id=schema_id,
            metadata=metadata)

    def write(self, topic: str, log_time: int, publish_time: int, data: bytes,
              sequence: int = 0) -> None:
        """Add one CDR message (times in ns since the epoch) to the current chunk."""
        # The hot path of a recording (thousands of calls a second): no lambda, no _guard.
        if self._failed:
            self._check_not_failed()
        if log_time > self._split_after_ns or self._writer.size >= self._split_size:
            self._roll_over(log_time)
        try:
            self._writer.add_message(self._channel_ids[topic], log_time, publish_time, data,
                                     sequence & 0xFFFFFFFF)
        except OSError as exc:
            raise self._failure(exc) from None
        if self._file_empty:
            self._first_message(log_time)
        self.counts[topic] += 1

    def _first_message(self, log_time: int) -> None:
        """Note that the current file got its first message (at ``log_time``)."""
        self._file_empty = False

    def _roll_over(self, log_time: int) -> None:
        """Start the next file at a message of ``log_time`` (only bag directories split)."""
        raise AssertionError("a single-file BagWriter never splits")

    def tick(self) -> None:
        """Close the open chunk if ``flush_period`` has passed since the last one (call often)."""
        now = self._clock()
        if now - self._last_flush >= self.flush_period:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and hand the bytes to the kernel."""
        self._last_flush = self._clock()
        self._guard(self._writer.flush)

    def _finish_file(self) -> McapFile:
        """Summary, footer, fsync, close; returns the finished file's writer (for its figures)."""
        writer = self._writer

        def finish():
            writer.finish()
            self._stream.flush()
            try:
                fileno = self._stream.fileno()
            except (AttributeError, io.UnsupportedOperation):  # not a real file (tests)
                fileno = None
            if fileno is not None:
                os.fsync(fileno)
            self._stream.close()
        self._guard(finish)
        self._writer = None
        return writer

    def close(self) -> None:
        """Write the summary and close the file. After a failure, just release the file."""
        if self._closed:
            return
        self._closed = True
        if self._failed:
            self._release()
            return
        self._finish_file()

    def _release(self) -> None:
        try:
            self._stream.close()
        except OSError:
            pass  # the bytes that did not fit are gone; what was flushed stays

    def discard(self) -> None:
        """Close and delete what was written: for a recording that never started (no messages)."""
        try:
            self.close()
        except BagWriteError:
            pass
        for path in self.paths:
            try:
                path.unlink(missing_ok=True)
            except OSError:
                pass

    @property
    def message_count(self) -> int:
        """Messages written over all files so far."""
        return sum(self.counts.values())

    @property
    def size(self) -> int:
        """Bytes on disk over all files so far."""
        return sum(p.stat().st_size for p in self.paths if p.exists())

    @property
    def location(self) -> Path:
        """Return what the recording is: the file."""
        return self.paths[0]


def readable_entry(path: Path) -> tuple[FileEntry, dict[str, int]]:
    """Read a data file's figures as a reader finds them (one pass): entry, topic counts."""
    counts: dict[str, int] = {}
    first = last = None
    try:
        for message in BagStream(path):
            counts[message.topic] = counts.get(message.topic, 0) + 1
            first = message.log_time if first is None else min(first, message.log_time)
            last = message.log_time if last is None else max(last, message.log_time)
    except BagError:
        pass  # nothing readable
    start = first or 0
    return FileEntry(path.name, start, (last or start) - start, sum(counts.values())), counts


class BagDirectoryWriter(BagWriter):
    """
    A rosbag2 bag directory: ``DIR/metadata.yaml`` and ``DIR/DIR_0.mcap``, ``DIR_1.mcap``, ...

    With ``split`` set, the file in progress is finished (summary and all, fsynced)
    and the next one started at the first message more than ``max_duration`` s after
    the file's first one, or once the file's written chunks reach ``max_size`` bytes
    (so a file can pass it by up to a chunk); the message that triggers the split is
    the new file's first, so none is lost or written twice. ``metadata.yaml`` is
    valid from the start and replaced at the bag's first message, at each split
    (finished files with their final figures; the new file listed with its start
    time) and at ``close``: a recorder killed at any moment leaves a bag that lists
    every data file. After a write error (disk full) ``close`` still tries to record
    the failing file's readable figures; if even that does not fit, the previous
    metadata.yaml stays, listing every file.

    Parameters
    ----------
    directory : the bag directory; created; refused if it exists and is not empty.
    split : when to start the next file (default: never, one file ``DIR_0.mcap``).
    on_new_file : called with the path of each file started after the first.
    Others as ``BagWriter``.

    """

    def __init__(self, directory, split: SplitPolicy = SplitPolicy(), chunk_size: int = 1 << 20,
                 flush_period: float = 0.5, opener: Callable[[Path], BinaryIO] | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 on_new_file: Callable[[Path], None] | None = None):
        self.directory = Path(directory)
        self.split = split
        self.on_new_file = on_new_file
        self._metadata = MetadataWriter(self.directory)
        self._qos: dict[str, list] = {}             # topic -> offered profiles, parsed once
        self._finished_counts: dict[str, int] = {}  # per topic, over the finished files
        self._open_start_ns = 0
        self._bag_started = False
        self._stream = None
        self.paths = []
        self._created_directory = self._create_directory()
        try:
            super().__init__(self.directory / data_file_name(self.directory, 0),
                             chunk_size=chunk_size, flush_period=flush_period, opener=opener,
                             clock=clock)
            self._split_size = split.max_size or NEVER
            self._write_metadata()
        except BagWriteError:
            self._remove_partial_bag()
            raise

    def _create_directory(self) -> bool:
        """Create the bag directory; True if it did not exist."""
        directory = self.directory
        try:
            if directory.exists():
                if not directory.is_dir() or any(directory.iterdir()):
                    raise BagWriteError(errno.EEXIST, f"{directory}: already exists (refusing "
                                        "to overwrite; a bag directory must be new or empty)")
                return False
            directory.mkdir(parents=True)
            return True
        except BagWriteError:
            raise
        except OSError as exc:
            raise BagWriteError(exc.errno, describe_os_error(exc, directory)) from None

    def _remove_partial_bag(self) -> None:
        """Remove a bag that could not start (or is discarded): leave nothing behind."""
        if self._stream is not None:
            self._release()
        for path in (*self.paths, self._metadata.path):
            try:
                path.unlink(missing_ok=True)
            except OSError:
                pass
        if self._created_directory:
            try:
                self.directory.rmdir()
            except OSError:
                pass

    def discard(self) -> None:
        try:
            self.close()
        except BagWriteError:
            pass
        self._remove_partial_bag()

    def _discard_unstarted(self, path: Path) -> None:
        """Drop a data file whose header did not fit: it is not part of the bag."""
        self._release()
        self._writer = None
        self.paths.pop()
        try:
            path.unlink(missing_ok=True)
        except OSError:
            pass

    @property
    def location(self) -> Path:
        """Return what the recording is: the bag directory."""
        return self.directory

    # -- metadata ------------------------------------------------------------------------
    def add_channel(self, spec: ChannelSpec) -> None:
        if spec.topic not in self._qos:
            try:
                profiles = yaml.safe_load(spec.offered_qos_profiles or "[]")
            except yaml.YAMLError:
                profiles = []
            self._qos[spec.topic] = profiles if isinstance(profiles, list) else []
        super().add_channel(spec)

    def _topics(self, extra: dict[str, int] | None = None) -> list[TopicEntry]:
        extra = extra or {}
        return [TopicEntry(spec.topic, spec.type_name, self._qos.get(spec.topic, []),
                           spec.type_hash,
                           self._finished_counts.get(spec.topic, 0) + extra.get(spec.topic, 0))
                for spec in self._specs]

    def _write_metadata(self) -> None:
        """metadata.yaml: the finished files and the open one (count 0 until it is finished)."""
        open_file = FileEntry(self.current_path.name, self._open_start_ns)
        self._guard(lambda: self._metadata.update(open_file, self._topics()), self._metadata.path)

    def _finish_current(self) -> None:
        """Finish the file in progress and record its final figures."""
        writer = self._finish_file()
        start, end = writer.time_range or (0, 0)
        counts = writer.topic_counts()
        for topic, count in counts.items():
            self._finished_counts[topic] = self._finished_counts.get(topic, 0) + count
        self._metadata.finish_file(FileEntry(self.current_path.name, start, end - start,
                                             sum(counts.values())))

    # -- splitting -----------------------------------------------------------------------
    def _first_message(self, log_time: int) -> None:
        self._file_empty = False
        self._open_start_ns = log_time
        if self.split.max_duration > 0:
            self._split_after_ns = log_time + int(round(self.split.max_duration * 1e9))
        if not self._bag_started:  # the bag's starting time is known from now on
            self._bag_started = True
            self._write_metadata()

    def _roll_over(self, log_time: int) -> None:
        self._finish_current()
        path = self.directory / data_file_name(self.directory, len(self.paths))
        self._open(path)
        self._open_start_ns = log_time
        try:
            self._write_metadata()
        except BagWriteError:
            self._discard_unstarted(path)  # unlisted and empty: not part of the bag
            raise
        if self.on_new_file is not None:
            self.on_new_file(path)

    def close(self) -> None:
        """
        Finish the last file and write the final metadata.yaml.

        After a failure: release the file, then try to record what a reader finds in it.
        """
        if self._closed:
            return
        self._closed = True
        if not self._failed:
            self._finish_current()
            self._guard(lambda: self._metadata.update(None, self._topics()), self._metadata.path)
            return
        if self._writer is None:  # failed between two files: every listed file is finished
            self._try_metadata(None, self._topics())
            return
        self._release()
        entry, counts = readable_entry(self.current_path)
        self._try_metadata(entry, self._topics(counts))

    def _try_metadata(self, open_file: FileEntry | None, topics: list[TopicEntry]) -> None:
        try:
            self._metadata.update(open_file, topics)
        except OSError:
            pass  # e.g. still no space: the last update's metadata.yaml stays, listing every file

    @property
    def size(self) -> int:
        """Bytes on disk: the data files and metadata.yaml."""
        extra = self._metadata.path.stat().st_size if self._metadata.path.exists() else 0
        return super().size + extra
