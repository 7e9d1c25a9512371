"""
Soak: sim + tracker + recorder (a bag split every 60 s) for 30 minutes.

Rows: ``soak_rss_growth_mb`` (the worst process's resident memory growth after
the first minute; target <= 5 MB), ``soak_cpu_drift_pct`` (the worst process's
CPU change between the first and the last 5 minutes; <= 10 %; beside it the
host's speed over the same blocks: the CPU time a fixed workload takes in this
process, so a change of the host shows apart from one of the nodes),
``soak_recorder_loss`` (ground-truth samples missing from the bag: the sim
stamps them on a 2 ms grid, so the grid says what was published; 0) and
``soak_tracking_rms_drift_pct`` (tracking RMS on ground truth, median of the
per-minute figures, last 5 minutes against the first 5; <= 20 %). Each process
is sampled every 10 s (psutil, the process and its children).

`make bench` without arguments skips this module (it takes 30 minutes);
`make bench BENCH_ARGS=soak` runs it, `... --quick` for 3 minutes.
"""
from __future__ import annotations

import os
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import psutil
from pam_bringup.progress import Progress
from processes import stop_group
from tracking_harness import PAM, SEED, SENSOR_NOISE, ros_args, tracker_reference
from pam_ros.isolation import claim_domain_id
from pam_ros.messages import ns_from_stamp

SKIP_BY_DEFAULT = "a 30 minute soak"
COMMAND = "make bench BENCH_ARGS=soak"
SAMPLE_PERIOD = 10.0    # s between resource samples
SHOWS_PROGRESS = True   # bench/run.py: this module draws its own progress
SPLIT = 60              # s per bag file
WARM_UP = 60.0          # s before memory growth counts
BLOCK = 300.0           # s: first and last blocks compared for drift
WORKLOAD_LOOPS = 200_000  # ~10 ms of pure Python per run
TRACKER = {"reference": "sine", "period": 1.0, "amplitude": 0.01, "offset": 0.02}
TOPICS = ["/sim/joint_states", "/muscle/pressure_setpoint", "/tracker/reference", "/diagnostics",
          "/joint_states", "/muscle/pressure"]


def _tree(pid: int):
    proc = psutil.Process(pid)
    return [proc, *proc.children(recursive=True)]


def _workload_seconds() -> float:
    """CPU time of a fixed pure-Python workload in this thread, s (the least of 5 runs).

    Thread CPU time leaves out preemption; what changes it is the host's speed per
    instruction (frequency, cache and core sharing), which changes the nodes' CPU too.
    """
    best = float("inf")
    for _ in range(5):
        start = time.thread_time()
        total = 0
        for i in range(WORKLOAD_LOOPS):
            total += i * i
        best = min(best, time.thread_time() - start)
    return best


def _sample(pids: dict) -> dict:
    """{name: (rss bytes, cpu seconds)} of each process tree now."""
    out = {}
    for name, pid in pids.items():
        rss = cpu = 0.0
        try:
            for proc in _tree(pid):
                with proc.oneshot():
                    rss += proc.memory_info().rss
                    times = proc.cpu_times()
                    cpu += times.user + times.system
        except psutil.NoSuchProcess:
            continue
        out[name] = (rss, cpu)
    return out


def _read_bag(directory: Path):
    """Truth stamps and positions, and the tracker's reference start, from every file of the bag."""
    stamps, positions, start_ns, files = [], [], None, sorted(directory.glob("*.mcap"))
    for path in files:
        with open(path, "rb") as handle:
            reader = make_reader(handle, decoder_factories=[DecoderFactory()])
            for _s, channel, _m, msg in reader.iter_decoded_messages(
                    topics=["/sim/joint_states", "/diagnostics"], log_time_order=False):
                if channel.topic == "/sim/joint_states":
                    stamps.append(ns_from_stamp(msg.header.stamp))
                    positions.append(msg.position[0])
                elif start_ns is None:
                    for status in msg.status:
                        if status.name == "tracker: control":
                            value = {kv.key: kv.value for kv in status.values}.get(
                                "reference_start_ns", "-1")
                            if int(value) > 0:
                                start_ns = int(value)
    if start_ns is None:
        raise RuntimeError(f"{directory}: the tracker never reported its reference start")
    return np.asarray(stamps, np.int64), np.asarray(positions), start_ns, len(files)


