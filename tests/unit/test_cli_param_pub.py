"""`pam param` and `pam topic pub` without DDS: value parsing, output formats, message filling."""
from __future__ import annotations

import array

import pytest
import yaml
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, ParameterType

from pam_bringup import param, topic
from pam_bringup.graph import absolute_node_name
from pam_bringup.message_fields import FieldError, fill_message, parse_values


# ---------------------------------------------------------------- pam param

@pytest.mark.parametrize("text, kind, value", [
    ("0.01", ParameterType.PARAMETER_DOUBLE, 0.01),
    ("1", ParameterType.PARAMETER_INTEGER, 1),
    ("true", ParameterType.PARAMETER_BOOL, True),
    ("[1.0, 2.0]", ParameterType.PARAMETER_DOUBLE_ARRAY, [1.0, 2.0]),
    ("[1, 2]", ParameterType.PARAMETER_INTEGER_ARRAY, [1, 2]),
    ("sine", ParameterType.PARAMETER_STRING, "sine"),
    ("'0.5'", ParameterType.PARAMETER_STRING, "0.5"),
    ("a: b: c", ParameterType.PARAMETER_STRING, "a: b: c"),    # not YAML: a string, as ros2
    ("1e-9", ParameterType.PARAMETER_DOUBLE, 1e-9),            # as -p and params files read it
    ("-3E5", ParameterType.PARAMETER_DOUBLE, -3e5),
    ("1.0e-9", ParameterType.PARAMETER_DOUBLE, 1e-9),
    ("'1e-9'", ParameterType.PARAMETER_STRING, "1e-9"),        # quoted: a string
    ("[1e-3, 2]", ParameterType.PARAMETER_DOUBLE_ARRAY, [1e-3, 2.0]),
    ("1e", ParameterType.PARAMETER_STRING, "1e"),
])
def test_value_is_read_as_yaml_like_ros2_param_set(text, kind, value):
    parsed = param.parse_value(text)
    assert parsed.type == kind
    assert param.python_value(parsed) == value


@pytest.mark.parametrize("text, words", [
    ("{a: 1}", "is a mapping"), ("~", "is null"), ("[1, a]", "a list of mixed kinds"),
    ("[true, 1]", "a list of mixed kinds"), ("[]", "an empty list"),
])
def test_yaml_that_is_no_parameter_value_is_one_clear_refusal(text, words):
    with pytest.raises(param.ParamError) as error:
        param.parse_value(text)
    message = str(error.value)
    assert message.startswith("Setting parameter failed: ") and words in message
    assert "\n" not in message


@pytest.mark.parametrize("text, sent", [
    ("{a: 1}", "{a: 1}"), ("-25", "-25"), ("'-35, -25'", "-35, -25"), ("sine", "sine"),
])
def test_a_string_parameter_is_sent_a_string(text, sent):
    value = param.string_value(text)
    assert value.type == ParameterType.PARAMETER_STRING and value.string_value == sent


def test_an_integer_for_a_double_parameter_is_sent_as_a_double():
    widened = param.widened(param.parse_value("0"), ParameterType.PARAMETER_DOUBLE)
    assert widened.type == ParameterType.PARAMETER_DOUBLE and widened.double_value == 0.0
    arr = param.widened(param.parse_value("[1, 2]"), ParameterType.PARAMETER_DOUBLE_ARRAY)
    assert param.python_value(arr) == [1.0, 2.0]
    kept = param.widened(param.parse_value("0"), ParameterType.PARAMETER_STRING)
    assert kept.type == ParameterType.PARAMETER_INTEGER    # the node refuses it, with a reason


def test_get_and_describe_print_like_ros2_param():
    assert param.format_get(param.parse_value("0.01")) == "Double value is: 0.01"
    assert param.format_get(param.parse_value("[1.0, 2.0]")) == "Double values are: [1.0, 2.0]"
    assert param.format_get(param.parse_value("true"), hide_type=True) == "True"
    descriptor = ParameterDescriptor(
        name="amplitude", type=ParameterType.PARAMETER_DOUBLE, read_only=True,
        description="Half the peak-to-peak excursion.", additional_constraints="unit: m",
        floating_point_range=[FloatingPointRange(from_value=0.0, to_value=0.025, step=0.0)])
    assert param.format_descriptor(descriptor).splitlines() == [
        "Parameter name: amplitude", "  Type: double",
        "  Description: Half the peak-to-peak excursion.", "  Constraints:",
        "    Read only: true", "    Min value: 0.0", "    Max value: 0.025",
        "    Additional constraints: unit: m"]


