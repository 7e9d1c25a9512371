"""pam_model.inverse, linearise, simulate: inversion round trips, Jacobians, batch runs."""
import control
import numpy as np
import pytest

from pam_model import inverse, statics
from pam_model.dynamics import ArmModel
from pam_model.linearise import jacobians, linearise, linearise_at
from pam_model.params import load_params, scaled
from pam_model.plant import Plant
from pam_model.sensor import HallSensor
from pam_model.simulate import simulate, simulate_batch

RIG = load_params()


def sine_reference(freq, t, lo=0.01, hi=0.03):
    w = 2 * np.pi * freq
    mid, amp = 0.5 * (lo + hi), 0.5 * (hi - lo)
    return mid - amp * np.cos(w * t), amp * w * np.sin(w * t), amp * w * w * np.cos(w * t)


# --- inverse -------------------------------------------------------------------
def test_pressure_for_motion_at_rest_is_the_equilibrium_pressure():
    for x in (0.005, 0.02, 0.03):
        assert inverse.pressure_for_motion(RIG, x, 0.0, 0.0) == pytest.approx(
            statics.equilibrium_pressure(RIG, x), rel=1e-6)
    xs = np.array([0.005, 0.02])
    out = inverse.pressure_for_motion(RIG, xs, np.zeros(2), np.zeros(2))
    assert out.shape == (2,) and isinstance(inverse.pressure_for_motion(RIG, 0.02, 0.0, 0.0), float)


def test_pressure_for_motion_branches_and_clipping():
    # accelerating the contraction needs more pressure; the inflation branch is softer (K_i < K_d)
    base = inverse.pressure_for_motion(RIG, 0.02, 0.0, 0.0)
    assert inverse.pressure_for_motion(RIG, 0.02, 0.0, 1.0) > base
    assert (inverse.pressure_for_motion(RIG, 0.02, 0.0, 0.0, inflating=True)
            < inverse.pressure_for_motion(RIG, 0.02, 0.0, 0.0, inflating=False))
    assert inverse.pressure_for_motion(RIG, 0.045, 0.0, 0.0) == RIG.valve.max_pressure
    with pytest.raises(ValueError):
        inverse.pressure_for_motion(RIG, np.nan, 0.0, 0.0)


def test_feedforward_alone_tracks_the_default_reference():
    """Inverse + lag inversion, open loop on the nonlinear plant: sub-mm error at 0.5-2 Hz."""
    dt = 1e-3
    t = np.arange(0.0, 3.0, dt)
    for freq, tolerance in ((0.5, 3e-4), (1.0, 3e-4), (2.0, 1.5e-3)):
        x, xd, xdd = sine_reference(freq, t)
        pressure = inverse.pressure_for_motion(RIG, x, xd, xdd)
        assert 0.3e5 < pressure.min() and pressure.max() < 5.7e5    # well inside the valve range
        command = inverse.command_for_pressure_trajectory(RIG, t, pressure)
        result = simulate(RIG, t, command, initial_pressure=pressure[0])
        error = result.contraction[1000:] - x[1000:]
        assert np.max(np.abs(error)) < tolerance, freq


def test_command_for_pressure_trajectory_inverts_the_lag_and_respects_limits():
    t = np.arange(0.0, 1.0, 1e-3)
    pressure = 3e5 + 1e5 * np.sin(2 * np.pi * t)
    u = inverse.command_for_pressure_trajectory(RIG, t, pressure)
    # the regulator driven by u reproduces the pressure (lag inverted)
    model = ArmModel(RIG)
    rate = np.array([model.pressure_rate(pk, uk) for pk, uk in zip(pressure, u)])
    np.testing.assert_allclose(rate[1:-1], np.gradient(pressure, t)[1:-1], rtol=1e-9)
    steep = inverse.command_for_pressure_trajectory(RIG, t, np.where(t > 0.5, 6e5, 0.0))
    assert steep.min() >= 0.0 and steep.max() <= RIG.valve.max_pressure
    with pytest.raises(ValueError):
        inverse.command_for_pressure_trajectory(RIG, t[::-1], pressure)
    with pytest.raises(ValueError):
        inverse.command_for_pressure_trajectory(RIG, t, pressure[:-1])


# --- linearise -------------------------------------------------------------------
def test_linearise_structure_and_stability():
    for x in (0.005, 0.02, 0.033):
        sys = linearise(RIG, x)
        assert isinstance(sys, control.StateSpace) and sys.A.shape == (3, 3)
        assert sys.A[0, 1] == pytest.approx(1.0)
        assert sys.A[2, 2] == pytest.approx(-1.0 / RIG.regulator.time_constant, rel=1e-6)
        assert sys.B[2, 0] == pytest.approx(1.0 / RIG.regulator.time_constant, rel=1e-6)
        assert sys.C[0, 0] == pytest.approx(-RIG.geometry.moment_arm(RIG.geometry.angle_for_contraction(x)), rel=1e-6)
        poles = np.linalg.eigvals(sys.A)
        assert np.all(poles.real < 0)                      # damped ...
        assert np.any(np.abs(poles.imag) > 0)              # ... but not overdamped
        # DC gain = slope of the static map dx/dP
        h = 50.0
        p0 = statics.equilibrium_pressure(RIG, x)
        slope = (statics.equilibrium_contraction(RIG, p0 + h) - statics.equilibrium_contraction(RIG, p0 - h)) / (2 * h)
        assert control.dcgain(sys) == pytest.approx(slope, rel=1e-4)


