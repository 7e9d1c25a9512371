"""
Batch simulation of the full nonlinear model on a fixed time grid.

``simulate`` runs one experiment (valve command samples -> regulator -> muscle ->
forearm -> Hall sensor) with the same equations and RK4 integrator as ``Plant``,
in float math (no numpy per step). ``simulate_batch`` runs many parameter sets
and payloads at once, vectorised over the batch with numpy (robustness sweeps).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from pam_model import statics
from pam_model.dynamics import ArmModel, rk4_step, rk4_stepper
from pam_model.muscle import ARRAY_MATH
from pam_model.plant import MAX_SUBSTEP, substeps
from pam_model.sensor import HallSensor

INTERPOLATIONS = ("zoh", "linear")


@dataclass
class SimResult:
    """Arrays on the time grid (SI). ``command`` is the clamped valve command applied."""

    t: np.ndarray
    contraction: np.ndarray
    contraction_rate: np.ndarray
    elbow_angle: np.ndarray
    elbow_rate: np.ndarray
    pressure: np.ndarray
    measured_contraction: np.ndarray
    command: np.ndarray


def _check_grid(t, command):
    t = np.asarray(t, dtype=float)
    command = np.asarray(command, dtype=float)
    if t.ndim != 1 or len(t) < 2:
        raise ValueError("t must be a 1-D time grid with at least 2 points")
    if command.shape[-1:] != t.shape:
        raise ValueError(f"pressure_command must have one sample per time point ({len(t)}), "
                         f"got shape {command.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0.0):
        raise ValueError("t must be finite and strictly increasing")
    if not np.all(np.isfinite(command)):
        raise ValueError("pressure_command contains NaN or infinite values")
    return t, command


def measure(p, contraction, noise_std: float = 0.0, seed=None) -> np.ndarray:
    """
    Measure contractions as the rig does.

    Hall volts (+ seeded noise) -> 10-bit ADC -> mV -> m.
    """
    return HallSensor(p.hall, noise_std=noise_std, seed=seed).measure_many(contraction)


def simulate(p, t, pressure_command, initial_pressure=None, payload: float = 0.0,
             noise_std: float = 0.0, seed=None, interpolation: str = "zoh",
             max_substep: float = MAX_SUBSTEP) -> SimResult:
    """
    Simulate the rig on the grid ``t`` under valve command samples ``pressure_command`` (Pa).

    Parameters
    ----------
    p : RigParams
        The rig's parameters.
    t, pressure_command : array
        Time grid (s, strictly increasing) and the command at each point (clamped to
        the valve range).
    initial_pressure : float, optional
        The arm starts at rest in equilibrium at this pressure; default the first command.
    payload : float
        Tip payload, kg.
    noise_std, seed
        Hall sensor voltage noise (V) and its seed for ``measured_contraction``.
    interpolation : {"zoh", "linear"}
        Command between grid points: held (as a digital controller does, and as
        ``Plant.step`` does) or linear (as ``control.input_output_response`` does).
    max_substep : float
        Longest RK4 step, s. With the default (1 ms) the result equals stepping
        ``Plant``. With "linear" on a uniform grid, a max_substep of several grid
        spacings takes RK4 steps across them and fills the grid by cubic Hermite
        dense output (faster; accuracy stated by ``bench/bench_sim_batch.py``).

    """
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"interpolation must be one of {INTERPOLATIONS}, got {interpolation!r}")
    t, command = _check_grid(t, pressure_command)
    model = ArmModel(p, payload)
    command = model.clamp_command(command)
    start = command[0] if initial_pressure is None else model.clamp_command(initial_pressure)
    x0 = statics.equilibrium_contraction(p, start, payload)
    theta, omega, pressure = float(p.geometry.angle_for_contraction(x0)), 0.0, float(start)
    n = len(t)
    thetas, omegas, pressures = np.empty(n), np.empty(n), np.empty(n)
    thetas[0], omegas[0], pressures[0] = theta, omega, pressure
    linear = interpolation == "linear"
    spacing = np.diff(t)
    stride = int(max_substep / spacing[0] + 1e-9)
    if linear and stride >= 2 and np.allclose(spacing, spacing[0], rtol=1e-9, atol=0.0):
        _integrate_strided(model, t, command, stride, thetas, omegas, pressures)
    else:
        _integrate_per_interval(model, t, command, linear, max_substep, thetas, omegas, pressures)
    if not np.all(np.isfinite(thetas)):
        raise FloatingPointError("simulation diverged; grid or max_substep too coarse?")
    contraction, moment_arm = model.kinematics(thetas, ARRAY_MATH)
    return SimResult(t=t, contraction=contraction, contraction_rate=-moment_arm * omegas,
                     elbow_angle=thetas, elbow_rate=omegas, pressure=pressures,
                     measured_contraction=measure(p, contraction, noise_std, seed),
                     command=command)


def _integrate_per_interval(model, t, command, linear, max_substep, thetas, omegas, pressures):
    """RK4 with at least one step per grid interval (what Plant.step does for "zoh")."""
    theta, omega, pressure = thetas[0], omegas[0], pressures[0]
    commands = command.tolist()
    times = t.tolist()
    n = len(times)
    for k in range(n - 1):
        count, h = substeps(times[k + 1] - times[k], max_substep)
        u0, u1 = commands[k], (commands[k + 1] if linear else commands[k])
        for j in range(count):
            ua = u0 + (u1 - u0) * j / count
            ub = u0 + (u1 - u0) * (j + 1) / count
            theta, omega, pressure = rk4_step(model, theta, omega, pressure, ua, ub, h)
        thetas[k + 1], omegas[k + 1], pressures[k + 1] = theta, omega, pressure


def _integrate_strided(model, t, command, stride, thetas, omegas, pressures):
    """
    RK4 steps spanning ``stride`` grid intervals of a uniform grid, linear command.

    The grid points inside a step come from cubic Hermite interpolation of the
    state and its derivative at both ends (dense output; the end derivative is
    the next step's first stage, so it costs nothing extra), evaluated for all
    points at once after the integration.
    """
    f = model.derivatives
    n = len(t)
    dt = float(t[1] - t[0])
    starts = list(range(0, n - 1, stride))
    ends = [min(k + stride, n - 1) for k in starts]
    mids = np.interp([0.5 * (t[a] + t[b]) for a, b in zip(starts, ends)], t, command).tolist()
    u = command.tolist()
    state = (float(thetas[0]), float(omegas[0]), float(pressures[0]))
    k1 = f(state[0], state[1], state[2], u[0])
    knots, slopes = [state], [k1]
    for a, b, u_mid in zip(starts, ends, mids):
        theta, omega, pressure = state
        h = (b - a) * dt
        half = 0.5 * h
        k2 = f(theta + half * k1[0], omega + half * k1[1], pressure + half * k1[2], u_mid)
        k3 = f(theta + half * k2[0], omega + half * k2[1], pressure + half * k2[2], u_mid)
        k4 = f(theta + h * k3[0], omega + h * k3[1], pressure + h * k3[2], u[b])
        s = h / 6.0
        state = (theta + s * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
                 omega + s * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
                 pressure + s * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]))
        k1 = f(state[0], state[1], state[2], u[b])
        knots.append(state)
        slopes.append(k1)
    knots, slopes = np.array(knots), np.array(slopes)           # (n_steps + 1, 3)
    index = np.arange(n)
    step = np.minimum(index // stride, len(starts) - 1)   # the RK4 step each grid point is in
    start_index = np.array(starts)[step]
    span = (np.array(ends) - np.array(starts))[step]
    q = ((index - start_index) / span)[:, None]
    h = (span * dt)[:, None]
    y = ((1 + 2 * q) * (1 - q) ** 2 * knots[step] + q * (1 - q) ** 2 * h * slopes[step]
         + q * q * (3 - 2 * q) * knots[step + 1] + q * q * (q - 1) * h * slopes[step + 1])
    thetas[:], omegas[:], pressures[:] = y[:, 0], y[:, 1], y[:, 2]


# --- batch over parameter sets ------------------------------------------------

_VARYING_MUSCLE = ("force_gain", "damping_gain")


class _BatchModel(ArmModel):
    """ArmModel with arrays for scalar parameters, over a batch of sets sharing their shape."""

    def __init__(self, sets, payloads):
        first = sets[0]
        super().__init__(first, 0.0)
        reference = {f: v for f, v in _shape_fields(first).items()}
        for q in sets[1:]:
            if _shape_fields(q) != reference:
                raise ValueError("simulate_batch: the sets may differ only in masses, inertia, "
                                 "damping, force gain and regulator dynamics (geometry, valve, "
                                 "muscle map must be equal)")
        payloads = np.asarray(payloads, dtype=float)
        self.payload = payloads
        self.inertia = np.array([q.arm.inertia(m) for q, m in zip(sets, payloads)])
        self.gravity_moment = np.array([q.arm.gravity_moment(m) for q, m in zip(sets, payloads)])
        self.joint_damping = np.array([q.arm.joint_damping for q in sets])
        self.time_constant = np.array([q.regulator.time_constant for q in sets])
        self.slew_rate = np.array([q.regulator.slew_rate for q in sets])
        self.muscle = dataclasses.replace(first.muscle, **{
            name: np.array([getattr(q.muscle, name) for q in sets]) for name in _VARYING_MUSCLE})
        # the batch's equations, not the first set's
        self.float_rk4_step = rk4_stepper(self.derivatives)

    def derivatives(self, theta, omega, pressure, command, xm=ARRAY_MATH):
        return self.reference_derivatives(theta, omega, pressure, command, ARRAY_MATH)


def _shape_fields(q):
    muscle = dataclasses.asdict(q.muscle)
    for name in _VARYING_MUSCLE:
        muscle.pop(name)
    arm = dataclasses.asdict(q.arm)
    for name in ("forearm_mass", "forearm_inertia", "joint_damping"):
        arm.pop(name)
    return {"muscle": muscle,
            "arm_shape": (arm["forearm_length"], arm["com_distance"], arm["gravity"]),
            "geometry": q.geometry, "valve": q.valve}


def simulate_batch(sets, t, pressure_command, payloads=None, initial_pressure=None,
                   interpolation: str = "zoh", max_substep: float = MAX_SUBSTEP) -> SimResult:
    """
    Run ``simulate`` for a batch of parameter sets at once (``scaled(p, f)`` over f, say).

    ``pressure_command`` is (n_t,) shared or (n_sets, n_t); ``payloads`` (kg) a scalar or
    one per set. Arrays of the result are (n_sets, n_t); ``measured_contraction``
    is noise-free quantised.
    """
    sets = list(sets)
    if not sets:
        raise ValueError("simulate_batch needs at least one parameter set")
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"interpolation must be one of {INTERPOLATIONS}, got {interpolation!r}")
    t, command = _check_grid(t, pressure_command)
    n_sets, n = len(sets), len(t)
    payloads = np.broadcast_to(np.asarray(0.0 if payloads is None else payloads, dtype=float),
                               (n_sets,)).copy()
    if np.any(~np.isfinite(payloads)) or np.any(payloads < 0.0):
        raise ValueError("payloads must be finite masses >= 0 kg")
    model = _BatchModel(sets, payloads)
    command = model.clamp_command(np.broadcast_to(command, (n_sets, n)).astype(float))
    start = command[:, 0] if initial_pressure is None else np.clip(
        np.broadcast_to(np.asarray(initial_pressure, dtype=float), (n_sets,)), 0.0,
        model.max_pressure)
    theta = np.array([q.geometry.angle_for_contraction(statics.equilibrium_contraction(q, s, m))
                      for q, s, m in zip(sets, start, payloads)], dtype=float)
    p = sets[0]
    omega, pressure = np.zeros(n_sets), np.array(start, dtype=float)
    thetas, omegas, pressures = (np.empty((n_sets, n)) for _ in range(3))
    thetas[:, 0], omegas[:, 0], pressures[:, 0] = theta, omega, pressure
    linear = interpolation == "linear"
    step = rk4_stepper(model.derivatives)   # the batch's ARRAY_MATH equations, bound once
    for k in range(n - 1):
        count, h = substeps(float(t[k + 1] - t[k]), max_substep)
        u0 = command[:, k]
        u1 = command[:, k + 1] if linear else u0
        for j in range(count):
            ua = u0 + (u1 - u0) * (j / count)
            ub = u0 + (u1 - u0) * ((j + 1) / count)
            theta, omega, pressure = step(theta, omega, pressure, ua, ub, h)
        thetas[:, k + 1], omegas[:, k + 1], pressures[:, k + 1] = theta, omega, pressure
    contraction, moment_arm = model.kinematics(thetas, ARRAY_MATH)
    measured = measure(p, contraction)
    return SimResult(t=t, contraction=contraction, contraction_rate=-moment_arm * omegas,
                     elbow_angle=thetas, elbow_rate=omegas, pressure=pressures,
                     measured_contraction=measured, command=command)
