"""SimCore: safety invariants, tap quantisation like the driver, sampling (no DDS, no real plant needed)."""

import math

import pytest

from pam_model.kinematics import ArmGeometry
from pam_model.sensor import HallSensor
from pam_model.valve import BAR, ValveChain
from pam_core.sim.sim_core import (SetpointRejected, SimCore, ValveCommand, command_for_setpoint, initial_command,
                              valve_with_limit)


class LagPlant:
    """Stand-in with the Plant interface: pressure lags the command, contraction follows pressure."""

    def __init__(self, initial_pressure=0.0):
        self.time = 0.0
        self.pressure = initial_pressure
        self.commands = []
        self.geometry = ArmGeometry()
        self.elbow_rate = 0.0
        self.contraction_rate = 0.0

    @property
    def contraction(self):
        return 0.04 * self.pressure / (6 * BAR)

    @property
    def elbow_angle(self):
        return float(self.geometry.angle_for_contraction(self.contraction / 2))

    def step(self, dt, pressure_command):
        self.commands.append(pressure_command)
        self.pressure += (pressure_command - self.pressure) * dt / 0.05
        self.time += dt


def make_core(initial_pressure=0.0, max_pressure=6 * BAR, noise=0.0):
    valve = valve_with_limit(ValveChain(), max_pressure)
    plant = LagPlant(initial_command(valve, initial_pressure).pressure)
    return SimCore(plant, valve, HallSensor(noise_std=noise, seed=1), ArmGeometry(), 1e-3, initial_pressure)


def test_setpoint_is_quantised_to_the_drivers_tap():
    valve = ValveChain()
    command = command_for_setpoint(valve, 2.0 * BAR)
    assert isinstance(command, ValveCommand)
    assert command.tap == valve.tap_for_pressure(2.0 * BAR)
    assert command.pressure == valve.pressure_for_tap(command.tap)
    assert command.current == valve.current_for_tap(command.tap)
    assert not command.saturated


def test_seven_bar_is_clamped_to_the_six_bar_tap():
    valve = ValveChain()
    command = command_for_setpoint(valve, 7.0 * BAR)
    assert command.saturated
    assert command.tap == valve.max_tap() == 218
    assert command.pressure <= 6.0 * BAR
    assert 4e-3 <= command.current <= 20e-3


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), -1.0, -2.0 * BAR, "x", None])
def test_invalid_setpoints_are_rejected_and_the_last_valid_one_kept(bad):
    core = make_core()
    core.submit_setpoint(3.0 * BAR)
    kept = core.command
    result = core.submit_setpoint(bad)
    assert isinstance(result, SetpointRejected)
    assert str(result)
    assert core.command is kept
    assert core.counters.setpoints_rejected == 1 and core.counters.setpoints_accepted == 1
    core.step()
    assert core.plant.commands[-1] == kept.pressure


def test_a_lower_max_pressure_bounds_every_command():
    core = make_core(max_pressure=3.0 * BAR)
    core.submit_setpoint(5.0 * BAR)
    assert core.command.saturated and core.command.pressure <= 3.0 * BAR
    assert core.counters.setpoints_clamped == 1
    for _ in range(500):
        core.step()
    assert max(core.plant.commands) <= 3.0 * BAR


@pytest.mark.parametrize("limit", [9.0 * BAR, -1.0, float("nan"), float("inf")])
def test_max_pressure_above_the_regulator_or_invalid_is_an_error(limit):
    with pytest.raises(ValueError, match="max_pressure"):
        valve_with_limit(ValveChain(), limit)


@pytest.mark.parametrize("initial", [-1.0, float("nan"), 6.5 * BAR])
def test_invalid_initial_pressure_is_an_error(initial):
    with pytest.raises(ValueError, match="initial_pressure"):
        make_core(initial_pressure=initial)


def test_initial_pressure_is_held_until_the_first_setpoint():
    core = make_core(initial_pressure=2.0 * BAR)
    assert core.command.pressure == pytest.approx(ValveChain().pressure_for_tap(ValveChain().tap_for_pressure(2 * BAR)))
    for _ in range(10):
        core.step()
    assert set(core.plant.commands) == {core.command.pressure}


def test_command_applied_at_records_the_step_that_took_a_new_setpoint():
    core = make_core()
    for _ in range(25):
        core.step()
    core.submit_setpoint(4.0 * BAR)
    core.step()
    assert core.command_applied_at == pytest.approx(0.025)
    assert core.plant.commands[-1] == core.command.pressure


def test_more_pressure_reads_as_more_contraction_through_the_quantised_sensor():
    core = make_core()
    core.submit_setpoint(4.0 * BAR)
    for _ in range(1000):
        core.step()
    sample = core.sample()
    assert sample.sim_time == pytest.approx(1.0)
    assert sample.millivolts == HallSensor().millivolts(sample.true_contraction)
    # quantised: within one ADC step (5000/1024 mV * 25 mm/V) of the truth
    assert abs(sample.contraction - sample.true_contraction) <= 5.0 / 1024 * 0.025 + 1e-12
    assert sample.contraction > 0.02
    assert sample.pressure == core.plant.pressure


