"""
Trajectory benchmarks: moves on real nodes, repetition learning, the latency's floor.

All rows come from real processes (``pam run pam_sim sim`` with 3 mV sensor noise, ``pam run
pam_controller tracker`` holding by default, ``pam_bag recorder``), trajectories sent with
``pam move --file`` as an application would:

- ``trajectory_p2p_*``: from a hold, up 25 mm in 0.5 s and back by 1.0 s (positions only: the
  tracker's quintic through the points, at rest at the ends). The hold is 2 mm above the
  0-bar rest pose: after a descent the deflation branch of the muscle's hysteresis rests the
  arm ~0.4 mm above that pose at 0 bar, so a move ending there cannot settle on it. RMS of
  ground truth (/sim/joint_states) against the tracker's desired path (the same
  ``interpolate`` from the same start, at the motion's start the tracker reports on
  /diagnostics) over the move and 0.5 s after it, in % of the travel; final error = |mean
  truth 0.3..0.5 s after the end - the last point|.
- ``trajectory_ilc_repeat5_over_first``: the same move 5 times with ``ilc: true``; RMS of the
  5th execution over the 1st's.
- ``tracker_latency_*``: sample stamp -> setpoint received by the recorder, the tracker while a
  trajectory runs, against ``bench/latency_relay.py`` (the tracker's take-and-publish path and
  nothing else) in its place; alternating runs in one bench.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

sys.path.insert(0, str(Path(__file__).resolve().parent))

from processes import stop_group  # noqa: E402
from tracking_harness import PAM, SEED, SENSOR_NOISE, ros_args  # noqa: E402
from pam_core.control.trajectory import TrajectoryRequest, interpolate, validate
from pam_model import statics
from pam_model.params import load_params
from pam_ros.isolation import claim_domain_id
from pam_ros.messages import ns_from_stamp

COMMAND = "make bench BENCH_ARGS=trajectory"
TRAVEL = 0.025                         # m
BASE = 0.002                           # m: the hold the moves start from and end at
P2P = ((0.5, BASE + TRAVEL), (1.0, BASE))   # (time s, contraction m) from the hold at BASE
AFTER = 0.5                            # s after the move's end inside the RMS window
SETTLED = 1.0                          # s into a run before latencies count
RELAY = Path(__file__).resolve().parent / "latency_relay.py"


class Session:
    """Processes in one isolated ROS domain, the recorder first; stopped in reverse order."""

    def __init__(self, topics, log_dir: Path):
        self.domain, self._lock = claim_domain_id()
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(self.domain),
                        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
        self.log_dir = log_dir
        log_dir.mkdir(parents=True, exist_ok=True)
        self.bag = log_dir / f"run_{time.time_ns()}.mcap"
        self.procs, self.logs, self._files = {}, {}, []
        self.failed_moves: list[str] = []     # pam move outcomes other than SUCCEEDED
        self.start("recorder", [str(PAM), "run", "pam_bag", "recorder", "-o", str(self.bag),
                                *topics], "recording to")

    def start(self, name: str, argv: list, ready: str, *waits) -> None:
        """Start a process; wait for ``ready`` in its log and each (name, text) of ``waits``."""
        self.logs[name] = self.log_dir / f"{name}.log"
        handle = open(self.logs[name], "wb")
        self._files.append(handle)
        self.procs[name] = subprocess.Popen(argv, stdout=handle, stderr=subprocess.STDOUT,
                                            start_new_session=True, env=self.env)
        self.wait_for(name, ready)
        for other, text in waits:
            self.wait_for(other, text)

    def wait_for(self, name: str, text: str, timeout: float = 90.0) -> None:
        """Wait until the log of process ``name`` holds ``text``."""
        deadline = time.monotonic() + timeout
        while text.encode() not in self.logs[name].read_bytes():
            if self.procs[name].poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"{name}: no {text!r}:\n"
                                   + self.logs[name].read_text(errors="replace")[-2000:])
            time.sleep(0.05)

    def move(self, points, start_delay: float = 1.0, wait: bool = True):
        """Run ``pam move --file`` for ``points`` ((time, position)); its process or result."""
        file = self.log_dir / f"move_{time.time_ns()}.csv"
        file.write_text("time,position\n" + "".join(f"{t},{x}\n" for t, x in points))
        argv = [str(PAM), "move", "--file", str(file), "--start-delay", str(start_delay)]
        if not wait:
            return subprocess.Popen(argv, env=self.env, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, start_new_session=True)
        for _attempt in range(3):     # a stall of this shared host can abort one (the watchdog)
            done = subprocess.run(argv, env=self.env, capture_output=True, text=True,
                                  timeout=120)
            if done.returncode == 0:
                return done
            self.failed_moves.append((done.stdout + done.stderr).strip().splitlines()[-1])
            time.sleep(1.0)
        raise RuntimeError("pam move failed 3 times: " + "; ".join(self.failed_moves[-3:]))

    def close(self) -> Path:
        """Stop everything (the recorder last, so it finishes the file); return the bag."""
        try:
            for name in reversed(list(self.procs)):
                stop_group(self.procs[name])
        finally:
            for handle in self._files:
                handle.close()
            self._lock.close()
        return self.bag


def read_bag(bag: Path):
    """Return (truth [(stamp ns, x m)], setpoints [(stamp ns, receive ns)], tracker statuses)."""
    truth, setpoints, statuses = [], [], []
    with open(bag, "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=False):
            if channel.topic == "/sim/joint_states":
                truth.append((ns_from_stamp(msg.header.stamp), msg.position[0]))
            elif channel.topic == "/muscle/pressure_setpoint":
                setpoints.append((ns_from_stamp(msg.header.stamp), message.log_time))
            elif channel.topic == "/diagnostics":
                statuses += [{kv.key: kv.value for kv in s.values} for s in msg.status
                             if s.name == "tracker: control"]
    return sorted(set(truth)), setpoints, statuses


def starts(statuses) -> list[int]:
    """Return the start (stamp ns) of each trajectory the tracker accepted, in order."""
    found = []
    for values in statuses:
        start = int(values.get("last_trajectory_start_ns", "-1"))
        if start > 0 and start not in found:
            found.append(start)
    return found


def desired_path():
    """Return the desired contraction the tracker interpolates for the move from the hold."""
    params = load_params()
    request = TrajectoryRequest(("muscle",), tuple((t, (x,), (), ()) for t, x in P2P))
    trajectory = validate(request, statics.reachable_range(params), params.geometry, 0)
    return interpolate(trajectory, (BASE, 0.0, 0.0), params.geometry)


def executions(bag: Path, count: int) -> list[tuple[float, float]]:
    """Return (RMS m, final error m) of the last ``count`` moves of a run."""
    truth, _setpoints, statuses = read_bag(bag)
    stamps = np.array([s for s, _ in truth], dtype=np.int64)
    x = np.array([v for _, v in truth])
    path, end = desired_path(), P2P[-1][0]
    out = []
    for start in starts(statuses)[-count:]:
        t = (stamps - start) * 1e-9
        window = (t >= 0.0) & (t <= end + AFTER)
        error = x[window] - np.asarray(path.sample(t[window])[0])
        final = (t >= end + 0.3) & (t <= end + AFTER)
        if window.sum() < 100 or final.sum() < 10:
            raise RuntimeError(f"move at {start}: {window.sum()} truth samples recorded")
        out.append((float(np.sqrt(np.mean(error ** 2))), float(abs(np.mean(x[final]) - BASE))))
    if len(out) < count:
        raise RuntimeError(f"{len(out)} of {count} moves reported by the tracker")
    return out


def move_runs(repeats: int, ilc: bool, log_dir: Path, failures: list,
              sim_params: dict | None = None) -> list[tuple[float, float]]:
    """
    Run the tracker (hold) and the sim, settle at BASE, then the move ``repeats`` times.

    A move that did not succeed is sent again (``failures`` collects why); the analysis takes
    the last ``repeats`` moves the tracker started.
    """
    session = Session(["/sim/joint_states", "/diagnostics"], log_dir)
    try:
        tracker = {"ilc": ilc}
        session.start("tracker", [str(PAM), "run", "pam_controller", "tracker",
                                  *ros_args(tracker)], "ready")
        session.start("sim", [str(PAM), "run", "pam_sim", "sim",
                              *ros_args({"sensor_noise": SENSOR_NOISE, "seed": SEED,
                                         **(sim_params or {})})],
                      "sim: physics", ("recorder", "subscribed to /sim/joint_states"),
                      ("recorder", "subscribed to /diagnostics"), ("tracker", "holding"))
        session.move([(1.0, BASE)])                 # the hold the moves start from
        time.sleep(0.5)
        for _ in range(repeats):
            session.move(P2P)
            time.sleep(0.3)
    finally:
        failures += session.failed_moves
        bag = session.close()
    return executions(bag, repeats)


def latency_run(kind: str, duration: float, log_dir: Path) -> np.ndarray:
    """Return the sample -> setpoint latencies (s) of ``kind`` ('tracker' or 'relay')."""
    session = Session(["/muscle/pressure_setpoint"], log_dir)
    window = [0, 0]
    try:
        if kind == "tracker":
            session.start("tracker", [str(PAM), "run", "pam_controller", "tracker"], "ready")
        else:
            session.start("relay", [sys.executable, str(RELAY)], "relaying")
        session.start("sim", [str(PAM), "run", "pam_sim", "sim",
                              *ros_args({"sensor_noise": SENSOR_NOISE, "seed": SEED})],
                      "sim: physics", ("recorder", "subscribed to /muscle/pressure_setpoint"))
        time.sleep(SETTLED)
        mover = None
        if kind == "tracker":      # a trajectory runs while the latency is measured
            t = np.linspace(0.25, duration + 1.0, 40)
            mover = session.move(list(zip(t, 0.012 + 0.008 * np.sin(np.pi * t / 2.0) ** 2)),
                                 start_delay=0.5, wait=False)
            time.sleep(0.5)
        window[0] = time.time_ns()
        time.sleep(duration)
        window[1] = time.time_ns()
        if mover is not None:
            mover.wait(60)
    finally:
        bag = session.close()
    _truth, setpoints, _statuses = read_bag(bag)
    return np.array([(received - stamp) * 1e-9 for stamp, received in setpoints
                     if window[0] <= stamp < window[1]])


def row(name, value, unit, peer, peer_value, target=None, notes=None, ratio=None):
    out = {"name": name, "value": value, "unit": unit, "peer": peer, "peer_value": peer_value,
           "ratio": ratio if ratio is not None else (value / peer_value if peer_value else None),
           "command": COMMAND}
    if target is not None:
        out["target"] = target
    if notes:
        out["notes"] = notes
    return out


def run(quick: bool) -> list[dict]:
    log_dir = Path(tempfile.mkdtemp(prefix="pam-bench-trajectory-"))
    failures: list = []
    p2p = move_runs(1 if quick else 3, False, log_dir / "p2p", failures)
    learning = move_runs(5, True, log_dir / "ilc", failures)
    # the same on a plant the tracker's model does not describe (params/second_build.yaml:
    # another build of the rig): what repetition learning is for
    try:
        other = move_runs(5, True, log_dir / "ilc_second_build", failures,
                          {"params_file": "second_build"})
    except RuntimeError as exc:
        print(f"  ilc on second_build: no figure ({exc})", flush=True)
        other = None
    retried = (f"; {len(failures)} move(s) sent again: " + "; ".join(failures)) if failures else ""
    rms = float(np.median([r for r, _ in p2p]))
    final = float(np.median([f for _, f in p2p]))
    first, fifth = learning[0][0], learning[-1][0]
    runs = 1 if quick else 3
    duration = 4.0 if quick else 10.0
    latency = {"tracker": [], "relay": []}
    for _ in range(runs):                      # alternating: the host changes by the minute
        for kind in ("tracker", "relay"):
            latency[kind].append(latency_run(kind, duration, log_dir / f"{kind}_{time.time_ns()}"))
    tracker = np.concatenate(latency["tracker"])
    relay = np.concatenate(latency["relay"])
    p = {kind: {q: float(np.percentile(v, q) * 1e3) for q in (50, 99)}
         for kind, v in (("tracker", tracker), ("relay", relay))}
    each = ", ".join(f"{r * 1e3:.3f}/{f * 1e3:.3f}" for r, f in p2p)
    moves = (f"{BASE * 1e3:g} -> {(BASE + TRAVEL) * 1e3:g} mm in 0.5 s and back by 1 s, 3 points "
             "(positions only), sent with pam move --file to sim + tracker nodes "
             "(sim sensor_noise 3 mV)")
    print(f"  p2p RMS/final mm per run: {each}; ilc RMS mm: "
          + ", ".join(f"{r * 1e3:.3f}" for r, _ in learning)
          + f"; latency p50/p99 ms tracker {p['tracker'][50]:.2f}/{p['tracker'][99]:.2f}, relay "
          f"{p['relay'][50]:.2f}/{p['relay'][99]:.2f}", flush=True)
    latency_note = (f"sample stamp to the setpoint's arrival at pam_bag recorder; the tracker "
                    f"while a 40-point trajectory runs, against bench/latency_relay.py in its "
                    f"place "
                    f"(same SubscriptionThread, same pre-serialised publish, nothing else); "
                    f"{runs} alternating run(s) of {duration:g} s each; {tracker.size} / "
                    f"{relay.size} setpoints")
    return [
        row("trajectory_p2p_rms_pct", 100.0 * rms / TRAVEL, "% of travel", "target", 1.0,
            target="<= 1", notes=f"{moves}; RMS of ground truth vs the desired path over the move "
            f"and {AFTER:g} s after; median of {len(p2p)} run(s) (RMS/final mm: {each}){retried}"),
        row("trajectory_p2p_final_error_mm", final * 1e3, "mm", "target", 0.2, target="<= 0.2",
            notes=f"{moves}; |mean ground truth 0.3..0.5 s after the end - the last point|"),
        row("trajectory_ilc_repeat5_over_first", fifth / first, "x", "first execution RMS mm",
            first * 1e3, target="<= 0.3", ratio=fifth / first,
            notes="the same move 5 times with ilc: true; RMS per execution (mm): "
            + ", ".join(f"{r * 1e3:.3f}" for r, _ in learning) + retried),
        *([row("trajectory_ilc_repeat5_over_first_second_build", other[-1][0] / other[0][0], "x",
               "first execution RMS mm", other[0][0] * 1e3, target="<= 0.3",
               ratio=other[-1][0] / other[0][0],
               notes="as trajectory_ilc_repeat5_over_first, the sim running params_file "
               "second_build (free contraction -8 %, compliance +15 %, force gain 0.9, forearm "
               "+20 % mass, regulator lag 65 ms, ...) while the tracker keeps the default model; "
               "RMS per execution (mm): " + ", ".join(f"{r * 1e3:.3f}" for r, _ in other))]
          if other else []),
        row("tracker_latency_p99_ms", p["tracker"][99], "ms", "minimal relay p99 ms",
            p["relay"][99], target="<= 1.5 (ratio)", notes=latency_note),
        row("tracker_latency_p50_ms", p["tracker"][50], "ms", "minimal relay p50 ms",
            p["relay"][50], target="<= 1.25 (ratio)", notes=latency_note),
    ]


if __name__ == "__main__":
    for r in run(quick="--quick" in sys.argv):
        print(r)
