"""pam_core.driver.sensing.PlausibilityGate: well-formed frames that imply an impossible jump are not published."""
import math

import pytest

from pam_core.driver.config import DriverSettings
from pam_core.driver.sensing import FramePeriod, PlausibilityGate
from pam_core.settings import SettingError, build
from pam_model.sensor import HallCalibration

FRAME = 170 / 115200   # s, one frame on the line at 115200 baud


def started(gate, time_s, contraction, counter=None):
    """Give a fresh gate its confirmed start: two agreeing frames, the second ending at ``time_s``."""
    before = None if counter is None else (counter - 1) % 1000
    assert not gate.accept(time_s - FRAME, contraction, counter=before)   # withheld until confirmed
    assert gate.accept(time_s, contraction, counter=counter)
    return gate


def test_a_first_frame_is_withheld_until_the_next_one_confirms_it():
    gate = PlausibilityGate(max_rate=0.5, tolerance=1e-3, frame_time=FRAME)
    hall = HallCalibration()
    # a corrupted first frame (A2495 read as A2195, 7.5 mm off) is never published ...
    assert not gate.accept(0.0, hall.contraction_for_millivolts(2195))
    assert not gate.accept(FRAME, hall.contraction_for_millivolts(2495))
    # ... and the true frames confirm each other
    assert gate.accept(2 * FRAME, hall.contraction_for_millivolts(2497))
    gate.reset()
    assert not gate.accept(0.1, 0.02)        # after a reset: withheld again
    assert gate.accept(0.1 + FRAME, 0.02)


def test_a_corrupted_counter_at_a_start_cannot_make_room_for_a_corrupted_value():
    # hypothesis found it: after a reconnect the first frame's counter read 101 instead of 1,
    # so the next frame (counter 2) seemed 157 frames (2.8 s at 9600 baud) later, and its
    # corrupted value 75 mm away passed as the start's confirmation
    line = 170 / 9600
    gate = PlausibilityGate(max_rate=0.5, tolerance=1e-3, frame_time=line)
    assert not gate.accept(1.0183, 0.020, counter=101)
    assert not gate.accept(1.0183 + line, -0.05522, counter=2)
    # the true frames that follow confirm each other
    assert not gate.accept(1.0183 + 2 * line, 0.01988, counter=3)
    assert gate.accept(1.0183 + 3 * line, 0.0200, counter=4)


def test_a_corrupted_digit_is_rejected_and_real_motion_passes():
    gate = PlausibilityGate(max_rate=0.5, tolerance=1e-3, frame_time=FRAME)
    hall = HallCalibration()
    started(gate, 0.0, hall.contraction_for_millivolts(3000))
    # 3000 -> 3400 mV (a hundreds digit hit): 10 mm in one frame time
    assert not gate.accept(FRAME, hall.contraction_for_millivolts(3400))
    # the next true frames, a few ADC steps on, still pass
    assert gate.accept(2 * FRAME, hall.contraction_for_millivolts(3004))
    assert gate.accept(2 * FRAME, hall.contraction_for_millivolts(3008))   # same burst: one frame time assumed
    assert gate.rejected == 1


def test_the_allowance_grows_with_time_so_the_gate_never_locks_out():
    gate = started(PlausibilityGate(max_rate=0.5, tolerance=1e-3, frame_time=FRAME), 0.0, 0.0)
    # a value that was wrong (or a real jump after a gap): accepted once enough time passed
    assert not gate.accept(0.01, 0.02)
    assert gate.accept(0.05, 0.02)           # 0.5 m/s * 0.05 s + 1 mm > 20 mm


def measured(gate, period, frames, end_time, end_counter, contraction):
    """Give the gate ``frames`` frames ``period`` apart, each read on its own (a few us late),
    the last stamped ``end_time`` with ``end_counter``: the history it measures the period from."""
    for k in range(frames):
        back = frames - 1 - k
        late = 0.0 if back == 0 else 2e-6 * (k % 3)
        gate.accept(end_time - back * period + late, contraction,
                    counter=(end_counter - back) % 1000)
    return gate


