"""
The tracker node's logic without ROS: samples in, setpoints out, supervised.

``TrackerSupervisor`` wraps a ``Tracker`` with what a node must add around it,
all testable without DDS (the node, ``pam_controller.tracker_node``, is
wiring: parameters, topics, threads):

- samples: checked (finite contraction, advancing stamp; the rest counted and
  warned), the tracker's time axis from the first answered sample's stamp;
- the sample rate: measured from the first samples' stamps (``estimate_rate``)
  until two windows agree; the feedback redesigned once if it differs from
  ``sensor_rate`` by more than ``rate_tolerance``, logged; refused (safe
  setpoint, ERROR) if no design fits;
- the link: a driver's ``driver/link`` values give the latency the feedforward
  leads by, unless ``latency`` was set;
- the watchdog: no sample for ``watchdog_timeout`` -> interrupt (no
  integration), the safe setpoint (0 Pa) until samples return, then a soft
  restart;
- live settings: checked and built off the sample path, installed between two
  samples, blended in (``change_settings``);
- trajectories (``trajectory``): validated, interpolated from the desired state
  where they take over, checked for what the muscle can do (or slowed down) and
  learned from when repeated, all off the sample path; then followed, their goal
  statuses kept (ACCEPTED, EXECUTING, SUCCEEDED, CANCELED, ABORTED, the last
  ``GOALS_KEPT``) and reported (``on_goals``) at every change;
- the diagnostic level, message and values, and the log lines they imply.

Threads: every public method takes the supervisor's lock where it touches the
tracker, and the builds of a change run outside it, so a sample is never kept
waiting for more than an install.
"""
from __future__ import annotations

import math
import threading
import time
import uuid
from collections import OrderedDict, deque
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from pam_core.settings import SettingError

from .design import Designer
from .feedforward import no_feedforward
from .ilc import HarmonicIlc
from .motion import Motion, Plan
from .tracker import Tracker, TrackerOutput
from .tracker_settings import ILC_BINS, DEFAULT_LATENCY, TrackerSettings, feedforward_lead
from .trajectory import (SLOW_DOWN_FACTORS, TrajectoryRejected, TrajectoryRequest, check_motion,
                         interpolate, validate)

OK, WARN, ERROR = 0, 1, 2            # diagnostic_msgs/DiagnosticStatus levels
RATE_INTERVALS = 20                  # sample intervals the rate is measured over, at least
RATE_WINDOW = 0.25                   # s of stamps the rate is measured over, at least
RATE_SPREAD = 0.25                   # within +-25 % of a period's multiple: a regular interval
RATE_MULTIPLES = 8                   # samples a slow taker may skip in a row, at most
RATE_CANDIDATES = 256                # candidate periods tried, at most
RATE_SCORE_MARGIN = 0.05             # a longer period fitting nearly as many intervals wins
RATE_TRIES = 5                       # windows measured while two in a row disagree, at most
COMPUTE_KEPT = 1000                  # answered samples the compute-time percentiles cover
REFERENCE_FIELDS = ("reference", "period", "amplitude", "offset", "csv_file", "feasibility")
FEEDBACK_FIELDS = ("feedback", "feedback_method", "poles", "measurement_std",
                   "disturbance_rate", "pid_kp", "pid_ki", "pid_kd")
LEARNING_FIELDS = ("ilc", "ilc_gain", "ilc_harmonics")
FIRST_BUILD_ESTIMATE = 0.25          # s a blend's build is assumed to take before one is timed
# action_msgs/GoalStatus
ACCEPTED, EXECUTING, SUCCEEDED, CANCELED, ABORTED = 1, 2, 4, 5, 6
STATUS_NAMES = {ACCEPTED: "ACCEPTED", EXECUTING: "EXECUTING", SUCCEEDED: "SUCCEEDED",
                CANCELED: "CANCELED", ABORTED: "ABORTED"}
GOALS_KEPT = 10                      # trajectory statuses reported
LEARNED_KEPT = 8                     # repeated trajectories whose learned input is kept
LATE_START = 0.02                    # s a trajectory may start after its planned start
ABORT_BLEND = 0.3                    # s over which an aborted trajectory blends into a hold
FEEDBACK_HANDOVER = 0.2              # s over which a move's or a hold's own feedback fades in
DESIGN_STEP = 1e-3                   # m a design point moves before the feedback is redone
SETTLE_WINDOW = 0.25                 # s of a trajectory's learning window after its end, at least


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


