"""
The real driver node against the firmware running in gpsim, through a pseudo-terminal
(``tests/gpsim_pty.py``: gpsim paced to real time, bytes moved in 10 ms chunks), at
4 MHz / 9600 baud and 20 MHz / 115200.

Checks frames at the line's rate, setpoints reaching the digipot's SPI pins, the vent
when gpsim stops (the driver's watchdog sends V), and the firmware's host-silence vent
when the driver is killed with SIGKILL. Holding a setpoint: if the driver has
``keepalive_period`` (it re-sends the held tap), the tap must outlive the firmware's
0.5 s host-silence vent after the last setpoint, until the driver's ``setpoint_timeout``
vents; without it (a driver before the keepalive), the test asserts instead that the
firmware vented 0.5 s after the last command the driver forwarded.
"""
from __future__ import annotations

import dataclasses
import time

import pytest

from gpsim_firmware import CLOCKS, FIRMWARE_BAUD, build_firmware
from gpsim_pty import GpsimBoard
from helpers import spin_until
from pam_core.driver.config import DriverSettings
from pam_model.valve import ValveChain

pytestmark = pytest.mark.integration
VENTED = 4608
DRIVER_FIELDS = {f.name: f.default for f in dataclasses.fields(DriverSettings)}


def wait(predicate, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


@pytest.mark.parametrize("clock_mhz", [4, 20])
def test_driver_against_the_firmware_in_gpsim(ros_process, rclpy_node, tmp_path, clock_mhz):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import FluidPressure, JointState

    build_firmware()
    link = tmp_path / "pic"
    board = GpsimBoard(link, clock_mhz=clock_mhz)
    baud = CLOCKS[clock_mhz]
    try:
        driver = ros_process("pam_driver", "driver", "--ros-args", "-p", f"port:={link}",
                             "-p", f"baud:={baud}")
        stamps, diagnostics = [], {}
        rclpy_node.create_subscription(JointState, "/joint_states",
                                       lambda m: stamps.append(time.monotonic()), 100)

        def on_diag(msg):
            for status in msg.status:
                if status.name == "driver: serial link":
                    diagnostics.update({kv.key: kv.value for kv in status.values})
        rclpy_node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
        setpoint = rclpy_node.create_publisher(FluidPressure, "/muscle/pressure_setpoint", 10)
        assert spin_until(rclpy_node, lambda: len(stamps) > 20, 30.0), driver.output()
        assert board.error is None and board.speed() > 0.9   # gpsim keeps real time

        # frames at the line's rate (56.56/s at 9615 baud, 668.4 at 113636), as the driver
        # counts them (its diagnostics' frame_rate, over its own window of wall time: the
        # board keeps real time, delivering in 10 ms chunks)
        line = FIRMWARE_BAUD[clock_mhz] / 170

        def at_line_rate():
            rate = float(diagnostics.get("frame_rate", 0.0))
            return abs(rate / line - 1.0) < 0.05
        assert spin_until(rclpy_node, at_line_rate, 10.0), (diagnostics, board.speed())
        assert diagnostics["lost_frames"] == "0"

        chain = ValveChain()
        tap = chain.tap_for_pressure(4.0e5)

        def hold(seconds, until=lambda: True):
            """Publish the 4 bar setpoint at 20 Hz for ``seconds`` and then until ``until()``
            (at most 2 s more); return the board's time."""
            end = time.monotonic() + seconds
            while time.monotonic() < end or (not until() and time.monotonic() < end + 2.0):
                setpoint.publish(FluidPressure(fluid_pressure=4.0e5))
                spin_until(rclpy_node, lambda: False, 0.05)
            return board.sim_time

        def words_after(t):
            return [(ts, w - VENTED) for ts, w in board.spi_words if ts > t]

        def last_command_before(t):
            """Board time at which the last T### before ``t`` was taken (<= 10 ms early)."""
            return max(ts for ts, data in board.host_writes if ts < t and b"T" in data)

        def holding_tap():
            return board.spi_words[-1][1] == VENTED + tap

        # a setpoint reaches the SPI pins (and the N field: the driver's applied_tap)
        start = board.sim_time
        hold(1.0)
        assert (start < board.spi_words[-1][0]) and board.spi_words[-1][1] == VENTED + tap
        def tap_echoed():
            return diagnostics.get("applied_tap") == str(tap)
        hold(0.0, until=tap_echoed)
        assert tap_echoed(), diagnostics

        # the setpoints stop
        last = hold(0.3)
        if "keepalive_period" in DRIVER_FIELDS:
            timeout = DRIVER_FIELDS["setpoint_timeout"]
            wait(lambda: words_after(last) and words_after(last)[-1][1] == 0, timeout + 2.0)
            vent = [ts for ts, w in words_after(last) if w == 0]
            assert vent, board.spi_words[-5:]
            # held by the keepalive past the firmware's 0.5 s, vented at the setpoint timeout
            assert timeout - 0.2 < vent[0] - last < timeout + 0.5
        else:
            assert wait(lambda: any(w == 0 for _, w in words_after(last)), 2.0)
            vent = [ts for ts, w in words_after(last) if w == 0][0]
            # No keepalive in this driver: the firmware's host-silence vent, 0.5 s after the
            # last command the driver forwarded (it sends a tap again only when the frames
            # show another one, so a held setpoint vents every ~0.5 s until keepalive lands)
            since = vent - last_command_before(vent)
            assert 0.5 < since < 0.5 + 0.03, (since, board.host_writes[-8:])

        # gpsim stops: the driver's watchdog sends V; the board applies it once it runs again
        hold(0.5, until=holding_tap)
        assert holding_tap(), (board.spi_words[-4:], board.host_writes[-6:])
        mark = len(board.received)
        board.pause()
        spin_until(rclpy_node, lambda: False, 1.0)
        assert b"V\n" not in board.received[mark:]
        paused_at = board.sim_time
        board.resume()
        assert wait(lambda: b"V\n" in board.received[mark:], 1.0), bytes(board.received[-40:])
        assert wait(lambda: any(w == 0 for _, w in words_after(paused_at)), 1.0)
        vent = [ts for ts, w in words_after(paused_at) if w == 0][0]
        assert vent - paused_at < 0.05       # the V waiting on the line, not the silence vent

        # the driver killed with SIGKILL while holding: the firmware vents 0.5 s later
        assert spin_until(rclpy_node, lambda: "connected" == diagnostics.get("link"), 5.0), \
            diagnostics
        hold(0.6, until=holding_tap)
        assert holding_tap(), (board.spi_words[-4:], board.host_writes[-6:])
        driver.kill_group()
        killed = board.sim_time
        assert wait(lambda: any(w == 0 for _, w in words_after(killed)), 2.0)
        vent = [ts for ts, w in words_after(killed) if w == 0][0]
        assert 0.5 < vent - last_command_before(vent) < 0.5 + 0.03
        assert vent - killed < 0.6
        assert all(ts <= killed + 0.02 for ts, _ in board.host_writes)   # a dead host
        assert board.error is None
    finally:
        board.close()
