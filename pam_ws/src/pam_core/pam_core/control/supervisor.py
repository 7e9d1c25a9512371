"""
The tracker node's logic without ROS: samples in, setpoints out, supervised.

``TrackerSupervisor`` wraps a ``Tracker`` with what a node must add around it,
all testable without DDS (the node, ``pam_controller.tracker_node``, is
wiring: parameters, topics, threads). It is the coordinator: it holds the state
every job shares (the tracker, the running controller, the settings, the lock) and
answers the samples and the commands between them; each other job is a part of its
own module, mixed in:

- samples (here): checked (finite contraction, advancing stamp; the rest counted
  and warned), the tracker's time axis from the first answered sample's stamp;
  the commands between samples (``command_between``): ``commands_per_sample``
  setpoints per sample period, the answer and the rest between samples;
- the sample rate (``rate_measurement``): measured from the first samples' stamps
  until two windows agree; the feedback redesigned once (``redesign``) if it differs
  from ``sensor_rate`` by more than ``rate_tolerance``, logged; refused (safe
  setpoint, ERROR) if no design fits;
- the link (``link``): a driver's ``driver/link`` values give the latency the
  feedforward leads by, unless ``latency`` was set, and the commands the line
  carries, unless ``command_rate`` was set;
- the watchdog (``watchdog``): no sample for ``watchdog_timeout`` -> interrupt (no
  integration), the safe setpoint (0 Pa) until samples return, then a soft restart;
- live settings (``live_changes``): checked and built off the sample path,
  installed between two samples, blended in (``change_settings``);
- trajectories (``trajectories``): validated, interpolated from the desired state
  where they take over, checked for what the muscle can do (or slowed down) and
  learned from when repeated, all off the sample path; then followed, their goal
  statuses kept (``goals``: ACCEPTED, EXECUTING, SUCCEEDED, CANCELED, ABORTED, the
  last ``GOALS_KEPT``) and reported (``on_goals``) at every change;
- the diagnostic level, message and values, and the log lines they imply
  (``diagnostics``).

The parts share the coordinator's state rather than holding their own because every
one of them installs into the one tracker under the one lock, and reads the running
controller and settings another part may have just replaced.

Threads: every public method takes the supervisor's lock where it touches the
tracker, and the builds of a change run outside it, so a sample is never kept
waiting for more than an install.
"""
from __future__ import annotations

import math
import threading
import time
from collections import deque
from typing import Callable

from .design import Designer, commands_per_sample, feedforward_lead
from .diagnostics import Diagnostics
from .goals import GOALS_KEPT, Goal, GoalStatuses
from .link import LinkFollowing
from .live_changes import FIRST_BUILD_ESTIMATE, LiveChanges
from .motion import Motion, Plan
from .rate_measurement import RateMeasurement, RateMeter
from .redesign import Redesign
from .tracker import Tracker, TrackerOutput
from .tracker_settings import DEFAULT_LATENCY, TrackerSettings
from .trajectories import TrajectoryIntake
from .watchdog import Watchdog


class TrackerSupervisor(RateMeasurement, Redesign, LinkFollowing, Watchdog, LiveChanges,
                        TrajectoryIntake, GoalStatuses, Diagnostics):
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
        # setpoints/s allowed: the parameter's, else the link's once a driver says (None: one
        # per sample)
        self.command_rate_allowed = settings.explicit_command_rate
        self.command_rate_source = "parameter" if self.command_rate_allowed else "default"
        self.commands = commands_per_sample(self.command_rate_allowed, self.rate)
        self.controller = self.designer.controller(
            settings, self.rate, self.designer.design_point(settings, reference), self.commands)
        if reference is None:
            first = Motion(0.0, self.designer.rest(settings.offset, 0.0).last.reference,
                           self.designer.rest(settings.offset, 0.0).last.feedforward,
                           kind="hold_here")
        else:
            first = self.designer.motion(settings, reference, 0.0, self.controller)
        self.tracker = Tracker(
            Plan((first,)), self.controller.feedback, self.designer.valve, dither=settings.dither,
            feedforward_lead=feedforward_lead(self.latency, self.command_rate),
            measurement_offset=self.designer.measurement_offset(settings, reference),
            regulator=params.regulator, lead_in=settings.lead_in, sample_period=1.0 / self.rate,
            designer=self.designer, settings=settings, commands_per_sample=self.commands,
            input_delay=self.latency)
        self.state = "measuring"          # measuring -> running <-> holding_safe; or refused
        self.refusal = ""
        self.rate_meter = RateMeter(log)
        self.start_stamp_ns: int | None = None
        self.last_stamp_ns: int | None = None
        self.last_sample_wall: float | None = None
        self.started_wall = clock()
        self.rejected = 0
        self.last_rejection = ""
        self._init_diagnostics()
        self._build_estimate = FIRST_BUILD_ESTIMATE
        self.changes_applied = 0
        self.last_change = "none"
        self.goals: deque = deque(maxlen=GOALS_KEPT)
        self.on_goals: Callable[[list], None] = lambda goals: None
        self._executing: Goal | None = None
        self._init_trajectories()

    @property
    def command_rate(self) -> float:
        """Setpoints per second the tracker sends while it runs, Hz."""
        return self.commands * self.rate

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
            previous_wall = self.last_sample_wall
            try:
                return self._on_sample(stamp_ns, measured)
            except Exception as exc:   # noqa: BLE001 (no sample may end the sample thread)
                # not a valid sample: the watchdog counts from the last answered one, and the
                # tracker restarts softly from the next sample instead of going on half-stepped
                self.last_sample_wall = previous_wall
                if self.tracker.running:
                    self.tracker.interrupt()
                self._reject(f"could not be answered ({type(exc).__name__}: {exc})"[:300])
                return None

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
        resuming = self.state == "holding_safe" or not self.tracker.running
        t = (stamp_ns - self.start_stamp_ns) * 1e-9
        was_running = self.tracker.running
        out = self.tracker.step(t, measured)
        if resuming:   # said once a sample is answered: a sample that raises says nothing here
            self.state = "running"
            self.log("info", "samples arriving: tracking")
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

    # --- commands between samples ---------------------------------------------------
    def command_between(self, stamp_ns: int, index: int) -> tuple[int, TrackerOutput] | None:
        """
        Return (stamp ns, output) of the ``index``-th command after the sample ``stamp_ns``.

        Its stamp is the instant it stands for: the sample's stamp plus ``index`` command
        periods. None when it is not to be sent: a newer sample was answered, ``index``
        is beyond this period's commands, or the tracker is not running.
        """
        with self.lock:
            if (stamp_ns != self.last_stamp_ns or not 0 < index < self.commands
                    or self.state != "running" or not self.tracker.running):
                return None
            offset_ns = round(index * 1e9 / self.command_rate)
            t = (stamp_ns + offset_ns - self.start_stamp_ns) * 1e-9
            out = self.tracker.command(t)
            return None if out is None else (stamp_ns + offset_ns, out)
