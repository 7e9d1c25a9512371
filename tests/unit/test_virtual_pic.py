"""The virtual PIC without ROS: firmware state, pty link, pacing, faults, the plain program."""
import os
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import pytest
import serial

from pam_core.driver.codec import FrameParser, encode_tap_command, line_frame_rate
from pam_model.sensor import HallCalibration, HallSensor
from pam_model.valve import BAR, ValveChain
from pam_core.sim.virtual_pic import (PicFirmware, PtyLink, VirtualPic, VirtualPicConfig, build_firmware,
                                 frame_period)


class LagPlant:
    """Stand-in with the Plant interface (pressure lag, contraction proportional to pressure)."""

    def __init__(self, params=None, initial_pressure=0.0, payload=0.0):
        self.time = 0.0
        self.pressure = initial_pressure
        self.contraction_rate = self.elbow_angle = self.elbow_rate = 0.0

    @property
    def contraction(self):
        return 0.04 * self.pressure / (6 * BAR)

    def step(self, dt, pressure_command):
        self.pressure += (pressure_command - self.pressure) * dt / 0.05
        self.time += dt


PARAMS = SimpleNamespace(valve=ValveChain(), hall=HallCalibration())


def firmware(protocol="v2", tap=0):
    return PicFirmware(LagPlant(), ValveChain(), HallSensor(), protocol, 1e-3, tap)


def start_pic(tmp_path, **kw):
    config = VirtualPicConfig(link=str(tmp_path / "pic"), **kw).validate()
    pic = VirtualPic(config, build_firmware(config, PARAMS, plant_factory=LagPlant))
    pic.start()
    return pic


def read_for(port, seconds):
    data = b""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        data += port.read(4096)
    return data


# --- firmware ----------------------------------------------------------------

def test_frame_period_is_170_bits_plus_the_loop_delay():
    assert frame_period(9600, 0.0) == pytest.approx(170 / 9600)
    assert 1 / frame_period(115200, 0.0) == pytest.approx(line_frame_rate(115200)) == pytest.approx(677.6, abs=0.05)
    assert frame_period(9600, 0.05) == pytest.approx(170 / 9600 + 0.05)


def test_v2_frames_carry_tap_and_counter_and_commands_set_the_tap():
    fw = firmware()
    fw.receive(b"T150\n")
    frames = [fw.next_frame() for _ in range(3)]
    parsed = FrameParser("v2").feed(b"".join(frames))
    assert [f.tap for f in parsed] == [150, 150, 150]
    assert [f.counter for f in parsed] == [0, 1, 2]
    assert fw.pressure_command == ValveChain().pressure_for_tap(150)
    fw.receive(b"V\n")
    assert fw.tap == 0 and fw.pressure_command == 0.0


def test_tap_above_max_pressure_is_clamped_by_the_firmware():
    fw = firmware()
    fw.receive(encode_tap_command(255))
    assert fw.tap == ValveChain().max_tap() == 218
    assert fw.pressure_command <= 6 * BAR
    assert fw.counters.taps_clamped == 1


def test_bad_commands_are_counted_and_change_nothing():
    fw = firmware(tap=40)
    fw.receive(b"T9x9\nHELLO\nT300\n")
    assert fw.tap == 40 and fw.counters.bad_commands == 3 and fw.counters.commands == 0
    fw.receive(b"T0")  # split across reads
    fw.receive(b"77\r\n")
    assert fw.tap == 77


def test_v1_sends_the_seed_trailer_and_ignores_commands():
    fw = firmware("v1", tap=0)
    fw.receive(b"T100\n")
    frame = fw.next_frame()
    assert frame[5:] == b"N123M456H789" and len(frame) == 17
    assert fw.tap == 0


def test_advance_to_integrates_fixed_steps_in_real_time_order():
    fw = firmware()
    fw.set_tap(200)
    fw.advance_to(0.5)
    assert fw.plant.time == pytest.approx(0.5)
    fw.advance_to(0.5)  # nothing left to do
    assert fw.plant.time == pytest.approx(0.5)
    before = HallSensor().millivolts(0.0)
    frame = FrameParser("v2").feed(fw.next_frame())[0]
    assert frame.millivolts > before  # the tap raised the pressure, the muscle contracted


