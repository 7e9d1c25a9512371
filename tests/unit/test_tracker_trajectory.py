"""
Trajectories without DDS: interpolation, validation, feasibility, and the supervisor.

The supervisor runs them on the in-process plant (``tracker_rig.Rig``): the status sequence,
replacement continuity, rejections that leave the arm alone, slow-down, tolerances, the
watchdog, repetition learning, and a long trajectory built while samples are answered.
"""
from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from pam_core.control.goals import (ABORTED, ACCEPTED, CANCELED, EXECUTING, STATUS_NAMES,
                                    SUCCEEDED)
from pam_core.control.rate_measurement import RATE_WINDOW
from pam_core.control.tracker_settings import TrackerSettings
from pam_core.control.trajectory import (Trajectory, TrajectoryPoint, TrajectoryRejected,
                                         TrajectoryRequest, check_motion, interpolate, validate)
from pam_model import statics
from pam_model.params import load_params, scaled
from tracker_rig import EPOCH, Rig, steps

P = load_params()
REACH = statics.reachable_range(P)
GEOMETRY = P.geometry


def request(*points, joint="muscle", stamp_ns=0, received_ns=EPOCH):
    """Return a request of (time, position[, velocity[, acceleration]]) points."""
    rows = tuple((p[0], (p[1],), tuple(p[2:3]), tuple(p[3:4])) for p in points)
    return TrajectoryRequest((joint,) if isinstance(joint, str) else tuple(joint), rows,
                             stamp_ns, received_ns)


def numeric(motion, t, dt=1e-4):
    """Return the numeric rate and acceleration of a tabulated motion at t."""
    x = lambda s: np.asarray(motion.sample(np.asarray(s, float))[0])      # noqa: E731
    v = lambda s: np.asarray(motion.sample(np.asarray(s, float))[1])      # noqa: E731
    return (x(t + dt) - x(t - dt)) / (2 * dt), (v(t + dt) - v(t - dt)) / (2 * dt)


# --- interpolation ----------------------------------------------------------------

def test_positions_only_pass_through_the_points_from_the_start_state_to_rest():
    start = (0.01, 0.02, -0.3)                          # moving: a replacement mid-motion
    trajectory = validate(request((0.4, 0.02), (0.9, 0.015), (1.5, 0.025)), REACH, GEOMETRY, 0)
    motion = interpolate(trajectory, start, GEOMETRY)
    x, v, a = motion.sample(np.array([0.0, 0.4, 0.9, 1.5]))
    assert (x[0], v[0], a[0]) == pytest.approx(start, abs=1e-9)
    np.testing.assert_allclose(x[1:], [0.02, 0.015, 0.025], atol=1e-9)
    assert v[-1] == pytest.approx(0.0, abs=1e-9) and a[-1] == pytest.approx(0.0, abs=1e-6)
    t = np.linspace(0.01, 1.49, 300)                    # C2: rate and acceleration agree
    dx, dv = numeric(motion, t)
    _, vv, aa = motion.sample(t)
    assert np.max(np.abs(dx - vv)) < 1e-5 and np.max(np.abs(dv - aa)) < 2e-3
    after = motion.sample(np.array([2.0, 10.0]))
    assert list(after[0]) == [0.025, 0.025] and not np.any(after[1])   # holds the last point


