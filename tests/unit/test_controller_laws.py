"""Control laws on a known linear plant (no DDS, no pam_model physics):
state feedback + observer, integral action, anti-windup, PID, ILC and its guard,
tap quantisation, the Tracker's safety clamp."""
import math

import numpy as np
import pytest

from pam_core.control.feedback import StateFeedback, StateFeedbackDesign
from pam_core.control.feedforward import FeedforwardTable, no_feedforward
from pam_core.control.ilc import HarmonicIlc, IlcConfig
from pam_core.control.observer import discretise
from pam_core.control.pid import Pid, PidGains
from pam_core.control.quantise import TapSigmaDelta
from pam_core.control.references import Sine, Steps
from pam_core.control.saturation import Limits, safe_setpoint
from pam_core.control.motion import Motion, Plan
from pam_core.control.tracker import Tracker, pid_response
from pam_core.control.design import ilc_config, state_design
from pam_core.control.tracker_settings import TrackerSettings
from pam_model.valve import ValveChain


def ilc_settings(**changes) -> IlcConfig:
    """The default settings' ``IlcConfig`` with ``changes`` (checked like any other)."""
    return IlcConfig(**{**ilc_config(TrackerSettings()).__dict__, **changes})


def feedback_design(**changes) -> StateFeedbackDesign:
    """The default settings' ``StateFeedbackDesign`` with ``changes``."""
    return StateFeedbackDesign(**{**state_design(TrackerSettings()).__dict__, **changes})

# x'' = -w^2 x - 2 z w x' + g p ; p' = (u - p) / tau ; static gain 5e-8 m/Pa (2 bar -> 1 cm)
W, Z, TAU = 20.0, 0.7, 0.05
A = np.array([[0.0, 1.0, 0.0], [-W * W, -2 * Z * W, W * W * 5e-8], [0.0, 0.0, -1.0 / TAU]])
B = np.array([[0.0], [0.0], [1.0 / TAU]])
C = np.array([[1.0, 0.0, 0.0]])
DT = 0.002
VALVE = ValveChain()


class ToyPlant:
    def __init__(self, input_disturbance=0.0, gain_error=1.0):
        a = A.copy()
        a[1, 2] *= gain_error
        self.ad, self.bd = discretise(a, B, DT)
        self.state = np.zeros(3)
        self.disturbance = input_disturbance

    def step(self, command):
        self.state = self.ad @ self.state + self.bd[:, 0] * (command + self.disturbance)
        return float(self.state[0])


def run(tracker, plant, duration, reference_change=None):
    errors, truth, setpoints = [], [], []
    y = 0.0
    for k in range(int(round(duration / DT))):
        t = k * DT
        out = tracker.step(t, y)
        setpoints.append(out.setpoint)
        y = plant.step(out.setpoint)
        truth.append(y)
        errors.append(float(tracker.reference.sample(t + DT)[0]) - y)
    return np.array(errors), np.array(setpoints)


def make_tracker(reference, feedback, ilc=None, max_pressure=6e5, dither=False, feedforward=None):
    valve = ValveChain(max_pressure=max_pressure)
    motion = Motion(0.0, reference, feedforward or no_feedforward(reference), ilc=ilc)
    return Tracker(Plan((motion,)), feedback, valve, dither=dither)


def constant(level):
    return Steps(period=1e6, amplitude=0.0, offset=level)


def test_state_feedback_cancels_a_constant_disturbance():
    feedback = StateFeedback(A, B, C, DT, feedback_design())
    tracker = make_tracker(constant(0.01), feedback)
    errors, setpoints = run(tracker, ToyPlant(input_disturbance=-3e4), 3.0)
    assert np.max(np.abs(errors[-100:])) < 2e-6          # integral action: no static error
    # the estimated input disturbance is what the plant lacked: the whole holding pressure + 3e4
    assert feedback.disturbance == pytest.approx(-(2e5 + 3e4), rel=0.05)
    assert np.all((setpoints >= 0.0) & (setpoints <= 6e5))


def test_no_windup_while_saturated():
    def recovery(max_pressure):
        feedback = StateFeedback(A, B, C, DT, feedback_design())
        plant = ToyPlant()
        tracker = make_tracker(constant(0.02), feedback, max_pressure=max_pressure)   # 0.02 m needs 4e5 Pa
        _, setpoints = run(tracker, plant, 1.0)
        saturated = tracker.saturation_count
        lower = constant(0.005)                          # 1e5 Pa: feasible either way
        tracker.install(Plan((Motion(0.0, lower, no_feedforward(lower)),)))   # a step, on purpose
        errors, _ = run(tracker, plant, 1.0)
        return np.max(np.abs(errors[int(0.3 / DT):])), saturated, setpoints

    free, free_saturated, _ = recovery(6e5)
    capped, capped_saturated, setpoints = recovery(2e5)    # stuck at 0.01 m for a second
    assert capped_saturated > free_saturated + 100 and np.all(setpoints <= 2e5)
    # the capped run steps down by less (0.01 -> 0.005 m, against 0.02 -> 0.005 m): without
    # windup it recovers at least as well; a wound-up integral would overshoot for long
    assert capped <= free + 1e-6


