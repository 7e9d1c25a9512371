"""Real-node tracking runs for bench_tracking, recorded by `pam_bag recorder`.

Two chains: ``run_nodes`` (`pam run pam_sim sim` + `pam run pam_controller
tracker`) and ``run_rig`` (`pam run pam_sim virtual_pic` + `pam run pam_driver
driver` + the tracker: the rig's serial link on a pty, at the PIC's 9600 baud).
The bench process subscribes to nothing, so it adds no rclpy callbacks to the
two cores: the recorder writes /sim/joint_states (ground truth, noise-free),
/muscle/pressure_setpoint (stamped with the sample it answers; the recorder's
receive time gives the latency), /diagnostics (the tracker's
``reference_start_ns``) and, through the driver, /joint_states. The reference
the tracker followed is rebuilt from the truth's stamps with the same
``Reference`` class, so the error is measured on ground truth at every
ground-truth sample.

Stamps: the sim stamps /sim/joint_states with the simulated time of the
sample, the same stamp as the /joint_states sample the tracker answered.
virtual_pic stamps it with the wall time at start plus the plant's simulated
time (one snapshot per frame, the instant the frame's Hall reading was taken;
published at ``state_rate``, so a snapshot can repeat), and the driver stamps
each frame with its arrival time on the same wall clock: ground truth and the
tracker's time axis share the clock, and ``sample_lag`` measures how far apart
they are for the same frame.
"""
from __future__ import annotations

import os
import subprocess
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from processes import stop_group
from pam_core.control.closed_loop import AnswerTimes
from pam_core.control.references import make_reference
from pam_core.control.tracker_settings import TrackerSettings
from pam_core.driver.codec import line_frame_rate, link_latency
from pam_ros.isolation import claim_domain_id
from pam_ros.messages import ns_from_stamp

REPO = Path(__file__).resolve().parent.parent
PAM = REPO / ".venv" / "bin" / "pam"
SENSOR_NOISE = 0.003   # V, Hall noise std of the plant (sim and virtual_pic)
SEED = 7
SETTLED = 1.0          # s after the reference start before latencies count (discovery, warm-up)


def start(args, env, log, verb: str = "run"):
    return subprocess.Popen([str(PAM), verb, *args], stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True, env=env)


def ros_args(params: dict) -> list[str]:
    """``--ros-args -p k:=v ...`` for ``params`` (booleans lower-case, as ROS parses them)."""
    out = ["--ros-args"]
    for k, v in params.items():
        out += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
    return out


@dataclass
class NodeRun:
    t: np.ndarray            # s since the reference start, per ground-truth sample
    truth: np.ndarray        # m
    reference: np.ndarray    # m
    latency: np.ndarray      # s, sample stamp -> setpoint received by the recorder, after SETTLED
    setpoints: int
    samples: int             # ground-truth samples recorded (distinct stamps)
    sample_lag: np.ndarray = field(default_factory=lambda: np.empty(0))  # s, see ``sample_lags``
    answers: object = None   # pam_core.control.closed_loop.AnswerTimes of the run (``answer_times``)
    watchdog_trips: int = 0  # times the tracker went to its safe hold (no sample for watchdog_timeout)

    def rms_error(self, start: float) -> float:
        window = self.t >= start
        return float(np.sqrt(np.mean((self.reference[window] - self.truth[window]) ** 2)))


@dataclass(frozen=True)
class Stage:
    """One process of a run: its ``pam run`` arguments and the log lines to await before the next starts.

    ``waits``: (process name, text) pairs; the process is this stage's, an earlier one's or "recorder".
    """
    name: str
    args: list
    waits: tuple = ()
    verb: str = "run"   # the pam verb: `pam run PKG EXE ...`, or `pam rig ...`


