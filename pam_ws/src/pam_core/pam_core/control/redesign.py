"""
The running tracker's feedback redone: for a new sample rate or command rate, at a new point.

``Redesign`` is the supervisor's part that designs a controller and installs its
feedback in the running tracker (a mixin; the rate measurement, the link, the goals and
the trajectories call it).
"""
from __future__ import annotations

from .design import commands_per_sample, feedforward_lead
from .motion import Plan

FEEDBACK_HANDOVER = 0.2              # s over which a move's or a hold's own feedback fades in
DESIGN_STEP = 1e-3                   # m a design point moves before the feedback is redone


class Redesign:
    """
    Designs of the feedback after the start (a mixin of ``TrackerSupervisor``).

    Uses the coordinator's ``designer``, ``settings``, ``tracker``, ``controller``,
    ``rate``, ``commands``, ``command_rate_allowed``, ``latency`` and ``lock``.
    """

    def _controller_at(self, point: float, settings=None):
        """Return the running controller if designed near ``point``, else a new design there."""
        settings = settings or self.settings
        if abs(point - self.controller.point) < DESIGN_STEP:
            return self.controller
        return self.designer.controller(settings, self.rate, point, self.commands)

    def _design_for(self, point: float, start: float | None = None) -> None:
        """Install a feedback designed at ``point`` (m), fading in (off the sample path)."""
        controller = self._controller_at(point)
        if controller is self.controller:
            return
        with self.lock:
            self.tracker.install(feedback=controller.feedback, fade=FEEDBACK_HANDOVER,
                                 fade_start=start)
            self.controller = controller

    def _redesign(self, rate: float) -> None:
        """Design the feedback (and the learning that depends on it) for ``rate`` Hz, once."""
        settings, tracker = self.settings, self.tracker
        commands = commands_per_sample(self.command_rate_allowed, rate)
        controller = self.designer.controller(settings, rate, self.controller.point, commands)
        target = tracker.plan.last
        if target.ilc is not None:
            target = self.designer.motion(settings, target.reference, target.start, controller,
                                          origin=target.origin)
        tracker.install(Plan(tracker.plan.motions[:-1] + (target,)), feedback=controller.feedback,
                        sample_period=1.0 / rate, commands_per_sample=commands,
                        feedforward_lead=feedforward_lead(self.latency, commands * rate))
        self.controller = controller
        self.rate = rate
        self.commands = commands
