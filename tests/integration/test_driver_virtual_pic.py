"""End to end: the real driver against pam_sim's virtual_pic (the emulated rig on a pty)."""
from __future__ import annotations

import pytest

from helpers import spin_until
from pam_model.valve import ValveChain

pytestmark = pytest.mark.integration


def test_driver_closes_the_loop_through_the_virtual_pic(ros_process, rclpy_node, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import FluidPressure, JointState

    link = tmp_path / "pic_link"
    pic = ros_process("pam_sim", "virtual_pic", "--ros-args", "-p", f"link:={link}", "-p", "protocol:=v2")
    assert pic.wait_for_output("ready at", timeout=30.0), pic.output()
    ros_process("pam_driver", "driver", "--ros-args", "-p", f"port:={link}")

    joint_states, pressures, diagnostics = [], [], {}
    rclpy_node.create_subscription(JointState, "/joint_states", joint_states.append, 50)
    rclpy_node.create_subscription(FluidPressure, "/muscle/pressure",
                                   lambda m: pressures.append(m.fluid_pressure), 50)

    def on_diag(msg):
        for status in msg.status:
            if status.name == "driver: serial link":
                diagnostics.update({kv.key: kv.value for kv in status.values})
    rclpy_node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
    setpoint = rclpy_node.create_publisher(FluidPressure, "/muscle/pressure_setpoint", 10)

    assert spin_until(rclpy_node, lambda: len(joint_states) > 10, 30.0), "no /joint_states via the virtual PIC"
    rest = joint_states[-1].position[0]
    assert spin_until(rclpy_node, lambda: setpoint.get_subscription_count() > 0, 10.0)

    chain = ValveChain()
    tap = chain.tap_for_pressure(4.0e5)

    def pressurised():
        setpoint.publish(FluidPressure(fluid_pressure=4.0e5))
        return bool(pressures) and abs(pressures[-1] - chain.pressure_for_tap(tap)) < 0.1e5
    assert spin_until(rclpy_node, pressurised, 30.0), f"muscle pressure {pressures[-1:]} never reached tap {tap}"
    # the PIC echoes the applied tap (v2) and the muscle contracts under 4 bar; the setpoint
    # is held by publishing it (the PIC vents after 0.5 s without a command)
    def holding(condition):
        return lambda: pressurised() is not None and condition()
    assert spin_until(rclpy_node, holding(lambda: diagnostics.get("applied_tap") == str(tap)),
                      10.0), diagnostics
    assert spin_until(rclpy_node, holding(lambda: joint_states[-1].position[0] > rest + 0.002),
                      10.0)
    assert diagnostics["lost_frames"] == "0" and diagnostics["link"] == "connected"
