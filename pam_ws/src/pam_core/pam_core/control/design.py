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
from pam_model.valve import check_max_pressure

from .feasibility import InfeasibleReference, apply_policy, check_feasibility
from .feedback import StateFeedback
from .feedforward import make_feedforward
from .ilc import HarmonicIlc
from .motion import Motion, Plan, blend_motions, hold_motion
from .pid import Pid, PidGains
from .references import Hold, Reference, ReferenceError, make_reference

BRANCH_RATE_FACTOR = 5.0   # pressure rate, in blend widths, of the linearisation point
# Near the bottom of the stroke the muscle needs several times more pressure per mm: a
# feedback designed there is unstable higher up, one designed higher up limit-cycles there.
# Holds are designed where they hold; moves no lower than this, then the hold at their end.
MOVE_DESIGN_FLOOR = 8e-3   # m
MIN_SAMPLE_RATE = 20.0     # Hz: below it the default poles (|p| ~ 50 rad/s) are not discrete-safe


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
    from pam_model.linearise import equilibrium_state, linearise_at

    state, command = equilibrium_state(params, float(contraction))
    rate = BRANCH_RATE_FACTOR * params.muscle.blend_pressure_rate
    system = linearise_at(params, state, command + params.regulator.time_constant * rate)
    return np.asarray(system.A, float), np.asarray(system.B, float), np.asarray(system.C, float)


def sensor_step(params, contraction: float) -> float:
    """Return the contraction per ADC step of the Hall sensor at ``contraction``, m."""
    from pam_model.sensor import ADC_BITS, ADC_FULL_SCALE_MV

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
    from pam_model.sensor import HallSensor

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
            from pam_model import statics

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

    def controller(self, settings, rate: float, point: float) -> Controller:
        """
        Return the feedback ``settings`` describe, for ``rate`` Hz, linearised at ``point`` m.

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
                design = settings.state_design()
                if design.deadband < 0.0:
                    design = replace(design, deadband=0.5 * sensor_step(self.params, point))
                feedback = StateFeedback(a, b, c, dt, design)
                response = lambda w: feedback.closed_loop_response(a, b, c, w, dt)  # noqa: E731
            elif settings.feedback == "pid":
                gains = settings.pid_gains()
                feedback = Pid(gains)
                response = lambda w: pid_response(a, b, c, gains, w)  # noqa: E731
            else:
                feedback = None
                open_loop = PidGains(0.0, 0.0, 0.0)
                response = lambda w: pid_response(a, b, c, open_loop, w)  # noqa: E731
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise SettingError(f"feedback design failed: {exc}") from None
        return Controller(feedback, rate, point, response)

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
        ilc = HarmonicIlc(reference.period, controller.response, settings.ilc_config())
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

    def hold(self, settings, position: float, start: float, goal=None) -> Motion:
        """Return a hold of ``position`` (m) from ``start``."""
        try:
            return hold_motion(self.params, position, start, settings.feedforward,
                               self.max_pressure, goal=goal)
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
