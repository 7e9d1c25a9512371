"""
`pam calibrate`: fit the Hall sensor calibration from (mV, mm) pairs measured against a scale.

Input: a CSV with two columns, the sensor output in millivolts as the PIC sends
it and the contraction read on the scale in millimetres (an optional header row
naming them). Output: the coefficients (lowest power first, m per V^k), the
residual at each pair, and a ROS parameter file for the driver::

    driver:
      ros__parameters:
        calibration: [c0, c1, ...]

The fit itself is ``pam_model.sensor.fit_calibration``.
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np
import yaml

from pam_model.sensor import MAX_MILLIVOLTS, HallCalibration, fit_calibration

MM = 1.0e-3  # m


class CalibrationInputError(ValueError):
    """The pairs file is missing, malformed or cannot determine a fit."""


def read_pairs(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(millivolts, contraction_m) from a two-column CSV; errors name the file and line."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise CalibrationInputError(f"cannot read {path}: {exc.strerror or exc}") from None
    millivolts, contraction = [], []
    for number, row in enumerate(csv.reader(text.splitlines()), start=1):
        cells = [c.strip() for c in row]
        if not any(cells) or cells[0].startswith("#"):
            continue
        if len(cells) != 2:
            raise CalibrationInputError(
                f"{path}:{number}: expected 2 columns (mV, mm), got {len(cells)}: {row}")
        try:
            mv, mm = float(cells[0]), float(cells[1])
        except ValueError:
            if not millivolts and not contraction:
                continue  # the header row
            raise CalibrationInputError(f"{path}:{number}: not two numbers: {row}") from None
        if not (math.isfinite(mv) and math.isfinite(mm)):
            raise CalibrationInputError(f"{path}:{number}: values must be finite: {row}")
        if not 0.0 <= mv <= MAX_MILLIVOLTS:
            raise CalibrationInputError(
                f"{path}:{number}: {mv:g} mV is outside the sensor's 0..{MAX_MILLIVOLTS} mV")
        millivolts.append(mv)
        contraction.append(mm * MM)
    return np.array(millivolts), np.array(contraction)


def fit(millivolts: np.ndarray, contraction_m: np.ndarray, degree: int):
    """
    Fit the calibration polynomial: return its coefficients and the residuals (m).

    Raise CalibrationInputError when the pairs cannot determine the fit.
    """
    if degree < 1:
        raise CalibrationInputError(f"degree must be >= 1, got {degree}")
    distinct = len(np.unique(millivolts))
    if distinct < degree + 1:
        raise CalibrationInputError(
            f"a degree-{degree} fit needs at least {degree + 1} distinct millivolt values, "
            f"got {distinct} (in {len(millivolts)} pairs)")
    coefficients, residuals = fit_calibration(millivolts, contraction_m, degree)
    return coefficients, residuals


def is_monotonic(coefficients, millivolts: np.ndarray) -> bool:
    """
    Tell whether the fitted curve is strictly monotonic over the measured range.

    Monotonic means one contraction per voltage.
    """
    volts = np.linspace(millivolts.min(), millivolts.max(), 200) / 1000.0
    slope = np.diff(HallCalibration(tuple(coefficients)).contraction_for_volts(volts))
    return bool(np.all(slope > 0) or np.all(slope < 0))


def parameter_yaml(coefficients, node_name: str, source: str, degree: int, rms_m: float) -> str:
    """Return the driver's ROS parameter file for these coefficients."""
    header = (f"# Hall calibration fitted by `pam calibrate` from {source}\n"
              f"# degree {degree}, RMS residual {rms_m / MM:.3f} mm; "
              "x[m] = c0 + c1*V + c2*V^2 + ... (V in volts)\n")
    body = {node_name: {"ros__parameters": {"calibration": [float(c) for c in coefficients]}}}
    return header + yaml.safe_dump(body, default_flow_style=None, sort_keys=False)


def report(millivolts, contraction_m, coefficients, residuals) -> str:
    lines = ["coefficients (lowest power first, m/V^k): "
             + ", ".join(f"{c:.6g}" for c in coefficients),
             f"{'mV':>8} {'measured mm':>12} {'fitted mm':>10} {'residual mm':>12}"]
    for mv, x, r in zip(millivolts, contraction_m, residuals):
        lines.append(f"{mv:8.0f} {x / MM:12.3f} {(x - r) / MM:10.3f} {r / MM:12.4f}")
    rms = float(np.sqrt(np.mean(np.square(residuals))))
    lines.append(f"RMS residual {rms / MM:.4f} mm, "
                 f"max |residual| {np.max(np.abs(residuals)) / MM:.4f} mm "
                 f"over {len(residuals)} pairs")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="pam calibrate", description=__doc__.strip().splitlines()[0],
        epilog="Example: pam calibrate pairs.csv --degree 2 -o calibration.yaml")
    parser.add_argument("pairs", type=Path, help="CSV of (millivolts, contraction mm) pairs")
    parser.add_argument("--degree", type=int, default=1, help="polynomial degree (default 1)")
    parser.add_argument("-o", "--output", type=Path,
                        help="write the driver parameter YAML here (default: print it)")
    parser.add_argument("--node-name", default="driver",
                        help="node name in the YAML (default: driver)")
    args = parser.parse_args(argv)
    try:
        millivolts, contraction = read_pairs(args.pairs)
        coefficients, residuals = fit(millivolts, contraction, args.degree)
    except CalibrationInputError as exc:
        print(f"pam calibrate: {exc}", file=sys.stderr)
        return 2
    print(report(millivolts, contraction, coefficients, residuals))
    if not is_monotonic(coefficients, millivolts):
        print("warning: the fitted curve is not monotonic over the measured range; "
              "use a lower degree or more pairs", file=sys.stderr)
    rms = float(np.sqrt(np.mean(np.square(residuals))))
    text = parameter_yaml(coefficients, args.node_name, str(args.pairs), args.degree, rms)
    if args.output is None:
        print("---")
        print(text, end="")
    else:
        try:
            args.output.write_text(text)
        except OSError as exc:
            print(f"pam calibrate: cannot write {args.output}: {exc.strerror or exc}",
                  file=sys.stderr)
            return 2
        print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
