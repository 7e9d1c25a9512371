"""
The thesis's measured data (Tables 5.1-5.7), shipped as CSV with units in the headers.

One loader, ``load_table``, reads any of them; ``static_tables`` splits the
combined Tables 5.1-5.5 by load. Values stay in the units of the thesis (bar,
cm, kg); code converts to SI where it uses them.
"""
from __future__ import annotations

import csv
from importlib import resources

import numpy as np

TABLE_FILES = {
    "static": "table_5_1_to_5_5_static.csv",    # Tables 5.1-5.5: 0..10 kg, 0..6 bar
    "hall_sensor": "table_5_6_hall_sensor.csv",  # Table 5.6: Hall sensor run
    "summary": "table_5_7_summary.csv",          # Table 5.7: summary, forces
}

LOADS_KG = (0.0, 2.5, 5.0, 7.5, 10.0)


def printed_columns(name: str) -> dict[str, list[str]]:
    """Columns of a shipped table as the printed strings (precision kept, e.g. ``"4.4730"``)."""
    try:
        filename = TABLE_FILES[name]
    except KeyError:
        raise KeyError(f"unknown table {name!r}; known: {sorted(TABLE_FILES)}") from None
    text = resources.files("pam_model").joinpath("data", filename).read_text()
    rows = list(csv.DictReader(text.splitlines()))
    return {key: [row[key].strip() for row in rows] for key in rows[0]}


def load_table(name: str) -> dict[str, np.ndarray]:
    """Columns of a shipped table by header name (e.g. ``"pressure_bar"``) as float arrays."""
    return {key: np.array([float(v) for v in column])
            for key, column in printed_columns(name).items()}


def static_tables() -> dict[float, dict[str, np.ndarray]]:
    """Tables 5.1-5.5 keyed by load in kg, each a dict of columns."""
    table = load_table("static")
    out = {}
    for load in LOADS_KG:
        mask = table["load_kg"] == load
        out[load] = {key: col[mask] for key, col in table.items()}
    return out
