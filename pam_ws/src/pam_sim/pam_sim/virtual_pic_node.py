"""``virtual_pic``: the emulated PIC (``pam_core.sim.virtual_pic``) as a ROS node.

The serial side is the plain program's (pty at ``link``, frames paced at the
``baud`` line rate, ``T###``/``V`` commands). The node adds what the real rig
cannot give but tests need: ground truth on ``/sim/joint_states`` (stamped
with simulated time, wall time at start + simulated seconds) and true pressure
on ``/muscle/pressure``, both at ``state_rate``; ``/diagnostics`` at 1 Hz; and
fault triggers as std_srvs/Trigger services ``~/stall`` and ``~/unplug``
(durations from the ``stall_duration`` / ``unplug_duration`` parameters).
SIGUSR1 / SIGUSR2 also stall / unplug, as in the plain program.
"""
from __future__ import annotations

import signal
import time

from rclpy.node import Node

from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import FluidPressure, JointState
from std_srvs.srv import Trigger

from pam_ros import messages
from pam_ros.node_main import ParameterError, main_for

from pam_ros.parameters import read_parameters
from pam_core.sim.realtime import validate_rate
from pam_core.sim.virtual_pic import DEFAULT_LINK, VirtualPic, VirtualPicConfig, build_firmware, load_model

QOS_DEPTH = 10

DEFAULTS = {
    "link": DEFAULT_LINK, "baud": 9600.0, "protocol": "v2",
    "loop_delay": -1.0,            # s; negative: the protocol's default (0.05 v1, 0.0 v2)
    "physics_rate": 1000.0, "state_rate": 100.0,
    "params_file": "", "payload": 0.0, "sensor_noise": 0.0, "seed": -1, "initial_tap": 0,
    "corrupt_probability": 0.0, "drop_probability": 0.0,
    "stall_duration": 1.0, "unplug_duration": 1.0,
}


class VirtualPicNode(Node):
    def __init__(self):
        super().__init__("virtual_pic")
        cfg = read_parameters(self, DEFAULTS)
        try:
            state_rate = validate_rate("state_rate", cfg["state_rate"])
            config = VirtualPicConfig(
                link=cfg["link"], baud=cfg["baud"], protocol=cfg["protocol"],
                loop_delay=None if cfg["loop_delay"] < 0 else cfg["loop_delay"],
                physics_rate=cfg["physics_rate"], corrupt_probability=cfg["corrupt_probability"],
                drop_probability=cfg["drop_probability"], seed=None if cfg["seed"] < 0 else cfg["seed"],
                stall_duration=cfg["stall_duration"], unplug_duration=cfg["unplug_duration"],
                initial_tap=cfg["initial_tap"]).validate()
            firmware = build_firmware(config, load_model(cfg["params_file"]), cfg["payload"], cfg["sensor_noise"])
        except ValueError as exc:
            raise ParameterError(str(exc)) from None
        self.pic = VirtualPic(config, firmware, on_event=self._on_event)
        self.pub_truth = self.create_publisher(JointState, "sim/joint_states", QOS_DEPTH)
        self.pub_pressure = self.create_publisher(FluidPressure, "muscle/pressure", QOS_DEPTH)
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", QOS_DEPTH)
        self.create_service(Trigger, "~/stall", self._on_stall)
        self.create_service(Trigger, "~/unplug", self._on_unplug)
        self.create_timer(1.0 / state_rate, self._publish_truth)
        self.create_timer(1.0, self._publish_diagnostics)
        self._events: list[str] = []
        try:
            self.pic.start()
        except OSError as exc:
            raise ParameterError(f"link {config.link!r} cannot be created: {exc}") from None
        signal.signal(signal.SIGUSR1, lambda *_: self.pic.request_stall())
        signal.signal(signal.SIGUSR2, lambda *_: self.pic.request_unplug())
        self.get_logger().info(f"ready at {config.link} ({config.protocol}, {config.baud:g} baud, "
                               f"{1.0 / config.frame_period:.1f} frames/s)")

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
        self.pub_truth.publish(messages.joint_state(stamp, truth.contraction, truth.contraction_rate,
                                                    truth.elbow_angle, truth.elbow_rate))
        self.pub_pressure.publish(messages.fluid_pressure(truth.pressure, stamp))

    def _publish_diagnostics(self) -> None:
        pic = self.pic
        c, f = pic.firmware.counters, pic.fault_counters
        now = pic.clock()
        if pic.error is not None:
            level, message = messages.ERROR, f"emulator stopped: {pic.error!r}"
        elif pic.timed_faults.unplugged(now):
            level, message = messages.WARN, "unplugged (fault injection)"
        elif pic.timed_faults.stalled(now):
            level, message = messages.WARN, "stalled (fault injection)"
        else:
            level, message = messages.OK, "running"
        status = messages.diagnostic_status(
            "virtual_pic: link", level, message,
            {"link": pic.config.link, "protocol": pic.config.protocol, "baud": pic.config.baud,
             "frame_rate": 1.0 / pic.config.frame_period, "frames_sent": c.frames_sent,
             "frames_unread": c.frames_unread, "frames_skipped_late": c.frames_skipped_late,
             "commands": c.commands, "bad_commands": c.bad_commands, "taps_clamped": c.taps_clamped,
             "tap": pic.firmware.tap, "frames_dropped": f.frames_dropped,
             "frames_corrupted": f.frames_corrupted, "stalls": f.stalls, "unplugs": f.unplugs,
             "replugs": c.replugs})
        self.pub_diagnostics.publish(messages.diagnostic_array(messages.stamp_from_ns(time.time_ns()), status))

    def shutdown(self) -> None:
        """Stop the emulator thread and remove the link."""
        self.pic.stop()


main = main_for(VirtualPicNode, executor="single")
