"""
The firmware in gpsim behind a pseudo-terminal: a board the driver can open.

``GpsimBoard(link)`` runs gpsim interactively (commands on its stdin) in chunks of
``chunk`` simulated seconds, paced to the wall clock (never ahead of it). Before each
chunk the bytes the host wrote to the pty are queued into gpsim's ``usart`` module (the
PIC's RX pin); after it, the bytes the PIC wrote to TXREG (gpsim's log, see
``gpsim_firmware``) go out on the pty, and the digipot words on RC3/RC4/RC5 are decoded.
So the host sees the PIC's bytes up to one chunk late. ``pause()`` stops the simulated
board (no frames, nothing received), ``resume()`` goes on.
"""
from __future__ import annotations

import os
import re
import select
import shutil
import subprocess
import tempfile
import threading
import time
import tty
from pathlib import Path

from gpsim_firmware import CLOCKS, CS, FIRMWARE, SCK, SDO

_CYCLE = re.compile(r"^0x([0-9A-F]+) p16f877a ")
_WRITE = re.compile(r"Wrote: 0x([0-9A-F]+) to (txreg|portc)\(")


class GpsimBoard:
    """The simulated board on a pty at ``link`` (a symlink to the slave)."""

    def __init__(self, link, clock_mhz: int = 4, volts: float = 2.5, chunk: float = 0.01,
                 realtime: bool = True):
        self.link = Path(link)
        self.clock_mhz = clock_mhz
        self.cycles_per_s = clock_mhz * 1e6 / 4
        self.chunk = chunk
        self.realtime = realtime      # False: as fast as gpsim goes (to measure it)
        self.spi_words: list[tuple[float, int]] = []     # (simulated s, word)
        self.received = bytearray()                      # what the host sent
        self.host_writes: list[tuple[float, bytes]] = []  # (simulated s, bytes) as taken
        self.sent = 0                                    # bytes the PIC sent
        self.sim_time = 0.0
        self.wall_start = 0.0
        self.error: BaseException | None = None
        self._paused = threading.Event()
        self._stop = threading.Event()
        self._work = Path(tempfile.mkdtemp(prefix="pam_gpsim_pty_"))
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        tmp = self.link.with_name(self.link.name + ".new")
        tmp.unlink(missing_ok=True)
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.link)
        baud = CLOCKS[clock_mhz]
        self._gpsim = subprocess.Popen(
            ["gpsim", "-i", "-S", "disable"], cwd=self._work, stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
        self._marks: list[str] = []
        self._marks_ready = threading.Condition()
        threading.Thread(target=self._read_stdout, daemon=True).start()
        self._command(
            f"load s {FIRMWARE / 'build' / f'pam_v2_{clock_mhz}mhz.cod'}",
            f"p16f877a.frequency = {clock_mhz * 1000000}", "p16f877a.BreakOnReset = false",
            "module library libgpsim_modules", "module load usart U1", "node nrx",
            "attach nrx portc7 U1.TXPIN", f"U1.txbaud = {baud}", f"U1.rxbaud = {baud}",
            "module load pullup hall", f"hall.voltage = {volts}", "hall.resistance = 100",
            "node nhall", "attach nhall porta1 hall.pin",
            "log on log.txt", "log w txreg", "log w portc")
        self._log = None
        self._cycle = 0
        self._latch = CS
        self._bits: list[int] | None = None
        self._thread = threading.Thread(target=self._run, name="gpsim_board", daemon=True)
        self._thread.start()

    # --- gpsim ---------------------------------------------------------------------
    def _command(self, *lines: str) -> None:
        self._gpsim.stdin.write("\n".join(lines) + "\n")
        self._gpsim.stdin.flush()

    def _read_stdout(self) -> None:
        for line in self._gpsim.stdout:
            if "chunk-done" in line:
                with self._marks_ready:
                    self._marks.append(line)
                    self._marks_ready.notify()

    def _run_chunk(self, until_cycle: int) -> None:
        self._command(f"break c {until_cycle}", "run", "echo chunk-done")
        with self._marks_ready:
            if not self._marks_ready.wait_for(lambda: self._marks, timeout=30.0):
                raise RuntimeError("gpsim did not finish a chunk in 30 s")
            self._marks.clear()

    # --- the loop ------------------------------------------------------------------
    def _run(self) -> None:
        try:
            self.wall_start = time.monotonic()
            step = 0
            while not self._stop.is_set():
                if self._paused.is_set():
                    time.sleep(0.01)
                    self.wall_start += 0.01      # the board's time stands still
                    continue
                self._take_host_bytes()
                step += 1
                self._run_chunk(int(step * self.chunk * self.cycles_per_s))
                self.sim_time = step * self.chunk
                self._deliver()
                ahead = self.wall_start + self.sim_time - time.monotonic()
                if ahead > 0 and self.realtime:
                    time.sleep(ahead)
        except BaseException as exc:   # the test reads it
            self.error = exc

    def _take_host_bytes(self) -> None:
        try:
            ready, _, _ = select.select([self._master], [], [], 0)
            data = os.read(self._master, 4096) if ready else b""
        except OSError:
            data = b""
        if data:
            self.received += data
            self.host_writes.append((self.sim_time, data))
            self._command(*[f"U1.tx = {b}" for b in data])

    def _deliver(self) -> None:
        if self._log is None:
            path = self._work / "log.txt"
            if not path.exists():
                return
            self._log = open(path)
        out = bytearray()
        for line in self._log.readlines():
            match = _CYCLE.match(line)
            if match:
                self._cycle = int(match.group(1), 16)
                continue
            match = _WRITE.search(line)
            if match is None:
                continue
            value = int(match.group(1), 16)
            if match.group(2) == "txreg":
                out.append(value)
            else:
                self._portc(value)
        if out:
            self.sent += len(out)
            try:
                os.write(self._master, bytes(out))
            except OSError:
                pass   # nobody reads: a real line loses it too

    def _portc(self, latch: int) -> None:
        previous, self._latch = self._latch, latch
        if previous & CS and not latch & CS:
            self._bits = []
        if self._bits is not None and latch & SCK and not previous & SCK:
            self._bits.append(1 if latch & SDO else 0)
        if self._bits is not None and latch & CS and not previous & CS:
            if len(self._bits) == 16:
                word = int("".join(map(str, self._bits)), 2)
                self.spi_words.append((self._cycle / self.cycles_per_s, word))
            self._bits = None

    # --- what a test does ------------------------------------------------------------
    def pause(self) -> None:
        self._paused.set()

    def resume(self) -> None:
        self._paused.clear()

    def speed(self) -> float:
        """Simulated seconds per wall second so far (1.0: real time)."""
        return self.sim_time / max(1e-9, time.monotonic() - self.wall_start)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=35.0)
        try:
            self._command("quit")
            self._gpsim.wait(5)
        except (OSError, subprocess.TimeoutExpired, ValueError):
            self._gpsim.kill()
            self._gpsim.wait(5)
        if self._log is not None:
            self._log.close()
        self.link.unlink(missing_ok=True)
        for fd in (self._master, self._slave):
            os.close(fd)
        shutil.rmtree(self._work, ignore_errors=True)
