"""The `sim` node as a real process: sensor topics, step response vs the batch simulator, safety, /clock."""
import time

import numpy as np
import pytest

from helpers import spin_until

pytestmark = pytest.mark.integration

BAR = 1.0e5


class Recorder:
    """Subscriptions that keep (receive time, message) per topic."""

    def __init__(self, node, topics):
        self.node = node
        self.data = {topic: [] for topic in topics}
        for topic, msg_type in topics.items():
            node.create_subscription(msg_type, topic, self._keeper(topic), 100)

    def _keeper(self, topic):
        def keep(msg):
            self.data[topic].append((time.monotonic(), msg))
        return keep

    def __getitem__(self, topic):
        return [msg for _, msg in self.data[topic]]

    def since(self, topic, t):
        return [msg for when, msg in self.data[topic] if when >= t]

    def clear(self):
        for rows in self.data.values():
            rows.clear()


def sim_topics():
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import FluidPressure, JointState
    from std_msgs.msg import Float64
    return {"/muscle/contraction": Float64, "/joint_states": JointState, "/sim/joint_states": JointState,
            "/muscle/pressure": FluidPressure, "/valve/current_command": Float64, "/diagnostics": DiagnosticArray}


def diag_values(msgs, name="sim: realtime"):
    """Key/values and level of the latest status called ``name``."""
    for msg in reversed(msgs):
        for status in msg.status:
            if status.name == name:
                return {kv.key: kv.value for kv in status.values}, status.level[0] if isinstance(
                    status.level, bytes) else status.level, status.message
    return None


def start_sim(ros_process, *params):
    args = ["--ros-args"]
    for p in params:
        args += ["-p", p]
    return ros_process("pam_sim", "sim", *args)


def wait_running(node, rec, proc, timeout=30.0):
    ok = spin_until(node, lambda: len(rec["/sim/joint_states"]) > 20 and len(rec["/muscle/pressure"]) > 2
                    or not proc.alive(), timeout)
    assert ok and proc.alive(), proc.output()


def setpoint_publisher(node, proc):
    from sensor_msgs.msg import FluidPressure
    pub = node.create_publisher(FluidPressure, "/muscle/pressure_setpoint", 10)
    assert spin_until(node, lambda: pub.get_subscription_count() > 0, 15.0), proc.output()

    def send(pressure):
        msg = FluidPressure()
        msg.fluid_pressure = float(pressure)
        pub.publish(msg)
    return send


def sim_seconds(stamp, epoch_ns):
    return (stamp.sec * 1_000_000_000 + stamp.nanosec - epoch_ns) * 1e-9