@dataclass
class Recording:
    start_ns: int            # the tracker's reference start (a sample stamp)
    truth: list              # [(stamp ns, truth m)] from /sim/joint_states
    setpoints: list          # [(stamp ns, receive ns)] from /muscle/pressure_setpoint
    sample_stamps: list      # [stamp ns] from /joint_states (recorded only when asked for)
    end_ns: int = 2 ** 63 - 1  # wall time the first process was stopped: later data is the shutdown
    statuses: dict = field(default_factory=dict)  # diagnostic status name -> its last key/values
    holds: list = field(default_factory=list)     # receive ns of each switch of the tracker to its safe hold


def _wait_for(path: Path, text: bytes, proc, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while text not in path.read_bytes():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"{what}: " + path.read_text(errors="replace")[-2000:])
        time.sleep(0.05)


def record_run(stages: list[Stage], topics: list[str], duration: float, log_dir: Path | None = None) -> Recording:
    """Start `pam_bag recorder` on ``topics``, then ``stages`` in order; record ``duration`` s; read the bag.

    The processes share one isolated ROS domain and log to ``bench_NAME.log`` in
    ``log_dir``; they stop in reverse order, the recorder last (it finishes the file
    cleanly). ``end_ns`` of the result is when the stopping began.
    """
    domain, lock = claim_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    log_dir = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="pam-bench-tracking-"))
    bag = log_dir / f"run_{time.time_ns()}.mcap"
    stages = [Stage("recorder", ["pam_bag", "recorder", "-o", str(bag), *topics]), *stages]
    logs = {stage.name: log_dir / f"bench_{stage.name}.log" for stage in stages}
    procs, files = {}, []
    try:
        for stage in stages:
            files.append(open(logs[stage.name], "wb"))
            procs[stage.name] = start(stage.args, env, files[-1], stage.verb)
            for name, text in stage.waits:
                _wait_for(logs[name], text.encode(), procs[name], 60, f"{name}: no {text!r}")
        time.sleep(duration)
    finally:
        end_ns = time.time_ns()
        for name in reversed(list(procs)):
            stop_group(procs[name])
        for f in files:
            f.close()
        lock.close()
    return replace(read_run(bag), end_ns=end_ns)


def read_run(bag: Path) -> Recording:
    """The tracker's reference start, ground truth, setpoints and sample stamps of a recorded run."""
    start_ns, truth, setpoints, samples, statuses, holds = None, [], [], [], {}, []
    holding = False
    with open(bag, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=False):
            if channel.topic == "/sim/joint_states":
                truth.append((ns_from_stamp(msg.header.stamp), msg.position[0]))
            elif channel.topic == "/joint_states":
                samples.append(ns_from_stamp(msg.header.stamp))
            elif channel.topic == "/muscle/pressure_setpoint":
                setpoints.append((ns_from_stamp(msg.header.stamp), message.log_time))
            elif channel.topic == "/diagnostics":
                for status in msg.status:
                    values = {kv.key: kv.value for kv in status.values}
                    statuses[status.name] = values
                    if status.name == "tracker: control":
                        # the watchdog's hold is announced at once ("no samples: holding 0 Pa")
                        now_holding = status.message.startswith("no samples")
                        if now_holding and not holding and start_ns is not None:
                            holds.append(message.log_time)
                        holding = now_holding
                    if status.name == "tracker: control" and start_ns is None:
                        value = int(values.get("reference_start_ns", "-1"))
                        if value > 0:
                            start_ns = value
    if start_ns is None:
        raise RuntimeError(f"{bag}: the tracker never reported its reference start")
    return Recording(start_ns, truth, setpoints, samples, statuses=statuses, holds=holds)


def setpoint_latencies(recording: Recording) -> np.ndarray:
    """Sample stamp -> setpoint received by the recorder, s, for setpoints stamped SETTLED s after the start."""
    settled = recording.start_ns + round(SETTLED * 1e9)
    return np.array([(received - stamp) * 1e-9 for stamp, received in recording.setpoints
                     if settled <= stamp < recording.end_ns])


