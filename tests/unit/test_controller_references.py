"""References: values, analytic derivatives, harmonics, CSV profiles and their errors (no DDS)."""
import numpy as np
import pytest

from pam_core.control import references
from pam_core.control.references import (LeadIn, ReferenceError, Sine, Steps, Triangle, load_csv_profile,
                                       make_reference)

DT = 1e-5


def numeric_derivatives(reference, t):
    x, xdot, xddot = reference.sample(t)
    return np.gradient(x, DT), np.gradient(xdot, DT), (x, xdot, xddot)


@pytest.mark.parametrize("reference", [
    Sine(period=1.0, amplitude=0.01, offset=0.02),
    Triangle(period=2.0, amplitude=0.01, offset=0.02),
    Steps(period=2.0, amplitude=0.01, offset=0.02, transition=0.2),
    LeadIn(period=None, base=Sine(period=1.0, amplitude=0.01, offset=0.02), start=0.3, start_x=0.004, ramp=1.0),
], ids=["sine", "triangle", "smooth_steps", "lead_in"])
def test_rates_are_the_derivatives_of_the_positions(reference):
    t = np.arange(0.0, 2.0 * (reference.period or 1.0), DT)
    dx, dv, (x, xdot, xddot) = numeric_derivatives(reference, t)
    inner = slice(2, -2)
    assert np.max(np.abs(dx - xdot)[inner]) < 1e-6 * max(1.0, np.max(np.abs(xdot)))
    # acceleration is continuous for these three: the numeric derivative agrees everywhere
    assert np.max(np.abs(dv - xddot)[inner]) < 1e-3 * np.max(np.abs(xddot))
    if reference.period is not None:
        low, high = reference.extent()
        assert low == pytest.approx(0.01, abs=1e-6) and high == pytest.approx(0.03, abs=1e-6)


def test_sine_and_triangle_start_at_the_offset_rising():
    for reference in (Sine(1.0), Triangle(2.0)):
        x, xdot, _ = reference.sample(0.0)
        assert float(x) == pytest.approx(0.02) and float(xdot) > 0.0


def test_harmonics_of_a_sine_are_its_mean_and_amplitude():
    amplitudes, omegas, phases = Sine(period=0.5, amplitude=0.01, offset=0.02).harmonics(4)
    assert amplitudes[:2] == pytest.approx([0.02, 0.01], abs=1e-12)
    assert omegas[1] == pytest.approx(4.0 * np.pi)
    assert phases[1] == pytest.approx(-np.pi / 2)        # sin = cos(w t - pi/2)
    assert np.all(amplitudes[2:] < 1e-12)


def test_ideal_steps_are_a_square_wave():
    reference = Steps(period=2.0, amplitude=0.01, offset=0.02)
    x, xdot, xddot = reference.sample(np.array([0.1, 0.9, 1.1, 1.9]))
    assert x == pytest.approx([0.03, 0.03, 0.01, 0.01])
    assert np.all(xdot == 0.0) and np.all(xddot == 0.0)


def test_csv_profile_periodic_and_one_shot(tmp_path):
    t = np.linspace(0.0, 2.0, 41)
    periodic = tmp_path / "periodic.csv"
    periodic.write_text("time_s,contraction_m\n" + "".join(
        f"{ti},{0.02 + 0.01 * np.sin(np.pi * ti)}\n" for ti in t))
    profile = load_csv_profile(periodic)
    assert profile.period == pytest.approx(2.0)
    x, xdot, _ = profile.sample(np.array([0.5, 2.5]))
    assert x == pytest.approx([0.03, 0.03], abs=1e-4)          # repeats
    assert float(xdot[0]) == pytest.approx(0.0, abs=2e-3)
    one_shot = tmp_path / "ramp.csv"
    one_shot.write_text("".join(f"{ti},{0.01 + 0.005 * ti}\n" for ti in t))
    ramp = load_csv_profile(one_shot)
    assert ramp.period is None
    x, xdot, _ = ramp.sample(np.array([1.0, 5.0]))
    assert x == pytest.approx([0.015, 0.02], abs=1e-9)         # holds the last value
    assert float(xdot[0]) == pytest.approx(0.005, abs=1e-6) and float(xdot[1]) == 0.0


