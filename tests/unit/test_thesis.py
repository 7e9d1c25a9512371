"""Thesis reproduction (pam_model.thesis): every printed number, the quirks, Appendix F's bug."""
import math

import numpy as np
import pytest
import scipy.signal
from hypothesis import given
from hypothesis import strategies as st

from pam_model import tables
from pam_model.tables import static_tables
from pam_model.thesis import arm, ibc, lilly, muscle, precision, reproduction, summary_table, trend_lines

RESULT = reproduction.reproduce()
COUNTED = [row for row in RESULT.rows if row.match in (reproduction.MATCH, reproduction.MISMATCH)]


# ---- printed precision ----------------------------------------------------------------------

@pytest.mark.parametrize("printed, unit", [("0.4038", 1e-4), ("11000", 1e3), ("50000", 1e4), ("205", 1.0),
                                           ("-3e-5", 1e-5), ("0", 1.0), ("4.4730", 1e-4), ("364225.8", 0.1)])
def test_last_place(printed, unit):
    assert precision.last_place(printed) == pytest.approx(unit)


@pytest.mark.parametrize("printed, computed, expected", [
    ("0.4038", 0.40378879, True), ("0.4038", 0.40386, False), ("11000", 11001.0, True),
    ("11000", 11600.0, False), ("-3e-5", -3.244e-5, True), ("-3e-5", -3.6e-5, False),
    ("0.865463", 0.8654625, True), ("5.72", 5.7269, False), ("1", math.nan, False)])
def test_matches_printed(printed, computed, expected):
    assert precision.matches_printed(printed, computed) is expected


@pytest.mark.parametrize("printed, computed, expected", [
    ("0.706", 0.70652, True), ("0.706", 0.7059, False), ("0.706", 0.7071, False), ("-0.706", 0.7065, False)])
def test_matches_truncated(printed, computed, expected):
    assert precision.matches_truncated(printed, computed) is expected


@given(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False), st.integers(min_value=1, max_value=6))
def test_a_value_matches_its_own_rounding(value, decimals):
    printed = f"{value:.{decimals}f}"
    assert precision.matches_printed(printed, value)
    assert not precision.matches_printed(printed, float(printed) + 0.6 * 10.0 ** -decimals)


def test_as_printed_rounds_or_cuts():
    assert arm.as_printed(0.70652, 3) == 0.707
    assert arm.as_printed(0.70652, 3, truncate=True) == 0.706
    assert arm.as_printed(-0.70652, 3, truncate=True) == -0.706


@pytest.mark.parametrize("bad", ["", "abc", "1.2.3"])
def test_last_place_rejects_non_numbers(bad):
    with pytest.raises(ValueError):
        precision.last_place(bad)


# ---- every printed number the reproduction covers ---------------------------------------------

@pytest.mark.parametrize("row", COUNTED, ids=[row.quantity for row in COUNTED])
def test_printed_number_matches(row):
    assert row.match == reproduction.MATCH, f"{row.quantity}: thesis {row.thesis}, computed {row.computed}"


def test_all_model_notes_numbers_are_counted():
    """The numbers model-notes.md lists as reproducing are all compared, none left as n/a."""
    quantities = {row.quantity for row in COUNTED}
    expected = ([f"arm A[{i},{j}]" for i in (1, 2, 3) for j in (1, 2, 3)] + ["arm B[3]", "muscle A[2,1]",
                "muscle A[2,2]", "muscle B[2]", "X3 = l xdot / (ab sin theta) (rad/s)"]
                + [f"place gain K[{i}]" for i in (1, 2, 3)]
                + ["closed loop num: s^1", "closed loop num: s^0"] + [f"closed loop den: s^{p}" for p in (3, 2, 1, 0)]
                + [f"Fig 5.1 0 kg area vs contraction: x^{p} coeff" for p in (2, 1, 0)]
                + [f"Fig 5.5 5 kg area vs contraction: x^{p} coeff" for p in (2, 1, 0)]
                + [f"Fig 5.6 5 kg area vs pressure: P^{p} coeff" for p in (2, 1, 0)])
    assert set(expected) <= quantities
    assert RESULT.all_match and RESULT.report["mismatches"] == []


