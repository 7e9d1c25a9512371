"""What a user reads: --help of every verb and node, closed pipes, misspellings (real processes)."""
from __future__ import annotations

import os
import subprocess

import pytest

from conftest import PAM
from pam_bringup import cli, run

pytestmark = pytest.mark.integration


def _executables() -> list[tuple[str, str]]:
    """Every (package, executable) of this workspace, found as `pam run` finds them."""
    from ament_index_python.packages import get_package_prefix

    overlay, _underlay = run.packages_with_executables()
    return [(package, exe) for package in overlay
            for exe in run.executables_in(get_package_prefix(package), package)]


def into_closed_pipe(*args) -> subprocess.CompletedProcess:
    """Run `pam ARGS` with stdout a pipe whose reader has gone (`... | head` that has ended)."""
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        return subprocess.run([str(PAM), *args], stdout=write_end, stderr=subprocess.PIPE,
                              text=True, timeout=120)
    finally:
        os.close(write_end)


def test_every_node_and_verb_help_into_a_closed_pipe_ends_without_a_traceback():
    commands = [["run", package, exe, "--help"] for package, exe in _executables()]
    commands += [[verb, "--help"] for verb in cli.VERBS]
    commands += [["topic", "echo", "--help"], ["param", "load", "--help"],
                 ["bag", "record", "--help"], ["--help"]]
    assert len(commands) > len(cli.VERBS) + 5
    for command in commands:
        done = into_closed_pipe(*command)
        assert "Traceback" not in done.stderr and "BrokenPipe" not in done.stderr, \
            (command, done.stderr)
        assert "Exception ignored" not in done.stderr, (command, done.stderr)
        assert done.returncode in (0, 141), (command, done.returncode, done.stderr)


def test_a_nodes_help_opens_with_what_it_is_for():
    for package, exe in _executables():
        done = subprocess.run([str(PAM), "run", package, exe, "--help"], capture_output=True,
                              text=True, timeout=120)
        assert done.returncode == 0, (exe, done.stderr)
        first = done.stdout.splitlines()[0]
        for developer_words in ("wrapper", "``", "Thin", "see the package README"):
            assert developer_words not in first, (exe, first)
        assert len(first) > 30, (exe, first)


@pytest.mark.parametrize("argv, line", [
    (["mvoe"], "pam: unknown verb 'mvoe' (did you mean 'move'?)"),
    (["run", "pam_smi", "sim"], "pam run: package 'pam_smi' not found (did you mean 'pam_sim'?)"),
    (["run", "pam_sim", "virtual_pci"],
     "pam run: no executable 'virtual_pci' in package 'pam_sim' (did you mean 'virtual_pic'? "
     "found: sim, virtual_pic)"),
])
def test_a_misspelling_names_the_closest(argv, line):
    done = subprocess.run([str(PAM), *argv], capture_output=True, text=True, timeout=60)
    assert done.returncode in (1, 2) and done.stderr.splitlines()[0] == line, done.stderr
    assert "AMENT_PREFIX_PATH" not in done.stderr
