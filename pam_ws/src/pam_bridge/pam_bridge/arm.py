"""
The arm in 3D: ``/joint_states`` and the muscle's pressure into transforms and a scene.

Taps on the joint-state and pressure feeds keep only the newest message; on the take
thread, at most ``rate`` times a second and only when a new joint state came, the newest
is decoded and turned into a ``foxglove.FrameTransforms`` (every joint of
``pam_model.urdf``, the elbow at the sampled angle, stamped with the sample's time) and a
``foxglove.SceneUpdate`` (the muscle between its anchors, coloured by pressure). The
pressure is the sim's true ``muscle/pressure`` while it is fresh, else the tracker's
``muscle/pressure_setpoint`` (the rig has no pressure sensor).
"""

from __future__ import annotations

import math

from rclpy.serialization import deserialize_message
from sensor_msgs.msg import FluidPressure, JointState

from pam_model import urdf
from pam_bridge import scene

PRESSURE_FRESH_NS = 1_000_000_000  # a measured pressure older than this gives way to the setpoint


def period_ns(rate: float) -> int:
    """
    Return the output period, ns, of a rate in Hz.

    Raises
    ------
    ValueError
        A rate that is not a positive number giving a period of at least 1 ns.

    """
    if not (math.isfinite(rate) and 0.0 < rate <= 1e9) or not math.isfinite(1e9 / rate):
        raise ValueError(f"transform_rate must be a positive rate in Hz, got {rate!r}")
    return int(1e9 / rate)


class ArmView:
    """
    Derived channels of the arm; ``tick(now_ns)`` runs on the take thread.

    Parameters
    ----------
    params : pam_model.params.RigParams
        Geometry and ``valve.max_pressure`` (the colour scale).
    prefix : str
        Frame name prefix (as in the URDF).
    rate : float
        Hz, at most, of the output.
    transforms_feed, scene_feed : Feed
        Where the encoded messages go.

    """

    def __init__(self, params, prefix: str, rate: float, transforms_feed, scene_feed):
        self.params = params
        self.joints = urdf.joints(params, prefix)
        self.frame = prefix + "upper_arm"
        self.period_ns = period_ns(rate)
        self.transforms_feed = transforms_feed
        self.scene_feed = scene_feed
        self._joint_state = None  # (receive ns, cdr)
        self._fresh = False
        self._pressure = None  # (receive ns, cdr) of muscle/pressure
        self._setpoint = None  # of muscle/pressure_setpoint
        self._next_ns = 0
        self.published = 0

    def set_rate(self, rate: float) -> None:
        """Change the highest output rate, Hz (a live parameter; from the next output on)."""
        self.period_ns = period_ns(rate)

    # taps: called on the take thread with the newest message of each take
    def on_joint_state(self, receive_ns: int, data: bytes) -> None:
        self._joint_state = (receive_ns, data)
        self._fresh = True

    def on_pressure(self, receive_ns: int, data: bytes) -> None:
        self._pressure = (receive_ns, data)

    def on_setpoint(self, receive_ns: int, data: bytes) -> None:
        self._setpoint = (receive_ns, data)

    def pressure(self, now_ns: int) -> tuple[float | None, str]:
        """(Pa or None, where it came from)."""
        if self._pressure is not None and now_ns - self._pressure[0] < PRESSURE_FRESH_NS:
            return deserialize_message(self._pressure[1], FluidPressure).fluid_pressure, "measured"
        if self._setpoint is not None:
            return deserialize_message(self._setpoint[1], FluidPressure).fluid_pressure, "setpoint"
        return None, ""

    def tick(self, now_ns: int) -> None:
        if not self._fresh or now_ns < self._next_ns:
            return
        if not (self.transforms_feed.targets or self.scene_feed.targets):
            return
        self._fresh = False
        self._next_ns = now_ns + self.period_ns
        receive_ns, data = self._joint_state
        msg = deserialize_message(data, JointState)
        try:
            angle = float(msg.position[list(msg.name).index(urdf.ELBOW_JOINT)])
        except (ValueError, IndexError):
            return  # no elbow in this message: nothing to draw
        if not math.isfinite(angle):
            return
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec or receive_ns
        transforms = urdf.joint_transforms(self.joints, {urdf.ELBOW_JOINT: angle})
        self.transforms_feed.deliver(receive_ns, scene.frame_transforms(transforms, stamp_ns))
        if self.scene_feed.targets:
            origin, insertion = urdf.muscle_anchors(self.params, angle)
            pressure, source = self.pressure(now_ns)
            self.scene_feed.deliver(
                receive_ns,
                scene.muscle_scene(
                    origin,
                    insertion,
                    pressure,
                    self.params.valve.max_pressure,
                    self.frame,
                    stamp_ns,
                    source,
                ),
            )
        self.published += 1
