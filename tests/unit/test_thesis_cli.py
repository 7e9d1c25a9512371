"""`pam thesis [--json]`: the JSON run as a real subprocess, the rest in-process (2 s per start-up)."""
import json
import subprocess
from pathlib import Path

import pytest

from pam_model import thesis_report
from pam_model.thesis import reproduction

PAM = Path(__file__).resolve().parents[2] / ".venv" / "bin" / "pam"


def run_pam(*args):
    # a bound on a hang: on a loaded host the run takes minutes
    return subprocess.run([str(PAM), "thesis", *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def json_run():
    return run_pam("--json")


def test_json_exits_zero_and_parses(json_run):
    assert json_run.returncode == 0, json_run.stderr
    report = json.loads(json_run.stdout)
    assert report["all_match"] is True and report["mismatches"] == []


def test_json_contract_keys_and_shapes(json_run):
    report = json.loads(json_run.stdout)
    assert [len(r) for r in report["muscle_linear"]["A"]] == [2, 2] and len(report["muscle_linear"]["B"]) == 2
    assert [len(r) for r in report["arm_linear"]["A"]] == [3, 3, 3] and len(report["arm_linear"]["B"]) == 3
    assert len(report["place_gain"]) == 3
    assert len(report["closed_loop_tf"]["num"]) == 2 and len(report["closed_loop_tf"]["den"]) == 4
    assert set(report["trend_lines"]) == {"0", "2.5", "5", "7.5", "10"}
    for fits in report["trend_lines"].values():
        assert len(fits["area_vs_contraction"]) == 3 and len(fits["area_vs_pressure"]) == 3
    assert all(isinstance(v, float) for v in report["place_gain"])


def test_json_values_are_the_thesis_numbers(json_run):
    report = json.loads(json_run.stdout)
    assert report["muscle_linear"]["A"][1] == pytest.approx([-10.74, -3.84], abs=5e-3)
    assert report["arm_linear"]["A"][2][1] == pytest.approx(5.72, abs=5e-3)
    assert report["place_gain"] == pytest.approx([364225.8, 18167.98, 602.94], abs=0.05)
    assert report["closed_loop_tf"]["den"] == pytest.approx([1, 205, 11001, 50005])
    assert report["trend_lines"]["5"]["area_vs_pressure"] == pytest.approx([0.0151, 0.1651, 0.7041], abs=5e-5)


def test_table_output(capsys):
    assert thesis_report.main([]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [cell.strip() for cell in lines[0].split("|")] == ["quantity", "thesis", "computed", "match"]
    rows = [line for line in lines[2:] if line.count("|") == 3]
    assert any(line.startswith("arm A[1,2]") and line.rstrip().endswith("| yes") for line in rows)
    assert not any(line.rstrip().endswith("| NO") for line in rows)
    notes = lines[lines.index("notes:"):]
    assert any("pi = 3.14" in line for line in notes) and any("g = 9.8" in line for line in notes)


def test_bad_flag_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exit_info:
        thesis_report.main(["--bogus"])
    assert exit_info.value.code == 2 and "usage" in capsys.readouterr().err


def test_mismatch_exits_one_and_names_it(monkeypatch, capsys):
    monkeypatch.setitem(reproduction.PRINTED, "inertia", "0.8")
    reproduction.reproduce.cache_clear()
    try:
        assert thesis_report.main([]) == 1
        err = capsys.readouterr().err
        assert "I = M L^2 / 2" in err
    finally:
        monkeypatch.undo()
        reproduction.reproduce.cache_clear()
    assert thesis_report.main(["--json"]) == 0