def test_jacobian_matches_analytic_muscle_pressure_sensitivity():
    from pam_model import muscle
    x = 0.02
    sys = linearise(RIG, x)
    theta = RIG.geometry.angle_for_contraction(x)
    p0 = statics.equilibrium_pressure(RIG, x)
    h = 1.0
    dfdp = (muscle.static_force(RIG.muscle, p0 + h, x) - muscle.static_force(RIG.muscle, p0 - h, x)) / (2 * h)
    expected = -dfdp * RIG.geometry.moment_arm(theta) / RIG.arm.inertia()
    # the blend adds dF/d(dP/dt) * d(dP/dt)/dP; the static part must dominate and be matched closely
    assert sys.A[1, 2] == pytest.approx(expected, rel=0.2)
    assert np.sign(sys.A[1, 2]) == -1      # more pressure -> theta accelerates down (flexion)


def test_linear_model_predicts_small_nonlinear_responses():
    x = 0.02
    sys = linearise(RIG, x)
    p0 = statics.equilibrium_pressure(RIG, x)
    t = np.arange(0.0, 0.6, 1e-3)
    du = 2.0e3 * np.sin(2 * np.pi * 2.0 * t)
    nonlinear = simulate(RIG, t, p0 + du, initial_pressure=p0, interpolation="linear").contraction - x
    linear = control.forced_response(sys, t, du).outputs
    assert np.max(np.abs(nonlinear - linear)) < 0.05 * np.max(np.abs(linear))


def test_linearise_errors():
    with pytest.raises(ValueError):
        linearise(RIG, 0.045)
    with pytest.raises(ValueError):
        linearise_at(RIG, [0.0, 0.0, 1e5], 1e5)
    with pytest.raises(ValueError):
        jacobians(RIG, [1.0, np.nan, 1e5], 1e5)


# --- simulate --------------------------------------------------------------------
def test_simulate_equals_plant_and_quantises_like_the_sensor():
    t = np.arange(0.0, 0.5, 1e-3)
    u = 3e5 + 1e5 * np.sin(2 * np.pi * t)
    result = simulate(RIG, t, u, noise_std=0.003, seed=5)
    plant = Plant(RIG, initial_pressure=u[0])
    xs = []
    for uk in u:
        xs.append(plant.contraction)
        plant.step(1e-3, uk)
    np.testing.assert_allclose(result.contraction, xs, atol=1e-12)
    sensor = HallSensor(RIG.hall, noise_std=0.003, seed=5)
    np.testing.assert_array_equal(result.measured_contraction, [sensor.measure(x) for x in result.contraction])
    c0, c1 = RIG.hall.coefficients
    count = 5000.0 / 1024 / 1000 * c1                    # one ADC count, m
    quiet = simulate(RIG, t, u)
    shortfall = quiet.contraction - quiet.measured_contraction
    # ADC floor then `ADC*5000>>10` floor: reads low by less than one count plus one millivolt
    assert np.all(shortfall >= -1e-12) and np.max(shortfall) < count + 1e-3 * c1
    millivolts = (quiet.measured_contraction - c0) / c1 * 1000.0
    np.testing.assert_allclose(millivolts, np.round(millivolts), atol=1e-6)   # integer mV on the wire
    for name in ("contraction_rate", "elbow_angle", "elbow_rate", "pressure", "command"):
        assert getattr(result, name).shape == t.shape


def test_simulate_long_steps_with_dense_output_stay_accurate():
    t = np.arange(0.0, 1.0, 1e-3)
    u = 3.45e5 - 0.8e5 * np.cos(2 * np.pi * t)
    fine = simulate(RIG, t, u, interpolation="linear")
    coarse = simulate(RIG, t, u, interpolation="linear", max_substep=3e-3)
    assert np.max(np.abs(fine.contraction - coarse.contraction)) < 1e-7


def test_simulate_batch_matches_single_runs():
    t = np.arange(0.0, 0.3, 1e-3)
    u = 2e5 + 2e5 * (t > 0.05)
    sets = [scaled(RIG, f) for f in (0.8, 1.0, 1.2)]
    batch = simulate_batch(sets, t, u, payloads=[0.0, 0.1, 0.2])
    for i, (q, m) in enumerate(zip(sets, (0.0, 0.1, 0.2))):
        single = simulate(q, t, u, payload=m)
        np.testing.assert_allclose(batch.contraction[i], single.contraction, atol=1e-12)
    with pytest.raises(ValueError, match="may differ only"):
        simulate_batch([RIG, load_params("thesis")], t, u)


def test_simulate_rejects_bad_input():
    t = np.arange(0.0, 0.1, 1e-3)
    with pytest.raises(ValueError):
        simulate(RIG, t, np.full(len(t) - 1, 1e5))
    with pytest.raises(ValueError):
        simulate(RIG, t, np.full(len(t), np.nan))
    with pytest.raises(ValueError):
        simulate(RIG, t[::-1], np.full(len(t), 1e5))
    with pytest.raises(ValueError):
        simulate(RIG, t, np.full(len(t), 1e5), interpolation="cubic")
    clamped = simulate(RIG, t, np.full(len(t), 9e5))
    assert clamped.command.max() == RIG.valve.max_pressure
