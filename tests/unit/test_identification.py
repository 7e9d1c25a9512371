"""pam_model.identification and pam_model.excitation, on runs simulated in-process (no DDS).

The recordings are made the way the rig makes them: the excitation plan's setpoints,
tap-quantised, delayed by a dead time, through ``pam_model.simulate`` with Hall noise
and the ADC; the fit starts from rig_default and is told nothing about the truth.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pam_model.excitation import MIN_DURATION, excitation_plan
from pam_model.identification import (
    Objective,
    ParameterSpace,
    Recording,
    RecordingError,
    cut_windows,
    prepare,
    adc_bias,
    fit,
    params_yaml,
    regulator_step,
    report_dict,
    report_table,
    simulate_recording,
    simulated_recording,
)
from pam_model.identification.uncertainty import combinations, window_covariance
from pam_model.params import load_params
from pam_model.sensor import ADC_BITS, ADC_FULL_SCALE_MV

NOISE = 0.003  # V, the sim's sensor_noise in the benchmarks
DEAD = 0.002  # s


def noise_floor(p) -> float:
    """Std of one measured sample: Hall noise and the ADC step (m)."""
    step = ADC_FULL_SCALE_MV / 1000.0 / (1 << ADC_BITS) * p.hall.coefficients[1]
    return math.sqrt((NOISE * p.hall.coefficients[1]) ** 2 + step**2 / 12.0)


def record(true, plan, base, dead=DEAD, noise=NOISE, seed=3, payload=0.0):
    """A recording of ``plan`` on a rig ``true``, read through ``base``'s calibration."""
    return simulated_recording(true, plan, base, dead, noise, seed, payload)


@pytest.fixture(scope="module")
def identified():
    base, true = load_params(), load_params("second_build")
    plan = excitation_plan(60.0)
    rec, run = record(true, plan, base)
    return base, true, rec, run, fit(rec, base)


def test_plan_stays_inside_the_valve_range_and_names_its_parts():
    for duration, p_max in ((150.0, 6e5), (40.0, 4e5), (MIN_DURATION, 6e5)):
        plan = excitation_plan(duration, p_max)
        assert plan.pressure.min() >= 0.0 and plan.pressure.max() <= p_max
        assert plan.pressure.max() > 0.95 * p_max  # the ramps reach the top
        assert abs(plan.duration - duration) < 0.1
        ends = [s.end for s in plan.segments]
        starts = [s.start for s in plan.segments]
        assert starts[0] == 0.0 and np.allclose(starts[1:], ends[:-1])
        assert {"hold_zero", "ramp_slow", "steps", "multisine_low", "validation"} <= {
            s.name for s in plan.segments
        }
        held = plan.held_out
        assert 0.0 < held[0] < held[1] < plan.duration
        assert plan.pressure[0] == 0.0 and plan.pressure[-1] == 0.0
    with pytest.raises(ValueError, match="at least"):
        excitation_plan(MIN_DURATION - 1.0)
    with pytest.raises(ValueError, match="max_pressure"):
        excitation_plan(60.0, -1.0)


def test_regulator_step_is_the_exact_solution():
    tau, slew = 0.05, 2.0e6
    pressure = np.array([0.0, 3.0e5, 5.0e5, 2.0e5])
    command = np.array([4.0e5, 3.2e5, 0.0, 2.0e5])
    duration = 0.13
    fine = pressure.copy()
    h = 1e-6
    for _ in range(int(round(duration / h))):  # explicit Euler at 1 us: the reference
        fine = fine + h * np.clip((command - fine) / tau, -slew, slew)
    exact = regulator_step(pressure, command, duration, tau, slew)
    assert np.max(np.abs(exact - fine)) < 2.0  # Pa


