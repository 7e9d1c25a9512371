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


def write_plots(result, recordings, out_dir: Path) -> list[Path]:
    """Write the three figures into ``out_dir`` (created); returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pam_model.identification import simulate_recording

    out_dir.mkdir(parents=True, exist_ok=True)
    fitted, base = result.params, result.base
    dead, zero = result.dead_time, result.sensor_zero

    def runs(rec, start, end):
        return (
            simulate_recording(fitted, rec, start, end, dead, zero, base=base),
            simulate_recording(base, rec, start, end, base=base),
        )

    paths = []
    # static map per load
    fig, axes = plt.subplots(
        1, len(recordings), figsize=(6.0 * len(recordings), 4.5), squeeze=False
    )
    for ax, rec in zip(axes[0], recordings):
        for k, (start, end) in enumerate(_ramp_parts(rec)):
            fit_run, default_run = runs(rec, start, end)
            label = k == 0
            ax.plot(
                fit_run.pressure / 1e5,
                fit_run.measured * 1e3,
                ".",
                ms=1.5,
                color="0.55",
                label="measured" if label else None,
            )
            ax.plot(
                fit_run.pressure / 1e5,
                fit_run.predicted * 1e3,
                "-",
                lw=1.0,
                color="C0",
                label="fitted" if label else None,
            )
            ax.plot(
                default_run.pressure / 1e5,
                default_run.predicted * 1e3,
                "--",
                lw=1.0,
                color="C3",
                label="default" if label else None,
            )
        ax.set_xlabel("muscle pressure (simulated), bar")
        ax.set_ylabel("contraction, mm")
        ax.set_title(f"static map, payload {rec.payload:g} kg")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left")
    fig.tight_layout()
    paths.append(out_dir / "static_map.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    # a step
    rec = recordings[0]
    start, end = _largest_step(rec)
    fit_run, default_run = runs(rec, start, end)
    fig, (ax, axp) = plt.subplots(2, 1, figsize=(8.0, 6.0), sharex=True)
    ax.plot(fit_run.t, fit_run.measured * 1e3, ".", ms=2, color="0.55", label="measured")
    ax.plot(fit_run.t, fit_run.predicted * 1e3, "-", color="C0", label="fitted")
    ax.plot(default_run.t, default_run.predicted * 1e3, "--", color="C3", label="default")
    ax.set_ylabel("contraction, mm")
    ax.set_title(f"largest step ({rec.name})")
    ax.legend()
    ax.grid(alpha=0.3)
    axp.step(
        fit_run.t, fit_run.command / 1e5, where="post", color="0.3", label="setpoint (delayed)"
    )
    axp.plot(fit_run.t, fit_run.pressure / 1e5, color="C0", label="pressure, fitted")
    axp.plot(
        default_run.t, default_run.pressure / 1e5, "--", color="C3", label="pressure, default"
    )
    axp.set_xlabel("time, s")
    axp.set_ylabel("bar")
    axp.legend()
    axp.grid(alpha=0.3)
    fig.tight_layout()
    paths.append(out_dir / "step.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    # held-out part
    start, end = rec.held_out
    fit_run, default_run = runs(rec, start, end)
    fig, (ax, axe) = plt.subplots(2, 1, figsize=(10.0, 6.0), sharex=True)
    ax.plot(fit_run.t, fit_run.measured * 1e3, ".", ms=1.5, color="0.55", label="measured")
    ax.plot(
        fit_run.t,
        fit_run.predicted * 1e3,
        "-",
        lw=1.0,
        color="C0",
        label=f"fitted (RMS {fit_run.rms * 1e3:.3f} mm)",
    )
    ax.plot(
        default_run.t,
        default_run.predicted * 1e3,
        "--",
        lw=1.0,
        color="C3",
        label=f"default (RMS {default_run.rms * 1e3:.3f} mm)",
    )
    ax.set_ylabel("contraction, mm")
    ax.set_title(f"held-out part, free-run simulation ({rec.name})")
    ax.legend()
    ax.grid(alpha=0.3)
    axe.plot(
        fit_run.t,
        (fit_run.predicted - fit_run.measured) * 1e3,
        lw=0.8,
        color="C0",
        label="fitted - measured",
    )
    axe.axhline(result.noise_floor * 1e3, color="0.5", ls=":", label="noise floor")
    axe.axhline(-result.noise_floor * 1e3, color="0.5", ls=":")
    axe.set_xlabel("time, s")
    axe.set_ylabel("error, mm")
    axe.legend()
    axe.grid(alpha=0.3)
    fig.tight_layout()
    paths.append(out_dir / "held_out.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths
