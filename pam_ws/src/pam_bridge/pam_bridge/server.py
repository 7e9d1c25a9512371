"""
The WebSocket server: Foxglove protocol v1 sessions on an asyncio loop of its own.

Built on the ``websockets`` package. The handshake offers ``foxglove.sdk.v1`` (what the
current Foxglove app asks for, and prefers) and ``foxglove.websocket.v1`` (the published
spec, e.g. @foxglove/ws-protocol's FoxgloveClient, Lichtblick); a client offering
neither gets HTTP 400. With a token (``auth``), a handshake that does not present it gets
HTTP 401 before any of that (``_check_token``, websockets' ``process_request`` hook: the
check needs only the request line and headers, so no front server is needed). Each
session has an ``Outbox`` that the take thread fills with framed messages and a sender
task that writes all it holds in one socket write per wake-up; control messages
(advertise, status, parameter values) are sent from the loop directly. Per-message
compression is off: it would cost CPU on every message for data that is mostly small
binary frames.

Everything the loop needs from ROS goes through ``ros`` (the bridge node): feeds to want
or release, publishers for clients, the parameter worker. State changes from other
threads arrive with ``call_soon_threadsafe`` (``post``).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import http
import itertools
import ssl
import threading
import time
import uuid
from dataclasses import dataclass, field

from rclpy.serialization import deserialize_message
from websockets.asyncio.server import ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.protocol import State

from pam_ros.schema import MESSAGE_ENCODING, full_type_name
from pam_bridge import auth, protocol
from pam_bridge.feeds import Outbox
from pam_bridge.protocol import ERROR, WARNING, ProtocolError
from pam_ros.introspection import message_class

CAPABILITIES = [protocol.CLIENT_PUBLISH, protocol.PARAMETERS, protocol.PARAMETERS_SUBSCRIBE]
# Largest WebSocket message read at all (beyond it websockets closes with 1009); the limits of
# what is done with one are protocol.MAX_TEXT_CHARS, MAX_ITEMS and MAX_PUBLISH_BYTES.
MAX_MESSAGE_BYTES = 16 * 1024 * 1024
MAX_PARAMETER_REQUESTS = 8  # per client, in flight at once: more are refused, not queued
SUMMARY_ITEMS = 8  # problems (or ids) named in one status; the rest are counted


@dataclass
class Publication:
    """A client's advertised channel and the ROS publisher behind it."""

    channel: protocol.ClientChannel
    type_name: str
    msg_class: type
    publisher: object
    published: int = 0


@dataclass
class Session:
    """One connected client."""

    id: int
    connection: ServerConnection
    outbox: Outbox
    wake: asyncio.Event
    subprotocol: str
    address: str
    subscriptions: dict = field(default_factory=dict)  # subscription id -> channel id
    subscribed_channels: set = field(default_factory=set)  # its values, for O(1) checks
    publications: dict = field(default_factory=dict)  # client channel id -> Publication
    parameter_names: set = field(default_factory=set)  # subscribed parameter updates
    parameter_requests: int = 0  # get/set requests sent to the worker, not yet answered
    all_parameters: bool = False
    sent: int = 0
    errors: int = 0
    connected_at: float = field(default_factory=time.monotonic)


