"""config/rig.yaml applies to the real nodes: every parameter it sets is one the node declares,
and the running node holds the file's value (right name, right type).

The nodes are started as `pam run PKG EXE --ros-args --params-file <installed rig.yaml>`,
all at once, and asked through their get_parameters services. A section whose
node module is not written yet is skipped.
"""
from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from helpers import spin_until

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
PAM = REPO / ".venv" / "bin" / "pam"
SRC = REPO / "pam_ws" / "src"
RIG_YAML = REPO / "pam_ws" / "install" / "pam_bringup" / "share" / "pam_bringup" / "config" / "rig.yaml"

# rig.yaml section (= node name) -> (package, executable, node module)
NODES = {
    "driver": ("pam_driver", "driver", "pam_driver/driver_node.py"),
    "sim": ("pam_sim", "sim", "pam_sim/sim_node.py"),
    "virtual_pic": ("pam_sim", "virtual_pic", "pam_sim/virtual_pic_node.py"),
    "tracker": ("pam_controller", "tracker", "pam_controller/tracker_node.py"),
}
ANY_NAMESPACE = "/**/"  # rig.yaml's keys: the node in any namespace


def rig_sections(path: Path) -> dict:
    """rig.yaml's sections by node name."""
    return {key.removeprefix(ANY_NAMESPACE): value
            for key, value in yaml.safe_load(path.read_text()).items()}


SECTIONS = sorted(rig_sections(SRC / "pam_bringup" / "config" / "rig.yaml"))
# Given after the file (so they win): the virtual PIC's link must not collide with anyone's.
OVERRIDES = {"virtual_pic": {"link": "pic_link"}}  # relative: placed in the fixture's tmp dir


def written(section: str) -> bool:
    package, _exe, module = NODES[section]
    return (SRC / package / module).is_file()


@pytest.fixture(scope="module")
def running_nodes(tmp_path_factory):
    """Every written node of rig.yaml, started with it; the virtual PIC's link kept private."""
    logs = tmp_path_factory.mktemp("rig_nodes")
    started = {}
    for section in SECTIONS:
        if section not in NODES or not written(section):
            continue
        package, exe, _ = NODES[section]
        overrides = {name: str(logs / value) for name, value in OVERRIDES.get(section, {}).items()}
        extra = [a for name, value in overrides.items() for a in ("-p", f"{name}:={value}")]
        log = open(logs / f"{section}.log", "wb")
        started[section] = (subprocess.Popen(
            [PAM, "run", package, exe, "--ros-args", "--params-file", str(RIG_YAML), *extra],
            stdout=log, stderr=subprocess.STDOUT, start_new_session=True), logs / f"{section}.log", overrides)
    try:
        yield started
    finally:
        for popen, *_ in started.values():
            if popen.poll() is None:
                os.killpg(popen.pid, signal.SIGINT)
        for popen, *_ in started.values():
            try:
                popen.wait(15)
            except subprocess.TimeoutExpired:
                os.killpg(popen.pid, signal.SIGKILL)
                popen.wait(5)


@pytest.fixture(scope="module")
def parameter_client():
    import rclpy
    from rclpy.node import Node

    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node(f"pam_test_rig_yaml_{os.getpid()}", context=context)
    try:
        yield node
    finally:
        node.destroy_node()
        context.try_shutdown()


def get_parameters(client_node, node_name: str, names: list[str], timeout: float) -> dict:
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python

    client = client_node.create_client(GetParameters, f"/{node_name}/get_parameters")
    try:
        assert spin_until(client_node, client.service_is_ready, timeout), \
            f"no /{node_name}/get_parameters service: is the node named {node_name!r}?"
        # A reply sent before the server has matched our reply reader is lost (a known DDS
        # service race), so ask again every few seconds until the deadline.
        deadline = time.monotonic() + timeout
        while True:
            future = client.call_async(GetParameters.Request(names=names))
            if spin_until(client_node, future.done, min(5.0, max(0.1, deadline - time.monotonic()))):
                break
            client.remove_pending_request(future)
            assert time.monotonic() < deadline, f"/{node_name}/get_parameters did not answer"
        values = future.result().values
        return {name: (value.type, parameter_value_to_python(value)) for name, value in zip(names, values)}
    finally:
        client_node.destroy_client(client)


def test_rig_yaml_names_only_known_nodes():
    assert set(SECTIONS) <= set(NODES), f"rig.yaml sections without a node: {set(SECTIONS) - set(NODES)}"


@pytest.mark.parametrize("section", SECTIONS)
def test_node_declares_and_holds_every_rig_yaml_parameter(section, running_nodes, parameter_client):
    from rcl_interfaces.msg import ParameterType

    if section not in running_nodes:
        pytest.skip(f"{NODES[section][2]} is not written yet")
    popen, log, overrides = running_nodes[section]
    wanted = {**rig_sections(RIG_YAML)[section]["ros__parameters"], **overrides}
    try:
        got = get_parameters(parameter_client, section, sorted(wanted), timeout=60)
    finally:
        if popen.poll() is not None:
            pytest.fail(f"{section} exited ({popen.returncode}):\n{log.read_text()}")
    undeclared = sorted(name for name, (kind, _) in got.items() if kind == ParameterType.PARAMETER_NOT_SET)
    assert not undeclared, f"rig.yaml sets {undeclared} for {section}, which does not declare them"
    for name, expected in wanted.items():
        kind, value = got[name]
        assert value == expected and type(value) is type(expected), \
            f"{section}.{name}: rig.yaml {expected!r}, node holds {value!r}"
