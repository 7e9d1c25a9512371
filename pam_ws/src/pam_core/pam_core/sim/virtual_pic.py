"""The rig's PIC16F877A emulated on a pseudo-terminal, backed by the plant model.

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
Commands (v2: ``T###``, ``V``) set the digipot tap; the tap's pressure
(``ValveChain``) is the regulator command of the plant, which is integrated in
real time at a fixed step between frames. Taps above the tap of
``max_pressure`` are clamped (and counted): the emulated firmware enforces the
safety limit as a last line of defence.

Fault injection: ``corrupt_probability`` / ``drop_probability`` per frame
(``pam_core.sim.faults.FrameFaults``), stalls (no frames for a while) and unplug
(master closed, link removed, then a new pty linked at the same path). In the
plain program SIGUSR1 stalls for ``--stall-duration`` and SIGUSR2 unplugs for
``--unplug-duration``.
"""
from __future__ import annotations

import argparse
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

from pam_core.driver.codec import BITS_PER_FRAME, FRAME_LENGTH, CommandParser, check_protocol, encode_frame
from pam_model.sensor import HallSensor
from pam_model.valve import ValveChain

from pam_core.sim.faults import FrameFaults, TimedFaults, validate_duration, validate_probability
from pam_core.sim.realtime import Pacer, validate_rate

DEFAULT_LINK = "/tmp/pam_virtual_pic"
DEFAULT_LOOP_DELAY = {"v1": 0.05, "v2": 0.0}   # s: Appendix E's Delay_ms(50) in the seed firmware
# While this host stalls the emulator, a real PIC keeps sending, and what the line
# delivers meanwhile waits in the receiving tty's buffer (Linux N_TTY_BUF_SIZE) until the
# reader runs. So a late emulator sends the frames it owes, each sampled at its own slot
# time, as many as that buffer holds; the ones beyond it would have been lost, and are skipped.
RECEIVE_BUFFER_BYTES = 4096


def max_catch_up(frame_period: float) -> float:
    """Lateness (s) up to which owed frames are still sent: the receive buffer's worth of frames."""
    return RECEIVE_BUFFER_BYTES / FRAME_LENGTH * frame_period


def frame_period(baud: float, loop_delay: float) -> float:
    """Seconds from one frame to the next: 170 bits on the line plus the firmware's delay."""
    return BITS_PER_FRAME / validate_rate("baud", baud) + loop_delay


@dataclass
class VirtualPicConfig:
    """Settings of the emulated PIC; ``validate()`` raises ValueError naming the bad one."""

    link: str = DEFAULT_LINK
    baud: float = 9600.0
    protocol: str = "v2"
    loop_delay: float | None = None       # s; None: DEFAULT_LOOP_DELAY[protocol]
    physics_rate: float = 1000.0          # Hz, plant integration step
    corrupt_probability: float = 0.0
    drop_probability: float = 0.0
    seed: int | None = None
    stall_duration: float = 1.0           # s, for a stall triggered at run time
    unplug_duration: float = 1.0          # s, for an unplug triggered at run time
    initial_tap: int = 0

    def validate(self) -> "VirtualPicConfig":
        if not isinstance(self.link, str) or not self.link:
            raise ValueError(f"link must be a file path, got {self.link!r}")
        link_dir = os.path.dirname(os.path.abspath(self.link))
        if not os.path.isdir(link_dir):
            raise ValueError(f"link {self.link!r}: directory {link_dir!r} does not exist")
        if os.path.lexists(self.link) and not os.path.islink(self.link):
            raise ValueError(f"link {self.link!r} exists and is not a symlink; refusing to replace it")
        self.baud = validate_rate("baud", self.baud)
        try:
            check_protocol(self.protocol)
        except ValueError as exc:
            raise ValueError(str(exc)) from None
        if self.loop_delay is None:
            self.loop_delay = DEFAULT_LOOP_DELAY[self.protocol]
        self.loop_delay = validate_duration("loop_delay", self.loop_delay)
        self.physics_rate = validate_rate("physics_rate", self.physics_rate)
        self.corrupt_probability = validate_probability("corrupt_probability", self.corrupt_probability)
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
    replugs: int = 0


