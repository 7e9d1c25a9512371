"""pam bag info, pam report and the argument checks of record/play (no DDS)."""
from __future__ import annotations

import numpy as np
import pytest

from pam_bag import info, play, record, report
from pam_bag.synthetic import T0_NS, TOPIC_TYPES, write_run


def test_info_counts_topics_and_duration(tmp_path, capsys):
    path = tmp_path / "run.mcap"
    write_run(path, seconds=2.0, rate_hz=50.0)
    described = info.bag_info(path)
    assert described.message_count == 500 and described.has_summary
    assert described.start_ns == T0_NS
    assert described.duration == pytest.approx(1.98)
    assert described.compression == ["zstd"]
    assert described.topic("/sim/joint_states").type_name == "sensor_msgs/msg/JointState"
    assert all(t.count == 100 for t in described.topics)
    assert info.main([str(path)]) == 0
    out = capsys.readouterr().out
    assert "Duration:          1.980s" in out and "/tracker/feedback" in out and "Count: 100" in out


def test_info_on_a_truncated_file_says_so(tmp_path, capsys):
    path = tmp_path / "run.mcap"
    write_run(path, seconds=2.0, chunk_size=2000)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:path.stat().st_size // 2])
    described = info.bag_info(cut)
    assert not described.has_summary and 0 < described.message_count < 1000
    # Described (what is readable), and said to be incomplete in one line, exit 1.
    assert info.main([str(cut)]) == 1
    captured = capsys.readouterr()
    assert "file ends early: cut short at byte" in captured.out
    assert f"Messages:          {described.message_count}" in captured.out
    assert captured.err == f"pam bag info: {cut}: incomplete: {described.note}\n"
    assert info.main([str(tmp_path / "absent.mcap")]) == 1
    assert "no such file" in capsys.readouterr().err


def test_report_metrics_measure_a_known_offset(tmp_path):
    path = tmp_path / "run.mcap"
    write_run(path, seconds=4.0, offset=0.001)
    run = report.load_run(path)
    assert run.achieved.topic == "/sim/joint_states"
    assert set(run.pressures) == {"/muscle/pressure_setpoint", "/tracker/feedforward", "/tracker/feedback"}
    metrics = report.tracking_metrics(run, settle=1.0)
    assert metrics.rms_error == pytest.approx(0.001, rel=1e-6)
    assert metrics.max_error == pytest.approx(0.001, rel=1e-6)
    assert metrics.samples == 300


def test_report_interpolates_achieved_between_its_samples():
    t_ref = np.arange(0, 100) * 10_000_000 + T0_NS
    t_ach = np.arange(0, 50) * 20_000_000 + T0_NS + 5_000_000
    run = report.RunSeries(report.Series("/tracker/reference", t_ref, np.full(100, 0.01)),
                           report.Series("/sim/joint_states", t_ach, (t_ach - T0_NS) / 1e9 * 0.01))
    t, error = report.tracking_error(run)
    assert t[0] >= t_ach[0] and t[-1] <= t_ach[-1]
    expected = 0.01 - (t - T0_NS) / 1e9 * 0.01
    assert np.allclose(error, expected)


