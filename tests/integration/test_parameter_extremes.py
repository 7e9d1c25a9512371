"""Every live parameter of the running nodes, set over the parameter services to extreme values.

The sim, the tracker, the driver on a virtual PIC and the bridge run as real processes.
Their live parameters are found as a client finds them (``list_parameters``, then
``describe_parameters``: the ones not read-only), and hypothesis sets one to three of
them at once, on one node, to values of any type (tests/extreme_values.py, plus each
declared range's ends and the values just beyond). After each set every node must
still be running and answer a get; ``use_sim_time`` must be refused everywhere with a
reason; and at the end the driver must still vent on a stall of the PIC (its watchdog)
and the tracker still hold 0 Pa without samples. The in-process test with many more
examples is tests/unit/test_parameter_extremes.py.
"""
from __future__ import annotations

import math
import socket
import sys
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers import call_service, set_parameters

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from extreme_values import any_value  # noqa: E402

pytestmark = pytest.mark.integration

PAM = str(Path(__file__).resolve().parents[2] / ".venv" / "bin" / "pam")
NODES = ("/sim_extremes/sim", "/tracker", "/driver", "/virtual_pic", "/bridge")
EXAMPLES = 60   # each a set over DDS and a get: the whole test well under a minute


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def live_parameters(node, target: str) -> dict:
    """``{name: descriptor}`` of the parameters ``target`` says may be set while it runs."""
    from rcl_interfaces.srv import DescribeParameters, ListParameters

    listed = call_service(node, node.create_client(ListParameters,
                                                   f"{target}/list_parameters"),
                          ListParameters.Request(), 30.0).result.names
    described = call_service(node, node.create_client(DescribeParameters,
                                                      f"{target}/describe_parameters"),
                             DescribeParameters.Request(names=list(listed)), 30.0)
    return {d.name: d for d in described.descriptors if not d.read_only}


def answers_a_get(node, target: str, name: str) -> bool:
    from rcl_interfaces.srv import GetParameters

    client = node.create_client(GetParameters, f"{target}/get_parameters")
    try:
        response = call_service(node, client, GetParameters.Request(names=[name]), 20.0)
        return len(response.values) == 1
    finally:
        node.destroy_client(client)


def range_edges(descriptor) -> list:
    """The ends of a declared range and the doubles just beyond them."""
    edges = []
    for bounds in list(descriptor.floating_point_range) + list(descriptor.integer_range):
        low, high = bounds.from_value, bounds.to_value
        if isinstance(low, float):
            edges += [low, high, math.nextafter(low, -math.inf), math.nextafter(high, math.inf),
                      math.nextafter(low, math.inf), low + 1e-300, low + 1e-9]
        else:
            edges += [low, high, low - 1, high + 1]
    return edges


def start_nodes(ros_process, tmp_path):
    link = str(tmp_path / "pic")
    pic = ros_process("pam_sim", "virtual_pic", "--ros-args", "-p", f"link:={link}",
                      "-p", "stall_duration:=2.0")
    assert pic.wait_for_output("ready at", 30), pic.output()
    procs = {
        "/virtual_pic": pic,
        "/driver": ros_process("pam_driver", "driver", "--ros-args", "-p", f"port:={link}"),
        "/tracker": ros_process("pam_controller", "tracker"),
        "/sim_extremes/sim": ros_process("pam_sim", "sim", "--ros-args",
                                         "-r", "__ns:=/sim_extremes"),
        "/bridge": ros_process(argv=[PAM, "bridge", "--port", str(free_port())],
                               name="bridge"),
    }
    assert procs["/driver"].wait_for_output("driver on", 30), procs["/driver"].output()
    assert procs["/tracker"].wait_for_output("ready", 30), procs["/tracker"].output()
    assert procs["/sim_extremes/sim"].wait_for_output("sim: physics", 30)
    assert procs["/bridge"].wait_for_output("listening on ws://", 60), procs["/bridge"].output()
    return procs


