"""
Run the benchmarks under bench/ and write bench/results.json and bench/results.md.

Each ``bench/bench_*.py`` module defines ``run(quick: bool) -> list[dict]``
returning rows ``{name, value, unit, peer, peer_value, ratio, command, ...}``
(``ratio`` = value / peer_value unless the row says otherwise; ``target`` and
``notes`` optional). Rows replace earlier rows of the same name, so running one
module (``python bench/run.py sim_batch``) keeps the others' figures.

The host is measured before and after each module (``host.host_floor``: an
empty 1 kHz loop for 5 s, and the load average); both floors go into every row
of the module. A module whose window missed more than ``QUIET_MISS_PERCENT`` of
its ticks is run again, up to ``--tries`` times; if no quiet window comes, the
quietest attempt's rows are written marked ``noisy``, never silently.

A ``target`` is text: ``<= X`` or ``>= X`` on the value, ``A +- B``, or any of
these followed by ``(ratio)`` to test the ratio instead; ``results.md`` says
met / not met for each.

A module may define ``SKIP_BY_DEFAULT = "reason"``: ``make bench`` without
arguments then skips it (and says so); naming it runs it.
"""
from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import importlib.util
import json
import platform
import re
import sys
import time
import traceback
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH_DIR))

from host import QUIET_MISS_PERCENT, floor_text, host_floor  # noqa: E402
from pam_bringup.progress import Ticker  # noqa: E402

RESULTS_JSON = BENCH_DIR / "results.json"
RESULTS_MD = BENCH_DIR / "results.md"
FIELDS = ("name", "value", "unit", "peer", "peer_value", "ratio", "command")
FLOOR_SECONDS = 5.0
RETRY_WAIT = 60.0   # s between attempts: the host's noise comes and goes by the minute
_TARGET = re.compile(r"^\s*(<=|>=)\s*([-+0-9.eE]+)\s*(\(ratio\))?\s*$")
_BAND = re.compile(r"^\s*([-+0-9.eE]+)\s*\+-\s*([-+0-9.eE]+)\s*(\(ratio\))?\s*$")


