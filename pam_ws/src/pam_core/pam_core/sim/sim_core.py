"""
The simulator without ROS: setpoint guard, valve quantisation, plant stepping, sensor sampling.

``SimCore`` is what the ``sim`` node runs in its physics thread. It applies the
contract's safety invariants to every setpoint (NaN, inf and negative values
rejected, the last valid one kept; values above ``max_pressure`` clamped), maps
the setpoint to a digipot tap exactly as the driver does (``ValveChain``), and
feeds the tap's pressure to the plant. Setpoint checks and the measurement
path are the driver's own (``pam_core.driver.safety``, ``pam_core.driver.sensing``), so the
sim cannot disagree with the driver. The plant is anything with pam_model's
``Plant`` interface (``step(dt, pressure_command)``, ``time``, ``contraction``,
``contraction_rate``, ``elbow_angle``, ``elbow_rate``, ``pressure``).

Thread model: ``submit_setpoint`` runs in the setpoint thread, ``step`` and
``sample`` in the physics thread. The command is handed over as one immutable
tuple (a single attribute store, atomic under the GIL), so no lock is needed.
A live settings change (``update``, executor thread) is taken by ``step`` at the
start of the next tick, all of it at once.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, replace

from pam_core.driver.config import DriverSettings
from pam_core.driver.safety import SetpointRejected, ValveCommand, valve_command_for_setpoint
from pam_core.driver.sensing import SensorConverter
from pam_core.settings import SettingError
from pam_core.sim.realtime import LoopStats
from pam_core.sim.settings import SimSettings
from pam_model.kinematics import ArmGeometry
from pam_model.sensor import HallSensor
from pam_model.valve import ValveChain, check_max_pressure

OK, WARN, ERROR = 0, 1, 2   # diagnostic_msgs/DiagnosticStatus levels


def valve_with_limit(valve: ValveChain, max_pressure: float) -> ValveChain:
    """Return the chain with the limit ``max_pressure`` (the driver's check); ValueError if bad."""
    return replace(valve, max_pressure=check_max_pressure(max_pressure, valve))


def command_for_setpoint(valve: ValveChain, pressure) -> ValveCommand | SetpointRejected:
    """Map a setpoint to a tap as the driver does; a rejection comes back as SetpointRejected."""
    try:
        value = float(pressure)
    except (TypeError, ValueError):
        return SetpointRejected(f"setpoint {pressure!r} is not a number")
    try:
        return valve_command_for_setpoint(value, valve)
    except SetpointRejected as exc:
        return exc


def initial_command(valve: ValveChain, pressure: float) -> ValveCommand:
    """Return the command a simulation starts under: a setpoint, but an invalid one is an error."""
    first = command_for_setpoint(valve, pressure)
    if isinstance(first, SetpointRejected):
        raise ValueError(f"initial_pressure rejected: {first}")
    if first.saturated:
        raise ValueError(f"initial_pressure {pressure:.6g} Pa is above max_pressure "
                         f"{valve.max_pressure:.6g} Pa")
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
    """
    A plant driven through the valve chain and read through the Hall sensor.

    Parameters
    ----------
    plant : pam_model.plant.Plant-like
        Already at its initial state.
    valve : ValveChain
        With the safety limit in force (see ``valve_with_limit``).
    sensor : HallSensor
        The sensor model (noise, ADC).
    geometry : ArmGeometry
        The arm, for the measured elbow angle.
    physics_dt : float
        Fixed integration step, s.
    initial_pressure : float
        Pa; quantised to a tap like any setpoint and held until the first one arrives.
    rate_cutoff : float
        Hz, cut-off of the measured-rate filter (``pam_core.driver.sensing.RateFilter``).

    """

    LIVE = ("sensor_noise", "payload", "rate_filter_cutoff")   # what ``update`` changes

    def __init__(self, plant, valve: ValveChain, sensor: HallSensor, geometry: ArmGeometry,
                 physics_dt: float, initial_pressure: float = 0.0,
                 rate_cutoff: float = DriverSettings.rate_filter_cutoff):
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
        self._update: dict | None = None     # a live change waiting for the next tick
        self._update_lock = threading.Lock()  # taken only when there is one

    @classmethod
    def from_settings(cls, settings: SimSettings, params) -> "SimCore":
        """
        Build the simulator a ``sim`` node runs, at rest at its initial pressure.

        Parameters
        ----------
        settings : SimSettings
            Checked settings.
        params : pam_model.params.RigParams
            The set ``settings.params_file`` names.

        Returns
        -------
        SimCore
            On pam_model's ``Plant``.

        Raises
        ------
        SettingError
            When ``max_pressure`` or ``initial_pressure`` is not usable.

        """
        # pam_model.plant loads scipy.optimize (statics): 0.3 s to import, which the sim's
        # `--help` and a refused setting skip
        from pam_model.plant import Plant

        try:
            valve = valve_with_limit(params.valve, settings.max_pressure)
            first = initial_command(valve, settings.initial_pressure)
        except ValueError as exc:
            raise SettingError(str(exc)) from None
        plant = Plant(params, initial_pressure=first.pressure, payload=settings.payload)
        sensor = HallSensor(params.hall, noise_std=settings.sensor_noise,
                            seed=None if settings.seed < 0 else settings.seed)
        return cls(plant, valve, sensor, params.geometry, 1.0 / settings.physics_rate,
                   settings.initial_pressure, settings.rate_filter_cutoff)

    # --- executor thread ---------------------------------------------------
    def update(self, **change: float) -> None:
        """
        Change live settings from the next tick on, all at once.

        Parameters
        ----------
        **change : float
            Any of ``LIVE``: ``sensor_noise`` (Hall voltage noise std, V), ``payload``
            (tip payload, kg), ``rate_filter_cutoff`` (measured-rate filter, Hz).

        """
        unknown = set(change) - set(self.LIVE)
        if unknown:
            raise ValueError(f"not live in the simulator: {', '.join(sorted(unknown))}")
        if change:
            with self._update_lock:
                self._update = {**(self._update or {}), **change}

    def _take_update(self) -> None:
        with self._update_lock:
            change, self._update = self._update, None
        if "sensor_noise" in change:
            self.sensor.noise_std = change["sensor_noise"]
        if "payload" in change:
            self.plant.set_payload(change["payload"])
        if "rate_filter_cutoff" in change:
            self._converter.rate_filter.set_cutoff(change["rate_filter_cutoff"])

    # --- setpoint thread ---------------------------------------------------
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
        if self._update is not None:   # one test per tick; the change itself is rare
            self._take_update()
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
                      true_elbow_angle=float(plant.elbow_angle),
                      true_elbow_rate=float(plant.elbow_rate), pressure=float(plant.pressure))


