"""`pam identify run` against the real `pam run pam_sim sim`, then `pam identify fit` on it.

The sim runs params/second_build.yaml (several parameters changed at once) with Hall
noise; the fit is told nothing about it and starts from rig_default.
"""

from __future__ import annotations

import math
import signal
import subprocess
import time
from pathlib import Path

import psutil
import pytest
import yaml

from conftest import PAM, REPO

pytestmark = pytest.mark.integration

SECOND_BUILD = REPO / "pam_ws" / "src" / "pam_model" / "pam_model" / "params" / "second_build.yaml"
NOISE = 0.003  # V


def start_sim(ros_process):
    sim = ros_process(
        "pam_sim",
        "sim",
        "--ros-args",
        "-p",
        f"params_file:={SECOND_BUILD}",
        "-p",
        f"sensor_noise:={NOISE}",
        "-p",
        "seed:=7",
    )
    assert sim.wait_for_output("sim: physics", timeout=30), sim.output()
    return sim


def start_identify(ros_process, out: Path, *extra):
    return ros_process(argv=[PAM, "identify", "run", "-o", out, *extra], name="identify")


def wait_for_exit(proc, timeout: float) -> int:
    try:
        return proc.popen.wait(timeout)
    except subprocess.TimeoutExpired:
        pytest.fail(f"still running after {timeout} s:\n{proc.output()}")


def recorded(run_dir: Path):
    """(recording, experiment.yaml); a truncated file is refused, so the end is checked."""
    from pam_bringup.identify import load_recording

    rec, _ = load_recording(run_dir)
    return rec, yaml.safe_load((run_dir / "experiment.yaml").read_text())


def noise_floor() -> float:
    from pam_model.params import load_params
    from pam_model.sensor import ADC_BITS, ADC_FULL_SCALE_MV

    slope = load_params(str(SECOND_BUILD)).hall.coefficients[1]
    step = ADC_FULL_SCALE_MV / 1000.0 / (1 << ADC_BITS) * slope
    return math.sqrt((NOISE * slope) ** 2 + step**2 / 12.0)


