"""
The driver's parameters, one declaration each (no rclpy).

``DriverSettings`` is the one source of every parameter of the ``driver`` node:
type, default, unit, range, description, read-only or live. The defaults marked
"from params_file" are the declared set's values; the node computes them from
the set it is given (``set_defaults(rig_defaults(params_file))``) and passes
them to ``pam_ros.parameters.declare_settings``. ``configure`` turns checked
settings and the set into what the driver runs on: the valve chain with its
``max_pressure`` (never above the set's rating), the Hall calibration and the
arm geometry. Every check raises ``pam_core.settings.SettingError`` naming
the parameter; the node turns it into one line and exit code 2.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from pam_core.driver.codec import MAX_TAP, PROTOCOLS, line_frame_rate
from pam_core.driver.serial_link import INITIAL_BACKOFF
from pam_core.settings import FROM_SET, SettingError, load_params_file, setting
from pam_model.kinematics import ArmGeometry
from pam_model.params import DEFAULT_SET
from pam_model.sensor import HallCalibration
from pam_model.valve import ValveChain, check_max_pressure

MIN_RATE_CUTOFF = 0.01        # Hz: a 16 s time constant; slower is a rate that never moves
MAX_RATE_CUTOFF = 1000.0      # Hz: above any line's frame rate (also checked against the baud)
MIN_DIAGNOSTICS_PERIOD = 0.05  # s: 20 statuses/s; faster loads the driver's executor
MAX_DIAGNOSTICS_PERIOD = 60.0  # s: a status a minute; slower leaves monitors blind
# ValveChain fields a parameter ``valve.<field>`` overrides (max_pressure has its own).
VALVE_FIELDS = ("taps", "wiper_full_scale", "current_at_zero_volts", "current_per_volt",
                "regulator_current_min", "regulator_current_max", "regulator_pressure_max")


@dataclass(frozen=True)
class Rig:
    """The parts of a pam_model parameter set the driver uses."""

    valve: ValveChain
    hall: HallCalibration
    geometry: ArmGeometry


def rig_defaults(params_file: str = DEFAULT_SET) -> Rig:
    """
    Return the valve chain, Hall calibration and geometry of a pam_model parameter set.

    Parameters
    ----------
    params_file : str
        A shipped set name (``rig_default``, ``thesis``) or a YAML path.

    Returns
    -------
    Rig

    Raises
    ------
    SettingError
        When the set cannot be loaded, with the reason (``load_params_file``).

    """
    params = load_params_file(params_file)
    return Rig(params.valve, params.hall, params.geometry)


def set_defaults(rig: Rig) -> dict:
    """Return the defaults a parameter set gives: ``{parameter name: value}``."""
    values = {"calibration": tuple(float(c) for c in rig.hall.coefficients),
              "max_pressure": float(rig.valve.max_pressure)}
    for field in VALVE_FIELDS:
        value = getattr(rig.valve, field)
        values[f"valve.{field}"] = int(value) if field == "taps" else float(value)
    return values


_SET = set_defaults(rig_defaults(DEFAULT_SET))   # the declared defaults: the default set's


def _valve(field: str, description: str, unit: str, **limits):
    return setting(_SET[f"valve.{field}"], description, unit=unit, name=f"valve.{field}",
                   default_note=FROM_SET, **limits)


@dataclass(frozen=True)
class DriverSettings:
    """Parameters of the ``driver`` node."""

    port: str = setting("/dev/ttyUSB0", "Serial device of the PIC; a symlink is followed on "
                        "every (re)open.")
    baud: int = setting(9600, "Line rate, 8N1; the line carries at most baud / 170 frames/s.",
                        unit="bit/s", low=0, low_open=True)
    protocol: str = setting("v2", "v2: sensor frames and valve commands; v1 (seed firmware): "
                            "sensor frames only, no commands.", choices=PROTOCOLS)
    params_file: str = setting(DEFAULT_SET, "pam_model parameter set, a name or a YAML path: "
                               "valve chain, Hall calibration, arm geometry.")
    calibration: tuple = setting(_SET["calibration"], "Hall polynomial from volts to "
                                 "contraction, lowest power first (pam calibrate fits it).",
                                 unit="m/V^k", default_note=FROM_SET)
    max_pressure: float = setting(_SET["max_pressure"], "Highest pressure ever commanded; "
                                  "setpoints above it are clamped to its tap. At most the "
                                  "set's rating (its valve.max_pressure).", unit="Pa", low=0.0,
                                  default_note=FROM_SET)
    valve_taps: int = _valve("taps", "Digipot taps (the wire carries taps 000..255).", "",
                             low=2, high=MAX_TAP + 1)
    valve_wiper_full_scale: float = _valve("wiper_full_scale", "Digipot wiper voltage at the "
                                           "top tap.", "V", low=0.0, low_open=True)
    valve_current_at_zero_volts: float = _valve("current_at_zero_volts", "Loop current of the "
                                                "V-to-I circuit at 0 V.", "A", low=0.0,
                                                low_open=True)
    valve_current_per_volt: float = _valve("current_per_volt", "Gain of the V-to-I circuit.",
                                           "A/V", low=0.0, low_open=True)
    valve_regulator_current_min: float = _valve("regulator_current_min", "Regulator input "
                                                "current at 0 Pa.", "A", low=0.0, low_open=True)
    valve_regulator_current_max: float = _valve("regulator_current_max", "Regulator input "
                                                "current at its full-scale pressure.", "A",
                                                low=0.0, low_open=True)
    valve_regulator_pressure_max: float = _valve("regulator_pressure_max", "Regulator "
                                                 "full-scale pressure.", "Pa", low=0.0,
                                                 low_open=True)
    watchdog_timeout: float = setting(0.2, "No valid frame for this long: V (tap 0) is sent "
                                      "and ERROR reported; setpoints are held until frames "
                                      "return.", unit="s", low=0.0, low_open=True)
    setpoint_timeout: float = setting(1.0, "No setpoint for this long: V (tap 0) is sent and "
                                      "WARN reported until the next setpoint, which resumes; "
                                      "a tracker that dies leaves the muscle vented.", unit="s",
                                      low=0.0, low_open=True)
    keepalive_period: float = setting(0.1, "While setpoints are fresh the held tap is sent "
                                      "again when no command went out for this long (the "
                                      "firmware vents after 0.5 s without one); below "
                                      "setpoint_timeout.", unit="s", low=0.0, low_open=True,
                                      high=0.5, high_open=True)
    rate_filter_cutoff: float = setting(5.0, "Low-pass cut-off of the contraction's finite "
                                        "difference (the published rates); at most half the "
                                        "frame rate (baud / 340).", unit="Hz", low=MIN_RATE_CUTOFF,
                                        high=MAX_RATE_CUTOFF, live=True)
    shutdown_ramp_time: float = setting(0.3, "On SIGINT/SIGTERM the tap walks down to 0 over "
                                        "this time, then V; 0: V at once.", unit="s", low=0.0)
    reconnect_backoff_max: float = setting(1.0, "Reopen attempts of a lost port start at "
                                           f"{INITIAL_BACKOFF:g} s and double up to this.",
                                           unit="s", low=INITIAL_BACKOFF)
    diagnostics_period: float = setting(1.0, "Period of the /diagnostics status (also sent at "
                                        "once on every state change); a rejected setpoint "
                                        "is WARN for one period.", unit="s",
                                        low=MIN_DIAGNOSTICS_PERIOD,
                                        high=MAX_DIAGNOSTICS_PERIOD, live=True)
    max_contraction_rate: float = setting(0.5, "A well-formed frame whose contraction moved "
                                          "faster than this since the last accepted one is "
                                          "dropped (the plant's fastest step: 0.19 m/s).",
                                          unit="m/s", low=0.0, low_open=True)
    jump_tolerance: float = setting(1.0e-3, "Noise and ADC steps allowed on top of "
                                    "max_contraction_rate between two frames.", unit="m",
                                    low=0.0, low_open=True)

    def __post_init__(self):
        """Check the rules that tie fields together."""
        if not self.port:
            raise SettingError("port must name a serial device, got ''")
        if not self.params_file:
            raise SettingError("params_file must be a set name or a path, got ''")
        if len(self.calibration) < 2:
            raise SettingError("calibration must list at least 2 coefficients (c0, c1, ...), "
                               f"got {list(self.calibration)}")
        if all(c == 0.0 for c in self.calibration[1:]):
            raise SettingError(f"calibration {list(self.calibration)} does not depend on the "
                               "sensor voltage")
        if self.valve_regulator_current_max <= self.valve_regulator_current_min:
            raise SettingError("valve.regulator_current_max must be above "
                               "valve.regulator_current_min")
        nyquist = line_frame_rate(self.baud) / 2.0   # a cut-off above it filters nothing
        if self.rate_filter_cutoff > nyquist:
            raise SettingError(f"rate_filter_cutoff must be at most half the frame rate, "
                               f"{nyquist:g} Hz at {self.baud} baud; got "
                               f"{self.rate_filter_cutoff:g} Hz")

    @property
    def commands_enabled(self) -> bool:
        """Whether the protocol carries valve commands (v2)."""
        return self.protocol == "v2"


@dataclass(frozen=True)
class DriverConfig:
    """What the driver runs on: its settings and the conversions they give (SI units)."""

    settings: DriverSettings
    valve: ValveChain          # carries max_pressure
    hall: HallCalibration
    geometry: ArmGeometry


def configure(settings: DriverSettings, rig: Rig | None = None) -> DriverConfig:
    """
    Resolve checked settings against their parameter set.

    Parameters
    ----------
    settings : DriverSettings
        Checked values of every parameter.
    rig : Rig, optional
        The set ``settings.params_file`` names, if already loaded.

    Returns
    -------
    DriverConfig

    Raises
    ------
    SettingError
        When the set cannot be loaded or ``max_pressure`` is above its rating.

    """
    rig = rig_defaults(settings.params_file) if rig is None else rig
    changes = {field: getattr(settings, f"valve_{field}") for field in VALVE_FIELDS}
    valve = dataclasses.replace(rig.valve, **changes)
    try:
        max_pressure = check_max_pressure(settings.max_pressure, valve)
    except ValueError as exc:
        raise SettingError(str(exc)) from None
    valve = dataclasses.replace(valve, max_pressure=max_pressure)
    return DriverConfig(settings=settings, valve=valve,
                        hall=HallCalibration(settings.calibration), geometry=rig.geometry)
