"""Test session set-up shared by every test.

DDS isolation: each pytest session takes a ROS_DOMAIN_ID no other session on
this machine holds (pam_ros.isolation: an flock'ed file per id), and
discovery is limited to localhost, so two `make test` runs at once, or a test
run beside a demo, never see each other's topics. Every process a test starts
through ``ros_process`` is stopped (SIGINT, then SIGKILL) when the test ends, whether it
passed or failed, and also when the run itself is stopped (Ctrl-C, SIGTERM, SIGHUP), even
when it was started with those signals ignored or blocked (a script's background job).
"""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pam_ros.isolation import claim_domain_id

sys.path.insert(0, str(Path(__file__).resolve().parent))  # so tests can `import helpers`

REPO = Path(__file__).resolve().parent.parent
PAM = REPO / ".venv" / "bin" / "pam"
_domain_lock = None  # keeps the flock'ed file open for the whole session


def _claim_domain_id() -> int:
    """Claim the session's domain id, held for the whole session."""
    global _domain_lock
    domain, _domain_lock = claim_domain_id()
    return domain


def pytest_configure(config):
    # Set before any test imports rclpy, and inherited by every child process.
    if "PAM_TEST_DOMAIN_ID" not in os.environ:
        os.environ["PAM_TEST_DOMAIN_ID"] = str(_claim_domain_id())
    os.environ["ROS_DOMAIN_ID"] = os.environ["PAM_TEST_DOMAIN_ID"]
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_STATIC_PEERS", None)
    os.environ.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "0")
    os.environ["PYTHONUNBUFFERED"] = "1"
    # A runner stopped with SIGTERM/SIGHUP (a timeout, a closed terminal) still tears the
    # fixtures down, as on Ctrl-C: the processes tests started live in their own sessions
    # and would otherwise outlive it.
    for signum in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, _interrupt)
    # Started as a script's background job (`make test &`, a harness), the run inherits SIGINT
    # ignored, and Python then installs no KeyboardInterrupt handler: SIGINT did nothing and
    # the run went on. Inherited from a thread that blocks them, the stop signals would not
    # even arrive. Take SIGINT back and unblock all three (children then start with defaults).
    if signal.getsignal(signal.SIGINT) in (signal.SIG_IGN, signal.SIG_DFL, None):
        signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM, signal.SIGHUP})


def _interrupt(signum, _frame):
    raise KeyboardInterrupt(signal.Signals(signum).name)


def pytest_unconfigure(config):
    """Kill what is still running of the processes tests started (a teardown that failed)."""
    for proc in list(_RUNNING):
        proc.kill_group()


_RUNNING: set = set()  # RosProcess instances not stopped yet


class RosProcess:
    """A node (or any command) started as a real process in its own process group."""

    def __init__(self, argv, log_path: Path, env=None):
        self.argv = [str(a) for a in argv]
        self.log_path = log_path
        self._log = open(log_path, "wb")
        self.popen = subprocess.Popen(self.argv, stdout=self._log, stderr=subprocess.STDOUT,
                                      start_new_session=True, env=env)
        _RUNNING.add(self)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.popen.poll() is None

    def signal(self, signum) -> None:
        if self.alive():
            os.killpg(self.popen.pid, signum)

    def kill_group(self) -> None:
        """SIGKILL the whole group (children left behind too) and reap the process, once."""
        if self not in _RUNNING:
            return  # done already: its pid may belong to another process by now
        try:
            os.killpg(self.popen.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        try:
            self.popen.wait(5)
        except subprocess.TimeoutExpired:
            pass
        _RUNNING.discard(self)
        self._log.close()

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT, wait, then SIGKILL the whole group; return the exit code."""
        if self.alive():
            self.signal(signal.SIGINT)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                pass
        self.kill_group()
        return self.popen.returncode

    def wait_for_output(self, text: str, timeout: float = 15.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.output():
                return True
            if not self.alive():
                return text in self.output()
            time.sleep(0.05)
        return False


@pytest.fixture
def ros_process(tmp_path):
    """Start processes for a test: ``ros_process("pam_sim", "sim", "--ros-args", ...)``
    runs ``pam run PKG EXE ...``; ``ros_process(argv=[...])`` runs any command.
    All are stopped at the end of the test, whatever happened."""
    started: list[RosProcess] = []

    def start(*pam_run_args, argv=None, name=None, env=None):
        command = argv if argv is not None else [PAM, "run", *pam_run_args]
        label = name or "-".join(
            str(a) for a in (pam_run_args[:2] or [Path(str(command[0])).name]))
        proc = RosProcess(command, tmp_path / f"{label}-{len(started)}.log", env=env)
        started.append(proc)
        return proc

    try:
        yield start
    finally:
        try:
            for proc in reversed(started):
                proc.stop()
        finally:  # an error or a second Ctrl-C stopping one still kills the rest
            for proc in started:
                proc.kill_group()


@pytest.fixture
def spare_domain_id():
    """A second free ROS_DOMAIN_ID, claimed like the session's, for isolation tests:
    processes started with it (``env={**os.environ, "ROS_DOMAIN_ID": str(id)}``)
    must stay invisible to the session's domain."""
    # Exclude the session's id: with PAM_TEST_DOMAIN_ID given, it is not locked here.
    domain, handle = claim_domain_id(exclude={int(os.environ["ROS_DOMAIN_ID"])})
    try:
        yield domain
    finally:
        handle.close()


@pytest.fixture
def rclpy_node():
    """An rclpy node in the test process (same isolated domain as the children)."""
    # rclpy: 0.1-0.2 s to import, which lint and unit sessions (they never use this fixture) skip
    import rclpy
    from rclpy.node import Node

    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node(f"pam_test_{os.getpid()}_{random.randrange(1 << 30)}", context=context)
    try:
        yield node
    finally:
        node.destroy_node()
        context.try_shutdown()
