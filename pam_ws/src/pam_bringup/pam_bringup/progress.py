"""
Progress of long work: a tqdm bar on a terminal, plain lines everywhere else.

A bar redraws itself with carriage returns and ANSI codes, which a log file or a pipe
should never receive; off a terminal the same progress is a line at most every
``line_period`` seconds (and one at the end), so a CI log still shows that the
work goes on.
"""
from __future__ import annotations

import math
import os
import sys
import threading
import time

from tqdm import tqdm


def is_terminal(stream) -> bool:
    """Tell whether ``stream`` is an interactive terminal (False for pipes, files, closed ones)."""
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


def _terminal_size(stream) -> tuple[int, int]:
    """Return the terminal's (columns, lines); 0 for what it does not say."""
    try:
        size = os.get_terminal_size(stream.fileno())
    except (AttributeError, ValueError, OSError):
        return 0, 0
    return (size.columns, size.lines) if size.columns and size.lines else (0, 0)


class Progress:
    """
    Progress towards ``total`` (seconds, steps, ...): ``update_to(done, note)``.

    Parameters
    ----------
    total : float or None
        What done means (None: unknown, elapsed time only).
    label : str
        What the work is, e.g. ``"[demo] recording"``.
    unit : str
        Unit of ``total`` for the bar and the lines, e.g. ``"s"``.
    stream
        Where to draw (default stdout).
    line_period : float
        Seconds between plain lines off a terminal.
    redraw_period : float
        Seconds between redraws of the bar on a terminal (0: at every update), for work
        that updates often (the bar shows the last update when it closes).

    """

    def __init__(self, total: float | None, label: str, unit: str = "s", stream=None,
                 line_period: float = 5.0, redraw_period: float = 0.0):
        self.stream = sys.stdout if stream is None else stream
        self.total = total
        self.label = label
        self.unit = unit
        self.line_period = line_period
        self.redraw_period = redraw_period
        self.done = 0.0
        self._next_line = time.monotonic() + line_period
        self._next_redraw = -math.inf
        self._bar = None
        self._printed = ""
        self._closed = False
        if is_terminal(self.stream):
            # a pty that reports no size (0 x 0: `script`, some CI runners) would hide the bar
            sized = _terminal_size(self.stream) > (0, 0)
            self._bar = tqdm(total=total, desc=label, unit=unit, file=self.stream, leave=True,
                             dynamic_ncols=sized, ncols=None if sized else 80,
                             nrows=None if sized else 24,
                             bar_format="{desc}: {percentage:3.0f}%|{bar}| "
                                        "{n:.1f}/{total:.0f} {unit} [{elapsed}<{remaining}]"
                                        "{postfix}" if total else None)

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    def _line(self, note: str) -> str:
        of = f"/{self.total:g}" if self.total else ""
        return f"{self.label}: {self.done:.1f}{of} {self.unit}" + (f"  {note}" if note else "")

    def update_to(self, done: float, note: str = "", new_stage: bool = False) -> None:
        """
        Show that ``done`` (of ``total``) is done; ``note`` says what goes on.

        ``new_stage``: the work entered a new part (a segment), which off a terminal gets
        its line now rather than at the next period.
        """
        self.done = done
        now = time.monotonic()
        if self._bar is not None:
            self._bar.n = done
            if note:
                self._bar.set_postfix_str(note, refresh=False)
            if now >= self._next_redraw:
                self._next_redraw = now + self.redraw_period
                self._bar.refresh()
            return
        if new_stage or now >= self._next_line:
            self._next_line = now + self.line_period
            self._print(self._line(note))

    def _print(self, line: str) -> None:
        if line != self._printed:  # the last update and the close may say the same
            print(line, file=self.stream, flush=True)
            self._printed = line

    def close(self, note: str = "") -> None:
        """End the bar (or print the last line)."""
        if self._bar is not None:
            if note:
                self._bar.set_postfix_str(note, refresh=False)
            self._bar.close()
            self._bar = None
        elif not self._closed:
            self._print(self._line(note))
        self._closed = True


class Ticker:
    """
    Elapsed time of work that reports nothing itself (a benchmark module), in a thread.

    Use as a context manager around the work; a bar with the elapsed time on a
    terminal, a line every ``line_period`` s otherwise.
    """

    def __init__(self, label: str, stream=None, line_period: float = 60.0):
        self.progress = Progress(None, label, "s", stream, line_period)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._started = time.monotonic()

    def _run(self) -> None:
        while not self._stop.wait(1.0):
            self.progress.update_to(time.monotonic() - self._started, "running")

    def __enter__(self) -> "Ticker":
        self._thread.start()
        return self

    def __exit__(self, *_exc) -> None:
        self._stop.set()
        self._thread.join()
        self.progress.update_to(time.monotonic() - self._started)
        self.progress.close("done")
