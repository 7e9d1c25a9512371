"""pam_core.driver.sensing.PlausibilityGate: well-formed frames that imply an impossible jump are not published."""
import math

import pytest

from pam_core.driver.config import DriverSettings
from pam_core.driver.sensing import PlausibilityGate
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


def test_the_frame_counter_bounds_the_allowance_of_a_late_burst():
    gate = started(PlausibilityGate(max_rate=0.5, tolerance=1e-3, frame_time=FRAME), 0.0, 0.0, counter=998)
    # the reader was held up 20 ms: by time, 11 mm would pass; the counter says one frame passed
    assert not gate.accept(0.02, 0.0075, counter=999)
    assert gate.accept(0.02, 0.0001, counter=0)             # wraps modulo 1000
    # 10 ms later but 3 frames counted: 0.5 m/s * 3 * FRAME + 1 mm = 3.2 mm
    assert not gate.accept(0.03, 0.005, counter=3)
    assert gate.accept(0.03, 0.003, counter=3)
    # a corrupted counter cannot widen it beyond the arrival times (one frame time here)
    assert not gate.accept(0.03, 0.006, counter=900)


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
