"""
Fill a ROS message from YAML values, as `ros2 topic pub` does.

``fill_message(msg, values)`` uses rosidl_runtime_py's ``set_message_fields``
when it is installed (a ROS install) and this module's own otherwise (it is
not installable from PyPI). Both take what ``yaml.safe_load`` gives for a
``ros2 topic pub`` argument: a mapping of field names to values, nested
mappings for nested messages, lists for arrays, strings that convert
(``'2.0e5'``, which YAML 1.1 reads as a string, is a float for a float64
field), ``auto`` for a ``std_msgs/Header`` and ``now`` for a
``builtin_interfaces/Time`` (stamped anew at each publish).
"""
from __future__ import annotations

import array
import re
from collections.abc import Mapping
from typing import Callable

import numpy
import yaml

from pam_ros.introspection import message_class, type_name_of
from pam_ros.yaml_format import is_message

_SEQUENCE = re.compile(r"^sequence<(?P<type>[^,>]+)(?:, ?\d+)?>$")
_ARRAY = re.compile(r"^(?P<type>[^\[]+)\[(?P<size>\d+)\]$")
_BOUNDED_STRING = re.compile(r"^w?string<\d+>$")


class FieldError(ValueError):
    """The values do not fit the message; the message names the field and why."""


def parse_values(text: str):
    """
    Return the mapping a `ros2 topic pub` VALUES argument holds.

    Accepts YAML (``fluid_pressure: 2.0e5``) and flow or Python-dict-like text
    (``{fluid_pressure: 2.0e5}``, ``{'data': 1.0}``); an empty text is ``{}``.

    Raises
    ------
    FieldError
        When the text is not YAML or not a mapping.

    """
    try:
        values = yaml.safe_load(text) if text.strip() else {}
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise FieldError(f"values are not valid YAML{where}: {problem}") from None
    if values is None:
        values = {}
    if not isinstance(values, Mapping):
        raise FieldError(f"values must be a mapping of field names to values, such as "
                         f"'{{data: 1.0}}', got {text!r}")
    return values


def fill_message(msg, values: Mapping) -> Callable[[object], None]:
    """
    Set the fields of ``msg`` from ``values``; return the re-stamp to call before each publish.

    Parameters
    ----------
    msg
        A message instance, changed in place.
    values : mapping
        Field names to values, as :func:`parse_values` returns them.

    Returns
    -------
    callable
        ``restamp(now)`` with ``now`` a ``builtin_interfaces/Time``: sets every field given
        as ``auto`` (a Header) or ``now`` (a Time) to it.

    Raises
    ------
    FieldError
        For an unknown field or a value that does not convert to the field's type.

    """
    try:  # optional: a ROS install has rosidl_runtime_py, the venv not (then our own filler)
        from rosidl_runtime_py.set_message import set_message_fields
    except ImportError:
        stamps: list[Callable] = []
        _fill(msg, values, "", stamps)
    else:
        try:
            stamps = set_message_fields(msg, values, expand_header_auto=True,
                                        expand_time_now=True) or []
        except (AttributeError, TypeError, ValueError, AssertionError) as exc:
            raise FieldError(str(exc)) from None

    def restamp(now) -> None:
        for stamp in stamps:
            stamp(now)
    return restamp


def _fill(msg, values, path: str, stamps: list) -> None:
    if not isinstance(values, Mapping):
        raise FieldError(f"{path or type_name_of(msg)}: expected a mapping of field names, "
                         f"got {values!r}")
    fields = msg.get_fields_and_field_types()
    for name, value in values.items():
        where = f"{path}.{name}" if path else str(name)
        if name not in fields:
            raise FieldError(f"{type_name_of(msg)} has no field {name!r} "
                             f"(its fields: {', '.join(fields)})")
        converted = _convert(getattr(msg, name), fields[name], value, where, stamps, msg, name)
        if converted is _STAMPED:
            continue
        try:
            setattr(msg, name, converted)
        except (AssertionError, TypeError, ValueError) as exc:
            raise FieldError(f"field '{where}': {exc}") from None


_STAMPED = object()  # the field is set at each publish


def _convert(current, field_type: str, value, where: str, stamps: list, owner, name: str):
    if is_message(current):
        kind = type_name_of(current)
        if (value == "auto" and kind == "std_msgs/msg/Header") or \
                (value == "now" and kind == "builtin_interfaces/msg/Time"):
            def stamp(now, owner=owner, name=name, header=value == "auto"):
                if header:
                    getattr(owner, name).stamp = now
                else:
                    setattr(owner, name, now)
            stamps.append(stamp)
            return _STAMPED
        nested = type(current)()
        _fill(nested, value, where, stamps)
        return nested
    element = _element_type(field_type)
    if element is not None and "/" in element:     # an array of messages
        if not isinstance(value, (list, tuple)):
            raise FieldError(f"field '{where}': expected a list, got {value!r}")
        element_class = message_class(element)
        items = []
        for index, item in enumerate(value):
            nested = element_class()
            _fill(nested, item, f"{where}[{index}]", stamps)
            items.append(nested)
        return items
    if element is not None:
        if not isinstance(value, (list, tuple)):
            raise FieldError(f"field '{where}': expected a list for {field_type}, got {value!r}")
        return [_scalar(element, item, f"{where}[{index}]") for index, item in enumerate(value)] \
            if not isinstance(current, (array.array, numpy.ndarray)) else \
            _typed_array(current, element, value, where)
    return _scalar(field_type, value, where)


def _typed_array(current, element: str, value, where: str):
    items = [_scalar(element, item, f"{where}[{index}]") for index, item in enumerate(value)]
    if isinstance(current, numpy.ndarray):
        return numpy.array(items, dtype=current.dtype)
    return array.array(current.typecode, items)


def _element_type(field_type: str) -> str | None:
    for pattern in (_SEQUENCE, _ARRAY):
        match = pattern.match(field_type)
        if match:
            return match.group("type")
    return None


def _scalar(field_type: str, value, where: str):
    """Return ``value`` as the Python value of a primitive field of ``field_type``."""
    try:
        if field_type == "boolean":
            if isinstance(value, bool):
                return value
            if isinstance(value, str) and value.lower() in ("true", "false"):
                return value.lower() == "true"
            raise ValueError(f"expected true or false, got {value!r}")
        if field_type in ("float", "double"):
            if isinstance(value, bool):
                raise ValueError(f"expected a number, got {value!r}")
            return float(value)
        if field_type in ("byte", "octet"):
            if isinstance(value, str) and len(value) == 1:
                return value.encode("latin-1")
            if isinstance(value, int) and not isinstance(value, bool):
                return bytes([value])
            raise ValueError(f"expected a byte (0..255 or one character), got {value!r}")
        if field_type == "char":
            return ord(value) if isinstance(value, str) and len(value) == 1 else _integer(value)
        if field_type in ("string", "wstring") or _BOUNDED_STRING.match(field_type):
            return value if isinstance(value, str) else str(value)
        return _integer(value)
    except (ValueError, TypeError) as exc:
        raise FieldError(f"field '{where}' ({field_type}): {exc}") from None


def _integer(value) -> int:
    if isinstance(value, bool):
        raise ValueError(f"expected an integer, got {value!r}")
    if isinstance(value, float):
        if not value.is_integer():
            raise ValueError(f"expected an integer, got {value!r}")
        return int(value)
    return int(value)
