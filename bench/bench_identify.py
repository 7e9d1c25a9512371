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
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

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
    from pam_core.control.closed_loop import run_closed_loop
    from pam_core.control.feasibility import apply_policy, check_feasibility
    from pam_core.control.references import make_reference
    from pam_core.control.tracker import TrackerSettings, build_tracker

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


def run(quick: bool) -> list[dict]:
    import yaml

    from pam_model.params import load_params
    from pam_ros.isolation import claim_domain_id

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
    import yaml

    return float(
        yaml.safe_load((work / "run" / "experiment.yaml").read_text())["plan"]["duration"]
    )
