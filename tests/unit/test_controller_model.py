"""The tracker on pam_model's physics, in-process (no DDS): feedforward, feedback, ILC,
feasibility, the tap table, the sensor bias, settings errors."""
import numpy as np
import pytest

from pam_core.control.closed_loop import AnswerTimes, Stalls, run_closed_loop
from pam_core.control.feasibility import ClippedReference, InfeasibleReference, apply_policy, check_feasibility
from pam_core.control.feedforward import make_feedforward
from pam_core.control.quantise import TapSigmaDelta
from pam_core.control.references import Sine, Steps
from pam_core.control.design import sensor_bias
from pam_core.control.tracker import TrackerSettings, build_tracker
from pam_model.params import load_params, scaled

P = load_params()


def sine(**values) -> TrackerSettings:
    """The tracker's settings with the motion these tests need: the 1 Hz sine by default."""
    return TrackerSettings(**{"reference": "sine", **values})


@pytest.fixture(scope="module")
def default_runs():
    """FF+FB and FF-only on the default 1 Hz sine, 4 s each, with sensor noise."""
    runs = {}
    for name, settings in {"ours": sine(), "ffonly": sine(feedback="none"),
                           "pid": sine(feedforward="none", feedback="pid")}.items():
        tracker = build_tracker(settings, P)
        runs[name] = (tracker, run_closed_loop(P, tracker, 4.0, sensor_noise=0.003, seed=5))
    return runs


def test_default_tracker_meets_the_target_in_process(default_runs):
    tracker, run = default_runs["ours"]
    assert run.rms_error(2.0) < 0.2e-3                      # <= 1 % of the 2 cm peak-to-peak
    assert np.all((run.setpoint >= 0.0) & (run.setpoint <= 6e5))
    # every published setpoint is exactly a tap's pressure (the noise-shaped quantiser)
    taps = {P.valve.pressure_for_tap(t) for t in range(P.valve.max_tap() + 1)}
    assert set(np.unique(run.setpoint)) <= taps


def test_baselines_are_far_worse(default_runs):
    ours = default_runs["ours"][1].rms_error(2.0)
    assert default_runs["pid"][1].rms_error(2.0) > 5.0 * ours
    thesis = build_tracker(sine(feedforward="thesis", feedback="none"), P)
    assert thesis.feedforward.saturated_fraction == 1.0     # the published inverse is beyond 6 bar throughout
    assert run_closed_loop(P, thesis, 2.0).rms_error(1.0) > 3.0 * ours


def test_feedback_and_learning_handle_a_20_percent_model_error():
    model = scaled(P, 0.8)
    ffonly = build_tracker(sine(feedback="none"), model)
    learning = build_tracker(sine(ilc=True), model)
    rms_ff = run_closed_loop(P, ffonly, 3.0, sensor_noise=0.003).rms_error(2.0)
    run = run_closed_loop(P, learning, 9.0, sensor_noise=0.003)
    assert run.rms_error(8.0) < 0.3 * rms_ff
    assert run.rms_error(8.0) < 0.6 * run.rms_error(1.0, 2.0)   # learning improved on period 2
    assert not learning.ilc.frozen


def test_feedforward_modes_stay_in_the_valve_range():
    reference = Sine(1.0)
    for mode in ("nonlinear", "thesis", "none"):
        table = make_feedforward(mode, P, reference, 6e5)
        assert np.all((table.command >= 0.0) & (table.command <= 6e5))
        assert table(0.25) == pytest.approx(table(1.25))     # periodic lookup
    with pytest.raises(ValueError, match="unknown feedforward"):
        make_feedforward("magic", P, reference, 6e5)


def test_feasibility_clips_refuses_or_warns():
    too_high = Sine(period=1.0, amplitude=0.01, offset=0.045)
    report = check_feasibility(P, too_high, 6e5)
    assert report.stroke_violation and "reaches only" in report.problems[0]
    clipped = apply_policy(too_high, report, "clip")
    assert isinstance(clipped, ClippedReference)
    assert clipped.extent()[1] <= report.contraction_range[1] + 1e-12
    with pytest.raises(InfeasibleReference, match="reaches only"):
        apply_policy(too_high, report, "refuse")
    assert apply_policy(too_high, report, "warn") is too_high
    fast = check_feasibility(P, Sine(period=0.2), 6e5)
    assert any("bandwidth" in p for p in fast.problems) and any("slew" in p for p in fast.problems)
    assert check_feasibility(P, Sine(period=1.0), 6e5).ok
    assert any("ideal steps" in p for p in check_feasibility(P, Steps(period=2.0), 6e5).problems)