class BridgeServer:
    """
    Serve the channels of ``ros`` to WebSocket clients.

    Parameters
    ----------
    settings : BridgeSettings
    ros : the bridge node
        Provides ``refresh_feed(feed)`` (subscribe or unsubscribe as the feed's clients ask),
        ``resolve_topic(name)``, ``may_publish(topic)``, ``publishable``, ``graph_type(topic)``,
        ``create_publisher_for_client(topic, cls)``, ``destroy_client_publisher(pub)``,
        ``parameter_worker``
        (a ParameterWorker) and ``log(text)``.
    name : str
        The server name clients show.
    token : str or None
        The token a handshake must present (``auth.accepts``); None lets every client in.

    """

    def __init__(self, settings, ros, name: str, token: str | None = None):
        self.settings = settings
        self._token = token
        self.refused = 0
        self.ros = ros
        self.name = name
        self.session_id = uuid.uuid4().hex
        self.channels: dict[int, tuple] = {}  # channel id -> (protocol.Channel, Feed)
        self.sessions: dict[int, Session] = {}
        self._ids = itertools.count(1)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopped: asyncio.Future | None = None
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bridge-websocket", daemon=True)
        # decoding client messages (CDR): one thread, so that it never runs on the loop and
        # all clients together use at most one core for it
        self._decoder = concurrent.futures.ThreadPoolExecutor(1, "bridge-decode")
        self.port: int | None = None
        self.error: BaseException | None = None
        self.disconnected = 0
        self.dropped_by_gone_clients = 0

    @property
    def has_token(self) -> bool:
        return self._token is not None

    # -- lifecycle (any thread) ----------------------------------------------------------
    def start(self, timeout: float = 10.0) -> int:
        """Start listening; the bound port, or the reason it could not bind (OSError)."""
        self._thread.start()
        if not self._ready.wait(timeout):
            raise OSError(f"the WebSocket server did not start within {timeout:g} s")
        if self.error is not None:
            raise self.error
        return self.port

    def stop(self, timeout: float = 5.0) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed() and self._stopped is not None:
            loop.call_soon_threadsafe(
                lambda: self._stopped.done() or self._stopped.set_result(None)
            )
        self._thread.join(timeout)
        self._decoder.shutdown(wait=False, cancel_futures=True)

    def post(self, fn, *args) -> None:
        """Run ``fn(*args)`` on the server's loop (from any thread)."""
        loop = self._loop
        if loop is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(fn, *args)
            except RuntimeError:  # closed in between: the server is stopping
                pass

    def _ssl_context(self):
        if not self.settings.tls:
            return None
        context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        context.load_cert_chain(self.settings.tls_certfile, self.settings.tls_keyfile)
        return context

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # noqa: BLE001 - reported by start() or the node
            self.error = exc
            self._ready.set()

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stopped = self._loop.create_future()
        async with serve(
            self._handle,
            self.settings.host,
            self.settings.port,
            subprotocols=list(protocol.SUBPROTOCOLS),
            ssl=self._ssl_context(),
            compression=None,
            max_size=MAX_MESSAGE_BYTES,
            process_request=self._check_token,
            server_header=f"{self.name}",
        ) as server:
            self.port = server.sockets[0].getsockname()[1]
            self._ready.set()
            await self._stopped
            for session in list(self.sessions.values()):
                await session.connection.close(1001, "server stopping")

    def _check_token(self, connection: ServerConnection, request):
        """Refuse (HTTP 401) a handshake that does not present the token; None lets it on."""
        if self._token is None or auth.accepts(
            self._token, request.path, request.headers.get("Authorization")
        ):
            return None
        self.refused += 1
        address = "%s:%s" % connection.remote_address[:2] if connection.remote_address else "?"
        self.ros.log(f"refused a client from {address}: no valid token (HTTP 401)")
        response = connection.respond(
            http.HTTPStatus.UNAUTHORIZED,
            "401 Unauthorized: this bridge needs its token (ws://HOST:PORT/?token=... or "
            "an 'Authorization: Bearer ...' header)\n",
        )
        response.headers["WWW-Authenticate"] = 'Bearer realm="pam bridge"'
        return response

    # -- channels (loop thread; posted by the node) ------------------------------------
    def update_channels(self, added: list, removed: list) -> None:
        """Advertise ``added`` (protocol.Channel, Feed) pairs, unadvertise ``removed`` ids."""
        for channel_id in removed:
            entry = self.channels.pop(channel_id, None)
            if entry is None:
                continue
            _, feed = entry
            for session in self.sessions.values():
                for sub_id in [s for s, c in session.subscriptions.items() if c == channel_id]:
                    del session.subscriptions[sub_id]
                session.subscribed_channels.discard(channel_id)
                feed.remove_outbox(session.outbox)
            self.ros.refresh_feed(feed)
        for channel, feed in added:
            self.channels[channel.id] = (channel, feed)
        if removed:
            self._broadcast(protocol.unadvertise(removed))
        if added:
            self._broadcast(protocol.advertise([c for c, _ in added]))

    def _broadcast(self, text: str) -> None:
        for session in list(self.sessions.values()):
            asyncio.ensure_future(self._send(session, text))

    async def _send(self, session: Session, text: str) -> None:
        try:
            await session.connection.send(text)
        except ConnectionClosed:
            pass

    async def _status(self, session: Session, level: int, message: str) -> None:
        if level == ERROR:
            session.errors += 1
        await self._send(session, protocol.status(level, message))

    # -- sessions ----------------------------------------------------------------------
    async def _handle(self, connection: ServerConnection) -> None:
        wake = asyncio.Event()
        loop = asyncio.get_running_loop()
        outbox = Outbox(self.settings.queue_depth, lambda: loop.call_soon_threadsafe(wake.set))
        address = "%s:%s" % connection.remote_address[:2] if connection.remote_address else "?"
        session = Session(
            next(self._ids), connection, outbox, wake, connection.subprotocol or "", address
        )
        self.sessions[session.id] = session
        self.ros.log(f"client {session.id} connected from {address} ({session.subprotocol})")
        sender = asyncio.create_task(self._sender(session))
        try:
            await connection.send(
                protocol.server_info(
                    self.name,
                    CAPABILITIES,
                    [MESSAGE_ENCODING],
                    self.session_id,
                    {"ros_distro": "jazzy", "subprotocol": session.subprotocol},
                )
            )
            await connection.send(protocol.advertise([c for c, _ in self.channels.values()]))
            async for message in connection:
                try:
                    if isinstance(message, str):
                        await self._on_text(session, message)
                    else:
                        await self._on_binary(session, message)
                except ProtocolError as exc:
                    await self._status(session, ERROR, str(exc))
                # messages already received are handed over without a suspension: let the
                # other sessions' senders run between two requests of this one
                await asyncio.sleep(0)
        except ConnectionClosed:
            pass
        finally:
            sender.cancel()
            self._forget(session)

    def _forget(self, session: Session) -> None:
        self.sessions.pop(session.id, None)
        self.disconnected += 1
        for channel_id in set(session.subscriptions.values()):
            entry = self.channels.get(channel_id)
            if entry is not None:
                entry[1].remove_outbox(session.outbox)
                self.ros.refresh_feed(entry[1])
        session.subscriptions.clear()
        session.subscribed_channels.clear()
        for publication in session.publications.values():
            self.ros.destroy_client_publisher(publication.publisher)
        session.publications.clear()
        self.dropped_by_gone_clients += session.outbox.dropped
        self.ros.log(
            f"client {session.id} ({session.address}) disconnected: sent {session.sent}, "
            f"dropped {session.outbox.dropped}"
        )

    async def _sender(self, session: Session) -> None:
        """
        Write what the outbox holds, all of it at once, then wait for the socket to take it.

        The frames are whole WebSocket frames (``protocol.message_frame``; no extension is
        ever negotiated, ``compression=None``), written to the transport between the
        library's own writes, which are whole frames too. ``drain`` is websockets' flow
        control: it returns at once unless the client lags and the transport's buffer is
        above its limit; meanwhile the outbox fills and drops its oldest frames.
        """
        outbox, wake, connection = session.outbox, session.wake, session.connection
        transport = connection.transport
        try:
            while True:
                await wake.wait()
                wake.clear()
                frames = outbox.take_all()
                if not frames:
                    continue
                if connection.protocol.state is not State.OPEN:
                    return  # closing: the queued frames go with the connection
                transport.write(b"".join(frames))
                session.sent += len(frames)
                await connection.drain()
        except (ConnectionClosed, ConnectionError):
            pass

    # -- client messages -----------------------------------------------------------------
    async def _on_text(self, session: Session, text: str) -> None:
        """
        Do one client request; its problems go back in one status message, not one per id.

        The work is bounded by ``protocol``'s limits (checked while parsing) and each feed a
        request touches is refreshed once, whatever the number of ids naming it.
        """
        request = protocol.parse_text(text)
        op, args = request.op, request.args
        if op in ("subscribe", "unsubscribe", "advertise", "unadvertise"):
            problems: list[str] = []
            touched: dict[int, object] = {}  # feeds to refresh once each, by id()
            if op == "subscribe":
                for sub_id, channel_id in args["subscriptions"]:
                    self._attempt(problems, self._subscribe, session, sub_id, channel_id, touched)
            elif op == "unsubscribe":
                for sub_id in args["ids"]:
                    self._attempt(problems, self._unsubscribe, session, sub_id, touched)
            elif op == "advertise":
                for channel in args["channels"]:
                    self._attempt(problems, self._client_advertise, session, channel)
            else:
                self._client_unadvertise(session, args["ids"], problems)
            for feed in touched.values():
                self.ros.refresh_feed(feed)
            if problems:
                level = WARNING if op == "unadvertise" else ERROR
                await self._status(session, level, _summary(op, problems))
        elif op in ("getParameters", "setParameters"):
            if session.parameter_requests >= MAX_PARAMETER_REQUESTS:
                raise ProtocolError(
                    f"{op}: {MAX_PARAMETER_REQUESTS} parameter requests of this client are "
                    "still being answered: this one is refused (wait for their answers)"
                )
            session.parameter_requests += 1
            if op == "getParameters":
                job = self._get_parameters(session, args["names"], args["id"])
            else:
                job = self._set_parameters(session, args["parameters"], args["id"])
            asyncio.ensure_future(job)
        elif op == "subscribeParameterUpdates":
            if args["names"]:
                session.parameter_names.update(args["names"])
            else:
                session.all_parameters = True
            await asyncio.wrap_future(self.ros.parameter_worker.watch_events())
        elif op == "unsubscribeParameterUpdates":
            if args["names"]:
                session.parameter_names.difference_update(args["names"])
            else:
                session.parameter_names.clear()
                session.all_parameters = False

    @staticmethod
    def _attempt(problems: list[str], fn, *args) -> None:
        try:
            fn(*args)
        except ProtocolError as exc:
            problems.append(str(exc))

    def _subscribe(self, session: Session, sub_id: int, channel_id: int, touched: dict) -> None:
        if sub_id in session.subscriptions:
            raise ProtocolError(f"subscription id {sub_id} is already in use")
        entry = self.channels.get(channel_id)
        if entry is None:
            raise ProtocolError(f"no channel {channel_id} (it may have gone)")
        if channel_id in session.subscribed_channels:
            raise ProtocolError(f"already subscribed to channel {channel_id}")
        session.subscriptions[sub_id] = channel_id
        session.subscribed_channels.add(channel_id)
        feed = entry[1]
        feed.add_target(session.outbox, sub_id)
        touched[id(feed)] = feed

    def _unsubscribe(self, session: Session, sub_id: int, touched: dict) -> None:
        channel_id = session.subscriptions.pop(sub_id, None)
        if channel_id is None:
            raise ProtocolError(f"no subscription {sub_id}")
        session.subscribed_channels.discard(channel_id)
        entry = self.channels.get(channel_id)
        if entry is not None:
            entry[1].remove_outbox(session.outbox, sub_id)
            touched[id(entry[1])] = entry[1]

    def _client_unadvertise(self, session: Session, ids: list[int], problems: list) -> None:
        unknown = []
        for channel_id in ids:
            publication = session.publications.pop(channel_id, None)
            if publication is None:
                unknown.append(channel_id)
            else:
                self.ros.destroy_client_publisher(publication.publisher)
        if unknown:
            problems.append(f"no client channel {_ids_text(unknown)}")

    def _client_advertise(self, session: Session, channel: protocol.ClientChannel) -> None:
        if channel.id in session.publications:
            raise ProtocolError(f"client channel {channel.id} is already advertised")
        topic = self.ros.resolve_topic(channel.topic)
        if not self.ros.may_publish(topic):
            raise ProtocolError(
                f"publishing to {topic} is not allowed (the bridge "
                f"allows {', '.join(self.ros.publishable) or 'no topic'}; start it "
                f"with --allow-publish {topic} to allow it)"
            )
        if channel.encoding != MESSAGE_ENCODING:
            raise ProtocolError(
                f"{topic}: encoding {channel.encoding!r} is not "
                f"supported; send {MESSAGE_ENCODING!r}"
            )
        try:
            type_name = full_type_name(channel.schema_name)
            msg_class = message_class(type_name)
        except (LookupError, ValueError) as exc:
            raise ProtocolError(
                f"{topic}: schema {channel.schema_name!r}: {exc}"
            ) from None
        graph_type = self.ros.graph_type(topic)
        if graph_type is not None and graph_type != type_name:
            raise ProtocolError(
                f"{topic} carries {graph_type} in the graph, not {type_name}"
            )
        publisher = self.ros.create_publisher_for_client(topic, msg_class)
        session.publications[channel.id] = Publication(channel, type_name, msg_class, publisher)
        self.ros.log(f"client {session.id} publishes {topic} [{type_name}]")

    async def _on_binary(self, session: Session, data: bytes) -> None:
        """
        Publish one client message, decoded first on the decode thread, not on the loop.

        The session waits for it (its next message is read after), so one client's
        messages stay in order and a client sending big messages slows only itself.
        """
        channel_id, payload = protocol.parse_binary(data)
        publication = session.publications.get(channel_id)
        if publication is None:
            raise ProtocolError(
                f"message data for client channel {channel_id}, which is not advertised"
            )
        problem = await self._loop.run_in_executor(self._decoder, _publish_checked,
                                                   publication, payload)
        if problem is not None:
            raise ProtocolError(problem)
        publication.published += 1

    # -- parameters ----------------------------------------------------------------------
    async def _get_parameters(self, session: Session, names: list[str], request_id) -> None:
        try:
            entries, problems = await asyncio.wrap_future(self.ros.parameter_worker.get(names))
        finally:
            session.parameter_requests -= 1
        if problems:
            await self._status(session, ERROR, _summary("getParameters", problems))
        await self._send(session, protocol.parameter_values(entries, request_id))

    async def _set_parameters(self, session: Session, entries: list[dict], request_id) -> None:
        try:
            after, problems = await asyncio.wrap_future(self.ros.parameter_worker.set(entries))
        finally:
            session.parameter_requests -= 1
        if problems:
            await self._status(session, ERROR, _summary("setParameters", problems))
        if request_id is not None:
            await self._send(session, protocol.parameter_values(after, request_id))

    def parameter_event(self, entries: list[dict]) -> None:
        """Send changed parameters to every session subscribed to them (loop thread)."""
        for session in list(self.sessions.values()):
            wanted = [
                e
                for e in entries
                if session.all_parameters or e["name"] in session.parameter_names
            ]
            if wanted:
                asyncio.ensure_future(self._send(session, protocol.parameter_values(wanted)))


