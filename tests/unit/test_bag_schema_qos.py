"""pam_ros.schema (rosbag2 ros2msg definitions) and pam_ros.qos (offered_qos_profiles YAML)."""
from __future__ import annotations

import pytest
import yaml
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from pam_ros import qos, schema


def test_joint_state_definition_has_each_dependency_once_in_rosbag2_form():
    text = schema.message_definition("sensor_msgs/msg/JointState")
    sections = text.split("\n" + "=" * 80 + "\n")
    headers = [s.splitlines()[0] for s in sections[1:]]
    assert headers == ["MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]
    assert "string[] name" in sections[0] and "float64[] position" in sections[0]


def test_nested_arrays_and_constants_are_followed():
    text = schema.message_definition("diagnostic_msgs/DiagnosticArray")
    headers = [line for line in text.splitlines() if line.startswith("MSG: ")]
    assert headers == ["MSG: std_msgs/Header", "MSG: diagnostic_msgs/DiagnosticStatus",
                       "MSG: builtin_interfaces/Time", "MSG: diagnostic_msgs/KeyValue"]


def test_field_dependencies_parse_rules():
    text = """# comment line
    uint8 OK=0
    string NAME="x"  # constant string
    Header header
    string<=10 bounded
    Point[] points
    geometry_msgs/Pose[3] poses
    other_pkg/msg/Thing[<=4] things
    float64 plain  # Fake/Type in a comment
    """
    assert schema.field_dependencies(text, "geometry_msgs") == [
        "std_msgs/Header", "geometry_msgs/Point", "geometry_msgs/Pose", "other_pkg/Thing"]


def test_missing_type_is_a_clear_error():
    with pytest.raises(schema.DefinitionNotFound, match="no_such_pkg/msg/Nope.msg"):
        schema.message_definition("no_such_pkg/msg/Nope")
    with pytest.raises(ValueError, match="not a message type name"):
        schema.message_definition("JointState")


def test_qos_yaml_is_rosbag2_jazzy_form_and_round_trips():
    profile = QoSProfile(depth=7, reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    profile.deadline = Duration(seconds=1, nanoseconds=5)
    text = qos.offered_qos_yaml([profile])
    entries = yaml.safe_load(text)
    assert list(entries[0]) == ["history", "depth", "reliability", "durability", "deadline", "lifespan",
                                "liveliness", "liveliness_lease_duration", "avoid_ros_namespace_conventions"]
    assert entries[0]["reliability"] == "best_effort" and entries[0]["history"] == "keep_last"
    assert entries[0]["deadline"] == {"sec": 1, "nsec": 5}
    back = qos.profiles_from_yaml(text)[0]
    assert back.reliability == ReliabilityPolicy.BEST_EFFORT
    assert back.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert back.depth == 7 and back.deadline.nanoseconds == 1_000_000_005


def test_qos_reads_legacy_integers_infinity_and_unknown_history():
    text = ("- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  liveliness: 1\n"
            "  deadline: {sec: 2147483647, nsec: 4294967295}\n"
            "  lifespan: {sec: 9223372036, nsec: 854775807}\n")
    back = qos.profiles_from_yaml(text)[0]
    assert back.history == HistoryPolicy.KEEP_LAST and back.depth == 10
    assert back.reliability == ReliabilityPolicy.RELIABLE
    assert back.durability == DurabilityPolicy.VOLATILE
    assert back.deadline.nanoseconds == qos.INFINITE_NS == back.lifespan.nanoseconds


@pytest.mark.parametrize("bad", ["[", "just a string", "- reliability: sometimes\n"])
def test_bad_qos_metadata_raises_value_error(bad):
    with pytest.raises(ValueError):
        qos.profiles_from_yaml(bad)


def test_absent_qos_metadata_means_default_publisher():
    assert qos.profiles_from_yaml(None) == [] and qos.profiles_from_yaml("") == []
    offered = qos.publisher_profile([])
    assert offered.reliability == ReliabilityPolicy.RELIABLE and offered.depth == 10


def test_subscription_adapts_to_offers_like_rosbag2():
    reliable, best = QoSProfile(depth=10), QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    assert qos.subscription_profile([reliable, reliable], 500).reliability == ReliabilityPolicy.RELIABLE
    assert qos.subscription_profile([reliable, best], 500).reliability == ReliabilityPolicy.BEST_EFFORT
    assert qos.subscription_profile([latched], 500).durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert qos.subscription_profile([latched, reliable], 500).durability == DurabilityPolicy.VOLATILE
    assert qos.subscription_profile([reliable], 500).depth == 500