@pytest.mark.parametrize("field,value,match", [
    ("baud", 0, "baud"), ("protocol", "v3", "protocol"), ("loop_delay", -0.1, "loop_delay"),
    ("corrupt_probability", 2.0, "corrupt_probability"), ("initial_tap", 300, "initial_tap"),
    ("link", "/nonexistent-dir/pic", "does not exist")])
def test_bad_config_is_a_clear_error(field, value, match):
    with pytest.raises(ValueError, match=match):
        VirtualPicConfig(**{field: value}).validate()


def test_loop_delay_defaults_by_protocol():
    assert VirtualPicConfig(protocol="v1").validate().loop_delay == 0.05
    assert VirtualPicConfig(protocol="v2").validate().loop_delay == 0.0


def test_refuses_to_replace_a_regular_file(tmp_path):
    path = tmp_path / "important"
    path.write_text("keep me")
    with pytest.raises(ValueError, match="not a symlink"):
        VirtualPicConfig(link=str(path)).validate()
    assert path.read_text() == "keep me"


# --- pty and pacing (real time) ---------------------------------------------

def test_link_points_at_a_raw_pty_and_unplug_removes_it(tmp_path):
    link = PtyLink(str(tmp_path / "pic"))
    name = link.open()
    assert os.readlink(link.link) == name
    with serial.Serial(link.link, timeout=0.2) as port:
        assert link.write(b"A2500N000M000H789")
        assert port.read(17) == b"A2500N000M000H789"
        port.write(b"T010\n")
        time.sleep(0.05)
        assert link.read() == b"T010\n"
    link.close()
    assert not os.path.lexists(link.link)


def test_unread_output_is_flushed_not_blocking(tmp_path):
    link = PtyLink(str(tmp_path / "pic"))
    link.open()
    try:
        results = [link.write(b"A2500N000M000H789") for _ in range(5000)]
        assert not all(results)   # the buffer filled at some point and the backlog was dropped
        with serial.Serial(link.link, timeout=0.1) as port:
            assert len(port.read(100000)) < 5000 * 17
    finally:
        link.close()


def slots_handled(pic):
    """Frame slots the PIC has dealt with: sent, or skipped after a stall."""
    counters = pic.firmware.counters
    return counters.frames_sent + counters.frames_skipped_late


def slots_owed(pic, now):
    """Slots handled plus the ones already due at ``now`` but not yet handled.

    The PIC thread may itself be behind when it is sampled (a host stall delays its loop as
    well); slots due but not yet handled belong to the window they fell in.
    """
    overdue = (now - pic.pacer.next_due()) / pic.pacer.period
    return slots_handled(pic) + max(0.0, overdue)


@pytest.mark.parametrize("baud,seconds", [(9600, 2.0), (115200, 1.0)])
def test_frames_are_paced_at_the_line_rate(tmp_path, baud, seconds):
    pic = start_pic(tmp_path, baud=baud)
    try:
        with serial.Serial(pic.config.link, timeout=0.05) as port:
            port.reset_input_buffer()
            parser = FrameParser("v2")
            parser.feed(read_for(port, 0.2))   # settle, and align on a frame
            first = parser.counters.good
            handled0 = slots_handled(pic)
            start = time.monotonic()
            slots0 = slots_owed(pic, start)
            parser.feed(read_for(port, seconds))
            elapsed = time.monotonic() - start
            slots = slots_owed(pic, start + elapsed) - slots0
            # the schedule never runs ahead of the line
            assert slots_handled(pic) <= (time.monotonic() - pic.pacer.start_time) / pic.pacer.period + 1
        received = parser.counters.good - first
        line = baud / 170
        assert pic.pacer.period == pytest.approx(1 / line)
        # the schedule is the line rate: every frame slot was sent, or skipped after a stall
        # of this host longer than the receive buffer holds
        assert slots / elapsed == pytest.approx(line, rel=0.05)
        # never faster than the line: what arrived fell due in the window, or was owed (due but
        # not yet sent: the emulator was stalled) when it began
        assert received <= slots + (slots0 - handled0) + 2
        assert received >= 0.5 * line * elapsed
        assert parser.counters.bad == 0 and parser.counters.lost == 0
    finally:
        pic.stop()
    assert pic.error is None


