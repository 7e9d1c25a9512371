"""
What passes between the bridge's threads: per-client outboxes and per-topic feeds.

The take thread (ROS side) hands each feed the messages of one take, a batch; the feed
frames them (whole WebSocket frames, ``protocol.message_frame``) into the outbox of every
client subscribed to its topic and never waits. An outbox is bounded and drops its oldest
frames when full (counted); it wakes the client's sender on the asyncio loop only when it
was idle, so a turn of the take thread costs a client one wake-up and, on the sender's
side, one socket write. A
feed's ``targets`` and ``taps`` are replaced whole (tuples) by the thread that changes
them, so the take thread reads a consistent set without a lock.
"""

from __future__ import annotations

import threading
from collections import deque
from typing import Callable

from pam_bridge.protocol import message_frame


class Outbox:
    """
    Queue a client's frames: pushed in batches by one thread, taken whole by another.

    Parameters
    ----------
    depth : int
        Frames held; pushing onto a full outbox drops the oldest (``dropped`` counts them).
    wake : callable
        Called (thread-safely, e.g. ``loop.call_soon_threadsafe(event.set)``) when frames
        arrive at an idle outbox, one that the consumer has emptied since the last wake.

    """

    def __init__(self, depth: int, wake: Callable[[], None]):
        if depth < 1:
            raise ValueError(f"outbox depth must be >= 1, got {depth}")
        self.depth = depth
        self._frames: deque = deque(maxlen=depth)
        self._lock = threading.Lock()
        self._wake = wake
        self._idle = True
        self._staged: list = []
        self.pushed = 0
        self.dropped = 0

    def push_many(self, frames: list) -> None:
        """Append ``frames`` (bytes each), dropping the oldest beyond ``depth``."""
        with self._lock:
            over = len(self._frames) + len(frames) - self.depth
            if over > 0:
                self.dropped += over  # deque(maxlen) drops them from the left on extend
            self._frames.extend(frames)
            self.pushed += len(frames)
            wake, self._idle = self._idle, False
        if wake:
            self._wake()

    def push(self, frame: bytes) -> None:
        """Append one frame."""
        self.push_many([frame])

    def stage(self, frames: list) -> bool:
        """
        Hold ``frames`` for the next :meth:`flush` (the producing thread only).

        Returns
        -------
        bool
            True when nothing was staged before: the caller is to flush this outbox.

        """
        first = not self._staged
        self._staged.extend(frames)
        return first

    def flush(self) -> None:
        """Push what :meth:`stage` held, in one go."""
        staged, self._staged = self._staged, []
        if staged:
            self.push_many(staged)

    def take_all(self) -> list:
        """Return every queued frame, oldest first, and empty the outbox (the next push wakes)."""
        with self._lock:
            frames = list(self._frames)
            self._frames.clear()
            self._idle = True
        return frames

    def __len__(self) -> int:
        return len(self._frames)


class Feed:
    """
    Serve one topic: the clients subscribed and internal taps.

    ``targets``: ``(outbox, subscription_id)`` pairs; ``taps``: callables
    ``tap(receive_time_ns, payload)`` (the arm view), called with the newest message of
    each batch (a tap keeps only the latest). ``latched`` keeps the last message of a
    transient-local topic for clients that subscribe later.

    Parameters
    ----------
    topic : str
        Absolute topic name (or the name of a derived channel).
    type_name : str
        ``pkg/msg/Type`` (or the schema name of a derived channel).
    msg_class : type, optional
        The message class, for the ROS subscription.
    transient_local : bool
        Whether the last message is kept for late subscribers.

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

    def deliver_batch(self, batch: list, staged: list | None = None) -> None:
        """
        Hand on the messages of one take (called on the take thread).

        Parameters
        ----------
        batch : list of (int, bytes)
            ``(receive_time_ns, payload)`` pairs, oldest first; not empty.
        staged : list of Outbox, optional
            Stage the frames instead of pushing them, and add each outbox that had nothing
            staged yet to this list: the caller flushes them (once for all its feeds).

        """
        self.delivered += len(batch)
        frame = message_frame
        for outbox, subscription_id in self.targets:
            frames = [frame(subscription_id, t, payload) for t, payload in batch]
            if staged is None:
                outbox.push_many(frames)
            elif outbox.stage(frames):
                staged.append(outbox)
        newest = batch[-1]
        for tap in self.taps:
            tap(*newest)
        if self.transient_local:
            self.latched.append(newest)

    def deliver(self, receive_time_ns: int, payload: bytes) -> None:
        """Hand on one message (the arm view's derived channels)."""
        self.deliver_batch([(receive_time_ns, payload)])

    def add_target(self, outbox: Outbox, subscription_id: int) -> None:
        self.targets = self.targets + ((outbox, subscription_id),)
        latched = list(self.latched)  # one C call: the take thread may append meanwhile
        if latched:
            outbox.push_many([message_frame(subscription_id, t, p) for t, p in latched])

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
