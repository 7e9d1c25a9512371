"""`pam run PKG EXE [args]`: resolve an executable as `ros2 run` does and run it.

Resolution: the package's prefix from the ament index (AMENT_PREFIX_PATH), then
``<prefix>/lib/<PKG>/<EXE>``. Arguments, ``--ros-args`` included, pass through
unchanged. SIGINT and SIGTERM are forwarded to the node, and the exit code of
the node is returned, so a supervisor can stop `pam run` like the node itself.
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys


class ResolutionError(LookupError):
    pass


def resolve_executable(package: str, executable: str) -> str:
    """Path of EXE in PKG's ``lib/PKG`` directory, found through the ament index."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix = get_package_prefix(package)
    except PackageNotFoundError:
        raise ResolutionError(f"package '{package}' not found in the ament index "
                              f"(AMENT_PREFIX_PATH={os.environ.get('AMENT_PREFIX_PATH', '')})") from None
    lib_dir = os.path.join(prefix, "lib", package)
    path = os.path.join(lib_dir, executable)
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        available = sorted(f for f in os.listdir(lib_dir)) if os.path.isdir(lib_dir) else []
        raise ResolutionError(f"no executable '{executable}' in package '{package}'"
                              f" (found: {', '.join(available) or 'none'})")
    return path


def list_executables(package: str) -> list[str]:
    from ament_index_python.packages import get_package_prefix

    lib_dir = os.path.join(get_package_prefix(package), "lib", package)
    return sorted(f for f in os.listdir(lib_dir) if os.access(os.path.join(lib_dir, f), os.X_OK))


def run_forwarding_signals(command: list[str]) -> int:
    """Run a child, forwarding SIGINT/SIGTERM to it; return its exit code."""
    child = subprocess.Popen(command)

    def forward(signum, _frame):
        if child.poll() is None:
            child.send_signal(signum)

    signal.signal(signal.SIGINT, forward)
    signal.signal(signal.SIGTERM, forward)
    while True:
        try:
            code = child.wait()
            break
        except InterruptedError:  # pragma: no cover - wait retries on EINTR in 3.5+
            continue
    # Shell convention: a child ended by a signal exits 128 + signal number.
    return code if code >= 0 else 128 - code


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="pam run", description=__doc__.splitlines()[0])
    parser.add_argument("package")
    parser.add_argument("executable", nargs="?")
    parser.add_argument("args", nargs=argparse.REMAINDER, help="passed to the executable, --ros-args included")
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
    except (ResolutionError, LookupError) as exc:
        print(f"pam run: {exc}", file=sys.stderr)
        return 1
    return run_forwarding_signals([path, *rest])
