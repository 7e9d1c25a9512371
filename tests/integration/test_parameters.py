"""pam_ros.parameters: settings declared with full descriptors, sets through the standard services."""
from __future__ import annotations

import os
import random
from dataclasses import dataclass

import pytest

from pam_core.settings import SettingError, setting

pytestmark = pytest.mark.integration


@dataclass(frozen=True)
class Example:
    port: str = setting("/dev/ttyUSB0", "Serial device of the PIC.")
    rate: float = setting(500.0, "Samples per second.", unit="Hz", low=0.0, low_open=True)
    amplitude: float = setting(0.01, "Half the peak-to-peak excursion.", unit="m", low=0.0,
                               high=0.025, live=True)
    mode: str = setting("fast", "How to go.", choices=("fast", "slow"), live=True)
    coefficients: tuple = setting((-0.0625, 0.025), "Calibration polynomial.", unit="m")


@pytest.fixture
def context():
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    ctx.try_shutdown()


def make_node(context, *ros_args):
    from rclpy.node import Node

    name = f"settings_{os.getpid()}_{random.randrange(1 << 30)}"
    return Node(name, context=context, cli_args=["--ros-args", *ros_args] if ros_args else None)


def call(node, client_node, service_type, suffix, request):
    from rclpy.executors import SingleThreadedExecutor

    client = client_node.create_client(service_type, f"/{node.get_name()}/{suffix}")
    assert client.wait_for_service(timeout_sec=20.0)
    future = client.call_async(request)
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    executor.add_node(client_node)
    try:
        executor.spin_until_future_complete(future, timeout_sec=20.0)
    finally:
        executor.shutdown()
    assert future.done(), f"no answer from {suffix}"
    return future.result()


def test_descriptors_and_sets_through_the_standard_services(context):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import DescribeParameters, SetParameters

    from pam_ros.parameters import LiveSettings, declare_settings

    node = make_node(context, "-p", "rate:=200")       # an integer for a float parameter
    settings = declare_settings(node, Example)
    assert settings.rate == 200.0
    applied = []

    def apply(old, new):
        if new.mode == "slow" and new.amplitude > 0.02:
            raise SettingError("slow mode is limited to 0.02 m")
        applied.append((old, new))

    live = LiveSettings(node, settings, apply)
    client = make_node(context)
    described = call(node, client, DescribeParameters, "describe_parameters",
                     DescribeParameters.Request(names=["rate", "amplitude", "mode", "port"]))
    rate, amplitude, mode, port = described.descriptors
    assert rate.read_only and port.read_only and not amplitude.read_only and not mode.read_only
    assert rate.description == "Samples per second." and "unit: Hz" in rate.additional_constraints
    assert rate.type == ParameterType.PARAMETER_DOUBLE
    assert amplitude.floating_point_range[0].to_value == pytest.approx(0.025)
    assert "one of: fast, slow" in mode.additional_constraints

    def set_(name, value: ParameterValue):
        result = call(node, client, SetParameters, "set_parameters",
                      SetParameters.Request(parameters=[Parameter(name=name, value=value)]))
        return result.results[0]

    double = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=1e6)
    refused = set_("rate", double)
    assert not refused.successful and "read-only" in refused.reason
    assert node.get_parameter("rate").value == 200.0 and live.current.rate == 200.0

    ok = set_("amplitude", ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=0.022))
    assert ok.successful, ok.reason
    assert live.current.amplitude == 0.022 and applied[-1][1].amplitude == 0.022
    assert node.get_parameter("amplitude").value == 0.022

    for value, words in ((ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=0.5),
                          "amplitude"),
                         (ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                         double_value=float("nan")), "out of range"),
                         (ParameterValue(type=ParameterType.PARAMETER_STRING,
                                         string_value="0.01"), "type")):
        result = set_("amplitude", value)
        assert not result.successful and words in result.reason, result.reason
    assert live.current.amplitude == 0.022

    result = set_("mode", ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="slow"))
    assert not result.successful and "slow mode is limited" in result.reason
    assert live.current.mode == "fast" and node.get_parameter("mode").value == "fast"
    assert live.diagnostic_values()["parameter_changes"] == 1
    assert live.diagnostic_values()["parameter_sets_refused"] == 1   # range and type: rclpy
    client.destroy_node()
    node.destroy_node()


@pytest.mark.parametrize("args, words", [
    (("-p", "rte:=200.0"), "unknown parameter 'rte' (did you mean 'rate'?)"),
    (("-p", "rate:=0.0"), "rate must be > 0 Hz"),
    (("-p", "rate:=fast"), "rate must be of type float"),
    (("-p", "mode:=medium"), "mode must be one of: fast, slow"),
    (("-p", "amplitude:=0.5"), "amplitude must be [0, 0.025] m"),
])
def test_bad_overrides_are_one_clear_parameter_error(context, args, words):
    from pam_ros.node_main import ParameterError
    from pam_ros.parameters import declare_settings

    node = make_node(context, *args)
    try:
        with pytest.raises(ParameterError) as error:
            declare_settings(node, Example)
        assert words in str(error.value)
    finally:
        node.destroy_node()


def test_use_sim_time_is_read_only_and_any_failure_of_apply_refuses_the_set(context):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import DescribeParameters, SetParameters

    from pam_ros.parameters import LiveSettings, declare_settings

    node = make_node(context, "-p", "use_sim_time:=true")    # at start: taken
    settings = declare_settings(node, Example)
    assert node.get_parameter("use_sim_time").value is True

    def apply(old, new):
        if new.amplitude == 0.02:
            raise OverflowError("math range error")           # what killed the tracker
        if new.amplitude == 0.015:
            raise ZeroDivisionError("float division by zero")

    live = LiveSettings(node, settings, apply)
    client = make_node(context)
    described, = call(node, client, DescribeParameters, "describe_parameters",
                      DescribeParameters.Request(names=["use_sim_time"])).descriptors
    assert described.read_only and "watchdogs" in described.description

    def set_(name, value: ParameterValue):
        return call(node, client, SetParameters, "set_parameters", SetParameters.Request(
            parameters=[Parameter(name=name, value=value)])).results[0]

    result = set_("use_sim_time", ParameterValue(type=ParameterType.PARAMETER_BOOL,
                                                 bool_value=False))
    assert not result.successful and "read-only parameter: use_sim_time" in result.reason
    assert node.get_parameter("use_sim_time").value is True
    for amplitude, words in ((0.02, "OverflowError: math range error"),
                             (0.015, "ZeroDivisionError")):
        result = set_("amplitude", ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                  double_value=amplitude))
        assert not result.successful and words in result.reason, result.reason
        assert "nothing changed" in result.reason
    assert live.current.amplitude == 0.01 and node.get_parameter("amplitude").value == 0.01
    ok = set_("amplitude", ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                          double_value=0.012))
    assert ok.successful and live.current.amplitude == 0.012     # the node answers on
    assert live.diagnostic_values()["parameter_sets_refused"] == 2
    long = set_("mode", ParameterValue(type=ParameterType.PARAMETER_STRING,
                                       string_value="y" * 100_000))
    assert not long.successful and len(long.reason) <= 300 and "100" in long.reason[-20:]
    assert len(live.diagnostic_values()["last_parameter_refusal"]) <= 300
    client.destroy_node()
    node.destroy_node()
