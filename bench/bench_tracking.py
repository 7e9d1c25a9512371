"""Tracking benchmarks: our tracker vs PID vs the thesis IBC, real nodes and in-process.

Headline rows (``tracking_rms_*``; ``tracker_latency_*`` are bench_trajectory's) come from real
processes: ``pam run pam_sim sim`` (sensor noise 3 mV, ADC, valve lag + slew,
hysteresis) and ``pam run pam_controller tracker``, measured on ground truth
(/sim/joint_states) after the start-up transient, all in one run of this module
(``bench/tracking_harness.py``). The extended table (``tracking_inproc_*``)
runs the same Tracker against the sim's core in-process
(``pam_core.control.closed_loop``), faster than real time, for more references,
+-20 % model mismatch (``pam_model.params.scaled`` on the controller's model)
and the rig's 56 Hz sensor rate.

Modes: ``ours`` = nonlinear feedforward + state feedback; ``ilc`` = ours +
learning; ``pid`` = the tuned PID alone (no feedforward); ``thesis`` = the
thesis's IBC input as published, saturated to the valve, no feedback;
``ffonly`` = nonlinear feedforward alone.
"""
from __future__ import annotations

import functools
import os
import sys
from pathlib import Path

import numpy as np

from pam_core.control.closed_loop import link_timing, run_closed_loop
from pam_core.control.feasibility import apply_policy, check_feasibility
from pam_core.control.references import make_reference
from pam_core.control.tracker import TrackerSettings, build_tracker
from pam_model.params import load_params, scaled

sys.path.insert(0, str(Path(__file__).resolve().parent))
from tracking_harness import SETTLED, run_nodes, run_rig, run_rig_cli, run_rig_recording  # noqa: E402

COMMAND = "make bench BENCH_ARGS=tracking"
RIG_COMMAND = "BENCH_TRACKING_PARTS=rig make bench BENCH_ARGS=tracking"   # the rig part alone (run() below)
PEAK_TO_PEAK = 0.02   # m, the default reference (1-3 cm)

MODES = {
    "ours": {},
    "ilc": {"ilc": True},
    "pid": {"feedforward": "none", "feedback": "pid"},
    "thesis": {"feedforward": "thesis", "feedback": "none"},
    "ffonly": {"feedback": "none"},
}

SERIAL_BAUD = 9600   # the thesis's line: the "_56hz" case models it (closed_loop.link_timing)

CASES = {   # name -> (reference settings, controller model scale, sensor rate Hz or the baud of a
    #               serial link, plant parameter set or None for the default)
    "sine_1hz": ({"reference": "sine", "period": 1.0}, 1.0, 500.0, None),
    "triangle_2s": ({"reference": "triangle", "period": 2.0}, 1.0, 500.0, None),
    "sine_0p5hz": ({"reference": "sine", "period": 2.0}, 1.0, 500.0, None),
    "sine_2hz": ({"reference": "sine", "period": 0.5}, 1.0, 500.0, None),
    "smooth_steps_4s": ({"reference": "smooth_steps", "period": 4.0}, 1.0, 500.0, None),
    "sine_1hz_model_0p8": ({"reference": "sine", "period": 1.0}, 0.8, 500.0, None),
    "sine_1hz_model_1p2": ({"reference": "sine", "period": 1.0}, 1.2, 500.0, None),
    "sine_1hz_second_build": ({"reference": "sine", "period": 1.0}, 1.0, 500.0, "second_build"),
    "sine_1hz_56hz": ({"reference": "sine", "period": 1.0}, 1.0, f"{SERIAL_BAUD} baud", None),
}


# issue 24's targets on the 9600-baud link modelled in process, and its feedback-cost cases
INPROC_TARGETS = {("sine_1hz_56hz", "ours"): "<= 0.3", ("sine_1hz_56hz", "ffonly"): "<= 0.3"}
FEEDBACK_COST_CASES = ("sine_1hz", "smooth_steps_4s", "sine_2hz")


def pct(rms: float) -> float:
    return 100.0 * rms / PEAK_TO_PEAK


def row(name, value, unit, peer, peer_value, command=COMMAND, target=None, notes=None, ratio=None):
    out = {"name": name, "value": value, "unit": unit, "peer": peer, "peer_value": peer_value,
           "ratio": ratio if ratio is not None else (value / peer_value if peer_value else None),
           "command": command}
    if target is not None:
        out["target"] = target
    if notes:
        out["notes"] = notes
    return out


