"""pam_bag.play.Player against a stand-in node (no DDS): loop, offset, topic filter, timing, skips."""
from __future__ import annotations

import time

from mcap_ros2.writer import Writer as Ros2Writer

from pam_bag.play import Player, PlayOptions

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
