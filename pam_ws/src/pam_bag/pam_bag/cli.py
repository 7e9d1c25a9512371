"""`pam bag record|play|info`: the rosbag2 verbs this project needs (like `ros2 bag`)."""
from __future__ import annotations

import importlib
import sys

SUBVERBS = {
    "record": ("pam_bag.record", "record topics to an MCAP file or a bag directory (split)"),
    "play": ("pam_bag.play", "publish an MCAP file or a bag directory with its recorded timing"),
    "info": ("pam_bag.info", "topics, types, counts, duration of an MCAP file or a bag directory"),
}


def usage() -> str:
    lines = ["usage: pam bag {record,play,info} ...", ""]
    lines += [f"  {verb:<7} {help_}" for verb, (_, help_) in SUBVERBS.items()]
    lines += ["", "`pam bag VERB --help` describes a verb."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return 0 if argv else 2
    verb, rest = argv[0], argv[1:]
    if verb not in SUBVERBS:
        print(f"pam bag: unknown verb {verb!r}\n\n{usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(SUBVERBS[verb][0])
    return int(module.main(rest, prog=f"pam bag {verb}") or 0)


if __name__ == "__main__":
    sys.exit(main())
