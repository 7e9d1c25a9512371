"""
Quadratic trend lines of Figures 5.1-5.10, fitted to Tables 5.1-5.5.

Each load gives two figures: area vs contraction (odd figures) and area vs
pressure (even figures), area in cm^2, contraction in cm, pressure in bar. The
thesis's trend lines are spreadsheet least-squares quadratics, i.e.
``numpy.polyfit(..., 2)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pam_model.tables import static_tables

# Figure numbers per load (kg): (area vs contraction, area vs pressure).
FIGURES = {0.0: ("5.1", "5.2"), 2.5: ("5.3", "5.4"), 5.0: ("5.5", "5.6"), 7.5: ("5.7", "5.8"),
           10.0: ("5.9", "5.10")}


@dataclass(frozen=True)
class TrendLines:
    """Quadratic fits for one load, coefficients highest power first."""

    load_kg: float
    area_vs_contraction: np.ndarray   # cm^2 as a function of contraction in cm
    area_vs_pressure: np.ndarray      # cm^2 as a function of pressure in bar


def fit_quadratic(abscissa, ordinate) -> np.ndarray:
    """
    Least-squares quadratic, highest power first (a spreadsheet's polynomial trend line).

    Raises
    ------
    ValueError
        With fewer than three points or non-finite data.

    """
    abscissa = np.asarray(abscissa, dtype=float)
    ordinate = np.asarray(ordinate, dtype=float)
    if abscissa.shape != ordinate.shape or abscissa.size < 3:
        raise ValueError("a quadratic needs >= 3 paired points, "
                         f"got {abscissa.size} and {ordinate.size}")
    if not (np.all(np.isfinite(abscissa)) and np.all(np.isfinite(ordinate))):
        raise ValueError("trend-line data must be finite")
    return np.polyfit(abscissa, ordinate, 2)


def trend_lines() -> dict[float, TrendLines]:
    """Both trend lines for every load of Tables 5.1-5.5, keyed by load in kg."""
    out = {}
    for load, table in static_tables().items():
        out[load] = TrendLines(
            load_kg=load,
            area_vs_contraction=fit_quadratic(table["contraction_cm"], table["area_cm2"]),
            area_vs_pressure=fit_quadratic(table["pressure_bar"], table["area_cm2"]),
        )
    return out