def test_windowed_prediction_equals_the_batch_simulator():
    """The lane-vectorised windows at the true parameters reproduce pam_model.simulate."""
    true = load_params("second_build")
    plan = excitation_plan(40.0)
    rec, run = record(true, plan, true, noise=0.0)
    truth = run.contraction[::2]
    rec = Recording(
        rec.command_t + DEAD, rec.command, rec.t, truth, held_out=rec.held_out
    ).checked()
    space = ParameterSpace(true)
    prepared = [prepare(rec, true)]
    windows = cut_windows(prepared, 2.0, 0.5, 5e-3)
    objective = Objective(space, prepared, windows, bias=0.0)
    objective.set_free(np.zeros(len(space.names), bool), np.zeros(len(space.names)))
    residual = objective.residuals(np.zeros(0))
    assert np.sqrt(np.mean(residual**2)) < 8e-6  # m, over steps, ramps and multisines
    assert np.max(np.abs(residual)) < 60e-6


def test_helper_process_integrates_the_same_residuals():
    """Half the windows in a forked helper: the residuals and Jacobian of one process."""
    true = load_params("second_build")
    rec, _ = record(true, excitation_plan(40.0), load_params())
    space = ParameterSpace(load_params())
    prepared = [prepare(rec.checked(), space.base)]
    windows = cut_windows(prepared, 2.0, 0.5, 5e-3)
    one = Objective(space, prepared, windows, bias=0.0, processes=1)
    two = Objective(space, prepared, windows, bias=0.0, processes=2)
    try:
        if two.helper is None:
            pytest.skip("no second core or no fork here: one process integrates all windows")
        free = np.ones(len(space.names), bool)
        free[space.index["free_contraction_2bar"]] = False
        q = np.random.default_rng(5).normal(0.0, 0.05, int(free.sum()))
        for objective in (one, two):
            objective.set_free(free, np.zeros(len(space.names)))
        assert np.array_equal(one.residuals(q), two.residuals(q))
        assert np.array_equal(one.jacobian(q), two.jacobian(q))
        process = two.helper._process
    finally:
        two.close()
    assert not process.is_alive()


@pytest.mark.slow
def test_fit_recovers_a_second_build_to_the_noise_floor(identified):
    base, true, rec, run, result = identified
    floor = noise_floor(true)
    assert result.held_out_rms < 1.12 * floor
    assert result.held_out_rms_default > 10 * floor
    assert result.training_rms < 1.05 * floor
    # the free-run simulation of the held-out part against the noise-free truth
    start, end = rec.held_out
    sim = simulate_recording(
        result.params, rec, start, end, result.dead_time, result.sensor_zero, base=base
    )
    truth = np.interp(sim.t, run.t, run.contraction)
    assert (
        np.sqrt(np.mean((sim.predicted - result.sensor_zero - adc_bias(base) - truth) ** 2))
        < 0.35 * floor
    )
    # one payload: the forearm's weight, inertia and damping move together with the muscle's
    # force scale, one combination named with the run that splits it; the rest is identified
    combination = next(c for c in result.combinations
                       if {"forearm_inertia", "gravity_moment", "joint_damping"} <= set(c.members))
    assert "--payload" in combination.split_by
    members = {name for c in result.combinations for name in c.members}
    for e in result.estimates:
        assert e.status == ("combination" if e.name in members else "identified"), e
        assert e.identifiable == (e.status == "identified")
    truth = true_values(true, base)
    for name, value in truth.items():  # each true value inside its reported range
        e = result.estimate(name)
        assert abs(e.value - value) <= e.ci, (name, e, value)
    for name, (value, half) in combination.ratios.items():  # and the ratios the run determines
        if name in truth and combination.anchor in truth:
            assert abs(value - truth[name] / truth[combination.anchor]) <= half, name
    # the static map: equilibrium contraction of the fitted set against the truth
    from pam_model.statics import equilibrium_contraction

    for bar in (1.0, 2.0, 3.0, 4.0, 5.0):
        assert (
            abs(
                equilibrium_contraction(result.params, bar * 1e5)
                - equilibrium_contraction(true, bar * 1e5)
            )
            < 0.1e-3
        )
    # the sensor zero goes into the Hall calibration: a driver with the fitted set reads true
    assert abs(result.params.hall.coefficients[0] - true.hall.coefficients[0]) < 2e-5


