"""
Linearisation of the full nonlinear plant by numerical Jacobians.

States ``[theta, omega, pressure]`` (rad, rad/s, Pa) as in ``dynamics``; input the
valve pressure command u (Pa); output the contraction x (m). The Jacobians are
central differences of ``ArmModel.derivatives`` (the same equations the Plant
integrates), so they include the regulator lag, the fitted muscle map, Lilly's
passive terms (with the inflation/deflation blend's friction-like slope at rest),
the end stops and gravity.
"""
from __future__ import annotations

import control
import numpy as np

from pam_model import statics
from pam_model.dynamics import STATE_NAMES, ArmModel

# central-difference steps per state / input: ~sqrt(eps) relative to each variable's scale
_STEPS = np.array([1e-6, 1e-5, 1e-1])
_INPUT_STEP = 1e-1


def jacobians(p, state, u, payload: float = 0.0):
    """Return (A, B, C, D) of the plant at ``state`` and command ``u`` (numpy arrays)."""
    model = ArmModel(p, payload)
    state = np.asarray(state, dtype=float)
    if state.shape != (3,) or not np.all(np.isfinite(state)) or not np.isfinite(u):
        raise ValueError("state must be 3 finite numbers [theta, omega, pressure] and u finite, "
                         f"got {state!r}, {u!r}")
    if not 0.0 < state[0] < np.pi:
        raise ValueError(f"elbow angle {state[0]} rad is outside (0, pi)")
    A = np.empty((3, 3))
    for j, h in enumerate(_STEPS):
        step = np.zeros(3)
        step[j] = h
        A[:, j] = (model.derivative_vector(state + step, u)
                   - model.derivative_vector(state - step, u)) / (2 * h)
    B = ((model.derivative_vector(state, u + _INPUT_STEP)
          - model.derivative_vector(state, u - _INPUT_STEP))
         / (2 * _INPUT_STEP)).reshape(3, 1)
    theta = state[0]
    h = _STEPS[0]
    dx_dtheta = (model.kinematics(theta + h)[0] - model.kinematics(theta - h)[0]) / (2 * h)
    C = np.array([[dx_dtheta, 0.0, 0.0]])
    D = np.zeros((1, 1))
    return A, B, C, D


def linearise_at(p, state, u, payload: float = 0.0) -> control.StateSpace:
    """Linearise the plant at any state and command (need not be an equilibrium)."""
    A, B, C, D = jacobians(p, state, u, payload)
    return control.ss(A, B, C, D, states=list(STATE_NAMES), inputs=["pressure_command"],
                      outputs=["contraction"])


def equilibrium_state(p, contraction: float, payload: float = 0.0) -> tuple[np.ndarray, float]:
    """(state, command) of the rest pose at ``contraction``; raises ValueError if not reachable."""
    pressure = statics.equilibrium_pressure(p, contraction, payload)
    theta = float(p.geometry.angle_for_contraction(contraction))
    return np.array([theta, 0.0, pressure]), pressure


def linearise(p, contraction: float, payload: float = 0.0) -> control.StateSpace:
    """
    Linearise the plant at the static equilibrium for ``contraction`` (m), as a StateSpace.

    States ``[theta (rad), omega (rad/s), pressure (Pa)]``, input the valve pressure
    command (Pa), output the contraction (m); all deviations from the equilibrium.
    The DC gain is dx/du of the static map (m/Pa).
    """
    state, u = equilibrium_state(p, contraction, payload)
    return linearise_at(p, state, u, payload)
