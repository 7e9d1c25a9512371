"""
The tracker's parameters have one source.

The README's table and rig.yaml's tracker section are checked against ``TrackerSettings``.
"""
from __future__ import annotations

from pathlib import Path

import yaml

from pam_core.control.tracker_settings import TrackerSettings
from pam_core.settings import build, markdown_table

SRC = Path(__file__).resolve().parents[2] / "pam_ws" / "src"
README = SRC / "pam_controller" / "README.md"
BEGIN = "<!-- parameters: generated from TrackerSettings"
END = "<!-- end of parameters -->"


def readme_table() -> str:
    text = README.read_text()
    assert BEGIN in text and END in text, f"{README} lacks the generated parameter table markers"
    block = text.split(BEGIN, 1)[1].split("-->", 1)[1].split(END, 1)[0]
    return block.strip()


def test_readme_parameter_table_is_the_settings():
    expected = markdown_table(TrackerSettings)
    assert readme_table() == expected, (
        "README parameter table is stale; regenerate it with:\n  scripts/in-ws python -c "
        "'from pam_core.settings import markdown_table; from pam_core.control.tracker_settings "
        "import TrackerSettings; print(markdown_table(TrackerSettings))'")


def test_rig_yaml_tracker_section_is_valid_settings():
    section = yaml.safe_load((SRC / "pam_bringup" / "config" / "rig.yaml").read_text())
    values = section["/**/tracker"]["ros__parameters"]
    settings = build(TrackerSettings, values)        # unknown names, types, ranges: refused
    assert settings.reference == values["reference"]
