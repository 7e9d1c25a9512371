"""Bridge benchmarks: forwarding rate, CPU against a plain subscriber, latency, the tracker.

- ``bridge_forward_rate_pct``: a publisher process sends JointState on 6 topics at 500 Hz
  (one tick, 6 messages; the stamp is the publish time, ``position[0]`` the tick) for 30 s
  (quick: 4 s) once the bridge (``pam run pam_bridge bridge``, subscribed because one
  WebSocket client is) and the floor below have matched every topic; delivered to the
  client / published.
- ``bridge_cpu_over_floor``: the bridge process's CPU over the publishing window against
  its peer in the same window, a plain raw subscriber to the same topics (an rclpy node,
  ``raw=True`` subscriptions, SingleThreadedExecutor callbacks that only read the stamp).
- ``bridge_latency_p99_ms``: publish (the stamp) to the client's receipt of the message,
  p99, one client; peer: the floor's publish-to-callback p99 in the same run.
  ``bridge_latency_p99_ms_5_clients``: the same with five clients, each subscribed to all
  six topics (p99 over all of them); the bridge's CPU and delivery in the notes.
- ``tracker_latency_p99_ms_with_bridge_ratio``: the tracker's sample-to-setpoint latency
  p99 (bench_tracking's ``tracker_latency_p99_ms`` measurement, sim + tracker + recorder)
  with the bridge serving one client that watches what the shipped layout shows, against
  the same run without the bridge; runs alternate (quick: one pair), medians compared.

The clients are Python (``websockets``, asyncio) in their own process, taking the stamp
straight from the CDR bytes (JointState's header comes first).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path
import socket

import numpy as np

from processes import stop_group, tree_cpu_seconds
from bench_tracking import MODES
from pam_bringup.layout import layout
from pam_ros.isolation import claim_domain_id
from tracking_harness import Stage, ros_args, run_nodes

REPO = Path(__file__).resolve().parent.parent
PAM = REPO / ".venv" / "bin" / "pam"
TOPICS = [f"/bench/bridge/t{i}" for i in range(6)]
RATE_HZ = 500.0
COMMAND = "make bench BENCH_ARGS=bridge"
PAIRS = 3  # tracker runs without / with the bridge, alternating

PUBLISHER = textwrap.dedent(
    """
    import sys, time
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    topics = sys.argv[1].split(",")
    seconds, readers, rate = float(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
    rclpy.init()
    node = Node("bench_bridge_publisher")
    pubs = [node.create_publisher(JointState, t, 10) for t in topics]
    deadline = time.monotonic() + 90
    while any(p.get_subscription_count() < readers for p in pubs):
        if time.monotonic() > deadline:
            print("error: subscribers never matched", flush=True); sys.exit(1)
        time.sleep(0.05)
    time.sleep(1.0)
    msg = JointState(name=["muscle", "elbow"], position=[0.0, 0.5], velocity=[0.0, 0.0])
    print("start", flush=True)
    t0 = time.monotonic()
    ticks, next_tick, period = 0, t0, 1.0 / rate
    while time.monotonic() - t0 < seconds:
        msg.position[0] = float(ticks)
        ns = time.time_ns()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        for p in pubs:
            p.publish(msg)
        ticks += 1
        next_tick += period
        delay = next_tick - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -0.005:
            next_tick = time.monotonic()   # behind after a stall: skip ticks, as a ROS timer does
    print(f"done {ticks} {time.monotonic() - t0:.3f}", flush=True)
    time.sleep(2.0)   # let the last messages through before anyone is stopped
"""
)

FLOOR = textwrap.dedent(
    """
    import json, struct, sys, time
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = Node("bench_bridge_floor")
    stamp = struct.Struct("<iI")
    latencies, count = [], [0]
    def on_message(data):
        now = time.time_ns()
        sec, nsec = stamp.unpack_from(data, 4)
        latencies.append(now - sec * 1_000_000_000 - nsec)
        count[0] += 1
    subs = [node.create_subscription(JointState, t, on_message, 100, raw=True)
            for t in sys.argv[1].split(",")]
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print("ready", flush=True)
    try:
        executor.spin()
    except (KeyboardInterrupt, Exception):
        pass
    print("result " + json.dumps({"count": count[0], "latency_ns": latencies}), flush=True)
"""
)

CLIENT = textwrap.dedent(
    """
    import asyncio, json, signal, struct, sys, time
    from websockets.asyncio.client import connect
    url, n_clients, wanted = sys.argv[1], int(sys.argv[2]), set(sys.argv[3].split(","))
    stamp = struct.Struct("<iI")
    header = struct.Struct("<BIQ")
    results = [{"count": 0, "latency_ns": [], "topics": {}} for _ in range(n_clients)]
    stop = asyncio.Event()

    async def one(k):
        r = results[k]
        deadline = time.monotonic() + 90
        while True:
            try:
                ws = await connect(url, subprotocols=["foxglove.sdk.v1"], compression=None,
                                   max_size=None)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                await asyncio.sleep(0.2)
        subs, next_id = {}, 0
        async with ws:
            async def reader():
                nonlocal next_id
                async for message in ws:
                    if isinstance(message, str):
                        msg = json.loads(message)
                        if msg["op"] == "advertise":
                            for ch in msg["channels"]:
                                if ch["topic"] in wanted and ch["topic"] not in subs.values():
                                    subs[next_id] = ch["topic"]
                                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                                        {"id": next_id, "channelId": ch["id"]}]}))
                                    next_id += 1
                        continue
                    now = time.time_ns()
                    _, sub_id, _ = header.unpack_from(message)
                    topic = subs.get(sub_id, "?")
                    r["topics"][topic] = r["topics"].get(topic, 0) + 1
                    r["count"] += 1
                    if topic.startswith("/bench/"):
                        sec, nsec = stamp.unpack_from(message, header.size + 4)
                        r["latency_ns"].append(now - sec * 1_000_000_000 - nsec)
            task = asyncio.ensure_future(reader())
            await stop.wait()
            task.cancel()

    async def main():
        loop = asyncio.get_running_loop()
        loop.add_signal_handler(signal.SIGINT, stop.set)
        loop.add_signal_handler(signal.SIGTERM, stop.set)
        print("ready", flush=True)
        await asyncio.gather(*(one(k) for k in range(n_clients)), return_exceptions=True)
        print("result " + json.dumps(results), flush=True)
    asyncio.run(main())
