"""
Trajectories against the sim, as real processes.

`pam move`, the status sequence, each rejection (ABORTED with the reason, the arm left alone),
replacement without a jump (the replaced one CANCELED), the elbow mapping, feasibility both
ways.

One sim + tracker pair serves the module (the tracker holds between the tests). Its watchdog
timeout is 1 s: a sample gap of the loaded 2-core host that trips the 0.2 s default aborts the
trajectory running then (as it must: tests/unit/test_tracker_trajectory.py), which is not what
these tests are about.
"""
from __future__ import annotations

import math
import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import PAM, RosProcess
from helpers import set_parameters, spin_until

pytestmark = pytest.mark.integration

ABORTED, SUCCEEDED, CANCELED = 6, 4, 5


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """Start sim + tracker (reference hold) once; stop them at the end of the module."""
    logs = tmp_path_factory.mktemp("trajectories")
    sim = RosProcess([PAM, "run", "pam_sim", "sim", "--ros-args", "-p", "sensor_noise:=0.003"],
                     logs / "sim.log")
    tracker = RosProcess([PAM, "run", "pam_controller", "tracker", "--ros-args",
                          "-p", "watchdog_timeout:=1.0"], logs / "tracker.log")
    try:
        assert tracker.wait_for_output("holding", timeout=60), (tracker.output(), sim.output())
        yield sim, tracker
    finally:
        tracker.stop()
        sim.stop()


@pytest.fixture
def listener(rclpy_node):
    """Return the test's subscriptions (statuses, references, diagnostics) and a publisher."""
    from action_msgs.msg import GoalStatusArray
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64
    from trajectory_msgs.msg import JointTrajectory

    from pam_ros.messages import ns_from_stamp

    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    state = {"statuses": {}, "history": [], "references": [], "diagnostics": []}

    def on_status(msg):
        for s in msg.status_list:
            stamp = ns_from_stamp(s.goal_info.stamp)
            if state["statuses"].get(stamp) != s.status:
                state["history"].append((stamp, s.status, bytes(s.goal_info.goal_id.uuid)))
            state["statuses"][stamp] = s.status

    rclpy_node.create_subscription(GoalStatusArray, "/tracker/trajectory_status", on_status,
                                   latched)    # depth 1: the array is the last 10 statuses
    # deep enough that this process, however slow, takes every reference the tracker publishes
    rclpy_node.create_subscription(Float64, "/tracker/reference", lambda m: state[
        "references"].append((time.monotonic(), m.data)), 2000)
    rclpy_node.create_subscription(DiagnosticArray, "/diagnostics", state["diagnostics"].append,
                                   20)
    state["publisher"] = rclpy_node.create_publisher(JointTrajectory, "/tracker/joint_trajectory",
                                                     10)
    assert spin_until(rclpy_node, lambda: state["publisher"].get_subscription_count() > 0, 30)
    return state


def send(node, listener, joint, points, stamp_ns=None):
    """Publish a trajectory of (time, position[, velocity[, acceleration]]); return its stamp."""
    from pam_bringup.move import build_trajectory

    stamp = time.time_ns() + 1_000_000_000 if stamp_ns is None else stamp_ns
    full = [tuple(p) + (None,) * (4 - len(p)) for p in points]
    listener["publisher"].publish(build_trajectory(joint, full, stamp))
    return stamp


def outcome(node, listener, stamp, timeout=20.0):
    final = (ABORTED, SUCCEEDED, CANCELED)
    assert spin_until(node, lambda: listener["statuses"].get(stamp) in final, timeout), \
        listener["statuses"]
    return listener["statuses"][stamp]


def reaches(node, listener, position, timeout=15.0) -> bool:
    """Spin until the references taken here (a backlog on a loaded host) end at ``position``."""
    return spin_until(node, lambda: listener["references"]
                      and abs(listener["references"][-1][1] - position) < 1e-6, timeout)


def pam_move(*args, timeout=60):
    """Run `pam move ARGS`, starting a second out (room for a build on the loaded host)."""
    return subprocess.run([str(PAM), "move", *args, "--start-delay", "1.0"], capture_output=True,
                          text=True, timeout=timeout, env=dict(os.environ))


def test_pam_move_runs_accepted_executing_succeeded(rig, rclpy_node, listener):
    result = pam_move("0.02", "--duration", "0.8")
    assert result.returncode == 0, result.stdout + result.stderr
    lines = result.stdout.splitlines()
    assert lines[:2] == ["ACCEPTED", "EXECUTING"] and lines[-1].startswith("SUCCEEDED")
    error_mm = float(lines[-1].split("final error ")[1].split(" mm")[0])
    assert abs(error_mm) <= 0.5
    spin_until(rclpy_node, lambda: False, 0.5)
    # the statuses seen here for that goal (a slow reader may miss one of the latched arrays)
    # come in the order ACCEPTED, EXECUTING, SUCCEEDED, with one UUID
    stamp = listener["history"][0][0]
    sequence = [status for s, status, _ in listener["history"] if s == stamp]
    assert sequence[-1] == SUCCEEDED and sequence == sorted(sequence)
    assert len({goal_id for s, _, goal_id in listener["history"] if s == stamp}) == 1
    assert reaches(rclpy_node, listener, 0.02)