class PicFirmware:
    """The closed-loop firmware's state: tap, frame counter, plant; no I/O.

    Parameters
    ----------
    plant : pam_model.plant.Plant-like
    valve : ValveChain
        Its ``max_pressure`` bounds the taps applied.
    sensor : HallSensor
    protocol : {'v2', 'v1'}
        v1 ignores commands (the seed firmware has none).
    physics_dt : float
        Plant step, s.
    initial_tap : int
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

    def receive(self, data: bytes) -> None:
        """Bytes from the host: apply every complete command (v2); v1 ignores them."""
        if self.protocol == "v1" or not data:
            return
        for command in self._commands.feed(data):
            self.counters.commands += 1
            self.set_tap(command.tap)
        self.counters.bad_commands = self._commands.bad

    @property
    def last_bad_command(self) -> str:
        return self._commands.last_reason

    def set_tap(self, tap: int) -> None:
        if tap > self.max_tap:
            self.counters.taps_clamped += 1
            tap = self.max_tap
        self.tap = tap
        self.pressure_command = self.valve.pressure_for_tap(tap)

    def advance_to(self, sim_time: float) -> None:
        """Integrate the plant in fixed steps up to ``sim_time`` (s since start)."""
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
    """A pseudo-terminal whose slave is reachable at a fixed symlink path.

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
        tty.setraw(slave)  # no echo, no line editing, no CR/LF mangling before the driver configures it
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
        """Unplug: remove the link and close both ends (the driver's reads fail, as on a real unplug)."""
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
    """Runs a PicFirmware on a PtyLink with pacing and faults, in its own thread.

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
        self.frame_faults = FrameFaults(config.corrupt_probability, config.drop_probability, config.seed)
        self.timed_faults = TimedFaults(self.frame_faults.counters)
        self.on_event = on_event or (lambda text: None)
        self.clock = clock
        self.pacer = Pacer(config.frame_period, clock=clock)
        self.max_catch_up = max_catch_up(config.frame_period)
        self.transmission_time = frame_period(config.baud, 0.0)   # s a frame takes on the line
        self._on_the_line: tuple[float, bytes] | None = None    # (time its last bit arrives, frame)
        self.truth: GroundTruth | None = None
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._resume_pacing = False
        self._thread: threading.Thread | None = None
        self._t0 = 0.0
        self.wall_epoch_ns = 0

    @property
    def fault_counters(self):
        return self.frame_faults.counters

    def request_stall(self, duration: float | None = None) -> None:
        self.timed_faults.request_stall(self.config.stall_duration if duration is None else duration)

    def request_unplug(self, duration: float | None = None) -> None:
        self.timed_faults.request_unplug(self.config.unplug_duration if duration is None else duration)

    def start(self) -> str:
        name = self.link.open()
        self._t0 = self.clock()
        self.wall_epoch_ns = time.time_ns()   # wall time of plant time 0, read beside it (ground-truth stamps)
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
        firmware, link, faults = self.firmware, self.link, self.timed_faults
        now = self.clock()
        stall, unplug = faults.take_pending(now)
        if stall:
            self.on_event(f"stall for {faults.stall_until - now:.3f} s")
        if unplug and link.is_open:
            link.close()
            self.on_event(f"unplugged for {faults.unplugged_until - now:.3f} s")
        if faults.unplugged(now) or faults.stalled(now):
            # No frames and no commands read (a hung PIC leaves them in the line buffer);
            # the plant keeps living meanwhile.
            self._on_the_line = None
            firmware.advance_to(now - self._t0)
            self._snapshot()
            self._stop.wait(max(0.0, min(0.01, max(faults.unplugged_until, faults.stall_until) - now)))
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
            # the plant lives until the command lands: it acts from its arrival, not from the
            # last frame (integrating the gap with the new tap made it act up to a frame early)
            firmware.advance_to(now - self._t0)
            firmware.receive(received)
        due = self.pacer.next_due()
        if self._on_the_line is not None and (now >= self._on_the_line[0] or now >= due):
            # its last bit has crossed the line (or the next reading is due, which comes after
            # it on the line, whatever float rounding says): the host can read it now
            self._deliver()
        wait = due - now
        if self._on_the_line is not None:
            wait = min(wait, self._on_the_line[0] - now)
        if wait > 0:
            link.wait_readable(min(wait, 0.01))
            return
        if now < due:
            return   # only the frame on the line was due
        firmware.advance_to(due - self._t0)   # the slot's time: owed frames sample the past
        self._snapshot()
        # The firmware reads the ADC, then sends (Appendix E): the frame's bytes reach the host
        # when its 170 bits have crossed the line, not at once (a pty alone would deliver them at once).
        frame = self.frame_faults.apply(firmware.next_frame())
        if frame is not None:
            self._on_the_line = (due + self.transmission_time, frame)
        self.pacer.advance()
        if -self.pacer.time_to_next() > self.max_catch_up:
            firmware.counters.frames_skipped_late += self.pacer.skip_to_now()


def load_model(params_file: str):
    """pam_model parameters by set name or path; ValueError with the reason when it cannot load."""
    from pam_model.params import load_params
    try:
        return load_params(params_file) if params_file else load_params()
    except (OSError, KeyError, ValueError, TypeError, LookupError) as exc:
        raise ValueError(f"params_file {params_file!r} cannot be loaded: {exc}") from None


def build_firmware(config: VirtualPicConfig, params, payload: float = 0.0, sensor_noise: float = 0.0,
                   plant_factory=None) -> PicFirmware:
    """A PicFirmware on a plant at rest at the initial tap's pressure."""
    if not (math.isfinite(payload) and payload >= 0.0):
        raise ValueError(f"payload must be a mass >= 0 kg, got {payload!r}")
    if not (math.isfinite(sensor_noise) and sensor_noise >= 0.0):
        raise ValueError(f"sensor_noise must be a voltage std >= 0 V, got {sensor_noise!r}")
    valve = params.valve
    tap = min(config.initial_tap, valve.max_tap())
    if plant_factory is None:
        from pam_model.plant import Plant as plant_factory
    plant = plant_factory(params, initial_pressure=valve.pressure_for_tap(tap), payload=payload)
    sensor = HallSensor(params.hall, noise_std=sensor_noise, seed=config.seed)
    return PicFirmware(plant, valve, sensor, config.protocol, 1.0 / config.physics_rate, tap)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m pam_core.sim.virtual_pic",
                                     description="The rig's PIC emulated on a pseudo-terminal (no ROS).")
    parser.add_argument("--link", default=DEFAULT_LINK, help=f"symlink to the pty slave (default {DEFAULT_LINK})")
    parser.add_argument("--baud", type=float, default=9600.0, help="line rate that paces the frames (default 9600)")
    parser.add_argument("--protocol", default="v2", choices=["v1", "v2"])
    parser.add_argument("--loop-delay", type=float, default=None,
                        help="firmware delay after each frame, s (default 0.05 for v1, 0 for v2)")
    parser.add_argument("--physics-rate", type=float, default=1000.0)
    parser.add_argument("--params-file", default="", help="pam_model parameter set name or YAML path")
    parser.add_argument("--payload", type=float, default=0.0, help="load in kg")
    parser.add_argument("--sensor-noise", type=float, default=0.0, help="Hall voltage noise std, V")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--initial-tap", type=int, default=0)
    parser.add_argument("--corrupt-probability", type=float, default=0.0, help="per byte")
    parser.add_argument("--drop-probability", type=float, default=0.0, help="per frame")
    parser.add_argument("--stall-duration", type=float, default=1.0, help="s, on SIGUSR1")
    parser.add_argument("--unplug-duration", type=float, default=1.0, help="s, on SIGUSR2")
    parser.add_argument("--duration", type=float, default=None, help="run this long, s (default: until SIGINT/SIGTERM)")
    return parser.parse_args(argv)


