r"""
The PIC16F877A serial protocol, both directions, without rclpy.

One codec for both ends of the link: the driver parses frames and encodes
commands; the virtual PIC (pam_sim) encodes frames and decodes commands.

PIC to host, 17 ASCII bytes per frame, no line ending (thesis Appendix E)::

    A d d d d N n n n M m m m H 7 8 9

``dddd`` is the Hall sensor output in millivolts (``ADC * 5000 >> 10``,
0000..4995). Protocol ``v1`` (the seed firmware) sends the constant trailer
``N123M456H789``, whose digits carry no meaning. Protocol ``v2`` reuses the
fields: ``nnn`` is the digipot tap now applied (000..255) and ``mmm`` a frame
counter modulo 1000, so a gap means lost frames.

Host to PIC (``v2`` only): ``T###\n`` sets the digipot tap (000..255) and
``V\n`` vents (tap 000).

Both protocols check the full frame shape (``A``, digits, ``N``/``M`` and the
``H789`` end mark) and the millivolt range; ``v2`` also checks the tap range.
The parser resynchronises on every ``A``: ``A`` can only be the first byte of a
frame, so a truncated frame followed by a whole one costs the truncated one
only. The protocol has no checksum: a byte lost *inside* a frame that leaves a
well-formed 17-byte frame (a tail of one frame joined to the head of the next)
cannot be told from a real one, but in ``v2`` it shows as a counter gap.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

from pam_model.sensor import MAX_MILLIVOLTS

PROTOCOLS = ("v1", "v2")
FRAME_LENGTH = 17          # bytes per frame
BITS_PER_BYTE = 10         # 8N1: start + 8 data + stop
BITS_PER_FRAME = FRAME_LENGTH * BITS_PER_BYTE  # 170
FRAME_START = b"A"
V1_TRAILER = b"N123M456H789"
COUNTER_MODULUS = 1000
MAX_TAP = 255              # MCP41xxx: 256 taps
MAX_COMMAND_LENGTH = 5     # b"T255\n"

# Shape of a frame; bytes-pattern \d matches ASCII digits only.
_FRAME_RE = re.compile(rb"A(\d{4})N(\d{3})M(\d{3})H789")
_COMMAND_RE = re.compile(rb"T(\d{3})|V")


class ProtocolError(ValueError):
    """Bytes that are not a valid frame or command, or a value that cannot be encoded."""


def check_protocol(protocol: str) -> str:
    """Return ``protocol`` if it is ``'v1'`` or ``'v2'``, else raise ProtocolError."""
    if protocol not in PROTOCOLS:
        raise ProtocolError(f"unknown protocol {protocol!r}; use 'v1' or 'v2'")
    return protocol


def _checked_baud(baud: float) -> float:
    if not baud > 0:
        raise ValueError(f"baud must be positive, got {baud!r}")
    return float(baud)


def line_frame_rate(baud: float) -> float:
    """Highest frame rate the serial line carries, frames/s (``baud / 170`` for 8N1)."""
    return _checked_baud(baud) / BITS_PER_FRAME


TAP_COMMAND_LENGTH = 5      # bytes of ``T###\n``
# s: parse, two DDS hops and the tracker's answer; the measured figures are the driver and
# tracker latency rows in bench/results.md.
HOST_ALLOWANCE = 2.0e-3


def frame_time(baud: float) -> float:
    """Time one frame takes on the line, s (170 bits / baud: 17.7 ms at 9600)."""
    return BITS_PER_FRAME / _checked_baud(baud)


def command_time(baud: float) -> float:
    """Time one ``T###`` command takes on the line, s (50 bits / baud: 5.2 ms at 9600)."""
    return TAP_COMMAND_LENGTH * BITS_PER_BYTE / _checked_baud(baud)


def link_latency(baud: float) -> float:
    """
    Return the sample-to-effect latency of a control loop over the serial link, s.

    The PIC reads its ADC and then sends the frame (Appendix E), so the sample is
    a frame's transmission old when the host has it; the answer's ``T###`` takes
    its own transmission back; plus ``HOST_ALLOWANCE``. At 9600 baud: 17.7 + 5.2 +
    2 = 24.9 ms. The tracker's ``latency`` parameter for the rig.
    """
    return frame_time(baud) + command_time(baud) + HOST_ALLOWANCE


def link_figures(baud: float) -> tuple[float, float]:
    """
    Return what a tracker on this link designs for: (``sensor_rate`` Hz, ``latency`` s).

    The one source of both for the rig (``pam rig``, rig.launch.py): the frames the
    line carries (``line_frame_rate``) and the sample-to-effect time
    (``link_latency``); 56.47 Hz and 24.9 ms at 9600 baud.
    """
    return line_frame_rate(baud), link_latency(baud)


