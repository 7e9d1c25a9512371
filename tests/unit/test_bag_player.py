"""pam_bag.play.Player against a stand-in node (no DDS): loop, offset, topic filter, timing, skips,
files and bag directories."""
from __future__ import annotations

import threading
import time

import pytest

from mcap_ros2.writer import Writer as Ros2Writer
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Float64

from pam_bag.play import Player, PlayOptions
from pam_bag.synthetic import channel_spec
from pam_bag.writer import BagDirectoryWriter, SplitPolicy

T0_NS = 1_700_000_000_000_000_000
STEP_NS = 20_000_000


class FakePublisher:
    def __init__(self, node, msg_type, topic):
        self.node, self.msg_type, self.topic_name = node, msg_type, topic

    def get_subscription_count(self):
        return 1

    def wait_for_all_acked(self, timeout):
        return True

    def publish(self, data):
        assert isinstance(data, bytes)
        self.node.sent.append((time.monotonic(), self.topic_name, data))
        if self.node.stop_after and len(self.node.sent) >= self.node.stop_after:
            self.node.player.stop()


class FakeNode:
    def __init__(self, stop_after=0):
        self.sent, self.stop_after, self.player = [], stop_after, None

    def create_publisher(self, msg_type, topic, qos):
        return FakePublisher(self, msg_type, topic)

    def count_subscribers(self, topic):
        return 1


def write_file(path, count=10):
    with open(path, "wb") as f:
        writer = Ros2Writer(f)
        floats = writer.register_msgdef("std_msgs/msg/Float64", "float64 data")
        unknown = writer.register_msgdef("nonexistent_msgs/msg/Thing", "int32 x")
        for k in range(count):
            writer.write_message("/a", floats, {"data": float(k)}, log_time=T0_NS + k * STEP_NS)
            writer.write_message("/b", floats, {"data": -float(k)}, log_time=T0_NS + k * STEP_NS)
            writer.write_message("/u", unknown, {"x": k}, log_time=T0_NS + k * STEP_NS)
        writer.finish()


def play(path, stop_after=0, **options):
    node = FakeNode(stop_after)
    logs = []
    player = Player(node, path, PlayOptions(match_timeout=0.2, **options), log=logs.append)
    node.player = player
    published = player.play()
    return node.sent, published, logs


def test_plays_every_known_topic_in_order_with_timing_and_skips_unknown(tmp_path):
    path = tmp_path / "f.mcap"
    write_file(path)
    sent, published, logs = play(path, rate=1.0)
    assert published == 20 and [topic for _, topic, _ in sent] == ["/a", "/b"] * 10
    assert any("skipping /u" in line for line in logs)
    span = sent[-1][0] - sent[0][0]
    assert span >= 0.9 * 9 * STEP_NS / 1e9


def test_rate_topics_and_start_offset(tmp_path):
    path = tmp_path / "f.mcap"
    write_file(path)
    sent, published, _ = play(path, rate=4.0, topics=("/a",), start_offset=0.1)
    assert published == 5 and {topic for _, topic, _ in sent} == {"/a"}  # 100 ms = 5 steps skipped
    assert sent[-1][0] - sent[0][0] < 4 * STEP_NS / 1e9  # 4 steps at rate 4 take 20 ms


def test_loop_replays_until_stopped(tmp_path):
    path = tmp_path / "f.mcap"
    write_file(path, count=3)
    sent, published, _ = play(path, stop_after=15, rate=10.0, loop=True, topics=("/a",))
    assert published == 15
    assert [data for _, _, data in sent[:6]] == [data for _, _, data in sent[:3]] * 2


def write_bag_directory(path, count=20):
    """A bag directory split every 0.1 s: /a = k, /b = -k, 20 ms apart (5 or 6 messages a file)."""
    writer = BagDirectoryWriter(path, split=SplitPolicy(max_duration=0.1))
    for topic in ("/a", "/b"):
        writer.add_channel(channel_spec(topic, "std_msgs/msg/Float64"))
    for k in range(count):
        writer.write("/a", T0_NS + k * STEP_NS, T0_NS, serialize_message(Float64(data=float(k))))
        writer.write("/b", T0_NS + k * STEP_NS, T0_NS, serialize_message(Float64(data=-float(k))))
    writer.close()
    assert len(writer.paths) == 4
    return writer


