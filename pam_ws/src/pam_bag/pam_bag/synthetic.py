"""
Synthetic recordings with the contract's topics (tests, benchmarks, trying `pam report`).

Written through pam_bag's own writer, with real CDR from rclpy's serializer.
"""
from __future__ import annotations

import math

from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from pam_ros.qos import default_profile, offered_qos_yaml
from pam_ros.schema import message_definition
from pam_bag.writer import BagDirectoryWriter, BagWriter, ChannelSpec, SplitPolicy
from pam_core.control.controller_state import ROLES, ControllerState
from pam_ros.messages import float64, fluid_pressure, joint_state, stamp_from_ns

T0_NS = 1_700_000_000_000_000_000
CONTROLLER_STATE_TOPIC = "/tracker/controller_state"
CONTROLLER_STATE_TYPE = "sensor_msgs/msg/JointState"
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


def controller_state_message(stamp, reference: float, measured: float) -> JointState:
    """Return a ``tracker/controller_state`` message (the contract's layout) of one sample."""
    state = ControllerState(reference, 0.0, measured, 0.0, measured, 0.0, 2.5e5, 0.5e5, 0.0,
                            3e5, 3e5)
    return JointState(header=Header(stamp=stamp), name=list(ROLES),
                      position=list(state.positions()), velocity=list(state.velocities()),
                      effort=list(state.efforts()))


def write_run(path, seconds: float = 4.0, rate_hz: float = 100.0, offset: float = 0.001,
              topics=TOPIC_TYPES, answer_delay: float = 0.0, split: float = 0.0,
              **writer_kwargs) -> BagWriter:
    """
    Write a run in which the achieved contraction is the reference minus ``offset`` m.

    ``topics`` maps topic to type; besides ``TOPIC_TYPES`` it may hold
    ``/joint_states``, ``/muscle/contraction`` and ``CONTROLLER_STATE_TOPIC``. The
    tracker's topics are logged ``answer_delay`` s after the sample they answer (as
    a tracker's answer arrives after its sample). ``split`` > 0: a bag directory split
    every ``split`` s (``pam bag record --max-bag-duration``).
    """
    writer = (BagDirectoryWriter(path, split=SplitPolicy(max_duration=split), **writer_kwargs)
              if split > 0 else BagWriter(path, **writer_kwargs))
    for topic, type_name in topics.items():
        writer.add_channel(channel_spec(topic, type_name))
    for k in range(int(seconds * rate_hz)):
        t = k / rate_hz
        t_ns = T0_NS + int(t * 1e9)
        x_ref = reference_at(t)
        stamp = stamp_from_ns(t_ns)
        messages = {
            CONTROLLER_STATE_TOPIC: controller_state_message(stamp, x_ref, x_ref - offset),
            "/tracker/reference": float64(x_ref),
            "/sim/joint_states": joint_state(stamp, x_ref - offset, 0.0, 1.0, 0.0),
            "/joint_states": joint_state(stamp, x_ref - offset, 0.0, 1.0, 0.0),
            "/muscle/contraction": float64(x_ref - offset),
            "/muscle/pressure_setpoint": fluid_pressure(3e5, stamp),
            "/tracker/feedforward": fluid_pressure(2.5e5, stamp),
            "/tracker/feedback": fluid_pressure(0.5e5, stamp),
        }
        answered_ns = t_ns + int(answer_delay * 1e9)
        for topic in topics:
            log_ns = answered_ns if topic.startswith(("/tracker/", "/muscle/pressure_")) else t_ns
            writer.write(topic, log_ns, log_ns, serialize_message(messages[topic]))
    writer.close()
    return writer