def config_from_args(args: argparse.Namespace) -> VirtualPicConfig:
    return VirtualPicConfig(link=args.link, baud=args.baud, protocol=args.protocol, loop_delay=args.loop_delay,
                            physics_rate=args.physics_rate, corrupt_probability=args.corrupt_probability,
                            drop_probability=args.drop_probability, seed=args.seed,
                            stall_duration=args.stall_duration, unplug_duration=args.unplug_duration,
                            initial_tap=args.initial_tap).validate()


def main(argv=None) -> int:
    """The plain program: run until SIGINT/SIGTERM (or --duration); exit 2 on bad arguments."""
    args = parse_args(argv)
    try:
        config = config_from_args(args)
        firmware = build_firmware(config, load_model(args.params_file), args.payload, args.sensor_noise)
    except ValueError as exc:
        print(f"virtual_pic: error: {exc}", file=sys.stderr, flush=True)
        return 2
    done = threading.Event()
    pic = VirtualPic(config, firmware, on_event=lambda text: print(f"virtual_pic: {text}", flush=True))
    signal.signal(signal.SIGINT, lambda *_: done.set())
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    signal.signal(signal.SIGUSR1, lambda *_: pic.request_stall())
    signal.signal(signal.SIGUSR2, lambda *_: pic.request_unplug())
    try:
        pic.start()
    except OSError as exc:
        print(f"virtual_pic: error: link {config.link!r} cannot be created: {exc}", file=sys.stderr, flush=True)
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
    print(f"virtual_pic: stopped: {c.frames_sent} frames, {c.commands} commands ({c.bad_commands} bad), "
          f"{f.frames_dropped} dropped, {f.frames_corrupted} corrupted, {f.stalls} stalls, "
          f"{f.unplugs} unplugs", flush=True)
    return 1 if pic.error is not None else 0


if __name__ == "__main__":
    sys.exit(main())
