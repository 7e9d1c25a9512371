"""
The import map of pam_ws/src: no circle, no arrow up the layers, no oversized module.

Every ``.py`` under ``pam_ws/src/<package>/`` is parsed (``ast``): each import
statement counts, at module level or inside a function, a class or an ``if`` (an
import hidden in a function is still an arrow). The layers are those of
docs/architecture.md, bottom to top:

- ``pam_model``: physics and data; imports nothing of the suite;
- ``pam_core``: the nodes' pure cores; only ``pam_model``;
- ``pam_ros``: what every node shares on the ROS side; ``pam_model``, ``pam_core``;
- the node floor, ``pam_driver``, ``pam_sim``, ``pam_controller``, ``pam_bag``,
  ``pam_bridge``: the layers below, no other node package and never ``pam_bringup``;
- ``pam_bringup``: the ``pam`` command, launch files; any package.

``pam_model`` and ``pam_core`` never import rclpy nor any other ROS Python package.
A module over ``MAX_LINES`` lines carries its reason in its module docstring, a line
that begins ``Size:``.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "pam_ws" / "src"
NODE_FLOOR = frozenset({"pam_driver", "pam_sim", "pam_controller", "pam_bag", "pam_bridge"})
ALLOWED = {                               # package -> the suite's packages it may import
    "pam_model": frozenset(),
    "pam_core": frozenset({"pam_model"}),
    "pam_ros": frozenset({"pam_model", "pam_core"}),
    **{node: frozenset({"pam_model", "pam_core", "pam_ros"}) for node in NODE_FLOOR},
    "pam_bringup": frozenset({"pam_model", "pam_core", "pam_ros"}) | NODE_FLOOR,
}
NO_ROS = ("pam_model", "pam_core")
ROS_MODULES = ("rclpy", "rosidl_runtime_py", "rosbag2_py", "launch", "launch_ros",
               "ament_index_python", "rosidl_parser")
MAX_LINES = 800


def _is_ros_module(name: str) -> bool:
    top = name.split(".")[0]
    return top in ROS_MODULES or top.endswith("_msgs") or top.endswith("_srvs")


class Module:
    """One parsed file: its dotted name (None outside a package tree), package, imports."""

    def __init__(self, path: Path):
        self.path = path
        relative = path.relative_to(SRC)
        self.package = relative.parts[0]
        inside = relative.parts[1:]
        self.name = None
        self.is_package = path.name == "__init__.py"
        if inside and inside[0] == self.package:     # pam_ws/src/PKG/PKG/...: importable
            dotted = list(relative.with_suffix("").parts[1:])
            if self.is_package:
                dotted = dotted[:-1]
            self.name = ".".join(dotted)
        self.text = path.read_text(encoding="utf-8")
        self.tree = ast.parse(self.text, filename=str(path))
        self.lines = len(self.text.splitlines())

    def imported(self) -> list[tuple[str, str | None, int]]:
        """Return (module, name imported from it or None, line) of every import statement."""
        found = []
        for node in ast.walk(self.tree):
            if isinstance(node, ast.Import):
                found.extend((alias.name, None, node.lineno) for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                base = self._absolute(node.module, node.level)
                found.extend((base, alias.name, node.lineno) for alias in node.names)
        return found

    def _absolute(self, module: str | None, level: int) -> str:
        if level == 0:
            return module or ""
        if self.name is None:
            raise AssertionError(f"{self.path}: a relative import outside a package")
        parts = self.name.split(".")
        if not self.is_package:
            parts = parts[:-1]
        parts = parts[:len(parts) - (level - 1)]
        return ".".join(parts + ([module] if module else []))


def _modules() -> list[Module]:
    skipped = {"build", "install", "log", "__pycache__"}
    return [Module(path) for path in sorted(SRC.rglob("*.py"))
            if not skipped & set(path.relative_to(SRC).parts)]


MODULES = _modules()
BY_NAME = {module.name: module for module in MODULES if module.name is not None}


def _targets(module: Module) -> list[tuple[str, int]]:
    """Return the suite's modules ``module`` imports (a name that is a module counts as one)."""
    targets = []
    for base, name, line in module.imported():
        if name is not None and f"{base}.{name}" in BY_NAME:
            targets.append((f"{base}.{name}", line))
        elif base in BY_NAME:
            targets.append((base, line))
    return targets


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Return the strongly connected components with a circle in them (Tarjan)."""
    index, low, on_stack, stack, found = {}, {}, set(), [], []

    def visit(start):
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1 or node in graph[node]:
                    found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_the_map_covers_every_package_of_the_layers():
    packages = {module.package for module in MODULES}
    assert packages == set(ALLOWED), \
        f"packages without a layer in this test: {sorted(packages - set(ALLOWED))}; " \
        f"layers without a package: {sorted(set(ALLOWED) - packages)}"
    assert len(BY_NAME) > 100


def test_no_import_circle_between_modules():
    graph = {name: {target for target, _line in _targets(module)}
             for name, module in BY_NAME.items()}
    cycles = _cycles(graph)
    assert not cycles, "import circles (each a set of modules that reach one another):\n" + \
        "\n".join(" <-> ".join(cycle) for cycle in cycles)


def test_no_arrow_up_the_layers():
    wrong = []
    for module in MODULES:
        allowed = ALLOWED[module.package] | {module.package}
        for base, _name, line in module.imported():
            top = base.split(".")[0]
            if top in ALLOWED and top not in allowed:
                wrong.append(f"{module.path.relative_to(SRC)}:{line} ({module.package}) "
                             f"imports {base}")
    assert not wrong, "arrows up the layers (or across the node floor):\n" + "\n".join(wrong)


@pytest.mark.parametrize("package", NO_ROS)
def test_the_pure_packages_import_no_ros(package):
    wrong = [f"{module.path.relative_to(SRC)}:{line} imports {base}"
             for module in MODULES if module.package == package
             for base, _name, line in module.imported() if _is_ros_module(base)]
    assert not wrong, "\n".join(wrong)


def _size_reason(module: Module) -> str | None:
    docstring = ast.get_docstring(module.tree) or ""
    for line in docstring.splitlines():
        if line.strip().startswith("Size:") and line.strip()[len("Size:"):].strip():
            return line.strip()
    return None


def test_no_module_over_the_size_without_a_stated_reason():
    oversized = [f"{module.path.relative_to(SRC)}: {module.lines} lines"
                 for module in MODULES
                 if module.lines > MAX_LINES and _size_reason(module) is None]
    assert not oversized, (f"modules over {MAX_LINES} lines without a 'Size: ...' line in "
                           "their docstring:\n" + "\n".join(oversized))


def test_the_map_sees_imports_inside_functions_and_relative_ones():
    # the checks above are only as good as the parse: a function-level and a relative import
    # of a known module must both be found
    supervisor = BY_NAME["pam_core.control.supervisor"]
    assert "pam_core.control.rate_measurement" in {target for target, _ in _targets(supervisor)}
    hidden = Module.__new__(Module)
    hidden.path, hidden.package, hidden.name, hidden.is_package = \
        SRC / "pam_core" / "pam_core" / "control" / "x.py", "pam_core", \
        "pam_core.control.x", False
    hidden.tree = ast.parse("def f():\n    from .goals import Goal\n    import pam_ros.qos\n")
    assert {target for target, _ in _targets(hidden)} == {"pam_core.control.goals",
                                                          "pam_ros.qos"}
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"a"}, "b": set()}) == [["a"]]