def estimate_rate(stamps_ns) -> tuple[float, float]:
    """
    Return (rate Hz, share of regular intervals) of a run of sample stamps.

    The tracker takes the newest sample (keep-last 1), so when it is slow the stamps it
    sees skip samples: their intervals are whole multiples of the sensor's period, give
    or take the stamps' jitter. After a stall of the host, samples arrive in a burst,
    some closer together than the period. The period is the longest candidate (each
    interval is one) of which nearly as many intervals as of any other are within
    ``RATE_SPREAD`` of a whole multiple (1 to ``RATE_MULTIPLES``), then the regular
    intervals' span over the periods in them; the share is the fraction of intervals
    within ``RATE_SPREAD`` of a whole multiple of that period.

    Parameters
    ----------
    stamps_ns : sequence of int
        Increasing sample stamps, ns.

    """
    intervals = np.diff(np.asarray(stamps_ns, dtype=np.int64)) * 1e-9
    if len(intervals) == 0 or intervals.min() <= 0.0:
        raise ValueError("need at least two increasing stamps to measure a rate")

    def regular(periods):
        """Which intervals fit a whole multiple of each period, and those multiples."""
        ratios = intervals / np.asarray(periods)[..., None]
        multiples = np.round(ratios)
        fits = ((multiples >= 1) & (multiples <= RATE_MULTIPLES)
                & (np.abs(ratios - multiples) <= RATE_SPREAD))
        return fits, multiples

    candidates = np.unique(intervals)
    if len(candidates) > RATE_CANDIDATES:   # a long burst: its quantiles are enough
        candidates = np.unique(np.quantile(intervals, np.linspace(0.0, 1.0, RATE_CANDIDATES)))
    scores = regular(candidates)[0].mean(axis=1)
    period = candidates[scores >= scores.max() - RATE_SCORE_MARGIN].max()
    for _refine in range(2):
        fits, multiples = regular(period)
        period = intervals[fits].sum() / multiples[fits].sum()
    return 1.0 / period, float(regular(period)[0].mean())


def _percentile(values, q: float) -> float:
    if not values:
        return 0.0
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q / 100.0 * (len(ordered) - 1))))]


