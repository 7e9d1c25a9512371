"""End to end: the real driver against pam_sim's virtual_pic (the emulated rig on a pty)."""
from __future__ import annotations

import time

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


def test_use_sim_time_set_at_run_time_does_not_switch_off_the_watchdog(ros_process, rclpy_node, tmp_path):
    """Issue 20's reproduction: ``use_sim_time`` true on the running driver, then a 3 s stall.

    With no ``/clock`` the node's ROS clock stops; the watchdog runs on the steady clock, so
    the stall still trips it: ERROR on /diagnostics, ``V`` written (a stalled PIC reads it when
    it resumes: its first frames echo tap 0), and the muscle vents.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import FluidPressure, JointState
    from std_srvs.srv import Trigger

    from helpers import call_service, set_parameters

    link = tmp_path / "pic_link"
    pic = ros_process("pam_sim", "virtual_pic", "--ros-args", "-p", f"link:={link}",
                      "-p", "stall_duration:=3.0")
    assert pic.wait_for_output("ready at", timeout=30.0), pic.output()
    driver = ros_process("pam_driver", "driver", "--ros-args", "-p", f"port:={link}")
    joint_states, statuses = [], []
    rclpy_node.create_subscription(JointState, "/joint_states", joint_states.append, 50)

    def on_diag(msg):
        statuses.extend((time.monotonic(), s) for s in msg.status if s.name == "driver: serial link")
    rclpy_node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
    setpoint = rclpy_node.create_publisher(FluidPressure, "/muscle/pressure_setpoint", 10)
    assert spin_until(rclpy_node, lambda: len(joint_states) > 10 and setpoint.get_subscription_count() > 0, 30.0)

    result = set_parameters(rclpy_node, "/driver", {"use_sim_time": True})[0]
    # refused once use_sim_time is read-only; either way the watchdog must still work
    print(f"use_sim_time set: successful={result.successful} {result.reason}")
    tap = ValveChain().tap_for_pressure(3.0e5)

    def pressurised():
        setpoint.publish(FluidPressure(fluid_pressure=3.0e5))
        values = {kv.key: kv.value for kv in statuses[-1][1].values} if statuses else {}
        return values.get("applied_tap") == str(tap)
    assert spin_until(rclpy_node, pressurised, 20.0), "the valve never reached 3 bar after the set"
    n = len(joint_states)
    assert spin_until(rclpy_node, lambda: len(joint_states) > n + 20, 5.0), "frames stopped after the set"

    stall = rclpy_node.create_client(Trigger, "/virtual_pic/stall")
    asked = time.monotonic()
    assert call_service(rclpy_node, stall, Trigger.Request(), 10.0).success

    def keep_commanding(predicate):   # a live tracker keeps sending setpoints during the stall
        def check():
            setpoint.publish(FluidPressure(fluid_pressure=3.0e5))
            return predicate()
        return check

    def tripped():
        return any(t > asked and level(s) == 2 and "watchdog tripped" in s.message
                   for t, s in statuses)
    assert spin_until(rclpy_node, keep_commanding(tripped), 2.5), \
        ([s.message for _, s in statuses[-5:]], driver.output()[-2000:])
    assert driver.wait_for_output("safe state (V, tap 0) sent: watchdog", timeout=1.0), driver.output()[-2000:]
    tripped_at = next(t for t, s in statuses if t > asked and level(s) == 2)
    assert tripped_at - asked < 2.0          # within the 3 s stall
    # the PIC resumes and reads the V: its frames echo tap 0 though setpoints kept coming while tripped
    assert spin_until(rclpy_node, lambda: any(t > asked and {kv.key: kv.value for kv in s.values}
                                              .get("applied_tap") == "0" for t, s in statuses), 10.0)


def level(status) -> int:
    return status.level[0] if isinstance(status.level, (bytes, bytearray)) else int(status.level)
