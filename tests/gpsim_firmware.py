"""
Run the PIC firmware in gpsim from a script of timed host bytes, and read what it did.

gpsim (0.31.0, Debian's) runs the flashed builds (``firmware/build/*.cod``, the symbol
files beside the hex files) in batch mode. Host bytes reach the PIC's RX pin through the ``usart`` module of
``libgpsim_modules`` at the host's baud; a ``pullup`` module puts the Hall voltage on RA1.
What the PIC sent is read from gpsim's log of TXREG writes, the digipot's SPI from its log
of PORTC writes (RC3 clock, RC4 chip select, RC5 data), each with its cycle.
"""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FIRMWARE = REPO / "firmware"
CLOCKS = {4: 9600, 20: 115200}      # MHz -> the host's baud
FIRMWARE_BAUD = {4: 4e6 / (16 * 26), 20: 20e6 / (16 * 11)}   # what SPBRG makes of it
SCK, CS, SDO = 1 << 3, 1 << 4, 1 << 5
_CYCLE = re.compile(r"^0x([0-9A-F]+) p16f877a ")
_WRITE = re.compile(r"Wrote: 0x([0-9A-F]+) to (txreg|portc)\(")
_VALUE = re.compile(r"(\w+) = (0x[0-9a-fA-F]+)$", re.M)


def build_firmware() -> None:
    """Assemble the hex and .cod files (make -C firmware); gputils/gpsim come from make setup."""
    missing = [tool for tool in ("gpasm", "gpsim") if shutil.which(tool) is None]
    if missing:
        raise RuntimeError(f"{' and '.join(missing)} not found: run make setup (installs "
                           "gputils and gpsim)")
    subprocess.run(["make", "-s", "-C", str(FIRMWARE), "all"], check=True,
                   stdout=subprocess.DEVNULL)


@dataclass
class Run:
    """What one gpsim run showed."""

    clock_mhz: int
    tx: list[tuple[int, int]]            # (cycle, byte) of each TXREG write
    portc: list[tuple[int, int]]         # (cycle, PORTC latch) of each write
    values: dict[str, int] = field(default_factory=dict)   # registers read at the end

    @property
    def cycle_time(self) -> float:
        return 4.0 / (self.clock_mhz * 1e6)

    def stream(self) -> bytes:
        return bytes(b for _, b in self.tx)

    def frames(self) -> list[tuple[float, bytes]]:
        """(time of the 'A' write in s, 17-byte frame) of every complete frame."""
        out, data = [], self.stream()
        for i in range(len(data) - 16):
            if data[i:i + 1] == b"A" and data[i + 14:i + 17] == b"789":
                out.append((self.tx[i][0] * self.cycle_time, data[i:i + 17]))
        return out

    def spi_words(self) -> list[tuple[float, int]]:
        """(time of chip select rising in s, 16-bit word) from the PORTC writes."""
        words, bits, previous, selected = [], [], CS, False
        for cycle, latch in self.portc:
            if previous & CS and not latch & CS:
                selected, bits = True, []
            if selected and latch & SCK and not previous & SCK:
                bits.append(1 if latch & SDO else 0)
            if selected and latch & CS and not previous & CS:
                selected = False
                if len(bits) == 16:
                    words.append((cycle * self.cycle_time, int("".join(map(str, bits)), 2)))
            previous = latch
        return words


def run_firmware(clock_mhz: int, duration: float, sends=(), volts: float = 2.5,
                 actions=(), baud: int | None = None, timeout: float = 120.0) -> Run:
    """
    Simulate ``duration`` s of the firmware.

    Parameters
    ----------
    clock_mhz : {4, 20}
    duration : float
        Simulated seconds.
    sends : iterable of (float, bytes)
        Host bytes sent from the given time (s) on, back to back at the host's baud.
    volts : float
        Hall sensor output on RA1, V.
    actions : iterable of (float, str)
        gpsim commands run at the given time (s), e.g. ``"intcon = 0"``.
    baud : int, optional
        The host's baud (default: the clock's line rate); another one gives framing errors.

    """
    cycles_per_s = clock_mhz * 1e6 / 4
    events = sorted([(t, "send", data) for t, data in sends]
                    + [(t, "do", command) for t, command in actions], key=lambda e: e[0])
    work = Path(tempfile.mkdtemp(prefix="pam_gpsim_"))
    try:
        host_baud = baud or CLOCKS[clock_mhz]
        lines = [f"load s {FIRMWARE / 'build' / f'pam_v2_{clock_mhz}mhz.cod'}",
                 f"p16f877a.frequency = {clock_mhz * 1000000}",
                 "p16f877a.BreakOnReset = false",   # a watchdog reset runs on, as a board
                 "module library libgpsim_modules",
                 "module load usart U1", "node nrx", "attach nrx portc7 U1.TXPIN",
                 f"U1.txbaud = {host_baud}", f"U1.rxbaud = {host_baud}",
                 "module load pullup hall", f"hall.voltage = {volts}", "hall.resistance = 100",
                 "node nhall", "attach nhall porta1 hall.pin",
                 "log on log.txt", "log w txreg", "log w portc"]
        for t, kind, what in events:
            lines += [f"break c {max(1, int(t * cycles_per_s))}", "run"]
            if kind == "send":
                lines += [f"U1.tx = {b}" for b in what]
            else:
                lines.append(what)
        lines += [f"break c {int(duration * cycles_per_s)}", "run", "log off",
                  "tap", "adres", "adresl", "quit"]
        (work / "run.stc").write_text("\n".join(lines) + "\n")
        result = subprocess.run(["gpsim", "-i", "-S", "disable", "-c", "run.stc"], cwd=work,
                                stdin=subprocess.DEVNULL, capture_output=True, text=True,
                                timeout=timeout, env={**os.environ, "DISPLAY": ""})
        log = (work / "log.txt").read_text()
    finally:
        shutil.rmtree(work, ignore_errors=True)
    tx, portc = [], []
    cycle = 0
    for line in log.splitlines():
        match = _CYCLE.match(line)
        if match:
            cycle = int(match.group(1), 16)
            continue
        match = _WRITE.search(line)
        if match:
            (tx if match.group(2) == "txreg" else portc).append((cycle, int(match.group(1), 16)))
    values = {name: int(v, 16) for name, v in _VALUE.findall(result.stdout)}
    return Run(clock_mhz, tx, portc, values)