def test_v1_paces_with_the_seed_firmwares_50_ms_loop_delay(tmp_path):
    pic = start_pic(tmp_path, baud=9600, protocol="v1")
    try:
        with serial.Serial(pic.config.link, timeout=0.05) as port:
            port.reset_input_buffer()
            parser = FrameParser("v1")
            parser.feed(read_for(port, 0.1))
            first = parser.counters.good
            data = read_for(port, 1.0)
            frames = parser.feed(data)
        expected = 1.0 / (170 / 9600 + 0.05)   # 14.8 frames/s
        assert abs(len(frames) - expected) <= 3
        assert b"N123M456H789" in data and parser.counters.good - first == len(frames)
    finally:
        pic.stop()


def test_tap_command_over_the_pty_raises_the_pressure(tmp_path):
    pic = start_pic(tmp_path, baud=115200)
    try:
        with serial.Serial(pic.config.link, timeout=0.05) as port:
            parser = FrameParser("v2")
            rest = parser.feed(read_for(port, 0.2))[-1]
            port.write(encode_tap_command(180))
            frames = parser.feed(read_for(port, 0.4))
            truth = pic.truth
            # no command since: the host-silence vent (as the firmware's, after 0.5 s)
            silent = parser.feed(read_for(port, 0.3))
        assert rest.tap == 0
        assert frames[-1].tap == 180
        assert frames[-1].millivolts > rest.millivolts + 100
        assert truth.pressure > 1 * BAR and truth.tap == 180
        assert silent[-1].tap == 0 and pic.firmware.counters.silence_vents == 1
    finally:
        pic.stop()


def test_stall_stops_frames_then_they_resume_without_a_counter_gap(tmp_path):
    pic = start_pic(tmp_path, baud=115200)
    try:
        with serial.Serial(pic.config.link, timeout=0.05) as port:
            parser = FrameParser("v2")
            parser.feed(read_for(port, 0.2))
            pic.request_stall(0.8)
            time.sleep(0.05)
            port.reset_input_buffer()
            during = read_for(port, 0.25)
            after = parser.feed(read_for(port, 1.0))   # the stall ends within this window
        assert during == b""
        assert len(after) > 50
        assert pic.fault_counters.stalls == 1
    finally:
        pic.stop()


def test_a_stalled_pic_reads_commands_only_after_the_stall(tmp_path):
    pic = start_pic(tmp_path, baud=115200)
    try:
        with serial.Serial(pic.config.link, timeout=0.05) as port:
            pic.request_stall(0.6)
            time.sleep(0.05)
            port.write(encode_tap_command(120))
            time.sleep(0.2)
            assert pic.firmware.tap == 0           # hung: the command waits in the line buffer
            deadline = time.monotonic() + 3
            while pic.firmware.tap != 120 and time.monotonic() < deadline:
                time.sleep(0.02)
        assert pic.firmware.tap == 120
    finally:
        pic.stop()


def test_unplug_removes_the_link_then_a_new_pty_appears_at_the_same_path(tmp_path):
    pic = start_pic(tmp_path, baud=115200)
    path = pic.config.link
    try:
        port = serial.Serial(path, timeout=0.05)
        read_for(port, 0.1)
        pic.request_unplug(0.5)
        deadline = time.monotonic() + 2
        while os.path.lexists(path) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not os.path.lexists(path)
        with pytest.raises(serial.SerialException):  # the old port is dead, as after a real unplug
            read_for(port, 0.3)
        port.close()
        deadline = time.monotonic() + 3
        while not os.path.lexists(path) and time.monotonic() < deadline:
            time.sleep(0.01)
        with serial.Serial(path, timeout=0.05) as port:
            frames = FrameParser("v2").feed(read_for(port, 0.3))
        assert len(frames) > 50
        assert pic.firmware.counters.replugs == 1
    finally:
        pic.stop()
    assert not os.path.lexists(path)


