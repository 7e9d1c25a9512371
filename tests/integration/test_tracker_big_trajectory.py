"""
A huge trajectory is refused from its size while the tracker keeps answering at its rate.

Issue 20 item 4: a 524,274-point trajectory (16.8 MB) held the tracker at 100 % CPU for 25 s,
with watchdog trips and 174-430 of 500 samples answered per second. Now it is refused from its
first bytes (``pam_core.control.trajectory.check_size``), ABORTED with the reason, and what
is decoded is decoded on the worker, never on the sample thread.
"""
from __future__ import annotations

import struct
import time

import pytest

from conftest import PAM, RosProcess
from helpers import spin_until

pytestmark = pytest.mark.integration

ABORTED = 6
WINDOW = 3.0          # s of answers compared, before and after the trajectory arrives


def huge_trajectory(points: int, stamp_ns: int) -> bytes:
    """Return a serialised JointTrajectory of ``points`` points (32 bytes each, as the issue's)."""
    from rclpy.serialization import serialize_message
    from trajectory_msgs.msg import JointTrajectory

    from pam_ros.messages import stamp_from_ns

    empty = JointTrajectory(joint_names=["muscle"])
    empty.header.stamp = stamp_from_ns(stamp_ns)
    header = serialize_message(empty)[:-4]                      # up to its point count
    point = struct.pack("<I4xdIIIiI", 1, 0.01, 0, 0, 0, 1, 0)  # positions [0.01], 1 s
    return header + struct.pack("<I", points) + point * points


@pytest.fixture
def loop(tmp_path):
    sim = RosProcess([PAM, "run", "pam_sim", "sim"], tmp_path / "sim.log")
    tracker = RosProcess([PAM, "run", "pam_controller", "tracker"], tmp_path / "tracker.log")
    try:
        assert tracker.wait_for_output("holding", timeout=60), (tracker.output(), sim.output())
        yield sim, tracker
    finally:
        tracker.stop()
        sim.stop()


def answered_rate(counts, start: float, end: float) -> float:
    """Return samples answered per second between two monotonic times (the tracker's count)."""
    inside = [(t, n) for t, n in counts if start <= t <= end]
    assert len(inside) >= 2, (start, end, counts[-5:])
    (t0, n0), (t1, n1) = inside[0], inside[-1]
    return (n1 - n0) / (t1 - t0)


@pytest.mark.parametrize("points, words", [
    (524_274, "bytes is larger than the 1,048,576 bytes a trajectory may take"),
    (10_001, "10,001 points are more than the 10,000 a trajectory may have"),
])
def test_a_huge_trajectory_is_refused_and_the_samples_keep_their_rate(loop, rclpy_node, points,
                                                                       words):
    from action_msgs.msg import GoalStatusArray
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from trajectory_msgs.msg import JointTrajectory

    from pam_ros.messages import ns_from_stamp

    _sim, tracker = loop
    counts, statuses = [], {}

    def on_diagnostics(msg):
        # the tracker's own count of answered samples: nothing a slow listener here can miss
        for status in msg.status:
            if status.name == "tracker: control":
                values = {kv.key: kv.value for kv in status.values}
                counts.append((time.monotonic(), int(values["samples"])))
    rclpy_node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 50)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    rclpy_node.create_subscription(GoalStatusArray, "/tracker/trajectory_status", lambda m: [
        statuses.__setitem__(ns_from_stamp(s.goal_info.stamp), s.status)
        for s in m.status_list], latched)
    publisher = rclpy_node.create_publisher(JointTrajectory, "/tracker/joint_trajectory", 10)
    assert spin_until(rclpy_node, lambda: publisher.get_subscription_count() > 0, 30)
    assert spin_until(rclpy_node, lambda: counts and counts[-1][1] > 500, 30), tracker.output()
    before = time.monotonic()
    spin_until(rclpy_node, lambda: False, WINDOW + 0.5)
    stamp_ns = time.time_ns() + 5_000_000_000
    data = huge_trajectory(points, stamp_ns)
    logged = len(tracker.output())
    sent = time.monotonic()
    publisher.publish(data)
    assert spin_until(rclpy_node, lambda: statuses.get(stamp_ns) == ABORTED, 10), \
        tracker.output()[-3000:]
    spin_until(rclpy_node, lambda: counts[-1][0] > sent + WINDOW + 0.5, WINDOW + 10)
    rate_before = answered_rate(counts, before, sent)
    rate_during = answered_rate(counts, sent - 0.5, sent + WINDOW + 0.5)
    out = tracker.output()[logged:]
    assert words in out, out[-3000:]
    assert "no sample for" not in out, out[-3000:]          # the watchdog never tripped
    # The issue: 25 s at 100 % CPU, 174-430 of 500 samples answered per second. What is left
    # is DDS taking the 16.8 MB in (~0.25 s of fewer answers, measured on a loaded host); the
    # bound is loose for a loaded 2-core host, where the tracker may answer half the samples.
    assert rate_during >= 0.75 * rate_before, (rate_before, rate_during)
