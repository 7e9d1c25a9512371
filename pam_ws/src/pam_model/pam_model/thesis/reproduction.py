"""
The thesis reproduction as rows: quantity | thesis | computed | match.

Everything in the "computed" column is computed here from the tables and the
literal formulas. The thesis's printed values appear only in ``PRINTED`` below,
as the strings the thesis prints (their precision is the comparison's).

Row status:

- ``yes``: the computed value rounds to the printed one at the printed precision;
- ``NO``: it does not (a regression: ``pam thesis`` exits 1);
- ``n/a``: not printed in the thesis (computed for completeness);
- ``differs (documented)``: a printed number known not to follow from the
  thesis's own formulas or tables (model-notes.md); reported, not counted.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import lru_cache

import control
import numpy as np

from pam_model.tables import LOADS_KG
from pam_model.thesis import arm as arm_model
from pam_model.thesis import ibc, muscle, summary_table
from pam_model.thesis.muscle import highest_first
from pam_model.thesis.precision import last_place, matches_printed, matches_truncated
from pam_model.thesis.trend_lines import FIGURES, trend_lines

MATCH, MISMATCH, NOT_PRINTED, DOCUMENTED = "yes", "NO", "n/a", "differs (documented)"

# ---- The thesis column: printed values, typed in only to compare against. ----
PRINTED = {
    # Trend lines, highest power first: {(load kg, which): (where, coefficients)}
    "trend": {
        (0.0, "area_vs_contraction"): ("Fig 5.1", ("-0.0008", "0.4025", "0.798")),
        (5.0, "area_vs_pressure"): ("eq. 3.8", ("0.0151", "0.1651", "0.7041")),
        (5.0, "area_vs_contraction"): ("eq. 3.8", ("-3e-5", "0.4119", "0.7608")),
    },
    # Section 3.3.1
    "force_law": ("0.151", "1.651", "-0.837"),                  # P^3, P^2, P
    "xddot_pressure": ("0.0302", "0.3302", "-0.1674"),          # P^3, P^2, P
    "xddot_spring": ("0.32", "2.18", "5.42"),                   # x^3, x^2, x
    "xddot_damping": ("0.008", "0.26", "2.52"),                 # xdot^3, xdot^2, xdot
    "a21": ("-0.96", "-4.36", "-5.42"),
    "a22": ("-0.024", "-0.52", "-2.52"),
    "b21": ("0.0906", "0.6604", "-0.1674"),
    "muscle_A": (("0", "1"), ("-10.74", "-3.84")),
    "muscle_B": ("0", "1.52"),
    # Section 3.3.2
    "inertia": "0.9",
    "angle_rate": "58.13",
    "arm_A": (("0", "0.4038", "0.039"), ("0", "0", "1"), ("0.706", "5.72", "0")),
    "arm_B": ("0", "0", "0.34"),
    # Appendix F results as model-notes.md records them (place / ss2tf on the arm model)
    "place_gain": ("364225.8", "18167.98", "602.94"),
    "closed_loop_num": ("0.01326", "0.1373"),
    "closed_loop_den": ("1", "205", "11000", "50000"),
    # Table 5.7 at 2 bar, against the section 3.3.1 force law
    "table_5_7_force_2bar": "36.07",
}
# Context from model-notes.md (not printed in the thesis): peak inverse input.
MODEL_NOTES_PEAK_INVERSE = {("triangle", 1.0): "~1.2e4", ("triangle", 0.1): "~3.3e4"}


@dataclass(frozen=True)
class Row:
    quantity: str
    thesis: str          # printed text, or "not printed"
    computed: object     # float, or text for aggregated checks
    match: str
    source: str
    note: str = ""


def compared(quantity: str, printed: str, computed: float, source: str, note: str = "",
             truncated: bool = False) -> Row:
    """Make a counted row; ``truncated`` for a number the thesis cut rather than rounded."""
    check = matches_truncated if truncated else matches_printed
    status = MATCH if check(printed, float(computed)) else MISMATCH
    return Row(quantity, printed, float(computed), status, source, note)


def documented(quantity: str, printed: str, computed: float, source: str, note: str) -> Row:
    """Make the row of a printed number known not to follow; ``yes`` if it happens to."""
    status = MATCH if matches_printed(printed, float(computed)) else DOCUMENTED
    return Row(quantity, printed, float(computed), status, source, note)


def not_printed(quantity: str, computed, source: str, note: str = "",
                thesis: str = "not printed") -> Row:
    value = float(computed) if isinstance(computed, (int, float, np.floating)) else computed
    return Row(quantity, thesis, value, NOT_PRINTED, source, note)


def _polynomial_rows(name: str, printed, computed, variable: str, source: str) -> list[Row]:
    powers = range(len(printed), 0, -1)
    return [compared(f"{name}: {variable}^{p} coeff" if p > 1 else f"{name}: {variable} coeff",
                     text, value, source)
            for p, text, value in zip(powers, printed, computed)]


def trend_line_rows(fits) -> list[Row]:
    rows = []
    for load, fit in fits.items():
        for which, variable in (("area_vs_contraction", "x"), ("area_vs_pressure", "P")):
            figure = FIGURES[load][0 if which == "area_vs_contraction" else 1]
            coefficients = getattr(fit, which)
            printed = PRINTED["trend"].get((load, which))
            for power, value in zip((2, 1, 0), coefficients):
                quantity = (f"Fig {figure} {load:g} kg {which.replace('_', ' ')}: "
                            f"{variable}^{power} coeff")
                if printed:
                    source = f"{printed[0]} (Table 5.{_table_of(load)})"
                    rows.append(compared(quantity, printed[1][2 - power], value, source))
                else:
                    rows.append(not_printed(quantity, value,
                                            f"Table 5.{_table_of(load)}, polyfit deg 2"))
    return rows


def _table_of(load: float) -> int:
    """Table number (5.x) of a load: Tables 5.1-5.5 are 0, 2.5, 5, 7.5, 10 kg."""
    return LOADS_KG.index(load) + 1


def muscle_rows(fits) -> list[Row]:
    five = fits[5.0]
    derived = muscle.force_law_from_area_fits(five.area_vs_pressure, five.area_vs_contraction)
    d = highest_first(derived, 3)[:3]
    rows = [
        compared("F from eq. 3.8: P^3 coeff", PRINTED["force_law"][0], d[0], "sec 3.3.1",
                 "[P A(P) - P 20 dA/dx] * 10 on the 5 kg fits"),
        compared("F from eq. 3.8: P^2 coeff", PRINTED["force_law"][1], d[1], "sec 3.3.1"),
        documented("F from eq. 3.8: P coeff", PRINTED["force_law"][2], d[2], "sec 3.3.1",
                   "the derivation gives -75.3P; "
                   "the printed -0.837P is used as the thesis's input"),
    ]
    lin = muscle.muscle_linear()
    model = lin.model
    for key, polynomial, variable in (("xddot_pressure", model.pressure_term, "P"),
                                      ("xddot_spring", model.spring_term, "x"),
                                      ("xddot_damping", model.damping_term, "xdot")):
        rows += _polynomial_rows(f"xddot {key.split('_')[1]} term", PRINTED[key],
                                 highest_first(polynomial, 3)[:3], variable, "sec 3.3.1")
    for key, polynomial, variable in (("a21", lin.a21, "X1"), ("a22", lin.a22, "X2"),
                                      ("b21", lin.b21, "P")):
        coefficients = highest_first(polynomial, 2)
        rows += [compared(f"{key}: {variable}^{p} coeff" if p else f"{key}: constant", text,
                          value, "sec 3.3.1", "d xddot / d state, numpy.polynomial.deriv")
                 for p, text, value in zip((2, 1, 0), PRINTED[key], coefficients)]
    rows += _matrix_rows("muscle A", PRINTED["muscle_A"], lin.A, "sec 3.3.1")
    rows += _matrix_rows("muscle B", (PRINTED["muscle_B"],), lin.B.reshape(1, -1), "sec 3.3.1",
                         vector=True)
    return rows


def _matrix_rows(name, printed, computed, source, vector=False, notes=None,
                 truncated=()) -> list[Row]:
    rows = []
    for i, printed_row in enumerate(printed):
        for j, text in enumerate(printed_row):
            label = f"{name}[{j + 1}]" if vector else f"{name}[{i + 1},{j + 1}]"
            note = (notes or {}).get(label, "")
            rows.append(compared(label, text, computed[i][j], source, note,
                                 truncated=(i, j) in truncated))
    return rows


def arm_rows() -> list[Row]:
    arm = arm_model.ThesisArm()
    lin = arm_model.arm_linear(arm)
    notes = {
        "arm A[1,2]": "a12 = ab X3 cos X2 / l (printed with X2 for X3), X3 = 58.13",
        "arm A[3,2]": "a32 = (MgL cos X2 + ab F cos X2/(l-X1)) / I, g = 9.8",
        "arm A[3,1]": "printed truncated, not rounded: 0.70652 -> 0.706",
    }
    rows = [
        compared("I = M L^2 / 2 (kg m^2)", PRINTED["inertia"], arm.inertia, "sec 3.3.2"),
        compared("X3 = l xdot / (ab sin theta) (rad/s)", PRINTED["angle_rate"], lin.angle_rate,
                 "eq. 3.12", "xdot = 2.29 (cm/s) used with lengths in m"),
    ]
    rows += _matrix_rows("arm A", PRINTED["arm_A"], lin.A, "sec 3.3.2", notes=notes,
                         truncated=arm_model.TRUNCATED_ENTRIES_A)
    rows += _matrix_rows("arm B", (PRINTED["arm_B"],), lin.B.reshape(1, -1), "sec 3.3.2",
                         vector=True)
    consistent = arm_model.arm_linear(arm.consistent_units())
    rows += [
        not_printed("X3 in consistent units (rad/s)", consistent.angle_rate, "eq. 3.12",
                    "xdot = 0.0229 m/s"),
        not_printed("arm A[1,2] in consistent units", consistent.A[0, 1], "sec 3.3.2"),
        documented("arm A[1,2] as typeset (ab X2 cos X2 / l)", PRINTED["arm_A"][0][1],
                   arm_model.a12_as_printed(arm), "sec 3.3.2",
                   "the printed formula has X2 where X3 is meant"),
        documented("arm A[3,2] as typeset (/0.9 on 2nd term only)", PRINTED["arm_A"][2][1],
                   arm_model.a32_as_printed(arm), "sec 3.3.2",
                   "the printed formula misplaces 1/I"),
        documented("arm A[3,1] rounded (not truncated)", PRINTED["arm_A"][2][0],
                   round(float(lin.A[2, 0]), 3), "sec 3.3.2",
                   "0.70652 rounds to 0.707; the thesis cut it"),
        documented("arm A[3,2] with g = 9.81", PRINTED["arm_A"][2][1],
                   arm_model.arm_linear(arm_model.ThesisArm(gravity=9.81)).A[2, 1], "sec 3.3.2",
                   "5.727 prints as 5.73: the thesis used g = 9.8"),
    ]
    return rows


def control_rows() -> list[Row]:
    gain = ibc.place_gain()
    G = ibc.thesis_closed_loop()
    num, den = _tf_coefficients(G)
    rows = [compared(f"place gain K[{i + 1}]", text, value, "App. F (model-notes)",
                     "poles -100±1j, -5")
            for i, (text, value) in enumerate(zip(PRINTED["place_gain"], gain))]
    rows += [compared(f"closed loop num: s^{len(num) - 1 - i}", text, value,
                      "App. F (model-notes)")
             for i, (text, value) in enumerate(zip(PRINTED["closed_loop_num"], num))]
    rows += [compared(f"closed loop den: s^{len(den) - 1 - i}", text, value,
                      "App. F (model-notes)",
                      f"printed to ±{0.5 * last_place(text):g}" if last_place(text) > 1 else "")
             for i, (text, value) in enumerate(zip(PRINTED["closed_loop_den"], den))]
    raw = _raw_numerator()
    rows.append(not_printed("closed loop num s^2 (round-off, stripped)", raw[0], "ss2tf",
                            f"|c| < {ibc.ROUND_OFF_TOLERANCE:g} x max|num|: C B = 0 exactly"))
    unrounded = arm_model.arm_linear()
    rows.append(not_printed("place gain K[1] on unrounded arm A",
                            ibc.place_gain(unrounded.A, unrounded.B)[0],
                            "App. F", "App. F types A rounded as printed; K depends on it"))
    return rows


def _raw_numerator() -> np.ndarray:
    """ss2tf's numerator before ``strip_round_off``."""
    num, _ = control.tfdata(control.ss2tf(ibc.closed_loop_ss()))
    return np.asarray(num[0][0], float)


