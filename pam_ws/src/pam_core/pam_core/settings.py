"""
One declaration per parameter: a node's settings as a dataclass (pure, no rclpy).

Each field of a settings dataclass is made with :func:`setting`, which carries
everything a parameter needs: type (from the default), default, unit,
description, range or choices, and whether it is read-only (hardware, safety)
or live (tuning, applied on the running node). That one declaration is the
source of the node's ROS parameters (``pam_ros.parameters.declare_settings``),
of ``pam run PKG EXE --help``, of the parameter tables in the package READMEs
and of the shipped ``rig.yaml``; tests check the last two against it.

Cross-field rules go in the dataclass's ``__post_init__`` (raise
:class:`SettingError`); :func:`build` and :func:`changed` run the per-field
checks first, so ``__post_init__`` sees well-typed values.

Every node's ``params_file`` is loaded by :func:`load_params_file` (one error
text), and the defaults a set gives (``max_pressure``: its rating) are read
from it at start (``default_note=FROM_SET``).

Examples
--------
>>> from dataclasses import dataclass
>>> @dataclass(frozen=True)
... class Example:
...     rate: float = setting(500.0, "samples per second", unit="Hz", low=0.0, low_open=True)
...     mode: str = setting("fast", "how to go", choices=("fast", "slow"), live=True)
>>> build(Example, {"rate": 100}).rate
100.0
>>> changed(build(Example, {}), {"mode": "slow"}).mode
'slow'

"""
from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

from pam_model.params import load_params

_KEY = "pam_setting"
FROM_SET = "from params_file"   # the default_note of a default the parameter set gives
KINDS = ("bool", "int", "float", "str", "float_list", "str_list")


class SettingError(ValueError):
    """A setting's value is of the wrong type, out of range or inconsistent; says which and why."""


@dataclass(frozen=True)
class Spec:
    """What a settings field declares (see :func:`setting`)."""

    name: str
    kind: str
    default: Any
    description: str
    unit: str = ""
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple = ()
    live: bool = False
    default_note: str = ""
    field: str = ""    # the dataclass field; the parameter name may differ (``valve.taps``)

    @property
    def read_only(self) -> bool:
        return not self.live

    def constraint_text(self) -> str:
        """Return the range or choices in words: ``> 0``, ``[0, 600000]``, ``one of: a, b``."""
        if self.choices:
            return "one of: " + ", ".join(str(c) for c in self.choices)
        low, high = self.low, self.high
        if low is not None and high is not None:
            left = "(" if self.low_open else "["
            right = ")" if self.high_open else "]"
            return f"{left}{low:g}, {high:g}{right}"
        if low is not None:
            return f"{'>' if self.low_open else '>='} {low:g}"
        if high is not None:
            return f"{'<' if self.high_open else '<='} {high:g}"
        return ""

    def check(self, value) -> Any:
        """``value`` as this setting's type, or SettingError naming the setting and the rule."""
        value = _coerce(self, value)
        if self.kind == "float" and not math.isfinite(value):
            raise SettingError(f"{self.name} must be finite, got {value!r}")
        if self.kind == "float_list" and not all(math.isfinite(v) for v in value):
            raise SettingError(f"{self.name} must hold finite numbers, got {list(value)!r}")
        if self.choices and value not in self.choices:
            raise SettingError(f"{self.name} must be {self.constraint_text()}; got {value!r}")
        if self.kind in ("int", "float"):
            low_bad = self.low is not None and (value <= self.low if self.low_open
                                                else value < self.low)
            high_bad = self.high is not None and (value >= self.high if self.high_open
                                                  else value > self.high)
            if low_bad or high_bad:
                unit = f" {self.unit}" if self.unit else ""
                raise SettingError(
                    f"{self.name} must be {self.constraint_text()}{unit}; got {value!r}")
        return value


def _kind_of(default) -> str:
    if isinstance(default, bool):
        return "bool"
    if isinstance(default, int):
        return "int"
    if isinstance(default, float):
        return "float"
    if isinstance(default, str):
        return "str"
    if isinstance(default, tuple) and all(isinstance(v, str) for v in default) and default:
        return "str_list"
    if isinstance(default, tuple) and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                          for v in default):
        return "float_list"
    raise TypeError(
        f"a setting's default must be bool, int, float, str or a tuple, got {default!r}")


