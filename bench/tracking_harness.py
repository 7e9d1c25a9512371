"""Real-node tracking runs for bench_tracking: `pam run pam_sim sim` + `pam run pam_controller tracker`.

The bench process subscribes to /joint_states (the measured samples, stamped
with their sample time), /sim/joint_states (the ground truth of the same ticks,
published right after each sample by the same thread: paired by order),
/muscle/pressure_setpoint (stamped with the sample it answers: latency) and
/diagnostics (the tracker's ``reference_start_ns``). The reference the tracker
followed is rebuilt from the sample stamps with the same ``Reference`` class,
so the error is measured on ground truth at every sample.
"""
from __future__ import annotations

import fcntl
import os
import random
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
PAM = REPO / ".venv" / "bin" / "pam"
DOMAIN_LOCK_DIR = Path("/tmp/pam-ros-domains")


def claim_domain():
    """(domain id, lock handle) no other session holds (same scheme as tests/conftest.py)."""
    DOMAIN_LOCK_DIR.mkdir(exist_ok=True)
    for domain in random.sample(range(1, 201), 200):
        handle = open(DOMAIN_LOCK_DIR / f"{domain}.lock", "w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return domain, handle
        except BlockingIOError:
            handle.close()
    raise RuntimeError("no free ROS_DOMAIN_ID")


def start(args, env, log):
    return subprocess.Popen([str(PAM), "run", *args], stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True, env=env)


def stop(proc):
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            pass
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait(5)


@dataclass
class NodeRun:
    t: np.ndarray            # s since the reference start, per sample
    truth: np.ndarray        # m
    reference: np.ndarray    # m
    latency: np.ndarray      # s, sample stamp -> setpoint received here
    clock_skew: np.ndarray   # s, sample stamp (wall) minus simulated time stamp of the same tick
    setpoints: int
    samples: int

    def rms_error(self, start: float) -> float:
        window = self.t >= start
        return float(np.sqrt(np.mean((self.reference[window] - self.truth[window]) ** 2)))


def run_nodes(tracker_params: dict, duration: float, sim_params: dict | None = None, log_dir: Path | None = None,
              reference=None, latency_only: bool = False):
    """Run sim + tracker for ``duration`` s of tracking; see the module docstring.

    ``latency_only``: subscribe to the setpoints alone (less load on this
    process, so its own scheduling adds less to the latency figure) and
    return the latencies (s) as an array.
    """
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.node import Node
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import FluidPressure, JointState

    from pam_controller.references import make_reference
    from pam_ros.messages import ns_from_stamp

    if reference is None:
        reference = make_reference(tracker_params.get("reference", "sine"), tracker_params.get("period", 1.0),
                                   tracker_params.get("amplitude", 0.01), tracker_params.get("offset", 0.02),
                                   tracker_params.get("csv_file", ""))
    domain, lock = claim_domain()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    log_dir = log_dir or Path("/tmp")
    sim_args = {"sensor_noise": 0.003, "seed": 7, **(sim_params or {})}

    def ros_args(params):
        out = ["--ros-args"]
        for k, v in params.items():
            out += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
        return out

    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node(f"bench_tracking_{os.getpid()}", context=context)
    samples, truth, setpoints, start_ns = [], [], [], []
    qos = QoSProfile(depth=2000)
    if not latency_only:
        node.create_subscription(JointState, "/joint_states", lambda m: samples.append(ns_from_stamp(m.header.stamp)),
                                 qos)
    truth_stamps = []

    def on_truth(msg):
        truth.append(msg.position[0])
        truth_stamps.append(ns_from_stamp(msg.header.stamp))
    if not latency_only:
        node.create_subscription(JointState, "/sim/joint_states", on_truth, qos)
    node.create_subscription(FluidPressure, "/muscle/pressure_setpoint",
                             lambda m: setpoints.append((ns_from_stamp(m.header.stamp), time.time_ns())), qos)

    def on_diag(msg):
        for status in msg.status:
            if status.name == "tracker: control":
                value = {kv.key: kv.value for kv in status.values}.get("reference_start_ns", "-1")
                if int(value) > 0:
                    start_ns.append(int(value))
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    with open(log_dir / "bench_tracker.log", "wb") as tlog, open(log_dir / "bench_sim.log", "wb") as slog:
        tracker = start(["pam_controller", "tracker", *ros_args(tracker_params)], env, tlog)
        sim = None
        try:
            # the tracker builds its tables first; start the sim once it is up, so the run starts at rest
            deadline = time.monotonic() + 60
            while b"ready" not in (log_dir / "bench_tracker.log").read_bytes():
                if tracker.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("tracker did not start: " + (log_dir / "bench_tracker.log").read_text())
                time.sleep(0.1)
            sim = start(["pam_sim", "sim", *ros_args(sim_args)], env, slog)
            deadline = time.monotonic() + 60
            while not start_ns and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
            if not start_ns:
                raise RuntimeError("no tracking started: " + (log_dir / "bench_tracker.log").read_text())
            end = time.monotonic() + duration
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
        finally:
            if sim is not None:
                stop(sim)
            stop(tracker)
            executor.shutdown()
            node.destroy_node()
            context.try_shutdown()
            lock.close()
    if latency_only:
        settled = start_ns[0] + 1_000_000_000    # steady state: skip the first second (discovery, warm-up)
        return np.array([(received - stamp) * 1e-9 for stamp, received in setpoints if stamp >= settled])
    n = min(len(samples), len(truth))
    if n < 100:
        raise RuntimeError(f"only {n} samples received")
    if abs(len(samples) - len(truth)) > 2:
        raise RuntimeError(f"lost messages: {len(samples)} samples vs {len(truth)} truths: cannot pair them")
    stamps = np.array(samples[:n], dtype=np.int64)
    t = (stamps - start_ns[0]) * 1e-9
    keep = t >= 0.0
    reference_x = np.asarray(reference.sample(t[keep])[0], float)
    answered = dict(setpoints)
    latency = np.array([(answered[s] - s) * 1e-9 for s in stamps[keep] if s in answered])
    skew = (stamps - np.array(truth_stamps[:n], dtype=np.int64)) * 1e-9
    return NodeRun(t[keep], np.array(truth[:n])[keep], reference_x, latency, skew[keep] - skew[keep][0],
                   len(setpoints), n)
