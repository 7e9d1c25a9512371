"""Launch files and config/rig.yaml name only things that exist in the install space.

launch_ros is not installable here, so the launch files are read with ``ast``:
every ``Node(package=..., executable=..., name=..., parameters=[...])`` must
name a built executable (``install/<pkg>/lib/<pkg>/<exe>``), an installed
parameter file, and a node name that the node's own source gives itself and
that rig.yaml configures. Whether each rig.yaml parameter is one the node
declares is checked against the running nodes in
tests/integration/test_workspace_rig_yaml.py.
"""
from __future__ import annotations

import ast
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
SRC = REPO / "pam_ws" / "src"
INSTALL = REPO / "pam_ws" / "install"
BRINGUP = SRC / "pam_bringup"
LAUNCH_FILES = sorted((BRINGUP / "launch").glob("*.launch.py"))
RIG_YAML = BRINGUP / "config" / "rig.yaml"


# ---------------------------------------------------------------- reading launch files

class LaunchValue:
    """A launch-time value (LaunchConfiguration('x')): known only when launching."""

    def __init__(self, argument: str):
        self.argument = argument


class LinkValue:
    """rig.launch.py's LinkValue(name, baud, rig_config): a value computed from the link's baud."""

    def __init__(self, name: str, baud: LaunchValue, rig_config: str):
        self.name, self.baud, self.rig_config = name, baud, rig_config


@dataclass
class LaunchedNode:
    package: str
    executable: str
    name: str | None
    parameters: list = field(default_factory=list)  # file paths (str) and dicts
    arguments: list = field(default_factory=list)


@dataclass
class LaunchFile:
    nodes: list[LaunchedNode]
    declared_arguments: set[str]
    used_arguments: set[str]


def _share_directory(package: str) -> str:
    return str(INSTALL / package / "share" / package)


class _Evaluator:
    """Evaluates the small expression language launch files use, with launch-time values kept symbolic."""

    def __init__(self):
        self.names: dict[str, object] = {}
        self.used_arguments: set[str] = set()

    def __call__(self, node: ast.AST):
        if isinstance(node, ast.Constant):
            return node.value
        if isinstance(node, ast.Name):
            if node.id not in self.names:
                raise ValueError(f"line {node.lineno}: {node.id} is not a simple assignment")
            return self.names[node.id]
        if isinstance(node, (ast.List, ast.Tuple)):
            return [self(e) for e in node.elts]
        if isinstance(node, ast.Dict):
            return {self(k): self(v) for k, v in zip(node.keys, node.values)}
        if isinstance(node, ast.Call):
            callee = ast.unparse(node.func)
            args = [self(a) for a in node.args]
            if callee == "os.path.join":
                return os.path.join(*args)
            if callee == "get_package_share_directory":
                return _share_directory(args[0])
            if callee == "LaunchConfiguration":
                self.used_arguments.add(args[0])
                return LaunchValue(args[0])
            if callee == "LinkValue":
                return LinkValue(*args)
        raise ValueError(f"line {node.lineno}: cannot evaluate {ast.unparse(node)}")


def read_launch_file(path: Path) -> LaunchFile:
    tree = ast.parse(path.read_text(), filename=str(path))
    functions = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description"]
    assert len(functions) == 1, f"{path.name}: no generate_launch_description()"
    evaluate = _Evaluator()
    for statement in functions[0].body:  # simple `name = expr` assignments, in order
        if isinstance(statement, ast.Assign) and len(statement.targets) == 1 \
                and isinstance(statement.targets[0], ast.Name):
            evaluate.names[statement.targets[0].id] = evaluate(statement.value)
    nodes, declared = [], set()
    for call in ast.walk(functions[0]):
        if not isinstance(call, ast.Call):
            continue
        callee = ast.unparse(call.func)
        kwargs = {k.arg: k.value for k in call.keywords}
        if callee == "Node":
            nodes.append(LaunchedNode(
                package=evaluate(kwargs["package"]), executable=evaluate(kwargs["executable"]),
                name=evaluate(kwargs["name"]) if "name" in kwargs else None,
                parameters=evaluate(kwargs["parameters"]) if "parameters" in kwargs else [],
                arguments=evaluate(kwargs["arguments"]) if "arguments" in kwargs else []))
            if "condition" in kwargs:
                for inner in ast.walk(kwargs["condition"]):
                    if isinstance(inner, ast.Call):
                        try:
                            evaluate(inner)
                        except ValueError:
                            pass
        elif callee == "DeclareLaunchArgument":
            declared.add(evaluate(call.args[0]))
    return LaunchFile(nodes, declared, evaluate.used_arguments)


# ---------------------------------------------------------------- what the packages provide

