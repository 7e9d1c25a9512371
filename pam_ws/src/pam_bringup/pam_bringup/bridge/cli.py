"""`pam bridge [--port 8765] [--host 127.0.0.1] [--topics T...] [--allow-publish T...]`.

Runs the ``bridge`` node in this process (as ``ros2 run pam_bringup bridge`` with the
options turned into ``--ros-args -p`` parameters); ``--ros-args ...`` at the end pass
through (a namespace, a remap, ``--params-file``). SIGINT/SIGTERM stop it.
"""

from __future__ import annotations

import argparse
import json
import sys

from pam_bringup.bridge.settings import (
    DEFAULT_ALLOW_PUBLISH,
    DEFAULT_HOST,
    DEFAULT_PORT,
    PARAMETERS,
)

EPILOG = """\
Open Foxglove (app or web), "Open connection", "Foxglove WebSocket", ws://localhost:PORT,
and import the layout share/pam_bringup/foxglove/pam_rig_layout.json. Other machines: the
WebSocket has no authentication, so keep --host 127.0.0.1 and tunnel,
  ssh -N -L 8765:localhost:8765 user@rig-host
then open ws://localhost:8765 there; or serve wss:// with --tls-cert/--tls-key.
"""


def layout_path() -> str:
    """Where the shipped Foxglove layout is installed (the source tree's copy without a build)."""
    from pathlib import Path

    try:
        from ament_index_python.packages import get_package_share_directory

        return str(
            Path(get_package_share_directory("pam_bringup")) / "foxglove" / "pam_rig_layout.json"
        )
    except (ImportError, LookupError, ValueError):
        return str(Path(__file__).resolve().parents[2] / "foxglove" / "pam_rig_layout.json")


def build_parser(prog: str = "pam bridge") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=prog,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Live Foxglove WebSocket server for the ROS graph (foxglove.sdk.v1 and "
        "foxglove.websocket.v1 clients), with the arm in 3D.",
    )
    parser.add_argument(
        "--port",
        type=int,
        default=DEFAULT_PORT,
        help=f"TCP port (default {DEFAULT_PORT}; 0: any free port)",
    )
    parser.add_argument(
        "--host",
        default=DEFAULT_HOST,
        help=f"address to bind (default {DEFAULT_HOST}: this machine only)",
    )
    parser.add_argument(
        "--topics",
        nargs="+",
        metavar="T",
        default=[],
        help="offer only these topics (names or shell patterns; default all)",
    )
    parser.add_argument(
        "--allow-publish",
        nargs="+",
        metavar="T",
        default=[],
        help=f"topics clients may publish to, besides /{DEFAULT_ALLOW_PUBLISH}",
    )
    parser.add_argument(
        "--queue-depth",
        type=int,
        default=PARAMETERS["queue_depth"],
        help="messages queued per client before the oldest is dropped "
        f"(default {PARAMETERS['queue_depth']})",
    )
    parser.add_argument(
        "--params-file",
        default="",
        metavar="SET",
        help="pam_model parameter set for the URDF (default rig_default)",
    )
    parser.add_argument(
        "--tls-cert", default="", metavar="PEM", help="serve wss:// with this certificate"
    )
    parser.add_argument("--tls-key", default="", metavar="PEM", help="... and this private key")
    return parser


def _param(name: str, value) -> list[str]:
    # JSON strings are YAML double-quoted scalars: "127.0.0.1" or "::" stay strings
    text = json.dumps(value) if isinstance(value, str) else str(value)
    return ["-p", f"{name}:={text}"]


def ros_arguments(args: argparse.Namespace) -> list[str]:
    out = ["--ros-args"]
    out += _param("port", args.port) + _param("host", args.host)
    if args.topics:
        out += _param("topics", " ".join(args.topics))
    if args.allow_publish:
        out += _param("allow_publish", " ".join([DEFAULT_ALLOW_PUBLISH, *args.allow_publish]))
    out += _param("queue_depth", args.queue_depth)
    if args.params_file:
        out += _param("params_file", args.params_file)
    if args.tls_cert or args.tls_key:
        out += _param("tls_certfile", args.tls_cert) + _param("tls_keyfile", args.tls_key)
    return out


def main(argv: list[str] | None = None, prog: str = "pam bridge") -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    passthrough = []
    if "--ros-args" in argv:
        cut = argv.index("--ros-args")
        argv, passthrough = argv[:cut], argv[cut + 1 :]
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    if not 0 <= args.port <= 65535:
        parser.error(f"--port must be 0..65535, got {args.port}")
    if args.queue_depth < 1:
        parser.error(f"--queue-depth must be >= 1, got {args.queue_depth}")
    if bool(args.tls_cert) != bool(args.tls_key):
        parser.error("TLS needs both --tls-cert and --tls-key")
    from pam_bringup.bridge.node import BridgeNode
    from pam_ros.node_main import run_node

    print(
        f"[bridge] Foxglove: Open connection, Foxglove WebSocket, "
        f"ws://localhost:{args.port or 'PORT'}; "
        f"layout: {layout_path()}",
        flush=True,
    )
    return run_node(BridgeNode, args=["pam_bridge", *ros_arguments(args), *passthrough])


if __name__ == "__main__":
    sys.exit(main())
