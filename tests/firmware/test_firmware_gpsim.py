"""
The PIC firmware (firmware/) in gpsim: what a real board would show on its pins.

Each test simulates the flashed build (firmware/build/*.cod, the hex files' symbols) from
reset with a script of host bytes and reads the frames it sent (TXREG writes, timed by
gpsim's USART) and the digipot words on RC3/RC4/RC5 (PORTC writes).
"""
from __future__ import annotations

import pytest

from gpsim_firmware import FIRMWARE_BAUD, build_firmware, run_firmware
from pam_core.driver import codec
from pam_model.sensor import millivolts_for_adc

VENTED = 4608        # SPI word 4608 + tap 0
MAX_TAP = 218


@pytest.fixture(scope="module", autouse=True)
def simulator_builds():
    build_firmware()


def taps_of(run):
    return [word - VENTED for _, word in run.spi_words()]


def decoded(run):
    return [(t, codec.decode_frame(frame)) for t, frame in run.frames()]


@pytest.mark.parametrize("clock_mhz", [4, 20])
def test_frames_back_to_back_at_the_line_rate(clock_mhz):
    run = run_firmware(clock_mhz, 0.5)
    frames = decoded(run)
    stream = run.stream()
    # nothing but whole frames on the line, counter from 000 and consecutive
    assert stream[:17 * len(frames)] == b"".join(f for _, f in run.frames())
    assert [f.counter for _, f in frames] == list(range(len(frames)))
    assert {f.tap for _, f in frames} == {0}
    line_rate = FIRMWARE_BAUD[clock_mhz] / codec.BITS_PER_FRAME
    times = [t for t, _ in frames][1:]   # the first two bytes fill an empty TSR and TXREG
    rate = (len(times) - 1) / (times[-1] - times[0])
    assert rate == pytest.approx(line_rate, rel=2e-3)
    assert rate == pytest.approx(codec.line_frame_rate({4: 9600, 20: 115200}[clock_mhz]),
                                 rel=0.015)


@pytest.mark.parametrize("volts", [0.0, 0.8, 2.5, 3.3, 4.99])
def test_millivolts_field_is_the_seed_formula_of_the_adc(volts):
    run = run_firmware(4, 0.06, volts=volts)
    adc = run.values["adres"] * 256 + run.values["adresl"]
    assert abs(adc - round(volts / 5.0 * 1023)) <= 1     # gpsim's converter saw the voltage
    millivolts = {f.millivolts for _, f in decoded(run)}
    assert millivolts == {millivolts_for_adc(adc)} == {adc * 5000 >> 10}


@pytest.mark.parametrize("clock_mhz", [4, 20])
def test_tap_and_vent_reach_the_digipot_on_receipt(clock_mhz):
    sends = [(0.05, b"T100\n"), (0.15, b"T250\n"), (0.25, b"V\n"), (0.35, b"T007\r\n")]
    run = run_firmware(clock_mhz, 0.45, sends=sends)
    words = run.spi_words()
    assert [w for _, w in words] == [VENTED, VENTED + 100, VENTED + MAX_TAP, VENTED,
                                     VENTED + 7]
    baud = {4: 9600, 20: 115200}[clock_mhz]
    for (sent, data), (applied, _) in zip(sends, words[1:]):
        on_the_line = len(data) * 10 / baud
        # applied as its '\n' lands: within a byte time (the module's start) + the SPI word
        assert 0 < applied - (sent + on_the_line) < 10 / baud + 0.25e-3
    # the N field follows from the next frame built
    frames = decoded(run)
    for (applied, word), (until, _) in zip(words[1:], words[2:] + [(0.45, None)]):
        frame_time = codec.BITS_PER_FRAME / baud
        shown = {f.tap for t, f in frames if applied + frame_time < t < until - frame_time}
        assert shown == {word - VENTED}


BAD_INPUT = [b"T10\n", b"T1000\n", b"T2a5\n", b"T256\n", b"t100\n", b"X\n", b"\n", b"VV\n",
             b"T 100\n", b"V 1\n", b"\xff\x00T\x80\n", b"T100", b"T100T100T100\n",
             b"A1234N000M000H789\n"]


def test_bad_input_changes_nothing_and_the_next_command_works():
    sends, t = [(0.02, b"T050\n")], 0.05
    for data in BAD_INPUT:
        sends.append((t, data))
        t += 0.02
    sends.append((t, b"\nT060\n"))   # after "T100" without '\n', a '\n' ends that line first
    run = run_firmware(4, t + 0.05, sends=sends)
    assert taps_of(run) == [0, 50, 60]


def test_framing_errors_and_overrun_change_nothing_and_the_receiver_recovers():
    # A host at the wrong baud: framing errors and garbage. The line they spoil ends at
    # the next '\n' (as in the codec), so the host's next line after it is a command again.
    run = run_firmware(4, 0.5, sends=[(0.02, b"T050\n"), (0.1, b"T150\nV\nT200\n"),
                                      (0.4, b"\nT060\n")],
                       actions=[(0.09, "U1.txbaud = 4800"), (0.35, "U1.txbaud = 9600")])
    assert taps_of(run) == [0, 50, 60]
    # Interrupts held off while 9 bytes arrive: an overrun (OERR), which stops a PIC's
    # receiver until CREN is toggled; the firmware does that and drops the spoiled line.
    run = run_firmware(4, 0.4, sends=[(0.02, b"T050\n"), (0.1, b"T150\nT160\n"),
                                      (0.2, b"\nT070\n")],
                       actions=[(0.099, "intcon = 0"), (0.12, "intcon = 0xc0")])
    assert taps_of(run) == [0, 50, 70]


@pytest.mark.parametrize("clock_mhz", [4, 20])
def test_host_silence_vents_after_half_a_second_and_frames_go_on(clock_mhz):
    run = run_firmware(clock_mhz, 1.3, sends=[(0.1, b"T100\n"), (0.4, b"T120\n")])
    words = run.spi_words()
    assert [w - VENTED for _, w in words] == [0, 100, 120, 0]
    assert words[3][0] - words[2][0] == pytest.approx(0.5, abs=1e-3)
    frames = decoded(run)
    assert frames[-1][0] > 1.25 and frames[-1][1].tap == 0
    assert [f.counter for _, f in frames] == list(range(len(frames)))   # no reset


def test_a_hung_loop_is_reset_by_the_watchdog_to_vented():
    # The transmitter switched off (TXEN clear): the main loop waits forever for TXIF, as
    # for a dead peripheral; the receive interrupt still runs meanwhile.
    run = run_firmware(4, 0.6, sends=[(0.05, b"T150\n"), (0.1, b"T150\n")],
                       actions=[(0.15, "txsta = 0x06")])
    words = run.spi_words()
    assert [w - VENTED for _, w in words[:3]] == [0, 150, 150]
    assert words[3][1] == VENTED
    hang_to_reset = words[3][0] - 0.15
    assert 0.05 < hang_to_reset < 0.3      # the watchdog: 1:8 x 18 ms nominal
    frames = decoded(run)
    after = [f for t, f in frames if t > words[3][0]]
    assert after and after[0].counter == 0 and {f.tap for f in after} == {0}

