"""The `driver` node as a real process against a scripted PIC on a pty (pam_core.driver.pty_pic).

Checks the contract's wire behaviour exactly: conversions (3 bar -> T109 and
0.0099843 A; 10 bar -> T218), rejection of NaN/inf/negative setpoints, garbage
on the line, the watchdog, a re-plug under the same path, and the safe state on
SIGINT. Timing assertions are loose on purpose (2 shared cores): they check
what happens, not how fast.
"""
from __future__ import annotations

import math
import signal
import time

import pytest

from helpers import spin_until
from pam_core.driver import codec
from pam_core.driver.pty_pic import PtyPic
from pam_model.params import load_params
from pam_model.sensor import HallCalibration
from pam_model.valve import ValveChain

pytestmark = pytest.mark.integration

CHAIN = ValveChain()


@pytest.fixture
def pic(tmp_path):
    fake = PtyPic(tmp_path / "ttyPIC", rate=50.0)
    yield fake
    fake.close()


class Probe:
    """The test's side of DDS: records the driver's topics, publishes setpoints."""

    def __init__(self, node):
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import FluidPressure, JointState
        from std_msgs.msg import Float64

        self.node = node
        self.joint_states, self.contractions, self.currents, self.diagnostics = [], [], [], []
        node.create_subscription(JointState, "/joint_states", self.joint_states.append, 50)
        node.create_subscription(Float64, "/muscle/contraction", lambda m: self.contractions.append(m.data), 50)
        node.create_subscription(Float64, "/valve/current_command", lambda m: self.currents.append(m.data), 50)
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 50)
        self.setpoint_pub = node.create_publisher(FluidPressure, "/muscle/pressure_setpoint", 10)
        self._fluid_pressure = FluidPressure

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.name == "driver: serial link":
                self.diagnostics.append(status)

    def spin_until(self, predicate, timeout=15.0) -> bool:
        return spin_until(self.node, predicate, timeout)

    def wait_ready(self, commands=True) -> None:
        assert self.spin_until(lambda: len(self.joint_states) >= 3), "no /joint_states from the driver"
        if commands:
            assert self.spin_until(lambda: self.setpoint_pub.get_subscription_count() > 0), \
                "driver did not subscribe to /muscle/pressure_setpoint"

    def send_setpoint(self, pressure: float) -> None:
        self.setpoint_pub.publish(self._fluid_pressure(fluid_pressure=pressure))

    def latest_values(self) -> dict:
        assert self.diagnostics, "no diagnostics"
        return {kv.key: kv.value for kv in self.diagnostics[-1].values}

    def diagnostics_where(self, predicate, timeout=10.0, after=0):
        """The latest diagnostic (index >= ``after``) for which ``predicate`` holds, or None."""
        found = []

        def check():
            found[:] = [s for s in self.diagnostics[after:] if predicate(s)]
            return bool(found)
        self.spin_until(check, timeout)
        return found[-1] if found else None


def start_driver(ros_process, port, *params):
    args = ["--ros-args", "-p", f"port:={port}"]
    for p in params:
        args += ["-p", p]
    return ros_process("pam_driver", "driver", *args)


def level(status) -> int:
    return status.level[0] if isinstance(status.level, (bytes, bytearray)) else int(status.level)


