"""pam_model.params: shipped sets, loading errors, with_changes, scaled, no rclpy."""
import subprocess
import sys

import pytest

from pam_model.params import ParamsError, RigParams, available_sets, load_params, scaled


def test_shipped_sets_load_and_default_is_rig_default():
    assert {"rig_default", "thesis"} <= set(available_sets())
    p = load_params()
    assert isinstance(p, RigParams) and p.name == "rig_default"
    assert p.valve.max_pressure == pytest.approx(6.0e5)
    assert p.regulator.time_constant == pytest.approx(0.05)
    assert p.regulator.slew_rate == pytest.approx(2.0e6)
    assert p.sensor_noise_std >= 0.0
    thesis = load_params("thesis")
    assert (thesis.geometry.a, thesis.geometry.b, thesis.geometry.rest_length) == (0.04, 0.40, 0.40)
    assert thesis.arm.forearm_mass == 5.0 and thesis.arm.forearm_length == 0.6


def test_load_by_path_roundtrip(tmp_path):
    src = load_params.__globals__["resources"].files("pam_model").joinpath("params", "rig_default.yaml").read_text()
    path = tmp_path / "mine.yaml"
    path.write_text(src.replace("forearm_mass: 0.6", "forearm_mass: 0.7"))
    p = load_params(str(path))
    assert p.arm.forearm_mass == 0.7


@pytest.mark.parametrize("text, fragment", [
    ("arm: {forearm_mass: -1.0}", "forearm_mass"),
    ("arm: {forearm_mas: 1.0}", "unknown field"),
    ("bogus: 1", "unknown key"),
    ("regulator: {time_constant: fast}", "must be a number"),
    ("geometry: {a: 0.04, b: 0.40, rest_length: 0.5}", "not realisable"),
    ("muscle: {free_contraction_cm: [a, b]}", "list of numbers"),
    ("- just a list", "mapping"),
    ("valve: {taps: 255.5}", "whole number"),
    ("arm: {forearm_mass: 1.0", "not valid YAML"),
])
def test_invalid_files_give_clear_errors(tmp_path, text, fragment):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ParamsError, match=fragment):
        load_params(str(path))


def test_missing_set_and_file():
    with pytest.raises(ParamsError, match="unknown parameter set 'nope'.*rig_default"):
        load_params("nope")
    with pytest.raises(ParamsError, match="does not exist"):
        load_params("/nonexistent/dir/x.yaml")
    with pytest.raises(ValueError):  # ParamsError is a ValueError: nodes catch ValueError
        load_params("")


def test_with_changes_replaces_and_validates():
    p = load_params()
    q = p.with_changes(arm={"forearm_mass": 1.0}, sensor_noise_std=0.001)
    assert q.arm.forearm_mass == 1.0 and q.arm.com_distance == p.arm.com_distance
    assert q.sensor_noise_std == 0.001 and p.arm.forearm_mass == 0.6  # original untouched
    with pytest.raises(ParamsError):
        p.with_changes(regulator={"time_constant": 0.0})
    with pytest.raises(ParamsError, match="no field"):
        p.with_changes(nonsense=1)


def test_scaled_scales_model_parameters_only():
    p = load_params()
    q = scaled(p, 1.2)
    assert q.muscle.force_gain == pytest.approx(1.2)
    assert q.arm.forearm_mass == pytest.approx(0.72)
    assert q.arm.forearm_inertia == pytest.approx(1.2 * p.arm.forearm_inertia)
    assert q.arm.joint_damping == pytest.approx(1.2 * p.arm.joint_damping)
    assert q.regulator.time_constant == pytest.approx(0.06)
    assert q.geometry == p.geometry and q.valve == p.valve and q.hall == p.hall
    with pytest.raises(ParamsError):
        scaled(p, 0.0)


def test_pam_model_does_not_import_rclpy():
    code = ("import sys, pam_model.params, pam_model.plant, pam_model.statics, pam_model.inverse, "
            "pam_model.linearise, pam_model.simulate, pam_model.muscle_fit; "
            "assert 'rclpy' not in sys.modules, 'rclpy imported'")
    subprocess.run([sys.executable, "-c", code], check=True)
