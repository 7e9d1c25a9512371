"""
The tracker's parts, designed from its settings and the controller's model.

:class:`Designer` holds the model (a pam_model parameter set, limited to the
tracker's ``max_pressure``) and builds what ``build_tracker`` and the
supervisor assemble: the reference a setting describes (checked against the
rig: ``feasibility``), the motion that follows it (feedforward table, learned
input), holds and blends (``motion``), and the feedback for a sample rate and
an operating point (:class:`Controller`). Everything here may take tens to
hundreds of milliseconds; it runs at start or off the sample path.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from pam_core.settings import SettingError
from pam_model import statics
from pam_model.linearise import equilibrium_state, linearise_at
from pam_model.sensor import ADC_BITS, ADC_FULL_SCALE_MV, HallSensor
from pam_model.valve import check_max_pressure

from .feasibility import InfeasibleReference, apply_policy, check_feasibility
from .feedback import StateFeedback, StateFeedbackDesign
from .feedforward import make_feedforward
from .ilc import HarmonicIlc, IlcConfig
from .motion import Motion, Plan, blend_motions, hold_motion
from .pid import Pid, PidGains
from .references import Hold, Reference, ReferenceError, make_reference
from .tracker_settings import ILC_BINS, parse_poles

BRANCH_RATE_FACTOR = 5.0   # pressure rate, in blend widths, of the linearisation point
# Near the bottom of the stroke the muscle needs several times more pressure per mm: a
# feedback designed there is unstable higher up, one designed higher up limit-cycles there.
# Holds are designed where they hold; moves no lower than this, then the hold at their end.
MOVE_DESIGN_FLOOR = 8e-3   # m
MIN_SAMPLE_RATE = 20.0     # Hz: below it the default poles (|p| ~ 50 rad/s) are not discrete-safe
MAX_COMMANDS_PER_SAMPLE = 16   # commands per sample period, at most (the sim's 500 Hz needs 1)
# of disturbance_rate, the fixed observer rate with ilc (in process, 2026-12-24: every ilc row of
# bench_tracking no worse than with the fixed 2e5 Pa/s^0.5 before issue 24; adaptive, model_0p8
# learned to 0.244 % instead of 0.115 %)
LEARNING_DISTURBANCE_SHARE = 0.2
COMMAND_SHARE = 0.9        # of the line's command capacity the tracker uses by default
# setpoints/s the tracker sends by default at most: at 500 Hz the valve's staircase is already
# below the sensor's noise (the sim's 500 Hz case), and each command costs CPU in the tracker,
# DDS and the driver: at 115200 baud the line's 2304/s would triple the setpoints for nothing
DEFAULT_COMMAND_RATE_CEILING = 500.0


# --- the control laws' designs, from the settings (one default: TrackerSettings) ---

def state_design(settings) -> StateFeedbackDesign:
    """
    Return the ``StateFeedbackDesign`` a ``TrackerSettings`` describes.

    With ``ilc`` the observer's disturbance rate is fixed, ``LEARNING_DISTURBANCE_SHARE``
    of ``disturbance_rate``: the learning's update divides by the closed loop's response,
    which an observer adapting under it would change from period to period, and the
    learned input takes over the slow part of what the model gets wrong.
    """
    design = StateFeedbackDesign(method=settings.feedback_method,
                                 poles=parse_poles(settings.poles),
                                 measurement_std=settings.measurement_std,
                                 disturbance_rate=settings.disturbance_rate)
    if settings.ilc:
        design = replace(design, slow_factor=1.0,
                         disturbance_rate=LEARNING_DISTURBANCE_SHARE * settings.disturbance_rate)
    return design


def pid_gains(settings) -> PidGains:
    """Return the ``PidGains`` a ``TrackerSettings`` describes."""
    return PidGains(kp=settings.pid_kp, ki=settings.pid_ki, kd=settings.pid_kd)


def ilc_config(settings, harmonics: int | None = None,
               warmup_periods: int | None = None) -> IlcConfig:
    """
    Return the ``IlcConfig`` a ``TrackerSettings`` describes.

    Parameters
    ----------
    settings : TrackerSettings
        The tracker's settings (``ilc_gain``, ``ilc_harmonics``).
    harmonics : int, optional
        Instead of ``ilc_harmonics`` (a trajectory's window keeps the same bandwidth).
    warmup_periods : int, optional
        Instead of the config's default (a trajectory learns from its first execution).

    """
    extra = {} if warmup_periods is None else {"warmup_periods": warmup_periods}
    return IlcConfig(bins=ILC_BINS, gain=settings.ilc_gain,
                     harmonics=settings.ilc_harmonics if harmonics is None else harmonics, **extra)


def commands_per_sample(command_rate: float | None, sensor_rate: float) -> int:
    """
    Return how many setpoints the tracker sends per sample period (the answer included).

    Parameters
    ----------
    command_rate : float or None
        Setpoints per second the line allows or the settings ask for, Hz; None: one per sample.
    sensor_rate : float
        Samples per second, Hz.

    Returns
    -------
    int
        The most whole commands per sample period within ``command_rate``, in
        1..``MAX_COMMANDS_PER_SAMPLE``.

    """
    if command_rate is None or not (math.isfinite(command_rate) and command_rate > 0.0):
        return 1
    whole = int(math.floor(command_rate / sensor_rate + 1e-9))
    return max(1, min(whole, MAX_COMMANDS_PER_SAMPLE))


def line_command_rate(command_time: float) -> float:
    """
    Return the setpoints per second the tracker sends by default over a serial link, Hz.

    ``COMMAND_SHARE`` of what the line carries (one ``T###`` per ``command_time`` s,
    baud / 50): the rest is slack for the host's jitter, so the driver's queue
    need not drop commands; at most ``DEFAULT_COMMAND_RATE_CEILING`` (at 115200 baud
    the 677.6 samples/s are then answered once each).

    Parameters
    ----------
    command_time : float
        Time one command takes on the line, s (``driver/link``'s ``command_time``).

    """
    if not (math.isfinite(command_time) and command_time > 0.0):
        raise ValueError(f"command_time must be > 0 s, got {command_time!r}")
    return min(COMMAND_SHARE / command_time, DEFAULT_COMMAND_RATE_CEILING)


def feedforward_lead(latency: float, command_rate: float) -> float:
    """
    Return how far ahead of a command's time the feedforward is read, s.

    A command for tracker time t (a sample's stamp, or between samples the stamp
    plus whole command periods) acts from ``t + latency`` until the next command:
    on average latency + half a command period.

    Parameters
    ----------
    latency : float
        Sample to setpoint effect, s.
    command_rate : float
        Setpoints per second, Hz (the sample rate times ``commands_per_sample``).

    """
    return latency + 0.5 / command_rate


def linear_model(params, contraction: float):
    """
    Return (A, B, C) of pam_model's linearisation at ``contraction`` (m).

    Linearised at the rest pose but with the regulator inflating at 5 times the
    hysteresis blend width (``muscle.blend_pressure_rate``): exactly at dP/dt = 0
    the blend's slope makes the passive force jump with the command (a direct
    command-to-acceleration term and friction-like damping) that a moving
    trajectory never sees. Input: valve pressure command (Pa); output:
    contraction (m); deviations from that point.
    """
    state, command = equilibrium_state(params, float(contraction))
    rate = BRANCH_RATE_FACTOR * params.muscle.blend_pressure_rate
    system = linearise_at(params, state, command + params.regulator.time_constant * rate)
    return np.asarray(system.A, float), np.asarray(system.B, float), np.asarray(system.C, float)


def sensor_step(params, contraction: float) -> float:
    """Return the contraction per ADC step of the Hall sensor at ``contraction``, m."""
    volts = params.hall.volts_for_contraction(float(contraction))
    step_v = ADC_FULL_SCALE_MV / 1000.0 / (1 << ADC_BITS)
    return float(abs(params.hall.contraction_for_volts(volts + step_v)
                     - params.hall.contraction_for_volts(volts)))


def sensor_bias(params, low: float, high: float, samples: int = 4001) -> float:
    """
    Return the mean of (reading - true contraction) of the noise-free sensor over [low, high], m.

    The PIC floors twice (the 10-bit ADC, then ``ADC * 5000 >> 10``), so the
    contraction read back is low by about half a step on average. An
    integrating loop would drive the *reading* onto the reference and leave the
    true contraction that far above it; the tracker adds this bias back.
    Computed through ``pam_model.sensor.HallSensor``, the chain the rig uses.
    """
    truth = np.linspace(low, high, samples)
    return float(np.mean(HallSensor(params.hall).measure_many(truth) - truth))


def pid_response(a, b, c, gains: PidGains, omega: float) -> complex:
    """Return the closed-loop contraction per added pressure at omega with a PID on the model."""
    s = 1j * omega
    plant = complex((c @ np.linalg.solve(s * np.eye(a.shape[0]) - a, b))[0, 0])
    controller = gains.kp + gains.ki / s + gains.kd * s / (gains.rate_filter * s + 1.0)
    return plant / (1.0 + plant * controller)


@dataclass(frozen=True, eq=False)
class Controller:
    """
    The feedback of a tracker, designed for a sample rate at an operating point.

    Attributes
    ----------
    feedback : StateFeedback, Pid or None
    rate : float
        Sample rate the discrete design assumes, Hz.
    commands : int
        Commands per sample period the state gain is designed for.
    point : float
        Contraction the model was linearised at, m.
    response : callable
        ``omega (rad/s) -> complex``: contraction per added pressure with this loop
        closed, for the learning's update.

    """

    feedback: object
    rate: float
    point: float
    response: Callable[[float], complex]
    commands: int = 1


class Designer:
    """
    Builds a tracker's parts from its settings and the controller's model.

    Parameters
    ----------
    settings : TrackerSettings
        Read for ``max_pressure`` (the rest is passed per call: settings change live).
    params : RigParams
        The controller's model.

    Raises
    ------
    SettingError
        If ``settings.max_pressure`` is above the model set's rating
        (``pam_model.valve.check_max_pressure``, the driver's and the sim's check).

    """

    def __init__(self, settings, params):
        self.params = params
        try:   # the one rating check, as the driver's and the sim's
            self.max_pressure = check_max_pressure(settings.max_pressure, params.valve)
        except ValueError as exc:
            raise SettingError(str(exc)) from None
        self.valve = replace(params.valve, max_pressure=self.max_pressure)
        self._reach = None
        self._models: dict = {}

    @property
    def reach(self):
        """``pam_model.statics.reachable_range`` over 0..max_pressure (computed once)."""
        if self._reach is None:
            limited = self.params.with_changes(valve=self.valve)
            self._reach = statics.reachable_range(limited)
        return self._reach

    # --- references ---------------------------------------------------------
    def reference(self, settings, live: bool = False):
        """
        Return (reference, feasibility report) ``settings`` describe, checked for the rig.

        (None, None) for hold. At start the ``feasibility`` policy applies (clip, refuse,
        warn); for a live set a reference beyond the stroke is refused unless the policy
        is warn.

        Raises
        ------
        SettingError
            If it cannot be built or the policy refuses it (the message says why).

        """
        if settings.reference == "hold":
            self.check_mode(settings, None)
            return None, None
        try:
            reference = make_reference(settings.reference, settings.period, settings.amplitude,
                                       settings.offset, settings.csv_file)
        except ReferenceError as exc:
            raise SettingError(str(exc)) from None
        self.check_mode(settings, reference)
        report = check_feasibility(self.params, reference, self.max_pressure)
        if live and report.stroke_violation and settings.feasibility != "warn":
            raise SettingError(f"reference refused: {report.problems[0]}")
        try:
            return apply_policy(reference, report, settings.feasibility), report
        except InfeasibleReference as exc:
            raise SettingError(f"reference refused (feasibility=refuse): {exc}") from None

    @staticmethod
    def check_mode(settings, reference: Reference | None) -> None:
        """Refuse a feedforward mode that cannot follow ``reference`` (None: a hold)."""
        if settings.feedforward == "thesis" and (reference is None or reference.period is None):
            raise SettingError("feedforward 'thesis' inverts harmonics: it needs a periodic "
                               "reference (hold and trajectories are not)")

    def design_point(self, settings, reference: Reference | None,
                     hold_at: float | None = None) -> float:
        """
        Return the contraction the feedback is linearised at, m.

        A periodic reference: its mid contraction; a hold: where it holds (``hold_at``), or
        ``offset`` before it is known.
        """
        if hold_at is not None:
            point = hold_at
        elif reference is None:
            point = settings.offset
        else:
            low, high = reference.extent()
            point = 0.5 * (low + high)
        return self.clamped(point)

    def move_point(self, low: float) -> float:
        """Return where the feedback of a move whose lowest contraction is ``low`` is designed."""
        return self.clamped(max(low, MOVE_DESIGN_FLOOR))

    def clamped(self, point: float) -> float:
        """Return ``point`` (m) clamped into the reachable stroke."""
        reach = self.reach
        return min(max(point, reach.contraction_min), reach.contraction_max)

    def measurement_offset(self, settings, reference: Reference | None) -> float:
        """Return what the tracker adds to each measured contraction, m (minus the sensor bias)."""
        if not settings.unbias_sensor:
            return 0.0
        if reference is None:
            low, high = settings.offset - settings.amplitude, settings.offset + settings.amplitude
        else:
            low, high = reference.extent()
        if high - low < 1e-3:   # a hold or a tiny motion: the bias over the steps around it
            low, high = low - 1e-3, high + 1e-3
        return -sensor_bias(self.params, low, high)

    # --- feedback -----------------------------------------------------------
    def _model(self, point: float):
        key = round(point, 5)
        if key not in self._models:
            self._models[key] = linear_model(self.params, point)
        return self._models[key]

    def controller(self, settings, rate: float, point: float, commands: int = 1) -> Controller:
        """
        Return the feedback ``settings`` describe, for ``rate`` Hz, linearised at ``point`` m.

        ``commands`` per sample period (``commands_per_sample``): the state gain is
        designed for the command period, the observer for the sample period.

        Raises
        ------
        SettingError
            If the design fails (poles, rate) or the rate is too low to design for.

        """
        if not (math.isfinite(rate) and rate > 0.0):
            raise SettingError(f"cannot design the feedback for {rate!r} samples/s")
        if settings.feedback == "state" and rate < MIN_SAMPLE_RATE:
            raise SettingError(f"cannot design the state feedback for {rate:.3g} samples/s: it "
                               f"needs at least {MIN_SAMPLE_RATE:g} Hz")
        dt = 1.0 / rate
        a, b, c = self._model(point)
        try:
            if settings.feedback == "state":
                design = state_design(settings)
                if design.deadband < 0.0:
                    design = replace(design, deadband=0.5 * sensor_step(self.params, point))
                feedback = StateFeedback(a, b, c, dt, design, command_dt=dt / commands)
                response = lambda w: feedback.closed_loop_response(  # noqa: E731
                    a, b, c, w, feedback.command_dt)
            elif settings.feedback == "pid":
                gains = pid_gains(settings)
                feedback = Pid(gains)
                response = lambda w: pid_response(a, b, c, gains, w)  # noqa: E731
            else:
                feedback = None
                open_loop = PidGains(0.0, 0.0, 0.0)
                response = lambda w: pid_response(a, b, c, open_loop, w)  # noqa: E731
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise SettingError(f"feedback design failed: {exc}") from None
        return Controller(feedback, rate, point, response, commands)

    # --- motions ------------------------------------------------------------
    def learning(self, settings, reference: Reference, controller: Controller, previous=None):
        """
        Return the learned input for a periodic ``reference`` (None when ``ilc`` is off).

        ``previous`` (a HarmonicIlc on the same period) hands over what it learned.
        """
        if not settings.ilc:
            return None
        if reference.period is None:
            raise SettingError("ilc needs a periodic reference")
        ilc = HarmonicIlc(reference.period, controller.response, ilc_config(settings))
        if previous is not None and math.isclose(previous.period, reference.period):
            ilc.adopt(previous)
        return ilc

    def motion(self, settings, reference: Reference, start: float, controller: Controller,
               origin: float | None = None, previous_ilc=None) -> Motion:
        """Return the motion following ``reference`` from ``start`` (its t = 0 at ``origin``)."""
        try:
            table = make_feedforward(settings.feedforward, self.params, reference,
                                     self.max_pressure)
        except ValueError as exc:
            raise SettingError(str(exc)) from None
        ilc = self.learning(settings, reference, controller, previous_ilc)
        return Motion(start, reference, table, origin=origin, ilc=ilc, kind="reference")

    def hold(self, settings, position: float, start: float, goal=None,
             after_restart: bool = False) -> Motion:
        """
        Return a hold of ``position`` (m) from ``start``.

        Under feedforward 'thesis', whose inversion needs a period, a hold is refused,
        except the tracker's own after a restart (``after_restart``: the watchdog aborted a
        trajectory): that hold takes the model's static inverse ('nonlinear'), so the
        samples are answered rather than each one failing.
        """
        mode = settings.feedforward
        if after_restart and mode == "thesis":
            mode = "nonlinear"
        try:
            return hold_motion(self.params, position, start, mode, self.max_pressure, goal=goal)
        except ValueError as exc:
            raise SettingError(str(exc)) from None

    def blend(self, source: Plan, target: Motion, start: float, ramp: float, mode: str,
              feedforward: str = "invert") -> tuple[Motion, Motion]:
        """Return (blend, hand-over) from ``source`` into ``target`` (``motion.blend_motions``)."""
        if feedforward == "invert" and mode != "nonlinear":
            feedforward = "target"
        return blend_motions(source, target, start, ramp, self.params, mode, self.max_pressure,
                             feedforward)

    def rest(self, position: float, start: float) -> Plan:
        """Return a plan of the arm found at ``position`` (m), at rest: a blend's source."""
        return Plan((Motion(start, Hold(period=None, position=float(position)),
                            make_feedforward("none", None, Hold(period=None), 0.0), kind="hold"),))
