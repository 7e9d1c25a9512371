"""
A subscription served by a thread of its own, outside the executor.

rclpy's executors rebuild a wait set over every entity of a node (parameter
services, QoS event handlers, timers) before each callback, in Python: a
large share of the 2 ms a 500 Hz loop has per sample. A node that must answer
each sample at once (the tracker, the setpoint paths of the sim and the
driver) takes that one topic here instead: a wait set holding just this subscription, and the
callback runs as soon as the message is taken. The rest of the node (timers,
parameters, diagnostics) stays on the ordinary executor.

The subscription belongs to a helper node (``<node>_<suffix>``) that no
executor spins, so exactly one thread ever takes its messages. Callbacks run
on this thread: guard state they share with timer callbacks. The helper sits in
the node's namespace and ignores the process's ROS arguments: the topic is the
name the node itself resolves (``__ns``, remaps), and a ``-r __node:=NAME``
meant for the node does not give the helper the same name.
"""
from __future__ import annotations

import threading
from typing import Callable

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

WAIT_TIMEOUT_NS = 50_000_000  # wake up this often to notice stop() and a shut-down context


class SubscriptionThread:
    """
    Take ``topic`` on a dedicated thread and call ``callback(msg)`` for each message.

    Parameters
    ----------
    node : rclpy.node.Node
        The node it serves; its context and name are used.
    msg_type, topic, qos
        As for ``Node.create_subscription``.
    callback : callable
        Called with each deserialised message, on this thread.
    suffix : str
        Name suffix of the helper node that owns the subscription.

    """

    def __init__(self, node: Node, msg_type, topic: str, qos, callback: Callable,
                 suffix: str = "sub"):
        self._helper = Node(f"{node.get_name()}_{suffix}", namespace=node.get_namespace(),
                            context=node.context, use_global_arguments=False,
                            start_parameter_services=False)
        self._msg_type = msg_type
        self._callback = callback
        self._subscription = self._helper.create_subscription(
            msg_type, node.resolve_topic_name(topic), _never_called, qos)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"{topic} taker", daemon=True)
        self.error: BaseException | None = None

    def start(self) -> "SubscriptionThread":
        self._thread.start()
        return self

    def _run(self) -> None:
        context = self._helper.context
        handle = self._subscription.handle
        try:
            wait_set = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, context.handle)
            while not self._stop.is_set() and context.ok():
                wait_set.clear_entities()
                wait_set.add_subscription(handle)
                wait_set.wait(WAIT_TIMEOUT_NS)
                while not self._stop.is_set():
                    taken = handle.take_message(self._msg_type, False)
                    if taken is None:
                        break
                    self._callback(taken[0])
        except BaseException as exc:  # a shut-down context ends the loop; anything else is kept
            if context.ok() and not self._stop.is_set():
                self.error = exc
                raise

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout)
        self._helper.destroy_node()


def _never_called(_msg) -> None:  # the helper node is never spun
    raise AssertionError("SubscriptionThread's helper node must not be spun by an executor")
