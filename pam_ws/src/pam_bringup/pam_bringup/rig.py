"""
`pam rig --port PORT`: the serial driver + the tracker on the real rig, as rig.launch.py.

    pam rig --port PORT [--baud B] [--params-file F]... [--reference hold|sine|...]
            [--record DIR] [--namespace NS]

Starts ``pam run pam_driver driver`` and ``pam run pam_controller tracker``
(and with ``--record`` the recorder, first, writing DIR/run.mcap), each in its
own process group, their output prefixed with their names. Parameters: the
shipped config/rig.yaml, then each ``--params-file`` in order, then what the
command line says: the driver's ``port`` and ``baud``, and for the tracker the
values that baud implies, ``sensor_rate`` (the frames the line carries) and
``latency`` (a frame's and a command's time on the line plus the host's
allowance), both from ``pam_core.driver.codec.link_figures`` as in rig.launch.py.
Without ``--baud`` the baud rate comes from the params files (rig.yaml: 9600).

Ctrl-C (or SIGTERM) stops it safely: SIGINT to the tracker first (no new
setpoints), then to the driver, whose shutdown ramps the valve down and sends
the safe state ``V``, then the recorder, waiting for each. Exit codes: 0
stopped cleanly, 1 a node failed at start or on the way (its error line is
shown) or the driver could not send the safe state, 2 usage error.
"""
from __future__ import annotations

import argparse
import math
import os
import signal
import stat
import sys
import tempfile
import threading
import time
from pathlib import Path

import yaml
from ament_index_python.packages import get_package_share_directory

from pam_bringup.children import Child, ChildSpec, pam_command
from pam_bringup.demo import existing_run, namespace_arguments
from pam_core.driver import codec

START_TIMEOUT = 30.0   # s for each node to come up
SAFE_STATE_SENT = "safe state V sent"
SAFE_STATE_FAILED = ("V could not be sent", "V not sent")


class RigError(RuntimeError):
    """The rig cannot be started or did not stop safely; one line says why."""


# ---------------------------------------------------------------- pure parts

def tracker_link_parameters(baud: float) -> dict[str, float]:
    """
    Return the tracker parameters a serial link implies: ``sensor_rate`` (Hz), ``latency`` (s).

    From ``pam_core.driver.codec.link_figures``, their one source; rig.launch.py
    passes the same.

    Raises
    ------
    RigError
        For a baud rate the codec refuses.

    """
    try:
        sensor_rate, latency = codec.link_figures(baud)
    except (ValueError, codec.ProtocolError) as exc:
        raise RigError(f"baud {baud!r}: {exc}") from None
    return {"sensor_rate": sensor_rate, "latency": latency}


def configured_baud(paths, namespace: str = "") -> int:
    """Return the driver's baud rate the params files give (rig.yaml: 9600; later files win)."""
    values = file_values(paths, "driver", namespace)
    if "baud" not in values:
        raise RigError(f"no driver baud in {', '.join(map(str, paths))}: pass --baud")
    return _baud(str(values["baud"]))


def node_section(document, node: str, namespace: str) -> dict:
    """
    Return the ``ros__parameters`` a params file gives ``node`` under ``namespace``.

    The keys rcl matches, merged in its order of precedence: ``/**``, ``/**/node``,
    then ``node`` (without a namespace), ``/node`` or ``/ns/node``.
    """
    if not isinstance(document, dict):
        return {}
    ns = namespace_arguments(namespace)
    full = (ns[1].split(":=", 1)[1] if ns else "") + f"/{node}"
    merged: dict = {}
    keys = ["/**", f"/**/{node}"] + ([node] if not ns else []) + [full]
    for key in keys:
        section = document.get(key)
        if isinstance(section, dict) and isinstance(section.get("ros__parameters"), dict):
            merged.update(section["ros__parameters"])
    return merged