@pytest.mark.parametrize("joint, points, words", [
    ("muscle", [], "no points"),
    ("knee", [(1.0, 0.02)], "joint_names"),
    ("muscle", [(1.0, math.nan)], "not finite"),
    ("muscle", [(1.0, 0.02), (0.5, 0.01)], "does not strictly increase"),
    ("muscle", [(0.5, 0.02, 0.0), (1.0, 0.02)], "differ from the first point"),
    ("muscle", [(1.0, 0.09)], "outside the reachable stroke"),
    ("muscle", [(0.05, 0.03)], "the muscle cannot make it"),
])
def test_each_rejection_is_aborted_with_the_reason_and_the_arm_holds(rig, rclpy_node, listener,
                                                                     joint, points, words):
    _sim, tracker = rig
    assert spin_until(rclpy_node, lambda: len(listener["references"]) > 20, 10)
    before = listener["references"][-1][1]
    stamp = send(rclpy_node, listener, joint, points)
    assert outcome(rclpy_node, listener, stamp) == ABORTED
    assert tracker.wait_for_output(words, timeout=10), tracker.output()[-2000:]
    since = time.monotonic()
    spin_until(rclpy_node, lambda: False, 0.5)
    after = [x for t, x in listener["references"] if t > since - 0.6]
    assert after and max(abs(x - before) for x in after) < 1e-9     # still holding


def test_a_start_entirely_in_the_past_is_aborted(rig, rclpy_node, listener):
    stamp = send(rclpy_node, listener, "muscle", [(1.0, 0.02)],
                 stamp_ns=time.time_ns() - 5_000_000_000)
    assert outcome(rclpy_node, listener, stamp) == ABORTED
    assert rig[1].wait_for_output("entirely in the past", timeout=10)


def test_replacement_mid_motion_is_continuous_and_cancels_the_old(rig, rclpy_node, listener):
    assert pam_move("0.005", "--duration", "0.8").returncode == 0
    first = send(rclpy_node, listener, "muscle", [(3.0, 0.03)])    # still moving at the swap
    assert spin_until(rclpy_node, lambda: listener["statuses"].get(first) == 2, 10)
    spin_until(rclpy_node, lambda: False, 0.6)
    second = send(rclpy_node, listener, "muscle", [(1.0, 0.012)])
    assert outcome(rclpy_node, listener, second) == SUCCEEDED
    assert listener["statuses"][first] == CANCELED
    assert rig[1].wait_for_output("replaced by a newer trajectory", timeout=5)
    assert reaches(rclpy_node, listener, 0.012)
    # no jump: one published reference per answered sample (2 ms apart, more if the tracker
    # skipped some on this loaded host); both moves are slower than 0.03 m/s, so a step of a
    # millimetre between consecutive references would be a jump of the desired position
    values = np.array([x for _, x in listener["references"][-2000:]])
    assert values.size > 500 and np.max(np.abs(np.diff(values))) < 1.0e-3, \
        float(np.max(np.abs(np.diff(values))))
    assert abs(values[-1] - 0.012) < 1e-6


def test_elbow_trajectories_map_through_the_geometry(rig, rclpy_node, listener):
    from pam_model.params import load_params

    geometry = load_params().geometry
    angle = float(geometry.angle_for_contraction(0.018))
    result = pam_move(f"{angle}", "--elbow", "--duration", "0.8")
    assert result.returncode == 0, result.stdout + result.stderr
    assert reaches(rclpy_node, listener, 0.018)


def test_slow_down_makes_an_infeasible_move_feasible(rig, rclpy_node, listener):
    assert pam_move("0.03", "--duration", "0.8").returncode == 0
    assert set_parameters(rclpy_node, "/tracker", {"infeasible": "slow_down"})[0].successful
    try:
        result = pam_move("0.005", "--duration", "0.1")     # down 25 mm in 0.1 s: too fast
        assert result.returncode == 0, result.stdout + result.stderr
        assert rig[1].wait_for_output("slowed down", timeout=5)
    finally:
        assert set_parameters(rclpy_node, "/tracker", {"infeasible": "reject"})[0].successful
    result = pam_move("0.03", "--duration", "0.08")
    assert result.returncode == 1 and "cannot make it" in result.stderr, result.stderr


def test_pam_move_files_and_errors(rig, tmp_path):
    trajectory = tmp_path / "move.yaml"
    trajectory.write_text("joint: muscle\npoints:\n  - {time: 0.6, position: 0.02}\n"
                          "  - {time: 1.2, position: 0.01}\n")
    result = pam_move("--file", str(trajectory))
    assert result.returncode == 0, result.stdout + result.stderr
    rows = tmp_path / "move.csv"
    rows.write_text("time,position\n0.6,0.015\n1.2,0.008\n")
    result = pam_move("--file", str(rows))
    assert result.returncode == 0, result.stdout + result.stderr
    bad = tmp_path / "bad.csv"
    bad.write_text("time,position\n0.6,fast\n")
    result = pam_move("--file", str(bad))
    assert result.returncode == 2 and "bad.csv:2" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    result = pam_move("0.02", "--namespace", "/nobody", "--timeout", "2")
    assert result.returncode == 1 and "no tracker subscribes" in result.stderr
    assert pam_move().returncode == 2
    assert Path(PAM).exists()
