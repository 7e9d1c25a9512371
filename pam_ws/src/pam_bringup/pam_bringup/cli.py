"""
`pam`: the ros2 verbs this project's users need, for machines without ros2cli.

Each verb lives in its own module with a ``main(argv) -> int``; modules are
imported only when their verb runs, so `pam thesis` never loads rclpy. A closed
output pipe (`pam ... | head`) ends any verb quietly, exit code 141 (128 + SIGPIPE).
"""
from __future__ import annotations

import difflib
import importlib
import sys

from pam_ros.closed_pipe import run_quietly

VERBS = {
    "run": ("pam_bringup.run", "run an executable of a built package (like `ros2 run`)"),
    "topic": ("pam_bringup.topic", "list, echo, measure and publish topics (like `ros2 topic`)"),
    "param": ("pam_bringup.param", "list, get, set, describe, dump, load and delete node "
                                   "parameters (like `ros2 param`)"),
    "bag": ("pam_bag.cli", "record, play and inspect MCAP logs (like `ros2 bag`)"),
    "rig": ("pam_bringup.rig", "driver + tracker on the serial rig (what rig.launch.py does)"),
    "report": ("pam_bag.report", "plot desired vs achieved contraction from a recording"),
    "move": ("pam_bringup.move", "send the tracker a trajectory and wait for its outcome"),
    "demo": ("pam_bringup.demo", "sim + tracker + recorder for the default reference, "
                                 "then the report"),
    "thesis": ("pam_model.thesis_report", "the thesis reproduction table"),
    "calibrate": ("pam_core.driver.calibrate",
                  "fit the Hall sensor calibration from (mV, mm) pairs"),
    "bridge": ("pam_bridge.cli",
               "live Foxglove WebSocket server for the graph (like foxglove_bridge)"),
    "identify": ("pam_bringup.identify",
                 "excite and record the rig, then fit a parameter set to it"),
}


def usage() -> str:
    """Return the text of `pam --help`."""
    width = max(len(v) for v in VERBS)
    lines = ["usage: pam VERB [args...]", "", "verbs:"]
    lines += [f"  {verb:<{width}}  {help_}" for verb, (_, help_) in VERBS.items()]
    lines += ["", "`pam VERB --help` describes a verb."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run one verb; its exit code."""
    # The reader going away (`pam bag info x.mcap | head`) ends the verb quietly, exit 141;
    # a verb's own sys.exit / argparse exit is taken as its code, so the flush is checked too.
    return run_quietly(_run, sys.argv[1:] if argv is None else argv)


def _run(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0 if argv else 2
    verb, rest = argv[0], argv[1:]
    if verb not in VERBS:
        close = difflib.get_close_matches(verb, list(VERBS), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        print(f"pam: unknown verb {verb!r}{hint}\n\n{usage()}", file=sys.stderr)
        return 2
    module_name = VERBS[verb][0]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name not in (module_name, module_name.split(".")[0]):
            raise  # a missing dependency inside the verb: show where
        print(f"pam: verb {verb!r} is not in this build ({module_name} is not installed; "
              "run `make setup`)", file=sys.stderr)
        return 2
    return module.main(rest)


if __name__ == "__main__":
    sys.exit(main())