def test_velocities_give_cubic_hermite_and_accelerations_quintic_segments():
    hermite = validate(request((0.5, 0.02, 0.01), (1.0, 0.03, 0.0)), REACH, GEOMETRY, 0)
    motion = interpolate(hermite, (0.01, 0.0, 0.0), GEOMETRY)
    x, v, a = motion.sample(np.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(x, [0.01, 0.02, 0.03], atol=1e-9)
    np.testing.assert_allclose(v, [0.0, 0.01, 0.0], atol=1e-9)
    # the first segment leaves the start at rest and meets the Hermite segment's acceleration
    near = motion.sample(np.array([0.499, 0.501]))[2]
    assert near[0] == pytest.approx(near[1], abs=0.05) and a[0] == pytest.approx(0.0, abs=1e-9)
    quintic = validate(request((0.5, 0.02, 0.01, 0.05), (1.0, 0.03, 0.0, 0.0)), REACH, GEOMETRY,
                       0)
    motion = interpolate(quintic, (0.01, 0.0, 0.0), GEOMETRY)
    x, v, a = motion.sample(np.array([0.5, 1.0]))
    np.testing.assert_allclose(np.stack([x, v, a]), [[0.02, 0.03], [0.01, 0.0], [0.05, 0.0]],
                               atol=1e-6)


def test_elbow_trajectories_map_through_the_arm_geometry():
    theta_end = float(GEOMETRY.angle_for_contraction(0.025))
    trajectory = validate(request((1.0, theta_end), joint="elbow"), REACH, GEOMETRY, 0)
    motion = interpolate(trajectory, (0.01, 0.0, 0.0), GEOMETRY)
    assert motion.x[0] == pytest.approx(0.01, abs=1e-9) and motion.x[-1] == pytest.approx(0.025)
    # the rate is the geometry's: xdot = -r(theta) omega, so the contraction rate has the
    # opposite sign of the angle's (contracting flexes the elbow)
    t = np.linspace(0.05, 0.95, 50)
    x, v, _ = motion.sample(t)
    theta = GEOMETRY.angle_for_contraction(x)
    dtheta = (GEOMETRY.angle_for_contraction(motion.sample(t + 1e-4)[0])
              - GEOMETRY.angle_for_contraction(motion.sample(t - 1e-4)[0])) / 2e-4
    np.testing.assert_allclose(v, -GEOMETRY.moment_arm(theta) * dtheta, rtol=1e-3, atol=1e-7)
    assert np.all(v > 0) and np.all(dtheta < 0)


# --- validation -------------------------------------------------------------------

@pytest.mark.parametrize("bad, words", [
    (request(), "no points"),
    (request((1.0, 0.02), joint="knee"), "joint_names must be exactly one of muscle, elbow"),
    (request((1.0, 0.02), joint=("muscle", "elbow")), "exactly one"),
    (request((1.0, float("nan"))), "not finite"),
    (request((1.0, 0.02), (1.0, 0.03)), "does not strictly increase"),
    (request((1.0, 0.02), (0.5, 0.03)), "does not strictly increase"),
    (TrajectoryRequest(("muscle",), ((1.0, (0.02, 0.03), (), ()),)), "1 position"),
    (TrajectoryRequest(("muscle",), ((0.5, (0.02,), (0.0,), ()), (1.0, (0.02,), (), ()))),
     "differ from the first point's"),
    (request((1.0, 0.02), stamp_ns=EPOCH - 5 * 10 ** 9), "entirely in the past"),
    (request((1.0, 0.09)), "outside the reachable stroke"),
    (request((1.0, 0.3), joint="elbow"), r"elbow angle 0.3 rad \(17.2 deg\) is outside the reachable range [0-9.]+\.\.[0-9.]+ rad \([0-9.]+\.\.[0-9.]+ deg\)"),
    (request((1.0, 0.02, 0.01)), "must be 0"),
])
def test_each_rejection_of_the_contract_says_why(bad, words):
    with pytest.raises(TrajectoryRejected, match=words):
        validate(bad, REACH, GEOMETRY, EPOCH)


def test_feasibility_both_ways():
    ok = interpolate(validate(request((0.5, 0.025), (1.0, 0.0)), REACH, GEOMETRY, 0),
                     (0.0, 0.0, 0.0), GEOMETRY)
    assert check_motion(P, ok, REACH, 6e5).ok
    fast = interpolate(validate(request((0.1, 0.025)), REACH, GEOMETRY, 0), (0.0, 0.0, 0.0),
                       GEOMETRY)
    problems = check_motion(P, fast, REACH, 6e5).problems
    assert any("faster than the valve" in p for p in problems), problems
    high = interpolate(validate(request((1.0, 0.037)), REACH, GEOMETRY, 0), (0.0, 0.0, 0.0),
                       GEOMETRY)
    assert any("more than" in p for p in check_motion(P, high, REACH, 3e5).problems)
    slow = Trajectory("muscle", (TrajectoryPoint(0.1, 0.025),)).stretched(4.0)
    assert slow.points[0].time == pytest.approx(0.4)


# --- the supervisor ---------------------------------------------------------------

def holding_rig(**settings) -> Rig:
    rig = Rig(TrackerSettings(**settings)).run(2 * RATE_WINDOW + 0.5)   # measured, then held
    statuses = rig.statuses = []
    rig.supervisor.on_goals = lambda goals: statuses.append(
        [(g.name, STATUS_NAMES[g.status]) for g in goals])
    return rig


def test_a_trajectory_runs_accepted_executing_succeeded_from_the_hold():
    rig = holding_rig()
    sup = rig.supervisor
    held = sup.tracker.plan.last.reference.position
    goal = sup.trajectory(request((0.6, 0.02), received_ns=rig.wall_ns()))
    assert goal.status == ACCEPTED and goal.stamp_ns == rig.wall_ns()
    rig.run(2.0)
    assert goal.status == SUCCEEDED and abs(goal.final_error) <= 0.5e-3
    sequence = [row[-1][1] for row in rig.statuses]
    assert sequence == ["ACCEPTED", "EXECUTING", "SUCCEEDED"]
    x = rig.series("reference")
    assert x[0] == pytest.approx(held, abs=1e-9) and x[-1] == pytest.approx(0.02)
    assert steps(x) < 0.02 * 2.0 / 0.6 * 2.0 / 500.0        # under twice the mean speed a sample
    truth = np.array([truth for _, _, truth in rig.answered(2.0)])
    assert abs(truth.mean() - 0.02) < 0.3e-3                  # holds the last point
    values = sup.diagnostic()[2]
    assert values["last_trajectory"].endswith("SUCCEEDED") and values["trajectories"] == 1


def test_replacement_mid_motion_is_continuous_and_cancels_the_old_one():
    rig = holding_rig()
    sup = rig.supervisor
    first = sup.trajectory(request((1.0, 0.025), received_ns=rig.wall_ns()))
    rig.run(0.6)                                              # mid-way
    assert first.status == EXECUTING
    second = sup.trajectory(request((0.8, 0.01), received_ns=rig.wall_ns()))
    swap = sup.tracker.plan.motions[-1].start
    rig.run(2.0)
    assert first.status == CANCELED and "replaced" in first.reason
    assert second.status == SUCCEEDED
    # continuous in x, v, a: the desired state has no step at the swap, and its rate and
    # acceleration (differences of the published reference) stay bounded through it
    t = np.array([t for t, _, _ in rig.answered(0.5)]) - 1.0 / 500
    x = rig.series("reference", 0.5)
    near = np.abs(t - swap) < 0.1
    v = np.diff(x) * 500.0
    acc = np.diff(v) * 500.0
    assert np.max(np.abs(np.diff(v[near[1:]]))) * 500.0 < 2.0                # m/s^2 steps
    assert np.max(np.abs(acc[near[2:]])) < 1.0                             # m/s^2
    names = [row[-1][1] for row in rig.statuses]
    assert names[-1] == "SUCCEEDED" and "CANCELED" in [s for row in rig.statuses for _, s in row]


@pytest.mark.parametrize("bad, words", [
    (request((1.0, 0.09)), "outside the reachable stroke"),
    (request((1.0, float("inf"))), "not finite"),
    (request((0.05, 0.035)), "the muscle cannot make it"),
])
def test_a_rejected_trajectory_is_aborted_with_the_reason_and_the_arm_carries_on(bad, words):
    rig = holding_rig()
    sup = rig.supervisor
    plan = sup.tracker.plan
    goal = sup.trajectory(bad)
    assert goal.status == ABORTED and words in goal.reason
    assert sup.tracker.plan is plan
    assert any(level == "warning" and words in text for level, text in rig.logs)
    assert sup.diagnostic()[2]["last_trajectory_reason"] == goal.reason
    assert rig.statuses[-1][-1] == (goal.name, "ABORTED")


def test_slow_down_stretches_an_infeasible_trajectory():
    rig = holding_rig(infeasible="slow_down")
    sup = rig.supervisor
    goal = sup.trajectory(request((0.1, 0.025), received_ns=rig.wall_ns()))
    assert goal.status == ACCEPTED and goal.slow_down > 1.5
    assert rig.said("slowed down")
    rig.run(goal.slow_down * 0.1 + 1.5)
    assert goal.status == SUCCEEDED
    assert sup.diagnostic()[2]["last_trajectory_slow_down"] == goal.slow_down


def test_goal_and_path_tolerances_abort():
    rig = holding_rig(goal_tolerance=1e-7, goal_time=0.2)
    goal = rig.supervisor.trajectory(request((0.5, 0.02), received_ns=rig.wall_ns()))
    rig.run(1.5)
    assert goal.status == ABORTED and "goal_tolerance" in goal.reason
    rig = holding_rig(path_tolerance=1e-6)
    goal = rig.supervisor.trajectory(request((1.0, 0.025), received_ns=rig.wall_ns()))
    rig.run(1.0)
    assert goal.status == ABORTED and "path tolerance" in goal.reason
    rig.run(1.5)
    hold = rig.supervisor.tracker.plan.last
    assert hold.kind == "hold" and np.ptp(rig.series("reference", 2.2)) < 1e-9


def test_the_watchdog_aborts_a_running_trajectory_and_then_holds_where_the_arm_is():
    rig = holding_rig()
    sup = rig.supervisor
    goal = sup.trajectory(request((1.0, 0.025), received_ns=rig.wall_ns()))
    rig.run(0.7)
    rig.clock.now += 0.3
    assert sup.check() and goal.status == ABORTED and "watchdog" in goal.reason
    rig.core.submit_setpoint(0.0)
    rig.settle(0.5)
    rig.run(0.5)
    assert sup.tracker.plan.last.kind == "hold"


def test_a_stamped_trajectory_waits_for_its_start_and_one_not_tracking_is_refused():
    rig = holding_rig()
    sup = rig.supervisor
    goal = sup.trajectory(request((0.5, 0.02), stamp_ns=rig.wall_ns() + 10 ** 9))
    assert goal.stamp_ns == rig.wall_ns() + 10 ** 9
    rig.run(0.9)
    assert goal.status == ACCEPTED                          # its start is 1 s away
    rig.run(1.5)
    assert goal.status == SUCCEEDED
    idle = Rig(TrackerSettings())
    refused = idle.supervisor.trajectory(request((0.5, 0.02)))
    assert refused.status == ABORTED and "not tracking" in refused.reason


def test_a_repeated_trajectory_learns_from_its_executions():
    """With a 20 % model error, the 5th execution of the same move is far better than the 1st."""
    rig = Rig(TrackerSettings(ilc=True), model=scaled(P, 0.8)).run(1.0)
    sup = rig.supervisor
    errors = []
    for _ in range(5):
        for target in (0.02, 0.005):
            goal = sup.trajectory(request((0.8, target), received_ns=rig.wall_ns()))
            motion = sup.tracker.plan.last
            rig.run(0.8 + sup.settings.goal_time + 0.4)
            assert goal.done
            window = [(out.reference - truth) for t, out, truth in rig.answered(motion.start)
                      if t <= motion.end + 0.2]
            if target == 0.02:
                errors.append(math.sqrt(np.mean(np.square(window))))
    assert errors[-1] < 0.5 * errors[0], [f"{e * 1e3:.3f}" for e in errors]
    assert sup.tracker.ilc is not None and len(sup.tracker.ilc.period_rms) >= 4


def test_a_long_trajectory_is_built_while_samples_are_answered(monkeypatch):
    rig = holding_rig()
    sup = rig.supervisor
    held = sup.tracker.plan.last.reference.position
    times = np.linspace(0.01, 10.0, 1000)
    positions = held + 0.015 * np.sin(np.pi * times / 10.0) ** 2
    long = request(*zip(times, positions), received_ns=rig.wall_ns())
    # the build is held inside its feasibility check until 20 samples have been answered:
    # a build that kept the supervisor's lock would block them, and the wait would time out
    building, answered_enough, released = threading.Event(), threading.Event(), []
    feasible = sup._feasible

    def held_feasible(*args):
        building.set()
        released.append(answered_enough.wait(timeout=20.0))
        return feasible(*args)

    monkeypatch.setattr(sup, "_feasible", held_feasible)
    result = []
    builder = threading.Thread(target=lambda: result.append(sup.trajectory(long)))
    builder.start()
    assert building.wait(timeout=20.0)
    answered = 0
    while answered < 20 and builder.is_alive():
        before = len(rig.answered())
        rig.run(0.01)
        answered += len(rig.answered()) - before
    answered_enough.set()
    builder.join(timeout=60.0)       # the rig stands still meanwhile: the start planned holds
    assert not builder.is_alive()
    assert released and released[0], "samples went unanswered while the trajectory was built"
    assert answered >= 20 and result and result[0].status in (ACCEPTED, EXECUTING), \
        (answered, result and result[0].reason)
