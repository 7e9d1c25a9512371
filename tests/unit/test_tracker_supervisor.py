"""
The tracker's supervisor without DDS.

Rate measurement, link latency, watchdog, rejections, hold, live changes blended in
(continuous reference, feedforward and command), refusals.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from pam_core.control.diagnostics import ERROR, OK
from pam_core.control.rate_measurement import RATE_INTERVALS, RATE_WINDOW, estimate_rate
from pam_core.control.tracker_settings import TrackerSettings
from pam_core.settings import SettingError, changed
from tracker_rig import EPOCH, Rig, steps


def sine(**values) -> TrackerSettings:
    return TrackerSettings(**{"reference": "sine", **values})


def test_estimate_rate_is_robust_to_jitter_and_skipped_samples():
    rng = np.random.default_rng(3)
    stamps = [round(k * 1e9 / 56.47 + rng.normal(0.0, 1.5e6)) for k in range(60)]
    rate, regular = estimate_rate(stamps)
    assert rate == pytest.approx(56.47, rel=0.01) and regular > 0.8
    # a busy taker skips samples (keep-last 1): intervals of 1, 2, 3 periods
    taken = [round(k * 2e6) for k in np.cumsum(rng.integers(1, 4, size=60))]
    rate, regular = estimate_rate(taken)
    assert rate == pytest.approx(500.0, rel=1e-6) and regular == 1.0


def test_estimate_rate_is_not_fooled_by_a_backlog_after_a_stall():
    # 500 Hz with a 40-sample backlog read at once, 0.75 ms apart (an emulator catching up):
    # the old low-percentile base took 1331 Hz for the rate here
    stamps = [round(k * 2e6) for k in range(150)]
    stamps += [stamps[-1] + 20_000_000 + round(k * 0.75e6) for k in range(40)]
    rate, regular = estimate_rate(stamps)
    assert rate == pytest.approx(500.0, rel=0.01) and 0.7 < regular < 0.85


def test_the_rate_is_measured_until_two_windows_agree():
    from pam_core.control.rate_measurement import RATE_TRIES
    rig = Rig(sine())
    sup = rig.supervisor
    stamp = 10**18

    def window(period_ns, count):       # a window: RATE_WINDOW (0.25 s) of stamps
        nonlocal stamp
        for _ in range(count):
            stamp += period_ns
            assert sup.on_sample(stamp, 0.02) is None or sup.state == "running"

    window(2_000_000, 126)
    window(100_000, 2501)               # a backlog read at once, stamped 0.1 ms apart
    assert sup.state == "measuring" and sup.measured_rate is None
    assert rig.said("sample rate 1e+04 Hz measured, 500 Hz the window before: measuring again")
    window(2_000_000, 126)
    assert sup.state == "measuring"     # 500 Hz after 10 kHz: not two alike yet
    window(2_000_000, 126)
    assert sup.state == "running" and sup.measured_rate == pytest.approx(500.0)
    assert rig.said("as designed") and RATE_TRIES == 5


def test_samples_stopping_during_the_lead_in_restart_into_the_reference():
    # a clean-clone run under load: the watchdog tripped 0.5 s into the 9600-baud start, and
    # the restart blended into the lead-in's own end, so the arm held 20 mm for good
    rig = Rig(sine(sensor_rate=56.47, latency=0.0249), rate=56.47).run(1.4)
    sup = rig.supervisor
    assert sup.tracker.leading_in
    rig.clock.now += 0.35                      # no sample for 0.35 s
    assert sup.check() and sup.state == "holding_safe"
    rig.k += int(0.35 * 56.47)
    rig.run(6.0)
    reference = rig.series("reference", 4.0)
    assert reference.min() == pytest.approx(0.01, abs=2e-4)
    assert reference.max() == pytest.approx(0.03, abs=2e-4)


def test_it_measures_the_sample_rate_and_redesigns_once_for_the_rigs():
    rig = Rig(sine(), rate=56.47).run(RATE_INTERVALS / 56.47 + 0.5)
    sup = rig.supervisor
    unanswered = [out for _, out, _ in rig.outputs[:RATE_INTERVALS + 1]]
    assert all(out is None for out in unanswered)          # nothing commanded while measuring
    assert rig.answered() and sup.rate == pytest.approx(56.47, rel=1e-3)
    assert sup.tracker.sample_period == pytest.approx(1.0 / 56.47, rel=1e-3)
    assert rig.said("redesigned for 56.47 Hz")
    assert sup.diagnostic()[2]["design_rate"] == pytest.approx(56.47, rel=1e-3)


def test_a_rate_within_the_tolerance_keeps_the_design():
    rig = Rig(sine(sensor_rate=500.0)).run(2 * RATE_WINDOW + 0.1)
    assert rig.supervisor.rate == 500.0 and rig.said("as designed")


def test_a_rate_no_design_fits_is_refused_with_the_safe_setpoint():
    rig = Rig(sine(), rate=10.0).run(5.0)
    sup = rig.supervisor
    assert not rig.answered() and sup.state == "refused"
    assert sup.check()                                     # the node publishes 0 Pa
    level, message, _ = sup.diagnostic()
    assert level == ERROR and "refused" in message and "10 Hz" in message
    assert any(level == "error" and "refusing to track" in text for level, text in rig.logs)


def test_the_link_sets_the_latency_unless_it_was_given():
    auto = Rig(sine()).supervisor
    auto.on_link({"baud": "9600", "link_latency": "0.0249", "frame_rate_limit": "56.47"})
    assert auto.latency == pytest.approx(0.0249) and auto.latency_source == "driver/link"
    assert auto.tracker.feedforward_lead == pytest.approx(0.0249 + 0.5 / 500.0)
    from pam_core.driver.codec import link_latency
    auto.on_link({"baud": "115200"})            # the formula when only the baud is given
    assert auto.latency == pytest.approx(link_latency(115200))
    fixed = Rig(sine(latency=0.005)).supervisor
    fixed.on_link({"baud": "9600", "link_latency": "0.0249"})
    assert fixed.latency == 0.005 and fixed.latency_source == "parameter"


def test_a_link_arriving_while_tracking_ramps_the_lead_in():
    rig = Rig(sine()).run(3.0)
    sup = rig.supervisor
    typical = steps(rig.series("feedforward", 1.6))     # a period, with its branch switch
    sup.on_link({"baud": "9600", "link_latency": "0.0249"})
    assert sup.tracker._lead_ramp is not None
    rig.run(2.0)
    assert sup.tracker._lead_ramp is None
    assert steps(rig.series("feedforward", 2.9)) < 1.1 * typical


def test_watchdog_holds_the_safe_setpoint_then_restarts_softly():
    rig = Rig(sine()).run(1.5)
    sup = rig.supervisor
    assert not sup.check() and sup.diagnostic()[0] == OK
    rig.clock.now += 0.25                                    # no sample for 0.25 s
    assert sup.check() and sup.state == "holding_safe" and not sup.tracker.running
    assert sup.diagnostic()[0] == ERROR and rig.said("holding 0 Pa")
    rig.run(0.1)
    assert sup.state == "running" and rig.said("samples arriving")
    assert sup.tracker.leading_in                           # blended in again from where it is


def test_bad_samples_are_counted_and_ignored():
    sup = Rig(sine()).supervisor
    assert sup.on_sample(EPOCH, float("nan")) is None
    assert sup.on_sample(EPOCH + 2_000_000, 0.0) is None     # measuring
    assert sup.on_sample(EPOCH + 1_000_000, 0.0) is None     # stamp going back
    assert sup.rejected == 2 and "does not advance" in sup.last_rejection


def test_a_sample_the_tracker_cannot_answer_is_refused_and_the_watchdog_still_counts():
    rig = Rig(sine()).run(1.5)
    sup = rig.supervisor
    answered = sup.last_sample_wall
    tracker = sup.tracker

    def broken(t, measured):
        raise OverflowError("math range error")
    tracker.step = broken                                     # every sample now fails
    said_before = len(rig.logs)
    rig.run(0.25)                                              # 125 samples, none answered
    assert not rig.answered(1.5 + 1e-9)
    assert sup.rejected == 125 and "OverflowError" in sup.last_rejection
    assert sup.last_sample_wall == answered and not tracker.running
    assert sup.check() and sup.holding_safe                   # 0 Pa: no sample was answered
    # said once, with the reason, not "samples arriving" at every sample that then fails
    assert sup.state == "holding_safe" and rig.said("no sample answered for 0.2 s (last: "
                                                    "could not be answered (OverflowError")
    rig.run(0.25)
    assert sup.check() and sup.state == "holding_safe"      # still 0 Pa, nothing more said
    said = [text for _, text in rig.logs[said_before:]]
    assert not any("samples arriving" in text for text in said), said
    assert sum("holding 0 Pa" in text for text in said) == 1, said
    del tracker.step                                           # the tracker can answer again
    rig.run(0.1)
    assert sup.state == "running" and tracker.running
    assert any("samples arriving" in text for _, text in rig.logs[said_before:])


def test_hold_is_the_default_and_holds_where_it_finds_the_arm():
    rig = Rig(TrackerSettings())
    rig.core.submit_setpoint(2.5e5)                          # someone left the arm up
    rig.settle(2.0).run(2.0)
    start = rig.supervisor.tracker.plan.last
    assert start.kind == "hold" and 0.005 < start.reference.position < 0.04
    rig.run(2.0)
    truth = np.array([truth for _, _, truth in rig.answered(2.0)])
    assert np.ptp(truth) < 1.0e-3 and abs(np.mean(truth) - start.reference.position) < 0.5e-3
    assert rig.said("holding") and "hold" in rig.supervisor.describe()


def window(rig, field, start, end):
    return np.array([getattr(out, field) for t, out, _ in rig.answered(start) if t < end])


def test_a_new_amplitude_blends_in_without_a_step():
    """
    Check that across the blend the sample-to-sample steps stay within the sines' own.

    Steps of the reference, the feedforward and the command, against what the old and the
    new sine make on their own (the feedforward's hysteresis-branch switches make its
    largest steps, at the same phase every period).
    """
    rig = Rig(sine()).run(3.0)
    sup = rig.supervisor
    sup.change_settings(sup.settings, changed(sup.settings, {"amplitude": 0.015}))
    blend = sup.tracker.plan.motions[-2]
    now = sup.tracker.last_t               # tracker time: from the end of the rate measurement
    assert blend.kind == "blend" and now < blend.start < now + 0.5
    start = blend.start + rig.outputs[-1][0] - now     # the blend's start in rig time
    rig.run(6.0)
    end = start + sup.settings.blend_time + 1.0
    for field in ("reference", "feedforward", "setpoint"):
        own = max(steps(window(rig, field, 1.5, start)), steps(window(rig, field, end, 9.0)))
        assert steps(window(rig, field, start - 0.01, end)) < 1.1 * own, field
    x = rig.series("reference", 6.0)
    assert np.max(x) == pytest.approx(0.035, abs=2e-4)
    assert np.min(x) == pytest.approx(0.005, abs=2e-4)
    assert sup.settings.amplitude == 0.015 and rig.said("blending into sine")


def test_hold_to_sine_and_back_blend_from_the_desired_state():
    rig = Rig(TrackerSettings()).run(1.0)
    sup = rig.supervisor
    held = sup.tracker.plan.last.reference.position
    sup.change_settings(sup.settings, changed(sup.settings, {"reference": "sine"}))
    rig.run(3.0)
    x = rig.series("reference", 0.9)
    assert steps(x) < 2.0 * 0.02 * math.pi * 2 / 500.0 and abs(x[0] - held) < 1e-4
    assert np.ptp(rig.series("reference", 3.0)) > 0.015
    sup.change_settings(sup.settings, changed(sup.settings, {"reference": "hold"}))
    rig.run(2.5)
    tail = rig.series("reference", 6.0)
    assert np.ptp(tail) < 1e-9
    assert steps(rig.series("reference", 3.5)) < 2.0 * 0.02 * math.pi * 2 / 500.0


def test_a_feedback_change_fades_the_command_over_the_blend():
    rig = Rig(sine()).run(3.0)
    sup = rig.supervisor
    typical = steps(rig.series("setpoint", 2.0))
    observer = sup.tracker.feedback.observer.state.copy()
    sup.change_settings(sup.settings, changed(sup.settings, {"feedback": "pid"}))
    rig.run(0.004)
    assert sup.tracker._fade is not None                    # both run while it fades
    rig.run(2.0)
    assert sup.tracker._fade is None and steps(rig.series("setpoint", 2.9)) < 2.0 * typical
    sup.change_settings(sup.settings, changed(sup.settings, {
        "feedback": "state", "poles": "-30+30j, -30-30j, -25"}))
    assert np.all(np.isfinite(observer))
    rig.run(2.0)
    assert steps(rig.series("setpoint", 4.9)) < 2.0 * typical


def test_a_feedforward_mode_change_crossfades_the_feedforward():
    rig = Rig(sine()).run(3.0)
    sup = rig.supervisor
    typical = steps(rig.series("feedforward", 2.0))
    sup.change_settings(sup.settings, changed(sup.settings, {"feedforward": "none"}))
    rig.run(2.5)
    ff = rig.series("feedforward", 2.9)
    assert steps(ff) < 2.0 * typical and ff[-1] == 0.0


@pytest.mark.parametrize("change, words", [
    ({"amplitude": 0.04}, "reaches only"),
    ({"offset": 0.06}, "reaches only"),
    ({"reference": "csv", "csv_file": "/nonexistent.csv"}, "does not exist"),
    ({"feedforward": "thesis"}, "periodic"),
])
def test_an_infeasible_live_set_is_refused_and_changes_nothing(change, words):
    settings = sine() if "feedforward" not in change else TrackerSettings()
    rig = Rig(settings).run(1.5)
    sup = rig.supervisor
    plan, feedback = sup.tracker.plan, sup.tracker.feedback
    with pytest.raises(SettingError, match=words):
        sup.change_settings(sup.settings, changed(sup.settings, change))
    assert sup.tracker.plan is plan and sup.tracker.feedback is feedback
    assert sup.settings == settings


def test_a_change_while_measuring_or_holding_safe_takes_effect_at_the_start():
    rig = Rig(TrackerSettings())
    sup = rig.supervisor
    sup.change_settings(sup.settings, changed(sup.settings, {"reference": "sine"}))
    rig.run(2.5)
    assert np.ptp(rig.series("reference", 2.0)) > 0.005      # leads in from rest, then the sine


def test_diagnostics_say_what_it_does():
    rig = Rig(sine())
    level, message, values = rig.supervisor.diagnostic()
    assert level == ERROR and "waiting for samples" in message
    rig.run(0.02)
    assert "measuring the sample rate" in rig.supervisor.diagnostic()[1]
    rig.run(1.0)
    level, message, values = rig.supervisor.diagnostic()
    assert (level, message) == (OK, "tracking")
    for key in ("loop_rate", "samples", "saturation_count", "rms_error", "design_rate",
                "measured_rate", "latency", "latency_source", "aim", "reference_start_ns"):
        assert key in values
    assert values["reference_start_ns"] > EPOCH and values["aim"] in ("sine", "tabulated")
