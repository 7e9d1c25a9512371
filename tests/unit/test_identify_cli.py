"""`pam identify` without DDS: the recording reader, and bad input (one line, exit 1)."""

from __future__ import annotations

import fcntl
import io
import os
import pty
import struct
import termios

import numpy as np
import pytest
import yaml

from pam_bag.synthetic import TOPIC_TYPES, write_run
from pam_bringup import cli
from pam_bringup.identify import load_recording, main
from pam_bringup.identify_recording import _fluid_pressure, _joint_state
from pam_bringup.identify_run import _Watch, excitation_progress, progress_note


def one_error_line(capsys, code: int) -> str:
    assert code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("pam identify ")
    return err[0]


def synthetic(path, seconds=20.0, topics=None):
    topics = topics or {**TOPIC_TYPES, "/joint_states": "sensor_msgs/msg/JointState"}
    write_run(path, seconds=seconds, rate_hz=100.0, topics=topics).close()
    return path


def test_verb_is_registered_and_explains_itself(capsys):
    assert cli.VERBS["identify"][0] == "pam_bringup.identify"
    assert main(["--help"]) == 0
    assert "run" in capsys.readouterr().out
    assert main(["fit", "--help"]) == 0
    assert "FILE.yaml" in capsys.readouterr().out
    assert main([]) == 2


def test_reader_takes_the_two_topics_with_their_stamps(tmp_path):
    from rclpy.serialization import serialize_message

    from pam_ros.messages import fluid_pressure, joint_state, stamp_from_ns

    data = serialize_message(joint_state(stamp_from_ns(1_234_000_000_005), 0.0123, 0.1, 1.5, -0.2))
    assert _joint_state(data) == (1_234_000_000_005, 0.0123)
    assert _fluid_pressure(serialize_message(fluid_pressure(3.5e5, stamp_from_ns(7)))) == 3.5e5
    rec, _ = load_recording(synthetic(tmp_path / "run.mcap"))
    assert len(rec.t) == 2000 and len(rec.command) == 2000
    assert np.all(rec.command == 3e5)
    assert rec.t[0] == pytest.approx(0.0) and rec.t[-1] == pytest.approx(19.99)
    assert rec.held_out is None and rec.payload == 0.0


def test_missing_directory(tmp_path, capsys):
    line = one_error_line(
        capsys, main(["fit", str(tmp_path / "nope"), "-o", str(tmp_path / "f.yaml")])
    )
    assert "no such file or directory" in line


def test_directory_without_a_recording(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    line = one_error_line(
        capsys, main(["fit", str(tmp_path / "empty"), "-o", str(tmp_path / "f.yaml")])
    )
    assert "not a bag directory" in line


def test_recording_without_the_topics(tmp_path, capsys):
    path = tmp_path / "run.mcap"
    synthetic(path, seconds=2.0, topics={"/tracker/reference": "std_msgs/msg/Float64"})
    line = one_error_line(capsys, main(["fit", str(path), "-o", str(tmp_path / "f.yaml")]))
    assert "/muscle/pressure_setpoint and /joint_states" in line and "/tracker/reference" in line
    assert not (tmp_path / "f.yaml").exists()


def test_truncated_recording(tmp_path, capsys):
    path = synthetic(tmp_path / "run.mcap")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])
    line = one_error_line(capsys, main(["fit", str(path), "-o", str(tmp_path / "f.yaml")]))
    assert "truncated" in line and "--allow-truncated" in line
    # what it holds is read when asked for
    rec, _ = load_recording(path, allow_truncated=True)
    assert 0 < len(rec.t) < 2000


def test_not_an_mcap_file(tmp_path, capsys):
    path = tmp_path / "run.mcap"
    path.write_bytes(b"not a recording at all")
    line = one_error_line(capsys, main(["fit", str(path), "-o", str(tmp_path / "f.yaml")]))
    assert "not an MCAP file" in line


def test_a_run_the_fit_cannot_use(tmp_path, capsys):
    """A constant setpoint and a flat contraction: 5 s, too short to fit (10 s needed)."""
    path = synthetic(tmp_path / "run.mcap", seconds=5.0)
    line = one_error_line(capsys, main(["fit", str(path), "-o", str(tmp_path / "f.yaml")]))
    assert "spans" in line


def test_nothing_is_overwritten(tmp_path, capsys):
    path = synthetic(tmp_path / "run.mcap", seconds=2.0)
    out = tmp_path / "f.yaml"
    out.write_text("keep me")
    line = one_error_line(capsys, main(["fit", str(path), "-o", str(out)]))
    assert "exists" in line and out.read_text() == "keep me"
    line = one_error_line(capsys, main(["fit", str(path), "-o", str(tmp_path / "f.txt")]))
    assert ".yaml" in line
    line = one_error_line(
        capsys, main(["fit", str(path), "-o", str(tmp_path / "g.yaml"), "--base", "no_such_set"])
    )
    assert "no_such_set" in line


