"""The driver's, sim's, virtual_pic's and bridge's parameters come from one declaration each:
the README tables, `--help` and the plain virtual PIC program's defaults are those declarations."""
from __future__ import annotations

import dataclasses
import subprocess
from pathlib import Path

import pytest

from pam_bridge.settings import BridgeSettings
from pam_core.driver.config import DriverSettings
from pam_core.settings import help_text, markdown_table, specs
from pam_core.sim.settings import SimSettings, VirtualPicSettings

REPO = Path(__file__).resolve().parents[2]
SRC = REPO / "pam_ws" / "src"
PAM = REPO / ".venv" / "bin" / "pam"

NODES = [  # (package, executable, node name, settings, README)
    ("pam_driver", "driver", "driver", DriverSettings, SRC / "pam_driver" / "README.md"),
    ("pam_sim", "sim", "sim", SimSettings, SRC / "pam_sim" / "README.md"),
    ("pam_sim", "virtual_pic", "virtual_pic", VirtualPicSettings, SRC / "pam_sim" / "README.md"),
    ("pam_bridge", "bridge", "bridge", BridgeSettings, SRC / "pam_bridge" / "README.md"),
]
IDS = [exe for _, exe, *_ in NODES]


@pytest.mark.parametrize("package, exe, name, settings, readme", NODES, ids=IDS)
def test_the_readme_table_is_the_declaration(package, exe, name, settings, readme):
    table = markdown_table(settings)
    assert table in readme.read_text(), (
        f"{readme.relative_to(REPO)}: the {name} parameter table is not the declared one "
        f"(scripts/in-ws python scripts/readme-tables rewrites it):\n{table}")


@pytest.mark.parametrize("package, exe, name, settings, readme", NODES, ids=IDS)
def test_help_lists_the_declared_parameters_without_starting_ros(package, exe, name,
                                                                 settings, readme):
    done = subprocess.run([str(PAM), "run", package, exe, "--help"], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert help_text(settings, name) in done.stdout


def test_the_node_classes_carry_their_declarations():
    from pam_bridge.node import BridgeNode
    from pam_driver.driver_node import DriverNode
    from pam_sim.sim_node import SimNode
    from pam_sim.virtual_pic_node import VirtualPicNode

    assert (DriverNode.SETTINGS, DriverNode.NODE_NAME) == (DriverSettings, "driver")
    assert (SimNode.SETTINGS, SimNode.NODE_NAME) == (SimSettings, "sim")
    assert (VirtualPicNode.SETTINGS, VirtualPicNode.NODE_NAME) == (VirtualPicSettings,
                                                                   "virtual_pic")
    assert (BridgeNode.SETTINGS, BridgeNode.NODE_NAME) == (BridgeSettings, "bridge")


def test_pam_bridge_help_lists_every_parameter_and_its_options_are_declared_ones():
    from pam_bridge.cli import OPTIONS

    done = subprocess.run([str(PAM), "bridge", "--help"], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    assert help_text(BridgeSettings, "bridge") in done.stdout
    assert set(OPTIONS) <= {s.name for s in specs(BridgeSettings)}


def test_the_plain_virtual_pic_program_takes_its_defaults_from_the_declaration():
    from pam_core.sim.virtual_pic import (NODE_ONLY, VirtualPicConfig, parse_args,
                                          settings_from_args)

    assert settings_from_args(parse_args([])) == VirtualPicSettings()
    config = VirtualPicConfig()
    declared = VirtualPicSettings()
    for field in dataclasses.fields(VirtualPicConfig):
        if field.name in ("loop_delay", "seed"):   # None there: the protocol's, unseeded
            continue
        assert getattr(config, field.name) == getattr(declared, field.name), field.name
    options = set(vars(parse_args([])))
    assert options == {s.name for s in specs(VirtualPicSettings)} - set(NODE_ONLY) | {"duration"}


def test_the_sim_measures_with_the_drivers_rate_filter_and_the_sets_rating():
    import inspect

    from pam_core.sim.sim_core import SimCore
    from pam_model.params import load_params

    assert inspect.signature(SimCore).parameters["rate_cutoff"].default \
        == DriverSettings().rate_filter_cutoff == SimSettings().rate_filter_cutoff
    rating = load_params().valve.max_pressure
    assert SimSettings().max_pressure == DriverSettings().max_pressure == rating


# ---------------------------------------------------------------- one path per value

def _lower_rated_set(tmp_path, rating: float) -> str:
    import yaml

    from pam_model.params import DEFAULT_SET
    from importlib import resources

    data = yaml.safe_load(resources.files("pam_model").joinpath(
        "params", DEFAULT_SET + ".yaml").read_text())
    data["valve"]["max_pressure"] = rating
    data["name"] = "lower_rated"
    path = tmp_path / "lower_rated.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.mark.parametrize("params_file, reason", [
    ("no_such_set", "unknown parameter set 'no_such_set'"),
    ("/no/such/file.yaml", "does not exist"),
    ("BROKEN", "not valid YAML"),
    ("DIRECTORY", "does not exist"),
])
def test_every_node_loads_its_params_file_through_one_loader_with_one_error_text(
        tmp_path, params_file, reason):
    from pam_core.driver.config import rig_defaults
    from pam_core.settings import SettingError, load_params_file
    from pam_core.sim.virtual_pic import VirtualPicConfig  # noqa: F401 (imports the loader)

    if params_file == "BROKEN":
        (tmp_path / "broken.yaml").write_text("valve: [unclosed\n")
        params_file = str(tmp_path / "broken.yaml")
    elif params_file == "DIRECTORY":
        (tmp_path / "set.yaml").mkdir()
        params_file = str(tmp_path / "set.yaml")
    texts = []
    for load in (load_params_file, rig_defaults):   # sim, virtual_pic, tracker; driver
        with pytest.raises(SettingError) as error:
            load(params_file)
        texts.append(str(error.value))
    assert texts[0] == texts[1], texts
    assert texts[0].startswith(f"params_file {params_file!r} cannot be loaded: ")
    assert reason in texts[0] and "\n" not in texts[0]