def true_values(true, base) -> dict:
    """The fitted quantities' true values for a recording of ``record``."""
    return {
        "time_constant": true.regulator.time_constant,
        "slew_rate": true.regulator.slew_rate,
        "dead_time": DEAD,
        "sensor_zero": base.hall.coefficients[0] - true.hall.coefficients[0],
        "forearm_inertia": true.arm.forearm_inertia,
        "joint_damping": true.arm.joint_damping,
        "gravity_moment": true.arm.gravity * true.arm.forearm_mass * true.arm.com_distance,
        "force_gain": true.muscle.force_gain,
        "hysteresis_gain": 2.0,
        "damping_gain": true.muscle.damping_gain,
    }


@pytest.mark.slow
def test_a_second_payload_splits_the_force_group():
    """Two runs with different known payloads: the force group's members each identified."""
    base, true = load_params(), load_params("second_build")
    plan = excitation_plan(60.0)
    recs = [record(true, plan, base, seed=3 + k, payload=m)[0] for k, m in enumerate((0.0, 0.5))]
    result = fit(recs, base)
    assert not any("--payload" in c.split_by for c in result.combinations), report_table(result)
    truth = true_values(true, base)
    for name in ("forearm_inertia", "gravity_moment", "joint_damping", "damping_gain"):
        assert result.estimate(name).identifiable, report_table(result)
    for name, value in truth.items():  # the sensor zero too: a constant ADC bias put it 1.1 out
        e = result.estimate(name)
        assert abs(e.value - value) <= e.ci, (name, e, value)
    assert "one payload only" not in report_table(result)


@pytest.mark.slow
def test_fitted_set_loads_as_a_params_file(identified, tmp_path):
    *_, result = identified
    path = tmp_path / "fitted.yaml"
    path.write_text(params_yaml(result.params, "report line 1\nreport line 2"))
    text = path.read_text()
    assert text.startswith("# report line 1\n# report line 2\n")
    assert load_params(str(path)) == result.params
    report = report_dict(result)
    assert set(report["parameters"]) == {e.name for e in result.estimates}
    assert report["held_out_rms_m"] == pytest.approx(result.held_out_rms)
    table = report_table(result)
    assert "held-out simulation error" in table and "forearm_inertia" in table


@pytest.mark.slow
def test_unexcited_quantities_are_reported_and_keep_the_default():
    """Slow ramps up to 3 bar: nothing above 3 bar, no step that slews the regulator."""
    base = load_params()
    true = load_params("second_build")
    rate = 100.0
    t = np.arange(0.0, 40.0, 1.0 / rate)
    u = 3.0e5 * (1.0 - np.abs(2.0 * ((t / 20.0) % 1.0) - 1.0))
    from pam_model.excitation import ExcitationPlan

    plan = ExcitationPlan(t=t, pressure=u, segments=(), max_pressure=6e5, rate=rate)
    rec, _ = record(true, plan, base)
    rec = Recording(
        rec.command_t, rec.command, rec.t, rec.contraction
    )  # no held-out part named: the last 20 %
    result = fit(rec, base)
    unidentified = {e.name: e for e in result.estimates if not e.identifiable}
    assert {
        "free_contraction_4bar",
        "free_contraction_6bar",
        "compliance_6bar",
        "slew_rate",
    } <= set(unidentified)
    assert "3-5 bar" in unidentified["free_contraction_4bar"].reason
    assert "excite" in unidentified["slew_rate"].reason
    assert (
        result.params.regulator.slew_rate == base.regulator.slew_rate
    )  # the default, not a guess
    assert unidentified["slew_rate"].value == base.regulator.slew_rate
    assert not math.isfinite(unidentified["slew_rate"].ci) or unidentified["slew_rate"].ci > 1e6
    # what the ramps do show is fitted: the low end of the map, and the run is reproduced
    assert abs(result.estimate("free_contraction_2bar").value - 0.92 * 7.854e-3) < 0.1e-3
    assert result.held_out_rms < 1.15 * noise_floor(true)
    assert "not identifiable: slew_rate" in report_table(result)


