"""Recorder benchmarks: loss and CPU at 6 topics x 1 kHz, and the raw path against mcap_ros2's writer.

- ``recorder_loss_1khz`` / ``recorder_cpu_1khz``: a publisher process sends
  JointState on 6 topics at 1 kHz (one timer tick, 6 messages) for 60 s (quick:
  5 s; like a ROS timer, ticks missed in a scheduling stall are skipped, not
  burst) once the recorder (``pam run pam_bag recorder``, a real process) has
  matched every topic; lost = published - recorded, from the file. CPU is the
  recorder process tree's CPU time over the publishing window, % of one core.
  Its peer, subscribed beside it to the same publisher in the same window, is
  the floor under any recorder here: a take-only process with the same raw,
  reliable, 1000-deep subscriptions, taking every message each batch period
  and dropping it (what Fast DDS's receive threads and the takes cost alone).
- ``recorder_speedup_vs_mcap_ros2_writer``: per message, pam_bag's path after
  the take (raw CDR bytes straight into ``BagWriter``) against what a recorder
  with deserialising callbacks does (``deserialize_message`` + ``mcap_ros2``
  ``Writer.write_message``, which re-encodes), same messages, both to a file.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

from mcap_ros2.writer import Writer as Ros2Writer
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from processes import tree_cpu_seconds
from pam_bag.info import bag_info
from pam_bag.synthetic import channel_spec
from pam_bag.writer import BagWriter
from pam_ros.schema import message_definition

REPO = Path(__file__).resolve().parent.parent
PAM = REPO / ".venv" / "bin" / "pam"
TOPICS = [f"/bench/recorder/t{i}" for i in range(6)]
COMMAND = "make bench BENCH_ARGS=recorder"

PUBLISHER = textwrap.dedent("""
    import sys, time
    import psutil, rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    topics, seconds, readers = sys.argv[1].split(","), float(sys.argv[2]), int(sys.argv[3])
    rclpy.init()
    node = Node("bench_recorder_publisher")
    pubs = [node.create_publisher(JointState, t, 10) for t in topics]
    deadline = time.monotonic() + 60
    while any(p.get_subscription_count() < readers for p in pubs):
        if time.monotonic() > deadline:
            print("error: recorder never matched", flush=True); sys.exit(1)
        time.sleep(0.05)
    time.sleep(0.5)
    msg = JointState(name=["muscle", "elbow"], position=[0.01, 0.5], velocity=[0.0, 0.0])
    me = psutil.Process()
    print("start", flush=True)
    cpu0, t0 = me.cpu_times(), time.monotonic()
    ticks, next_tick = 0, t0
    while time.monotonic() - t0 < seconds:
        msg.header.stamp.nanosec = ticks % 1_000_000_000
        for p in pubs:
            p.publish(msg)
        ticks += 1
        next_tick += 0.001
        delay = next_tick - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -0.005:
            # Behind after a stall: skip ticks, as a ROS timer does, rather than burst the
            # missed ones into a keep-last-10 writer history (which drops them at the source).
            next_tick = time.monotonic()
    elapsed = time.monotonic() - t0
    cpu1 = me.cpu_times()
    cpu = (cpu1.user + cpu1.system - cpu0.user - cpu0.system) / elapsed * 100
    print(f"done {ticks * len(pubs)} {elapsed:.3f} {cpu:.2f}", flush=True)
    time.sleep(1.0)  # let the last messages arrive before the recorder is stopped
""")


TAKE_ONLY = textwrap.dedent("""
    import sys, time
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState
    from pam_bag.record import DEFAULT_BATCH_PERIOD
    rclpy.init()
    node = Node("bench_recorder_take_only")
    subs = [node.create_subscription(JointState, t, lambda _m: None, QoSProfile(depth=1000), raw=True)
            for t in sys.argv[1].split(",")]
    taken = 0
    try:
        while rclpy.ok():
            woke = time.monotonic()
            for sub in subs:
                while sub.handle.take_message(JointState, True) is not None:
                    taken += 1
            rest = DEFAULT_BATCH_PERIOD - (time.monotonic() - woke)
            if rest > 0:
                time.sleep(rest)
    except KeyboardInterrupt:   # the bench's SIGINT: the end of the window
        pass
    print(f"taken {taken} messages", flush=True)
