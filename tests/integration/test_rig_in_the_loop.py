"""Rig in the loop: the real driver against the virtual PIC, closed by the real tracker.

Issue 5's done-when: against ``virtual_pic``, sim-in-the-loop through the driver
(virtual_pic + driver + tracker) behaves like ``sim`` + tracker, and every safety
invariant of the contract holds under fault injection. Every node is a real
process (``pam run``); the test process only listens and triggers faults.

Tracking error is measured on ground truth: ``/sim/joint_states`` (noise-free,
stamped with simulated time on the wall-clock epoch) against the tracker's
reference, evaluated at the same instant from the ``reference_start_ns`` the
tracker reports on ``/diagnostics`` (the reference is checked against what the
tracker publishes on ``/tracker/reference``). Bounds are wide on purpose: two
shared, loaded cores; these tests check behaviour, the benchmarks measure speed.
"""
from __future__ import annotations

import math
import os
import signal
import time

import numpy as np
import pytest

from helpers import spin_until
from pam_core.driver.codec import line_frame_rate, link_latency
from pam_model import statics
from pam_model.sensor import HallCalibration
from pam_model.valve import ValveChain

pytestmark = pytest.mark.integration

NOISE = "0.003"          # V, Hall noise std, the same in sim and virtual_pic
SEED = "3"
SETTLE = 2.0             # s after the reference starts before the error counts
MEASURE = 4.0            # s of tracking error measured
SENSOR_TOPICS = ("/muscle/contraction", "/joint_states", "/valve/current_command")
# Holding still at the reference's mid contraction would be off by amplitude/sqrt(2) = 7.1 mm RMS:
# anything well below that follows the sine.
FOLLOWS_BOUND = 3.0e-3   # m RMS


def level(status) -> int:
    return status.level[0] if isinstance(status.level, (bytes, bytearray)) else int(status.level)


HISTORY_DEPTH = 5000   # messages kept per topic until this process takes them


class Recorder:
    """Subscriptions keeping (receive monotonic time, message) per topic; removable one by one."""

    def __init__(self, node, topics):
        self.node = node
        self.data = {}
        self.subscriptions = {}
        self.listen(topics)

    def listen(self, topics):
        """Start recording more topics ({topic: type})."""
        for topic, msg_type in topics.items():
            self.data.setdefault(topic, [])
            # deep: on a loaded host this process can fall a second behind the 677 Hz /joint_states,
            # and a sample lost here would look like a gap in the driver's stream
            self.subscriptions[topic] = self.node.create_subscription(msg_type, topic, self._keeper(topic),
                                                                      HISTORY_DEPTH)

    def _keeper(self, topic):
        rows = self.data[topic]
        return lambda msg: rows.append((time.monotonic(), msg))

    def __getitem__(self, topic):
        return [msg for _, msg in self.data[topic]]

    def between(self, topic, start, end=math.inf):
        return [(t, msg) for t, msg in self.data[topic] if start <= t < end]

    def drop(self, topic):
        """Stop listening to a topic (fast topics cost the loaded machine CPU)."""
        self.node.destroy_subscription(self.subscriptions.pop(topic))

    def clear(self):
        for rows in self.data.values():
            rows.clear()

    def statuses(self, name, start=0.0):
        """(receive time, DiagnosticStatus) of every status called ``name``."""
        return [(t, s) for t, array in self.data["/diagnostics"] if t >= start
                for s in array.status if s.name == name]

    def values(self, name, start=0.0):
        """(receive time, level, {key: value}) of every status called ``name``."""
        return [(t, level(s), {kv.key: kv.value for kv in s.values}) for t, s in self.statuses(name, start)]


def slow_topics():
    """Ground truth and diagnostics (100..500 Hz and 1 Hz)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import FluidPressure, JointState
    return {"/sim/joint_states": JointState, "/muscle/pressure": FluidPressure, "/diagnostics": DiagnosticArray}


def fast_topics():
    """The loop's per-sample topics (one message per frame: 677 Hz each at 115200 baud)."""
    from sensor_msgs.msg import FluidPressure, JointState
    from std_msgs.msg import Float64
    return {"/muscle/contraction": Float64, "/joint_states": JointState, "/valve/current_command": Float64,
            "/muscle/pressure_setpoint": FluidPressure, "/tracker/reference": Float64}


