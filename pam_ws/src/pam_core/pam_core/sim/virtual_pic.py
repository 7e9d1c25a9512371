"""
The rig's PIC16F877A emulated on a pseudo-terminal, backed by the plant model.

Run as a plain program (no ROS)::

    python -m pam_core.sim.virtual_pic --link /tmp/pam_virtual_pic --baud 9600 --protocol v2

or as the ``virtual_pic`` node (``pam_sim.virtual_pic_node``), which adds
ground-truth topics and services. Either way the driver opens the link path
(a symlink to the pty's slave) as if it were the rig's serial port.

What it does, per firmware loop (Appendix E): read the Hall sensor (the
plant's contraction through ``HallSensor``), send one 17-byte frame
(``pam_core.driver.codec.encode_frame``, the driver's own codec), wait
``loop_delay``. A pty has no baud rate, so frames are paced by absolute
deadlines at ``170 / baud + loop_delay`` s, the rate the real line allows.
Commands (v2: ``T###``, ``V``) cross the host-to-PIC line at the baud too
(``ReceiveLine``: a tap command's 5 bytes land 50 bits after the host wrote them,
as on the rig, where the link's latency counts that time) and set the digipot tap
as their newline lands; the tap's pressure
(``ValveChain``) is the regulator command of the plant, which is integrated in
real time at a fixed step between frames. Taps above the tap of
``max_pressure`` are clamped (and counted): the emulated firmware enforces the
safety limit as a last line of defence. As the firmware (``firmware/``), v2 vents
(tap 0) when no valid command came for ``HOST_SILENCE_VENT`` s, and keeps sending
frames: a host that is gone leaves the muscle vented.

Fault injection: ``corrupt_probability`` / ``drop_probability`` per frame
(``pam_core.sim.faults.FrameFaults``), stalls (no frames for a while) and unplug
(master closed, link removed, then a new pty linked at the same path). In the
plain program SIGUSR1 stalls for ``--stall-duration`` and SIGUSR2 unplugs for
``--unplug-duration``.
"""
from __future__ import annotations

import argparse
import collections
import errno
import math
import os
import select
import signal
import sys
import termios
import threading
import time
import tty
from dataclasses import dataclass

from pam_core.driver.codec import (BITS_PER_BYTE, BITS_PER_FRAME, FRAME_LENGTH, CommandParser,
                                   check_protocol, encode_frame)
from pam_model.sensor import HallSensor
from pam_model.valve import ValveChain

from pam_core.sim.faults import FrameFaults, TimedFaults, validate_duration, validate_probability
from pam_core.sim.realtime import Pacer, validate_rate
from pam_core.settings import build, load_params_file, specs
from pam_core.sim.settings import VirtualPicSettings

OK, WARN, ERROR = 0, 1, 2   # diagnostic_msgs/DiagnosticStatus levels
DEFAULTS = VirtualPicSettings()   # the one declaration of the defaults
DEFAULT_LOOP_DELAY = {"v1": 0.05, "v2": 0.0}   # s: Appendix E's Delay_ms(50) in the seed firmware
# While this host stalls the emulator, a real PIC keeps sending, and what the line
# delivers meanwhile waits in the receiving tty's buffer (Linux N_TTY_BUF_SIZE) until the
# reader runs. So a late emulator sends the frames it owes, each sampled at its own slot
# time, as many as that buffer holds; the ones beyond it would have been lost, and are skipped.
RECEIVE_BUFFER_BYTES = 4096
HOST_SILENCE_VENT = 0.5   # s without a valid v2 command before the firmware vents


def max_catch_up(frame_period: float) -> float:
    """Return the lateness (s) up to which owed frames are still sent: a receive buffer's worth."""
    return RECEIVE_BUFFER_BYTES / FRAME_LENGTH * frame_period


def frame_period(baud: float, loop_delay: float) -> float:
    """Seconds from one frame to the next: 170 bits on the line plus the firmware's delay."""
    return BITS_PER_FRAME / validate_rate("baud", baud) + loop_delay


