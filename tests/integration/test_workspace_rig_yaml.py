"""config/rig.yaml applies to the real nodes: every parameter it sets is one the node declares,
and the running node holds the file's value (right name, right type).

Checked twice: against the nodes' settings declarations (every key declared, every value
passing the node's checks), and on the running nodes, started as
`pam run PKG EXE --ros-args --params-file <installed rig.yaml>`, all at once, and asked
through their get_parameters services.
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

# rig.yaml section (= node name) -> (package, executable)
NODES = {
    "driver": ("pam_driver", "driver"),
    "sim": ("pam_sim", "sim"),
    "virtual_pic": ("pam_sim", "virtual_pic"),
    "tracker": ("pam_controller", "tracker"),
}
ANY_NAMESPACE = "/**/"  # rig.yaml's keys: the node in any namespace


def rig_sections(path: Path) -> dict:
    """rig.yaml's sections by node name."""
    return {key.removeprefix(ANY_NAMESPACE): value
            for key, value in yaml.safe_load(path.read_text()).items()}


RIG = rig_sections(SRC / "pam_bringup" / "config" / "rig.yaml")
SECTIONS = sorted(RIG)
# Given after the file (so they win): the virtual PIC's link must not collide with anyone's.
OVERRIDES = {"virtual_pic": {"link": "pic_link"}}  # relative: placed in the fixture's tmp dir


def check_driver(values: dict, tmp_path) -> None:
    from pam_core.driver.config import DriverSettings, configure, rig_defaults, set_defaults
    from pam_core.settings import build, spec_of

    rig = rig_defaults(values.get("params_file", spec_of(DriverSettings, "params_file").default))
    configure(build(DriverSettings, values, defaults=set_defaults(rig)), rig)


def check_sim(values: dict, tmp_path) -> None:
    from pam_core.settings import build, load_params_file, rating_defaults, spec_of
    from pam_core.sim.settings import SimSettings
    from pam_core.sim.sim_core import SimCore

    params = load_params_file(values.get("params_file",
                                         spec_of(SimSettings, "params_file").default))
    SimCore.from_settings(build(SimSettings, values, defaults=rating_defaults(params)), params)


def check_virtual_pic(values: dict, tmp_path) -> None:
    import dataclasses

    from pam_core.settings import build, load_params_file
    from pam_core.sim.settings import VirtualPicSettings
    from pam_core.sim.virtual_pic import VirtualPicConfig

    settings = build(VirtualPicSettings, values)
    load_params_file(settings.params_file)
    # whether the link path is free is the running machine's business: checked in a tmp dir
    VirtualPicConfig.from_settings(dataclasses.replace(settings, link=str(tmp_path / "pic")))


# The nodes whose settings this checks; the tracker's section is checked with the tracker's.
CHECKS = {"driver": check_driver, "sim": check_sim, "virtual_pic": check_virtual_pic}


@pytest.mark.parametrize("section", sorted(CHECKS))
def test_every_rig_yaml_key_is_declared_and_every_value_passes_the_nodes_checks(section,
                                                                                 tmp_path):
    values = RIG[section]["ros__parameters"]
    CHECKS[section](values, tmp_path)    # SettingError names an unknown key or a bad value


def test_rig_yaml_holds_the_rigs_values():
    from pam_core.driver.config import rig_defaults

    driver, pic = RIG["driver"]["ros__parameters"], RIG["virtual_pic"]["ros__parameters"]
    assert driver["baud"] == 9600 and driver["protocol"] == "v2"
    assert pic["baud"] == driver["baud"] and pic["protocol"] == driver["protocol"]
    rating = rig_defaults(driver["params_file"]).valve.max_pressure
    for section in ("driver", "sim"):
        assert RIG[section]["ros__parameters"]["max_pressure"] == rating
    # the rig's hardware and safety values are on record in the file
    assert {"port", "baud", "protocol", "params_file", "max_pressure", "watchdog_timeout"} \
        <= set(driver)


@pytest.fixture(scope="module")
def running_nodes(tmp_path_factory):
    """Every node of rig.yaml, started with it; the virtual PIC's link kept private."""
    logs = tmp_path_factory.mktemp("rig_nodes")
    started = {}
    for section in SECTIONS:
        package, exe = NODES[section]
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