def test_the_nodes_load_params_file_only_through_the_one_loader():
    import ast

    callers = []
    for package in ("pam_controller", "pam_driver", "pam_sim", "pam_core"):
        for path in (SRC / package / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "load_params":
                    callers.append(path.relative_to(SRC).as_posix())
    # tuning.py is the gain-tuning tool, on the default set: no params_file
    assert set(callers) == {"pam_core/pam_core/settings.py",
                            "pam_core/pam_core/control/tuning.py"}, callers


def test_max_pressure_defaults_to_the_sets_rating_on_every_node_and_one_check_refuses_more(
        tmp_path):
    from pam_core.control.design import Designer
    from pam_core.control.tracker_settings import TrackerSettings
    from pam_core.driver.config import configure, rig_defaults, set_defaults
    from pam_core.settings import FROM_SET, SettingError, build, load_params_file, spec_of
    from pam_core.settings import rating_defaults
    from pam_core.sim.sim_core import SimCore
    from pam_model.valve import check_max_pressure

    rating = load_params_file("").valve.max_pressure
    for settings in (TrackerSettings, DriverSettings, SimSettings):
        spec = spec_of(settings, "max_pressure")
        assert spec.default == rating and spec.default_note == FROM_SET, settings.__name__
    lower = _lower_rated_set(tmp_path, 4.0e5)
    params, rig = load_params_file(lower), rig_defaults(lower)
    assert rating_defaults(params) == {"max_pressure": 4.0e5}
    assert set_defaults(rig)["max_pressure"] == 4.0e5
    tracker = build(TrackerSettings, {"params_file": lower}, defaults=rating_defaults(params))
    assert Designer(tracker, params).max_pressure == 4.0e5
    too_high = 5.0e5
    with pytest.raises(ValueError) as expected:
        check_max_pressure(too_high, params.valve)
    refusals = []
    with pytest.raises(SettingError) as error:
        Designer(build(TrackerSettings, {"max_pressure": too_high}), params)
    refusals.append(str(error.value))
    with pytest.raises(SettingError) as error:
        configure(build(DriverSettings, {"params_file": lower, "max_pressure": too_high},
                        defaults=set_defaults(rig)), rig)
    refusals.append(str(error.value))
    with pytest.raises(SettingError) as error:
        SimCore.from_settings(build(SimSettings, {"params_file": lower,
                                                  "max_pressure": too_high}), params)
    refusals.append(str(error.value))
    assert refusals == [str(expected.value)] * 3, refusals


def test_every_live_number_of_every_node_has_both_bounds_declared():
    """Issue 20: no live value without a physical range (a new one must declare its own)."""
    from pam_core.control.tracker_settings import TrackerSettings

    unbounded = [f"{settings.__name__}.{spec.name}"
                 for settings in (TrackerSettings, DriverSettings, SimSettings,
                                  VirtualPicSettings, BridgeSettings)
                 for spec in specs(settings)
                 if spec.live and spec.kind in ("int", "float")
                 and (spec.low is None or spec.high is None)]
    assert not unbounded, unbounded