@pytest.mark.parametrize("content, message", [
    ("0,0.01\n1,0.02\n1,0.03\n2,0.01\n", "does not increase"),
    ("0,0.01\n1,abc\n2,0.02\n3,0.01\n", "not numbers"),
    ("0,0.01\n1,0.02\n", "at least 4"),
    ("0,0.01\n1,nan\n2,0.02\n3,0.01\n", "not finite"),
    ("0\n1\n2\n3\n", "two columns"),
    ("0,0.01\n1,0.02\n2,0.03\n61,0.01\n", "lasts over 60 s"),   # tabulated when set
])
def test_bad_csv_profiles_are_refused_with_the_line(tmp_path, content, message):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    with pytest.raises(ReferenceError, match=message):
        load_csv_profile(path)


SECRET = "API_TOKEN=s3cr3t-value"


@pytest.mark.parametrize("content, line", [
    (f"time,x\n{SECRET},x\n", 2),                       # the secret.csv
    (f"0,0.01\n1,{SECRET}\n", 2),
    (f"{SECRET}\n", 1),                                   # one column
    (f"0,0.01\n{SECRET}\n", 2),                          # one column after a row
    (f"0,0.01\n1,0.02\n0.5,{SECRET}\n", 3),
    (f"0,0.01\n1,0.02\n0.5,0.03\n{SECRET},1\n", 3),   # the time going back
    ("0,0.01\n1,inf\n", 2),
])
def test_csv_errors_name_the_file_and_line_never_its_content(tmp_path, content, line):
    path = tmp_path / "secret.csv"
    path.write_text(content)
    with pytest.raises(ReferenceError) as error:
        load_csv_profile(path)
    text = str(error.value)
    assert text.startswith(f"{path}:{line}:"), text
    told = text[len(str(path)):]
    assert "s3cr3t" not in told and "API_TOKEN" not in told
    assert "0.5" not in told and "inf" not in told


def test_unreadable_binary_and_oversized_csv_files_say_so_without_content(tmp_path):
    import os

    binary = tmp_path / "image.csv"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    with pytest.raises(ReferenceError, match="not UTF-8 text"):
        load_csv_profile(binary)
    big = tmp_path / "big.csv"
    with big.open("wb") as handle:
        handle.truncate(references.MAX_CSV_BYTES + 1)
    with pytest.raises(ReferenceError, match="is over"):
        load_csv_profile(big)
    if os.geteuid() != 0:
        locked = tmp_path / "locked.csv"
        locked.write_text(SECRET)
        locked.chmod(0)
        with pytest.raises(ReferenceError, match="cannot be read"):
            load_csv_profile(locked)


def test_make_reference_errors():
    with pytest.raises(ReferenceError, match="unknown reference"):
        make_reference("zigzag")
    with pytest.raises(ReferenceError, match="period"):
        make_reference("sine", period=0.0)
    with pytest.raises(ReferenceError, match="amplitude"):
        make_reference("triangle", amplitude=-0.01)
    with pytest.raises(ReferenceError, match="csv_file"):
        make_reference("csv")
    with pytest.raises(ReferenceError, match="does not exist"):
        make_reference("csv", csv_file="/nonexistent/profile.csv")


def test_smooth_steps_default_transition_is_a_tenth_of_the_period():
    reference = make_reference("smooth_steps", period=2.0)
    assert isinstance(reference, Steps) and reference.transition == pytest.approx(0.2)


@pytest.mark.parametrize("base", [Sine(period=1.0, amplitude=0.01, offset=0.02),
                                  Triangle(period=2.0, amplitude=0.01, offset=0.02)], ids=["sine", "triangle"])
@pytest.mark.parametrize("start, start_x", [(0.0, 0.0), (0.37, 0.028), (5.1, 0.015)])
def test_lead_in_starts_at_rest_where_the_muscle_is_and_ends_on_the_reference(base, start, start_x):
    lead = LeadIn(period=None, base=base, start=start, start_x=start_x, ramp=0.8)
    x, xdot, xddot = lead.sample(0.0)
    assert (float(x), float(xdot), float(xddot)) == pytest.approx((start_x, 0.0, 0.0), abs=1e-12)
    tau = np.linspace(0.8, lead.duration(), 200)
    for ours, theirs in zip(lead.sample(tau), base.sample(start + tau)):
        np.testing.assert_allclose(ours, theirs, atol=1e-12)
    assert lead.period is None and lead.duration() > lead.ramp


@pytest.mark.parametrize("kwargs, message", [
    ({"ramp": 0.0}, "ramp must be > 0"),
    ({"start_x": float("nan")}, "start_x must be finite"),
    ({"base": None}, "needs the reference"),
])
def test_lead_in_errors(kwargs, message):
    args = {"period": None, "base": Sine(period=1.0), "start": 0.0, "start_x": 0.0, "ramp": 1.0, **kwargs}
    with pytest.raises(ReferenceError, match=message):
        LeadIn(**args)
