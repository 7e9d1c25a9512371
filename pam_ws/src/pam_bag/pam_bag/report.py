"""
`pam report FILE.mcap [-o FILE.png] [--settle S]`: desired vs achieved contraction of a recording.

Three panels on one time axis (s from the first reference sample, by log time):

1. contraction: ``/tracker/reference`` against the achieved contraction, taken
   from the first topic present of ``/sim/joint_states`` (ground truth, joint
   ``muscle``), ``/joint_states`` (joint ``muscle``), ``/muscle/contraction``;
2. pressure: ``/muscle/pressure_setpoint`` with its ``/tracker/feedforward`` and
   ``/tracker/feedback`` parts (and ``/muscle/pressure`` when recorded), in bar;
3. tracking error: reference minus achieved, the achieved contraction linearly
   interpolated at each reference time.

The title gives RMS and max |error| over the steady state, i.e. reference
samples later than ``--settle`` seconds (default 2 s) after the first one, so the
start-up transient does not dominate. Messages are decoded with Foxglove's
``mcap_ros2`` decoder. A recording without a reference or an achieved
contraction is an error that names the topics it has.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pam_bag.reading import BagError, BagStream

REFERENCE_TOPIC = "/tracker/reference"
ACHIEVED_TOPICS = ("/sim/joint_states", "/joint_states", "/muscle/contraction")
PRESSURE_TOPICS = ("/muscle/pressure_setpoint", "/tracker/feedforward", "/tracker/feedback",
                   "/muscle/pressure")
MUSCLE_JOINT = "muscle"
PA_PER_BAR = 1e5  # display only: topics are in Pa
DEFAULT_SETTLE = 2.0


class ReportError(ValueError):
    """The recording lacks what the report needs (the message says what it has)."""


@dataclass
class Series:
    """One signal: log times (ns) and values (SI)."""

    topic: str
    t_ns: np.ndarray
    values: np.ndarray

    def __len__(self):
        return len(self.t_ns)


@dataclass
class RunSeries:
    reference: Series
    achieved: Series
    pressures: dict[str, Series] = field(default_factory=dict)
    topics_in_file: list[str] = field(default_factory=list)
    truncated: bool = False


@dataclass(frozen=True)
class TrackingMetrics:
    rms_error: float     # m
    max_error: float     # m
    samples: int         # reference samples in the steady-state window
    settle: float        # s


def _value_of(topic: str, msg) -> float | None:
    """Return the scalar a report topic carries, SI; None for a JointState without the muscle."""
    if topic in ("/sim/joint_states", "/joint_states"):
        names = list(msg.name)
        if MUSCLE_JOINT not in names:
            return None
        index = names.index(MUSCLE_JOINT)
        return float(msg.position[index]) if index < len(msg.position) else None
    if hasattr(msg, "fluid_pressure"):
        return float(msg.fluid_pressure)
    return float(msg.data)


def load_run(path) -> RunSeries:
    """
    Load the reference, achieved contraction and pressures of a recording.

    Raises
    ------
    BagError
        When the file cannot be read.
    ReportError
        When the reference or every achieved-contraction topic is missing or empty.

    """
    from mcap_ros2.decoder import DecoderFactory

    wanted = {REFERENCE_TOPIC, *ACHIEVED_TOPICS, *PRESSURE_TOPICS}
    stream = BagStream(path, topics=wanted)
    factory = DecoderFactory()
    decoders = {}
    samples: dict[str, tuple[list[int], list[float]]] = {}
    for message in stream:
        decode = decoders.get(message.channel.id)
        if decode is None:
            decode = factory.decoder_for(message.channel.message_encoding, message.schema)
            if decode is None:
                raise ReportError(f"{path}: cannot decode {message.topic} "
                                  f"(encoding {message.channel.message_encoding!r}, "
                                  f"schema {message.type_name!r})")
            decoders[message.channel.id] = decode
        value = _value_of(message.topic, decode(message.data))
        if value is None:
            continue
        times, values = samples.setdefault(message.topic, ([], []))
        times.append(message.log_time)
        values.append(value)
    in_file = sorted(c.topic for c in stream.channels.values())
    series = {topic: Series(topic, np.asarray(t, dtype=np.int64), np.asarray(v, dtype=float))
              for topic, (t, v) in samples.items()}
    missing = []
    if REFERENCE_TOPIC not in series:
        missing.append(REFERENCE_TOPIC)
    achieved = next((series[t] for t in ACHIEVED_TOPICS if t in series), None)
    if achieved is None:
        missing.append(" or ".join(ACHIEVED_TOPICS))
    if missing:
        raise ReportError(f"{path}: no messages on {', '.join(missing)}; "
                          f"the recording has: {', '.join(in_file) or 'no topics'}")
    pressures = {t: series[t] for t in PRESSURE_TOPICS if t in series}
    return RunSeries(series[REFERENCE_TOPIC], achieved, pressures, in_file, stream.truncated)


def tracking_error(run: RunSeries) -> tuple[np.ndarray, np.ndarray]:
    """
    Compute the tracking error where the achieved signal covers the reference's time.

    Returns ``(reference times ns, reference - achieved)``.
    """
    ref, ach = run.reference, run.achieved
    order = np.argsort(ach.t_ns, kind="stable")
    ach_t, ach_v = ach.t_ns[order], ach.values[order]
    inside = (ref.t_ns >= ach_t[0]) & (ref.t_ns <= ach_t[-1])
    t = ref.t_ns[inside]
    # Interpolate in float seconds from the first sample: epoch ns lose precision as float.
    achieved_at_ref = np.interp((t - ach_t[0]) / 1e9, (ach_t - ach_t[0]) / 1e9, ach_v)
    return t, ref.values[inside] - achieved_at_ref


def tracking_metrics(run: RunSeries, settle: float = DEFAULT_SETTLE) -> TrackingMetrics:
    """
    Compute RMS and max |error| over reference samples later than ``settle`` s after the first.

    Raises
    ------
    ReportError
        When no reference sample lies in the steady-state window.

    """
    t, error = tracking_error(run)
    start = run.reference.t_ns.min()
    steady = error[t >= start + int(settle * 1e9)]
    if steady.size == 0:
        covered = (run.reference.t_ns.max() - start) / 1e9
        raise ReportError(f"no reference sample after the settle time of {settle} s "
                          f"(the recording covers {covered:.2f} s)")
    return TrackingMetrics(float(np.sqrt(np.mean(steady ** 2))), float(np.max(np.abs(steady))),
                           int(steady.size), settle)


def plot_run(run: RunSeries, metrics: TrackingMetrics, out_path, title: str = "") -> Path:
    """Write the three-panel PNG; returns its path."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = run.reference.t_ns.min()

    def seconds(series_t):
        return (series_t - t0) / 1e9

    fig, (ax_x, ax_p, ax_e) = plt.subplots(3, 1, sharex=True, figsize=(10, 8))
    ax_x.plot(seconds(run.reference.t_ns), run.reference.values * 1e3,
              label=f"reference {run.reference.topic}")
    ax_x.plot(seconds(run.achieved.t_ns), run.achieved.values * 1e3,
              label=f"achieved {run.achieved.topic}")
    ax_x.set_ylabel("contraction (mm)")
    ax_x.legend(loc="best", fontsize="small")
    if run.pressures:
        for topic, series in run.pressures.items():
            ax_p.plot(seconds(series.t_ns), series.values / PA_PER_BAR, label=topic)
        ax_p.legend(loc="best", fontsize="small")
    else:
        ax_p.text(0.5, 0.5, "no pressure topics recorded", ha="center", va="center",
                  transform=ax_p.transAxes)
    ax_p.set_ylabel("pressure (bar)")
    t_err, error = tracking_error(run)
    ax_e.plot(seconds(t_err), error * 1e3, label="reference - achieved")
    ax_e.axvline(metrics.settle, color="grey", linestyle="--",
                 label=f"settle {metrics.settle:g} s")
    ax_e.set_ylabel("error (mm)")
    ax_e.set_xlabel("time (s)")
    ax_e.legend(loc="best", fontsize="small")
    for ax in (ax_x, ax_p, ax_e):
        ax.grid(True, alpha=0.3)
        ax.ticklabel_format(axis="y", useOffset=False)  # mm as mm, not "1e-12 + 1.0"
    fig.suptitle(f"{title + ': ' if title else ''}RMS error {metrics.rms_error * 1e3:.3f} mm, "
                 f"max |error| {metrics.max_error * 1e3:.3f} mm (after {metrics.settle:g} s)")
    fig.tight_layout()
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=100)
    plt.close(fig)
    return out_path


