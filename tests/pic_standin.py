"""A PIC stand-in on a pty for tests/integration/test_driver_gate.py, independent of pam_driver.

Only the standard library: the frames are formatted here from thesis Appendix E and the
protocol v2 layout (``A dddd N tap M counter H789``), the millivolts as the firmware computes
them (``ADC * 5000 >> 10``) through the rig's default Hall calibration. Like the firmware it
sends a frame every ``170 / baud + loop_delay`` s from the start, whether anyone reads or not
(the driver finds a backlog when it opens the port), at absolute deadlines: a frame that is
late (this process was descheduled) goes out at once, carrying the value of its own time.

    python pic_standin.py LINK BAUD LOOP_DELAY FRAMES SPEED JUMP_TIME JUMP OUT

Until the file ``OUT.go`` exists it sends a constant preamble (2 mm); then FRAMES frames of
a contraction moving at SPEED m/s (a triangle between 5 and 30 mm) that jumps by JUMP m at
JUMP_TIME s and stays; then the last value again, until ``OUT.stop`` exists. It prints
``ready``, ``done`` (the motion sent, OUT written) and ``stopped`` (OUT rewritten with every
command received), and exits when stopped.
"""
from __future__ import annotations

import json
import math
import os
import select
import sys
import time
import tty

CALIBRATION = (-0.0625, 0.025)   # m, m/V: the rig's default Hall calibration
PREAMBLE = 0.002                 # m
LOW, HIGH = 0.005, 0.030         # m, the triangle's ends


def millivolts(contraction: float) -> int:
    volts = (contraction - CALIBRATION[0]) / CALIBRATION[1]
    adc = min(max(math.floor(volts * 1024 / 5.0), 0), 1023)
    return adc * 5000 >> 10


def motion(t: float, speed: float, jump_time: float, jump: float) -> float:
    span = HIGH - LOW
    phase = (t * speed) % (2.0 * span)
    x = LOW + (phase if phase <= span else 2.0 * span - phase)
    return x + (jump if t >= jump_time else 0.0)


def main(argv: list[str]) -> int:
    link, baud, loop_delay, frames, speed, jump_time, jump, out = argv
    baud, loop_delay, speed, jump_time, jump = (float(a) for a in (baud, loop_delay, speed,
                                                                   jump_time, jump))
    frames = int(frames)
    period = 170.0 / baud + loop_delay
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    tmp = link + ".new"
    if os.path.lexists(tmp):
        os.unlink(tmp)
    os.symlink(os.ttyname(slave), tmp)
    os.replace(tmp, link)
    print("ready", flush=True)

    commands: list[str] = []
    pending = b""
    tap = 0
    sent: list[list] = []          # [counter, millivolts] of the motion frames
    counter = 0
    start = time.monotonic()
    motion_from = None             # frame number where the motion starts
    last_value = PREAMBLE
    done = False
    while not os.path.exists(out + ".stop"):
        due = start + counter * period
        now = time.monotonic()
        if now >= due:
            if motion_from is None and os.path.exists(out + ".go"):
                motion_from = counter
            value = PREAMBLE
            if motion_from is not None:
                k = counter - motion_from
                value = motion(k * period, speed, jump_time, jump) if k < frames else last_value
                last_value = value
            mv = millivolts(value)
            try:
                os.write(master, b"A%04dN%03dM%03dH789" % (mv, tap, counter % 1000))
            except BlockingIOError:
                pass               # the pty's buffer is full (nobody reads): this frame is lost
            if motion_from is not None and counter - motion_from < frames:
                sent.append([counter, mv])
            counter += 1
            if motion_from is not None and counter - motion_from == frames and not done:
                done = True
                with open(out, "w") as f:
                    json.dump({"sent": sent, "commands": commands, "period": period}, f)
                print("done", flush=True)
            continue
        ready, _, _ = select.select([master], [], [], min(due - now, 0.01))
        if ready:
            try:
                pending += os.read(master, 4096)
            except OSError:
                pass
            *lines, pending = pending.split(b"\n")
            for line in lines:
                commands.append(line.decode(errors="replace"))
                if line == b"V":
                    tap = 0
                elif line.startswith(b"T") and line[1:].isdigit():
                    tap = int(line[1:])
    with open(out, "w") as f:
        json.dump({"sent": sent, "commands": commands, "period": period}, f)
    print("stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
