"""
``bridge``: a Foxglove WebSocket server for the live graph (``ros2 run pam_bridge bridge``).

Threads: the executor (this node: graph discovery, ``/diagnostics``, the URDF on
``robot_description``), the take thread (``taker.Taker``: the raw subscriptions, only for
topics a client is subscribed to), the parameter worker (``parameters.ParameterWorker``)
and the WebSocket loop (``server.BridgeServer``). Every topic in the graph (a publisher, or
a subscriber other than the bridge itself) is advertised as ``cdr`` with its ``ros2msg``
schema (``pam_ros.schema``, the MCAP ros2 profile's form); two channels of the bridge's
own draw the arm: ``<node>/transforms`` (``foxglove.FrameTransforms``) and
``<node>/muscle`` (``foxglove.SceneUpdate``).
"""

from __future__ import annotations

import fnmatch
import os
import sys

from diagnostic_msgs.msg import DiagnosticArray
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from std_msgs.msg import String

from pam_ros.qos import is_transient_local, subscription_profile
from pam_ros.topics import hidden_topic
from pam_ros.schema import (
    DefinitionNotFound,
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    message_definition,
)
from pam_bridge import auth, protocol, scene
from pam_bridge.arm import ArmView
from pam_bridge.feeds import Feed
from pam_bridge.hints import bind_problem, open_hint
from pam_bridge.parameters import ParameterWorker
from pam_bridge.server import BridgeServer
from pam_bridge.settings import ALL_TOPICS, BridgeSettings
from pam_bridge.taker import Taker
from pam_ros import messages
from pam_ros.introspection import message_class
from pam_ros.node_main import ParameterError, main_for
from pam_ros.parameters import LiveSettings, declare_settings
from pam_model.params import load_params
from pam_model.urdf import robot_description

ROS_QUEUE_DEPTH = 100  # the bridge's subscription queues: batches wait there, not drop
DIAGNOSTICS_PERIOD = 1.0  # s
JOINT_STATES, PRESSURE, SETPOINT = "joint_states", "muscle/pressure", "muscle/pressure_setpoint"