def test_sensor_topics_and_step_response_match_the_batch_simulator(ros_process, rclpy_node):
    from pam_model.params import load_params
    from pam_model.simulate import simulate
    from pam_model.valve import ValveChain

    from sensor_msgs.msg import JointState

    proc = start_sim(ros_process)
    rec = Recorder(rclpy_node, sim_topics())
    ahead_ns = []   # stamp minus the wall clock on receipt, per ground-truth sample
    rclpy_node.create_subscription(JointState, "/sim/joint_states", lambda m: ahead_ns.append(
        m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec - time.time_ns()), 1000)
    wait_running(rclpy_node, rec, proc)
    send = setpoint_publisher(rclpy_node, proc)

    # at rest: the contract's shapes and units
    js = rec["/joint_states"][-1]
    assert list(js.name) == ["muscle", "elbow"] and len(js.position) == 2 and len(js.velocity) == 2
    assert list(rec["/sim/joint_states"][-1].name) == ["muscle", "elbow"]
    assert rec["/valve/current_command"][-1].data == pytest.approx(4e-3)
    assert abs(rec["/muscle/contraction"][-1].data) < 1e-3

    send(3.0 * BAR)
    assert spin_until(rclpy_node, lambda: (diag_values(rec["/diagnostics"]) or ({},))[0].get(
        "setpoint_applied_at", "0") != "0", 10.0)
    spin_until(rclpy_node, lambda: False, 1.5)   # let the step response develop
    values = diag_values(rec["/diagnostics"])[0]
    applied_at = float(values["setpoint_applied_at"])
    epoch_ns = int(values["sim_epoch_ns"])

    valve = ValveChain()
    tap = valve.tap_for_pressure(3.0 * BAR)
    assert rec["/valve/current_command"][-1].data == pytest.approx(valve.current_for_tap(tap))

    truth = rec["/sim/joint_states"]
    t_live = np.array([sim_seconds(m.header.stamp, epoch_ns) for m in truth])
    x_live = np.array([m.position[0] for m in truth])
    theta_live = np.array([m.position[1] for m in truth])
    # the same command through pam_model's batch simulator on the 1 ms physics grid (zero-order hold)
    dt = 1e-3
    grid = np.arange(0.0, t_live[-1] + dt / 2, dt)
    command = np.where(grid >= applied_at - dt / 2, valve.pressure_for_tap(tap), 0.0)
    batch = simulate(load_params(), grid, command, initial_pressure=0.0)
    x_batch = np.interp(t_live, grid, batch.contraction)
    theta_batch = np.interp(t_live, grid, batch.elbow_angle)
    # Same model, same step, same command times: equal to integration round-off. Tolerance 1e-6 m
    # (a thousandth of a millimetre) and 1e-5 rad; timing noise of the machine cannot enter.
    assert np.max(np.abs(x_live - x_batch)) < 1e-6
    assert np.max(np.abs(theta_live - theta_batch)) < 1e-5

    # like the muscle of the tables: more pressure, more contraction, inside the 5 cm stroke
    from pam_model import statics
    final = x_live[-1]
    assert 0.005 < final < 0.05
    # settled where the fitted tables put the muscle at this pressure (pam_model's static map)
    assert final == pytest.approx(statics.equilibrium_contraction(load_params(), valve.pressure_for_tap(tap), 0.0),
                                  abs=2e-4)
    assert x_live[t_live < applied_at].max() < 1e-3
    measured = rec["/muscle/contraction"][-1].data
    assert abs(measured - final) < 0.5e-3   # quantised by the 10-bit ADC, rate-free at rest
    pressures = [m.fluid_pressure for m in rec["/muscle/pressure"]]
    assert max(pressures) <= valve.pressure_for_tap(tap) + 1.0
    # stamps: both in simulated time (epoch-based), which keeps up with the wall clock
    wall_now = time.time()
    assert abs(sim_seconds(rec["/joint_states"][-1].header.stamp, 0) - wall_now) < 5.0
    assert np.all(np.diff(t_live) > 0)
    # a sample is published once its simulated time has come, never ahead of it
    assert len(ahead_ns) > 100 and max(ahead_ns) <= 0, f"a stamp {max(ahead_ns) / 1e6:.3f} ms ahead of the wall clock"


def test_safety_seven_bar_is_clamped_and_invalid_setpoints_keep_the_last_valid(ros_process, rclpy_node):
    from pam_model.valve import ValveChain

    proc = start_sim(ros_process, "state_rate:=200.0")
    rec = Recorder(rclpy_node, sim_topics())
    wait_running(rclpy_node, rec, proc)
    send = setpoint_publisher(rclpy_node, proc)
    valve = ValveChain()
    top_current = valve.current_for_tap(valve.max_tap())

    send(7.0 * BAR)
    assert spin_until(rclpy_node, lambda: rec["/valve/current_command"]
                      and rec["/valve/current_command"][-1].data == pytest.approx(top_current), 10.0)
    spin_until(rclpy_node, lambda: False, 1.0)
    pressures = [m.fluid_pressure for m in rec["/muscle/pressure"]]
    assert max(pressures) <= 6.0 * BAR
    assert max(pressures) > 5.5 * BAR    # it did go up to the limit
    assert max(m.data for m in rec["/valve/current_command"]) <= top_current + 1e-12
    # the most the muscle contracts (at the limit) is still inside its 5 cm stroke, and more than at 3 bar
    x_top = rec["/sim/joint_states"][-1].position[0]
    assert 0.02 < x_top < 0.05

    for bad in (float("nan"), float("inf"), -1.0e5):
        send(bad)
    assert spin_until(rclpy_node, lambda: (diag_values(rec["/diagnostics"]) or ({},))[0].get(
        "setpoints_rejected") == "3", 10.0), proc.output()
    values, level, message = diag_values(rec["/diagnostics"])
    assert level == 1 and "rejected" in message        # WARN
    assert values["setpoints_clamped"] == "1"
    assert values["tap"] == str(valve.max_tap())       # the last valid command is kept
    t = time.monotonic()
    spin_until(rclpy_node, lambda: False, 0.3)
    assert all(m.data == pytest.approx(top_current) for m in rec.since("/valve/current_command", t))
    assert "setpoint rejected" in proc.output()


