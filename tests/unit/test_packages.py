"""Every workspace package is a valid ament_python package whose manifest is exactly its imports.

A failure here usually means a package imports something its package.xml does
not declare (on a ROS machine `rosdep install` would then not install it), or
declares something it no longer imports or runs (an install pulls in what it
does not use). Fix the package.xml, not this test (add a mapping below only
for a new import). Packages whose executables a package starts (`pam run PKG`,
a launch file's ``Node(package=PKG)``) count as used.
"""
from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SRC = REPO / "pam_ws" / "src"
INSTALL = REPO / "pam_ws" / "install"
PACKAGES = sorted(p.name for p in SRC.iterdir() if (p / "package.xml").is_file())

# Python import name -> the package.xml key that provides it (rosdep keys for third-party).
IMPORT_DEPENDS = {
    "rclpy": "rclpy",
    "ament_index_python": "ament_index_python",
    "launch": "launch",
    "launch_ros": "launch_ros",
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "serial": "python3-serial",
    "yaml": "python3-yaml",
    "control": "python3-control",
    "matplotlib": "python3-matplotlib",
    "psutil": "python3-psutil",
    "mcap": "python3-mcap",
    "mcap_ros2": "python3-mcap-ros2-support",
    "zstandard": "python3-zstandard",
    "lz4": "python3-lz4",
    "rosidl_runtime_py": "rosidl_runtime_py",   # optional in pam_bringup: a ROS install has it
    "websockets": "python3-websockets",
    "google": "python3-protobuf",
    "foxglove_schemas_protobuf": "python3-foxglove-schemas-protobuf",
    "tqdm": "python3-tqdm",
}
INTERFACE_SUFFIXES = ("_msgs", "_srvs", "_interfaces")  # ROS interface packages: key = module name


def test_every_expected_package_is_present():
    assert set(PACKAGES) >= {"pam_model", "pam_core", "pam_ros", "pam_driver", "pam_sim", "pam_controller",
                             "pam_bag", "pam_bringup"}


def manifest(package: str) -> ET.Element:
    return ET.parse(SRC / package / "package.xml").getroot()


def python_files(package: str) -> list[Path]:
    """The package's installed Python: its module tree and launch files (not setup.py, not tests)."""
    root = SRC / package
    files = [p for p in (root / package).rglob("*.py") if "__pycache__" not in p.parts]
    return sorted(files + sorted((root / "launch").glob("*.py")))


