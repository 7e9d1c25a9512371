"""Real-node tracking runs for bench_tracking: `pam run pam_sim sim` + `pam run pam_controller tracker`.

The run is recorded with `pam_bag recorder` (the bench process subscribes to
nothing, so it adds no rclpy callbacks to the two cores): /sim/joint_states
(ground truth, stamped with the sample's simulated time, the same stamp as the
/joint_states sample the tracker answered), /muscle/pressure_setpoint (stamped
with the sample it answers; the recorder's receive time gives the latency) and
/diagnostics (the tracker's ``reference_start_ns``). The reference the tracker
followed is rebuilt from the sample stamps with the same ``Reference`` class,
so the error is measured on ground truth at every sample.
"""
from __future__ import annotations

import os
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from processes import stop_group

REPO = Path(__file__).resolve().parent.parent
PAM = REPO / ".venv" / "bin" / "pam"


def start(args, env, log):
    return subprocess.Popen([str(PAM), "run", *args], stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True, env=env)


@dataclass
class NodeRun:
    t: np.ndarray            # s since the reference start, per ground-truth sample
    truth: np.ndarray        # m
    reference: np.ndarray    # m
    latency: np.ndarray      # s, sample stamp -> setpoint received by the recorder
    setpoints: int
    samples: int

    def rms_error(self, start: float) -> float:
        window = self.t >= start
        return float(np.sqrt(np.mean((self.reference[window] - self.truth[window]) ** 2)))


def _wait_for(path: Path, text: bytes, proc, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while text not in path.read_bytes():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"{what}: " + path.read_text(errors="replace")[-2000:])
        time.sleep(0.05)


def read_run(bag: Path):
    """(reference start ns, [(stamp ns, truth m)], [(stamp ns, receive ns)]) from a recorded run."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from pam_ros.messages import ns_from_stamp

    start_ns, truth, setpoints = None, [], []
    with open(bag, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=False):
            if channel.topic == "/sim/joint_states":
                truth.append((ns_from_stamp(msg.header.stamp), msg.position[0]))
            elif channel.topic == "/muscle/pressure_setpoint":
                setpoints.append((ns_from_stamp(msg.header.stamp), message.log_time))
            elif channel.topic == "/diagnostics" and start_ns is None:
                for status in msg.status:
                    if status.name == "tracker: control":
                        value = int({kv.key: kv.value for kv in status.values}.get("reference_start_ns", "-1"))
                        if value > 0:
                            start_ns = value
    if start_ns is None:
        raise RuntimeError(f"{bag}: the tracker never reported its reference start")
    return start_ns, truth, setpoints


def run_nodes(tracker_params: dict, duration: float, sim_params: dict | None = None, log_dir: Path | None = None,
              reference=None, latency_only: bool = False):
    """Run sim + tracker for ``duration`` s of tracking, recorded by `pam_bag recorder`.

    The bench process itself subscribes to nothing: the project's recorder (the
    cheapest subscriber here, measured in bench_recorder) writes
    /sim/joint_states, /muscle/pressure_setpoint and /diagnostics to an MCAP
    file, analysed after the run. ``latency_only``: record the setpoints and
    diagnostics alone and return the latencies (s) as an array.
    """
    from pam_controller.references import make_reference

    if reference is None:
        reference = make_reference(tracker_params.get("reference", "sine"), tracker_params.get("period", 1.0),
                                   tracker_params.get("amplitude", 0.01), tracker_params.get("offset", 0.02),
                                   tracker_params.get("csv_file", ""))
    from pam_ros.isolation import claim_domain_id

    domain, lock = claim_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    log_dir = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="pam-bench-tracking-"))
    sim_args = {"sensor_noise": 0.003, "seed": 7, **(sim_params or {})}
    topics = ["/muscle/pressure_setpoint", "/diagnostics"] + ([] if latency_only else ["/sim/joint_states"])
    bag = log_dir / f"run_{time.time_ns()}.mcap"

    def ros_args(params):
        out = ["--ros-args"]
        for k, v in params.items():
            out += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
        return out

    logs = {name: log_dir / f"bench_{name}.log" for name in ("recorder", "tracker", "sim")}
    procs = {}
    try:
        with open(logs["recorder"], "wb") as rlog, open(logs["tracker"], "wb") as tlog, \
                open(logs["sim"], "wb") as slog:
            procs["recorder"] = start(["pam_bag", "recorder", "-o", str(bag), *topics], env, rlog)
            procs["tracker"] = start(["pam_controller", "tracker", *ros_args(tracker_params)], env, tlog)
            # the tracker builds its tables first; start the sim once it is up, so the run starts at rest
            _wait_for(logs["tracker"], b"ready", procs["tracker"], 60, "tracker did not start")
            _wait_for(logs["recorder"], b"subscribed to /muscle/pressure_setpoint", procs["recorder"], 30,
                      "recorder did not subscribe")
            procs["sim"] = start(["pam_sim", "sim", *ros_args(sim_args)], env, slog)
            _wait_for(logs["tracker"], b"samples arriving", procs["tracker"], 60, "no tracking started")
            time.sleep(duration)
    finally:
        for name in ("sim", "tracker", "recorder"):   # recorder last: it finishes the file cleanly
            if name in procs:
                stop_group(procs[name])
        lock.close()
    start_ns, truth, setpoints = read_run(bag)
    if latency_only:
        settled = start_ns + 1_000_000_000    # steady state: skip the first second (discovery, warm-up)
        return np.array([(received - stamp) * 1e-9 for stamp, received in setpoints if stamp >= settled])
    if len(truth) < 100:
        raise RuntimeError(f"only {len(truth)} ground-truth samples recorded in {bag}")
    stamps = np.array([stamp for stamp, _ in truth], dtype=np.int64)
    positions = np.array([x for _, x in truth])
    t = (stamps - start_ns) * 1e-9
    keep = t >= 0.0
    reference_x = np.asarray(reference.sample(t[keep])[0], float)
    answered = dict(setpoints)
    latency = np.array([(answered[s] - s) * 1e-9 for s in stamps[keep] if s in answered])
    return NodeRun(t[keep], positions[keep], reference_x, latency, len(setpoints), len(truth))