def loop_topics():
    return slow_topics() | fast_topics()


def listen_for_a_while(rec, node, seconds=1.5):
    """Record the per-sample topics for a short window: in the test process they cost CPU the
    loop under test needs on this 2-core host, so they are not recorded while the error is measured."""
    rec.listen(fast_topics())
    spin_until(node, lambda: False, seconds)
    for topic in fast_topics():
        rec.drop(topic)


def tracker_reference():
    """The reference the tracker follows here: its sine, from its own settings and library."""
    from pam_core.control.references import make_reference
    from pam_core.control.tracker_settings import TrackerSettings
    s = TrackerSettings(reference="sine")
    return make_reference(s.reference, s.period, s.amplitude, s.offset, s.csv_file)


def ros_args(**params):
    args = ["--ros-args"]
    for name, value in params.items():
        args += ["-p", f"{name}:={value}"]
    return args


def start_pic(ros_process, link, **params):
    pic = ros_process("pam_sim", "virtual_pic", *ros_args(link=link, sensor_noise=NOISE, seed=SEED, **params))
    assert pic.wait_for_output("ready at", timeout=30.0), pic.output()
    return pic


def start_tracker(ros_process, **params):
    """The tracker following its sine (it holds by default)."""
    return ros_process("pam_controller", "tracker", *ros_args(**{"reference": "sine", **params}))


def reference_start_ns(rec, node, procs, timeout=40.0) -> int:
    """Wait for the tracker to report the stamp its reference started at."""
    found = []

    def started():
        for _, _, values in rec.values("tracker: control"):
            if int(values["reference_start_ns"]) > 0:
                found.append(int(values["reference_start_ns"]))
                return True
        return not all(p.alive() for p in procs)
    assert spin_until(node, started, timeout) and found, outputs(procs)
    return found[0]


def outputs(procs) -> str:
    """The processes' exit states and the ends of their output, for a failure's message."""
    return "\n".join(f"--- {' '.join(p.argv[1:4])}: exit {p.popen.poll()}\n{p.output()[-3000:]}"
                     for p in procs)


def wait_for_truth_until(rec, node, procs, stamp_ns, timeout=40.0):
    """Spin until ground truth stamped at or after ``stamp_ns`` arrived."""
    from pam_ros.messages import ns_from_stamp

    def reached():
        truth = rec.data["/sim/joint_states"]
        return (truth and ns_from_stamp(truth[-1][1].header.stamp) >= stamp_ns) or not all(p.alive() for p in procs)
    assert spin_until(node, reached, timeout), "\n".join(p.output()[-3000:] for p in procs)
    assert all(p.alive() for p in procs), "\n".join(p.output()[-3000:] for p in procs)


def tracking_errors(truth_msgs, start_ns, reference, settle=SETTLE, measure=MEASURE):
    """Ground truth minus reference, m, for truth stamped in [settle, settle + measure] s after start."""
    from pam_ros.messages import ns_from_stamp
    t = np.array([(ns_from_stamp(m.header.stamp) - start_ns) * 1e-9 for m in truth_msgs])
    x = np.array([m.position[0] for m in truth_msgs])
    keep = (t >= settle) & (t <= settle + measure)
    assert keep.sum() > 50, f"only {keep.sum()} ground-truth samples in the window"
    return x[keep] - reference.position(t[keep]), x[keep]


def rms(values) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def typical_rms(errors, bins=8) -> float:
    """Median of the RMS error over ``bins`` equal stretches of the window, m.

    On this shared 2-core host a load burst delays the loop's samples by up to ~0.1 s for a
    moment (seen in both loops alike, e.g. 0.1 mm RMS stretches next to a 12 mm one); the
    median stretch says how the loop tracks, not how busy the machine was.
    """
    return float(np.median([rms(part) for part in np.array_split(np.asarray(errors), bins)]))


