"""
QoS profiles in rosbag2's ``offered_qos_profiles`` YAML form; what a recorder or player uses.

rosbag2 Jazzy (metadata version >= 9) writes a YAML sequence, one mapping per
publisher, with policy names as strings (``keep_last``, ``reliable``, ...) and
durations as ``{sec, nsec}``; "infinite" is RMW_DURATION_INFINITE,
``{sec: 9223372036, nsec: 854775807}``. Older bags use integers for the
policies; both are read.
"""
from __future__ import annotations

import yaml
from rclpy.duration import Duration
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)

INFINITE_NS = 0x7FFFFFFFFFFFFFFF  # RMW_DURATION_INFINITE
# Infinity as pre-Jazzy RMW implementations reported it; read back as infinite.
_LEGACY_INFINITE = {(0x7FFFFFFF, 0xFFFFFFFF), (0x7FFFFFFF, 0x7FFFFFFF)}

_POLICIES = {
    "history": HistoryPolicy,
    "reliability": ReliabilityPolicy,
    "durability": DurabilityPolicy,
    "liveliness": LivelinessPolicy,
}


def default_profile() -> QoSProfile:
    """Return the contract's default profile: reliable, volatile, keep-last 10."""
    return QoSProfile(depth=10)


def _policy_name(policy) -> str:
    return "unknown" if policy.name == "UNKNOWN" else policy.name.lower()


def _duration_dict(duration: Duration) -> dict:
    ns = duration.nanoseconds
    if ns >= INFINITE_NS or ns < 0:
        ns = INFINITE_NS
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def profile_to_dict(profile: QoSProfile) -> dict:
    """One profile as rosbag2 writes it (key order as rosbag2's YAML encoder)."""
    return {
        "history": _policy_name(profile.history),
        "depth": int(profile.depth),
        "reliability": _policy_name(profile.reliability),
        "durability": _policy_name(profile.durability),
        "deadline": _duration_dict(profile.deadline),
        "lifespan": _duration_dict(profile.lifespan),
        "liveliness": _policy_name(profile.liveliness),
        "liveliness_lease_duration": _duration_dict(profile.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }


def offered_qos_yaml(profiles: list[QoSProfile]) -> str:
    """Format the publishers' profiles as the ``offered_qos_profiles`` channel metadata."""
    return yaml.safe_dump([profile_to_dict(p) for p in profiles], sort_keys=False,
                          default_flow_style=False)


def _parse_policy(kind: str, value):
    enum = _POLICIES[kind]
    if isinstance(value, int):
        return enum(value)
    name = str(value).strip().upper()
    try:
        return enum[name]
    except KeyError:
        raise ValueError(f"unknown {kind} policy {value!r}") from None


def _parse_duration(value) -> Duration:
    sec, nsec = int(value["sec"]), int(value["nsec"])
    if (sec, nsec) in _LEGACY_INFINITE or sec * 1_000_000_000 + nsec >= INFINITE_NS:
        return Duration(nanoseconds=INFINITE_NS)
    return Duration(seconds=sec, nanoseconds=nsec)


def profile_from_dict(entry: dict) -> QoSProfile:
    """Read one entry of ``offered_qos_profiles``; history ``unknown`` gives keep-last 10."""
    history = _parse_policy("history", entry.get("history", "keep_last"))
    depth = int(entry.get("depth", 10) or 0)
    if history not in (HistoryPolicy.KEEP_LAST, HistoryPolicy.KEEP_ALL) or depth <= 0:
        history, depth = HistoryPolicy.KEEP_LAST, 10
    profile = QoSProfile(history=history, depth=depth)
    profile.reliability = _parse_policy("reliability", entry.get("reliability", "reliable"))
    profile.durability = _parse_policy("durability", entry.get("durability", "volatile"))
    profile.liveliness = _parse_policy("liveliness", entry.get("liveliness", "automatic"))
    for key in ("deadline", "lifespan", "liveliness_lease_duration"):
        if key in entry:
            setattr(profile, key, _parse_duration(entry[key]))
    profile.avoid_ros_namespace_conventions = bool(
        entry.get("avoid_ros_namespace_conventions", False))
    return profile


def profiles_from_yaml(text: str | None) -> list[QoSProfile]:
    """
    Read the profiles in an ``offered_qos_profiles`` value; ``[]`` when absent or empty.

    Raises
    ------
    ValueError
        When the text is not a YAML sequence of profile mappings.

    """
    if not text or not text.strip():
        return []
    try:
        entries = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"offered_qos_profiles is not YAML: {exc}") from None
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise ValueError("offered_qos_profiles is not a sequence of mappings")
    return [profile_from_dict(e) for e in entries]


def is_reliable(profile: QoSProfile) -> bool:
    return profile.reliability == ReliabilityPolicy.RELIABLE


def is_transient_local(profile: QoSProfile) -> bool:
    return profile.durability == DurabilityPolicy.TRANSIENT_LOCAL


def subscription_profile(offered: list[QoSProfile], depth: int) -> QoSProfile:
    """
    Choose what a recorder requests to match every publisher.

    As rosbag2's adapt_request_to_offers: reliable only if all publishers are
    reliable, transient-local only if all are; ``depth`` is the recorder's own
    queue (deep, so bursts wait rather than drop).
    """
    profile = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth)
    if offered and not all(is_reliable(p) for p in offered):
        profile.reliability = ReliabilityPolicy.BEST_EFFORT
    if offered and all(is_transient_local(p) for p in offered):
        profile.durability = DurabilityPolicy.TRANSIENT_LOCAL
    return profile


def publisher_profile(recorded: list[QoSProfile]) -> QoSProfile:
    """
    Choose what a player offers (rosbag2's adapt_offer_to_recorded_offers).

    The recorded profile if all publishers agreed, else the default; history is
    keep-last 10 either way.
    """
    if not recorded:
        return default_profile()
    first = recorded[0]
    same = all(p.reliability == first.reliability and p.durability == first.durability
               and p.liveliness == first.liveliness for p in recorded)
    if not same:
        return default_profile()
    profile = default_profile()
    profile.reliability = first.reliability
    profile.durability = first.durability
    return profile
