"""tracker/controller_state: the layout, what the tracker fills in, the 500 Hz template."""
from __future__ import annotations

import math
import time

import pytest
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from pam_controller.controller_state import ControllerStateTemplate
from pam_core.control.controller_state import (COMMAND_ROLES, ROLES, STATE_ROLES, controller_state,
                                               decode)
from pam_core.control.tracker import build_tracker
from pam_core.control.tracker_settings import TrackerSettings
from pam_core.settings import build
from pam_model.params import load_params

PERIOD = 0.002


def run_tracker(feedback="state", samples=400, measured=0.012):
    settings = build(TrackerSettings, {"reference": "sine", "lead_in": 0.0, "feedback": feedback})
    tracker = build_tracker(settings, load_params())
    for k in range(samples):
        out = tracker.step(k * PERIOD, measured)
    return tracker, out


def test_the_state_is_the_answer_of_that_sample():
    tracker, out = run_tracker()
    state = controller_state(tracker, out, measured_rate=0.003)
    assert state.reference == out.reference
    assert state.error == pytest.approx(out.error, abs=1e-15)          # reference - measured
    assert state.measured == pytest.approx(0.012 + tracker.measurement_offset, abs=1e-15)
    assert (state.feedforward, state.feedback, state.learned, state.command, state.setpoint) == (
        out.feedforward, out.feedback, out.learned, out.command, out.setpoint)
    x, v, _a = tracker.plan.state(tracker.last_t)
    assert state.reference == pytest.approx(x) and state.reference_rate == pytest.approx(v)
    assert state.measured_rate == 0.003
    # the observer's estimate: finite, between what was measured and what was wanted
    assert math.isfinite(state.estimated) and math.isfinite(state.estimated_rate)
    assert abs(state.estimated - state.measured) < abs(state.error) + 1e-3


def test_without_an_observer_the_estimate_is_nan():
    tracker, out = run_tracker(feedback="pid")
    state = controller_state(tracker, out)
    assert math.isnan(state.estimated) and math.isnan(state.estimated_rate)
    assert math.isnan(state.measured_rate)


def test_the_message_round_trips_and_is_decoded_by_role_name():
    tracker, out = run_tracker()
    state = controller_state(tracker, out, 0.001)
    msg = deserialize_message(ControllerStateTemplate().fill(1_700_000_000, 123, state), JointState)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1_700_000_000, 123)
    assert list(msg.name) == list(ROLES) == list(STATE_ROLES + COMMAND_ROLES)
    # state roles: position m, velocity m/s, no effort; command roles: effort Pa only
    for i, role in enumerate(ROLES):
        if role in STATE_ROLES:
            assert math.isfinite(msg.position[i]) and math.isnan(msg.effort[i])
        else:
            assert math.isnan(msg.position[i]) and math.isnan(msg.velocity[i])
            assert msg.effort[i] == getattr(state, role)
    assert msg.position[ROLES.index("error")] == pytest.approx(state.error)
    assert decode(msg.name, msg.position, msg.velocity, msg.effort) == state
    # a reader finds the roles by name, in any order
    order = list(reversed(range(len(ROLES))))
    shuffled = decode([msg.name[i] for i in order], [msg.position[i] for i in order],
                      [msg.velocity[i] for i in order], [msg.effort[i] for i in order])
    assert shuffled == state


def test_a_malformed_state_is_refused_with_what_is_missing():
    with pytest.raises(ValueError, match="without setpoint"):
        decode(ROLES[:-1], [0.0] * 8, [0.0] * 8, [0.0] * 8)
    with pytest.raises(ValueError, match="differ in length"):
        decode(ROLES, [0.0] * 9, [0.0] * 9, [])


def test_building_and_filling_is_cheap_beside_a_500_hz_period():
    tracker, out = run_tracker()
    template = ControllerStateTemplate()
    runs = 2000
    began = time.perf_counter()
    for _ in range(runs):
        template.fill(1, 2, controller_state(tracker, out, 0.0))
    per_sample = (time.perf_counter() - began) / runs
    assert per_sample < 0.1 * PERIOD, f"{per_sample * 1e6:.1f} us per sample"