def test_quantised_setpoints_are_tap_pressures_the_receiver_keeps():
    quantiser = TapSigmaDelta(P.valve)
    for pressure in np.linspace(0.0, 7e5, 2001):
        sent = quantiser.quantise(pressure)
        assert sent == P.valve.pressure_for_tap(P.valve.tap_for_pressure(sent))
        assert sent <= P.valve.max_pressure


def test_sensor_bias_is_about_half_an_adc_step():
    bias = sensor_bias(P, *Sine(1.0).extent())
    step = 0.025 * 5.0 / 1024                                  # m per ADC count with the default calibration
    assert -0.75 * step < bias < -0.3 * step


def test_settings_are_validated():
    with pytest.raises(ValueError, match="feedback must be one of"):
        sine(feedback="magic")
    with pytest.raises(ValueError, match="max_pressure"):
        sine(max_pressure=-1.0)
    with pytest.raises(ValueError, match="feasibility"):
        sine(feasibility="maybe")
    with pytest.raises(ValueError, match="periodic"):
        build_tracker(sine(ilc=True), P, reference=_one_shot())


def _one_shot():
    from pam_core.control.references import CsvProfile
    return CsvProfile(period=None, times=(0.0, 1.0, 2.0, 3.0), values=(0.01, 0.015, 0.02, 0.025))


def test_feedback_does_not_fight_the_regulators_slew_limit():
    # a 2 Hz sine needs ~26 bar/s, above the 20 bar/s slew: the feedforward saturates in rate;
    # an observer fed the raw command deviation took that for a disturbance (8.8 mm RMS)
    settings = {"reference": "sine", "period": 0.5}
    ffonly = build_tracker(sine(feedback="none", **settings), P)
    ours = build_tracker(sine(**settings), P)
    rms_ff = run_closed_loop(P, ffonly, 3.0, sensor_noise=0.003).rms_error(2.0)
    rms_ours = run_closed_loop(P, ours, 3.0, sensor_noise=0.003).rms_error(2.0)
    assert rms_ours < 2.5 * rms_ff


@pytest.mark.parametrize("reference, period", [("sine", 1.0), ("triangle", 2.0)])
def test_soft_start_follows_a_blend_from_rest_instead_of_jumping(reference, period):
    """From rest at 0 bar: with the lead-in the arm follows what the tracker aims at from the
    first sample (the default sine starts mid-stroke and at full rate: 23 mm off without it)."""
    errors, peaks = {}, {}
    for lead_in in (0.0, 1.0):
        settings = sine(reference=reference, period=period, lead_in=lead_in)
        run = run_closed_loop(P, build_tracker(settings, P), 3.0, sensor_noise=0.003, seed=3)
        first = run.t < 2.0
        errors[lead_in] = np.max(np.abs(run.reference - run.truth)[first])
        peaks[lead_in] = np.max(run.truth[first])
    assert errors[1.0] < 1e-3 and errors[0.0] > 10e-3
    assert peaks[1.0] < 0.0305 < peaks[0.0]          # no overshoot past the reference's 3 cm peak


def test_soft_start_again_after_a_sample_gap_and_learning_waits_for_it():
    tracker = build_tracker(sine(ilc=True), P)
    first = tracker.step(0.0, 0.0)
    assert first.reference == pytest.approx(tracker.measurement_offset, abs=1e-12) and tracker.leading_in
    for k in range(1, 700):                     # through the blend (1 s) and its hand-over (0.5 s later)
        tracker.step(k * 2e-3, 0.02)
    assert tracker.leading_in and tracker.ilc.period_rms == []
    for k in range(700, 1200):
        tracker.step(k * 2e-3, 0.02)
    assert not tracker.leading_in
    tracker.interrupt()                          # the node's watchdog: samples stopped
    resumed = tracker.step(3.0, 0.012)           # the arm sagged meanwhile
    assert tracker.leading_in
    assert resumed.reference == pytest.approx(0.012 + tracker.measurement_offset, abs=1e-12)
    assert resumed.learned == 0.0                # the learned input fades in with the blend