@pytest.mark.parametrize("achieved", ["/joint_states", "/muscle/contraction"])
def test_report_writes_png_and_falls_back_to_measured_topics(tmp_path, capsys, achieved):
    types = {"/joint_states": "sensor_msgs/msg/JointState", "/muscle/contraction": "std_msgs/msg/Float64"}
    path = tmp_path / "run.mcap"
    write_run(path, topics={"/tracker/reference": "std_msgs/msg/Float64", achieved: types[achieved]})
    assert report.load_run(path).achieved.topic == achieved
    out = tmp_path / "plots" / "r.png"
    assert report.main([str(path), "-o", str(out), "--settle", "0.5"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "RMS error 1.000 mm" in capsys.readouterr().out


def test_report_names_missing_topics(tmp_path, capsys):
    path = tmp_path / "run.mcap"
    write_run(path, topics={"/muscle/pressure_setpoint": "sensor_msgs/msg/FluidPressure"})
    with pytest.raises(report.ReportError, match="/tracker/reference.*has: /muscle/pressure_setpoint"):
        report.load_run(path)
    assert report.main([str(path)]) == 1
    assert "/sim/joint_states or /joint_states or /muscle/contraction" in capsys.readouterr().err
    assert not path.with_suffix(".png").exists()


def test_report_settle_longer_than_run_is_an_error(tmp_path):
    path = tmp_path / "run.mcap"
    write_run(path, seconds=1.0)
    with pytest.raises(report.ReportError, match="settle"):
        report.tracking_metrics(report.load_run(path), settle=5.0)


def test_play_schedule_and_options():
    assert play.schedule_offset(T0_NS + 2_000_000_000, T0_NS, 2.0) == pytest.approx(1.0)
    assert play.schedule_offset(T0_NS - 5, T0_NS, 1.0) == 0.0
    path, options = play.parse_options(["f.mcap", "--rate", "2", "--topics", "a", "/b", "--clock", "--loop"])
    assert options.rate == 2 and options.topics == ("/a", "/b") and options.clock_hz == 40.0 and options.loop
    for bad in (["f.mcap", "--rate", "0"], ["f.mcap", "--start-offset", "-1"], []):
        with pytest.raises(SystemExit):
            play.parse_options(bad)


def test_record_arguments_are_checked(capsys):
    args = record.parse_args(["-o", "runs/x", "-a", "--max-bag-duration", "60"])
    assert args.all and args.max_bag_duration == 60 and not record.is_single_file(args.output)
    args = record.parse_args(["-o", "runs/x", "/t", "-d", "2.5", "-b", "1024"])
    assert (args.max_bag_duration, args.max_bag_size) == (2.5, 1024)
    assert record.is_single_file(record.parse_args(["-o", "x.mcap", "-a"]).output)
    for bad in (["-o", "x.mcap"], ["-o", "x.mcap", "-a", "/t"], ["-a"],
                ["-o", "x", "-a", "--max-bag-size", "-1"],
                ["-o", "x.mcap", "/t", "--flush-period", "0"], ["-o", "x", "-a", "-b", "1000"],
                ["-o", "x", "-a", "-d", "nan"], ["-o", "x", "-a", "-d", "inf"]):
        with pytest.raises(SystemExit):
            record.parse_args(bad)
    # Splitting writes a bag directory: a .mcap output with a split option is refused, saying so.
    with pytest.raises(SystemExit):
        record.parse_args(["-o", "run.mcap", "-a", "-d", "2"])
    assert "give -o a directory name (e.g. -o run)" in capsys.readouterr().err
    selection = record.TopicSelection(["t", "/u"], record_all=False)
    assert selection.wants("/t") and selection.wants("/u") and not selection.wants("/v")
    everything = record.TopicSelection([], record_all=True)
    assert everything.wants("/v") and not everything.wants("/_hidden/x")


def test_record_refuses_an_unwritable_output_before_starting(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert record.main(["-o", str(blocker / "run.mcap"), "-a"]) == 1
    assert "cannot record" in capsys.readouterr().err


def test_report_pairs_on_the_controller_states_stamps(tmp_path, capsys):
    """The tracker's answer arrives 20 ms after its sample: on stamps that delay is no error."""
    from pam_bag.synthetic import CONTROLLER_STATE_TOPIC, CONTROLLER_STATE_TYPE

    path = tmp_path / "run.mcap"
    write_run(path, seconds=4.0, offset=0.001, answer_delay=0.02,
              topics={**TOPIC_TYPES, CONTROLLER_STATE_TOPIC: CONTROLLER_STATE_TYPE})
    run = report.load_run(path)
    assert run.pairing == report.ON_STAMPS and run.reference.topic == CONTROLLER_STATE_TOPIC
    assert np.array_equal(run.reference.t_ns, run.achieved.t_ns)
    assert run.reference.t_ns[0] == T0_NS                     # the sample's stamp, not the log time
    metrics = report.tracking_metrics(run, settle=1.0)
    assert metrics.rms_error == pytest.approx(0.001, rel=1e-9)
    assert report.main([str(path), "--settle", "1"]) == 0
    captured = capsys.readouterr()
    assert "errors on stamps: reference and contraction of the same sample" in captured.out
    assert "RMS error 1.000 mm" in captured.out and captured.err == ""


def test_report_compares_with_the_observers_estimate_and_prints_the_measured_beside():
    """The measured contraction carries the sensor's noise: the estimate is compared, both shown."""
    t = T0_NS + np.arange(400, dtype=np.int64) * 2_000_000
    rng = np.random.default_rng(3)
    reference = report.Series("/tracker/controller_state", t, np.full(t.size, 0.01))
    truth = reference.values - 0.0001                      # 0.1 mm of true error
    measured = report.Series(reference.topic, t, truth + rng.normal(0.0, 0.0001, t.size))
    estimated = report.Series(reference.topic, t, truth)
    run = report.RunSeries(reference, measured, pairing=report.ON_STAMPS, estimated=estimated)
    assert run.compared is estimated
    assert report.tracking_metrics(run, settle=0.1).rms_error == pytest.approx(0.0001, rel=1e-9)
    with_noise = report.tracking_metrics(run, settle=0.1, achieved=measured).rms_error
    assert with_noise == pytest.approx(np.sqrt(2) * 0.0001, rel=0.15)
    assert "the observer's estimate" in run.pairing_text
    no_observer = report.RunSeries(reference, measured, pairing=report.ON_STAMPS)
    assert no_observer.compared is measured and "the measured contraction" in no_observer.pairing_text


def test_report_prints_the_error_against_the_measured_contraction_too(tmp_path, capsys):
    from pam_bag.synthetic import CONTROLLER_STATE_TOPIC, CONTROLLER_STATE_TYPE

    path = tmp_path / "run.mcap"
    write_run(path, seconds=4.0, offset=0.001, answer_delay=0.02,
              topics={**TOPIC_TYPES, CONTROLLER_STATE_TOPIC: CONTROLLER_STATE_TYPE})
    assert report.load_run(path).estimated is not None
    assert report.main([str(path), "--settle", "1"]) == 0
    out = capsys.readouterr().out
    assert "against the measured contraction (with the sensor's noise): RMS 1.000 mm" in out


def test_report_of_an_old_recording_pairs_by_arrival_and_warns(tmp_path, capsys):
    path = tmp_path / "run.mcap"
    write_run(path, seconds=4.0, offset=0.001, answer_delay=0.02)
    run = report.load_run(path)
    assert run.pairing == report.BY_ARRIVAL
    # the reference's 20 ms delay on a 0.5 Hz, 10 mm sine shows as error
    assert report.tracking_metrics(run, settle=1.0).max_error > 0.0015
    assert report.main([str(path), "--settle", "1"]) == 0
    captured = capsys.readouterr()
    assert "errors by arrival time" in captured.out
    assert "warning" in captured.err and "/tracker/controller_state" in captured.err
    assert "by arrival time" in captured.err


def test_report_refuses_a_controller_state_without_its_roles(tmp_path, capsys):
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from pam_bag.synthetic import CONTROLLER_STATE_TOPIC, channel_spec
    from pam_bag.writer import BagWriter

    path = tmp_path / "run.mcap"
    writer = BagWriter(path)
    writer.add_channel(channel_spec(CONTROLLER_STATE_TOPIC, "sensor_msgs/msg/JointState"))
    writer.write(CONTROLLER_STATE_TOPIC, T0_NS, T0_NS,
                 serialize_message(JointState(name=["muscle"], position=[0.01])))
    writer.close()
    assert report.main([str(path)]) == 1
    assert "/tracker/controller_state: controller state without reference" in capsys.readouterr().err
