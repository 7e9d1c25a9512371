"""
`pam demo [--duration S] [--out DIR] [--namespace NS] [--bridge [PORT]]`: the simulated rig.

Starts, each as a child process in its own process group (logs in DIR/*.log):
the recorder (``pam run pam_bag recorder -o DIR/run.mcap -a``) first, so it is
listening when the others start, then ``pam run pam_sim sim`` and
``pam run pam_controller tracker`` (``reference:=sine``; under ``/NS`` with
``--namespace``). It runs them for the duration with a progress bar (on a
terminal; plain lines every 5 s in a pipe or a log), stops
the tracker and the sim (SIGINT, then SIGKILL after a grace period), the
recorder last so it finishes the file cleanly, writes DIR/report.png with
``pam report`` and prints where the files are and the RMS tracking error.
Every process it started is stopped, also on Ctrl-C or SIGTERM, and when one
of them dies early (its log tail is shown). DIR defaults to
``runs/<UTC timestamp>/`` under the repository (``$PAM_REPO``, else the current
directory); a DIR that already holds a run is refused, and a run whose
recording failed reports no figures and exits 1. With ``--bridge [PORT]`` the
Foxglove bridge (``pam bridge``) starts first, to watch the run live.
"""
from __future__ import annotations

import argparse
import datetime as dt
import os
import signal
import sys
import time
from pathlib import Path

from pam_bag.reading import BagError
from pam_bridge.hints import layout_path
from pam_bridge.settings import BridgeSettings
from pam_bringup.children import Child, ChildSpec, pam_command  # noqa: F401 (ChildSpec: API)
from pam_bringup.graph import absolute_node_name
from pam_bringup.progress import Progress
from pam_core.settings import spec_of

RUN_FILES = ("run.mcap", "report.png", "recorder.log", "sim.log", "tracker.log")


def namespace_arguments(namespace: str) -> list[str]:
    """Return the ROS arguments that put a node under ``namespace`` ('' or '/': none)."""
    if namespace in ("", "/"):
        return []
    return ["-r", f"__ns:={absolute_node_name(namespace)}"]


def default_children(bag_path: Path, bridge_port: int | None = None,
                     namespace: str = "") -> list[ChildSpec]:
    """Return the recorder, sim and tracker; with ``bridge_port``, the Foxglove bridge first."""
    ns = namespace_arguments(namespace)
    bridge = []
    if bridge_port is not None:
        bridge = [ChildSpec("bridge", pam_command("bridge", "--port", str(bridge_port)),
                            ready_text="listening on")]
    return bridge + [
        ChildSpec("recorder", pam_command("run", "pam_bag", "recorder", "-o", str(bag_path),
                                          "-a"), ready_text="recording to"),
        ChildSpec("sim", pam_command("run", "pam_sim", "sim", "--ros-args", *ns)),
        ChildSpec("tracker", pam_command("run", "pam_controller", "tracker", "--ros-args", *ns,
                                         "-p", "reference:=sine")),
    ]


class DemoInterrupted(Exception):
    pass


def check_alive(children: list[Child]) -> None:
    """Raise RuntimeError naming the first child that has exited (with its log tail)."""
    dead = next((c for c in children if not c.alive()), None)
    if dead is not None:
        raise RuntimeError(f"{dead.spec.name} exited early with code "
                           f"{dead.popen.returncode}:\n{dead.tail()}")


def default_out_dir() -> Path:
    """Return ``runs/<UTC timestamp>`` under the repository."""
    repo = Path(os.environ.get("PAM_REPO", os.getcwd()))
    stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    return repo / "runs" / stamp


def existing_run(out_dir: Path) -> list[str]:
    """Return the files of an earlier run in ``out_dir`` (empty if there are none)."""
    return [name for name in RUN_FILES if (out_dir / name).exists()]


def reference_topic(namespace: str) -> str:
    """Return the tracker's reference topic under ``namespace``."""
    prefix = "" if namespace in ("", "/") else absolute_node_name(namespace)
    return f"{prefix}/tracker/reference"


def _end(bar: Progress | None) -> None:
    """End a bar before an error line, so the line starts on its own."""
    if bar is not None:
        bar.close()


