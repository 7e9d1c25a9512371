r"""
ROS messages as YAML, formatted like `ros2 topic echo` (rosidl_runtime_py does not install here).

Fields come in ``.msg`` order from ``get_fields_and_field_types()``; nested
messages become indented mappings, arrays and sequences YAML lists, ``byte`` and
``octet`` values characters (so a diagnostic level prints as ``"\0"``), exactly
as rosidl_runtime_py's ``message_to_yaml`` does with PyYAML.
"""
from __future__ import annotations

import array
import re
import sys

import numpy
import yaml

_ARRAY_FIELD = re.compile(r"^(?P<type>.+)\[(?P<size>\d+)\]$")  # fixed-size: 'double[3]'
# 'sequence<double>', bounded ones too
_SEQUENCE_FIELD = re.compile(r"^sequence<(?P<type>[^,>]+)(?:, ?\d+)?>$")


def is_message(value) -> bool:
    """Tell whether ``value`` is an instance of a generated ROS message class."""
    return hasattr(value, "get_fields_and_field_types") and not isinstance(value, type)


def message_to_dict(msg, truncate_length: int | None = None, no_arr: bool = False,
                    no_str: bool = False) -> dict:
    """
    Convert a message to plain Python values in field order (dicts, lists, numbers, ...).

    Parameters
    ----------
    msg
        Any generated ROS 2 message instance.
    truncate_length
        Strings and sequences longer than this are cut and end with ``'...'``.
    no_arr, no_str
        Replace arrays / strings by a short description, like ``ros2 topic echo --no-arr``.

    """
    if not is_message(msg):
        raise TypeError(f"not a ROS message: {type(msg).__name__}")
    return {
        name: _convert(getattr(msg, name), field_type, truncate_length, no_arr, no_str)
        for name, field_type in msg.get_fields_and_field_types().items()
    }


def message_to_yaml(msg, truncate_length: int | None = None, no_arr: bool = False,
                    no_str: bool = False) -> str:
    """Format a message as `ros2 topic echo` does: one YAML document, a final newline, no ---."""
    return yaml.dump(message_to_dict(msg, truncate_length, no_arr, no_str),
                     Dumper=yaml.SafeDumper, sort_keys=False, allow_unicode=True,
                     width=sys.maxsize, default_flow_style=False)


def _convert(value, field_type: str, truncate_length, no_arr, no_str):
    if isinstance(value, (bytes, bytearray)):
        chars = "".join(chr(c) for c in value)
        return _truncate_text(chars, truncate_length)
    if isinstance(value, str):
        if no_str:
            return f"<string length: <{len(value)}>>"
        return _truncate_text(value, truncate_length)
    if isinstance(value, (list, tuple, array.array, numpy.ndarray)):
        if no_arr and len(value) > 0:
            return _describe_array(value, field_type)
        element_type = _element_type(field_type)
        items = list(value)
        truncated = truncate_length is not None and len(items) > truncate_length
        if truncated:
            items = items[:truncate_length]
        converted = [_convert(item, element_type, truncate_length, no_arr, no_str)
                     for item in items]
        return converted + ["..."] if truncated else converted
    if is_message(value):
        return message_to_dict(value, truncate_length, no_arr, no_str)
    if isinstance(value, numpy.generic):  # elements of fixed-size numpy arrays
        return value.item()
    return value


def _truncate_text(text: str, truncate_length):
    if truncate_length is not None and len(text) > truncate_length:
        return text[:truncate_length] + "..."
    return text


def _element_type(field_type: str) -> str:
    for pattern in (_SEQUENCE_FIELD, _ARRAY_FIELD):
        match = pattern.match(field_type)
        if match:
            return match.group("type")
    return field_type


def _describe_array(value, field_type: str) -> str:
    match = _ARRAY_FIELD.match(field_type)
    if match:
        return f"<array type: {match.group('type')}[{len(value)}]>"
    return f"<sequence type: {_element_type(field_type)}, length: {len(value)}>"
