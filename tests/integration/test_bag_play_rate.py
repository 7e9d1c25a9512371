"""A whole split bag at full rates reaches a default-QoS subscriber, with the lateness reported.

Issue 22: `pam bag play` of a split bag (26,040 messages over 6.4 s) delivered about half of
the 500 Hz /muscle/contraction to `pam topic hz` (keep-last 10) while it said "published 26040
messages": the player read the MCAP inline, stalled ~0.1 s at each chunk, then burst the late
messages out faster than the subscriber took them.
"""
from __future__ import annotations

import re
import time

import pytest

from conftest import PAM
from helpers import spin_until
from pam_bag.info import bag_info
from pam_bag.synthetic import CONTROLLER_STATE_TOPIC, CONTROLLER_STATE_TYPE, TOPIC_TYPES, write_run

pytestmark = pytest.mark.integration

TOPICS = {**TOPIC_TYPES, "/joint_states": "sensor_msgs/msg/JointState",
          "/muscle/contraction": "std_msgs/msg/Float64",
          CONTROLLER_STATE_TOPIC: CONTROLLER_STATE_TYPE}   # 8 topics at 500 Hz: a demo's load
COUNTED = "/muscle/contraction"


def test_a_full_split_bag_reaches_a_default_qos_subscriber(rclpy_node, ros_process, tmp_path):
    from std_msgs.msg import Float64

    bag = tmp_path / "bag"
    write_run(bag, seconds=6.4, rate_hz=500.0, topics=TOPICS, split=2.0)
    recorded = bag_info(bag).topic(COUNTED).count
    assert recorded == 3200 and len(list(bag.glob("*.mcap"))) == 4
    got = []
    rclpy_node.create_subscription(Float64, COUNTED, lambda m: got.append(time.monotonic()), 10)
    player = ros_process(argv=[PAM, "bag", "play", bag], name="player")
    assert spin_until(rclpy_node, lambda: not player.alive(), 60), player.output()
    spin_until(rclpy_node, lambda: False, 0.5)
    assert player.popen.wait(10) == 0, player.output()
    out = player.output()
    assert f"published {bag_info(bag).message_count} messages" in out, out
    found = re.search(r"lateness against the recorded schedule p50 ([0-9.]+) ms, p99 ([0-9.]+) "
                      r"ms, max ([0-9.]+) ms; (\d+) messages? more than 10 ms late", out)
    assert found, out
    # >= 99 % on a quiet host (the benchmark's row); loose here for a loaded one, and still
    # far from the half the issue saw
    assert len(got) >= 0.9 * recorded, (len(got), recorded, found.group(0))
    span = got[-1] - got[0]
    assert 5.5 < span < 9.0, span          # the recorded timing, 6.4 s
