"""The driver's pure parts: setpoint limits, watchdog, shutdown ramp, rate filter, config, serial link."""
from __future__ import annotations

import math
import os
import tty

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pam_core.driver.config import DriverSettings, configure, rig_defaults, set_defaults
from pam_core.driver.safety import (SetpointRejected, Watchdog, safe_command, shutdown_ramp,
                               valve_command_for_setpoint)
from pam_model.valve import check_max_pressure
from pam_core.driver.sensing import RateFilter, SensorConverter
from pam_core.driver.serial_link import LinkLost, ReconnectBackoff, SerialLink
from pam_core.settings import SettingError, build, changed, spec_of, specs
from pam_model.kinematics import ArmGeometry
from pam_model.sensor import HallCalibration
from pam_model.valve import ValveChain

CHAIN = ValveChain()


# --- setpoints ---------------------------------------------------------------------

def test_contract_conversions():
    three_bar = valve_command_for_setpoint(3.0e5, CHAIN)
    assert three_bar.tap == 109 and not three_bar.saturated
    assert three_bar.current == pytest.approx(0.0099843, abs=1e-7)
    ten_bar = valve_command_for_setpoint(10.0e5, CHAIN)
    assert ten_bar.tap == 218 and ten_bar.saturated
    assert ten_bar.pressure <= 6.0e5
    assert valve_command_for_setpoint(0.0, CHAIN).tap == 0
    assert valve_command_for_setpoint(-0.0, CHAIN).tap == 0
    assert safe_command(CHAIN).tap == 0 and safe_command(CHAIN).current == pytest.approx(4.0e-3)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, -1.0, -1e-9])
def test_setpoints_that_are_not_pressures_are_rejected(bad):
    with pytest.raises(SetpointRejected):
        valve_command_for_setpoint(bad, CHAIN)


def test_no_setpoint_ever_commands_more_than_max_pressure():
    for limit in (1.0e5, 3.3e5, 6.0e5):
        chain = ValveChain(max_pressure=limit)
        for p in (0.0, limit * 0.99, limit, limit * 1.01, 1e12, 7.0e5):
            assert valve_command_for_setpoint(p, chain).pressure <= limit + 1e-6


def test_check_max_pressure():
    assert check_max_pressure(6.0e5, CHAIN) == 6.0e5
    assert check_max_pressure(4.0e5, CHAIN) == 4.0e5  # lowering the limit is allowed
    for bad in (-1.0, math.nan, math.inf, 6.01e5, 9.0e5, "6e5"):  # above the 6 bar rating is not
        with pytest.raises(ValueError):
            check_max_pressure(bad, CHAIN)


# --- watchdog --------------------------------------------------------------------

def test_watchdog_trips_once_per_silence_and_clears_on_a_frame():
    dog = Watchdog(0.2)
    assert not dog.check(100.0)  # not armed: no link yet
    dog.arm(10.0)
    assert not dog.samples_fresh(10.0)  # no frame yet: setpoints are held
    assert not dog.check(10.19)
    assert dog.check(10.21) and dog.tripped
    assert not dog.check(11.0)  # one trip per silence
    assert dog.frame(11.05) and not dog.tripped  # a frame clears it
    assert dog.samples_fresh(11.1)
    assert not dog.check(11.2)
    assert dog.check(11.26) and dog.trips == 2
    assert not dog.samples_fresh(11.26)


def test_watchdog_rejects_a_bad_timeout():
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError):
            Watchdog(bad)


def test_shutdown_ramp_walks_down_to_zero():
    ramp = shutdown_ramp(200, 0.3, 0.02)
    assert len(ramp) == 15 and ramp[-1] == 0
    assert ramp == sorted(ramp, reverse=True) and ramp[0] < 200
    assert shutdown_ramp(0, 0.3, 0.02) == [0]
    assert shutdown_ramp(120, 0.0, 0.02) == [0]


# --- sensing ---------------------------------------------------------------------

def test_rate_filter_follows_a_ramp_and_ignores_bursts():
    rate = RateFilter(cutoff_hz=5.0)
    for i in range(200):
        rate.update(i * 0.01, 0.001 * i)  # 0.1 m/s
    assert rate.rate == pytest.approx(0.1, rel=1e-3)
    assert rate.update(1.9905, 0.5) == pytest.approx(0.1, rel=1e-3)  # burst within 1 ms: no new information
    rate.update(5.0, 0.0)  # after a gap the filter restarts
    assert rate.rate == 0.0