def test_pole_placement_design():
    design = feedback_design(method="place", poles=(-30.0, -40.0, -50.0))
    feedback = StateFeedback(A, B, C, DT, design)
    ad, bd = discretise(A, B, DT)
    poles = np.linalg.eigvals(ad - bd @ feedback.gain)
    assert sorted(np.abs(poles)) == pytest.approx(sorted(np.exp(np.array([-50.0, -40.0, -30.0]) * DT)), rel=1e-6)
    with pytest.raises(ValueError, match="3 poles"):
        StateFeedback(A, B, C, DT, feedback_design(method="place", poles=(-30.0,)))
    with pytest.raises(ValueError, match="left half plane"):
        StateFeedback(A, B, C, DT, feedback_design(method="place", poles=(-30.0, 1.0, -50.0)))


def test_pid_integral_does_not_wind_up():
    pid = Pid(PidGains(kp=1e7, ki=1e8, kd=0.0))
    limits = Limits(-1e4, 1e4)
    for _ in range(500):
        out, saturated = pid.update(0.01, 0.0, 0.0, DT, limits)
        assert out == 1e4 and saturated
    # kp * e alone already saturates: the integral may not have grown at all
    assert pid.integral == 0.0
    with pytest.raises(ValueError, match="kp"):
        PidGains(kp=-1.0, ki=0.0, kd=0.0)


def ilc_run(ilc_response, periods, gain_error=1.0, config=ilc_settings(max_correction=1e6)):
    reference = Sine(period=1.0, amplitude=0.005, offset=0.01)
    # a fixed observer (no adaptation to the innovations): the learning alone is under test
    feedback = StateFeedback(A, B, C, DT, feedback_design(slow_factor=1.0, disturbance_rate=2e5))
    ilc = HarmonicIlc(1.0, ilc_response(feedback), config)
    tracker = make_tracker(reference, feedback, ilc)
    errors, _ = run(tracker, ToyPlant(gain_error=gain_error), float(periods))
    per_period = errors.reshape(periods, -1)
    return ilc, np.sqrt(np.mean(per_period ** 2, axis=1))


def test_ilc_learns_the_periodic_residual_monotonically():
    ilc, rms = ilc_run(lambda fb: (lambda w: fb.closed_loop_response(A, B, C, w, DT)), 12, gain_error=0.8)
    assert rms[-1] < 0.1 * rms[1]
    assert np.all(np.diff(rms[2:]) <= 0.02 * rms[1])       # no period notably worse than the one before
    assert not ilc.frozen and ilc.status == "learning"


def test_ilc_guard_freezes_a_diverging_update():
    # a model with the wrong sign makes every update push the wrong way: each resume (at half
    # the gain) diverges again, and after max_resumes learning stays stopped on the best input
    config = ilc_settings(gain=0.9, max_correction=1e6)
    ilc, rms = ilc_run(lambda fb: (lambda w: -fb.closed_loop_response(A, B, C, w, DT)), 40, config=config)
    assert ilc.frozen and ilc.status.startswith("frozen") and "stopped for good" in ilc.status
    assert ilc.resumes == config.max_resumes
    assert rms[-1] < 1.05 * min(rms[1:])                   # reverted to the best input, not run away
    assert rms.max() < 4.0 * min(rms[1:])                  # each try was caught before it ran away


def test_ilc_skips_a_glitch_period_stops_on_a_run_of_them_and_resumes_after():
    ilc = HarmonicIlc(1.0, lambda w: 1e-8 + 0j, ilc_settings(warmup_periods=0))

    def period(k, amplitude):
        for i in range(100):
            t = k + (i + 0.5) / 100
            ilc.record(t, amplitude * np.sin(2 * np.pi * t))

    for k in range(3):
        period(k, 1e-4)
    ilc.record(3.001, 0.0)                      # closes period 2
    learned = ilc.coefficients.copy()
    period(3, 5e-3)                             # 50x worse: a glitch
    ilc.record(4.001, 0.0)
    assert np.array_equal(ilc.coefficients, learned) and not ilc.frozen
    for k in range(4, 7):
        period(k, 5e-3)
    ilc.record(7.001, 0.0)
    assert ilc.frozen and ilc.status.startswith("frozen") and "resumes" in ilc.status
    kept = ilc.coefficients.copy()          # the best period's input
    # the burst ends (host stalls, not the learned input): after guard_periods good periods
    # learning resumes, at half the gain
    for k in range(7, 9):
        period(k, 1e-4)
    ilc.record(9.001, 0.0)
    assert ilc.frozen and np.array_equal(ilc.coefficients, kept)
    period(9, 1e-4)
    ilc.record(10.001, 0.0)
    assert not ilc.frozen and ilc.resumes == 1 and ilc.status.startswith("learning (resumed 1x")
    period(10, 1e-4)
    ilc.record(11.001, 0.0)
    assert not np.array_equal(ilc.coefficients, kept)