def write_report(path, out_path=None,
                 settle: float = DEFAULT_SETTLE) -> tuple[Path, TrackingMetrics]:
    """Load, measure and plot one recording; the PNG defaults to FILE with ``.png``."""
    run = load_run(path)
    metrics = tracking_metrics(run, settle)
    out = Path(out_path) if out_path else Path(path).with_suffix(".png")
    return plot_run(run, metrics, out, title=Path(path).name), metrics


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="pam report",
                                     description=__doc__.strip().splitlines()[0])
    parser.add_argument("file", help="a recording (.mcap)")
    parser.add_argument("-o", "--output", help="PNG to write (default: FILE with .png)")
    parser.add_argument("--settle", type=float, default=DEFAULT_SETTLE, metavar="S",
                        help="ignore the first S s of the reference in RMS/max "
                             f"(default {DEFAULT_SETTLE:g})")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if args.settle < 0:
        parser.error("--settle must not be negative")
    try:
        out, metrics = write_report(args.file, args.output, args.settle)
    except (BagError, ReportError) as exc:
        print(f"pam report: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {out}")
    print(f"RMS error {metrics.rms_error * 1e3:.3f} mm, "
          f"max |error| {metrics.max_error * 1e3:.3f} mm "
          f"over {metrics.samples} samples after {metrics.settle:g} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