def test_a_new_rate_cutoff_keeps_the_filtered_rate():
    slow, changed_filter = RateFilter(cutoff_hz=1.0), RateFilter(cutoff_hz=1.0)
    for i in range(50):
        slow.update(i * 0.01, 0.001 * i)
        changed_filter.update(i * 0.01, 0.001 * i)
    changed_filter.set_cutoff(20.0)
    assert changed_filter.rate == slow.rate   # no jump at the change
    slow.update(0.5, 0.05)
    changed_filter.update(0.5, 0.05)
    assert abs(changed_filter.rate - 0.1) < abs(slow.rate - 0.1)   # then it converges faster
    with pytest.raises(ValueError, match="cut-off"):
        changed_filter.set_cutoff(0.0)


def test_sensor_converter_uses_the_calibration_and_the_cosine_law():
    geometry = ArmGeometry(a=0.05, b=0.30, rest_length=0.312585)
    converter = SensorConverter(HallCalibration(), geometry, 5.0)
    sample = converter.convert(0.0, 3000)
    assert sample.contraction == pytest.approx(0.0125)
    assert sample.elbow_angle == pytest.approx(geometry.angle_for_contraction(0.0125))
    assert sample.in_reach
    converter.convert(0.02, 3010)
    sample = converter.convert(0.04, 3020)
    assert sample.contraction_rate > 0 and sample.elbow_rate < 0  # contracting flexes the elbow


def test_sensor_converter_clips_an_unreachable_angle_and_says_so():
    converter = SensorConverter(HallCalibration(), ArmGeometry(), 5.0)  # thesis geometry: +-4 cm reach
    sample = converter.convert(0.0, 4995)
    assert sample.contraction == pytest.approx(-0.0625 + 0.025 * 4.995)
    assert not sample.in_reach and math.isfinite(sample.elbow_angle) and math.isfinite(sample.elbow_rate)


# --- config ------------------------------------------------------------------------

def driver_config(**changes):
    """DriverSettings built and configured as the node does, defaults from the default set."""
    rig = rig_defaults()
    return configure(build(DriverSettings, changes, defaults=set_defaults(rig)), rig)


def test_default_config_matches_the_contract():
    config = driver_config()
    s = config.settings
    assert s.baud == 9600 and s.protocol == "v2" and s.watchdog_timeout == 0.2
    assert config.valve.max_pressure == 6.0e5 and config.valve.max_tap() == 218
    assert config.hall.coefficients == (-0.0625, 0.025)


def test_the_set_gives_the_defaults_that_depend_on_it():
    thesis = rig_defaults("thesis")
    defaults = set_defaults(thesis)
    assert defaults["max_pressure"] == thesis.valve.max_pressure
    assert defaults["calibration"] == tuple(thesis.hall.coefficients)
    assert defaults["valve.taps"] == thesis.valve.taps and isinstance(defaults["valve.taps"], int)
    assert {s.name for s in specs(DriverSettings)} >= set(defaults)
    # the declared defaults are the default set's: README and --help show them
    for name, value in set_defaults(rig_defaults()).items():
        spec = spec_of(DriverSettings, name)
        assert spec.default == value and spec.default_note, name


@pytest.mark.parametrize("change, message", [
    ({"port": ""}, "port"),
    ({"params_file": ""}, "params_file"),
    ({"baud": 0}, "baud"),
    ({"baud": 9600.5}, "baud must be an integer"),
    ({"protocol": "v3"}, "protocol"),
    ({"calibration": [0.1]}, "calibration"),
    ({"calibration": [0.1, 0.0]}, "does not depend"),
    ({"calibration": [0.1, math.nan]}, "finite"),
    ({"max_pressure": -1.0}, "max_pressure"),
    ({"max_pressure": 6.5e5}, "above the muscle's rating"),
    ({"watchdog_timeout": 0.0}, "watchdog_timeout"),
    ({"valve.taps": 1}, "valve.taps"),
    ({"valve.taps": 1024}, "valve.taps"),
    ({"valve.regulator_current_max": 0.001}, "regulator_current_max"),
    ({"shutdown_ramp_time": -0.1}, "shutdown_ramp_time"),
    ({"reconnect_backoff_max": 0.01}, "reconnect_backoff_max"),
    ({"rate_filter_cutoff": "fast"}, "rate_filter_cutoff"),
    ({"max_contraction_rate": 0.0}, "max_contraction_rate"),
    ({"jump_tolerance": 0.0}, "jump_tolerance"),
    ({"sensr_rate": 1.0}, "unknown parameter 'sensr_rate'"),
])
def test_bad_parameters_raise_a_setting_error_naming_them(change, message):
    with pytest.raises(SettingError, match=message):
        driver_config(**change)


