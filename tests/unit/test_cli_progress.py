"""Progress: a tqdm bar on a terminal, plain lines (no \\r, no ANSI codes) anywhere else."""
from __future__ import annotations

import io
import re
import time

from pam_bringup.progress import Progress, Ticker, is_terminal


class FakeTerminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_off_a_terminal_progress_is_plain_lines_at_most_every_period():
    out = io.StringIO()
    with Progress(10.0, "[demo] running", "s", stream=out, line_period=1.0) as bar:
        bar.update_to(1.0, "recording 3 KiB")      # before the first period: nothing
        time.sleep(1.05)
        bar.update_to(2.5, "recording 7 KiB")
    lines = out.getvalue().splitlines()
    assert lines == ["[demo] running: 2.5/10 s  recording 7 KiB", "[demo] running: 2.5/10 s"]
    assert "\r" not in out.getvalue() and "\x1b" not in out.getvalue()


def test_a_new_stage_gets_its_line_before_the_period():
    out = io.StringIO()
    with Progress(10.0, "[x] run", "s", stream=out, line_period=1e9) as bar:
        bar.update_to(0.0, "a", new_stage=True)
        bar.update_to(1.0, "a")                    # within the period: nothing
        bar.update_to(2.0, "b", new_stage=True)
    assert out.getvalue().splitlines() == ["[x] run: 0.0/10 s  a", "[x] run: 2.0/10 s  b",
                                           "[x] run: 2.0/10 s"]


def test_a_redraw_period_spares_the_terminal_yet_the_bar_ends_on_the_last_update():
    out = FakeTerminal()
    with Progress(10.0, "[x] run", "s", stream=out, redraw_period=60.0) as bar:
        for k in range(50):
            bar.update_to(0.2 * k)
    text = out.getvalue()
    assert text.count("\r") <= 3 and "9.8/10 s" in text, repr(text)


def test_on_a_terminal_it_is_a_bar_that_redraws():
    out = FakeTerminal()
    with Progress(10.0, "[demo] running", "s", stream=out) as bar:
        bar.update_to(5.0, "recording")
    text = out.getvalue()
    assert "\r" in text and "[demo] running:  50%" in text and "5.0/10 s" in text


def test_a_closed_or_plain_stream_is_not_a_terminal():
    closed = io.StringIO()
    closed.close()
    assert not is_terminal(closed) and not is_terminal(io.StringIO()) and not is_terminal(None)


def test_ticker_prints_elapsed_lines_off_a_terminal():
    out = io.StringIO()
    with Ticker("   bench_x", stream=out, line_period=0.5):
        time.sleep(1.2)
    lines = out.getvalue().splitlines()
    assert re.fullmatch(r"   bench_x: 1\.[0-9] s  running", lines[0]), lines
    assert lines[-1].endswith("done") and len(lines) <= 3, lines


def test_a_pty_that_reports_no_size_still_shows_the_bar():
    import os
    import pty

    master, slave = pty.openpty()   # 0 x 0, as under `script` or a CI runner's pty
    stream = os.fdopen(slave, "w")
    try:
        with Progress(4.0, "[demo] running", "s", stream=stream) as bar:
            bar.update_to(2.0, "recording")
        stream.flush()
        shown = ""
        deadline = time.monotonic() + 10.0
        while "2.0/4 s" not in shown and time.monotonic() < deadline:  # the tty may split it
            shown += os.read(master, 65536).decode()
    finally:
        stream.close()
        os.close(master)
    assert "[demo] running:  50%" in shown and "2.0/4 s" in shown, repr(shown)
