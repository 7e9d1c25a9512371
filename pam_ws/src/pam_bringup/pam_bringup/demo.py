"""`pam demo [--duration S] [--out DIR]`: sim + tracker + recorder, then the report (`make demo`).

Starts, each as a child process in its own process group (logs in DIR/*.log):
the recorder (``pam run pam_bag recorder -o DIR/run.mcap -a``) first, so it is
listening when the others start, then ``pam run pam_sim sim`` and
``pam run pam_controller tracker -p reference:=sine``. It runs them for the duration with a
progress line, stops the tracker and the sim (SIGINT, then SIGKILL after a
grace period), the recorder last so it finishes the file cleanly, writes
DIR/report.png with ``pam report`` and prints where the files are and the RMS
tracking error. Every process it started is stopped, also on Ctrl-C or SIGTERM,
and when one of them dies early (its log tail is shown). DIR defaults to
``runs/<UTC timestamp>/`` under the repository (``$PAM_REPO``, else the
current directory).
"""
from __future__ import annotations

import argparse
import datetime as dt
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

STOP_GRACE = 10.0  # s a child gets to exit after SIGINT before SIGKILL


@dataclass
class ChildSpec:
    """A child process to run: a label (log file name) and its argv."""

    name: str
    argv: list[str]
    ready_text: str = ""  # wait for this line in its log before starting the next child


def pam_command(*args: str) -> list[str]:
    """argv running ``pam ARGS`` with the interpreter that runs this demo."""
    return [sys.executable, "-m", "pam_bringup.cli", *args]


def default_children(bag_path: Path, bridge_port: int | None = None) -> list[ChildSpec]:
    """Recorder, sim, tracker; with ``bridge_port``, the Foxglove bridge first (``pam bridge``)."""
    bridge = []
    if bridge_port is not None:
        bridge = [ChildSpec("bridge", pam_command("bridge", "--port", str(bridge_port)),
                            ready_text="listening on")]
    return bridge + [
        ChildSpec("recorder", pam_command("run", "pam_bag", "recorder", "-o", str(bag_path), "-a"),
                  ready_text="recording to"),
        ChildSpec("sim", pam_command("run", "pam_sim", "sim")),
        # the tracker holds where it finds the arm by default: the demo asks for the sine
        ChildSpec("tracker", pam_command("run", "pam_controller", "tracker", "--ros-args",
                                         "-p", "reference:=sine")),
    ]