def test_conversions_limits_rejections_and_garbage(ros_process, rclpy_node, pic):
    driver = start_driver(ros_process, pic.link)
    probe = Probe(rclpy_node)
    probe.wait_ready()

    # sensor side: 3000 mV through the default calibration and geometry
    contraction = float(HallCalibration().contraction_for_millivolts(3000))
    assert contraction == pytest.approx(0.0125)
    js = probe.joint_states[-1]
    assert list(js.name) == ["muscle", "elbow"]
    assert js.position[0] == pytest.approx(contraction)
    assert js.position[1] == pytest.approx(load_params().geometry.angle_for_contraction(contraction))
    assert js.velocity[0] == pytest.approx(0.0) and js.velocity[1] == pytest.approx(0.0)
    assert js.header.stamp.sec > 0
    assert probe.contractions[-1] == pytest.approx(contraction)

    # the safe state is commanded when the link opens
    assert pic.wait_for_command(lambda c: c.vent, 5.0) is not None

    # 3 bar -> T109 and 0.0099843 A
    before = len(pic.commands)
    probe.send_setpoint(3.0e5)
    got = pic.wait_for_command(lambda c: not c.vent, 10.0, after=before)
    assert got is not None and got.command == codec.Command(109)
    assert probe.spin_until(lambda: any(abs(i - 0.0099843) < 1e-7 for i in probe.currents))
    assert b"T109\n" in pic.raw_received

    # 10 bar is clamped to max_pressure: T218
    before = len(pic.commands)
    probe.send_setpoint(10.0e5)
    got = pic.wait_for_command(lambda c: not c.vent, 10.0, after=before)
    assert got is not None and got.command == codec.Command(218)
    assert CHAIN.pressure_for_tap(218) <= 6.0e5 < CHAIN.pressure_for_tap(219)
    assert probe.spin_until(lambda: math.isclose(probe.currents[-1], CHAIN.current_for_tap(218)))

    # NaN, inf, -inf and negative setpoints never reach the wire; each one is a WARN diagnostic
    before = len(pic.commands)
    for bad in (float("nan"), float("inf"), float("-inf"), -1.0e5):
        probe.send_setpoint(bad)
    status = probe.diagnostics_where(lambda s: any(kv.key == "rejected_setpoints" and kv.value == "4"
                                                   for kv in s.values))
    assert status is not None, "rejections not reported in /diagnostics"
    assert any(level(s) == 1 and "rejected" in s.message for s in probe.diagnostics)
    time.sleep(0.3)
    # only the keepalive of the held tap (and the setpoint timeout's V) went out since
    assert {r.command for r in pic.commands[before:]} <= {codec.Command(218), codec.VENT}
    assert "setpoint rejected" in driver.output()

    # garbage and truncated frames on the line: counted as bad, no invented values
    n_before = len(probe.contractions)
    pic.send_raw(b"\x00\xffgarbageA12A99999N000M000H789A1000N123")
    pic.millivolts = 3500
    assert probe.spin_until(lambda: len(probe.contractions) > n_before + 5)
    allowed = [pytest.approx(float(HallCalibration().contraction_for_millivolts(mv))) for mv in (3000, 3500)]
    assert all(any(x == a for a in allowed) for x in probe.contractions)
    assert probe.spin_until(lambda: int(probe.latest_values()["bad_frames"]) >= 3, timeout=5.0)
    values = probe.latest_values()
    assert values["link"] == "connected" and values["protocol"] == "v2"
    assert float(values["line_limit_frame_rate"]) == pytest.approx(9600 / 170, rel=1e-4)


def test_watchdog_vents_reports_error_and_recovers(ros_process, rclpy_node, pic):
    start_driver(ros_process, pic.link)
    probe = Probe(rclpy_node)
    probe.wait_ready()
    probe.send_setpoint(3.0e5)
    assert pic.wait_for_command(lambda c: c.tap == 109, 10.0) is not None

    before, n_diag = len(pic.commands), len(probe.diagnostics)
    pic.sending = False
    silence_start = time.monotonic()
    vent = pic.wait_for_command(lambda c: c.vent, 5.0, after=before)
    assert vent is not None, "no V after the frames stopped"
    assert vent.time - silence_start >= 0.15  # not before the 0.2 s timeout (a frame may be in flight)
    error = probe.diagnostics_where(lambda s: level(s) == 2 and "watchdog" in s.message, after=n_diag)
    assert error is not None, "no ERROR diagnostic for the watchdog"
    assert probe.spin_until(lambda: math.isclose(probe.currents[-1], CHAIN.current_for_tap(0)))

    # setpoints while tripped are held, not forwarded, and the keepalive stopped at the trip
    vented = pic.commands.index(vent)
    assert {r.command for r in pic.commands[before:vented]} <= {codec.Command(109)}
    probe.send_setpoint(3.0e5)
    time.sleep(0.3)
    assert not any(not c.command.vent for c in pic.commands[vented:])

    # frames return: the watchdog clears and setpoints are forwarded again
    n_diag = len(probe.diagnostics)
    pic.sending = True
    assert probe.diagnostics_where(lambda s: level(s) == 0, timeout=10.0, after=n_diag) is not None
    before = len(pic.commands)
    probe.send_setpoint(3.0e5)
    assert pic.wait_for_command(lambda c: c.tap == 109, 10.0, after=before) is not None
    assert int(probe.latest_values()["watchdog_trips"]) >= 1


