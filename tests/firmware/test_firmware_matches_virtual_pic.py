"""The same command script gives the same taps and frames from the firmware in gpsim and
from virtual_pic's emulated firmware (the one the rest of the suite tests against)."""
from __future__ import annotations

import pytest

from gpsim_firmware import build_firmware, run_firmware
from pam_core.driver import codec
from pam_core.sim.virtual_pic import PicFirmware
from pam_model.sensor import HallSensor
from pam_model.valve import ValveChain

SCRIPT = [(0.05, b"T100\n"), (0.15, b"T250\n"), (0.25, b"T1\n"), (0.3, b"X\n"),
          (0.35, b"T030\r\n"), (0.45, b"V\n"), (0.55, b"T200\n"), (0.65, b"T2a0\n")]
DURATION = 1.4      # the last valid command at 0.55 s: the host-silence vent at 1.05 s


class StillPlant:
    """A plant at rest: the comparison is about taps and frames, not the muscle."""

    time = 0.0
    contraction = 0.0

    def step(self, dt, pressure_command):
        self.time += dt


def emulated(frame_times):
    """virtual_pic's frames at the given times, with SCRIPT's bytes received on time."""
    fw = PicFirmware(StillPlant(), ValveChain(), HallSensor(), "v2", 1e-3, 0)
    pending, frames = list(SCRIPT), []
    for t in frame_times:
        while pending and pending[0][0] <= t:
            sent, data = pending.pop(0)
            fw.advance_to(sent)
            fw.receive(data)
        fw.advance_to(t)
        frames.append(codec.decode_frame(fw.next_frame()))
    return frames, fw


def runs(taps):
    """The taps in order of appearance, repeats collapsed."""
    return [tap for i, tap in enumerate(taps) if i == 0 or taps[i - 1] != tap]


def test_same_script_same_taps_and_frames():
    build_firmware()
    run = run_firmware(4, DURATION, sends=SCRIPT)
    firmware = [(t, codec.decode_frame(f)) for t, f in run.frames()]
    emulator, fw = emulated([t for t, _ in firmware])
    assert [f.counter for _, f in firmware] == [f.counter for f in emulator]
    assert runs([f.tap for _, f in firmware]) == runs([f.tap for f in emulator]) \
        == [0, 100, 218, 30, 0, 200, 0]
    # frame by frame the same tap, but where a command lands while a frame is built
    # (the firmware fills N mid-frame, the emulator at its start): at most one per change
    differ = sum(a.tap != b.tap for (_, a), b in zip(firmware, emulator))
    assert differ <= len(runs([f.tap for f in emulator]))
    assert fw.counters.taps_clamped == 1 and fw.counters.silence_vents == 1
    assert fw.counters.bad_commands == 3
