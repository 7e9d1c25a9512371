"""
Fit of the muscle's static map to Tables 5.1-5.5, and its error report.

Each table row is a rest pose: at pressure P the muscle holds the load W = m g.
Each load's 0-bar row is its zero reference (the load stretches the muscle by
``W * c_stretch`` before the pressure rises), so the table contraction is

    x_table(P, W) = x_free(P) - W * s(P)

with ``x_free`` the unloaded contraction and ``s(P) = C(P) - c_stretch`` the
pressure-dependent compliance (``muscle.static_force``). The model is linear in
its coefficients, so the fit is one least-squares solve: x_free with powers
P^2..P^4 (x_free(0) = 0 and flat at 0 bar: no contraction below the threshold),
s with powers P^2..P^3 (s(0) = 0: at 0 bar the braid's stiffness holds the load).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from pam_model import muscle as muscle_law
from pam_model.params import GRAVITY
from pam_model.tables import static_tables

FREE_POWERS = (2, 3, 4)
COMPLIANCE_POWERS = (2, 3)


@dataclass(frozen=True)
class StaticFit:
    """Result of ``fit_static_map``; coefficients lowest power first (bar -> cm, cm/N)."""

    free_contraction_cm: tuple
    compliance_cm_per_N: tuple
    residuals_cm: np.ndarray      # fitted minus table contraction, every table point
    rms_error_mm: float
    max_error_mm: float


def table_points():
    """(pressure_bar, load_N, contraction_cm) arrays over all 35 table points."""
    pressures, loads, contractions = [], [], []
    for load_kg, columns in static_tables().items():
        pressures.append(columns["pressure_bar"])
        loads.append(np.full(len(columns["pressure_bar"]), load_kg * GRAVITY))
        contractions.append(columns["contraction_cm"])
    return np.concatenate(pressures), np.concatenate(loads), np.concatenate(contractions)


def _coefficients(powers, values) -> tuple:
    out = [0.0] * (max(powers) + 1)
    for power, value in zip(powers, values):
        out[power] = float(value)
    return tuple(out)


def fit_static_map() -> StaticFit:
    """Least-squares fit of x_free(P) and s(P) to the 35 points of Tables 5.1-5.5."""
    pressure, load, contraction = table_points()
    design = np.column_stack([pressure ** k for k in FREE_POWERS]
                             + [-load * pressure ** k for k in COMPLIANCE_POWERS])
    solution = np.linalg.lstsq(design, contraction, rcond=None)[0]
    free = _coefficients(FREE_POWERS, solution[:len(FREE_POWERS)])
    comp = _coefficients(COMPLIANCE_POWERS, solution[len(FREE_POWERS):])
    residuals = design @ solution - contraction
    return StaticFit(free, comp, residuals, float(np.sqrt(np.mean(residuals ** 2)) * 10.0),
                     float(np.max(np.abs(residuals)) * 10.0))


def table_contraction_error(m: muscle_law.MuscleParams) -> np.ndarray:
    """
    Model minus table contraction (m) at every table point.

    Solves the static force balance of ``muscle`` (braid stretch included) for each
    point and references each load to its own 0-bar rest pose, as the tables do.
    The slack smoothing (``slack_force``) is left out: with it, zero load has no
    finite rest pose; at 2.5 kg and above its effect is below 1e-15 m.
    """
    def rest_pose(pressure_pa, load_n):
        return brentq(lambda x: float(muscle_law.unslackened_force(m, pressure_pa, x)) - load_n,
                      -0.05, 0.0999, xtol=1e-12)

    pressure, load, contraction = table_points()
    errors = []
    for p_bar, w, x_cm in zip(pressure, load, contraction):
        zero = rest_pose(0.0, w)
        errors.append(rest_pose(p_bar * muscle_law.BAR, w) - zero - x_cm * muscle_law.CM)
    return np.array(errors)


def fit_report(m: muscle_law.MuscleParams | None = None) -> dict:
    """Fit residuals and the static contraction error of a muscle parameter set, for the README."""
    m = m or muscle_law.MuscleParams()
    fit = fit_static_map()
    error = table_contraction_error(m)
    return {"fit_rms_mm": fit.rms_error_mm, "fit_max_mm": fit.max_error_mm,
            "model_rms_mm": float(np.sqrt(np.mean(error ** 2)) * 1e3),
            "model_max_mm": float(np.max(np.abs(error)) * 1e3),
            "free_contraction_cm": fit.free_contraction_cm,
            "compliance_cm_per_N": fit.compliance_cm_per_N}


if __name__ == "__main__":  # python -m pam_model.muscle_fit
    from pam_model.params import load_params
    report = fit_report(load_params().muscle)
    for key, value in report.items():
        print(f"{key}: {value}")
