"""
Tables 5.1-5.5 area columns and Table 5.7: which printed numbers follow from which.

Each derived column is recomputed from the printed columns it depends on and
compared value by value at the printed precision. A value *follows* when it
matches exactly to its printed precision, or *follows within input rounding*
when the gap is covered by the rounding of the printed inputs (first-order
propagation). The thesis computes areas and volumes with pi = 3.14: the area
columns of Tables 5.1-5.5 reproduce to the last printed digit only with it.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from pam_model.tables import LOADS_KG, printed_columns
from pam_model.thesis import lilly
from pam_model.thesis.muscle import FORCE_LAW_PRINTED, NEWTON_PER_BAR_CM2, MUSCLE_LENGTH_CM
from pam_model.thesis.precision import last_place, matches_printed, propagated_tolerance

PI_THESIS = 3.14

EXACT = "exact"
WITHIN_INPUT_ROUNDING = "within input rounding"
DOES_NOT_FOLLOW = "no"


@dataclass(frozen=True)
class ColumnCheck:
    """One printed column against its recomputation."""

    table: str
    column: str
    formula: str
    printed: list[str]
    computed: list[float]
    verdicts: list[str]
    labels: list[str]          # one per value, e.g. "P=2 bar"

    @property
    def follows(self) -> int:
        return sum(v != DOES_NOT_FOLLOW for v in self.verdicts)

    @property
    def all_follow(self) -> bool:
        return self.follows == len(self.verdicts)

    def as_dict(self) -> dict:
        return {"table": self.table, "column": self.column, "formula": self.formula,
                "printed": self.printed, "computed": self.computed, "verdicts": self.verdicts,
                "labels": self.labels, "follows": self.follows, "of": len(self.verdicts)}


def check_column(table: str, column: str, formula: str, printed: Sequence[str],
                 function: Callable[..., float], inputs: Sequence[Sequence[str]],
                 labels: Sequence[str]) -> ColumnCheck:
    """
    Recompute ``printed[i] = function(*inputs_i)`` and judge each value.

    ``inputs`` is a list of rows, each the printed strings the value depends on.
    """
    computed, verdicts = [], []
    for printed_value, row in zip(printed, inputs):
        values = [float(v) for v in row]
        result = float(function(*values))
        slack = propagated_tolerance(function, values, [0.5 * last_place(v) for v in row])
        if matches_printed(printed_value, result):
            verdict = EXACT
        elif matches_printed(printed_value, result, extra_tolerance=slack):
            verdict = WITHIN_INPUT_ROUNDING
        else:
            verdict = DOES_NOT_FOLLOW
        computed.append(result)
        verdicts.append(verdict)
    return ColumnCheck(table, column, formula, list(printed), computed, verdicts, list(labels))


def area_column_checks() -> list[ColumnCheck]:
    """Tables 5.1-5.5: Area = (pi/4) D_i^2 with pi = 3.14, one check per load."""
    static = printed_columns("static")
    checks = []
    for number, load in enumerate(LOADS_KG, start=1):
        rows = [i for i, v in enumerate(static["load_kg"]) if float(v) == load]
        checks.append(check_column(
            f"5.{number}", "area_cm2", "(3.14/4) * D_i^2",
            [static["area_cm2"][i] for i in rows],
            lambda d: PI_THESIS / 4 * d ** 2,
            [[static["inner_diameter_cm"][i]] for i in rows],
            [f"P={static['pressure_bar'][i]} bar" for i in rows]))
    return checks


def table_5_7_checks() -> list[ColumnCheck]:
    """Every derived column of Table 5.7 against its definition (rows 1-6; row 0 is all zeros)."""
    s = printed_columns("summary")
    rows = range(1, len(s["pressure_bar"]))

    def column(name):
        return [s[name][i] for i in rows]

    labels = [f"P={s['pressure_bar'][i]} bar" for i in rows]

    def inputs(*spec):
        # spec: (column, row offset) pairs
        return [[s[name][i + offset] for name, offset in spec] for i in rows]

    return [
        check_column("5.7", "length_cm", "L = 20 - X", column("length_cm"),
                     lambda x: MUSCLE_LENGTH_CM - x, inputs(("contraction_cm", 0)), labels),
        check_column("5.7", "delta_length_cm", "dL = L(previous) - L", column("delta_length_cm"),
                     lambda previous, now: previous - now,
                     inputs(("length_cm", -1), ("length_cm", 0)), labels),
        check_column("5.7", "volume_cm3", "V = (3.14/4) D_i^2 L", column("volume_cm3"),
                     lambda d, length: PI_THESIS / 4 * d ** 2 * length,
                     inputs(("inner_diameter_cm", 0), ("length_cm", 0)), labels),
        check_column("5.7", "delta_volume_cm3", "dV = V - V(previous)", column("delta_volume_cm3"),
                     lambda now, previous: now - previous,
                     inputs(("volume_cm3", 0), ("volume_cm3", -1)), labels),
        check_column("5.7", "dV_dL_cm2", "dV/dL = dV / dL", column("dV_dL_cm2"),
                     lambda dv, dl: dv / dl,
                     inputs(("delta_volume_cm3", 0), ("delta_length_cm", 0)), labels),
        check_column("5.7", "force_practical_N", "F = 10 P dV/dL (bar cm^2 -> N)",
                     column("force_practical_N"),
                     lambda p, dvdl: NEWTON_PER_BAR_CM2 * p * dvdl,
                     inputs(("pressure_bar", 0), ("dV_dL_cm2", 0)), labels),
        check_column("5.7", "force_theory_N", "F = K_i(X) X (eqs. 1.1, 1.2, static)",
                     column("force_theory_N"),
                     lambda x: lilly.K_inflation(x) * x, inputs(("contraction_cm", 0)), labels),
        check_column("5.7", "force_theory_N", "F = 0.151P^3 + 1.651P^2 - 0.837P (section 3.3.1)",
                     column("force_theory_N"), lambda p: FORCE_LAW_PRINTED(p),
                     inputs(("pressure_bar", 0)), labels),
    ]


def verdict_counts(checks: Sequence[ColumnCheck]) -> dict[str, int]:
    verdicts = [v for check in checks for v in check.verdicts]
    return {key: verdicts.count(key) for key in (EXACT, WITHIN_INPUT_ROUNDING, DOES_NOT_FOLLOW)}


def describe(check: ColumnCheck) -> str:
    """``"6/6 follow"`` or ``"2/6 follow; not at P=3 bar, P=5 bar; worst |dev| 0.04"``."""
    text = f"{check.follows}/{len(check.verdicts)} follow"
    if not check.all_follow:
        bad = [label for label, v in zip(check.labels, check.verdicts) if v == DOES_NOT_FOLLOW]
        deviation = max(abs(float(p) - c) for p, c in zip(check.printed, check.computed))
        text += f"; not at {', '.join(bad)}; worst |dev| {deviation:.4g}"
    return text


__all__ = ["ColumnCheck", "area_column_checks", "table_5_7_checks", "describe",
           "verdict_counts", "PI_THESIS", "EXACT", "WITHIN_INPUT_ROUNDING", "DOES_NOT_FOLLOW"]