@dataclass
class VirtualPicConfig:
    """
    Settings of the emulated PIC; ``validate()`` raises ValueError naming the bad one.

    The defaults are ``VirtualPicSettings``'s (``loop_delay`` None: the protocol's,
    ``seed`` None: unseeded).
    """

    link: str = DEFAULTS.link
    baud: float = DEFAULTS.baud
    protocol: str = DEFAULTS.protocol
    loop_delay: float | None = None       # s; None: DEFAULT_LOOP_DELAY[protocol]
    physics_rate: float = DEFAULTS.physics_rate     # Hz, plant integration step
    corrupt_probability: float = DEFAULTS.corrupt_probability
    drop_probability: float = DEFAULTS.drop_probability
    seed: int | None = None
    stall_duration: float = DEFAULTS.stall_duration     # s, for a stall triggered at run time
    unplug_duration: float = DEFAULTS.unplug_duration   # s, for an unplug triggered at run time
    initial_tap: int = DEFAULTS.initial_tap

    @classmethod
    def from_settings(cls, s: VirtualPicSettings) -> "VirtualPicConfig":
        """Return the checked config of a ``virtual_pic`` node's settings (ValueError if bad)."""
        return cls(link=s.link, baud=s.baud, protocol=s.protocol,
                   loop_delay=None if s.loop_delay < 0 else s.loop_delay,
                   physics_rate=s.physics_rate, corrupt_probability=s.corrupt_probability,
                   drop_probability=s.drop_probability, seed=None if s.seed < 0 else s.seed,
                   stall_duration=s.stall_duration, unplug_duration=s.unplug_duration,
                   initial_tap=s.initial_tap).validate()

    def validate(self) -> "VirtualPicConfig":
        if not isinstance(self.link, str) or not self.link:
            raise ValueError(f"link must be a file path, got {self.link!r}")
        link_dir = os.path.dirname(os.path.abspath(self.link))
        if not os.path.isdir(link_dir):
            raise ValueError(f"link {self.link!r}: directory {link_dir!r} does not exist")
        if os.path.lexists(self.link) and not os.path.islink(self.link):
            raise ValueError(f"link {self.link!r} exists and is not a symlink; refusing to "
                             "replace it")
        self.baud = validate_rate("baud", self.baud)
        try:
            check_protocol(self.protocol)
        except ValueError as exc:
            raise ValueError(str(exc)) from None
        if self.loop_delay is None:
            self.loop_delay = DEFAULT_LOOP_DELAY[self.protocol]
        self.loop_delay = validate_duration("loop_delay", self.loop_delay)
        self.physics_rate = validate_rate("physics_rate", self.physics_rate)
        self.corrupt_probability = validate_probability("corrupt_probability",
                                                        self.corrupt_probability)
        self.drop_probability = validate_probability("drop_probability", self.drop_probability)
        self.stall_duration = validate_duration("stall_duration", self.stall_duration)
        self.unplug_duration = validate_duration("unplug_duration", self.unplug_duration)
        if isinstance(self.initial_tap, bool) or not isinstance(self.initial_tap, int) \
                or not 0 <= self.initial_tap <= 255:
            raise ValueError(f"initial_tap must be an int in 0..255, got {self.initial_tap!r}")
        return self

    @property
    def frame_period(self) -> float:
        return frame_period(self.baud, self.loop_delay)


@dataclass
class PicCounters:
    frames_sent: int = 0
    frames_unread: int = 0       # flushed because nobody read the port (buffer full)
    frames_skipped_late: int = 0  # not sent because the machine fell behind
    commands: int = 0
    bad_commands: int = 0
    taps_clamped: int = 0
    silence_vents: int = 0     # vents after HOST_SILENCE_VENT s without a valid command
    replugs: int = 0