def test_two_restarts_close_together_still_end_on_the_reference():
    """Two watchdog holds 0.3 s apart, in the start's lead-in (9600 baud, a host stall): the
    second restart's target fell inside the first restart's blend, whose table ends in a hold,
    and the reference stayed at 12.7 mm for good."""
    tracker = build_tracker(sine(), P)
    reference = tracker.reference
    period = 1.0 / 56.47

    def follow(start, end):
        for t in np.arange(start, end, period):
            tracker.step(t, tracker.plan.state(t)[0] - tracker.measurement_offset)

    follow(0.0, 0.74)
    tracker.interrupt()
    follow(0.87, 1.09)
    tracker.interrupt()
    follow(1.2, 4.0)
    later = np.arange(4.0, 6.0, period)
    produced = [tracker.step(t, 0.02).reference for t in later]
    assert not tracker.leading_in
    assert np.allclose(produced, [reference.position(t) for t in later], atol=1e-9)


def test_a_restart_into_a_hold_under_the_thesis_feedforward_is_answered():
    """The watchdog's abort leaves a hold_here; the thesis inversion has no hold of its own."""
    from pam_core.control.motion import Motion, Plan

    tracker = build_tracker(sine(feedforward="thesis"), P)
    for k in range(100):
        tracker.step(k * 2e-3, 0.02)
    last = tracker.plan.last
    tracker.install(Plan((Motion(0.0, last.reference, last.feedforward, kind="hold_here"),)))
    tracker.interrupt()
    out = tracker.step(0.3, 0.015)
    assert out.reference == pytest.approx(0.015 + tracker.measurement_offset, abs=1e-12)
    assert 0.0 < out.feedforward < 6e5


def test_lead_in_must_not_be_negative():
    with pytest.raises(ValueError, match="lead_in"):
        sine(lead_in=-1.0)


def test_stalls_hold_the_setpoint_and_the_tracker_counts_the_gaps():
    stalls = Stalls(rate=3.0, mean_duration=0.03, seed=2)
    schedule = stalls.schedule(4.0)
    assert len(schedule) > 3 and np.all(schedule[:, 1] > schedule[:, 0]) and np.all(schedule[:, 0] < 4.0)
    assert np.all(schedule[:, 1] - schedule[:, 0] <= stalls.max_duration)
    assert np.array_equal(schedule, stalls.schedule(4.0))            # seeded
    tracker = build_tracker(sine(), P)
    run = run_closed_loop(P, tracker, 4.0, sensor_noise=0.003, stalls=stalls)
    long_ones = [(a, b) for a, b in schedule if b - a > 3 * 2e-3 and a > 0.01]
    assert tracker.gaps >= len(long_ones) > 0
    a, b = max(long_ones, key=lambda ab: ab[1] - ab[0])
    inside = (run.t >= a) & (run.t < b)
    assert inside.sum() > 2 and len(set(run.setpoint[inside])) == 1     # nothing answered: held
    assert tracker.samples < len(run.t)


def test_replayed_answer_times_hold_and_delay_the_setpoints():
    every = np.arange(1000) * 2e-3
    nominal = run_closed_loop(P, build_tracker(sine(), P), 2.0, sensor_noise=0.003)
    # every sample answered 0.5 ms after it: the nominal one-physics-step latency, exactly
    prompt = AnswerTimes(every, np.full(every.size, 0.5e-3))
    replay = run_closed_loop(P, build_tracker(sine(), P), 2.0, sensor_noise=0.003, answers=prompt)
    assert np.array_equal(replay.truth, nominal.truth)
    # samples in [1.2, 1.3) s unanswered, and the answers after 1.5 s arriving 20 ms late
    answered = (every < 1.2) | (every >= 1.3)
    delays = np.where(every >= 1.5, 20e-3, 0.5e-3)
    timed = AnswerTimes(every[answered], delays[answered])
    tracker = build_tracker(sine(), P)
    run = run_closed_loop(P, tracker, 2.0, sensor_noise=0.003, answers=timed)
    gap = (run.t > 1.201) & (run.t < 1.299)
    assert len(set(run.setpoint[gap])) == 1 and tracker.samples == answered.sum()
    assert tracker.gaps == 1
    assert np.array_equal(run.truth[run.t < 1.2], nominal.truth[nominal.t < 1.2])
    late = run.t >= 1.6
    assert run.rms_error(1.6) > 3.0 * nominal.rms_error(1.6)            # 20 ms late costs, measurably
    assert timed.delay(1.201, 2e-3) is None and timed.delay(1.5, 2e-3) == 20e-3 and late.any()


def test_tracker_counts_a_step_of_more_than_two_and_a_half_sample_periods_as_a_gap():
    tracker = build_tracker(sine(lead_in=0.0), P)
    for t in (0.0, 0.002, 0.004, 0.008, 0.010):     # one missed sample: not a gap
        tracker.step(t, 0.02)
    assert tracker.gaps == 0
    tracker.step(0.030, 0.02)
    assert tracker.gaps == 1
