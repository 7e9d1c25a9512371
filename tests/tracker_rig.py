"""
The tracker's supervisor closing the loop on the in-process plant, for the unit tests.

``Rig`` steps ``pam_core.sim.sim_core.SimCore`` (pam_model's plant, the valve's taps, the Hall
sensor's ADC and noise) and feeds each sample to a ``TrackerSupervisor`` with a clock the test
moves, as the node would, without DDS.
"""
from __future__ import annotations

import numpy as np

from pam_core.control.supervisor import TrackerSupervisor
from pam_core.control.tracker_settings import TrackerSettings
from pam_model.params import load_params
from pam_model.plant import Plant
from pam_model.sensor import HallSensor
from pam_core.sim.sim_core import SimCore, valve_with_limit

P = load_params()
EPOCH = 1_800_000_000 * 10 ** 9     # ns: sample stamps are wall-clock times


class Clock:
    """A monotonic clock the test moves."""

    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


class Rig:
    """The supervisor closing the loop on the in-process plant (pam_core.sim.sim_core)."""

    def __init__(self, settings: TrackerSettings, rate: float = 500.0, noise: float = 0.003,
                 model=None):
        self.logs: list[tuple[str, str]] = []
        self.clock = Clock()
        # the tracker's model may differ from the plant (a mismatch study); the plant is P
        self.supervisor = TrackerSupervisor(settings, P if model is None else model, self.log,
                                            clock=self.clock, wall_ns=self.wall_ns)
        self.rate = rate
        self.ratio = int(round(1000.0 / rate)) if rate >= 100.0 else 1
        physics = rate * self.ratio
        self.core = SimCore(Plant(P), valve_with_limit(P.valve, 6e5),
                            HallSensor(P.hall, noise_std=noise, seed=4), P.geometry,
                            1.0 / physics, 0.0)
        self.k = 0
        self.outputs: list = []     # (sample time s, TrackerOutput or None, true contraction m)

    def wall_ns(self) -> int:
        """Return the wall time of the last sample, ns (what the supervisor's stamps count in)."""
        return EPOCH + round(self.k * 1e9 / self.rate)

    def log(self, level, text):
        self.logs.append((level, text))

    def said(self, words: str) -> bool:
        return any(words in text for _, text in self.logs)

    def run(self, duration: float):
        for _ in range(int(round(duration * self.rate))):
            for _ in range(self.ratio):
                self.core.step()
            sample = self.core.sample()
            self.k += 1
            self.clock.now += 1.0 / self.rate
            stamp = EPOCH + round(self.k * 1e9 / self.rate)
            out = self.supervisor.on_sample(stamp, sample.contraction)
            if out is not None:
                self.core.submit_setpoint(out.setpoint)
            self.outputs.append((self.k / self.rate, out, sample.true_contraction))
        return self

    def settle(self, duration: float):
        """Step the plant alone (no samples reach the tracker)."""
        for _ in range(int(round(duration * self.rate * self.ratio))):
            self.core.step()
        return self

    def answered(self, since: float = 0.0):
        return [(t, out, truth) for t, out, truth in self.outputs
                if out is not None and t >= since]

    def series(self, field: str, since: float = 0.0) -> np.ndarray:
        return np.array([getattr(out, field) for _, out, _ in self.answered(since)])


def steps(values: np.ndarray) -> float:
    """Return the largest sample-to-sample step of a series."""
    return float(np.max(np.abs(np.diff(values))))