def test_bad_recordings_are_refused_with_the_reason():
    t = np.linspace(0.0, 30.0, 3000)
    good = dict(command_t=t[::10], command=np.full(300, 2e5), t=t, contraction=np.zeros(3000))
    fit_base = load_params()
    with pytest.raises(RecordingError, match="no pressure setpoints"):
        fit(Recording(**{**good, "command_t": np.empty(0), "command": np.empty(0)}), fit_base)
    with pytest.raises(RecordingError, match="contraction samples"):
        fit(Recording(**{**good, "t": t[:50], "contraction": np.zeros(50)}), fit_base)
    with pytest.raises(RecordingError, match="spans"):
        short = np.linspace(0.0, 5.0, 1000)
        fit(Recording(**{**good, "t": short, "contraction": np.zeros(1000)}), fit_base)
    with pytest.raises(RecordingError, match="payload"):
        fit(Recording(**good, payload=-1.0), fit_base)
    with pytest.raises(RecordingError, match="held-out"):
        fit(Recording(**good, held_out=(10.0, 10.0)), fit_base)


def test_window_intervals_hold_their_coverage_where_the_jacobian_alone_does_not():
    """Residuals sharing an error per window (a window's start): 95 % of intervals hold."""
    rng = np.random.default_rng(7)
    windows, per, p = 30, 40, 3
    window_of = np.repeat(np.arange(windows), per)
    beta = np.array([1.0, -0.5, 0.25])
    held = {"windows": 0, "jacobian": 0}
    trials = 300
    for _ in range(trials):
        x = rng.normal(size=(windows, p))[window_of] + 0.3 * rng.normal(size=(len(window_of), p))
        y = x @ beta + rng.normal(0.0, 1.0, windows)[window_of] + rng.normal(0.0, 0.5, len(x))
        fitted, *_ = np.linalg.lstsq(x, y, rcond=None)
        residual = x @ fitted - y
        sigma2 = float(residual @ residual) / (len(x) - p)
        cov = window_covariance(x, residual, window_of, sigma2)
        half = cov.quantile * np.sqrt(np.diag(cov.matrix))
        held["windows"] += int(abs(fitted[0] - beta[0]) <= half[0])
        own = 1.96 * math.sqrt(sigma2 * np.linalg.inv(x.T @ x)[0, 0])
        held["jacobian"] += int(abs(fitted[0] - beta[0]) <= own)
    assert 0.9 <= held["windows"] / trials <= 0.99, held
    assert held["jacobian"] / trials < 0.8, held  # what the fit reported before


def test_a_direction_the_data_cannot_split_is_one_combination():
    """Two columns nearly proportional (condition index >> 30): a combination and its ratio."""
    rng = np.random.default_rng(3)
    space = ParameterSpace(load_params())
    names = ["force_gain", "forearm_inertia", "time_constant"]
    idx = np.array([space.index[n] for n in names])
    n = 2000
    base_column = rng.normal(size=n)
    jac = np.stack([base_column, base_column * (1 + 1e-3 * rng.normal(size=n)),
                    rng.normal(size=n)], axis=1)
    residual = rng.normal(0.0, 1.0, n)
    window_of = np.arange(n) // 50
    theta = space.default.copy()
    cov = window_covariance(jac, residual, window_of, 1.0)
    found = combinations(jac, idx, space, theta, cov, payloads=1)
    assert [set(c.members) for c in found] == [{"force_gain", "forearm_inertia"}]
    assert found[0].anchor == "force_gain" and "--payload" in found[0].split_by
    value, half = found[0].ratios["forearm_inertia"]
    assert value == pytest.approx(theta[idx[1]] / theta[idx[0]]) and 0.0 < half < math.inf
    # the same columns, well apart: nothing to report
    jac[:, 1] = rng.normal(size=n)
    assert combinations(jac, idx, space, theta, window_covariance(jac, residual, window_of, 1.0),
                        payloads=1) == []


