"""Message types by name, without rosidl_runtime_py (not installable here)."""
from __future__ import annotations

import importlib


def message_class(type_name: str):
    """
    Import and return the Python class of ``pkg/msg/Type`` (or ``pkg/Type``).

    Raises LookupError with the reason when the package or type is not installed.
    """
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise LookupError(f"not a message type name: {type_name!r} (expected pkg/msg/Type)")
    package, kind, name = parts
    try:
        module = importlib.import_module(f"{package}.{kind}")
    except ImportError as exc:
        raise LookupError(f"message package {package!r} is not installed: {exc}") from None
    try:
        return getattr(module, name)
    except AttributeError:
        raise LookupError(f"{package}/{kind} has no type {name!r}") from None


def type_name_of(msg_or_class) -> str:
    """``pkg/msg/Type`` for a message instance or class."""
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    package = cls.__module__.split(".")[0]
    return f"{package}/msg/{cls.__name__}"
