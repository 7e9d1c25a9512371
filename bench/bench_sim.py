"""Real-time simulator and virtual PIC benchmarks.

- ``sim_realtime_factor``: the ``sim`` node runs as a real process (1 kHz physics,
  500 Hz sensors, contract defaults) for 60 s (quick: 5 s); the factor is the
  progress of ``/sim/joint_states`` stamps (simulated time) against the wall
  clock of the receiving process (the contract's definition). Deadline misses
  and overruns come from the node's ``/diagnostics``; CPU from psutil on the
  node's processes over the same window.
- ``virtual_pic_frame_rate_115200``: the plain ``python -m pam_core.sim.virtual_pic``
  program at 115200 baud, loop_delay 0, read through pyserial for 60 s (quick:
  5 s); frames/s against the line limit baud/170 = 677.6.
"""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
import psutil
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState
import serial

from processes import stop_group
from pam_core.driver.codec import FrameParser, line_frame_rate
from pam_ros.messages import ns_from_stamp

REPO = Path(__file__).resolve().parent.parent
PAM = REPO / ".venv" / "bin" / "pam"


def _isolate_dds() -> None:
    # A domain of our own, localhost only, so the figures see no one else's traffic.
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.randrange(201, 231)))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


def _cpu_seconds(proc) -> float:
    total = 0.0
    for p in [proc] + proc.children(recursive=True):
        try:
            t = p.cpu_times()
            total += t.user + t.system
        except psutil.NoSuchProcess:
            pass
    return total


def bench_sim(duration: float) -> list[dict]:
    _isolate_dds()

    log = tempfile.NamedTemporaryFile(prefix="bench_sim_", suffix=".log", delete=False)
    child = subprocess.Popen([str(PAM), "run", "pam_sim", "sim"], stdout=log, stderr=subprocess.STDOUT,
                             start_new_session=True)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node("bench_sim_listener", context=context)
    stamps = []      # (receive wall s, sim stamp s)
    diags = {}

    def on_truth(msg):
        stamps.append((time.time(), ns_from_stamp(msg.header.stamp) * 1e-9))

    def on_diag(msg):
        for status in msg.status:
            if status.name == "sim: realtime":
                diags.update({kv.key: kv.value for kv in status.values})

    node.create_subscription(JointState, "/sim/joint_states", on_truth, 100)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        deadline = time.monotonic() + 30
        while len(stamps) < 500 and time.monotonic() < deadline:  # matched and running for ~1 s
            executor.spin_once(timeout_sec=0.05)
        if len(stamps) < 500:
            raise RuntimeError(f"sim produced no /sim/joint_states; log: {Path(log.name).read_text()[-2000:]}")
        ps = psutil.Process(child.pid)
        first = len(stamps)
        diags.clear()
        cpu0, wall0 = _cpu_seconds(ps), time.monotonic()
        end = wall0 + duration
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        cpu1, wall1 = _cpu_seconds(ps), time.monotonic()
        deadline = time.monotonic() + 3  # the next 1 Hz diagnostics, covering the whole window
        diags.clear()
        while not diags and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        window = stamps[first:]
        received = len(window)
        (r0, s0), (r1, s1) = window[0], window[-1]
        rtf = (s1 - s0) / (r1 - r0)
        cpu_percent = 100.0 * (cpu1 - cpu0) / (wall1 - wall0)
        ticks = int(diags.get("ticks", "0"))
        misses = int(diags.get("deadline_misses", "0"))
        overruns = int(diags.get("overruns", "0"))
        miss_percent = 100.0 * misses / ticks if ticks else float("nan")
        sensor_rate = received / (r1 - r0)
    finally:
        node.destroy_node()
        context.try_shutdown()
        stop_group(child)
    floor = host_deadline_floor(min(duration, 20.0))
    command = "make bench BENCH_ARGS=sim"
    return [
        {"name": "sim_realtime_factor", "value": rtf, "unit": "sim s / wall s", "peer": "wall clock",
         "peer_value": 1.0, "ratio": rtf, "command": command, "target": "1 +- 0.005",
         "notes": f"{duration:g} s window, 1 kHz physics / 500 Hz sensors; /sim/joint_states stamps vs receive "
                  f"time ({received} samples, {sensor_rate:.1f}/s received); deadline misses {misses} of "
                  f"{ticks} ticks ({miss_percent:.3f} %), overruns {overruns}, max lateness "
                  f"{diags.get('max_lateness', '?')} s, sim CPU {cpu_percent:.1f} % of one core"},
        {"name": "sim_cpu_percent", "value": cpu_percent, "unit": "% of one core", "peer": "budget",
         "peer_value": 30.0, "ratio": cpu_percent / 30.0, "command": command, "target": "<= 30",
         "notes": "psutil user+system time of `pam run pam_sim sim` and its child over the window"},
        {"name": "sim_deadline_miss_percent", "value": miss_percent, "unit": "% of ticks",
         "peer": "empty 1 kHz DeadlineLoop on this host (no ROS, no work), same bench run",
         "peer_value": floor["miss_percent"], "ratio": miss_percent / floor["miss_percent"] if floor["miss_percent"]
         else float("nan"), "command": command, "target": "<= 0.1",
         "notes": "a miss is a physics tick started more than one period (1 ms) after its deadline; the peer is "
                  f"the host's own floor: an empty loop missed {floor['misses']} of {floor['ticks']} ticks, max "
                  f"lateness {floor['max_lateness'] * 1e3:.1f} ms"},
        {"name": "sim_sensor_rate", "value": sensor_rate, "unit": "msgs/s", "peer": "sensor_rate parameter",
         "peer_value": 500.0, "ratio": sensor_rate / 500.0, "command": command,
         "notes": "/sim/joint_states received by a subscriber in another process"},
    ]


