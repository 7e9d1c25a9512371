"""The `virtual_pic` node as a real process: serial framing, commands, services, and the real driver on it."""
import os
import time

import pytest
import serial

from helpers import spin_until

pytestmark = pytest.mark.integration

BAR = 1.0e5


def read_for(port, seconds):
    data = b""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        data += port.read(4096)
    return data


def wait_for_link(path, proc, timeout=30.0):
    deadline = time.monotonic() + timeout
    while not os.path.lexists(path) and time.monotonic() < deadline and proc.alive():
        time.sleep(0.05)
    assert os.path.lexists(path), proc.output()


def call(node, client, timeout=10.0):
    from std_srvs.srv import Trigger
    assert client.wait_for_service(timeout_sec=timeout)
    future = client.call_async(Trigger.Request())
    assert spin_until(node, future.done, timeout)
    return future.result()


def test_node_serves_frames_applies_taps_and_injects_stall_and_unplug(ros_process, rclpy_node, tmp_path):
    from pam_core.driver.codec import FrameParser, encode_tap_command
    from sensor_msgs.msg import FluidPressure, JointState
    from std_srvs.srv import Trigger

    link = str(tmp_path / "pic")
    proc = ros_process("pam_sim", "virtual_pic", "--ros-args", "-p", f"link:={link}", "-p", "baud:=115200.0",
                       "-p", "stall_duration:=1.0", "-p", "unplug_duration:=0.5")
    wait_for_link(link, proc)
    pressures, truth = [], []
    rclpy_node.create_subscription(FluidPressure, "/muscle/pressure", lambda m: pressures.append(m.fluid_pressure), 10)
    rclpy_node.create_subscription(JointState, "/sim/joint_states", lambda m: truth.append(m), 10)
    assert spin_until(rclpy_node, lambda: len(truth) > 5, 15.0), proc.output()
    assert list(truth[-1].name) == ["muscle", "elbow"]
    assert pressures[-1] == pytest.approx(0.0, abs=1.0)

    parser = FrameParser("v2")
    with serial.Serial(link, timeout=0.05) as port:
        rest = parser.feed(read_for(port, 0.3))
        assert len(rest) > 100 and rest[-1].tap == 0
        port.write(encode_tap_command(150))
        frames = parser.feed(read_for(port, 0.4))
        port.write(encode_tap_command(150))    # a host holds a tap by re-sending it
    assert frames[-1].tap == 150 and frames[-1].millivolts > rest[-1].millivolts
    assert spin_until(rclpy_node, lambda: pressures[-1] > 3.0 * BAR, 5.0)

    stall = rclpy_node.create_client(Trigger, "/virtual_pic/stall")
    unplug = rclpy_node.create_client(Trigger, "/virtual_pic/unplug")
    with serial.Serial(link, timeout=0.05) as port:
        parser.feed(read_for(port, 0.1))
        assert call(rclpy_node, stall).success
        time.sleep(0.1)
        port.reset_input_buffer()
        assert read_for(port, 0.2) == b""           # stalled (for 1 s): silence
        assert FrameParser("v2").feed(read_for(port, 1.5))   # and back
    assert call(rclpy_node, unplug).success
    deadline = time.monotonic() + 3
    while os.path.lexists(link) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not os.path.lexists(link)
    wait_for_link(link, proc, timeout=5.0)
    with serial.Serial(link, timeout=0.05) as port:
        again = FrameParser("v2").feed(read_for(port, 0.3))
    # the host silent for > 0.5 s: vented, as the firmware does (frames go on)
    assert len(again) > 100 and again[-1].tap == 0
    assert "re-plugged" in proc.output()


def test_drops_and_corruption_are_visible_to_the_drivers_parser(ros_process, tmp_path):
    from pam_core.driver.codec import FrameParser

    link = str(tmp_path / "pic")
    proc = ros_process("pam_sim", "virtual_pic", "--ros-args", "-p", f"link:={link}", "-p", "baud:=115200.0",
                       "-p", "drop_probability:=0.1", "-p", "corrupt_probability:=0.005", "-p", "seed:=4")
    wait_for_link(link, proc)
    parser = FrameParser("v2")
    with serial.Serial(link, timeout=0.05) as port:
        parser.feed(read_for(port, 1.0))
    c = parser.counters
    assert c.good > 200
    assert c.lost > 20      # ~10 % of ~600 frames, as counter gaps
    assert c.bad > 5        # 1 - 0.995^17 ~ 8 % of frames hit


