"""
Message definitions in rosbag2's ``ros2msg`` schema form, read from installed ``.msg`` files.

rosbag2 (Jazzy) stores, for each topic type, the type's own ``.msg`` text
followed by the text of every type it depends on, each introduced by a line of
80 ``=`` and a ``MSG: pkg/Type`` header. Foxglove's ``mcap_ros2`` decoder and
``ros2 bag play`` both parse that form. The ``.msg`` files are found through the
ament index (``share/<pkg>/msg/<Type>.msg`` under each prefix of
``AMENT_PREFIX_PATH``), falling back to the running interpreter's prefix, which
is an ament prefix in this project's venv.
"""
from __future__ import annotations

import os
import re
import sys
from functools import lru_cache
from pathlib import Path

SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
SEPARATOR = "=" * 80

PRIMITIVE_TYPES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
})

_ARRAY_SUFFIX = re.compile(r"\[[^\]]*\]$")
_STRING_BOUND = re.compile(r"^(w?string)<=\d+$")


class DefinitionNotFound(LookupError):
    """No ``.msg`` file for a type under any ament prefix."""


def split_type_name(type_name: str) -> tuple[str, str]:
    """
    ``(package, Type)`` of ``pkg/msg/Type`` or ``pkg/Type``.

    Raises
    ------
    ValueError
        When the name has neither form.

    """
    parts = type_name.split("/")
    if len(parts) == 3 and parts[1] == "msg" and parts[0] and parts[2]:
        return parts[0], parts[2]
    if len(parts) == 2 and all(parts):
        return parts[0], parts[1]
    raise ValueError(f"not a message type name: {type_name!r} (expected pkg/msg/Type)")


def ament_prefixes() -> list[Path]:
    """Install prefixes to search, in ``AMENT_PREFIX_PATH`` order, then ``sys.prefix``."""
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(Path(sys.prefix))
    return prefixes


def find_msg_file(package: str, type_name: str, prefixes: list[Path] | None = None) -> Path:
    """Path of ``share/<package>/msg/<type_name>.msg`` under the first prefix that has it."""
    for prefix in prefixes if prefixes is not None else ament_prefixes():
        candidate = prefix / "share" / package / "msg" / f"{type_name}.msg"
        if candidate.is_file():
            return candidate
    raise DefinitionNotFound(f"no message definition share/{package}/msg/{type_name}.msg under "
                             f"AMENT_PREFIX_PATH or {sys.prefix}")


def field_dependencies(msg_text: str, package: str) -> list[str]:
    """
    Non-primitive field types of a ``.msg`` text, as ``pkg/Type``, in order of first use.

    Constants (``uint8 OK=0``) are skipped; arrays (``T[]``, ``T[3]``, ``T[<=3]``)
    and bounded strings are reduced to their element type; an unqualified type
    belongs to ``package``, except ``Header``, which means ``std_msgs/Header``.
    """
    found: list[str] = []
    for raw_line in msg_text.splitlines():
        line = raw_line.split("#", 1)[0].strip()
        if not line:
            continue
        tokens = line.split()
        if len(tokens) < 2:
            continue
        field_type = _ARRAY_SUFFIX.sub("", tokens[0])
        if "=" in tokens[1] or (len(tokens) > 2 and tokens[2].startswith("=")):
            continue  # a constant: always a primitive type
        field_type = _STRING_BOUND.sub(r"\1", field_type)
        if field_type in PRIMITIVE_TYPES:
            continue
        if "/" in field_type:
            dep_pkg, dep_type = split_type_name(field_type)
        elif field_type == "Header":
            dep_pkg, dep_type = "std_msgs", "Header"
        else:
            dep_pkg, dep_type = package, field_type
        name = f"{dep_pkg}/{dep_type}"
        if name not in found:
            found.append(name)
    return found


@lru_cache(maxsize=None)
def _full_definition(type_name: str, prefixes: tuple[Path, ...]) -> str:
    package, name = split_type_name(type_name)
    root_text = find_msg_file(package, name, list(prefixes)).read_text()
    parts = [root_text.rstrip("\n")]
    # Breadth-first over dependencies, each written once, as rosbag2 does.
    queue = field_dependencies(root_text, package)
    seen = {f"{package}/{name}"}
    while queue:
        dep = queue.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        dep_pkg, dep_name = split_type_name(dep)
        text = find_msg_file(dep_pkg, dep_name, list(prefixes)).read_text()
        parts.append(f"{SEPARATOR}\nMSG: {dep}\n{text.rstrip(chr(10))}")
        queue.extend(d for d in field_dependencies(text, dep_pkg) if d not in seen)
    return "\n".join(parts) + "\n"


def message_definition(type_name: str, prefixes: list[Path] | None = None) -> str:
    """
    Build the full ``ros2msg`` schema text of ``pkg/msg/Type`` with all dependent definitions.

    Raises
    ------
    DefinitionNotFound
        When the type's or a dependency's ``.msg`` file is not installed.

    """
    return _full_definition(type_name,
                            tuple(prefixes if prefixes is not None else ament_prefixes()))


def full_type_name(type_name: str) -> str:
    """``pkg/msg/Type`` (the schema name rosbag2 writes) for ``pkg/Type`` or ``pkg/msg/Type``."""
    package, name = split_type_name(type_name)
    return f"{package}/msg/{name}"
