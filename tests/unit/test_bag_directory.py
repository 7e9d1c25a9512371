"""Bag directories (rosbag2 layout): splitting, metadata.yaml, reading back, full disk, bad
input."""
from __future__ import annotations

import errno
import io
import subprocess
import uuid
from collections import Counter

import pytest
import yaml
from mcap.reader import make_reader
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Float64

from pam_bag import info, metadata
from pam_bag.metadata import (FileEntry, MetadataWriter, TopicEntry, parse_metadata,
                              render_metadata, resolve_bag)
from pam_bag.reading import BagError, BagStream
from pam_bag.synthetic import channel_spec
from pam_bag.writer import BagDirectoryWriter, BagWriteError, SplitPolicy

T0_NS = 1_700_000_000_000_000_000
STEP_NS = 1_000_000  # 1 kHz

# rosbag2 Jazzy's BagMetadata encoding (rosbag2_storage/yaml.hpp), in its order.
ROSBAG2_KEYS = ["version", "storage_identifier", "duration", "starting_time", "message_count",
                "topics_with_message_count", "compression_format", "compression_mode",
                "relative_file_paths", "files", "custom_data", "ros_distro"]
TOPIC_METADATA_KEYS = ["name", "type", "serialization_format", "offered_qos_profiles",
                       "type_description_hash"]
FILE_KEYS = ["path", "starting_time", "duration", "message_count"]


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def write_counter(writer, start, count, topics=("/x",)):
    """Message k on each topic: data = k, log time T0 + k ms, sequence k."""
    for k in range(start, start + count):
        for topic in topics:
            writer.write(topic, T0_NS + k * STEP_NS, T0_NS + k * STEP_NS - 1,
                         serialize_message(Float64(data=float(k))), k)


def new_writer(path, topics=("/x",), **kwargs):
    writer = BagDirectoryWriter(path, **kwargs)
    for topic in topics:
        writer.add_channel(channel_spec(topic, "std_msgs/msg/Float64"))
    return writer


def values(path, topic="/x"):
    """(data, sequence, log_time) of every readable message on ``topic`` in one file."""
    out = []
    for m in BagStream(path, topics={topic}):
        out.append((deserialize_message(m.data, Float64).data, m.log_time))
    return out


