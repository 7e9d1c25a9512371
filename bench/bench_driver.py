"""The driver against a paced pty frame source (pam_core.driver.pty_pic): throughput and latency.

Rows
----
driver_frames_at_line_rate_9600 / _115200
    A PIC paced at the line limit (baud / 170 frames/s) on a pty; the share of
    its frames the driver publishes on /muscle/contraction (target 100 %).
    Peer: the frame rate the source actually achieved in the same run.
driver_frame_latency_p99_ms
    Frame written on the pty master -> /muscle/contraction received by a
    subscriber in another process (so: pty + parse + publish + DDS), p99.
    Peer: a minimal relay (``relay`` below: pty read, parse, publish; no
    driver logic) fed by its own paced source at the same rate in the same
    window and received by the same subscriber process: the floor of any
    pty -> ROS bridge on this host at that moment. The raw in-process pty
    latency and the driver's own read-to-publish p99 (its diagnostics) are in
    the notes.
driver_setpoint_latency_p99_ms
    /muscle/pressure_setpoint published -> ``T###`` read on the pty master
    (DDS + conversion + serial write), p99. Peer: the same relay (setpoint
    taken, tap written), its setpoints published beside the driver's.

Both receivers take their topic on a thread of their own
(pam_ros.subscription_thread, as the tracker takes samples), not through an
executor: at 678 frames/s on a loaded host an executor-spun subscriber (four
topics) fell behind by up to 1.5 s and measured itself, not the driver.

Run: ``make bench BENCH_ARGS=driver`` (60 s per baud rate) or
``python bench/run.py driver --quick`` (5 s). ``python bench/bench_driver.py relay PORT``
runs the relay alone.
"""
from __future__ import annotations

import os
import random
import select
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
import json
import re
import tty

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
import rclpy
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import FluidPressure
from std_msgs.msg import Float64
from processes import stop_group
from pam_core.driver import codec
from pam_core.driver.pty_pic import frames_with_tag
from pam_model.sensor import HallCalibration, millivolts_for_adc
from pam_model.valve import ValveChain
from pam_ros.subscription_thread import SubscriptionThread

REPO = Path(__file__).resolve().parent.parent
PAM = REPO / ".venv" / "bin" / "pam"
COMMAND = "make bench BENCH_ARGS=driver"
RELAY_CONTRACTION = "/bench/relay/millivolts"        # the relay publishes frame millivolts, unconverted
RELAY_SETPOINT = "/bench/relay/pressure_setpoint"
TAG_TOP = 1023  # frames carry ADC count pty_pic.tag_adc(frame number): a receiver can tell which frame it got


def _isolate_dds() -> None:
    # A domain of our own, localhost only, so the figures see no one else's traffic.
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.randrange(201, 233)))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


def _start_driver(port: Path, baud: int, log: Path) -> subprocess.Popen:
    args = [str(PAM), "run", "pam_driver", "driver", "--ros-args", "-p", f"port:={port}", "-p", f"baud:={baud}",
            "-p", "shutdown_ramp_time:=0.0", "--log-level", "warn"]
    return subprocess.Popen(args, stdout=open(log, "wb"), stderr=subprocess.STDOUT, start_new_session=True)


class _Listener:
    """Subscriber side in this process: driver and relay arrivals, the driver's diagnostics."""

    def __init__(self):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(f"bench_driver_{os.getpid()}", context=self.context)
        self.arrivals: list[tuple[int, float]] = []        # (time.time_ns(), contraction) from the driver
        self.relay_arrivals: list[tuple[int, float]] = []  # (time.time_ns(), millivolts) from the relay
        self.diagnostics: dict[str, str] = {}
        self._takers = [
            SubscriptionThread(self.node, Float64, "/muscle/contraction", 1000,
                               lambda m: self.arrivals.append((time.time_ns(), m.data)), suffix="contraction"),
            SubscriptionThread(self.node, Float64, RELAY_CONTRACTION, 1000,
                               lambda m: self.relay_arrivals.append((time.time_ns(), m.data)), suffix="relay"),
        ]
        for taker in self._takers:
            taker.start()
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)
        self.setpoint_pub = self.node.create_publisher(FluidPressure, "/muscle/pressure_setpoint", 10)
        self.relay_setpoint_pub = self.node.create_publisher(FluidPressure, RELAY_SETPOINT, 10)
        self.FluidPressure = FluidPressure
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _on_diag(self, msg):
        for status in msg.status:
            if status.name.endswith(": serial link"):
                self.diagnostics = {kv.key: kv.value for kv in status.values}

    def _spin(self):
        while not self._stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def wait(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.02)
        return predicate()

    def close(self):
        self._stop.set()
        self._thread.join(2.0)
        for taker in self._takers:
            taker.stop()
        self.node.destroy_node()
        self.context.try_shutdown()


