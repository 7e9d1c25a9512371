"""The driver's parameters: defaults from the rig parameter set, validation (no rclpy).

``rig_defaults(params_file)`` gives the valve chain, Hall calibration and arm
geometry of a pam_model parameter set; ``DriverConfig.from_values`` checks
every parameter and raises ``ConfigError`` with one clear line naming the bad
one. The node maps ConfigError to pam_ros's ParameterError (exit code 2).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from pam_core.driver.codec import MAX_TAP, PROTOCOLS
from pam_core.driver.safety import check_max_pressure
from pam_model.kinematics import ArmGeometry
from pam_model.params import DEFAULT_SET, load_params
from pam_model.sensor import HallCalibration
from pam_model.valve import ValveChain

# ValveChain fields a ROS parameter ``valve.<field>`` may override (max_pressure has its own).
VALVE_FIELDS = ("taps", "wiper_full_scale", "current_at_zero_volts", "current_per_volt",
                "regulator_current_min", "regulator_current_max", "regulator_pressure_max")
RATED_PRESSURE = 6.0e5  # Pa, the muscle's rating (interfaces.md)


class ConfigError(ValueError):
    """A driver parameter is missing, of the wrong type or out of range."""


@dataclass(frozen=True)
class Rig:
    """The parts of a pam_model parameter set the driver uses."""

    valve: ValveChain
    hall: HallCalibration
    geometry: ArmGeometry


def rig_defaults(params_file: str = DEFAULT_SET) -> Rig:
    """The valve chain, Hall calibration and geometry of a pam_model parameter set.

    ``params_file`` is a shipped set name (``rig_default``, ``thesis``) or a YAML path.
    """
    try:
        params = load_params(params_file)
    except (OSError, ValueError) as exc:  # ParamsError is a ValueError
        raise ConfigError(f"params_file {params_file!r}: {exc}") from None
    return Rig(params.valve, params.hall, params.geometry)


def _number(name: str, value, positive: bool = True, integer: bool = False) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{name} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{name} must be finite, got {value!r}")
    if positive and not value > 0:
        raise ConfigError(f"{name} must be > 0, got {value!r}")
    if integer:
        if value != int(value):
            raise ConfigError(f"{name} must be a whole number, got {value!r}")
        return int(value)
    return float(value)


@dataclass(frozen=True)
class DriverConfig:
    """Validated driver parameters (SI units)."""

    port: str
    baud: int
    protocol: str
    valve: ValveChain          # carries max_pressure
    hall: HallCalibration
    geometry: ArmGeometry
    watchdog_timeout: float    # s
    rate_filter_cutoff: float  # Hz
    shutdown_ramp_time: float  # s, 0 = vent at once
    reconnect_backoff_max: float  # s
    diagnostics_period: float  # s
    max_contraction_rate: float  # m/s, a frame implying a faster motion is rejected
    jump_tolerance: float      # m, noise and ADC steps allowed between two frames

    @classmethod
    def from_values(cls, values: dict, rig: Rig) -> "DriverConfig":
        """Check parameter values (as read from ROS) and build the config.

        ``values`` holds ``port``, ``baud``, ``protocol``, ``calibration``,
        ``max_pressure``, ``valve.<field>`` for VALVE_FIELDS, ``watchdog_timeout``,
        ``rate_filter_cutoff``, ``shutdown_ramp_time``, ``reconnect_backoff_max``,
        ``diagnostics_period``, ``max_contraction_rate``, ``jump_tolerance``.
        """
        port = values["port"]
        if not isinstance(port, str) or not port:
            raise ConfigError(f"port must name a serial device, got {port!r}")
        baud = _number("baud", values["baud"], integer=True)
        protocol = values["protocol"]
        if protocol not in PROTOCOLS:
            raise ConfigError(f"protocol must be one of {', '.join(PROTOCOLS)}, got {protocol!r}")

        coefficients = values["calibration"]
        if isinstance(coefficients, (str, bytes)) or not hasattr(coefficients, "__len__") or len(coefficients) < 2:
            raise ConfigError(f"calibration must list at least 2 coefficients (c0, c1, ...), got {coefficients!r}")
        coefficients = tuple(_number(f"calibration[{i}]", c, positive=False) for i, c in enumerate(coefficients))
        if all(c == 0.0 for c in coefficients[1:]):
            raise ConfigError(f"calibration {list(coefficients)} does not depend on the sensor voltage")

        valve_changes = {}
        for field in VALVE_FIELDS:
            value = values[f"valve.{field}"]
            valve_changes[field] = _number(f"valve.{field}", value, integer=(field == "taps"))
        if not 2 <= valve_changes["taps"] <= MAX_TAP + 1:
            raise ConfigError(f"valve.taps must be 2..{MAX_TAP + 1} (the wire carries taps 000..{MAX_TAP}), "
                              f"got {valve_changes['taps']}")
        if valve_changes["regulator_current_max"] <= valve_changes["regulator_current_min"]:
            raise ConfigError("valve.regulator_current_max must be above valve.regulator_current_min")
        valve = dataclasses.replace(rig.valve, **valve_changes)
        max_pressure = _number("max_pressure", values["max_pressure"], positive=False)
        try:
            max_pressure = check_max_pressure(max_pressure, valve)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        valve = dataclasses.replace(valve, max_pressure=max_pressure)
        ramp_time = _number("shutdown_ramp_time", values["shutdown_ramp_time"], positive=False)
        if ramp_time < 0.0:
            raise ConfigError(f"shutdown_ramp_time must be >= 0 s, got {ramp_time!r}")

        return cls(port=port, baud=baud, protocol=protocol, valve=valve,
                   hall=HallCalibration(coefficients), geometry=rig.geometry,
                   watchdog_timeout=_number("watchdog_timeout", values["watchdog_timeout"]),
                   rate_filter_cutoff=_number("rate_filter_cutoff", values["rate_filter_cutoff"]),
                   shutdown_ramp_time=ramp_time,
                   reconnect_backoff_max=_number("reconnect_backoff_max", values["reconnect_backoff_max"]),
                   diagnostics_period=_number("diagnostics_period", values["diagnostics_period"]),
                   max_contraction_rate=_number("max_contraction_rate", values["max_contraction_rate"]),
                   jump_tolerance=_number("jump_tolerance", values["jump_tolerance"]))


def default_values(rig: Rig) -> dict:
    """Parameter defaults for a rig set: the dict ``DriverConfig.from_values`` reads."""
    values = {
        "port": "/dev/ttyUSB0",
        "baud": 9600,
        "protocol": "v2",
        "calibration": [float(c) for c in rig.hall.coefficients],
        "max_pressure": float(rig.valve.max_pressure),
        "watchdog_timeout": 0.2,
        "rate_filter_cutoff": 5.0,
        "shutdown_ramp_time": 0.3,
        "reconnect_backoff_max": 1.0,
        "diagnostics_period": 1.0,
        # the plant's fastest step response (0 -> 7 bar) contracts at 0.19 m/s: 0.5 m/s is no real motion
        "max_contraction_rate": 0.5,
        "jump_tolerance": 1.0e-3,
    }
    for field in VALVE_FIELDS:
        value = getattr(rig.valve, field)
        values[f"valve.{field}"] = int(value) if field == "taps" else float(value)
    return values
