"""The driver's plausibility gate as a user meets it (issue 11): the real ``pam run pam_driver
driver`` against an independent PIC stand-in (tests/pic_standin.py, no pam_driver
code) sending protocol v2 frames at the firmware's own period, not the line's: 9600 baud with
Appendix E's 50 ms loop (a frame every 67.7 ms), 115200 baud with a 10 ms loop (11.5 ms). A
contraction moving at 0.2 m/s, then a 25 mm jump that stays: every frame is published (the
jump's first two may wait for the third to confirm it), and the driver never vents.

Counts, not timing: the stand-in logs every frame it sent and every command it received; the
test aligns the published values with the sent ones. Deadlines are generous (2 shared cores).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from helpers import spin_until
from pic_standin import CALIBRATION, PREAMBLE, millivolts

pytestmark = pytest.mark.integration

STANDIN = Path(__file__).resolve().parents[1] / "pic_standin.py"
SPEED = 0.2                      # m/s, under the default max_contraction_rate of 0.5 m/s
JUMP_TIME, JUMP = 1.5, 0.025     # s into the motion, m
DURATION = 3.0                   # s of motion


def contraction(mv: int) -> float:
    """What the driver must publish for ``mv``: the rig's default calibration, m."""
    return CALIBRATION[0] + CALIBRATION[1] * mv / 1000.0


def level(status) -> int:
    return status.level[0] if isinstance(status.level, (bytes, bytearray)) else int(status.level)


def values(status) -> dict:
    return {kv.key: kv.value for kv in status.values}


def align(published: list[float], sent: list[float]) -> tuple[list[int], list[float]]:
    """(indices of sent values not published, published values after the last sent one), matching
    in order from the first value after the preamble."""
    preamble = contraction(millivolts(PREAMBLE))
    start = max((i for i, x in enumerate(published) if abs(x - preamble) < 1e-9), default=-1) + 1
    pub, missing, p = published[start:], [], 0
    for i, x in enumerate(sent):
        if p < len(pub) and abs(pub[p] - x) < 1e-9:
            p += 1
        else:
            missing.append(i)
    return missing, pub[p:]


@pytest.mark.parametrize("baud, loop_delay", [(9600, 0.050), (115200, 0.010)])
def test_a_real_motion_and_a_jump_that_stays_are_published_without_a_vent(
        ros_process, rclpy_node, tmp_path, baud, loop_delay):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    period = 170.0 / baud + loop_delay
    frames = round(DURATION / period)
    link, log = tmp_path / "ttyPIC", tmp_path / "standin.json"
    pic = ros_process(argv=[sys.executable, STANDIN, link, baud, loop_delay, frames,
                            SPEED, JUMP_TIME, JUMP, log], name="pic_standin")
    assert pic.wait_for_output("ready", timeout=20.0), pic.output()

    published: list[float] = []
    statuses = []
    deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
    rclpy_node.create_subscription(JointState, "/joint_states",
                                   lambda m: published.append(m.position[0]), deep)
    rclpy_node.create_subscription(
        DiagnosticArray, "/diagnostics",
        lambda m: statuses.extend(s for s in m.status if s.name == "driver: serial link"), deep)
    driver = ros_process("pam_driver", "driver", "--ros-args",
                         "-p", f"port:={link}", "-p", f"baud:={baud}")
    # the preamble reaches this process (discovery is done: nothing of the motion can be missed)
    # and the driver has reported on it
    assert spin_until(rclpy_node, lambda: len(published) >= 10 and statuses, 60.0), \
        driver.output()[-3000:]
    before = values(statuses[-1])
    Path(f"{log}.go").touch()
    assert spin_until(rclpy_node, lambda: "done" in pic.output(), DURATION + 120.0), pic.output()
    sent = [contraction(mv) for _, mv in json.loads(log.read_text())["sent"]]
    assert len(sent) == frames

    # every frame of the motion is published, in order; then the stand-in's last value, repeated
    assert spin_until(rclpy_node, lambda: len(align(published, sent)[1]) >= 5, 60.0), \
        driver.output()[-3000:]
    missing, after = align(published, sent)
    assert all(abs(x - sent[-1]) < 1e-9 for x in after), "a value published that was not sent"
    jump_frame = next(i for i in range(frames) if i * period >= JUMP_TIME)
    # only the jump's first frames may wait for the third to confirm it
    assert len(missing) <= 2, (missing, jump_frame)
    assert all(jump_frame <= i < jump_frame + 2 for i in missing), (missing, jump_frame)

    # a report covering the whole motion, then the stand-in stops (before its silence could trip
    # the watchdog) and tells every command it received
    reported = len(statuses)
    assert spin_until(rclpy_node, lambda: len(statuses) > reported, 10.0)
    last = values(statuses[-1])
    Path(f"{log}.stop").touch()
    assert pic.wait_for_output("stopped", timeout=20.0), pic.output()
    commands = json.loads(log.read_text())["commands"]

    # never vented: the only command the PIC got is the V sent when the port opened
    assert commands == ["V"], commands
    out = driver.output()
    assert int(last["watchdog_trips"]) == 0, out[-3000:]
    assert "watchdog:" not in out and "sent: watchdog" not in out, out[-3000:]
    assert all(level(s) != 2 for s in statuses), [s.message for s in statuses if level(s) == 2]
    assert int(last["lost_frames"]) == int(before["lost_frames"])   # none lost on the way
    assert int(last["implausible_frames"]) - int(before["implausible_frames"]) == len(missing)
    # measured, not the line's (1.5 or 17.7 ms): within what a loaded host's timing allows
    assert float(last["frame_period"]) == pytest.approx(period, rel=0.05)
    if baud == 115200:
        # 25 mm in one 11.5 ms frame is beyond 0.5 m/s: the third consistent frame makes it the
        # sensor's truth, reported as a WARN
        assert len(missing) == 2 and int(last["sensor_jumps"]) == 1
        assert JUMP <= float(last["last_sensor_jump"]) <= JUMP + 3 * SPEED * period + 1e-3
        assert any(level(s) == 1 and "sensor jump" in s.message for s in statuses), \
            [s.message for s in statuses]
        assert "sensor jump of +" in driver.output()
    else:
        # at 67.7 ms a frame, 25 mm within two frames is what 0.5 m/s allows: motion, no WARN
        assert int(last["sensor_jumps"]) == 0