def _coerce(spec: Spec, value):
    kind, name = spec.kind, spec.name
    if kind == "bool":
        if isinstance(value, bool):
            return value
        raise SettingError(f"{name} must be true or false, got {value!r}")
    if kind == "int":
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise SettingError(f"{name} must be an integer, got {value!r}")
    if kind == "float":
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise SettingError(f"{name} must be a number, got {value!r}")
    if kind == "str":
        if isinstance(value, str):
            return value
        raise SettingError(f"{name} must be a string, got {value!r}")
    if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
        raise SettingError(f"{name} must be a list, got {value!r}")
    items = tuple(value)
    if kind == "str_list":
        if all(isinstance(v, str) for v in items):
            return items
        raise SettingError(f"{name} must be a list of strings, got {list(items)!r}")
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in items):
        return tuple(float(v) for v in items)
    raise SettingError(f"{name} must be a list of numbers, got {list(items)!r}")


def setting(default, description: str, *, unit: str = "", low: float | None = None,
            high: float | None = None, low_open: bool = False, high_open: bool = False,
            choices: Iterable = (), live: bool = False, default_note: str = "",
            name: str = ""):
    """
    Return a dataclass field that declares one parameter.

    Parameters
    ----------
    default : bool, int, float, str or tuple
        The default; its type is the parameter's type (a tuple of numbers is a
        list of floats, a tuple of strings a list of strings).
    description : str
        One sentence for ``ros2 param describe`` and the READMEs.
    unit : str
        SI unit of the value ('' for none).
    low, high : float, optional
        Bounds; inclusive unless ``low_open`` / ``high_open``.
    low_open, high_open : bool
        True to exclude the bound itself (``> low`` instead of ``>= low``).
    choices : iterable of str
        The allowed values of a string setting.
    live : bool
        True for tuning that a running node applies; False (the default) for
        read-only hardware and safety settings, whose sets are refused.
    default_note : str
        Where the default comes from when a node computes it at start (e.g.
        from ``params_file``), shown beside the default in help and tables.
    name : str
        The parameter's name when it is not the field's: a dotted ROS name
        (``valve.taps`` for the field ``valve_taps``).

    """
    kind = _kind_of(default)
    spec = Spec(name=name, kind=kind, default=default, description=description, unit=unit,
                low=low, high=high, low_open=low_open, high_open=high_open,
                choices=tuple(choices), live=live, default_note=default_note)
    if spec.choices and default not in spec.choices:
        raise ValueError(f"default {default!r} is not among the choices {spec.choices}")
    return dataclasses.field(default=default, metadata={_KEY: spec})


def specs(cls) -> tuple[Spec, ...]:
    """Return the specs of a settings dataclass (class or instance), in declaration order."""
    out = []
    for f in dataclasses.fields(cls):
        spec = f.metadata.get(_KEY)
        if spec is None:
            raise TypeError(f"{cls.__name__}.{f.name} is not declared with setting()")
        out.append(dataclasses.replace(spec, name=spec.name or f.name, field=f.name))
    return tuple(out)


def spec_of(cls, name: str) -> Spec:
    for spec in specs(cls):
        if spec.name == name:
            return spec
    raise SettingError(unknown_message(name, [s.name for s in specs(cls)]))


def value_of(settings, name: str):
    """Return the value of the parameter ``name`` (dotted names too) in a settings instance."""
    return getattr(settings, spec_of(settings, name).field)


def unknown_message(name: str, known: Iterable[str]) -> str:
    """``unknown parameter 'x' (did you mean 'y'?)``, or the list of known names."""
    known = list(known)
    close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
    if close:
        return f"unknown parameter {name!r} (did you mean {close[0]!r}?)"
    return f"unknown parameter {name!r}; the parameters are: {', '.join(sorted(known))}"


def load_params_file(params_file: str):
    """
    Return the pam_model parameter set a node's ``params_file`` names: the one loader.

    Parameters
    ----------
    params_file : str
        A shipped set name (``rig_default``) or a YAML path; '' is the default set.

    Returns
    -------
    pam_model.params.RigParams

    Raises
    ------
    SettingError
        ``params_file 'X' cannot be loaded: <reason>``, whatever the reason.

    """
    try:
        return load_params(params_file) if params_file else load_params()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
    except (ValueError, TypeError, LookupError) as exc:
        reason = str(exc) or type(exc).__name__
    raise SettingError(f"params_file {params_file!r} cannot be loaded: {reason}")


def rating_defaults(params) -> dict:
    """Return the defaults a parameter set gives every node: its rating as ``max_pressure``."""
    return {"max_pressure": float(params.valve.max_pressure)}


