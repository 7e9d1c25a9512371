"""
The floor of the tracker's sample-to-setpoint latency: a relay built the way the tracker is.

    python bench/latency_relay.py [--ros-args ...]

Takes ``joint_states`` on a ``pam_ros.subscription_thread.SubscriptionThread`` (keep-last 1,
as the tracker does) and answers each sample at once with a pre-serialised
``muscle/pressure_setpoint`` (``pam_ros.serialized``) carrying the sample's stamp and a
constant pressure; nothing else. ``bench_trajectory`` runs it in the tracker's place and
compares their latencies. Prints ``relaying`` once its subscription exists.
"""
from __future__ import annotations

import sys

from rclpy.node import Node
from sensor_msgs.msg import FluidPressure, JointState

from pam_ros import serialized
from pam_ros.node_main import run_node
from pam_ros.subscription_thread import SubscriptionThread

PRESSURE = 1.0e5   # Pa: holds the arm a little off its rest pose


class LatencyRelay(Node):
    """Sample in, setpoint with its stamp out, on the tracker's fast path."""

    NODE_NAME = "latency_relay"

    def __init__(self):
        super().__init__(self.NODE_NAME)
        self.pub = self.create_publisher(FluidPressure, "muscle/pressure_setpoint", 10)
        self._cdr = serialized.fluid_pressure_template()
        self._samples = SubscriptionThread(self, JointState, "joint_states", 1, self._on_sample,
                                           suffix="samples").start()
        self.get_logger().info("relaying joint_states to muscle/pressure_setpoint")

    def _on_sample(self, msg: JointState) -> None:
        stamp = msg.header.stamp
        self.pub.publish(self._cdr.fill(stamp.sec, stamp.nanosec, PRESSURE))

    def shutdown(self) -> None:
        """Stop taking samples before the publisher goes away."""
        self._samples.stop()


if __name__ == "__main__":
    sys.exit(run_node(LatencyRelay))
