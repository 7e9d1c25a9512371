"""
Figures of `pam identify fit --plot DIR`: measured against the fitted (and the default) model.

- ``static_map.png``: contraction against the simulated muscle pressure over the
  quasi-static ramps (or every quasi-static sample), one panel per recording (load);
- ``step.png``: the largest setpoint step of the training part;
- ``held_out.png``: the held-out part, free-run simulation, and the error.

Every curve is a free-run simulation (``pam_model.identification.simulate_recording``)
of the recorded setpoints.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from pam_model.identification import simulate_recording

RAMP_KINDS = ("ramp",)


def _ramp_parts(rec) -> list[tuple[float, float]]:
    parts = [(start, end) for _, kind, start, end in rec.segments if kind in RAMP_KINDS]
    if parts:
        return parts
    start, end = rec.held_out
    return [(rec.t[0], start)]


def _largest_step(rec) -> tuple[float, float]:
    """(start, end) s around the largest setpoint jump outside the held-out part."""
    t, u = rec.command_t, rec.command
    jumps = np.abs(np.diff(u))
    train = (t[1:] < rec.held_out[0]) | (t[1:] >= rec.held_out[1])
    jumps = np.where(train, jumps, 0.0)
    i = int(np.argmax(jumps)) + 1
    return float(t[i] - 0.3), float(t[i] + 1.2)


def _curves(ax, fit_run, default_run, x="t", labels=True, ms=1.5, fit_label="fitted",
            default_label="default") -> None:
    """Plot measured (dots), fitted (line) and default (dashed) contraction, mm, against ``x``."""
    def along(run):
        return run.t if x == "t" else run.pressure / 1e5

    ax.plot(along(fit_run), fit_run.measured * 1e3, ".", ms=ms, color="0.55",
            label="measured" if labels else None)
    ax.plot(along(fit_run), fit_run.predicted * 1e3, "-", lw=1.0, color="C0",
            label=fit_label if labels else None)
    ax.plot(along(default_run), default_run.predicted * 1e3, "--", lw=1.0, color="C3",
            label=default_label if labels else None)


def _finish(ax, ylabel: str, title: str | None = None) -> None:
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.legend()
    ax.grid(alpha=0.3)


def write_plots(result, recordings, out_dir: Path) -> list[Path]:
    """Write the three figures into ``out_dir`` (created); returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    fitted, base = result.params, result.base
    dead, zero = result.dead_time, result.sensor_zero
    paths = []

    def runs(rec, start, end):
        return (simulate_recording(fitted, rec, start, end, dead, zero, base=base),
                simulate_recording(base, rec, start, end, base=base))

    def save(fig, name: str) -> None:
        fig.tight_layout()
        paths.append(out_dir / name)
        fig.savefig(paths[-1], dpi=110)

    # static map per load
    fig = Figure(figsize=(6.0 * len(recordings), 4.5))
    axes = fig.subplots(1, len(recordings), squeeze=False)
    for ax, rec in zip(axes[0], recordings):
        for k, (start, end) in enumerate(_ramp_parts(rec)):
            _curves(ax, *runs(rec, start, end), x="pressure", labels=k == 0)
        ax.set_xlabel("muscle pressure (simulated), bar")
        _finish(ax, "contraction, mm", f"static map, payload {rec.payload:g} kg")
        ax.legend(loc="upper left")
    save(fig, "static_map.png")

    # a step
    rec = recordings[0]
    fit_run, default_run = runs(rec, *_largest_step(rec))
    fig = Figure(figsize=(8.0, 6.0))
    ax, axp = fig.subplots(2, 1, sharex=True)
    _curves(ax, fit_run, default_run, ms=2)
    _finish(ax, "contraction, mm", f"largest step ({rec.name})")
    axp.step(fit_run.t, fit_run.command / 1e5, where="post", color="0.3",
             label="setpoint (delayed)")
    axp.plot(fit_run.t, fit_run.pressure / 1e5, color="C0", label="pressure, fitted")
    axp.plot(default_run.t, default_run.pressure / 1e5, "--", color="C3",
             label="pressure, default")
    axp.set_xlabel("time, s")
    _finish(axp, "bar")
    save(fig, "step.png")

    # held-out part
    fit_run, default_run = runs(rec, *rec.held_out)
    fig = Figure(figsize=(10.0, 6.0))
    ax, axe = fig.subplots(2, 1, sharex=True)
    _curves(ax, fit_run, default_run, fit_label=f"fitted (RMS {fit_run.rms * 1e3:.3f} mm)",
            default_label=f"default (RMS {default_run.rms * 1e3:.3f} mm)")
    _finish(ax, "contraction, mm", f"held-out part, free-run simulation ({rec.name})")
    axe.plot(fit_run.t, (fit_run.predicted - fit_run.measured) * 1e3, lw=0.8, color="C0",
             label="fitted - measured")
    axe.axhline(result.noise_floor * 1e3, color="0.5", ls=":", label="noise floor")
    axe.axhline(-result.noise_floor * 1e3, color="0.5", ls=":")
    axe.set_xlabel("time, s")
    _finish(axe, "error, mm")
    save(fig, "held_out.png")
    return paths
