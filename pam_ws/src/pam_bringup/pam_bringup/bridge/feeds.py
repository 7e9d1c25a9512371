"""What passes between the bridge's threads: per-client outboxes and per-topic feeds.

The take thread (ROS side) pushes each message into the outbox of every client
subscribed to its topic and never waits: an outbox is a bounded deque that drops its
oldest frame when full (counted), and wakes the client's sender on the asyncio loop
only when it was idle, so a burst costs one wake-up, not one per message. A feed's
``targets`` and ``taps`` are replaced whole (tuples) by the thread that changes them,
so the take thread reads a consistent set without a lock.
"""

from __future__ import annotations

from collections import deque
from typing import Callable

from pam_bringup.bridge.protocol import message_data


class Outbox:
    """A client's queue of binary frames: many pushes from one thread, drained by another.

    Parameters
    ----------
    depth : int
        Frames held; pushing onto a full outbox drops the oldest (``dropped`` counts them).
    wake : callable
        Called (thread-safely, e.g. ``loop.call_soon_threadsafe(event.set)``) when a frame
        arrives at an idle outbox.
    """

    def __init__(self, depth: int, wake: Callable[[], None]):
        if depth < 1:
            raise ValueError(f"outbox depth must be >= 1, got {depth}")
        self.depth = depth
        self._frames: deque = deque(maxlen=depth)
        self._wake = wake
        self._idle = True
        self.pushed = 0
        self.dropped = 0

    def push(self, frame: bytes) -> None:
        if len(self._frames) >= self.depth:
            self.dropped += 1  # deque(maxlen) drops the oldest on append
        self._frames.append(frame)
        self.pushed += 1
        if self._idle:
            self._idle = False
            self._wake()

    def rearm(self) -> None:
        """The consumer is about to drain: the next push after this wakes it again."""
        self._idle = True

    def pop(self) -> bytes | None:
        try:
            return self._frames.popleft()
        except IndexError:
            return None

    def __len__(self) -> int:
        return len(self._frames)


class Feed:
    """One topic as the bridge serves it: the clients subscribed and internal taps.

    ``targets``: ``(outbox, subscription_id)`` pairs; ``taps``: callables
    ``tap(receive_time_ns, payload)`` (the arm view). ``latched`` keeps the last message
    of a transient-local topic for clients that subscribe later.
    """

    def __init__(self, topic: str, type_name: str, msg_class=None, transient_local: bool = False):
        self.topic = topic
        self.type_name = type_name
        self.msg_class = msg_class
        self.transient_local = transient_local
        self.targets: tuple = ()
        self.taps: tuple = ()
        self.latched: deque = deque(maxlen=1)
        self.delivered = 0

    @property
    def wanted(self) -> bool:
        return bool(self.targets or self.taps)

    def deliver(self, receive_time_ns: int, payload: bytes) -> None:
        """Called on the take thread for each message of the topic."""
        self.delivered += 1
        for outbox, subscription_id in self.targets:
            outbox.push(message_data(subscription_id, receive_time_ns, payload))
        for tap in self.taps:
            tap(receive_time_ns, payload)
        if self.transient_local:
            self.latched.append((receive_time_ns, payload))

    def add_target(self, outbox: Outbox, subscription_id: int) -> None:
        self.targets = self.targets + ((outbox, subscription_id),)
        for receive_time_ns, payload in list(self.latched):
            outbox.push(message_data(subscription_id, receive_time_ns, payload))

    def remove_outbox(self, outbox: Outbox, subscription_id: int | None = None) -> None:
        """Drop ``outbox``'s subscription (all of its, when no id is given)."""
        self.targets = tuple(
            (o, s)
            for o, s in self.targets
            if not (o is outbox and (subscription_id is None or s == subscription_id))
        )

    def add_tap(self, tap) -> None:
        if tap not in self.taps:
            self.taps = self.taps + (tap,)

    def remove_tap(self, tap) -> None:
        self.taps = tuple(t for t in self.taps if t != tap)