def test_the_frame_counter_bounds_the_allowance_of_a_late_burst():
    gate = measured(PlausibilityGate(max_rate=0.5, tolerance=1e-3, frame_time=FRAME), FRAME, 40,
                    0.0, 998, 0.0)
    assert gate.period == pytest.approx(FRAME, rel=0.01)
    # the reader was held up 20 ms: by time, 11 mm would pass; the counter says one frame passed
    assert gate.accept_read([0.02 - FRAME, 0.02], [0.0075, 0.0001], [999, 0]) == [False, True]
    # 10 ms later but 4 frames counted: 0.5 m/s * 4 * FRAME + 1 mm = 3.95 mm
    assert not gate.accept(0.03, 0.005, counter=4)
    assert gate.accept(0.03, 0.003, counter=4)
    # a corrupted counter cannot widen it: 896 frames counted is a gap, the value is held and
    # the next frame does not confirm it
    assert not gate.accept(0.03 + FRAME, 0.006, counter=900)
    assert gate.accept(0.03 + 2 * FRAME, 0.003, counter=5)


@pytest.mark.parametrize("baud, loop_delay", [(9600, 0.050), (115200, 0.010), (115200, 0.0)])
def test_the_allowance_is_over_the_measured_period_not_the_line(baud, loop_delay):
    """The firmware's frames come every 170 / baud + loop delay s (Appendix E): 0.45 m/s over
    that is credible, 0.55 m/s is not."""
    line, period = 170 / baud, 170 / baud + loop_delay
    gate = measured(PlausibilityGate(0.5, 1e-3, line), period, 40, 1.0, 39, 0.010)
    assert gate.period == pytest.approx(period, rel=0.01)
    assert gate.accept(1.0 + period, 0.010 + 0.45 * period + 1e-3, counter=40)
    assert not gate.accept(1.0 + 2 * period, 0.010 + 1.0 * period + 2.1e-3, counter=41)


def test_a_late_burst_does_not_change_the_period():
    """A host stall of 150 ms at 9600 baud and a 50 ms loop: the frames come in one read, stamped
    a line frame apart; the period stays the firmware's and every frame of the motion passes."""
    line, period = 170 / 9600, 170 / 9600 + 0.050
    gate = measured(PlausibilityGate(0.5, 1e-3, line), period, 40, 1.0, 39, 0.010)
    read = 1.0 + 3 * period + 0.005
    x = [0.010 + 0.45 * period * k for k in (1, 2, 3)]
    assert gate.accept_read([read - 3 * line, read - 2 * line, read - line], x,
                            [40, 41, 42]) == [True, True, True]
    assert gate.period == pytest.approx(period, rel=0.01)


def test_late_reads_in_the_young_window_do_not_shorten_the_period():
    """Two of the first nine reads late by 0.55 of a 51.5 ms period (the first, the first after
    a stall): each makes the slope from it short, and one short slope in four was the quartile
    (37 ms). A read is never later than a period after its freshest frame, so it is moved back
    to what its successor allows; the period is the firmware's from the ninth read on."""
    line, period = 170 / 115200, 170 / 115200 + 0.050
    timing = FramePeriod(line)
    counts = [0, 1, 2, 3, 8, 9, 10, 11, 12, 13, 14, 15, 16]
    for read, count in enumerate(counts):
        late = 0.55 * period if read in (0, 4) else 0.5e-3 * (read % 3)
        timing.add_read(1.0 + count * period + late, count)
        if read >= 8:
            assert timing.period == pytest.approx(period, rel=0.03), read


def test_after_lost_frames_a_value_must_be_confirmed_again():
    """50 frames lost (a flushed receive buffer): by time and counter 0.5 m/s * 74 ms + 1 mm = 38 mm
    would pass, so a corrupted digit (7.5 mm off) would be published; it must be confirmed instead."""
    hall = HallCalibration()
    gate = started(PlausibilityGate(max_rate=0.5, tolerance=1e-3, frame_time=FRAME), 0.0,
                   hall.contraction_for_millivolts(2495), counter=10)
    assert not gate.accept(50 * FRAME, hall.contraction_for_millivolts(2195), counter=60)   # withheld
    assert not gate.accept(51 * FRAME, hall.contraction_for_millivolts(2495), counter=61)   # disagrees
    assert gate.accept(52 * FRAME, hall.contraction_for_millivolts(2496), counter=62)       # confirmed
    # a few lost frames (drops) keep the gate as it was
    assert gate.accept(56 * FRAME, hall.contraction_for_millivolts(2497), counter=66)


