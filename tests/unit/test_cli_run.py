"""`pam` dispatcher and `pam run` resolution (ament index of a throw-away prefix, no DDS)."""
from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from pam_bringup import cli, run


def make_prefix(root, package: str, executables: dict[str, str]):
    """An ament prefix as colcon installs one: the resource marker and ``lib/PKG/EXE``."""
    marker_dir = root / "share" / "ament_index" / "resource_index" / "packages"
    marker_dir.mkdir(parents=True, exist_ok=True)
    (marker_dir / package).write_text("")
    lib = root / "lib" / package
    lib.mkdir(parents=True, exist_ok=True)
    for name, body in executables.items():
        path = lib / name
        path.write_text(body)
        path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return root


@pytest.fixture
def prefix(tmp_path, monkeypatch):
    root = make_prefix(tmp_path / "prefix", "pam_fake", {
        "hello": "#!/bin/sh\necho hello \"$@\"\n",
        "fail3": "#!/bin/sh\nexit 3\n",
    })
    (root / "lib" / "pam_fake" / "notes.txt").write_text("not executable")
    monkeypatch.setenv("AMENT_PREFIX_PATH", f"{root}{os.pathsep}{os.environ.get('AMENT_PREFIX_PATH', '')}")
    return root


def test_resolves_lib_pkg_exe_like_ros2_run(prefix):
    assert run.resolve_executable("pam_fake", "hello") == str(prefix / "lib" / "pam_fake" / "hello")


def test_unknown_package_is_a_clear_error(prefix, capsys):
    with pytest.raises(run.ResolutionError, match="package 'pam_nowhere' not found"):
        run.resolve_executable("pam_nowhere", "hello")
    assert run.main(["pam_nowhere", "hello"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("pam run: package 'pam_nowhere' not found") and err.count("\n") == 1
    assert "AMENT_PREFIX_PATH" not in err and os.pathsep + "/" not in err, err


def test_a_misspelt_package_or_executable_names_the_closest(prefix, capsys):
    assert run.main(["pam_fkae", "hello"]) == 1
    assert capsys.readouterr().err == \
        "pam run: package 'pam_fkae' not found (did you mean 'pam_fake'?)\n"
    assert run.main(["pam_fake", "helo"]) == 1
    assert "(did you mean 'hello'? found: fail3, hello)" in capsys.readouterr().err


def test_unknown_or_non_executable_file_is_a_clear_error_listing_what_exists(prefix, capsys):
    for name in ("nope", "notes.txt"):
        assert run.main(["pam_fake", name]) == 1
        err = capsys.readouterr().err
        assert f"no executable '{name}' in package 'pam_fake'" in err
        assert "fail3, hello" in err


def test_package_alone_lists_its_executables(prefix, capsys):
    assert run.main(["pam_fake"]) == 0
    assert capsys.readouterr().out.split() == ["fail3", "hello"]


def test_arguments_pass_through_and_exit_code_is_the_childs(prefix, capfd):
    assert run.main(["pam_fake", "hello", "--ros-args", "-p", "x:=1"]) == 0
    assert capfd.readouterr().out == "hello --ros-args -p x:=1\n"
    assert run.main(["pam_fake", "fail3"]) == 3


def test_run_without_arguments_is_a_usage_error(capsys):
    assert run.main([]) == 2


def test_dispatcher_usage_and_unknown_verb(capsys):
    assert cli.main([]) == 2
    assert "usage: pam VERB" in capsys.readouterr().out
    assert cli.main(["--help"]) == 0
    assert cli.main(["frobnicate"]) == 2
    assert "unknown verb 'frobnicate'" in capsys.readouterr().err


def test_dispatcher_offers_every_verb_of_the_contract():
    # interfaces.md, "The `pam` command".
    assert {"run", "topic", "bag", "thesis", "demo", "report"} <= set(cli.VERBS)
    assert cli.VERBS["topic"][0] == "pam_bringup.topic"


def test_installed_pam_command_needs_no_sourcing():
    """`.venv/bin/pam` sets up the workspace environment itself (here: a bare environment)."""
    pam = Path(__file__).resolve().parents[2] / ".venv" / "bin" / "pam"
    bare = {"PATH": "/usr/bin:/bin", "HOME": os.environ.get("HOME", "/tmp")}
    done = subprocess.run([pam, "run", "pam_controller"], env=bare, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    assert "tracker" in done.stdout.split()
    done = subprocess.run([pam, "topic", "--help"], env=bare, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "echo" in done.stdout, done.stderr


def test_dispatcher_reports_a_verb_whose_module_is_missing(monkeypatch, capsys):
    monkeypatch.setitem(cli.VERBS, "ghost", ("pam_bringup.no_such_verb_module", "not built"))
    assert cli.main(["ghost"]) == 2
    assert "verb 'ghost' is not in this build (pam_bringup.no_such_verb_module" in capsys.readouterr().err


def test_package_without_executables_names_those_with_some(prefix, tmp_path, monkeypatch, capsys):
    empty = make_prefix(tmp_path / "empty", "pam_empty", {})
    monkeypatch.setenv("AMENT_PREFIX_PATH",
                       f"{empty}{os.pathsep}{os.environ['AMENT_PREFIX_PATH']}")
    for argv in (["pam_empty"], ["pam_empty", "anything"]):
        assert run.main(argv) == 1
        err = capsys.readouterr().err
        assert err.count("\n") == 1, err
        assert "package 'pam_empty' has no executables; packages with executables:" in err
        assert "pam_fake" in err and "pam_empty," not in err


def test_help_after_the_executable_reaches_the_node(prefix, capfd):
    """`pam run PKG EXE --help`: a node with SETTINGS prints its parameters (main_for)."""
    node_script = Path(__file__).resolve().parents[1] / "settings_node.py"
    exe = prefix / "lib" / "pam_fake" / "example"
    exe.write_text(f"#!/bin/sh\nexec {sys.executable} {node_script} \"$@\"\n")
    exe.chmod(0o755)
    assert run.main(["pam_fake", "example", "--help"]) == 0
    out = capfd.readouterr().out
    assert "parameters of example" in out
    assert "amplitude (float, live) = 0.01 m" in out and "Half the peak-to-peak excursion." in out
