"""
Commands between samples (issue 24): how many, when, what they carry, what they bring.

The tracker sends ``commands_per_sample`` setpoints per sample period: the sample's answer and,
between samples, commands from the plan and the observer's prediction. On the sim (no link)
one per sample; on a serial link what the line carries beside its frames.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from pam_core.control.closed_loop import link_timing, run_closed_loop
from pam_core.control.commanding import CommandSchedule
from pam_core.control.design import (COMMAND_SHARE, DEFAULT_COMMAND_RATE_CEILING,
                                     MAX_COMMANDS_PER_SAMPLE, commands_per_sample,
                                     feedforward_lead, line_command_rate)
from pam_core.control.feedback import (DEAD_TIME_PHASE, WHITE_RATIO, WHITENESS_CLIP,
                                       WhitenessTest)
from pam_core.control.tracker import build_tracker
from pam_core.control.tracker_settings import TrackerSettings
from pam_core.driver import codec
from pam_core.driver.core import link_values
from pam_core.settings import SettingError
from pam_model.params import load_params
from tracker_rig import Rig

P = load_params()


def sine(**values) -> TrackerSettings:
    return TrackerSettings(reference="sine", **values)


def test_commands_per_sample_are_the_whole_commands_the_rate_allows():
    assert commands_per_sample(None, 56.47) == 1
    assert commands_per_sample(0.0, 56.47) == 1
    assert commands_per_sample(172.8, 56.47) == 3
    assert commands_per_sample(172.8, 500.0) == 1            # never fewer than the answers
    assert commands_per_sample(1e9, 1.0) == MAX_COMMANDS_PER_SAMPLE
    assert line_command_rate(codec.command_time(9600)) == pytest.approx(COMMAND_SHARE * 192.0)
    # 115200 baud carries 2304 commands/s: the default stops at the ceiling, and the 677.6
    # samples/s are answered once each (three per frame would triple the setpoints for nothing)
    fast = line_command_rate(codec.command_time(115200))
    assert fast == pytest.approx(DEFAULT_COMMAND_RATE_CEILING)
    assert commands_per_sample(fast, codec.line_frame_rate(115200)) == 1
    assert commands_per_sample(line_command_rate(codec.command_time(9600)),
                               codec.line_frame_rate(9600)) == 3
    with pytest.raises(ValueError, match="command_time"):
        line_command_rate(0.0)
    with pytest.raises(SettingError, match="command_rate"):
        TrackerSettings(command_rate=-1.0)


def test_on_the_sim_it_commands_once_per_sample():
    rig = Rig(sine()).run(1.0)
    sup = rig.supervisor
    assert sup.commands == 1 and sup.command_rate == 500.0
    assert sup.command_between(sup.last_stamp_ns, 1) is None
    assert sup.tracker.feedforward_lead == pytest.approx(feedforward_lead(1e-3, 500.0))
    assert sup.diagnostic()[2]["command_rate_source"] == "default"


def test_the_link_sets_three_commands_per_frame_at_9600_baud():
    rig = Rig(sine(), rate=codec.line_frame_rate(9600))
    sup = rig.supervisor
    sup.on_link(link_values(9600, "v2"))          # command_time only: as today's driver says
    rig.run(2.0)
    assert sup.commands == 3 and sup.command_rate == pytest.approx(3 * 9600 / 170)
    values = sup.diagnostic()[2]
    assert values["commands_per_sample"] == 3 and values["command_rate_source"] == "driver/link"
    assert sup.tracker.feedforward_lead == pytest.approx(
        codec.link_latency(9600) + 0.5 / sup.command_rate)
    stamp = sup.last_stamp_ns
    first = sup.command_between(stamp, 1)
    second = sup.command_between(stamp, 2)
    assert first[0] == stamp + round(1e9 / sup.command_rate)    # the instant it stands for
    assert second[0] == stamp + round(2e9 / sup.command_rate)
    assert 0.0 <= first[1].setpoint <= 6e5 and 0.0 <= second[1].setpoint <= 6e5
    assert sup.command_between(stamp, 3) is None                 # beyond this period's
    assert sup.command_between(stamp - 1, 1) is None             # not the latest sample
    # command_rate_limit, where the driver gives it, is the line's capacity
    sup.on_link({**link_values(9600, "v2"), "command_rate_limit": "96.0"})
    assert sup.commands == 1


def test_an_explicit_command_rate_wins_over_the_link():
    rig = Rig(sine(command_rate=120.0), rate=codec.line_frame_rate(9600))
    sup = rig.supervisor
    sup.on_link(link_values(9600, "v2"))
    rig.run(2.0)
    assert sup.commands == 2 and sup.command_rate_source == "parameter"


def test_the_schedule_is_phase_locked_to_the_answer_and_skips_what_it_missed():
    schedule = CommandSchedule()
    assert schedule.next_due() is None and schedule.take(1e9) is None
    schedule.after_sample(7, 10.0, 3, 0.005)
    assert schedule.wake.is_set()
    assert schedule.next_due() == pytest.approx(10.005)
    assert schedule.take(10.004) is None
    assert schedule.take(10.005) == (7, 1)
    assert schedule.take(10.0101) == (7, 2) and schedule.next_due() is None
    schedule.after_sample(8, 20.0, 3, 0.005)
    assert schedule.take(20.012) == (8, 2)          # woke late: the latest due, not a burst
    assert schedule.take(20.02) is None
    schedule.after_sample(9, 30.0, 1, 0.005)        # one per sample: nothing between
    assert schedule.next_due() is None
    schedule.after_sample(10, 40.0, 3, 0.005)
    schedule.cancel()
    assert schedule.next_due() is None


def test_a_tracker_commands_between_samples_only_after_an_answer():
    link = link_timing(9600)
    tracker = build_tracker(sine(sensor_rate=link.sensor_rate, lead_in=0.0), P,
                            latency=link.latency, command_rate=link.command_rate)
    assert tracker.commands_per_sample == 3
    assert tracker.command(0.005) is None                          # nothing answered yet
    out = tracker.step(0.0, 0.02)
    between = tracker.command(0.0059)
    assert between is not None and 0.0 <= between.setpoint <= tracker.max_pressure
    assert between.error == out.error                              # the latest sample's
    assert tracker.command(0.0059) is None                         # not after the last command
    tracker.interrupt()
    assert tracker.command(0.02) is None


def _inprocess(commands_per_frame: int, mode: dict, duration: float = 4.0) -> float:
    link = link_timing(9600)
    tracker = build_tracker(sine(sensor_rate=link.sensor_rate, **mode), P, latency=link.latency,
                            command_rate=commands_per_frame * link.sensor_rate)
    run = run_closed_loop(P, tracker, duration, sensor_rate=link.sensor_rate,
                          physics_rate=link.physics_rate, sensor_noise=0.003,
                          delay_steps=link.delay_steps)
    return run.rms_error(2.0)


def test_commands_between_frames_take_the_staircase_out_of_the_feedforward():
    staircase = _inprocess(1, {"feedback": "none"})
    between = _inprocess(3, {"feedback": "none"})
    assert between < 0.5 * staircase, (between, staircase)
    assert between < 0.3e-2 * 0.02 * 1.5        # near the 0.3 % of p-p


def test_the_whiteness_test_tells_noise_from_an_unexplained_error():
    rng = np.random.default_rng(3)
    noise = rng.normal(0.0, 1e-4, 6000)

    def level(values):
        test = WhitenessTest(0.2, 1e-8)     # white noise of (0.1 mm)^2 expected
        for value in values:
            test.add(float(value), 0.002)
        return test

    white = level(noise)
    assert white.ratio == pytest.approx(1.0, abs=0.4)
    assert level(0.05 * np.diff(noise)).level == 0.0   # weak, high-passed: what a right model leaves
    k = np.arange(6000)
    assert level(1e-4 * np.sin(2 * np.pi * k * 0.002) + 0.1 * noise).level == 1.0


def test_a_few_wild_innovations_do_not_trip_the_whiteness_test():
    """A jittery link's late samples: one wild innovation a second (40x the others' spread)
    among what a right model leaves trips a test on the raw mean; clipped to twice the
    innovations' own RMS it does not, and a slow error still does."""
    rng = np.random.default_rng(3)
    noise = rng.normal(0.0, 1e-4, 6000)
    right = 0.05 * np.diff(noise)
    wild = right.copy()
    wild[250::500] += 40.0 * np.std(right)

    def test_on(values, clip=WHITENESS_CLIP):
        test = WhitenessTest(0.2, 1e-8, clip)
        for value in values:
            test.add(float(value), 0.002)
        return test

    assert test_on(wild, clip=math.inf).level == 1.0     # what the raw mean made of it
    assert test_on(wild).level == 0.0
    assert test_on(wild).ratio < WHITE_RATIO / 10
    k = np.arange(5999)
    assert test_on(1e-4 * np.sin(2 * np.pi * k * 0.002) + 0.1 * noise[1:]).level == 1.0