def entry_points(package: str) -> dict[str, str]:
    """console_scripts of a package's setup.py: executable -> module."""
    tree = ast.parse((SRC / package / "setup.py").read_text())
    found = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == "console_scripts":
                    for item in value.elts:
                        exe, target = (s.strip() for s in item.value.split("="))
                        found[exe] = target.split(":")[0]
    return found


def node_name_in_source(module: str) -> str | None:
    """The name a node module gives its node: ``super().__init__("name", ...)``, ``Node("name")``
    or the node class's ``NODE_NAME = "name"``."""
    path = SRC / module.split(".")[0] / Path(*module.split(".")).with_suffix(".py")
    if not path.is_file():
        return None
    tree = ast.parse(path.read_text())
    names = {call.args[0].value for call in ast.walk(tree)
             if isinstance(call, ast.Call) and ast.unparse(call.func) in ("super().__init__", "Node")
             and call.args and isinstance(call.args[0], ast.Constant) and isinstance(call.args[0].value, str)}
    names |= {node.value.value for node in ast.walk(tree)
              if isinstance(node, ast.Assign)
              and [ast.unparse(t) for t in node.targets] == ["NODE_NAME"]
              and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str)}
    assert len(names) <= 1, f"{module}: several node names {names}"
    return names.pop() if names else None


def suite_executables() -> dict[tuple[str, str], str]:
    """(package, executable) -> node module, for every package of the workspace."""
    return {(pkg.name, exe): module
            for pkg in sorted(SRC.iterdir()) if (pkg / "setup.py").is_file()
            for exe, module in entry_points(pkg.name).items()}


ANY_NAMESPACE = "/**/"  # rig.yaml's keys: the node in any namespace


def rig_config() -> dict:
    """rig.yaml's sections by node name (its keys are ``/**/NAME``)."""
    return {key.removeprefix(ANY_NAMESPACE): value
            for key, value in yaml.safe_load(RIG_YAML.read_text()).items()}


# ---------------------------------------------------------------- tests

def test_both_launch_files_exist():
    assert {p.name for p in LAUNCH_FILES} == {"sim.launch.py", "rig.launch.py"}


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=lambda p: p.name)
def test_launched_executables_are_built(path):
    launch = read_launch_file(path)
    assert launch.nodes
    for node in launch.nodes:
        exe = INSTALL / node.package / "lib" / node.package / node.executable
        assert exe.is_file() and os.access(exe, os.X_OK), f"{path.name}: {exe} is not built (make setup)"
        assert (node.package, node.executable) in suite_executables()


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=lambda p: p.name)
def test_launched_nodes_load_the_installed_rig_yaml(path):
    installed = INSTALL / "pam_bringup" / "share" / "pam_bringup" / "config" / "rig.yaml"
    assert installed.is_file(), "config/rig.yaml is not installed: run `make setup`"
    assert installed.read_text() == RIG_YAML.read_text()
    config = rig_config()
    for node in read_launch_file(path).nodes:
        files = [p for p in node.parameters if isinstance(p, str)]
        if node.parameters or node.name in config:
            assert files == [str(installed)], f"{path.name}: {node.executable} loads {files}"


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=lambda p: p.name)
def test_launched_node_names_are_the_nodes_own_and_configured_in_rig_yaml(path):
    config = rig_config()
    modules = suite_executables()
    for node in read_launch_file(path).nodes:
        own = node_name_in_source(modules[(node.package, node.executable)])
        if node.name is not None and own is not None:  # else: no rename / node module not written yet
            assert node.name == own, f"{path.name}: {node.executable} names itself {own!r}, launch says {node.name!r}"
        if node.parameters:
            assert node.name in config, f"{path.name}: node {node.name!r} has no section in rig.yaml"


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_arguments_are_declared_and_overrides_are_documented_in_rig_yaml(path):
    launch = read_launch_file(path)
    assert launch.used_arguments <= launch.declared_arguments
    config = rig_config()
    for node in launch.nodes:
        for override in (p for p in node.parameters if isinstance(p, dict)):
            # what the link's baud gives is computed there, so rig.yaml must not say it too
            computed = {k for k, v in override.items() if isinstance(v, LinkValue)}
            assert set(override) - computed <= set(config[node.name]["ros__parameters"]), \
                f"{path.name}: {node.name} overrides {set(override)} not listed in rig.yaml"
            assert not computed & set(config[node.name]["ros__parameters"]) - {"baud"}, \
                f"{path.name}: rig.yaml repeats {computed} that the baud gives {node.name}"


