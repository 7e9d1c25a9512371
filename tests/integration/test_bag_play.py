"""The player as a real process against a subscriber already listening."""
from __future__ import annotations

import time

import pytest
from mcap_ros2.writer import Writer as Ros2Writer
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from conftest import PAM
from helpers import spin_until
from pam_bag.reading import BagStream
from pam_bag.synthetic import channel_spec
from pam_bag.writer import BagWriter
from rclpy.serialization import serialize_message

pytestmark = pytest.mark.integration

T0_NS = 1_700_000_000_000_000_000
STEP_NS = 25_000_000
COUNT = 60  # 1.475 s of messages at 40 Hz


def write_foreign_file(path, topic: str) -> None:
    """A file from Foxglove's mcap_ros2 writer (no QoS metadata), plus a type nobody has installed."""
    with open(path, "wb") as f:
        writer = Ros2Writer(f)
        schema = writer.register_msgdef("std_msgs/msg/Float64", "float64 data")
        unknown = writer.register_msgdef("nonexistent_msgs/msg/Thing", "int32 x")
        for k in range(COUNT):
            writer.write_message(topic, schema, {"data": float(k)}, log_time=T0_NS + k * STEP_NS)
            if k % 10 == 0:
                writer.write_message("/bag_test/unknown", unknown, {"x": k}, log_time=T0_NS + k * STEP_NS)
        writer.finish()


def listen(node, topic):
    got: list[tuple[float, float]] = []
    node.create_subscription(Float64, topic, lambda m: got.append((time.monotonic(), m.data)),
                             QoSProfile(depth=200))
    return got


@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_play_keeps_order_and_timing(rclpy_node, ros_process, tmp_path, rate):
    topic = f"/bag_test/play_{int(rate)}"
    path = tmp_path / "foreign.mcap"
    write_foreign_file(path, topic)
    got = listen(rclpy_node, topic)
    clocks: list[int] = []
    rclpy_node.create_subscription(Clock, "/clock", lambda m: clocks.append(m.clock.sec * 10**9 + m.clock.nanosec), 50)
    player = ros_process(argv=[PAM, "bag", "play", str(path), "--rate", str(rate), "--clock", "20"], name="player")
    assert spin_until(rclpy_node, lambda: len(got) >= COUNT or not player.alive(), 40)
    spin_until(rclpy_node, lambda: not player.alive(), 10)
    output = player.output()
    assert [value for _, value in got] == [float(k) for k in range(COUNT)], output
    span = got[-1][0] - got[0][0]
    expected = (COUNT - 1) * STEP_NS / 1e9 / rate
    assert 0.8 * expected < span < 1.8 * expected + 0.3, f"span {span:.3f} s, expected {expected:.3f} s"
    assert "skipping /bag_test/unknown" in output
    assert clocks and all(T0_NS <= c <= T0_NS + COUNT * STEP_NS for c in clocks)
    assert player.popen.wait(10) == 0


def test_play_truncated_file_up_to_last_readable_message(rclpy_node, ros_process, tmp_path):
    topic = "/bag_test/play_cut"
    full = tmp_path / "full.mcap"
    writer = BagWriter(full, chunk_size=300)
    writer.add_channel(channel_spec(topic, "std_msgs/msg/Float64"))
    for k in range(COUNT):
        writer.write(topic, T0_NS + k * 5_000_000, T0_NS, serialize_message(Float64(data=float(k))))
    writer.close()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[:int(full.stat().st_size * 0.5)])
    readable = [m for m in BagStream(cut)]
    assert 0 < len(readable) < COUNT
    got = listen(rclpy_node, topic)
    player = ros_process(argv=[PAM, "bag", "play", str(cut), "--start-offset", "0.01"], name="player")
    spin_until(rclpy_node, lambda: not player.alive(), 40)
    spin_until(rclpy_node, lambda: len(got) >= len(readable) - 2, 2)
    assert player.popen.returncode == 0, player.output()
    assert "file ends early" in player.output()
    # --start-offset 0.01 s skips the first two messages (5 ms apart).
    assert [value for _, value in got] == [float(k) for k in range(2, len(readable))]


def test_play_missing_file_is_an_error(ros_process, tmp_path):
    player = ros_process(argv=[PAM, "bag", "play", str(tmp_path / "absent.mcap")], name="player")
    assert player.popen.wait(30) == 1
    assert "no such file" in player.output()