def test_helper_process_ends_when_the_fitting_process_is_killed(tmp_path):
    """A fit killed outright (SIGKILL) leaves no helper process waiting for work."""
    import os
    import subprocess
    import sys
    import time

    script = (
        "import os, signal, sys\n"
        "sys.path.insert(0, %r)\n"
        "from test_identification import *\n"
        "true = load_params('second_build')\n"
        "rec, _ = record(true, excitation_plan(40.0), load_params())\n"
        "space = ParameterSpace(load_params())\n"
        "prepared = [prepare(rec.checked(), space.base)]\n"
        "o = Objective(space, prepared, cut_windows(prepared, 2.0, 0.5, 5e-3), 0.0, processes=2)\n"
        "print(o.helper._process.pid if o.helper else -1, flush=True)\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    ) % os.path.dirname(__file__)
    out = tmp_path / "pid"
    with open(out, "w") as stdout:  # a file, not a pipe: an orphan would hold a pipe open
        subprocess.run([sys.executable, "-c", script], stdout=stdout, timeout=120)
    pid = int(out.read_text().split()[0])
    if pid < 0:
        pytest.skip("no second core or no fork here: no helper process")
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    os.kill(pid, 9)
    raise AssertionError(f"helper {pid} outlived its fitting process")


def test_reading_bias_is_the_adc_mean_where_a_run_dwells():
    """With noise the PIC's second floor leaves a bias that moves with the reading (~1 mm)."""
    from pam_model.identification.lanes import reading_bias
    from pam_model.sensor import HallSensor

    base = load_params()
    bias = reading_bias(base, noise_floor(base))
    constant = adc_bias(base)
    rng_seed, samples = 5, 200_000
    worst_constant = 0.0
    for x in np.linspace(-0.0015, 0.03, 23):  # rest with a payload up to most of the stroke
        sensor = HallSensor(base.hall, noise_std=NOISE, seed=rng_seed)
        mean = float(np.mean(sensor.measure_many(np.full(samples, x)) - x))
        # 200 000 readings of 80 um noise: the mean to 0.2 um
        assert abs(mean - float(bias(x))) < 1.0e-6, (x, mean, float(bias(x)))
        worst_constant = max(worst_constant, abs(mean - constant))
    assert worst_constant > 5.0e-6  # what the constant bias left to the sensor zero
    assert float(bias.slope(0.01)) == pytest.approx(0.0, abs=0.05)  # a small ripple only


def test_one_payload_puts_the_whole_force_group_in_its_combination():
    """The force scale split by the decomposition: a member with little share still joins it."""
    rng = np.random.default_rng(4)
    space = ParameterSpace(load_params())
    names = ["force_gain", "forearm_inertia", "gravity_moment", "damping_gain", "time_constant"]
    idx = np.array([space.index[n] for n in names])
    n = 4000
    common = rng.normal(size=n)
    jac = np.stack([common, common * (1 + 1e-3 * rng.normal(size=n)),
                    common * (1 + 1e-3 * rng.normal(size=n)),
                    0.2 * common + rng.normal(size=n), rng.normal(size=n)], axis=1)
    residual = rng.normal(0.0, 1.0, n)
    window_of = np.arange(n) // 50
    theta = space.default.copy()
    cov = window_covariance(jac, residual, window_of, 1.0)
    found = combinations(jac, idx, space, theta, cov, payloads=1)
    assert [set(c.members) for c in found] == [set(names) - {"time_constant"}]
    assert set(found[0].ratios) == {"forearm_inertia", "gravity_moment", "damping_gain"}
    # with two payloads the symmetry is broken: only what the data tie together is combined
    members = {name for c in combinations(jac, idx, space, theta, cov, payloads=2)
               for name in c.members}
    assert {"force_gain", "forearm_inertia"} <= members and "damping_gain" not in members