def metadata_doc(directory):
    return yaml.safe_load((directory / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


def test_split_by_duration_writes_a_rosbag2_bag_directory(tmp_path):
    bag = tmp_path / "run"
    writer = new_writer(bag, topics=("/x", "/y"), split=SplitPolicy(max_duration=0.1))
    write_counter(writer, 0, 350, topics=("/x", "/y"))
    writer.close()
    names = ["run_0.mcap", "run_1.mcap", "run_2.mcap", "run_3.mcap"]
    assert sorted(p.name for p in bag.iterdir()) == sorted(names + ["metadata.yaml"])
    assert [p.name for p in writer.paths] == names

    # Each file complete on its own: summary, statistics, schemas and channels of both topics.
    per_file = []
    for path in writer.paths:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None and {c.topic for c in summary.channels.values()} == {"/x", "/y"}
        per_file.append(summary.statistics)
    # 0.1 s after a file's first message (0, 101, 202 ms...), the next message starts a new file.
    assert [s.message_count for s in per_file] == [202, 202, 202, 94]
    # Nothing lost or written twice at the splits: the counter runs on across files.
    got = [v for path in writer.paths for v, _ in values(path)]
    assert got == [float(k) for k in range(350)]

    doc = metadata_doc(bag)
    assert list(doc) == ROSBAG2_KEYS
    assert (doc["version"], doc["storage_identifier"], doc["ros_distro"]) == (9, "mcap", "jazzy")
    assert doc["compression_format"] == "" and doc["compression_mode"] == ""
    assert doc["relative_file_paths"] == names
    assert doc["message_count"] == 700
    assert doc["starting_time"] == {"nanoseconds_since_epoch": T0_NS}
    assert doc["duration"] == {"nanoseconds": 349 * STEP_NS}
    for entry, stats, name in zip(doc["files"], per_file, names):
        assert list(entry) == FILE_KEYS and entry["path"] == name
        assert entry["message_count"] == stats.message_count
        assert entry["starting_time"]["nanoseconds_since_epoch"] == stats.message_start_time
        duration = stats.message_end_time - stats.message_start_time
        assert entry["duration"]["nanoseconds"] == duration
        assert entry["duration"]["nanoseconds"] <= 100_000_000
    topics = {t["topic_metadata"]["name"]: t for t in doc["topics_with_message_count"]}
    assert set(topics) == {"/x", "/y"} and all(t["message_count"] == 350 for t in topics.values())
    meta = topics["/x"]["topic_metadata"]
    assert list(meta) == TOPIC_METADATA_KEYS
    assert meta["type"] == "std_msgs/msg/Float64" and meta["serialization_format"] == "cdr"
    # v9: a sequence of mappings with string policies (not v8's YAML-in-a-string).
    assert meta["offered_qos_profiles"][0]["reliability"] == "reliable"
    assert meta["offered_qos_profiles"][0]["durability"] == "volatile"


def test_split_by_size_keeps_every_message(tmp_path):
    writer = new_writer(tmp_path / "big", split=SplitPolicy(max_size=4096), chunk_size=1024)
    write_counter(writer, 0, 3000)
    writer.close()
    assert len(writer.paths) > 3
    got = [v for path in writer.paths for v, _ in values(path)]
    assert got == [float(k) for k in range(3000)]
    for path in writer.paths[:-1]:
        # Checked at chunk boundaries: a file passes the limit by at most a chunk and its summary.
        assert 4096 <= path.stat().st_size < 4096 + 1024 + 4096
    assert sum(f["message_count"] for f in metadata_doc(tmp_path / "big")["files"]) == 3000


def test_a_long_split_recording_keeps_its_files_in_order(tmp_path):
    bag = tmp_path / "long"
    writer = new_writer(bag, split=SplitPolicy(max_duration=0.009))  # 10 messages a file
    write_counter(writer, 0, 600)
    writer.close()
    names = [f"long_{k}.mcap" for k in range(60)]
    doc = metadata_doc(bag)
    # In split order (long_10 after long_9, not after long_1), which is what play follows.
    assert doc["relative_file_paths"] == names
    assert [p.name for p in resolve_bag(bag).files] == names
    assert [f["message_count"] for f in doc["files"]] == [10] * 60
    got = [v for path in resolve_bag(bag).files for v, _ in values(path)]
    assert got == [float(k) for k in range(600)]


def test_without_split_it_is_one_data_file(tmp_path):
    writer = new_writer(tmp_path / "one")
    write_counter(writer, 0, 100)
    writer.close()
    assert [p.name for p in writer.paths] == ["one_0.mcap"]
    assert metadata_doc(tmp_path / "one")["message_count"] == 100


def test_metadata_is_valid_while_recording_so_a_killed_recorder_leaves_a_bag(tmp_path):
    bag = tmp_path / "live"
    clock = FakeClock()
    writer = new_writer(bag, split=SplitPolicy(max_duration=0.1), clock=clock)
    # Before any message: already a bag (one empty file listed).
    doc = metadata_doc(bag)
    assert doc["relative_file_paths"] == ["live_0.mcap"] and doc["message_count"] == 0
    write_counter(writer, 0, 250)          # files 0 and 1 finished, file 2 open
    clock.now = 1.0
    writer.tick()                           # file 2's first chunk reaches the disk
    doc = metadata_doc(bag)                 # as a SIGKILL now would leave it
    assert doc["relative_file_paths"] == ["live_0.mcap", "live_1.mcap", "live_2.mcap"]
    assert [f["message_count"] for f in doc["files"]] == [101, 101, 0]
    assert doc["files"][2]["starting_time"]["nanoseconds_since_epoch"] == T0_NS + 202 * STEP_NS

    assert [p.name for p in resolve_bag(bag).files] == doc["relative_file_paths"]
    described = info.bag_info(bag)          # the writer is abandoned, not closed
    assert described.message_count == 250 and not described.has_summary
    assert described.files[2].message_count == 48 and not described.files[2].has_summary
    assert all(f.has_summary for f in described.files[:2])
    assert "metadata.yaml counts 202 messages, the files hold 250" in described.note
    writer.close()
    assert info.bag_info(bag).has_summary and metadata_doc(bag)["message_count"] == 250


def test_updates_render_each_finished_file_once(tmp_path, monkeypatch):
    """A long split recording: each update joins cached text; no file is re-rendered or re-read."""
    rendered = []
    original = metadata._file_entry_text
    monkeypatch.setattr(metadata, "_file_entry_text",
                        lambda entry: rendered.append(entry.path) or original(entry))
    writer = MetadataWriter(tmp_path)
    topics = [TopicEntry("/x", "std_msgs/msg/Float64")]
    for k in range(300):
        writer.finish_file(FileEntry(f"b_{k}.mcap", T0_NS + k * 10**9, 10**9 - 1, 5))
        writer.update(FileEntry(f"b_{k + 1}.mcap", T0_NS + (k + 1) * 10**9), topics)
    # Each finished file rendered once when it finished, each open file once when it was listed.
    assert len(rendered) == 600 and max(Counter(rendered).values()) == 2
    doc = metadata_doc(tmp_path)
    assert len(doc["files"]) == 301 and doc["message_count"] == 1500


def test_rendered_metadata_reads_back_and_quotes_odd_names():
    files = [FileEntry("2024 run: x_0.mcap", T0_NS, 5, 3)]
    topics = [TopicEntry("/a", "std_msgs/msg/Float64", [{"history": "keep_last", "depth": 10}],
                         "RIHS01_ab", 3),
              TopicEntry("/yes", "std_msgs/msg/Float64")]
    text = render_metadata(files, topics)
    doc = yaml.safe_load(text)["rosbag2_bagfile_information"]
    assert doc["relative_file_paths"] == ["2024 run: x_0.mcap"]
    assert doc["topics_with_message_count"][1]["topic_metadata"]["name"] == "/yes"
    first = doc["topics_with_message_count"][0]["topic_metadata"]
    assert first["type_description_hash"] == "RIHS01_ab"
    parsed = parse_metadata(text, "m.yaml")
    assert parsed.message_count == 3 and parsed.files == files
    assert parsed.topic_counts == {"/a": 3, "/yes": 0}


def test_refuses_an_existing_bag_but_takes_an_empty_directory(tmp_path):
    old = tmp_path / "old"
    old.mkdir()
    (old / "metadata.yaml").write_text("keep me")
    with pytest.raises(BagWriteError, match="already exists"):
        BagDirectoryWriter(old)
    assert (old / "metadata.yaml").read_text() == "keep me" and len(list(old.iterdir())) == 1
    empty = tmp_path / "empty"
    empty.mkdir()
    writer = BagDirectoryWriter(empty)
    writer.close()
    assert (empty / "empty_0.mcap").is_file()
    with pytest.raises(ValueError, match="1024"):
        SplitPolicy(max_size=100)


class Disk:
    """Files that share ``capacity`` bytes, then fail like a full disk, keeping what fitted."""

    def __init__(self, capacity):
        self.free = capacity

    def open(self, path):
        return DiskFile(path, self)


class DiskFile(io.BytesIO):
    def __init__(self, path, disk):
        super().__init__()
        self.path, self.disk = path, disk
        path.write_bytes(b"")

    def write(self, data):
        fits = min(len(data), self.disk.free)
        super().write(bytes(data[:fits]))
        self.disk.free -= fits
        self.path.write_bytes(self.getvalue())
        if fits < len(data):
            raise OSError(errno.ENOSPC, "No space left on device")
        return fits


@pytest.mark.parametrize("capacity", [9_000, 20_000, 41_000])
def test_full_disk_is_a_clear_error_and_every_file_stays_readable(tmp_path, capacity):
    bag = tmp_path / "full"
    clock = FakeClock()
    disk = Disk(capacity)
    writer = new_writer(bag, split=SplitPolicy(max_duration=0.2), clock=clock, flush_period=0.5,
                        opener=disk.open)
    with pytest.raises(BagWriteError, match="disk full") as raised:
        for block in range(1000):
            write_counter(writer, block * 50, 50)
            clock.now += 0.6
            writer.tick()
    assert str(bag) in str(raised.value)
    writer.close()  # no raise: records what it can, keeps the rest
    bag_files = resolve_bag(bag).files
    assert bag_files and all(p.exists() for p in bag_files)
    got = [v for path in bag_files for v, _ in values(path)]
    assert got == [float(k) for k in range(len(got))] and len(got) > 50  # a clean prefix
    assert all(info.file_info(p).has_summary for p in bag_files[:-1])
    assert info.bag_info(bag).message_count == len(got)


def test_full_tmpfs_bag_directory(tmp_path):
    mount_point = tmp_path / f"tiny-{uuid.uuid4().hex[:6]}"
    mount_point.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=128k", "tmpfs", str(mount_point)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root); "
                    "the simulated full disk covers this path")
    try:
        bag = mount_point / "run"
        writer = new_writer(bag, split=SplitPolicy(max_duration=0.5), chunk_size=4096)
        with pytest.raises(BagWriteError, match="disk full"):
            for block in range(5000):
                write_counter(writer, block * 100, 100)
                writer.flush()
        writer.close()
        bag_files = resolve_bag(bag).files
        assert len(bag_files) > 2
        got = [v for path in bag_files for v, _ in values(path)]
        assert got == [float(k) for k in range(len(got))] and len(got) > 1000
        assert all(info.file_info(p).has_summary for p in bag_files[:-1])
    finally:
        subprocess.run(["umount", "-l", str(mount_point)], check=False)


def test_bag_arguments_that_are_not_bags_are_one_line_errors(tmp_path):
    plain = tmp_path / "plain"
    plain.mkdir()
    with pytest.raises(BagError, match="without metadata.yaml, so not a bag directory$"):
        resolve_bag(plain)
    (plain / "a.mcap").write_bytes(b"")
    with pytest.raises(BagError, match=r"holds 1 \.mcap file \(a\.mcap\): give one of them"):
        resolve_bag(plain)
    (plain / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: [9\n")
    with pytest.raises(BagError, match=r"metadata.yaml: not YAML \(line 3"):
        resolve_bag(plain)
    (plain / "metadata.yaml").write_text("hello: world\n")
    with pytest.raises(BagError, match="not rosbag2 metadata"):
        resolve_bag(plain)
    (plain / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  storage_identifier: sqlite3\n"
        "  relative_file_paths: [a.db3]\n")
    with pytest.raises(BagError, match="storage 'sqlite3' is not supported"):
        resolve_bag(plain)
    (plain / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  storage_identifier: mcap\n"
        "  relative_file_paths: [a.mcap, b.mcap]\n")
    with pytest.raises(BagError, match="lists b.mcap, which is missing"):
        resolve_bag(plain)
    with pytest.raises(BagError, match="no such file or directory"):
        resolve_bag(tmp_path / "absent")
    bag = tmp_path / "ok"
    new_writer(bag).close()
    assert resolve_bag(bag / "metadata.yaml").files == [bag / "ok_0.mcap"]


@pytest.mark.parametrize("content, problem", [
    (b"", "empty file (0 bytes), not an MCAP file"),
    (b"# pam_bag: MCAP record\n",
     "not an MCAP file (it starts with '# pam_bag: MCAP ', not the MCAP magic bytes)"),
    (b"\x00\xff\x10\x20\x30\x40\x50\x60", "not an MCAP file (it starts with bytes 00 ff 10"),
    (b"\x89MCA", "truncated to 4 bytes, inside the MCAP magic: nothing readable"),
    (b"\x89MCAP0\r\n\x01\x20\x00",
     "truncated inside its MCAP header (11 bytes): nothing readable"),
])
def test_non_mcap_files_name_the_problem(tmp_path, content, problem):
    path = tmp_path / "x.mcap"
    path.write_bytes(content)
    with pytest.raises(BagError) as raised:
        list(BagStream(path))
    assert problem in str(raised.value) and "\n" not in str(raised.value)


def test_a_file_cut_inside_a_chunk_says_so_in_words(tmp_path):
    writer = new_writer(tmp_path / "b", chunk_size=2000)
    write_counter(writer, 0, 1000)
    writer.close()
    data = writer.paths[0].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) // 2])
    stream = BagStream(cut)
    count = sum(1 for _ in stream)
    assert 0 < count < 1000 and stream.truncated
    assert stream.error.startswith(f"cut short at byte {len(data) // 2}: "
                                   "the record starting at byte ")


def test_info_of_a_directory_gives_totals_and_the_files(tmp_path, capsys):
    bag = tmp_path / "run"
    writer = new_writer(bag, split=SplitPolicy(max_duration=0.1))
    write_counter(writer, 0, 250)
    writer.close()
    assert info.main([str(bag)]) == 0
    out = capsys.readouterr().out
    assert f"Bag directory:     {bag}" in out and "Messages:          250" in out
    pad = " " * 19
    assert f"Files:             run_0.mcap\n{pad}run_1.mcap\n{pad}run_2.mcap" in out
    assert "File information:  run_0.mcap | Start:" in out and "| Messages: 48" in out
    assert "Count: 250" in out

    # An incomplete bag is described, and said to be incomplete: one line, exit 1.
    data = writer.paths[2].read_bytes()
    writer.paths[2].write_bytes(data[:len(data) - 300])
    assert info.main([str(bag)]) == 1
    captured = capsys.readouterr()
    assert "Messages:" in captured.out and "| incomplete" in captured.out
    assert captured.err.count("\n") == 1
    assert "incomplete: run_2.mcap: file ends early" in captured.err


def bag_listing(tmp_path, *names):
    """A real two-file bag whose metadata.yaml lists ``names`` after its own first file."""
    bag = tmp_path / "deep" / "a" / "b" / "bag"
    writer = new_writer(bag, split=SplitPolicy(max_duration=0.1))
    write_counter(writer, 0, 300)
    writer.close()
    doc = yaml.safe_load((bag / "metadata.yaml").read_text())
    doc["rosbag2_bagfile_information"]["relative_file_paths"] = ["bag_0.mcap", *names]
    (bag / "metadata.yaml").write_text(yaml.safe_dump(doc))
    return bag


SECRET = "API_TOKEN=hunter2\n"


@pytest.mark.parametrize("listed", ["../../../../secret", "{secret}", "link.mcap",
                                    "../bag_outside/x.mcap"])
def test_a_bag_s_file_paths_stay_inside_its_directory(tmp_path, capsys, listed):
    """Issue 20: ``relative_file_paths: ../../../../etc/hostname`` was opened, its bytes echoed."""
    from pam_bag import play

    secret = tmp_path / "secret"
    secret.write_text(SECRET)
    listed = listed.format(secret=secret)
    bag = bag_listing(tmp_path, listed)
    (bag / "link.mcap").symlink_to(secret)                  # inside by name, outside in fact
    with pytest.raises(BagError, match="which is outside the bag directory: refused") as raised:
        resolve_bag(bag)
    assert repr(listed) in str(raised.value) and "hunter2" not in str(raised.value)
    for verb in (info.main, play.main):      # play refuses before it starts DDS: exit 1
        assert verb([str(bag)]) == 1
        captured = capsys.readouterr()
        assert "outside the bag directory" in captured.err and listed in captured.err
        assert "hunter2" not in captured.out + captured.err and "API_TOKEN" not in captured.err


def test_pre_humble_paths_relative_to_the_parent_still_resolve(tmp_path):
    bag = bag_listing(tmp_path, "bag/bag_1.mcap")
    assert [p.name for p in resolve_bag(bag).files] == ["bag_0.mcap", "bag_1.mcap"]


def test_log_time_order_writes_a_batch_of_topics_in_log_time_order():
    """Each topic's messages of a batch come in turn: written in log-time order, held back."""
    from pam_bag.record import LogTimeOrder

    order = LogTimeOrder(window_ns=100)
    out = []
    for batch in range(5):      # topic a then topic b, each 0..49 ns of the batch's 50 ns
        for topic in ("a", "b"):
            for k in range(0, 50, 10):
                order.add(topic, b"", {"received_timestamp": batch * 50 + k + (topic == "b")})
        out += [log for log, *_ in order.ready()]
        assert all(log <= batch * 50 + 49 - 100 for log in out)    # the newest held back
    out += [log for log, *_ in order.drain()]
    assert out == sorted(out) and len(out) == 50
