"""
A scripted PIC on a pseudo-terminal, for the driver's tests and benchmarks.

Not the rig emulator (that is pam_sim's ``virtual_pic``, backed by the plant
model): this one sends whatever millivolts it is told, at a fixed pace, and
records every command it receives, so a test can check the driver's wire
behaviour exactly and inject faults: silence, garbage, and a re-plug (the
symlink path removed and the pty closed, then a new pty under the same path).
"""
from __future__ import annotations

import errno
import argparse
import json
import os
import select
import sys
import threading
import time
import tty
from dataclasses import dataclass
from pathlib import Path

from pam_core.driver import codec
from pam_model.sensor import millivolts_for_adc


@dataclass(frozen=True)
class ReceivedCommand:
    time: float           # time.monotonic() when it was decoded
    command: codec.Command
    wall_ns: int          # time.time_ns() at the same moment


class PtyPic:
    """
    A pty whose slave is reachable at ``link``; a thread plays the PIC on the master.

    Parameters
    ----------
    link : path
        Symlink created to the pty slave (the driver's ``port``).
    rate : float
        Frames per second (a pty ignores the baud rate: this thread paces itself).
    protocol : {'v2', 'v1'}
        Frame layout to send.
    millivolts : int
        Initial sensor output sent in each frame.
    millivolts_for_frame : callable, optional
        ``f(frame_number) -> millivolts``, overriding ``millivolts`` (to tag frames in
        benchmarks).

    """

    def __init__(self, link, rate: float = 50.0, protocol: str = "v2", millivolts: int = 3000,
                 millivolts_for_frame=None):
        self.link = Path(link)
        self.period = 1.0 / rate
        self.protocol = codec.check_protocol(protocol)
        self.millivolts = millivolts
        self.tap = 0
        self.counter = 0
        self.sending = True
        self.commands: list[ReceivedCommand] = []
        self.raw_received = bytearray()
        self.frames_sent = 0
        self.millivolts_for_frame = millivolts_for_frame
        self.frame_times_ns: list[int] = []  # time.time_ns() of each frame write, if record_times
        self.record_times = False
        self.frame_limit: int | None = None  # stop sending once frames_sent reaches it
        self.catch_up = False  # after a stall, send the missed frames back to back (a full line)
        self._command_parser = codec.CommandParser()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._master = self._slave = None
        self._open_pty()
        self._thread = threading.Thread(target=self._run, name="pty_pic", daemon=True)
        self._thread.start()

    # --- the pty and its path ---------------------------------------------------
    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo or line discipline before the driver configures it
        os.set_blocking(master, False)
        with self._lock:
            self._master, self._slave = master, slave
        tmp = self.link.with_name(self.link.name + ".new")
        if tmp.is_symlink():
            tmp.unlink()
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.link)

    def unplug(self) -> None:
        """Remove the path and close the pty: the driver's reads fail, reopening finds nothing."""
        self.link.unlink(missing_ok=True)
        with self._lock:
            master, slave, self._master, self._slave = self._master, self._slave, None, None
        for fd in (master, slave):
            if fd is not None:
                os.close(fd)

    def replug(self) -> None:
        """Open a new pty under the same path (as a re-plugged USB adapter)."""
        self._open_pty()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.unplug()

    # --- what the PIC does -------------------------------------------------------
    def send_raw(self, data: bytes) -> None:
        """Put arbitrary bytes on the line (garbage, truncated frames)."""
        with self._lock:
            if self._master is not None:
                self._write(data)

    def _write(self, data: bytes) -> None:
        try:
            os.write(self._master, data)
        except OSError as exc:
            # full buffer / nobody on the slave: a dropped frame
            if exc.errno not in (errno.EAGAIN, errno.EIO):
                raise

    def _run(self) -> None:
        next_frame = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_frame:
                next_frame += self.period
                if next_frame < now and not self.catch_up:  # fell behind: do not burst
                    next_frame = now + self.period
                self._send_frame()
            with self._lock:
                master = self._master
            if master is None:
                time.sleep(0.005)
                continue
            try:
                ready, _, _ = select.select([master], [], [],
                                            max(0.0, next_frame - time.monotonic()))
            except (OSError, ValueError):
                continue  # unplugged while waiting
            if ready:
                self._read_commands(master)

    def _send_frame(self) -> None:
        with self._lock:
            if not self.sending or self._master is None:
                return
            if self.frame_limit is not None and self.frames_sent >= self.frame_limit:
                self.sending = False
                return
            millivolts = (self.millivolts if self.millivolts_for_frame is None
                          else self.millivolts_for_frame(self.frames_sent))
            frame = codec.encode_frame(millivolts, self.tap, self.counter, self.protocol)
            # taken before the write: latencies measured from it are not flattered
            if self.record_times:
                self.frame_times_ns.append(time.time_ns())
            self._write(frame)
            self.counter += 1
            self.frames_sent += 1

    def _read_commands(self, master: int) -> None:
        try:
            data = os.read(master, 4096)
        except OSError:
            return  # EIO while no slave is open, or closed by unplug()
        now, wall = time.monotonic(), time.time_ns()
        self.raw_received += data
        for command in self._command_parser.feed(data):
            self.tap = command.tap
            self.commands.append(ReceivedCommand(now, command, wall))

    # --- what a test asks ------------------------------------------------------------
    def wait_for_command(self, predicate, timeout: float,
                         after: int = 0) -> ReceivedCommand | None:
        """
        Wait for a command (index >= ``after``) for which ``predicate(command)`` holds.

        Return the first such received command, or None after ``timeout`` seconds.
        """
        deadline = time.monotonic() + timeout
        while True:
            for received in self.commands[after:]:
                if predicate(received.command):
                    return received
            if time.monotonic() > deadline:
                return None
            time.sleep(0.01)