def namespaced_document(document: dict, namespace: str) -> dict:
    """
    Return a params-file document whose plain node keys (``driver:``) apply under ``namespace``.

    rcl reads a key without a leading ``/`` as a node at the root, so rig.yaml's
    ``driver:`` would not reach ``/left/driver``; the key becomes ``/left/driver``.
    Keys that already name a namespace or a wildcard (``/ns/node``, ``/**``) stay.
    """
    ns = namespace_arguments(namespace)
    if not ns:
        return document
    prefix = ns[1].split(":=", 1)[1]
    return {(key if str(key).startswith("/") else f"{prefix}/{key}"): value
            for key, value in document.items()}


def namespaced_files(paths, namespace: str, out_dir: Path) -> list[str]:
    """Return params files that apply under ``namespace``: rewritten copies in ``out_dir``."""
    if not namespace_arguments(namespace):
        return [str(p) for p in paths]
    written = []
    for index, path in enumerate(paths):
        with open(path, encoding="utf-8") as handle:
            document = namespaced_document(yaml.safe_load(handle), namespace)
        target = out_dir / f"{index}-{Path(path).name}"
        target.write_text(yaml.safe_dump(document, sort_keys=False))
        written.append(str(target))
    return written


def file_values(paths, node: str, namespace: str) -> dict:
    """Return what the params files, in order, set for ``node`` (later files win)."""
    values: dict = {}
    for path in paths:
        with open(path, encoding="utf-8") as handle:
            document = yaml.safe_load(handle)
        if isinstance(document, dict):
            values.update(node_section(namespaced_document(document, namespace), node, namespace))
    return values


def rig_children(port: str, baud: int, params_files: list[str], reference: str | None,
                 namespace: str, record_dir: Path | None) -> list[ChildSpec]:
    """Return the recorder (with ``record_dir``), driver and tracker, in start order."""
    common = [*namespace_arguments(namespace)]
    for path in params_files:
        common += ["--params-file", str(path)]
    driver = ["--ros-args", *common, "-p", f"port:={port}", "-p", f"baud:={baud}"]
    tracker = ["--ros-args", *common]
    for name, value in tracker_link_parameters(baud).items():
        tracker += ["-p", f"{name}:={value!r}"]
    if reference:
        tracker += ["-p", f"reference:={reference}"]
    children = []
    if record_dir is not None:
        children.append(ChildSpec("recorder", pam_command(
            "run", "pam_bag", "recorder", "-o", str(record_dir / "run.mcap"), "-a"),
            ready_text="recording to"))
    children.append(ChildSpec("driver", pam_command("run", "pam_driver", "driver", *driver),
                              ready_text=f"serial port {port} open"))
    children.append(ChildSpec("tracker", pam_command("run", "pam_controller", "tracker",
                                                     *tracker), ready_text="ready"))
    return children