def measure_loop(rec, node, procs, reference, fast_window=0.0):
    """Run the loop through the measurement window; return (typical RMS error m, truth peak-to-peak m, topic info).

    With ``fast_window`` > 0 the per-sample topics are recorded for that long after the window.
    """
    start_ns = reference_start_ns(rec, node, procs)
    wait_for_truth_until(rec, node, procs, start_ns + int((SETTLE + MEASURE) * 1e9))
    errors, x = tracking_errors(rec["/sim/joint_states"], start_ns, reference)
    if fast_window > 0.0:
        listen_for_a_while(rec, node, fast_window)
    topics = dict(node.get_topic_names_and_types())
    info = {"types": {t: topics.get(t) for t in SENSOR_TOPICS},
            "joint_names": {tuple(m.name) for m in rec["/joint_states"][-50:]},
            "publishers": {t: {i.node_name for i in node.get_publishers_info_by_topic(t)} for t in SENSOR_TOPICS}}
    return typical_rms(errors), float(x.max() - x.min()), info


def assert_reference_is_the_trackers(rec, reference, procs):
    published = np.array([m.data for m in rec["/tracker/reference"]])
    low, high = reference.extent()
    assert len(published) > 100, outputs(procs)
    # extent() is sampled; and it swept the whole sine
    assert published.min() >= low - 1e-6 and published.max() <= high + 1e-6, outputs(procs)
    assert published.min() < low + 1e-3 and published.max() > high - 1e-3, (
        published.min(), published.max(), outputs(procs))


def assert_sensor_topics_flow(rec, label):
    for topic in SENSOR_TOPICS:
        assert len(rec[topic]) > 20, f"{label}: {len(rec[topic])} messages on {topic}"


def test_virtual_pic_through_the_driver_tracks_like_the_sim(ros_process, rclpy_node, tmp_path):
    """virtual_pic (v2, 115200 baud) + driver + tracker against sim + tracker, same seed and noise.

    Measured on this shared, loaded host (typical RMS = median of eight 0.5 s stretches of
    ground-truth error, 2..6 s after the reference starts; 2026-12-12, full-file runs):
    sim + tracker 0.089 / 1.212 / 0.058 / 0.195 / 0.260 mm, virtual_pic + driver + tracker
    0.151 / 0.114 / 0.296 / 0.609 / 0.637 mm. The whole-window RMS swings more (0.1..5 mm, in
    both loops) because load bursts delay samples by up to ~0.1 s. Asserted: the rig loop
    within 2x + 1.5 mm of the sim loop of the same run, both below 3 mm (holding still at the
    mid contraction: 7.1 mm), and the truth sweeps more than 15 of the sine's 20 mm.
    """
    reference = tracker_reference()
    rec = Recorder(rclpy_node, slow_topics())

    # --- sim + tracker --------------------------------------------------------------
    sim = ros_process("pam_sim", "sim", *ros_args(sensor_noise=NOISE, seed=SEED))
    tracker = start_tracker(ros_process)
    sim_rms, sim_span, sim_info = measure_loop(rec, rclpy_node, [sim, tracker], reference, fast_window=1.5)
    assert_sensor_topics_flow(rec, "sim")
    assert_reference_is_the_trackers(rec, reference, [sim, tracker])
    tracker.stop()
    sim.stop()
    spin_until(rclpy_node, lambda: False, 0.3)   # let the last messages of the sim loop drain
    rec.clear()

    # --- virtual_pic + driver + tracker -----------------------------------------------
    link = str(tmp_path / "pic115200")
    pic = start_pic(ros_process, link, baud="115200.0")
    # diagnostics at a period incommensurate with the 1 s sine: at 1 Hz they sample the echoed
    # tap at the same phase of every period (a clean-clone run saw only taps 158 and 159)
    driver = ros_process("pam_driver", "driver", *ros_args(port=link, baud=115200, diagnostics_period=0.37))
    tracker = start_tracker(ros_process, latency=round(link_latency(115200), 5))
    procs = [pic, driver, tracker]
    pic_rms, pic_span, pic_info = measure_loop(rec, rclpy_node, procs, reference, fast_window=1.5)
    assert_sensor_topics_flow(rec, "virtual_pic + driver")
    assert_reference_is_the_trackers(rec, reference, procs)

    # the tracker cannot tell them apart: the same topics, types and joints
    assert pic_info["types"] == sim_info["types"], (pic_info, sim_info)
    assert pic_info["joint_names"] == sim_info["joint_names"] == {("muscle", "elbow")}
    assert "driver" in pic_info["publishers"]["/joint_states"] and "sim" in sim_info["publishers"]["/joint_states"]

    # the muscle follows the reference, about as well as in the sim
    summary = f"typical RMS: sim {sim_rms * 1e3:.3f} mm, virtual_pic {pic_rms * 1e3:.3f} mm"
    print(summary)
    assert sim_rms < FOLLOWS_BOUND and pic_rms < FOLLOWS_BOUND, summary
    assert pic_rms <= 2.0 * sim_rms + 1.5e-3, summary
    assert pic_span > 0.015, f"truth swept only {pic_span * 1e3:.1f} mm of the 20 mm sine"

    # the tracker's setpoints reach the valve: /valve/current_command is the current of each setpoint's tap
    chain = ValveChain()
    setpoints = [m.fluid_pressure for m in rec["/muscle/pressure_setpoint"]]
    currents = [m.data for m in rec["/valve/current_command"]]
    expected = {round(chain.current_for_tap(chain.tap_for_pressure(p)), 12) for p in setpoints}
    published = [round(c, 12) for c in currents]
    assert len(set(published)) > 5, "the valve current did not follow the sine"
    assert set(published) <= {round(chain.current_for_tap(tap), 12) for tap in range(chain.max_tap() + 1)}
    # (the first currents of the window may answer setpoints from just before it)
    matched = sum(c in expected for c in published) / len(published)
    assert matched > 0.95, f"only {matched:.1%} of the valve currents are those of the tracker's setpoints"
    # ... and the taps echo on the wire: the PIC reports the tap the driver sent
    driver_values = [v for _, _, v in rec.values("driver: serial link")]
    echoes = {v["applied_tap"] for v in driver_values}
    assert len(echoes) > 2, echoes
    # (a frame's tap field is the tap when it was read, a frame or more before the 1 Hz diagnostics
    # sample the last tap sent: compare with the taps the recorded setpoints map to; the first
    # diagnostics may echo a setpoint from before the recording)
    sent_taps = {str(chain.tap_for_pressure(p)) for p in setpoints}
    echoed = echoes - {"0"}
    assert echoed and len(echoed & sent_taps) >= 0.5 * len(echoed), (echoes, sorted(sent_taps))
    pic_values = [v for _, _, v in rec.values("virtual_pic: link")]
    assert int(pic_values[-1]["commands"]) > 100 and int(pic_values[-1]["bad_commands"]) == 0
    assert {v["lost_frames"] for v in driver_values} == {"0"} and {v["bad_frames"] for v in driver_values} == {"0"}


