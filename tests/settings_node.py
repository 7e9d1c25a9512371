"""
A small node whose parameters come from a settings dataclass, for `pam param` tests.

    python tests/settings_node.py [--help] [--ros-args -r __ns:=/left -p amplitude:=0.02 ...]

It declares ``ExampleSettings`` with ``pam_ros.parameters.declare_settings`` and
answers sets through ``LiveSettings``, as the suite's nodes do: read-only
settings are refused by rclpy, live ones checked (a ``slow`` mode is limited to
0.02 m, a cross-field rule the node's apply refuses) and logged. It publishes
its current amplitude on ``settings/amplitude`` (std_msgs/Float64, 10 Hz) and
logs ``ready`` once up, so a test sees a set take effect on the running node.
"""
from __future__ import annotations

from dataclasses import dataclass

from rclpy.node import Node
from std_msgs.msg import Float64

from pam_core.settings import SettingError, setting
from pam_ros.node_main import main_for
from pam_ros.parameters import LiveSettings, declare_settings


@dataclass(frozen=True)
class ExampleSettings:
    """The example node's parameters."""

    port: str = setting("/dev/ttyUSB0", "Serial device of the PIC.")
    rate: float = setting(500.0, "Samples per second.", unit="Hz", low=0.0, low_open=True)
    amplitude: float = setting(0.01, "Half the peak-to-peak excursion.", unit="m", low=0.0,
                               high=0.025, live=True)
    mode: str = setting("fast", "How to go.", choices=("fast", "slow"), live=True)
    harmonics: int = setting(8, "Harmonics learnt.", low=1, high=50, live=True)
    dither: bool = setting(True, "Dither the valve command.", live=True)
    coefficients: tuple = setting((-0.0625, 0.025), "Calibration polynomial.", unit="m")


class ExampleNode(Node):
    """A node with settings, live sets and a topic showing the live amplitude."""

    SETTINGS = ExampleSettings
    NODE_NAME = "example"

    def __init__(self):
        super().__init__(self.NODE_NAME)
        self.settings = LiveSettings(self, declare_settings(self, ExampleSettings), self._apply)
        self.pub = self.create_publisher(Float64, "settings/amplitude", 10)
        self.create_timer(0.1, lambda: self.pub.publish(
            Float64(data=self.settings.current.amplitude)))
        self.get_logger().info("ready")

    @staticmethod
    def _apply(_old, new) -> None:
        if new.mode == "slow" and new.amplitude > 0.02:
            raise SettingError("slow mode is limited to 0.02 m")


main = main_for(ExampleNode)

if __name__ == "__main__":
    main()
