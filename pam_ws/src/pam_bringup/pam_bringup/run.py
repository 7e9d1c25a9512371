"""
`pam run PKG EXE [args]`: resolve an executable as `ros2 run` does and run it.

Resolution: the package's prefix from the ament index (AMENT_PREFIX_PATH), then
``<prefix>/lib/<PKG>/<EXE>``; ``pam run PKG`` lists PKG's executables, and a
package without any is named with the packages that have some. Arguments,
``--ros-args`` and ``--help`` included, pass through unchanged (a node with
settings prints its parameters for ``--help``). SIGINT, SIGTERM, SIGHUP,
SIGUSR1 and SIGUSR2 sent to `pam run` (or to its process group, or by Ctrl-C)
reach the node exactly once, and the exit code of the node is returned, so a
supervisor can stop `pam run` like the node itself. The node runs in its own
process group and is killed if `pam run` dies.
"""
from __future__ import annotations

import argparse
import ctypes
import difflib
import os
import signal
import subprocess
import sys

from ament_index_python.packages import (PackageNotFoundError, get_package_prefix,
                                         get_packages_with_prefixes)


class ResolutionError(LookupError):
    """PKG or EXE cannot be resolved; the message says what exists instead."""


def executables_in(prefix: str, package: str) -> list[str]:
    """Return the executables in ``<prefix>/lib/<package>``, sorted (none if it is absent)."""
    lib_dir = os.path.join(prefix, "lib", package)
    if not os.path.isdir(lib_dir):
        return []
    return sorted(f for f in os.listdir(lib_dir)
                  if os.path.isfile(os.path.join(lib_dir, f))
                  and os.access(os.path.join(lib_dir, f), os.X_OK))


def packages_with_executables() -> tuple[list[str], list[str]]:
    """
    Return the packages of the ament index that have an executable to run, sorted.

    Returns
    -------
    (overlay, underlay) : tuple of lists
        Packages of the workspace (every prefix but the last of AMENT_PREFIX_PATH),
        and those of the ROS install under it (the last prefix).

    """
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    underlay = os.path.realpath(prefixes[-1]) if len(prefixes) > 1 else None
    overlay, under = [], []
    for package, prefix in sorted(get_packages_with_prefixes().items()):
        if executables_in(prefix, package):
            (under if os.path.realpath(prefix) == underlay else overlay).append(package)
    return overlay, under


def unknown_package(package: str, known) -> str:
    """Return the line for a package the index does not have, naming the closest ones."""
    known = sorted(known)
    close = difflib.get_close_matches(package, known, n=1)
    if close:
        return f"package '{package}' not found (did you mean '{close[0]}'?)"
    overlay, _underlay = packages_with_executables()
    return (f"package '{package}' not found; this workspace's packages with executables: "
            f"{', '.join(overlay) or 'none (run `make setup`)'}")


def _prefix(package: str) -> str:
    try:
        return get_package_prefix(package)
    except PackageNotFoundError:
        raise ResolutionError(unknown_package(package, get_packages_with_prefixes())) from None


def list_executables(package: str) -> list[str]:
    """
    Return the executables of ``package``.

    Raises
    ------
    ResolutionError
        When the package is unknown or has none (naming the packages that have some).

    """
    found = executables_in(_prefix(package), package)
    if not found:
        overlay, underlay = packages_with_executables()
        listed = ", ".join(overlay or underlay) or "none"
        more = f" (and {len(underlay)} of the ROS install)" if overlay and underlay else ""
        raise ResolutionError(f"package '{package}' has no executables; packages with "
                              f"executables: {listed}{more}")
    return found


def resolve_executable(package: str, executable: str) -> str:
    """Return the path of EXE in PKG's ``lib/PKG`` directory, found through the ament index."""
    prefix = _prefix(package)
    path = os.path.join(prefix, "lib", package, executable)
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        available = list_executables(package)  # ResolutionError if there are none
        close = difflib.get_close_matches(executable, available, n=1)
        hint = f"did you mean '{close[0]}'? " if close else ""
        raise ResolutionError(f"no executable '{executable}' in package '{package}'"
                              f" ({hint}found: {', '.join(available)})")
    return path


# SIGUSR1/SIGUSR2: the virtual PIC's fault injection (stall, unplug) works through `pam run` too.
FORWARDED_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGUSR1, signal.SIGUSR2)
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _prepare_child(parent_pid: int) -> None:
    """
    Prepare the child between fork and exec.

    The node must see each signal exactly once and ignore none: it gets default
    dispositions (a shell starts background jobs with SIGINT ignored, and exec
    would keep that), its own process group (so a Ctrl-C or a ``kill -INT -PGID``
    aimed at `pam run` reaches it once, through us, not twice), and SIGKILL when
    `pam run` dies (so killing our group never leaves the node orphaned).
    """
    for signum in FORWARDED_SIGNALS:
        signal.signal(signum, signal.SIG_DFL)
    os.setpgid(0, 0)
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: no parent-death signal, the rest still holds
        pass
    if os.getppid() != parent_pid:  # pam run died before prctl took effect
        os._exit(1)


def run_forwarding_signals(command: list[str]) -> int:
    """
    Run a child, forwarding FORWARDED_SIGNALS to it; return its exit code.

    Handlers are installed before the child starts so that a signal arriving
    during start-up is delivered once the child exists, not lost.
    """
    child = None
    pending: list[int] = []

    def forward(signum, _frame):
        if child is None:
            pending.append(signum)
        elif child.poll() is None:
            child.send_signal(signum)

    for signum in FORWARDED_SIGNALS:
        signal.signal(signum, forward)
    parent_pid = os.getpid()
    child = subprocess.Popen(command, preexec_fn=lambda: _prepare_child(parent_pid))
    for signum in pending:
        child.send_signal(signum)
    code = child.wait()  # retried on EINTR after each forwarded signal (PEP 475)
    # Shell convention: a child ended by a signal exits 128 + signal number.
    return code if code >= 0 else 128 - code


def main(argv: list[str]) -> int:
    """Run ``PKG EXE [args]`` (``PKG`` alone lists its executables); the node's exit code."""
    parser = argparse.ArgumentParser(prog="pam run", description=__doc__.strip().splitlines()[0])
    parser.add_argument("package")
    parser.add_argument("executable", nargs="?")
    parser.add_argument("args", nargs=argparse.REMAINDER,
                        help="passed to the executable, --ros-args and --help included")
    if not argv or argv[0] in ("-h", "--help"):
        parser.print_help()
        return 0 if argv else 2
    ns = parser.parse_args(argv[:2])
    rest = argv[2:]
    try:
        if ns.executable is None:
            print("\n".join(list_executables(ns.package)))
            return 0
        path = resolve_executable(ns.package, ns.executable)
    except ResolutionError as exc:
        print(f"pam run: {exc}", file=sys.stderr)
        return 1
    return run_forwarding_signals([path, *rest])
