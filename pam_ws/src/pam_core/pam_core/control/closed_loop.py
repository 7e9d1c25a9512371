"""
The tracker against the simulator's core in-process: faster than real time, no DDS.

Runs the very objects the nodes run: ``pam_core.sim.sim_core.SimCore`` (pam_model's
Plant behind the valve's tap quantisation and the Hall sensor's ADC and noise)
and ``pam_core.control.tracker.Tracker``. Each sensor period: take the sample,
let the tracker answer it, apply the setpoint after ``delay_steps`` physics
steps (the sample-to-setpoint latency of the real nodes), step on; with
``tracker.commands_per_sample`` > 1, command between samples as the node's
command timer does (``Tracker.command`` at whole command periods after the
sample, each taking effect ``delay_steps`` after it). With
``stalls`` the answering side is descheduled now and then, as the tracker
process is on a loaded host: the samples of a stall go unanswered and the
setpoint is held (``Stalls``' defaults follow the gaps measured on the real
nodes: see the host-timing rows in bench/results.md). With ``answers`` the
timing of a recorded node run is replayed instead: the samples it answered,
each setpoint taking effect when it arrived, the others unanswered. Used for
tuning (``pam_core.control.tuning``), the extended benchmark table and the
figures; the headline benchmark rows come from the real nodes.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from pam_core.driver import codec
from pam_core.sim.sim_core import SimCore, valve_with_limit
from pam_model.plant import Plant
from pam_model.sensor import HallSensor

from .design import line_command_rate


@dataclass(frozen=True)
class Stalls:
    """
    Random pauses of the tracker, seeded.

    Starts at ``rate`` per s (Poisson), exponential durations of mean
    ``mean_duration`` s, at most ``max_duration`` s.
    """

    rate: float = 4.0
    mean_duration: float = 0.03
    max_duration: float = 0.25
    seed: int = 11

    def schedule(self, duration: float) -> np.ndarray:
        """(start, end) rows of the stalls in [0, duration) s."""
        rng = np.random.default_rng(self.seed)
        count = int(duration * self.rate * 2 + 10)
        starts = np.cumsum(rng.exponential(1.0 / self.rate, size=count))
        starts = starts[starts < duration]
        lengths = np.minimum(rng.exponential(self.mean_duration, size=starts.size),
                             self.max_duration)
        return np.column_stack([starts, starts + lengths])


@dataclass(frozen=True)
class AnswerTimes:
    """
    The answer timing of a recorded run.

    The tracker answered the samples taken at ``stamps`` (s from the reference start,
    ascending) and each setpoint arrived ``delays`` s after its sample's stamp; every
    other sample went unanswered.
    """

    stamps: np.ndarray
    delays: np.ndarray

    def delay(self, t: float, sample_period: float) -> float | None:
        """Return the answer's delay to the sample taken at t (s), None if it went unanswered."""
        i = int(np.searchsorted(self.stamps, t - 0.5 * sample_period))
        if i < len(self.stamps) and abs(self.stamps[i] - t) < 0.5 * sample_period:
            return float(self.delays[i])
        return None


@dataclass(frozen=True)
class LinkTiming:
    """
    The serial rig's timing for ``run_closed_loop``: what the node sees at ``baud``.

    Frames at the line's frame rate (``sensor_rate``), ``LINK_PHYSICS_STEPS`` physics
    steps each; every command takes effect ``latency`` (``codec.link_latency``) after
    its time, rounded up to a physics step; ``command_rate``: the tracker's default on
    this link (``design.line_command_rate``).
    """

    baud: float
    sensor_rate: float
    physics_rate: float
    latency: float
    command_rate: float

    @property
    def delay_steps(self) -> int:
        return max(1, math.ceil(self.latency * self.physics_rate - 1e-9))


LINK_PHYSICS_STEPS = 18   # per frame: ~1 kHz physics at 9600 baud; divisible by 1, 2, 3, 6, 9


def link_timing(baud: float) -> LinkTiming:
    """Return the in-process model of the serial link's timing at ``baud`` (bit/s)."""
    rate = codec.line_frame_rate(baud)
    return LinkTiming(baud, rate, rate * LINK_PHYSICS_STEPS, codec.link_latency(baud),
                      line_command_rate(codec.command_time(baud)))


