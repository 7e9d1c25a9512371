"""
The Foxglove WebSocket protocol v1 on the wire: server messages built, client messages checked.

Both subprotocols this bridge accepts carry the same messages. ``foxglove.websocket.v1``
is the published ws-protocol spec (foxglove/ws-protocol, docs/spec.md, as of its last
version before it was retired in favour of the SDK); ``foxglove.sdk.v1`` is what the
Foxglove SDK's server speaks, and its ``protocol::v1`` module has the same JSON ops and
binary opcodes: it only adds optional fields (channel ``metadata``, a server's data time
range) and a hidden playback-control op this bridge neither sends nor accepts.

Text messages are JSON objects with an ``op``; binary ones start with an opcode byte,
integers little-endian. Every parse error here is a ``ProtocolError`` whose text goes back
to the client as a status message; nothing a client sends can end the server.

Work per message is bounded before it is done: a text message over ``MAX_TEXT_CHARS`` is
refused before it is parsed, a list over ``MAX_ITEMS`` before its items are looked at, and
client message data over ``MAX_PUBLISH_BYTES`` before it is copied or decoded.
"""

from __future__ import annotations

import base64
import json
import struct
from dataclasses import dataclass, field

SDK_SUBPROTOCOL = "foxglove.sdk.v1"
SPEC_SUBPROTOCOL = "foxglove.websocket.v1"
SUBPROTOCOLS = (SDK_SUBPROTOCOL, SPEC_SUBPROTOCOL)  # the server's preference, first wins

CLIENT_PUBLISH = "clientPublish"
PARAMETERS = "parameters"
PARAMETERS_SUBSCRIBE = "parametersSubscribe"

INFO, WARNING, ERROR = 0, 1, 2  # status levels

MESSAGE_DATA = 0x01  # server -> client, and client -> server (another layout)
_SERVER_MESSAGE = struct.Struct("<BIQ")  # opcode, subscription id, receive time ns
_CLIENT_MESSAGE = struct.Struct("<BI")  # opcode, client channel id
UINT32_MAX = 0xFFFF_FFFF
BINARY_SCHEMA_ENCODINGS = ("protobuf", "flatbuffer")  # schema sent base64-encoded

# Limits of one client message (the contract's; docs/interfaces.md). A JSON request of 1 MiB
# parses in ~10 ms; 4096 items cover any panel's subscriptions (a channel each); 1 MiB of CDR
# is a trajectory of ~18,000 points, decoded in ~0.5 s on the decode thread, not the loop.
MAX_TEXT_CHARS = 1 << 20
MAX_ITEMS = 4096
MAX_PUBLISH_BYTES = 1 << 20


class ProtocolError(ValueError):
    """A client message that does not follow the protocol; the text says what and why."""


@dataclass(frozen=True)
class Channel:
    """A server channel as advertised: ``schema`` is bytes, sent base64 for binary encodings."""

    id: int
    topic: str
    encoding: str
    schema_name: str
    schema: bytes
    schema_encoding: str

    def to_json(self) -> dict:
        if self.schema_encoding in BINARY_SCHEMA_ENCODINGS:
            schema = base64.b64encode(self.schema).decode("ascii")
        else:
            schema = self.schema.decode("utf-8")
        return {
            "id": self.id,
            "topic": self.topic,
            "encoding": self.encoding,
            "schemaName": self.schema_name,
            "schema": schema,
            "schemaEncoding": self.schema_encoding,
        }


@dataclass(frozen=True)
class ClientChannel:
    """A channel a client advertised for publishing."""

    id: int
    topic: str
    encoding: str
    schema_name: str
    schema: str | None = None
    schema_encoding: str | None = None


def _dump(message: dict) -> str:
    return json.dumps(message, separators=(",", ":"), allow_nan=False)


def server_info(
    name: str,
    capabilities: list[str],
    supported_encodings: list[str],
    session_id: str,
    metadata: dict | None = None,
) -> str:
    message = {
        "op": "serverInfo",
        "name": name,
        "capabilities": list(capabilities),
        "supportedEncodings": list(supported_encodings),
        "sessionId": session_id,
    }
    if metadata:
        message["metadata"] = {str(k): str(v) for k, v in metadata.items()}
    return _dump(message)