"""
)


def _env() -> dict:
    domain, lock = claim_domain_id()
    env = dict(
        os.environ,
        ROS_DOMAIN_ID=str(domain),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        PYTHONUNBUFFERED="1",
    )
    return env, lock


def _spawn(argv, env, log=None) -> subprocess.Popen:
    return subprocess.Popen(
        [str(a) for a in argv],
        stdout=log or subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=log is None,
        start_new_session=True,
        env=env,
    )


def _line(proc, prefix: str, what: str) -> str:
    seen = []
    for line in proc.stdout:
        if line.startswith(prefix):
            return line
        seen.append(line)
    raise RuntimeError(f"{what} ended before {prefix!r}: {''.join(seen)[-2000:]}")


def _result(proc) -> object:
    """The JSON after ``result `` in ``proc``'s remaining output, once SIGINT has ended it."""
    out = proc.communicate(timeout=60)[0]
    for line in out.splitlines():
        if line.startswith("result "):
            return json.loads(line[len("result ") :])
    raise RuntimeError(f"no result from {proc.args[:3]}: {out[-2000:]}")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def forward_run(seconds: float, n_clients: int) -> dict:
    """Publisher -> bridge -> ``n_clients`` clients, the plain subscriber beside the bridge."""
    env, lock = _env()
    port = _free_port()
    with tempfile.TemporaryDirectory() as tmp:
        bridge_log = open(Path(tmp) / "bridge.log", "w")
        bridge = _spawn(
            [PAM, "run", "pam_bridge", "bridge", "--ros-args", "-p", f"port:={port}"],
            env,
            bridge_log,
        )
        floor = _spawn([sys.executable, "-c", FLOOR, ",".join(TOPICS)], env)
        client = _spawn(
            [sys.executable, "-c", CLIENT, f"ws://127.0.0.1:{port}", n_clients, ",".join(TOPICS)],
            env,
        )
        publisher = _spawn(
            [sys.executable, "-c", PUBLISHER, ",".join(TOPICS), seconds, 2, RATE_HZ], env
        )
        try:
            _line(publisher, "start", "publisher")
            b0, f0, t0 = tree_cpu_seconds(bridge.pid), tree_cpu_seconds(floor.pid), time.monotonic()
            done = _line(publisher, "done", "publisher")
            b1, f1, t1 = tree_cpu_seconds(bridge.pid), tree_cpu_seconds(floor.pid), time.monotonic()
            publisher.wait(30)
        finally:
            for proc in (publisher, client, floor):
                if proc.poll() is None:
                    os.killpg(proc.pid, signal.SIGINT)
            clients = _result(client)
            floor_result = _result(floor)
            stop_group(bridge)
            bridge_log.close()
            lock.close()
            bridge_output = (Path(tmp) / "bridge.log").read_text()[-1500:]
    _, ticks, elapsed = done.split()
    published = int(ticks) * len(TOPICS)
    delivered = [sum(n for t, n in c["topics"].items() if t in TOPICS) for c in clients]
    latency = np.concatenate([np.array(c["latency_ns"], dtype=float) for c in clients]) * 1e-6
    return {
        "published": published,
        "delivered": delivered,
        "rate_hz": int(ticks) / float(elapsed),
        "bridge_cpu": (b1 - b0) / (t1 - t0) * 100,
        "floor_cpu": (f1 - f0) / (t1 - t0) * 100,
        "latency_ms": latency,
        "floor_latency_ms": np.array(floor_result["latency_ns"], dtype=float) * 1e-6,
        "floor_count": floor_result["count"],
        "bridge_output": bridge_output,
    }


