"""
A hidden rclpy node for the length of one `pam` verb: discovery, waits, service calls.

Every wait here is bounded (a deadline in seconds, or the context shutting
down on SIGINT/SIGTERM), so no verb can hang on a graph that never shows what
it waits for. There is no daemon: discovery starts when the verb does.
"""
from __future__ import annotations

import os
import re
import time

_NODE_NAME = re.compile(r"^(/[A-Za-z_][A-Za-z0-9_]*)+$")


class GraphError(RuntimeError):
    """The graph does not show what a verb needs; the message says what and for how long."""


def absolute_node_name(text: str) -> str:
    """
    Return a node name as ``/ns/name``: ``tracker`` -> ``/tracker``, ``left/tracker`` too.

    Raises
    ------
    ValueError
        When ``text`` is not a valid ROS node name.

    """
    name = text if text.startswith("/") else "/" + text
    name = name.rstrip("/") if len(name) > 1 else name
    if not _NODE_NAME.match(name):
        raise ValueError(f"not a node name: {text!r} (expected e.g. tracker or /left/tracker)")
    return name


def full_name(name: str, namespace: str) -> str:
    """Join a node's name and namespace as the graph reports them."""
    return ("" if namespace == "/" else namespace.rstrip("/")) + "/" + name


class GraphNode:
    """
    A hidden node on its own context, closed with the verb (use as a context manager).

    Parameters
    ----------
    verb : str
        Part of the node's name (``_pam_<verb>_<pid>``), so `ros2 node list -a` tells
        what a stray one was.

    """

    def __init__(self, verb: str):
        # rclpy: 0.1-0.2 s to import; `pam demo --help` and `pam rig --help` load this module
        # (for absolute_node_name) and need none of it
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        # Leading underscore: hidden, as ros2cli's own nodes are.
        self.node = Node(f"_pam_{verb}_{os.getpid()}", context=self.context,
                         start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def __enter__(self) -> "GraphNode":
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    def ok(self) -> bool:
        """Whether the context is still up (SIGINT/SIGTERM shut it down)."""
        return self.context.ok()

    def spin_for(self, seconds: float) -> None:
        """Spin for ``seconds`` s, or until the context shuts down."""
        deadline = time.monotonic() + seconds
        while self.ok() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, deadline - time.monotonic())))

    def close(self) -> None:
        """Destroy the node and shut its context down."""
        try:
            self.executor.remove_node(self.node)
            self.node.destroy_node()
            # before the context goes: a collected executor would destroy its guard
            # condition after it ("Exception ignored in Executor.__del__")
            self.executor.shutdown(timeout_sec=1.0)
        finally:
            self.context.try_shutdown()

    def resolve(self, topic: str) -> str:
        """Return ``topic`` as the absolute name it resolves to."""
        return self.node.resolve_topic_name(topic)

    def stop_requested(self) -> None:
        """Raise KeyboardInterrupt if a signal has shut the context down."""
        if not self.ok():
            raise KeyboardInterrupt

    # ------------------------------------------------------------ nodes and services

    def node_names(self, include_hidden: bool = False) -> list[str]:
        """Return the full names of the nodes in the graph, sorted."""
        names = {full_name(name, namespace)
                 for name, namespace in self.node.get_node_names_and_namespaces()
                 if include_hidden or not name.startswith("_")}
        return sorted(names)

    def wait_for_node(self, name: str, timeout: float) -> bool:
        """Spin until node ``name`` (absolute) is in the graph; False after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            self.stop_requested()
            if name in self.node_names(include_hidden=True):
                return True
            if time.monotonic() >= deadline:
                return False
            self.spin_for(0.1)

    def call(self, service_type, service: str, request, timeout: float):
        """
        Call ``service`` and return its response.

        Parameters
        ----------
        service_type : type
            The service class, e.g. ``rcl_interfaces.srv.GetParameters``.
        service : str
            Absolute service name.
        request
            The request message.
        timeout : float
            Seconds to wait for the service to appear, then again for the answer.

        Raises
        ------
        GraphError
            When the service does not appear or does not answer in time.

        """
        client = self.node.create_client(service_type, service)
        try:
            deadline = time.monotonic() + timeout
            while not client.service_is_ready():
                self.stop_requested()
                if time.monotonic() >= deadline:
                    raise GraphError(f"service {service} is not available "
                                     f"(waited {timeout:g} s)")
                self.spin_for(0.05)
            future = client.call_async(request)
            deadline = time.monotonic() + timeout
            while not future.done():
                self.stop_requested()
                if time.monotonic() >= deadline:
                    raise GraphError(f"no answer from {service} within {timeout:g} s")
                self.executor.spin_once(timeout_sec=0.05)
            if future.exception() is not None:
                raise GraphError(f"{service} failed: {future.exception()}")
            return future.result()
        finally:
            self.node.destroy_client(client)

    # ------------------------------------------------------------ topics

    def topic_types(self, topic: str) -> list[str]:
        """Return the types ``topic`` has in the graph now (empty if it is not there)."""
        for name, types in self.node.get_topic_names_and_types():
            if name == topic:
                return list(types)
        return []

    def wait_for_topic(self, topic: str, timeout: float | None) -> list[str]:
        """Spin until ``topic`` is in the graph; its types, or [] after ``timeout`` s."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            self.stop_requested()
            found = self.topic_types(topic)
            if found:
                return found
            if deadline is not None and time.monotonic() >= deadline:
                return []
            self.spin_for(0.1)

    def qos_for(self, topic: str):
        """Return the default QoS relaxed to what every publisher offers (as ros2 topic echo)."""
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # as in __init__

        qos = QoSProfile(depth=10)
        offered = [info.qos_profile for info in self.node.get_publishers_info_by_topic(topic)]
        if offered and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered):
            qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
        if any(q.reliability == ReliabilityPolicy.BEST_EFFORT for q in offered):
            qos.reliability = ReliabilityPolicy.BEST_EFFORT
        return qos
