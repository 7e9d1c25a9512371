"""
Take ``tracker/joint_trajectory`` as its serialised bytes: sized before anything is decoded.

The subscription is raw, so the executor's thread pays for no message conversion:
``peek`` reads the stamp and the point count from the CDR header (the bytes before
the first point), ``pam_core.control.trajectory.check_size`` bounds them, and only a
trajectory within the limits is deserialised, on the tracker's worker
(``request_of``), never on the sample thread.
"""
from __future__ import annotations

import struct

from rclpy.serialization import deserialize_message
from trajectory_msgs.msg import JointTrajectory

from pam_core.control.trajectory import TrajectoryRequest, TrajectoryRejected
from pam_ros import messages

_ENCAPSULATION = 4      # CDR representation header: 0x00 0x00 big-, 0x00 0x01 little-endian


def peek(data: bytes) -> tuple[int, int]:
    """
    Return (``header.stamp`` ns, point count) of a serialised JointTrajectory.

    Raises
    ------
    TrajectoryRejected
        When the bytes end before the point count (not a JointTrajectory).

    """
    try:
        order = "<" if data[1] & 1 else ">"
        payload = memoryview(data)[_ENCAPSULATION:]
        sec, nanosec = struct.unpack_from(order + "iI", payload, 0)
        offset = _skip_string(payload, 8, order)               # header.frame_id
        names, offset = _uint32(payload, offset, order)
        for _ in range(names):                                  # joint_names
            offset = _skip_string(payload, offset, order)
        points, _ = _uint32(payload, offset, order)
    except (IndexError, struct.error):
        raise TrajectoryRejected(f"not a trajectory_msgs/JointTrajectory: {len(data)} bytes "
                                 "end before its point count") from None
    return max(0, sec) * 1_000_000_000 + nanosec, points


def _uint32(payload, offset: int, order: str) -> tuple[int, int]:
    offset = (offset + 3) & ~3
    return struct.unpack_from(order + "I", payload, offset)[0], offset + 4


def _skip_string(payload, offset: int, order: str) -> int:
    length, offset = _uint32(payload, offset, order)
    if offset + length > len(payload):
        raise IndexError("string beyond the message")
    return offset + length


def request_of(data: bytes, received_ns: int) -> TrajectoryRequest:
    """Deserialise a trajectory (within the limits) into what the supervisor takes."""
    msg = deserialize_message(data, JointTrajectory)
    points = tuple((p.time_from_start.sec + p.time_from_start.nanosec * 1e-9,
                    tuple(p.positions), tuple(p.velocities), tuple(p.accelerations))
                   for p in msg.points)
    return TrajectoryRequest(tuple(msg.joint_names), points,
                             messages.ns_from_stamp(msg.header.stamp), received_ns)
