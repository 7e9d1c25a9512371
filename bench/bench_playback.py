"""Playback benchmarks: a whole bag at full rates to a default-QoS subscriber, and its lateness.

Issue 22: `pam bag play` of a split bag (26,040 messages over 6.4 s) delivered about half of the
500 Hz ``/muscle/contraction`` to `pam topic hz` (keep-last 10) while it said it published
everything. Each row plays a bag with ``pam bag play`` (a real process, rate 1.0) to a
subscriber process with the default QoS (reliable, volatile, keep-last 10) on the bag's
``/muscle/contraction``, counting what arrives; the player's own end line gives the lateness
against the recorded schedule.

- ``playback_demo_delivered_pct``: a full demo bag (``pam demo --duration 10 --out DIR``:
  sim + tracker + recorder, every topic); % of its recorded ``/muscle/contraction`` received.
  Peer: the same topic played alone (``--topics``), what the issue saw reach 498.8 Hz.
- ``playback_demo_lateness_p99_ms`` / ``playback_demo_late_messages``: the player's p99 lateness
  and its count of messages more than 10 ms late over the whole demo bag; peers: the same
  played alone, and the messages published.
- ``playback_split_delivered_pct``: the issue's shape without a demo run, a bag directory split
  every 2 s (``pam_bag.synthetic.write_run``: 8 topics at 500 Hz over 6.4 s, 25,600 messages);
  peer: its topic played alone.
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

from processes import stop_group
from pam_bag.info import bag_info
from pam_bag.synthetic import CONTROLLER_STATE_TOPIC, CONTROLLER_STATE_TYPE, TOPIC_TYPES, write_run

REPO = Path(__file__).resolve().parent.parent
PAM = REPO / ".venv" / "bin" / "pam"
COMMAND = "make bench BENCH_ARGS=playback"
TOPIC = "/muscle/contraction"
DEMO_SECONDS = 10.0
SUMMARY = re.compile(r"published (\d+) messages .*lateness against the recorded schedule p50 "
                     r"([0-9.]+) ms, p99 ([0-9.]+) ms, max ([0-9.]+) ms; (\d+) messages? more "
                     r"than 10 ms late")

SUBSCRIBER = textwrap.dedent("""
    import sys
    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import Float64
    rclpy.init()
    node = Node("bench_playback_subscriber")
    count = 0
    def on_message(_msg):
        global count
        count += 1
    node.create_subscription(Float64, sys.argv[1], on_message, 10)   # the default QoS
    print("listening", flush=True)
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:   # the bench's SIGINT: the end of the window
        pass
    print(f"received {count}", flush=True)
""")


def bench_env() -> dict:
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    # Apart from test sessions (domains 1..200) and from whatever runs in domain 0.
    env.setdefault("ROS_DOMAIN_ID", str(201 + os.getpid() % 30))
    return env


def play_to_subscriber(bag: Path, env: dict, topics: tuple = ()) -> dict:
    """Play ``bag`` at rate 1 to a default-QoS subscriber of ``TOPIC``; what arrived and when."""
    subscriber = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, TOPIC],
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                  start_new_session=True, env=env)
    try:
        for line in subscriber.stdout:
            if line.startswith("listening"):
                break
        extra = ["--topics", *topics] if topics else []
        player = subprocess.run([str(PAM), "bag", "play", str(bag), *extra],
                                capture_output=True, text=True, timeout=300, env=env)
        time.sleep(1.0)          # the last messages' delivery
    finally:
        if subscriber.poll() is None:
            os.killpg(subscriber.pid, signal.SIGINT)
        output = subscriber.communicate(timeout=30)[0]
        stop_group(subscriber)
    received = re.search(r"received (\d+)", output)
    summary = SUMMARY.search(player.stdout)
    if player.returncode != 0 or summary is None or received is None:
        raise RuntimeError(f"playback failed (exit {player.returncode}): "
                           f"{player.stdout[-2000:]}{player.stderr[-2000:]}{output[-1000:]}")
    published, p50, p99, worst, late = summary.groups()
    return {"received": int(received.group(1)), "published": int(published), "p50_ms": float(p50),
            "p99_ms": float(p99), "max_ms": float(worst), "late": int(late)}


def recorded_count(bag: Path) -> int:
    topic = bag_info(bag).topic(TOPIC)
    if topic is None or topic.count == 0:
        raise RuntimeError(f"{bag}: no {TOPIC} recorded")
    return topic.count


def demo_bag(directory: Path, env: dict, seconds: float) -> Path:
    """Record a full demo bag (sim + tracker + recorder) into ``directory``; its run.mcap."""
    done = subprocess.run([str(PAM), "demo", "--duration", f"{seconds:g}", "--out",
                           str(directory)], capture_output=True, text=True, timeout=600, env=env)
    bag = directory / "run.mcap"
    if done.returncode != 0 or not bag.is_file():
        raise RuntimeError(f"pam demo failed (exit {done.returncode}): {done.stderr[-2000:]}")
    return bag


def split_bag(directory: Path) -> Path:
    """Write the issue's split bag: 8 topics at 500 Hz over 6.4 s, a file every 2 s."""
    topics = {**TOPIC_TYPES, "/joint_states": "sensor_msgs/msg/JointState",
              TOPIC: "std_msgs/msg/Float64", CONTROLLER_STATE_TOPIC: CONTROLLER_STATE_TYPE}
    bag = directory / "split"
    write_run(bag, seconds=6.4, rate_hz=500.0, topics=topics, split=2.0)
    return bag