def test_the_real_driver_runs_against_the_virtual_pic(ros_process, rclpy_node, tmp_path):
    from sensor_msgs.msg import FluidPressure, JointState
    from std_msgs.msg import Float64

    link = str(tmp_path / "pic")
    pic = ros_process("pam_sim", "virtual_pic", "--ros-args", "-p", f"link:={link}", "-p", "baud:=115200.0")
    wait_for_link(link, pic)
    driver = ros_process("pam_driver", "driver", "--ros-args", "-p", f"port:={link}", "-p", "baud:=115200")
    got = {"/muscle/contraction": [], "/joint_states": [], "/valve/current_command": [], "/muscle/pressure": []}
    types = {"/muscle/contraction": Float64, "/joint_states": JointState, "/valve/current_command": Float64,
             "/muscle/pressure": FluidPressure}
    for topic, msg_type in types.items():
        rclpy_node.create_subscription(msg_type, topic, lambda m, t=topic: got[t].append(m), 50)
    sensors = ("/muscle/contraction", "/joint_states", "/muscle/pressure")
    assert spin_until(rclpy_node, lambda: all(len(got[t]) > 3 for t in sensors) or not driver.alive(), 30.0), \
        ({t: len(v) for t, v in got.items()}, driver.output() + pic.output())
    assert list(got["/joint_states"][-1].name) == ["muscle", "elbow"]
    rest = got["/muscle/contraction"][-1].data
    pub = rclpy_node.create_publisher(FluidPressure, "/muscle/pressure_setpoint", 10)
    assert spin_until(rclpy_node, lambda: pub.get_subscription_count() > 0, 10.0)
    msg = FluidPressure()
    msg.fluid_pressure = 3.0 * BAR
    end = time.monotonic() + 1.5
    while time.monotonic() < end:   # the driver's watchdog and the tracker's habit: a stream of setpoints
        pub.publish(msg)
        spin_until(rclpy_node, lambda: False, 0.02)
    assert got["/valve/current_command"], driver.output()
    assert got["/muscle/pressure"][-1].fluid_pressure > 2.0 * BAR
    assert got["/muscle/contraction"][-1].data > rest + 0.005
    assert got["/valve/current_command"][-1].data > 8e-3


@pytest.mark.parametrize("param,message", [("protocol:=v3", "protocol"), ("drop_probability:=1.5", "drop_probability")])
def test_bad_parameters_exit_2_with_a_clear_message(ros_process, tmp_path, param, message):
    proc = ros_process("pam_sim", "virtual_pic", "--ros-args", "-p", f"link:={tmp_path / 'pic'}", "-p", param)
    proc.popen.wait(30)
    out = proc.output()
    assert proc.popen.returncode == 2, out
    assert "parameter error" in out and message in out
    assert not os.path.lexists(tmp_path / "pic")


def test_live_fault_settings_act_from_the_next_frame(ros_process, rclpy_node, tmp_path):
    from pam_core.driver.codec import FrameParser
    from std_srvs.srv import Trigger

    from helpers import set_parameters

    link = str(tmp_path / "pic")
    proc = ros_process("pam_sim", "virtual_pic", "--ros-args", "-p", f"link:={link}",
                       "-p", "baud:=115200.0", "-p", "seed:=2")
    wait_for_link(link, proc)
    with serial.Serial(link, timeout=0.05) as port:
        clean = FrameParser("v2")
        clean.feed(read_for(port, 0.5))
        assert clean.counters.good > 100 and clean.counters.lost == 0

        refused = set_parameters(rclpy_node, "/virtual_pic", {"baud": 9600.0})[0]
        assert not refused.successful and "read-only" in refused.reason
        bad = set_parameters(rclpy_node, "/virtual_pic", {"drop_probability": 1.5})[0]
        assert not bad.successful
        ok = set_parameters(rclpy_node, "/virtual_pic", {"drop_probability": 0.2,
                                                         "stall_duration": 0.3})
        assert all(r.successful for r in ok), [r.reason for r in ok]
        port.reset_input_buffer()
        lossy = FrameParser("v2")
        lossy.feed(read_for(port, 1.0))
    assert lossy.counters.lost > 20 and lossy.counters.good > 100   # ~20 % of ~680 frames
    stall = rclpy_node.create_client(Trigger, "/virtual_pic/stall")
    assert call(rclpy_node, stall).message == "stalling for 0.3 s"