def test_unprinted_trend_lines_are_not_compared():
    rows = [row for row in RESULT.rows if row.quantity.startswith("Fig 5.")]
    assert len(rows) == 30
    assert sum(row.match == reproduction.NOT_PRINTED for row in rows) == 21
    assert all(row.thesis == "not printed" for row in rows if row.match == reproduction.NOT_PRINTED)


def test_known_inconsistencies_are_reported_not_hidden():
    documented = {row.quantity: row for row in RESULT.rows if row.match == reproduction.DOCUMENTED}
    assert documented["F from eq. 3.8: P coeff"].computed == pytest.approx(-75.3, abs=0.05)
    assert documented["F(2 bar), section 3.3.1 law, vs Table 5.7 force"].computed == pytest.approx(6.138)
    assert documented["arm A[3,2] with g = 9.81"].computed == pytest.approx(5.727, abs=5e-4)


# ---- independent checks of the key results -----------------------------------------------------

def test_trend_lines_are_least_squares_quadratics():
    fits = trend_lines.trend_lines()
    assert sorted(fits) == [0.0, 2.5, 5.0, 7.5, 10.0]
    five = static_tables()[5.0]
    expected, *_ = np.linalg.lstsq(np.vander(five["pressure_bar"], 3), five["area_cm2"], rcond=None)
    assert np.allclose(fits[5.0].area_vs_pressure, expected)


def test_fit_quadratic_rejects_bad_data():
    with pytest.raises(ValueError):
        trend_lines.fit_quadratic([0, 1], [1, 2])
    with pytest.raises(ValueError):
        trend_lines.fit_quadratic([0, 1, 2], [1, math.nan, 2])


def test_muscle_matrices_are_the_jacobian_of_the_literal_model():
    lin = muscle.muscle_linear()
    step = 1e-6
    x, v, p = 1.0, 2.29, 2.0
    f = lin.model.acceleration
    assert (f(x + step, v, p) - f(x - step, v, p)) / (2 * step) == pytest.approx(lin.A[1, 0], rel=1e-8)
    assert (f(x, v + step, p) - f(x, v - step, p)) / (2 * step) == pytest.approx(lin.A[1, 1], rel=1e-8)
    assert (f(x, v, p + step) - f(x, v, p - step)) / (2 * step) == pytest.approx(lin.B[1], rel=1e-8)


def test_muscle_mass_must_be_positive():
    with pytest.raises(ValueError):
        muscle.acceleration_model(mass_kg=0.0)


def test_arm_matrices_are_the_jacobian_of_the_literal_state_equations():
    thesis_arm = arm.ThesisArm()
    lin = arm.arm_linear(thesis_arm)
    state = lin.operating_state
    step = 1e-7
    jacobian = np.empty((3, 3))
    for j in range(3):
        dx = np.zeros(3)
        dx[j] = step
        jacobian[:, j] = (arm.arm_state_derivative(state + dx, 2.0, thesis_arm)
                          - arm.arm_state_derivative(state - dx, 2.0, thesis_arm)) / (2 * step)
    assert np.allclose(jacobian, lin.A, rtol=1e-6, atol=1e-8)
    dp = (arm.arm_state_derivative(state, 2.0 + step, thesis_arm)
          - arm.arm_state_derivative(state, 2.0 - step, thesis_arm)) / (2 * step)
    assert np.allclose(dp, lin.B, rtol=1e-6, atol=1e-8)


def test_consistent_units_give_a_hundredth_of_the_angle_rate():
    assert arm.ThesisArm().consistent_units().angle_rate() == pytest.approx(0.5813, abs=1e-4)