def test_the_adaptation_stops_where_the_links_dead_time_would_make_the_loop_ring():
    """At 56.5 Hz with the 9600 link's latency the observer adapts to at most the rate whose
    disturbance estimate the dead time leaves in phase; at 500 Hz to the full rate."""
    link = link_timing(9600)
    slow = build_tracker(sine(sensor_rate=link.sensor_rate), P, latency=link.latency,
                         command_rate=COMMAND_SHARE / codec.command_time(9600)).feedback
    fast = build_tracker(sine(sensor_rate=500.0), P, latency=1e-3).feedback
    levels = len(fast._bandwidths)
    assert fast.top_level == levels - 1
    assert 0 < slow.top_level < levels - 1
    dead_time = slow.delay + 0.5 / link.sensor_rate
    bandwidths = slow._bandwidths
    assert list(bandwidths) == sorted(bandwidths)      # a faster rate: a faster estimate
    assert bandwidths[slow.top_level] * dead_time <= DEAD_TIME_PHASE
    assert bandwidths[slow.top_level + 1] * dead_time > DEAD_TIME_PHASE
    # an unexplained slow error drives the test to 1; the gain stops at the top
    for k in range(2000):
        slow.update(1e-3 * math.sin(2 * math.pi * k / link.sensor_rate), 1.0 / link.sensor_rate)
    assert slow._white.level == 1.0
    assert slow.adaptation == pytest.approx(slow.top_level / (levels - 1))
    assert np.allclose(slow.observer.gain, slow._gains[slow.top_level])


def test_the_observer_models_the_links_dead_time():
    """One command per frame at 9600 baud: the feedback on an observer that applies each command
    a latency later, acting on its estimate that far ahead, against one that ignores the delay."""
    link = link_timing(9600)

    def rms(input_delay):
        tracker = build_tracker(sine(sensor_rate=link.sensor_rate), P, latency=link.latency,
                                command_rate=link.sensor_rate)
        assert tracker.input_delay == link.latency
        if input_delay is not None:
            tracker.install(input_delay=input_delay)
        run = run_closed_loop(P, tracker, 4.0, sensor_rate=link.sensor_rate,
                              physics_rate=link.physics_rate, sensor_noise=0.003,
                              delay_steps=link.delay_steps)
        return run.rms_error(2.0)

    modelled, ignored = rms(None), rms(0.0)
    assert modelled < 0.5 * ignored, (modelled, ignored)