def watched_topics() -> list[str]:
    """What a client with the shipped layout subscribes to."""
    topics = {
        "/robot_description",
        "/bridge/transforms",
        "/bridge/muscle",
        "/diagnostics",
        "/joint_states",
    }
    for key, config in layout()["configById"].items():
        if key.startswith("Plot!"):
            topics.update("/" + p["value"].lstrip("/").split(".")[0] for p in config["paths"])
    return sorted(topics)


def tracker_runs(duration: float, pairs: int) -> dict:
    out = {"without": [], "with": [], "watched": []}
    for _ in range(pairs):
        latency, _ = run_nodes(MODES["ours"], duration, latency_only=True)
        out["without"].append(float(np.percentile(latency, 99) * 1e3))
        port = _free_port()
        client = _spawn(
            [
                sys.executable,
                "-c",
                CLIENT,
                f"ws://127.0.0.1:{port}",
                1,
                ",".join(watched_topics()),
            ],
            dict(os.environ),
        )
        try:
            bridge = Stage(
                "bridge",
                ["pam_bridge", "bridge", *ros_args({"port": port})],
                (("bridge", "listening on"),),
            )
            latency, _ = run_nodes(
                MODES["ours"], duration, latency_only=True, extra_stages=(bridge,)
            )
        finally:
            if client.poll() is None:
                os.killpg(client.pid, signal.SIGINT)
            watched = _result(client)[0]
        out["with"].append(float(np.percentile(latency, 99) * 1e3))
        out["watched"].append(watched["count"])
    return out


