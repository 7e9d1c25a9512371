"""What a fit found: the estimates, the result, and the table, side file and params file."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
import yaml

from pam_model.identification.windows import WINDOW
from pam_model.params import RigParams


@dataclass(frozen=True)
class Estimate:
    """The fit's answer for one quantity (SI; ``unit``/``display`` say how to show it)."""

    name: str
    unit: str
    display: float
    default: float
    value: float
    ci: float  # 95 % half-width, SI (inf when undetermined)
    identifiable: bool
    reason: str = ""
    at_bound: bool = False
    description: str = ""
    # identified: the run determines it alone; combination: only together with others
    # (``IdentificationResult.combinations``); imprecise: fitted, but its interval is wide
    # against its value; fixed: not excited, kept at the default
    status: str = "identified"


@dataclass
class IdentificationResult:
    """What ``fit`` found; ``params`` is the set to write (validated)."""

    params: RigParams
    base: RigParams
    estimates: list
    training_rms: float  # m, windows' residual RMS, fitted set
    training_rms_default: float  # m, the same for the default set
    held_out_rms: float  # m, free-run simulation vs measured over the held-out parts
    held_out_rms_default: float
    noise_floor: float  # m, measurement noise estimated from quasi-static samples
    samples: int
    held_out_samples: int
    windows: int
    evaluations: int
    seconds: float
    residual_correlation_time: float  # samples, within windows
    correlations: dict = field(default_factory=dict)  # (name, name) -> correlation, |r| >= 0.9
    notes: list = field(default_factory=list)
    combinations: list = field(default_factory=list)  # uncertainty.Combination
    interval_windows: int = 0  # windows the intervals' sandwich is over
    interval_inflation: float = 1.0  # median interval over the Jacobian-only one

    def estimate(self, name: str) -> Estimate:
        for e in self.estimates:
            if e.name == name:
                return e
        raise KeyError(name)

    @property
    def dead_time(self) -> float:
        return self.estimate("dead_time").value

    @property
    def sensor_zero(self) -> float:
        return self.estimate("sensor_zero").value


def _shown(value: float, scale: float) -> str:
    if not math.isfinite(value):
        return "inf"
    return f"{value * scale:.4g}"


STATUS_SHOWN = {
    "identified": "yes",
    "combination": "only combined",
    "imprecise": "no: wide",
    "fixed": "no: default",
}


def _range(e: Estimate) -> str:
    if not math.isfinite(e.ci):
        return "undetermined"
    return f"{_shown(e.value - e.ci, e.display)} .. {_shown(e.value + e.ci, e.display)}"


def report_table(result: IdentificationResult) -> str:
    """
    Return the per-quantity table, the combinations and the errors, as plain text.

    Columns: the 95 % range (fitted +- the calibrated half-width) and whether the run
    identifies the quantity alone (``STATUS_SHOWN``); then each combination the run
    determines only as a whole, with the ratios it does determine.
    """
    rows = [("parameter", "unit", "default", "fitted", "95% CI +-", "95% range", "identified")]
    for e in result.estimates:
        rows.append((e.name, e.unit, _shown(e.default, e.display), _shown(e.value, e.display),
                     _shown(e.ci, e.display), _range(e), STATUS_SHOWN.get(e.status, e.status)))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    lines += [
        "",
        f"training fit error (windows of {WINDOW:g} s): {result.training_rms * 1e3:.4f} mm RMS "
        f"(default set {result.training_rms_default * 1e3:.4f} mm), {result.samples} samples",
        f"held-out simulation error: {result.held_out_rms * 1e3:.4f} mm RMS "
        f"(default set {result.held_out_rms_default * 1e3:.4f} mm), "
        f"{result.held_out_samples} samples",
        f"noise floor (quasi-static samples): {result.noise_floor * 1e3:.4f} mm",
        f"confidence intervals: 95 %, from the spread of the fit's gradient over "
        f"{result.interval_windows} windows (Student's t), {result.interval_inflation:.1f}x the "
        "Jacobian-only width (median); identified: not part of a combination and a half-width "
        "within a quarter of the value",
    ]
    lines += _combination_lines(result)
    for e in result.estimates:
        if e.status == "fixed":
            lines.append(f"not identifiable: {e.name}: {e.reason}; kept at the default")
        elif e.status == "imprecise":
            lines.append(f"not identified: {e.name}: {e.reason}")
    for (a, b), r in sorted(result.correlations.items()):
        lines.append(f"correlated: {a} and {b} (r = {r:+.3f})")
    lines += [f"note: {n}" for n in result.notes]
    return "\n".join(lines)