def test_appendix_f_matrices_equal_the_scripts():
    A, B = arm.appendix_f_matrices()
    assert np.array_equal(A, np.array([[0, 0.4038, 0.039], [0, 0, 1], [0.706, 5.72, 0]]))
    assert np.array_equal(B, np.array([[0], [0], [0.34]]))


def test_place_gain_puts_the_poles_where_asked():
    A, B = arm.appendix_f_matrices()
    K = ibc.place_gain()
    poles = np.sort_complex(np.linalg.eigvals(A - B @ K.reshape(1, -1)))
    assert np.allclose(poles, np.sort_complex(np.array(ibc.POLES)), atol=1e-6)
    independent = scipy.signal.place_poles(A, B, ibc.POLES).gain_matrix.ravel()
    assert np.allclose(K, independent, rtol=1e-8)


def test_closed_loop_is_the_pole_polynomial_with_cb_zero():
    import control
    num, den = control.tfdata(ibc.thesis_closed_loop())
    assert np.allclose(den[0][0], np.real(np.poly(ibc.POLES)))       # [1, 205, 11001, 50005]
    assert np.allclose(num[0][0], [0.039 * 0.34, 0.4038 * 0.34])      # C A B and C A^2 B terms
    assert len(num[0][0]) == 2


def test_free_response_from_the_scripts_x0_decays():
    response = ibc.initial_condition_response()
    assert response.outputs[0] == pytest.approx(0.01)
    assert abs(response.outputs[-1]) < 1e-12


def test_strip_round_off():
    assert np.array_equal(ibc.strip_round_off([5.7e-14, 0.01326, 0.1373]), [0.01326, 0.1373])
    assert np.array_equal(ibc.strip_round_off([1e-3, 1.0]), [1e-3, 1.0])
    with pytest.raises(ValueError):
        ibc.strip_round_off([0.0, 0.0])


# ---- Appendix F: literal bug vs corrected reference -------------------------------------------

@pytest.mark.parametrize("period", [0.1, 1.0])
def test_literal_triangle_loses_its_offset(period):
    literal = ibc.appendix_f_reference("triangle", period, literal=True)
    corrected = ibc.appendix_f_reference("triangle", period, literal=False)
    assert literal.frequencies[0] != 0.0                 # DC slot overwritten by the first harmonic
    assert literal.amplitudes[-1] == 0.0 and literal.frequencies[-1] == 0.0   # last slot never written
    t = ibc.appendix_f_time(period)
    assert abs(np.mean(literal.evaluate(t))) < 1e-3
    assert np.mean(corrected.evaluate(t)) == pytest.approx(ibc.HEIGHT / 2, abs=1e-3)
    y = corrected.evaluate(t)
    assert y.min() > -1e-3 and y.max() < ibc.HEIGHT + 1e-3   # 0..h triangle


@pytest.mark.parametrize("period", [0.1, 1.0])
def test_literal_sinusoid_is_a_mangled_parabola_and_corrected_is_a_sine(period):
    t = ibc.appendix_f_time(period)
    literal = ibc.appendix_f_reference("sinusoidal", period, literal=True)
    omega = 2 * np.pi / period
    # parabola's series: harmonics n = 1..4 with alternating signs, amplitude 4L/pi^2 independent of h
    assert np.allclose(literal.frequencies[:4], omega * np.arange(1, 5))
    assert np.allclose(literal.amplitudes[:4], [4 * (-1) ** n * (period / 2) / (n * np.pi) ** 2 for n in range(1, 5)])
    assert literal.amplitudes[0] != pytest.approx(np.pi ** 2 / 3)        # the pi^2/3 DC term is overwritten
    assert np.array_equal(ibc.appendix_f_reference("sinusoidal", period, True, height=1.0).amplitudes,
                          literal.amplitudes)
    corrected = ibc.appendix_f_reference("sinusoidal", period, literal=False).evaluate(t)
    assert np.allclose(corrected, ibc.HEIGHT / 2 + ibc.HEIGHT / 2 * np.sin(omega * t), atol=1e-12)
    # the literal signal is not a sine: it has content at 2*omega
    y = literal.evaluate(t)
    second = abs(np.mean(y * np.cos(2 * omega * t))) * 2
    assert second == pytest.approx(abs(literal.amplitudes[1]), rel=0.02)


