"""`pam bag info/play` as a user runs them on bad input: one line, non-zero exit, no traceback;
a closed output pipe is a quiet exit (no DDS: the player refuses before it starts ROS)."""
from __future__ import annotations

import subprocess

import pytest

from conftest import PAM, REPO
from pam_bag.synthetic import write_run


def pam(*args, timeout=60):
    return subprocess.run([str(PAM), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def truncated_file(tmp_path):
    path = tmp_path / "run.mcap"
    write_run(path, seconds=2.0, chunk_size=2000)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:path.stat().st_size // 2])
    return cut


@pytest.mark.parametrize("verb", ["info", "play"])
@pytest.mark.parametrize("case, words", [
    ("readme", "not an MCAP file (it starts with '# PAM rig"),
    ("empty", "empty file (0 bytes), not an MCAP file"),
    ("plain_directory", "a directory without metadata.yaml, so not a bag directory"),
    ("absent", "no such file or directory"),
])
def test_bad_bags_are_one_line_errors(tmp_path, verb, case, words):
    paths = {"readme": REPO / "README.md", "empty": tmp_path / "empty.mcap",
             "plain_directory": tmp_path / "plain", "absent": tmp_path / "absent.mcap"}
    (tmp_path / "empty.mcap").write_bytes(b"")
    (tmp_path / "plain").mkdir()
    result = pam("bag", verb, paths[case])
    assert result.returncode == 1, result
    assert words in result.stderr and "Traceback" not in result.stderr
    assert result.stderr.count("\n") == 1
    assert result.stderr.startswith(f"pam bag {verb}: {paths[case]}")


def test_info_of_a_truncated_file_describes_it_and_exits_1(tmp_path):
    result = pam("bag", "info", truncated_file(tmp_path))
    assert result.returncode == 1
    assert "Messages:" in result.stdout and "file ends early: cut short at byte" in result.stdout
    assert result.stderr.count("\n") == 1 and "incomplete: file ends early" in result.stderr


def test_a_closed_pipe_is_a_quiet_exit(tmp_path):
    path = tmp_path / "run.mcap"
    write_run(path, seconds=0.2)
    # 300 descriptions (~300 kB) overflow the pipe's buffer after `head -1` has gone.
    result = subprocess.run(f"'{PAM}' bag info {(repr(str(path)) + ' ') * 300} | head -1; "
                            "echo \"status ${PIPESTATUS[0]}\" >&2",
                            shell=True, executable="/bin/bash", capture_output=True, text=True,
                            timeout=120)
    assert result.stdout == f"Files:             {path}\n"
    assert result.stderr == "status 141\n"  # nothing else: no traceback, no BrokenPipeError
