"""Builders for the contract's messages (interfaces.md), so every node fills them alike."""
from __future__ import annotations

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64

JOINT_NAMES = ["muscle", "elbow"]  # muscle: contraction (m); elbow: angle (rad)

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR
STALE = DiagnosticStatus.STALE


NS_PER_S = 1_000_000_000


def sec_nanosec(ns: int) -> tuple[int, int]:
    """(sec, nanosec) of a time in ns, as a ``builtin_interfaces/Time`` holds it."""
    return divmod(ns, NS_PER_S)


def stamp_from_ns(ns: int) -> Time:
    sec, nanosec = sec_nanosec(ns)
    return Time(sec=sec, nanosec=nanosec)


def ns_from_stamp(stamp: Time) -> int:
    return stamp.sec * NS_PER_S + stamp.nanosec


def float64(value: float) -> Float64:
    return Float64(data=float(value))


def fluid_pressure(pressure_pa: float, stamp: Time | None = None,
                   frame_id: str = "muscle") -> FluidPressure:
    msg = FluidPressure()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.fluid_pressure = float(pressure_pa)
    msg.variance = 0.0
    return msg


def joint_state(stamp: Time, contraction: float, contraction_rate: float,
                elbow_angle: float, elbow_rate: float) -> JointState:
    """/joint_states and /sim/joint_states: joints ``muscle`` and ``elbow``."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(JOINT_NAMES)
    msg.position = [float(contraction), float(elbow_angle)]
    msg.velocity = [float(contraction_rate), float(elbow_rate)]
    return msg


def diagnostic_status(name: str, level: int, message: str, values: dict | None = None,
                      hardware_id: str = "pam_rig") -> DiagnosticStatus:
    status = DiagnosticStatus()
    status.level = bytes([level]) if isinstance(level, int) else level
    status.name = name
    status.message = message
    status.hardware_id = hardware_id
    status.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in (values or {}).items()]
    return status


def diagnostic_array(stamp: Time, *statuses: DiagnosticStatus) -> DiagnosticArray:
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = list(statuses)
    return msg


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)