def imported_top_level_modules(path: Path) -> set[str]:
    """Absolute imports of a source file, as top-level module names."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def required_depend(module: str, package: str) -> str | None:
    """The package.xml key that ``module`` needs; None for the stdlib and the package itself."""
    if module == package or module in sys.stdlib_module_names or module == "__future__":
        return None
    if module.startswith("pam_") or module.endswith(INTERFACE_SUFFIXES):
        return module
    if module in IMPORT_DEPENDS:
        return IMPORT_DEPENDS[module]
    raise AssertionError(f"{package} imports {module!r}, which has no known package.xml key: "
                         "add it to IMPORT_DEPENDS in tests/unit/test_packages.py")


@pytest.mark.parametrize("package", PACKAGES)
def test_manifest_is_format_3_ament_python_named_like_its_directory(package):
    root = manifest(package)
    assert root.tag == "package" and root.get("format") == "3", f"{package}: package.xml must be format 3"
    assert root.findtext("name") == package
    assert root.findtext("export/build_type") == "ament_python"
    for tag in ("version", "description", "license"):
        assert (root.findtext(tag) or "").strip(), f"{package}: package.xml lacks <{tag}>"
    maintainer = root.find("maintainer")
    assert maintainer is not None and "@" in maintainer.get("email", ""), \
        f"{package}: a maintainer with a valid e-mail (else colcon silently treats it as plain python)"


def executed_packages(path: Path) -> set[str]:
    """Workspace packages a source file starts or imports by name.

    ``Node(package='pam_sim', ...)`` in a launch file, a call with the arguments
    ``"run", "PKG"`` (``pam_command("run", "pam_sim", "sim")``), or a module named in
    a string for ``importlib`` (``cli.VERBS``' ``"pam_bag.cli"``).
    """
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and \
                re.fullmatch(r"pam_[a-z_]+(\.[a-z_]+)+", node.value):
            found.add(node.value.split(".")[0])
        if not isinstance(node, ast.Call):
            continue
        for keyword in node.keywords:
            if keyword.arg == "package" and isinstance(keyword.value, ast.Constant):
                found.add(keyword.value.value)
        texts = [a.value if isinstance(a, ast.Constant) else None for a in node.args]
        found.update(b for a, b in zip(texts, texts[1:]) if a == "run" and isinstance(b, str))
    return {name for name in found if name in PACKAGES}


def declared_depends(package: str) -> list[str]:
    return [e.text.strip() for e in manifest(package).iter()
            if e.tag in ("exec_depend", "depend") and e.text]


def used_depends(package: str) -> dict[str, set[str]]:
    """package.xml key -> the files that import (or run) it."""
    used: dict[str, set[str]] = {}
    for path in python_files(package):
        where = str(path.relative_to(SRC))
        for module in imported_top_level_modules(path):
            key = required_depend(module, package)
            if key is not None:
                used.setdefault(key, set()).add(where)
        for other in executed_packages(path) - {package}:
            used.setdefault(other, set()).add(where)
    return used


@pytest.mark.parametrize("package", PACKAGES)
def test_exec_depends_cover_the_imports(package):
    declared = set(declared_depends(package))
    missing = {key: files for key, files in used_depends(package).items() if key not in declared}
    assert not missing, f"{package}/package.xml lacks <exec_depend> for: " + "; ".join(
        f"{key} (imported by {', '.join(sorted(files))})" for key, files in sorted(missing.items()))


@pytest.mark.parametrize("package", PACKAGES)
def test_exec_depends_are_only_what_the_package_imports_or_runs(package):
    declared = declared_depends(package)
    twice = sorted({name for name in declared if declared.count(name) > 1})
    assert not twice, f"{package}/package.xml lists {', '.join(twice)} more than once"
    unused = sorted(set(declared) - set(used_depends(package)))
    assert not unused, (f"{package}/package.xml declares {', '.join(unused)}, which no module "
                        "or launch file of it imports or runs: remove them")


def test_the_manifest_check_sees_imports_and_executables(tmp_path):
    source = tmp_path / "demo.py"
    source.write_text("import yaml\nfrom pam_core.x import y\n"
                      "Node(package='pam_sim', executable='sim')\n"
                      "pam_command('run', 'pam_driver', 'driver')\npam_command('bridge')\n"
                      "VERBS = {'bag': ('pam_bag.cli', 'record and play')}\n")
    assert imported_top_level_modules(source) == {"yaml", "pam_core"}
    assert executed_packages(source) == {"pam_sim", "pam_driver", "pam_bag"}


@pytest.mark.parametrize("package", PACKAGES)
def test_workspace_depends_name_real_packages(package):
    for element in manifest(package).iter("exec_depend"):
        name = element.text.strip()
        if name.startswith("pam_"):
            assert name in PACKAGES, f"{package} depends on {name}, which is not in the workspace"
            assert name != package


def test_colcon_sees_every_package_as_ament_python():
    colcon = REPO / ".venv" / "bin" / "colcon"
    done = subprocess.run([str(colcon), "list"], cwd=REPO / "pam_ws", capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    kinds = {line.split("\t")[0]: line.split("\t")[-1] for line in done.stdout.splitlines() if line}
    assert kinds == {p: "(ros.ament_python)" for p in PACKAGES}


@pytest.mark.parametrize("package", PACKAGES)
def test_install_space_has_ament_marker_and_manifest(package):
    prefix = INSTALL / package
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / package).is_file(), \
        f"{package} is not in the ament index of {INSTALL}: run `make setup`"
    assert (prefix / "share" / package / "package.xml").is_file()


# Layers: nodes (pam_driver, pam_sim, pam_controller, ...) -> pam_core -> pam_model.
PURE_PACKAGES = {"pam_model": (), "pam_core": ("pam_model",)}
NODE_SIDE = ("rclpy", "rosidl_runtime_py", "pam_ros", "pam_driver", "pam_sim", "pam_controller",
             "pam_bag", "pam_bringup")


@pytest.mark.parametrize("package", sorted(PURE_PACKAGES))
def test_pure_packages_import_without_rclpy_or_nodes(package):
    """Every module of a pure package imports with only the layers below it on the path."""
    root = SRC / package
    modules = sorted(
        ".".join(p.relative_to(root).with_suffix("").parts).removesuffix(".__init__")
        for p in (root / package).rglob("*.py") if "__pycache__" not in p.parts)
    assert len(modules) > 3
    below = [package, *PURE_PACKAGES[package]]
    forbidden = NODE_SIDE + tuple(p for p in PURE_PACKAGES if p not in below)
    code = ("import importlib, sys\n"
            f"for name in {modules!r}:\n"
            "    importlib.import_module(name)\n"
            f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {forbidden!r})\n"
            "assert not bad, bad\n"
            "print(len(" f"{modules!r}" "))\n")
    path = os.pathsep.join(str(SRC / p) for p in below)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": path})
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == str(len(modules))