def load_module(path: Path):
    """Import a bench module from its file."""
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def check_row(row: dict, source: str) -> dict:
    """Refuse a row without the fields every figure needs; stamp it with time and source."""
    missing = [f for f in FIELDS if f not in row]
    if missing:
        raise ValueError(f"{source}: row {row.get('name')!r} lacks {missing}")
    if row.get("target") is not None and target_met(row) is None:
        raise ValueError(f"{source}: row {row['name']!r} has a target {row['target']!r} that is "
                         "not '<= X', '>= X' or 'A +- B' (optionally with '(ratio)')")
    row.setdefault("measured", dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"))
    row.setdefault("source", source)
    return row


def target_met(row: dict) -> bool | None:
    """Whether the row meets its target; None without a (readable) target or a value."""
    target = row.get("target")
    if target is None:
        return None
    text = str(target)
    match, band = _TARGET.match(text), _BAND.match(text)
    if not (match or band):
        return None
    use_ratio = bool((match or band).group(3))
    value = row.get("ratio") if use_ratio else row.get("value")
    if not isinstance(value, (int, float)) or value != value:
        return False
    if match:
        bound = float(match.group(2))
        return value <= bound if match.group(1) == "<=" else value >= bound
    centre, width = float(band.group(1)), float(band.group(2))
    return abs(value - centre) <= width


def run_module(module, quick: bool, tries: int) -> tuple[list[dict], dict]:
    """Run one module in measured windows; return its rows and the chosen window's floors."""
    attempts = []
    for attempt in range(1, tries + 1):
        before = host_floor(FLOOR_SECONDS)
        # a bar, or a line a minute, unless the module shows its own (the soak)
        ticker = contextlib.nullcontext() if getattr(module, "SHOWS_PROGRESS", False) \
            else Ticker(f"   {module.__name__} window {attempt}")
        with ticker:
            rows = module.run(quick=quick)
        after = host_floor(FLOOR_SECONDS)
        worst = max(before["miss_pct"], after["miss_pct"])
        attempts.append((worst, rows, before, after))
        print(f"   window {attempt}: {floor_text(before, after)}", flush=True)
        if worst <= QUIET_MISS_PERCENT or quick:
            break
        if attempt < tries:
            print(f"   noisy (> {QUIET_MISS_PERCENT} %): again in {RETRY_WAIT:.0f} s", flush=True)
            time.sleep(RETRY_WAIT)
    worst, rows, before, after = min(attempts, key=lambda a: a[0])
    window = {"host_floor_before_pct": round(before["miss_pct"], 3),
              "host_floor_after_pct": round(after["miss_pct"], 3),
              "host_loadavg": [before["loadavg"][0], after["loadavg"][0]],
              "host_busiest": before["busiest"],
              "window": "quiet" if worst <= QUIET_MISS_PERCENT else "noisy",
              "windows_tried": len(attempts)}
    return rows, window


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    return "" if v is None else str(v)


def write_markdown(rows: list[dict]) -> None:
    """Write results.md: every row with its peer, target, met or not, and the host's floor."""
    lines = ["# Benchmark results", "",
             f"Machine: {platform.machine()}, {platform.python_implementation()} "
             f"{platform.python_version()}, shared 2-core host: each figure is measured beside its "
             "peer in the same run, and beside the host's floor (an empty 1 kHz loop, % of ticks "
             "more than 0.5 ms late, before / after the module; a window over "
             f"{QUIET_MISS_PERCENT:g} % is marked noisy).",
             "Regenerate with `make bench` (all) or `make bench BENCH_ARGS=NAME` (one module).", "",
             "| name | value | unit | peer | peer value | ratio | target | met | host floor % "
             "| window | measured | command |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        met = target_met(r)
        floor = ""
        if "host_floor_before_pct" in r:
            floor = f"{r['host_floor_before_pct']:.2f} / {r['host_floor_after_pct']:.2f}"
        cells = [r["name"], _fmt(r["value"]), r["unit"], _fmt(r["peer"]), _fmt(r["peer_value"]),
                 _fmt(r["ratio"]), _fmt(r.get("target")),
                 "" if met is None else ("met" if met else "**not met**"), floor,
                 r.get("window", "not measured"), r.get("measured", ""), f"`{r['command']}`"]
        lines.append("| " + " | ".join(cells) + " |")
    notes = [r for r in rows if r.get("notes")]
    if notes:
        lines += ["", "## Notes", ""]
        lines += [f"- **{r['name']}**: {r['notes']}" for r in notes]
    RESULTS_MD.write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    """Run the chosen modules, merge their rows into the results files."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("only", nargs="*", help="module names to run (bench_NAME.py), default all")
    parser.add_argument("--quick", action="store_true",
                        help="shorter runs (for smoke checks, not for figures); nothing is written")
    parser.add_argument("--tries", type=int, default=3,
                        help="windows to try per module before its rows are written noisy")
    args = parser.parse_args(argv)
    modules = sorted(BENCH_DIR.glob("bench_*.py"))
    if args.only:
        names = {m.stem.removeprefix("bench_") for m in modules} | {m.stem for m in modules}
        unknown = [n for n in args.only if n not in names]
        if unknown:
            print(f"bench: no module {', '.join(unknown)}; have "
                  f"{', '.join(sorted(m.stem.removeprefix('bench_') for m in modules))}",
                  file=sys.stderr)
            return 2
        modules = [m for m in modules if m.stem.removeprefix("bench_") in args.only
                   or m.stem in args.only]
    rows = {r["name"]: r for r in json.loads(RESULTS_JSON.read_text())} \
        if RESULTS_JSON.exists() else {}
    failed = []
    for path in modules:
        module = load_module(path)
        if not args.only:
            reason = getattr(module, "SKIP_BY_DEFAULT", None)
            if reason:
                print(f"== {path.name}: skipped ({reason}); "
                      f"run it with `make bench BENCH_ARGS={path.stem.removeprefix('bench_')}`",
                      flush=True)
                continue
        print(f"== {path.name}", flush=True)
        try:
            new_rows, window = run_module(module, args.quick, args.tries)
            new_rows = [check_row({**row, **window}, path.name) for row in new_rows]
        except Exception:  # one broken benchmark must not lose the others' figures
            traceback.print_exc()
            failed.append(path.name)
            continue
        for row in new_rows:
            if row["window"] == "noisy":
                row["notes"] = ("NOISY WINDOW (no quiet one in "
                                f"{row['windows_tried']} tries). " + row.get("notes", ""))
            rows[row["name"]] = row
            met = target_met(row)
            print(f"   {row['name']}: {row['value']} {row['unit']} (peer {row['peer']}: "
                  f"{row['peer_value']})" + ("" if met is None else
                                             (" met" if met else " NOT MET")), flush=True)
        if not args.quick:   # after each module: a later failure keeps these figures
            ordered = sorted(rows.values(), key=lambda r: r["name"])
            RESULTS_JSON.write_text(json.dumps(ordered, indent=2) + "\n")
            write_markdown(ordered)
    if args.quick:
        print("quick run: results not written")
    else:
        print(f"wrote {RESULTS_JSON} and {RESULTS_MD}")
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