def answer_times(recording: Recording):
    """The run's answer timing as ``pam_core.control.closed_loop.AnswerTimes``: the stamps the tracker
    answered (s from its reference start) and when each setpoint reached the recorder after them (s)."""
    pairs = sorted((stamp, received) for stamp, received in recording.setpoints
                   if recording.start_ns <= stamp < recording.end_ns)
    stamps = np.array([stamp for stamp, _ in pairs], dtype=np.int64)
    received = np.array([r for _, r in pairs], dtype=np.int64)
    return AnswerTimes((stamps - recording.start_ns) * 1e-9, (received - stamps) * 1e-9)


def distinct_truth(truth: list) -> tuple[np.ndarray, np.ndarray]:
    """(stamps ns, positions m) of the ground truth, sorted, one per stamp (virtual_pic repeats snapshots)."""
    stamps = np.array([stamp for stamp, _ in truth], dtype=np.int64)
    positions = np.array([x for _, x in truth])
    stamps, first = np.unique(stamps, return_index=True)
    return stamps, positions[first]


def sample_lags(sample_stamps, truth_stamps: np.ndarray) -> np.ndarray:
    """Each /joint_states stamp minus the latest ground-truth stamp at or before it, s.

    Through virtual_pic the truth snapshots are the instants the frames' Hall readings
    were taken, one per frame, so this is how much later than its sensor reading the
    tracker believes a sample was taken (a truth snapshot the 100 Hz publisher missed
    pairs a sample with the frame before: one frame period more, so use percentiles).
    """
    stamps = np.asarray(sample_stamps, dtype=np.int64)
    index = np.searchsorted(truth_stamps, stamps, side="right") - 1
    ok = index >= 0
    return (stamps[ok] - truth_stamps[index[ok]]) * 1e-9


def node_run(recording: Recording, reference) -> NodeRun:
    """Ground truth against the reference the tracker followed, from its reference start until the stop."""
    if len(recording.truth) < 100:
        raise RuntimeError(f"only {len(recording.truth)} ground-truth samples recorded")
    stamps, positions = distinct_truth(recording.truth)
    t = (stamps - recording.start_ns) * 1e-9
    keep = (t >= 0.0) & (stamps < recording.end_ns)
    reference_x = np.asarray(reference.sample(t[keep])[0], float)
    lags = sample_lags(recording.sample_stamps, stamps) if recording.sample_stamps else np.empty(0)
    return NodeRun(t[keep], positions[keep], reference_x, setpoint_latencies(recording),
                   len(recording.setpoints), len(stamps), lags, answer_times(recording),
                   sum(1 for hold_ns in recording.holds if hold_ns < recording.end_ns))


MOTION = {"reference": "sine"}   # the tracker holds by default; every run here follows the sine


def tracker_reference(tracker_params: dict):
    """The reference a tracker with ``tracker_params`` follows (``TrackerSettings`` for the rest)."""
    known = {k: v for k, v in tracker_params.items() if k in TrackerSettings.__dataclass_fields__}
    s = TrackerSettings(**{**MOTION, **known})
    return make_reference(s.reference, s.period, s.amplitude, s.offset, s.csv_file)


def tracker_stage(tracker_params: dict) -> Stage:
    """The tracker, started first: it builds its tables, and the plant starts once it (and the recorder) are up."""
    return Stage("tracker", ["pam_controller", "tracker", *ros_args({**MOTION, **tracker_params})],
                 (("tracker", "ready"), ("recorder", "subscribed to /muscle/pressure_setpoint")))


def run_nodes(tracker_params: dict, duration: float, sim_params: dict | None = None, log_dir: Path | None = None,
              reference=None, latency_only: bool = False, extra_stages: tuple = ()):
    """Run sim + tracker for ``duration`` s of tracking, recorded by `pam_bag recorder`.

    ``extra_stages`` start before the tracker, in the same domain (bench_bridge: the bridge).

    The bench process itself subscribes to nothing: the project's recorder (the
    cheapest subscriber here, measured in bench_recorder) writes
    /sim/joint_states, /muscle/pressure_setpoint and /diagnostics to an MCAP
    file, analysed after the run. ``latency_only``: record the setpoints and
    diagnostics alone and return (the latencies (s) as an array, the last
    diagnostics of each status: ``Recording.statuses``).
    """
    if reference is None:
        reference = tracker_reference(tracker_params)
    sim_args = {"sensor_noise": SENSOR_NOISE, "seed": SEED, **(sim_params or {})}
    topics = ["/muscle/pressure_setpoint", "/diagnostics"] + ([] if latency_only else ["/sim/joint_states"])
    stages = [*extra_stages, tracker_stage(tracker_params),
              Stage("sim", ["pam_sim", "sim", *ros_args(sim_args)], (("tracker", "samples arriving"),))]
    recording = record_run(stages, topics, duration, log_dir)
    if latency_only:
        return setpoint_latencies(recording), recording.statuses
    return node_run(recording, reference)


