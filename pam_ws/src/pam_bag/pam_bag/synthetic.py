"""
Synthetic recordings with the contract's topics (tests, benchmarks, trying `pam report`).

Written through pam_bag's own writer, with real CDR from rclpy's serializer.
"""
from __future__ import annotations

import math

from rclpy.serialization import serialize_message

from pam_ros.qos import default_profile, offered_qos_yaml
from pam_ros.schema import message_definition
from pam_bag.writer import BagWriter, ChannelSpec
from pam_ros.messages import float64, fluid_pressure, joint_state, stamp_from_ns

T0_NS = 1_700_000_000_000_000_000
TOPIC_TYPES = {
    "/tracker/reference": "std_msgs/msg/Float64",
    "/sim/joint_states": "sensor_msgs/msg/JointState",
    "/muscle/pressure_setpoint": "sensor_msgs/msg/FluidPressure",
    "/tracker/feedforward": "sensor_msgs/msg/FluidPressure",
    "/tracker/feedback": "sensor_msgs/msg/FluidPressure",
}


def channel_spec(topic: str, type_name: str) -> ChannelSpec:
    return ChannelSpec(topic, type_name, message_definition(type_name),
                       offered_qos_yaml([default_profile()]))


def reference_at(t: float) -> float:
    """Return the synthetic reference at ``t`` s: a 0.5 Hz sine around 2 cm, m."""
    return 0.02 + 0.01 * math.sin(2 * math.pi * 0.5 * t)


def write_run(path, seconds: float = 4.0, rate_hz: float = 100.0, offset: float = 0.001,
              topics=TOPIC_TYPES, **writer_kwargs) -> BagWriter:
    """
    Write a run in which the achieved contraction is the reference minus ``offset`` m.

    ``topics`` maps topic to type; besides ``TOPIC_TYPES`` it may hold
    ``/joint_states`` and ``/muscle/contraction``.
    """
    writer = BagWriter(path, **writer_kwargs)
    for topic, type_name in topics.items():
        writer.add_channel(channel_spec(topic, type_name))
    for k in range(int(seconds * rate_hz)):
        t = k / rate_hz
        t_ns = T0_NS + int(t * 1e9)
        x_ref = reference_at(t)
        stamp = stamp_from_ns(t_ns)
        messages = {
            "/tracker/reference": float64(x_ref),
            "/sim/joint_states": joint_state(stamp, x_ref - offset, 0.0, 1.0, 0.0),
            "/joint_states": joint_state(stamp, x_ref - offset, 0.0, 1.0, 0.0),
            "/muscle/contraction": float64(x_ref - offset),
            "/muscle/pressure_setpoint": fluid_pressure(3e5, stamp),
            "/tracker/feedforward": fluid_pressure(2.5e5, stamp),
            "/tracker/feedback": fluid_pressure(0.5e5, stamp),
        }
        for topic in topics:
            writer.write(topic, t_ns, t_ns, serialize_message(messages[topic]))
    writer.close()
    return writer