@pytest.mark.parametrize("period, expected", [(1.0, 1.2e4), (0.1, 3.3e4)])
def test_literal_triangle_peak_inverse_input_as_model_notes_say(period, expected):
    run = ibc.tracking_run("triangle", period, literal=True)
    assert run.peak_inverse_input == pytest.approx(expected, rel=0.05)


@pytest.mark.parametrize("waveform", ibc.WAVEFORMS)
@pytest.mark.parametrize("literal", [True, False])
def test_inverse_input_tracks_after_the_transient(waveform, literal):
    run = ibc.tracking_run(waveform, 1.0, literal)
    span = np.ptp(run.desired)
    assert run.last_period_max_error < 0.01 * span
    assert run.max_error > run.last_period_max_error     # the start-up transient is real


def test_harmonic_inverse_single_harmonic_is_one_over_g():
    G = ibc.thesis_closed_loop()
    t = np.linspace(0, 1, 11)
    u = ibc.harmonic_inverse(G, [1.0], [3.0], t)
    inverse = 1 / ibc.frequency_response(G, [3.0])[0]
    assert np.allclose(u, abs(inverse) * np.cos(3.0 * t + np.angle(inverse)))


@pytest.mark.parametrize("amplitudes, frequencies, phases", [([1.0, 2.0], [1.0], None), ([1.0], [math.inf], None),
                                                             ([math.nan], [1.0], None), ([1.0], [1.0], [0.0, 1.0])])
def test_harmonic_inverse_rejects_bad_harmonics(amplitudes, frequencies, phases):
    with pytest.raises(ValueError):
        ibc.harmonic_inverse(ibc.thesis_closed_loop(), amplitudes, frequencies, [0.0, 0.1], phases)


@pytest.mark.parametrize("waveform, period", [("square", 1.0), ("triangle", 0.0), ("triangle", -1.0),
                                              ("sinusoidal", math.nan)])
def test_reference_rejects_bad_arguments(waveform, period):
    with pytest.raises(ValueError):
        ibc.appendix_f_reference(waveform, period)


# ---- Lilly coefficients and the tables ---------------------------------------------------------

def test_lilly_coefficients_and_hysteresis():
    assert lilly.K_inflation(0.0) == pytest.approx(27.10)
    assert lilly.K_deflation(1.0) == pytest.approx(3.6 + 20.7 + 47.23)
    assert lilly.B_inflation(2.0) == pytest.approx(0.16 + 2.6 + 12.6)
    assert lilly.B_deflation(0.0) == pytest.approx(14.48)
    x = np.linspace(0, 5, 11)
    assert np.all(lilly.K_deflation(x) > lilly.K_inflation(x))
    assert np.all(lilly.B_deflation(x) > lilly.B_inflation(x))


def test_area_columns_need_pi_3_14():
    checks = summary_table.area_column_checks()
    assert all(c.verdicts.count(summary_table.EXACT) == 7 for c in checks)
    static = tables.printed_columns("static")
    true_pi = [abs(math.pi / 4 * float(d) ** 2 - float(a)) <= 0.5 * precision.last_place(a)
               for d, a in zip(static["inner_diameter_cm"], static["area_cm2"])]
    assert not all(true_pi)


def test_table_5_7_force_columns():
    checks = {(c.column, c.formula): c for c in summary_table.table_5_7_checks()}
    practical = next(c for (column, _), c in checks.items() if column == "force_practical_N")
    assert practical.all_follow
    law = next(c for (column, f), c in checks.items() if column == "force_theory_N" and "0.837" in f)
    assert law.follows == 0


def test_printed_columns_rejects_unknown_names():
    with pytest.raises(KeyError):
        tables.printed_columns("nope")
