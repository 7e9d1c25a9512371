"""The bridge's settings: one frozen dataclass, read once from the node's parameters.

Lists (``topics``, ``allow_publish``) are strings of names separated by spaces or
commas, so that ``-p topics:="/joint_states /tracker/*"`` works with the project's
parameter helper; ``pam bridge --topics A B`` joins them. Topic names may be relative
(resolved in the node's namespace) and ``topics`` entries may be shell-style patterns.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from pam_ros.node_main import ParameterError

DEFAULT_PORT = 8765
DEFAULT_HOST = "127.0.0.1"
DEFAULT_ALLOW_PUBLISH = "tracker/joint_trajectory"

# name -> default; the default's type is the parameter's type (pam_ros.parameters)
PARAMETERS = {
    "port": DEFAULT_PORT,
    "host": DEFAULT_HOST,
    "topics": "",
    "allow_publish": DEFAULT_ALLOW_PUBLISH,
    "queue_depth": 256,
    "batch_period": 0.005,
    "transform_rate": 50.0,
    "discovery_period": 0.5,
    "parameter_timeout": 2.0,
    "params_file": "",
    "frame_prefix": "",
    "tls_certfile": "",
    "tls_keyfile": "",
}

DESCRIPTIONS = {
    "port": "TCP port of the WebSocket server (0: any free port, printed at start)",
    "host": "address to bind; 127.0.0.1 keeps it on this machine (the WebSocket has no "
    "authentication: reach it through an SSH tunnel or TLS)",
    "topics": "topics to offer, names or shell patterns separated by spaces (empty: all)",
    "allow_publish": "topics clients may publish to, separated by spaces",
    "queue_depth": "messages queued per client before the oldest is dropped",
    "batch_period": "s between the bridge's takes from its ROS subscriptions",
    "transform_rate": "Hz, at most, of the arm's frame transforms and muscle scene",
    "discovery_period": "s between looks at the graph for topics that came or went",
    "parameter_timeout": "s to wait for a node's parameter services",
    "params_file": "pam_model parameter set (name or path) the URDF is generated from",
    "frame_prefix": "prefix of the URDF's frame names (e.g. 'left/' for a second rig)",
    "tls_certfile": "PEM certificate: serve wss:// instead of ws:// (with tls_keyfile)",
    "tls_keyfile": "PEM private key of tls_certfile",
}

_SPLIT = re.compile(r"[\s,]+")


def split_names(text: str) -> tuple[str, ...]:
    """``"a, b  c"`` -> ``("a", "b", "c")``."""
    return tuple(part for part in _SPLIT.split(text.strip()) if part)


@dataclass(frozen=True)
class BridgeSettings:
    """The bridge's configuration (see ``DESCRIPTIONS`` for each field)."""

    port: int = DEFAULT_PORT
    host: str = DEFAULT_HOST
    topics: tuple[str, ...] = ()
    allow_publish: tuple[str, ...] = (DEFAULT_ALLOW_PUBLISH,)
    queue_depth: int = 256
    batch_period: float = 0.005
    transform_rate: float = 50.0
    discovery_period: float = 0.5
    parameter_timeout: float = 2.0
    params_file: str = ""
    frame_prefix: str = ""
    tls_certfile: str = ""
    tls_keyfile: str = ""

    @property
    def tls(self) -> bool:
        return bool(self.tls_certfile)


def settings_from_parameters(cfg: dict) -> BridgeSettings:
    """BridgeSettings from the parameter values; ParameterError names a bad one."""
    if not 0 <= cfg["port"] <= 65535:
        raise ParameterError(f"port must be 0..65535, got {cfg['port']}")
    if not cfg["host"].strip():
        raise ParameterError("host must name an address to bind, e.g. 127.0.0.1")
    if cfg["queue_depth"] < 1:
        raise ParameterError(f"queue_depth must be >= 1, got {cfg['queue_depth']}")
    for name in ("batch_period",):
        if not 0.0 <= cfg[name] <= 1.0:
            raise ParameterError(f"{name} must be 0..1 s, got {cfg[name]!r}")
    for name in ("transform_rate", "discovery_period", "parameter_timeout"):
        if not (math.isfinite(cfg[name]) and cfg[name] > 0.0):
            raise ParameterError(f"{name} must be > 0, got {cfg[name]!r}")
    if bool(cfg["tls_certfile"]) != bool(cfg["tls_keyfile"]):
        raise ParameterError("TLS needs both tls_certfile and tls_keyfile")
    return BridgeSettings(
        port=cfg["port"],
        host=cfg["host"].strip(),
        topics=split_names(cfg["topics"]),
        allow_publish=split_names(cfg["allow_publish"]),
        queue_depth=cfg["queue_depth"],
        batch_period=cfg["batch_period"],
        transform_rate=cfg["transform_rate"],
        discovery_period=cfg["discovery_period"],
        parameter_timeout=cfg["parameter_timeout"],
        params_file=cfg["params_file"],
        frame_prefix=cfg["frame_prefix"],
        tls_certfile=cfg["tls_certfile"],
        tls_keyfile=cfg["tls_keyfile"],
    )
