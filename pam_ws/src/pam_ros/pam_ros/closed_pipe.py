"""
A command whose reader went away (``pam ... | head``) ends quietly, as one killed by SIGPIPE.

Python raises BrokenPipeError at the write or the final flush that finds the
pipe closed, which ends in a traceback or an "Exception ignored" message.
``run_quietly`` flushes inside its ``try``, so that error is caught there, and
points stdout at /dev/null so the interpreter's own flush at exit cannot fail
again; the exit code is 141 (128 + SIGPIPE), as for a tool the signal ended.
"""
from __future__ import annotations

import functools
import os
import signal
import sys
from typing import Callable

SIGPIPE_EXIT = 128 + signal.SIGPIPE


def _exit_code(code) -> int:
    """Return the process exit code ``sys.exit(code)`` would give."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)  # sys.exit("message"): the message, exit code 1
    return 1


def run_quietly(main: Callable, *args) -> int:
    """
    Call ``main(*args)`` and return its exit code; 141 if stdout's reader has gone.

    ``SystemExit`` (argparse's ``--help``, a main that calls ``sys.exit``) gives its
    code instead of leaving, so the flush still happens here.
    """
    try:
        try:
            code = main(*args)
        except SystemExit as exc:
            code = exc.code
        code = _exit_code(code)
        sys.stdout.flush()
        return code
    except BrokenPipeError:
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):  # stdout is not a file descriptor (embedded, tests)
            pass
        return SIGPIPE_EXIT


def console_main(main: Callable) -> Callable:
    """Return a console-script entry point that runs ``main`` through ``run_quietly``."""
    @functools.wraps(main)
    def entry(*args):
        sys.exit(run_quietly(main, *args))
    return entry
