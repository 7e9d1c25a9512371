"""`pam calibrate`: CSV of (mV, mm) -> fitted Hall calibration and the driver's parameter YAML."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from pam_core.driver import calibrate
from pam_model.sensor import HallCalibration, HallSensor


def write_pairs(tmp_path, rows, header="millivolts,contraction_mm"):
    path = tmp_path / "pairs.csv"
    lines = ([header] if header else []) + [f"{mv},{mm}" for mv, mm in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_recovers_a_known_calibration_from_quantised_readings(tmp_path, capsys):
    truth = HallCalibration((-0.06, 0.024))
    sensor = HallSensor(truth)
    contraction_mm = np.linspace(0.0, 50.0, 11)
    rows = [(sensor.millivolts(x / 1000.0), x) for x in contraction_mm]
    out = tmp_path / "cal.yaml"
    assert calibrate.main([str(write_pairs(tmp_path, rows)), "-o", str(out)]) == 0
    params = yaml.safe_load(out.read_text())
    c = params["driver"]["ros__parameters"]["calibration"]
    assert c == pytest.approx([-0.06, 0.024], abs=2e-4)
    printed = capsys.readouterr().out
    assert "RMS residual" in printed and "wrote" in printed
    # residuals are the ADC quantisation only: < one 4.9 mV step (0.12 mm at 24 mm/V)
    rms_mm = float(printed.split("RMS residual ")[1].split()[0])
    assert 0.0 < rms_mm < 0.12


def test_quadratic_fit_and_yaml_on_stdout(tmp_path, capsys):
    rows = [(mv, 1000 * (-0.05 + 0.01 * mv / 1000 + 0.002 * (mv / 1000) ** 2)) for mv in range(2500, 4600, 200)]
    assert calibrate.main([str(write_pairs(tmp_path, rows, header=None)), "--degree", "2",
                           "--node-name", "pam_driver"]) == 0
    printed = capsys.readouterr().out
    document = yaml.safe_load(printed.split("---\n", 1)[1])
    assert document["pam_driver"]["ros__parameters"]["calibration"] == pytest.approx([-0.05, 0.01, 0.002], abs=1e-9)


@pytest.mark.parametrize("content, message", [
    ("mv,mm\n2500,0\n2600\n", "expected 2 columns"),
    ("mv,mm\n2500,0\n2600,abc\n", "not two numbers"),
    ("mv,mm\n2500,0\n6000,10\n", "outside the sensor"),
    ("mv,mm\n2500,0\nnan,10\n", "finite"),
    ("mv,mm\n2500,0\n", "at least 2 distinct"),
    ("mv,mm\n2500,0\n2500,1\n2500,2\n", "at least 2 distinct"),
    ("", "at least 2 distinct"),
])
def test_bad_input_is_a_clear_error_with_exit_2(tmp_path, capsys, content, message):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    out = tmp_path / "cal.yaml"
    assert calibrate.main([str(path), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.startswith("pam calibrate:")
    assert not out.exists()


def test_missing_file_and_bad_degree(tmp_path, capsys):
    assert calibrate.main([str(tmp_path / "none.csv")]) == 2
    assert "cannot read" in capsys.readouterr().err
    path = write_pairs(tmp_path, [(2500, 0), (3000, 12)])
    assert calibrate.main([str(path), "--degree", "0"]) == 2
    assert "degree must be >= 1" in capsys.readouterr().err


def test_non_monotonic_fit_warns(tmp_path, capsys):
    rows = [(2500, 0), (3000, 10), (3500, 12), (4000, 10), (4500, 0)]
    assert calibrate.main([str(write_pairs(tmp_path, rows)), "--degree", "2"]) == 0
    assert "not monotonic" in capsys.readouterr().err


def test_written_yaml_is_accepted_by_the_driver_config(tmp_path):
    from pam_core.driver.config import DriverSettings, configure, rig_defaults, set_defaults
    from pam_core.settings import build

    rows = [(2500, 0.0), (3500, 25.0), (4500, 50.0)]
    out = tmp_path / "cal.yaml"
    assert calibrate.main([str(write_pairs(tmp_path, rows)), "-o", str(out)]) == 0
    coefficients = yaml.safe_load(out.read_text())["driver"]["ros__parameters"]["calibration"]
    rig = rig_defaults()
    settings = build(DriverSettings, {"calibration": coefficients}, defaults=set_defaults(rig))
    config = configure(settings, rig)
    assert float(config.hall.contraction_for_millivolts(3500)) == pytest.approx(0.025)