def tag_adc(frame: int, top: int) -> int:
    """
    Return the ADC count frame number ``frame`` carries in a tagged stream.

    The counts form a triangle 0..top..0.

    A triangle, not a sawtooth: consecutive frames differ by one count, so the
    stream is a motion the driver's plausibility gate accepts (a wrap from top to
    0 would be a jump no muscle makes, and rightly dropped).
    """
    phase = frame % (2 * top)
    return phase if phase <= top else 2 * top - phase


def frames_with_tag(adc: int, top: int) -> tuple[int, ...]:
    """Phases (frame mod 2*top) at which ``tag_adc`` gives ``adc``."""
    return (adc,) if adc in (0, top) else (adc, 2 * top - adc)


def main(argv=None) -> int:
    """
    Run a PtyPic as its own process (benchmarks: no GIL shared with the measuring side).

    Prints ``ready <path>``; then reads commands on stdin: ``start N`` records the
    write time of the next N frames and stops after them, ``sending 0|1`` pauses or
    resumes, ``dump FILE`` writes JSON (frames sent, frame write times, commands
    received with their wall-clock times) and ``quit`` ends.
    """
    parser = argparse.ArgumentParser(description=main.__doc__.strip().splitlines()[0])
    parser.add_argument("link")
    parser.add_argument("--rate", type=float, required=True, help="frames/s")
    parser.add_argument("--protocol", default="v2")
    parser.add_argument("--tag-top", type=int, default=1023,
                        help="frame n carries the millivolts of ADC count tag_adc(n, top): "
                             "a triangle 0..top..0")
    args = parser.parse_args(argv)
    pic = PtyPic(args.link, rate=args.rate, protocol=args.protocol,
                 millivolts_for_frame=lambda n: millivolts_for_adc(tag_adc(n, args.tag_top)))
    pic.catch_up = True
    print(f"ready {pic.link}", flush=True)
    first = 0
    try:
        for line in sys.stdin:
            verb, *rest = line.split()
            if verb == "start":
                with pic._lock:  # consistent with the sending thread's view
                    first = pic.frames_sent
                    pic.frame_times_ns.clear()
                    pic.frame_limit = first + int(rest[0])
                    pic.record_times = True
                    pic.sending = True
            elif verb == "sending":
                pic.frame_limit = None
                pic.sending = rest[0] == "1"
            elif verb == "dump":
                Path(rest[0]).write_text(json.dumps({
                    "first_frame": first, "frames_sent": pic.frames_sent,
                    "frame_times_ns": pic.frame_times_ns,
                    "commands": [[c.wall_ns, c.command.tap, c.command.vent]
                                 for c in pic.commands]}))
            elif verb == "quit":
                break
            print(f"ok {verb}", flush=True)
    finally:
        pic.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