def test_at_9600_baud_it_tracks_without_lost_frames_and_sigint_vents(ros_process, rclpy_node, tmp_path):
    """The rig's line rate (56.5 frames/s): still tracking, every frame arrives; SIGINT ends at tap 0.

    The tracker is told the rig's sample rate (``sensor_rate`` 56.5). Measured on this host
    (typical RMS as above, 2026-12-12): 0.222 / 0.247 / 0.236 / 0.134 / 0.801 mm. Asserted:
    below 3 mm, no lost or bad frame, the driver's good-frame count keeps up with what the
    PIC sent (> 80 % of the line rate over the window), then SIGINT to the driver while it
    tracks leaves the PIC at tap 0 and the muscle vented (< 0.02 bar).
    """
    reference = tracker_reference()
    rec = Recorder(rclpy_node, loop_topics())
    link = str(tmp_path / "pic9600")
    pic = start_pic(ros_process, link, baud="9600.0")
    driver = ros_process("pam_driver", "driver", *ros_args(port=link, baud=9600))
    tracker = start_tracker(ros_process, sensor_rate=round(line_frame_rate(9600), 3),
                            latency=round(link_latency(9600), 5))
    procs = [pic, driver, tracker]
    error_rms, span, _ = measure_loop(rec, rclpy_node, procs, reference)
    print(f"typical RMS at 9600 baud {error_rms * 1e3:.3f} mm")
    assert error_rms < FOLLOWS_BOUND, (f"{error_rms * 1e3:.3f} mm RMS at 9600 baud",
                                       driver.output()[-2000:], tracker.output()[-2000:])
    assert span > 0.012, f"truth swept only {span * 1e3:.1f} mm of the 20 mm sine"

    # every frame the PIC sent arrived: no counter gap, nothing malformed, none left unread
    driver_values = [v for _, _, v in rec.values("driver: serial link")]
    assert {v["lost_frames"] for v in driver_values} == {"0"}, driver_values[-1]
    assert {v["bad_frames"] for v in driver_values} == {"0"}, driver_values[-1]
    pic_values = [v for _, _, v in rec.values("virtual_pic: link")]
    good = [int(v["good_frames"]) for v in driver_values]
    # none left unread. Frame slots the emulator skips after a stall of this host (like a stalled
    # PIC, it sends nothing then) are not link losses: no counter gap (lost_frames == 0 above), and
    # the good-frame count below bounds how many there can be.
    assert int(pic_values[-1]["frames_unread"]) == 0
    assert good[-1] > 0.8 * line_frame_rate(9600) * MEASURE, good
    assert float(driver_values[-1]["line_limit_frame_rate"]) == pytest.approx(56.47, abs=0.01)

    # SIGINT to the driver while tracking: the valve ends at tap 0 and the muscle vents
    assert max(m.fluid_pressure for m in rec["/muscle/pressure"][-20:]) > 1.0e5
    for topic in ("/muscle/contraction", "/joint_states", "/valve/current_command", "/tracker/reference"):
        rec.drop(topic)
    driver.signal(signal.SIGINT)
    assert driver.popen.wait(15) == 0, driver.output()
    assert "shutdown: safe state V sent" in driver.output()
    stopped = time.monotonic()
    assert spin_until(rclpy_node, lambda: any(v["tap"] == "0" for _, _, v in rec.values("virtual_pic: link", stopped))
                      and rec.between("/muscle/pressure", stopped)
                      and rec.between("/muscle/pressure", stopped)[-1][1].fluid_pressure < 0.02e5, 10.0), \
        (rec.values("virtual_pic: link", stopped)[-1:], [m.fluid_pressure for _, m in
                                                         rec.between("/muscle/pressure", stopped)][-5:])
    assert pic.alive() and tracker.alive()
    assert tracker.wait_for_output("holding 0 Pa", timeout=5.0)


