"""`pam run` signal handling and `pam topic list | echo | hz` against real processes.

The node under `pam run` is a throw-away ament package in tmp_path (so these
tests do not depend on the suite's nodes); its executables are shell scripts
and tests/publisher.py.
"""
from __future__ import annotations

import os
import re
import signal
import stat
import subprocess
import sys
import time
import uuid
from pathlib import Path

import psutil
import pytest
import yaml

pytestmark = pytest.mark.integration

TESTS = Path(__file__).resolve().parents[1]
PAM = TESTS.parent / ".venv" / "bin" / "pam"
PUBLISHER = TESTS / "publisher.py"

# Counts the signals it gets: a forwarded signal must arrive exactly once.
COUNTER_SCRIPT = """#!/bin/sh
n=0
trap 'n=$((n+1)); echo "signal $n"' INT TERM USR1
echo ready
while [ $n -eq 0 ]; do sleep 0.05; done
sleep 0.5; sleep 0.5
echo "exit after $n"
"""


@pytest.fixture
def fake_package(tmp_path):
    """Environment whose ament index also holds ``pam_fake`` (pub, sleeper, counter)."""
    root = tmp_path / "prefix"
    (root / "share" / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
    (root / "share" / "ament_index" / "resource_index" / "packages" / "pam_fake").write_text("")
    lib = root / "lib" / "pam_fake"
    lib.mkdir(parents=True)
    scripts = {
        "pub": f'#!/bin/sh\nexec "{sys.executable}" "{PUBLISHER}" "$@"\n',
        "sleeper": "#!/bin/sh\necho ready\nexec sleep 60\n",
        "counter": COUNTER_SCRIPT,
    }
    for name, body in scripts.items():
        (lib / name).write_text(body)
        (lib / name).chmod(0o755 | stat.S_IXUSR)
    return {**os.environ, "AMENT_PREFIX_PATH": f"{root}:{os.environ.get('AMENT_PREFIX_PATH', '')}"}


def unique_topic(stem: str) -> str:
    return f"/pamtest_{stem}_{uuid.uuid4().hex[:8]}"


def child_of(pid: int, timeout: float = 15.0) -> psutil.Process:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        children = psutil.Process(pid).children()
        if children:
            return children[0]
        time.sleep(0.05)
    raise AssertionError(f"pam run (pid {pid}) started no child")


def gone(proc: psutil.Process, timeout: float = 10.0) -> bool:
    try:
        proc.wait(timeout)
    except psutil.TimeoutExpired:
        return False
    return True


# ---------------------------------------------------------------- pam run

@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_to_pam_alone_stops_the_node_cleanly(ros_process, fake_package, signum):
    proc = ros_process(argv=[PAM, "run", "pam_fake", "pub", unique_topic("sig"), "--rate", "20"],
                       env=fake_package)
    assert proc.wait_for_output("publishing", timeout=30), proc.output()
    node = child_of(proc.pid)
    os.kill(proc.pid, signum)  # the pam process only, not its group
    assert proc.popen.wait(20) == 0, proc.output()
    assert "stopped cleanly after" in proc.output()
    assert gone(node)


def test_signal_to_the_group_reaches_the_node_exactly_once(ros_process, fake_package):
    proc = ros_process(argv=[PAM, "run", "pam_fake", "counter"], env=fake_package)
    assert proc.wait_for_output("ready", timeout=30), proc.output()
    proc.signal(signal.SIGINT)  # killpg, as a Ctrl-C or the test fixture's stop() does
    assert proc.popen.wait(20) == 0, proc.output()
    assert "exit after 1" in proc.output(), proc.output()


def test_user_signals_are_forwarded_too(ros_process, fake_package):
    # The virtual PIC's fault injection (SIGUSR1 stall, SIGUSR2 unplug) must work through pam run.
    proc = ros_process(argv=[PAM, "run", "pam_fake", "counter"], env=fake_package)
    assert proc.wait_for_output("ready", timeout=30), proc.output()
    os.kill(proc.pid, signal.SIGUSR1)
    assert proc.popen.wait(20) == 0, proc.output()
    assert "exit after 1" in proc.output(), proc.output()


def test_node_ignores_nothing_even_when_pam_was_started_ignoring_sigint(ros_process, fake_package):
    # A non-interactive shell starts background jobs with SIGINT ignored; exec keeps that.
    proc = ros_process(argv=["bash", "-c", f"trap '' INT; exec {PAM} run pam_fake sleeper"], env=fake_package)
    assert proc.wait_for_output("ready", timeout=30), proc.output()
    node = child_of(proc.pid)
    os.kill(proc.pid, signal.SIGINT)
    assert proc.popen.wait(20) == 128 + signal.SIGINT  # sleep died of SIGINT, reported shell-style
    assert gone(node)


def test_killing_pam_kills_the_node(ros_process, fake_package):
    proc = ros_process(argv=[PAM, "run", "pam_fake", "sleeper"], env=fake_package)
    assert proc.wait_for_output("ready", timeout=30), proc.output()
    node = child_of(proc.pid)
    os.kill(proc.pid, signal.SIGKILL)  # no chance to forward anything
    assert gone(node), "the node outlived pam run"


def test_unknown_package_and_executable_exit_1_with_a_clear_error():
    done = subprocess.run([PAM, "run", "pam_nowhere", "sim"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 1 and "package 'pam_nowhere' not found" in done.stderr
    done = subprocess.run([PAM, "run", "pam_sim", "nope"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 1
    assert "no executable 'nope' in package 'pam_sim' (found: sim, virtual_pic)" in done.stderr


# ---------------------------------------------------------------- pam topic

@pytest.fixture(scope="module")
def float_publisher(tmp_path_factory):
    """tests/publisher.py publishing Float64 0, 1, 2, ... at 20 Hz for the whole module."""
    topic = unique_topic("float")
    log = tmp_path_factory.mktemp("publisher") / "publisher.log"
    with open(log, "wb") as out:
        popen = subprocess.Popen([sys.executable, str(PUBLISHER), topic, "--rate", "20"],
                                 stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while "publishing" not in log.read_text() and time.monotonic() < deadline:
            assert popen.poll() is None, log.read_text()
            time.sleep(0.05)
        yield topic
    finally:
        os.killpg(popen.pid, signal.SIGINT)
        try:
            popen.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(popen.pid, signal.SIGKILL)
            popen.wait(5)


def pam_topic(*args, timeout=90, env=None) -> subprocess.CompletedProcess:
    return subprocess.run([PAM, "topic", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=env)


def yaml_documents(text: str) -> list[dict]:
    assert text.endswith("---\n"), text[-200:]
    return [yaml.safe_load(doc) for doc in text.split("---\n")[:-1]]


def test_topic_list_shows_names_and_types(float_publisher):
    for _attempt in range(3):  # discovery under load can take longer than one spin
        done = pam_topic("list", "-t", "--spin-time", "3")
        assert done.returncode == 0, done.stderr
        if f"{float_publisher} [std_msgs/msg/Float64]" in done.stdout.splitlines():
            break
    else:
        pytest.fail(f"{float_publisher} not listed:\n{done.stdout}")
    names = [line.split(" ")[0] for line in done.stdout.splitlines()]
    assert names == sorted(names) and "/rosout" in names
    plain = pam_topic("list", "--spin-time", "0")
    assert plain.returncode == 0 and all(" " not in line for line in plain.stdout.splitlines())


def test_topic_echo_once_prints_one_yaml_document_of_the_graph_type(ros_process):
    topic = unique_topic("joint")
    ros_process(argv=[sys.executable, PUBLISHER, topic, "--rate", "20", "--kind", "joint_state"])
    done = pam_topic("echo", topic, "--once", "--timeout", "60")  # waits for the topic to appear
    assert done.returncode == 0, done.stderr
    [doc] = yaml_documents(done.stdout)
    assert list(doc) == ["header", "name", "position", "velocity", "effort"]
    assert doc["name"] == ["muscle", "elbow"]
    assert doc["header"]["stamp"]["nanosec"] == 0
    assert doc["position"] == [pytest.approx(0.001 * doc["header"]["stamp"]["sec"]), 0.5]
    assert doc["effort"] == []


def test_topic_echo_streams_until_sigint(ros_process, float_publisher):
    echo = ros_process(argv=[PAM, "topic", "echo", float_publisher])
    deadline = time.monotonic() + 60
    while echo.output().count("---\n") < 5 and time.monotonic() < deadline:
        assert echo.alive(), echo.output()
        time.sleep(0.1)
    os.kill(echo.pid, signal.SIGINT)
    assert echo.popen.wait(20) == 0, echo.output()
    text = echo.output()
    values = [doc["data"] for doc in yaml_documents(text[:text.rindex("---\n") + 4])]
    assert len(values) >= 5
    assert values == [values[0] + i for i in range(len(values))]  # reliable QoS: none lost, in order


def test_topic_echo_unknown_type_and_missing_topic_are_clear_errors(float_publisher):
    done = pam_topic("echo", float_publisher, "nope_msgs/msg/Thing", "--once", "--timeout", "5")
    assert done.returncode == 1
    assert "unknown message type nope_msgs/msg/Thing" in done.stderr and done.stdout == ""
    done = pam_topic("echo", unique_topic("absent"), "--timeout", "2")
    assert done.returncode == 1 and "no messages on" in done.stderr
    assert "within 2 s (the topic did not appear)" in done.stderr


def test_topic_hz_measures_the_publishers_rate(float_publisher):
    done = pam_topic("hz", float_publisher, "--window", "40", "--duration", "4", "--timeout", "60")
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    rates = [float(line.split(":")[1]) for line in lines if line.startswith("average rate:")]
    assert rates, done.stdout
    assert 15.0 < rates[-1] < 25.0, done.stdout  # a 20 Hz wall timer, on a loaded machine
    detail = lines[lines.index(f"average rate: {rates[-1]:.3f}") + 1]
    match = re.fullmatch(r"\tmin: (\S+)s max: (\S+)s std dev: (\S+)s window: (\d+)", detail)
    assert match, detail
    low, high, std_dev = (float(match.group(i)) for i in (1, 2, 3))
    # receive times: two messages can land in the same millisecond after a scheduling stall
    # (printed to the millisecond: allow half a millisecond of rounding)
    assert 0.0 <= low <= 1 / rates[-1] + 5e-4 and 1 / rates[-1] <= high + 5e-4 and std_dev >= 0.0
    assert 2 <= int(match.group(4)) <= 40
