"""A node with parameters for the bridge's tests, independent of the suite's nodes.

    python tests/param_node.py

Node ``pam_test_params``: ``gain`` (double, 1.5, live), ``mode`` (string, "hold", live) and
``port`` (string, "/dev/null", read-only: rclpy refuses a set with its own reason).
Prints ``ready`` once its parameter services exist; stops on SIGINT/SIGTERM.
"""

from __future__ import annotations

import sys

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from pam_ros.node_main import spin_until_shutdown


def main() -> int:
    rclpy.init()
    node = Node("pam_test_params")
    node.declare_parameter("gain", 1.5, ParameterDescriptor(description="a live gain"))
    node.declare_parameter("mode", "hold", ParameterDescriptor(description="a live mode"))
    node.declare_parameter(
        "port", "/dev/null", ParameterDescriptor(description="hardware", read_only=True)
    )
    print("ready", flush=True)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        spin_until_shutdown(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
