"""
Live settings put into effect: checked and built off the sample path, installed between samples.

``LiveChanges`` is the supervisor's part behind ``LiveSettings``'s apply callback
(``change_settings``): it builds what a change needs outside the lock (a reference, a
feedback design, the blend from the desired state it reaches when the blend begins) and
installs it between two samples, or refuses it with the reason in the user's terms.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

from pam_core.settings import SettingError, spec_of

from .goals import CANCELED
from .diagnostics import plan_text
from .motion import Motion, Plan
from .tracker_settings import TrackerSettings

REFERENCE_FIELDS = ("reference", "period", "amplitude", "offset", "csv_file", "feasibility")
FEEDBACK_FIELDS = ("feedback", "feedback_method", "poles", "measurement_std",
                   "disturbance_rate", "pid_kp", "pid_ki", "pid_kd")
LEARNING_FIELDS = ("ilc", "ilc_gain", "ilc_harmonics")
FIRST_BUILD_ESTIMATE = 0.25          # s a blend's build is assumed to take before one is timed


def _given(settings: TrackerSettings, names) -> str:
    """Return the values a live set gave, as the user wrote them: ``amplitude 0.05 m``."""
    parts = []
    for name in sorted(names):
        value = getattr(settings, name)
        unit = spec_of(TrackerSettings, name).unit
        parts.append(f"{name} {value:g}{' ' + unit if unit else ''}"
                     if isinstance(value, float) else f"{name} {value!r}")
    return ", ".join(parts)


@dataclass
class _Change:
    """What a live change installs, built outside the lock."""

    moving: list            # goals of the trajectories not done when it was built
    controller: object      # the Controller it runs with
    retarget: bool          # whether what the tracker aims at changes
    start: float | None     # s (tracker time) its blend begins; None if not running
    plan: Plan              # the plan it installs (when retarget)
    measurement_offset: float


class LiveChanges:
    """
    Live settings changes (a mixin of ``TrackerSupervisor``).

    Uses the coordinator's ``designer``, ``settings``, ``tracker``, ``controller``,
    ``rate``, ``lock``, ``clock``, ``last_sample_wall``, ``_build_estimate``,
    ``changes_applied``, ``last_change``, ``log`` and ``_finish``.
    """

    def change_settings(self, old: TrackerSettings, new: TrackerSettings) -> None:
        """
        Put a checked live change into effect (``LiveSettings``'s apply callback).

        Builds what the change needs outside the lock, then installs it between two
        samples; a change of what the tracker aims at blends in over ``blend_time``
        from the desired state it reaches when the blend begins.

        Raises
        ------
        SettingError
            With the reason, for a change the model cannot follow (nothing changes).

        """
        changed = {name for name in vars(new) if getattr(old, name) != getattr(new, name)}
        if not changed:
            return
        for _attempt in range(3):
            if self._try_change(new, changed):
                return
        raise SettingError("the tracker's plan kept changing under the change; try again")

    def _try_change(self, new: TrackerSettings, changed: set) -> bool:
        with self.lock:
            plan, running, last_t = self.tracker.plan, self.tracker.running, self.tracker.last_t
            wall = self.last_sample_wall
        change = self._build_change(new, changed, plan, running, last_t, wall)
        with self.lock:
            if self.tracker.plan is not plan:
                return False
            start = change.start
            late = running and self.tracker.last_t is not None and self.tracker.last_t > start
            feedback = (change.controller.feedback if change.controller is not self.controller
                        else False)
            self.tracker.install(change.plan if change.retarget else None, feedback=feedback,
                                 fade=new.blend_time, fade_start=start,
                                 measurement_offset=change.measurement_offset, dither=new.dither,
                                 lead_in=new.lead_in, settings=new)
            self.controller = change.controller
            self.settings = new
            if change.retarget:
                for goal in change.moving:
                    self._finish(goal, CANCELED, f"replaced by reference {new.reference}")
            what = plan_text(change.plan.last)
            self.changes_applied += 1
            self.last_change = what
        if change.retarget and running:
            self.log("info", f"blending into {what} over {new.blend_time:g} s"
                     + (" (began a sample late)" if late else ""))
        elif change.retarget:
            self.log("info", f"now {what}")
        return True

    def _build_change(self, new: TrackerSettings, changed: set, plan: Plan, running: bool,
                      last_t: float | None, wall: float | None) -> _Change:
        """Build what a change installs, from the plan read at its start (outside the lock)."""
        designer = self.designer
        ref_changed = bool(changed & set(REFERENCE_FIELDS))
        fb_changed = bool(changed & set(FEEDBACK_FIELDS))
        learning_changed = bool(changed & set(LEARNING_FIELDS))
        ff_changed = "feedforward" in changed
        moving = [m.goal for m in plan.motions if m.kind == "trajectory" and not m.goal.done]
        if moving and ff_changed and not ref_changed:
            raise SettingError("feedforward cannot change while a trajectory runs (its table is "
                               "the mode's); set it when it has ended")
        if moving and not ref_changed:       # gains and learning: the trajectory goes on
            learning_changed = ff_changed = False
        reference = plan.last.reference if plan.last.kind in ("reference",) else None
        if ref_changed:
            try:
                reference, _report = designer.reference(new, live=True)
            except SettingError as exc:  # name what the user set, not only what it led to
                raise SettingError(f"{_given(new, changed & set(REFERENCE_FIELDS))} refused: "
                                   f"{str(exc).removeprefix('reference refused: ')}") from None
        hold_at = None
        if reference is None and running and ref_changed:   # to hold: where the plan is then
            hold_at = plan.state(last_t)[0]
        elif reference is None and not ref_changed:          # a hold or a move: its own point
            hold_at = self.controller.point
        point = designer.design_point(new, reference, hold_at)
        controller = self.controller
        if fb_changed or abs(point - controller.point) > 2e-3:
            controller = designer.controller(new, self.rate, point)
        retarget = (ref_changed or ff_changed or learning_changed
                    or (controller is not self.controller and not moving))
        start = None
        if running:
            elapsed = max(0.0, self.clock() - wall) if wall is not None else 0.0
            start = last_t + elapsed + self._build_estimate
        new_plan = plan
        if retarget:
            target = self._target(new, reference, plan, controller, start, ref_changed)
            if not running:
                new_plan = Plan((target,))
            else:
                built = time.perf_counter()
                policy = "crossfade" if ff_changed else "invert"
                blend, handover = designer.blend(plan, target, start, new.blend_time,
                                                 new.feedforward, policy)
                self._build_estimate = max(0.05, 1.5 * (time.perf_counter() - built))
                new_plan = plan.then(start, blend, handover)
        offset = self.tracker.measurement_offset
        if ref_changed or "unbias_sensor" in changed:
            offset = designer.measurement_offset(new, reference)
        return _Change(moving, controller, retarget, start, new_plan, offset)

    def _target(self, new, reference, plan: Plan, controller, start, ref_changed) -> Motion:
        """Return the motion a live change leads into."""
        designer = self.designer
        current = plan.last
        if reference is None:      # hold: where the plan is when the change begins
            if start is None:
                return Motion(0.0, current.reference, current.feedforward, kind="hold_here")
            return designer.hold(new, plan.state(start)[0], start)
        same_period = (current.kind == "reference" and current.reference.period is not None
                       and reference.period is not None
                       and math.isclose(current.reference.period, reference.period))
        origin = current.origin if same_period else start
        previous = current.ilc if (same_period and not ref_changed) else None
        return designer.motion(new, reference, 0.0 if start is None else start, controller,
                               origin=0.0 if origin is None else origin, previous_ilc=previous)