def soak(duration: float, log_dir: Path) -> dict:
    """Run the soak; return the per-process samples and the bag's analysis."""
    domain, lock = claim_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    bag = log_dir / "soak"
    commands = {
        "recorder": ["bag", "record", "-o", str(bag), "--max-bag-duration", str(SPLIT), *TOPICS],
        "tracker": ["run", "pam_controller", "tracker", *ros_args(TRACKER)],
        "sim": ["run", "pam_sim", "sim", *ros_args({"sensor_noise": SENSOR_NOISE, "seed": SEED})],
    }
    procs, files, samples, workload = {}, [], [], []
    try:
        for name, args in commands.items():
            files.append(open(log_dir / f"{name}.log", "wb"))
            procs[name] = subprocess.Popen([str(PAM), *args], stdout=files[-1],
                                           stderr=subprocess.STDOUT, start_new_session=True,
                                           env=env)
            time.sleep(3.0)
        started = time.monotonic()
        # a bar on a terminal, else a line a minute: 30 minutes are not silent
        progress = Progress(duration, "   soak", "s", line_period=60.0)
        while time.monotonic() - started < duration:
            time.sleep(SAMPLE_PERIOD)
            progress.update_to(min(duration, time.monotonic() - started),
                               f"{len(samples) + 1} samples")
            dead = [name for name, proc in procs.items() if proc.poll() is not None]
            if dead:
                raise RuntimeError(f"{', '.join(dead)} stopped during the soak: see {log_dir}")
            samples.append((time.monotonic() - started, _sample({n: p.pid for n, p in
                                                                 procs.items()})))
            workload.append((samples[-1][0], _workload_seconds()))
        progress.close("stopping")
    finally:
        for name in ("sim", "tracker", "recorder"):
            if name in procs:
                stop_group(procs[name], timeout=30.0)
        for f in files:
            f.close()
        lock.close()
    stamps, positions, start_ns, nfiles = _read_bag(bag)
    return {"samples": samples, "workload": workload, "stamps": stamps, "positions": positions,
            "start_ns": start_ns,
            "files": nfiles}


def _rss_after_warm_up(samples) -> dict:
    """{process: RSS bytes at the first sample after WARM_UP}."""
    first = next(s for t, s in samples if t >= WARM_UP)
    return {name: rss for name, (rss, _cpu) in first.items()}


def _rss_growth(samples) -> dict:
    """{process: MB of growth from the first sample after WARM_UP to the last}."""
    after = [(t, s) for t, s in samples if t >= WARM_UP]
    first, last = after[0][1], after[-1][1]
    return {name: (last[name][0] - first[name][0]) / 1e6 for name in first if name in last}


def _cpu_percent(samples, start: float, end: float) -> dict:
    """{process: % of a core used between the samples nearest ``start`` and ``end`` s}."""
    inside = [(t, s) for t, s in samples if start <= t <= end]
    (t0, s0), (t1, s1) = inside[0], inside[-1]
    return {name: 100.0 * (s1[name][1] - s0[name][1]) / (t1 - t0) for name in s0 if name in s1}


def _workload_ms(workload, start: float, end: float) -> float:
    """Median CPU time of the fixed workload between ``start`` and ``end`` s, ms."""
    return 1e3 * float(np.median([w for t, w in workload if start <= t <= end]))