def test_ilc_guard_does_not_freeze_on_noise_at_the_floor():
    """Periods whose RMS only scatters around the noise floor (+-30 %) are not divergence,
    however often the error happens to rise three times in a row."""
    ilc = HarmonicIlc(1.0, lambda w: 1e8 + 0j, ilc_settings(warmup_periods=0))   # learns almost nothing
    rng = np.random.default_rng(4)
    rises = 0
    for k in range(60):
        amplitude = 3e-5 * (1.0 + 0.3 * rng.uniform(-1.0, 1.0))
        noise = rng.normal(0.0, 1.0, 100)
        for i in range(100):
            ilc.record(k + (i + 0.5) / 100, amplitude * noise[i])
        ilc.record(k + 1.001, 0.0)
        history = ilc.period_rms
        rises += len(history) >= 4 and all(b > a for a, b in zip(history[-4:], history[-3:]))
    assert rises >= 1                      # the old rule (three rises in a row) would have frozen here
    assert not ilc.frozen and ilc.status == "learning"
    assert ilc.floor < 3.5e-5


def test_ilc_config_is_validated():
    with pytest.raises(ValueError, match="gain"):
        ilc_settings(gain=1.5)
    with pytest.raises(ValueError, match="harmonics"):
        ilc_settings(bins=20, harmonics=15)
    with pytest.raises(ValueError, match="on_divergence"):
        ilc_settings(on_divergence="explode")
    with pytest.raises(ValueError, match="divergence_factor"):
        ilc_settings(divergence_factor=1.0)
    with pytest.raises(ValueError, match="max_resumes"):
        ilc_settings(max_resumes=-1)
    with pytest.raises(ValueError, match="periodic"):
        HarmonicIlc(float("nan"), lambda w: 1.0, ilc_settings())


def test_pid_response_matches_the_closed_loop_formula():
    gains = PidGains(kp=1e6, ki=0.0, kd=0.0)
    plant = complex((C @ np.linalg.solve(1j * 3.0 * np.eye(3) - A, B))[0, 0])
    assert pid_response(A, B, C, gains, 3.0) == pytest.approx(plant / (1 + 1e6 * plant))


def test_sigma_delta_follows_the_mean_with_tap_exact_values():
    quantiser = TapSigmaDelta(VALVE)
    target = 1.234567e5
    sent = np.array([quantiser.quantise(target) for _ in range(1000)])
    taps = {VALVE.tap_for_pressure(s) for s in sent}
    assert all(VALVE.pressure_for_tap(t) in set(sent) for t in taps) and len(taps) == 2
    assert np.mean(sent) == pytest.approx(target, abs=10.0)
    assert max(sent) <= VALVE.max_pressure
    with pytest.raises(ValueError):
        quantiser.quantise(float("nan"))


def test_safe_setpoint_rejects_nan_negative_and_excess():
    assert safe_setpoint(float("nan"), 6e5) == (0.0, True)
    assert safe_setpoint(float("inf"), 6e5) == (0.0, True)
    assert safe_setpoint(-5.0, 6e5) == (0.0, True)
    assert safe_setpoint(7e5, 6e5) == (6e5, True)
    assert safe_setpoint(3e5, 6e5) == (3e5, False)


def test_tracker_never_leaves_the_valve_range_whatever_the_terms_do():
    reference = Sine(period=1.0)
    t = np.linspace(0.0, 1.0, 11)
    wild = FeedforwardTable(t, np.array([1e9, -1e9] * 5 + [1e9]), period=1.0)
    tracker = make_tracker(reference, Pid(PidGains(kp=1e12, ki=1e12, kd=1e9)), feedforward=wild,
                           max_pressure=4e5, dither=True)
    rng = np.random.default_rng(1)
    for k in range(2000):
        out = tracker.step(k * DT, float(rng.normal(0.02, 0.05)))
        assert math.isfinite(out.setpoint) and 0.0 <= out.setpoint <= 4e5
    with pytest.raises(ValueError, match="not finite"):
        tracker.step(5.0, float("nan"))
