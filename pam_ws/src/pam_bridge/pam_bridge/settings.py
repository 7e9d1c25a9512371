"""
The bridge's settings: one declaration (``pam_core.settings``) for the node and the CLI.

``BridgeSettings`` is the source of every default, unit, range and description: the
node declares it (``pam_ros.parameters.declare_settings``), ``pam run pam_bridge bridge
--help`` prints it, and ``pam bridge``'s options (``cli.py``) take their types, checks,
defaults and help texts from it. Topic names may be relative (resolved in the node's
namespace); ``topics`` entries may be shell-style patterns.

Only ``transform_rate`` is live. The server's address, port, TLS and token are fixed once
it listens; ``allow_publish`` is read-only on purpose: the bridge's own parameters can be
set through its parameters capability, so a live one would let any WebSocket client
widen what clients may publish (the pressure setpoint, say).
"""

from __future__ import annotations

from dataclasses import dataclass

from pam_core.settings import SettingError, setting

ALL_TOPICS = "/*"
DEFAULT_ALLOW_PUBLISH = "tracker/joint_trajectory"


def _positive(default: float, description: str, unit: str, high: float, live: bool = False):
    return setting(default, description, unit=unit, low=0.0, low_open=True, high=high, live=live)


@dataclass(frozen=True)
class BridgeSettings:
    """Parameters of the ``bridge`` node."""

    port: int = setting(
        8765, "TCP port of the WebSocket server (0: any free port, printed at start).",
        low=0, high=65535)
    host: str = setting(
        "127.0.0.1", "Address to bind; 127.0.0.1 keeps the server on this machine. Bound "
        "beyond it without token_file, the bridge generates a token and prints the URL.")
    topics: tuple = setting(
        (ALL_TOPICS,), "Topics to offer: names or shell-style patterns, relative ones in the "
        f"node's namespace ('{ALL_TOPICS}': every topic).")
    allow_publish: tuple = setting(
        (DEFAULT_ALLOW_PUBLISH,), "Topics clients may publish to (relative ones in the node's "
        "namespace).")
    queue_depth: int = setting(
        256, "Messages queued per client before its oldest are dropped (a slow client).",
        low=1, high=100_000)
    batch_period: float = setting(
        0.01, "Time between the take thread's turns: each turn takes every message that came "
        "and writes it to each client in one go (fewer wake-ups, up to this much latency).",
        unit="s", low=0.0, high=1.0)
    transform_rate: float = setting(
        50.0, "Highest rate of the arm's frame transforms and muscle scene; a change acts "
        "from the next transform (at most the 500 Hz of the joint states that drive it).",
        unit="Hz", low=0.1, high=500.0, live=True)
    discovery_period: float = _positive(
        0.5, "Time between looks at the graph for topics that came or went.", "s", 60.0)
    parameter_timeout: float = _positive(
        2.0, "Time to wait for a node's parameter services.", "s", 60.0)
    params_file: str = setting(
        "", "pam_model parameter set (a name or a YAML path) the URDF is generated from.",
        default_note="'': the default set")
    frame_prefix: str = setting(
        "", "Prefix of the URDF's frame names (e.g. 'left/' for a second rig).")
    tls_certfile: str = setting(
        "", "PEM certificate: serve wss:// instead of ws:// (with tls_keyfile).")
    tls_keyfile: str = setting("", "PEM private key of tls_certfile.")
    token_file: str = setting(
        "", "File whose first line is the token a client must present (URL query "
        "?token=..., or an 'Authorization: Bearer' header); others get HTTP 401.",
        default_note="'': none on localhost, generated beyond it")

    def __post_init__(self):
        if not self.host.strip() or self.host != self.host.strip():
            raise SettingError(f"host must name an address to bind, e.g. 127.0.0.1; "
                               f"got {self.host!r}")
        for name in ("topics", "allow_publish"):
            if any(not entry.strip() for entry in getattr(self, name)):
                raise SettingError(f"{name} must not hold empty names; got "
                                   f"{list(getattr(self, name))!r}")
        if bool(self.tls_certfile) != bool(self.tls_keyfile):
            raise SettingError("TLS needs both tls_certfile and tls_keyfile")

    @property
    def tls(self) -> bool:
        return bool(self.tls_certfile)
