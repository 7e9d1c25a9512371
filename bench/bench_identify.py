"""Identification: `pam identify run`, then `pam identify fit`, on a sim the project does not know.

The sim (a real ``pam run pam_sim sim`` process) runs ``params/second_build.yaml`` (free
contraction -8 %, compliance +15 %, force gain 0.9, doubled hysteresis, forearm +20 %
mass / +29 % inertia, joint damping, regulator lag and slew all changed) with 3 mV of
Hall noise. ``pam identify run`` excites it for the default duration, ``pam identify
fit`` fits a set starting from rig_default. Then the tracker, feedforward alone
(``pam_core.control.closed_loop`` in process on the same plant, the default 1 Hz sine
1-3 cm), is built on the fitted set, on the true set and on the default set.

Rows: ``identify_ffonly_rms_fitted_over_true`` (target <= 1.3),
``identify_ffonly_rms_default_over_fitted`` (target >= 5), ``identify_experiment_s``
(wall time of ``pam identify run``, target <= 180) and ``identify_fit_s`` (wall time of
``pam identify fit``, target <= 30).

Coverage (in process, no DDS: ``identification.simulated_recording``): the 95 % intervals
on ``COVERAGE_RIGS`` (second_build and two rigs changed from it, one of them in damping
and inertia) times ``COVERAGE_SEEDS``, one payload and two: ``identify_interval_coverage``
is the share of the (quantity, rig, seed, payloads) cases reported identified whose true
value lies inside the reported range (target 0.925 +- 0.075, i.e. 0.85 to 1.0),
``identify_ratio_coverage`` the same for the ratios a combination reports,
``identify_member_coverage`` for each member of a combination alone (no target: the
report says the run does not determine them).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from pam_core.control.closed_loop import run_closed_loop
from pam_core.control.feasibility import apply_policy, check_feasibility
from pam_core.control.references import make_reference
from pam_core.control.tracker import TrackerSettings, build_tracker
from pam_model.excitation import excitation_plan
from pam_model.identification import fit, simulated_recording
from pam_model.params import load_params
from pam_ros.isolation import claim_domain_id

sys.path.insert(0, str(Path(__file__).resolve().parent))

from processes import stop_group  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
PAM = REPO / ".venv" / "bin" / "pam"
TRUE_SET = REPO / "pam_ws" / "src" / "pam_model" / "pam_model" / "params" / "second_build.yaml"
COMMAND = "make bench BENCH_ARGS=identify"
SENSOR_NOISE = 0.003  # V
TRACK_SECONDS = 6.0  # s of the 1 Hz sine, RMS after the first 2 s


def row(name, value, unit, peer, peer_value, target, notes, ratio=None):
    return {
        "name": name,
        "value": value,
        "unit": unit,
        "peer": peer,
        "peer_value": peer_value,
        "ratio": ratio if ratio is not None else (value / peer_value if peer_value else None),
        "command": COMMAND,
        "target": target,
        "notes": notes,
    }


def ffonly_rms(plant, model) -> float:
    """Steady RMS error (m) of the feedforward-only tracker built on ``model``, on ``plant``."""
    settings = TrackerSettings(feedback="none", reference="sine")  # the 1 Hz sine of issue 14
    reference = make_reference(
        settings.reference, settings.period, settings.amplitude, settings.offset
    )
    reference = apply_policy(
        reference, check_feasibility(model, reference, settings.max_pressure), "clip"
    )
    tracker = build_tracker(settings, model, reference)
    run = run_closed_loop(plant, tracker, TRACK_SECONDS, sensor_noise=SENSOR_NOISE, delay_steps=1)
    return run.rms_error(2.0)


COVERAGE_RIGS = {
    "second_build": {},
    "damped": {"arm": {"joint_damping": 0.2, "forearm_inertia": 0.0125},
               "muscle": {"damping_gain": 0.9}},
    "stronger": {"muscle": {"force_gain": 1.08}, "arm": {"forearm_mass": 0.66},
                 "regulator": {"time_constant": 0.055}},
}
COVERAGE_SEEDS = (3, 11)
COVERAGE_DEAD = 0.002  # s
COVERAGE_PLAN = 60.0  # s, the excitation of each simulated run


def true_values(true, base) -> dict:
    """The fitted quantities' true values for a run simulated on ``true`` read through ``base``."""
    return {
        "time_constant": true.regulator.time_constant,
        "slew_rate": true.regulator.slew_rate,
        "dead_time": COVERAGE_DEAD,
        "sensor_zero": base.hall.coefficients[0] - true.hall.coefficients[0],
        "forearm_inertia": true.arm.forearm_inertia,
        "joint_damping": true.arm.joint_damping,
        "gravity_moment": true.arm.gravity * true.arm.forearm_mass * true.arm.com_distance,
        "force_gain": true.muscle.force_gain,
        "hysteresis_gain": 2.0,  # second_build doubles Lilly's difference; the others keep it
        "damping_gain": true.muscle.damping_gain,
    }