@dataclass
class ClosedLoopRun:
    """Time series of one run (s, m, Pa); ``truth`` is the noise-free contraction."""

    t: np.ndarray
    reference: np.ndarray
    truth: np.ndarray
    measured: np.ndarray
    setpoint: np.ndarray
    feedforward: np.ndarray
    feedback: np.ndarray
    learned: np.ndarray
    pressure: np.ndarray
    saturated: np.ndarray

    def rms_error(self, start: float = 0.0, end: float | None = None) -> float:
        """RMS of reference - truth over [start, end) s, m."""
        window = (self.t >= start) & (self.t < (self.t[-1] + 1.0 if end is None else end))
        return float(np.sqrt(np.mean((self.reference[window] - self.truth[window]) ** 2)))

    def period_rms(self, period: float) -> np.ndarray:
        """RMS error of each complete period, m."""
        count = int(self.t[-1] // period)
        return np.array([self.rms_error(k * period, (k + 1) * period) for k in range(count)])


def run_closed_loop(plant_params, tracker, duration: float, sensor_rate: float = 500.0,
                    physics_rate: float = 1000.0, sensor_noise: float = 0.0, seed: int = 1,
                    payload: float = 0.0, initial_pressure: float = 0.0, delay_steps: int = 1,
                    stalls: Stalls | None = None,
                    answers: AnswerTimes | None = None) -> ClosedLoopRun:
    """
    Run ``tracker`` on the simulated rig for ``duration`` s (see the module docstring).

    Parameters
    ----------
    plant_params : RigParams
        The plant's parameters (may differ from the tracker's model).
    tracker : Tracker
        What answers the samples.
    duration : float
        Simulated time, s.
    sensor_rate, physics_rate : float
        Hz; physics_rate must be a multiple of sensor_rate.
    sensor_noise : float
        Hall voltage noise std, V (the sim's ``sensor_noise``).
    seed : int
        Of the sensor noise.
    payload : float
        In the hand, kg.
    initial_pressure : float
        The plant's pressure at rest at the start, Pa.
    delay_steps : int
        Physics steps between a command and its setpoint taking effect (the answer's from
        its sample, a command between samples from its time).
    stalls : Stalls, optional
        Pauses of the tracker (unanswered samples, held setpoint).
    answers : AnswerTimes, optional
        A recorded run's timing (instead of ``delay_steps`` and ``stalls``): each answered
        sample's setpoint takes effect at the first physics step at or after its arrival
        (at least one step after the sample), in arrival order.

    """
    ratio = int(round(physics_rate / sensor_rate))
    if ratio < 1 or abs(ratio * sensor_rate - physics_rate) > 1e-6 * physics_rate:
        raise ValueError(f"physics_rate {physics_rate} Hz must be a multiple of sensor_rate "
                         f"{sensor_rate} Hz")
    if delay_steps < 0:
        raise ValueError(f"delay_steps must be >= 0, got {delay_steps}")
    commands = tracker.commands_per_sample
    if ratio % commands:
        raise ValueError(f"{commands} commands per sample need physics steps per sample "
                         f"({ratio}) divisible by {commands}")
    between = ratio // commands    # physics steps from one command to the next
    valve = valve_with_limit(plant_params.valve, tracker.max_pressure)
    core = SimCore(Plant(plant_params, initial_pressure=initial_pressure, payload=payload), valve,
                   HallSensor(plant_params.hall, noise_std=sensor_noise, seed=seed),
                   plant_params.geometry,
                   1.0 / physics_rate, initial_pressure)
    samples = int(round(duration * sensor_rate))
    rows = np.empty((samples, 10))
    t0 = None
    pauses = stalls.schedule(duration) if stalls is not None else np.empty((0, 2))
    pause, out = 0, None
    steps, pending = 0, deque()      # physics steps taken; (step, setpoint) to submit at that step
    physics_dt = 1.0 / physics_rate

    def step_physics(count: int) -> None:
        nonlocal steps
        for _ in range(count):
            core.step()
            steps += 1
            while pending and pending[0][0] <= steps:
                core.submit_setpoint(pending.popleft()[1])

    def send(setpoint: float, lag: int) -> None:
        due = max(steps + lag, pending[-1][0] if pending else 0)   # setpoints arrive in order
        pending.append((due, setpoint))
        if due <= steps:
            core.submit_setpoint(pending.popleft()[1])

    for k in range(samples):
        step_physics(1)      # the sim steps, then samples, at each sensor tick
        sample = core.sample()
        t0 = sample.sim_time if t0 is None else t0
        t = sample.sim_time - t0
        if answers is not None:
            delay = answers.delay(t, 1.0 / sensor_rate)
            answered = out is None or delay is not None
            lag = delay_steps if delay is None else max(1, math.ceil(delay / physics_dt - 1e-9))
        else:
            while pause < len(pauses) and pauses[pause, 1] <= t:
                pause += 1
            answered = out is None or not (pause < len(pauses) and pauses[pause, 0] <= t)
            lag = delay_steps
        if answered:
            out = tracker.step(t, sample.contraction)
            send(out.setpoint, lag)
        for j in range(1, commands):       # the node's commands between samples
            step_physics(between)
            command = tracker.command(t + j * between * physics_dt) if answered else None
            if command is not None:
                send(command.setpoint, lag)
        step_physics(between - 1)
        rows[k] = (t, out.reference, sample.true_contraction, sample.contraction, out.setpoint,
                   out.feedforward, out.feedback, out.learned, sample.pressure, out.saturated)
    c = rows.T
    return ClosedLoopRun(c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8], c[9].astype(bool))
