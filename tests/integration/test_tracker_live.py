"""
The running tracker's parameters through the standard services, and namespaces.

Described, read-only ones refused, live ones applied (and blended in), invalid or
infeasible ones refused with a reason; two namespaced rigs side by side.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

from helpers import call_service, set_parameters, spin_until

pytestmark = pytest.mark.integration


def set_parameter(node, name: str, value, target: str = "/tracker"):
    return set_parameters(node, target, {name: value})[0]


def status_values(diagnostics, name="tracker: control"):
    found = [s for array in diagnostics for s in array.status if s.name == name]
    return {kv.key: kv.value for kv in found[-1].values} if found else {}


def test_live_sets_on_the_running_tracker(ros_process, rclpy_node):
    from diagnostic_msgs.msg import DiagnosticArray
    from rcl_interfaces.srv import DescribeParameters
    from std_msgs.msg import Float64

    sim = ros_process("pam_sim", "sim", "--ros-args", "-p", "sensor_noise:=0.003")
    tracker = ros_process("pam_controller", "tracker", "--ros-args", "-p", "reference:=sine")
    references, diagnostics = [], []
    rclpy_node.create_subscription(Float64, "/tracker/reference",
                                   lambda m: references.append((time.monotonic(), m.data)), 50)
    rclpy_node.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, 10)
    assert tracker.wait_for_output("ready", timeout=30), tracker.output()
    assert spin_until(rclpy_node, lambda: len(references) > 200, 30), \
        (sim.output(), tracker.output())

    client = rclpy_node.create_client(DescribeParameters, "/tracker/describe_parameters")
    described = call_service(rclpy_node, client, DescribeParameters.Request(
        names=["max_pressure", "amplitude", "latency"]), 30.0).descriptors
    max_pressure, amplitude, latency = described
    assert max_pressure.read_only and not amplitude.read_only and latency.read_only
    assert "clamped" in max_pressure.description
    assert "unit: Pa" in max_pressure.additional_constraints
    assert "driver/link" in latency.description

    refused = set_parameter(rclpy_node, "max_pressure", 1.0e6)
    assert not refused.successful and "read-only" in refused.reason
    for name, value, words in (("amplitude", 0.04, "reaches only"),
                               ("amplitude", float("nan"), ""),
                               ("reference", "zigzag", "one of"),
                               ("amplitude", "big", "")):
        result = set_parameter(rclpy_node, name, value)
        assert not result.successful and words in result.reason, (name, value, result.reason)

    ok = set_parameter(rclpy_node, "amplitude", 0.005)
    assert ok.successful, ok.reason
    assert tracker.wait_for_output("blending into sine", timeout=15), tracker.output()
    changed_at = time.monotonic()
    assert spin_until(rclpy_node, lambda: references[-1][0] > changed_at + 3.5, 30)
    after = np.array([x for t, x in references if t > changed_at + 2.5])
    assert 0.008 < np.ptp(after) < 0.011, np.ptp(after)      # 2 x 5 mm, was 2 x 10 mm
    assert spin_until(rclpy_node, lambda: "amplitude" in status_values(diagnostics).get(
        "last_parameter_change", ""), 10)
    values = status_values(diagnostics)
    assert int(values["parameter_changes"]) == 1 and int(values["parameter_sets_refused"]) >= 1
    assert sim.alive() and tracker.alive()


def test_two_namespaced_rigs_each_follow_their_own(ros_process, rclpy_node):
    """
    Run sim + tracker under /left and /right (``-r __ns:=``), amplitudes 4 and 8 mm.

    Each arm follows its own tracker's reference, and nothing is published at the root names.
    """
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    rigs = {"/left": 0.004, "/right": 0.008}
    procs = []
    for ns, amplitude in rigs.items():
        # 100 Hz samples: four 500 Hz loops would starve this 2-core host (the trackers
        # measure the rate and design for it)
        procs.append(ros_process("pam_sim", "sim", "--ros-args", "-r", f"__ns:={ns}",
                                 "-p", "sensor_rate:=100.0", "-p", "state_rate:=100.0",
                                 name=f"sim{ns[1:]}"))
        procs.append(ros_process("pam_controller", "tracker", "--ros-args", "-r", f"__ns:={ns}",
                                 "-p", "reference:=sine", "-p", f"amplitude:={amplitude}",
                                 name=f"tracker{ns[1:]}"))
    truth = {ns: [] for ns in rigs}
    reference = {ns: [] for ns in rigs}
    for ns in rigs:
        rclpy_node.create_subscription(JointState, f"{ns}/sim/joint_states",
                                       lambda m, ns=ns: truth[ns].append(m.position[0]), 50)
        rclpy_node.create_subscription(Float64, f"{ns}/tracker/reference",
                                       lambda m, ns=ns: reference[ns].append(m.data), 50)
    for proc in procs[1::2]:
        assert proc.wait_for_output("samples arriving", timeout=60), proc.output()
    # 3 s of the sine after the 1 s lead-in at 100 Hz
    assert spin_until(rclpy_node, lambda: all(len(r) > 450 for r in reference.values()), 60), \
        ({ns: len(r) for ns, r in reference.items()}, [p.output()[-1500:] for p in procs])
    for ns, amplitude in rigs.items():
        followed = np.array(truth[ns][-250:])
        aimed = np.array(reference[ns][-250:])
        assert np.ptp(aimed) == pytest.approx(2 * amplitude, rel=0.05), (ns, np.ptp(aimed))
        assert np.ptp(followed) == pytest.approx(2 * amplitude, rel=0.3), (ns, np.ptp(followed))
        assert abs(np.mean(followed) - np.mean(aimed)) < 1.5e-3, ns
    topics = {name for name, _ in rclpy_node.get_topic_names_and_types()}
    rooted = sorted(t for t in topics if t.split("/")[1] not in ("left", "right")
                    and t not in ("/diagnostics", "/rosout", "/parameter_events"))
    assert not rooted, rooted
    for ns in rigs:
        assert {f"{ns}/joint_states", f"{ns}/muscle/pressure_setpoint",
                f"{ns}/tracker/reference"} <= topics
