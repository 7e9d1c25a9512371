"""Run the benchmarks under bench/ and write bench/results.json and bench/results.md.

Each ``bench/bench_*.py`` module defines ``run(quick: bool) -> list[dict]``
returning rows ``{name, value, unit, peer, peer_value, ratio, command, ...}``
(``ratio`` = value / peer_value unless the row says otherwise, ``target`` and
``notes`` optional). Rows replace earlier rows of the same name, so running one
module (``python bench/run.py sim_batch``) keeps the others' figures.
"""
from __future__ import annotations

import argparse
import datetime as dt
import importlib.util
import json
import platform
import sys
import traceback
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parent
RESULTS_JSON = BENCH_DIR / "results.json"
RESULTS_MD = BENCH_DIR / "results.md"
FIELDS = ("name", "value", "unit", "peer", "peer_value", "ratio", "command")


def load_module(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(BENCH_DIR))
    spec.loader.exec_module(module)
    return module


def check_row(row: dict, source: str) -> dict:
    missing = [f for f in FIELDS if f not in row]
    if missing:
        raise ValueError(f"{source}: row {row.get('name')!r} lacks {missing}")
    row.setdefault("measured", dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"))
    row.setdefault("source", source)
    return row


def write_markdown(rows: list[dict]) -> None:
    lines = ["# Benchmark results", "",
             f"Machine: {platform.machine()}, {platform.python_implementation()} {platform.python_version()},"
             " shared 2-core host: each figure is measured beside its peer in the same run.",
             "Regenerate with `make bench` (all) or `make bench BENCH_ARGS=NAME` (one module).", "",
             "| name | value | unit | peer | peer value | ratio | target | measured | command |",
             "|---|---|---|---|---|---|---|---|---|"]

    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        return "" if v is None else str(v)

    for r in rows:
        lines.append("| " + " | ".join([r["name"], fmt(r["value"]), r["unit"], fmt(r["peer"]), fmt(r["peer_value"]),
                                        fmt(r["ratio"]), fmt(r.get("target")), r.get("measured", ""),
                                        f"`{r['command']}`"]) + " |")
    notes = [r for r in rows if r.get("notes")]
    if notes:
        lines += ["", "## Notes", ""]
        lines += [f"- **{r['name']}**: {r['notes']}" for r in notes]
    RESULTS_MD.write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("only", nargs="*", help="module names to run (bench_NAME.py), default all")
    parser.add_argument("--quick", action="store_true", help="shorter runs (for smoke checks, not for figures)")
    args = parser.parse_args(argv)
    modules = sorted(BENCH_DIR.glob("bench_*.py"))
    if args.only:
        modules = [m for m in modules if m.stem.removeprefix("bench_") in args.only or m.stem in args.only]
    rows = {r["name"]: r for r in json.loads(RESULTS_JSON.read_text())} if RESULTS_JSON.exists() else {}
    failed = []
    for path in modules:
        print(f"== {path.name}", flush=True)
        try:
            new_rows = load_module(path).run(quick=args.quick)
        except Exception:  # one broken benchmark must not lose the others' figures
            traceback.print_exc()
            failed.append(path.name)
            continue
        for row in new_rows:
            row = check_row(row, path.name)
            rows[row["name"]] = row
            print(f"   {row['name']}: {row['value']} {row['unit']} (peer {row['peer']}: {row['peer_value']})", flush=True)
    ordered = sorted(rows.values(), key=lambda r: r["name"])
    RESULTS_JSON.write_text(json.dumps(ordered, indent=2) + "\n")
    write_markdown(ordered)
    print(f"wrote {RESULTS_JSON} and {RESULTS_MD}")
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