def _tf_coefficients(G) -> tuple[list[float], list[float]]:
    num, den = control.tfdata(G)
    return [float(c) for c in num[0][0]], [float(c) for c in den[0][0]]


def table_rows() -> list[Row]:
    rows = []
    for check in summary_table.area_column_checks() + summary_table.table_5_7_checks():
        quantity = f"Table {check.table} {check.column}: {check.formula}"
        thesis = f"{len(check.printed)} values"
        status = MATCH if check.all_follow else DOCUMENTED
        note = "pi = 3.14" if "3.14" in check.formula else ""
        rows.append(Row(quantity, thesis, summary_table.describe(check), status,
                        f"Table {check.table}", note))
    force = muscle.FORCE_LAW_PRINTED(2.0)
    rows.append(documented("F(2 bar), section 3.3.1 law, vs Table 5.7 force",
                           PRINTED["table_5_7_force_2bar"], force, "Table 5.7",
                           "6 N from the law vs 36 N in the table"))
    return rows


def tracking_runs() -> list[ibc.TrackingRun]:
    return [ibc.tracking_run(waveform, period, literal)
            for waveform in ibc.WAVEFORMS for period in (1.0, 0.1) for literal in (True, False)]


def tracking_rows(runs) -> list[Row]:
    rows = []
    for run in runs:
        variant = "literal" if run.literal else "corrected"
        label = f"App. F {run.waveform} T={run.period:g} s {variant}"
        context = MODEL_NOTES_PEAK_INVERSE.get((run.waveform, run.period)) if run.literal else None
        thesis = f"not printed (model-notes {context})" if context else "not printed"
        rows.append(not_printed(f"{label}: peak inverse input", run.peak_inverse_input, "App. F",
                                thesis=thesis, note="in the arm model's input units (bar)"))
        rows.append(not_printed(f"{label}: desired mean (m)", run.desired_mean, "App. F",
                                "offset h/2 = 0.025 m when the DC term survives"))
        rows.append(not_printed(f"{label}: max |desired - achieved| last period (m)",
                                run.last_period_max_error, "App. F",
                                "lsim(G, inv_ff, t) from rest"))
    response = ibc.initial_condition_response()
    rows.append(not_printed("App. F lsim(A-BK, x0=[0.01 1.4 0]): peak |x| (m)",
                            float(np.max(np.abs(response.outputs))),
                            "App. F", "the scripts' first, free response"))
    rows.append(not_printed("App. F lsim(A-BK, x0=[0.01 1.4 0]): x at 10 s (m)",
                            float(response.outputs[-1]), "App. F"))
    return rows