def test_replug_under_the_same_path_reconnects_without_restart(ros_process, rclpy_node, pic):
    driver = start_driver(ros_process, pic.link)
    probe = Probe(rclpy_node)
    probe.wait_ready()

    n_diag = len(probe.diagnostics)
    pic.unplug()
    lost = probe.diagnostics_where(lambda s: level(s) == 2 and "serial link" in s.message
                                   and ("lost" in s.message or "down" in s.message), after=n_diag)
    assert lost is not None, "port loss not reported"
    time.sleep(0.5)  # a few failed reopen attempts against the missing path
    before = len(pic.commands)
    pic.replug()
    assert pic.wait_for_command(lambda c: c.vent, 10.0, after=before) is not None, "no safe state sent on reconnect"
    n = len(probe.joint_states)
    assert probe.spin_until(lambda: len(probe.joint_states) > n + 3), "no frames after re-plug"
    before = len(pic.commands)
    probe.send_setpoint(2.0e5)
    got = pic.wait_for_command(lambda c: not c.vent, 10.0, after=before)
    assert got is not None and got.command.tap == CHAIN.tap_for_pressure(2.0e5)
    assert driver.alive()
    assert probe.spin_until(lambda: int(probe.latest_values()["connects"]) >= 2, timeout=5.0)


def test_max_pressure_parameter_limits_the_wire_and_sigint_ramps_down_then_vents(ros_process, rclpy_node, pic):
    driver = start_driver(ros_process, pic.link, "max_pressure:=400000")  # an int is accepted
    probe = Probe(rclpy_node)
    probe.wait_ready()
    probe.send_setpoint(5.0e5)
    tap = ValveChain(max_pressure=4.0e5).max_tap()
    assert CHAIN.pressure_for_tap(tap) <= 4.0e5 < CHAIN.pressure_for_tap(tap + 1)
    got = pic.wait_for_command(lambda c: not c.vent, 10.0)
    assert got is not None and got.command.tap == tap, "5 bar not clamped to the 4 bar limit"
    before = len(pic.commands)
    driver.signal(signal.SIGINT)
    driver.popen.wait(15)
    assert driver.popen.returncode == 0, driver.output()
    after = [r.command for r in pic.commands[before:]]
    assert after and after[-1] == codec.VENT, f"last command before close was not V: {after}"
    ramp = [c.tap for c in after[:-1]]
    assert ramp == sorted(ramp, reverse=True) and all(t < tap for t in ramp)
    assert "safe state V sent" in driver.output()


def test_a_second_sigint_during_the_ramp_still_vents_and_exits_cleanly(ros_process, rclpy_node, pic):
    # a user pressing Ctrl-C twice must not cut the ramp short of the safe state
    driver = start_driver(ros_process, pic.link, "shutdown_ramp_time:=1.0")
    probe = Probe(rclpy_node)
    probe.wait_ready()
    probe.send_setpoint(4.0e5)
    assert pic.wait_for_command(lambda c: not c.vent and c.tap > 0, 10.0) is not None
    before = len(pic.commands)
    driver.signal(signal.SIGINT)
    assert pic.wait_for_command(lambda c: not c.vent, 5.0, after=before) is not None, "no ramp started"
    driver.signal(signal.SIGINT)
    driver.signal(signal.SIGTERM)
    driver.popen.wait(15)
    out = driver.output()
    assert driver.popen.returncode == 0, out
    assert [r.command for r in pic.commands[before:]][-1] == codec.VENT
    assert "safe state V sent" in out and "Traceback" not in out and "terminate called" not in out, out


def test_sigterm_sends_the_safe_state_too(ros_process, pic, tmp_path):
    driver = start_driver(ros_process, pic.link, "shutdown_ramp_time:=0.0")
    assert pic.wait_for_command(lambda c: c.vent, 15.0) is not None  # link open
    before = len(pic.commands)
    driver.signal(signal.SIGTERM)
    driver.popen.wait(15)
    assert [r.command for r in pic.commands[before:]] == [codec.VENT]