""")


def read_line_starting(proc, prefix: str) -> str:
    """The next output line of ``proc`` starting with ``prefix`` (DDS may log warnings first)."""
    seen = []
    for line in proc.stdout:
        if line.startswith(prefix):
            return line
        seen.append(line)
    raise RuntimeError(f"publisher ended before {prefix!r}: {''.join(seen)}")


def measure_loss_and_cpu(seconds: float) -> dict:
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    # Apart from test sessions (domains 1..200) and from whatever runs in domain 0.
    env.setdefault("ROS_DOMAIN_ID", str(201 + os.getpid() % 30))
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bench.mcap"
        recorder = subprocess.Popen([str(PAM), "run", "pam_bag", "recorder", "-o", str(bag), *TOPICS],
                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                    start_new_session=True, env=env)
        take_only = subprocess.Popen([sys.executable, "-c", TAKE_ONLY, ",".join(TOPICS)],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True, env=env)
        publisher = subprocess.Popen([sys.executable, "-c", PUBLISHER, ",".join(TOPICS), str(seconds), "2"],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True, env=env)
        try:
            line = read_line_starting(publisher, "start")
            cpu0, floor0, t0 = tree_cpu_seconds(recorder.pid), tree_cpu_seconds(take_only.pid), time.monotonic()
            line = read_line_starting(publisher, "done")
            cpu1, floor1, t1 = tree_cpu_seconds(recorder.pid), tree_cpu_seconds(take_only.pid), time.monotonic()
            _, published, elapsed, publisher_cpu = line.split()
            publisher.wait(30)
        finally:
            for proc in (publisher, recorder, take_only):
                if proc.poll() is None:
                    os.killpg(proc.pid, signal.SIGINT)
            recorder_output = recorder.communicate(timeout=60)[0]
            take_only_output = take_only.communicate(timeout=30)[0]
            publisher.communicate(timeout=30)
        described = bag_info(bag)
        recorded = sum(described.topic(t).count for t in TOPICS if described.topic(t))
    published = int(published)
    return {"published": published, "recorded": recorded, "lost": max(0, published - recorded),
            "rate_hz": published / len(TOPICS) / float(elapsed), "recorder_cpu": (cpu1 - cpu0) / (t1 - t0) * 100,
            "publisher_cpu": float(publisher_cpu), "recorder_output": recorder_output,
            "floor_cpu": (floor1 - floor0) / (t1 - t0) * 100, "floor_output": take_only_output.strip()}


def measure_write_paths(count: int) -> tuple[float, float]:
    """Seconds per message: (pam_bag raw path, deserialise + mcap_ros2 Writer)."""
    messages = []
    for k in range(count):
        msg = JointState(name=["muscle", "elbow"], position=[0.01 + k * 1e-6, 0.5], velocity=[0.0, 0.1])
        msg.header.stamp.nanosec = k
        messages.append(serialize_message(msg))
    definition = message_definition("sensor_msgs/msg/JointState")
    with tempfile.TemporaryDirectory() as tmp:
        ours = BagWriter(Path(tmp) / "ours.mcap")
        ours.add_channel(channel_spec("/js", "sensor_msgs/msg/JointState"))
        t0 = time.perf_counter()
        for k, data in enumerate(messages):
            ours.write("/js", k, k, data)
        ours.close()
        ours_s = (time.perf_counter() - t0) / count

        with open(Path(tmp) / "peer.mcap", "wb") as f:
            peer = Ros2Writer(f)
            schema = peer.register_msgdef("sensor_msgs/msg/JointState", definition)
            t0 = time.perf_counter()
            for k, data in enumerate(messages):
                peer.write_message("/js", schema, deserialize_message(data, JointState), log_time=k, publish_time=k)
            peer.finish()
            peer_s = (time.perf_counter() - t0) / count
    return ours_s, peer_s


def run(quick: bool) -> list[dict]:
    seconds = 5.0 if quick else 60.0
    m = measure_loss_and_cpu(seconds)
    window = f"{seconds:g} s, {len(TOPICS)} topics at {m['rate_hz']:.0f} Hz (publisher's achieved tick rate)"
    ours_s, peer_s = measure_write_paths(20_000 if quick else 200_000)
    return [
        {"name": "recorder_loss_1khz", "value": m["lost"], "unit": "messages lost",
         "peer": "messages published", "peer_value": m["published"],
         "ratio": m["lost"] / m["published"] if m["published"] else None, "target": "<= 0", "command": COMMAND,
         "notes": f"{window}; recorded {m['recorded']} of {m['published']}" + (" (quick run)" if quick else "")},
        {"name": "recorder_cpu_1khz", "value": round(m["recorder_cpu"], 2), "unit": "% of one core",
         "peer": "take-only subscriber beside it (same QoS and batches, drops what it takes)",
         "peer_value": round(m["floor_cpu"], 2),
         "ratio": m["recorder_cpu"] / m["floor_cpu"] if m["floor_cpu"] else None, "target": "<= 15",
         "command": COMMAND,
         "notes": f"recorder process tree over the publishing window; {window}; publisher CPU "
                  f"{m['publisher_cpu']:.1f} % (sending to both); take-only: {m['floor_output'][-60:]}"},
        {"name": "recorder_speedup_vs_mcap_ros2_writer", "value": round(peer_s / ours_s, 2), "unit": "x",
         "peer": "deserialize_message + mcap_ros2 Writer.write_message, us/msg", "peer_value": round(peer_s * 1e6, 2),
         "ratio": round(peer_s / ours_s, 2), "target": ">= 2", "command": COMMAND,
         "notes": f"pam_bag raw path {ours_s * 1e6:.2f} us/msg (BagWriter.write of the CDR bytes, zstd chunks); "
                  "JointState, after the take, both writing to a file"},
    ]


if __name__ == "__main__":
    for row in run(quick="--quick" in sys.argv):
        print(row)
