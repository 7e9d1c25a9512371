"""The contract's conversion chain (interfaces.md) and the sensor/geometry maths."""
import math

import numpy as np
import pytest

from pam_model import kinematics, sensor, tables, valve

BAR = 1e5


@pytest.mark.parametrize("pressure, tap", [(0.0, 0), (3 * BAR, 109), (6 * BAR, 218), (10 * BAR, 218),
                                           (-1.0, 0), (1e-3, 0), (5.99 * BAR, 218)])
def test_tap_for_pressure_contract_examples(pressure, tap):
    assert valve.tap_for_pressure(pressure) == tap


def test_three_bar_current_matches_contract():
    assert valve.current_for_tap(109) == pytest.approx(0.0099843, abs=1e-7)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_tap_for_pressure_rejects_non_finite(bad):
    with pytest.raises(ValueError):
        valve.tap_for_pressure(bad)


def test_top_tap_is_18_mA_and_7_bar():
    chain = valve.DEFAULT_VALVE
    assert chain.current_for_tap(255) == pytest.approx(18e-3)
    assert chain.pressure_for_tap(255) == pytest.approx(7 * BAR)


def test_max_tap_never_exceeds_max_pressure():
    chain = valve.DEFAULT_VALVE
    assert chain.pressure_for_tap(chain.max_tap()) <= chain.max_pressure
    assert chain.pressure_for_tap(chain.max_tap() + 1) > chain.max_pressure
    lower = valve.ValveChain(max_pressure=2 * BAR)
    assert lower.pressure_for_tap(lower.tap_for_pressure(5 * BAR)) <= 2 * BAR


def test_tap_round_trip_is_nearest():
    chain = valve.DEFAULT_VALVE
    for tap in range(chain.max_tap() + 1):
        assert chain.tap_for_pressure(chain.pressure_for_tap(tap)) == tap
    step = chain.pressure_for_tap(1)
    # inside the reachable range the chosen tap is the nearest one (above it, the clamp applies)
    for p in np.linspace(0, chain.pressure_for_tap(chain.max_tap()), 97):
        assert abs(chain.pressure_for_tap(chain.tap_for_pressure(p)) - p) <= step / 2 + 1e-6


@pytest.mark.parametrize("adc, mv", [(0, 0), (1, 4), (512, 2500), (1023, 4995)])
def test_pic_millivolts(adc, mv):
    assert sensor.millivolts_for_adc(adc) == mv
    assert sensor.MAX_MILLIVOLTS == 4995


def test_default_calibration_endpoints():
    cal = sensor.DEFAULT_HALL
    assert cal.contraction_for_volts(2.5) == pytest.approx(0.0)
    assert cal.contraction_for_volts(4.5) == pytest.approx(0.05)
    assert cal.volts_for_contraction(0.02) == pytest.approx(3.3)


def test_quadratic_calibration_inverse():
    cal = sensor.HallCalibration((-0.06, 0.02, 0.001))
    for x in (0.0, 0.01, 0.03):
        assert cal.contraction_for_volts(cal.volts_for_contraction(x)) == pytest.approx(x, abs=1e-12)


def test_sensor_quantisation_step_and_bias():
    hall = sensor.HallSensor()
    # one ADC count (5000/1024 mV) plus the 1 mV the PIC's integer millivolts drop, at 25 mm/V
    step = 0.025 * (5.0 / 1024 + 0.001)
    xs = np.linspace(0.001, 0.049, 301)
    errors = np.array([hall.measure(x) - x for x in xs])
    assert np.all(np.abs(errors) <= step + 1e-9)
    assert np.max(np.abs(errors)) > 0.025 * 5.0 / 1024 * 0.9  # the quantisation is really there
    assert np.all(errors <= 1e-9)  # the PIC truncates (floor, then >> 10): never reads high


def test_sensor_noise_is_seeded():
    a = sensor.HallSensor(noise_std=0.01, seed=3)
    b = sensor.HallSensor(noise_std=0.01, seed=3)
    assert [a.millivolts(0.02) for _ in range(20)] == [b.millivolts(0.02) for _ in range(20)]
    assert len({a.millivolts(0.02) for _ in range(50)}) > 1


def test_fit_calibration_recovers_polynomial_and_checks_count():
    mv = np.array([2500, 3000, 3500, 4000, 4500])
    mm = (-0.0625 + 0.025 * mv / 1000)
    coef, res = sensor.fit_calibration(mv, mm)
    assert coef == pytest.approx((-0.0625, 0.025))
    assert np.max(np.abs(res)) < 1e-12
    with pytest.raises(ValueError):
        sensor.fit_calibration([2500], [0.0])


def test_geometry_round_trip_and_flexion_sign():
    geo = kinematics.ArmGeometry(a=0.05, b=0.35, rest_length=0.38)
    x = np.linspace(0.0, 0.05, 11)
    theta = geo.angle_for_contraction(x)
    assert np.all(np.diff(theta) < 0)  # contracting flexes the elbow
    assert geo.contraction_for_angle(theta) == pytest.approx(x, abs=1e-12)
    # moment arm equals -dx/dtheta (finite difference)
    th = 1.2
    h = 1e-6
    dxdth = (geo.contraction_for_angle(th + h) - geo.contraction_for_angle(th - h)) / (2 * h)
    assert geo.moment_arm(th) == pytest.approx(-dxdth, rel=1e-6)
    assert geo.contraction_rate(th, geo.angle_rate(th, 0.01)) == pytest.approx(0.01)


def test_geometry_out_of_reach_is_an_error():
    with pytest.raises(ValueError, match="outside the reach"):
        kinematics.ArmGeometry().angle_for_contraction(0.05)  # thesis geometry: l_min = b - a = 0.36 m


def test_tables_load_with_units_in_headers():
    static = tables.static_tables()
    assert sorted(static) == list(tables.LOADS_KG)
    for load, cols in static.items():
        assert len(cols["pressure_bar"]) == 7
        assert cols["contraction_cm"][0] == 0.0
        assert np.all(np.diff(cols["contraction_cm"]) >= 0)
    assert len(tables.load_table("hall_sensor")["time_s"]) == 60
    assert tables.load_table("summary")["force_practical_N"][2] == pytest.approx(36.8898)
    with pytest.raises(KeyError, match="unknown table"):
        tables.load_table("nope")
