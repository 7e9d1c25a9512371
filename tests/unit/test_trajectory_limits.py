"""A trajectory's size is bounded before it is decoded (issue 20 item 4)."""
from __future__ import annotations

import struct

import pytest
from builtin_interfaces.msg import Duration, Time
from rclpy.serialization import serialize_message
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from pam_controller import trajectory_intake
from pam_core.control.goals import ABORTED
from pam_core.control.supervisor import TrackerSupervisor
from pam_core.control.tracker_settings import TrackerSettings
from pam_core.control.trajectory import (MAX_MESSAGE_BYTES, MAX_POINTS, TrajectoryRejected,
                                         TrajectoryRequest, check_size, validate)
from pam_core.settings import build
from pam_model.params import load_params


def trajectory(points: int, names=("muscle",), frame_id="", stamp=Time(sec=17, nanosec=5)):
    msg = JointTrajectory(joint_names=list(names))
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    msg.points = [JointTrajectoryPoint(positions=[0.01], time_from_start=Duration(sec=k + 1))
                  for k in range(points)]
    return msg


@pytest.mark.parametrize("names, frame_id", [(("muscle",), ""), (("elbow", "a", "bcd"), "base"),
                                             ((), "x" * 13)])
def test_peek_reads_stamp_and_point_count_from_the_bytes(names, frame_id):
    for points in (0, 1, 7):
        data = serialize_message(trajectory(points, names, frame_id))
        assert trajectory_intake.peek(data) == (17_000_000_005, points)


def test_peek_refuses_bytes_that_end_early():
    data = serialize_message(trajectory(3, ("muscle",), "frame"))
    with pytest.raises(TrajectoryRejected, match="not a trajectory_msgs/JointTrajectory"):
        trajectory_intake.peek(data[:20])


def test_the_issues_trajectory_is_refused_from_its_first_bytes():
    """524,274 points, 16.8 MB: refused by size without building the message."""
    points = 524_274
    point = struct.pack("<I d I I I ii", 1, 0.01, 0, 0, 0, 1, 0)   # as CDR lays one out
    header = serialize_message(trajectory(0))[:-4]                  # up to the point count
    data = header + struct.pack("<I", points) + point * points
    assert len(data) > 16_000_000
    assert trajectory_intake.peek(data)[1] == points
    with pytest.raises(TrajectoryRejected, match=r"16,7\d\d,\d{3} bytes is larger than the 1,048,576"):
        check_size(points, len(data))


def test_the_limits():
    check_size(MAX_POINTS, MAX_MESSAGE_BYTES)
    with pytest.raises(TrajectoryRejected, match=f"{MAX_POINTS + 1:,} points are more than"):
        check_size(MAX_POINTS + 1, 1000)
    # a message of the most points with rates and accelerations stays under the byte limit
    full = trajectory(MAX_POINTS)
    for p in full.points:
        p.velocities, p.accelerations = [0.0], [0.0]
    assert len(serialize_message(full)) <= MAX_MESSAGE_BYTES


def supervisor():
    return TrackerSupervisor(build(TrackerSettings, {}), load_params(), lambda level, text: None)


def test_validate_bounds_the_point_count_too():
    sup = supervisor()
    points = tuple(((k + 1) * 0.01, (0.01,), (), ()) for k in range(MAX_POINTS + 1))
    with pytest.raises(TrajectoryRejected, match="points are more than"):
        validate(TrajectoryRequest(("muscle",), points), sup.designer.reach,
                 sup.params.geometry, 0)


def test_a_refused_trajectory_is_aborted_with_its_reason():
    sup = supervisor()
    reports = []
    sup.on_goals = reports.append
    goal = sup.refuse_trajectory(123, "message of 2 bytes is too large")
    assert goal.status == ABORTED and goal.reason == "message of 2 bytes is too large"
    assert goal.stamp_ns == 123 and reports[-1][-1] is goal
    assert sup.diagnostic()[2]["last_trajectory_reason"] == "message of 2 bytes is too large"