class PicFirmware:
    """
    The closed-loop firmware's state: tap, frame counter, plant; no I/O.

    Parameters
    ----------
    plant : pam_model.plant.Plant-like
        The arm the firmware's valve drives.
    valve : ValveChain
        Its ``max_pressure`` bounds the taps applied.
    sensor : HallSensor
        What the ADC reads.
    protocol : {'v2', 'v1'}
        v1 ignores commands (the seed firmware has none).
    physics_dt : float
        Plant step, s.
    initial_tap : int
        The tap at start.

    """

    def __init__(self, plant, valve: ValveChain, sensor: HallSensor, protocol: str = "v2",
                 physics_dt: float = 1e-3, initial_tap: int = 0):
        self.plant = plant
        self.valve = valve
        self.sensor = sensor
        self.protocol = check_protocol(protocol)
        self.physics_dt = float(physics_dt)
        self.max_tap = valve.max_tap()
        self.counters = PicCounters()
        self.counter = 0            # frames produced (the wire shows it modulo 1000)
        self.tap = min(int(initial_tap), self.max_tap)
        self.pressure_command = valve.pressure_for_tap(self.tap)
        self._commands = CommandParser()
        self._silence_deadline: float | None = None   # plant time of the host-silence vent

    def receive(self, data: bytes) -> None:
        """Bytes from the host: apply every complete command (v2); v1 ignores them."""
        if self.protocol == "v1" or not data:
            return
        for command in self._commands.feed(data):
            self.counters.commands += 1
            self.set_tap(command.tap)
            self._silence_deadline = self.plant.time + HOST_SILENCE_VENT
        self.counters.bad_commands = self._commands.bad

    def set_tap(self, tap: int) -> None:
        if tap > self.max_tap:
            self.counters.taps_clamped += 1
            tap = self.max_tap
        self.tap = tap
        self.pressure_command = self.valve.pressure_for_tap(tap)

    def advance_to(self, sim_time: float) -> None:
        """Integrate the plant up to ``sim_time`` (s since start), venting on host silence."""
        deadline = self._silence_deadline
        if deadline is not None and deadline <= sim_time:
            self._step_to(deadline)
            self._silence_deadline = None
            self.counters.silence_vents += 1
            self.set_tap(0)
        self._step_to(sim_time)

    def _step_to(self, sim_time: float) -> None:
        dt = self.physics_dt
        plant = self.plant
        # half a step of slack so float round-off never skips or doubles a step
        while plant.time + 0.5 * dt <= sim_time:
            plant.step(dt, self.pressure_command)

    def next_frame(self) -> bytes:
        """Sample the sensor and build the frame the firmware sends now."""
        millivolts = self.sensor.millivolts(self.plant.contraction)
        frame = encode_frame(millivolts, self.tap, self.counter, self.protocol)
        self.counter += 1
        self.counters.frames_sent += 1
        return frame