def row(name, value, unit, peer, peer_value, ratio, notes, target=None) -> dict:
    out = {"name": name, "value": round(value, 3), "unit": unit, "peer": peer,
           "peer_value": peer_value, "ratio": ratio, "command": COMMAND, "notes": notes}
    if target is not None:
        out["target"] = target
    return out


def run(quick: bool) -> list[dict]:
    seconds = 4.0 if quick else 30.0
    one = forward_run(seconds, 1)
    five = forward_run(seconds / 2 if quick else 15.0, 5)
    tracker = tracker_runs(5.0 if quick else 10.0, 1 if quick else PAIRS)
    quick_note = " (quick run)" if quick else ""
    window = (f"{len(TOPICS)} topics of JointState at {one['rate_hz']:.0f} Hz (the publisher's "
              f"achieved tick rate), {seconds:g} s{quick_note}")
    pct = 100.0 * one["delivered"][0] / one["published"]
    p50, p99 = (float(np.percentile(one["latency_ms"], q)) for q in (50, 99))
    floor_p50, floor_p99 = (float(np.percentile(one["floor_latency_ms"], q)) for q in (50, 99))
    p99_five = float(np.percentile(five["latency_ms"], 99))
    five_pct = [round(100 * d / five["published"], 2) for d in five["delivered"]]
    without, with_bridge = (float(np.median(tracker[k])) for k in ("without", "with"))
    runs = ", ".join(f"{a:.2f}/{b:.2f}" for a, b in zip(tracker["without"], tracker["with"]))
    cpu_ratio = one["bridge_cpu"] / one["floor_cpu"]
    return [
        row("bridge_forward_rate_pct", pct, "% delivered", "messages published", one["published"],
            pct / 100, target=">= 99",
            notes=f"{window}; one client (websockets, foxglove.sdk.v1) subscribed to all six; "
                  f"delivered {one['delivered'][0]} of {one['published']}; the plain subscriber "
                  f"beside it got {one['floor_count']}"),
        row("bridge_cpu_over_floor", cpu_ratio, "x",
            "plain raw subscriber beside it, % of one core", round(one["floor_cpu"], 2), cpu_ratio,
            target="<= 1.5",
            notes=f"bridge process {one['bridge_cpu']:.1f} % of one core over the publishing "
                  "window, serving one client; peer: an rclpy node with raw=True subscriptions to "
                  f"the same topics, SingleThreadedExecutor callbacks; {window}"),
        row("bridge_latency_p99_ms", p99, "ms",
            "plain raw subscriber's publish-to-callback p99, ms", round(floor_p99, 3),
            p99 / floor_p99,
            notes=f"publish (the message's stamp) to the client's receipt; p50 {p50:.2f} ms (peer "
                  f"{floor_p50:.2f} ms); {len(one['latency_ms'])} messages; {window}"),
        row("bridge_latency_p99_ms_5_clients", p99_five, "ms",
            "one client (bridge_latency_p99_ms), ms", round(p99, 3), p99_five / p99,
            notes=f"five clients, each subscribed to all six topics, p99 over all their messages; "
                  f"delivered {five_pct} % per client; bridge {five['bridge_cpu']:.1f} % of one "
                  "core; "
                  f"{five['published']} published{quick_note}"),
        row("tracker_latency_p99_ms_with_bridge_ratio", with_bridge / without, "x",
            "tracker_latency_p99_ms without the bridge, ms", round(without, 3),
            with_bridge / without,
            target="<= 1.1",
            notes="sim + tracker + recorder as bench_tracking's tracker_latency_p99_ms; with: the "
                  "bridge serving one client subscribed to what the shipped layout shows "
                  f"({', '.join(watched_topics())}); median p99 {with_bridge:.2f} ms with, "
                  f"{without:.2f} ms without; runs alternate, without/with ms: {runs}; the client "
                  f"received {tracker['watched']} messages{quick_note}"),
    ]


if __name__ == "__main__":
    for row in run(quick="--quick" in sys.argv):
        print(row)