def test_run_refuses_bad_options_before_touching_ros(tmp_path, capsys):
    line = one_error_line(capsys, main(["run", "-o", str(tmp_path / "r"), "--duration", "10"]))
    assert "at least 30" in line
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "x").write_text("")
    line = one_error_line(capsys, main(["run", "-o", str(busy)]))
    assert "not an empty directory" in line
    assert main(["run", "-o", str(tmp_path / "r"), "--max-pressure", "-1"]) == 2


def test_bag_directories_are_read_as_their_files(tmp_path, monkeypatch):
    """A bag directory (metadata.yaml + NAME_n.mcap), split or not, reads as the one file."""
    from pam_bag import synthetic as synthetic_bags
    from pam_bag.metadata import data_file_name
    from pam_bag.writer import BagDirectoryWriter, SplitPolicy

    single, _ = load_recording(synthetic(tmp_path / "one.mcap"))
    for name, split in (("whole", SplitPolicy()), ("split", SplitPolicy(max_duration=7.0))):
        monkeypatch.setattr(  # write_run's messages, into a bag directory
            synthetic_bags, "BagWriter", lambda path, s=split: BagDirectoryWriter(path, split=s)
        )
        synthetic(tmp_path / name)
        for path in (tmp_path / name, tmp_path / name / "metadata.yaml"):
            rec, _ = load_recording(path)
            assert np.array_equal(rec.t, single.t) and np.array_equal(rec.command, single.command)
        assert (tmp_path / name / data_file_name(tmp_path / name, 0)).is_file()
    assert (tmp_path / "split" / data_file_name(tmp_path / "split", 1)).is_file()


def test_experiment_file_gives_payload_and_held_out(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    synthetic(run / "run.mcap")  # a run recorded before bags were directories
    from pam_bag.synthetic import T0_NS

    (run / "experiment.yaml").write_text(
        yaml.safe_dump(
            {
                "started_ns": T0_NS,
                "payload": 0.25,
                "held_out": [15.0, 19.0],
                "segments": [{"name": "hold_zero", "kind": "hold", "start": 0.0, "end": 1.0}],
            }
        )
    )
    (run / "experiment.yaml").write_text(
        (run / "experiment.yaml").read_text() + "bag: run.mcap\n"
    )
    rec, _ = load_recording(run)
    assert rec.payload == 0.25 and rec.held_out == (15.0, 19.0)
    assert rec.segments == (("hold_zero", "hold", 0.0, 1.0),)
    assert load_recording(run, payload=1.0)[0].payload == 1.0


class _Terminal(io.StringIO):
    """What is drawn, on a terminal whose size is that of a real pty (``columns`` wide)."""

    def __init__(self, columns: int):
        super().__init__()
        self._master, self._slave = pty.openpty()
        fcntl.ioctl(self._slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, columns, 0, 0))

    def isatty(self) -> bool:
        return True

    def fileno(self) -> int:
        return self._slave

    def close(self) -> None:
        os.close(self._master)
        os.close(self._slave)
        super().close()


@pytest.mark.parametrize("terminal", [False, True])
def test_progress_draws_a_bar_only_on_a_terminal(terminal):
    # as _Experiment.play shows the schedule: a line at each new segment
    stream = _Terminal(columns=160) if terminal else io.StringIO()
    progress = excitation_progress(10.0, stream)
    watch = _Watch(samples=10, contraction=0.012)
    shown = None
    for k in range(50):
        segment = "steps" if k < 25 else "multisine_low"
        note = progress_note(segment, 3e5, watch)
        progress.update_to(0.2 * k, note, new_stage=segment != shown)
        shown = segment
    progress.close(note)
    text = stream.getvalue()
    stream.close()
    assert "multisine_low" in text and "contraction  12.00 mm" in text
    if terminal:
        assert "\r" in text  # tqdm redraws its line
        assert text.count("\r") < 10  # not at each of the 50 updates (100 Hz in a run)
        assert "9.8/10 s" in text  # the last update, drawn when the bar closes
    else:  # a pipe or a log: one plain line per segment and one at the end, no \r or escapes
        assert "\r" not in text and "\033" not in text
        lines = text.splitlines()
        assert len(lines) == 3 and text.count("\n") == 3, lines
        assert lines[0].startswith("[identify] run: 0.0/10 s  steps")
        assert lines[1].startswith("[identify] run: 5.0/10 s  multisine_low")
        assert lines[2].startswith("[identify] run: 9.8/10 s  multisine_low")
