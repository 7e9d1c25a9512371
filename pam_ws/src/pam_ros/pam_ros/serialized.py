"""
Pre-serialised messages: publish CDR bytes with only their numbers patched per sample.

For a loop that publishes the same message layout thousands of times a second
(the sim's 500 Hz sensor topics): ``Publisher.publish(bytes)`` skips rclpy's
Python -> C message conversion and the rmw's serialisation, a large part of
the sim's sensor tick.
"""
from __future__ import annotations

import math
import struct

from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64

from pam_ros import messages


class SerializedTemplate:
    """
    Hold the CDR bytes of a fixed-layout message and patch its numeric fields per sample.

    ``Publisher.publish(bytes)`` sends them as they are: no Python -> C message
    conversion and no serialisation per message. Strings and sequence lengths
    are fixed by ``build``; only the values given to ``fill`` change. The field
    offsets are found by serialising ``build`` on sentinel values, and checked
    by deserialising a fill with other values (a layout the patching cannot
    reproduce is a ValueError at start, never a wrong message).

    Parameters
    ----------
    msg_type : type
        The message class (as the publisher's).
    build : callable
        ``build(*values)`` -> message of ``msg_type``; the values in the order
        their fields are serialised.
    formats : str
        ``struct`` code of each value ("i" int32, "I" uint32, "d" float64).

    """

    def __init__(self, msg_type, build, formats: str):
        sentinels = [_sentinel(code, index) for index, code in enumerate(formats)]
        data = serialize_message(build(*sentinels))
        offsets = [_unique_offset(data, struct.pack("<" + code, value))
                   for code, value in zip(formats, sentinels)]
        if offsets != sorted(offsets):
            raise ValueError(f"{msg_type.__name__}: values must be given in serialisation order")
        self._buffer = bytearray(data)
        self._runs = _contiguous_runs(formats, offsets)
        check = [_sentinel(code, index + len(formats)) for index, code in enumerate(formats)]
        if deserialize_message(self.fill(*check), msg_type) != build(*check):
            raise ValueError(f"{msg_type.__name__}: fields cannot be patched in place")

    def fill(self, *values) -> bytes:
        """Return the message's CDR bytes with ``values`` in their fields."""
        buffer = self._buffer
        for packer, offset, start, stop in self._runs:
            packer.pack_into(buffer, offset, *values[start:stop])
        return bytes(buffer)


def _sentinel(code: str, index: int):
    """Return a value of struct type ``code`` whose bytes are unlikely elsewhere in a message."""
    if code == "d":
        return math.pi * 1.0e-7 * (index + 3)
    if code in "iI":
        return 0x3A5A0000 + 0x101 * (index + 1)
    raise ValueError(f"unsupported struct code {code!r}")


def _unique_offset(data: bytes, pattern: bytes) -> int:
    if data.count(pattern) != 1:
        raise ValueError("a sentinel value is not unique in the serialised message")
    return data.find(pattern)


def _contiguous_runs(formats: str, offsets: list) -> list:
    """
    Group adjacent fields into runs, one ``pack_into`` per run.

    Returns ``[(Struct, offset, first value, last value + 1)]``.
    """
    runs = []
    start = 0
    for index in range(1, len(formats) + 1):
        if index == len(formats) or offsets[index] != (
                offsets[index - 1] + struct.calcsize("<" + formats[index - 1])):
            runs.append((struct.Struct("<" + formats[start:index]), offsets[start], start, index))
            start = index
    return runs


# --- the contract's fixed-layout messages, built by pam_ros.messages -------------------

def _stamped_joint_state(sec, nanosec, contraction, elbow_angle, contraction_rate,
                         elbow_rate) -> JointState:
    return messages.joint_state(Time(sec=sec, nanosec=nanosec), contraction, contraction_rate,
                                elbow_angle, elbow_rate)


def _stamped_fluid_pressure(sec, nanosec, pressure) -> FluidPressure:
    return messages.fluid_pressure(pressure, Time(sec=sec, nanosec=nanosec))


def _clock(sec, nanosec) -> Clock:
    return Clock(clock=Time(sec=sec, nanosec=nanosec))


def float64_template() -> SerializedTemplate:
    """Return the std_msgs/Float64 template: ``fill(value)``."""
    return SerializedTemplate(Float64, messages.float64, "d")


def fluid_pressure_template() -> SerializedTemplate:
    """
    Return the sensor_msgs/FluidPressure template, as ``messages.fluid_pressure`` builds it.

    ``fill(sec, nanosec, pressure_pa)``.
    """
    return SerializedTemplate(FluidPressure, _stamped_fluid_pressure, "iId")


def joint_state_template() -> SerializedTemplate:
    """
    Return the sensor_msgs/JointState template, as ``messages.joint_state`` builds it.

    ``fill(sec, nanosec, contraction, elbow_angle, contraction_rate, elbow_rate)``
    (serialisation order).
    """
    return SerializedTemplate(JointState, _stamped_joint_state, "iIdddd")


def clock_template() -> SerializedTemplate:
    """Return the rosgraph_msgs/Clock template: ``fill(sec, nanosec)``."""
    return SerializedTemplate(Clock, _clock, "iI")