def test_clock_drives_use_sim_time_nodes(ros_process):
    import rclpy
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    proc = start_sim(ros_process, "publish_clock:=true", "clock_rate:=200.0")
    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node("pam_test_sim_time", context=context,
                parameter_overrides=[Parameter("use_sim_time", Parameter.Type.BOOL, True)])
    try:
        clocks = []
        node.create_subscription(Clock, "/clock", lambda m: clocks.append(m), 10)
        assert spin_until(node, lambda: len(clocks) > 50 or not proc.alive(), 30.0), proc.output()
        now_sim = node.get_clock().now().nanoseconds
        last = clocks[-1].clock.sec * 1_000_000_000 + clocks[-1].clock.nanosec
        assert node.get_clock().ros_time_is_active
        assert abs(now_sim - last) < 50_000_000          # the node's clock is /clock
        assert abs(last * 1e-9 - time.time()) < 5.0      # epoch-based: near wall time
        first = clocks[0].clock.sec + clocks[0].clock.nanosec * 1e-9
        w0 = time.monotonic()
        n0 = len(clocks)
        spin_until(node, lambda: False, 1.0)
        advanced = clocks[-1].clock.sec + clocks[-1].clock.nanosec * 1e-9 - first
        assert advanced > 0.5
        assert len(clocks) - n0 > 50                      # ~200 Hz
        assert time.monotonic() - w0 < 10
    finally:
        node.destroy_node()
        context.try_shutdown()


@pytest.mark.parametrize("param,message", [
    ("sensor_rate:=0.0", "sensor_rate"),
    ("max_pressure:=9.0e5", "max_pressure"),
    ("params_file:=/nonexistent/rig.yaml", "params_file"),
    ("payload:=-1.0", "payload"),
])
def test_bad_parameters_exit_2_with_a_clear_message(ros_process, param, message):
    proc = start_sim(ros_process, param)
    proc.popen.wait(30)
    out = proc.output()
    assert proc.popen.returncode == 2, out
    assert "parameter error" in out and message in out
    assert "Traceback" not in out


def test_live_noise_and_payload_apply_and_read_only_sets_are_refused(ros_process, rclpy_node):
    from pam_model import statics
    from pam_model.params import load_params
    from pam_model.valve import ValveChain

    from helpers import set_parameters

    proc = start_sim(ros_process, "seed:=5")
    rec = Recorder(rclpy_node, sim_topics())
    wait_running(rclpy_node, rec, proc)
    assert len({m.data for m in rec["/muscle/contraction"][-50:]}) == 1   # at rest, no noise

    for name, value, words in (("physics_rate", 500.0, "read-only"),
                               ("max_pressure", 1.0e5, "read-only"),
                               ("sensor_noise", -1.0, ""), ("payload", "heavy", "")):
        result = set_parameters(rclpy_node, "/sim", {name: value})[0]
        assert not result.successful and words in result.reason, (name, result.reason)

    ok = set_parameters(rclpy_node, "/sim", {"sensor_noise": 0.01})[0]
    assert ok.successful, ok.reason
    t = time.monotonic()
    assert spin_until(rclpy_node, lambda: len({m.data for m in rec.since(
        "/muscle/contraction", t)}) > 3, 10.0), "no noise on the measured contraction after the set"

    send = setpoint_publisher(rclpy_node, proc)
    params, valve = load_params(), ValveChain()
    pressure = valve.pressure_for_tap(valve.tap_for_pressure(3.0 * BAR))
    unloaded = statics.equilibrium_contraction(params, pressure, 0.0)
    loaded = statics.equilibrium_contraction(params, pressure, 0.5)
    send(3.0 * BAR)
    assert spin_until(rclpy_node, lambda: abs(rec["/sim/joint_states"][-1].position[0] - unloaded)
                      < 2e-4, 15.0)
    ok = set_parameters(rclpy_node, "/sim", {"payload": 0.5})[0]
    assert ok.successful, ok.reason
    assert spin_until(rclpy_node, lambda: abs(rec["/sim/joint_states"][-1].position[0] - loaded)
                      < 2e-4, 15.0), "the arm did not settle where 0.5 kg puts it"
    values = diag_values(rec["/diagnostics"])
    assert spin_until(rclpy_node, lambda: (diag_values(rec["/diagnostics"]) or ({},))[0].get(
        "parameter_changes") == "2", 5.0), values
