"""The tracker as a real process: against the sim, its watchdog, its parameter errors."""
import math
import time

import pytest

from helpers import spin_until

pytestmark = pytest.mark.integration


def subscribe(node, msg_type, topic, store, transform=lambda m: m):
    node.create_subscription(msg_type, topic,
                             lambda m: store.append((time.monotonic(), transform(m))), 50)


def on_grid(stamp_ns: int, epoch_ns: int, period_ns: int = 2_000_000) -> bool:
    """Return True for a stamp of the sim's 500 Hz samples (one's + k * 2 ms, within 1 us)."""
    residue = (stamp_ns - epoch_ns) % period_ns
    return min(residue, period_ns - residue) < 1000


def tracker_status(diagnostics):
    return [s for _, array in diagnostics for s in array.status if s.name == "tracker: control"]


def test_tracks_the_sim_with_stamped_safe_setpoints(ros_process, rclpy_node):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import FluidPressure, JointState
    from std_msgs.msg import Float64

    from pam_ros.messages import ns_from_stamp

    sim = ros_process("pam_sim", "sim", "--ros-args", "-p", "sensor_noise:=0.003", "-p", "seed:=3")
    tracker = ros_process("pam_controller", "tracker", "--ros-args", "-p", "reference:=sine")
    setpoints, samples, errors, diagnostics = [], [], [], []
    subscribe(rclpy_node, FluidPressure, "/muscle/pressure_setpoint", setpoints,
              lambda m: (ns_from_stamp(m.header.stamp), m.fluid_pressure))
    subscribe(rclpy_node, JointState, "/joint_states", samples,
              lambda m: ns_from_stamp(m.header.stamp))
    subscribe(rclpy_node, Float64, "/tracker/error", errors, lambda m: m.data)
    subscribe(rclpy_node, DiagnosticArray, "/diagnostics", diagnostics)
    assert tracker.wait_for_output("ready", timeout=30), tracker.output()
    assert spin_until(rclpy_node, lambda: len(errors) > 500, timeout=30), \
        (sim.output(), tracker.output())
    first = time.monotonic()
    spin_until(rclpy_node, lambda: time.monotonic() - first > 4.0 and tracker_status(diagnostics),
               timeout=15)

    values = [p for _, (_, p) in setpoints]
    assert all(math.isfinite(p) and 0.0 <= p <= 6.0e5 for p in values)
    # soft start: the reference is blended in from the arm at rest (without it the first
    # answers meet the sine 20 mm up and at full rate); median, as the host stalls at times
    start_up = sorted(abs(e) for _, e in errors[:100])
    assert start_up[len(start_up) // 2] < 2e-3, \
        f"start-up errors, mm: {[e * 1e3 for _, e in errors[:20]]}"
    # each answer carries the stamp of a sample the sim published: on the sim's 2 ms sample grid
    # (this process may miss samples on a loaded host, so the grid, not the set of samples it
    # received); a setpoint off the grid is the watchdog's safe 0 Pa
    sample_stamps = {s for _, s in samples}
    epoch = min(sample_stamps)
    assert all(on_grid(s, epoch) for s in sample_stamps)
    answered = [stamp for _, (stamp, p) in setpoints if on_grid(stamp, epoch)]
    assert len(answered) > 500 and set(answered) & sample_stamps
    assert all(p == 0.0 for _, (stamp, p) in setpoints if not on_grid(stamp, epoch))
    # after the start-up transient the measured error is small (it includes ADC steps and noise)
    recent = [e for t, e in errors if t > first + 1.5]
    rms = math.sqrt(sum(e * e for e in recent) / len(recent))
    # behaviour, not precision (that is the in-process unit tests' and the benchmark's job): it
    # follows the 1-3 cm sine, where holding still at rest would be off by ~21 mm RMS. On the
    # loaded 2-core host the sim's sample stamps lag its physics by up to ~0.1 s at times, which
    # the tracker reads as tracking error: hence the wide margin.
    assert rms < 10.0e-3, f"measured tracking error {rms * 1e3:.3f} mm RMS"
    status = tracker_status(diagnostics)[-1]
    values = {kv.key: kv.value for kv in status.values}
    assert float(values["loop_rate"]) > 0.0 and int(values["samples"]) > 500
    assert "saturation_count" in values and float(values["rms_error"]) < 10e-3


def test_watchdog_holds_zero_and_resumes(ros_process, rclpy_node):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import FluidPressure, JointState

    from pam_ros import messages

    tracker = ros_process("pam_controller", "tracker", "--ros-args", "-p", "watchdog_timeout:=0.2",
                          "-p", "reference:=sine", "-p", "feedforward:=none",
                          "-p", "feedback:=pid")
    setpoints, diagnostics = [], []
    subscribe(rclpy_node, FluidPressure, "/muscle/pressure_setpoint", setpoints,
              lambda m: (messages.ns_from_stamp(m.header.stamp), m.fluid_pressure))
    subscribe(rclpy_node, DiagnosticArray, "/diagnostics", diagnostics)
    publisher = rclpy_node.create_publisher(JointState, "/joint_states", 10)
    assert tracker.wait_for_output("ready", timeout=30), tracker.output()
    sent = set()

    def feed(duration, contraction, until=lambda: True):
        end = time.monotonic() + duration
        while time.monotonic() < end or not (until() or time.monotonic() > end + 20.0):
            ns = time.time_ns()
            sent.add(ns)
            publisher.publish(messages.joint_state(messages.stamp_from_ns(ns), contraction, 0.0,
                                                   1.5, 0.0))
            spin_until(rclpy_node, lambda: False, timeout=0.005)

    # wait for the tracker's subscription to match, then feed a contraction far below the reference
    assert spin_until(rclpy_node, lambda: publisher.get_subscription_count() > 0, timeout=15)
    # (it measures the sample rate from the first samples before it answers)
    # (the reference leads in from where the arm is: the first answers may be 0 Pa)
    feed(1.0, 0.0, until=lambda: any(stamp in sent and p > 0.0 for _, (stamp, p) in setpoints))
    answered = [p for _, (stamp, p) in setpoints if stamp in sent]
    assert answered and max(answered) > 0.0          # the loop pushes pressure up
    stop = time.monotonic()
    spin_until(rclpy_node, lambda: any(t > stop + 0.4 for t, _ in setpoints), timeout=5)
    after = [p for t, (stamp, p) in setpoints if t > stop + 0.35]
    assert after and all(p == 0.0 for p in after)    # held at the safe setpoint
    assert tracker.wait_for_output("holding 0 Pa", timeout=5)
    assert any(s.level == messages.ERROR for s in tracker_status(diagnostics))
    resume = time.monotonic()
    feed(0.5, 0.0)
    resumed = [p for t, (stamp, p) in setpoints if t > resume and stamp in sent]
    assert resumed and max(resumed) > 0.0
    assert tracker.wait_for_output("samples arriving", timeout=5)


@pytest.mark.parametrize("args, message", [
    (["-p", "feedback:=magic"], "feedback must be one of"),
    (["-p", "max_pressure:=7.0e5"], "above the muscle's rating"),
    (["-p", "reference:=csv", "-p", "csv_file:=/nonexistent.csv"], "does not exist"),
    (["-p", "reference:=sine", "-p", "offset:=0.05", "-p", "feasibility:=refuse"], "refused"),
    (["-p", "sensr_rate:=200.0"], "unknown parameter 'sensr_rate' (did you mean 'sensor_rate'?)"),
    (["-p", "feedforward:=thesis"], "needs a periodic reference"),
    (["-p", "poles:=-35,fast"], "poles must be comma-separated numbers"),
    (["-p", "period:=-1.0"], "period must be [0.05, 60] s"),
    (["-p", "poles:=-1e-9,-2e-9,-3e-9"], "poles must be of magnitude 0.5 to"),
    (["-p", "lead_in:=-0.5"], "lead_in must be [0, 60] s"),
])
def test_bad_parameters_exit_with_a_clear_error(ros_process, args, message):
    proc = ros_process("pam_controller", "tracker", "--ros-args", *args)
    deadline = time.monotonic() + 30
    while proc.alive() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not proc.alive()
    assert proc.popen.returncode == 2, proc.output()
    assert "parameter error" in proc.output() and message in proc.output(), proc.output()