def check_port(port: str) -> None:
    """
    Raise RigError when ``port`` is not a serial port this user can open for reading and writing.

    A regular file, a directory or a device that is not a terminal (``/dev/null``) is
    refused here, at once: the driver would take it for an unplugged port and retry.
    """
    if not os.path.exists(port):
        raise RigError(f"serial port {port} does not exist (the PIC's USB-serial adapter: "
                       "ls -l /dev/serial/by-id/)")
    if not os.access(port, os.R_OK | os.W_OK):
        raise RigError(f"no permission to open {port}: add yourself to its group "
                       "(sudo usermod -aG dialout $USER), then log in again")
    mode = os.stat(port).st_mode
    if not stat.S_ISCHR(mode):
        kind = "a directory" if stat.S_ISDIR(mode) else \
            "a regular file" if stat.S_ISREG(mode) else "not a device"
        raise RigError(f"{port} is {kind}, not a serial port (the PIC's USB-serial adapter: "
                       "ls -l /dev/serial/by-id/)")
    try:  # non-blocking: a port without carrier must not hold us
        fd = os.open(port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    except OSError as exc:
        raise RigError(f"cannot open {port}: {exc.strerror}") from None
    try:
        if not os.isatty(fd):
            raise RigError(f"{port} is a device but not a terminal, so not a serial port "
                           "(the PIC's USB-serial adapter: ls -l /dev/serial/by-id/)")
    finally:
        os.close(fd)


def shipped_rig_yaml() -> str:
    """Return the path of the installed config/rig.yaml."""
    return os.path.join(get_package_share_directory("pam_bringup"), "config", "rig.yaml")


# ---------------------------------------------------------------- running

class Rig:
    """The started children, stopped in the safe order."""

    def __init__(self, specs: list[ChildSpec], record_dir: Path | None, say):
        self.specs = specs
        self.record_dir = record_dir
        self.say = say
        self.children: dict[str, Child] = {}
        self._print_lock = threading.Lock()

    def _printer(self, name: str):
        width = max(len(spec.name) for spec in self.specs)

        def on_line(line: str) -> None:
            line = line.removeprefix(f"[{name}] ")   # the recorder names itself already
            with self._print_lock:
                print(f"[{name}]{' ' * (width - len(name))} {line}", flush=True)
        return on_line

    def start(self, timeout: float) -> None:
        """Start each child and wait for its ready line; RigError if one fails."""
        for spec in self.specs:
            log = self.record_dir / f"{spec.name}.log" if self.record_dir else None
            child = Child(spec, log, on_line=self._printer(spec.name))
            self.children[spec.name] = child
            if child.wait_for_output(spec.ready_text, timeout):
                continue
            if not child.alive():
                raise RigError(f"{spec.name} exited at start with code {child.popen.returncode}: "
                               f"{child.last_error()}")
            if spec.name == "tracker":  # up but quiet about it: go on, and say so
                self.say(f"warning: the tracker did not print {spec.ready_text!r} within "
                         f"{timeout:g} s; going on")
                continue
            raise RigError(f"{spec.name} did not come up within {timeout:g} s: "
                           f"{child.last_error()}")

    def first_dead(self) -> Child | None:
        """Return a child that has exited, if any."""
        return next((c for c in self.children.values() if not c.alive()), None)

    def stop(self) -> dict[str, int]:
        """Stop the tracker, then the driver (its safe-state ramp), then the recorder."""
        codes = {}
        for name in ("tracker", "driver", "recorder"):
            child = self.children.get(name)
            if child is not None:
                if child.alive():
                    self.say(f"stopping the {name}")
                codes[name] = child.stop()
        return codes

    def safe_state_line(self) -> str:
        """Return the driver's shutdown line ('' if it printed none)."""
        driver = self.children.get("driver")
        if driver is None:
            return ""
        lines = [ln for ln in driver.output().splitlines() if "shutdown:" in ln]
        return lines[-1].strip() if lines else ""


class Stop(Exception):
    pass


def run_rig(specs: list[ChildSpec], record_dir: Path | None = None,
            start_timeout: float = START_TIMEOUT, say=None) -> int:
    """Run the rig until SIGINT/SIGTERM or a child's exit; return the exit code."""
    say = say or (lambda text: print(f"[rig] {text}", flush=True))

    def on_signal(signum, _frame):
        raise Stop(signal.Signals(signum).name)
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    rig = Rig(specs, record_dir, say)
    code = 0
    try:
        rig.start(start_timeout)
        say("running; Ctrl-C stops the tracker, then the driver (valve to the safe state)")
        while True:
            dead = rig.first_dead()
            if dead is not None:
                raise RigError(f"{dead.spec.name} exited with code {dead.popen.returncode}: "
                               f"{dead.last_error()}")
            time.sleep(0.2)
    except Stop as exc:
        say(f"{exc}: stopping")
    except (RigError, OSError) as exc:
        print(f"pam rig: {exc}", file=sys.stderr, flush=True)
        code = 1
    finally:
        def already_stopping(signum, _frame):
            say(f"{signal.Signals(signum).name}: already stopping")
        for s in previous:
            signal.signal(s, already_stopping)
        codes = rig.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
    shutdown = rig.safe_state_line()
    driver = rig.children.get("driver")
    if driver is not None and driver.spec.ready_text in driver.output():  # it had the port
        if any(text in shutdown for text in SAFE_STATE_FAILED) or \
                (SAFE_STATE_SENT not in shutdown and codes.get("driver") not in (0, None)):
            print(f"pam rig: the driver did not confirm the safe state: "
                  f"{shutdown or driver.last_error()}", file=sys.stderr,
                  flush=True)
            code = 1
        elif SAFE_STATE_SENT in shutdown:
            say("stopped: the driver sent the safe state (V)")
    failed = {name: c for name, c in codes.items() if c not in (0, None)}
    if failed and code == 0:
        say("exit codes: " + ", ".join(f"{name} {c}" for name, c in failed.items()))
        code = 1
    return code


# ---------------------------------------------------------------- command line

def _baud(text: str) -> int:
    value = float(text)
    if not (math.isfinite(value) and value > 0 and value.is_integer()):
        raise argparse.ArgumentTypeError(f"must be a positive whole number, got {text}")
    return int(value)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pam rig", description=__doc__.strip().splitlines()[0])
    parser.add_argument("--port", required=True,
                        help="the PIC's serial port, e.g. /dev/serial/by-id/usb-FTDI_...")
    parser.add_argument("--baud", type=_baud, default=None,
                        help="serial baud rate (default: the params files', rig.yaml: 9600)")
    parser.add_argument("--params-file", action="append", default=[], metavar="F",
                        help="ROS parameter file loaded after the shipped rig.yaml "
                             "(may be given several times, later files win)")
    parser.add_argument("--reference", default=None,
                        help="the tracker's reference: hold, sine, triangle, csv, ... "
                             "(default: the params files', else the tracker's)")
    parser.add_argument("--record", type=Path, default=None, metavar="DIR",
                        help="also record every topic to DIR/run.mcap (logs in DIR/*.log)")
    parser.add_argument("--namespace", default="", metavar="NS",
                        help="run driver and tracker under /NS (e.g. left)")
    parser.add_argument("--start-timeout", type=float, default=START_TIMEOUT, metavar="S",
                        help=f"seconds each node gets to come up (default {START_TIMEOUT:g})")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run `pam rig`."""
    parser = build_parser()
    try:
        args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    try:
        namespace_arguments(args.namespace)
    except ValueError as exc:
        print(f"pam rig: --namespace: {exc}", file=sys.stderr)
        return 2
    try:  # first: a wrong port is the likeliest mistake, and it is said within a second
        check_port(args.port)
    except RigError as exc:
        print(f"pam rig: {exc}", file=sys.stderr)
        return 1
    # node_main brings rclpy: 0.1-0.2 s to import, which `--help` and a wrong port do not wait for
    from pam_ros.node_main import ParameterError, check_params_file

    try:
        files = [shipped_rig_yaml(), *args.params_file]
        for path in args.params_file:
            check_params_file(path)
        baud = args.baud if args.baud is not None else configured_baud(files, args.namespace)
        if args.record is not None:
            earlier = existing_run(args.record)
            if earlier:
                raise RigError(f"{args.record} already holds a run ({', '.join(earlier)}); "
                               "pass another --record or remove it")
            args.record.mkdir(parents=True, exist_ok=True)
        link = tracker_link_parameters(baud)
        tracker_file = file_values(files, "tracker", args.namespace)
    except (ParameterError, RigError, argparse.ArgumentTypeError, OSError) as exc:
        print(f"pam rig: {exc}", file=sys.stderr)
        return 1
    print(f"[rig] driver on {args.port} at {baud} baud: {link['sensor_rate']:.1f} frames/s; the "
          f"tracker designs for sensor_rate {link['sensor_rate']:.2f} Hz, latency "
          f"{link['latency'] * 1e3:.1f} ms", flush=True)
    for name, value in link.items():
        given = tracker_file.get(name)
        if isinstance(given, (int, float)) and not math.isclose(given, value, rel_tol=1e-3):
            print(f"[rig] note: the params files' tracker {name} {given:g} is replaced by "
                  f"{value:.4g} (what {baud} baud implies)", flush=True)
    with tempfile.TemporaryDirectory(prefix="pam_rig_") as scratch:
        specs = rig_children(args.port, baud, namespaced_files(files, args.namespace,
                                                               Path(scratch)),
                             args.reference, args.namespace, args.record)
        return run_rig(specs, args.record, args.start_timeout)


if __name__ == "__main__":
    sys.exit(main())