def _tracking_rms_per_minute(stamps, positions, start_ns) -> list[tuple[float, float]]:
    """(minute start s, RMS error m) of ground truth against the reference, per minute."""
    order = np.argsort(stamps)
    stamps, positions = stamps[order], positions[order]
    t = (stamps - start_ns) * 1e-9
    keep = t >= 2.0
    t, x = t[keep], positions[keep]
    reference = np.asarray(tracker_reference(TRACKER).sample(t)[0])
    out = []
    for minute in range(int(t[-1] // 60.0) + 1):
        inside = (t >= minute * 60.0) & (t < (minute + 1) * 60.0)
        if inside.sum() > 1000:
            out.append((minute * 60.0, float(np.sqrt(np.mean((x[inside] - reference[inside]) ** 2)))))
    return out


def _loss(stamps) -> tuple[int, int, int]:
    """(expected on the 2 ms grid, recorded distinct, duplicates) of the ground-truth stamps."""
    ordered = np.sort(stamps)
    distinct = np.unique(ordered)
    period = int(np.median(np.diff(distinct)))
    expected = int(round((distinct[-1] - distinct[0]) / period)) + 1
    return expected, len(distinct), len(ordered) - len(distinct)


def run(quick: bool) -> list[dict]:
    """Soak for 30 minutes (3 with ``quick``; BENCH_SOAK_MINUTES overrides) and report the rows."""
    minutes_asked = os.environ.get("BENCH_SOAK_MINUTES")
    duration = 60.0 * float(minutes_asked) if minutes_asked else (180.0 if quick else 1800.0)
    block = 60.0 if quick else BLOCK
    log_dir = Path(tempfile.mkdtemp(prefix="pam-bench-soak-"))
    result = soak(duration, log_dir)
    samples = result["samples"]
    growth = _rss_growth(samples)
    worst_growth = max(growth, key=growth.get)
    end = samples[-1][0]
    cpu_first = _cpu_percent(samples, 0.0, block)
    cpu_last = _cpu_percent(samples, end - block, end)
    drift = {n: 100.0 * (cpu_last[n] - cpu_first[n]) / cpu_first[n] for n in cpu_first
             if cpu_first[n] > 0.5}
    worst_drift = max(drift, key=lambda n: abs(drift[n]))
    workload_first = _workload_ms(result["workload"], 0.0, block)
    workload_last = _workload_ms(result["workload"], end - block, end)
    per_minute = {n: [] for n in cpu_first}
    for minute in range(int(end // 60.0)):
        for n, cpu in _cpu_percent(samples, minute * 60.0, (minute + 1) * 60.0).items():
            per_minute.setdefault(n, []).append(cpu)
    expected, recorded, duplicates = _loss(result["stamps"])
    minutes = _tracking_rms_per_minute(result["stamps"], result["positions"], result["start_ns"])
    span = minutes[-1][0] + 60.0
    first_rms = float(np.median([r for m, r in minutes if m < block]))
    last_rms = float(np.median([r for m, r in minutes if m >= span - block]))
    rms_drift = 100.0 * (last_rms - first_rms) / first_rms
    window = (f"{duration / 60:g} min; sim + tracker (1 Hz sine) + `pam bag record "
              f"--max-bag-duration {SPLIT}` ({result['files']} files); resources every "
              f"{SAMPLE_PERIOD:g} s")
    return [
        {"name": "soak_rss_growth_mb", "value": round(growth[worst_growth], 2), "unit": "MB",
         "peer": f"the same process's RSS after {WARM_UP:g} s, MB",
         "peer_value": round(_rss_after_warm_up(samples)[worst_growth] / 1e6, 1),
         "ratio": None, "target": "<= 5", "command": COMMAND,
         "notes": f"{window}; worst {worst_growth}; growth per process (MB): "
                  + ", ".join(f"{n} {g:.2f}" for n, g in growth.items())},
        {"name": "soak_cpu_drift_pct", "value": round(abs(drift[worst_drift]), 2), "unit": "%",
         "peer": "the host's own change over the same blocks: CPU time of a fixed workload "
                 "in the benchmark process, %",
         "peer_value": round(100.0 * (workload_last / workload_first - 1.0), 2), "ratio": None,
         "target": "<= 10", "command": COMMAND,
         "notes": f"{window}; worst {worst_drift} ({drift[worst_drift]:+.1f} %); first / last "
                  f"{block / 60:g} min, % of a core: "
                  + ", ".join(f"{n} {cpu_first[n]:.1f} / {cpu_last[n]:.1f}" for n in cpu_first)
                  + f"; the fixed workload: {workload_first:.2f} / {workload_last:.2f} ms; "
                  "per minute, % of a core: "
                  + "; ".join(f"{n} " + " ".join(f"{c:.1f}" for c in cpus)
                              for n, cpus in per_minute.items())},
        {"name": "soak_recorder_loss", "value": expected - recorded, "unit": "messages",
         "peer": "ground-truth samples published (the sim's 2 ms stamp grid)",
         "peer_value": expected, "ratio": (expected - recorded) / expected, "target": "<= 0",
         "command": COMMAND,
         "notes": f"{window}; /sim/joint_states: {recorded} distinct stamps recorded of "
                  f"{expected} on the grid, {duplicates} duplicates across the split files"},
        {"name": "soak_tracking_rms_drift_pct", "value": round(rms_drift, 2), "unit": "%",
         "peer": f"tracking RMS of the first {block / 60:g} min (median of per-minute RMS), mm",
         "peer_value": round(first_rms * 1e3, 4), "ratio": last_rms / first_rms,
         "target": "<= 20", "command": COMMAND,
         "notes": f"{window}; per-minute RMS on ground truth, mm: "
                  + ", ".join(f"{r * 1e3:.3f}" for _, r in minutes)},
    ]