@dataclass(frozen=True)
class Reproduction:
    rows: list[Row]
    report: dict

    @property
    def mismatches(self) -> list[Row]:
        return [row for row in self.rows if row.match == MISMATCH]

    @property
    def all_match(self) -> bool:
        return not self.mismatches


@lru_cache(maxsize=1)
def reproduce() -> Reproduction:
    """Compute every row and the JSON report (contract keys first)."""
    fits = trend_lines()
    lin_muscle = muscle.muscle_linear()
    lin_arm = arm_model.arm_linear()
    num, den = _tf_coefficients(ibc.thesis_closed_loop())
    runs = tracking_runs()
    rows = (trend_line_rows(fits) + muscle_rows(fits) + arm_rows() + control_rows()
            + table_rows() + tracking_rows(runs))
    report = {
        "muscle_linear": {"A": lin_muscle.A.tolist(), "B": lin_muscle.B.tolist()},
        "arm_linear": {"A": lin_arm.A.tolist(), "B": lin_arm.B.tolist()},
        "place_gain": [float(k) for k in ibc.place_gain()],
        "closed_loop_tf": {"num": num, "den": den},
        "trend_lines": {
            f"{load:g}": {"area_vs_contraction": [float(c) for c in fit.area_vs_contraction],
                          "area_vs_pressure": [float(c) for c in fit.area_vs_pressure]}
            for load, fit in fits.items()},
        "appendix_f_matrices": {key: value.tolist() for key, value
                                in zip(("A", "B"), arm_model.appendix_f_matrices())},
        "place_poles": [[p.real, p.imag] for p in ibc.POLES],
        "tracking": [run.summary() for run in runs],
        "table_checks": [check.as_dict() for check in
                         summary_table.area_column_checks() + summary_table.table_5_7_checks()],
        "rows": [asdict(row) for row in rows],
    }
    mismatches = [row.quantity for row in rows if row.match == MISMATCH]
    report["all_match"] = not mismatches
    report["mismatches"] = mismatches
    report["counts"] = {status: sum(row.match == status for row in rows)
                        for status in (MATCH, MISMATCH, NOT_PRINTED, DOCUMENTED)}
    return Reproduction(rows, report)