def test_v1_publishes_sensor_data_only_with_a_calibration_file(ros_process, rclpy_node, tmp_path):
    from pam_core.driver import calibrate

    pairs = tmp_path / "pairs.csv"
    pairs.write_text("mV,mm\n1000,10\n2000,20\n3000,30\n")  # x = 0.01 m/V * V
    assert calibrate.main([str(pairs), "-o", str(tmp_path / "cal.yaml")]) == 0
    pic = PtyPic(tmp_path / "ttyV1", rate=50.0, protocol="v1", millivolts=2500)
    try:
        ros_process("pam_driver", "driver", "--ros-args", "--params-file", str(tmp_path / "cal.yaml"),
                    "-p", f"port:={pic.link}", "-p", "protocol:=v1")
        probe = Probe(rclpy_node)
        probe.wait_ready(commands=False)
        assert probe.joint_states[-1].position[0] == pytest.approx(0.025, abs=1e-9)
        assert probe.setpoint_pub.get_subscription_count() == 0
        status = probe.diagnostics_where(lambda s: "sensor only" in s.message)
        assert status is not None
        probe.send_setpoint(3.0e5)
        time.sleep(0.3)
        assert pic.raw_received == b"" and pic.commands == []
    finally:
        pic.close()


@pytest.mark.parametrize("param, message", [
    ("max_pressure:=-1.0", "max_pressure"),
    ("max_pressure:=7.0e5", "above the muscle's rating"),
    ("protocol:=v3", "protocol"),
    ("watchdog_timeout:=0.0", "watchdog_timeout"),
    ("calibration:=[0.1]", "calibration"),
    ("baud:=fast", "baud"),
    ("keepalive_period:=0.5", "keepalive_period"),      # the firmware vents after 0.5 s
    ("setpoint_timeout:=0.05", "keepalive_period 0.1 s must be below setpoint_timeout 0.05 s"),
])
def test_bad_parameters_exit_2_with_one_clear_line(ros_process, tmp_path, param, message):
    driver = start_driver(ros_process, tmp_path / "nothing", param)
    driver.popen.wait(20)
    assert driver.popen.returncode == 2, driver.output()
    assert "parameter error" in driver.output() and message in driver.output()
    assert "Traceback" not in driver.output()


def test_the_link_is_published_once_latched_for_late_joiners(ros_process, rclpy_node, pic):
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from pam_core.driver.core import link_values

    start_driver(ros_process, pic.link, "baud:=115200")
    probe = Probe(rclpy_node)
    probe.wait_ready()      # the driver is well past its start: this subscriber joins late
    got = []
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    rclpy_node.create_subscription(DiagnosticStatus, "/driver/link", got.append, qos)
    assert probe.spin_until(lambda: got, 15.0), "no latched /driver/link"
    status = got[0]
    values = {kv.key: kv.value for kv in status.values}
    assert status.name == "link" and level(status) == 0 and "115200 baud" in status.message
    assert values == link_values(115200, "v2")
    assert float(values["frame_time"]) == 170 / 115200
    assert float(values["command_time"]) == 50 / 115200
    assert float(values["link_latency"]) == codec.link_latency(115200)
    assert float(values["frame_rate_limit"]) == pytest.approx(677.647, abs=1e-3)
    info = rclpy_node.get_publishers_info_by_topic("/driver/link")
    assert len(info) == 1 and info[0].qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert info[0].qos_profile.reliability == ReliabilityPolicy.RELIABLE
    probe.spin_until(lambda: len(got) > 1, 1.5)
    assert len(got) == 1      # once per run: baud and protocol are read-only


