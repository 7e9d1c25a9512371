"""report.png: t = 0 at the first reference sample, legends off the data, every line visible."""
from __future__ import annotations

import matplotlib
import pytest
from rclpy.serialization import serialize_message

from pam_bag import report
from pam_bag.synthetic import T0_NS, channel_spec, reference_at, write_run
from pam_bag.writer import BagWriter
from pam_ros.messages import float64, fluid_pressure, joint_state, stamp_from_ns

matplotlib.use("Agg")


def figure_of(path, **kwargs):
    run = report.load_run(path, **kwargs)
    return run, report.run_figure(run, report.tracking_metrics(run, settle=0.5))


def test_time_axis_starts_at_the_first_reference_sample_and_says_so(tmp_path):
    path = tmp_path / "run.mcap"
    write_run(path, seconds=3.0)
    run, fig = figure_of(path)
    error_axes = fig.axes[2]
    assert error_axes.get_xlim() == pytest.approx((0.0, 3.0 - 0.01))
    assert "first reference sample" in error_axes.get_xlabel()
    first = fig.axes[0].get_lines()[1]          # the reference
    assert first.get_xdata()[0] == 0.0


def test_data_before_and_after_the_reference_is_outside_the_axis(tmp_path):
    """The sim publishes before the tracker starts and after it stops: not on the time axis."""
    path = tmp_path / "run.mcap"
    writer = BagWriter(path)
    for topic, kind in (("/tracker/reference", "std_msgs/msg/Float64"),
                        ("/sim/joint_states", "sensor_msgs/msg/JointState")):
        writer.add_channel(channel_spec(topic, kind))
    for k in range(600):                       # sim: -2 s .. 4 s
        t_ns = T0_NS + (k - 200) * 10_000_000
        writer.write("/sim/joint_states", t_ns, t_ns, serialize_message(
            joint_state(stamp_from_ns(t_ns), 0.02, 0.0, 1.0, 0.0)))
        if 0 <= k - 200 < 200:                 # tracker: 0 .. 2 s
            writer.write("/tracker/reference", t_ns, t_ns,
                         serialize_message(float64(reference_at((k - 200) / 100))))
    writer.close()
    _run, fig = figure_of(path)
    assert fig.axes[0].get_xlim() == pytest.approx((0.0, 1.99))


def test_legends_sit_beside_the_panels(tmp_path):
    path = tmp_path / "run.mcap"
    write_run(path, seconds=3.0)
    _run, fig = figure_of(path)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    for axes in fig.axes:
        legend = axes.get_legend()
        assert legend is not None
        box, panel = legend.get_window_extent(renderer), axes.get_window_extent(renderer)
        assert box.x0 >= panel.x1, f"legend of {axes.get_ylabel()} overlaps its panel"


def test_every_line_of_a_panel_stays_visible_where_they_overlap(tmp_path):
    """Lines that can coincide differ in width or dash and the wider ones are drawn beneath."""
    path = tmp_path / "run.mcap"
    write_run(path, seconds=3.0, offset=0.0)   # achieved on top of the reference
    _run, fig = figure_of(path)
    for axes in fig.axes[:2]:
        lines = axes.get_lines()
        looks = {(line.get_color(), line.get_linewidth(), line.get_linestyle()) for line in lines}
        assert len(looks) == len(lines)
        widest = max(lines, key=lambda line: line.get_linewidth())
        assert all(widest.get_zorder() <= line.get_zorder() for line in lines)


def test_namespaced_run_is_found_or_named(tmp_path):
    path = tmp_path / "run.mcap"
    writer = BagWriter(path)
    topics = {"/left/tracker/reference": "std_msgs/msg/Float64",
              "/left/sim/joint_states": "sensor_msgs/msg/JointState",
              "/left/muscle/pressure_setpoint": "sensor_msgs/msg/FluidPressure"}
    for topic, kind in topics.items():
        writer.add_channel(channel_spec(topic, kind))
    for k in range(300):
        t_ns = T0_NS + k * 10_000_000
        x = reference_at(k / 100)
        writer.write("/left/tracker/reference", t_ns, t_ns, serialize_message(float64(x)))
        writer.write("/left/sim/joint_states", t_ns, t_ns, serialize_message(
            joint_state(stamp_from_ns(t_ns), x - 0.002, 0.0, 1.0, 0.0)))
        writer.write("/left/muscle/pressure_setpoint", t_ns, t_ns,
                     serialize_message(fluid_pressure(3e5, stamp_from_ns(t_ns))))
    writer.close()
    run = report.load_run(path)                 # the one rig in the file
    assert run.reference.topic == "/left/tracker/reference"
    assert set(run.pressures) == {"/left/muscle/pressure_setpoint"}
    assert report.tracking_metrics(run, 0.5).rms_error == pytest.approx(0.002, rel=1e-6)
    assert report.load_run(path, namespace="left").achieved.topic == "/left/sim/joint_states"
    with pytest.raises(report.ReportError, match="no messages on /right/tracker/reference"):
        report.load_run(path, namespace="/right")
    assert report.find_namespace(["/a/tracker/reference", "/tracker/reference"]) == ""
    with pytest.raises(report.ReportError, match="several rigs"):
        report.find_namespace(["/a/tracker/reference", "/b/tracker/reference"])


def test_the_figure_says_how_the_errors_were_paired(tmp_path):
    from pam_bag.synthetic import CONTROLLER_STATE_TOPIC, CONTROLLER_STATE_TYPE, TOPIC_TYPES

    stamped, old = tmp_path / "stamped.mcap", tmp_path / "old.mcap"
    write_run(stamped, seconds=3.0, answer_delay=0.02,
              topics={**TOPIC_TYPES, CONTROLLER_STATE_TOPIC: CONTROLLER_STATE_TYPE})
    write_run(old, seconds=3.0, answer_delay=0.02)
    run, fig = figure_of(stamped)
    assert fig.axes[2].get_title(loc="left").startswith("errors on stamps: reference and "
                                                        "contraction of the same sample")
    assert "same sample" in fig.axes[2].get_legend().get_texts()[0].get_text()
    # the pressure panel from the same messages: setpoint, feedforward, feedback
    assert {line.get_label() for line in fig.axes[1].get_lines()} == {
        f"{role}\n({CONTROLLER_STATE_TOPIC})" for role in ("setpoint", "feedforward", "feedback")}
    _run, fig = figure_of(old)
    assert fig.axes[2].get_title(loc="left").startswith("errors by arrival time")