def status(level: int, message: str, status_id: str | None = None) -> str:
    out = {"op": "status", "level": level, "message": message}
    if status_id is not None:
        out["id"] = status_id
    return _dump(out)


def advertise(channels) -> str:
    return _dump({"op": "advertise", "channels": [c.to_json() for c in channels]})


def unadvertise(channel_ids) -> str:
    return _dump({"op": "unadvertise", "channelIds": [int(i) for i in channel_ids]})


def parameter_values(parameters: list[dict], request_id: str | None = None) -> str:
    out = {"op": "parameterValues", "parameters": parameters}
    if request_id is not None:
        out["id"] = request_id
    return _dump(out)


def message_data(subscription_id: int, receive_time_ns: int, payload: bytes) -> bytes:
    """Binary Message Data: opcode 1, uint32 subscription id, uint64 time ns, the payload."""
    return _SERVER_MESSAGE.pack(MESSAGE_DATA, subscription_id, receive_time_ns) + payload


# A Message Data message as a whole WebSocket frame (RFC 6455 5.2: FIN, binary, unmasked as
# from a server, no extension), built with one pack: the bridge writes a batch of these to
# the socket at once instead of one ``send`` each. The frame's length is big-endian, the
# message's fields little-endian; the 16- and 64-bit lengths are byte-swapped to fit one
# little-endian struct.
_WS_BINARY = 0x82
_FRAME_7 = struct.Struct("<BBBIQ")
_FRAME_16 = struct.Struct("<BBHBIQ")
_FRAME_64 = struct.Struct("<BBQBIQ")


def message_frame(subscription_id: int, receive_time_ns: int, payload: bytes) -> bytes:
    """
    Return Message Data as a complete WebSocket binary frame, ready for the socket.

    Parameters
    ----------
    subscription_id : int
        The client's subscription id (uint32).
    receive_time_ns : int
        Receive time, ns since the epoch (uint64).
    payload : bytes
        The message (raw CDR for ROS topics).

    Returns
    -------
    bytes
        The frame header (2, 4 or 10 bytes), then ``message_data(...)``.

    """
    size = _SERVER_MESSAGE.size + len(payload)
    if size < 126:
        head = _FRAME_7.pack(_WS_BINARY, size, MESSAGE_DATA, subscription_id, receive_time_ns)
    elif size < 65536:
        head = _FRAME_16.pack(_WS_BINARY, 126, ((size & 0xFF) << 8) | (size >> 8), MESSAGE_DATA,
                              subscription_id, receive_time_ns)
    else:
        head = _FRAME_64.pack(_WS_BINARY, 127, int.from_bytes(size.to_bytes(8, "big"), "little"),
                              MESSAGE_DATA, subscription_id, receive_time_ns)
    return head + payload


# --- client messages ---------------------------------------------------------------------


def _field(message: dict, name: str, kind, op: str, optional: bool = False):
    if name not in message:
        if optional:
            return None
        raise ProtocolError(f"{op}: missing field {name!r}")
    value = message[name]
    if kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= UINT32_MAX
    else:
        ok = isinstance(value, kind)
    if not ok:
        what = "an unsigned 32-bit integer" if kind is int else kind.__name__
        raise ProtocolError(f"{op}: field {name!r} must be {what}, got {value!r:.60}")
    return value


def _list_of(message: dict, name: str, kind, op: str) -> list:
    items = _field(message, name, list, op)
    if len(items) > MAX_ITEMS:
        raise ProtocolError(
            f"{op}: {len(items)} entries in {name!r}, more than the {MAX_ITEMS} one request "
            "may hold: nothing of it was done (send several requests)"
        )
    for item in items:
        if kind is int:
            if not (
                isinstance(item, int) and not isinstance(item, bool) and 0 <= item <= UINT32_MAX
            ):
                raise ProtocolError(
                    f"{op}: {name!r} must hold unsigned 32-bit integers, " f"got {item!r:.60}"
                )
        elif not isinstance(item, kind):
            raise ProtocolError(
                f"{op}: {name!r} must hold {kind.__name__} items, got {item!r:.60}"
            )
    return items


def _objects(message: dict, name: str, op: str) -> list[dict]:
    return _list_of(message, name, dict, op)


@dataclass
class ClientRequest:
    """A checked client text message: ``op`` and its fields in Python form."""

    op: str
    args: dict = field(default_factory=dict)