def test_rig_launch_takes_the_port_and_sim_launch_can_record():
    rig = read_launch_file(BRINGUP / "launch" / "rig.launch.py")
    assert {n.executable for n in rig.nodes} == {"driver", "tracker"}
    driver = next(n for n in rig.nodes if n.executable == "driver")
    assert any(isinstance(p, dict) and getattr(p.get("port"), "argument", None) == "port" for p in driver.parameters)
    sim = read_launch_file(BRINGUP / "launch" / "sim.launch.py")
    assert {n.executable for n in sim.nodes} == {"sim", "tracker", "recorder"}
    assert "record" in sim.declared_arguments
    recorder = next(n for n in sim.nodes if n.executable == "recorder")
    output = recorder.arguments[recorder.arguments.index("-o") + 1]
    assert isinstance(output, LaunchValue) and output.argument == "bag"


def test_rig_yaml_is_a_ros2_parameter_file():
    keys = list(yaml.safe_load(RIG_YAML.read_text()))
    assert all(key.startswith(ANY_NAMESPACE) for key in keys), \
        f"rig.yaml keys must be /**/NODE so they apply under a namespace too: {keys}"
    config = rig_config()
    assert isinstance(config, dict) and config
    for node, section in config.items():
        assert re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", node), node
        assert set(section) == {"ros__parameters"}, f"{node}: only ros__parameters belongs at this level"
        for name, value in section["ros__parameters"].items():
            assert isinstance(value, (bool, int, float, str, list)), f"{node}.{name}: {value!r}"
            if isinstance(value, list):  # ROS array parameters hold one type
                assert value and len({type(v) for v in value}) == 1, f"{node}.{name}: {value!r}"


@pytest.mark.parametrize("section", sorted(rig_config()), ids=str)
def test_every_rig_yaml_section_is_a_node_of_the_suite(section):
    names = {}
    for (package, exe), module in suite_executables().items():
        own = node_name_in_source(module)
        names[own or exe] = (package, exe, own is not None)
    assert section in names, f"rig.yaml section {section!r} names no node of the suite ({sorted(names)})"
    package, exe, written = names[section]
    if not written:
        pytest.skip(f"{package}/{exe}: node module not written yet; name assumed to be {exe!r}")


def test_rig_yaml_keeps_the_contract_safety_defaults():
    config = rig_config()
    for node in ("driver", "sim"):
        assert config[node]["ros__parameters"]["max_pressure"] == 6.0e5  # Pa, interfaces.md
    assert config["driver"]["ros__parameters"]["watchdog_timeout"] == 0.2
    assert config["driver"]["ros__parameters"]["protocol"] in ("v1", "v2")


def test_launch_reader_rejects_what_it_cannot_evaluate(tmp_path):
    bad = tmp_path / "bad.launch.py"
    bad.write_text("def generate_launch_description():\n"
                   "    return LaunchDescription([Node(package=pick(), executable='x')])\n")
    with pytest.raises(ValueError, match="cannot evaluate pick()"):
        read_launch_file(bad)


def test_the_rigs_sensor_rate_and_latency_have_one_source_the_baud():
    """rig.yaml says neither; rig.launch.py and `pam rig` both take them from link_figures."""
    from pam_bringup import rig
    from pam_core.driver.codec import link_figures, link_latency

    tracker = rig_config()["tracker"]["ros__parameters"]
    assert not {"sensor_rate", "latency"} & set(tracker), "rig.yaml hard-codes a link figure"
    launch = read_launch_file(BRINGUP / "launch" / "rig.launch.py")
    assert "baud" in launch.declared_arguments
    by_name = {n.name: next(p for p in n.parameters if isinstance(p, dict)) for n in launch.nodes}
    for node, name in (("tracker", "sensor_rate"), ("tracker", "latency"), ("driver", "baud")):
        value = by_name[node][name]
        assert isinstance(value, LinkValue) and value.name == name, (node, name)
        assert value.baud.argument == "baud" and value.rig_config.endswith("config/rig.yaml")
    # LinkValue computes with the functions `pam rig` uses, nothing else
    tree = ast.parse((BRINGUP / "launch" / "rig.launch.py").read_text())
    perform = next(f for f in ast.walk(tree) if isinstance(f, ast.FunctionDef) and f.name == "perform")
    called = {ast.unparse(c.func) for c in ast.walk(perform) if isinstance(c, ast.Call)}
    assert {"configured_baud", "tracker_link_parameters"} <= called, called
    baud = rig.configured_baud([RIG_YAML])
    assert baud == 9600
    sensor_rate, latency = link_figures(baud)
    assert rig.tracker_link_parameters(baud) == {"sensor_rate": sensor_rate, "latency": latency}
    assert latency == link_latency(9600) == pytest.approx(0.0249, abs=1e-4)
    assert sensor_rate == pytest.approx(9600 / 170)
    children = {c.name: c.argv for c in rig.rig_children("/dev/ttyUSB9", baud, [], None, "",
                                                            None)}
    assert f"sensor_rate:={sensor_rate!r}" in children["tracker"]
    assert f"latency:={latency!r}" in children["tracker"]
    assert "baud:=9600" in children["driver"]