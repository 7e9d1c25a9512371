"""
`pam thesis [--json]`: the thesis reproduction table.

Prints ``quantity | thesis | computed | match`` (or one JSON object with
``--json``). Exit code 0 when every printed number the reproduction covers
matches at its printed precision, 1 otherwise (the mismatches are named on
stderr).
"""
from __future__ import annotations

import argparse
import json
import sys

from pam_model.thesis.reproduction import MISMATCH, Row, reproduce

HEADER = ("quantity", "thesis", "computed", "match")


def format_value(value) -> str:
    """Floats to 7 significant figures (enough to see the printed digits), text as is."""
    return f"{value:.7g}" if isinstance(value, float) else str(value)


def format_table(rows: list[Row]) -> str:
    """Aligned text table with a ``|`` between columns."""
    cells = [HEADER] + [(row.quantity, row.thesis, format_value(row.computed), row.match)
                        for row in rows]
    widths = [max(len(line[i]) for line in cells) for i in range(len(HEADER))]
    lines = [" | ".join(cell.ljust(width) for cell, width in zip(line, widths)).rstrip()
             for line in cells]
    lines.insert(1, "-+-".join("-" * width for width in widths))
    return "\n".join(lines)


def format_notes(rows: list[Row]) -> str:
    """List the quirks and sources behind the rows, each note once with the rows it covers."""
    covered: dict[str, list[str]] = {}
    for row in rows:
        if row.note:
            covered.setdefault(row.note, []).append(row.quantity)
    lines = ["notes:"]
    for note, quantities in covered.items():
        more = f" (+{len(quantities) - 1} more)" if len(quantities) > 1 else ""
        lines.append(f"  {quantities[0]}{more}: {note}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pam thesis",
        description="Reproduce the thesis's printed numbers from its tables and formulas.")
    parser.add_argument("--json", action="store_true",
                        help="print one JSON object instead of the table")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    result = reproduce()
    if args.json:
        print(json.dumps(result.report, indent=2))
    else:
        print(format_table(result.rows))
        print("\n" + format_notes(result.rows))
        counts = result.report["counts"]
        print("\n" + ", ".join(f"{status}: {count}" for status, count in counts.items()))
    if not result.all_match:
        names = ", ".join(row.quantity for row in result.rows if row.match == MISMATCH)
        print(f"pam thesis: {len(result.mismatches)} printed number(s) do not match: {names}",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
