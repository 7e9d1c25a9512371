"""The simulator without ROS: setpoint guard, valve quantisation, plant stepping, sensor sampling.

``SimCore`` is what the ``sim`` node runs in its physics thread. It applies the
contract's safety invariants to every setpoint (NaN, inf and negative values
rejected, the last valid one kept; values above ``max_pressure`` clamped), maps
the setpoint to a digipot tap exactly as the driver does (``ValveChain``), and
feeds the tap's pressure to the plant. Setpoint checks and the measurement
path are the driver's own (``pam_core.driver.safety``, ``pam_core.driver.sensing``), so the
sim cannot disagree with the driver. The plant is anything with pam_model's
``Plant`` interface (``step(dt, pressure_command)``, ``time``, ``contraction``,
``contraction_rate``, ``elbow_angle``, ``elbow_rate``, ``pressure``).

Thread model: ``submit_setpoint`` runs in the ROS executor thread, ``step`` and
``sample`` in the physics thread. The command is handed over as one immutable
tuple (a single attribute store, atomic under the GIL), so no lock is needed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from pam_core.driver.safety import SetpointRejected, ValveCommand, check_max_pressure, valve_command_for_setpoint
from pam_core.driver.sensing import SensorConverter
from pam_model.kinematics import ArmGeometry
from pam_model.sensor import HallSensor
from pam_model.valve import ValveChain

DEFAULT_RATE_CUTOFF = 5.0  # Hz, the driver's default rate_filter_cutoff: the sim measures as the driver does


def valve_with_limit(valve: ValveChain, max_pressure: float) -> ValveChain:
    """The chain with the safety limit ``max_pressure`` (the driver's check); ValueError when unusable."""
    return replace(valve, max_pressure=check_max_pressure(max_pressure, valve))


def command_for_setpoint(valve: ValveChain, pressure) -> ValveCommand | SetpointRejected:
    """The driver's setpoint -> tap mapping; a rejected setpoint comes back as the SetpointRejected."""
    try:
        value = float(pressure)
    except (TypeError, ValueError):
        return SetpointRejected(f"setpoint {pressure!r} is not a number")
    try:
        return valve_command_for_setpoint(value, valve)
    except SetpointRejected as exc:
        return exc


def initial_command(valve: ValveChain, pressure: float) -> ValveCommand:
    """The command a simulation starts under: like a setpoint, but an invalid one is a ValueError."""
    first = command_for_setpoint(valve, pressure)
    if isinstance(first, SetpointRejected):
        raise ValueError(f"initial_pressure rejected: {first}")
    if first.saturated:
        raise ValueError(f"initial_pressure {pressure:.6g} Pa is above max_pressure {valve.max_pressure:.6g} Pa")
    return first


@dataclass(frozen=True)
class Sample:
    """One sensor sample: what the rig would measure, and the truth behind it."""

    sim_time: float            # s since the start of the simulation
    millivolts: int            # what the PIC would send
    contraction: float         # m, measured (quantised, noisy)
    contraction_rate: float    # m/s, filtered difference of measured samples (as the driver)
    elbow_angle: float         # rad, from the measured contraction (cosine law)
    elbow_rate: float          # rad/s
    true_contraction: float
    true_contraction_rate: float
    true_elbow_angle: float
    true_elbow_rate: float
    pressure: float            # Pa, true muscle pressure


@dataclass
class SimCounters:
    steps: int = 0
    setpoints_accepted: int = 0
    setpoints_rejected: int = 0
    setpoints_clamped: int = 0


class SimCore:
    """A plant driven through the valve chain and read through the Hall sensor.

    Parameters
    ----------
    plant : pam_model.plant.Plant-like
        Already at its initial state.
    valve : ValveChain
        With the safety limit in force (see ``valve_with_limit``).
    sensor : HallSensor
    geometry : ArmGeometry
    physics_dt : float
        Fixed integration step, s.
    initial_pressure : float
        Pa; quantised to a tap like any setpoint and held until the first one arrives.
    rate_cutoff : float
        Hz, cut-off of the measured-rate filter (``pam_core.driver.sensing.RateFilter``).
    """

    def __init__(self, plant, valve: ValveChain, sensor: HallSensor, geometry: ArmGeometry,
                 physics_dt: float, initial_pressure: float = 0.0, rate_cutoff: float = DEFAULT_RATE_CUTOFF):
        if not (physics_dt > 0.0 and math.isfinite(physics_dt)):
            raise ValueError(f"physics_dt must be positive, got {physics_dt!r}")
        first = initial_command(valve, initial_pressure)
        self.plant = plant
        self.valve = valve
        self.sensor = sensor
        self.geometry = geometry
        self.physics_dt = float(physics_dt)
        self.counters = SimCounters()
        self.command: ValveCommand = first
        self.last_rejection: SetpointRejected | None = None
        self.command_applied_at = 0.0   # sim s at which the current command took effect
        self._applied = first
        self._converter = SensorConverter(sensor.calibration, geometry, rate_cutoff)

    # --- executor thread ---------------------------------------------------
    def submit_setpoint(self, pressure: float) -> ValveCommand | SetpointRejected:
        """Validate and quantise a setpoint; a rejected one leaves the command unchanged."""
        result = command_for_setpoint(self.valve, pressure)
        if isinstance(result, SetpointRejected):
            self.counters.setpoints_rejected += 1
            self.last_rejection = result
            return result
        self.counters.setpoints_accepted += 1
        if result.saturated:
            self.counters.setpoints_clamped += 1
        self.command = result  # one store: the physics thread sees old or new, never half
        return result

    # --- physics thread ----------------------------------------------------
    def step(self) -> None:
        """Advance the plant by one physics step under the current valve command."""
        command = self.command
        if command is not self._applied:
            self._applied = command
            self.command_applied_at = self.plant.time
        self.plant.step(self.physics_dt, command.pressure)
        self.counters.steps += 1

    @property
    def sim_time(self) -> float:
        return self.plant.time

    def sample(self) -> Sample:
        """Measure the plant now, as the Hall sensor, the PIC's ADC and the driver would."""
        plant = self.plant
        t = plant.time
        millivolts = self.sensor.millivolts(plant.contraction)
        measured = self._converter.convert(t, millivolts)
        return Sample(sim_time=t, millivolts=millivolts, contraction=measured.contraction,
                      contraction_rate=measured.contraction_rate, elbow_angle=measured.elbow_angle,
                      elbow_rate=measured.elbow_rate,
                      true_contraction=float(plant.contraction),
                      true_contraction_rate=float(plant.contraction_rate),
                      true_elbow_angle=float(plant.elbow_angle), true_elbow_rate=float(plant.elbow_rate),
                      pressure=float(plant.pressure))
