"""
Tuning procedures, run on the in-process closed loop (``pam_core.control.closed_loop``).

PID baseline (``tune_pid``): a logarithmic grid search over (kp, ki, kd) with the
PID alone (no feedforward: the classic baseline), on the default reference
(1 Hz sine, 1-3 cm), the default rig, the sim's sensor noise and ADC, scored by
the RMS error on ground truth after ``settle`` s; unstable or saturating
candidates score by their (large) error like any other. The best grid point is
then refined by a second grid at a third of the spacing around it. The default
gains (``TrackerSettings.pid_kp``, ``pid_ki``, ``pid_kd``) came from::

    scripts/in-ws python -m pam_core.control.tuning

Run time ~1-2 min on the 2-core host.
"""
from __future__ import annotations

import itertools
import math
import sys

import numpy as np

from pam_model.params import load_params

from .closed_loop import run_closed_loop
from .pid import PidGains
from .tracker import TrackerSettings, build_tracker


def score_pid(params, gains, duration: float = 4.0, settle: float = 2.0,
              sensor_noise: float = 0.003) -> float:
    """Steady RMS tracking error (m) of a PID-only tracker on the in-process rig."""
    settings = TrackerSettings(reference="sine", feedforward="none", feedback="pid",
                               pid_kp=gains.kp, pid_ki=gains.ki, pid_kd=gains.kd)
    tracker = build_tracker(settings, params)
    run = run_closed_loop(params, tracker, duration, sensor_noise=sensor_noise)
    rms = run.rms_error(settle)
    return rms if math.isfinite(rms) else math.inf


def tune_pid(params, kp_grid=None, ki_grid=None, kd_grid=None, log=print):
    """Grid search then a finer grid around the best point; returns (PidGains, rms m)."""
    kp_grid = kp_grid if kp_grid is not None else np.geomspace(2e6, 2e8, 5)
    ki_grid = ki_grid if ki_grid is not None else np.geomspace(1e7, 1e9, 5)
    if kd_grid is None:
        kd_grid = np.concatenate([[0.0], np.geomspace(1e4, 1e6, 3)])
    best = (math.inf, None)
    for kp, ki, kd in itertools.product(kp_grid, ki_grid, kd_grid):
        gains = PidGains(kp=float(kp), ki=float(ki), kd=float(kd))
        rms = score_pid(params, gains)
        log(f"kp {kp:.3g} ki {ki:.3g} kd {kd:.3g}: {rms * 1e3:.4f} mm")
        if rms < best[0]:
            best = (rms, gains)
    g = best[1]
    ratio = 10 ** (1 / 3)
    around = itertools.product((g.kp / ratio, g.kp, g.kp * ratio),
                               (g.ki / ratio, g.ki, g.ki * ratio),
                               (g.kd / ratio, g.kd, g.kd * ratio) if g.kd > 0 else (0.0,))
    for kp, ki, kd in around:
        gains = PidGains(kp=float(kp), ki=float(ki), kd=float(kd))
        rms = score_pid(params, gains)
        log(f"refine kp {kp:.3g} ki {ki:.3g} kd {kd:.3g}: {rms * 1e3:.4f} mm")
        if rms < best[0]:
            best = (rms, gains)
    return best[1], best[0]


def main(argv=None) -> int:
    gains, rms = tune_pid(load_params())
    print(f"best: kp={gains.kp:.4g} ki={gains.ki:.4g} kd={gains.kd:.4g}: {rms * 1e3:.4f} mm RMS")
    return 0


if __name__ == "__main__":
    sys.exit(main())