class PtyLink:
    """
    A pseudo-terminal whose slave is reachable at a fixed symlink path.

    The emulator keeps its own slave descriptor open so the master never sees
    a hang-up while no driver has the port open; unread output is flushed when
    the pty's buffer fills (a real line loses what nobody reads).
    """

    def __init__(self, link: str):
        self.link = link
        self.master: int | None = None
        self._slave: int | None = None
        self.slave_name: str | None = None

    @property
    def is_open(self) -> bool:
        return self.master is not None

    def open(self) -> str:
        """Create a new pty and point the link at it; return the slave's device path."""
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, line editing or CR/LF mangling before the driver sets it up
        os.set_blocking(master, False)
        name = os.ttyname(slave)
        tmp = f"{self.link}.{os.getpid()}.tmp"
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(name, tmp)
        os.replace(tmp, self.link)  # atomic: the path never points at nothing while open
        self.master, self._slave, self.slave_name = master, slave, name
        return name

    def close(self) -> None:
        """Unplug: remove the link and close both ends (the driver's reads fail, as on the rig)."""
        if os.path.islink(self.link) and self.slave_name is not None \
                and os.readlink(self.link) == self.slave_name:
            os.unlink(self.link)
        for fd in (self.master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master = self._slave = self.slave_name = None

    def write(self, data: bytes) -> bool:
        """Send bytes; False when they were lost because nobody read the earlier ones."""
        try:
            os.write(self.master, data)
            return True
        except BlockingIOError:
            termios.tcflush(self._slave, termios.TCIFLUSH)  # drop the stale backlog
            try:
                os.write(self.master, data)
            except OSError:
                pass
            return False

    def read(self) -> bytes:
        """Whatever the host has sent (b'' when nothing)."""
        try:
            return os.read(self.master, 1024)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno == errno.EIO:  # no slave open: nothing to read
                return b""
            raise

    def wait_readable(self, timeout: float) -> None:
        """Sleep up to ``timeout`` s, waking early when the host sends bytes."""
        if timeout <= 0:
            return
        try:
            select.select([self.master], [], [], timeout)
        except (OSError, ValueError):
            time.sleep(timeout)


class ReceiveLine:
    """
    The host-to-PIC direction of the line: bytes land one byte time after another.

    A pty hands the emulator the host's bytes the instant they are written; on the
    rig each byte takes ``10 / baud`` s (8N1), from when the line is free. So what is
    read at ``now`` lands at ``max(now, free) + bytes * byte time``, and the firmware
    takes each command as its newline lands (a tap command: 5.2 ms at 9600 baud).

    Parameters
    ----------
    baud : float
        Line rate, bit/s.

    """

    def __init__(self, baud: float):
        self.byte_time = BITS_PER_BYTE / baud
        self.free_at = -math.inf
        self._landing: collections.deque = collections.deque()   # (when its last byte lands, data)

    def send(self, now: float, data: bytes) -> None:
        """Put ``data``, read at ``now`` (s), on the line; each line lands with its newline."""
        start = max(now, self.free_at)
        sent = 0
        for part in data.splitlines(keepends=True):
            sent += len(part)
            self._landing.append((start + sent * self.byte_time, part))
        self.free_at = start + sent * self.byte_time

    def landed(self, now: float) -> list[tuple[float, bytes]]:
        """Return (landing time s, bytes) of what has landed by ``now``, in order; take it off."""
        out = []
        while self._landing and self._landing[0][0] <= now:
            out.append(self._landing.popleft())
        return out

    def next_landing(self) -> float | None:
        """Return when the next bytes land, s (None: nothing on the line)."""
        return self._landing[0][0] if self._landing else None

    def clear(self) -> None:
        """Drop what is on the line (unplugged)."""
        self._landing.clear()
        self.free_at = -math.inf


@dataclass(frozen=True)
class GroundTruth:
    """The plant's state after the latest frame (handed to other threads as one object)."""

    sim_time: float
    contraction: float
    contraction_rate: float
    elbow_angle: float
    elbow_rate: float
    pressure: float
    tap: int


class VirtualPic:
    """
    Run a PicFirmware on a PtyLink with pacing and faults, in its own thread.

    ``start()`` opens the link and starts the thread; ``stop()`` ends it and
    removes the link. ``request_stall`` / ``request_unplug`` are safe to call
    from signal handlers and other threads. ``on_event(text)`` is called from
    the loop thread for each notable event (link up, unplug, stall, ...).
    """

    def __init__(self, config: VirtualPicConfig, firmware: PicFirmware, on_event=None,
                 clock=time.monotonic):
        self.config = config
        self.firmware = firmware
        self.link = PtyLink(config.link)
        self.frame_faults = FrameFaults(config.corrupt_probability, config.drop_probability,
                                        config.seed)
        self.timed_faults = TimedFaults(self.frame_faults.counters)
        self.on_event = on_event or (lambda text: None)
        self.clock = clock
        self.pacer = Pacer(config.frame_period, clock=clock)
        self.max_catch_up = max_catch_up(config.frame_period)
        self.transmission_time = frame_period(config.baud, 0.0)   # s a frame takes on the line
        self._on_the_line: tuple[float, bytes] | None = None   # (its last bit's arrival, frame)
        self.receive_line = ReceiveLine(config.baud)   # the host's bytes on their way in
        self.truth: GroundTruth | None = None
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._resume_pacing = False
        self._update: dict | None = None      # a live change, taken at the next iteration
        self._update_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._t0 = 0.0
        self.wall_epoch_ns = 0

    @property
    def fault_counters(self):
        return self.frame_faults.counters

    def request_stall(self, duration: float | None = None) -> None:
        self.timed_faults.request_stall(self.config.stall_duration if duration is None
                                        else duration)

    def request_unplug(self, duration: float | None = None) -> None:
        self.timed_faults.request_unplug(self.config.unplug_duration if duration is None
                                         else duration)

    LIVE = ("corrupt_probability", "drop_probability", "stall_duration", "unplug_duration",
            "sensor_noise", "payload")   # what ``update`` changes

    def update(self, **change: float) -> None:
        """
        Change live settings (safe from any thread).

        The durations hold for the next stall or unplug requested; the rest acts
        between two frames, all at once.

        Parameters
        ----------
        **change : float
            Any of ``LIVE``: ``corrupt_probability``, ``drop_probability`` (per byte,
            per frame), ``stall_duration``, ``unplug_duration`` (s), ``sensor_noise``
            (Hall voltage noise std, V), ``payload`` (kg).

        """
        unknown = set(change) - set(self.LIVE)
        if unknown:
            raise ValueError(f"not live in the emulated PIC: {', '.join(sorted(unknown))}")
        checks = {"corrupt_probability": validate_probability,
                  "drop_probability": validate_probability,
                  "stall_duration": validate_duration, "unplug_duration": validate_duration}
        change = {name: checks[name](name, value) if name in checks else value
                  for name, value in change.items()}
        for name in ("stall_duration", "unplug_duration"):
            if name in change:
                setattr(self.config, name, change.pop(name))
        if change:
            with self._update_lock:
                self._update = {**(self._update or {}), **change}

    def _take_update(self) -> None:
        with self._update_lock:
            change, self._update = self._update, None
        for name in ("corrupt_probability", "drop_probability"):
            if name in change:
                setattr(self.frame_faults, name, change[name])
        if "sensor_noise" in change:
            self.firmware.sensor.noise_std = change["sensor_noise"]
        if "payload" in change:
            self.firmware.plant.set_payload(change["payload"])

    def diagnostic(self) -> tuple[int, str, dict]:
        """Return (level, message, values) of the emulator now."""
        c, f, config = self.firmware.counters, self.fault_counters, self.config
        now = self.clock()
        if self.error is not None:
            level, message = ERROR, f"emulator stopped: {self.error!r}"
        elif self.timed_faults.unplugged(now):
            level, message = WARN, "unplugged (fault injection)"
        elif self.timed_faults.stalled(now):
            level, message = WARN, "stalled (fault injection)"
        else:
            level, message = OK, "running"
        values = {"link": config.link, "protocol": config.protocol, "baud": config.baud,
                  "frame_rate": 1.0 / config.frame_period, "frames_sent": c.frames_sent,
                  "frames_unread": c.frames_unread, "frames_skipped_late": c.frames_skipped_late,
                  "commands": c.commands, "bad_commands": c.bad_commands,
                  "taps_clamped": c.taps_clamped, "silence_vents": c.silence_vents,
                  "tap": self.firmware.tap,
                  "frames_dropped": f.frames_dropped, "frames_corrupted": f.frames_corrupted,
                  "stalls": f.stalls, "unplugs": f.unplugs, "replugs": c.replugs,
                  "corrupt_probability": self.frame_faults.corrupt_probability,
                  "drop_probability": self.frame_faults.drop_probability}
        return level, message, values

    def start(self) -> str:
        name = self.link.open()
        self._t0 = self.clock()
        # wall time of plant time 0, read beside it (the ground-truth stamps)
        self.wall_epoch_ns = time.time_ns()
        self.pacer.restart(self._t0)
        self._snapshot()
        self._thread = threading.Thread(target=self._run, name="virtual_pic", daemon=True)
        self._thread.start()
        self.on_event(f"link up: {self.config.link} -> {name}")
        return name

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.link.close()

    def sim_time(self) -> float:
        return self.clock() - self._t0

    def _snapshot(self) -> None:
        p = self.firmware.plant
        self.truth = GroundTruth(p.time, float(p.contraction), float(p.contraction_rate),
                                 float(p.elbow_angle), float(p.elbow_rate), float(p.pressure),
                                 self.firmware.tap)

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._iterate()
        except BaseException as exc:  # surface to the owner instead of dying silently
            self.error = exc
            self.on_event(f"error: {exc!r}")

    def _deliver(self) -> None:
        if not self.link.write(self._on_the_line[1]):
            self.firmware.counters.frames_unread += 1
        self._on_the_line = None

    def _iterate(self) -> None:
        if self._update is not None:
            self._take_update()
        firmware, link, faults = self.firmware, self.link, self.timed_faults
        now = self.clock()
        stall, unplug = faults.take_pending(now)
        if stall:
            self.on_event(f"stall for {faults.stall_until - now:.3f} s")
        if unplug and link.is_open:
            link.close()
            self.receive_line.clear()
            self.on_event(f"unplugged for {faults.unplugged_until - now:.3f} s")
        if faults.unplugged(now) or faults.stalled(now):
            # No frames and no commands read (a hung PIC leaves them in the line buffer);
            # the plant keeps living meanwhile.
            self._on_the_line = None
            firmware.advance_to(now - self._t0)
            self._snapshot()
            until = max(faults.unplugged_until, faults.stall_until)
            self._stop.wait(max(0.0, min(0.01, until - now)))
            self._resume_pacing = True
            return
        if not link.is_open:
            name = link.open()
            firmware.counters.replugs += 1
            self.on_event(f"re-plugged: {self.config.link} -> {name}")
        if self._resume_pacing:
            self.pacer.restart()  # the first frame after a fault is due now, nothing is caught up
            self._resume_pacing = False
        received = link.read()
        if received:
            self.receive_line.send(now, received)
        for landed, data in self.receive_line.landed(now):
            # the plant lives until the command lands: it acts from its \n's arrival, not from
            # the last frame (integrating the gap with the new tap made it act up to a frame
            # early), nor from the host's write (a pty carries bytes at once: 5.2 ms early)
            firmware.advance_to(landed - self._t0)
            firmware.receive(data)
        due = self.pacer.next_due()
        if self._on_the_line is not None and (now >= self._on_the_line[0] or now >= due):
            # its last bit has crossed the line (or the next reading is due, which comes after
            # it on the line, whatever float rounding says): the host can read it now
            self._deliver()
        wait = due - now
        if self._on_the_line is not None:
            wait = min(wait, self._on_the_line[0] - now)
        landing = self.receive_line.next_landing()
        if landing is not None:
            wait = min(wait, landing - now)
        if wait > 0:
            link.wait_readable(min(wait, 0.01))
            return
        if now < due:
            return   # only the frame on the line was due
        firmware.advance_to(due - self._t0)   # the slot's time: owed frames sample the past
        self._snapshot()
        # The firmware reads the ADC, then sends (Appendix E): the frame's bytes reach the host
        # when its 170 bits have crossed the line, not at once (as a bare pty would deliver them).
        frame = self.frame_faults.apply(firmware.next_frame())
        if frame is not None:
            self._on_the_line = (due + self.transmission_time, frame)
        self.pacer.advance()
        if -self.pacer.time_to_next() > self.max_catch_up:
            firmware.counters.frames_skipped_late += self.pacer.skip_to_now()


def build_firmware(config: VirtualPicConfig, params, payload: float = 0.0,
                   sensor_noise: float = 0.0, plant_factory=None) -> PicFirmware:
    """Return a PicFirmware on a plant at rest at the initial tap's pressure."""
    if not (math.isfinite(payload) and payload >= 0.0):
        raise ValueError(f"payload must be a mass >= 0 kg, got {payload!r}")
    if not (math.isfinite(sensor_noise) and sensor_noise >= 0.0):
        raise ValueError(f"sensor_noise must be a voltage std >= 0 V, got {sensor_noise!r}")
    valve = params.valve
    tap = min(config.initial_tap, valve.max_tap())
    if plant_factory is None:  # pam_model.plant: 0.3 s to import (scipy.optimize), as in sim_core
        from pam_model.plant import Plant as plant_factory
    plant = plant_factory(params, initial_pressure=valve.pressure_for_tap(tap), payload=payload)
    sensor = HallSensor(params.hall, noise_std=sensor_noise, seed=config.seed)
    return PicFirmware(plant, valve, sensor, config.protocol, 1.0 / config.physics_rate, tap)


NODE_ONLY = ("state_rate",)   # the ground-truth topics are the node's


def parse_args(argv=None) -> argparse.Namespace:
    """Parse the plain program's options: one per ``VirtualPicSettings`` field, and --duration."""
    parser = argparse.ArgumentParser(prog="python -m pam_core.sim.virtual_pic",
                                     description="The rig's PIC emulated on a pseudo-terminal "
                                                 "(no ROS).")
    types = {"float": float, "int": int, "str": str}
    for spec in specs(VirtualPicSettings):
        if spec.name in NODE_ONLY:
            continue
        unit = f", {spec.unit}" if spec.unit else ""
        parser.add_argument("--" + spec.name.replace("_", "-"), dest=spec.name,
                            type=types[spec.kind], default=spec.default,
                            choices=spec.choices or None,
                            help=f"{spec.description} (default {spec.default}{unit})"
                            .replace("%", "%%"))
    parser.add_argument("--duration", type=float, default=None,
                        help="run this long, s (default: until SIGINT/SIGTERM)")
    return parser.parse_args(argv)


def settings_from_args(args: argparse.Namespace) -> VirtualPicSettings:
    """Return the checked settings the options give (SettingError naming a bad one)."""
    return build(VirtualPicSettings, {spec.name: getattr(args, spec.name)
                                      for spec in specs(VirtualPicSettings)
                                      if spec.name not in NODE_ONLY})


def from_settings(settings: VirtualPicSettings, on_event=None, plant_factory=None) -> VirtualPic:
    """
    Build the emulated PIC of a ``virtual_pic`` node (or of the plain program).

    Parameters
    ----------
    settings : VirtualPicSettings
        Checked settings.
    on_event : callable, optional
        ``on_event(text)`` for each notable event, from the emulator's thread.
    plant_factory : callable, optional
        ``Plant``-like class (for tests).

    Returns
    -------
    VirtualPic
        Not started yet.

    Raises
    ------
    ValueError
        Naming the bad setting (the link's directory missing, the set not loadable, ...).

    """
    config = VirtualPicConfig.from_settings(settings)
    firmware = build_firmware(config, load_params_file(settings.params_file), settings.payload,
                              settings.sensor_noise, plant_factory)
    return VirtualPic(config, firmware, on_event=on_event)


def main(argv=None) -> int:
    """Run the plain program until SIGINT/SIGTERM (or --duration); exit 2 on bad arguments."""
    args = parse_args(argv)
    try:
        pic = from_settings(settings_from_args(args),
                            on_event=lambda text: print(f"virtual_pic: {text}", flush=True))
    except ValueError as exc:
        print(f"virtual_pic: error: {exc}", file=sys.stderr, flush=True)
        return 2
    config, firmware = pic.config, pic.firmware
    done = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: done.set())
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGUSR1, lambda *_: pic.request_stall())
    signal.signal(signal.SIGUSR2, lambda *_: pic.request_unplug())
    try:
        pic.start()
    except OSError as exc:
        print(f"virtual_pic: error: link {config.link!r} cannot be created: {exc}",
              file=sys.stderr, flush=True)
        return 2
    print(f"virtual_pic: ready at {config.link} ({config.protocol}, {config.baud:g} baud, "
          f"{1.0 / config.frame_period:.1f} frames/s)", flush=True)
    deadline = None if args.duration is None else time.monotonic() + args.duration
    while not done.is_set() and pic.error is None:
        if deadline is not None and time.monotonic() >= deadline:
            break
        done.wait(0.1)
    pic.stop()
    c, f = firmware.counters, pic.fault_counters
    print(f"virtual_pic: stopped: {c.frames_sent} frames, {c.commands} commands "
          f"({c.bad_commands} bad), "
          f"{f.frames_dropped} dropped, {f.frames_corrupted} corrupted, {f.stalls} stalls, "
          f"{f.unplugs} unplugs", flush=True)
    return 1 if pic.error is not None else 0


if __name__ == "__main__":
    sys.exit(main())