def delivered_pct(played: dict, recorded: int) -> float:
    return round(100.0 * played["received"] / recorded, 2)


def run(quick: bool) -> list[dict]:
    env = bench_env()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        demo = demo_bag(tmp / "demo", env, 4.0 if quick else DEMO_SECONDS)
        demo_count = recorded_count(demo)
        whole = play_to_subscriber(demo, env)
        alone = play_to_subscriber(demo, env, (TOPIC,))
        split = split_bag(tmp)
        split_count = recorded_count(split)
        split_whole = play_to_subscriber(split, env)
        split_alone = play_to_subscriber(split, env, (TOPIC,))
    note = " (quick run)" if quick else ""
    demo_pct, alone_pct = delivered_pct(whole, demo_count), delivered_pct(alone, demo_count)
    split_pct = delivered_pct(split_whole, split_count)
    split_alone_pct = delivered_pct(split_alone, split_count)

    def lateness(played):
        return (f"p50 {played['p50_ms']:g} ms, p99 {played['p99_ms']:g} ms, max "
                f"{played['max_ms']:g} ms, {played['late']} > 10 ms late")
    return [
        {"name": "playback_demo_delivered_pct", "value": demo_pct, "unit": f"% of {TOPIC}",
         "peer": f"{TOPIC} played alone (--topics)", "peer_value": alone_pct,
         "ratio": demo_pct / alone_pct if alone_pct else None, "target": ">= 99",
         "command": COMMAND,
         "notes": f"pam demo --duration {4.0 if quick else DEMO_SECONDS:g} bag, "
                  f"{whole['published']} messages, rate 1.0, to a default-QoS (keep-last 10) "
                  f"subscriber process: {whole['received']} of {demo_count}; player: "
                  f"{lateness(whole)}{note}"},
        {"name": "playback_demo_lateness_p99_ms", "value": whole["p99_ms"], "unit": "ms",
         "peer": f"{TOPIC} played alone", "peer_value": alone["p99_ms"],
         "ratio": whole["p99_ms"] / alone["p99_ms"] if alone["p99_ms"] else None,
         "target": "<= 10", "command": COMMAND,
         "notes": f"against the recorded schedule; whole bag {lateness(whole)}; alone "
                  f"{lateness(alone)}{note}"},
        {"name": "playback_demo_late_messages", "value": whole["late"],
         "unit": "messages > 10 ms late", "peer": "messages published",
         "peer_value": whole["published"],
         "ratio": whole["late"] / whole["published"] if whole["published"] else None,
         "command": COMMAND, "notes": f"whole demo bag{note}"},
        {"name": "playback_split_delivered_pct", "value": split_pct, "unit": f"% of {TOPIC}",
         "peer": f"{TOPIC} played alone (--topics)", "peer_value": split_alone_pct,
         "ratio": split_pct / split_alone_pct if split_alone_pct else None, "target": ">= 99",
         "command": COMMAND,
         "notes": f"bag directory split every 2 s, 8 topics at 500 Hz over 6.4 s "
                  f"({split_whole['published']} messages): {split_whole['received']} of "
                  f"{split_count}; player: {lateness(split_whole)}{note}"},
    ]


if __name__ == "__main__":
    for row in run(quick="--quick" in sys.argv):
        print(row)
