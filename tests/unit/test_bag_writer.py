"""pam_bag.writer and pam_bag.reading: profile, timed chunks, errors, truncated files (bag
directories and splitting: test_bag_directory.py)."""
from __future__ import annotations

import errno
import io
import struct
import subprocess
import uuid

import pytest
import zstandard
from mcap.reader import make_reader
from mcap.records import Chunk, MessageIndex
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64

from pam_bag.reading import BagError, BagStream
from pam_bag.synthetic import channel_spec, write_run
from pam_bag.writer import BagWriteError, BagWriter


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def write_floats(writer, start, count, topic="/x", step_ns=1_000_000):
    for k in range(start, start + count):
        writer.write(topic, k * step_ns, k * step_ns + 1, serialize_message(Float64(data=float(k))))


def decoded(path):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(c.topic, s.name, m.log_time, d) for s, c, m, d in reader.iter_decoded_messages()]


def test_file_is_ros2_profile_with_summary_qos_and_decodes_with_mcap_ros2(tmp_path):
    path = tmp_path / "run.mcap"
    write_run(path, seconds=1.0)
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
    assert summary.statistics.message_count == 500
    assert {c.topic for c in summary.channels.values()} >= {"/tracker/reference", "/sim/joint_states"}
    assert all(c.message_encoding == "cdr" and "offered_qos_profiles" in c.metadata for c in summary.channels.values())
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
    messages = decoded(path)
    assert len(messages) == 500
    js = next(d for topic, _, _, d in messages if topic == "/sim/joint_states")
    assert list(js.name) == ["muscle", "elbow"]
    assert next(s for topic, s, _, _ in messages if topic == "/sim/joint_states") == "sensor_msgs/msg/JointState"


def test_indexes_statistics_and_crcs_describe_the_messages(tmp_path):
    path = tmp_path / "indexed.mcap"
    writer = BagWriter(path, chunk_size=1500)
    writer.add_channel(channel_spec("/x", "std_msgs/msg/Float64"))
    writer.add_channel(channel_spec("/y", "std_msgs/msg/Float64"))
    for k in range(300):
        writer.write("/x" if k % 3 else "/y", 1000 + k * 10, 1000 + k * 10 - 1, serialize_message(Float64(data=k)), k)
    writer.close()
    data = path.read_bytes()
    with open(path, "rb") as f:
        records = list(StreamReader(f, emit_chunks=True, validate_crcs=True).records)  # chunk and summary CRCs
    chunks = [r for r in records if isinstance(r, Chunk)]
    assert len(chunks) > 3
    # Each chunk's message indexes follow it and point at its Message records (opcode 5, log time).
    checked = 0
    for position, record in enumerate(records):
        if isinstance(record, MessageIndex):
            chunk = next(r for r in reversed(records[:position]) if isinstance(r, Chunk))
            body = zstandard.decompress(chunk.data, max_output_size=chunk.uncompressed_size)
            for log_time, offset in record.records:
                channel_id, sequence, stamp = struct.unpack_from("<HIQ", body, offset + 9)
                assert (body[offset], channel_id, stamp) == (5, record.channel_id, log_time)
                assert sequence == (log_time - 1000) // 10
                checked += 1
    assert checked == 300
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    stats = summary.statistics
    assert (stats.message_count, stats.message_start_time, stats.message_end_time) == (300, 1000, 1000 + 2990)
    assert sorted(stats.channel_message_counts.values()) == [100, 200]
    assert stats.chunk_count == len(chunks) == len(summary.chunk_indexes)
    for index in summary.chunk_indexes:
        assert data[index.chunk_start_offset] == 0x06  # a Chunk record starts there
        assert all(data[offset] == 0x07 for offset in index.message_index_offsets.values())
        assert index.message_start_time <= index.message_end_time


def test_chunks_reach_the_disk_on_time_without_close(tmp_path):
    clock = FakeClock()
    path = tmp_path / "live.mcap"
    writer = BagWriter(path, flush_period=0.5, clock=clock)
    writer.add_channel(channel_spec("/x", "std_msgs/msg/Float64"))
    write_floats(writer, 0, 100)
    writer.tick()  # not yet due: still in memory
    assert len(list(BagStream(path))) == 0
    clock.now = 0.6
    writer.tick()
    write_floats(writer, 100, 50)  # in the open chunk: what a SIGKILL now would lose
    stream = BagStream(path)
    values = [m.log_time for m in stream]
    assert values == [k * 1_000_000 for k in range(100)]
    assert stream.truncated  # no summary yet
    writer.close()
    assert len(decoded(path)) == 150