def test_dump_is_a_params_file_rcl_loads():
    values = {"amplitude": 0.01, "port": "/dev/ttyUSB0", "poles": "", "ratio": "0.5",
              "qos_overrides./diagnostics.publisher.depth": 10, "calibration": [],
              "coefficients": [-0.0625, 0.025], "ilc": False}
    text = param.dump_text("/left/tracker", values)
    document = yaml.safe_load(text)
    body = document["/left/tracker"]["ros__parameters"]
    assert body["qos_overrides"]["/diagnostics"]["publisher"]["depth"] == 10
    assert body["ratio"] == "0.5" and body["poles"] == "" and body["ilc"] is False
    assert "calibration" not in body and "# left out" in text and "calibration" in text
    assert list(body) == sorted(body)


def test_unknown_parameter_names_the_closest():
    assert param.unknown_parameter("/tracker", "sensr_rate", ["sensor_rate", "latency"]) == \
        "node /tracker: unknown parameter 'sensr_rate' (did you mean 'sensor_rate'?)"


@pytest.mark.parametrize("text, name", [
    ("tracker", "/tracker"), ("/left/tracker", "/left/tracker"),
    ("left/tracker", "/left/tracker"), ("/sim/", "/sim")])
def test_node_names_are_absolute(text, name):
    assert absolute_node_name(text) == name


@pytest.mark.parametrize("argv", [
    [], ["get", "/tracker"], ["set", "/tracker", "x"], ["describe", "/tracker"], ["dump"],
    ["get", "/bad name", "x"], ["get", "/tracker", "x", "--timeout", "0"], ["frob", "/x"],
])
def test_param_usage_errors_exit_2(argv, capsys):
    assert param.main(argv) == 2
    assert "usage: pam param" in capsys.readouterr().err


# ---------------------------------------------------------------- message filling

def test_values_fill_nested_fields_and_convert_like_ros2_topic_pub():
    from sensor_msgs.msg import FluidPressure

    msg = FluidPressure()
    fill_message(msg, parse_values("{fluid_pressure: 2.0e5, header: {frame_id: muscle}}"))
    assert msg.fluid_pressure == 2.0e5 and msg.header.frame_id == "muscle"
    other = FluidPressure()
    fill_message(other, parse_values("{'fluid_pressure': 150000, 'variance': 1}"))  # dict-like
    assert other.fluid_pressure == 150000.0 and isinstance(other.variance, float)


def test_arrays_and_arrays_of_messages():
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory

    joints = JointState()
    fill_message(joints, parse_values("{name: [muscle], position: [0.01], velocity: [0]}"))
    assert list(joints.name) == ["muscle"] and isinstance(joints.position, array.array)
    assert list(joints.velocity) == [0.0]
    trajectory = JointTrajectory()
    fill_message(trajectory, parse_values(
        "{joint_names: [muscle], points: [{positions: [0.02], time_from_start: {sec: 2}}]}"))
    assert trajectory.points[0].positions[0] == 0.02
    assert trajectory.points[0].time_from_start.sec == 2
    diagnostics = DiagnosticArray()
    fill_message(diagnostics, parse_values("{status: [{level: 2, name: x}]}"))
    assert diagnostics.status[0].level == b"\x02"


def test_header_auto_is_stamped_at_each_publish():
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import FluidPressure

    msg = FluidPressure()
    restamp = fill_message(msg, parse_values("{header: auto, fluid_pressure: 1.0}"))
    restamp(Time(sec=12, nanosec=34))
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 34)


@pytest.mark.parametrize("text, words", [
    ("{fluid_presure: 2.0e5}", "has no field 'fluid_presure' (its fields: header, fluid_pressure"),
    ("{fluid_pressure: abc}", "field 'fluid_pressure' (double)"),
    ("{header: {stamp: {sec: 1.5}}}", "field 'header.stamp.sec' (int32): expected an integer"),
    ("{header: 3}", "header: expected a mapping"),
    ("[1, 2]", "values must be a mapping"),
    ("{fluid_pressure: [1", "not valid YAML"),
])
def test_bad_values_are_one_clear_error(text, words):
    from sensor_msgs.msg import FluidPressure

    with pytest.raises(FieldError) as error:
        fill_message(FluidPressure(), parse_values(text))
    assert words in str(error.value)


@pytest.mark.parametrize("argv", [
    ["pub"], ["pub", "/t"], ["pub", "/t", "std_msgs/msg/Float64", "--rate", "0"],
    ["pub", "/t", "std_msgs/msg/Float64", "--once", "--times", "3"],
    ["pub", "/t", "std_msgs/msg/Float64", "--times", "0"],
])
def test_pub_usage_errors_exit_2(argv, capsys):
    assert topic.main(argv) == 2
    assert "usage: pam topic" in capsys.readouterr().err


def test_pub_bad_type_or_values_fail_before_touching_dds(capsys):
    assert topic.main(["pub", "/t", "std_msgs/msg/Nope", "{}"]) == 1
    assert "unknown message type std_msgs/msg/Nope" in capsys.readouterr().err
    assert topic.main(["pub", "/t", "std_msgs/msg/Float64", "{dat: 1}"]) == 1
    assert "has no field 'dat'" in capsys.readouterr().err
