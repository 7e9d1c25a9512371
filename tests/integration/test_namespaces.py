"""Names: ``-r __ns:=/left`` moves driver, virtual_pic and sim (and their helper nodes) under it;
``-r __node:=NAME`` never gives two nodes one name."""
from __future__ import annotations

import time
from collections import Counter

import pytest

from helpers import spin_until
from pam_core.driver.pty_pic import PtyPic
from pam_model.valve import ValveChain

pytestmark = pytest.mark.integration

# Absolute by the contract, or ROS's own: the only names outside a node's namespace.
ROOT_TOPICS = {"/diagnostics", "/clock", "/rosout", "/parameter_events"}


def graph_of(node, namespace: str) -> dict:
    """{node name: set of its topic and service names} of every node in ``namespace``."""
    out = {}
    for name, ns in node.get_node_names_and_namespaces():
        if ns != namespace:
            continue
        names = set()
        for query in (node.get_publisher_names_and_types_by_node,
                      node.get_subscriber_names_and_types_by_node,
                      node.get_service_names_and_types_by_node):
            try:
                names |= {topic for topic, _ in query(name, ns)}
            except Exception:   # a node that left meanwhile
                pass
        out[name] = names
    return out


def outside(graph: dict, namespace: str) -> dict:
    """The names of ``graph`` not under ``namespace`` nor among ROOT_TOPICS, per node."""
    return {node: sorted(n for n in names if not n.startswith(namespace + "/")
                         and n not in ROOT_TOPICS)
            for node, names in graph.items()
            if any(not n.startswith(namespace + "/") and n not in ROOT_TOPICS for n in names)}


def test_driver_and_virtual_pic_under_a_namespace_publish_only_under_it(ros_process,
                                                                        rclpy_node, tmp_path):
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import FluidPressure, JointState

    link = tmp_path / "pic_link"
    pic = ros_process("pam_sim", "virtual_pic", "--ros-args", "-r", "__ns:=/left",
                      "-p", f"link:={link}", "-p", "baud:=115200.0")
    assert pic.wait_for_output("ready at", timeout=30.0), pic.output()
    driver = ros_process("pam_driver", "driver", "--ros-args", "-r", "__ns:=/left",
                         "-p", f"port:={link}", "-p", "baud:=115200")
    joint_states, root_joint_states, pressures, links = [], [], [], []
    rclpy_node.create_subscription(JointState, "/left/joint_states", joint_states.append, 50)
    rclpy_node.create_subscription(JointState, "/joint_states", root_joint_states.append, 50)
    rclpy_node.create_subscription(FluidPressure, "/left/muscle/pressure",
                                   lambda m: pressures.append(m.fluid_pressure), 50)
    rclpy_node.create_subscription(
        DiagnosticStatus, "/left/driver/link", links.append,
        QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.TRANSIENT_LOCAL))
    setpoint = rclpy_node.create_publisher(FluidPressure, "/left/muscle/pressure_setpoint", 10)
    assert spin_until(rclpy_node, lambda: len(joint_states) > 10 or not driver.alive(), 30.0), \
        driver.output() + pic.output()
    assert spin_until(rclpy_node, lambda: setpoint.get_subscription_count() > 0, 15.0)
    assert spin_until(rclpy_node, lambda: links, 10.0), "no /left/driver/link"

    # the loop closes under the namespace: a setpoint there reaches the emulated valve
    chain = ValveChain()
    target = chain.pressure_for_tap(chain.tap_for_pressure(3.0e5))

    def pressurised():
        setpoint.publish(FluidPressure(fluid_pressure=3.0e5))
        return bool(pressures) and abs(pressures[-1] - target) < 0.2e5
    assert spin_until(rclpy_node, pressurised, 30.0), pressures[-1:]

    graph = {}

    def complete():
        graph.update(graph_of(rclpy_node, "/left"))
        return {"driver", "driver_setpoints", "virtual_pic"} <= set(graph)
    assert spin_until(rclpy_node, complete, 10.0), sorted(graph)
    assert "/left/muscle/contraction" in graph["driver"]
    assert "/left/muscle/pressure_setpoint" in graph["driver_setpoints"]
    assert "/left/virtual_pic/stall" in graph["virtual_pic"]
    assert outside(graph, "/left") == {}
    root_nodes = {name for name, ns in rclpy_node.get_node_names_and_namespaces() if ns == "/"}
    assert not root_nodes & {"driver", "driver_setpoints", "virtual_pic"}, root_nodes
    for topic in ("/joint_states", "/muscle/contraction", "/muscle/pressure",
                  "/valve/current_command", "/driver/link"):
        assert rclpy_node.count_publishers(topic) == 0, topic
    assert rclpy_node.count_subscribers("/muscle/pressure_setpoint") == 0
    assert root_joint_states == []


def test_sim_under_a_namespace_publishes_only_under_it(ros_process, rclpy_node):
    from sensor_msgs.msg import JointState

    sim = ros_process("pam_sim", "sim", "--ros-args", "-r", "__ns:=/right")
    truth = []
    rclpy_node.create_subscription(JointState, "/right/sim/joint_states", truth.append, 50)
    assert spin_until(rclpy_node, lambda: len(truth) > 10 or not sim.alive(), 30.0), sim.output()
    graph = {}

    def complete():
        graph.update(graph_of(rclpy_node, "/right"))
        return {"sim", "sim_setpoints"} <= set(graph)
    assert spin_until(rclpy_node, complete, 10.0), sorted(graph)
    assert "/right/muscle/pressure_setpoint" in graph["sim_setpoints"]
    assert outside(graph, "/right") == {}
    for topic in ("/joint_states", "/sim/joint_states", "/muscle/contraction"):
        assert rclpy_node.count_publishers(topic) == 0, topic


def test_a_renamed_driver_and_its_setpoint_taker_keep_distinct_names(ros_process, rclpy_node,
                                                                     tmp_path):
    from sensor_msgs.msg import FluidPressure

    pic = PtyPic(tmp_path / "ttyPIC", rate=50.0)
    try:
        driver = ros_process("pam_driver", "driver", "--ros-args", "-r", "__node:=driver_a",
                             "-p", f"port:={pic.link}")
        setpoint = rclpy_node.create_publisher(FluidPressure, "/muscle/pressure_setpoint", 10)
        assert spin_until(rclpy_node, lambda: setpoint.get_subscription_count() > 0
                          or not driver.alive(), 30.0), driver.output()
        names = []

        def both():
            names[:] = [name for name, ns in rclpy_node.get_node_names_and_namespaces()
                        if name.startswith("driver")]
            return {"driver_a", "driver_a_setpoints"} <= set(names)
        assert spin_until(rclpy_node, both, 10.0), names
        assert max(Counter(names).values()) == 1, names
        # the renamed driver still takes setpoints on the contract's topic
        assert pic.wait_for_command(lambda c: c.vent, 10.0) is not None
        before = len(pic.commands)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and len(pic.commands) == before:
            setpoint.publish(FluidPressure(fluid_pressure=3.0e5))
            spin_until(rclpy_node, lambda: False, 0.1)
        got = pic.wait_for_command(lambda c: not c.vent, 5.0, after=before)
        assert got is not None and got.command.tap == 109
    finally:
        pic.close()