# --- the plain program ---------------------------------------------------------

def test_plain_program_runs_without_ros_and_answers_signals(tmp_path):
    path = str(tmp_path / "pic")
    proc = subprocess.Popen([sys.executable, "-m", "pam_core.sim.virtual_pic", "--link", path, "--baud", "115200",
                             "--stall-duration", "0.3", "--unplug-duration", "0.3",
                             "--params-file", os.environ.get("PAM_TEST_VPIC_PARAMS", "")],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 20
        while not os.path.lexists(path) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        assert proc.poll() is None, proc.stdout.read()
        with serial.Serial(path, timeout=0.05) as port:
            assert FrameParser("v2").feed(read_for(port, 0.3))
        proc.send_signal(signal.SIGUSR1)
        time.sleep(0.1)
        proc.send_signal(signal.SIGUSR2)
        time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out
    assert "ready at" in out and "stall for" in out and "unplugged for" in out
    assert "1 stalls, 1 unplugs" in out
    assert not os.path.lexists(path)


def test_plain_program_bad_argument_exits_2_with_a_message(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "pam_core.sim.virtual_pic", "--link", str(tmp_path / "p"),
                           "--drop-probability", "3"], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2
    assert "drop_probability" in proc.stderr


def test_a_command_acts_from_its_arrival_not_from_the_last_frame(tmp_path):
    """Driven step by step on a fake clock: a T### read 5 ms after a frame at 9600 baud (17.7 ms
    frames) lands on a plant already 5 ms on, with the old tap up to then."""
    now = [0.0]
    config = VirtualPicConfig(link=str(tmp_path / "pic"), baud=9600).validate()
    pic = VirtualPic(config, build_firmware(config, PARAMS, plant_factory=LagPlant), clock=lambda: now[0])
    applied = []
    set_tap = pic.firmware.set_tap
    pic.firmware.set_tap = lambda tap: (applied.append((pic.firmware.plant.time, pic.firmware.plant.pressure)),
                                        set_tap(tap))
    pic.link.open()
    pic.pacer.restart(0.0)
    try:
        with serial.Serial(pic.config.link, timeout=0.05) as port:
            pic._iterate()                                  # frame 0 at t = 0
            assert pic.firmware.counters.frames_sent == 1
            now[0] = 0.005
            port.write(encode_tap_command(200))
            port.flush()
            time.sleep(0.05)                                 # the pty delivers it
            pic._iterate()
            assert len(applied) == 1
            plant_time, pressure_before = applied[0]
            assert plant_time == pytest.approx(0.005, abs=1e-3)
            assert pressure_before == 0.0                    # tap 0 ruled until the command arrived
            now[0] = config.frame_period
            pic._iterate()                                   # frame 1: the new tap for the last 12.7 ms only
            assert pic.firmware.counters.frames_sent == 2
        plant, command = LagPlant(), pic.firmware.pressure_command
        for k in range(round(config.frame_period / 1e-3)):
            plant.step(1e-3, 0.0 if k < 5 else command)
        assert pic.firmware.plant.pressure == pytest.approx(plant.pressure, rel=1e-9)
    finally:
        pic.link.close()


def test_a_frame_reaches_the_host_when_its_170_bits_have_crossed_the_line(tmp_path):
    """The firmware reads the ADC, then sends: at 9600 baud the frame read at t = 0 is readable
    from t = 17.7 ms, not at once (the driver stamps samples back by that much)."""
    now = [0.0]
    config = VirtualPicConfig(link=str(tmp_path / "pic"), baud=9600).validate()
    pic = VirtualPic(config, build_firmware(config, PARAMS, plant_factory=LagPlant), clock=lambda: now[0])
    pic.link.open()
    pic.pacer.restart(0.0)
    try:
        with serial.Serial(pic.config.link, timeout=0.02) as port:
            pic._iterate()                                   # the reading of frame 0
            assert pic.firmware.counters.frames_sent == 1
            assert port.read(100) == b""
            now[0] = 170 / 9600 - 1e-4
            pic._iterate()
            assert port.read(100) == b""                     # still on the line
            now[0] = 170 / 9600
            pic._iterate()                                   # delivered, and frame 1 read
            frames = FrameParser("v2").feed(port.read(100))
            assert [f.counter for f in frames] == [0]
            assert pic.firmware.counters.frames_sent == 2
    finally:
        pic.link.close()


def test_commands_answering_every_frame_lose_none_at_115200_baud(tmp_path):
    """A command per frame wakes the emulator between readings; a frame still on the line was
    once overwritten by the next reading (18 of 3400 lost in 5 s)."""
    pic = start_pic(tmp_path, baud=115200)
    parser = FrameParser("v2")
    try:
        with serial.Serial(pic.config.link, timeout=0.02) as port:
            end = time.monotonic() + 2.0
            while time.monotonic() < end:
                for frame in parser.feed(port.read(4096)):
                    port.write(encode_tap_command(frame.counter % 200))
    finally:
        pic.stop()
    assert pic.error is None
    assert parser.counters.good > 500 and parser.counters.bad == 0
    assert parser.counters.lost == 0 and pic.firmware.counters.commands > 500


# --- settings and live changes ---------------------------------------------------------

def test_config_from_the_nodes_settings():
    from pam_core.settings import build
    from pam_core.sim.settings import VirtualPicSettings

    config = VirtualPicConfig.from_settings(build(VirtualPicSettings, {"protocol": "v1"}))
    assert config.loop_delay == 0.05 and config.seed is None     # -1: the protocol's, unseeded
    config = VirtualPicConfig.from_settings(build(VirtualPicSettings, {"loop_delay": 0.01,
                                                                       "seed": 3}))
    assert config.loop_delay == 0.01 and config.seed == 3


def test_a_live_change_acts_between_two_frames(tmp_path):
    pic = start_pic(tmp_path, baud=115200)
    try:
        with serial.Serial(pic.config.link, timeout=0.05) as port:
            parser = FrameParser("v2")
            parser.feed(read_for(port, 0.2))
            assert parser.counters.lost == 0
            pic.update(drop_probability=0.5, stall_duration=0.25, sensor_noise=0.01)
            assert pic.config.stall_duration == 0.25     # for the next stall: at once
            deadline = time.monotonic() + 2.0
            while pic.frame_faults.drop_probability != 0.5 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert pic.firmware.sensor.noise_std == 0.01
            parser.feed(read_for(port, 0.5))
        assert parser.counters.lost > 50 and pic.fault_counters.frames_dropped > 50
        values = pic.diagnostic()[2]
        assert values["drop_probability"] == 0.5 and values["frames_dropped"] > 50
        for bad, words in (({"drop_probability": 2.0}, "drop_probability"),
                           ({"baud": 9600.0}, "not live in the emulated PIC: baud")):
            with pytest.raises(ValueError, match=words):
                pic.update(**bad)
    finally:
        pic.stop()


def test_the_diagnostic_says_what_the_emulator_is_doing(tmp_path):
    pic = start_pic(tmp_path, baud=115200)
    try:
        assert pic.diagnostic()[:2] == (0, "running")
        pic.request_stall(1.0)
        deadline = time.monotonic() + 2.0
        while pic.diagnostic()[0] == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        level, message, values = pic.diagnostic()
        assert (level, message) == (1, "stalled (fault injection)") and values["stalls"] == 1
    finally:
        pic.stop()


def test_host_silence_vents_half_a_second_after_the_last_valid_command():
    fw = firmware()
    fw.advance_to(0.1)
    fw.receive(b"T100\n")
    fw.advance_to(0.4)
    fw.receive(b"T120\nT999\nX\n")      # bad lines do not count as the host being there
    fw.advance_to(0.899)
    assert fw.tap == 120
    fw.advance_to(0.901)
    assert fw.tap == 0 and fw.counters.silence_vents == 1
    assert fw.plant.time == pytest.approx(0.901, abs=1e-3)
    fw.advance_to(5.0)                        # vented stays vented, counted once
    assert fw.tap == 0 and fw.counters.silence_vents == 1
    v1 = firmware("v1", tap=50)
    v1.advance_to(2.0)
    assert v1.tap == 50                       # the seed firmware has no commands to wait for
