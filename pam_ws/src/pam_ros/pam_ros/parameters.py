"""Node parameters: declare with a default, check the type, one clear error (ParameterError)."""
from __future__ import annotations

from rcl_interfaces.msg import ParameterDescriptor

import math

from pam_ros.node_main import ParameterError

# Dynamically typed so that `-p payload:=1` (an int) is accepted for a float; typed_parameter() checks.
DYNAMIC = ParameterDescriptor(dynamic_typing=True)


def typed_parameter(name: str, value, default):
    """``value`` with the type of ``default`` (ints accepted for floats), else ParameterError naming it."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ParameterError(f"{name} must be true or false, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{name} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ParameterError(f"{name} must be finite, got {value!r}")
        return float(value)
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterError(f"{name} must be an integer, got {value!r}")
        return value
    if not isinstance(value, str):
        raise ParameterError(f"{name} must be a string, got {value!r}")
    return value


def read_parameters(node, defaults: dict) -> dict:
    """Declare every parameter of ``defaults`` on ``node`` and return the checked values."""
    return {name: typed_parameter(name, node.declare_parameter(name, default, DYNAMIC).value, default)
            for name, default in defaults.items()}
