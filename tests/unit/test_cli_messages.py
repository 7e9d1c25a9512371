"""Messages in the user's terms: the parameter refused, the file layout wanted, the port."""
from __future__ import annotations

import os

import pytest

from pam_bringup import move, rig
from pam_core.control.tracker_settings import TrackerSettings
from pam_core.settings import SettingError, changed
from tracker_rig import Rig


def test_a_refused_live_amplitude_names_the_parameter_and_the_value_given():
    supervisor = Rig(TrackerSettings(reference="sine")).supervisor
    with pytest.raises(SettingError) as refused:
        supervisor.change_settings(supervisor.settings,
                                   changed(supervisor.settings, {"amplitude": 0.05}))
    text = str(refused.value)
    assert text.startswith("amplitude 0.05 m refused: reference spans -30.00..70.00 mm but the "
                           "muscle reaches only "), text
    with pytest.raises(SettingError, match=r"^amplitude 0.02 m, offset 0.04 m refused: "):
        supervisor.change_settings(supervisor.settings, changed(
            supervisor.settings, {"amplitude": 0.02, "offset": 0.04}))


def test_move_file_takes_mappings_and_time_position_lists(tmp_path):
    path = tmp_path / "points.yaml"
    path.write_text("- [0.5, 0.01]\n- {time: 1.5, position: 0.03, velocity: 0.0}\n"
                    "- [2.5, 0.02, 0.0, 0.0]\n")
    assert move.load_points(str(path)) == (None, [(0.5, 0.01, None, None),
                                                  (1.5, 0.03, 0.0, None),
                                                  (2.5, 0.02, 0.0, 0.0)])


@pytest.mark.parametrize("text, words", [
    ("- [0.5]\n", "point 0: got [0.5]; each point is {time: S, position: P} or [S, P]"),
    ("- {t: 1, pos: 2}\n", "point 0: got {'t': 1, 'pos': 2}; each point is"),
    ("points: 3\n", "expected a list of points, each {time: S, position: P} or [S, P]"),
])
def test_a_wrong_move_file_layout_is_refused_with_the_layout_it_wants(tmp_path, text, words):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(move.UsageError) as refused:
        move.load_points(str(path))
    assert words in str(refused.value)


def test_move_help_documents_the_file_layouts(capsys):
    assert move.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "- {time: 0.5, position: 0.01}" in out and "- [2.5, 0.02]" in out
    assert "joint: elbow" in out and "time,position" in out


def test_a_port_that_is_not_a_terminal_is_refused_at_once(tmp_path):
    regular = tmp_path / "ttyUSB0"
    regular.write_text("")
    with pytest.raises(rig.RigError, match="is a regular file, not a serial port"):
        rig.check_port(str(regular))
    with pytest.raises(rig.RigError, match="is a directory, not a serial port"):
        rig.check_port(str(tmp_path))
    with pytest.raises(rig.RigError, match="/dev/null is a device but not a terminal"):
        rig.check_port("/dev/null")
    master, slave = os.openpty()
    try:
        rig.check_port(os.ttyname(slave))  # a terminal: accepted
    finally:
        os.close(slave)
        os.close(master)