def test_read_only_parameters_are_refused_and_live_ones_applied(ros_process, rclpy_node, pic):
    from rcl_interfaces.srv import DescribeParameters

    from helpers import call_service, set_parameters

    start_driver(ros_process, pic.link)
    probe = Probe(rclpy_node)
    probe.wait_ready()
    client = rclpy_node.create_client(DescribeParameters, "/driver/describe_parameters")
    names = ["max_pressure", "valve.taps", "diagnostics_period", "port"]
    described = call_service(rclpy_node, client, DescribeParameters.Request(names=names), 30.0)
    by_name = dict(zip(names, described.descriptors))
    assert all(d.description for d in described.descriptors)
    assert by_name["max_pressure"].read_only and by_name["valve.taps"].read_only
    assert not by_name["diagnostics_period"].read_only
    assert "unit: Pa" in by_name["max_pressure"].additional_constraints

    refused = set_parameters(rclpy_node, "/driver", {"max_pressure": 1.0e5})[0]
    assert not refused.successful and "read-only" in refused.reason
    before = len(pic.commands)
    probe.send_setpoint(5.0e5)          # still limited by 6 bar, not 1 bar
    got = pic.wait_for_command(lambda c: not c.vent, 10.0, after=before)
    assert got is not None and got.command.tap == CHAIN.tap_for_pressure(5.0e5)

    for value in (-1.0, "fast"):
        result = set_parameters(rclpy_node, "/driver", {"diagnostics_period": value})[0]
        assert not result.successful and result.reason
    ok = set_parameters(rclpy_node, "/driver", {"diagnostics_period": 0.05})[0]
    assert ok.successful, ok.reason
    status = probe.diagnostics_where(lambda s: any(
        kv.key == "last_parameter_change" and kv.value == "diagnostics_period: 1.0 -> 0.05"
        for kv in s.values))
    assert status is not None, "the change is not noted on /diagnostics"
    # at 20 Hz now: ten statuses come in well under the ten seconds 1 Hz would take
    n = len(probe.diagnostics)
    assert probe.spin_until(lambda: len(probe.diagnostics) >= n + 10, timeout=5.0)


def test_the_held_tap_is_kept_alive_until_the_setpoint_timeout_vents(ros_process, rclpy_node, pic):
    """One setpoint: re-sent every keepalive_period (0.1 s) while fresh, V after setpoint_timeout (1 s).

    The firmware vents after 0.5 s without a valid command; the keepalive keeps a fresh setpoint
    in force, and a tracker that stops leaves the muscle vented. The next setpoint resumes.
    """
    start_driver(ros_process, pic.link)
    probe = Probe(rclpy_node)
    probe.wait_ready()
    before = len(pic.commands)
    probe.send_setpoint(3.0e5)
    first = pic.wait_for_command(lambda c: c.tap == 109, 10.0, after=before)
    assert first is not None
    n_diag = len(probe.diagnostics)
    vent = pic.wait_for_command(lambda c: c.vent, 5.0, after=pic.commands.index(first))
    assert vent is not None, "no V after the setpoints stopped"
    held = pic.commands[pic.commands.index(first):pic.commands.index(vent)]
    assert {r.command for r in held} == {codec.Command(109)}
    gaps = [b.time - a.time for a, b in zip(held, held[1:])]
    assert 6 <= len(gaps) <= 11 and max(gaps) < 0.3, gaps   # ~0.1 s apart, none near 0.5 s
    assert 0.9 <= vent.time - first.time <= 1.6
    status = probe.diagnostics_where(lambda s: level(s) == 1 and "no setpoint for" in s.message,
                                     after=n_diag)
    assert status is not None, "the setpoint timeout is not on /diagnostics"
    values = {kv.key: kv.value for kv in status.values}
    assert values["setpoints"] == "timed out: vented" and values["setpoint_timeouts"] == "1"
    assert int(values["keepalives_sent"]) >= 6 and values["last_tap"] == "0"
    assert probe.spin_until(lambda: math.isclose(probe.currents[-1], CHAIN.current_for_tap(0)))
    # vented: nothing more goes out
    time.sleep(0.4)
    assert all(r.command.vent for r in pic.commands[pic.commands.index(vent):])
    # the next setpoint resumes
    before = len(pic.commands)
    probe.send_setpoint(3.0e5)
    assert pic.wait_for_command(lambda c: c.tap == 109, 10.0, after=before) is not None
    assert probe.diagnostics_where(lambda s: level(s) == 0, after=len(probe.diagnostics)) is not None


