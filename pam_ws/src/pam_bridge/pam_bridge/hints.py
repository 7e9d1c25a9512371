"""What the bridge tells the person who started it: the URL to open and the layout to import."""

from __future__ import annotations

import socket
from pathlib import Path

from pam_bridge import auth


def layout_path() -> str:
    """Where the shipped Foxglove layout is installed (the source tree's copy without a build)."""
    try:
        from ament_index_python.packages import get_package_share_directory

        share = Path(get_package_share_directory("pam_bringup"))
    except (ImportError, LookupError, ValueError):
        share = Path(__file__).resolve().parents[2] / "pam_bringup"
    return str(share / "foxglove" / "pam_rig_layout.json")


def viewer_host(host: str) -> str:
    """Return the name that reaches a server bound to ``host`` (``0.0.0.0``: this host's)."""
    if auth.is_loopback(host):
        return "localhost"
    if host in ("0.0.0.0", "::"):
        return socket.gethostname()
    return host


def open_hint(scheme: str, host: str, port: int, token: str | None) -> str:
    """
    Return the line that says how to watch: Foxglove's "Open connection" and the URL.

    Parameters
    ----------
    scheme : str
        ``ws`` or ``wss``.
    host : str
        The bound address.
    port : int
        The bound port.
    token : str or None
        The generated token, shown in the URL; None when there is none, or when the user gave
        the token file (then the URL names where the token goes, not the token).

    """
    name = viewer_host(host)
    if token is not None:
        url = auth.url_with_token(scheme, name, port, token)
    else:
        url = f"{scheme}://{name}:{port}"
    return (f"[bridge] Foxglove: Open connection, Foxglove WebSocket, {url}; "
            f"layout: {layout_path()}")
