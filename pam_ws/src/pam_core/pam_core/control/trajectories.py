"""
Trajectories taken by the tracker: validated, built and installed off the sample path.

``TrajectoryIntake`` is the supervisor's part that validates a trajectory, interpolates
it from the desired state where it takes over, checks it for what the muscle can do (or
slows it down), learns from it when it is repeated, and installs it for the earliest
start its build allows; its goal (``goals.Goal``) is then followed by ``GoalStatuses``.
"""
from __future__ import annotations

import math
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import replace

import numpy as np

from pam_core.settings import SettingError

from .design import ilc_config
from .feedforward import no_feedforward
from .goals import ACCEPTED, CANCELED, Goal
from .ilc import HarmonicIlc
from .motion import Motion
from .redesign import FEEDBACK_HANDOVER
from .tracker_settings import ILC_BINS
from .trajectory import (SLOW_DOWN_FACTORS, TrajectoryRejected, TrajectoryRequest, check_motion,
                         interpolate, validate)

LEARNED_KEPT = 8                     # repeated trajectories whose learned input is kept
LATE_START = 0.02                    # s a trajectory may start after its planned start
SETTLE_WINDOW = 0.25                 # s of a trajectory's learning window after its end, at least


class TrajectoryIntake:
    """
    Trajectories received (a mixin of ``TrackerSupervisor``).

    Uses the coordinator's ``designer``, ``params``, ``settings``, ``tracker``,
    ``controller``, ``rate``, ``state``, ``lock``, ``clock``, ``wall_ns``,
    ``last_sample_wall``, ``start_stamp_ns``, ``goals``, ``trajectories``, ``log``,
    ``_controller_at``, ``_finish``, ``_abort_goal`` and ``_report_goals``.
    """

    def _init_trajectories(self) -> None:
        self._trajectory_lock = threading.Lock()     # one trajectory built at a time, in order
        self._trajectory_estimate = (0.1, 0.05)     # s, and s per s of duration, to build one
        self._warm_up()
        self._learned: OrderedDict = OrderedDict()   # trajectory key -> HarmonicIlc
        self.trajectories = 0

    def trajectory(self, request: TrajectoryRequest) -> Goal:
        """
        Take a trajectory: validate, build and install it, or abort it with the reason.

        Runs off the sample path (the node's worker). Returns its goal, ACCEPTED (the
        per-sample path makes it EXECUTING, then SUCCEEDED, CANCELED or ABORTED) or ABORTED.
        A build that overran the start it planned is redone for a later start (with the
        slow-down factor found), so what the tracker follows never jumps.
        """
        goal = Goal(uuid.uuid4().bytes, request.goal_stamp_ns)
        self.trajectories += 1
        with self._trajectory_lock:
            try:
                factor = 1.0
                for _attempt in range(4):
                    installed, factor = self._try_trajectory(goal, request, factor)
                    if installed:
                        return goal
                raise TrajectoryRejected("the tracker's plan kept changing while it was built; "
                                         "send it again")
            except (TrajectoryRejected, SettingError) as exc:
                self._abort_goal(goal, str(exc))
        return goal

    def refuse_trajectory(self, stamp_ns: int, reason: str) -> Goal:
        """Abort a trajectory refused before it was decoded (``trajectory.check_size``)."""
        goal = Goal(uuid.uuid4().bytes, stamp_ns)
        self.trajectories += 1
        self._abort_goal(goal, reason)
        return goal

    def _warm_up(self) -> None:
        """Build a trajectory once at start, so the first one received is not slowed by imports."""
        request = TrajectoryRequest(("muscle",), ((0.2, (self.settings.offset,), (), ()),))
        trajectory = validate(request, self.designer.reach, self.params.geometry, 0)
        motion = interpolate(trajectory, (self.settings.offset, 0.0, 0.0), self.params.geometry)
        check_motion(self.params, motion, self.designer.reach, self.designer.max_pressure)

    def _build_time(self, duration: float) -> float:
        """Return how long a build of a trajectory lasting ``duration`` s is expected to take."""
        fixed, per_second = self._trajectory_estimate
        return fixed + per_second * duration

    def _trajectory_start(self, goal: Goal, request: TrajectoryRequest, hint: float):
        """
        Return where a trajectory's build begins.

        Returns (plan, start_ns, settings, trajectory, remaining, start, began):
        ``trajectory`` validated; ``start`` (s, tracker time) the earliest the build
        allows, or later when the trajectory's stamp says so (JTC timing);
        ``remaining`` the trajectory from there on, stretched by ``hint`` (a redone
        build's slow-down), its times from ``start``; ``began`` the build's
        ``perf_counter`` once validated.
        """
        with self.lock:
            if self.state != "running" or not self.tracker.running:
                raise TrajectoryRejected("the tracker is not tracking (no samples yet, or the "
                                         "watchdog's safe hold): nothing to start from")
            plan, last_t, wall = self.tracker.plan, self.tracker.last_t, self.last_sample_wall
            start_ns, settings = self.start_stamp_ns, self.settings
        trajectory = validate(request, self.designer.reach, self.params.geometry, self.wall_ns())
        goal.joint, goal.points = trajectory.joint, len(trajectory.points)
        if settings.feedforward == "thesis":
            raise TrajectoryRejected("feedforward thesis inverts harmonics: it cannot follow "
                                     "a trajectory")
        began = time.perf_counter()
        earliest = (last_t + max(0.0, self.clock() - wall)
                    + self._build_time(trajectory.duration * hint))
        start, shift = earliest, 0.0
        if trajectory.stamp_ns:                 # JTC timing: the points are due at stamp + time
            begin = (trajectory.stamp_ns - start_ns) * 1e-9
            start = max(begin, earliest)
            shift = start - begin
        # a redone build keeps the slow-down found, stretched from the trajectory's own start
        remaining = (trajectory.stretched(hint) if hint != 1.0 else trajectory).after(shift)
        if not remaining.points:
            raise TrajectoryRejected("starts entirely in the past: its last point is due before "
                                     "the tracker can start it")
        remaining = replace(remaining, points=tuple(
            replace(p, time=p.time - shift) for p in remaining.points))
        return plan, start_ns, settings, trajectory, remaining, start, began

    def _try_trajectory(self, goal: Goal, request: TrajectoryRequest,
                        hint: float) -> tuple[bool, float]:
        """Build for the earliest start the build allows; install it; (installed, factor)."""
        designer = self.designer
        plan, start_ns, settings, trajectory, remaining, start, began = self._trajectory_start(
            goal, request, hint)
        state = plan.state(start)
        motion_ref, check, more, single = self._feasible(remaining, state, settings)
        factor = hint * more
        path = np.asarray(motion_ref.x)
        mover = self._controller_at(designer.move_point(float(path.min())), settings)
        holder = self.designer.controller(settings, self.rate,
                                          designer.clamped(float(path[-1])))
        controller = mover
        table = check.table if settings.feedforward == "nonlinear" else no_feedforward(motion_ref)
        duration = remaining.duration * more
        window = duration + max(settings.goal_time, SETTLE_WINDOW)
        ilc = self._learning(settings, (trajectory.key(), round(state[0], 4), round(state[1], 3),
                                        factor), window, controller) if settings.ilc else None
        motion = Motion(start, motion_ref, table, kind="trajectory", goal=goal,
                        end=start + duration, ilc=ilc, window=window if ilc else None)
        goal.holder = holder
        fixed, per_second = self._trajectory_estimate
        fixed = min(1.0, max(0.05, 0.7 * fixed + 0.3 * 1.5 * (single - per_second * duration)))
        self._trajectory_estimate = (fixed, per_second)
        with self.lock:
            if self.tracker.plan is not plan:
                return False, factor
            if self.tracker.last_t is not None and self.tracker.last_t > start + LATE_START:
                overran = time.perf_counter() - began
                self._trajectory_estimate = (min(2.0, max(fixed, 1.5 * overran)), per_second)
                return False, factor
            for dropped in plan.dropped_from(start):
                if dropped.kind == "trajectory" and not dropped.goal.done:
                    self._finish(dropped.goal, CANCELED, f"replaced by trajectory {goal.name} "
                                 "before it started")
            self.tracker.install(plan.then(start, motion),
                                 feedback=(mover.feedback if mover is not self.controller
                                           else False),
                                 fade=FEEDBACK_HANDOVER, fade_start=start)
            self.controller = mover
            goal.status, goal.slow_down = ACCEPTED, factor
            goal.start_ns = start_ns + round(start * 1e9)
            self.goals.append(goal)
            self._report_goals()
        slowed = f", slowed down {factor:.3g}x to be feasible" if factor > 1.0 else ""
        self.log("info", f"trajectory {goal.name} accepted: {goal.points} point(s) of "
                 f"{trajectory.joint}, {duration:.3g} s from t = {start:.3f} s{slowed}")
        return True, factor

    def _feasible(self, trajectory, state, settings):
        """Return (motion, check, slow-down factor, s the last build took) the muscle can make."""
        geometry, reach = self.params.geometry, self.designer.reach
        limit = self.designer.max_pressure

        def build(factor):
            began = time.perf_counter()
            motion = interpolate(trajectory.stretched(factor) if factor != 1.0 else trajectory,
                                 state, geometry)
            check = check_motion(self.params, motion, reach, limit)
            return motion, check, time.perf_counter() - began

        motion, check, took = build(1.0)
        if check.ok:
            return motion, check, 1.0, took
        first = check
        if settings.infeasible == "slow_down" and check.table is not None:
            for factor in SLOW_DOWN_FACTORS:
                motion, check, took = build(factor)
                if check.ok:
                    self.log("warning", f"trajectory slowed down {factor:.3g}x: "
                             f"{first.problems[0]}")
                    return motion, check, factor, took
        raise TrajectoryRejected("the muscle cannot make it: " + "; ".join(first.problems)
                                 + ("" if settings.infeasible == "slow_down"
                                    else " (infeasible: slow_down would stretch it)"))

    def _learning(self, settings, key, window: float, controller) -> HarmonicIlc:
        """Return the learned input of a repeated trajectory (a new one the first time)."""
        found = self._learned.get(key)
        if found is not None and math.isclose(found.period, window):
            self._learned.move_to_end(key)
            return found
        harmonics = max(1, min(ILC_BINS // 2 - 1,
                               round(settings.ilc_harmonics * window / settings.period)))
        ilc = HarmonicIlc(window, controller.response,
                          ilc_config(settings, harmonics=harmonics, warmup_periods=0))
        self._learned[key] = ilc
        while len(self._learned) > LEARNED_KEPT:
            self._learned.popitem(last=False)
        return ilc