@pytest.mark.parametrize("baud", [9600, 115200])
def test_a_flood_of_setpoints_is_paced_to_the_line_and_the_newest_goes_out(ros_process, rclpy_node, tmp_path, baud):
    """Setpoints of changing taps every ~0.3 ms (about 2500/s, as DDS delivers them), for 1.5 s.

    The PIC gets no more than baud / 50 commands a second (192 at 9600 baud, 2304 at 115200;
    a pty carries them at once: the driver paces them by their line time), at 9600 baud most
    of that (the line is kept busy); the older ones are dropped and counted, and the last
    setpoint is the last command.
    """
    pic = PtyPic(tmp_path / "ttyFlood", rate=50.0)
    try:
        start_driver(ros_process, pic.link, f"baud:={baud}", "diagnostics_period:=0.5")
        probe = Probe(rclpy_node)
        probe.wait_ready()
        rate_limit = baud / 50
        pressures = [CHAIN.pressure_for_tap(tap) for tap in range(80, 120)]
        before = len(pic.commands)
        start = time.monotonic()
        offered = 0
        while time.monotonic() - start < 1.5:
            probe.send_setpoint(pressures[offered % len(pressures)])
            offered += 1
            time.sleep(0.0002)
        duration = time.monotonic() - start
        probe.send_setpoint(CHAIN.pressure_for_tap(200))
        assert pic.wait_for_command(lambda c: c.tap == 200, 5.0, after=before) is not None
        time.sleep(0.2)
        flood = pic.commands[before:]
        # the newest setpoint won: after T200 only its keepalive
        last = max(i for i, r in enumerate(flood) if r.command.tap != 200)
        assert all(r.command == codec.Command(200) for r in flood[last + 1:])
        # never more than the line carries: count per 0.25 s window (+2 for the edges)
        times = [r.time for r in flood]
        window = 0.25
        for t0 in times:
            in_window = sum(1 for t in times if t0 <= t < t0 + window)
            assert in_window <= rate_limit * window + 2, (in_window, rate_limit * window)
        probe.spin_until(lambda: False, 1.2)      # the statuses of the flood, then a later one
        values = probe.latest_values()
        peak = max(float({kv.key: kv.value for kv in s.values}["commands_sent_per_s"])
                   for s in probe.diagnostics)
        print(f"{baud} baud: {offered} setpoints in {duration:.2f} s, {len(flood)} commands received, "
              f"sent {values['commands_sent']}, dropped {values['commands_dropped']}, peak {peak:.0f}/s "
              f"of {rate_limit:.0f}/s")
        assert float(values["command_rate_limit"]) == rate_limit
        assert peak <= 1.1 * rate_limit
        sent, dropped = int(values["commands_sent"]), int(values["commands_dropped"])
        if baud == 9600:   # the line is the bottleneck: kept busy, most setpoints dropped
            assert len(flood) > 0.6 * rate_limit * duration, "the line was not kept busy"
            assert dropped > sent
        else:              # DDS hands over setpoints in clumps: all but the newest of one are dropped
            assert len(flood) > 0.1 * offered and dropped > 0
    finally:
        pic.close()


def test_after_the_link_is_lost_no_current_is_published_that_was_not_commanded(ros_process, rclpy_node, pic):
    """Issue 20 item 6: ``V`` cannot be written to a lost port, so 4 mA is not published either."""
    start_driver(ros_process, pic.link, "reconnect_backoff_max:=5.0")
    probe = Probe(rclpy_node)
    probe.wait_ready()
    probe.send_setpoint(3.0e5)
    assert pic.wait_for_command(lambda c: c.tap == 109, 10.0) is not None
    assert probe.spin_until(lambda: probe.currents and math.isclose(probe.currents[-1], CHAIN.current_for_tap(109)))
    n_currents, n_diag = len(probe.currents), len(probe.diagnostics)
    pic.unplug()
    lost = probe.diagnostics_where(lambda s: level(s) == 2 and "serial link" in s.message, after=n_diag)
    assert lost is not None
    for _ in range(5):                       # setpoints while the link is lost: nothing is commanded
        probe.send_setpoint(2.0e5)
        probe.spin_until(lambda: False, 0.3)
    assert all(math.isclose(c, CHAIN.current_for_tap(109)) for c in probe.currents[n_currents:]), \
        probe.currents[n_currents:]
    values = probe.latest_values()
    assert float(values["valve_current"]) == pytest.approx(CHAIN.current_for_tap(109))