def data_of(sent, topic):
    return [deserialize_message(data, Float64).data for _, t, data in sent if t == topic]


def test_a_bag_directory_plays_all_its_files_in_order_on_one_time_line(tmp_path):
    write_bag_directory(tmp_path / "bag")
    sent, published, logs = play(tmp_path / "bag", rate=1.0)
    assert published == 40 and not any("warning" in line for line in logs)
    assert data_of(sent, "/a") == [float(k) for k in range(20)]
    assert data_of(sent, "/b") == [-float(k) for k in range(20)]
    span = sent[-1][0] - sent[0][0]
    assert span >= 0.9 * 19 * STEP_NS / 1e9  # no restart of the clock at a file boundary


def test_start_offset_topics_and_loop_work_across_files(tmp_path):
    write_bag_directory(tmp_path / "bag")
    # 0.25 s from the bag's start is in its third file: /a from k = 13 on.
    sent, published, _ = play(tmp_path / "bag", rate=4.0, topics=("/a",), start_offset=0.25)
    assert data_of(sent, "/a") == [float(k) for k in range(13, 20)] and published == 7
    assert {t for _, t, _ in sent} == {"/a"}
    sent, _, _ = play(tmp_path / "bag", stop_after=45, rate=20.0, loop=True, topics=("/b",))
    once = [-float(k) for k in range(20)]
    assert data_of(sent, "/b") == once * 2 + once[:5]


def test_an_unreadable_file_of_a_bag_is_skipped_with_a_warning(tmp_path):
    writer = write_bag_directory(tmp_path / "bag")
    writer.paths[1].write_bytes(b"")  # e.g. created just before a kill
    sent, published, logs = play(tmp_path / "bag", rate=10.0, topics=("/a",))
    assert any("bag_1.mcap: empty file" in line and "skipped" in line for line in logs)
    assert data_of(sent, "/a") == [float(k) for k in range(6)] + [float(k) for k in range(12, 20)]


def test_lateness_percentiles_max_and_late_count():
    from pam_bag.play import Lateness

    lateness = Lateness()
    for k in range(1000):
        lateness.add(k * 1e-5, k)          # 0 .. 9.99 ms
    lateness.add(0.040, 7)
    lateness.add(-0.001, 8)                # early counts as on time
    assert lateness.count == 1002 and lateness.late == 1
    assert lateness.percentile(50) == pytest.approx(0.005, abs=2e-4)
    assert lateness.percentile(99) == pytest.approx(0.0100, abs=2e-4)
    assert lateness.max == 0.040 and lateness.worst_log_time == 7
    assert lateness.late_since_mark() == (1, 0.040)
    assert lateness.late_since_mark() == (0, 0.0)
    assert lateness.summary() == ("lateness against the recorded schedule p50 5.00 ms, p99 10.00 ms, "
                                  "max 40.00 ms; 1 message more than 10 ms late")


def test_a_stall_is_caught_up_at_twice_the_pace_and_reported(tmp_path, monkeypatch):
    """A publish that stalls 0.2 s: the late messages follow at 2x pace, not in one burst."""
    path = tmp_path / "a.mcap"
    write_file(path, count=40)                         # /a and /b every 20 ms
    node = FakeNode()
    logs = []
    player = Player(node, path, PlayOptions(match_timeout=0.2, topics=("/a",)), log=logs.append)
    node.player = player
    stalled = []
    original = FakePublisher.publish

    def publish(self, data):
        if len(node.sent) == 5 and not stalled:
            stalled.append(True)
            time.sleep(0.2)
        original(self, data)
    monkeypatch.setattr(FakePublisher, "publish", publish)
    player.play()
    times = [t for t, _, _ in node.sent]
    gaps = [b - a for a, b in zip(times, times[1:])]
    assert len(times) == 40
    assert min(gaps[6:15]) >= 0.008                   # 20 ms recorded, caught up at 10 ms
    assert player.lateness.late >= 5 and player.lateness.max > 0.15
    assert "lateness" in player.lateness.summary()


def test_a_read_error_reaches_the_player(tmp_path):
    from pam_bag.play import ReadAhead

    def broken():
        yield 1
        raise ValueError("boom")
    stop = threading.Event()
    reader = ReadAhead(broken, stop)
    got = []
    with pytest.raises(ValueError, match="boom"):
        for item in reader:
            got.append(item)
    reader.close()
    assert got == [1]
