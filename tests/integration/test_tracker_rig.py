"""
The tracker on the emulated rig with its defaults (issue 16): only ``reference:=sine`` is set.

``pam run pam_sim virtual_pic`` + ``pam run pam_driver driver`` at 9600 baud (56.5 frames/s,
~25 ms of dead time) + ``pam run pam_controller tracker -p reference:=sine``. The test
publishes what a driver knows of its link on ``driver/link``, as the driver does. The tracker
must measure the sample rate and redesign for it, lead by the link's latency, and track the
sine within a generous bound of the in-process 56 Hz figure without a saturation storm.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

from helpers import spin_until
from pam_core.driver.codec import line_frame_rate, link_latency

pytestmark = pytest.mark.integration

BAUD = 9600
SETTLE, MEASURE = 2.0, 4.0     # s after the reference start: transient, then the window


def link_status(baud: int):
    """Return the ``driver/link`` status a driver at ``baud`` publishes (name ``link``)."""
    from pam_core.driver.codec import BITS_PER_BYTE, BITS_PER_FRAME, TAP_COMMAND_LENGTH
    from pam_ros import messages

    return messages.diagnostic_status("link", messages.OK, f"{baud} baud", {
        "baud": baud, "frame_time": BITS_PER_FRAME / baud,
        "command_time": TAP_COMMAND_LENGTH * BITS_PER_BYTE / baud,
        "link_latency": link_latency(baud), "frame_rate_limit": line_frame_rate(baud),
        "protocol": "v2"})


def inprocess_rms_at_56hz() -> float:
    """Return the in-process figure the node run is held against (1 Hz sine, the 9600 link).

    ``closed_loop.link_timing``: the frame rate, the link's latency and the commands between
    frames the tracker sends on it by default.
    """
    from pam_core.control.closed_loop import link_timing, run_closed_loop
    from pam_core.control.tracker import TrackerSettings, build_tracker
    from pam_model.params import load_params

    params = load_params()
    link = link_timing(BAUD)
    tracker = build_tracker(TrackerSettings(reference="sine", sensor_rate=link.sensor_rate),
                            params, latency=link.latency, command_rate=link.command_rate)
    run = run_closed_loop(params, tracker, SETTLE + MEASURE, sensor_rate=link.sensor_rate,
                          physics_rate=link.physics_rate, sensor_noise=0.003,
                          delay_steps=link.delay_steps)
    return run.rms_error(SETTLE)


def typical_rms(errors, bins=8) -> float:
    """Median RMS of ``bins`` stretches: a load burst on this host is not the loop's tracking."""
    return float(np.median([np.sqrt(np.mean(np.square(part)))
                            for part in np.array_split(np.asarray(errors), bins)]))


