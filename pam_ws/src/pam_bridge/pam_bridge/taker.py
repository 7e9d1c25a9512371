"""
The bridge's ROS subscriptions, taken raw on a thread of their own.

As the recorder does (``pam_bag.record``): one wait set over every subscription, each
ready one drained with ``take_message(raw=True)``, then a short sleep so that each
wake-up takes a batch (``batch_period``) rather than one message: an executor calling
one Python callback per message cost several times more CPU at these rates. Only the
subscriptions the wait set found ready are taken from; each topic's batch (raw CDR
bytes and the middleware's receive times) goes to its ``Feed`` in one call, which
stages the framed messages in the subscribed clients' outboxes; each outbox is
flushed once per turn, so a client is woken at most once per ``batch_period``.
Nothing on this thread waits on a socket.

Subscriptions belong to a helper node that no executor spins and are created and
destroyed only on this thread: other threads say what they want (``want``/``release``)
and the loop applies it at its next turn.
"""

from __future__ import annotations

import threading
import time

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

WAIT_TIMEOUT_NS = 50_000_000  # the loop looks at wants, stop and the context this often


class Taker:
    """
    Raw subscriptions for the feeds that are wanted, served on one thread.

    Parameters
    ----------
    node : rclpy.node.Node
        The bridge node: its context and name (the helper is ``<name>_taker``).
    batch_period : float
        s between wake-ups; 0 takes each message as it comes.
    ticks : list of callables
        Called with the time (ns) after each batch (the arm view's throttled output).

    """

    def __init__(self, node: Node, batch_period: float, ticks=()):
        self._helper = Node(
            f"{node.get_name()}_taker",
            namespace=node.get_namespace(),
            context=node.context,
            start_parameter_services=False,
        )
        self._batch_period = batch_period
        self._ticks = list(ticks)
        self._lock = threading.Lock()
        self._wanted: dict[str, tuple] = {}  # topic -> (feed, qos)
        self._version = 0
        self._live: dict[str, tuple] = {}  # topic -> (subscription, feed, qos)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bridge-taker", daemon=True)
        self.error: BaseException | None = None
        self.taken = 0

    # -- any thread --------------------------------------------------------------------
    def want(self, feed, qos) -> None:
        with self._lock:
            self._wanted[feed.topic] = (feed, qos)
            self._version += 1

    def release(self, topic: str) -> None:
        with self._lock:
            if self._wanted.pop(topic, None) is not None:
                self._version += 1

    @property
    def node_name(self) -> str:
        return self._helper.get_name()

    @property
    def subscribed(self) -> list[str]:
        return sorted(self._live)

    def start(self) -> "Taker":
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
        self._helper.destroy_node()

    # -- the take thread -----------------------------------------------------------------
    def _apply_wants(self) -> bool:
        with self._lock:
            wanted = dict(self._wanted)
        changed = False
        for topic, (subscription, feed, qos) in list(self._live.items()):
            if topic not in wanted or wanted[topic] != (feed, qos):  # gone, or a new QoS
                del self._live[topic]
                self._helper.destroy_subscription(subscription)
                changed = True
        for topic, (feed, qos) in wanted.items():
            if topic not in self._live:
                subscription = self._helper.create_subscription(
                    feed.msg_class, topic, _never_called, qos, raw=True
                )
                self._live[topic] = (subscription, feed, qos)
                changed = True
        return changed

    def _run(self) -> None:
        context = self._helper.context
        seen_version = -1
        wait_set, entries = None, []
        staged: list = []  # outboxes holding frames of this turn, flushed once at its end
        try:
            while not self._stop.is_set() and context.ok():
                if self._version != seen_version:
                    seen_version = self._version
                    if self._apply_wants() or wait_set is None:
                        entries = [
                            (sub.handle, sub.msg_type, feed)
                            for sub, feed, _ in self._live.values()
                        ]
                        wait_set = (
                            _rclpy.WaitSet(len(entries), 0, 0, 0, 0, 0, context.handle)
                            if entries
                            else None
                        )
                woke = time.monotonic()
                if wait_set is None:
                    self._stop.wait(WAIT_TIMEOUT_NS / 1e9)
                else:
                    wait_set.clear_entities()
                    indices = [wait_set.add_subscription(handle) for handle, _, _ in entries]
                    wait_set.wait(WAIT_TIMEOUT_NS)
                    ready = wait_set.is_ready
                    for index, (handle, msg_type, feed) in zip(indices, entries):
                        if not ready("subscription", index):
                            continue  # nothing new: no take that would find nothing
                        take = handle.take_message
                        batch = []
                        while (taken := take(msg_type, True)) is not None:
                            batch.append((taken[1]["received_timestamp"], taken[0]))
                        if batch:
                            self.taken += len(batch)
                            feed.deliver_batch(batch, staged)
                now = time.time_ns()
                for tick in self._ticks:
                    tick(now)
                for outbox in staged:  # one push and at most one wake-up per client and turn
                    outbox.flush()
                staged.clear()
                rest = self._batch_period - (time.monotonic() - woke)
                if rest > 0 and wait_set is not None:
                    time.sleep(rest)
        except BaseException as exc:  # a shut-down context ends the loop; anything else is kept
            if context.ok() and not self._stop.is_set():
                self.error = exc
                raise


def _never_called(_msg) -> None:  # the helper node is never spun
    raise AssertionError("the bridge's taker node must not be spun by an executor")
