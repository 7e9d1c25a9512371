"""The tracker without ROS: one call per sensor sample -> one pressure setpoint.

``Tracker.step(t, measured)`` composes, for the sample taken at ``t`` (s since
the reference started):

    setpoint = clamp(feedforward(t) + ilc(t) + feedback(error), 0, max_pressure)

then (``dither``) quantises it to a tap with first-order noise shaping, and
tells the feedback's observer what was really commanded. The node
(``tracker_node``) only feeds it samples and publishes what it returns;
``build_tracker`` assembles it from the node's settings, and the in-process
closed loop (``pam_core.control.closed_loop``) runs the very same object.

Safety: the setpoint is always finite and in [0, max_pressure] (non-finite
intermediate values give 0 Pa, the valve's minimum, and count as saturation).
``interrupt()`` (the node's watchdog) stops integration and forgets the sample
timing, so nothing is integrated across a gap in the samples.

Soft start: at the first sample, and at the first after an interrupt, the
reference is blended in from the contraction measured then over ``lead_in`` s
(``references.LeadIn``), with a feedforward inverted along that blend, and the
learned input faded in with it; learning resumes after the blend.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .feedback import StateFeedback, StateFeedbackDesign
from .feedforward import FEEDFORWARD_MODES, FeedforwardTable, make_feedforward
from .ilc import HarmonicIlc, IlcConfig
from .pid import Pid, PidGains
from .quantise import TapSigmaDelta
from .references import LEAD_IN_TAIL, REFERENCE_KINDS, LeadIn, Reference, make_reference, minimum_jerk
from .saturation import Limits, safe_setpoint

FEEDBACK_MODES = ("state", "pid", "none")
GAP_PERIODS = 2.5   # a sample step this many nominal periods long means samples went unanswered


@dataclass(frozen=True)
class TrackerSettings:
    """Everything the tracker is built from (the node's parameters, SI units)."""

    reference: str = "sine"
    period: float = 1.0
    amplitude: float = 0.01
    offset: float = 0.02
    csv_file: str = ""
    feedforward: str = "nonlinear"
    feedback: str = "state"
    ilc: bool = False
    max_pressure: float = 6.0e5
    sensor_rate: float = 500.0          # Hz, the sample rate the discrete designs assume
    latency: float = 1.0e-3             # s, sample to setpoint taking effect (DDS + the sim's physics tick)
    feasibility: str = "clip"           # 'clip' | 'refuse' | 'warn'
    dither: bool = True
    unbias_sensor: bool = True          # add back the ADC's mean flooring error (see sensor_bias)
    lead_in: float = 1.0                # s, soft (re)start: blend the reference in from the measured contraction
    state: StateFeedbackDesign = field(default_factory=StateFeedbackDesign)
    pid: PidGains = field(default_factory=PidGains)
    ilc_config: IlcConfig = field(default_factory=IlcConfig)

    def __post_init__(self):
        if self.reference not in REFERENCE_KINDS:
            raise ValueError(f"reference must be one of {', '.join(REFERENCE_KINDS)}, got {self.reference!r}")
        if self.feedforward not in FEEDFORWARD_MODES:
            raise ValueError(f"feedforward must be one of {', '.join(FEEDFORWARD_MODES)}, got {self.feedforward!r}")
        if self.feedback not in FEEDBACK_MODES:
            raise ValueError(f"feedback must be one of {', '.join(FEEDBACK_MODES)}, got {self.feedback!r}")
        if self.feasibility not in ("clip", "refuse", "warn"):
            raise ValueError(f"feasibility must be 'clip', 'refuse' or 'warn', got {self.feasibility!r}")
        if not (math.isfinite(self.max_pressure) and self.max_pressure > 0.0):
            raise ValueError(f"max_pressure must be a positive pressure in Pa, got {self.max_pressure!r}")
        if not (math.isfinite(self.sensor_rate) and self.sensor_rate > 0.0):
            raise ValueError(f"sensor_rate must be a positive rate in Hz, got {self.sensor_rate!r}")
        if not (math.isfinite(self.latency) and 0.0 <= self.latency < 1.0):
            raise ValueError(f"latency must be in [0, 1) s, got {self.latency!r}")
        if not (math.isfinite(self.lead_in) and self.lead_in >= 0.0):
            raise ValueError(f"lead_in must be >= 0 s (0: no soft start), got {self.lead_in!r}")

    @property
    def feedforward_lead(self) -> float:
        """How far ahead the feedforward is read, s: the setpoint acts from ``latency``
        after the sample until the next one answers, on average latency + half a period."""
        return self.latency + 0.5 / self.sensor_rate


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
    """The valve regulator as pam_model describes it: first-order lag with a slew limit.

    Run twice by the tracker, on the feedforward alone and on the published
    setpoints, so the state observer is told the command deviation that the
    *slew-limited* regulator turns into pressure: ``du = dP + tau d(dP)/dt``.
    Below the slew limit that is exactly setpoint - feedforward; beyond it the
    observer does not mistake the slewing for a disturbance to cancel (which
    measured 8.8 mm RMS on the 2 Hz sine against 0.2 mm for feedforward alone).
    """

    def __init__(self, time_constant: float, slew_rate: float):
        self.time_constant = time_constant
        self.slew_rate = slew_rate
        self.pressure: float | None = None

    def rate(self, command: float) -> float:
        """dP/dt now for a command, Pa/s."""
        raw = (command - self.pressure) / self.time_constant
        return min(max(raw, -self.slew_rate), self.slew_rate)

    def advance(self, command: float, dt: float) -> None:
        if self.pressure is None:
            self.pressure = command
        elif dt > 0.0:
            self.pressure += self.rate(command) * min(dt, self.time_constant)

    def reset(self) -> None:
        self.pressure = None


class Tracker:
    """Feedforward + feedback + learning, per sample; see the module docstring.

    Parameters
    ----------
    reference : Reference
    feedforward : FeedforwardTable
    feedback : StateFeedback, Pid or None
    ilc : HarmonicIlc or None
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
        Blend time of the soft (re)start, s; 0 starts on the reference directly.
    lead_in_feedforward : callable, optional
        ``Reference -> FeedforwardTable`` for a lead-in (the feedforward mode's own
        inversion); without it the lead-in blends the reference only.
    sample_period : float, optional
        Nominal time between samples, s: a step of more than ``GAP_PERIODS`` of them
        is counted as a gap (samples went unanswered; ``gaps``, in the diagnostics).
    """

    def __init__(self, reference: Reference, feedforward: FeedforwardTable, feedback, ilc: HarmonicIlc | None,
                 valve, dither: bool = True, feedforward_lead: float = 0.0, measurement_offset: float = 0.0,
                 regulator=None, lead_in: float = 0.0, lead_in_feedforward=None,
                 sample_period: float | None = None):
        self.reference = reference
        self.gap = GAP_PERIODS * sample_period if sample_period is not None else math.inf
        self.gaps = 0
        self.lead_in = lead_in
        self.lead_in_feedforward = lead_in_feedforward
        self._lead_in: tuple[LeadIn, FeedforwardTable | None] | None = None
        self._regulators = None
        if regulator is not None:
            self._regulators = (RegulatorModel(regulator.time_constant, regulator.slew_rate),
                                RegulatorModel(regulator.time_constant, regulator.slew_rate))
        self._last_commands = None
        self.measurement_offset = measurement_offset
        self.feedforward_lead = feedforward_lead
        self.feedforward = feedforward
        self.feedback = feedback
        self.ilc = ilc
        self.valve = valve
        self.max_pressure = valve.max_pressure
        self.limits = Limits(0.0, self.max_pressure)
        self.quantiser = TapSigmaDelta(valve) if dither else None
        self.saturation_count = 0
        self.samples = 0
        self.rms = RunningRms(max(reference.period or 1.0, 1.0))
        self._last_t: float | None = None

    def interrupt(self) -> None:
        """Samples stopped: stop integrating; the next sample starts the loop afresh."""
        self._last_t = None
        if self.feedback is not None:
            self.feedback.reset()
        if self.ilc is not None:
            self.ilc.interrupt()
        if self.quantiser is not None:
            self.quantiser.reset()
        if self._regulators is not None:
            for model in self._regulators:
                model.reset()
        self._last_commands = None
        self._lead_in = None

    @property
    def leading_in(self) -> bool:
        """True while a soft (re)start's blend is being followed."""
        return self._lead_in is not None

    def _start_lead_in(self, t: float, measured: float) -> None:
        lead = LeadIn(period=None, base=self.reference, start=t, start_x=measured, ramp=self.lead_in)
        table = self.lead_in_feedforward(lead) if self.lead_in_feedforward is not None else None
        self._lead_in = (lead, table)

    def _targets(self, t: float):
        """(x, xdot, feedforward, learned-input weight) for the sample at t."""
        if self._lead_in is not None:
            lead, table = self._lead_in
            tau = t - lead.start
            if tau < lead.ramp + 0.5 * LEAD_IN_TAIL:   # hand over inside the tail, where both agree
                x, xdot, _ = lead.sample(tau)
                ff = table(tau + self.feedforward_lead) if table is not None else \
                    self.feedforward(t + self.feedforward_lead)
                return float(x), float(xdot), ff, float(minimum_jerk(tau / lead.ramp, lead.ramp)[0])
            self._lead_in = None
        x, xdot, _ = self.reference.sample(t)
        return float(x), float(xdot), self.feedforward(t + self.feedforward_lead), 1.0

    def _effective_deviation(self, setpoint: float, ff: float, dt: float) -> float:
        """Command deviation the slew-limited regulator makes of (setpoint, feedforward), Pa."""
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
        return (actual.pressure - nominal.pressure) + tau * (actual.rate(setpoint) - nominal.rate(ff))

    def step(self, t: float, measured: float) -> TrackerOutput:
        """Answer the sample taken at t (s since the reference start), measured contraction m."""
        if not (math.isfinite(t) and math.isfinite(measured)):
            raise ValueError(f"sample is not finite: t={t!r}, measured={measured!r}")
        measured = measured + self.measurement_offset
        if self._last_t is None and self.lead_in > 0.0:
            self._start_lead_in(t, measured)
        x, xdot, ff, learned_weight = self._targets(t)
        error = x - measured
        dt = 0.0 if self._last_t is None else max(t - self._last_t, 0.0)
        self._last_t = t
        self.gaps += dt > self.gap
        learned = learned_weight * self.ilc.correction(t) if self.ilc is not None else 0.0
        limits = self.limits.shifted(ff + learned)
        fb, fb_saturated = 0.0, False
        if isinstance(self.feedback, StateFeedback):
            fb, fb_saturated = self.feedback.update(error, dt, limits)
        elif isinstance(self.feedback, Pid):
            fb, fb_saturated = self.feedback.update(error, xdot, measured, dt, limits)
        command, saturated = safe_setpoint(ff + learned + fb, self.max_pressure)
        saturated = saturated or fb_saturated
        setpoint = self.quantiser.quantise(command) if self.quantiser is not None else command
        if isinstance(self.feedback, StateFeedback):
            self.feedback.applied(self._effective_deviation(setpoint, ff, dt))
        if self.ilc is not None and self._lead_in is None:   # the blend is not a periodic residual
            self.ilc.record(t, error)
        self.samples += 1
        self.saturation_count += int(saturated)
        self.rms.add(error, dt)
        return TrackerOutput(setpoint, command, ff, fb, learned, x, error, saturated)


# --- assembly ------------------------------------------------------------------

BRANCH_RATE_FACTOR = 5.0   # pressure rate, in blend widths, of the linearisation point


def linear_model(params, reference: Reference):
    """(A, B, C) of pam_model's linearisation at the reference's mid contraction.

    Linearised at the rest pose but with the regulator inflating at 5 times the
    hysteresis blend width (``muscle.blend_pressure_rate``): exactly at dP/dt = 0
    the blend's slope makes the passive force jump with the command (a direct
    command-to-acceleration term and friction-like damping) that a moving
    trajectory never sees. Input: valve pressure command (Pa); output:
    contraction (m); deviations from that point.
    """
    from pam_model.linearise import equilibrium_state, linearise_at

    low, high = reference.extent()
    state, command = equilibrium_state(params, 0.5 * (low + high))
    rate = BRANCH_RATE_FACTOR * params.muscle.blend_pressure_rate
    system = linearise_at(params, state, command + params.regulator.time_constant * rate)
    return np.asarray(system.A, float), np.asarray(system.B, float), np.asarray(system.C, float)


def sensor_step(params, reference: Reference) -> float:
    """Contraction per ADC step of the Hall sensor at the reference's mid value, m."""
    from pam_model.sensor import ADC_BITS, ADC_FULL_SCALE_MV

    low, high = reference.extent()
    volts = params.hall.volts_for_contraction(0.5 * (low + high))
    step_v = ADC_FULL_SCALE_MV / 1000.0 / (1 << ADC_BITS)
    return float(abs(params.hall.contraction_for_volts(volts + step_v) - params.hall.contraction_for_volts(volts)))


def sensor_bias(params, reference: Reference, samples: int = 4001) -> float:
    """Mean of (reading - true contraction) of the noise-free sensor over the reference's range, m.

    The PIC floors twice (the 10-bit ADC, then ``ADC * 5000 >> 10``), so the
    contraction read back is low by about half a step (~0.06 mm) on average. An
    integrating loop would drive the *reading* onto the reference and leave the
    true contraction that far above it; the tracker adds this bias back.
    Computed through ``pam_model.sensor.HallSensor``, the chain the rig uses.
    """
    from pam_model.sensor import HallSensor

    low, high = reference.extent()
    sensor = HallSensor(params.hall)
    truth = np.linspace(low, high, samples)
    return float(np.mean([sensor.measure(x) - x for x in truth]))


def pid_response(a, b, c, gains: PidGains, omega: float) -> complex:
    """Closed-loop contraction per added pressure at omega with a PID around the model."""
    s = 1j * omega
    plant = complex((c @ np.linalg.solve(s * np.eye(a.shape[0]) - a, b))[0, 0])
    controller = gains.kp + gains.ki / s + gains.kd * s / (gains.rate_filter * s + 1.0)
    return plant / (1.0 + plant * controller)


def build_tracker(settings: TrackerSettings, params, reference: Reference | None = None) -> Tracker:
    """Assemble a Tracker from settings and a pam_model parameter set (the controller's model).

    ``reference`` overrides the one the settings describe (already checked or clipped).
    Raises ValueError (with the reason) for an infeasible combination.
    """
    if reference is None:
        reference = make_reference(settings.reference, settings.period, settings.amplitude,
                                   settings.offset, settings.csv_file)
    valve = replace(params.valve, max_pressure=min(settings.max_pressure, params.valve.max_pressure))
    feedforward = make_feedforward(settings.feedforward, params, reference, valve.max_pressure)
    dt = 1.0 / settings.sensor_rate
    need_model = settings.feedback == "state" or settings.ilc
    a = b = c = None
    if need_model:
        a, b, c = linear_model(params, reference)
    feedback = None
    if settings.feedback == "state":
        design = settings.state
        if design.deadband < 0.0:
            design = replace(design, deadband=0.5 * sensor_step(params, reference))
        feedback = StateFeedback(a, b, c, dt, design)
    elif settings.feedback == "pid":
        feedback = Pid(settings.pid)
    ilc = None
    if settings.ilc:
        if reference.period is None:
            raise ValueError("ilc needs a periodic reference")
        if isinstance(feedback, StateFeedback):
            response = lambda w: feedback.closed_loop_response(a, b, c, w, dt)   # noqa: E731
        elif isinstance(feedback, Pid):
            response = lambda w: pid_response(a, b, c, settings.pid, w)          # noqa: E731
        else:
            response = lambda w: pid_response(a, b, c, PidGains(0.0, 0.0, 0.0), w)  # noqa: E731
        ilc = HarmonicIlc(reference.period, response, settings.ilc_config)
    offset = -sensor_bias(params, reference) if settings.unbias_sensor else 0.0
    lead_in_feedforward = None
    if settings.feedforward == "nonlinear":   # 'thesis' stays as published; 'none' has nothing to blend
        lead_in_feedforward = lambda lead: make_feedforward("nonlinear", params, lead, valve.max_pressure)  # noqa: E731
    return Tracker(reference, feedforward, feedback, ilc, valve, dither=settings.dither,
                   feedforward_lead=settings.feedforward_lead, measurement_offset=offset,
                   regulator=params.regulator, lead_in=settings.lead_in, lead_in_feedforward=lead_in_feedforward,
                   sample_period=dt)
