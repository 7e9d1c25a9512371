"""
Processes tests start never outlive them (tests/conftest.py, tests/publisher.py).

``ros_process`` stops what a test started when it ends, passed or failed, and when the
test run is stopped by a signal (checked on an inner pytest run). tests/publisher.py, the
publisher the bridge and recorder tests start, stops cleanly on SIGINT and SIGTERM, also
when started with those signals blocked and ignored (as a thread's signal mask or a
shell's background job pass them on), and stops when the process that started it dies
without a teardown (a runner killed with SIGKILL).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

TESTS = Path(__file__).resolve().parents[1]
PUBLISHER = TESTS / "publisher.py"
# exec keeps a blocked signal mask and ignored signals: what a careless parent leaves
MASKED = (
    "import os, signal, sys; "
    "signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM}); "
    "signal.signal(signal.SIGINT, signal.SIG_IGN); "
    "os.execv(sys.executable, [sys.executable] + sys.argv[1:])"
)
# a parent that starts the publisher, says its pid, then waits to be killed
PARENT = (
    "import subprocess, sys, time; "
    "p = subprocess.Popen([sys.executable] + sys.argv[1:]); "
    "print(f'child {p.pid}', flush=True); "
    "time.sleep(3600)"
)


def gone(pid: int) -> bool:
    import psutil

    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE  # ended, not yet reaped
    except psutil.NoSuchProcess:
        return True


def wait_until(predicate, timeout: float) -> bool:
    import time

    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)
    return True


@pytest.mark.parametrize("masked", [False, True], ids=["plain", "signals-blocked"])
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_stop_signal_stops_it_cleanly(ros_process, signum, masked):
    command = [str(PUBLISHER), "/pub_test/a", "--rate", "200"]
    argv = [sys.executable, "-c", MASKED, *command] if masked else [sys.executable, *command]
    proc = ros_process(argv=argv, name="publisher")
    assert proc.wait_for_output("publishing", 60), proc.output()
    os.kill(proc.pid, signum)  # the process alone, not its group: it must act on its own
    assert wait_until(lambda: not proc.alive(), 30), "still running after " + signum.name
    assert proc.popen.returncode == 0, proc.output()
    assert "stopped cleanly after" in proc.output()


def test_a_stop_signal_during_start_up_stops_it_too(ros_process):
    proc = ros_process(argv=[sys.executable, str(PUBLISHER), "/pub_test/a"], name="publisher")
    os.kill(proc.pid, signal.SIGTERM)  # while Python starts, or it imports rclpy
    assert wait_until(lambda: not proc.alive(), 30), proc.output()


def test_it_stops_when_the_process_that_started_it_dies(ros_process):
    parent = ros_process(
        argv=[sys.executable, "-c", PARENT, str(PUBLISHER), "/pub_test/a", "--rate", "200"],
        name="parent",
    )
    assert parent.wait_for_output("publishing", 60), parent.output()
    child = int(parent.output().split("child ")[1].split()[0])
    os.kill(parent.pid, signal.SIGKILL)  # no teardown, as a killed test runner
    assert wait_until(lambda: gone(child), 30), "the publisher outlived its parent"
    assert "stopped cleanly after" in parent.output()


# An inner pytest run with the suite's conftest: its test starts a publisher, says its pid,
# then fails at once or waits to be stopped.
INNER_CONFTEST = f"""
import importlib.util

_path = {str(TESTS / "conftest.py")!r}
_spec = importlib.util.spec_from_file_location("pam_suite_conftest", _path)
_suite = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_suite)
pytest_configure, pytest_unconfigure = _suite.pytest_configure, _suite.pytest_unconfigure
ros_process = _suite.ros_process
"""
INNER_TEST = f"""
import os, sys, time

def test_starts_a_publisher(ros_process):
    proc = ros_process(argv=[sys.executable, {str(PUBLISHER)!r}, "/pub_test/inner"],
                       name="publisher")
    assert proc.wait_for_output("publishing", 60), proc.output()
    print(f"child {{proc.pid}}", flush=True)
    assert os.environ["INNER_MODE"] == "wait", "failing on purpose"
    time.sleep(3600)
"""


def inner_run(tmp_path, mode: str, masked: bool = False) -> subprocess.Popen:
    (tmp_path / "conftest.py").write_text(INNER_CONFTEST)
    (tmp_path / "test_inner.py").write_text(INNER_TEST)
    (tmp_path / "pytest.ini").write_text("[pytest]\naddopts = -p no:cacheprovider\n")
    prefix = ["-c", MASKED] if masked else []
    return subprocess.Popen(
        [sys.executable, *prefix, "-m", "pytest", "-q", "-s", "-c", str(tmp_path / "pytest.ini"),
         "--rootdir", str(tmp_path), str(tmp_path / "test_inner.py")],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "INNER_MODE": mode}, start_new_session=True)


def child_pid(runner: subprocess.Popen) -> int:
    for line in runner.stdout:
        if line.startswith("child "):
            return int(line.split()[1])
    raise AssertionError(f"the inner test started no publisher (exit {runner.wait()})")


def end(runner: subprocess.Popen) -> None:
    """Kill what is left of an inner run (nothing, when the test passes)."""
    try:
        os.killpg(runner.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    runner.wait()


def test_a_failing_test_s_processes_are_stopped(tmp_path):
    runner = inner_run(tmp_path, "fail")
    try:
        child = child_pid(runner)
        rest = runner.communicate(timeout=120)[0]
        assert runner.returncode == 1 and "failing on purpose" in rest, rest
        assert gone(child), "the failed test's publisher is still running"
    finally:
        end(runner)


@pytest.mark.parametrize("masked", [False, True], ids=["plain", "signals-ignored"])
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT],
                         ids=["SIGTERM", "SIGHUP", "SIGINT"])
def test_a_run_stopped_by_a_signal_stops_its_tests_processes(tmp_path, signum, masked):
    # masked: started as a background job of a script is (SIGINT ignored, so Python installs
    # no KeyboardInterrupt handler) or from a thread that blocks the stop signals
    runner = inner_run(tmp_path, "wait", masked)
    try:
        child = child_pid(runner)
        os.kill(runner.pid, signum)  # the runner alone: a timeout or a closed terminal
        rest = runner.communicate(timeout=120)[0]
        assert runner.returncode == 2 and "KeyboardInterrupt" in rest, rest
        assert gone(child), "the publisher outlived the interrupted run"
    finally:
        end(runner)