def parse_text(text: str) -> ClientRequest:
    """
    Check one client text message.

    Raises
    ------
    ProtocolError
        Over ``MAX_TEXT_CHARS``, not JSON, not an object, an unknown ``op``, a field missing
        or of the wrong type, a list over ``MAX_ITEMS``.

    """
    if len(text) > MAX_TEXT_CHARS:
        raise ProtocolError(
            f"a text message of {len(text)} characters is over the limit of "
            f"{MAX_TEXT_CHARS}: not read"
        )
    try:
        message = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise ProtocolError(f"not a JSON message: {exc}") from None
    if not isinstance(message, dict):
        raise ProtocolError(f"a message must be a JSON object, got {type(message).__name__}")
    op = message.get("op")
    if not isinstance(op, str):
        raise ProtocolError("a message needs a string field 'op'")
    if op == "subscribe":
        subs = []
        for sub in _objects(message, "subscriptions", op):
            subs.append((_field(sub, "id", int, op), _field(sub, "channelId", int, op)))
        return ClientRequest(op, {"subscriptions": subs})
    if op == "unsubscribe":
        return ClientRequest(op, {"ids": _list_of(message, "subscriptionIds", int, op)})
    if op == "advertise":
        channels = []
        for ch in _objects(message, "channels", op):
            channels.append(
                ClientChannel(
                    id=_field(ch, "id", int, op),
                    topic=_field(ch, "topic", str, op),
                    encoding=_field(ch, "encoding", str, op),
                    schema_name=_field(ch, "schemaName", str, op),
                    schema=_field(ch, "schema", str, op, optional=True),
                    schema_encoding=_field(ch, "schemaEncoding", str, op, optional=True),
                )
            )
        return ClientRequest(op, {"channels": channels})
    if op == "unadvertise":
        return ClientRequest(op, {"ids": _list_of(message, "channelIds", int, op)})
    if op == "getParameters":
        return ClientRequest(
            op,
            {
                "names": _list_of(message, "parameterNames", str, op),
                "id": _field(message, "id", str, op, optional=True),
            },
        )
    if op == "setParameters":
        params = []
        for p in _objects(message, "parameters", op):
            params.append(
                {
                    "name": _field(p, "name", str, op),
                    "value": p.get("value"),
                    "type": _field(p, "type", str, op, optional=True),
                }
            )
        return ClientRequest(
            op, {"parameters": params, "id": _field(message, "id", str, op, optional=True)}
        )
    if op in ("subscribeParameterUpdates", "unsubscribeParameterUpdates"):
        return ClientRequest(op, {"names": _list_of(message, "parameterNames", str, op)})
    if op in ("subscribeConnectionGraph", "unsubscribeConnectionGraph", "fetchAsset"):
        raise ProtocolError(f"{op}: this server does not offer that capability")
    raise ProtocolError(f"unknown op {op!r}")


def parse_binary(data: bytes) -> tuple[int, bytes]:
    """
    ``(client channel id, payload)`` of a Client Message Data message.

    Raises
    ------
    ProtocolError
        Empty, too short, a payload over ``MAX_PUBLISH_BYTES``, or an opcode other than
        Message Data (service calls and playback control are capabilities this server does
        not offer).

    """
    if not data:
        raise ProtocolError("empty binary message")
    opcode = data[0]
    if opcode != MESSAGE_DATA:
        raise ProtocolError(
            f"unsupported binary opcode 0x{opcode:02x} (this server takes only "
            "client message data, 0x01)"
        )
    if len(data) < _CLIENT_MESSAGE.size:
        raise ProtocolError(
            f"client message data of {len(data)} bytes is shorter than its "
            f"{_CLIENT_MESSAGE.size}-byte header"
        )
    _, channel_id = _CLIENT_MESSAGE.unpack_from(data)
    size = len(data) - _CLIENT_MESSAGE.size
    if size > MAX_PUBLISH_BYTES:
        raise ProtocolError(
            f"client message data of {size} bytes for client channel {channel_id} is over "
            f"the limit of {MAX_PUBLISH_BYTES} bytes: not published (publish larger "
            "messages from ROS, e.g. pam move --file)"
        )
    return channel_id, bytes(data[_CLIENT_MESSAGE.size:])