def coverage_rows(quick: bool) -> list[dict]:
    """How often the fit's 95 % intervals hold the truth, over simulated rigs and seeds."""
    base = load_params()
    plan = excitation_plan(COVERAGE_PLAN)
    counts = {"identified": [0, 0], "ratio": [0, 0], "combination": [0, 0]}  # [inside, cases]
    missed = []
    rigs = list(COVERAGE_RIGS.items())[: 2 if quick else None]
    seeds = COVERAGE_SEEDS[:1] if quick else COVERAGE_SEEDS
    started = time.monotonic()
    for rig, changes in rigs:
        true = load_params("second_build").with_changes(name=rig, **changes)
        truth = true_values(true, base)
        for seed in seeds:
            for payloads in ((0.0,), (0.0, 0.5)):
                recs = [simulated_recording(true, plan, base, COVERAGE_DEAD, SENSOR_NOISE,
                                            seed + k, payload=m)[0]
                        for k, m in enumerate(payloads)]
                result = fit(recs, base)
                for name, value in truth.items():
                    e = result.estimate(name)
                    if e.status not in counts:
                        continue
                    inside = abs(e.value - value) <= e.ci
                    counts[e.status][0] += inside
                    counts[e.status][1] += 1
                    if not inside:
                        missed.append(f"{rig}/{seed}/{len(payloads)}p {name} ({e.status}) "
                                      f"{(e.value - value) / e.ci:+.1f} half-widths")
                for c in result.combinations:
                    for name, (value, half) in c.ratios.items():
                        if name in truth and c.anchor in truth:
                            inside = abs(value - truth[name] / truth[c.anchor]) <= half
                            counts["ratio"][0] += inside
                            counts["ratio"][1] += 1
    seconds = time.monotonic() - started
    shown = {k: f"{a}/{n}" for k, (a, n) in counts.items()}
    context = (f"{len(rigs)} rigs x {len(seeds)} seeds x (1, 2 payloads), {COVERAGE_PLAN:g} s "
               f"plans, {SENSOR_NOISE * 1e3:g} mV, in process ({seconds:.0f} s); inside: "
               f"identified {shown['identified']}, ratios {shown['ratio']}, members of a "
               f"combination {shown['combination']}; outside: " + ("; ".join(missed) or "none"))
    print(f"  identify: interval coverage {shown}", flush=True)
    share = {k: a / n if n else float("nan") for k, (a, n) in counts.items()}
    return [
        row("identify_interval_coverage", share["identified"], "fraction", "nominal", 0.95,
            "0.925 +- 0.075", "quantities reported identified; " + context),
        row("identify_ratio_coverage", share["ratio"], "fraction", "nominal", 0.95,
            "0.925 +- 0.075", "the ratios a combination reports; " + context),
        row("identify_member_coverage", share["combination"], "fraction", "nominal", 0.95,
            None, "each member of a combination alone: no target, the report says the run "
                  "does not determine it ('only combined'); " + context),
    ]


def run(quick: bool) -> list[dict]:
    """Both halves: the DDS experiment and fit (``experiment_rows``), then the coverage."""
    return experiment_rows(quick) + coverage_rows(quick)


def experiment_rows(quick: bool) -> list[dict]:
    """``pam identify run`` then ``fit`` on the sim, and the trackers built on the sets."""
    return fitted_rows(quick, *experiment(quick))


