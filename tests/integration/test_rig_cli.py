"""`pam rig` as a real process tree against the emulated PIC at 9600 baud."""
from __future__ import annotations

import signal
import subprocess
import time

import numpy as np
import pytest

from conftest import PAM
from helpers import spin_until

pytestmark = pytest.mark.integration

LINE_RATE_9600 = 9600 / 170      # frames/s, pam_core.driver.codec.line_frame_rate(9600)


def pam(*args, timeout: float = 90.0) -> subprocess.CompletedProcess:
    return subprocess.run([str(PAM), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def start_pic(ros_process, link, *ros_args):
    pic = ros_process("pam_sim", "virtual_pic", "--ros-args", "-p", f"link:={link}",
                      "-p", "baud:=9600.0", *ros_args)
    assert pic.wait_for_output("ready at", 60), pic.output()
    return pic


def parameter(node: str, name: str) -> str:
    deadline = time.monotonic() + 60
    while True:
        done = pam("param", "get", node, name, "--hide-type", "--timeout", "10")
        if done.returncode == 0 or time.monotonic() > deadline:
            assert done.returncode == 0, done.stderr
            return done.stdout.strip()


def test_rig_tracks_the_sine_and_stops_safely_on_ctrl_c(ros_process, rclpy_node, tmp_path):
    from sensor_msgs.msg import FluidPressure
    from std_msgs.msg import Float64

    link = tmp_path / "pic"
    start_pic(ros_process, link)
    rig = ros_process(argv=[PAM, "rig", "--port", link, "--baud", "9600", "--reference", "sine",
                            "--record", tmp_path / "run"], name="rig")
    assert rig.wait_for_output("[rig] running", 120), rig.output()
    assert "[rig] note:" not in rig.output()  # rig.yaml leaves the link's figures to the baud
    assert float(parameter("/tracker", "sensor_rate")) == pytest.approx(LINE_RATE_9600)
    assert float(parameter("/tracker", "latency")) == pytest.approx(0.0249, abs=1e-4)

    errors, setpoints = [], []
    # the tracker's own error (reference - measured at each sample's time): independent of
    # when the messages reach this process on a loaded host
    rclpy_node.create_subscription(Float64, "/tracker/error", lambda m: errors.append(m.data), 10)
    rclpy_node.create_subscription(FluidPressure, "/muscle/pressure_setpoint",
                                   lambda m: setpoints.append(m.fluid_pressure), 10)
    # past the tracker's lead-in, then 8 periods of the 1 Hz sine
    assert spin_until(rclpy_node, lambda: len(errors) > 2 * LINE_RATE_9600, 120), rig.output()
    errors.clear(), setpoints.clear()
    spin_until(rclpy_node, lambda: False, 8.0)
    assert len(errors) > 100, len(errors)
    rms = float(np.sqrt(np.mean(np.square(errors))))
    # A 500 Hz design on these 56 Hz samples tracked at ~12 mm RMS and saturated nearly
    # always (issue 16); the link's own design is a fraction of a millimetre.
    assert rms < 3e-3, f"RMS {rms * 1e3:.2f} mm"
    saturated = np.mean([p <= 0.0 or p >= 6.0e5 for p in setpoints])
    assert saturated < 0.2, f"{saturated:.0%} of the setpoints at a limit"

    rig.signal(signal.SIGINT)
    assert rig.popen.wait(120) == 0, rig.output()
    out = rig.log_path.read_text()
    assert out.index("[rig] stopping the tracker") < out.index("[rig] stopping the driver")
    assert out.index("[rig] stopping the driver") < out.index("[rig] stopping the recorder")
    assert "safe state V sent" in out and "[rig] stopped: the driver sent the safe state" in out
    assert (tmp_path / "run" / "run.mcap").is_file()
    assert (tmp_path / "run" / "driver.log").is_file()


def test_rig_under_a_namespace_applies_rig_yaml_and_plain_keyed_files(ros_process, tmp_path):
    link = tmp_path / "pic"
    start_pic(ros_process, link, "-r", "__ns:=/left")
    mine = tmp_path / "mine.yaml"
    mine.write_text("tracker:\n  ros__parameters:\n    amplitude: 0.008\n    sensor_rate: 500.0\n")
    rig = ros_process(argv=[PAM, "rig", "--port", link, "--namespace", "left",
                            "--params-file", mine], name="rig")
    assert rig.wait_for_output("[rig] running", 120), rig.output()
    assert float(parameter("/left/tracker", "amplitude")) == 0.008          # mine.yaml
    assert "[rig] note: the params files' tracker sensor_rate 500 is replaced by 56.47" in \
        rig.output()                                                         # the baud's wins
    assert float(parameter("/left/tracker", "sensor_rate")) == pytest.approx(LINE_RATE_9600)
    assert parameter("/left/driver", "port") == str(link)
    rig.signal(signal.SIGINT)
    assert rig.popen.wait(120) == 0, rig.output()
    assert "safe state V sent" in rig.log_path.read_text()


@pytest.fixture
def silent_port():
    """A terminal nothing answers on (a pty whose other end stays open and quiet)."""
    import os

    master, slave = os.openpty()
    yield os.ttyname(slave)
    os.close(slave)
    os.close(master)


def test_a_node_failing_at_start_is_its_error_line_and_exit_1(tmp_path, silent_port):
    port = silent_port
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**/driver:\n  ros__parameters:\n    protocol: v9\n")
    done = pam("rig", "--port", port, "--params-file", bad, timeout=180)
    assert done.returncode == 1, done.stdout
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("pam rig: driver exited at start with code 2:") and "v9" in last, \
        done.stderr
    assert done.stderr.count("pam rig:") == 1, done.stderr
    assert "[tracker]" not in done.stdout     # never started


@pytest.mark.parametrize("argv, code, words", [
    (["--port", "/dev/pam-no-such-port"], 1, "serial port /dev/pam-no-such-port does not exist"),
    (["--port", "PTY", "--params-file", "/nonexistent.yaml"], 1,
     "params file '/nonexistent.yaml' does not exist"),
    (["--port", "PTY", "--namespace", "a b"], 2, "--namespace: not a node name"),
    (["--port", "PTY", "--baud", "12.5"], 2, "--baud: must be a positive whole number"),
    (["--port", "/dev/null"], 1, "/dev/null is a device but not a terminal, so not a serial port"),
    (["--port", "/"], 1, "/ is a directory, not a serial port"),
])
def test_bad_input_is_one_line_before_anything_starts(argv, code, words, silent_port):
    argv = [silent_port if a == "PTY" else a for a in argv]
    done = pam("rig", *argv)
    assert done.returncode == code, done.stderr
    lines = done.stderr.strip().splitlines()
    assert words in lines[-1], done.stderr
    assert code == 2 or len(lines) == 1, done.stderr    # usage errors show the usage first
    assert "[driver]" not in done.stdout


def test_a_regular_file_for_a_port_is_refused_at_once(tmp_path):
    port = tmp_path / "ttyUSB0"
    port.write_text("")
    started = time.monotonic()
    done = pam("rig", "--port", port)
    took = time.monotonic() - started
    assert done.returncode == 1 and done.stderr == \
        f"pam rig: {port} is a regular file, not a serial port (the PIC's USB-serial adapter: " \
        "ls -l /dev/serial/by-id/)\n", done.stderr
    assert "[driver]" not in done.stdout
    assert took < 10.0, took  # ~1 s of interpreter start; the driver's retries took 30 s


def test_the_valve_is_vented_even_if_pam_rig_is_killed(ros_process, rclpy_node, tmp_path):
    """
    Vent the valve when `pam rig` is killed: the driver still sends V.

    Its children get SIGINT (their parent-death signal), and the driver's output is a file,
    not a pipe to the dead supervisor.
    """
    import os

    import psutil
    from diagnostic_msgs.msg import DiagnosticArray

    link = tmp_path / "pic"
    start_pic(ros_process, link)
    taps = []

    def on_diagnostics(msg):
        for status in msg.status:
            if status.name.startswith("virtual_pic"):
                taps.extend(int(kv.value) for kv in status.values if kv.key == "tap")
    rclpy_node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
    rig = ros_process(argv=[PAM, "rig", "--port", link, "--reference", "sine"], name="rig")
    assert rig.wait_for_output("[rig] running", 120), rig.output()
    assert spin_until(rclpy_node, lambda: taps and taps[-1] > 0, 60), taps[-5:]
    os.kill(rig.pid, signal.SIGKILL)
    taps.clear()
    assert spin_until(rclpy_node, lambda: len(taps) >= 2 and taps[-1] == 0, 60), taps[-5:]

    def nodes_left():
        return [p for p in psutil.process_iter(["cmdline"])
                if any(str(link) in part for part in p.info["cmdline"] or [])
                and "virtual_pic" not in " ".join(p.info["cmdline"])]
    deadline = time.monotonic() + 30
    while nodes_left() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert nodes_left() == []
