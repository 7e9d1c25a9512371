"""`pam` flags spelt as ros2cli spells them, and what they do (no DDS: parsers and formatting)."""
from __future__ import annotations

import textwrap

import pytest
import yaml

from pam_bringup import param, topic
from pam_ros import messages


def _options(parser, *path) -> set[str]:
    """Return every option string of the sub-parser at ``path`` (``('echo',)``)."""
    for name in path:
        action = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
        parser = action.choices[name]
    return {opt for a in parser._actions for opt in a.option_strings}


# What ros2cli (ros2topic/verb/*.py, ros2param/verb/*.py, jazzy) calls the flags pam shares.
ROS2_FLAGS = {
    ("topic", "list"): {"-t", "--show-types", "-c", "--count-topics", "--include-hidden-topics",
                        "--spin-time"},
    ("topic", "echo"): {"--csv", "--field", "--full-length", "-f", "--truncate-length", "-l",
                        "--no-arr", "--no-str", "--once", "--timeout", "--qos-profile", "--qos-depth",
                        "--qos-history", "--qos-reliability", "--qos-durability"},
    ("topic", "hz"): {"--window", "-w"},
    ("topic", "pub"): {"-r", "--rate", "-p", "--print", "-1", "--once", "-t", "--times",
                       "-w", "--wait-matching-subscriptions", "--max-wait-time-secs"},
    ("param", "list"): {"--param-type"},
    ("param", "get"): {"--hide-type"},
    ("param", "load"): {"--no-use-wildcard", "--timeout"},
    ("param", "delete"): {"--timeout"},
}


@pytest.mark.parametrize("verb", sorted(ROS2_FLAGS), ids="-".join)
def test_shared_flags_have_the_ros2_spelling(verb):
    group, sub = verb
    parser = {"topic": topic.build_parser, "param": param.build_parser}[group]()
    assert ROS2_FLAGS[verb] <= _options(parser, sub)


def test_the_old_max_wait_time_is_a_hidden_alias(capsys):
    parser = topic.build_parser()
    for flag in ("--max-wait-time", "--max-wait-time-secs"):
        args = parser.parse_args(["pub", "/t", "std_msgs/msg/Float64", flag, "3"])
        assert args.max_wait_time_secs == 3.0
    assert parser.parse_args(["pub", "/t", "std_msgs/msg/Float64"]).max_wait_time_secs == 10.0
    with pytest.raises(SystemExit):
        parser.parse_args(["pub", "--help"])
    out = capsys.readouterr().out
    assert "--max-wait-time-secs" in out and "--max-wait-time " not in out


def _echo(*flags):
    return topic.build_parser().parse_args(["echo", "/t", *flags])


def test_echo_cuts_arrays_at_128_by_default_as_ros2():
    from std_msgs.msg import Float64MultiArray

    msg = Float64MultiArray(data=[float(i) for i in range(200)])
    shown = yaml.safe_load(topic.format_echo(msg, _echo()).removesuffix("---\n"))
    assert shown["data"] == [float(i) for i in range(128)] + ["..."]
    whole = yaml.safe_load(topic.format_echo(msg, _echo("--full-length")).removesuffix("---\n"))
    assert len(whole["data"]) == 200
    cut = yaml.safe_load(topic.format_echo(msg, _echo("-l", "2")).removesuffix("---\n"))
    assert cut["data"] == [0.0, 1.0, "..."]


def test_echo_field_selects_sub_fields_and_names_a_wrong_one():
    js = messages.joint_state(messages.stamp_from_ns(12_000_000_345), 0.01, -0.002, 1.25, 1e-5)
    stamp = topic.select_field(js, topic.field_path("header.stamp"))
    assert topic.format_echo(stamp, _echo()) == "sec: 12\nnanosec: 345\n---\n"
    assert topic.format_echo(topic.select_field(js, ["header", "stamp", "sec"]), _echo()) == \
        "12\n---\n"
    assert topic.format_echo(topic.select_field(js, ["position"]), _echo()) == \
        "- 0.01\n- 1.25\n---\n"
    with pytest.raises(topic.TopicError, match="header has no field 'stam'.*stamp, frame_id"):
        topic.select_field(js, ["header", "stam"])
    with pytest.raises(topic.TopicError, match="invalid --field"):
        topic.field_path("..")


def test_echo_csv_is_one_line_of_leaf_values_in_field_order():
    js = messages.joint_state(messages.stamp_from_ns(12_000_000_345), 0.01, -0.002, 1.25, 1e-5)
    assert topic.format_echo(js, _echo("--csv")) == \
        "12,345,,muscle,elbow,0.01,1.25,-0.002,1e-05\n"
    assert topic.format_echo(js, _echo("--csv", "-l", "1")) == "12,345,,m,0.01,-0.002\n"
    assert topic.message_to_csv(topic.select_field(js, ["header", "stamp"])) == "12,345"