def inprocess_run(case: str, mode: str, duration: float, answers=None):
    """One case/mode on the in-process rig for ``duration`` s (``answers``: a node run's timing replayed).

    A case on the serial link runs at its frame rate with its latency and the tracker's
    default command rate on it, commands between samples included (``closed_loop.link_timing``).
    """
    reference_settings, scale, rate, plant_set = CASES[case]
    model = load_params()
    plant = load_params(plant_set) if plant_set else model
    model = scaled(model, scale) if scale != 1.0 else model
    if isinstance(rate, str):
        link = link_timing(float(rate.split()[0]))
        timing = {"latency": link.latency, "command_rate": link.command_rate}
        rate, physics, delay = link.sensor_rate, link.physics_rate, link.delay_steps
    else:
        timing, physics, delay = {}, 1000.0, 1
    settings = TrackerSettings(sensor_rate=rate, **reference_settings, **MODES[mode])
    reference = make_reference(settings.reference, settings.period, settings.amplitude, settings.offset)
    reference = apply_policy(reference, check_feasibility(model, reference, settings.max_pressure), "clip")
    tracker = build_tracker(settings, model, reference, **timing)
    return run_closed_loop(plant, tracker, duration, sensor_rate=rate, physics_rate=physics, sensor_noise=0.003,
                           delay_steps=delay, answers=answers)


@functools.lru_cache(maxsize=None)   # deterministic: the node and rig rows reuse the in-process part's runs
def inprocess_rms(case: str, mode: str, quick: bool) -> float:
    """Steady RMS error (m) of one case/mode on the in-process rig."""
    period = CASES[case][0]["period"]
    learning = 10 if mode == "ilc" else 2
    measured = 2 if quick else 4
    return inprocess_run(case, mode, (learning + measured) * period).rms_error(learning * period)


NODE_REPEATS = 3   # alternating ours/ilc runs in a full bench
RIG_REPEATS = 3    # rig-in-the-loop runs of ours in a full bench


def node_rows(quick: bool) -> list[dict]:
    durations = {"ours": (6.0, 3.0) if quick else (14.0, 6.0), "ilc": (13.0, 10.5) if quick else (18.0, 12.0),
                 "pid": (6.0, 3.0) if quick else (10.0, 5.0), "thesis": (5.0, 2.0) if quick else (8.0, 4.0)}
    # ours and ilc alternate, REPEATS times each: on this host the same run varies 2-4x from one
    # minute to the next, so a single sequential pair compares moments, not controllers
    repeats = 1 if quick else NODE_REPEATS
    order = ["ours", "ilc"] * repeats + ["pid", "thesis"]
    runs: dict[str, list[float]] = {}
    replays: dict[str, list[float]] = {}     # the same run's answer timing replayed in process
    timing: dict[str, list[str]] = {}
    holds: dict[str, list[int]] = {}         # the tracker's watchdog holds (a sample gap > 0.2 s) per run
    for mode in order:
        duration, settle = durations[mode]
        result = run_nodes(MODES[mode], duration)
        runs.setdefault(mode, []).append(result.rms_error(settle))
        holds.setdefault(mode, []).append(result.watchdog_trips)
        if mode in ("ours", "ilc"):
            replay = inprocess_run("sine_1hz", mode, float(result.t[-1]), answers=result.answers)
            replays.setdefault(mode, []).append(replay.rms_error(settle))
            timing.setdefault(mode, []).append(answer_summary(result.answers, settle))
        print(f"  nodes {mode}: {runs[mode][-1] * 1e3:.4f} mm RMS after {settle:g} s "
              f"({result.samples} samples, setpoint latency p99 {np.percentile(result.latency, 99) * 1e3:.2f} ms, "
              f"watchdog holds {result.watchdog_trips})"
              + (f"; its timing replayed in process {replays[mode][-1] * 1e3:.4f} mm ({timing[mode][-1]})"
                 if mode in replays else ""), flush=True)
    rms = {mode: float(np.median(values)) for mode, values in runs.items()}
    replayed = {mode: float(np.median(values)) for mode, values in replays.items()}
    each = "; ".join(f"{mode} {runs_text(values, holds[mode])}" for mode, values in runs.items() if len(values) > 1)
    note = ("real nodes (pam run pam_sim sim + pam run pam_controller tracker, recorded by pam_bag recorder), "
            "1 Hz sine 1-3 cm, sim sensor_noise 3 mV; RMS on /sim/joint_states after the start-up transient"
            + (f"; median of alternating runs ({each})" if each else ""))
    ours = rms["ours"]
    return [
        row("tracking_rms_ours_pct", pct(ours), "% of p-p", "pid (nodes, same run)", pct(rms["pid"]),
            target="<= 1", notes=note),
        row("tracking_rms_ilc_pct", pct(rms["ilc"]), "% of p-p", "ours without ilc (nodes)", pct(ours),
            target="<= 0.3", notes="after 10 periods of learning; " + note),
        row("tracking_rms_pid_over_ours", rms["pid"] / ours, "x", "ours rms mm", ours * 1e3,
            target=">= 5", ratio=rms["pid"] / ours, notes="PID tuned by pam_core.control.tuning (no feedforward)"),
        row("tracking_rms_thesis_ibc_over_ours", rms["thesis"] / ours, "x", "ours rms mm", ours * 1e3,
            target=">= 3", ratio=rms["thesis"] / ours,
            notes="thesis IBC as published (1/G harmonic inverse, bar), saturated to 0..6 bar, no feedback"),
        *[row(f"tracking_rms_{mode}_host_timing_inprocess_pct", pct(replayed[mode]), "% of p-p",
              f"{mode} on the nodes (the same runs)", pct(rms[mode]),
              notes="each node run's answer timing (which samples the tracker answered, when each setpoint "
                    "arrived: pam_core.control.closed_loop.AnswerTimes from the recording) replayed with the same "
                    "tracker on the sim's core in process, same window; median over the runs; per run (node / "
                    "replayed): " + ", ".join(f"{a * 1e3:.3f}/{b * 1e3:.3f} mm" for a, b in
                                              zip(runs[mode], replays[mode]))
                    + "; timing: " + "; ".join(timing[mode])
                    + "; with every sample answered 1 ms after it: "
                    + f"{pct(inprocess_rms('sine_1hz', mode, quick)):.3g} %")
          for mode in ("ours", "ilc")],
    ]   # tracker_latency_* rows: bench_trajectory (against a minimal relay, a trajectory running)


