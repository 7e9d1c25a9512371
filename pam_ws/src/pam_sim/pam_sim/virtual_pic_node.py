"""
``virtual_pic``: the emulated PIC (``pam_core.sim.virtual_pic``) as a ROS node.

The serial side is the plain program's (pty at ``link``, frames paced at the
``baud`` line rate, ``T###``/``V`` commands). The node adds what the real rig
cannot give but tests need: ground truth on ``sim/joint_states`` (stamped
with simulated time, wall time at start + simulated seconds) and true pressure
on ``muscle/pressure``, both at ``state_rate``; ``/diagnostics`` at 1 Hz; and
fault triggers as std_srvs/Trigger services ``~/stall`` and ``~/unplug``
(durations from the ``stall_duration`` / ``unplug_duration`` parameters).
SIGUSR1 / SIGUSR2 also stall / unplug, as in the plain program. Live
parameters (fault probabilities and durations, noise, payload) act between two
frames.
"""
from __future__ import annotations

import signal
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import FluidPressure, JointState
from std_srvs.srv import Trigger

from pam_core.sim.settings import VirtualPicSettings
from pam_core.sim.virtual_pic import VirtualPic, from_settings
from pam_ros import messages
from pam_ros.node_main import ParameterError, main_for
from pam_ros.parameters import LiveSettings, declare_settings

QOS_DEPTH = 10


class VirtualPicNode(Node):
    """ROS wrapper of the emulated PIC (parameters, ground truth, fault services)."""

    DESCRIPTION = ("virtual_pic: the rig's PIC16F877A emulated on a pseudo-terminal. The\n"
                   "driver opens its link (a symlink, default /tmp/pam_virtual_pic) as it\n"
                   "would the real serial port; the simulated muscle answers its commands.")
    SETTINGS = VirtualPicSettings
    NODE_NAME = "virtual_pic"

    def __init__(self):
        super().__init__(self.NODE_NAME)
        s = declare_settings(self, VirtualPicSettings)
        try:
            self.pic = from_settings(s, on_event=self._on_event)
        except ValueError as exc:
            raise ParameterError(str(exc)) from None
        self.live = LiveSettings(self, s, self._apply)
        self.pub_truth = self.create_publisher(JointState, "sim/joint_states", QOS_DEPTH)
        self.pub_pressure = self.create_publisher(FluidPressure, "muscle/pressure", QOS_DEPTH)
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", QOS_DEPTH)
        self.create_service(Trigger, "~/stall", self._on_stall)
        self.create_service(Trigger, "~/unplug", self._on_unplug)
        self.create_timer(1.0 / s.state_rate, self._publish_truth)
        self.create_timer(1.0, self._publish_diagnostics)
        config = self.pic.config
        try:
            self.pic.start()
        except OSError as exc:
            raise ParameterError(f"link {config.link!r} cannot be created: {exc}") from None
        signal.signal(signal.SIGUSR1, lambda *_: self.pic.request_stall())
        signal.signal(signal.SIGUSR2, lambda *_: self.pic.request_unplug())
        self.get_logger().info(f"ready at {config.link} ({config.protocol}, {config.baud:g} baud, "
                               f"{1.0 / config.frame_period:.1f} frames/s)")

    def _apply(self, old: VirtualPicSettings, new: VirtualPicSettings) -> None:
        self.pic.update(**{name: getattr(new, name) for name in VirtualPic.LIVE
                           if getattr(new, name) != getattr(old, name)})

    def _on_event(self, text: str) -> None:
        # Called from the PIC thread: the logger is thread-safe.
        self.get_logger().info(text)

    def _on_stall(self, request, response):
        self.pic.request_stall()
        response.success = True
        response.message = f"stalling for {self.pic.config.stall_duration:g} s"
        return response

    def _on_unplug(self, request, response):
        self.pic.request_unplug()
        response.success = True
        response.message = f"unplugged for {self.pic.config.unplug_duration:g} s"
        return response

    def _publish_truth(self) -> None:
        truth = self.pic.truth
        if truth is None:
            return
        stamp = messages.stamp_from_ns(self.pic.wall_epoch_ns + round(truth.sim_time * 1e9))
        self.pub_truth.publish(messages.joint_state(stamp, truth.contraction,
                                                    truth.contraction_rate, truth.elbow_angle,
                                                    truth.elbow_rate))
        self.pub_pressure.publish(messages.fluid_pressure(truth.pressure, stamp))

    def _publish_diagnostics(self) -> None:
        level, message, values = self.pic.diagnostic()
        status = messages.diagnostic_status("virtual_pic: link", level, message,
                                            {**values, **self.live.diagnostic_values()})
        self.pub_diagnostics.publish(messages.diagnostic_array(
            messages.stamp_from_ns(time.time_ns()), status))

    def shutdown(self) -> None:
        """Stop the emulator thread and remove the link."""
        self.pic.stop()


main = main_for(VirtualPicNode, executor="single")
