"""Writing MCAP files in the rosbag2 "ros2" profile, with timed chunk flushes and splitting.

No rclpy here: the recorder hands in channels (topic, type, schema text, QoS
YAML) and raw CDR messages. Guarantees:

- chunks are zstd-compressed and closed at least every ``flush_period`` seconds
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
import time
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Callable

from mcap.writer import CompressionType, Writer

from pam_bag.schema import MESSAGE_ENCODING, SCHEMA_ENCODING, full_type_name

PROFILE = "ros2"
LIBRARY = "pam_bag"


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
        self._opener = opener or (lambda p: open(p, "xb"))
        self._clock = clock
        self._specs: list[ChannelSpec] = []
        self._channel_ids: dict[str, int] = {}  # topic -> id in the current file
        self.paths: list[Path] = []
        self.message_count = 0
        self.counts: dict[str, int] = {}
        self._file_first_log_time: int | None = None
        self._stream: BinaryIO | None = None
        self._writer: Writer | None = None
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
        self._writer = Writer(stream, chunk_size=self.chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._channel_ids = {}
        self._file_first_log_time = None
        for spec in self._specs:
            self._register(spec)
        self._writer.flush()

    def _guard(self, action):
        """Run a write; turn an OSError into BagWriteError and mark the writer failed."""
        if self._failed:
            raise BagWriteError(errno.EIO, f"{self.current_path}: writer already failed")
        try:
            return action()
        except OSError as exc:
            self._failed = True
            raise BagWriteError(exc.errno, describe_os_error(exc, self.current_path)) from None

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
        if self._should_split(log_time):
            self._roll_over()
        channel_id = self._channel_ids[topic]
        self._guard(lambda: self._writer.add_message(channel_id=channel_id, log_time=log_time, data=data,
                                                     publish_time=publish_time,
                                                     sequence=sequence & 0xFFFFFFFF))
        if self._file_first_log_time is None:
            self._file_first_log_time = log_time
        self.message_count += 1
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
        if not self.split.splits or self._file_first_log_time is None:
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
    def size(self) -> int:
        """Bytes on disk over all files so far."""
        return sum(p.stat().st_size for p in self.paths if p.exists())