def _raw_pty_latency_ms(samples: int) -> np.ndarray:
    """One-way pty latency: a frame written on the master, read on the slave by another thread."""
    master, slave = os.openpty()
    tty.setraw(slave)
    received: list[int] = []
    done = threading.Event()

    def reader():
        while not done.is_set():
            ready, _, _ = select.select([slave], [], [], 0.1)
            if ready:
                os.read(slave, 4096)
                received.append(time.time_ns())

    thread = threading.Thread(target=reader, daemon=True)
    thread.start()
    sent = []
    for _ in range(samples):
        n = len(received)
        sent.append(time.time_ns())
        os.write(master, b"A1234N000M000H789")
        deadline = time.monotonic() + 1.0
        while len(received) == n and time.monotonic() < deadline:
            time.sleep(0)
        time.sleep(0.001)
    done.set()
    thread.join(1.0)
    os.close(master)
    os.close(slave)
    k = min(len(sent), len(received))
    return (np.array(received[:k]) - np.array(sent[:k])) * 1e-6


class _PicProcess:
    """pam_core.driver.pty_pic run as its own process, driven over stdin."""

    def __init__(self, link: Path, rate: float):
        self.proc = subprocess.Popen([sys.executable, "-m", "pam_core.driver.pty_pic", str(link), "--rate", str(rate),
                                      "--tag-top", str(TAG_TOP)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        if not line.startswith("ready"):
            raise RuntimeError(f"pty_pic did not start: {line!r}")
        self.link = link

    def ask(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        reply = self.proc.stdout.readline()
        if not reply.startswith("ok"):
            raise RuntimeError(f"pty_pic: {line!r} -> {reply!r}")

    def dump(self, path: Path) -> dict:
        self.ask(f"dump {path}")
        return json.loads(path.read_text())

    def close(self) -> None:
        try:
            self.ask("quit")
        except (RuntimeError, BrokenPipeError, OSError):
            pass
        try:
            self.proc.wait(5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)


def relay(port: str) -> int:
    """The least a pty <-> ROS bridge does, as the latency peer of the driver.

    Reads the pty with select, parses frames with the driver's FrameParser and
    publishes each frame's millivolts on RELAY_CONTRACTION (no conversion,
    gate, joint state or watchdog); takes RELAY_SETPOINT on a thread of its own
    and writes the nearest tap. Runs until SIGINT.
    """
    fd = os.open(port, os.O_RDWR | os.O_NOCTTY)
    tty.setraw(fd)
    rclpy.init()
    node = rclpy.create_node(f"bench_driver_relay_{os.getpid()}")
    publisher = node.create_publisher(Float64, RELAY_CONTRACTION, 10)
    chain = ValveChain()
    setpoints = SubscriptionThread(
        node, FluidPressure, RELAY_SETPOINT, 10,
        lambda m: os.write(fd, codec.encode_tap_command(chain.tap_for_pressure(m.fluid_pressure))),
        suffix="setpoints").start()
    parser = codec.FrameParser()
    print("ready", flush=True)
    try:
        while rclpy.ok():
            ready, _, _ = select.select([fd], [], [], 0.05)
            if ready:
                for frame in parser.feed(os.read(fd, 4096)):
                    publisher.publish(Float64(data=float(frame.millivolts)))
    except (KeyboardInterrupt, OSError):
        pass
    finally:
        setpoints.stop()
        rclpy.try_shutdown()
        os.close(fd)
    return 0


def _start_relay(port: Path, log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "relay", str(port)],
                            stdout=open(log, "wb"), stderr=subprocess.STDOUT, start_new_session=True)


def _frame_run(baud: int, duration: float, workdir: Path, measure_latency: bool):
    """Driver and relay at ``baud``, each fed at the line rate for ``duration`` s; a dict of measurements."""
    rate = codec.line_frame_rate(baud)
    calibration = HallCalibration()
    tag_of_contraction = {round(float(calibration.contraction_for_millivolts(millivolts_for_adc(adc))), 9): adc
                          for adc in range(TAG_TOP + 1)}
    tag_of_millivolts = {float(millivolts_for_adc(adc)): adc for adc in range(TAG_TOP + 1)}
    pic = _PicProcess(workdir / f"tty{baud}", rate)
    relay_pic = _PicProcess(workdir / f"relay_tty{baud}", rate)
    log = workdir / f"driver{baud}.log"
    driver = _start_driver(pic.link, baud, log)
    relay_proc = _start_relay(relay_pic.link, workdir / f"relay{baud}.log")
    listener = _Listener()
    try:
        if not listener.wait(lambda: len(listener.arrivals) > 20, 30.0):
            raise RuntimeError(f"driver published nothing: {log.read_text()[-2000:]}")
        if not listener.wait(lambda: len(listener.relay_arrivals) > 20, 30.0):
            raise RuntimeError(f"relay published nothing: {(workdir / f'relay{baud}.log').read_text()[-2000:]}")
        time.sleep(0.5)  # let start-up transients settle
        frames = int(round(rate * duration))
        recv0, relay0 = len(listener.arrivals), len(listener.relay_arrivals)
        pic.ask(f"start {frames}")
        relay_pic.ask(f"start {frames}")
        time.sleep(duration)
        listener.wait(lambda: min(len(listener.arrivals) - recv0,
                                  len(listener.relay_arrivals) - relay0) >= frames, 5.0)  # in flight
        data = pic.dump(workdir / f"pic{baud}.json")
        relay_data = relay_pic.dump(workdir / f"relay_pic{baud}.json")
        sent = len(data["frame_times_ns"])
        times = np.array(data["frame_times_ns"])
        latency = _match_frame_latency(times, data["first_frame"], listener.arrivals[recv0:], tag_of_contraction)
        relay_latency = _match_frame_latency(np.array(relay_data["frame_times_ns"]), relay_data["first_frame"],
                                             listener.relay_arrivals[relay0:], tag_of_millivolts)
        result = {"sent": sent, "received": len(latency), "line_rate": rate,
                  "source_rate": (sent - 1) / ((times[-1] - times[0]) * 1e-9) if sent > 1 else 0.0,
                  "frame_latency_ms": latency, "relay_frame_latency_ms": relay_latency}
        if measure_latency:
            pic.ask("sending 1")  # the watchdog holds setpoints without fresh frames
            relay_pic.ask("sending 1")
            result.update(_setpoint_latency(listener, pic, relay_pic, workdir, samples=int(min(2000, 40 * duration))))
            listener.wait(lambda: "publish_latency_p99_ms" in listener.diagnostics, 3.0)
            listener.wait(lambda: "command_latency_p99_ms" in listener.diagnostics, 3.0)
            result["internal_p99_ms"] = listener.diagnostics.get("publish_latency_p99_ms")
            result["internal_command_p99_ms"] = listener.diagnostics.get("command_latency_p99_ms")
        return result
    finally:
        listener.close()
        stop_group(driver)
        stop_group(relay_proc)
        pic.close()
        relay_pic.close()


def _match_frame_latency(write_times_ns, first_frame, arrivals, tag_of_value):
    """Latency of each received frame, matched to its write by the ADC tag it carries.

    ``arrivals`` are (receive time ns, published value); ``tag_of_value`` maps a
    value (rounded to 9 digits) to the ADC tag it came from. Arrivals of frames
    sent before ``first_frame`` are skipped (their tags run ahead of the
    measured window), so only frames of the window are counted.
    """
    period = 2 * TAG_TOP
    latencies = []
    next_frame = first_frame
    for arrival_ns, value in arrivals:
        adc = tag_of_value.get(round(value, 9))
        if adc is None:
            continue
        # the first frame from next_frame carrying this tag
        frame = next_frame + min((phase - next_frame) % period for phase in frames_with_tag(adc, TAG_TOP))
        index = frame - first_frame
        if index >= len(write_times_ns):
            continue  # a frame from before the window: its tag wraps past the end
        if arrival_ns < write_times_ns[index]:
            continue  # arrived before this frame was written: an earlier frame with the same tag
        latencies.append((arrival_ns - write_times_ns[index]) * 1e-6)
        next_frame = frame + 1
    return np.array(latencies)


def _setpoint_latency(listener: _Listener, pic: _PicProcess, relay_pic: _PicProcess, workdir: Path,
                      samples: int) -> dict:
    """Setpoint publish -> T### read by the PIC, for the driver and, beside it, the relay.

    Setpoint i commands tap 1 + i mod 200, so consecutive setpoints always change the tap (each
    forwarded one is written) and a command is matched to its setpoint by its tap. Setpoints the
    driver held (the watchdog, on a starved machine) have no command: counted, not timed. The two
    publishes of a step alternate in order, so neither side always waits for the other's publish.
    """
    chain = ValveChain()
    for pub in (listener.setpoint_pub, listener.relay_setpoint_pub):
        listener.wait(lambda: pub.get_subscription_count() > 0, 10.0)
    time.sleep(0.3)
    published = {"driver": [], "relay": []}
    publishers = {"driver": listener.setpoint_pub, "relay": listener.relay_setpoint_pub}
    for i in range(samples):
        tap = 1 + i % 200
        msg = listener.FluidPressure(fluid_pressure=chain.pressure_for_tap(tap))
        for side in (("driver", "relay") if i % 2 == 0 else ("relay", "driver")):
            published[side].append((time.time_ns(), tap))
            publishers[side].publish(msg)
        time.sleep(0.025)
    time.sleep(0.5)
    result = {"setpoints": samples}
    for side, source in (("driver", pic), ("relay", relay_pic)):
        commands = [(c[0], c[1]) for c in source.dump(workdir / f"commands_{side}.json")["commands"] if not c[2]]
        key = "setpoint_latency_ms" if side == "driver" else "relay_setpoint_latency_ms"
        result[key] = _command_latency_ms(published[side], commands)
    return result


def _command_latency_ms(published, commands) -> np.ndarray:
    """Each setpoint's (time ns, tap) matched to the first command with its tap before the tap recurs."""
    latencies = []
    for i, (t_pub, tap) in enumerate(published):
        t_same_tap_again = published[i + 200][0] if i + 200 < len(published) else float("inf")
        answer = next((t for t, c in commands if c == tap and t_pub <= t < t_same_tap_again), None)
        if answer is not None:
            latencies.append((answer - t_pub) * 1e-6)
    return np.array(latencies)


def _codec_rates(frames: int) -> tuple[float, float]:
    """Frames/s: FrameParser fed one frame per read (as the driver sees a paced line), and a bare regex."""
    data = [codec.encode_frame(i % 4996, i % 256, i) for i in range(frames)]
    parser = codec.FrameParser()
    t0 = time.perf_counter()
    for chunk in data:
        parser.feed(chunk)
    parser_rate = frames / (time.perf_counter() - t0)
    blob = b"".join(data)
    pattern = re.compile(rb"A(\d{4})N(\d{3})M(\d{3})H789")
    t0 = time.perf_counter()
    found = len(pattern.findall(blob))
    regex_rate = found / (time.perf_counter() - t0)
    assert parser.counters.good == found == frames
    return parser_rate, regex_rate


def run(quick: bool) -> list[dict]:
    _isolate_dds()
    duration = 5.0 if quick else 60.0
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_driver_") as tmp:
        workdir = Path(tmp)
        results = {}
        for baud in (9600, 115200):
            results[baud] = _frame_run(baud, duration, workdir, measure_latency=(baud == 9600))
        raw = _raw_pty_latency_ms(200 if quick else 2000)
    parser_rate, regex_rate = _codec_rates(20_000 if quick else 200_000)

    for baud, r in results.items():
        fraction = r["received"] / r["sent"] if r["sent"] else 0.0
        rows.append({
            "name": f"driver_frames_at_line_rate_{baud}",
            "value": 100.0 * fraction, "unit": "% of frames published",
            "peer": f"paced pty source, frames/s achieved (line limit {r['line_rate']:.1f})",
            "peer_value": r["source_rate"], "ratio": fraction, "target": ">= 100",
            "command": COMMAND,
            "notes": (f"{r['received']} of {r['sent']} frames over {duration:.0f} s at {baud} baud; "
                      "ratio = published / sent"),
        })
    lat = results[9600]
    fast = results[115200]

    def p(values, q):
        return float(np.percentile(values, q))

    frame_ms, relay_frame_ms = lat["frame_latency_ms"], lat["relay_frame_latency_ms"]
    rows.append({
        "name": "driver_frame_latency_p99_ms",
        "value": p(frame_ms, 99), "unit": "ms",
        "peer": "minimal relay (pty read, parse, publish), same window, p99", "peer_value": p(relay_frame_ms, 99),
        "ratio": p(frame_ms, 99) / p(relay_frame_ms, 99), "target": "<= 1", "command": COMMAND,
        "notes": (f"frame written on the pty -> /muscle/contraction received in another process, "
                  f"{len(frame_ms)} frames at 9600 baud; p50 {p(frame_ms, 50):.3f} ms, relay p50 "
                  f"{p(relay_frame_ms, 50):.3f} ms; driver-internal read->publish p99 {lat['internal_p99_ms']} ms "
                  f"(its diagnostics); at 115200 baud ({len(fast['frame_latency_ms'])} frames) p99 "
                  f"{p(fast['frame_latency_ms'], 99):.3f} ms, relay {p(fast['relay_frame_latency_ms'], 99):.3f} ms; "
                  f"raw pty in one process (no ROS) p50 {p(raw, 50):.3f} / p99 {p(raw, 99):.3f} ms"),
    })
    setpoint_ms, relay_setpoint_ms = lat["setpoint_latency_ms"], lat["relay_setpoint_latency_ms"]
    rows.append({
        "name": "driver_setpoint_latency_p99_ms",
        "value": p(setpoint_ms, 99), "unit": "ms",
        "peer": "minimal relay (setpoint taken, tap written), same window, p99",
        "peer_value": p(relay_setpoint_ms, 99),
        "ratio": p(setpoint_ms, 99) / p(relay_setpoint_ms, 99), "target": "<= 1", "command": COMMAND,
        "notes": (f"/muscle/pressure_setpoint published -> T### read on the pty, {len(setpoint_ms)} of "
                  f"{lat['setpoints']} setpoints answered; p50 {p(setpoint_ms, 50):.3f} ms, relay p50 "
                  f"{p(relay_setpoint_ms, 50):.3f} ms ({len(relay_setpoint_ms)} answered); driver-internal "
                  f"callback->write p99 {lat['internal_command_p99_ms']} ms (its diagnostics)"),
    })
    rows.append({
        "name": "driver_codec_frames_per_s",
        "value": parser_rate, "unit": "frames/s",
        "peer": "bare regex findall over the same bytes", "peer_value": regex_rate,
        "ratio": parser_rate / regex_rate, "command": COMMAND,
        "notes": ("FrameParser.feed with one 17-byte frame per call (validation, counters, resync); "
                  f"the line limit at 115200 baud is {115200 / 170:.0f} frames/s"),
    })
    return rows


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] != "relay":
        sys.exit(f"usage: {sys.argv[0]} relay PORT")
    sys.exit(relay(sys.argv[2]))