class SimDiagnostics:
    """
    The ``sim`` node's diagnostic (level, message, values) from its core and loop.

    Parameters
    ----------
    core : SimCore
        The simulator.
    physics_rate : float
        Hz.
    epoch_ns : int
        Wall time of simulated t = 0, ns.
    clock : callable
        Monotonic time, s.

    """

    def __init__(self, core: SimCore, physics_rate: float, epoch_ns: int,
                 clock=time.monotonic):
        self.core = core
        self.physics_rate = physics_rate
        self.epoch_ns = epoch_ns
        self._clock = clock
        self._last = (clock(), 0.0)   # (monotonic s, sim s) at the start of the window

    def status(self, stats: LoopStats, loop_start: float | None,
               physics_error: BaseException | None = None) -> tuple[int, str, dict]:
        """
        Return (level, message, values) now.

        Parameters
        ----------
        stats : LoopStats
            The physics loop's counters.
        loop_start : float or None
            Monotonic time of the loop's tick 0, s (None before it started).
        physics_error : BaseException, optional
            What stopped the physics thread, if it stopped.

        Returns
        -------
        tuple
            Level (0 OK, 1 WARN, 2 ERROR), message, values.

        """
        now = self._clock()
        core = self.core
        sim_time = core.sim_time
        last_wall, last_sim = self._last
        window = now - last_wall
        rtf = (sim_time - last_sim) / window if window > 0.05 else float("nan")
        if window > 0.5:
            self._last = (now, sim_time)
        elapsed = None if loop_start is None else now - loop_start
        rtf_total = sim_time / elapsed if elapsed is not None and elapsed > 0 else float("nan")
        counters, command = core.counters, core.command
        level, message = OK, "running"
        if physics_error is not None:
            level, message = ERROR, f"physics thread stopped: {physics_error!r}"
        elif counters.setpoints_rejected:
            level = WARN
            message = (f"{counters.setpoints_rejected} setpoints rejected; last: "
                       f"{core.last_rejection}")
        elif stats.deadline_misses:
            level, message = WARN, f"{stats.deadline_misses} deadline misses"
        values = {"real_time_factor": rtf, "real_time_factor_total": rtf_total,
                  "sim_time": sim_time, "sim_epoch_ns": self.epoch_ns,
                  "physics_rate": self.physics_rate, "ticks": stats.ticks,
                  "overruns": stats.overruns, "deadline_misses": stats.deadline_misses,
                  "max_lateness": stats.max_lateness, "max_step_time": stats.max_work_time,
                  "setpoints_accepted": counters.setpoints_accepted,
                  "setpoints_rejected": counters.setpoints_rejected,
                  "setpoints_clamped": counters.setpoints_clamped,
                  "tap": command.tap, "pressure_command": command.pressure,
                  "setpoint_applied_at": core.command_applied_at}
        return level, message, values
