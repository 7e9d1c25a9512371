"""pam_bag.play.Player against a stand-in node (no DDS): loop, offset, topic filter, timing, skips,
files and bag directories."""
from __future__ import annotations

import time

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