@pytest.mark.slow
def test_run_then_fit_identifies_the_sim(tmp_path, ros_process):
    sim = start_sim(ros_process)
    run_dir = tmp_path / "run"
    # --watchdog 1.0: on this shared 2-core host the sim's stream has stalled past 0.2 s now
    # and then; this test is about the fit (the watchdog's own test below keeps the default)
    identify = start_identify(ros_process, run_dir, "--duration", "40", "--watchdog", "1.0")
    assert wait_for_exit(identify, 180) == 0, identify.output()
    output = identify.output()
    assert "recording:" in output and "(completed)" in output and "pam identify fit" in output
    rec, experiment = recorded(run_dir)
    assert experiment["completed"] is True and experiment["plan"]["duration"] == pytest.approx(
        40.0, abs=0.1
    )
    assert rec.command.max() <= 6.0e5 and rec.command.min() >= 0.0 and rec.command[-1] == 0.0
    assert len(rec.t) > 0.5 * 500 * 40  # most of the sim's 500 Hz samples
    assert (run_dir / "run" / "metadata.yaml").is_file()  # a bag directory
    assert "recording to" in (run_dir / "recorder.log").read_text()
    sim.stop()  # the fit reads the recording: the host's cores are the fit's

    fitted = tmp_path / "fitted.yaml"
    done = subprocess.run(
        [
            str(PAM),
            "identify",
            "fit",
            str(run_dir),
            "-o",
            str(fitted),
            "--plot",
            str(tmp_path / "plots"),
        ],
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "held-out simulation error" in done.stdout and "identifiable" in done.stdout
    report = yaml.safe_load(fitted.with_name("fitted.report.yaml").read_text())
    floor = noise_floor()
    assert report["noise_floor_m"] == pytest.approx(floor, rel=0.3)
    # the held-out part simulated with the fitted set is as close to the measurement as with
    # the sim's own parameters (both are at the noise floor on a quiet host; a starved host
    # delays setpoints in the sim by ~10 ms now and then, which no parameter set can follow)
    from pam_bringup.identify import load_recording
    from pam_model.identification import simulate_recording
    from pam_model.params import load_params

    params = load_params(str(fitted))
    true = load_params(str(SECOND_BUILD))
    rec, _ = load_recording(run_dir)
    start, end = rec.held_out
    with_true = simulate_recording(
        true, rec, start, end, report["dead_time_s"], 0.0, base=load_params()
    )
    true_rms = with_true.rms  # over the samples the fit's held-out error counts too
    assert report["held_out_rms_m"] < 1.15 * true_rms + 5e-6, (
        report["held_out_rms_m"],
        true_rms,
        done.stdout,
    )
    assert true_rms < 3 * floor
    assert report["held_out_rms_default_m"] > 5 * report["held_out_rms_m"]
    # with one payload every torque's scale is one direction (the report says so): what the
    # run does tell is the forearm's inertia against its weight, and the inertia itself once
    # the muscle's force scale is identified too
    identified = {k for k, v in report["parameters"].items() if v["identifiable"]}
    if {"forearm_inertia", "gravity_moment"} <= identified:
        true_moment = true.arm.gravity * true.arm.forearm_mass * true.arm.com_distance
        fitted_moment = report["parameters"]["gravity_moment"]["value"]
        ratio = params.arm.forearm_inertia / fitted_moment
        assert abs(ratio / (true.arm.forearm_inertia / true_moment) - 1.0) < 0.1, ratio
    if {"forearm_inertia", "force_gain"} <= identified:
        assert (
            abs(params.arm.forearm_inertia - true.arm.forearm_inertia)
            < 0.15 * true.arm.forearm_inertia
        )
    assert abs(params.regulator.time_constant - true.regulator.time_constant) < 0.01
    for name in ("static_map.png", "step.png", "held_out.png"):
        assert (tmp_path / "plots" / name).stat().st_size > 10_000
    sim2 = ros_process(
        "pam_sim", "sim", "--ros-args", "-p", f"params_file:={fitted}", "-r", "__ns:=/check"
    )
    assert sim2.wait_for_output("sim: physics", timeout=30), sim2.output()


def test_run_refuses_while_the_tracker_commands(tmp_path, ros_process):
    start_sim(ros_process)
    tracker = ros_process("pam_controller", "tracker")
    assert tracker.wait_for_output("samples arriving", timeout=60), tracker.output()
    identify = start_identify(ros_process, tmp_path / "run", "--duration", "30")
    assert wait_for_exit(identify, 60) == 1, identify.output()
    output = identify.output()
    assert "another node publishes /muscle/pressure_setpoint" in output and "/tracker" in output
    assert not (tmp_path / "run" / "run").exists()  # nothing recorded, nothing published


def test_watchdog_sends_zero_and_finishes_the_recording(tmp_path, ros_process):
    sim = start_sim(ros_process)
    run_dir = tmp_path / "run"
    identify = start_identify(ros_process, run_dir, "--duration", "60")
    # the schedule is past its first hold: setpoints have gone out and been recorded
    assert identify.wait_for_output("ramp_slow", timeout=60), identify.output()
    # the sim node freezes (pam run keeps it in a process group of its own): no more joint_states
    nodes = psutil.Process(sim.pid).children(recursive=True)
    assert nodes
    for proc in nodes:
        proc.send_signal(signal.SIGSTOP)
    try:
        code = wait_for_exit(identify, 60)
    finally:
        for proc in nodes:
            proc.send_signal(signal.SIGCONT)
    assert code == 1, identify.output()
    assert "watchdog: no /joint_states" in identify.output()
    rec, experiment = recorded(run_dir)
    assert experiment["completed"] is False and experiment["ended"].startswith("aborted: watchdog")
    assert rec.command[-1] == 0.0 and rec.command_t[-1] < 40.0


def test_ctrl_c_sends_zero_and_finishes_the_recording(tmp_path, ros_process):
    start_sim(ros_process)
    run_dir = tmp_path / "run"
    identify = start_identify(ros_process, run_dir, "--duration", "60", "--watchdog", "1.0")
    assert identify.wait_for_output("ramp_slow", timeout=60), identify.output()
    time.sleep(0.5)  # a little of the ramp (the schedule keeps its own deadlines), then Ctrl-C
    identify.signal(signal.SIGINT)
    assert wait_for_exit(identify, 60) == 130, identify.output()
    rec, experiment = recorded(run_dir)
    assert experiment["ended"] == "interrupted by SIGINT"
    assert rec.command[-1] == 0.0 and rec.command.max() > 0.0
