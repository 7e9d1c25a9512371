"""
`pam report FILE.mcap [-o PNG] [--settle S] [--namespace NS]`: desired vs achieved contraction.

Three panels on one time axis, s from the first reference sample (when the
tracker began), over the span of the reference:

1. contraction: the reference against the achieved contraction;
2. pressure: the setpoint with its feedforward and feedback parts (and
   ``/muscle/pressure`` when recorded), in bar;
3. tracking error: reference minus achieved.

On stamps, when the tracker's observer recorded its estimate of the
contraction, "achieved" in the error is that estimate, and the report prints
the error against the measured contraction beside it: the measured one carries
the sensor's noise, which in a good run is as large as the error itself, and
the estimate filters it out.

How reference and contraction are paired (the report says which, in its text
and in the figure):

- on stamps, when the recording holds ``/tracker/controller_state``: each
  message is one answered sample, stamped with the sample's time, holding the
  reference and the contraction of that same sample; the time axis is those
  stamps (and the header stamps of ``/muscle/pressure``);
- by arrival, for older recordings without it (with a warning): ``/tracker/reference``
  (unstamped) against the first topic present of ``/sim/joint_states``,
  ``/joint_states``, ``/muscle/contraction``, interpolated at each reference's log
  time; the reference arrives after its sample, so this error includes that delay.

The title gives RMS and max |error| over the steady state, i.e. reference
samples later than ``--settle`` seconds (default 2 s) after the first one, so the
start-up transient does not dominate. The topics are those of the rig under
``--namespace`` (default: the root names, or the one namespace whose
``tracker/reference`` or ``tracker/controller_state`` the recording holds).
Messages are decoded with Foxglove's ``mcap_ros2`` decoder. A recording without a
reference or an achieved contraction is an error that names the topics it has.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap_ros2.decoder import DecoderFactory

from pam_bag.reading import BagError, BagStream
from pam_core.control.controller_state import decode as decode_state

REFERENCE_TOPIC = "/tracker/reference"
CONTROLLER_STATE_TOPIC = "/tracker/controller_state"
MEASURED_PRESSURE_TOPIC = "/muscle/pressure"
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


ON_STAMPS = "stamps"
BY_ARRIVAL = "arrival"


@dataclass
class RunSeries:
    """
    What the report plots: the reference, the achieved contraction, the pressures.

    ``pairing`` ``ON_STAMPS``: reference and achieved share their times (one answered
    sample each); ``BY_ARRIVAL``: the achieved signal is interpolated at the
    reference's log times.
    """

    reference: Series
    achieved: Series
    pressures: dict[str, Series] = field(default_factory=dict)
    topics_in_file: list[str] = field(default_factory=list)
    truncated: bool = False
    pairing: str = BY_ARRIVAL
    estimated: Series | None = None   # the observer's contraction, on stamps, when it has one

    @property
    def compared(self) -> Series:
        """Return what the reference is compared with: the estimate when there is one."""
        return self.estimated if self.estimated is not None else self.achieved

    @property
    def pairing_text(self) -> str:
        """Return how the errors were paired, in one line."""
        if self.pairing == ON_STAMPS:
            against = ("the observer's estimate of the contraction (the sensor's noise "
                       "filtered out)" if self.estimated is not None
                       else "the measured contraction")
            return (f"errors on stamps: reference and contraction of the same sample "
                    f"({self.reference.topic}): reference - {against}")
        return (f"errors by arrival time: {self.reference.topic} against {self.achieved.topic} "
                "at its log time (no controller_state recorded; includes the reference's delay)")


@dataclass(frozen=True)
class TrackingMetrics:
    rms_error: float     # m
    max_error: float     # m
    samples: int         # reference samples in the steady-state window
    settle: float        # s


def _value_of(topic: str, msg) -> float | None:
    """Return the scalar a report topic carries, SI; None for a JointState without the muscle."""
    if topic.endswith("joint_states"):
        names = list(msg.name)
        if MUSCLE_JOINT not in names:
            return None
        index = names.index(MUSCLE_JOINT)
        return float(msg.position[index]) if index < len(msg.position) else None
    if hasattr(msg, "fluid_pressure"):
        return float(msg.fluid_pressure)
    return float(msg.data)


def namespaced(topic: str, namespace: str) -> str:
    """Return a contract topic (``/tracker/reference``) under ``namespace`` (``/left``)."""
    prefix = namespace.strip("/")
    return f"/{prefix}{topic}" if prefix else topic


def find_namespace(topics) -> str:
    """
    Return the namespace of the one rig in a recording's topics ('' for the root names).

    Raises
    ------
    ReportError
        When several namespaces hold a reference and none is at the root.

    """
    namespaces = set()
    for suffix in (CONTROLLER_STATE_TOPIC, REFERENCE_TOPIC):
        namespaces.update(t[:-len(suffix)] for t in topics if t.endswith(suffix))
    if "" in namespaces or not namespaces:
        return ""
    if len(namespaces) > 1:
        raise ReportError(f"several rigs in the recording (namespaces "
                          f"{', '.join(sorted(namespaces))}); choose one with --namespace")
    return namespaces.pop()


def load_run(path, namespace: str | None = None) -> RunSeries:
    """
    Return the reference, achieved contraction and pressures of a recording.

    On stamps from ``tracker/controller_state`` when recorded, else by arrival
    (``RunSeries.pairing``). ``namespace`` None: the root topics, or the one
    namespace with a reference.

    Raises
    ------
    BagError
        When the file cannot be read.
    ReportError
        When the reference or every achieved-contraction topic is missing or empty.

    """
    suffixes = (CONTROLLER_STATE_TOPIC, REFERENCE_TOPIC, *ACHIEVED_TOPICS, *PRESSURE_TOPICS)
    stream = BagStream(path)
    raw: dict[str, list] = {}   # one pass; decoded once the namespace is known
    for message in stream:
        if message.topic.endswith(suffixes):
            raw.setdefault(message.topic, []).append(message)
    if namespace is None:
        namespace = find_namespace(raw)
    in_file = sorted(c.topic for c in stream.channels.values())
    decode = _Decoder(path)
    state_topic = namespaced(CONTROLLER_STATE_TOPIC, namespace)
    if raw.get(state_topic):
        run = _run_on_stamps(raw, state_topic, namespace, decode)
    else:
        run = _run_by_arrival(raw, namespace, decode, path, in_file)
    run.topics_in_file, run.truncated = in_file, stream.truncated
    return run


class _Decoder:
    """Decode recorded messages with ``mcap_ros2``, one decoder per channel."""

    def __init__(self, path):
        self.path = path
        self.factory = DecoderFactory()
        self.decoders: dict = {}

    def __call__(self, message):
        decode = self.decoders.get(message.channel.id)
        if decode is None:
            decode = self.factory.decoder_for(message.channel.message_encoding, message.schema)
            if decode is None:
                raise ReportError(f"{self.path}: cannot decode {message.topic} (encoding "
                                  f"{message.channel.message_encoding!r}, schema "
                                  f"{message.type_name!r})")
            self.decoders[message.channel.id] = decode
        return decode(message.data)


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _run_on_stamps(raw: dict, state_topic: str, namespace: str, decode) -> RunSeries:
    """Return the run of a recording with ``tracker/controller_state``: one sample a message."""
    rows = {}
    for message in raw[state_topic]:
        msg = decode(message)
        try:
            state = decode_state(msg.name, msg.position, msg.velocity, msg.effort)
        except ValueError as exc:
            raise ReportError(f"{state_topic}: {exc}") from None
        rows[_stamp_ns(msg)] = state      # a sample answered twice counts once
    stamps = np.array(sorted(rows), dtype=np.int64)
    states = [rows[t] for t in stamps]

    def series(name: str, role: str, scale: float = 1.0) -> Series:
        return Series(name, stamps, np.array([getattr(s, role) for s in states]) * scale)

    pressures = {f"{state_topic}.{role}": series(f"{state_topic}.{role}", role)
                 for role in ("setpoint", "feedforward", "feedback")}
    measured_topic = namespaced(MEASURED_PRESSURE_TOPIC, namespace)
    if raw.get(measured_topic):
        decoded = [decode(m) for m in raw[measured_topic]]
        pressures[measured_topic] = Series(
            measured_topic, np.array([_stamp_ns(m) for m in decoded], dtype=np.int64),
            np.array([float(m.fluid_pressure) for m in decoded]))
    estimated = series(state_topic, "estimated")
    # NaN where the feedback has no observer (pid, off): then the measured contraction
    # is all there is, for the whole run, so one run is one comparison.
    return RunSeries(series(state_topic, "reference"), series(state_topic, "measured"),
                     pressures, pairing=ON_STAMPS,
                     estimated=estimated if np.isfinite(estimated.values).all() else None)


def _run_by_arrival(raw: dict, namespace: str, decode, path, in_file) -> RunSeries:
    """Return the run of an older recording: topics paired by their log times."""
    reference_topic = namespaced(REFERENCE_TOPIC, namespace)
    achieved_topics = [namespaced(t, namespace) for t in ACHIEVED_TOPICS]
    pressure_topics = [namespaced(t, namespace) for t in PRESSURE_TOPICS]
    samples: dict[str, tuple[list[int], list[float]]] = {}
    for topic in (reference_topic, *achieved_topics, *pressure_topics):
        for message in raw.get(topic, ()):
            value = _value_of(message.topic, decode(message))
            if value is None:
                continue
            times, values = samples.setdefault(message.topic, ([], []))
            times.append(message.log_time)
            values.append(value)
    series = {topic: Series(topic, np.asarray(t, dtype=np.int64), np.asarray(v, dtype=float))
              for topic, (t, v) in samples.items()}
    missing = []
    if reference_topic not in series:
        missing.append(f"{reference_topic} (or {namespaced(CONTROLLER_STATE_TOPIC, namespace)})")
    achieved = next((series[t] for t in achieved_topics if t in series), None)
    if achieved is None:
        missing.append(" or ".join(achieved_topics))
    if missing:
        raise ReportError(f"{path}: no messages on {', '.join(missing)}; "
                          f"the recording has: {', '.join(in_file) or 'no topics'}")
    pressures = {t: series[t] for t in pressure_topics if t in series}
    return RunSeries(series[reference_topic], achieved, pressures, pairing=BY_ARRIVAL)


def tracking_error(run: RunSeries, achieved: Series | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """
    Return (reference times ns, reference - achieved).

    ``achieved`` defaults to ``run.compared``: on stamps the observer's estimate
    when the run has one (the measured contraction carries the sensor's noise,
    which at errors of a few hundredths of a mm is as large as the error), else
    the measured contraction, sample by sample. By arrival: where the achieved
    signal covers the reference's times, interpolated at them.
    """
    ref, ach = run.reference, (run.compared if achieved is None else achieved)
    if run.pairing == ON_STAMPS:
        return ref.t_ns, ref.values - ach.values
    order = np.argsort(ach.t_ns, kind="stable")
    ach_t, ach_v = ach.t_ns[order], ach.values[order]
    inside = (ref.t_ns >= ach_t[0]) & (ref.t_ns <= ach_t[-1])
    t = ref.t_ns[inside]
    # Interpolate in float seconds relative to the first sample: epoch ns lose precision as float.
    achieved_at_ref = np.interp((t - ach_t[0]) / 1e9, (ach_t - ach_t[0]) / 1e9, ach_v)
    return t, ref.values[inside] - achieved_at_ref


def tracking_metrics(run: RunSeries, settle: float = DEFAULT_SETTLE,
                     achieved: Series | None = None) -> TrackingMetrics:
    """
    Return RMS and max |error| over reference samples later than ``settle`` s after the first.

    ``achieved`` as in ``tracking_error``.

    Raises
    ------
    ReportError
        When no reference sample lies in the steady-state window.

    """
    t, error = tracking_error(run, achieved)
    start = run.reference.t_ns.min()
    steady = error[t >= start + int(settle * 1e9)]
    if steady.size == 0:
        covered = (run.reference.t_ns.max() - start) / 1e9
        raise ReportError(f"no reference sample after the settle time of {settle} s "
                          f"(the recording covers {covered:.2f} s)")
    return TrackingMetrics(float(np.sqrt(np.mean(steady ** 2))), float(np.max(np.abs(steady))),
                           int(steady.size), settle)


# Every line stays visible where they overlap: the measured ones wide and pale underneath,
# the commanded ones thin on top, dashed where they would hide each other.
_STYLES = {
    "reference": dict(color="black", linewidth=1.0, linestyle="--", zorder=3),
    "achieved": dict(color="tab:orange", linewidth=3.0, alpha=0.6, zorder=2),
    "/muscle/pressure": dict(color="tab:red", linewidth=3.0, alpha=0.45, zorder=1),
    "/muscle/pressure_setpoint": dict(color="tab:blue", linewidth=1.0, zorder=3),
    "/tracker/feedforward": dict(color="black", linewidth=1.0, linestyle="--", zorder=4),
    "/tracker/feedback": dict(color="tab:green", linewidth=1.0, zorder=3),
    ".setpoint": dict(color="tab:blue", linewidth=1.0, zorder=3),
    ".feedforward": dict(color="black", linewidth=1.0, linestyle="--", zorder=4),
    ".feedback": dict(color="tab:green", linewidth=1.0, zorder=3),
}
TIME_LABEL = "time since the tracker's first reference sample (s)"


def _label(name: str) -> str:
    """Return a pressure series' legend: a controller state's ``TOPIC.role`` as role (TOPIC)."""
    topic, _, role = name.rpartition(".")
    return f"{role}\n({topic})" if topic else name


def _style(topic: str) -> dict:
    return next((style for suffix, style in _STYLES.items() if topic.endswith(suffix)), {})


def plot_run(run: RunSeries, metrics: TrackingMetrics, out_path, title: str = "") -> Path:
    """Write the three-panel PNG; return its path."""
    import matplotlib.pyplot as plt  # 0.7 s to import: only drawing needs it, not `--help`

    fig = run_figure(run, metrics, title)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=100)
    plt.close(fig)
    return out_path


def run_figure(run: RunSeries, metrics: TrackingMetrics, title: str = ""):
    """
    Return the report's matplotlib figure: contraction, pressure and error panels.

    t = 0 is the first reference sample (the tracker's start); the axis spans the
    reference, and the legends sit beside the panels, off the data.
    """
    # matplotlib.pyplot: 0.7 s to import, so only drawing pays it; Agg chosen before pyplot loads
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = run.reference.t_ns.min()
    t_end = (run.reference.t_ns.max() - t0) / 1e9

    def seconds(series_t):
        return (series_t - t0) / 1e9

    def legend(ax):
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small",
                  borderaxespad=0.0)

    fig, (ax_x, ax_p, ax_e) = plt.subplots(3, 1, sharex=True, figsize=(12, 8),
                                           layout="constrained")
    achieved_label = ("measured (same sample)" if run.pairing == ON_STAMPS else "achieved")
    ax_x.plot(seconds(run.achieved.t_ns), run.achieved.values * 1e3,
              label=f"{achieved_label}\n{run.achieved.topic}", **_style("achieved"))
    ax_x.plot(seconds(run.reference.t_ns), run.reference.values * 1e3,
              label=f"reference\n{run.reference.topic}", **_style("reference"))
    ax_x.set_ylabel("contraction (mm)")
    legend(ax_x)
    if run.pressures:
        for topic, series in run.pressures.items():
            ax_p.plot(seconds(series.t_ns), series.values / PA_PER_BAR, label=_label(topic),
                      **_style(topic))
        legend(ax_p)
    else:
        ax_p.text(0.5, 0.5, "no pressure topics recorded", ha="center", va="center",
                  transform=ax_p.transAxes)
    ax_p.set_ylabel("pressure (bar)")
    t_err, error = tracking_error(run)
    ax_e.plot(seconds(t_err), error * 1e3, color="tab:blue", linewidth=1.0,
              label=("reference - estimate" if run.estimated is not None
                     else "reference - achieved") + "\n" + (
                         "same sample (stamps)" if run.pairing == ON_STAMPS
                         else "by arrival time"))
    ax_e.set_title(run.pairing_text, fontsize="small", loc="left")
    ax_e.axvline(metrics.settle, color="grey", linestyle=":",
                 label=f"settle {metrics.settle:g} s\n(RMS, max after it)")
    ax_e.set_ylabel("error (mm)")
    ax_e.set_xlabel(TIME_LABEL)
    legend(ax_e)
    for ax in (ax_x, ax_p, ax_e):
        ax.grid(True, alpha=0.3)
        ax.ticklabel_format(axis="y", useOffset=False)  # mm as mm, not "1e-12 + 1.0"
    ax_e.set_xlim(0.0, max(t_end, 1e-3))
    fig.suptitle(f"{title + ': ' if title else ''}RMS error {metrics.rms_error * 1e3:.3f} mm, "
                 f"max |error| {metrics.max_error * 1e3:.3f} mm (after {metrics.settle:g} s)")
    return fig


def write_report(path, out_path=None, settle: float = DEFAULT_SETTLE,
                 namespace: str | None = None) -> tuple[Path, TrackingMetrics]:
    """Load, measure and plot one recording; the PNG defaults to FILE with ``.png``."""
    run = load_run(path, namespace)
    return _write(run, path, out_path, settle)


def _write(run: RunSeries, path, out_path, settle: float) -> tuple[Path, TrackingMetrics]:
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
    parser.add_argument("--namespace", default=None, metavar="NS",
                        help="the rig's namespace in the recording (default: the root topics, "
                             "or the one namespace that has a reference)")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if args.settle < 0:
        parser.error("--settle must not be negative")
    try:
        run = load_run(args.file, args.namespace)
        out, metrics = _write(run, args.file, args.output, args.settle)
    except (BagError, ReportError) as exc:
        print(f"pam report: {exc}", file=sys.stderr)
        return 1
    if run.pairing != ON_STAMPS:
        print(f"pam report: warning: {args.file} has no {CONTROLLER_STATE_TOPIC} (recorded "
              "before the tracker published it): pairing the reference with the contraction "
              "by arrival time, which counts the reference's delay as error", file=sys.stderr)
    print(f"wrote {out}")
    print(run.pairing_text)
    print(f"RMS error {metrics.rms_error * 1e3:.3f} mm, "
          f"max |error| {metrics.max_error * 1e3:.3f} mm over {metrics.samples} samples "
          f"after {metrics.settle:g} s")
    if run.estimated is not None:
        measured = tracking_metrics(run, args.settle, run.achieved)
        print(f"against the measured contraction (with the sensor's noise): RMS "
              f"{measured.rms_error * 1e3:.3f} mm, max |error| {measured.max_error * 1e3:.3f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
