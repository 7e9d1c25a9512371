"""Real WebSocket clients of the bridge, one per subprotocol, behind one interface.

- ``NodeClient``: ``foxglove.websocket.v1`` through @foxglove/ws-protocol's FoxgloveClient
  over ``ws`` (tests/ws_client, installed by ``make setup`` with ``npm ci``), driven by
  JSON lines.
- ``SdkClient``: ``foxglove.sdk.v1`` from Python's ``websockets``, speaking the protocol
  itself (Text JSON ops, binary opcode 1).

Events are dicts: ``{"event": "advertise", "channels": [...]}``, ``{"event": "message",
"subscriptionId": int, "timestamp": int, "data": bytes}``, ``status``, ``unadvertise``,
``parameterValues``, ``serverInfo``, ``close``, ``rejected``.
"""

from __future__ import annotations

import base64
import itertools
import json
import queue
import shutil
import socket
import struct
import subprocess
import threading
import time
from pathlib import Path

from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

WS_CLIENT = Path(__file__).resolve().parent / "ws_client"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class BridgeClient:
    """What both clients share: events, the advertised channels, waits that end on events."""

    def __init__(self):
        self.events: queue.Queue = queue.Queue()
        self.history: list[dict] = []
        self.channels: dict[str, dict] = {}  # topic -> channel as advertised
        self.removed: list[int] = []
        self.statuses: list[dict] = []
        self.arrivals: dict[int, list[float]] = {}  # subscription id -> message arrival times
        self._lock = threading.Lock()

    def _event(self, event: dict) -> None:
        kind = event["event"]
        with self._lock:
            if kind == "advertise":
                for channel in event["channels"]:
                    self.channels[channel["topic"]] = channel
            elif kind == "unadvertise":
                self.removed += event["channelIds"]
                gone = set(event["channelIds"])
                self.channels = {t: c for t, c in self.channels.items() if c["id"] not in gone}
            elif kind == "status":
                self.statuses.append(event["status"])
            if kind == "message":
                # when this process saw it, for rates
                self.arrivals.setdefault(event["subscriptionId"], []).append(time.monotonic())
            else:
                self.history.append(event)
        self.events.put(event)

    def wait_for(self, predicate, timeout: float = 20.0) -> dict:
        """The next event for which ``predicate(event)`` holds (others are passed over)."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                seen = [
                    (e["event"], str(e.get("status") or e.get("values") or "")[:200])
                    for e in self.history[-8:]
                ]
                raise TimeoutError(f"no matching event within {timeout} s; last events: {seen}")
            try:
                event = self.events.get(timeout=left)
            except queue.Empty:
                continue
            if predicate(event):
                return event

    def wait_channel(self, topic: str, timeout: float = 20.0) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if topic in self.channels:
                    return self.channels[topic]
            time.sleep(0.05)
        raise TimeoutError(
            f"{topic} was not advertised within {timeout} s; have {sorted(self.channels)}"
        )

    def messages(self, subscription_id: int, count: int, timeout: float = 20.0) -> list[dict]:
        out = []
        deadline = time.monotonic() + timeout
        while len(out) < count:
            left = deadline - time.monotonic()
            event = self.wait_for(
                lambda e: e["event"] == "message" and e["subscriptionId"] == subscription_id,
                max(left, 0.01),
            )
            out.append(event)
        return out

    def wait_status(self, text: str, timeout: float = 20.0) -> dict:
        return self.wait_for(
            lambda e: e["event"] == "status" and text in e["status"]["message"], timeout
        )["status"]


class NodeClient(BridgeClient):
    """foxglove.websocket.v1: FoxgloveClient (@foxglove/ws-protocol) in a node process."""

    subprotocol = "foxglove.websocket.v1"

    def __init__(self, url: str, headers: dict | None = None):
        super().__init__()
        node = shutil.which("node")
        if node is None or not (WS_CLIENT / "node_modules" / "@foxglove" / "ws-protocol").is_dir():
            raise RuntimeError(
                "the node test client is not installed: run `make setup` "
                "(it runs npm ci in tests/ws_client)"
            )
        self.proc = subprocess.Popen(
            [node, str(WS_CLIENT / "client.mjs"), url, json.dumps(headers or {})],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            bufsize=1,
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            line = line.strip()
            if not line:
                continue
            event = json.loads(line)
            if event["event"] == "message":
                event["timestamp"] = int(event["timestamp"])
                event["data"] = base64.b64decode(event["data"])
            self._event(event)

    def _cmd(self, **cmd) -> None:
        self.proc.stdin.write(json.dumps(cmd) + "\n")
        self.proc.stdin.flush()

    def subscribe(self, channel_id: int) -> int:
        self._cmd(cmd="subscribe", channelId=channel_id)
        event = self.wait_for(
            lambda e: e["event"] == "subscribed" and e["channelId"] == channel_id
        )
        return event["subscriptionId"]

    def unsubscribe(self, subscription_id: int) -> None:
        self._cmd(cmd="unsubscribe", subscriptionId=subscription_id)

    def advertise(self, topic: str, schema_name: str, encoding: str = "cdr") -> int:
        self._cmd(cmd="advertise", topic=topic, encoding=encoding, schemaName=schema_name)
        return self.wait_for(lambda e: e["event"] == "advertised" and e["topic"] == topic)[
            "channelId"
        ]

    def publish(self, channel_id: int, data: bytes) -> None:
        self._cmd(cmd="publish", channelId=channel_id, data=base64.b64encode(data).decode())

    def get_parameters(self, names: list[str], request_id: str) -> None:
        self._cmd(cmd="getParameters", names=names, id=request_id)

    def set_parameters(self, parameters: list[dict], request_id: str) -> None:
        self._cmd(cmd="setParameters", parameters=parameters, id=request_id)

    def subscribe_parameter_updates(self, names: list[str]) -> None:
        self._cmd(cmd="subscribeParameterUpdates", names=names)

    def raw_text(self, text: str) -> None:
        self._cmd(cmd="rawText", text=text)

    def raw_binary(self, data: bytes) -> None:
        self._cmd(cmd="rawBinary", data=base64.b64encode(data).decode())

    def abort(self) -> None:
        """Vanish: the TCP connection dropped without a closing handshake."""
        self._cmd(cmd="abort")
        self.proc.wait(10)

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self._cmd(cmd="close")
                self.proc.wait(5)
            except (BrokenPipeError, subprocess.TimeoutExpired, ValueError):
                pass
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        for stream in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            try:
                stream.close()
            except (OSError, ValueError):
                pass


_MESSAGE = struct.Struct("<BIQ")


class SdkClient(BridgeClient):
    """foxglove.sdk.v1: the current Foxglove app's subprotocol, from Python's websockets."""

    subprotocol = "foxglove.sdk.v1"

    def __init__(self, url: str, subprotocols=("foxglove.sdk.v1",), ssl=None,
                 headers: dict | None = None):
        super().__init__()
        self._sub_ids = itertools.count(0)
        self._channel_ids = itertools.count(1)
        self.ws = None
        try:
            self.ws = connect(
                url, subprotocols=list(subprotocols), compression=None, open_timeout=20,
                ssl=ssl, additional_headers=headers,
            )
        except InvalidStatus as exc:  # the handshake was refused: as the node client says it
            self._event({"event": "rejected", "status": exc.response.status_code})
            return
        self._event({"event": "open", "protocol": self.ws.subprotocol})
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        try:
            for message in self.ws:
                if isinstance(message, str):
                    msg = json.loads(message)
                    op = msg["op"]
                    if op == "serverInfo":
                        self._event({"event": "serverInfo", "info": msg})
                    elif op == "status":
                        self._event({"event": "status", "status": msg})
                    elif op == "advertise":
                        self._event({"event": "advertise", "channels": msg["channels"]})
                    elif op == "unadvertise":
                        self._event({"event": "unadvertise", "channelIds": msg["channelIds"]})
                    elif op == "parameterValues":
                        self._event({"event": "parameterValues", "values": msg})
                    else:
                        self._event({"event": "other", "message": msg})
                else:
                    opcode, sub_id, stamp = _MESSAGE.unpack_from(message)
                    assert opcode == 1, opcode
                    self._event(
                        {
                            "event": "message",
                            "subscriptionId": sub_id,
                            "timestamp": stamp,
                            "data": bytes(message[_MESSAGE.size :]),
                        }
                    )
            self._event({"event": "close", "code": self.ws.close_code, "reason": ""})
        except ConnectionClosed as exc:
            self._event(
                {"event": "close", "code": exc.rcvd.code if exc.rcvd else None, "reason": ""}
            )
        except OSError:
            self._event({"event": "close", "code": None, "reason": "socket closed"})

    def _send(self, message: dict) -> None:
        self.ws.send(json.dumps(message))

    def subscribe(self, channel_id: int) -> int:
        sub_id = next(self._sub_ids)
        self._send({"op": "subscribe", "subscriptions": [{"id": sub_id, "channelId": channel_id}]})
        return sub_id

    def unsubscribe(self, subscription_id: int) -> None:
        self._send({"op": "unsubscribe", "subscriptionIds": [subscription_id]})

    def subscribe_many(self, channel_ids: list[int]) -> list[int]:
        """Subscribe to every channel in one request; return the subscription ids."""
        subs = [(next(self._sub_ids), c) for c in channel_ids]
        self._send({"op": "subscribe",
                    "subscriptions": [{"id": s, "channelId": c} for s, c in subs]})
        return [s for s, _ in subs]

    def unsubscribe_many(self, subscription_ids: list[int]) -> None:
        self._send({"op": "unsubscribe", "subscriptionIds": list(subscription_ids)})

    def advertise(self, topic: str, schema_name: str, encoding: str = "cdr") -> int:
        channel_id = next(self._channel_ids)
        self._send(
            {
                "op": "advertise",
                "channels": [
                    {
                        "id": channel_id,
                        "topic": topic,
                        "encoding": encoding,
                        "schemaName": schema_name,
                    }
                ],
            }
        )
        return channel_id

    def publish(self, channel_id: int, data: bytes) -> None:
        self.ws.send(struct.pack("<BI", 1, channel_id) + data)

    def get_parameters(self, names: list[str], request_id: str) -> None:
        self._send({"op": "getParameters", "parameterNames": names, "id": request_id})

    def set_parameters(self, parameters: list[dict], request_id: str) -> None:
        self._send({"op": "setParameters", "parameters": parameters, "id": request_id})

    def subscribe_parameter_updates(self, names: list[str]) -> None:
        self._send({"op": "subscribeParameterUpdates", "parameterNames": names})

    def raw_text(self, text: str) -> None:
        self.ws.send(text)

    def raw_binary(self, data: bytes) -> None:
        self.ws.send(data)

    def abort(self) -> None:
        """Vanish: the TCP connection dropped without a closing handshake."""
        sock = self.ws.socket
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))  # RST
        sock.close()

    def close(self) -> None:
        if self.ws is None:
            return
        try:
            self.ws.close()
        except Exception:  # noqa: BLE001 - already gone
            pass


CLIENTS = {"foxglove.websocket.v1": NodeClient, "foxglove.sdk.v1": SdkClient}