def test_safety_invariants_hold_under_fault_injection(ros_process, rclpy_node, tmp_path):
    """Corruption, drops, a lower max_pressure, a stall and an unplug, all while the tracker runs.

    corrupt_probability 0.05 per byte (~58 % of frames malformed) and drop_probability 0.05.
    The driver's max_pressure is 4 bar while the tracker (6 bar limit) asks for up to
    ~4.5 bar at the sine's 3 cm crest: the clamp that holds is the driver's. A stalled PIC
    reads no commands (pam_sim README), so the driver's V takes effect when it resumes: its
    first frames echo tap 0; the pressure cannot drop during the stall itself.
    """
    from pam_model.params import load_params
    from pam_ros.messages import ns_from_stamp
    from std_srvs.srv import Trigger

    params = load_params()
    reach = statics.reachable_range(params)
    chain = ValveChain(max_pressure=4.0e5)
    top_tap = chain.max_tap()
    top_current = chain.current_for_tap(top_tap)
    safe_current = chain.current_for_tap(0)
    # every contraction a valid frame can carry: the calibration of each millivolt value 0..4995
    calibration = HallCalibration()
    valid_contractions = np.asarray(calibration.contraction_for_millivolts(np.arange(0, 4996)), dtype=float)

    rec = Recorder(rclpy_node, loop_topics())
    link = str(tmp_path / "pic_faulty")
    pic = start_pic(ros_process, link, baud="115200.0", corrupt_probability=0.05, drop_probability=0.05,
                    stall_duration=1.0, unplug_duration=1.0)
    driver = ros_process("pam_driver", "driver", *ros_args(port=link, baud=115200, max_pressure=4.0e5))
    tracker = start_tracker(ros_process)
    procs = [pic, driver, tracker]
    start_ns = reference_start_ns(rec, rclpy_node, procs)
    wait_for_truth_until(rec, rclpy_node, procs, start_ns + int(3.0 * 1e9))

    # --- corrupted bytes and dropped frames ---------------------------------------------
    contractions = np.array([m.data for m in rec["/muscle/contraction"]]
                            + [m.position[0] for m in rec["/joint_states"]])
    assert len(contractions) > 500
    nearest = np.abs(contractions[:, None] - valid_contractions[None, :]).min(axis=1)
    assert nearest.max() < 1e-12, "a published contraction is no frame's value"
    # Without a checksum, a corrupted digit that moves the value less than the driver's gate allows
    # (its defaults: 0.5 m/s over the frames since the last accepted one, by the v2 counter, + 1 mm;
    # after up to 3 lost frames 4 frames, 3.95 mm at 115200 baud) cannot be told from motion. What
    # must never pass is more: 3.95 mm + the plant's 0.19 m/s over those frames + noise is under
    # 6 mm, and a hundreds-digit error of 300 mV (7.5 mm) or more, or a thousands-digit one, over.
    single = 6.0e-3   # m
    outside = (contractions < reach.contraction_min - 0.5e-3) | (contractions > reach.contraction_max + 0.5e-3)
    assert contractions.min() > reach.contraction_min - single, contractions.min()
    assert contractions.max() < reach.contraction_max + single, contractions.max()
    assert outside.mean() < 0.005, f"{outside.sum()} of {len(contractions)} samples outside the reach"
    # such an error, published, is a spike: far from both neighbours while they agree (a real
    # motion moves on; a jump the gate takes as the sensor's truth stays)
    x = np.array([m.position[0] for m in rec["/joint_states"]])
    spike = np.minimum(np.abs(x[1:-1] - x[:-2]), np.abs(x[1:-1] - x[2:]))
    isolated = (spike > single) & (np.abs(x[2:] - x[:-2]) < 0.5 * spike)
    assert not isolated.any(), f"{int(isolated.sum())} corrupted values published: {spike[isolated] * 1e3} mm"

    driver_values = [v for _, _, v in rec.values("driver: serial link")]
    assert int(driver_values[-1]["bad_frames"]) > 50 and int(driver_values[-1]["lost_frames"]) > 20, driver_values[-1]

    # max_pressure: the tracker asks for more than 4 bar, the driver never commands it
    setpoints = np.array([m.fluid_pressure for m in rec["/muscle/pressure_setpoint"]])
    assert setpoints.max() > 4.0e5, "the tracker never asked for more than the driver's limit"
    currents = np.array([m.data for m in rec["/valve/current_command"]])
    assert currents.max() <= top_current + 1e-12 and currents.max() == pytest.approx(top_current)
    assert int(driver_values[-1]["saturated_setpoints"]) > 0
    pressures = np.array([m.fluid_pressure for m in rec["/muscle/pressure"]])
    assert pressures.max() <= chain.pressure_for_tap(top_tap) + 1.0     # Pa: the plant never saw more
    pic_values = [v for _, _, v in rec.values("virtual_pic: link")]
    assert int(pic_values[-1]["taps_clamped"]) == 0                     # the PIC never had to clamp
    assert all(int(v["tap"]) <= top_tap for v in pic_values)

    # --- stall: the driver vents and reports ERROR, the tracker holds 0 Pa, both resume ----
    stall = rclpy_node.create_client(Trigger, "/virtual_pic/stall")
    assert stall.wait_for_service(timeout_sec=10.0)
    asked = time.monotonic()
    future = stall.call_async(Trigger.Request())
    assert spin_until(rclpy_node, future.done, 10.0) and future.result().success
    assert driver.wait_for_output("safe state (V, tap 0) sent: watchdog", timeout=10.0), driver.output()[-2000:]
    # frames are back once a /joint_states sample is stamped after a gap of more than 0.5 s (stamps,
    # not receive times: this process may take a backlog in one go)
    gap = []

    def resumed():
        stamps = [ns_from_stamp(m.header.stamp) * 1e-9 for _, m in rec.between("/joint_states", asked)]
        gaps = [(a, b) for a, b in zip(stamps, stamps[1:]) if b - a > 0.5]
        gap[:] = gaps[:1]
        return bool(gaps) and stamps[-1] > gaps[0][1] + 0.5
    assert spin_until(rclpy_node, resumed, 15.0), "frames did not stop and resume"
    silent_from, back_at = gap[0]   # wall-clock s (the driver's stamps)

    def stamped_between(topic, start, end=math.inf):
        return [m for _, m in rec.data[topic] if start <= ns_from_stamp(m.header.stamp) * 1e-9 < end]

    def driver_statuses(start, end=math.inf):
        return [(level(s), {kv.key: kv.value for kv in s.values}) for array in stamped_between("/diagnostics", start, end)
                for s in array.status if s.name == "driver: serial link"]
    during = driver_statuses(silent_from, back_at)
    assert any(lvl == 2 and v["watchdog"] == "tripped" for lvl, v in during), during
    # the safe state is what the driver commanded while frames were missing
    assert all(v["last_tap"] == "0" and float(v["valve_current"]) == pytest.approx(safe_current)
               for _, v in driver_statuses(silent_from + 0.25, back_at)), during
    assert safe_current in [m.data for _, m in rec.between("/valve/current_command", asked)]
    # the tracker held 0 Pa (its hold messages are stamped when sent)
    held = [m.fluid_pressure for m in stamped_between("/muscle/pressure_setpoint", silent_from + 0.35, back_at)]
    assert len(held) >= 3 and set(held) == {0.0}, (
        held, silent_from, back_at,
        [(ns_from_stamp(m.header.stamp) * 1e-9, m.fluid_pressure)
         for m in stamped_between("/muscle/pressure_setpoint", silent_from - 0.3, back_at + 0.3)],
        tracker.output()[-3000:])
    # resumed: frames, non-zero setpoints, commands above the safe state, driver OK again
    assert spin_until(rclpy_node, lambda: any(m.fluid_pressure > 1.0e5 for m in
                                              stamped_between("/muscle/pressure_setpoint", back_at + 0.2)), 5.0)
    assert spin_until(rclpy_node, lambda: any(lvl == 0 and v["watchdog"] == "ok"
                                              for lvl, v in driver_statuses(back_at)), 5.0)
    assert max(m.data for _, m in rec.between("/valve/current_command", asked)[-50:]) > safe_current
    assert pic.wait_for_output("stall for", timeout=1.0)
    # a hung PIC reads no commands, so the V waits in the line until it resumes (no pressure drop
    # during the stall): the first frames after it echo tap 0, before the tracker's next setpoint
    assert any(v["applied_tap"] == "0" for _, v in driver_statuses(back_at - 0.01)), driver_statuses(silent_from)

    # --- unplug / re-plug at the same path: survived without restarting anything -----------
    connects = int(rec.values("driver: serial link")[-1][2]["connects"])
    unplug = rclpy_node.create_client(Trigger, "/virtual_pic/unplug")
    assert unplug.wait_for_service(timeout_sec=10.0)
    unplugged = time.monotonic()
    future = unplug.call_async(Trigger.Request())
    assert spin_until(rclpy_node, future.done, 10.0) and future.result().success
    assert spin_until(rclpy_node, lambda: any(v["link"] != "connected" and lvl == 2 for _, lvl, v in
                                              rec.values("driver: serial link", unplugged)), 10.0)
    assert pic.wait_for_output("re-plugged", timeout=10.0), pic.output()[-2000:]
    assert spin_until(rclpy_node, lambda: any(v["link"] == "connected" and int(v["connects"]) > connects
                                              for _, _, v in rec.values("driver: serial link", unplugged)), 15.0)
    back = time.monotonic()
    assert spin_until(rclpy_node, lambda: len(rec.between("/joint_states", back)) > 200
                      and any(m.fluid_pressure > 1.0e5 for _, m in rec.between("/muscle/pressure_setpoint", back)),
                      15.0), "tracking did not resume after the re-plug"
    assert os.path.islink(link)
    assert all(p.alive() for p in procs), "a process had to be restarted"
    # the gate in the driver met well-formed frames with a corrupted digit, and published none of them
    assert int(rec.values("driver: serial link")[-1][2]["implausible_frames"]) > 0
    # still never above the driver's limit, whatever happened
    assert max(m.data for m in rec["/valve/current_command"]) <= top_current + 1e-12
    assert max(m.fluid_pressure for m in rec["/muscle/pressure"]) <= chain.pressure_for_tap(top_tap) + 1.0
