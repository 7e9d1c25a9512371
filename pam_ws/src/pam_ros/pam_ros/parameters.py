"""
Node parameters from a settings dataclass (``pam_core.settings``): declared once, checked.

``declare_settings(node, Settings)`` declares every field of the dataclass as a
ROS parameter with a full ``ParameterDescriptor`` (type, description, unit and
range in ``additional_constraints``, the range itself, ``read_only`` for
hardware and safety settings), refuses overrides for names the node does not
declare (naming the closest one), and returns the checked settings instance.
A parameter error ends the node with one clear line (``ParameterError``).

``use_sim_time`` (declared by rclpy itself on every node) is made read-only by
``declare_settings``: it switches the clock of every ROS timer, the watchdogs'
included, so it is set at start (``-p use_sim_time:=true``) and a live set is
refused by the descriptor, before any node callback runs.

``LiveSettings`` keeps a node's current settings and answers sets through the
standard parameter services: read-only ones are refused by the descriptor; a
live set is checked against its spec and the dataclass's own rules, then
handed to the node's ``apply`` callback (which builds the candidate state and
may refuse it, e.g. a motion the model cannot make), and only then stored.
Whatever exception a check or ``apply`` raises refuses the set with its reason
and leaves the node running on its previous settings. Each change is logged
and kept for the node's diagnostics.
"""
from __future__ import annotations

import collections
import time
from typing import Callable, Mapping

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterAlreadyDeclaredException)
from rclpy.parameter import Parameter

from pam_core.settings import (SettingError, Spec, apply_change, build, specs,
                               unknown_message, value_of)
from pam_ros.node_main import ParameterError

PARAMETER_TYPES = {
    "bool": ParameterType.PARAMETER_BOOL,
    "int": ParameterType.PARAMETER_INTEGER,
    "float": ParameterType.PARAMETER_DOUBLE,
    "str": ParameterType.PARAMETER_STRING,
    "float_list": ParameterType.PARAMETER_DOUBLE_ARRAY,
    "str_list": ParameterType.PARAMETER_STRING_ARRAY,
}
INT64_MAX = (1 << 63) - 1
# Declared by rclpy itself on every node, or by ROS conventions: never "unknown".
ROS_OWN_PARAMETERS = ("use_sim_time", "start_type_description_service")
ROS_OWN_PREFIXES = ("qos_overrides.",)
CHANGES_KEPT = 10
TEXT_KEPT = 300   # characters of a change or a refusal kept, logged and answered
USE_SIM_TIME = "use_sim_time"
USE_SIM_TIME_DESCRIPTION = (
    "Take time from /clock instead of the wall clock; read-only: set at start, as it switches "
    "the clock of the node's timers and watchdogs.")


def descriptor_for(spec: Spec) -> ParameterDescriptor:
    """Build a setting's ``ParameterDescriptor``: type, description, constraints, read-only."""
    constraints = [text for text in (f"unit: {spec.unit}" if spec.unit else "",
                                     spec.constraint_text(),
                                     "" if spec.live else "read-only: set at start") if text]
    descriptor = ParameterDescriptor(
        name=spec.name, type=PARAMETER_TYPES[spec.kind], description=spec.description,
        additional_constraints="; ".join(constraints), read_only=spec.read_only)
    if spec.kind == "float" and (spec.low is not None or spec.high is not None):
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=-float("inf") if spec.low is None else float(spec.low),
            to_value=float("inf") if spec.high is None else float(spec.high), step=0.0)]
    if spec.kind == "int" and (spec.low is not None or spec.high is not None):
        descriptor.integer_range = [IntegerRange(
            from_value=-INT64_MAX if spec.low is None else int(spec.low),
            to_value=INT64_MAX if spec.high is None else int(spec.high), step=1)]
    return descriptor


def _ros_value(value):
    return list(value) if isinstance(value, tuple) else value


def _widen_integer_overrides(node, table: Mapping[str, Spec]) -> None:
    """Let ``-p rate:=500`` (an integer) set a float parameter, as a YAML ``500`` would."""
    overrides = node._parameter_overrides
    for name, parameter in list(overrides.items()):
        spec = table.get(name)
        if spec is None:
            continue
        if spec.kind == "float" and parameter.type_ == Parameter.Type.INTEGER:
            overrides[name] = Parameter(name, Parameter.Type.DOUBLE, float(parameter.value))
        elif spec.kind == "float_list" and parameter.type_ == Parameter.Type.INTEGER_ARRAY:
            overrides[name] = Parameter(name, Parameter.Type.DOUBLE_ARRAY,
                                        [float(v) for v in parameter.value])


def unknown_overrides(node, declared) -> list[str]:
    """Override names given to ``node`` (``-p``, params files) that it does not declare."""
    known = set(declared) | set(ROS_OWN_PARAMETERS)
    return sorted(name for name in node._parameter_overrides
                  if name not in known and not name.startswith(ROS_OWN_PREFIXES))


def _declare(node, spec: Spec, default):
    """Declare one setting on ``node`` (or take it if declared) and return its raw value."""
    try:
        parameter = node.declare_parameter(spec.name, _ros_value(default), descriptor_for(spec))
    except InvalidParameterTypeException as exc:
        given = node._parameter_overrides.get(spec.name)
        shown = given.value if given is not None else exc
        raise ParameterError(f"{spec.name} must be of type {spec.kind}, got {shown!r}") from None
    except InvalidParameterValueException:
        given = node._parameter_overrides.get(spec.name)
        try:
            spec.check(given.value if given is not None else default)
        except SettingError as error:
            raise ParameterError(str(error)) from None
        raise ParameterError(f"{spec.name}: value out of its range "
                             f"{spec.constraint_text()}") from None
    except ParameterAlreadyDeclaredException:
        parameter = node.get_parameter(spec.name)
    return parameter.value


