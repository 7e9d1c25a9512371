"""
`pam identify run -o DIR`, `pam identify fit DIR -o FILE.yaml`: a parameter set for your rig.

``run`` excites the rig through the ordinary topics: it publishes the schedule of
``pam_model.excitation`` on ``muscle/pressure_setpoint`` (sensor_msgs/FluidPressure,
stamped) and watches ``joint_states``, so it runs the same against ``pam_sim sim``,
``virtual_pic`` + ``driver`` and the rig. The project's recorder (``pam run pam_bag
recorder``) writes the bag directory DIR/run (``metadata.yaml`` + ``run_0.mcap``, its
log DIR/recorder.log); DIR/experiment.yaml says what was run (schedule, payload, the
held-out part, how it ended). Safety: every setpoint is clamped to
``--max-pressure``; another publisher of the setpoint topic (a tracker) is refused
before anything is sent and ends the run if it appears later; no ``joint_states`` for
``--watchdog`` s, Ctrl-C or SIGTERM: 0 Pa is published, then the recording is finished
cleanly (exit 1 for the watchdog, 130 for a signal).

``fit`` reads one or more such directories (or any bag directory or MCAP file with the
two topics),
fits with ``pam_model.identification`` starting from ``--base`` (the set the driver
converted the recording with), writes FILE.yaml in the layout every node's
``params_file`` loads (the report as comments at its top), FILE.report.yaml (the report
as data) and prints the table; ``--plot DIR`` writes measured-vs-fitted figures.

This module is the command line and the fit; the experiment is ``identify_run``, the
reading of a recording ``identify_recording``, what both share ``identify_layout``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import sys
import time
from pathlib import Path

import yaml

from pam_bringup.identify_layout import IdentifyError
from pam_bringup.identify_recording import load_recording
from pam_bringup.identify_run import (
    DEFAULT_WATCHDOG,
    START_TIMEOUT,
    Interrupted,
    run_experiment,
)
from pam_model.excitation import DEFAULT_DURATION, DEFAULT_RATE
from pam_model.params import ParamsError, load_params


# --- fit ------------------------------------------------------------------------------


def fit_command(args) -> int:
    """
    Fit a parameter set to recorded runs: ``pam identify fit`` (module docstring).

    Parameters
    ----------
    args : argparse.Namespace
        The ``fit`` options (``build_parser``).

    Returns
    -------
    int
        0 (errors raise).

    Raises
    ------
    IdentifyError
        For a bad output path, base set or recording, or a recording the fit refuses.

    """
    # pam_model.identification: 0.55 s CPU (0.7-0.85 s wall) to import (scipy), which
    # `pam identify --help` and `pam identify run` skip
    from pam_model.identification import (
        RecordingError,
        fit,
        params_yaml,
        report_dict,
        report_table,
    )

    out = Path(args.output)
    if out.suffix not in (".yaml", ".yml"):
        raise IdentifyError(f"{out}: the output must be a .yaml file (params_file loads it)")
    report_path = out.with_name(out.stem + ".report.yaml")
    for target in (out, report_path):
        if target.exists() and not args.force:
            raise IdentifyError(f"{target} exists: nothing is overwritten (--force replaces it)")
    if not out.parent.is_dir():
        raise IdentifyError(f"{out.parent}: no such directory")
    try:
        base = load_params(args.base)
    except ParamsError as exc:
        raise IdentifyError(str(exc)) from None
    started = time.perf_counter()
    recordings = [
        load_recording(p, args.payload, args.allow_truncated)[0] for p in args.recordings
    ]
    read_s = time.perf_counter() - started
    print(
        f"[identify] read {sum(len(r.t) for r in recordings)} samples and "
        f"{sum(len(r.command) for r in recordings)} setpoints from {len(recordings)} recording(s) "
        f"in {read_s:.1f} s",
        flush=True,
    )
    stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    sources = ", ".join(str(p) for p in args.recordings)
    name = args.name or out.stem
    try:
        result = fit(
            recordings,
            base,
            name=name,
            description=f"Identified by pam identify fit from {sources} ({stamp}), "
            f"base {base.name}",
            log=lambda text: print(f"[identify] {text}", flush=True),
        )
    except RecordingError as exc:
        raise IdentifyError(str(exc)) from None
    table = report_table(result)
    header = (
        f"Parameter set identified by `pam identify fit` on {stamp}\nfrom {sources}; "
        f"base set {base.name}; fit took {result.seconds:.1f} s.\n"
        "Load it with params_file (sim, driver, tracker). Report (95 % intervals; 'no:\n"
        "default' quantities keep the base set's values, 'only combined' ones are known\n"
        "only through the ratios of their combination):\n\n" + table
    )
    report = report_dict(result)
    report.update(
        {
            "recordings": [str(p) for p in args.recordings],
            "base": base.name,
            "read_seconds": read_s,
            "params_file": str(out),
        }
    )
    params_text, report_text = params_yaml(result.params, header), yaml.safe_dump(
        report, sort_keys=False
    )
    out.write_text(params_text)
    report_path.write_text(report_text)
    print(table)
    print(f"[identify] wrote {out} and {report_path} (fit {result.seconds:.1f} s)")
    if args.plot:
        # matplotlib: 0.2-0.3 s CPU to import, which a fit without --plot skips
        from pam_bringup.identify_plots import write_plots

        for path in write_plots(result, recordings, Path(args.plot)):
            print(f"[identify] plot: {path}")
    return 0


# --- command line -----------------------------------------------------------------------


def _positive(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def _non_negative(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value >= 0.0):
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """
    Return the parser of ``pam identify`` and its ``run`` and ``fit`` verbs.

    Over 80 lines: one declaration per option with its help text, which reads best in one
    place.
    """
    parser = argparse.ArgumentParser(prog="pam identify", description=__doc__.splitlines()[0])
    verbs = parser.add_subparsers(dest="verb", required=True)
    run = verbs.add_parser(
        "run",
        help="excite the rig (or sim) and record it",
        description="Excitation experiment through muscle/pressure_setpoint and joint_states, "
        "recorded to the bag directory DIR/run. Stop the tracker first.",
    )
    run.add_argument(
        "-o", "--output", required=True, metavar="DIR", help="new (or empty) directory for the run"
    )
    run.add_argument(
        "--duration",
        type=_positive,
        default=DEFAULT_DURATION,
        metavar="S",
        help=f"length of the schedule, s (default {DEFAULT_DURATION:g}, at least 30)",
    )
    run.add_argument(
        "--max-pressure",
        type=_positive,
        default=6.0e5,
        metavar="PA",
        help="highest setpoint, Pa (default 6e5 = 6 bar, the muscle's rating)",
    )
    run.add_argument(
        "--rate",
        type=_positive,
        default=DEFAULT_RATE,
        metavar="HZ",
        help=f"setpoint rate, Hz (default {DEFAULT_RATE:g})",
    )
    run.add_argument(
        "--payload",
        type=_non_negative,
        default=0.0,
        metavar="KG",
        help="the known mass at the forearm tip during the run, kg (noted for the fit; default 0)",
    )
    run.add_argument(
        "--watchdog",
        type=_positive,
        default=DEFAULT_WATCHDOG,
        metavar="S",
        help="abort (0 Pa) after this long without joint_states, s "
        f"(default {DEFAULT_WATCHDOG:g})",
    )
    run.add_argument(
        "--start-timeout",
        type=_positive,
        default=START_TIMEOUT,
        metavar="S",
        help=f"wait this long for joint_states and the recorder, s (default {START_TIMEOUT:g})",
    )
    run.set_defaults(handler=run_experiment)
    fit_p = verbs.add_parser(
        "fit",
        help="fit a parameter set to recorded runs",
        description="Fit the model to one or more runs (directories from `pam identify run`, "
        "or bag directories or .mcap files with muscle/pressure_setpoint and joint_states).",
    )
    fit_p.add_argument(
        "recordings", nargs="+", metavar="DIR",
        help="run directories, bag directories or .mcap files"
    )
    fit_p.add_argument(
        "-o", "--output", required=True, metavar="FILE.yaml", help="the parameter set to write"
    )
    fit_p.add_argument("--plot", metavar="DIR", help="write measured-vs-fitted figures into DIR")
    fit_p.add_argument(
        "--base",
        default="rig_default",
        metavar="SET",
        help="starting set, and the one the driver converted the recording with "
        "(default rig_default)",
    )
    fit_p.add_argument(
        "--payload",
        type=_non_negative,
        default=None,
        metavar="KG",
        help="tip payload of every run, kg (default: as each run's experiment.yaml says, else 0)",
    )
    fit_p.add_argument("--name", default="", help="name of the set (default: the file's stem)")
    fit_p.add_argument(
        "--allow-truncated",
        action="store_true",
        help="fit what a recording cut short (no footer) holds",
    )
    fit_p.add_argument(
        "--force", action="store_true", help="replace FILE.yaml and FILE.report.yaml"
    )
    fit_p.set_defaults(handler=fit_command)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    ros_args = []
    if "--ros-args" in argv:  # e.g. -r __ns:=/left for a second rig
        cut = argv.index("--ros-args")
        argv, ros_args = argv[:cut], argv[cut:]
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: 0 for --help, 2 for usage errors
        return int(exc.code or 0)
    args.ros_args = ros_args
    args.argv = argv[1:]
    try:
        return int(args.handler(args) or 0)
    except IdentifyError as exc:
        print(f"pam identify {args.verb}: error: {exc}", file=sys.stderr, flush=True)
        return 1
    except (KeyboardInterrupt, Interrupted):
        return 130


if __name__ == "__main__":
    sys.exit(main())
