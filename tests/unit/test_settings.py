"""pam_core.settings: one declaration per parameter (pure, no rclpy)."""
from __future__ import annotations

import re
from dataclasses import dataclass

import pytest

from pam_core.settings import (SettingError, build, changed, help_text, markdown_table, spec_of,
                               specs)
from pam_core.settings import setting


@dataclass(frozen=True)
class Example:
    rate: float = setting(500.0, "Samples per second.", unit="Hz", low=0.0, low_open=True)
    count: int = setting(3, "How many.", low=1, high=10)
    mode: str = setting("fast", "How to go.", choices=("fast", "slow"), live=True)
    gain: float = setting(0.5, "Learning gain.", low=0.0, high=1.0, live=True)
    flag: bool = setting(True, "A switch.", live=True)
    coefficients: tuple = setting((-0.0625, 0.025), "Calibration polynomial.", unit="m")

    def __post_init__(self):
        if self.mode == "slow" and self.gain > 0.8:
            raise SettingError("a slow mode needs gain <= 0.8")


def test_specs_carry_type_default_unit_range_and_access():
    rate = spec_of(Example, "rate")
    assert (rate.kind, rate.default, rate.unit, rate.read_only) == ("float", 500.0, "Hz", True)
    assert rate.constraint_text() == "> 0"
    assert spec_of(Example, "count").constraint_text() == "[1, 10]"
    assert spec_of(Example, "mode").constraint_text() == "one of: fast, slow"
    assert spec_of(Example, "coefficients").kind == "float_list"
    assert [s.name for s in specs(Example)] == ["rate", "count", "mode", "gain", "flag",
                                                "coefficients"]


def test_build_checks_every_value_and_widens_integers_for_floats():
    settings = build(Example, {"rate": 100, "coefficients": [0, 1]})
    assert settings.rate == 100.0 and isinstance(settings.rate, float)
    assert settings.coefficients == (0.0, 1.0)
    for values, words in (({"rate": 0.0}, "rate must be > 0 Hz"),
                          ({"rate": float("nan")}, "rate must be finite"),
                          ({"rate": "fast"}, "rate must be a number"),
                          ({"count": 11}, "count must be [1, 10]"),
                          ({"count": 2.5}, "count must be an integer"),
                          ({"mode": "medium"}, "mode must be one of: fast, slow"),
                          ({"flag": 1}, "flag must be true or false"),
                          ({"coefficients": "1,2"}, "coefficients must be a list"),
                          ({"mode": "slow", "gain": 0.9}, "a slow mode needs gain <= 0.8")):
        with pytest.raises(SettingError, match=re.escape(words)):
            build(Example, values)


def test_unknown_names_suggest_the_closest_declared_one():
    with pytest.raises(SettingError, match=r"unknown parameter 'rte' \(did you mean 'rate'\?\)"):
        build(Example, {"rte": 1.0})
    with pytest.raises(SettingError, match="the parameters are: coefficients, count"):
        build(Example, {"zzzzz": 1.0})


def test_changed_refuses_read_only_and_invalid_values_and_leaves_the_original():
    current = build(Example, {})
    new = changed(current, {"mode": "slow", "gain": 0.7})
    assert (new.mode, new.gain) == ("slow", 0.7)
    assert (current.mode, current.gain) == ("fast", 0.5)
    with pytest.raises(SettingError, match="rate is read-only"):
        changed(current, {"rate": 200.0})
    with pytest.raises(SettingError, match="gain must be"):
        changed(current, {"gain": 2.0})
    with pytest.raises(SettingError, match="slow mode needs gain"):
        changed(current, {"mode": "slow", "gain": 0.9})


def test_help_and_table_list_every_setting_with_its_description():
    text = help_text(Example, "example")
    table = markdown_table(Example)
    for spec in specs(Example):
        assert spec.name in text and spec.description in text
        assert f"`{spec.name}`" in table
    assert "rate (float, read-only) = 500 Hz" in text
    assert "mode (str, live) = 'fast'" in text


def test_a_default_outside_its_choices_is_a_declaration_error():
    with pytest.raises(ValueError, match="not among the choices"):
        setting("x", "Bad.", choices=("a", "b"))


def test_params_files_that_rcl_could_not_load_are_named_with_their_line(tmp_path):
    from pam_ros.node_main import ParameterError, check_params_file, params_files

    assert params_files(["x", "--ros-args", "-p", "a:=1", "--params-file", "f.yaml", "--",
                         "--params-file", "not-ros.yaml"]) == ["f.yaml"]
    good = tmp_path / "good.yaml"
    good.write_text("tracker:\n  ros__parameters:\n    amplitude: 0.01\n"
                    "/**:\n  ros__parameters:\n    use_sim_time: false\n")
    check_params_file(str(good))
    cases = {
        "missing.yaml": None,
        "broken.yaml": "tracker:\n  ros__parameters:\n    amplitude: [0.01\n",
        "flat.yaml": "amplitude: 0.01\n",
        "empty.yaml": "",
    }
    expected = {"missing.yaml": "does not exist", "broken.yaml": "line 4: not valid YAML",
                "flat.yaml": "section 'amplitude' has no 'ros__parameters'",
                "empty.yaml": "expected a mapping"}
    for name, text in cases.items():
        path = tmp_path / name
        if text is not None:
            path.write_text(text)
        with pytest.raises(ParameterError, match=re.escape(expected[name])):
            check_params_file(str(path))