def run_rig_cli(duration: float, baud: int = 9600, log_dir: Path | None = None) -> NodeRun:
    """Run virtual_pic + ``pam rig --port PTY --baud BAUD --reference sine`` for ``duration`` s.

    What a user types on the bench (the README's bring-up): `pam rig` starts the
    driver and the tracker with the values the baud implies and rig.yaml's; the
    tracker's settings otherwise are its defaults.
    """
    reference = tracker_reference({})
    log_dir = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="pam-bench-rig-cli-"))
    link = log_dir / "pic"
    pic_args = {"link": link, "baud": float(baud), "sensor_noise": SENSOR_NOISE, "seed": SEED}
    stages = [Stage("virtual_pic", ["pam_sim", "virtual_pic", *ros_args(pic_args)],
                    (("virtual_pic", "ready at"), ("recorder", "subscribed to /sim/joint_states"))),
              Stage("rig", ["--port", str(link), "--baud", str(baud), "--reference", "sine"],
                    (("rig", "samples arriving"),), verb="rig")]
    topics = ["/muscle/pressure_setpoint", "/diagnostics", "/sim/joint_states", "/joint_states"]
    return node_run(record_run(stages, topics, duration, log_dir), reference)


def run_rig(tracker_params: dict, duration: float, baud: float = 9600.0, pic_params: dict | None = None,
            log_dir: Path | None = None, reference=None) -> NodeRun:
    """Run virtual_pic + driver + tracker (the rig in the loop) for ``duration`` s of tracking (``run_rig_recording``)."""
    if reference is None:
        reference = tracker_reference(tracker_params)
    return node_run(run_rig_recording(tracker_params, duration, baud, pic_params, log_dir), reference)


def run_rig_recording(tracker_params: dict, duration: float, baud: float = 9600.0, pic_params: dict | None = None,
                      log_dir: Path | None = None) -> Recording:
    """Record virtual_pic + driver + tracker (the rig in the loop) for ``duration`` s of tracking.

    The tracker designs for the link's frame rate (``sensor_rate`` = baud / 170,
    56.47 Hz at 9600 baud) and leads by the link's latency (``pam_core.driver.codec.link_latency``),
    as rig.launch.py and tests/integration/test_rig_in_the_loop.py run it, unless
    ``tracker_params`` says otherwise. The driver starts last: the plant is
    at rest (tap 0) until its first frames reach the tracker.
    """
    tracker_params = {"sensor_rate": round(line_frame_rate(baud), 3), "latency": round(link_latency(baud), 5),
                      **tracker_params}
    log_dir = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="pam-bench-rig-"))
    link = log_dir / "pic"
    pic_args = {"link": link, "baud": float(baud), "sensor_noise": SENSOR_NOISE, "seed": SEED, **(pic_params or {})}
    stages = [tracker_stage(tracker_params),
              Stage("virtual_pic", ["pam_sim", "virtual_pic", *ros_args(pic_args)],
                    (("virtual_pic", "ready at"), ("recorder", "subscribed to /sim/joint_states"))),
              Stage("driver", ["pam_driver", "driver", *ros_args({"port": link, "baud": int(baud)})],
                    (("tracker", "samples arriving"),))]
    topics = ["/muscle/pressure_setpoint", "/diagnostics", "/sim/joint_states", "/joint_states"]
    return record_run(stages, topics, duration, log_dir)