@pytest.mark.parametrize("args", [(0.0, 1e-3, FRAME), (0.5, -1.0, FRAME), (0.5, 1e-3, math.nan),
                                  (math.inf, 1e-3, FRAME)])
def test_bad_gate_settings_are_errors(args):
    with pytest.raises(ValueError, match="plausibility gate"):
        PlausibilityGate(*args)


@pytest.mark.parametrize("name", ["max_contraction_rate", "jump_tolerance"])
def test_driver_parameters_must_be_positive(name):
    settings = build(DriverSettings, {})
    assert settings.max_contraction_rate == 0.5 and settings.jump_tolerance == 1e-3
    with pytest.raises(SettingError, match=name):
        build(DriverSettings, {name: 0.0})


def test_a_jump_that_stays_is_accepted_on_its_third_frame_and_reported():
    """115200 baud, 10 ms loop: 11.5 ms a frame, 0.5 m/s allows 6.7 mm; 25 mm that stays is the
    sensor's truth once 3 frames agree (over the line's frame time it took ~330 ms: the
    watchdog vented)."""
    period = 170 / 115200 + 0.010
    gate = measured(PlausibilityGate(max_rate=0.5, tolerance=1e-3, frame_time=FRAME), period, 40,
                    1.0, 39, 0.010)
    assert gate.period == pytest.approx(period, rel=0.01)
    verdicts = [gate.accept(1.0 + k * period + 1e-6 * (k % 2), 0.035, counter=39 + k)
                for k in (1, 2, 3, 4)]
    assert verdicts == [False, False, True, True]
    assert gate.jumps == 1 and gate.last_jump == pytest.approx(0.025)
    assert gate.jump_report() == "sensor jump of +25.0 mm accepted after 3 consistent frames"
    assert gate.rejected == 2


def test_a_single_corrupted_frame_is_no_jump():
    hall = HallCalibration()
    period = 170 / 115200 + 0.010
    gate = measured(PlausibilityGate(0.5, 1e-3, FRAME), period, 40, 1.0,
                    39, hall.contraction_for_millivolts(2495))
    assert not gate.accept(1.0 + period, hall.contraction_for_millivolts(2195), counter=40)
    assert gate.accept(1.0 + 2 * period, hall.contraction_for_millivolts(2495), counter=41)
    assert gate.jumps == 0 and gate.rejected == 1


def test_a_firmware_restart_is_taken_within_three_frames():
    """The PIC restarts (its counter from 0) after Appendix E's 2 s start delay: the count jumps,
    so the first value is held; the next confirms it, and the period stays measured."""
    period = 170 / 9600 + 0.050
    gate = measured(PlausibilityGate(0.5, 1e-3, 170 / 9600), period, 30, 1.0, 530, 0.010)
    start = 1.0 + 2.0
    verdicts = [gate.accept(start + k * period + 1e-6 * (k % 2), 0.012, counter=k)
                for k in range(8)]
    assert verdicts[0] is False and all(verdicts[1:]), verdicts
    assert gate.period == pytest.approx(period, rel=0.01)


def test_the_start_is_judged_by_the_line_until_three_intervals_are_measured():
    """The port opens on a fast motion (9600 baud, 50 ms loop: 30 mm a frame): until three read
    intervals measure the period the line's frame time judges, so the start waits; then every
    frame passes."""
    line, period = 170 / 9600, 170 / 9600 + 0.050
    gate = PlausibilityGate(max_rate=0.5, tolerance=1e-3, frame_time=line)
    verdicts = [gate.accept(1.0 + k * period + 1e-5 * (k % 2), 0.005 + 0.45 * period * k,
                            counter=k) for k in range(10)]
    assert verdicts[:3] == [False] * 3 and all(verdicts[4:]), verdicts
    assert gate.period == pytest.approx(period, rel=0.01)