def refusal_text(exc: BaseException) -> str:
    """Return the reason a refused set gives, one line: a setting error's words, else the error."""
    text = " ".join(str(exc).split())   # an array's repr spans lines
    if isinstance(exc, ValueError) and text:
        return text
    return f"the node could not apply it ({type(exc).__name__}: {text}); nothing changed"


def apply_change(current, requested: Mapping[str, Any], apply=None) -> tuple[Any, str]:
    """
    Check a live set and put it into effect: the one set path of every node.

    Parameters
    ----------
    current : settings dataclass instance
        What runs now.
    requested : mapping
        ``{parameter name: value}`` of the set.
    apply : callable, optional
        ``apply(current, candidate)`` builds what the checked candidate needs and
        installs it; it raises (anything) to refuse, having changed nothing.

    Returns
    -------
    tuple
        ``(candidate, "")`` when applied; ``(current, reason)`` when refused: any
        exception of the check or of ``apply`` is a refusal, never a crash.

    """
    try:
        candidate = changed(current, requested)
        if apply is not None:
            apply(current, candidate)
    except Exception as exc:  # any failure refuses the set; what runs stays as it was
        return current, refusal_text(exc)
    return candidate, ""


def build(cls, values: Mapping[str, Any], defaults: Mapping[str, Any] | None = None):
    """
    Return an instance of ``cls`` from ``values``.

    ``values`` may be any subset; the rest come from ``defaults``, then the declared
    defaults. Each value is checked against its spec first; unknown names are an error.
    """
    table = {s.name: s for s in specs(cls)}
    for name in values:
        if name not in table:
            raise SettingError(unknown_message(name, table))
    merged = {name: spec.default for name, spec in table.items()}
    merged.update(defaults or {})
    merged.update(values)
    checked = {table[name].field: table[name].check(value) for name, value in merged.items()}
    try:
        return cls(**checked)
    except SettingError:
        raise
    except (ValueError, TypeError) as exc:
        raise SettingError(str(exc)) from None


def changed(current, changes: Mapping[str, Any]):
    """
    Return ``current`` with ``changes`` applied, checked; read-only settings are refused.

    Raises SettingError with the reason; ``current`` is never modified.
    """
    table = {s.name: s for s in specs(current)}
    checked = {}
    for name, value in changes.items():
        if name not in table:
            raise SettingError(unknown_message(name, table))
        spec = table[name]
        if spec.read_only:
            raise SettingError(f"{name} is read-only (hardware or safety): set it at start, "
                               "with -p or a params file")
        checked[spec.field] = spec.check(value)
    try:
        return dataclasses.replace(current, **checked)
    except SettingError:
        raise
    except (ValueError, TypeError) as exc:
        raise SettingError(str(exc)) from None


def _default_text(spec: Spec) -> str:
    value = spec.default
    if isinstance(value, tuple):
        text = "[" + ", ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value) + "]"
    elif isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, float):
        text = f"{value:g}"
    elif isinstance(value, str):
        text = f"'{value}'"
    else:
        text = str(value)
    return f"{text} ({spec.default_note})" if spec.default_note else text


def help_text(cls, node_name: str) -> str:
    """Return the parameter list that ``pam run PKG EXE --help`` prints."""
    lines = [f"parameters of {node_name} "
             "(set with --ros-args -p NAME:=VALUE or --params-file FILE;",
             "live ones also on the running node, e.g. `pam param set`):", ""]
    for spec in specs(cls):
        unit = f" {spec.unit}" if spec.unit else ""
        constraint = spec.constraint_text()
        access = "live" if spec.live else "read-only"
        lines.append(f"  {spec.name} ({spec.kind}, {access}) = {_default_text(spec)}{unit}")
        lines.append(f"      {spec.description}" + (f" [{constraint}]" if constraint else ""))
    return "\n".join(lines)


def markdown_table(cls) -> str:
    """Return the README's parameter table of a settings class."""
    rows = ["| parameter | type | default | unit | range | live | description |",
            "|---|---|---|---|---|---|---|"]
    for spec in specs(cls):
        rows.append(f"| `{spec.name}` | {spec.kind} | {_default_text(spec)} | {spec.unit} | "
                    f"{spec.constraint_text().replace('|', '/')} | "
                    f"{'yes' if spec.live else 'no'} | {spec.description} |")
    return "\n".join(rows)
