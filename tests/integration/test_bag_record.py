"""The recorder as a real process: completeness, discovery of new topics, QoS metadata, SIGKILL."""
from __future__ import annotations

import signal
import time

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from helpers import spin_until
from pam_bag.reading import BagStream

pytestmark = pytest.mark.integration


def publish_at(node, publisher, rate_hz: float, count: int, make, timeout: float) -> list[int]:
    """Publish ``count`` messages from a timer at ``rate_hz``; return their send times (ns)."""
    sent: list[int] = []

    def tick():
        if len(sent) < count:
            publisher.publish(make(len(sent)))
            sent.append(time.time_ns())
    timer = node.create_timer(1.0 / rate_hz, tick)
    spin_until(node, lambda: len(sent) >= count, timeout)
    node.destroy_timer(timer)
    return sent


def test_recording_holds_every_message_a_subscriber_saw(rclpy_node, ros_process, tmp_path):
    node = rclpy_node
    path = tmp_path / "run.mcap"
    seen: list[float] = []
    pub = node.create_publisher(Float64, "/bag_test/data", 10)
    node.create_subscription(Float64, "/bag_test/data", lambda m: seen.append(m.data), QoSProfile(depth=500))
    recorder = ros_process("pam_bag", "recorder", "-o", str(path), "-a")
    assert spin_until(node, lambda: pub.get_subscription_count() >= 2, 30), recorder.output()

    sent = publish_at(node, pub, 200.0, 400, lambda k: Float64(data=float(k)), timeout=30)
    # A topic that appears while recording is found by the periodic discovery.
    late = node.create_publisher(JointState, "/bag_test/late", 10)
    assert spin_until(node, lambda: late.get_subscription_count() >= 1, 15), recorder.output()
    publish_at(node, late, 100.0, 20,
               lambda k: JointState(name=["muscle", "elbow"], position=[0.001 * k, 0.5]), timeout=15)
    spin_until(node, lambda: len(seen) >= len(sent), 5)
    time.sleep(0.3)
    assert recorder.stop() == 0
    assert "recorded" in recorder.log_path.read_text()

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        records = [(c.topic, c, m, d) for _, c, m, d in reader.iter_decoded_messages(
            topics=["/bag_test/data", "/bag_test/late"])]
    assert summary is not None and summary.statistics.message_count >= len(records)
    recorded = [d.data for topic, _, _, d in records if topic == "/bag_test/data"]
    assert len(seen) >= 390
    assert set(seen) <= set(recorded)
    assert recorded == sorted(recorded)  # in order, no duplicates
    late_msgs = [d for topic, _, _, d in records if topic == "/bag_test/late"]
    assert len(late_msgs) == 20 and list(late_msgs[-1].name) == ["muscle", "elbow"]

    channel = next(c for topic, c, _, _ in records if topic == "/bag_test/data")
    offered = yaml.safe_load(channel.metadata["offered_qos_profiles"])
    assert offered[0]["reliability"] == "reliable" and offered[0]["durability"] == "volatile"
    for _, _, message, _ in records:
        assert sent[0] - 5e9 < message.log_time < time.time_ns()
        assert message.publish_time <= message.log_time


def test_sigkill_loses_at_most_about_a_second(rclpy_node, ros_process, tmp_path):
    node = rclpy_node
    path = tmp_path / "killed.mcap"
    pub = node.create_publisher(Float64, "/bag_test/kill", 10)
    recorder = ros_process("pam_bag", "recorder", "-o", str(path), "/bag_test/kill")
    assert spin_until(node, lambda: pub.get_subscription_count() >= 1, 30), recorder.output()
    sent = publish_at(node, pub, 200.0, 600, lambda k: Float64(data=float(k)), timeout=30)
    killed_at = time.time_ns()
    recorder.signal(signal.SIGKILL)
    recorder.popen.wait(5)

    stream = BagStream(path)
    values = [(m.log_time, m.data) for m in stream]
    assert stream.truncated  # no summary: it really was killed
    assert values, "nothing survived the kill"
    assert killed_at - values[-1][0] <= 1.5e9
    kept = len(values)
    assert sum(1 for t in sent if t < killed_at - 1.5e9) <= kept


def test_unwritable_output_is_a_clear_error(ros_process, tmp_path):
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("x")
    proc = ros_process("pam_bag", "recorder", "-o", str(blocker / "run.mcap"), "-a")
    proc.popen.wait(30)
    assert proc.popen.returncode == 1
    assert "cannot record" in proc.output() and "not_a_dir" in proc.output()
