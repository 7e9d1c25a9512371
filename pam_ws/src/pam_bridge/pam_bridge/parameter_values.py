"""
ROS 2 parameters as the Foxglove protocol names and carries them.

Names follow foxglove_bridge: ``<node's fully qualified name>.<parameter>``, e.g.
``/tracker.amplitude`` or ``/left/tracker.amplitude``; the first ``.`` splits them (node
names cannot hold one, parameter names can). Values as foxglove_bridge maps them: a double
carries ``type: "float64"`` (so 1.0 stays a double), a double array ``float64_array``, a
byte array is base64 with ``type: "byte_array"``; bools, integers, strings and their arrays
are plain JSON. An unset parameter has no ``value``.
"""

from __future__ import annotations

import base64
import binascii
import math

from rcl_interfaces.msg import ParameterType, ParameterValue

from pam_bridge.protocol import ProtocolError

SEPARATOR = "."


def split_name(full_name: str) -> tuple[str, str]:
    """
    ``("/node", "param")`` of ``"/node.param"``.

    Raises
    ------
    ProtocolError
        When the name has no node part or no parameter part.

    """
    node, sep, param = full_name.partition(SEPARATOR)
    if not sep or not node.startswith("/") or len(node) < 2 or not param:
        raise ProtocolError(f"parameter name {full_name!r} is not '/node.parameter'")
    return node, param


def join_name(node: str, param: str) -> str:
    return f"{node}{SEPARATOR}{param}"


def to_ws(full_name: str, value: ParameterValue) -> dict:
    """One entry of a parameterValues message."""
    t = value.type
    out: dict = {"name": full_name}
    if t == ParameterType.PARAMETER_BOOL:
        out["value"] = bool(value.bool_value)
    elif t == ParameterType.PARAMETER_INTEGER:
        out["value"] = int(value.integer_value)
    elif t == ParameterType.PARAMETER_DOUBLE:
        out["value"] = _json_float(value.double_value)
        out["type"] = "float64"
    elif t == ParameterType.PARAMETER_STRING:
        out["value"] = value.string_value
    elif t == ParameterType.PARAMETER_BYTE_ARRAY:
        out["value"] = base64.b64encode(
            bytes(b[0] if isinstance(b, bytes) else b for b in value.byte_array_value)
        ).decode("ascii")
        out["type"] = "byte_array"
    elif t == ParameterType.PARAMETER_BOOL_ARRAY:
        out["value"] = [bool(v) for v in value.bool_array_value]
    elif t == ParameterType.PARAMETER_INTEGER_ARRAY:
        out["value"] = [int(v) for v in value.integer_array_value]
    elif t == ParameterType.PARAMETER_DOUBLE_ARRAY:
        out["value"] = [_json_float(v) for v in value.double_array_value]
        out["type"] = "float64_array"
    elif t == ParameterType.PARAMETER_STRING_ARRAY:
        out["value"] = list(value.string_array_value)
    return out  # PARAMETER_NOT_SET: no value


def _json_float(v: float):
    # JSON has no NaN or infinity; a node may hold one (a number field left unset): say so
    return float(v) if math.isfinite(v) else str(v)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return _is_int(v) or isinstance(v, float)


def from_ws(entry: dict, current_type: int | None = None) -> ParameterValue:
    """
    Return the ParameterValue a client's ``setParameters`` entry asks for.

    ``current_type`` (a ParameterType) is the parameter's type on its node, if known: a
    whole number sent for a double parameter without a type hint stays a double (the
    panel cannot tell 2 from 2.0).

    Raises
    ------
    ProtocolError
        A value no ROS parameter type holds (mixed arrays, objects, bad base64, ...).

    """
    value, hint, name = entry.get("value"), entry.get("type"), entry.get("name", "?")
    out = ParameterValue()
    if value is None:
        out.type = ParameterType.PARAMETER_NOT_SET
        return out
    if hint == "byte_array":
        if not isinstance(value, str):
            raise ProtocolError(f"{name}: a byte_array value must be a base64 string")
        try:
            out.byte_array_value = [bytes([b]) for b in base64.b64decode(value, validate=True)]
        except (binascii.Error, ValueError):
            raise ProtocolError(f"{name}: byte_array value is not valid base64") from None
        out.type = ParameterType.PARAMETER_BYTE_ARRAY
        return out
    wants_double = hint == "float64" or (
        hint is None and current_type == ParameterType.PARAMETER_DOUBLE
    )
    wants_doubles = hint == "float64_array" or (
        hint is None and current_type == ParameterType.PARAMETER_DOUBLE_ARRAY
    )
    if hint not in (None, "float64", "float64_array"):
        raise ProtocolError(f"{name}: unknown parameter type hint {hint!r}")
    if isinstance(value, bool):
        out.type, out.bool_value = ParameterType.PARAMETER_BOOL, value
    elif _is_number(value):
        if wants_double or isinstance(value, float):
            out.type, out.double_value = ParameterType.PARAMETER_DOUBLE, float(value)
        else:
            out.type, out.integer_value = ParameterType.PARAMETER_INTEGER, value
    elif isinstance(value, str):
        out.type, out.string_value = ParameterType.PARAMETER_STRING, value
    elif isinstance(value, list):
        if all(isinstance(v, bool) for v in value) and value:
            out.type, out.bool_array_value = ParameterType.PARAMETER_BOOL_ARRAY, value
        elif all(_is_number(v) for v in value):
            if (
                wants_doubles
                or any(isinstance(v, float) for v in value)
                or (not value and current_type == ParameterType.PARAMETER_DOUBLE_ARRAY)
            ):
                out.type = ParameterType.PARAMETER_DOUBLE_ARRAY
                out.double_array_value = [float(v) for v in value]
            else:
                out.type, out.integer_array_value = ParameterType.PARAMETER_INTEGER_ARRAY, value
        elif all(isinstance(v, str) for v in value):
            out.type, out.string_array_value = ParameterType.PARAMETER_STRING_ARRAY, value
        else:
            raise ProtocolError(
                f"{name}: an array parameter must hold one type (bools, numbers " "or strings)"
            )
    else:
        raise ProtocolError(f"{name}: a ROS parameter cannot hold {type(value).__name__} values")
    return out