def lock_use_sim_time(node) -> None:
    """
    Make rclpy's own ``use_sim_time`` read-only on ``node``: its start value stays.

    ``set_descriptor`` re-describes the parameter rclpy declared (it keeps the value),
    so a later set is refused by rclpy's read-only check with its reason
    ("Trying to set a read-only parameter: use_sim_time."), whatever the order of the
    node's callbacks, and ``ros2 param describe`` shows it read-only.
    """
    if not node.has_parameter(USE_SIM_TIME) or node.describe_parameter(USE_SIM_TIME).read_only:
        return
    node.set_descriptor(USE_SIM_TIME, ParameterDescriptor(
        name=USE_SIM_TIME, type=ParameterType.PARAMETER_BOOL,
        description=USE_SIM_TIME_DESCRIPTION, additional_constraints="read-only: set at start",
        read_only=True))


def declare_setting(node, settings_class, name: str):
    """
    Declare one setting ahead of the others and return its checked value.

    For a setting the others' defaults depend on (``params_file``): declare it, compute
    the defaults from its value, then :func:`declare_settings` declares the rest.

    Parameters
    ----------
    node : rclpy.node.Node
        The node to declare it on.
    settings_class : type
        A dataclass whose fields are ``pam_core.settings.setting`` declarations.
    name : str
        The parameter's name.

    Returns
    -------
    object
        The value, checked against its spec.

    Raises
    ------
    ParameterError
        For a value of the wrong type or out of range.

    """
    table = {spec.name: spec for spec in specs(settings_class)}
    _widen_integer_overrides(node, table)
    spec = table[name]
    try:
        return spec.check(_declare(node, spec, spec.default))
    except SettingError as exc:
        raise ParameterError(str(exc)) from None


def declare_settings(node, settings_class, defaults: Mapping | None = None):
    """
    Declare every field of ``settings_class`` on ``node`` and return the checked settings.

    Parameters
    ----------
    node : rclpy.node.Node
        The node that declares the parameters.
    settings_class : type
        A dataclass whose fields are ``pam_core.settings.setting`` declarations.
    defaults : mapping, optional
        Defaults the node computes at start (e.g. from ``params_file``), replacing the
        declared ones for this run.

    Returns
    -------
    settings_class instance
        The checked settings.

    Raises
    ------
    ParameterError
        For an override of an undeclared name, a value of the wrong type or out of range,
        or a combination the dataclass refuses.

    """
    table = {spec.name: spec for spec in specs(settings_class)}
    defaults = dict(defaults or {})
    lock_use_sim_time(node)
    _widen_integer_overrides(node, table)
    values = {name: _declare(node, spec, defaults.get(name, spec.default))
              for name, spec in table.items()}
    unknown = unknown_overrides(node, node._parameters)
    if unknown:
        raise ParameterError("; ".join(unknown_message(name, table) for name in unknown))
    try:
        return build(settings_class, values)
    except SettingError as exc:
        raise ParameterError(str(exc)) from None


def brief(text: str) -> str:
    """Return ``text`` cut to ``TEXT_KEPT`` characters (a 100 kB string set stays out of logs)."""
    if len(text) <= TEXT_KEPT:
        return text
    tail = f"... ({len(text)} chars)"
    return text[:TEXT_KEPT - len(tail)] + tail


class LiveSettings:
    """
    A node's current settings, changed through the standard parameter services.

    Parameters
    ----------
    node : rclpy.node.Node
        The node whose parameters were declared with :func:`declare_settings`.
    settings : dataclass instance
        The settings it started with.
    apply : callable, optional
        ``apply(old, new)`` builds what the checked candidate ``new`` needs and puts it
        into effect, between two samples; any exception it raises refuses the set with
        that reason (it must then have changed nothing).
        Without it only read-only settings exist in effect: every live set is stored
        and its effect is the node's business (it reads ``current``).

    """

    def __init__(self, node, settings, apply: Callable | None = None):
        self.node = node
        self.current = settings
        self.apply = apply
        self.names = {spec.name for spec in specs(settings)}
        self.changes: collections.deque = collections.deque(maxlen=CHANGES_KEPT)  # (time, text)
        self.change_count = 0
        self.refusals = 0
        self.last_refusal = ""
        node.add_on_set_parameters_callback(self._on_set)

    def _on_set(self, parameters) -> SetParametersResult:
        requested = {p.name: p.value for p in parameters if p.name in self.names}
        if not requested:
            return SetParametersResult(successful=True)
        old = self.current
        new, reason = apply_change(old, requested, self.apply)
        reason = brief(reason)
        if reason:
            self.refusals += 1
            self.last_refusal = reason
            self.node.get_logger().warning(f"parameter set refused: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        self.current = new
        for name, value in requested.items():
            text = brief(f"{name}: {value_of(old, name)!r} -> {value_of(new, name)!r}")
            self.changes.append((time.time(), text))
            self.change_count += 1
            self.node.get_logger().info(f"parameter {text}")
        return SetParametersResult(successful=True)

    def diagnostic_values(self) -> dict:
        """Return what the node's ``/diagnostics`` status carries about parameter changes."""
        last = self.changes[-1][1] if self.changes else "none"
        return {"parameter_changes": self.change_count, "last_parameter_change": last,
                "parameter_sets_refused": self.refusals,
                "last_parameter_refusal": self.last_refusal or "none"}