def _publish_checked(publication: Publication, payload: bytes) -> str | None:
    """
    Publish ``payload`` if it decodes as the channel's type (the decode thread).

    Returns
    -------
    str or None
        Why it was not published; None when it was.

    """
    try:  # a subscriber must never get bytes it cannot decode
        deserialize_message(payload, publication.msg_class)
    except Exception as exc:  # noqa: BLE001 - rclpy raises several kinds
        return (f"{publication.channel.topic}: {len(payload)} bytes are not a "
                f"CDR {publication.type_name}: {exc}")
    publication.publisher.publish(payload)
    return None


def _ids_text(ids: list[int]) -> str:
    """Return ``1, 2, 3`` for a few ids, ``1, 2, ... 8 and 992 more`` for many."""
    shown = ", ".join(str(i) for i in ids[:SUMMARY_ITEMS])
    return shown if len(ids) <= SUMMARY_ITEMS else f"{shown} and {len(ids) - SUMMARY_ITEMS} more"


def _summary(op: str, problems: list[str]) -> str:
    """Return one status text for the problems of one request (the first ones, then a count)."""
    text = f"{op}: " + "; ".join(problems[:SUMMARY_ITEMS])
    if len(problems) > SUMMARY_ITEMS:
        text += f"; and {len(problems) - SUMMARY_ITEMS} more problems"
    return text