def test_extreme_live_values_neither_blind_nor_kill_the_driver(ros_process, rclpy_node, pic):
    """Issue 20 item 3: rate_filter_cutoff 1e308, diagnostics_period 1e-9 and 1e308, live.

    Frames keep being published at the PIC's rate with finite rates, the status comes at most
    once per watchdog tick, the node stays up, and a stall still vents.
    """
    from helpers import set_parameters

    driver = start_driver(ros_process, pic.link)
    probe = Probe(rclpy_node)
    probe.wait_ready()
    for name, value in (("rate_filter_cutoff", 1.0e308), ("diagnostics_period", 1.0e-9)):
        result = set_parameters(rclpy_node, "/driver", {name: value})[0]
        if not result.successful:     # bounds from the settings declaration may refuse it
            print(f"{name} {value!r} refused: {result.reason}")
    n_js, n_diag = len(probe.joint_states), len(probe.diagnostics)
    start = time.monotonic()
    probe.spin_until(lambda: False, 2.0)
    elapsed = time.monotonic() - start
    frames = probe.joint_states[n_js:]
    assert len(frames) > 0.7 * 50 * elapsed, f"{len(frames)} frames in {elapsed:.1f} s"
    assert all(math.isfinite(js.velocity[0]) for js in frames)
    assert len(probe.diagnostics) - n_diag <= 55 * elapsed + 5     # at most one per 20 ms tick
    assert "frame handling failed" not in driver.output()
    set_parameters(rclpy_node, "/driver", {"diagnostics_period": 1.0e308})
    probe.spin_until(lambda: False, 0.5)
    assert driver.alive(), driver.output()[-2000:]
    # the safety functions still work: a stall vents and reports ERROR
    before, n_diag = len(pic.commands), len(probe.diagnostics)
    pic.sending = False
    assert pic.wait_for_command(lambda c: c.vent, 5.0, after=before) is not None
    assert probe.diagnostics_where(lambda s: level(s) == 2 and "watchdog" in s.message, after=n_diag)
    assert driver.alive()


def test_the_guard_vents_when_the_executor_stops_running_the_watchdog_timer(ros_process, rclpy_node, pic):
    """A get_parameters request naming 50000 parameters keeps the driver's executor busy for
    seconds (rclpy answers it in Python): its watchdog timer does not run, so the command
    thread's guard writes ``V`` itself and reports ERROR, while frames keep flowing; once the
    executor runs the timer again, setpoints are forwarded again."""
    from rcl_interfaces.srv import GetParameters

    start_driver(ros_process, pic.link)
    probe = Probe(rclpy_node)
    probe.wait_ready()
    probe.send_setpoint(3.0e5)
    assert pic.wait_for_command(lambda c: c.tap == 109, 10.0) is not None
    client = rclpy_node.create_client(GetParameters, "/driver/get_parameters")
    assert probe.spin_until(client.service_is_ready, 10.0)
    before, n_diag = len(pic.commands), len(probe.diagnostics)
    asked = time.monotonic()
    future = client.call_async(GetParameters.Request(names=["port"] * 50_000))
    # spin while waiting: the guard's one ERROR is taken as it comes, not left in the reader's
    # queue behind the burst of statuses that follows when the executor runs again
    probe.spin_until(lambda: any(c.command.vent for c in pic.commands[before:]), 10.0)
    vent = pic.wait_for_command(lambda c: c.vent, 0.0, after=before)
    assert vent is not None, "no V while the executor was stalled"
    stalled = probe.diagnostics_where(lambda s: level(s) == 2 and "watchdog timer stalled" in s.message,
                                      after=n_diag, timeout=20.0)
    assert stalled is not None, "the guard's ERROR is not on /diagnostics"
    values = {kv.key: kv.value for kv in stalled.values}
    assert values["watchdog_timer"] == "stalled" and values["watchdog"] != "tripped"   # frames flowed
    assert probe.spin_until(future.done, 60.0)
    print(f"executor stalled by the request: answered after {time.monotonic() - asked:.1f} s, "
          f"V after {vent.time - asked:.2f} s")
    # the timer runs again (the setpoint is stale by now: WARN, vented by the setpoint timeout)
    assert probe.diagnostics_where(lambda s: level(s) < 2 and any(
        kv.key == "watchdog_timer" and kv.value == "ok" for kv in s.values),
        after=probe.diagnostics.index(stalled) + 1, timeout=10.0)
    before = len(pic.commands)
    probe.send_setpoint(3.0e5)
    assert pic.wait_for_command(lambda c: c.tap == 109, 10.0, after=before) is not None