def _combination_lines(result: IdentificationResult) -> list:
    """Each combination: its members, the ratios the run determines, the run that splits it."""
    lines = []
    for c in result.combinations:
        ratios = "; ".join(
            f"{name}/{c.anchor} = {value:.5g} +- {ci:.2g}"
            for name, (value, ci) in c.ratios.items()
        )
        lines += [
            f"combination: {', '.join(c.members)} (condition index {c.condition:.0f}): each "
            "alone is not separately identifiable; the run determines "
            + (ratios or "their combination") + " (SI)",
            f"  to split them: {c.split_by}",
        ]
    return lines


def _plain(value):
    """Return numpy scalars and containers as plain Python (for YAML)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def report_dict(result: IdentificationResult) -> dict:
    """Return the report as plain data (side file), SI units; an undetermined interval is None."""
    return _plain(
        {
            "parameters": {
                e.name: {
                    "unit": "SI",
                    "default": e.default,
                    "value": e.value,
                    "ci95": e.ci if math.isfinite(e.ci) else None,
                    "identifiable": e.identifiable,
                    "status": e.status,
                    "reason": e.reason,
                    "at_bound": e.at_bound,
                    "description": e.description,
                }
                for e in result.estimates
            },
            "training_rms_m": result.training_rms,
            "training_rms_default_m": result.training_rms_default,
            "held_out_rms_m": result.held_out_rms,
            "held_out_rms_default_m": result.held_out_rms_default,
            "noise_floor_m": result.noise_floor,
            "samples": result.samples,
            "held_out_samples": result.held_out_samples,
            "windows": result.windows,
            "evaluations": result.evaluations,
            "seconds": result.seconds,
            "residual_correlation_time": result.residual_correlation_time,
            "interval_windows": result.interval_windows,
            "interval_inflation": result.interval_inflation,
            "combinations": [
                {
                    "members": list(c.members),
                    "anchor": c.anchor,
                    "condition_index": c.condition,
                    "ratios": {n: {"value": v, "ci95": ci} for n, (v, ci) in c.ratios.items()},
                    "split_by": c.split_by,
                }
                for c in result.combinations
            ],
            "correlations": [
                {"a": a, "b": b, "r": r} for (a, b), r in sorted(result.correlations.items())
            ],
            "dead_time_s": result.dead_time,
            "sensor_zero_m": result.sensor_zero,
            "notes": list(result.notes),
        }
    )


def params_yaml(p: RigParams, header: str = "") -> str:
    """``p`` in the layout ``params.load_params`` reads, with ``header`` as leading comments."""
    def plain(value):
        if isinstance(value, tuple):
            return [float(v) for v in value]
        return value

    data = {"name": p.name, "description": p.description}
    for section in ("valve", "regulator", "hall"):
        data[section] = {k: plain(v) for k, v in dataclasses.asdict(getattr(p, section)).items()}
    data["sensor_noise_std"] = p.sensor_noise_std
    for section in ("geometry", "muscle", "arm"):
        data[section] = {k: plain(v) for k, v in dataclasses.asdict(getattr(p, section)).items()}
    comment = (
        "".join(f"# {line}".rstrip() + "\n" for line in header.splitlines()) if header else ""
    )
    return comment + yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=99)