@dataclass(frozen=True)
class Frame:
    """
    One decoded PIC frame.

    Attributes
    ----------
    millivolts : int
        Hall sensor output, 0..4995 mV.
    tap : int or None
        Digipot tap the PIC applies now (v2), None in v1.
    counter : int or None
        Frame counter modulo 1000 (v2), None in v1.

    """

    millivolts: int
    tap: int | None = None
    counter: int | None = None


@dataclass(frozen=True)
class Command:
    """One host-to-PIC command: set a tap, or vent (``tap`` is then 0)."""

    tap: int
    vent: bool = False

    def encode(self) -> bytes:
        return encode_vent() if self.vent else encode_tap_command(self.tap)


VENT = Command(tap=0, vent=True)


def _check_int(name: str, value, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ProtocolError(f"{name} must be an int, got {type(value).__name__} {value!r}")
    if not low <= value <= high:
        raise ProtocolError(f"{name} {value} is outside {low}..{high}")
    return value


# --- PIC -> host ---------------------------------------------------------------

def encode_frame(millivolts: int, tap: int | None = None, counter: int | None = None,
                 protocol: str = "v2") -> bytes:
    """
    Return the 17 bytes the PIC sends for one sample.

    Parameters
    ----------
    millivolts : int
        Sensor output, 0..4995 (use ``pam_model.sensor.millivolts_for_adc``).
    tap : int, optional
        Tap now applied, 0..255; required for v2. Ignored in v1, whose seed
        firmware sends the constant trailer whatever its state.
    counter : int, optional
        Frame count, any int >= 0 (sent modulo 1000); required for v2, ignored in v1.
    protocol : {'v2', 'v1'}
        Frame layout to encode.

    Raises
    ------
    ProtocolError
        For a value outside its field's range, or a missing v2 field.

    """
    check_protocol(protocol)
    _check_int("millivolts", millivolts, 0, MAX_MILLIVOLTS)
    if protocol == "v1":
        return b"A%04d" % millivolts + V1_TRAILER
    if tap is None or counter is None:
        raise ProtocolError("a v2 frame carries the applied tap and the frame counter; pass both")
    _check_int("tap", tap, 0, MAX_TAP)
    if isinstance(counter, bool) or not isinstance(counter, int) or counter < 0:
        raise ProtocolError(f"counter must be an int >= 0, got {counter!r}")
    return b"A%04dN%03dM%03dH789" % (millivolts, tap, counter % COUNTER_MODULUS)


def decode_frame(data: bytes, protocol: str = "v2") -> Frame:
    """Decode exactly one 17-byte frame; raise ProtocolError saying what is wrong."""
    check_protocol(protocol)
    data = bytes(data)
    if len(data) != FRAME_LENGTH:
        raise ProtocolError(f"a frame is {FRAME_LENGTH} bytes, got {len(data)}: {data!r}")
    frame, reason = _decode_at(data, 0, protocol)
    if frame is None:
        raise ProtocolError(f"{reason}: {data!r}")
    return frame


def _decode_at(buffer: bytes, start: int, protocol: str):
    """(Frame, None) for a valid frame at ``buffer[start:start+17]``, else (None, reason)."""
    match = _FRAME_RE.match(buffer, start)
    if match is None:
        return None, "malformed frame (expected A dddd N ddd M ddd H789)"
    millivolts = int(match.group(1))
    if millivolts > MAX_MILLIVOLTS:
        return None, f"millivolts {millivolts} above {MAX_MILLIVOLTS}"
    if protocol == "v1":
        return Frame(millivolts), None
    tap = int(match.group(2))
    if tap > MAX_TAP:
        return None, f"tap {tap} above {MAX_TAP}"
    return Frame(millivolts, tap, int(match.group(3))), None


# What each of the 17 positions may hold: a literal byte, or None for a digit.
_FRAME_TEMPLATE = (b"A", None, None, None, None, b"N", None, None, None, b"M", None, None, None,
                   b"H", b"7", b"8", b"9")


def _is_frame_prefix(buffer: bytes, start: int) -> bool:
    """Whether the bytes from ``start`` to the end can still become a frame."""
    for expected, byte in zip(_FRAME_TEMPLATE, buffer[start:]):
        if expected is None:
            if not 48 <= byte <= 57:
                return False
        elif byte != expected[0]:
            return False
    return True


@dataclass
class LinkCounters:
    """Running link statistics of a FrameParser."""

    good: int = 0           # frames decoded
    bad: int = 0            # frame starts ('A') that did not decode
    lost: int = 0           # frames missing according to the v2 counter
    skipped_bytes: int = 0  # bytes outside any frame (noise, bad frames' bodies)
    last_reason: str = ""   # why the last bad frame was rejected


class FrameParser:
    """
    Streaming frame parser: feed it whatever the port returned, get whole frames.

    Resynchronises on ``A``; keeps at most one partial frame between calls.
    Counts good, bad and (v2) lost frames in ``counters``.

    Parameters
    ----------
    protocol : {'v2', 'v1'}
        Frame layout to expect.

    """

    def __init__(self, protocol: str = "v2"):
        self.protocol = check_protocol(protocol)
        self.counters = LinkCounters()
        self._pending = b""
        self._last_counter: int | None = None

    def reset(self) -> None:
        """
        Forget the partial frame and the counter sequence; keep the totals.

        For a reconnect: the next frame starts a new sequence.
        """
        self._pending = b""
        self._last_counter = None

    def feed(self, data: bytes) -> list[Frame]:
        """Parse newly received bytes; return the frames they complete, in order."""
        buffer = self._pending + bytes(data) if self._pending else bytes(data)
        frames: list[Frame] = []
        counters = self.counters
        pos = 0
        end = len(buffer)
        while True:
            start = buffer.find(FRAME_START, pos)
            if start < 0:
                counters.skipped_bytes += end - pos
                pos = end
                break
            counters.skipped_bytes += start - pos
            if end - start < FRAME_LENGTH:
                if _is_frame_prefix(buffer, start):
                    pos = start  # wait for the rest
                    break
                counters.bad += 1
                counters.last_reason = "truncated frame"
                counters.skipped_bytes += 1
                pos = start + 1
                continue
            frame, reason = _decode_at(buffer, start, self.protocol)
            if frame is None:
                counters.bad += 1
                counters.last_reason = reason
                counters.skipped_bytes += 1
                pos = start + 1  # the next 'A' may start a good frame
                continue
            counters.good += 1
            self._count_lost(frame.counter)
            frames.append(frame)
            pos = start + FRAME_LENGTH
        self._pending = buffer[pos:]
        return frames

    def _count_lost(self, counter: int | None) -> None:
        if counter is None:
            return
        if self._last_counter is not None:
            gap = (counter - self._last_counter) % COUNTER_MODULUS
            # gap 0 is a repeated count (firmware restart): nothing is known lost
            if gap > 1:
                self.counters.lost += gap - 1
        self._last_counter = counter


# --- host -> PIC ---------------------------------------------------------------

def encode_tap_command(tap: int) -> bytes:
    r"""Return ``T###\n`` for a digipot tap 0..255."""
    _check_int("tap", tap, 0, MAX_TAP)
    return b"T%03d\n" % tap


def encode_vent() -> bytes:
    r"""Return ``V\n``: vent now (tap 0)."""
    return b"V\n"


def parse_command(line: bytes) -> Command:
    r"""
    Decode one command, with or without its ``\n``: ``b'T109\n'`` -> Command(tap=109).

    Raises
    ------
    ProtocolError
        For anything but ``T`` + three digits (000..255) or ``V``.

    """
    body = bytes(line)
    if body.endswith(b"\n"):
        body = body[:-1]
    match = _COMMAND_RE.fullmatch(body)
    if match is None:
        raise ProtocolError(f"not a command (expected T### or V): {bytes(line)!r}")
    if match.group(1) is None:
        return VENT
    tap = int(match.group(1))
    if tap > MAX_TAP:
        raise ProtocolError(f"tap {tap} above {MAX_TAP}: {bytes(line)!r}")
    return Command(tap=tap)


class CommandParser:
    r"""
    Streaming command decoder for the PIC end: feed received bytes, get commands.

    Commands end at ``\n``; a line that is not a command is counted in ``bad``
    and dropped, and a line longer than any command is dropped without waiting
    for its end, so noise cannot grow the buffer.
    """

    def __init__(self):
        self.good = 0
        self.bad = 0
        self.last_reason = ""
        self._pending = b""
        self._discarding = False  # inside an over-long line: drop up to the next '\n'

    def feed(self, data: bytes) -> list[Command]:
        commands: list[Command] = []
        buffer = self._pending + bytes(data)
        lines = buffer.split(b"\n")
        self._pending = lines.pop()
        for line in lines:
            if self._discarding:
                self._discarding = False
                continue
            self._take(line, commands)
        # a command line is at most 'T255\r' before its '\n'
        if len(self._pending) > MAX_COMMAND_LENGTH and not self._discarding:
            self.bad += 1
            self.last_reason = f"line too long: {self._pending[:16]!r}"
            self._discarding = True
        if self._discarding:
            self._pending = b""
        return commands

    def _take(self, line: bytes, commands: list[Command]) -> None:
        line = line.rstrip(b"\r")  # a terminal may send CR LF
        try:
            commands.append(parse_command(line))
            self.good += 1
        except ProtocolError as exc:
            self.bad += 1
            self.last_reason = str(exc)