def bench_virtual_pic(duration: float, baud: int = 115200) -> list[dict]:
    link = os.path.join(tempfile.mkdtemp(prefix="bench_vpic_"), "pic")
    child = subprocess.Popen([sys.executable, "-m", "pam_core.sim.virtual_pic", "--link", link, "--baud", str(baud),
                              "--loop-delay", "0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 30
        while not os.path.lexists(link) and time.monotonic() < deadline and child.poll() is None:
            time.sleep(0.05)
        if not os.path.lexists(link):
            raise RuntimeError(f"virtual_pic did not start: {child.stdout.read() if child.poll() is not None else ''}")
        parser = FrameParser("v2")
        with serial.Serial(link, timeout=0.05) as port:
            end = time.monotonic() + 0.5
            while time.monotonic() < end:  # settle and align on a frame
                parser.feed(port.read(4096))
            good0, lost0, bad0 = parser.counters.good, parser.counters.lost, parser.counters.bad
            start = time.monotonic()
            end = start + duration
            while time.monotonic() < end:
                parser.feed(port.read(4096))
            elapsed = time.monotonic() - start
        frames = parser.counters.good - good0
        lost = parser.counters.lost - lost0
        bad = parser.counters.bad - bad0
    finally:
        if child.poll() is None:
            child.send_signal(signal.SIGINT)
            try:
                child.wait(10)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
    rate = frames / elapsed
    limit = line_frame_rate(baud)
    return [{"name": f"virtual_pic_frame_rate_{baud}", "value": rate, "unit": "frames/s",
             "peer": "line limit baud/170", "peer_value": limit, "ratio": rate / limit,
             "command": "make bench BENCH_ARGS=sim", "target": ">= 0.99 (ratio)",
             "notes": f"{duration:g} s through pyserial, loop_delay 0; {frames} good, {lost} lost, {bad} bad frames"}]


def host_deadline_floor(duration: float) -> dict:
    """Deadline misses of an empty 1 kHz DeadlineLoop in a fresh process: what this host allows."""
    code = ("import json; from pam_core.sim.realtime import DeadlineLoop; "
            f"st = DeadlineLoop(1e-3, lambda k: None).run(max_ticks={int(duration * 1000)}); "
            "print(json.dumps({'ticks': st.ticks, 'misses': st.deadline_misses, 'max_lateness': st.max_lateness}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=duration + 60)
    floor = json.loads(out.stdout.strip().splitlines()[-1])
    floor["miss_percent"] = 100.0 * floor["misses"] / floor["ticks"]
    return floor


def run(quick: bool) -> list[dict]:
    duration = 5.0 if quick else 60.0
    return bench_sim(duration) + bench_virtual_pic(duration)