def test_unknown_params_file_is_a_setting_error():
    with pytest.raises(SettingError, match="params_file"):
        rig_defaults("no_such_set")


def test_max_pressure_lowers_the_top_tap():
    config = driver_config(max_pressure=3.0e5)
    assert valve_command_for_setpoint(5.0e5, config.valve).tap == 109


def test_valve_parameters_change_the_chain_but_not_the_sets_rating():
    config = driver_config(**{"valve.taps": 128, "max_pressure": 5.0e5})
    assert config.valve.taps == 128 and config.valve.max_pressure == 5.0e5
    with pytest.raises(SettingError, match="rating 600000 Pa"):
        driver_config(**{"valve.regulator_pressure_max": 9.0e5, "max_pressure": 7.0e5})


def test_only_tuning_is_live():
    live = {s.name for s in specs(DriverSettings) if s.live}
    assert live == {"rate_filter_cutoff", "diagnostics_period"}
    settings = driver_config().settings
    assert changed(settings, {"diagnostics_period": 0.5}).diagnostics_period == 0.5
    for name, value in (("max_pressure", 1.0e5), ("watchdog_timeout", 1.0),
                        ("jump_tolerance", 1.0), ("port", "/dev/null"), ("baud", 115200)):
        with pytest.raises(SettingError, match="read-only"):
            changed(settings, {name: value})


# --- serial link on a pty --------------------------------------------------------------

@pytest.fixture
def pty():
    master, slave = os.openpty()
    tty.setraw(slave)
    yield master, os.ttyname(slave)
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


def test_serial_link_reads_writes_and_is_exclusive(pty):
    master, path = pty
    link = SerialLink(path, 9600)
    link.open()
    try:
        assert link.read_available(0.01) == b""
        os.write(master, b"A1234N000M000H789")
        assert link.read_available(1.0) == b"A1234N000M000H789"
        link.write(b"V\n")
        assert os.read(master, 100) == b"V\n"
        other = SerialLink(path, 9600)
        with pytest.raises(LinkLost, match="cannot open"):
            other.open()
    finally:
        link.close()


def test_serial_link_reports_loss_when_the_far_end_closes(pty):
    master, path = pty
    link = SerialLink(path, 9600)
    link.open()
    os.close(master)
    with pytest.raises(LinkLost):
        for _ in range(10):  # buffered bytes first, then the hang-up
            link.read_available(0.2)
    link.close()
    assert not link.is_open
    with pytest.raises(LinkLost, match="not open"):
        link.write(b"V\n")


def test_missing_port_is_link_lost(tmp_path):
    with pytest.raises(LinkLost, match="cannot open"):
        SerialLink(str(tmp_path / "ttyNone"), 9600).open()


def test_backoff_doubles_up_to_the_maximum_and_resets():
    backoff = ReconnectBackoff(0.05, 0.3)
    assert [backoff.next_delay() for _ in range(5)] == [0.05, 0.1, 0.2, 0.3, 0.3]
    backoff.reset()
    assert backoff.next_delay() == 0.05
    with pytest.raises(ValueError):
        ReconnectBackoff(0.0, 1.0)


# --- property: whatever arrives, nothing above max_pressure and nothing from a non-number ------


@settings(max_examples=500, deadline=None)
@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(0.0, 8.0e5))
def test_any_float_setpoint_is_rejected_or_within_the_limit(pressure, limit):
    chain = ValveChain(max_pressure=limit)
    try:
        command = valve_command_for_setpoint(pressure, chain)
    except SetpointRejected:
        assert not math.isfinite(pressure) or pressure < 0.0
        return
    assert 0 <= command.tap <= chain.max_tap() <= 255
    assert command.pressure <= limit + 1e-6
    assert command.current == chain.current_for_tap(command.tap)
