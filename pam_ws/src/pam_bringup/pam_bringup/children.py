"""
Child processes of `pam demo` and `pam rig`: each in its own process group, stopped in order.

A child's output goes to a file (its log, or an anonymous one) that
:meth:`Child.wait_for_output` reads and a callback can follow line by line (``pam
rig`` prints it prefixed with the child's name). Each child is started with SIGINT as its
parent-death signal: if the supervisor dies, ``pam run`` gets SIGINT and stops
the node cleanly (the driver still ramps the valve to its safe state).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

STOP_GRACE = 10.0  # s a child gets to exit after SIGINT before SIGKILL
_PR_SET_PDEATHSIG = 1  # linux/prctl.h
try:  # loaded here: between fork and exec only a call is safe, not loading a library
    import ctypes

    _PRCTL = ctypes.CDLL(None, use_errno=True).prctl
except (OSError, AttributeError):  # not Linux: no parent-death signal
    _PRCTL = None


@dataclass
class ChildSpec:
    """A child process to run: a label (log file name, output prefix) and its argv."""

    name: str
    argv: list[str]
    ready_text: str = ""  # wait for this line in its output before starting the next child


def pam_command(*args: str) -> list[str]:
    """Return the argv running ``pam ARGS`` with the interpreter that runs this one."""
    return [sys.executable, "-m", "pam_bringup.cli", *args]


def _interrupt_on_parent_death() -> None:
    """Start a new session; SIGINT when the parent dies (runs between fork and exec)."""
    os.setsid()
    if _PRCTL is not None:
        _PRCTL(_PR_SET_PDEATHSIG, signal.SIGINT, 0, 0, 0)


class Child:
    """
    One started child: its own process group, its output in a file.

    The output goes to a file, never a pipe: if the supervisor dies, a child writing to
    a pipe would fail (EPIPE) in the middle of its shutdown, and the driver's ramp to the
    safe state with it.

    Parameters
    ----------
    spec : ChildSpec
        What to run.
    log_path : Path, optional
        File that receives the child's output (stdout and stderr); without it, an
        anonymous temporary file.
    on_line : callable, optional
        Called with each output line (without its newline) as it comes.

    """

    def __init__(self, spec: ChildSpec, log_path: Path | None = None,
                 on_line: Callable[[str], None] | None = None):
        self.spec = spec
        self.log_path = log_path
        self._out = open(log_path, "w+b") if log_path is not None else tempfile.TemporaryFile()
        self._on_line = on_line
        self.popen = subprocess.Popen(
            spec.argv, stdout=self._out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            preexec_fn=_interrupt_on_parent_death)
        self._reader = None
        if on_line is not None:
            self._reader = threading.Thread(target=self._follow, name=f"{spec.name}-output",
                                            daemon=True)
            self._reader.start()

    def _follow(self) -> None:
        """Pass each new line of the output file to ``on_line`` until the child has exited."""
        offset, partial = 0, b""
        while True:
            exited = not self.alive()
            data = os.pread(self._out.fileno(), 1 << 16, offset)
            offset += len(data)
            *lines, partial = (partial + data).split(b"\n")
            for line in lines:
                self._on_line(line.decode(errors="replace"))
            if not data:
                if exited:
                    if partial:
                        self._on_line(partial.decode(errors="replace"))
                    return
                time.sleep(0.05)

    def alive(self) -> bool:
        """Whether the child is still running."""
        return self.popen.poll() is None

    def output(self) -> str:
        """Return everything the child has printed so far."""
        fd = self._out.fileno()
        return os.pread(fd, os.fstat(fd).st_size, 0).decode(errors="replace")

    def tail(self, lines: int = 15) -> str:
        """Return the last ``lines`` lines of its output."""
        return "\n".join(self.output().splitlines()[-lines:])

    def last_error(self) -> str:
        """Return its last line that reads as an error (else its last line)."""
        lines = [line for line in self.output().splitlines() if line.strip()]
        for line in reversed(lines):
            if any(word in line.lower() for word in ("error", "failed", "cannot", "refus")):
                return line.strip()
        return lines[-1].strip() if lines else "(no output)"

    def wait_for_output(self, text: str, timeout: float) -> bool:
        """Wait until ``text`` is in its output; False after ``timeout`` s or if it exits."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.output():
                return True
            if not self.alive():
                self._drain()
                return text in self.output()
            time.sleep(0.05)
        return text in self.output()

    def _drain(self) -> None:
        if self._reader is not None:
            self._reader.join(timeout=2.0)

    def signal(self, signum) -> None:
        """Send ``signum`` to the child's process group."""
        try:
            os.killpg(self.popen.pid, signum)
        except ProcessLookupError:
            pass

    def stop(self, grace: float = STOP_GRACE) -> int:
        """SIGINT the group, wait ``grace`` s, then SIGKILL it; return the exit code."""
        if self.alive():
            self.signal(signal.SIGINT)
            try:
                self.popen.wait(grace)
            except subprocess.TimeoutExpired:
                self.signal(signal.SIGKILL)
                self.popen.wait(5)
        self.signal(signal.SIGKILL)  # anything the child left behind in its group
        self._drain()
        return self.popen.returncode