def test_refuses_to_overwrite_and_reports_unwritable_paths(tmp_path):
    existing = tmp_path / "old.mcap"
    existing.write_bytes(b"keep me")
    with pytest.raises(BagWriteError, match="already exists"):
        BagWriter(existing)
    assert existing.read_bytes() == b"keep me"
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("x")
    with pytest.raises(BagWriteError, match="file"):
        BagWriter(not_a_dir / "run.mcap")
    with pytest.raises(BagWriteError, match="/proc"):
        BagWriter("/proc/pam_bag_test.mcap")


class FillingFile(io.BytesIO):
    """A file that takes ``capacity`` bytes, then fails like a full disk; keeps what fitted."""

    def __init__(self, path, capacity):
        super().__init__()
        self.path, self.capacity = path, capacity

    def write(self, data):
        room = self.capacity - self.tell()
        if len(data) > room:
            super().write(bytes(data[:max(room, 0)]))
            self.path.write_bytes(self.getvalue())
            raise OSError(errno.ENOSPC, "No space left on device")
        n = super().write(data)
        self.path.write_bytes(self.getvalue())
        return n


def test_full_disk_is_a_clear_error_and_keeps_flushed_chunks(tmp_path):
    path = tmp_path / "full.mcap"
    clock = FakeClock()
    writer = BagWriter(path, flush_period=0.5, clock=clock, opener=lambda p: FillingFile(p, 20_000))
    writer.add_channel(channel_spec("/x", "std_msgs/msg/Float64"))
    written = 0
    with pytest.raises(BagWriteError, match="disk full") as info:
        for block in range(1000):
            write_floats(writer, block * 50, 50)
            written = (block + 1) * 50
            clock.now += 0.6
            writer.tick()
    assert str(path) in str(info.value)
    writer.close()  # releases the file without raising
    kept = [m.log_time for m in BagStream(path)]
    assert 0 < len(kept) <= written
    assert kept == [k * 1_000_000 for k in range(len(kept))]  # a clean prefix, nothing garbled


def test_full_tmpfs(tmp_path):
    mount_point = tmp_path / f"tiny-{uuid.uuid4().hex[:6]}"
    mount_point.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=200k", "tmpfs", str(mount_point)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root); the simulated full disk covers this path")
    try:
        writer = BagWriter(mount_point / "run.mcap", chunk_size=4096)
        writer.add_channel(channel_spec("/x", "std_msgs/msg/Float64"))
        with pytest.raises(BagWriteError, match="disk full"):
            for block in range(2000):
                write_floats(writer, block * 100, 100)
                writer.flush()
        writer.close()
        assert len(list(BagStream(mount_point / "run.mcap"))) > 1000
    finally:
        # lazy: a file still open on it (a failed assertion above) must not leave the mount behind
        subprocess.run(["umount", "-l", str(mount_point)], check=False)


@pytest.mark.parametrize("keep_fraction", [0.2, 0.5, 0.7])
def test_truncated_file_reads_up_to_its_last_readable_message(tmp_path, keep_fraction):
    path = tmp_path / "full.mcap"
    writer = BagWriter(path, chunk_size=2000)
    writer.add_channel(channel_spec("/x", "std_msgs/msg/Float64"))
    write_floats(writer, 0, 1000)
    writer.close()
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:int(len(data) * keep_fraction)])
    stream = BagStream(cut)
    times = [m.log_time for m in stream]
    assert stream.truncated
    assert 0 < len(times) < 1000
    assert times == [k * 1_000_000 for k in range(len(times))]


def test_not_mcap_and_missing_files_are_errors(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not mcap at all")
    with pytest.raises(BagError, match="not an MCAP file"):
        list(BagStream(junk))
    with pytest.raises(BagError, match="no such file"):
        BagStream(tmp_path / "absent.mcap")