def test_echo_qos_flags_take_ros2_words():
    args = _echo("--qos-reliability", "best_effort", "--qos-durability", "transient_local",
                 "--qos-depth", "5", "--qos-history", "keep_all")
    assert (args.qos_reliability, args.qos_durability, args.qos_depth, args.qos_history) == \
        ("best_effort", "transient_local", 5, "keep_all")
    assert topic.main(["echo", "/t", "--qos-reliability", "sometimes"]) == 2
    assert _echo("--qos-profile", "sensor_data").qos_profile == "sensor_data"


def test_echo_qos_is_the_publishers_then_the_flags():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    class Graph:  # what GraphNode.qos_for gives for a reliable, volatile publisher
        def qos_for(self, _topic):
            return QoSProfile(depth=10)

    plain = topic.echo_qos(Graph(), "/t", _echo())
    assert (plain.reliability, plain.durability, plain.depth) == \
        (ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE, 10)
    flagged = topic.echo_qos(Graph(), "/t", _echo("--qos-reliability", "best_effort",
                                                  "--qos-durability", "transient_local",
                                                  "--qos-depth", "3", "--qos-history",
                                                  "keep_last"))
    assert (flagged.reliability, flagged.durability, flagged.depth, flagged.history) == \
        (ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.TRANSIENT_LOCAL, 3,
         HistoryPolicy.KEEP_LAST)
    preset = topic.echo_qos(Graph(), "/t", _echo("--qos-profile", "sensor_data", "--qos-depth",
                                                 "7"))
    assert (preset.reliability, preset.depth) == (ReliabilityPolicy.BEST_EFFORT, 7)
    from rclpy.qos import QoSPresetProfiles
    assert QoSPresetProfiles.get_from_short_key("sensor_data").depth == 5  # the preset untouched


def test_list_counts_and_hides_hidden_topics_as_ros2():
    graph = [("/b", ["std_msgs/msg/Float64"]), ("/_pam/x", ["std_msgs/msg/Float64"]),
             ("/a/_hidden", ["std_msgs/msg/Float64"]), ("/a", ["std_msgs/msg/Float64"])]
    assert topic.format_topic_list(graph, show_types=False) == ["/a", "/b"]
    assert topic.format_topic_list(graph, False, include_hidden=True) == \
        ["/_pam/x", "/a", "/a/_hidden", "/b"]
    assert topic.format_topic_list(graph, False, count=True) == ["2"]
    assert topic.format_topic_list(graph, False, include_hidden=True, count=True) == ["4"]


def test_param_load_reads_the_nodes_section_and_the_wildcard(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text(textwrap.dedent("""\
        /left/example:
          ros__parameters:
            amplitude: 0.02
            gains: {kp: 2.0}
        /**:
          ros__parameters:
            mode: slow
        /other:
          ros__parameters:
            amplitude: 0.5
        """))
    names = {p.name for p in param.file_parameters(str(path), "/left/example", True)}
    assert names == {"amplitude", "gains.kp", "mode"}
    names = {p.name for p in param.file_parameters(str(path), "/left/example", False)}
    assert names == {"amplitude", "gains.kp"}
    with pytest.raises(param.ParamError, match="no params file"):
        param.file_parameters(str(tmp_path / "none.yaml"), "/x", True)
    (tmp_path / "bad.yaml").write_text("[1, 2")
    with pytest.raises(param.ParamError, match="cannot load"):
        param.file_parameters(str(tmp_path / "bad.yaml"), "/x", True)


def test_param_load_prints_a_line_per_parameter_as_ros2():
    from rcl_interfaces.msg import SetParametersResult

    done, failed = param.load_lines(
        ["a", "b"], [SetParametersResult(successful=True),
                     SetParametersResult(successful=False, reason="read-only")])
    assert done == ["Set parameter a successful"]
    assert failed == ["Set parameter b failed: read-only"]


@pytest.mark.parametrize("argv", [["load", "/x"], ["delete", "/x"], ["load"]])
def test_param_load_and_delete_usage_errors_exit_2(argv, capsys):
    assert param.main(argv) == 2
    assert "usage: pam param" in capsys.readouterr().err


def test_bag_record_takes_s_mcap_and_refuses_other_storage(capsys):
    from pam_bag import record

    assert record.parse_args(["-s", "mcap", "-a", "-o", "x.mcap"]).storage == "mcap"
    with pytest.raises(SystemExit) as exit_:
        record.parse_args(["-s", "sqlite3", "-a", "-o", "x.mcap"])
    assert exit_.value.code == 2
    assert "storage 'sqlite3' is not available: this recorder writes MCAP only" in \
        capsys.readouterr().err