class BridgeNode(Node):
    """Serve the live graph to Foxglove clients: channels, feeds, publishers, the arm in 3D."""

    SETTINGS = BridgeSettings
    NODE_NAME = "bridge"

    def __init__(self):
        super().__init__(self.NODE_NAME)
        self.settings = s = declare_settings(self, BridgeSettings)
        try:
            params = load_params(s.params_file) if s.params_file else load_params()
            urdf_text = robot_description(params, prefix=s.frame_prefix)
        except ValueError as exc:
            raise ParameterError(f"params_file {s.params_file!r}: {exc}") from None
        self.publishable = tuple(sorted({self.resolve_topic(t) for t in s.allow_publish}))
        patterns = () if ALL_TOPICS in s.topics else s.topics
        self._patterns = tuple(self._absolute(t) for t in patterns)
        self._publish_node = Node(f"{self.get_name()}_publish", namespace=self.get_namespace(),
                                  context=self.context, start_parameter_services=False)

        # channels: ids stay with (topic, type) for the node's life, as the spec allows
        self._ids = iter(range(1, 1 << 31))
        self._feeds: dict[tuple[str, str], tuple[int, Feed]] = {}
        self._advertised: dict[str, tuple[str, int]] = {}  # topic -> (type, channel id)
        self._skipped: set[tuple[str, str]] = set()
        own = self.get_fully_qualified_name()
        self.transforms_feed = Feed(own + "/transforms", FrameTransforms.DESCRIPTOR.full_name)
        self.scene_feed = Feed(own + "/muscle", SceneUpdate.DESCRIPTOR.full_name)
        derived = [(scene.channel_for(next(self._ids), feed.topic, cls), feed)
                   for feed, cls in ((self.transforms_feed, FrameTransforms),
                                     (self.scene_feed, SceneUpdate))]
        self.arm = ArmView(params, s.frame_prefix, s.transform_rate, self.transforms_feed,
                           self.scene_feed)
        self.live = LiveSettings(self, s, self._apply)
        self._arm_sources = [
            (self._feed(self.resolve_topic(topic), type_name), tap) for topic, type_name, tap in (
                (JOINT_STATES, "sensor_msgs/msg/JointState", self.arm.on_joint_state),
                (PRESSURE, "sensor_msgs/msg/FluidPressure", self.arm.on_pressure),
                (SETPOINT, "sensor_msgs/msg/FluidPressure", self.arm.on_setpoint))]

        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.pub_description = self.create_publisher(String, "robot_description", latched)
        self.pub_description.publish(String(data=urdf_text))
        self.pub_diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", 10)

        self.taker = Taker(self, s.batch_period, ticks=[self.arm.tick]).start()
        self._taker_name = (self.taker.node_name, self.get_namespace())
        self._generated_token_file = None
        try:
            token, shown_token = self._token(s)
        except auth.TokenError as exc:
            self.taker.stop()
            raise ParameterError(str(exc)) from None
        self.server = BridgeServer(s, self, name=f"pam bridge ({own})", token=token)
        self.parameter_worker = ParameterWorker(
            self, s.parameter_timeout,
            lambda entries: self.server.post(self.server.parameter_event, entries))
        try:
            self.port = self.server.start()
        except OSError as exc:
            self.taker.stop()
            self._remove_generated_token()
            raise ParameterError(bind_problem(s.host, s.port, exc)) from None
        self.parameter_worker.start()
        self.server.post(self.server.update_channels, derived, [])
        self._last_dropped = 0
        self._discover()
        self.create_timer(s.discovery_period, self._discover)
        self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics)
        scheme = "wss" if s.tls else "ws"
        self.get_logger().info(
            f"listening on {scheme}://{s.host}:{self.port} "
            f"(subprotocols {', '.join(protocol.SUBPROTOCOLS)}); clients may "
            f"publish to {', '.join(self.publishable) or 'no topic'}"
        )
        print(f"[bridge] listening on {scheme}://{s.host}:{self.port}", flush=True)
        if self._generated_token_file:
            print(f"[bridge] bound beyond localhost without token_file: clients must present "
                  f"the token generated in {self._generated_token_file} (mode 0600, removed "
                  f"when the bridge stops)", flush=True)
        elif token is not None:
            print(f"[bridge] clients must present the token of {s.token_file} "
                  f"(?token=... in the URL or an 'Authorization: Bearer' header)", flush=True)
        print(open_hint(scheme, s.host, self.port, shown_token), flush=True)

    def _token(self, s: BridgeSettings) -> tuple[str | None, str | None]:
        """
        Return (the token clients must present, the token to show in the printed URL).

        The token file's, or one generated (and shown) when the server is bound beyond
        localhost without one; (None, None) on localhost without a token file.
        """
        if s.token_file:
            token = auth.read_token(s.token_file)
            if auth.others_may_read(s.token_file):
                self.get_logger().warning(
                    f"token_file {s.token_file} may be read by other users: chmod 600 it")
            return token, None
        if auth.is_loopback(s.host):
            return None, None
        self._generated_token_file, token = auth.generate_token_file()
        return token, token

    def _remove_generated_token(self) -> None:
        if self._generated_token_file:
            try:
                os.unlink(self._generated_token_file)
            except OSError:
                pass
            self._generated_token_file = None

    # -- names -------------------------------------------------------------------------
    def _absolute(self, name: str) -> str:
        if name.startswith("/"):
            return name
        return self.get_namespace().rstrip("/") + "/" + name.lstrip("~/")

    def resolve_topic(self, name: str) -> str:
        """Return ``name`` made absolute in this node's namespace; ProtocolError if invalid."""
        try:
            return self.resolve_topic_name(name)
        except Exception as exc:  # noqa: BLE001 - rclpy raises its own exception kinds
            raise protocol.ProtocolError(f"{name!r} is not a valid topic name: {exc}") from None

    def may_publish(self, topic: str) -> bool:
        return topic in self.publishable

    def graph_type(self, topic: str) -> str | None:
        entry = self._advertised.get(topic)
        return entry[0] if entry else None

    def _offered(self, topic: str) -> bool:
        if hidden_topic(topic):
            return False
        return not self._patterns or any(fnmatch.fnmatchcase(topic, p) for p in self._patterns)

    # -- feeds (called from the WebSocket loop) --------------------------------------------
    def _feed(self, topic: str, type_name: str) -> Feed:
        key = (topic, type_name)
        if key not in self._feeds:
            self._feeds[key] = (next(self._ids), Feed(topic, type_name, message_class(type_name)))
        return self._feeds[key][1]

    def refresh_feed(self, feed: Feed) -> None:
        """Subscribe to the feed's topic if anyone wants it, else unsubscribe."""
        if feed is self.transforms_feed or feed is self.scene_feed:
            watched = bool(self.transforms_feed.targets or self.scene_feed.targets)
            for source, tap in self._arm_sources:
                source.add_tap(tap) if watched else source.remove_tap(tap)
                self.refresh_feed(source)
            return
        if not feed.wanted:
            self.taker.release(feed.topic)
            return
        offered = [info.qos_profile for info in self.get_publishers_info_by_topic(feed.topic)]
        # taps alone (the arm view) keep only the newest: a queue of one, one take a turn
        qos = subscription_profile(offered, ROS_QUEUE_DEPTH if feed.targets else 1)
        feed.transient_local = is_transient_local(qos)
        self.taker.want(feed, qos)

    def create_publisher_for_client(self, topic: str, msg_class):
        return self._publish_node.create_publisher(msg_class, topic, 10)

    def destroy_client_publisher(self, publisher) -> None:
        self._publish_node.destroy_publisher(publisher)

    def log(self, text: str) -> None:
        if self.context.ok():
            self.get_logger().info(text)
        else:   # stopping: rosout is gone with the context
            print(f"[{self.get_name()}] {text}", flush=True)

    # -- graph ---------------------------------------------------------------------------
    def _present(self, topic: str) -> bool:
        """
        Tell whether ``topic`` has a publisher, or a subscriber other than the bridge's own.

        As foxglove_bridge does, subscribed-only topics are offered too: a client learns the
        type it may publish there.
        """
        if self.count_publishers(topic):  # the common case, without building info objects
            return True
        return any(
            (info.node_name, info.node_namespace) != self._taker_name
            for info in self.get_subscriptions_info_by_topic(topic)
        )

    def _discover(self) -> None:
        current: dict[str, str] = {}
        for topic, types in self.get_topic_names_and_types():
            if not self._offered(topic) or not self._present(topic):
                continue
            current[topic] = types[0]
        removed = [
            channel_id
            for topic, (type_name, channel_id) in self._advertised.items()
            if current.get(topic) != type_name
        ]
        for topic in [
            t for t, (type_name, _) in self._advertised.items() if current.get(t) != type_name
        ]:
            del self._advertised[topic]
        added = []
        for topic, type_name in current.items():
            if topic in self._advertised or (topic, type_name) in self._skipped:
                continue
            try:
                schema = message_definition(type_name).encode()
                feed = self._feed(topic, type_name)
            except (DefinitionNotFound, LookupError, ValueError) as exc:
                self.get_logger().warning(f"not offering {topic} [{type_name}]: {exc}")
                self._skipped.add((topic, type_name))
                continue
            channel_id = self._feeds[(topic, type_name)][0]
            self._advertised[topic] = (type_name, channel_id)
            added.append(
                (
                    protocol.Channel(
                        channel_id, topic, MESSAGE_ENCODING, type_name, schema, SCHEMA_ENCODING
                    ),
                    feed,
                )
            )
        if added or removed:
            self.server.post(self.server.update_channels, added, removed)

    # -- parameters of the bridge itself (read-only ones are refused by rclpy) ----------------
    def _apply(self, old: BridgeSettings, new: BridgeSettings) -> None:
        if new.transform_rate != old.transform_rate:
            self.arm.set_rate(new.transform_rate)

    # -- diagnostics -------------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        for part, error in (
            ("take thread", self.taker.error),
            ("WebSocket server", self.server.error),
        ):
            if error is not None:
                print(
                    f"[{self.get_name()}] error: the {part} failed: {error!r}",
                    file=sys.stderr,
                    flush=True,
                )
                raise SystemExit(1)
        sessions = list(self.server.sessions.values())
        dropped = self.server.dropped_by_gone_clients + sum(x.outbox.dropped for x in sessions)
        values = {
            "port": self.port,
            "clients": len(sessions),
            "channels": len(self.server.channels),
            "ros_subscriptions": " ".join(self.taker.subscribed),
            "messages_taken": self.taker.taken,
            "dropped_total": dropped,
            "arm_updates": self.arm.published,
            "authentication": "token" if self.server.has_token else "none (localhost)",
            "refused_handshakes": self.server.refused,
            **self.live.diagnostic_values(),
        }
        for x in sessions:
            values[f"client {x.id}"] = (
                f"{x.address} {x.subprotocol}: sent {x.sent}, dropped "
                f"{x.outbox.dropped}, queued {len(x.outbox)}, "
                f"publishing {len(x.publications)}, errors {x.errors}"
            )
        if dropped > self._last_dropped:
            level = messages.WARN
            text = f"slow client(s): {dropped - self._last_dropped} oldest messages dropped"
        else:
            level, text = messages.OK, f"{len(sessions)} client(s)"
        self._last_dropped = dropped
        status = messages.diagnostic_status(f"{self.get_name()}: clients", level, text, values)
        self.pub_diagnostics.publish(
            messages.diagnostic_array(self.get_clock().now().to_msg(), status)
        )

    def shutdown(self) -> None:
        self.server.stop()
        self.parameter_worker.stop()
        self.taker.stop()
        self._publish_node.destroy_node()
        self._remove_generated_token()


main = main_for(BridgeNode)