def test_no_value_of_any_live_parameter_stops_a_node_or_its_safety_functions(
        ros_process, rclpy_node, tmp_path):
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger

    procs = start_nodes(ros_process, tmp_path)
    live = {target: live_parameters(rclpy_node, target) for target in NODES}
    assert all(live.values()), {t: sorted(d) for t, d in live.items()}
    for target in NODES:                      # the clock of the watchdogs stays as started
        result, = set_parameters(rclpy_node, target, {"use_sim_time": True})
        assert not result.successful and "read-only" in result.reason, (target, result)
    choices = [(target, name) for target, names in live.items() for name in sorted(names)]

    def value_for(target, name):
        """Any value a quarter of the time, else one of its own kind near what it allows."""
        descriptor = live[target][name]
        near = [st.sampled_from(edges) for edges in [range_edges(descriptor)] if edges]
        for bounds in descriptor.floating_point_range:
            near.append(st.floats(bounds.from_value, bounds.to_value))
        for part in descriptor.additional_constraints.split("; "):
            if part.startswith("one of: "):
                near.append(st.sampled_from(part[len("one of: "):].split(", ")))
        if descriptor.type == 1:    # PARAMETER_BOOL
            near.append(st.booleans())
        if not near:
            return any_value()
        mixed = st.one_of(*near)
        return st.integers(0, 3).flatmap(lambda i: any_value() if i == 0 else mixed)

    def representable(value) -> bool:
        try:
            Parameter("x", value=value).to_parameter_msg()
        except Exception:   # noqa: BLE001 (an empty or mixed list no client can send)
            return False
        return True

    sets = st.sampled_from(choices).flatmap(lambda first: st.lists(
        st.sampled_from([c for c in choices if c[0] == first[0]]), min_size=0, max_size=2,
        unique=True).map(lambda more: [first, *[c for c in more if c != first]])).flatmap(
        lambda picked: st.tuples(st.just(picked[0][0]), st.fixed_dictionaries(
            {name: value_for(target, name) for target, name in picked})))
    outcomes = {"accepted": 0, "refused": 0}

    @settings(max_examples=EXAMPLES, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(drawn=sets)
    def one_set(drawn):
        target, values = drawn
        values = {name: value for name, value in values.items() if representable(value)}
        if not values:
            return
        results = set_parameters(rclpy_node, target, values, timeout=20.0)
        assert len(results) == len(values), (target, values, results)
        for result in results:
            outcomes["accepted" if result.successful else "refused"] += 1
            assert result.successful or result.reason.strip(), (target, values)
        dead = [t for t, proc in procs.items() if not proc.alive()]
        assert not dead, (target, values, {t: procs[t].output()[-2000:] for t in dead})
        name = next(iter(values))
        assert answers_a_get(rclpy_node, target, name), (target, values)

    started = time.monotonic()
    one_set()
    print("outcomes", outcomes)
    assert outcomes["refused"] and outcomes["accepted"], outcomes
    assert time.monotonic() - started < 120.0
    for target in NODES:
        assert answers_a_get(rclpy_node, target, "use_sim_time"), target

    # the driver still vents on a stall, whatever was set: its watchdog, then V; and the
    # tracker, whose samples the driver's frames are, holds 0 Pa while they are missing
    # the PIC's fault settings are the test's injector, not a safety function: a stall of
    # 2 s of clean frames again (a stall_duration of 0 set above would be no stall at all)
    reset = set_parameters(rclpy_node, "/virtual_pic", {
        "stall_duration": 2.0, "unplug_duration": 1.0, "corrupt_probability": 0.0,
        "drop_probability": 0.0, "payload": 0.0, "sensor_noise": 0.0})
    assert all(r.successful for r in reset), reset
    time.sleep(1.0)                       # frames again: the driver's watchdog is clear
    driver_before = len(procs["/driver"].output())
    tracker_before = len(procs["/tracker"].output())
    stall = rclpy_node.create_client(Trigger, "/virtual_pic/stall")
    answer = call_service(rclpy_node, stall, Trigger.Request(), 20.0)
    assert answer.success, answer.message
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and "safe state (V, tap 0) sent: watchdog" not in \
            procs["/driver"].output()[driver_before:]:
        time.sleep(0.05)
    assert "safe state (V, tap 0) sent: watchdog" in procs["/driver"].output()[driver_before:], \
        procs["/driver"].output()[-3000:]
    while time.monotonic() < deadline and "holding 0 Pa" not in \
            procs["/tracker"].output()[tracker_before:]:
        time.sleep(0.05)
    assert "holding 0 Pa" in procs["/tracker"].output()[tracker_before:], \
        procs["/tracker"].output()[-3000:]
    assert all(proc.alive() for proc in procs.values())