class Child:
    """One started child: its own process group, output to a log file."""

    def __init__(self, spec: ChildSpec, log_dir: Path):
        self.spec = spec
        self.log_path = log_dir / f"{spec.name}.log"
        self._log = open(self.log_path, "wb")
        self.popen = subprocess.Popen(spec.argv, stdout=self._log, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, start_new_session=True)

    def alive(self) -> bool:
        return self.popen.poll() is None

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def tail(self, lines: int = 15) -> str:
        return "\n".join(self.output().splitlines()[-lines:])

    def wait_for_output(self, text: str, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.output():
                return True
            if not self.alive():
                return False
            time.sleep(0.05)
        return text in self.output()

    def stop(self, grace: float = STOP_GRACE) -> int:
        """SIGINT the group, wait ``grace`` s, then SIGKILL it; returns the exit code."""
        if self.alive():
            self._signal(signal.SIGINT)
            try:
                self.popen.wait(grace)
            except subprocess.TimeoutExpired:
                self._signal(signal.SIGKILL)
                self.popen.wait(5)
        self._signal(signal.SIGKILL)  # anything the child left behind in its group
        self._log.close()
        return self.popen.returncode

    def _signal(self, signum) -> None:
        try:
            os.killpg(self.popen.pid, signum)
        except ProcessLookupError:
            pass


class DemoInterrupted(Exception):
    pass


def check_alive(children: list[Child]) -> None:
    """Raise RuntimeError naming the first child that has exited (with its log tail)."""
    dead = next((c for c in children if not c.alive()), None)
    if dead is not None:
        raise RuntimeError(f"{dead.spec.name} exited early with code {dead.popen.returncode}:\n{dead.tail()}")


def default_out_dir() -> Path:
    repo = Path(os.environ.get("PAM_REPO", os.getcwd()))
    stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return repo / "runs" / stamp


# The clock starts once the recorder sees the reference: node start-up is not part of the run.
RUN_STARTED = ("recorder", "subscribed to /tracker/reference")


def run_demo(duration: float, out_dir: Path, children: list[ChildSpec] | None = None,
             settle: float | None = None, progress=None, start_timeout: float = 30.0) -> int:
    """Run the demo; returns the exit code (0 ok, 1 a child failed or no report, 130 interrupted).

    ``duration`` counts from when the recorder has subscribed to the reference
    (or ``start_timeout`` s after the start, with a warning, if it never does).
    """
    from pam_bag.report import DEFAULT_SETTLE, REFERENCE_TOPIC, ReportError, write_report
    from pam_bag.reading import BagError

    settle = DEFAULT_SETTLE if settle is None else settle
    out_dir.mkdir(parents=True, exist_ok=True)
    bag_path = out_dir / "run.mcap"
    specs = children if children is not None else default_children(bag_path)
    progress = progress or (lambda text: print(f"\r{text}\033[K", end="", flush=True))
    started: list[Child] = []
    code = 0

    def on_signal(signum, _frame):
        raise DemoInterrupted(signal.Signals(signum).name)
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        for spec in specs:
            child = Child(spec, out_dir)
            started.append(child)
            if spec.ready_text and not child.wait_for_output(spec.ready_text, start_timeout):
                raise RuntimeError(f"{spec.name} did not start (waited for {spec.ready_text!r}):\n{child.tail()}")
        watched = next((c for c in started if c.spec.name == RUN_STARTED[0]), None)
        deadline = time.monotonic() + start_timeout
        while watched is not None and RUN_STARTED[1] not in watched.output():
            check_alive(started)
            if time.monotonic() > deadline:
                print(f"[demo] warning: no {REFERENCE_TOPIC} seen after {start_timeout:g} s; running anyway",
                      file=sys.stderr, flush=True)
                break
            progress(f"[demo] waiting for the nodes to come up ({time.monotonic() - deadline + start_timeout:.0f} s)")
            time.sleep(0.2)
        t0 = time.monotonic()
        while (elapsed := time.monotonic() - t0) < duration:
            check_alive(started)
            size = bag_path.stat().st_size if bag_path.exists() else 0
            progress(f"[demo] {elapsed:5.1f}/{duration:g} s  recording {bag_path} ({size / 1024:.0f} KiB)")
            time.sleep(0.5)
        progress(f"[demo] {duration:g}/{duration:g} s  stopping")
        print(flush=True)
    except DemoInterrupted as exc:
        print(f"\n[demo] {exc}: stopping everything", file=sys.stderr, flush=True)
        code = 130
    except (RuntimeError, OSError) as exc:
        print(f"\n[demo] error: {exc}", file=sys.stderr, flush=True)
        code = 1
    finally:
        # Ignore further Ctrl-C while children stop: stopping must finish.
        for s in previous:
            signal.signal(s, signal.SIG_IGN)
        # Recorder last: the others first, in reverse start order, recorder (started first) at the end.
        for child in reversed(started):
            child.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
    if code == 130:
        return code
    try:
        png, metrics = write_report(bag_path, out_dir / "report.png", settle)
    except (BagError, ReportError) as exc:
        print(f"[demo] no report: {exc}", file=sys.stderr)
        return 1
    print(f"[demo] recording: {bag_path}")
    print(f"[demo] report:    {png}")
    print(f"[demo] logs:      {out_dir}/*.log")
    print(f"[demo] tracking error after {metrics.settle:g} s: RMS {metrics.rms_error * 1e3:.3f} mm, "
          f"max {metrics.max_error * 1e3:.3f} mm")
    return code


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="pam demo", description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, metavar="S", help="run time, s (default 20)")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="output directory (default runs/<UTC timestamp>/ under the repository)")
    parser.add_argument("--settle", type=float, default=None, metavar="S",
                        help="start-up time left out of the RMS error (default: pam report's)")
    parser.add_argument("--bridge", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                        help="also run the Foxglove bridge (`pam bridge`) on PORT (default 8765) "
                             "to watch live")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if not args.duration > 0:
        parser.error("--duration must be positive")
    if args.bridge is not None and not 0 < args.bridge <= 65535:
        parser.error("--bridge PORT must be 1..65535")
    out_dir = args.out or default_out_dir()
    print(f"[demo] sim + tracker + recorder for {args.duration:g} s; output in {out_dir}", flush=True)
    if args.bridge is not None:
        from pam_bringup.bridge.cli import layout_path

        print(f"[demo] watch live: Foxglove, Open connection, ws://localhost:{args.bridge}; "
              f"layout {layout_path()}", flush=True)
    children = None if args.bridge is None else default_children(out_dir / "run.mcap", args.bridge)
    return run_demo(args.duration, out_dir, children=children, settle=args.settle)


if __name__ == "__main__":
    sys.exit(main())
