"""
Token authentication of the WebSocket handshake.

A client proves it holds the bridge's token in the URL's query (``ws://host:8765/?token=T``,
which viewers can send as they are given the URL) or in an ``Authorization: Bearer T``
header. The check runs before the WebSocket upgrade (``BridgeServer``'s ``process_request``
hook), so a client without the token gets HTTP 401 and never a session. The comparison is
``hmac.compare_digest`` (its time does not depend on where the strings differ), and the token
is never written to a log: the URL with the token is printed once, to the terminal that
started the bridge.

What it does not do: the token and everything after it cross the wire in clear unless the
server serves wss:// (``tls_certfile``/``tls_keyfile``) or the port is reached through an
SSH tunnel; whoever can read the wire can read the token.
"""

from __future__ import annotations

import hmac
import ipaddress
import os
import secrets
import stat
import tempfile
from urllib.parse import parse_qs, urlsplit

QUERY_KEY = "token"
BEARER = "bearer "
TOKEN_BYTES = 32  # secrets.token_urlsafe: 43 characters, 256 bits


class TokenError(ValueError):
    """A token file that cannot serve: missing, unreadable or empty (the text says which)."""


def is_loopback(host: str) -> bool:
    """
    Tell whether binding ``host`` keeps the server on this machine.

    Parameters
    ----------
    host : str
        The address the server binds (``127.0.0.1``, ``::1``, ``localhost``, ``0.0.0.0``...).

    Returns
    -------
    bool
        True for ``localhost`` and loopback addresses; False for any other name or address
        (``0.0.0.0`` and ``::`` bind every interface).

    """
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def read_token(path: str) -> str:
    """
    Return the token held in ``path`` (its first line, stripped).

    Raises
    ------
    TokenError
        The file is missing, unreadable, or holds no token.

    """
    try:
        with open(path, encoding="utf-8") as handle:
            token = handle.readline().strip()
    except FileNotFoundError:
        raise TokenError(f"token_file {path!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        reason = getattr(exc, "strerror", None) or "not text"
        raise TokenError(f"token_file {path!r} cannot be read: {reason}") from None
    if not token:
        raise TokenError(f"token_file {path!r} holds no token (its first line is empty)")
    return token


def others_may_read(path: str) -> bool:
    """Tell whether users other than the owner may read ``path`` (mode beyond 0600)."""
    return bool(os.stat(path).st_mode & (stat.S_IRWXG | stat.S_IRWXO))


def generate_token_file(directory: str | None = None) -> tuple[str, str]:
    """
    Write a new random token to a file only its owner can read.

    Parameters
    ----------
    directory : str or None
        Where to create it (the system's temporary directory by default).

    Returns
    -------
    (path, token)
        The file (mode 0600, ``pam-bridge-token-*``) and the token it holds.

    """
    token = secrets.token_urlsafe(TOKEN_BYTES)
    fd, path = tempfile.mkstemp(prefix="pam-bridge-token-", dir=directory)  # mode 0600
    with os.fdopen(fd, "w", encoding="utf-8") as handle:
        handle.write(token + "\n")
    return path, token


def presented_tokens(path: str, authorization: str | None) -> list[str]:
    """
    Return the tokens a handshake request presents.

    Parameters
    ----------
    path : str
        The request target (``/?token=T``).
    authorization : str or None
        The ``Authorization`` header, if any (``Bearer T``).

    Returns
    -------
    list of str
        The header's bearer token, then every ``token`` value of the query.

    """
    found = []
    if authorization and authorization[:len(BEARER)].lower() == BEARER:
        found.append(authorization[len(BEARER):].strip())
    query = urlsplit(path).query
    found += parse_qs(query, keep_blank_values=True).get(QUERY_KEY, [])
    return found


def accepts(expected: str, path: str, authorization: str | None) -> bool:
    """
    Tell whether a handshake request holds the token ``expected``.

    Every presented token is compared in constant time (``hmac.compare_digest`` on bytes).
    """
    wanted = expected.encode("utf-8")
    ok = False
    for token in presented_tokens(path, authorization):
        ok |= hmac.compare_digest(token.encode("utf-8"), wanted)
    return ok


def url_with_token(scheme: str, host: str, port: int, token: str) -> str:
    """Return the URL a viewer opens: ``ws://HOST:PORT/?token=T`` (IPv6 hosts bracketed)."""
    shown = f"[{host}]" if ":" in host else host
    return f"{scheme}://{shown}:{port}/?{QUERY_KEY}={token}"