def runs_text(rms_values, holds) -> str:
    """'runs 0.151, 0.471 mm (watchdog holds 0, 1)': each run's RMS (m) and the tracker's safe holds
    (a sample gap of over watchdog_timeout) in it."""
    return ("runs " + ", ".join(f"{v * 1e3:.3f}" for v in rms_values) + " mm (watchdog holds "
            + ", ".join(map(str, holds)) + ")")


def answer_summary(answers, start: float, sample_period: float = 0.002) -> str:
    """Unanswered samples and late answers of a run's timing after ``start`` s, in words."""
    keep = answers.stamps >= start
    stamps, delays = answers.stamps[keep], answers.delays[keep]
    expected = int(round((stamps[-1] - stamps[0]) / sample_period)) + 1 if stamps.size else 0
    steps = np.diff(stamps)
    gaps = steps[steps > 2.5 * sample_period]
    return (f"{100.0 * (1.0 - stamps.size / max(expected, 1)):.1f} % of samples unanswered, "
            f"{gaps.size} gaps (longest {gaps.max() * 1e3 if gaps.size else 0.0:.0f} ms), "
            f"{100.0 * np.mean(delays > 0.005):.1f} % of answers > 5 ms")


def inprocess_rows(quick: bool) -> list[dict]:
    rows = []
    cases = list(CASES) if not quick else ["sine_1hz", "triangle_2s", "sine_1hz_model_0p8"]
    for case in cases:
        results = {}
        for mode in MODES:
            if mode == "thesis" and (CASES[case][1] != 1.0 or CASES[case][3]):
                continue   # the thesis model has no scale to mismatch
            results[mode] = inprocess_rms(case, mode, quick)
        ours = results["ours"]
        print(f"  in-process {case}: " + ", ".join(f"{m} {v * 1e3:.4f} mm" for m, v in results.items()), flush=True)
        for mode, value in results.items():
            peer = "ours (in-process)" if mode != "ours" else "pid (in-process)"
            peer_value = pct(ours) if mode != "ours" else pct(results["pid"])
            rows.append(row(f"tracking_inproc_{case}_{mode}_pct", pct(value), "% of p-p", peer, peer_value,
                            target=INPROC_TARGETS.get((case, mode)),
                            notes="in-process (pam_core.control.closed_loop on pam_core.sim.sim_core), 3 mV noise, "
                                  + (f"the {SERIAL_BAUD}-baud link modelled (closed_loop.link_timing: frame rate, "
                                     "24.9 ms latency, the tracker's default commands between frames)"
                                     if isinstance(CASES[case][2], str) else "1 ms setpoint latency")
                                  + (f"; plant {CASES[case][3]}, controller's model rig_default" if CASES[case][3] else "")
                                  + "; 2 cm peak-to-peak"))
        if case in FEEDBACK_COST_CASES:
            rows.append(row(f"tracking_inproc_{case}_feedback_cost_pct", pct(ours) - pct(results["ffonly"]),
                            "% of p-p", "ffonly (in-process)", pct(results["ffonly"]), target="<= 0.05",
                            notes="ours minus feedforward alone on a plant the model describes: what the "
                                  "feedback costs (target: issue 24, 0.01 mm, a seventh of the sensor's noise)"))
    return rows