def test_noisy_sensor_is_reproducible_with_a_seed():
    a, b = make_core(noise=0.01), make_core(noise=0.01)
    for core in (a, b):
        core.submit_setpoint(3.0 * BAR)
        for _ in range(300):
            core.step()
    readings_a = [a.sample().millivolts for _ in range(20)]
    readings_b = [b.sample().millivolts for _ in range(20)]
    assert readings_a == readings_b
    assert len(set(readings_a)) > 1  # the noise is there


def test_measured_rate_follows_the_motion_like_the_drivers():
    core = make_core()
    core.submit_setpoint(5.0 * BAR)
    rates = []
    for k in range(400):
        core.step()
        if k % 2:
            rates.append(core.sample().contraction_rate)
    assert max(rates) > 0.005          # contracting: positive rate (m/s)
    assert abs(rates[-1]) < max(rates)  # settling


# --- settings, live changes and the diagnostic ---------------------------------------------

class FakeClock:
    def __init__(self, t=50.0):
        self.t = t

    def __call__(self):
        return self.t


def test_sim_settings_keep_every_stream_at_most_the_physics_rate():
    from pam_core.settings import SettingError, build
    from pam_core.sim.settings import SimSettings

    assert build(SimSettings, {"physics_rate": 500, "sensor_rate": 500}).physics_rate == 500.0
    for values, name in (({"sensor_rate": 2000.0}, "sensor_rate"),
                         ({"state_rate": 1500.0}, "state_rate"),
                         ({"publish_clock": True, "clock_rate": 1e4}, "clock_rate")):
        with pytest.raises(SettingError, match=f"{name} .* Hz is above physics_rate 1000 Hz"):
            build(SimSettings, values)
    assert build(SimSettings, {"clock_rate": 1e4}).clock_rate == 1e4   # no /clock: unused


def test_a_sim_from_settings_checks_the_limits_against_the_set():
    from pam_core.settings import SettingError, build, load_params_file, rating_defaults
    from pam_core.sim.settings import SimSettings
    from pam_core.sim.sim_core import SimCore

    params = load_params_file("rig_default")
    assert rating_defaults(params) == {"max_pressure": params.valve.max_pressure}
    core = SimCore.from_settings(build(SimSettings, {"initial_pressure": 2.0 * BAR,
                                                     "max_pressure": 4.0 * BAR}), params)
    assert core.valve.max_pressure == 4.0 * BAR and core.physics_dt == 1e-3
    assert core.command.tap == params.valve.tap_for_pressure(2.0 * BAR)
    for values, words in (({"max_pressure": 7.0 * BAR}, "above the muscle's rating"),
                          ({"initial_pressure": 5.0 * BAR, "max_pressure": 4.0 * BAR},
                           "initial_pressure")):
        with pytest.raises(SettingError, match=words):
            SimCore.from_settings(build(SimSettings, values), params)
    with pytest.raises(SettingError, match="params_file 'no_such_set'"):
        load_params_file("no_such_set")


def test_a_live_change_acts_from_the_next_tick_all_at_once():
    from pam_model.params import load_params
    from pam_model.plant import Plant

    params = load_params()
    valve = valve_with_limit(params.valve, 6 * BAR)
    core = SimCore(Plant(params), valve, HallSensor(params.hall, seed=1), params.geometry, 1e-3)
    for _ in range(10):
        core.step()
    core.update(sensor_noise=0.01, payload=0.5, rate_filter_cutoff=20.0)
    core.update(sensor_noise=0.02)          # a second set before the tick: merged, newest wins
    assert core.sensor.noise_std == 0.0 and core.plant.payload == 0.0   # not yet: between ticks
    theta = core.plant.elbow_angle
    core.step()
    assert core.sensor.noise_std == 0.02 and core.plant.payload == 0.5
    assert core._converter.rate_filter.time_constant == pytest.approx(1 / (2 * math.pi * 20.0))
    assert abs(core.plant.elbow_angle - theta) < 1e-3    # the state carries on: no jump
    with pytest.raises(ValueError, match="not live in the simulator: physics_rate"):
        core.update(physics_rate=500.0)


def test_the_sim_diagnostic_levels_and_real_time_factor():
    from pam_core.sim.realtime import LoopStats
    from pam_core.sim.sim_core import ERROR, OK, WARN, SimDiagnostics

    clock = FakeClock()
    core = make_core()
    diagnostics = SimDiagnostics(core, 1000.0, 123, clock=clock)
    stats = LoopStats()
    for _ in range(1000):
        core.step()
    stats.ticks = 1000
    clock.t += 2.0
    level, message, values = diagnostics.status(stats, loop_start=clock.t - 2.0)
    assert (level, message) == (OK, "running")
    assert values["real_time_factor"] == pytest.approx(0.5)
    assert values["real_time_factor_total"] == pytest.approx(0.5)
    assert values["sim_epoch_ns"] == 123 and values["ticks"] == 1000
    assert math.isnan(diagnostics.status(stats, loop_start=None)[2]["real_time_factor_total"])
    stats.deadline_misses = 3
    assert diagnostics.status(stats, None)[:2] == (WARN, "3 deadline misses")
    core.submit_setpoint(float("nan"))
    level, message, values = diagnostics.status(stats, None)
    assert level == WARN and message.startswith("1 setpoints rejected; last: setpoint nan")
    assert diagnostics.status(stats, None, RuntimeError("x"))[:2] == \
        (ERROR, "physics thread stopped: RuntimeError('x')")
