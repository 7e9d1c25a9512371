"""bench/run.py: targets read as met / not met, rows refused without their fields."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

import run as bench_run  # noqa: E402


def row(value, target, ratio=None):
    return {"name": "x", "value": value, "unit": "u", "peer": "p", "peer_value": 1.0,
            "ratio": ratio, "command": "c", "target": target}


@pytest.mark.parametrize("value, ratio, target, met", [
    (0.9, None, "<= 1", True), (1.1, None, "<= 1", False),
    (5.0, None, ">= 5", True), (4.9, None, ">= 5", False),
    (1.003, None, "1 +- 0.005", True), (0.99, None, "1 +- 0.005", False),
    (100.0, 12.0, ">= 10 (ratio)", True), (100.0, 9.0, ">= 10 (ratio)", False),
    (float("nan"), None, "<= 1", False), (None, None, "<= 1", False),
])
def test_targets_are_read_as_met_or_not(value, ratio, target, met):
    assert bench_run.target_met(row(value, target, ratio)) is met


def test_rows_without_fields_or_with_unreadable_targets_are_refused():
    assert bench_run.target_met({"value": 1.0}) is None
    with pytest.raises(ValueError, match="lacks"):
        bench_run.check_row({"name": "x", "value": 1.0}, "bench_x.py")
    with pytest.raises(ValueError, match="not '<= X'"):
        bench_run.check_row(row(1.0, "about 1"), "bench_x.py")


def test_every_committed_row_has_a_readable_target():
    import json

    rows = json.loads((bench_run.RESULTS_JSON).read_text())
    for r in rows:
        if r.get("target") is not None:
            assert bench_run.target_met(r) is not None, (r["name"], r["target"])