def rig_rows(quick: bool) -> list[dict]:
    """Rig in the loop at the PIC's line rate: virtual_pic + driver + tracker, beside the in-process 56 Hz case."""
    durations = {"ours": (6.0, 3.0) if quick else (14.0, 6.0), "pid": (6.0, 3.0) if quick else (10.0, 5.0),
                 "cli": (6.0, 3.0) if quick else (14.0, 6.0)}
    # ours is the median of RIG_REPEATS runs: one run at 3.69 mm and the next, minutes later, at
    # 0.33 mm (2026-12-12 20:58), as the host's stalls came and went
    # "cli": `pam rig --port ... --baud 9600 --reference sine`, as the README's bring-up runs it
    order = ["ours", "cli"] * (1 if quick else RIG_REPEATS) + ["pid"]
    runs, inproc, lags, trips = {}, {}, {}, {}
    for mode in order:
        duration, settle = durations[mode]
        result = run_rig_cli(duration) if mode == "cli" else run_rig(MODES[mode], duration)
        if mode == "cli":
            runs.setdefault(mode, []).append(result.rms_error(settle))
            trips.setdefault(mode, []).append(result.watchdog_trips)
            print(f"  pam rig: {runs[mode][-1] * 1e3:.4f} mm RMS after {settle:g} s "
                  f"({result.samples} truth samples); watchdog holds {result.watchdog_trips}", flush=True)
            continue
        runs.setdefault(mode, []).append(result.rms_error(settle))
        trips.setdefault(mode, []).append(result.watchdog_trips)
        if mode not in inproc:
            inproc[mode] = inprocess_rms("sine_1hz_56hz", mode, quick)
        lags[mode] = np.concatenate([lags.get(mode, np.empty(0)), result.sample_lag])
        print(f"  rig {mode}: {runs[mode][-1] * 1e3:.4f} mm RMS after {settle:g} s ({result.samples} truth samples, "
              f"{result.setpoints} setpoints; sample stamp - truth stamp p50 "
              f"{np.percentile(result.sample_lag, 50) * 1e3:.2f} ms; setpoint latency p50/p99 "
              f"{np.percentile(result.latency, 50) * 1e3:.2f}/{np.percentile(result.latency, 99) * 1e3:.2f} ms); "
              f"in-process 56 Hz {inproc[mode] * 1e3:.4f} mm; watchdog holds {result.watchdog_trips}", flush=True)
    rms = {mode: float(np.median(values)) for mode, values in runs.items()}
    lag = np.concatenate(list(lags.values()))
    note = ("real nodes: pam run pam_sim virtual_pic (9600 baud, v2, sensor_noise 3 mV, seed 7) + pam run pam_driver "
            "driver (baud 9600) + pam run pam_controller tracker -p sensor_rate:=56.471 (baud / 170, as "
            "test_rig_in_the_loop), recorded by pam_bag recorder; 1 Hz sine 1-3 cm; RMS on virtual_pic's "
            "/sim/joint_states (one snapshot per frame) against the reference at its stamps from the tracker's "
            f"reference_start_ns, after {durations['ours'][1]:g} s (ours) / {durations['pid'][1]:g} s (pid) of "
            f"{durations['ours'][0]:g} / {durations['pid'][0]:g} s; peer: the in-process 56 Hz case of the same run")
    return [
        row("tracking_rig_56hz_ours_pct", pct(rms["ours"]), "% of p-p", "ours in-process 56 Hz (same run)",
            pct(inproc["ours"]), command=RIG_COMMAND,
            notes=f"median of {runs_text(runs['ours'], trips['ours'])}; " + note),
        row("tracking_rig_56hz_pid_pct", pct(rms["pid"]), "% of p-p", "pid in-process 56 Hz (same run)",
            pct(inproc["pid"]), command=RIG_COMMAND,
            notes=f"rig ours in the same run: {pct(rms['ours']):.3g} %; " + note),
        row("tracking_rig_cli_rms_pct", pct(rms["cli"]), "% of p-p", "ours in-process 56 Hz (same run)",
            pct(inproc["ours"]), command=RIG_COMMAND, target="<= 0.4",
            notes=f"median of {runs_text(runs['cli'], trips['cli'])}; pam rig --port PTY --baud 9600 "
                  "--reference sine against pam run pam_sim virtual_pic (9600 baud, v2, sensor_noise 3 mV, "
                  "seed 7): the tracker with rig.yaml's values and the rate and latency the baud implies, "
                  "commanding between frames at what driver/link says the line carries; RMS on "
                  "/sim/joint_states as the rows above; target: issue 24 (was within 2x the in-process case)"),
        row("tracking_rig_56hz_sample_stamp_lag_ms", float(np.percentile(lag, 50) * 1e3), "ms", "p99 ms",
            float(np.percentile(lag, 99) * 1e3), command=RIG_COMMAND,
            notes="driver's /joint_states stamp minus virtual_pic's ground-truth stamp of the latest snapshot at "
                  "or before it (the frame's Hall reading), both rig runs above: how much later than its sensor "
                  "reading the tracker takes a sample to be (p99 includes snapshots the 100 Hz truth publisher "
                  "missed, paired with the frame before); per run p50: "
                  + ", ".join(f"{mode} {np.percentile(v, 50) * 1e3:.2f} ms" for mode, v in lags.items())),
    ]


