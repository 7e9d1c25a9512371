"""
The full nonlinear plant, stepped in real time (pure-Python float math per step).

``Plant`` integrates ``dynamics.ArmModel`` (state ``[theta, omega, pressure]``) with
classical RK4 and a zero-order-held valve command, splitting a step into substeps
no longer than ``max_substep``. It starts at rest in static equilibrium at the
initial pressure.
"""
from __future__ import annotations

import math

import numpy as np

from pam_model import statics
from pam_model.dynamics import ArmModel

# s: RK4 is accurate and stable at 1 ms (fastest modes: ~95 rad/s free, ~220 rad/s on the
# braid stop)
MAX_SUBSTEP = 1.0e-3


def substeps(dt: float, max_substep: float) -> tuple[int, float]:
    """
    Split ``dt`` into the fewest equal RK4 substeps h <= max_substep.

    Returns ``(n, h)``; raises ValueError for a bad dt.
    """
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ValueError(f"dt must be a finite time > 0 s, got {dt!r}")
    n = int(math.ceil(dt / max_substep - 1e-9))
    return n, dt / n


class Plant:
    """
    Regulator + muscle + forearm, started at rest.

    Parameters
    ----------
    p : RigParams
        The rig's parameters.
    initial_pressure : float
        Muscle pressure (Pa) at which the arm starts at rest in equilibrium; the
        valve command starts equal to it. Clamped to [0, max_pressure].
    payload : float
        Point mass at the forearm tip, kg.
    max_substep : float
        Longest RK4 substep, s.

    """

    def __init__(self, p, initial_pressure: float = 0.0, payload: float = 0.0,
                 max_substep: float = MAX_SUBSTEP):
        if not (math.isfinite(max_substep) and max_substep > 0.0):
            raise ValueError(f"max_substep must be > 0 s, got {max_substep!r}")
        self.params = p
        self._max_substep = float(max_substep)   # read-only: the substeps of a dt are cached
        self._model = ArmModel(p, payload)
        pressure = self._model.clamp_command(initial_pressure)
        contraction = statics.equilibrium_contraction(p, pressure, payload)
        self._theta = float(p.geometry.angle_for_contraction(contraction))
        self._omega = 0.0
        self._pressure = pressure
        self._command = pressure
        self.time = 0.0
        # (dt, n, h) of the last step: the sim's dt never changes
        self._substeps_for = (None, 0, 0.0)

    # --- stepping ----------------------------------------------------------
    def step(self, dt: float, pressure_command: float) -> None:
        """
        Advance ``dt`` seconds holding ``pressure_command`` (Pa, clamped to the valve range).

        Raises ValueError for a NaN/infinite command or a non-positive dt; the state is
        unchanged then.
        """
        if dt != self._substeps_for[0]:
            self._substeps_for = (dt, *substeps(dt, self._max_substep))
        _, n, h = self._substeps_for
        command = self._model.clamp_command(pressure_command)
        theta, omega, pressure = self._theta, self._omega, self._pressure
        rk4 = self._model.float_rk4_step
        for _ in range(n):
            theta, omega, pressure = rk4(theta, omega, pressure, command, command, h)
        if not (math.isfinite(theta) and math.isfinite(omega) and math.isfinite(pressure)):
            raise FloatingPointError("plant state diverged; dt too long for the plant?")
        self._theta, self._omega, self._pressure = theta, omega, pressure
        self._command = command
        self.time += dt

    def set_payload(self, payload: float) -> None:
        """Change the tip payload (kg) from now on; the state is kept."""
        self._model = ArmModel(self.params, payload)

    # --- state ---------------------------------------------------------------
    @property
    def max_substep(self) -> float:
        """Longest RK4 substep, s."""
        return self._max_substep

    @property
    def payload(self) -> float:
        return self._model.payload

    @property
    def elbow_angle(self) -> float:
        """Elbow angle, rad."""
        return self._theta

    @property
    def elbow_rate(self) -> float:
        """Elbow angular rate, rad/s."""
        return self._omega

    @property
    def pressure(self) -> float:
        """Muscle pressure, Pa: the plant's, not the command."""
        return self._pressure

    @property
    def command(self) -> float:
        """Valve command last applied (clamped), Pa."""
        return self._command

    @property
    def contraction(self) -> float:
        """m, 0 = rest length, positive = shorter."""
        return self._model.kinematics(self._theta)[0]

    @property
    def contraction_rate(self) -> float:
        """Contraction rate, m/s (positive = shortening)."""
        return -self._model.kinematics(self._theta)[1] * self._omega

    @property
    def state(self) -> np.ndarray:
        """Copy of ``[theta, omega, pressure]``."""
        return np.array([self._theta, self._omega, self._pressure])

    def set_state(self, state) -> None:
        """Overwrite ``[theta, omega, pressure]`` (finite values, pressure in the valve range)."""
        theta, omega, pressure = (float(v) for v in state)
        if not all(math.isfinite(v) for v in (theta, omega, pressure)):
            raise ValueError(f"state must be finite, got {state!r}")
        if not 0.0 < theta < math.pi:
            raise ValueError(f"elbow angle {theta} rad is outside (0, pi)")
        self._theta, self._omega = theta, omega
        self._pressure = self._model.clamp_command(pressure)
