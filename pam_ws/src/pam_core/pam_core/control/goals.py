"""
Trajectories' goal statuses: kept, followed sample by sample, ended and reported.

``Goal`` is one trajectory's status as ``tracker/trajectory_status`` reports it;
``GoalStatuses`` is the supervisor's part that makes an accepted goal EXECUTING when its
motion takes over, ends it (SUCCEEDED, CANCELED, ABORTED, with the reason), keeps the
last ``GOALS_KEPT`` and reports them (``on_goals``) at every change.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .motion import Motion, Plan
from .redesign import FEEDBACK_HANDOVER
from .tracker import TrackerOutput

# action_msgs/GoalStatus
ACCEPTED, EXECUTING, SUCCEEDED, CANCELED, ABORTED = 1, 2, 4, 5, 6
STATUS_NAMES = {ACCEPTED: "ACCEPTED", EXECUTING: "EXECUTING", SUCCEEDED: "SUCCEEDED",
                CANCELED: "CANCELED", ABORTED: "ABORTED"}
GOALS_KEPT = 10                      # trajectory statuses reported
ABORT_BLEND = 0.3                    # s over which an aborted trajectory blends into a hold


@dataclass(eq=False)
class Goal:
    """
    One trajectory's status, as ``tracker/trajectory_status`` reports it.

    Attributes
    ----------
    uuid : bytes
        16 bytes, fresh for each trajectory received.
    stamp_ns : int
        ``header.stamp`` of the trajectory when non-zero, else when it was received.
    status : int
        ``action_msgs/GoalStatus`` value (``STATUS_NAMES``).
    reason : str
        Why it was aborted or canceled ('' otherwise).
    final_error : float
        Error at the sample that ended it, m (nan before).
    slow_down : float
        Factor its time was stretched by (``infeasible: slow_down``), 1 otherwise.
    start_ns : int
        When its motion began (stamp time, ns; -1 before it was accepted).

    """

    uuid: bytes
    stamp_ns: int
    status: int = 0
    joint: str = ""
    reason: str = ""
    final_error: float = math.nan
    slow_down: float = 1.0
    points: int = 0
    start_ns: int = -1
    holder: object = None   # the Controller of the hold at its end (installed then)

    @property
    def name(self) -> str:
        """Return a short id for the log: the first 8 hex digits of the UUID."""
        return self.uuid.hex()[:8]

    @property
    def done(self) -> bool:
        return self.status in (SUCCEEDED, CANCELED, ABORTED)


class GoalStatuses:
    """
    The goals of the trajectories received (a mixin of ``TrackerSupervisor``).

    Uses the coordinator's ``goals``, ``on_goals``, ``_executing``, ``trajectories``,
    ``tracker``, ``settings``, ``designer``, ``controller``, ``lock``, ``clock``,
    ``last_sample_wall``, ``_build_estimate``, ``submit``, ``log`` and
    ``_controller_at``.
    """

    def _finish(self, goal: Goal, status: int, reason: str = "", error: float = math.nan,
                level: str = "") -> None:
        """End a goal (call under the lock): its status, reason, the log, the report."""
        goal.status, goal.reason = status, reason
        if math.isfinite(error):
            goal.final_error = error
        if self._executing is goal:
            self._executing = None
        words = f"trajectory {goal.name} {STATUS_NAMES[status]}"
        if math.isfinite(goal.final_error):
            words += f", final error {goal.final_error * 1e3:.3f} mm"
        if reason:
            words += f": {reason}"
        self.log(level or ("info" if status == SUCCEEDED else "warning"), words)
        self._report_goals()

    def _report_goals(self) -> None:
        self.on_goals(list(self.goals))

    def _abort_goal(self, goal: Goal, reason: str) -> None:
        """Keep a goal refused before it could start, ABORTED with ``reason``."""
        with self.lock:
            self.goals.append(goal)
            self._finish(goal, ABORTED, reason, level="warning")

    def _follow_goals(self, t: float, measured: float, out: TrackerOutput) -> None:
        """Per sample: EXECUTING when a trajectory takes over, then how it ends."""
        motion = self.tracker.plan.at(t)
        goal = motion.goal
        if goal is not self._executing:
            previous = self._executing
            if previous is not None and previous.status == EXECUTING:
                self._finish(previous, CANCELED, "replaced by a newer trajectory")
            self._executing = None
            if goal is not None and goal.status == ACCEPTED:
                goal.status = EXECUTING
                self._executing = goal
                self._report_goals()
        goal = self._executing
        if goal is None:
            return
        settings, error = self.settings, out.error
        if t < motion.end:
            if 0.0 < settings.path_tolerance < abs(error):
                self._finish(goal, ABORTED, f"path tolerance {settings.path_tolerance * 1e3:g} mm "
                             f"exceeded ({error * 1e3:.3f} mm, {t - motion.start:.3f} s in): "
                             "holding the position", error)
                self.submit(lambda: self._hold_at(measured + self.tracker.measurement_offset))
            return
        if goal.holder is not None:           # the hold at its end gets its own design
            self.tracker.install(feedback=goal.holder.feedback, fade=FEEDBACK_HANDOVER,
                                 fade_start=t)
            self.controller, goal.holder = goal.holder, None
        if abs(error) <= settings.goal_tolerance:
            self._finish(goal, SUCCEEDED, "", error)
        elif t > motion.end + settings.goal_time:
            self._finish(goal, ABORTED, f"not within goal_tolerance "
                         f"{settings.goal_tolerance * 1e3:g} mm {settings.goal_time:g} s after "
                         "its end", error)

    def _hold_at(self, position: float) -> None:
        """Blend from the running plan into a hold of ``position`` (after an abort)."""
        for _attempt in range(3):
            with self.lock:
                if not self.tracker.running:
                    return
                plan, last_t, wall = self.tracker.plan, self.tracker.last_t, self.last_sample_wall
                settings = self.settings
            start = last_t + max(0.0, self.clock() - wall) + self._build_estimate
            target = self.designer.hold(settings, position, start)
            blend, handover = self.designer.blend(plan, target, start, ABORT_BLEND,
                                                  settings.feedforward)
            holder = self._controller_at(self.designer.clamped(position), settings)
            with self.lock:
                if self.tracker.plan is plan:
                    self.tracker.install(plan.then(start, blend, handover),
                                         feedback=holder.feedback
                                         if holder is not self.controller else False,
                                         fade=ABORT_BLEND, fade_start=start)
                    self.controller = holder
                    return

    def _abort_trajectories(self, reason: str) -> None:
        """Abort every trajectory not done (call under the lock); hold where the arm is found."""
        moving = [m for m in self.tracker.plan.motions
                  if m.kind == "trajectory" and not m.goal.done]
        for motion in moving:
            self._finish(motion.goal, ABORTED, reason)
        if moving:
            last = self.tracker.plan.last
            self.tracker.install(Plan((Motion(0.0, last.reference, last.feedforward,
                                              kind="hold_here"),)))

    def _trajectory_values(self) -> dict:
        if not self.goals:
            return {"trajectories": 0, "last_trajectory": "none"}
        goal = self.goals[-1]
        return {"trajectories": self.trajectories,
                "last_trajectory": f"{goal.name} {STATUS_NAMES.get(goal.status, '?')}",
                "last_trajectory_stamp_ns": goal.stamp_ns,
                "last_trajectory_start_ns": goal.start_ns,
                "last_trajectory_reason": goal.reason or "none",
                "last_trajectory_final_error": goal.final_error,
                "last_trajectory_slow_down": goal.slow_down}