DRIVER_STATUS = "driver: serial link"
DROPPED_KEY = "commands_dropped"   # the driver's count of setpoints its bounded queue dropped
LINE_BAUDS = (9600, 115200)


def line_budget_rows(quick: bool) -> list[dict]:
    """The line's command budget: setpoints/s the tracker sends and the driver drops, per baud.

    virtual_pic + driver + tracker at each baud with the tracker's defaults on the link
    (``command_rate`` automatic from ``driver/link``); sent: the /muscle/pressure_setpoint
    messages recorded after the start-up, per second; dropped: the driver's ``commands_dropped``
    on /diagnostics over the same run, per second; beside: what the line carries (baud / 50).
    """
    rows = []
    duration = 6.0 if quick else 12.0
    for baud in LINE_BAUDS:
        recording = run_rig_recording({}, duration, baud=float(baud))
        settled = recording.start_ns + round(SETTLED * 1e9)
        stamps = sorted(stamp for stamp, _ in recording.setpoints if settled <= stamp < recording.end_ns)
        span = (stamps[-1] - stamps[0]) * 1e-9 if len(stamps) > 1 else float("nan")
        sent = (len(stamps) - 1) / span
        driver = recording.statuses.get(DRIVER_STATUS, {})
        tracker = recording.statuses.get("tracker: control", {})
        run_time = (recording.end_ns - recording.start_ns) * 1e-9
        dropped = float(driver[DROPPED_KEY]) / run_time if DROPPED_KEY in driver else float("nan")
        carried = baud / 50.0
        print(f"  line {baud} baud: {sent:.1f} setpoints/s sent ({tracker.get('commands_per_sample', '?')} per "
              f"frame), {dropped:.2f}/s dropped by the driver; the line carries {carried:.0f}/s", flush=True)
        notes = (f"virtual_pic + driver + tracker at {baud} baud, tracker defaults on the link (command_rate from "
                 f"driver/link: {tracker.get('command_rate', '?')}/s, {tracker.get('commands_per_sample', '?')} per "
                 f"frame); sent: /muscle/pressure_setpoint recorded after {SETTLED:g} s of {duration:g} s; "
                 f"dropped: the driver's {DROPPED_KEY} on /diagnostics over the run")
        rows += [row(f"tracking_line_{baud}_commands_sent_per_s", sent, "1/s", "line capacity baud/50", carried,
                     command=RIG_COMMAND, notes=notes),
                 row(f"tracking_line_{baud}_commands_dropped_per_s", dropped, "1/s", "sent per s", sent,
                     command=RIG_COMMAND, notes=notes)]
    return rows


PARTS = {"inprocess": inprocess_rows, "nodes": node_rows, "rig": rig_rows, "line": line_budget_rows}


def run(quick: bool) -> list[dict]:
    """All parts, or those named in BENCH_TRACKING_PARTS (comma-separated: inprocess, nodes, rig)."""
    selected = os.environ.get("BENCH_TRACKING_PARTS", ",".join(PARTS)).split(",")
    unknown = set(selected) - set(PARTS)
    if unknown:
        raise ValueError(f"BENCH_TRACKING_PARTS: unknown parts {sorted(unknown)}, known: {', '.join(PARTS)}")
    rows = []
    for name in selected:
        rows += PARTS[name](quick)
    return rows


if __name__ == "__main__":
    for r in run(quick="--quick" in sys.argv):
        print(r)
