"""What the bridge tells the person who started it: the URL to open and the layout to import."""

from __future__ import annotations

import errno
import socket
from pathlib import Path

from pam_bridge import auth


def layout_path() -> str:
    """Where the shipped Foxglove layout is installed (the source tree's copy without a build)."""
    try:  # optional: outside a sourced workspace there is no ament index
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


def bind_problem(host: str, port: int, exc: OSError) -> str:
    """
    Say in the user's terms why the server cannot listen on ``host:port``.

    Parameters
    ----------
    host, port
        The address and port it was to bind.
    exc : OSError
        What binding raised.

    """
    if exc.errno == errno.EADDRINUSE:
        return (f"port {port} is in use on {host} (another bridge or program listens "
                f"there): stop it, or choose another port with --port (port:=N)")
    if exc.errno == errno.EADDRNOTAVAIL:
        return f"cannot listen on {host}: it is not an address of this machine"
    if exc.errno == errno.EACCES:
        return f"port {port} needs privileges on this machine: choose one above 1023"
    if isinstance(exc, socket.gaierror):
        return f"cannot listen on {host}: no such address ({exc.strerror})"
    return f"cannot serve on {host}:{port}: {exc}"


def check_bind(host: str, port: int) -> str | None:
    """
    Try to bind ``host:port`` as the server will (before ROS starts, to fail in a second).

    Returns
    -------
    str or None
        What stands in the way (``bind_problem``), or None when it is free (or ``port`` is
        0, any free port). The server's own bind decides in the end.

    """
    if port == 0:
        return None
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
        for family, kind, proto, _, address in infos:
            with socket.socket(family, kind, proto) as probe:
                probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as asyncio does
                if family == socket.AF_INET6:
                    probe.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
                probe.bind(address)
    except OSError as exc:
        return bind_problem(host, port, exc)
    return None