class TrackerSupervisor:
    """
    The tracker with its supervision (see the module docstring).

    Parameters
    ----------
    settings : TrackerSettings
        Checked settings (``pam_core.settings.build``).
    params : RigParams
        The controller's model, already loaded and scaled.
    log : callable
        ``log(level, text)`` with level 'debug', 'info', 'warning' or 'error'.
    clock : callable
        Monotonic time, s (the watchdog's and the rate window's clock).
    wall_ns : callable
        Wall time, ns since the epoch (the clock of the sample and trajectory stamps).
    submit : callable, optional
        ``submit(work)`` runs ``work()`` off the sample path (the node's worker thread);
        by default it runs at once.

    Raises
    ------
    SettingError
        If the settings describe nothing the tracker can follow (the node exits 2).

    """

    def __init__(self, settings: TrackerSettings, params, log: Callable[[str, str], None],
                 clock: Callable[[], float] = time.monotonic,
                 wall_ns: Callable[[], int] = time.time_ns,
                 submit: Callable[[Callable[[], None]], None] | None = None):
        self.lock = threading.RLock()
        self.log = log
        self.clock = clock
        self.wall_ns = wall_ns
        self.submit = submit if submit is not None else (lambda work: work())
        self.params = params
        self.settings = settings
        self.designer = Designer(settings, params)
        reference, self.report = self.designer.reference(settings)
        self.rate = settings.sensor_rate           # what the feedback is designed for, Hz
        self.measured_rate: float | None = None
        self.latency = settings.explicit_latency
        self.latency_source = "parameter" if self.latency is not None else "default"
        if self.latency is None:
            self.latency = DEFAULT_LATENCY
        self.link: dict = {}
        self.controller = self.designer.controller(
            settings, self.rate, self.designer.design_point(settings, reference))
        if reference is None:
            first = Motion(0.0, self.designer.rest(settings.offset, 0.0).last.reference,
                           self.designer.rest(settings.offset, 0.0).last.feedforward,
                           kind="hold_here")
        else:
            first = self.designer.motion(settings, reference, 0.0, self.controller)
        self.tracker = Tracker(
            Plan((first,)), self.controller.feedback, self.designer.valve, dither=settings.dither,
            feedforward_lead=feedforward_lead(self.latency, self.rate),
            measurement_offset=self.designer.measurement_offset(settings, reference),
            regulator=params.regulator, lead_in=settings.lead_in, sample_period=1.0 / self.rate,
            designer=self.designer, settings=settings)
        self.state = "measuring"          # measuring -> running <-> holding_safe; or refused
        self.refusal = ""
        self._rate_stamps: list[int] = []
        self._rate_estimates: list[float] = []
        self.start_stamp_ns: int | None = None
        self.last_stamp_ns: int | None = None
        self.last_sample_wall: float | None = None
        self.started_wall = clock()
        self.rejected = 0
        self.last_rejection = ""
        self.max_compute = 0.0
        self.compute_times: deque = deque(maxlen=COMPUTE_KEPT)
        self._rate_window = (clock(), 0)
        self.loop_rate = 0.0
        self._ilc_status = "learning"
        self._ilc_periods = 0
        self._build_estimate = FIRST_BUILD_ESTIMATE
        self.changes_applied = 0
        self.last_change = "none"
        self.goals: deque = deque(maxlen=GOALS_KEPT)
        self.on_goals: Callable[[list], None] = lambda goals: None
        self._executing: Goal | None = None
        self._trajectory_lock = threading.Lock()     # one trajectory built at a time, in order
        self._trajectory_estimate = (0.1, 0.05)     # s, and s per s of duration, to build one
        self._warm_up()
        self._learned: OrderedDict = OrderedDict()   # trajectory key -> HarmonicIlc
        self.trajectories = 0

    # --- what it does, in words -------------------------------------------------
    def describe(self) -> str:
        """Return one line of what the tracker follows and how to command it."""
        s = self.settings
        if s.reference == "hold":
            what = ("reference hold: holds the contraction it finds at its first sample; "
                    "send a trajectory on tracker/joint_trajectory (`pam move POSITION`) or set "
                    "reference (`pam param set /tracker reference sine`)")
        elif s.reference == "csv":
            what = f"reference csv {s.csv_file}"
        else:
            what = (f"reference {s.reference} period {s.period:g} s, amplitude {s.amplitude:g} m, "
                    f"offset {s.offset:g} m")
        return (f"{what}; feedforward {s.feedforward}, feedback {s.feedback}, "
                f"ilc {'on' if s.ilc else 'off'}; max_pressure {self.tracker.max_pressure:g} Pa")

    def problems(self) -> list[str]:
        """Return what the start-up feasibility check warned about."""
        return list(self.report.problems) if self.report is not None else []

    # --- samples ----------------------------------------------------------------
    def reject(self, reason: str) -> None:
        """Count and warn about a sample the node could not read (e.g. no ``muscle`` joint)."""
        with self.lock:
            self._reject(reason)

    def _reject(self, reason: str) -> None:
        self.rejected += 1
        if self.rejected == 1 or self.rejected % 100 == 0:
            self.log("warning", f"sample ignored ({self.rejected} so far): {reason}")
        self.last_rejection = reason

    def on_sample(self, stamp_ns: int, measured: float) -> TrackerOutput | None:
        """
        Answer one sample (its stamp, ns, and the measured contraction, m).

        Returns
        -------
        TrackerOutput or None
            None when the sample is not answered (rejected, the rate still being
            measured, or the tracker refused to run).

        """
        with self.lock:
            return self._on_sample(stamp_ns, measured)

    def _on_sample(self, stamp_ns: int, measured: float) -> TrackerOutput | None:
        started = time.perf_counter()
        if not math.isfinite(measured):
            self._reject(f"contraction is not finite: {measured!r}")
            return None
        if self.last_stamp_ns is not None and stamp_ns <= self.last_stamp_ns:
            self._reject(f"stamp does not advance ({stamp_ns} ns after {self.last_stamp_ns} ns)")
            return None
        self.last_stamp_ns = stamp_ns
        self.last_sample_wall = self.clock()
        if self.state == "refused":
            return None
        if self.state == "measuring":
            self._measure(stamp_ns)
            return None
        if self.start_stamp_ns is None:
            self.start_stamp_ns = stamp_ns
        if self.state == "holding_safe" or not self.tracker.running:
            self.state = "running"
            self.log("info", "samples arriving: tracking")
        t = (stamp_ns - self.start_stamp_ns) * 1e-9
        was_running = self.tracker.running
        out = self.tracker.step(t, measured)
        if not was_running:
            self._announce_start()
        self._follow_goals(t, measured, out)
        # a (re)start may build its lead-in inside this step: the watchdog counts from its end
        self.last_sample_wall = self.clock()
        elapsed = time.perf_counter() - started
        self.compute_times.append(elapsed)
        self.max_compute = max(self.max_compute, elapsed)
        return out

    def _announce_start(self) -> None:
        motion = self.tracker.plan.at(self.tracker.last_t)
        if motion.kind == "hold":
            position = motion.reference.position
            self.log("info", f"holding {position * 1e3:.2f} mm (the contraction found)")
            self.submit(lambda: self._design_for(self.designer.design_point(
                self.settings, None, hold_at=position)))

    def _controller_at(self, point: float, settings=None):
        """Return the running controller if designed near ``point``, else a new design there."""
        settings = settings or self.settings
        if abs(point - self.controller.point) < DESIGN_STEP:
            return self.controller
        return self.designer.controller(settings, self.rate, point)

    def _design_for(self, point: float, start: float | None = None) -> None:
        """Install a feedback designed at ``point`` (m), fading in (off the sample path)."""
        controller = self._controller_at(point)
        if controller is self.controller:
            return
        with self.lock:
            self.tracker.install(feedback=controller.feedback, fade=FEEDBACK_HANDOVER,
                                 fade_start=start)
            self.controller = controller

    def _measure(self, stamp_ns: int) -> None:
        stamps = self._rate_stamps
        stamps.append(stamp_ns)
        if len(stamps) <= RATE_INTERVALS or (stamps[-1] - stamps[0]) * 1e-9 < RATE_WINDOW:
            return
        rate, regular = estimate_rate(stamps)
        self._rate_stamps = []
        # a window a stall's backlog filled can mislead: two in a row must agree
        estimates = self._rate_estimates
        estimates.append(rate)
        tolerance = self.settings.rate_tolerance
        agreed = len(estimates) >= 2 and abs(rate / estimates[-2] - 1.0) <= tolerance
        if not agreed and len(estimates) < RATE_TRIES:
            if len(estimates) >= 2:
                self.log("info", f"sample rate {rate:.4g} Hz measured, {estimates[-2]:.4g} Hz "
                         "the window before: measuring again")
            return
        if not agreed:
            rate = float(np.median(estimates))
            self.log("warning", "sample rate estimates disagree over "
                     f"{len(estimates)} windows ({', '.join(f'{r:.4g}' for r in estimates)} "
                     f"Hz): designing for their median, {rate:.4g} Hz")
        self.measured_rate = rate
        if regular < 0.5:
            self.log("warning", f"sample intervals are irregular ({regular:.0%} within "
                     f"{RATE_SPREAD:.0%} of a whole number of periods): designing for "
                     f"{rate:.4g} Hz")
        if abs(rate / self.rate - 1.0) <= self.settings.rate_tolerance:
            self.log("info", f"sample rate {rate:.4g} Hz measured: as designed "
                     f"({self.rate:.4g} Hz)")
        else:
            try:
                self._redesign(rate)
            except SettingError as exc:
                self.state = "refused"
                self.refusal = (f"samples arrive at {rate:.4g} Hz, not the {self.rate:.4g} Hz "
                                f"designed for, and no design fits: {exc}")
                self.log("error", f"refusing to track: {self.refusal}; holding the safe "
                         "setpoint (0 Pa)")
                return
            self.log("warning", f"sample rate {rate:.4g} Hz measured, not the configured "
                     f"sensor_rate {self.settings.sensor_rate:.4g} Hz: redesigned for "
                     f"{rate:.4g} Hz (latency {self.latency * 1e3:.1f} ms, {self.latency_source})")
        self.state = "running"

    def _redesign(self, rate: float) -> None:
        """Design the feedback (and the learning that depends on it) for ``rate`` Hz, once."""
        settings, tracker = self.settings, self.tracker
        controller = self.designer.controller(settings, rate, self.controller.point)
        target = tracker.plan.last
        if target.ilc is not None:
            target = self.designer.motion(settings, target.reference, target.start, controller,
                                          origin=target.origin)
        tracker.install(Plan(tracker.plan.motions[:-1] + (target,)), feedback=controller.feedback,
                        sample_period=1.0 / rate,
                        feedforward_lead=feedforward_lead(self.latency, rate))
        self.controller = controller
        self.rate = rate

    # --- the link ---------------------------------------------------------------
    def on_link(self, values: dict) -> None:
        """
        Take what a driver publishes of its link (``driver/link``: baud, link_latency, ...).

        The latency becomes the link's unless ``latency`` was set explicitly (a running
        tracker ramps its feedforward lead to it over ``blend_time``).
        """
        from pam_core.driver.codec import link_latency

        with self.lock:
            self.link = dict(values)
            latency = _number(values.get("link_latency"))
            if latency is None and _number(values.get("baud")) is not None:
                latency = link_latency(_number(values["baud"]))
            if latency is None or not (0.0 <= latency < 1.0):
                self.log("warning", f"driver/link without a usable latency: {values}")
                return
            if self.settings.explicit_latency is not None:
                self.log("info", f"link latency {latency * 1e3:.1f} ms (driver/link); keeping "
                         f"the latency parameter, {self.latency * 1e3:.1f} ms")
                return
            if self.latency_source == "driver/link" and math.isclose(latency, self.latency):
                return
            self.latency, self.latency_source = latency, "driver/link"
            self.tracker.install(feedforward_lead=feedforward_lead(latency, self.rate),
                                 fade=self.settings.blend_time)
            self.log("info", f"latency {latency * 1e3:.1f} ms from driver/link "
                     f"(baud {values.get('baud', '?')}): the feedforward leads by it")

    # --- the watchdog -----------------------------------------------------------
    def check(self) -> bool:
        """
        Run the watchdog; return True if the node should publish the safe setpoint now.

        No sample for ``watchdog_timeout``: the tracker stops integrating (it restarts
        softly when samples return) and the safe setpoint is commanded.
        """
        with self.lock:
            now = self.clock()
            timeout = self.settings.watchdog_timeout
            stale = self.last_sample_wall is None or now - self.last_sample_wall > timeout
            if self.state == "refused":
                return True
            if not stale:
                return False
            if self.state == "running" and self.tracker.running:
                self.state = "holding_safe"
                self.tracker.interrupt()
                self.log("error", f"no sample for {timeout:g} s: holding 0 Pa until samples "
                         "return")
                self._abort_trajectories(f"no sample for {timeout:g} s (the watchdog's safe "
                                         "hold): holding where the arm is when samples return")
            elif self.state == "measuring":
                self._rate_stamps = []     # a gap is not an interval of the rate
            return self.last_sample_wall is not None or now - self.started_wall > timeout

    @property
    def holding_safe(self) -> bool:
        """Return True while nothing but the safe setpoint is commanded."""
        return self.state in ("holding_safe", "refused") or not self.tracker.running

    # --- live settings ----------------------------------------------------------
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
        designer = self.designer
        with self.lock:
            plan, running, last_t = self.tracker.plan, self.tracker.running, self.tracker.last_t
            wall = self.last_sample_wall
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
            reference, _report = designer.reference(new, live=True)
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
        with self.lock:
            if self.tracker.plan is not plan:
                return False
            late = running and self.tracker.last_t is not None and self.tracker.last_t > start
            feedback = controller.feedback if controller is not self.controller else False
            self.tracker.install(new_plan if retarget else None, feedback=feedback,
                                 fade=new.blend_time, fade_start=start,
                                 measurement_offset=offset, dither=new.dither,
                                 lead_in=new.lead_in, settings=new)
            self.controller = controller
            self.settings = new
            if retarget:
                for goal in moving:
                    self._finish(goal, CANCELED, f"replaced by reference {new.reference}")
            what = self._plan_text(new_plan.last)
            self.changes_applied += 1
            self.last_change = what
        if retarget and running:
            self.log("info", f"blending into {what} over {new.blend_time:g} s"
                     + (" (began a sample late)" if late else ""))
        elif retarget:
            self.log("info", f"now {what}")
        return True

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

    @staticmethod
    def _plan_text(motion: Motion) -> str:
        if motion.kind == "trajectory":
            return f"trajectory {motion.goal.name}"
        if motion.kind in ("hold", "hold_here"):
            if motion.kind == "hold_here":
                return "hold (of the contraction found at the start)"
            return f"hold {motion.reference.position * 1e3:.2f} mm"
        return type(motion.reference).__name__.lower()

    # --- trajectories -------------------------------------------------------------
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
                with self.lock:
                    self.goals.append(goal)
                    self._finish(goal, ABORTED, str(exc), level="warning")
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

    def _try_trajectory(self, goal: Goal, request: TrajectoryRequest,
                        hint: float) -> tuple[bool, float]:
        """Build for the earliest start the build allows; install it; (installed, factor)."""
        designer = self.designer
        with self.lock:
            if self.state != "running" or not self.tracker.running:
                raise TrajectoryRejected("the tracker is not tracking (no samples yet, or the "
                                         "watchdog's safe hold): nothing to start from")
            plan, last_t, wall = self.tracker.plan, self.tracker.last_t, self.last_sample_wall
            start_ns, settings, controller = self.start_stamp_ns, self.settings, self.controller
        trajectory = validate(request, designer.reach, self.params.geometry, self.wall_ns())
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
                          settings.ilc_config(harmonics=harmonics, warmup_periods=0))
        self._learned[key] = ilc
        while len(self._learned) > LEARNED_KEPT:
            self._learned.popitem(last=False)
        return ilc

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

    # --- diagnostics --------------------------------------------------------------
    def diagnostic(self) -> tuple[int, str, dict]:
        """
        Return (level, message, values) of the tracker's status now.

        Also logs what changed in the learning since the last call.
        """
        with self.lock:
            return self._diagnostic()

    def _diagnostic(self) -> tuple[int, str, dict]:
        tracker = self.tracker
        now = self.clock()
        start, count = self._rate_window
        if now - start >= 0.5:
            self.loop_rate = (tracker.samples - count) / (now - start)
            self._rate_window = (now, tracker.samples)
        ilc = tracker.ilc
        if ilc is not None and ilc.status != self._ilc_status:
            self._ilc_status = ilc.status
            rms = ", ".join(f"{r * 1e3:.3f}" for r in ilc.period_rms[-6:])
            self.log("warning", f"ilc {ilc.status} (last periods' RMS error, mm: {rms})")
        if ilc is not None and len(ilc.period_rms) != self._ilc_periods:
            self._ilc_periods = len(ilc.period_rms)
            if ilc.period_rms:
                self.log("info", f"ilc period {self._ilc_periods}: "
                         f"{ilc.period_rms[-1] * 1e3:.3f} mm RMS measured")
        problems = self.problems()
        if self.state == "refused":
            level, message = ERROR, f"refused: {self.refusal}"
        elif self.state == "measuring":
            level = OK if self.last_sample_wall is not None else ERROR
            message = ("measuring the sample rate (0 Pa)" if self.last_sample_wall is not None
                       else "waiting for samples (0 Pa)")
        elif self.holding_safe:
            level, message = ERROR, "no samples: holding 0 Pa"
        elif ilc is not None and ilc.frozen:
            level, message = WARN, f"ilc {ilc.status}"
        elif problems and tracker.target.kind == "reference":
            level, message = WARN, f"tracking; reference: {problems[0]}"
        else:
            level, message = OK, "tracking"
        values = {
            "loop_rate": self.loop_rate,
            "samples": tracker.samples,
            "saturation_count": tracker.saturation_count,
            "rms_error": tracker.rms.value,
            "samples_rejected": self.rejected,
            "sample_gaps": tracker.gaps,
            "max_compute_time": self.max_compute,
            "compute_time_p50": _percentile(self.compute_times, 50),
            "compute_time_p99": _percentile(self.compute_times, 99),
            "design_rate": self.rate,
            "measured_rate": self.measured_rate if self.measured_rate is not None else -1.0,
            "latency": self.latency,
            "latency_source": self.latency_source,
            "aim": self._plan_text(tracker.target),
            "feedforward": self.settings.feedforward,
            "feedback": self.settings.feedback,
            "ilc": ilc.status if ilc is not None else "off",
            "reference_start_ns": self.start_stamp_ns if self.start_stamp_ns is not None else -1,
        }
        values.update(self._trajectory_values())
        return level, message, values


def _number(value) -> float | None:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None
