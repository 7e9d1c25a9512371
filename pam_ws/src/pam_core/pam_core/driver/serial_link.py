"""
The serial port under the driver: exclusive open, non-blocking reads, loss detection.

No rclpy here. ``SerialLink`` turns every way a port can fail (a USB adapter
unplugged, a pty whose far end closed, a path that vanished) into one
exception, ``LinkLost``, so the driver has a single reconnect path.
"""
from __future__ import annotations

import os
import select

import serial

READ_CHUNK = 4096  # bytes per read: everything the kernel holds, in one call


class LinkLost(OSError):
    """The port failed or disappeared; close it and reopen later."""


INITIAL_BACKOFF = 0.05  # s, the first reopen delay


class ReconnectBackoff:
    """Delays between reopen attempts: ``initial``, doubling up to ``maximum``, s."""

    def __init__(self, initial: float = INITIAL_BACKOFF, maximum: float = 1.0):
        if not (0.0 < initial <= maximum):
            raise ValueError(f"backoff needs 0 < initial <= maximum, got {initial!r}, {maximum!r}")
        self.initial = initial
        self.maximum = maximum
        self._next = initial

    def next_delay(self) -> float:
        delay = self._next
        self._next = min(self._next * 2.0, self.maximum)
        return delay

    def reset(self) -> None:
        self._next = self.initial


class SerialLink:
    """
    One serial port, opened exclusively with pyserial.

    Parameters
    ----------
    port : str
        Device path (a symlink is followed on every open, so a re-plugged
        adapter or a re-created pty under the same path is found again).
    baud : int
        Line rate; 8N1.
    write_timeout : float
        Seconds a write may block before it counts as failed.

    """

    def __init__(self, port: str, baud: int, write_timeout: float = 0.1):
        self.port = port
        self.baud = baud
        self.write_timeout = write_timeout
        self._serial: serial.Serial | None = None

    @property
    def is_open(self) -> bool:
        return self._serial is not None

    def open(self) -> None:
        """Open the port; raise LinkLost with the reason if it cannot be opened."""
        self.close()
        try:
            self._serial = serial.Serial(self.port, self.baud, bytesize=serial.EIGHTBITS,
                                         parity=serial.PARITY_NONE, stopbits=serial.STOPBITS_ONE,
                                         timeout=0, write_timeout=self.write_timeout,
                                         exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            self._serial = None
            raise LinkLost(f"cannot open {self.port}: {exc}") from None

    def close(self) -> None:
        port, self._serial = self._serial, None
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass  # already gone: nothing left to release

    def read_available(self, timeout: float) -> bytes:
        """
        Wait up to ``timeout`` s for input and return all of it (b"" if none came).

        Raises
        ------
        LinkLost
            If the port is closed, errors, or hangs up (readable but empty).

        """
        port = self._serial
        if port is None:
            raise LinkLost(f"{self.port} is not open")
        try:
            fd = port.fileno()
            ready, _, _ = select.select([fd], [], [], timeout)
            if not ready:
                return b""
            data = os.read(fd, READ_CHUNK)
        except BlockingIOError:
            return b""
        except (OSError, ValueError, serial.SerialException) as exc:
            raise LinkLost(f"read from {self.port} failed: {exc}") from None
        if not data:
            raise LinkLost(f"{self.port} hung up (readable but no data)")
        return data

    def write(self, data: bytes) -> None:
        """Write all of ``data``; raise LinkLost if the port is gone or the write times out."""
        port = self._serial
        if port is None:
            raise LinkLost(f"{self.port} is not open")
        try:
            written = port.write(data)  # no flush (tcdrain): it would wait for the far end
        except serial.SerialTimeoutException as exc:
            raise LinkLost(f"write to {self.port} timed out: {exc}") from None
        except (OSError, serial.SerialException) as exc:
            raise LinkLost(f"write to {self.port} failed: {exc}") from None
        if written != len(data):
            raise LinkLost(f"short write to {self.port}: {written} of {len(data)} bytes")
