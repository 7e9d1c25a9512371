"""pam_model.statics and the fitted muscle: table fit, equilibria, feasibility."""
import numpy as np
import pytest

from pam_model import muscle, statics
from pam_model.muscle_fit import fit_static_map, table_contraction_error
from pam_model.params import load_params

RIG = load_params()


def test_fit_reproduces_tables_within_1mm_rms():
    fit = fit_static_map()
    assert fit.rms_error_mm <= 1.0
    # the shipped YAML holds this fit (rounded to 6 significant digits)
    np.testing.assert_allclose(RIG.muscle.free_contraction_cm, fit.free_contraction_cm, rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(RIG.muscle.compliance_cm_per_N, fit.compliance_cm_per_N, rtol=1e-3, atol=1e-9)
    error = table_contraction_error(RIG.muscle)
    assert len(error) == 35
    assert np.sqrt(np.mean(error ** 2)) <= 1.0e-3
    assert np.max(np.abs(error)) < 3.0e-3


def test_fit_holds_with_passive_terms_present():
    # at rest the plant's tension (active - Lilly passive, blended) equals the fitted static map
    for p_bar in (1.0, 3.0, 6.0):
        for x in (0.002, 0.015, 0.03):
            f_rest = muscle.tension(RIG.muscle, p_bar * 1e5, x, 0.0)
            assert f_rest == pytest.approx(float(muscle.static_force(RIG.muscle, p_bar * 1e5, x)), abs=1e-9)
            # and the passive terms are really there while moving
            assert muscle.passive_force(RIG.muscle, x, 0.0, inflating=True) > 0.0
            assert (muscle.passive_force(RIG.muscle, x, 0.0, inflating=False)
                    > muscle.passive_force(RIG.muscle, x, 0.0, inflating=True))


def test_static_map_is_physical_over_the_valve_range():
    m = RIG.muscle
    pressures = np.linspace(0.0, 6e5, 61)
    xs = np.linspace(-0.005, 0.05, 111)
    P, X = np.meshgrid(pressures, xs, indexing="ij")
    f = muscle.static_force(m, P, X)
    assert np.all(f >= 0.0)                                 # a muscle only pulls
    assert np.all(np.diff(f, axis=1) <= 1e-9)               # force falls as it contracts
    held = f > 1.0
    dfdp = np.diff(f, axis=0)
    assert np.all(dfdp[held[:-1]] > -1e-6)                  # more pressure, more force (where it holds a load)
    assert muscle.static_force(m, 0.0, 0.01) < 1.0          # no force at 0 bar above rest length
    # passive terms: deflation stiffer than inflation, damping positive
    assert muscle.passive_force(m, 0.0, 0.01, True) > 0 and muscle.passive_force(m, 0.0, -0.01, False) < 0


def test_default_reference_is_feasible_with_margin():
    reach = statics.reachable_range(RIG)
    assert reach.contraction_min <= 0.003 and reach.contraction_max >= 0.036
    assert reach.angle_min < reach.angle_max
    for x in np.linspace(0.01, 0.03, 9):  # the 1-3 cm sine
        pressure = statics.equilibrium_pressure(RIG, x)
        assert 0.3e5 < pressure < 5.7e5 * 0.85
    assert statics.equilibrium_pressure(RIG, 0.03) <= 4.6e5
    assert statics.equilibrium_pressure(RIG, 0.003) > 0.3e5


def test_equilibrium_pressure_and_contraction_are_inverse():
    for payload in (0.0, 0.2):
        for x in (0.005, 0.02, 0.033):
            pressure = statics.equilibrium_pressure(RIG, x, payload)
            assert statics.equilibrium_contraction(RIG, pressure, payload) == pytest.approx(x, abs=1e-8)
    assert statics.equilibrium_pressure(RIG, 0.02, 0.2) > statics.equilibrium_pressure(RIG, 0.02)


def test_unreachable_requests_raise():
    with pytest.raises(ValueError, match="max_pressure"):
        statics.equilibrium_pressure(RIG, 0.045)
    with pytest.raises(ValueError, match="below the 0-bar rest pose"):
        statics.equilibrium_pressure(RIG, -0.002)
    with pytest.raises(ValueError):
        statics.equilibrium_pressure(RIG, float("nan"))
    with pytest.raises(ValueError):
        statics.equilibrium_contraction(RIG, -1.0)


def test_thesis_set_is_infeasible_with_a_clear_message():
    thesis = load_params("thesis")
    with pytest.raises(statics.InfeasibleParams, match="cannot hold any pose.*N of muscle"):
        statics.reachable_range(thesis)
    # a heavy payload makes even the rig infeasible
    with pytest.raises(statics.InfeasibleParams):
        statics.reachable_range(RIG, payload=20.0)
    # the thesis needs ~360-730 N at 80 degrees (mass at L/2 or at L)
    need = statics.required_tension(thesis, thesis.geometry.contraction_for_angle(4 * np.pi / 9))
    assert 600 < need < 800


def test_feasibility_report_text():
    assert "INFEASIBLE" in statics.feasibility_report(load_params("thesis"))
    text = statics.feasibility_report(RIG, 0.1)
    assert text.startswith("rig_default (payload 0.1 kg): contraction") and "3.0 cm:" in text