def run_demo(duration: float, out_dir: Path, children: list[ChildSpec] | None = None,
             settle: float | None = None, progress=None, start_timeout: float = 30.0,
             namespace: str = "") -> int:
    """
    Run the demo; return the exit code (0 ok, 1 failed or refused, 130 interrupted).

    ``duration`` counts from when the recorder has subscribed to the reference
    (or ``start_timeout`` s after the start, with a warning, if it never does).
    ``progress(elapsed_s, note)`` is told how far the run is (default: a bar on
    a terminal, a line every 5 s otherwise).
    """
    # the report (numpy, the MCAP decoder): 0.15 s to import, which `--help` and `pam rig` skip
    from pam_bag.report import DEFAULT_SETTLE, ReportError, write_report

    earlier = existing_run(out_dir)
    if earlier:
        print(f"[demo] error: {out_dir} already holds a run ({', '.join(earlier)}); "
              "pass another --out or remove it", file=sys.stderr, flush=True)
        return 1
    settle = DEFAULT_SETTLE if settle is None else settle
    out_dir.mkdir(parents=True, exist_ok=True)
    bag_path = out_dir / "run.mcap"
    specs = children if children is not None else default_children(bag_path,
                                                                   namespace=namespace)
    started: list[Child] = []
    bar = None
    code = 0
    started_text = f"subscribed to {reference_topic(namespace)}"

    def on_signal(signum, _frame):
        raise DemoInterrupted(signal.Signals(signum).name)
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        for spec in specs:
            child = Child(spec, out_dir / f"{spec.name}.log")
            started.append(child)
            if spec.ready_text and not child.wait_for_output(spec.ready_text, start_timeout):
                raise RuntimeError(f"{spec.name} did not start (waited for "
                                   f"{spec.ready_text!r}):\n{child.tail()}")
        # The clock starts once the recorder sees the reference: start-up is not in the run.
        watched = next((c for c in started if c.spec.name == "recorder"), None)
        deadline = time.monotonic() + start_timeout
        print("[demo] waiting for the nodes to come up", flush=True)
        while watched is not None and started_text not in watched.output():
            check_alive(started)
            if time.monotonic() > deadline:
                print(f"[demo] warning: no {reference_topic(namespace)} seen after "
                      f"{start_timeout:g} s; running anyway", file=sys.stderr, flush=True)
                break
            time.sleep(0.2)
        if progress is None:
            bar = Progress(duration, "[demo] running", "s")
            progress = bar.update_to
        t0 = time.monotonic()
        while (elapsed := time.monotonic() - t0) < duration:
            check_alive(started)
            size = bag_path.stat().st_size if bag_path.exists() else 0
            progress(elapsed, f"recording {size / 1024:.0f} KiB")
            time.sleep(0.5)
        progress(duration, "stopping")
        if bar is not None:
            bar.close("stopping")
    except DemoInterrupted as exc:
        _end(bar)
        print(f"[demo] {exc}: stopping everything", file=sys.stderr, flush=True)
        code = 130
    except (RuntimeError, OSError) as exc:
        _end(bar)
        print(f"[demo] error: {exc}", file=sys.stderr, flush=True)
        code = 1
    finally:
        # Ignore further Ctrl-C while children stop: stopping must finish.
        for s in previous:
            signal.signal(s, signal.SIG_IGN)
        # The others first, in reverse start order; the recorder (started first) at the end.
        codes = {child.spec.name: child.stop() for child in reversed(started)}
        for s, handler in previous.items():
            signal.signal(s, handler)
    if code:
        return code
    recorder = next((c for c in started if c.spec.name == "recorder"), None)
    if recorder is not None and codes.get("recorder") != 0:
        print(f"[demo] recording failed (recorder exit code {codes['recorder']}): "
              f"{recorder.last_error()}", file=sys.stderr, flush=True)
        return 1
    try:
        png, metrics = write_report(bag_path, out_dir / "report.png", settle,
                                    namespace=namespace)
    except (BagError, ReportError) as exc:
        print(f"[demo] no report: {exc}", file=sys.stderr)
        return 1
    print(f"[demo] recording: {bag_path}")
    print(f"[demo] report:    {png}")
    print(f"[demo] logs:      {out_dir}/*.log")
    print(f"[demo] tracking error after {metrics.settle:g} s: RMS "
          f"{metrics.rms_error * 1e3:.3f} mm, max {metrics.max_error * 1e3:.3f} mm")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run `pam demo`."""
    parser = argparse.ArgumentParser(prog="pam demo",
                                     description=__doc__.strip().splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, metavar="S",
                        help="run time, s (default 20)")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="output directory, not one holding a run already "
                             "(default runs/<UTC timestamp>/ under the repository)")
    parser.add_argument("--settle", type=float, default=None, metavar="S",
                        help="start-up time left out of the RMS error (default: pam report's)")
    parser.add_argument("--namespace", default="", metavar="NS",
                        help="run sim and tracker under /NS (e.g. left: /left/joint_states)")
    port = spec_of(BridgeSettings, "port").default
    parser.add_argument("--bridge", type=int, nargs="?", const=port, default=None, metavar="PORT",
                        help=f"also run the Foxglove bridge (`pam bridge`) on PORT (default "
                             f"{port}) to watch live")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if not args.duration > 0:
        parser.error("--duration must be positive")
    if args.bridge is not None and not 0 < args.bridge <= 65535:
        parser.error("--bridge PORT must be 1..65535")
    try:
        namespace_arguments(args.namespace)
    except ValueError as exc:
        parser.error(f"--namespace: {exc}")
    out_dir = args.out or default_out_dir()
    print(f"[demo] sim + tracker + recorder for {args.duration:g} s; output in {out_dir}",
          flush=True)
    if args.bridge is not None:
        print(f"[demo] watch live: Foxglove, Open connection, ws://localhost:{args.bridge}; "
              f"layout {layout_path()}", flush=True)
    children = default_children(out_dir / "run.mcap", args.bridge, args.namespace)
    return run_demo(args.duration, out_dir, children=children, settle=args.settle,
                    namespace=args.namespace)


if __name__ == "__main__":
    sys.exit(main())
