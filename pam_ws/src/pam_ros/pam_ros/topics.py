"""Topic names as ROS tools treat them (the recorder's ``-a`` and the bridge's offer)."""

from __future__ import annotations


def hidden_topic(topic: str) -> bool:
    """
    Tell whether ROS hides ``topic``: a name component starts with ``_``.

    Parameters
    ----------
    topic : str
        A topic name, absolute or relative.

    Returns
    -------
    bool
        True for a hidden topic (``ros2 topic list`` leaves it out by default).

    """
    return any(part.startswith("_") for part in topic.split("/") if part)
