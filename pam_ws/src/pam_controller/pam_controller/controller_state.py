"""
``tracker/controller_state``'s message: a pre-serialised ``sensor_msgs/JointState``.

The layout (role names, which array holds what) is
``pam_core.control.controller_state``'s; only the stamp and the numbers are
patched per sample (``pam_ros.serialized``), so the 500 Hz answer pays one
``pack_into`` per array, not an rclpy message conversion.
"""
from __future__ import annotations

from sensor_msgs.msg import JointState

from pam_core.control.controller_state import ROLES, ControllerState
from pam_ros.serialized import SerializedTemplate

_COUNT = len(ROLES)


def controller_state_message(sec: int, nanosec: int, *values: float) -> JointState:
    """Return the message of one sample: its stamp, then positions, velocities, efforts."""
    msg = JointState(name=list(ROLES), position=list(values[:_COUNT]),
                     velocity=list(values[_COUNT:2 * _COUNT]), effort=list(values[2 * _COUNT:]))
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    return msg


class ControllerStateTemplate:
    """The serialised message with its stamp and numbers patched per sample."""

    def __init__(self):
        self._template = SerializedTemplate(JointState, controller_state_message,
                                            "iI" + "d" * (3 * _COUNT))

    def fill(self, sec: int, nanosec: int, state: ControllerState) -> bytes:
        """Return the CDR bytes of ``state`` stamped ``sec``, ``nanosec``."""
        return self._template.fill(sec, nanosec, *state.values())
