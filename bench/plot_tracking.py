"""Figures like the thesis's 6.1-6.9, for the physical plant: desired vs achieved, pressure, error.

In-process runs (``pam_core.control.closed_loop``: the sim's core, 3 mV sensor
noise, ADC, valve lag/slew, hysteresis) of each mode on each reference; one
PNG per reference under ``bench/figures/``::

    scripts/in-ws python bench/plot_tracking.py [--quick]
"""
from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from pam_core.control.closed_loop import run_closed_loop
from pam_core.control.tracker import TrackerSettings, build_tracker
from pam_model.params import load_params

sys.path.insert(0, str(Path(__file__).resolve().parent))

FIGURES = Path(__file__).resolve().parent / "figures"
MODES = {"ours (FF + state FB)": {}, "ours + ILC": {"ilc": True},
         "PID": {"feedforward": "none", "feedback": "pid"},
         "thesis IBC (saturated)": {"feedforward": "thesis", "feedback": "none"}}
REFERENCES = {"sine_1hz": {"reference": "sine", "period": 1.0},
              "triangle_2s": {"reference": "triangle", "period": 2.0},
              "sine_2hz": {"reference": "sine", "period": 0.5},
              "smooth_steps_4s": {"reference": "smooth_steps", "period": 4.0}}


def runs_for(reference: dict, periods: int):
    p = load_params()
    out = {}
    for label, mode in MODES.items():
        settings = TrackerSettings(feasibility="warn", **reference, **mode)
        tracker = build_tracker(settings, p)
        out[label] = run_closed_loop(p, tracker, periods * settings.period, sensor_noise=0.003)
    return out


def plot(name: str, runs: dict, show_from: float, show_to: float) -> Path:
    fig, axes = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
    first = next(iter(runs.values()))
    window = (first.t >= show_from) & (first.t <= show_to)
    axes[0].plot(first.t[window], first.reference[window] * 1e3, "k--", lw=2, label="desired")
    for label, run in runs.items():
        w = (run.t >= show_from) & (run.t <= show_to)
        rms = run.rms_error(show_from, show_to) * 1e3
        axes[0].plot(run.t[w], run.truth[w] * 1e3, lw=1, label=f"{label}: {rms:.3f} mm RMS")
        axes[1].plot(run.t[w], run.pressure[w] / 1e5, lw=1, label=label)
        axes[2].plot(run.t[w], (run.reference[w] - run.truth[w]) * 1e3, lw=1, label=label)
    axes[0].set_ylabel("contraction (mm)")
    axes[1].set_ylabel("muscle pressure (bar)")
    axes[2].set_ylabel("error, desired - achieved (mm)")
    axes[2].set_ylim(-1.0, 1.0)
    axes[2].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    fig.suptitle(f"{name}: in-process rig (3 mV noise, ADC, valve lag + slew, hysteresis), ground truth")
    fig.tight_layout()
    FIGURES.mkdir(exist_ok=True)
    path = FIGURES / f"tracking_{name}.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    quick = "--quick" in (argv if argv is not None else sys.argv[1:])
    names = ["sine_1hz"] if quick else list(REFERENCES)
    for name in names:
        reference = REFERENCES[name]
        periods = 12
        runs = runs_for(reference, periods)
        period = reference["period"]
        print(plot(name, runs, (periods - 2) * period, periods * period))
    return 0


if __name__ == "__main__":
    sys.exit(main())
