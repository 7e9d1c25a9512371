"""pam_model.plant: rest start, clamping, signs, dissipation, regulator, fast path."""
import math

import numpy as np
import pytest

from pam_model import muscle, statics
from pam_model.dynamics import ArmModel
from pam_model.params import load_params
from pam_model.plant import Plant

RIG = load_params()


def run(plant, seconds, command, dt=1e-3):
    for _ in range(int(round(seconds / dt))):
        plant.step(dt, command)


def test_starts_at_rest_in_equilibrium_and_stays():
    plant = Plant(RIG, initial_pressure=3.0e5)
    x0 = statics.equilibrium_contraction(RIG, 3.0e5)
    assert plant.contraction == pytest.approx(x0, abs=1e-9)
    assert plant.elbow_angle == pytest.approx(RIG.geometry.angle_for_contraction(x0))
    run(plant, 0.5, 3.0e5)
    assert plant.contraction == pytest.approx(x0, abs=1e-7)
    assert abs(plant.contraction_rate) < 1e-6
    assert plant.time == pytest.approx(0.5)
    assert plant.state.shape == (3,) and plant.state[2] == pytest.approx(3.0e5)


def test_pressure_step_settles_at_the_static_equilibrium():
    plant = Plant(RIG, initial_pressure=2.0e5)
    run(plant, 1.5, 4.0e5)
    assert plant.pressure == pytest.approx(4.0e5, rel=1e-6)
    assert plant.contraction == pytest.approx(statics.equilibrium_contraction(RIG, 4.0e5), abs=2e-6)


def test_muscle_flexes_and_gravity_opens():
    plant = Plant(RIG, initial_pressure=3.0e5)
    theta0 = plant.elbow_angle
    run(plant, 0.2, 5.0e5)                     # more pressure: contracts, elbow angle falls
    assert plant.contraction_rate > 0 or plant.contraction > statics.equilibrium_contraction(RIG, 3e5)
    assert plant.elbow_angle < theta0
    plant = Plant(RIG, initial_pressure=3.0e5)
    plant.set_payload(0.5)                     # more weight: the elbow opens
    run(plant, 0.3, 3.0e5)
    assert plant.elbow_angle > theta0 and plant.payload == 0.5


def test_command_clamped_and_nan_rejected_without_state_change():
    plant = Plant(RIG, initial_pressure=1.0e5)
    plant.step(1e-3, 1.0e7)
    assert plant.command == RIG.valve.max_pressure
    plant.step(1e-3, -5.0)
    assert plant.command == 0.0
    before = plant.state
    for bad in (float("nan"), float("inf")):
        with pytest.raises(ValueError):
            plant.step(1e-3, bad)
    with pytest.raises(ValueError):
        plant.step(0.0, 1e5)
    np.testing.assert_array_equal(plant.state, before)
    run(plant, 2.0, 1.0e9)
    assert plant.pressure <= RIG.valve.max_pressure + 1e-6


def test_regulator_lag_and_slew():
    model = ArmModel(RIG)
    assert model.pressure_rate(0.0, 6.0e5) == pytest.approx(RIG.regulator.slew_rate)     # slew-limited
    assert model.pressure_rate(3.0e5, 3.1e5) == pytest.approx(1.0e4 / 0.05)              # lag
    plant = Plant(RIG, initial_pressure=0.0)
    plant.step(0.1, 6.0e5)
    assert plant.pressure == pytest.approx(0.1 * RIG.regulator.slew_rate, rel=1e-6)


def test_passive_system_dissipates():
    """Constant pressure, no command change: mechanical energy + muscle potential only falls."""
    plant = Plant(RIG, initial_pressure=3.0e5)
    plant.set_state([plant.elbow_angle - 0.15, 2.0, 3.0e5])   # kick it
    model = ArmModel(RIG)

    def energy(theta, omega):
        # kinetic + gravity + the static muscle force's potential (integrated numerically along theta)
        thetas = np.linspace(theta, 1.9, 400)
        x, r = model.kinematics(thetas, xm=muscle.ARRAY_MATH)
        work = np.trapezoid(model.gravity_moment * np.sin(thetas) - muscle.tension(RIG.muscle, 3.0e5, x, 0.0) * r,
                            thetas)
        return 0.5 * model.inertia * omega ** 2 + work

    energies = []
    for _ in range(400):
        plant.step(1e-3, 3.0e5)
        energies.append(energy(plant.elbow_angle, plant.elbow_rate))
    assert energies[-1] < energies[0]
    assert np.all(np.diff(energies) < 1e-6)


def test_fast_path_matches_reference_equations():
    model = ArmModel(RIG, payload=0.3)
    rng = np.random.default_rng(7)
    for _ in range(500):
        theta, omega = rng.uniform(0.8, 1.8), rng.uniform(-8, 8)
        pressure, command = rng.uniform(0, 6e5), rng.uniform(0, 6e5)
        fast = model.derivatives(theta, omega, pressure, command)
        ref = model.reference_derivatives(theta, omega, pressure, command)
        np.testing.assert_allclose(fast, ref, rtol=1e-9, atol=1e-9)


def test_substeps_and_long_steps_agree():
    a, b = Plant(RIG, initial_pressure=2e5), Plant(RIG, initial_pressure=2e5)
    for _ in range(50):
        a.step(1e-2, 4e5)            # 10 substeps each
    run(b, 0.5, 4e5)
    assert a.contraction == pytest.approx(b.contraction, abs=1e-7)
    assert math.isclose(a.time, b.time)


def test_bad_construction_arguments():
    with pytest.raises(ValueError):
        Plant(RIG, payload=-1.0)
    with pytest.raises(ValueError):
        Plant(RIG, initial_pressure=float("nan"))
    with pytest.raises(ValueError):
        Plant(RIG).set_state([0.0, 0.0, 0.0])


def test_inflation_deflation_asymmetry_reaches_the_plant():
    """Same state, pressure rising vs falling: Lilly's softer inflation stiffness lets the muscle pull harder."""
    model = ArmModel(RIG)
    theta = RIG.geometry.angle_for_contraction(0.02)
    p0 = statics.equilibrium_pressure(RIG, 0.02)
    _, alpha_up, rate_up = model.derivatives(theta, 0.0, p0, p0 + 1e5)
    _, alpha_down, rate_down = model.derivatives(theta, 0.0, p0, p0 - 1e5)
    _, alpha_hold, _ = model.derivatives(theta, 0.0, p0, p0)
    assert rate_up > 0 > rate_down and abs(alpha_hold) < 1e-6
    assert alpha_up < alpha_hold < alpha_down        # more tension (flexing) while inflating