def experiment(quick: bool) -> tuple:
    """Run ``pam identify run`` against a sim of the true set: (work directory, wall s)."""
    work = Path(tempfile.mkdtemp(prefix="pam-bench-identify-"))
    domain, lock = claim_domain_id()
    env = dict(
        os.environ,
        ROS_DOMAIN_ID=str(domain),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        PYTHONUNBUFFERED="1",
    )
    run_args = ["--duration", "40"] if quick else []
    sim_log = open(work / "sim.log", "wb")
    sim = subprocess.Popen(
        [
            str(PAM),
            "run",
            "pam_sim",
            "sim",
            "--ros-args",
            "-p",
            f"params_file:={TRUE_SET}",
            "-p",
            f"sensor_noise:={SENSOR_NOISE}",
            "-p",
            "seed:=11",
        ],
        stdout=sim_log,
        stderr=subprocess.STDOUT,
        env=env,
        start_new_session=True,
    )
    try:
        started = time.monotonic()
        done = subprocess.run(
            [str(PAM), "identify", "run", "-o", str(work / "run"), *run_args],
            capture_output=True,
            text=True,
            env=env,
            timeout=600,
        )
        experiment_s = time.monotonic() - started
        if done.returncode != 0:
            raise RuntimeError(f"pam identify run failed:\n{done.stdout}{done.stderr}")
    finally:
        stop_group(sim)
        sim_log.close()
        lock.close()
    return work, experiment_s


def fitted_rows(quick: bool, work: Path, experiment_s: float) -> list[dict]:
    """``pam identify fit`` on the recording in ``work``, the trackers on the sets (four rows)."""
    fitted_path = work / "fitted.yaml"
    started = time.monotonic()
    done = subprocess.run(
        [str(PAM), "identify", "fit", str(work / "run"), "-o", str(fitted_path)],
        capture_output=True,
        text=True,
        timeout=900,
    )
    fit_s = time.monotonic() - started
    if done.returncode != 0:
        raise RuntimeError(f"pam identify fit failed:\n{done.stdout}{done.stderr}")
    report = yaml.safe_load((work / "fitted.report.yaml").read_text())
    true, default = load_params(str(TRUE_SET)), load_params()
    fitted = load_params(str(fitted_path))
    rms = {
        name: ffonly_rms(true, model)
        for name, model in (("true", true), ("fitted", fitted), ("default", default))
    }
    unidentified = [n for n, e in report["parameters"].items() if not e["identifiable"]]
    context = (
        f"sim params/second_build.yaml, sensor_noise {SENSOR_NOISE * 1e3:g} mV; "
        f"`pam identify run` {'--duration 40' if quick else 'default duration'} "
        "then `pam identify fit` "
        f"from rig_default (held-out error {report['held_out_rms_m'] * 1e3:.4f} mm, default set "
        f"{report['held_out_rms_default_m'] * 1e3:.4f} mm, "
        f"noise floor {report['noise_floor_m'] * 1e3:.4f} mm; "
        f"not identifiable: {', '.join(unidentified) or 'none'}); "
        "feedforward-only tracker in process "
        f"(pam_core.control.closed_loop) on the true plant, 1 Hz sine 1-3 cm, RMS after 2 s of "
        f"{TRACK_SECONDS:g} s: fitted {rms['fitted'] * 1e3:.4f}, true {rms['true'] * 1e3:.4f}, "
        f"default {rms['default'] * 1e3:.4f} mm"
    )
    print(
        f"  identify: experiment {experiment_s:.1f} s, fit {fit_s:.1f} s; FF-only RMS fitted "
        f"{rms['fitted'] * 1e3:.4f} mm, true {rms['true'] * 1e3:.4f} mm, "
        f"default {rms['default'] * 1e3:.4f} mm",
        flush=True,
    )
    return [
        row(
            "identify_ffonly_rms_fitted_over_true",
            rms["fitted"] / rms["true"],
            "x",
            "true set rms mm",
            rms["true"] * 1e3,
            "<= 1.3",
            context,
            ratio=rms["fitted"] / rms["true"],
        ),
        row(
            "identify_ffonly_rms_default_over_fitted",
            rms["default"] / rms["fitted"],
            "x",
            "fitted set rms mm",
            rms["fitted"] * 1e3,
            ">= 5",
            context,
            ratio=rms["default"] / rms["fitted"],
        ),
        row(
            "identify_experiment_s",
            experiment_s,
            "s",
            "schedule duration s",
            report_duration(work),
            "<= 180",
            "wall time of `pam identify run` (start-up, discovery, recorder, schedule, stop); "
            + context,
        ),
        row(
            "identify_fit_s",
            fit_s,
            "s",
            "fit alone s (its report)",
            report["seconds"],
            "<= 30",
            f"wall time of `pam identify fit` (reading {report['read_seconds']:.1f} s, "
            "fit, held-out "
            "simulation, writing); " + context,
        ),
    ]


def report_duration(work: Path) -> float:
    return float(
        yaml.safe_load((work / "run" / "experiment.yaml").read_text())["plan"]["duration"]
    )
