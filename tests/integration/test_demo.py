"""`pam demo`: process orchestration with a stand-in rig, and the real nodes once they exist."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import textwrap
import time

import psutil
import pytest

from conftest import PAM
from pam_bag.info import bag_info
from pam_bringup import demo

pytestmark = pytest.mark.integration

# Publishes the two topics the report needs, achieved = reference - 1 mm, until SIGINT.
FAKE_RIG = textwrap.dedent("""
    import math, signal, time
    import rclpy
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions
    from std_msgs.msg import Float64
    from pam_ros.messages import joint_state, stamp_from_ns
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = Node("fake_rig")
    ref = node.create_publisher(Float64, "/tracker/reference", 10)
    truth = node.create_publisher(JointState := __import__("sensor_msgs.msg", fromlist=["JointState"]).JointState,
                                  "/sim/joint_states", 10)
    running = [True]
    signal.signal(signal.SIGINT, lambda *_: running.__setitem__(0, False))
    print("fake rig up", flush=True)
    t0 = time.time()
    while running[0]:
        t = time.time() - t0
        x = 0.02 + 0.01 * math.sin(math.pi * t)
        ref.publish(Float64(data=x))
        truth.publish(joint_state(stamp_from_ns(time.time_ns()), x - 0.001, 0.0, 1.0, 0.0))
        time.sleep(0.02)
    print("fake rig stopped", flush=True)
""")


def leftover_processes(marker: str) -> list[psutil.Process]:
    found = []
    for proc in psutil.process_iter(["cmdline"]):
        try:
            if any(marker in part for part in proc.info["cmdline"] or []):
                found.append(proc)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    return found


def test_demo_runs_records_reports_and_stops_everything(tmp_path, capsys):
    out = tmp_path / "demo-out"
    bag = out / "run.mcap"
    children = [demo.default_children(bag)[0],
                demo.ChildSpec("fake_rig", [sys.executable, "-c", FAKE_RIG, str(out)])]
    assert demo.run_demo(5.0, out, children=children, settle=1.0, progress=lambda *_: None) == 0
    printed = capsys.readouterr().out
    assert f"recording: {bag}" in printed
    rms_mm = float(re.search(r"RMS ([0-9.]+) mm", printed).group(1))
    assert 0.9 < rms_mm < 1.1, printed
    assert (out / "report.png").read_bytes()[:4] == b"\x89PNG"
    described = bag_info(bag)
    assert described.has_summary  # the recorder was stopped cleanly, after the rig
    assert described.topic("/tracker/reference").count > 100
    assert "fake rig stopped" in (out / "fake_rig.log").read_text()
    assert "recorded" in (out / "recorder.log").read_text()
    assert leftover_processes(str(out)) == []


def test_demo_stops_the_others_when_a_child_dies(tmp_path, capsys):
    out = tmp_path / "demo-dies"
    children = [demo.default_children(out / "run.mcap")[0],
                demo.ChildSpec("doomed", [sys.executable, "-c", f"import sys; print('{out}'); sys.exit(3)"])]
    assert demo.run_demo(30.0, out, children=children, progress=lambda *_: None) == 1
    assert "doomed exited early with code 3" in capsys.readouterr().err
    assert "recorded" in (out / "recorder.log").read_text()
    assert leftover_processes(str(out)) == []


def test_real_demo(tmp_path):
    out = tmp_path / "real"
    result = subprocess.run([str(PAM), "demo", "--duration", "10", "--out", str(out)],
                            capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "tracking error" in result.stdout and (out / "report.png").exists()
    # a pipe gets plain progress lines, never a terminal's carriage returns or ANSI codes
    for stream in (result.stdout, result.stderr):
        assert "\r" not in stream and "\x1b" not in stream, repr(stream)
    assert re.search(r"^\[demo\] running: [0-9.]+/10 s", result.stdout, re.M), result.stdout
    described = bag_info(out / "run.mcap")
    for topic in ("/tracker/reference", "/sim/joint_states", "/muscle/pressure_setpoint"):
        assert described.topic(topic) is not None and described.topic(topic).count > 0, topic
    assert leftover_processes(str(out)) == []


def test_demo_refuses_a_directory_holding_a_run(tmp_path, capsys):
    out = tmp_path / "earlier"
    out.mkdir()
    (out / "run.mcap").write_bytes(b"an earlier run")
    (out / "report.png").write_bytes(b"an earlier report")
    assert demo.run_demo(5.0, out, children=[], progress=lambda *_: None) == 1
    captured = capsys.readouterr()
    assert captured.err.strip() == (f"[demo] error: {out} already holds a run (run.mcap, "
                                    "report.png); pass another --out or remove it")
    assert "tracking error" not in captured.out and "RMS" not in captured.out
    assert (out / "run.mcap").read_bytes() == b"an earlier run"


def test_a_failed_recording_reports_no_figures_and_exits_1(tmp_path, capsys):
    """The recorder cannot write (its output is a directory): no stale or partial figures."""
    out = tmp_path / "demo-norec"
    blocked = out / "blocked.mcap"
    blocked.mkdir(parents=True)
    children = [demo.ChildSpec("recorder", demo.pam_command(
                    "run", "pam_bag", "recorder", "-o", str(blocked), "-a")),
                demo.ChildSpec("fake_rig", [sys.executable, "-c", FAKE_RIG, str(out)])]
    code = demo.run_demo(3.0, out, children=children, progress=lambda *_: None,
                         start_timeout=10.0)
    captured = capsys.readouterr()
    assert code == 1, captured.out + captured.err
    assert "tracking error" not in captured.out and not (out / "report.png").exists()
    assert "recorder" in captured.err
    assert leftover_processes(str(out)) == []


def test_demo_under_a_namespace_records_and_reports_that_rig(tmp_path):
    out = tmp_path / "ns"
    result = subprocess.run([str(PAM), "demo", "--duration", "6", "--out", str(out),
                             "--namespace", "left"], capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stdout + result.stderr
    described = bag_info(out / "run.mcap")
    assert described.topic("/left/tracker/reference").count > 0
    assert described.topic("/tracker/reference") is None
    assert "tracking error" in result.stdout
    assert leftover_processes(str(out)) == []


def test_ctrl_c_stops_every_child_and_keeps_the_recording(tmp_path, ros_process):
    out = tmp_path / "demo-int"
    script = textwrap.dedent(f"""
        import sys
        from pathlib import Path
        from pam_bringup import demo
        out = Path({str(out)!r})
        children = [demo.default_children(out / "run.mcap")[0],
                    demo.ChildSpec("fake_rig", [sys.executable, "-c", {FAKE_RIG!r}, str(out)])]
        sys.exit(demo.run_demo(120.0, out, children=children))
    """)
    runner = ros_process(argv=[sys.executable, "-c", script], name="demo")
    assert runner.wait_for_output("[demo]", 60), runner.output()
    recorder_log = out / "recorder.log"
    deadline = time.monotonic() + 60
    while "subscribed to /tracker/reference" not in (recorder_log.read_text() if recorder_log.exists() else ""):
        assert time.monotonic() < deadline and runner.alive(), runner.output()
        time.sleep(0.2)
    time.sleep(1.0)
    os.kill(runner.pid, signal.SIGINT)  # like Ctrl-C in a terminal: the demo process only
    assert runner.popen.wait(60) == 130
    assert "stopping everything" in runner.output()
    assert bag_info(out / "run.mcap").has_summary
    assert leftover_processes(str(out)) == []
