"""
Run ``pam bridge [--port 8765] [--host 127.0.0.1] [--topics T...] [--allow-publish T...]``.

Runs the ``bridge`` node in this process (as ``ros2 run pam_bridge bridge``). Each option
is one of the node's settings (``settings.BridgeSettings``): its type, check, default and
help text come from that declaration, and the options given become ``--ros-args -p``
parameters (options left out leave the node's defaults, or a params file, in charge);
``--ros-args ...`` at the end pass through (a namespace, a remap, ``--params-file``, any
other parameter). SIGINT/SIGTERM stop it.
"""

from __future__ import annotations

import argparse
import json
import re
import sys

from pam_core.settings import SettingError, build, help_text, spec_of
from pam_bridge.hints import check_bind
from pam_bridge.settings import BridgeSettings

EPILOG = """\
Open Foxglove (app or web), "Open connection", "Foxglove WebSocket", ws://localhost:PORT,
and import the layout share/pam_bringup/foxglove/pam_rig_layout.json. Other machines: keep
--host 127.0.0.1 and tunnel,
  ssh -N -L 8765:localhost:8765 user@rig-host
then open ws://localhost:8765 there; or bind beyond localhost with a token (--token-file
FILE; without one the bridge generates a token and prints the URL to open, ?token=...) and
serve wss:// with --tls-cert/--tls-key: the token keeps out whoever does not hold it, TLS
keeps the token and the data from whoever reads the wire.

Each option above sets one parameter (--tls-cert: tls_certfile, --model-set: params_file);
--params-file FILE is a ROS parameter file, as everywhere; the other parameters go after
--ros-args, e.g.
  pam bridge --ros-args -p transform_rate:=20.0
"""

# setting -> (option, metavar); lists take one or more values
OPTIONS = {
    "port": ("--port", "PORT"),
    "host": ("--host", "ADDRESS"),
    "topics": ("--topics", "T"),
    "allow_publish": ("--allow-publish", "T"),
    "queue_depth": ("--queue-depth", "N"),
    "params_file": ("--model-set", "SET"),
    "tls_certfile": ("--tls-cert", "PEM"),
    "tls_keyfile": ("--tls-key", "PEM"),
    "token_file": ("--token-file", "FILE"),
}
ADDED = ("allow_publish",)  # options that add to the setting's default rather than replace it
_PARSE = {"int": int, "float": float, "str": str, "str_list": str}


def _with_options(text: str) -> str:
    """``text`` with the settings' names (``tls_keyfile``) given as their options."""
    for name, (option, _) in OPTIONS.items():
        if "_" in name:  # 'port' and 'host' are words too
            text = re.sub(rf"\b{name}\b", option, text)
    return text


def _value_type(name: str):
    """Parse one option value as the setting's type and check it against its spec."""
    spec = spec_of(BridgeSettings, name)
    parse = _PARSE[spec.kind]

    def convert(text: str):
        try:
            value = parse(text)
        except ValueError:
            what = "an integer" if spec.kind == "int" else "a number"
            raise argparse.ArgumentTypeError(f"{name} must be {what}, got {text!r}") from None
        if spec.kind != "str_list":
            try:
                spec.check(value)
            except SettingError as exc:
                raise argparse.ArgumentTypeError(str(exc)) from None
        return value

    convert.__name__ = spec.kind  # what argparse names in its own messages
    return convert


def _help(name: str) -> str:
    spec = spec_of(BridgeSettings, name)
    default = spec.default
    if spec.default_note:
        shown = spec.default_note
    elif isinstance(default, tuple):
        shown = " ".join(default)
    else:
        shown = repr(default) if isinstance(default, str) else f"{default:g}"
    text = _with_options(spec.description)
    if spec.constraint_text():
        text += f" Range {spec.constraint_text()}{' ' + spec.unit if spec.unit else ''}."
    if name in ADDED:
        return text + f" Added to the default, {shown}."
    return text + f" Default {shown}."


def build_parser(prog: str = "pam bridge") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=prog,
        epilog=EPILOG + "\n" + help_text(BridgeSettings, "bridge"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Live Foxglove WebSocket server for the ROS graph (foxglove.sdk.v1 and "
        "foxglove.websocket.v1 clients), with the arm in 3D.",
    )
    for name, (option, metavar) in OPTIONS.items():
        is_list = spec_of(BridgeSettings, name).kind == "str_list"
        parser.add_argument(option, dest=name, type=_value_type(name), metavar=metavar,
                            nargs="+" if is_list else None, default=argparse.SUPPRESS,
                            help=_help(name).replace("%", "%%"))
    parser.add_argument("--params-file", dest="ros_params_files", action="append", default=[],
                        metavar="FILE", help="ROS parameter file (node name or /** -> "
                        "ros__parameters), as --ros-args --params-file FILE; repeatable.")
    return parser


def settings_values(args: argparse.Namespace) -> dict:
    """Return the settings the options give: {setting name: value}, lists as tuples."""
    values = {}
    for name in OPTIONS:
        if not hasattr(args, name):
            continue
        value = getattr(args, name)
        if isinstance(value, list):
            value = tuple(value)
            if name in ADDED:
                default = spec_of(BridgeSettings, name).default
                value = default + tuple(v for v in value if v not in default)
        values[name] = value
    return values


def _param(name: str, value) -> list[str]:
    # JSON strings and lists of them are YAML flow scalars and sequences: "127.0.0.1" or
    # "::" stay strings, ["/a", "/b/*"] a string array
    text = json.dumps(list(value) if isinstance(value, tuple) else value)
    return ["-p", f"{name}:={text}"]


def ros_arguments(values: dict) -> list[str]:
    """Return ``--ros-args -p name:=value ...`` for the given settings values."""
    out = ["--ros-args"]
    for name, value in values.items():
        out += _param(name, value)
    return out


def _overridden(ros_args: list[str]) -> bool:
    """Tell whether ROS arguments (a params file, ``-p``) may set the address or port."""
    return any(a in ("--params-file", "-p", "--param") for a in ros_args)


def main(argv: list[str] | None = None, prog: str = "pam bridge") -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    passthrough = []
    if "--ros-args" in argv:
        cut = argv.index("--ros-args")
        argv, passthrough = argv[:cut], argv[cut + 1:]
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    values = settings_values(args)
    try:
        settings = build(BridgeSettings, values)  # the rules across settings, before ROS
    except SettingError as exc:  # a rule across settings: say it with the options' names
        parser.error(_with_options(str(exc)))
    # a port in use is said at once, before ROS starts, when the options alone say the
    # address (a params file or -p may say another: then the node's own bind tells)
    if not args.ros_params_files and not _overridden(passthrough):
        problem = check_bind(settings.host, settings.port)
        if problem is not None:
            print(f"[bridge] error: {problem}", file=sys.stderr, flush=True)
            return 2
    # the files first: the options given on the command line win over them
    files = [arg for path in args.ros_params_files for arg in ("--params-file", path)]
    # the node and rclpy: 0.3 s to import, which `pam bridge --help` and a refused bind skip
    from pam_bridge.node import BridgeNode
    from pam_ros.node_main import run_node

    ros_args = ["--ros-args", *files, *ros_arguments(values)[1:], *passthrough]
    return run_node(BridgeNode, args=["pam_bridge", *ros_args])


if __name__ == "__main__":
    sys.exit(main())
