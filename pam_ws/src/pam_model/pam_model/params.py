"""
Parameter sets of the rig model, loaded from YAML (``pam_model/params/*.yaml``).

``load_params()`` returns the feasible default rig (``rig_default``);
``load_params("thesis")`` the thesis's numbers (kept for reproduction: its arm is
too heavy for the muscle, see ``statics.reachable_range``); a path loads any YAML
file of the same layout. Every section maps one-to-one onto a dataclass, keys are
the field names, values SI (coefficients carry their units in their names).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import yaml

from pam_model.kinematics import ArmGeometry
from pam_model.muscle import MuscleParams
from pam_model.sensor import HallCalibration
from pam_model.valve import ValveChain

DEFAULT_SET = "rig_default"
GRAVITY = 9.80665  # m/s^2


class ParamsError(ValueError):
    """A parameter set that is missing, malformed or physically meaningless."""


@dataclass(frozen=True)
class RegulatorParams:
    """Proportional pressure regulator dynamics: first-order lag plus slew limit."""

    time_constant: float = 0.05   # s
    slew_rate: float = 2.0e6      # Pa/s (20 bar/s)

    def validate(self) -> None:
        for name in ("time_constant", "slew_rate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"regulator.{name} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True)
class ArmParams:
    """
    Rigid forearm about the elbow; the upper arm hangs vertically.

    Gravity torque ``g (m_f d_c + m_payload L) sin(theta)`` opens the elbow
    (theta = pi: forearm hanging straight down, pi/2: horizontal).
    """

    forearm_mass: float = 0.6          # kg
    forearm_length: float = 0.30       # m, elbow to the payload point (tip)
    com_distance: float = 0.12         # m, elbow to the forearm's centre of mass
    forearm_inertia: float = 0.0131    # kg m^2 about the elbow, without payload
    joint_damping: float = 0.5         # N m s/rad, bearing + cable + air-flow losses
    gravity: float = GRAVITY           # m/s^2

    def validate(self) -> None:
        for name in ("forearm_mass", "forearm_length", "forearm_inertia", "gravity"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"arm.{name} must be a finite number > 0, got {value!r}")
        for name in ("com_distance", "joint_damping"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"arm.{name} must be a finite number >= 0, got {value!r}")
        if self.com_distance > self.forearm_length:
            raise ValueError("arm.com_distance cannot exceed arm.forearm_length")
        if self.forearm_inertia < self.forearm_mass * self.com_distance ** 2 * (1.0 - 1e-9):
            raise ValueError(
                "arm.forearm_inertia is below m * com_distance^2 (parallel-axis bound)")

    def inertia(self, payload: float = 0.0) -> float:
        """Moment of inertia about the elbow with a point payload (kg) at the tip, kg m^2."""
        return self.forearm_inertia + payload * self.forearm_length ** 2

    def gravity_moment(self, payload: float = 0.0) -> float:
        """Return g * (first mass moment): gravity torque = gravity_moment * sin(theta), N m."""
        return self.gravity * (self.forearm_mass * self.com_distance
                               + payload * self.forearm_length)


@dataclass(frozen=True)
class RigParams:
    """One complete parameter set of the rig model."""

    name: str = DEFAULT_SET
    description: str = ""
    valve: ValveChain = field(default_factory=ValveChain)
    regulator: RegulatorParams = field(default_factory=RegulatorParams)
    hall: HallCalibration = field(default_factory=HallCalibration)
    sensor_noise_std: float = 0.0      # V, Hall sensor voltage noise
    geometry: ArmGeometry = field(default_factory=ArmGeometry)
    muscle: MuscleParams = field(default_factory=MuscleParams)
    arm: ArmParams = field(default_factory=ArmParams)

    def validate(self) -> "RigParams":
        """Check every section; raise ParamsError naming the offending field."""
        try:
            self.regulator.validate()
            _validate_valve(self.valve)
            self.muscle.validate(self.valve.max_pressure)
            self.arm.validate()
            _validate_geometry(self.geometry, self.muscle)
            if not (math.isfinite(self.sensor_noise_std) and self.sensor_noise_std >= 0.0):
                raise ValueError(f"sensor_noise_std must be >= 0 V, got {self.sensor_noise_std!r}")
        except ValueError as exc:
            raise ParamsError(f"parameter set {self.name!r}: {exc}") from None
        return self

    def with_changes(self, **changes) -> "RigParams":
        """
        Copy with fields replaced (like ``dataclasses.replace``), validated.

        A section may be given as a dict of its own fields to change only those,
        e.g. ``p.with_changes(arm={"forearm_mass": 1.0})``.
        """
        resolved = {}
        for key, value in changes.items():
            if not hasattr(self, key):
                raise ParamsError(f"RigParams has no field {key!r}")
            current = getattr(self, key)
            if isinstance(value, dict) and dataclasses.is_dataclass(current):
                value = _replace_section(current, value, key)
            resolved[key] = value
        return dataclasses.replace(self, **resolved).validate()


def _validate_geometry(geometry: ArmGeometry, muscle: MuscleParams) -> None:
    for name in ("a", "b", "rest_length"):
        value = getattr(geometry, name)
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"geometry.{name} must be a finite number > 0, got {value!r}")
    lo, hi = abs(geometry.a - geometry.b), geometry.a + geometry.b
    if not lo < geometry.rest_length < hi:
        raise ValueError(f"geometry.rest_length {geometry.rest_length} m is not realisable: "
                         f"the cosine law spans {lo:.4f}..{hi:.4f} m")


def _validate_valve(valve: ValveChain) -> None:
    if not (math.isfinite(valve.max_pressure) and valve.max_pressure > 0.0):
        raise ValueError(f"valve.max_pressure must be > 0 Pa, got {valve.max_pressure!r}")


def contraction_limits(p: RigParams) -> tuple[float, float]:
    """(lowest, highest) contraction the geometry can realise, m (theta = pi and theta = 0)."""
    g = p.geometry
    return g.rest_length - (g.a + g.b), g.rest_length - abs(g.a - g.b)


_SECTIONS = {"valve": ValveChain, "regulator": RegulatorParams, "hall": HallCalibration,
             "geometry": ArmGeometry, "muscle": MuscleParams, "arm": ArmParams}
_SCALARS = ("name", "description", "sensor_noise_std")


def _coerce(value, default, where: str):
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)) or not all(_is_number(v) for v in value):
            raise ParamsError(f"{where} must be a list of numbers, got {value!r}")
        return tuple(float(v) for v in value)
    if isinstance(default, bool) or not isinstance(default, (int, float)):
        return value
    if not _is_number(value):
        raise ParamsError(f"{where} must be a number, got {value!r}")
    if isinstance(default, int):
        if float(value) != int(value):
            raise ParamsError(f"{where} must be a whole number, got {value!r}")
        return int(value)
    return float(value)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _replace_section(section, values: dict, where: str):
    names = {f.name for f in dataclasses.fields(section)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ParamsError(f"{where}: unknown field(s) {unknown}; known: {sorted(names)}")
    coerced = {k: _coerce(v, getattr(section, k), f"{where}.{k}") for k, v in values.items()}
    return dataclasses.replace(section, **coerced)


def params_from_dict(data: dict, source: str = "<dict>") -> RigParams:
    """Build and validate a RigParams from the YAML layout (a dict)."""
    if not isinstance(data, dict):
        raise ParamsError(
            f"{source}: expected a mapping at the top level, got {type(data).__name__}")
    unknown = sorted(set(data) - set(_SECTIONS) - set(_SCALARS))
    if unknown:
        known = sorted(set(_SECTIONS) | set(_SCALARS))
        raise ParamsError(f"{source}: unknown key(s) {unknown}; known: {known}")
    kwargs = {}
    for key, cls in _SECTIONS.items():
        values = data.get(key, {}) or {}
        if not isinstance(values, dict):
            raise ParamsError(f"{source}: section {key!r} must be a mapping")
        kwargs[key] = _replace_section(cls(), values, f"{source}: {key}")
    kwargs["name"] = str(data.get("name", Path(source).stem))
    kwargs["description"] = str(data.get("description", ""))
    kwargs["sensor_noise_std"] = _coerce(data.get("sensor_noise_std", 0.0), 0.0,
                                         f"{source}: sensor_noise_std")
    return RigParams(**kwargs).validate()


def available_sets() -> list[str]:
    """Names of the parameter sets shipped with pam_model."""
    folder = resources.files("pam_model").joinpath("params")
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".yaml"))


def load_params(name_or_path: str = DEFAULT_SET) -> RigParams:
    """
    Load a shipped set by name (``"rig_default"``, ``"thesis"``) or a YAML file by path.

    Raises
    ------
    ParamsError
        (a ValueError) when the set does not exist, does not parse or is invalid.

    """
    if not isinstance(name_or_path, (str, Path)) or not str(name_or_path).strip():
        raise ParamsError(f"parameter set must be a set name or a path, got {name_or_path!r}")
    text_name = str(name_or_path)
    looks_like_path = "/" in text_name or text_name.endswith((".yaml", ".yml"))
    if looks_like_path:
        path = Path(text_name)
        if not path.is_file():
            raise ParamsError(f"parameter file {text_name!r} does not exist")
        text, source = path.read_text(), str(path)
    else:
        resource = resources.files("pam_model").joinpath("params", text_name + ".yaml")
        if not resource.is_file():
            raise ParamsError(
                f"unknown parameter set {text_name!r}; shipped sets: {available_sets()}")
        text, source = resource.read_text(), text_name
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:   # one line, without the file's text
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or type(exc).__name__
        raise ParamsError(f"{source}{where}: not valid YAML ({problem})") from None
    return params_from_dict(data, source)


def scaled(p: RigParams, factor: float) -> RigParams:
    """
    Scale every *model* physical parameter of the set by ``factor``.

    Scaled: muscle force gain and passive damping, forearm mass and inertia, joint
    damping, regulator time constant (for the +-20 % model-mismatch study). Not
    scaled: geometry, valve chain, sensor, fitted shape of the force map.
    """
    if not (math.isfinite(factor) and factor > 0.0):
        raise ParamsError(f"scale factor must be a finite number > 0, got {factor!r}")
    m, a, r = p.muscle, p.arm, p.regulator
    return p.with_changes(
        muscle=dataclasses.replace(m, force_gain=m.force_gain * factor,
                                   damping_gain=m.damping_gain * factor),
        arm=dataclasses.replace(a, forearm_mass=a.forearm_mass * factor,
                                forearm_inertia=a.forearm_inertia * factor,
                                joint_damping=a.joint_damping * factor),
        regulator=dataclasses.replace(r, time_constant=r.time_constant * factor),
    )