def test_defaults_on_the_9600_baud_rig_measure_the_rate_and_take_the_links_latency(
        ros_process, rclpy_node, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import FluidPressure, JointState

    from pam_core.control.references import make_reference
    from pam_core.control.tracker_settings import TrackerSettings
    from pam_ros.messages import ns_from_stamp

    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    link = rclpy_node.create_publisher(DiagnosticStatus, "/driver/link", qos)
    link.publish(link_status(BAUD))
    truth, setpoints, diagnostics = [], [], []
    rclpy_node.create_subscription(JointState, "/sim/joint_states", truth.append, 100)
    rclpy_node.create_subscription(FluidPressure, "/muscle/pressure_setpoint",
                                   lambda m: setpoints.append((ns_from_stamp(m.header.stamp),
                                                               m.fluid_pressure)), 100)
    rclpy_node.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, 20)
    port = str(tmp_path / "pic9600")
    pic = ros_process("pam_sim", "virtual_pic", "--ros-args", "-p", f"link:={port}",
                      "-p", f"baud:={float(BAUD)}", "-p", "sensor_noise:=0.003", "-p", "seed:=3")
    assert pic.wait_for_output("ready at", timeout=30), pic.output()
    driver = ros_process("pam_driver", "driver", "--ros-args", "-p", f"port:={port}",
                         "-p", f"baud:={BAUD}")
    tracker = ros_process("pam_controller", "tracker", "--ros-args", "-p", "reference:=sine")
    procs = (pic, driver, tracker)
    expected = inprocess_rms_at_56hz()

    assert tracker.wait_for_output("redesigned for", timeout=60), tracker.output()
    assert tracker.wait_for_output("from driver/link", timeout=10), tracker.output()
    out = tracker.output()
    rate = float(out.split("redesigned for ")[1].split(" Hz")[0])
    assert rate == pytest.approx(line_frame_rate(BAUD), rel=0.05), out

    def status():
        found = [s for a in diagnostics for s in a.status if s.name == "tracker: control"]
        return {kv.key: kv.value for kv in found[-1].values} if found else {}

    assert spin_until(rclpy_node, lambda: int(status().get("reference_start_ns", -1)) > 0
                      or not all(p.alive() for p in procs), 40), \
        [p.output()[-2000:] for p in procs]
    start_ns = int(status()["reference_start_ns"])
    assert spin_until(rclpy_node, lambda: status().get("latency_source") == "driver/link", 10)
    assert float(status()["latency"]) == pytest.approx(link_latency(BAUD), rel=1e-3)
    # the line carries 192 commands/s beside the frames: 3 per frame, 2 of them between frames
    assert spin_until(rclpy_node, lambda: status().get("commands_per_sample") == "3", 10), status()
    assert status()["command_rate_source"] == "driver/link"
    end_ns = start_ns + int((SETTLE + MEASURE) * 1e9)
    assert spin_until(rclpy_node, lambda: truth and ns_from_stamp(truth[-1].header.stamp) > end_ns
                      or not all(p.alive() for p in procs), 40)
    assert all(p.alive() for p in procs), [p.output()[-2000:] for p in procs]

    s = TrackerSettings(reference="sine")
    reference = make_reference(s.reference, s.period, s.amplitude, s.offset)
    t = np.array([(ns_from_stamp(m.header.stamp) - start_ns) * 1e-9 for m in truth])
    x = np.array([m.position[0] for m in truth])
    window = (t >= SETTLE) & (t <= SETTLE + MEASURE)
    assert window.sum() > 100, (len(truth), t[:3], t[-3:])
    errors = x[window] - reference.position(t[window])
    measured = typical_rms(errors)
    bound = 5.0 * expected + 1.0e-3
    print(f"9600 baud, tracker defaults: typical RMS {measured * 1e3:.3f} mm "
          f"(in-process at 56 Hz {expected * 1e3:.3f} mm, bound {bound * 1e3:.3f} mm)")
    # behaviour: it follows the sine (holding still at the mid contraction is 7.1 mm RMS)
    assert measured < bound, f"{measured * 1e3:.3f} mm RMS against a bound of {bound * 1e3:.2f}"
    assert np.ptp(x[window]) > 0.015
    # ... and no saturation storm (a 500 Hz design on 56 Hz samples saturated 99 % of them)
    values = status()
    saturated = int(values["saturation_count"]) / max(1, int(values["samples"]))
    at_limits = np.mean([p in (0.0, 6.0e5) or p >= 5.9e5 for _, p in setpoints[-200:]])
    assert saturated < 0.1 and at_limits < 0.2, (saturated, at_limits)
    # ... commanding between frames: about 3 setpoints per frame, their stamps advancing
    window_ns = (start_ns + int(SETTLE * 1e9), end_ns)
    stamps = [stamp for stamp, _ in setpoints if window_ns[0] <= stamp < window_ns[1]]
    per_second = len(stamps) / MEASURE
    assert per_second > 2.0 * line_frame_rate(BAUD), (per_second, len(stamps))
    assert len(set(stamps)) == len(stamps), "two setpoints carry the same stamp"
    time.sleep(0.1)
