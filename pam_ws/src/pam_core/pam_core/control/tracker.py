"""
The tracker without ROS: one call per sensor sample -> one pressure setpoint.

``Tracker.step(t, measured)`` composes, for the sample taken at ``t`` (s of
the tracker's time, from its first sample):

    setpoint = clamp(feedforward(t + lead) + learned(t) + feedback(error), 0, max_pressure)

where the desired state, the feedforward and the learned input come from the
tracker's plan (``pam_core.control.motion``: a hold, a periodic reference, a
trajectory, the blends between them). It then (``dither``) quantises the
setpoint to a tap with first-order noise shaping, and tells the feedback's
observer what was really commanded. The node only feeds it samples and
publishes what it returns (``pam_core.control.supervisor`` around it);
``build_tracker`` assembles it from ``TrackerSettings``, and the in-process
closed loop (``pam_core.control.closed_loop``) runs the very same object.

Safety: the setpoint is always finite and in [0, max_pressure] (non-finite
intermediate values give 0 Pa, the valve's minimum, and count as saturation).
``interrupt()`` (the watchdog) stops integration and forgets the sample
timing, so nothing is integrated across a gap in the samples.

Soft start: at the first sample, and at the first after an interrupt, the
plan is blended in from the contraction measured then over ``lead_in`` s
(``motion.blend_motions`` from rest), with a feedforward inverted along that
blend and the learned input faded in with it; learning resumes after the
blend. A plan that holds where it finds the arm (``reference: hold``) starts
as a hold of the measured contraction instead.

Changes on the running tracker (``install``, between two samples): a new plan
(built off the sample path, continuous with the old one by construction), and
a new feedback, whose output is crossfaded from the old one's over the blend
time while both run, with the old one's state carried over where it means the
same (the observer's estimate, the PID's integral).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .design import (Designer, commands_per_sample, feedforward_lead,  # noqa: F401 (the API)
                     pid_response, sensor_bias, sensor_step)
from .feedback import StateFeedback
from .motion import Motion, Plan
from .pid import Pid
from .quantise import TapSigmaDelta
from .references import Reference
from .saturation import Limits, safe_setpoint
from .tracker_settings import DEFAULT_LATENCY, FEEDBACK_MODES, TrackerSettings  # noqa: F401

GAP_PERIODS = 2.5   # a sample step this many nominal periods long means samples went unanswered


@dataclass(frozen=True)
class TrackerOutput:
    """What one sample produced (Pa, m)."""

    setpoint: float        # published, tap-exact when dithering
    command: float         # continuous command before the tap quantisation
    feedforward: float
    feedback: float
    learned: float         # ILC part
    reference: float
    error: float           # reference - measured
    saturated: bool


class RunningRms:
    """Exponentially weighted RMS of the error over a time constant (s)."""

    def __init__(self, time_constant: float):
        self.time_constant = time_constant
        self.mean_square = 0.0
        self.samples = 0

    def add(self, value: float, dt: float) -> None:
        self.samples += 1
        alpha = 1.0 if self.samples == 1 else min(1.0, dt / self.time_constant)
        self.mean_square += alpha * (value * value - self.mean_square)

    @property
    def value(self) -> float:
        return math.sqrt(self.mean_square)


class RegulatorModel:
    """
    Model the valve regulator as pam_model describes it: first-order lag with a slew limit.

    Run twice by the tracker, on the feedforward alone and on the published
    setpoints, so the state observer is told the command deviation that the
    *slew-limited* regulator turns into pressure: ``du = dP + tau d(dP)/dt``.
    Below the slew limit that is exactly setpoint - feedforward; beyond it the
    observer does not mistake the slewing for a disturbance to cancel.
    """

    def __init__(self, time_constant: float, slew_rate: float):
        self.time_constant = time_constant
        self.slew_rate = slew_rate
        self.pressure: float | None = None

    def rate(self, command: float) -> float:
        """Return dP/dt now for a command, Pa/s."""
        raw = (command - self.pressure) / self.time_constant
        return min(max(raw, -self.slew_rate), self.slew_rate)

    def advance(self, command: float, dt: float) -> None:
        if self.pressure is None:
            self.pressure = command
        elif dt > 0.0:
            self.pressure += self.rate(command) * min(dt, self.time_constant)

    def reset(self) -> None:
        self.pressure = None


def carry_over(old, new) -> None:
    """Give ``new`` feedback the state of ``old`` where it means the same (bumpless change)."""
    if isinstance(old, StateFeedback) and isinstance(new, StateFeedback):
        if old.observer.state.shape == new.observer.state.shape:
            new.carry_over(old)
    elif isinstance(old, Pid) and isinstance(new, Pid):
        new.integral, new._last_measured, new._rate = old.integral, old._last_measured, old._rate


class Tracker:
    """
    Feedforward + feedback + learning, per sample; see the module docstring.

    Parameters
    ----------
    plan : Plan
        What it aims at (``motion``).
    feedback : StateFeedback, Pid or None
    valve : pam_model.valve.ValveChain
        With ``max_pressure`` set to the tracker's limit.
    dither : bool
        Publish tap-exact setpoints with noise shaping (see ``quantise``).
    feedforward_lead : float
        The feedforward is read this far ahead of the sample time, s, so that it
        acts when it is due despite the latency and the hold until the next sample.
    measurement_offset : float
        Added to every measured contraction, m (minus the sensor's mean bias).
    regulator : pam_model RegulatorParams, optional
        Lag and slew of the valve, for the observer's effective input (``RegulatorModel``).
    lead_in : float
        Blend time of the soft (re)start, s; 0 starts on the plan directly.
    sample_period : float, optional
        Nominal time between samples, s: a step of more than ``GAP_PERIODS`` of them
        is counted as a gap (samples went unanswered; ``gaps``, in the diagnostics).
    designer : Designer, optional
        Builds the (re)start's blend and holds; without it ``lead_in`` must be 0 and
        the plan must not hold where it finds the arm.
    settings : TrackerSettings, optional
        For the designer: feedforward mode of blends and holds.
    input_delay : float
        s from a command's instant to its effect on the plant (the latency): the state
        feedback's observer applies each command that much later and its law acts on
        the estimate that far ahead (``StateFeedback.delay``).
    commands_per_sample : int
        Setpoints per sample period: the answer (``step``) and, between samples,
        ``commands_per_sample - 1`` of ``command`` (the node's command timer and the
        in-process closed loop send them; the tracker only records the number).

    """

    def __init__(self, plan: Plan, feedback, valve, dither: bool = True,
                 feedforward_lead: float = 0.0, measurement_offset: float = 0.0, regulator=None,
                 lead_in: float = 0.0, sample_period: float | None = None,
                 designer: Designer | None = None, settings: TrackerSettings | None = None,
                 commands_per_sample: int = 1, input_delay: float = 0.0):
        if designer is None and (lead_in > 0.0 or plan.at(0.0).kind == "hold_here"):
            raise ValueError("a tracker with a soft start or a hold needs a designer")
        self.plan = plan
        self.designer = designer
        self.settings = settings
        self.lead_in = lead_in
        self.sample_period = sample_period
        self.commands_per_sample = commands_per_sample
        self.gap = GAP_PERIODS * sample_period if sample_period is not None else math.inf
        self.gaps = 0
        self._regulators = None
        if regulator is not None:
            self._regulators = (RegulatorModel(regulator.time_constant, regulator.slew_rate),
                                RegulatorModel(regulator.time_constant, regulator.slew_rate))
        self._last_commands = None
        self.measurement_offset = measurement_offset
        self.feedforward_lead = feedforward_lead
        self._lead_ramp = None     # (old lead s, start t, duration s) while a new lead ramps in
        self.input_delay = input_delay
        self.feedback = feedback
        self._delay_feedback(feedback)
        self._fade = None          # (old feedback, start t, duration s) while a change blends in
        self.valve = valve
        self.max_pressure = valve.max_pressure
        self.limits = Limits(0.0, self.max_pressure)
        self.quantiser = TapSigmaDelta(valve) if dither else None
        self.saturation_count = 0
        self.samples = 0
        period = plan.last.reference.period
        self.rms = RunningRms(max(period or 1.0, 1.0))
        self._last_t: float | None = None
        self._last_command_t: float | None = None
        self.last_output: TrackerOutput | None = None

    # --- what the plan holds, for diagnostics and tests ----------------------
    @property
    def running(self) -> bool:
        """Return True once a sample was answered since the start or the last interrupt."""
        return self._last_t is not None

    @property
    def last_t(self) -> float | None:
        """Tracker time of the last answered sample, s (None before one, or after an interrupt)."""
        return self._last_t

    @property
    def target(self) -> Motion:
        """Return the motion the plan ends in (a blend's target)."""
        return self.plan.last

    @property
    def reference(self) -> Reference:
        return self.plan.last.reference

    @property
    def feedforward(self):
        return self.plan.last.feedforward

    @property
    def ilc(self):
        """Return the learned input of the plan's last motion (None if it does not learn)."""
        return self.plan.last.ilc

    @property
    def leading_in(self) -> bool:
        """Return True while a blend (a soft (re)start or a change) is being followed."""
        return self._last_t is not None and self.plan.at(self._last_t).kind == "blend"

    # --- changes --------------------------------------------------------------
    def interrupt(self) -> None:
        """Stop integrating (samples stopped); the next sample starts the loop afresh."""
        self._last_t = None
        self._last_command_t = None
        if self.feedback is not None:
            self.feedback.reset()
        self._fade = None
        self._lead_ramp = None
        for motion in self.plan.motions:
            if motion.ilc is not None:
                motion.ilc.interrupt()
        if self.quantiser is not None:
            self.quantiser.reset()
        if self._regulators is not None:
            for model in self._regulators:
                model.reset()
        self._last_commands = None

    def install(self, plan: Plan | None = None, feedback=False, fade: float = 0.0,
                fade_start: float | None = None, **configuration) -> None:
        """
        Put a change into effect now (call between two samples).

        Parameters
        ----------
        plan : Plan, optional
            The new plan (continuous with the running one where it takes over).
        feedback : StateFeedback, Pid or None, optional
            A new feedback (``False``: keep the running one). Its output is crossfaded
            from the old one's over ``fade`` s from ``fade_start`` (default: the last
            sample's time), the old one's state carried over where it means the same.
        fade, fade_start : float
            s.
        **configuration
            ``feedforward_lead``, ``measurement_offset``, ``sample_period``, ``dither``,
            ``lead_in``, ``settings``, ``commands_per_sample``, ``input_delay``: replace
            those (a new lead ramps in over ``fade`` while the tracker runs, so the
            feedforward does not step).

        """
        if plan is not None:
            self.plan = plan
        if feedback is not False and feedback is not self.feedback:
            old = self.feedback
            self._delay_feedback(feedback)
            carry_over(old, feedback)
            start = fade_start if fade_start is not None else (self._last_t or 0.0)
            self._fade = (old, start, fade) if fade > 0.0 and self.running else None
            self.feedback = feedback
        for name, value in configuration.items():
            if name == "dither":
                if value != (self.quantiser is not None):
                    self.quantiser = TapSigmaDelta(self.valve) if value else None
            elif name == "sample_period":
                self.sample_period = value
                self.gap = GAP_PERIODS * value
            elif name == "feedforward_lead":
                if self.running and fade > 0.0 and value != self.feedforward_lead:
                    start = fade_start if fade_start is not None else self._last_t
                    self._lead_ramp = (self._current_lead(start), start, fade)
                self.feedforward_lead = value
            elif name == "input_delay":
                self.input_delay = value
                self._delay_feedback(self.feedback)
            elif name in ("measurement_offset", "lead_in", "settings", "commands_per_sample"):
                setattr(self, name, value)
            else:
                raise TypeError(f"install() got an unknown setting {name!r}")

    def _delay_feedback(self, feedback) -> None:
        if isinstance(feedback, StateFeedback):
            feedback.delay = self.input_delay

    def _restart(self, t: float, measured: float) -> None:
        """Start (or restart after an interrupt) on the plan, from the contraction measured."""
        motion = self.plan.at(t)
        if motion.kind == "hold_here":
            self.plan = Plan((self.designer.hold(self.settings, measured, t,
                                                 after_restart=True),))
            return
        if self.lead_in <= 0.0:
            return
        # into what the plan follows once this lead-in ends: a restart inside a blend (samples
        # stopped during the start's own lead-in) must not make that blend's end its target
        target = self.plan.at(t + self.lead_in)
        # ... nor a blend still running then (a restart within half a second of the last
        # one: that blend's table ends in a hold, and the reference would stop there)
        while target.kind == "blend" and target.blend is not None:
            target = target.blend.target
        blend, handover = self.designer.blend(self.designer.rest(measured, t), target, t,
                                              self.lead_in, self.settings.feedforward)
        later = tuple(m for m in self.plan.motions if m.start > handover.start)
        self.plan = Plan((blend, handover) + later)

    def _current_lead(self, t: float) -> float:
        """Return the feedforward lead at tracker time t, s (ramping after a change)."""
        ramp = self._lead_ramp
        if ramp is None:
            return self.feedforward_lead
        old, start, duration = ramp
        u = (t - start) / duration
        if u >= 1.0:
            self._lead_ramp = None
            return self.feedforward_lead
        w = 0.0 if u <= 0.0 else u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
        return old + w * (self.feedforward_lead - old)

    # --- the per-sample path ----------------------------------------------------
    def _effective_deviation(self, setpoint: float, ff: float, dt: float) -> float:
        """Return the command deviation the slew-limited regulator makes of (setpoint, ff), Pa."""
        if self._regulators is None:
            return setpoint - ff
        nominal, actual = self._regulators
        if self._last_commands is not None:
            nominal.advance(self._last_commands[0], dt)
            actual.advance(self._last_commands[1], dt)
        else:
            nominal.advance(ff, 0.0)
            actual.advance(setpoint, 0.0)
        self._last_commands = (ff, setpoint)
        tau = nominal.time_constant
        return (actual.pressure - nominal.pressure) + tau * (actual.rate(setpoint)
                                                             - nominal.rate(ff))

    @staticmethod
    def _feedback_term(feedback, sample, dt_command: float, limits) -> tuple[float, bool]:
        """Return (feedback Pa, saturated) of one law: at a sample, or between samples (None)."""
        if isinstance(feedback, StateFeedback):
            if sample is None:
                return feedback.between(dt_command, limits)
            return feedback.update(sample[0], dt_command, limits)
        if isinstance(feedback, Pid):
            if sample is None:
                return feedback.output, False      # a PID has no prediction: it holds
            error, xdot, measured, dt = sample
            return feedback.update(error, xdot, measured, dt, limits)
        return 0.0, False

    def step(self, t: float, measured: float) -> TrackerOutput:
        """Answer the sample taken at t (s of tracker time), measured contraction m."""
        if not (math.isfinite(t) and math.isfinite(measured)):
            raise ValueError(f"sample is not finite: t={t!r}, measured={measured!r}")
        measured = measured + self.measurement_offset
        if self._last_t is None:
            self._restart(t, measured)
        motion = self.plan.at(t)
        x, xdot, _ = motion.state(t)
        error = x - measured
        dt = 0.0 if self._last_t is None else max(t - self._last_t, 0.0)
        self._last_t = t
        self.gaps += dt > self.gap
        out = self._compose(t, motion, x, error, (error, xdot, measured, dt))
        motion.record(t, error)
        self.samples += 1
        self.saturation_count += int(out.saturated)
        self.rms.add(error, dt)
        self.last_output = out
        return out

    def command(self, t: float) -> TrackerOutput | None:
        """
        Command between samples, for tracker time t (s, after the last command's).

        The plan's feedforward at ``t`` plus the lead, the learned input at t and the
        feedback on the observer's prediction at t (a PID holds its last output).
        ``error`` is the latest sample's. None before a sample was answered (after a
        start or an interrupt) or for a t not after the last command's.
        """
        if self._last_t is None or not (math.isfinite(t) and t > self._last_command_t):
            return None
        motion = self.plan.at(t)
        x, _, _ = motion.state(t)
        return self._compose(t, motion, x, self.last_output.error, None)

    def _compose(self, t: float, motion: Motion, x: float, error: float, sample) -> TrackerOutput:
        """Return one command for tracker time t: feedforward + learned + feedback, quantised."""
        plan = self.plan
        t_ff = t + (self.feedforward_lead if self._lead_ramp is None else self._current_lead(t))
        ff = plan.at(t_ff).feedforward_at(t_ff)
        learned = motion.learned(t)
        dt = 0.0 if self._last_command_t is None else max(t - self._last_command_t, 0.0)
        self._last_command_t = t
        limits = self.limits.shifted(ff + learned)
        fb, fb_saturated = self._feedback_term(self.feedback, sample, dt, limits)
        fade = self._fade
        if fade is not None:
            old, start, duration = fade
            u = (t - start) / duration
            if u >= 1.0:
                self._fade = fade = None
            else:
                fb_old, _ = self._feedback_term(old, sample, dt, limits)
                w = 0.0 if u <= 0.0 else u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
                fb = fb_old + w * (fb - fb_old)
        command, saturated = safe_setpoint(ff + learned + fb, self.max_pressure)
        saturated = saturated or fb_saturated
        setpoint = self.quantiser.quantise(command) if self.quantiser is not None else command
        if isinstance(self.feedback, StateFeedback) or (
                fade is not None and isinstance(fade[0], StateFeedback)):
            deviation = self._effective_deviation(setpoint, ff, dt)
            for law in (self.feedback, fade[0] if fade is not None else None):
                if isinstance(law, StateFeedback):
                    law.applied(deviation)
        return TrackerOutput(setpoint, command, ff, fb, learned, x, error, saturated)


# --- assembly ------------------------------------------------------------------

def build_tracker(settings: TrackerSettings, params, reference: Reference | None = None,
                  sensor_rate: float | None = None, latency: float | None = None,
                  command_rate: float | None = None) -> Tracker:
    """
    Assemble a Tracker from settings and a pam_model parameter set (the controller's model).

    Parameters
    ----------
    settings : TrackerSettings
        What to build.
    params : RigParams
        The controller's model.
    reference : Reference, optional
        Overrides the one the settings describe (already checked or clipped).
    sensor_rate : float, optional
        Sample rate to design for, Hz (default ``settings.sensor_rate``).
    latency : float, optional
        Sample to setpoint effect, s (default: the settings' when explicit, else 1 ms).
    command_rate : float, optional
        Setpoints per second the line allows, Hz (default: the settings' when explicit,
        else one per sample); see ``commands_per_sample``.

    Raises
    ------
    pam_core.settings.SettingError
        (a ValueError) with the reason, for an infeasible combination.

    """
    designer = Designer(settings, params)
    if reference is None:
        reference, _report = designer.reference(settings)
    rate = settings.sensor_rate if sensor_rate is None else sensor_rate
    if latency is None:
        latency = settings.explicit_latency if settings.explicit_latency is not None \
            else DEFAULT_LATENCY
    if command_rate is None:
        command_rate = settings.explicit_command_rate
    commands = commands_per_sample(command_rate, rate)
    controller = designer.controller(settings, rate, designer.design_point(settings, reference),
                                     commands)
    if reference is None:
        first = Motion(0.0, designer.rest(settings.offset, 0.0).last.reference,
                       designer.rest(settings.offset, 0.0).last.feedforward, kind="hold_here")
    else:
        first = designer.motion(settings, reference, 0.0, controller)
    return Tracker(Plan((first,)), controller.feedback, designer.valve, dither=settings.dither,
                   feedforward_lead=feedforward_lead(latency, commands * rate),
                   measurement_offset=designer.measurement_offset(settings, reference),
                   regulator=params.regulator, lead_in=settings.lead_in,
                   sample_period=1.0 / rate, designer=designer, settings=settings,
                   commands_per_sample=commands, input_delay=latency)
