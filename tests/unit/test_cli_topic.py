"""`pam topic` without DDS: YAML formatting (like `ros2 topic echo`), rate statistics, arguments."""
from __future__ import annotations

import math

import pytest
import yaml

from pam_bringup import topic
from pam_ros import messages
from pam_ros.yaml_format import message_to_dict, message_to_yaml


# ---------------------------------------------------------------- YAML like ros2 topic echo

def test_joint_state_yaml_matches_ros2_topic_echo_layout():
    msg = messages.joint_state(messages.stamp_from_ns(12_000_000_345), 0.01, -0.002, 1.25, 1e-5)
    assert message_to_yaml(msg) == (
        "header:\n"
        "  stamp:\n"
        "    sec: 12\n"
        "    nanosec: 345\n"
        "  frame_id: ''\n"
        "name:\n"
        "- muscle\n"
        "- elbow\n"
        "position:\n"
        "- 0.01\n"
        "- 1.25\n"
        "velocity:\n"
        "- -0.002\n"
        "- 1.0e-05\n"
        "effort: []\n"
    )


def test_float64_and_fluid_pressure_yaml():
    assert message_to_yaml(messages.float64(3)) == "data: 3.0\n"
    doc = message_to_yaml(messages.fluid_pressure(250000.0, messages.stamp_from_ns(1)))
    assert doc.splitlines() == ["header:", "  stamp:", "    sec: 0", "    nanosec: 1",
                                "  frame_id: muscle", "fluid_pressure: 250000.0", "variance: 0.0"]


def test_diagnostics_yaml_lists_nested_messages_and_bytes_as_characters():
    status = messages.diagnostic_status("sim: rate", messages.ERROR, "late", {"rate": 499.5})
    doc = message_to_yaml(messages.diagnostic_array(messages.stamp_from_ns(0), status))
    # ros2 topic echo prints the byte-typed level as a character: "\x02" for ERROR.
    assert '- level: "\\x02"\n  name: \'sim: rate\'\n  message: late\n' in doc
    assert "  values:\n  - key: rate\n    value: '499.5'\n" in doc
    assert yaml.safe_load(doc)["status"][0]["level"] == "\x02"


def test_yaml_round_trips_to_the_message_values_in_field_order():
    msg = messages.joint_state(messages.stamp_from_ns(7_500_000_000), 0.02, 0.1, 0.9, -0.3)
    loaded = yaml.safe_load(message_to_yaml(msg))
    assert list(loaded) == ["header", "name", "position", "velocity", "effort"]
    assert loaded == message_to_dict(msg)
    assert loaded["header"]["stamp"] == {"sec": 7, "nanosec": 500_000_000}
    assert loaded["position"] == [0.02, 0.9]


def test_fixed_arrays_no_arr_and_truncation():
    from geometry_msgs.msg import PoseWithCovariance

    msg = PoseWithCovariance()
    msg.covariance[0] = 2.5
    full = yaml.safe_load(message_to_yaml(msg))
    assert full["covariance"][:2] == [2.5, 0.0] and len(full["covariance"]) == 36
    assert all(isinstance(v, float) for v in full["covariance"])  # numpy scalars become plain floats
    assert yaml.safe_load(message_to_yaml(msg, no_arr=True))["covariance"] == "<array type: double[36]>"
    assert yaml.safe_load(message_to_yaml(msg, truncate_length=2))["covariance"] == [2.5, 0.0, "..."]
    js = messages.joint_state(messages.stamp_from_ns(0), 0.0, 0.0, 0.0, 0.0)
    assert message_to_dict(js, no_arr=True)["position"] == "<sequence type: double, length: 2>"
    assert message_to_dict(js, no_arr=True)["effort"] == []  # empty sequences stay lists, as in ros2
    assert message_to_dict(js, truncate_length=3)["name"] == ["mus...", "elb..."]
    assert message_to_dict(js, no_str=True)["name"] == ["<string length: <6>>", "<string length: <5>>"]


def test_non_message_is_a_clear_type_error():
    with pytest.raises(TypeError, match="not a ROS message"):
        message_to_yaml({"data": 1.0})


# ---------------------------------------------------------------- hz statistics

def test_rate_stats_of_known_arrival_times():
    stats = topic.rate_stats([0.0, 0.1, 0.3, 0.4])  # periods 0.1, 0.2, 0.1
    assert stats.rate == pytest.approx(3 / 0.4)
    assert stats.min_period == pytest.approx(0.1) and stats.max_period == pytest.approx(0.2)
    assert stats.std_dev == pytest.approx(math.sqrt(((0.1 - 0.4 / 3) ** 2 * 2 + (0.2 - 0.4 / 3) ** 2) / 3))
    assert stats.window == 4
    assert stats.format() == ("average rate: 7.500\n\tmin: 0.100s max: 0.200s std dev: 0.04714s window: 4")


def test_rate_stats_needs_two_distinct_arrivals():
    assert topic.rate_stats([]) is None
    assert topic.rate_stats([1.0]) is None
    assert topic.rate_stats([1.0, 1.0]) is None


def test_rate_window_keeps_the_last_n_arrivals():
    window = topic.RateWindow(3)
    for t in (0.0, 10.0, 10.5, 11.0):  # the 10 s gap falls out of the window
        window.add(t)
    assert len(window) == 3
    assert window.stats().rate == pytest.approx(2.0)
    with pytest.raises(ValueError, match="at least 2"):
        topic.RateWindow(1)


# ---------------------------------------------------------------- graph helpers

def test_single_type_and_topic_list_formatting():
    graph = [("/b", ["std_msgs/msg/Float64"]), ("/a", ["sensor_msgs/msg/JointState"])]
    assert topic.single_type("/a", graph) == "sensor_msgs/msg/JointState"
    assert topic.single_type("/missing", graph) is None
    with pytest.raises(topic.TopicError, match="several types"):
        topic.single_type("/x", [("/x", ["std_msgs/msg/Float64", "std_msgs/msg/String"])])
    assert topic.format_topic_list(graph, show_types=False) == ["/a", "/b"]
    assert topic.format_topic_list(graph, show_types=True) == [
        "/a [sensor_msgs/msg/JointState]", "/b [std_msgs/msg/Float64]"]


# ---------------------------------------------------------------- arguments (no node is started)

@pytest.mark.parametrize("argv", [
    [], ["nope"], ["echo"], ["hz"], ["hz", "/t", "--window", "1"], ["echo", "/t", "--timeout", "-1"],
    ["hz", "/t", "--duration", "0"], ["list", "--spin-time", "x"],
])
def test_usage_errors_exit_2_with_a_message(argv, capsys):
    assert topic.main(argv) == 2
    assert "usage: pam topic" in capsys.readouterr().err


def test_help_exits_0(capsys):
    assert topic.main(["--help"]) == 0
    assert "echo" in capsys.readouterr().out
