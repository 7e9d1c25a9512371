"""`pam topic pub` to real subscribers (and the driver), and `hz`/`echo` on a missing topic."""
from __future__ import annotations

import signal
import subprocess
import time

import pytest

from conftest import PAM
from helpers import spin_until

pytestmark = pytest.mark.integration


def pam(*args, timeout: float = 90.0) -> subprocess.CompletedProcess:
    return subprocess.run([str(PAM), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def test_once_waits_for_the_subscriber_and_delivers(rclpy_node, ros_process):
    from sensor_msgs.msg import FluidPressure

    received = []
    rclpy_node.create_subscription(FluidPressure, "/pub_test/pressure", received.append, 10)
    pub = ros_process(argv=[PAM, "topic", "pub", "--once", "/pub_test/pressure",
                            "sensor_msgs/msg/FluidPressure",
                            "{fluid_pressure: 2.0e5, header: {frame_id: muscle}}"], name="pub")
    assert spin_until(rclpy_node, lambda: received and not pub.alive(), 90), pub.output()
    assert pub.popen.returncode == 0, pub.output()
    assert len(received) == 1
    assert received[0].fluid_pressure == 2.0e5 and received[0].header.frame_id == "muscle"
    assert "publishing #1: sensor_msgs.msg.FluidPressure(" in pub.output()


def test_times_sends_n_at_the_rate(rclpy_node, ros_process):
    from std_msgs.msg import Float64

    received = []
    rclpy_node.create_subscription(Float64, "/pub_test/n", received.append, 10)
    pub = ros_process(argv=[PAM, "topic", "pub", "/pub_test/n", "std_msgs/msg/Float64",
                            "data: 1.5", "--times", "3", "--rate", "20"], name="pub")
    assert spin_until(rclpy_node, lambda: len(received) >= 3 and not pub.alive(), 90), \
        pub.output()
    assert pub.popen.returncode == 0 and [m.data for m in received] == [1.5] * 3


def test_rate_runs_until_ctrl_c_and_exits_cleanly(rclpy_node, ros_process):
    from std_msgs.msg import Float64

    received = []
    rclpy_node.create_subscription(Float64, "/pub_test/rate", received.append, 10)
    pub = ros_process(argv=[PAM, "topic", "pub", "/pub_test/rate", "std_msgs/msg/Float64",
                            "{data: 2}", "-r", "10", "--print", "0"], name="pub")
    assert spin_until(rclpy_node, lambda: len(received) >= 5, 90), pub.output()
    pub.signal(signal.SIGINT)
    assert pub.popen.wait(30) == 0
    assert "Traceback" not in pub.output()


def test_no_subscriber_is_one_line_and_exit_1_nothing_published():
    started = time.monotonic()
    done = pam("topic", "pub", "--once", "/pub_test/nobody", "std_msgs/msg/Float64", "{data: 1}",
               "--max-wait-time-secs", "2")
    assert done.returncode == 1
    assert done.stderr.strip() == ("pam topic pub: no subscriber on /pub_test/nobody within 2 s "
                                   "(0 of 1 matched); nothing published")
    assert "publishing" not in done.stdout
    assert time.monotonic() - started < 60


@pytest.mark.parametrize("argv, words", [
    (["hz", "/nosuch", "--duration", "3"], "no messages on /nosuch in 3 s"),
    (["echo", "/nosuch", "--timeout", "3"], "no messages on /nosuch within 3 s"),
    (["echo", "/nosuch", "--once", "--timeout", "3"], "no messages on /nosuch within 3 s"),
])
def test_hz_and_echo_on_a_missing_topic_end_in_time_and_say_no_messages(argv, words):
    started = time.monotonic()
    done = pam("topic", *argv, timeout=120)
    assert done.returncode == 1, done.stdout + done.stderr
    lines = done.stderr.strip().splitlines()
    assert words in lines[-1], done.stderr                       # the one line it ends with
    assert lines[:-1] in ([], ["waiting for /nosuch to appear (at most 3 s); Ctrl-C stops"]), \
        done.stderr
    assert time.monotonic() - started < 60


def test_echo_timeout_on_a_topic_with_no_messages(rclpy_node, ros_process):
    """The topic exists (a publisher that never publishes): the time still ends it."""
    from std_msgs.msg import Float64

    rclpy_node.create_publisher(Float64, "/pub_test/silent", 10)
    echo = ros_process(argv=[PAM, "topic", "echo", "/pub_test/silent", "--timeout", "8"],
                       name="echo")
    assert spin_until(rclpy_node, lambda: not echo.alive(), 90)
    assert echo.popen.returncode == 1
    assert "no messages on /pub_test/silent within 8 s" in echo.output()
    assert "did not appear" not in echo.output()


def test_the_driver_commands_a_pressure_published_by_hand(rclpy_node, ros_process, tmp_path):
    """Bring-up: one pressure by hand through the real driver, against the emulated PIC."""
    from sensor_msgs.msg import FluidPressure
    from std_msgs.msg import Float64

    link = tmp_path / "pic"
    pic = ros_process("pam_sim", "virtual_pic", "--ros-args", "-p", f"link:={link}")
    assert pic.wait_for_output("ready at", 60), pic.output()
    driver = ros_process("pam_driver", "driver", "--ros-args", "-p", f"port:={link}")
    assert driver.wait_for_output(f"serial port {link} open", 60), driver.output()
    currents, pressures = [], []
    rclpy_node.create_subscription(Float64, "/valve/current_command",
                                   lambda m: currents.append(m.data), 10)
    rclpy_node.create_subscription(FluidPressure, "/muscle/pressure",
                                   lambda m: pressures.append(m.fluid_pressure), 10)
    # 2 bar: 4 mA + 2 bar * 16 mA / 8 bar = 8 mA (the contract's default chain), nearest tap.
    # Published at 5 Hz: a watchdog trip on a loaded host vents the valve until the next one.
    pub = ros_process(argv=[PAM, "topic", "pub", "/muscle/pressure_setpoint",
                            "sensor_msgs/msg/FluidPressure", "{fluid_pressure: 2.0e5}",
                            "--rate", "5", "--print", "0"], name="pub")
    assert spin_until(rclpy_node, lambda: any(abs(c - 8.0e-3) < 0.1e-3 for c in currents), 90), \
        (currents[-5:], pub.output(), driver.output())
    assert spin_until(rclpy_node, lambda: any(abs(p - 2.0e5) < 0.05e5 for p in pressures), 60), \
        pressures[-5:]
    pub.stop()
    assert driver.stop() == 0
    assert "safe state V sent" in driver.log_path.read_text()


def test_echo_field_csv_and_qos_and_list_count_on_a_live_topic(ros_process):
    import sys
    from pathlib import Path

    publisher = Path(__file__).resolve().parents[1] / "publisher.py"
    pub = ros_process(argv=[sys.executable, publisher, "/pub_test/js", "/pub_test/_hidden/js",
                            "--kind", "joint_state", "--rate", "20"], name="publisher")
    assert pub.wait_for_output("publishing", 60), pub.output()
    field = pam("topic", "echo", "/pub_test/js", "--once", "--field", "header.stamp.nanosec",
                "--qos-reliability", "best_effort", "--qos-depth", "1", "--timeout", "60")
    assert field.returncode == 0 and field.stdout == "0\n---\n", field.stdout + field.stderr
    csv = pam("topic", "echo", "/pub_test/js", "--once", "--csv", "--timeout", "60")
    assert csv.returncode == 0, csv.stderr
    values = csv.stdout.strip().split(",")
    assert values[3:5] == ["muscle", "elbow"] and len(values) == 9, csv.stdout
    mismatch = pam("topic", "echo", "/pub_test/js", "--once", "--qos-durability",
                   "transient_local", "--timeout", "5")   # a volatile publisher cannot serve it
    assert mismatch.returncode == 1 and "no messages" in mismatch.stderr, mismatch.stderr
    wrong = pam("topic", "echo", "/pub_test/js", "--once", "--field", "header.stmp",
                "--timeout", "60")
    assert wrong.returncode == 1 and "header has no field 'stmp'" in wrong.stderr, wrong.stderr
    listed = pam("topic", "list", "--spin-time", "3")
    assert "/pub_test/js" in listed.stdout.split() and "_hidden" not in listed.stdout
    hidden = pam("topic", "list", "--include-hidden-topics", "--spin-time", "3")
    assert "/pub_test/_hidden/js" in hidden.stdout.split()
    count = pam("topic", "list", "-c", "--include-hidden-topics", "--spin-time", "3")
    assert count.returncode == 0 and int(count.stdout) >= 2, count.stdout  # both of ours at least
